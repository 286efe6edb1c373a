"""The target build: the C firmware in single precision for a Cortex-M4F (arm-none-eabi-gcc,
-mcpu=cortex-m4 -mfpu=fpv4-sp-d16 -mfloat-abi=hard), linked for QEMU's netduinoplus2 (an
STM32F405, the ODrive v3's chip), run under qemu-system-arm with semihosting on recorded
vectors, with its image size, worst stack depth and instructions per tick."""
from __future__ import annotations

import re
import shutil
import struct
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

from .binding import make_config
from .build import CFLAGS, SOURCES, GENERATED_SOURCES, CBuildError, cache_root, generate_into
from .vectors import Vector

HERE = Path(__file__).resolve().parent / "target"
CC = "arm-none-eabi-gcc"
QEMU = "qemu-system-arm"
MACHINE = "netduinoplus2"
CPU_FLAGS = ("-mcpu=cortex-m4", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard", "-mthumb")
TARGET_CFLAGS = (*CFLAGS, *CPU_FLAGS, "-DFW_REAL_FLOAT", "-ffunction-sections", "-fdata-sections", "-fstack-usage", "-fcallgraph-info=su")
HARNESS = ("startup.c", "semihost.c", "harness.c")
CORE_HZ = 168e6  # the STM32F405's clock (the ODrive v3)
TICK_HZ = 1000.0
FRAME_BYTES = 16
OUT_TICK = struct.Struct("<BBBxHxxI" + f"{8 * FRAME_BYTES}s" + "12f")


def missing_tools() -> str:
    """'' when the cross toolchain and QEMU are here, else what is missing and how to get it."""
    gone = [t for t in (CC, QEMU) if shutil.which(t) is None]
    if gone:
        return (f"{' and '.join(gone)} not found (apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm)")
    return ""


@dataclass
class Image:
    elf: Path
    firmware_text: int  # the firmware's own objects: code and constants (flash)
    firmware_data: int
    firmware_bss: int
    runtime_text: int  # libgcc's soft double helpers (the loop clock's arithmetic), linked for the firmware
    state_bytes: int  # sizeof(fw_t): the firmware's whole RAM state
    image_text: int
    image_data: int
    image_bss: int
    stack_bytes: int  # the worst path from fw_tick, from -fcallgraph-info=su
    stack_path: list[str]


def _size(paths: list[Path]) -> tuple[int, int, int]:
    out = subprocess.run(["arm-none-eabi-size", "-t", *map(str, paths)], capture_output=True, text=True, check=True).stdout
    text, data, bss = out.strip().splitlines()[-1].split()[:3]
    return int(text), int(data), int(bss)


def worst_stack(ci_files: list[Path], root: str = "fw_tick") -> tuple[int, list[str]]:
    """Deepest stack from root over the call graph GCC wrote (no recursion, no indirect calls in
    the firmware: the graph is a DAG, and a call to a function without a node is an error)."""
    frame: dict[str, int] = {}
    calls: dict[str, set[str]] = {}
    for ci in ci_files:
        text = ci.read_text()
        for title, label in re.findall(r'node: \{ title: "([^"]+)" label: "([^"]*)"', text):
            m = re.search(r"(\d+) bytes \((static|dynamic[^)]*)\)", label)
            if m:
                frame[title] = int(m.group(1))
                if m.group(2) != "static":
                    raise CBuildError(f"{title}: stack usage is {m.group(2)} (not bounded at compile time)")
        for a, b in re.findall(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"', text):
            calls.setdefault(a, set()).add(b)

    def depth(fn: str, seen: tuple) -> tuple[int, list[str]]:
        if fn in seen:
            raise CBuildError(f"recursion through {fn}")
        best = (0, [])
        for callee in calls.get(fn, ()):
            if callee.startswith("__aeabi_") or callee.startswith("__"):  # libgcc's soft double: leaf helpers
                d = (32, [callee])  # a bounded allowance for a runtime helper's frame
            else:
                d = depth(callee, seen + (fn,))
            best = max(best, d, key=lambda x: x[0])
        if fn not in frame:
            raise CBuildError(f"no stack figure for {fn}")
        return frame[fn] + best[0], [fn.rsplit("/", 1)[-1].replace(".c:", ".c: ")] + best[1]

    return depth(root, ())


def build(out_dir: Path | None = None) -> Image:
    """Cross-compile firmware + harness into an ELF for the netduinoplus2."""
    why = missing_tools()
    if why:
        raise CBuildError(why)
    work = Path(out_dir or tempfile.mkdtemp(prefix="fw-target-", dir=_tmp_root()))
    work.mkdir(parents=True, exist_ok=True)
    generate_into(work, use_float=True)
    for name in HARNESS + ("semihost.h", "stm32f405.ld"):
        shutil.copy2(HERE / name, work / name)
    objs = []
    for src in SOURCES + GENERATED_SOURCES + HARNESS:
        obj = work / (Path(src).stem + ".o")
        flags = TARGET_CFLAGS if src not in HARNESS else (*CFLAGS, *CPU_FLAGS, "-DFW_REAL_FLOAT", "-ffunction-sections")
        r = subprocess.run([CC, *flags, "-I", str(work), "-c", str(work / src), "-o", str(obj)], capture_output=True, text=True, cwd=work)
        if r.returncode != 0:
            raise CBuildError(f"{src} did not compile for the Cortex-M4F: {r.stderr.strip()[:400]}")
        objs.append(obj)
    elf = work / "firmware.elf"
    r = subprocess.run([CC, *CPU_FLAGS, "-nostdlib", "-Wl,--gc-sections", f"-Wl,-Map={work / 'firmware.map'}", "-T", str(work / "stm32f405.ld"),
                        "-o", str(elf), *map(str, objs),
                        "-lgcc"], capture_output=True, text=True)
    if r.returncode != 0:
        raise CBuildError(f"the target image did not link: {r.stderr.strip()[:400]}")
    ft, fd, fb, rt = _firmware_sections(work / "firmware.map", {Path(s).stem + ".o" for s in SOURCES + GENERATED_SOURCES})
    it, idata, ib = _size([elf])
    stack, path = worst_stack([work / (Path(s).stem + ".ci") for s in SOURCES + GENERATED_SOURCES])
    state = _sizeof_fw_t(work)
    return Image(elf, ft, fd, fb, rt, state, it, idata, ib, stack, path)


def _firmware_sections(map_file: Path, objects: set[str]) -> tuple[int, int, int, int]:
    """text (code and constants), data and bss of the firmware's own objects as linked, from the
    linker map (after --gc-sections: the generated codec's unused functions are not counted)."""
    sizes = {"text": 0, "data": 0, "bss": 0, "runtime": 0}
    pending = None
    text = map_file.read_text()
    text = text[text.index("Linker script and memory map"):]  # past the list of discarded sections
    for line in text.splitlines():
        m = re.match(r"^ (\.[\w.]+)\s*$", line)
        if m:
            pending = m.group(1)
            continue
        m = re.match(r"^ (\.[\w.]+)?\s+0x[0-9a-f]+\s+0x([0-9a-f]+)\s+(\S+\.o\)?)$", line)
        if m:
            name = m.group(1) or pending
            pending = None
            if name is not None and "libgcc.a(" in m.group(3) and name.startswith(".text"):
                sizes["runtime"] += int(m.group(2), 16)  # the soft double helpers the clock arithmetic calls
                continue
            if name is None or Path(m.group(3)).name not in objects:
                continue
            kind = "text" if name.startswith((".text", ".rodata")) else "data" if name.startswith(".data") else \
                "bss" if name.startswith((".bss", "COMMON")) else None
            if kind:
                sizes[kind] += int(m.group(2), 16)
        else:
            pending = None
    return sizes["text"], sizes["data"], sizes["bss"], sizes["runtime"]


def _sizeof_fw_t(work: Path) -> int:
    """sizeof(fw_t) on the target, read back from the compiler (no run needed)."""
    src = work / "sizeof.c"
    src.write_text('#include "fw.h"\nconst unsigned fw_sizeof = sizeof(fw_t);\n')
    obj = work / "sizeof.o"
    subprocess.run([CC, *CPU_FLAGS, "-DFW_REAL_FLOAT", "-std=c99", "-I", str(work), "-c", str(src), "-o", str(obj)], check=True)
    out = subprocess.run(["arm-none-eabi-objdump", "-s", "-j", ".rodata", str(obj)], capture_output=True, text=True, check=True).stdout
    word = out.strip().splitlines()[-1].split()[1]
    return int.from_bytes(bytes.fromhex(word), "little")


def _tmp_root() -> Path:
    root = cache_root() / "target"
    root.mkdir(parents=True, exist_ok=True)
    return root


# ---- vectors in and results out -------------------------------------------------------------
def write_vectors(vec: Vector, path: Path) -> None:
    from .vectors import firmware_config

    cfg = make_config(firmware_config(vec.rig), vec.rig.channel_sources())
    out = bytearray(b"FWV1" + struct.pack("<I", len(vec.ticks)))
    out += struct.pack("<14d", cfg.kp_nm_per_rad, cfg.kv_nms_per_rad, cfg.torque_limit_nm, cfg.theta_min_rad, cfg.theta_max_rad,
                       cfg.theta_margin_rad, cfg.max_hub_velocity_rad_s, cfg.encoder_step_rad,
                       cfg.theta_f_rad, cfg.max_input_age_s, cfg.channel_fade_s, cfg.channel_recover_s, cfg.driver_ready_timeout_s,
                       cfg.zero_max_velocity_rad_s)
    out += struct.pack("<IIIIBBBx", cfg.zero_ticks, cfg.drift_ticks, cfg.overrun_fault_count, cfg.bus_fault_ticks, cfg.has_torque_limit,
                       cfg.accumulation, cfg.n_channels)
    for c in cfg.channels:
        out += struct.pack("<7dBB6x", c.kf, c.range_f, c.scale, c.zero_max_offset_f, c.zero_max_spread_f, c.drift_warn_f, c.drift_limit_f,
                           c.source, c.has_status)
    for tk in vec.ticks:
        rx = tk.rx[:64]
        out += struct.pack("<ddBxxxI", tk.t, tk.period, int(tk.torque_sent), len(rx))
        for fid, data, ext, rtr, err, fd in rx:
            flags = (1 if ext else 0) | (2 if rtr else 0) | (4 if err else 0) | (8 if fd else 0)
            # beyond 8 bytes only the length matters (every DBC frame is 8 bytes at most)
            out += struct.pack("<IBBxx8s", fid, len(data), flags, bytes(data[:8]))
    path.write_bytes(bytes(out))


@dataclass
class TargetRun:
    tx: list[list[tuple[int, bytes]]]
    records: list[dict]
    counts: list[int]
    calib_instructions: int
    calib_counts: int
    window_floor_counts: int

    def instructions(self, counts: float) -> float:
        return counts * self.calib_instructions / self.calib_counts


def run(image: Image, vec: Vector, timeout_s: float = 600.0) -> TargetRun:
    """The vector through the firmware under qemu-system-arm (icount, semihosting)."""
    with tempfile.TemporaryDirectory(dir=_tmp_root()) as tmp:
        d = Path(tmp)
        write_vectors(vec, d / "vectors.bin")
        cmd = [QEMU, "-machine", MACHINE, "-nographic", "-monitor", "none", "-serial", "none", "-icount", "shift=0",
               "-semihosting-config", "enable=on,target=native", "-kernel", str(image.elf)]
        r = subprocess.run(cmd, cwd=d, capture_output=True, text=True, timeout=timeout_s)
        if r.returncode != 0:
            raise CBuildError(f"the target run failed (exit {r.returncode}): {r.stderr.strip()[:300]}")
        raw = (d / "results.bin").read_bytes()
    cal_instr, cal_counts, floor, n = struct.unpack_from("<4I", raw, 0)
    tx, records, counts = [], [], []
    off = 16
    for _ in range(n):
        n_tx, state, has_out, faults, cnt, frames, *vals = OUT_TICK.unpack_from(raw, off)
        off += OUT_TICK.size
        tx.append([(int.from_bytes(frames[i * 16:i * 16 + 4], "little"), frames[i * 16 + 8:i * 16 + 8 + frames[i * 16 + 4]]) for i in range(n_tx)])
        names = ("theta", "thetadot", "tau_raw", "tau", "v_ctrl", "dt_margin")
        rec = dict(zip(names, vals[:6]), integrals=tuple(vals[6:9]), f=tuple(vals[9:12]), state=state, faults=faults, has_out=has_out)
        records.append(rec)
        counts.append(cnt)
    return TargetRun(tx, records, counts, cal_instr, cal_counts, floor)


def cpu_share(instructions_per_tick: float, cpi: float = 1.0) -> float:
    """Percent of a 168 MHz core at 1 kHz for this many instructions a tick at cycles/instruction cpi."""
    return 100.0 * instructions_per_tick * cpi * TICK_HZ / CORE_HZ


def main_report(vec_seconds: float = 2.0) -> dict:
    """`flexrig firmware-c`: both builds, the target's figures on a recorded kf500 vector."""
    import numpy as np

    from flexrig.rigfile import load_rig

    from .build import host_library
    from .vectors import record_embedded, replay_c

    host = host_library()
    image = build(cache_root() / "target" / "image")
    vec = record_embedded("kf500", load_rig(None), vec_seconds)
    tr = run(image, vec)
    host_tx, _ = replay_c(vec)
    states_same = all(r["state"] == h.state and r["faults"] == h.faults for r, h in zip(tr.records, vec.records))
    frames_same = sum(a == b for a, b in zip(tr.tx, host_tx))
    per_tick = np.array([tr.instructions(c - tr.window_floor_counts) for c in tr.counts])
    med, p99, mx = (float(np.percentile(per_tick, q)) for q in (50, 99, 100))
    return {"host_library": str(host), "target_elf": str(image.elf), "machine": MACHINE,
            "firmware_text_bytes": image.firmware_text, "firmware_data_bytes": image.firmware_data, "firmware_bss_bytes": image.firmware_bss,
            "runtime_text_bytes": image.runtime_text,
            "firmware_state_bytes": image.state_bytes, "image_text_bytes": image.image_text, "image_data_bytes": image.image_data,
            "image_bss_bytes": image.image_bss, "stack_worst_bytes": image.stack_bytes, "stack_worst_path": image.stack_path,
            "firmware_ram_bytes": image.state_bytes + image.stack_bytes + image.firmware_data + image.firmware_bss,
            "target_ticks": len(tr.counts), "target_instructions_per_tick_median": med, "target_instructions_per_tick_p99": p99,
            "target_instructions_per_tick_max": mx, "target_window_floor_instructions": tr.instructions(tr.window_floor_counts),
            "target_cpu_pct_168mhz_1khz_median": cpu_share(med), "target_cpu_pct_168mhz_1khz_max": cpu_share(mx),
            "target_cpu_pct_168mhz_1khz_max_cpi1.5": cpu_share(mx, 1.5),
            "target_states_same_as_model": states_same, "target_ticks_frames_byte_identical_to_host": frames_same}


def format_report(r: dict) -> str:
    kib = lambda n: f"{n} B ({n / 1024:.1f} KiB)"  # noqa: E731
    lines = [
        f"host library    {r['host_library']}",
        f"target image    {r['target_elf']} ({r['machine']}: STM32F405, Cortex-M4F)",
        f"firmware .text  {kib(r['firmware_text_bytes'])} + soft-double runtime {kib(r['runtime_text_bytes'])} (target <= 32 KiB)",
        f"firmware .data/.bss  {r['firmware_data_bytes']} / {r['firmware_bss_bytes']} B (all state in the caller's fw_t)",
        f"firmware RAM    fw_t {r['firmware_state_bytes']} B + worst stack {r['stack_worst_bytes']} B = {r['firmware_ram_bytes']} B (target <= 4096 B); "
        f"stack path {' -> '.join(r['stack_worst_path'])}",
        f"image           .text {r['image_text_bytes']} B, .data {r['image_data_bytes']} B, .bss {r['image_bss_bytes']} B (with the semihosting harness)",
        f"instructions    per tick median {r['target_instructions_per_tick_median']:.0f}, p99 {r['target_instructions_per_tick_p99']:.0f}, "
        f"max {r['target_instructions_per_tick_max']:.0f} over {r['target_ticks']} ticks (window floor {r['target_window_floor_instructions']:.0f})",
        f"CPU at 168 MHz, 1 kHz  median {r['target_cpu_pct_168mhz_1khz_median']:.2f} %, max {r['target_cpu_pct_168mhz_1khz_max']:.2f} % "
        f"(1 cycle/instruction; {r['target_cpu_pct_168mhz_1khz_max_cpi1.5']:.2f} % at 1.5) (target <= 5 %)",
        f"against the model  states and flags the same every tick: {'yes' if r['target_states_same_as_model'] else 'NO'}; "
        f"ticks whose frames equal the host build's byte for byte: {r['target_ticks_frames_byte_identical_to_host']} of {r['target_ticks']}",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    import json

    print(json.dumps(main_report(), indent=2))
