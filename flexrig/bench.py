"""`flexrig bench`: the speed figures of the project, each beside a baseline measured in the
same run.  Medians and percentiles, never single samples.  `--quick` shortens every part."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import replace

import can
import numpy as np

from firmware_model import Channel, LawState, Loop, Measurement, RealTimeClock, control_step
from hal.bus import Port
from hal.busload import bus_load
from hal.codec import Codec
from hal.lockstep_bus import LockstepBus
from sim_plant import build_model
from sim_plant.direct import run_direct
from sim_plant.sweep import Case, run_batch
from sim_plant.zoh import IvpPlant, ZohPlant

from .realtime import realtime_privileges
from .rigfile import load_rig
from .simrun import make_firmware, run_embedded


def pct(a, q) -> float:
    return float(np.percentile(np.asarray(a), q))


class ReplayBus(can.BusABC):
    """A bus that hands out prepared frames and swallows sends: the tick's own work, no transport."""

    def __init__(self):
        self.queue: list[can.Message] = []
        super().__init__(channel="replay")

    def send(self, msg, timeout=None):
        pass

    def _recv_internal(self, timeout):
        return (self.queue.pop(0) if self.queue else None), False


def bench_tick(n: int) -> dict:
    """decode the tick's input frames + E2E + checks + control law + encode the command."""
    rig = load_rig(None)
    rig = replace(rig, firmware=replace(rig.firmware, zero_window_s=0.0))  # RUNNING from the first timed tick
    bus = ReplayBus()
    codec = Codec()
    port = Port(bus, codec, codec.messages_for("FIRMWARE"))
    fw, hw = make_firmware(port, rig)
    fw.record = False
    fw.boot()
    fw.arm()
    src = Codec()

    def frames(k: int) -> list[can.Message]:  # what the rig would send for tick k
        th = 0.5 * k / n
        return [can.Message(arbitration_id=fid, data=p, is_extended_id=False) for fid, p in (
            src.encode("MotorFeedback", {"EncoderAngle": th, "HubVelocity": 0.3, "DriverStatus": 1}),
            src.encode("StrainSample", {"Strain0": 100.0 * np.sin(k / 50), "Strain1": 0.0, "AmpStatus": 0}))]

    times = np.empty(n)
    ref = np.empty(n)
    pc = time.perf_counter
    with realtime_privileges(disable_gc=True):  # as the real-time bench's loop runs
        for k in range(n):
            bus.queue.extend(frames(k))  # made outside the timed part, as a rig would
            t = k * 1e-3
            t0 = pc()
            cmd = fw.update(t, 1e-3, hw.read(t, 1e-3))
            port.send("TorqueCommand", {"TorqueCmd": cmd.torque_nm, "DriveEnable": 1}, t)
            t1 = pc()
            _spin(HOST_REF_REPS)  # the host's speed at this moment: the same fixed work in every run
            ref[k] = pc() - t1
            times[k] = t1 - t0
    # baseline: the pure control law alone, same inputs
    g = rig.firmware.gains
    st = LawState.zero(1)
    law = np.empty(n)
    for k in range(n):
        m = Measurement(0.5 * k / n, 0.3, (0.1 * np.sin(k / 50),))
        t0 = pc()
        st, _ = control_step(st, m, 0.5, g, 10.0, 1e-3)
        law[k] = pc() - t0
    # baseline: cantools' own share, the same two decodes and one encode a tick calls
    mf, ss, tc = (codec.spec(m).message for m in ("MotorFeedback", "StrainSample", "TorqueCommand"))
    lib = np.empty(n)
    for k in range(n):
        (_, p1), (_, p2) = (src.encode(m, v) for m, v in (("MotorFeedback", {"EncoderAngle": 0.1, "HubVelocity": 0.3, "DriverStatus": 1}),
                                                          ("StrainSample", {"Strain0": 100.0, "Strain1": 0.0, "AmpStatus": 0})))
        t0 = pc()
        mf.decode(p1, decode_choices=False, scaling=True)
        ss.decode(p2, decode_choices=False, scaling=True)
        tc.encode({"CRC": 0, "AliveCounter": k & 15, "TorqueCmd": 1.0, "DriveEnable": 1}, scaling=True, padding=False, strict=False)
        lib[k] = pc() - t0
    state, faults = fw.state.name, str(fw.faults)
    bus.shutdown()
    same = same_work_loop(pct(times, 50), n)
    return {"tick_us_median": pct(times, 50) * 1e6, "tick_us_p99": pct(times, 99) * 1e6,
            "law_only_us_median": pct(law, 50) * 1e6, "tick_state": state, "tick_faults": faults,
            "tick_cantools_us_median": pct(lib, 50) * 1e6, "tick_host_ref_us_median": pct(ref, 50) * 1e6,
            "tick_baseline_same_work_us_median": pct(same, 50) * 1e6, "tick_baseline_same_work_us_p99": pct(same, 99) * 1e6}


