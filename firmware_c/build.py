"""Building the C firmware: generate the codec and the schema header, then compile.

The host build is a shared library (double) loaded by ctypes, made with the system C compiler at
first use and cached outside the source tree (~/.cache/flexrig/firmware_c/<key>/, or under
$FLEXRIG_CACHE_DIR), keyed by the sources, the DBC, the generator and the compiler.  The target
build (float, Cortex-M4F) is in firmware_c/target.py."""
from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from dbc import DBC_DIR

SRC = Path(__file__).resolve().parent / "src"
DBC = DBC_DIR / "flexrig.dbc"
SOURCES = ("fw.c", "fw_bus.c", "fw_ctrl.c", "fw_e2e.c", "fw_law.c", "fw_zero.c")
GENERATED_SOURCES = ("fw_gen.c", "flexrig.c")
# -ffp-contract=off: no fused multiply-add (the model's double arithmetic rounds every product);
# no -ffast-math ever.  -fno-tree-loop-distribute-patterns: no loop turned into a memset/memcpy
# call (the firmware calls no libc).
WARNINGS = ("-std=c99", "-Wall", "-Wextra", "-Wdouble-promotion", "-Werror")
CFLAGS = (*WARNINGS, "-O2", "-ffp-contract=off", "-fno-tree-loop-distribute-patterns")
LIB_NAME = "libflexrig_fw.so"


class CBuildError(RuntimeError):
    """The C firmware cannot be built here; one line saying why."""


def compiler() -> str:
    cc = os.environ.get("CC", "cc")
    path = shutil.which(cc)
    if path is None:
        raise CBuildError(f"it needs a C compiler and none was found ({cc!r} is not on PATH; e.g. apt-get install gcc)")
    return path


def cache_root() -> Path:
    base = os.environ.get("FLEXRIG_CACHE_DIR")
    if base:
        return Path(base) / "firmware_c"
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "flexrig" / "firmware_c"


def generator_inputs() -> list[Path]:
    """The Python sources fw_gen.h is generated from (a new fault flag must rebuild the library)."""
    import firmware_model.faults
    import firmware_model.firmware
    import firmware_model.states
    import hal.codec
    import hal.drivers.flexrig
    import hal.firmware_io

    mods = (firmware_model.faults, firmware_model.firmware, firmware_model.states, hal.codec, hal.drivers.flexrig, hal.firmware_io)
    return [Path(m.__file__) for m in mods]


def _key(cc: str, flags: tuple[str, ...]) -> str:
    h = hashlib.sha256()
    for p in sorted(SRC.glob("*.[ch]")) + [DBC, Path(__file__).with_name("gen.py")] + generator_inputs():
        h.update(p.name.encode() + b"\0" + p.read_bytes())
    h.update(" ".join(flags).encode())
    version = subprocess.run([cc, "--version"], capture_output=True, text=True).stdout
    import cantools

    h.update(version.encode() + cantools.__version__.encode())
    return h.hexdigest()[:16]


def generate_into(out: Path, use_float: bool) -> None:
    from .gen import generate

    generate(out, DBC, use_float)
    for name in SRC.iterdir():
        if name.suffix in (".c", ".h"):
            shutil.copy2(name, out / name.name)


def c_files(d: Path) -> list[str]:
    return [str(d / n) for n in SOURCES + GENERATED_SOURCES]


def host_library() -> Path:
    """The host (double) shared library, built on first use."""
    cc = compiler()
    flags = (*CFLAGS, "-fPIC", "-shared")
    lib_dir = cache_root() / f"host-{_key(cc, flags)}"
    lib = lib_dir / LIB_NAME
    if lib.exists():
        return lib
    cache_root().mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=cache_root()) as tmp:
        work = Path(tmp)
        generate_into(work, use_float=False)
        out = work / LIB_NAME
        r = subprocess.run([cc, *flags, "-o", str(out), *c_files(work)], capture_output=True, text=True)
        if r.returncode != 0:
            raise CBuildError(f"the C firmware did not compile with {cc}: {r.stderr.strip().splitlines()[0] if r.stderr.strip() else r.returncode}")
        staged = cache_root() / f".{lib_dir.name}-{os.getpid()}"
        shutil.copytree(work, staged)
        try:
            staged.rename(lib_dir)  # atomic: a concurrent build of the same key keeps the first
        except OSError:
            shutil.rmtree(staged, ignore_errors=True)
    return lib


def main() -> int:
    try:
        print(host_library())
    except CBuildError as e:
        print(f"flexrig: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