def bench_tick_c(n: int) -> dict:
    """The C firmware's tick on the host, timed as bench_tick times the Python one: the engine's
    read (the frames off the bus into C frames) + update (the C tick: E2E, decode, checks, law,
    encode) + write (its frames onto the bus); and the ctypes call of the C tick alone on frames
    already in C memory (the C's own work plus one foreign call)."""
    from firmware_c.engine import CEngine, available

    why = available()
    if why:
        return {"tick_c_unavailable": why}
    rig = load_rig(None)
    rig = replace(rig, firmware=replace(rig.firmware, zero_window_s=0.0))  # RUNNING from the first timed tick (as bench_tick)
    bus = ReplayBus()
    codec = Codec()
    port = Port(bus, codec, codec.messages_for("FIRMWARE"))
    eng = CEngine(port, rig.firmware, rig.channel_sources())
    eng.record = False
    eng.boot()
    src, op = Codec(), Codec()
    fid, data = op.encode("OperatorCommand", {"Request": 1, "Setpoint": 0.0})
    arm = can.Message(arbitration_id=fid, data=data, is_extended_id=False)

    def frames(k: int) -> list[can.Message]:  # what the rig would send for tick k (bench_tick's)
        th = 0.5 * k / n
        return [can.Message(arbitration_id=fid, data=p, is_extended_id=False) for fid, p in (
            src.encode("MotorFeedback", {"EncoderAngle": th, "HubVelocity": 0.3, "DriverStatus": 1}),
            src.encode("StrainSample", {"Strain0": 100.0 * np.sin(k / 50), "Strain1": 0.0, "AmpStatus": 0}))]

    times, core = np.empty(n), np.empty(n)
    pc = time.perf_counter
    lib, h, rx, tx = eng.lib, eng.handle, eng._rx, eng._tx
    with realtime_privileges(disable_gc=True):
        bus.queue.append(arm)
        for k in range(n):
            bus.queue.extend(frames(k))
            t = k * 1e-3
            t0 = pc()
            eng.write(t, 1e-3, eng.update(t, 1e-3, eng.read(t, 1e-3)))
            times[k] = pc() - t0
        for k in range(n):  # the C tick alone: the same two frames, already C frames
            for i, m in enumerate(frames(n + k)):
                rx[i].id, rx[i].len = m.arbitration_id, len(m.data)
                rx[i].data[: len(m.data)] = list(m.data)
            t = (n + k) * 1e-3
            t0 = pc()
            lib.fw_tick(h, t, 1e-3, rx, 2, tx, 8)
            core[k] = pc() - t0
    state, faults = eng.state.name, str(eng.faults)
    bus.shutdown()
    same = same_work_loop(pct(times, 50), n)
    return {"tick_c_us_median": pct(times, 50) * 1e6, "tick_c_us_p99": pct(times, 99) * 1e6,
            "tick_c_core_us_median": pct(core, 50) * 1e6, "tick_c_core_us_p99": pct(core, 99) * 1e6,
            "tick_c_state": state, "tick_c_faults": faults,
            "tick_c_baseline_same_work_us_median": pct(same, 50) * 1e6, "tick_c_baseline_same_work_us_p99": pct(same, 99) * 1e6}


def bench_target(seconds: float) -> dict:
    """The C firmware on the emulated Cortex-M4F (flexrig firmware-c): instructions per tick and
    the CPU share of a 168 MHz core at 1 kHz, image size and stack."""
    from firmware_c.build import CBuildError
    from firmware_c.target import main_report

    try:
        r = main_report(seconds)
    except CBuildError as e:
        return {"target_unavailable": str(e)}
    return {k: v for k, v in r.items() if k not in ("host_library", "target_elf", "stack_worst_path")}


HOST_REF_REPS = 600  # additions in the host-speed reference loop (21-22 us on this machine when it is quiet)


def _spin(n: int) -> float:
    s = 0.0
    for i in range(n):
        s += i * 0.5
    return s


def same_work_loop(median_s: float, n: int) -> np.ndarray:
    """The p99 floor of this machine for a piece of work as long as the tick: a fixed arithmetic
    loop calibrated to the tick's median, timed the same way, under the same privileges.
    Whatever it shows above its median (interrupts, the hypervisor) no tick code can avoid."""
    pc = time.perf_counter
    reps = 100
    t0 = pc()
    for _ in range(50):
        _spin(reps)
    reps = max(1, int(reps * median_s / ((pc() - t0) / 50)))
    for _ in range(3):  # refine the calibration on medians
        trial = np.empty(200)
        for k in range(200):
            t0 = pc()
            _spin(reps)
            trial[k] = pc() - t0
        reps = max(1, int(reps * median_s / float(np.median(trial))))
    out = np.empty(n)
    with realtime_privileges(disable_gc=True):
        for k in range(n):
            t0 = pc()
            _spin(reps)
            out[k] = pc() - t0
    return out


def _period_stats(lateness: np.ndarray, period: float) -> tuple[dict, int]:
    """Period error = how late each tick started after its absolute deadline; missed = ticks
    that started a whole period or more late (their deadline was skipped)."""
    err = np.asarray(lateness)
    return {"p50": pct(err, 50) * 1e6, "p99": pct(err, 99) * 1e6, "max": float(err.max()) * 1e6}, int(np.sum(err >= period))


def bench_realtime(seconds: float, engine: str = "python") -> dict:
    """The firmware at 1 kHz for `seconds` against the rig running free in its own process
    (python-can-remote server on 127.0.0.1: these machines have no vcan), beside a bare
    absolute-deadline loop run first in this same process with the rig already publishing."""
    import socket

    with socket.socket() as s_:
        s_.bind(("127.0.0.1", 0))
        port_no = s_.getsockname()[1]
    url = f"ws://127.0.0.1:{port_no}/"
    server = subprocess.Popen([sys.executable, "-m", "can_remote", "-i", "virtual", "-c", "bench", "-H", "127.0.0.1", "-p", str(port_no)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    procs = [server]
    try:
        deadline = time.monotonic() + 20
        while socket.socket().connect_ex(("127.0.0.1", port_no)) != 0:
            if time.monotonic() > deadline:
                raise RuntimeError("python-can-remote server did not start")
            time.sleep(0.1)
        procs.append(subprocess.Popen([sys.executable, "-m", "flexrig", "rig", "--realtime", "-i", "remote", "-c", url, "--idle-exit", "30"],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        rig = load_rig(None)
        # the privileges first: the port's Notifier thread must inherit SCHED_FIFO (flexrig.realtime)
        with realtime_privileges(disable_gc=True) as privileges:
            bus = can.Bus(interface="remote", channel=url)
            codec = Codec()
            fw_port = Port(bus, codec, codec.messages_for("FIRMWARE"), threaded=True)
            fw, hw = make_firmware(fw_port, rig, engine)
            fw.record = False
            op_bus = can.Bus(interface="remote", channel=url)
            op_codec = Codec()
            op = Port(op_bus, op_codec, op_codec.messages_for("OPERATOR"))
            deadline = time.monotonic() + 30
            while hw.driver.sensors["MotorFeedback"].updates == 0:  # wait for the rig
                hw.read(0.0, 1e-3)
                if time.monotonic() > deadline:
                    raise RuntimeError("the rig process did not start publishing")
                time.sleep(0.05)
            ticks = int(seconds * 1000)
            clock = RealTimeClock()
            late = np.empty(ticks)
            k = 0
            for i in range(ticks):  # the bare loop keeps the same skip-ahead policy as Loop
                clock.sleep_until(k * 1e-3)
                late[i] = clock.now() - k * 1e-3
                k = max(k + 1, int(clock.now() / 1e-3) + 1) if late[i] >= 1e-3 else k + 1
            bare, bare_missed = _period_stats(late, 1e-3)
            hw.read(0.0, 1e-3)  # drop the frames queued during the bare loop (the firmware was not reading)
            fw.boot()
            op.send("OperatorCommand", {"Request": 1, "Setpoint": 0.0})
            loop = Loop(fw, hw, RealTimeClock(), 1000.0)
            loop.run(ticks=ticks)
            fw_err, _ = _period_stats(np.array(loop.stats.period_err_s), 1e-3)
            fw_missed = loop.stats.overruns
            compute = np.array(loop.stats.compute_s)  # read + update + write, the transport's share included
            theta = hw.driver.sensors["MotorFeedback"].get("EncoderAngle")
            for p_ in (fw_port, op):
                p_.close()
            bus.shutdown()
            op_bus.shutdown()
    finally:
        for p_ in reversed(procs):
            p_.terminate()
            p_.wait(10)
    if engine == "c":  # the C engine's figures beside the Python engine's (same names, rt_c_)
        return {"rt_c_period_err_us_p99": fw_err["p99"], "rt_c_missed": fw_missed, "rt_c_compute_us_p50": pct(compute, 50) * 1e6,
                "rt_c_compute_us_p99": pct(compute, 99) * 1e6, "rt_c_baseline_period_err_us_p99": bare["p99"],
                "rt_c_baseline_missed": bare_missed, "rt_c_final_state": fw.state.name, "rt_c_faults": str(fw.faults),
                "rt_c_arm_refused": fw.refusal or None}
    return {"rt_period_err_us_p50": fw_err["p50"], "rt_period_err_us_p99": fw_err["p99"], "rt_period_err_us_max": fw_err["max"],
            "rt_missed": fw_missed, "rt_compute_us_p50": pct(compute, 50) * 1e6, "rt_compute_us_p99": pct(compute, 99) * 1e6,
            "rt_baseline_period_err_us_p50": bare["p50"],
            "rt_baseline_period_err_us_p99": bare["p99"], "rt_baseline_period_err_us_max": bare["max"], "rt_baseline_missed": bare_missed,
            "rt_final_state": fw.state.name, "rt_faults": str(fw.faults), "rt_arm_refused": fw.refusal or None, "rt_final_theta_rad": theta,
            "rt_privileges": privileges}


def bench_lockstep(seconds: float) -> dict:
    """Simulated seconds per wall second: over the bus (the embedded run's LockstepBus, and
    python-can's stock VirtualBus as the baseline), and direct (the compiled engine, and the
    firmware object as the baseline)."""
    rig = load_rig(None)
    channel = f"bench-{os.getpid()}"
    stock_bus = lambda: can.Bus(interface="virtual", channel=channel)  # noqa: E731
    run_embedded(rig, min(seconds, 1.0))  # warm-up: a process's first run pays its page faults
    rates: dict = {None: [], stock_bus: []}
    for factory in (None, stock_bus, None, stock_bus):  # interleaved, so drifts in the host's speed hit both
        t0 = time.perf_counter()
        run_embedded(rig, seconds, bus_factory=factory)
        rates[factory].append(seconds / (time.perf_counter() - t0))
    bus, stock = (float(np.median(r)) for r in rates.values())
    trip = frame_trip_us(rig)
    run = run_embedded(rig, 1.0)
    per_tick = sum(p.sent for p in run.ports.values()) / run.loop.stats.ticks
    model = build_model(rig.plant, "amm", 4)
    t0 = time.perf_counter()
    run_direct(model, rig.firmware, seconds)
    firmware = seconds / (time.perf_counter() - t0)
    out = {"lockstep_rtf_bus": bus, "lockstep_rtf_bus_stock_virtual": stock, "lockstep_frame_trip_us_median": trip,
           "lockstep_frames_per_tick": per_tick, "lockstep_rtf_bus_frames_only": 1.0 / (per_tick * trip * 1e-6 * rig.run.rate_hz),
           "lockstep_rtf_direct_firmware": firmware,
           "lockstep_rtf_direct": firmware, "lockstep_direct_engine": "firmware"}
    from sim_plant.direct_jit import in_scope, run_direct_compiled

    if in_scope(rig.firmware):
        run_direct_compiled(model, rig.firmware, 0.01)  # compile (or load from numba's cache)
        t0 = time.perf_counter()
        done = run_direct_compiled(model, rig.firmware, seconds)
        if done is not None:
            out.update(lockstep_rtf_direct=seconds / (time.perf_counter() - t0), lockstep_direct_engine="compiled")
    return out


def bench_hub_direct(seconds: float) -> dict:
    """`--direct` on examples/real-hub.toml (every hub effect on): the compiled engine beside the
    firmware object on HubPlant, interleaved runs, medians of simulated seconds per wall second."""
    from pathlib import Path

    from sim_plant.direct_jit import in_scope, run_direct_compiled

    from .simrun import make_model

    rig = load_rig(Path(__file__).resolve().parents[1] / "examples" / "real-hub.toml")
    model = make_model(rig)
    out = {"hub_direct_engine": "firmware"}
    rates: dict = {"compiled": [], "firmware": []}
    compiled = in_scope(rig.firmware, hub=rig.hub) and run_direct_compiled(model, rig.firmware, 0.01, hub=rig.hub) is not None  # (compile)
    for _ in range(3):
        for name in ("compiled", "firmware") if compiled else ("firmware",):
            t0 = time.perf_counter()
            if name == "compiled":
                run_direct_compiled(model, rig.firmware, seconds, hub=rig.hub)
            else:
                run_direct(model, rig.firmware, seconds, hub=rig.hub, history=False)
            rates[name].append(seconds / (time.perf_counter() - t0))
    out["hub_direct_rtf_firmware"] = float(np.median(rates["firmware"]))
    if compiled:
        out.update(hub_direct_engine="compiled", hub_direct_rtf_compiled=float(np.median(rates["compiled"])))
    return out


def bench_cia402(seconds: float) -> dict:
    """The CiA 402 profile: its bus load (flexrig's frames less the two it replaces, plus SYNC, the
    mapped PDOs every period and the heartbeat, with the same worst-case stuffing) at each bit
    rate, and its lockstep speed beside the flexrig profile's (interleaved runs, medians)."""
    from hal.drivers import profile_class

    from .rigfile import rig_from_dict

    rig = rig_from_dict({"driver": {"profile": "cia402"}})
    codec = rig.codec()
    cls = profile_class("cia402")
    frames = cls(rig.driver_setup(), rig.firmware.limits.torque_limit_nm, codec).bus_frames()
    loads = {str(b): round(bus_load(codec, b, exclude=cls.replaces, frames=frames)["percent"], 2) for b in (125_000, 250_000, 500_000, 1_000_000)}
    flex = load_rig(None)
    run_embedded(rig, min(seconds, 0.5))  # warm-up
    rates: dict = {"flexrig": [], "cia402": []}
    for name, r in (("flexrig", flex), ("cia402", rig), ("flexrig", flex), ("cia402", rig)):
        t0 = time.perf_counter()
        run_embedded(r, seconds)
        rates[name].append(seconds / (time.perf_counter() - t0))
    return {"cia402_bus_load_pct": loads, "cia402_frames_per_tick": {k: round(1.0 / c, 3) if c else None for k, (_, c) in frames.items()},
            "lockstep_rtf_bus_cia402": float(np.median(rates["cia402"])), "lockstep_rtf_bus_flexrig_profile": float(np.median(rates["flexrig"]))}


def frame_trip_us(rig, n: int = 5000) -> float:
    """One frame's whole way in a lockstep run, median: encode (cantools + E2E), send, the copy
    to the receiver, receive, E2E checks and decode.  Frames per tick times this is the part of a
    lockstep tick no node logic can shorten."""
    a, b = LockstepBus(channel=f"trip-{os.getpid()}"), LockstepBus(channel=f"trip-{os.getpid()}")
    tx_codec, rx_codec = rig.codec(), rig.codec()
    tx, rx = Port(a, tx_codec), Port(b, rx_codec)
    out = np.empty(n)
    pc = time.perf_counter
    try:
        for k in range(n):
            t0 = pc()
            tx.send("MotorFeedback", {"EncoderAngle": 1e-4 * k, "HubVelocity": 0.3, "DriverStatus": 1}, k * 1e-3)
            got = rx.poll(k * 1e-3)
            out[k] = pc() - t0
            assert len(got) == 1
    finally:
        a.shutdown()
        b.shutdown()
    return pct(out, 50) * 1e6


def bench_zoh(seconds: float) -> dict:
    """Plant stepping on the paper's kf500 case at 1 kHz: the firmware's torque history is
    replayed through the exact ZOH step and through solve_ivp RK45 (the paper's method, rtol
    1e-6) over each held-torque interval, timing only the stepping; theta errors against DOP853
    at rtol 1e-12 on the same history."""
    rig = load_rig(None)
    model = build_model(rig.plant, "amm", 4)
    taus = [float(t) for t in run_direct(model, rig.firmware, seconds).trajectory.tau[:-1]]
    dt = rig.firmware.period_s

    def replay(plant):
        th = np.empty(len(taus) + 1)
        th[0] = plant.theta
        t0 = time.perf_counter()
        for k, tau in enumerate(taus):
            plant.step(tau, dt)
            th[k + 1] = plant.x[0]
        return th, time.perf_counter() - t0

    ref, _ = replay(IvpPlant(model, method="DOP853", rtol=1e-12, atol=1e-14))
    zoh, t_zoh = replay(ZohPlant(model))
    rk, t_rk = replay(IvpPlant(model, method="RK45", rtol=1e-6, atol=1e-9))
    from pathlib import Path

    from sim_plant.hub import make_plant

    real = load_rig(Path(__file__).resolve().parents[1] / "examples" / "real-hub.toml").hub
    _, t_hub = replay(make_plant(model, real))  # every effect of the real hub on, the same torques
    return {"zoh_speedup_vs_rk45": t_rk / t_zoh, "zoh_max_err": float(np.max(np.abs(zoh - ref))),
            "rk45_max_err": float(np.max(np.abs(rk - ref))), "zoh_s": t_zoh, "rk45_s": t_rk,
            "hub_step_us": t_hub / len(taus) * 1e6, "hub_baseline_zoh_step_us": t_zoh / len(taus) * 1e6}


def bench_sweep(cases: int, seconds: float) -> dict:
    """1000 cases x `seconds` at 1 kHz: the compiled kernel (after a warm-up that compiles it),
    beside the firmware's own loop one case at a time (what runs where numba is missing)."""
    from sim_plant import sweep_jit

    batch = [Case(channels=(Channel("strain", 0.0, kf),)) for kf in np.linspace(0, 1000, cases)]
    out = {}
    vec = None
    if sweep_jit.numba is not None:
        run_batch(batch[:2], 0.01, kernel="jit")  # compile (or load from numba's cache)
        t0 = time.perf_counter()
        run_batch(batch, seconds, kernel="jit")
        vec = out["sweep_jit_case_ticks_per_s"] = cases * seconds * 1000 / (time.perf_counter() - t0)
    # baseline: the firmware's own loop, one case at a time
    rig = load_rig(None)
    model = build_model(rig.plant, "amm", 4)
    t0 = time.perf_counter()
    run_direct(model, rig.firmware, seconds)
    scalar = seconds * 1000 / (time.perf_counter() - t0)
    return {"sweep_case_ticks_per_s": vec if vec is not None else scalar, "sweep_baseline_case_ticks_per_s": scalar, **out}


def bench_identify(log_s: float) -> dict:
    """`flexrig identify` on a log of about log_s seconds (10 or 30) of the three experiments (the rig's run
    of them not timed), beside one plain simulation of the log's records through the plant (what
    each of the fit's evaluations costs) and how many evaluations the fit took."""
    from pathlib import Path

    from firmware_model.experiment import ExperimentSpec

    from .experiments import DEFAULTS, run_experiments
    from .identify import _residuals, fitted_parameters, identify, simulate

    rig = load_rig(None)
    durations = {"step": 2.0, "chirp": 3.0, "release": 2.0} if log_s < 20 else {"step": 5.0, "chirp": 14.0, "release": 7.0}
    specs = [ExperimentSpec(k, **{**d, "duration_s": durations[k]}) for k, d in DEFAULTS.items()]
    with tempfile.TemporaryDirectory() as d:
        log = Path(d) / "can.log"
        run_experiments(rig, specs, log)
        simulate(rig, np.zeros(10), ["theta"])  # warm-up: numba's compile of the simulation (or its cache)
        t0 = time.perf_counter()
        idf = identify(log, rig)
        wall = time.perf_counter() - t0
    recs = idf.recs
    params = fitted_parameters(rig)
    x = np.log([p.get(idf.fit.rig) for p in params])
    t0 = time.perf_counter()
    _residuals(rig, params, x, recs, idf.fit.channels, {c: 1.0 for c in idf.fit.channels})
    one = time.perf_counter() - t0
    length = sum(len(r.u) for r in recs) / rig.run.rate_hz
    return {"identify_s": wall, "identify_log_s": round(idf.log.series["TorqueCommand"].t[-1], 1), "identify_records_s": round(length, 2),
            "identify_one_simulation_s": one, "identify_evaluations": int(idf.fit.nfev * (1 + len(params)))}


def bench_tune() -> dict:
    """`flexrig tune` on the paper's plant, beside a plain sweep of as many cases (one kf axis)."""
    from .sweep import run_cases
    from .tune import Limits, tune

    rig = load_rig(None)
    lim = Limits()
    run_batch([Case()], 0.01)  # compile (or load from numba's cache)
    t0 = time.perf_counter()
    res = tune(rig, lim, lambda cases: run_cases(cases, lim.duration_s, "amm", 4, 1))
    wall = time.perf_counter() - t0
    batch = [Case(channels=(Channel("strain", 0.0, kf),)) for kf in np.linspace(0, 2000, res.cases)]
    t0 = time.perf_counter()
    run_batch(batch, lim.duration_s)
    plain = time.perf_counter() - t0
    return {"tune_s": wall, "tune_sweep_s": res.sweep_s, "tune_cases": res.cases, "tune_plain_sweep_s": plain,
            "tune_improvement_pct": (res.own.objective - res.chosen.objective) / res.own.objective * 100}


def bench_rss(seconds: float) -> dict:
    """Peak RSS of `flexrig sim` (its summary's, the process's own high-water mark) beside the
    imports alone, measured the same way."""
    probe = "import flexrig.cli, flexrig.simrun; print(flexrig.simrun.peak_rss_mb())"
    base = float(subprocess.run([sys.executable, "-c", probe], check=True, capture_output=True, text=True).stdout)
    with tempfile.TemporaryDirectory() as d:
        r = subprocess.run([sys.executable, "-m", "flexrig", "sim", "--duration", str(seconds), "--out", d, "--json"],
                           check=True, capture_output=True, text=True)
    return {"sim_peak_rss_mb": json.loads(r.stdout)["peak_rss_mb"], "sim_baseline_rss_mb": base}


def bench_soak(short_s: float, long_s: float) -> dict:
    """Memory over hours: each process's peak RSS after a short and a long run (simulated time),
    as MB per simulated hour, for `flexrig sim` and for the rig and firmware processes in
    lockstep over the bus (python-can-remote on 127.0.0.1).  The short run's peak holds what does
    not grow (imports, buffers filled once: the loop's timing window, the plot trace)."""
    out = {}
    with tempfile.TemporaryDirectory() as d:
        sim = {}
        for s in (short_s, long_s):
            r = subprocess.run([sys.executable, "-m", "flexrig", "sim", "--duration", str(s), "--json", "--out", f"{d}/sim{s:g}"],
                               check=True, capture_output=True, text=True)
            sim[s] = json.loads(r.stdout)["peak_rss_mb"]
        procs = {s: _lockstep_processes(s, d) for s in (short_s, long_s)}
    hours = (long_s - short_s) / 3600.0
    out.update(soak_short_s=short_s, soak_long_s=long_s, soak_sim_rss_mb=[sim[short_s], sim[long_s]],
               soak_sim_mb_per_hour=(sim[long_s] - sim[short_s]) / hours)
    for who in ("rig", "firmware"):
        a, b = procs[short_s][who], procs[long_s][who]
        out.update({f"soak_{who}_rss_mb": [a, b], f"soak_{who}_mb_per_hour": (b - a) / hours})
    return out


def _lockstep_processes(seconds: float, workdir: str) -> dict:
    """The rig and firmware processes in lockstep for `seconds` of regulation; their peak RSS."""
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    server = subprocess.Popen([sys.executable, "-m", "can_remote", "-i", "virtual", "-c", f"soak{seconds:g}", "-H", "127.0.0.1", "-p", str(port)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    bus = ["-i", "remote", "-c", f"ws://127.0.0.1:{port}/"]
    try:
        deadline = time.monotonic() + 30
        while True:
            with socket.socket() as sock:
                if sock.connect_ex(("127.0.0.1", port)) == 0:
                    break
            if time.monotonic() > deadline:
                raise RuntimeError("python-can-remote did not start")
            time.sleep(0.1)
        flexrig = [sys.executable, "-m", "flexrig"]
        procs = {who: subprocess.Popen([*flexrig, who, *bus, "--duration", str(seconds)], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                                       text=True) for who in ("rig", "firmware")}
        for _ in range(120):  # the firmware answers once its loop runs
            if subprocess.run([*flexrig, "ctl", "arm", *bus, "--timeout", "1"], capture_output=True).returncode == 0:
                break
        return {who: json.loads(p.communicate(timeout=seconds * 5 + 120)[0])["peak_rss_mb"] for who, p in procs.items()}
    finally:
        for p in (server,):
            p.terminate()
            p.wait(10)


def run(quick: bool) -> dict:
    q = quick
    out: dict = {"quick": q}
    out.update(bench_tick(2000 if q else 20000))
    out.update(bench_tick_c(2000 if q else 20000))
    out.update(bench_realtime(2.0 if q else 30.0))
    if "tick_c_unavailable" not in out:
        out.update(bench_realtime(2.0 if q else 30.0, engine="c"))
    out.update(bench_target(0.5 if q else 2.0))
    out.update(bench_lockstep(2.0 if q else 10.0))
    out.update(bench_zoh(1.0 if q else 10.0))
    out.update(bench_hub_direct(2.0 if q else 10.0))
    out["bus_load_pct"] = {str(b): round(bus_load(Codec(), b)["percent"], 2) for b in (125_000, 250_000, 500_000, 1_000_000)}
    out.update(bench_cia402(1.0 if q else 5.0))
    out.update(bench_sweep(200 if q else 1000, 1.0 if q else 10.0))
    out.update(bench_identify(8.0 if q else 30.0))
    out.update(bench_tune())
    out.update(bench_rss(10.0))
    out.update(bench_soak(*((12.0, 24.0) if q else (60.0, 600.0))))  # (the short run is past every buffer's filling: 10 s)
    return out


def format_table(r: dict) -> str:
    rows = [
        ("firmware tick (median / p99)", f"{r['tick_us_median']:.1f} / {r['tick_us_p99']:.1f} us",
         f"law alone {r['law_only_us_median']:.1f} us, cantools' decode+encode {r['tick_cantools_us_median']:.1f} us; "
         f"host-speed reference {r['tick_host_ref_us_median']:.1f} us; "
         f"same-length fixed work {r['tick_baseline_same_work_us_median']:.1f} / "
         f"{r['tick_baseline_same_work_us_p99']:.1f} us"),
        ("real-time period error p99", f"{r['rt_period_err_us_p99']:.1f} us, {r['rt_missed']} missed (tick {r['rt_compute_us_p50']:.0f} us)",
         f"bare loop {r['rt_baseline_period_err_us_p99']:.1f} us, {r['rt_baseline_missed']} missed"),
        *c_rows(r),
        ("lockstep over the bus", f"{r['lockstep_rtf_bus']:.1f}x real time", f"python-can's stock VirtualBus {r['lockstep_rtf_bus_stock_virtual']:.1f}x; "
         f"frames alone {r['lockstep_rtf_bus_frames_only']:.1f}x ({r['lockstep_frames_per_tick']:.2f} a tick, {r['lockstep_frame_trip_us_median']:.1f} us each)"),
        ("lockstep direct", f"{r['lockstep_rtf_direct']:.0f}x real time ({r['lockstep_direct_engine']})",
         f"firmware object {r['lockstep_rtf_direct_firmware']:.1f}x"),
        ("plant stepping, ZOH vs RK45", f"{r['zoh_speedup_vs_rk45']:.0f}x faster, err {r['zoh_max_err']:.1e} rad", f"RK45 err {r['rk45_max_err']:.1e} rad"),
        ("plant step, real hub (every effect)", f"{r['hub_step_us']:.1f} us", f"ideal hub's exact ZOH {r['hub_baseline_zoh_step_us']:.1f} us"),
        ("direct, real hub (every effect)", hub_direct(r), f"firmware object on HubPlant {r['hub_direct_rtf_firmware']:.1f}x (same runs, interleaved)"),
        ("bus load at 1 Mbit/s", f"{r['bus_load_pct']['1000000']} %", "limit 50 %"),
        ("CiA 402 profile: bus load at 1 Mbit/s", f"{r['cia402_bus_load_pct']['1000000']} %", "SYNC + RPDO1 + TPDO1 + TPDO2 at 1 kHz, heartbeat; limit 50 %"),
        ("CiA 402 profile: lockstep over the bus", f"{r['lockstep_rtf_bus_cia402']:.1f}x real time",
         f"flexrig profile {r['lockstep_rtf_bus_flexrig_profile']:.1f}x (same runs, interleaved)"),
        ("sweep", f"{r['sweep_case_ticks_per_s']:.2e} case-ticks/s", f"firmware loop {r['sweep_baseline_case_ticks_per_s']:.2e}"),
        ("identify", f"{r['identify_s']:.1f} s for a {r['identify_log_s']:g}-s log",
         f"one simulation of its {r['identify_records_s']:g} s of records {r['identify_one_simulation_s'] * 1e3:.0f} ms, "
         f"{r['identify_evaluations']} evaluations"),
        ("tune (paper's plant)", f"{r['tune_s']:.1f} s, {r['tune_improvement_pct']:.1f} % faster settling than kf 500",
         f"its sweep {r['tune_sweep_s']:.1f} s for {r['tune_cases']} cases; a plain sweep of as many {r['tune_plain_sweep_s']:.1f} s"),
        ("flexrig sim peak RSS", f"{r['sim_peak_rss_mb']:.0f} MB", f"imports alone {r['sim_baseline_rss_mb']:.0f} MB"),
        ("memory growth, MB per simulated hour", f"sim {r['soak_sim_mb_per_hour']:.1f}, rig {r['soak_rig_mb_per_hour']:.1f}, "
         f"firmware {r['soak_firmware_mb_per_hour']:.1f}",
         f"peak RSS after {r['soak_short_s']:g} s / {r['soak_long_s']:g} s: sim {r['soak_sim_rss_mb']}, rig {r['soak_rig_rss_mb']}, "
         f"firmware {r['soak_firmware_rss_mb']} MB; resolution {0.1 * 3600 / (r['soak_long_s'] - r['soak_short_s']):.1f} MB/h; target < 5"),
    ]
    w = max(len(a) for a, *_ in rows)
    return "\n".join(f"{a:{w}s}  {b:38s}  {c}" for a, b, c in rows) + f"\nprivileges in force: {r['rt_privileges']}"


def hub_direct(r: dict) -> str:
    if r["hub_direct_engine"] != "compiled":
        return "compiled engine not run (numba missing)"
    rtf, base = r["hub_direct_rtf_compiled"], r["hub_direct_rtf_firmware"]
    return f"{rtf:.0f}x real time (compiled), {rtf / base:.0f}x the firmware object"


def c_rows(r: dict) -> list[tuple[str, str, str]]:
    """The C firmware's figures (host tick, real-time run, target), where it could run."""
    if "tick_c_unavailable" in r:
        return [("C firmware", "not run", r["tick_c_unavailable"])]
    rows = [("C tick on the host (median / p99)", f"{r['tick_c_us_median']:.1f} / {r['tick_c_us_p99']:.1f} us",
             f"the C call alone {r['tick_c_core_us_median']:.2f} / {r['tick_c_core_us_p99']:.2f} us; same-length fixed work "
             f"{r['tick_c_baseline_same_work_us_median']:.1f} / {r['tick_c_baseline_same_work_us_p99']:.1f} us"),
            ("real-time, --engine c", f"compute p99 {r['rt_c_compute_us_p99']:.0f} us, period err p99 {r['rt_c_period_err_us_p99']:.1f} us, "
             f"{r['rt_c_missed']} missed, ends {r['rt_c_final_state']}",
             f"Python engine compute p99 {r['rt_compute_us_p99']:.0f} us; bare loop {r['rt_c_baseline_period_err_us_p99']:.1f} us, "
             f"{r['rt_c_baseline_missed']} missed")]
    if "target_unavailable" in r:
        rows.append(("C firmware on the Cortex-M4F", "not run", r["target_unavailable"]))
    else:
        rows.append(("C tick on the Cortex-M4F (QEMU)", f"{r['target_instructions_per_tick_median']:.0f} / {r['target_instructions_per_tick_max']:.0f} instr "
                     f"(median / max)", f"{r['target_cpu_pct_168mhz_1khz_max']:.2f} % of 168 MHz at 1 kHz (max, 1 cycle/instr); "
                     f".text {r['firmware_text_bytes'] + r['runtime_text_bytes']} B, RAM {r['firmware_ram_bytes']} B"))
    return rows


def main(quick: bool, as_json: bool) -> int:
    r = run(quick)
    print(json.dumps(r) if as_json else format_table(r))
    return 0
