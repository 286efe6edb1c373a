"""`flexrig` console script.  Bad input: one line on stderr, exit code 2; never a traceback."""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from firmware_model import Channel, ConfigError, Gains
from hal.bus import BusError, add_bus_arguments, open_bus
from hal.drivers import PROFILES, DriverSetupError
from sim_plant import BeamParams, ParameterError
from sim_plant.injection import KINDS, InjectionError, parse_injection

from .rigfile import RigFileError
from .sweep import SweepError

EXIT_USAGE = 2


class UsageError(Exception):
    """A command-line value is wrong; the message is one sentence."""


class Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, not argparse's usage block
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


def finite_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return v


def positive_float(text: str) -> float:
    v = finite_float(text)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
    return v


def count(lo: int, hi: int):
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"must be in [{lo}, {hi}], got {v}")
        return v

    return parse


def channel_spec(text: str) -> Channel:
    """KIND:X:KF, e.g. strain:0:500 or acceleration:1.0:2."""
    parts = text.split(":")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"channel must be KIND:LOCATION_M:KF, got {text!r}")
    try:
        return Channel(parts[0], finite_float(parts[1]), finite_float(parts[2]))
    except (ConfigError, argparse.ArgumentTypeError) as e:
        raise argparse.ArgumentTypeError(f"channel {text!r}: {e}") from None


def add_plant_options(p: argparse.ArgumentParser, overrides: bool = False) -> None:
    """Plant options; with overrides, unset options keep the rig file's values (default None)."""
    d = BeamParams()
    g = p.add_argument_group("plant (defaults: the paper's Section IV)")
    if overrides:
        d = None
    g.add_argument("--model", choices=["amm", "fem"], default=None if overrides else "amm", help="assumed modes or finite elements")
    g.add_argument("--modes", type=count(1, 30), default=None if overrides else 4, help="assumed modes (default 4)")
    g.add_argument("--elements", type=count(1, 400), default=None, help="finite elements (default max(2*modes, 8))")
    g.add_argument("--length", type=finite_float, default=d and d.length_m, help="L in m")
    g.add_argument("--EI", type=finite_float, default=d and d.flexural_rigidity_nm2, help="EI in N m^2")
    g.add_argument("--rho", type=finite_float, default=d and d.linear_density_kg_per_m, help="rho in kg/m")
    g.add_argument("--hub-inertia", type=finite_float, default=d and d.hub_inertia_kgm2, help="I_h in kg m^2")
    g.add_argument("--tip-mass", type=finite_float, default=d and d.tip_mass_kg, help="M_t in kg")
    g.add_argument("--damping", type=finite_float, default=d and d.damping_ratio, help="modal damping ratio")


def plant_from_args(a):
    from sim_plant import build_model

    params = BeamParams(a.length, a.EI, a.rho, a.hub_inertia, a.tip_mass, a.damping)
    return build_model(params, a.model, a.modes, a.elements)


# ---- modes ---------------------------------------------------------------------------------
def cmd_modes(a) -> int:
    model = plant_from_args(a)
    n = a.modes
    omega = [float(w) for w in model.hub_beam_frequencies()[:n]]
    if a.json:
        print(json.dumps({"omega_rad_s": omega, "model": a.model, "modes": len(omega)}))
    else:
        print(f"hub-beam natural frequencies ({a.model}, rigid-body mode excluded):")
        for i, w in enumerate(omega, 1):
            print(f"  mode {i}: {w:12.6f} rad/s  {w / (2 * math.pi):10.4f} Hz")
    return 0


# ---- paper ---------------------------------------------------------------------------------
def cmd_paper(a) -> int:
    from sim_plant.paper import format_table, run_study

    table = run_study(Path(a.out), workers=a.workers)
    print(format_table(table))
    print(f"wrote {a.out}/metrics.json and {a.out}/fig2.png .. fig8.png")
    return 0


# ---- sim ---------------------------------------------------------------------------------
def rig_from_args(a):
    """The rig file (or the defaults) with the command-line overrides applied."""
    from dataclasses import replace

    from .rigfile import load_rig, validate

    rig = load_rig(a.rig, driver_overrides(a))
    names = {"length": "length_m", "EI": "flexural_rigidity_nm2", "rho": "linear_density_kg_per_m", "hub_inertia": "hub_inertia_kgm2",
             "tip_mass": "tip_mass_kg", "damping": "damping_ratio"}
    plant = {names[k]: getattr(a, k) for k in names if getattr(a, k, None) is not None}
    if plant:
        rig = replace(rig, plant=replace(rig.plant, **plant))
    model = {k: getattr(a, m) for k, m in (("kind", "model"), ("modes", "modes"), ("elements", "elements")) if getattr(a, m, None) is not None}
    if model:
        rig = replace(rig, model=replace(rig.model, **model))
    fw = rig.firmware
    gains = fw.gains
    if a.feedback:
        gains = replace(gains, channels=tuple(a.feedback))
    elif a.kf is not None or a.x_s is not None:
        base = gains.channels[0] if gains.channels else Channel("strain", 0.0, 0.0)
        ch = replace(base, kind="strain", kf=a.kf if a.kf is not None else base.kf, location_m=a.x_s if a.x_s is not None else base.location_m)
        gains = replace(gains, channels=(ch,) if ch.kf > 0 else ())
        if a.x_s is not None and rig.strain_gauges:
            rig = replace(rig, strain_gauges=(replace(rig.strain_gauges[0], location_m=a.x_s),) + rig.strain_gauges[1:])
    gains = Gains(a.kp if a.kp is not None else gains.kp_nm_per_rad, a.kv if a.kv is not None else gains.kv_nms_per_rad, gains.channels)
    rate = a.rate if a.rate is not None else rig.run.rate_hz
    limits = replace(fw.limits, torque_limit_nm=a.torque_limit) if a.torque_limit is not None else fw.limits
    fw = replace(fw, rate_hz=rate, gains=gains, limits=limits, theta_f_rad=a.theta_f if a.theta_f is not None else fw.theta_f_rad,
                 accumulation=a.accumulation or fw.accumulation)
    run = replace(rig.run, rate_hz=rate, duration_s=a.duration if a.duration is not None else rig.run.duration_s)
    rig = replace(rig, firmware=fw, run=run)
    return rig if a.direct else validate(rig)


def print_summary(summ: dict, as_json: bool) -> None:
    if as_json:
        print(json.dumps(summ))
        return
    for k, v in summ.items():
        print(f"{k:26s} {v}")


def cmd_sim(a) -> int:
    from .simrun import make_model

    rig = rig_from_args(a)
    injections = tuple(parse_injection(f) for f in a.fault)
    if a.direct and a.driver is not None:
        raise UsageError("--driver chooses the CAN rig's motor driver protocol; --direct has no bus")
    if a.direct and a.engine == "c":
        raise UsageError("--engine c runs the C firmware on the CAN rig (it reads frames); leave out --direct")
    if a.direct and injections:
        raise UsageError("--fault acts on the CAN rig's devices and frames; it cannot be combined with --direct")
    if a.direct:
        from sim_plant.direct import run_direct
        from sim_plant.trajectory import metrics

        model = make_model(rig)
        for c in rig.firmware.gains.channels:
            model.output(c.kind, c.location_m)  # validates the location against the beam
        traj = None
        if direct_engine(a.engine, rig) == "compiled":
            from sim_plant.direct_jit import run_direct_compiled

            traj = run_direct_compiled(model, rig.firmware, rig.run.duration_s)  # None: a tick left the healthy path
        if traj is not None:  # (it starts at regulation: the zeroing of ideal sensors at rest finds offsets 0)
            summ = metrics(traj)
            summ.update(ticks=len(traj.t) - 1, rate_hz=rig.run.rate_hz, overruns=0, regulation_start_s=rig.firmware.zero_ticks / rig.run.rate_hz,
                        final_state="RUNNING", engine="compiled")
        else:
            run = run_direct(model, rig.firmware, rig.run.duration_s)
            summ = metrics(run.trajectory)
            summ.update(ticks=len(run.trajectory.t) - 1, rate_hz=rig.run.rate_hz, overruns=run.loop.stats.overruns,
                        regulation_start_s=run.firmware.running_since, final_state=run.firmware.state.name, engine="firmware")
        print_summary(summ, a.json)
        return 0
    if a.engine not in ("auto", "c"):
        raise UsageError("--engine firmware|compiled chooses how --direct runs; on the CAN rig --engine c runs the C firmware")
    engine = c_engine_or_exit(rig) if a.engine == "c" else "python"
    from hal.bus import open_bus
    from hal.busload import bus_load

    from .simrun import fault_timeline, frame_counts, progress_bar, run_embedded, summary, write_outputs

    out = Path(a.out) if a.out else fresh_out_dir()
    out.mkdir(parents=True, exist_ok=True)
    factory = None
    if getattr(a, "interface", None) is not None:
        open_bus(a).shutdown()  # fail early with one line if the bus cannot be opened
        factory = lambda: open_bus(a)  # noqa: E731
    run = run_embedded(rig, rig.run.duration_s, log_path=out / "can.log", progress=None if a.json else progress_bar(),
                       bus_factory=factory, injections=injections, engine=engine)
    summ = summary(run, rig.run.rate_hz, frame_counts(run.ports))
    from hal.drivers import profile_class

    load = bus_load(run.ports["firmware"].codec, getattr(a, "bitrate", None) or rig.bus.bitrate,
                    exclude=profile_class(rig.driver.profile).replaces, cycles=run.loop.hardware.driver.cycle_overrides())
    summ.update(faults={"injected": [i.as_dict() for i in injections], "detected": fault_timeline(run.firmware),
                        "reasons": {f.name: w for f, w in run.firmware.fault_reasons.items()}})
    summ.update(arm_refused=run.firmware.refusal or None, driver_problem=run.loop.hardware.driver.problem(run.rig.t) or None)
    summ.update(engine=engine, final_state=run.firmware.state.name, bitrate=getattr(a, "bitrate", None) or rig.bus.bitrate,
                bus_load_pct=round(load["percent"], 2), wall_s=round(run.wall_s, 3), out_dir=str(out))
    write_outputs(out, run, summ)
    print_summary(summ, a.json)
    return 0


def c_engine_or_exit(rig) -> str:
    """'c' when the C firmware builds and loads here and runs this rig, else a one-line UsageError (exit 2)."""
    from firmware_c.engine import available

    if rig.driver.profile != "flexrig":
        raise UsageError(f"--engine c runs the flexrig driver profile only (this rig's driver is {rig.driver.profile})")
    why = available()
    if why:
        raise UsageError(f"--engine c: {why}")
    return "c"


COMPILED_MIN_TICKS = 60_000  # below this, importing numba costs more than the firmware object saves


def direct_engine(choice: str, rig) -> str:
    """--engine auto: the compiled loop for long runs when numba is installed and the run is in its
    scope (sim_plant.direct_jit), else the firmware object; 'compiled' without numba is an error."""
    import importlib.util

    if choice == "firmware" or rig.firmware.limits.torque_limit_nm is None:
        return "firmware"  # (with no torque limit the firmware refuses to arm: the firmware object says so)
    has_numba = importlib.util.find_spec("numba") is not None
    if choice == "compiled":
        if not has_numba:
            raise UsageError("--engine compiled needs numba, which did not import here (pip install numba)")
        return "compiled"
    long_run = rig.run.duration_s * rig.run.rate_hz >= COMPILED_MIN_TICKS
    return "compiled" if long_run and has_numba else "firmware"


def fresh_out_dir() -> Path:
    import time as _t

    base = Path.cwd() / _t.strftime("sim-out-%Y%m%d-%H%M%S")
    p, i = base, 1
    while p.exists():
        p, i = Path(f"{base}-{i}"), i + 1
    return p


# ---- rig / firmware / ctl ---------------------------------------------------------------------
def driver_overrides(a) -> dict:
    out = {}
    if getattr(a, "driver", None) is not None:
        out["profile"] = a.driver
    if getattr(a, "node_id", None) is not None:
        out["node_id"] = a.node_id
    return out


def apply_torque_cap(rig, cap: float | None):
    """A first run's lower torque cap: it may lower the configured limit (or set an unset one),
    never raise it."""
    from dataclasses import replace

    if cap is None:
        return rig
    lim = rig.firmware.limits.torque_limit_nm
    if lim is not None and cap > lim:
        raise UsageError(f"--torque-cap {cap} N m is above the configured torque_limit_nm {lim} N m; it can only lower it")
    return replace(rig, firmware=replace(rig.firmware, limits=replace(rig.firmware.limits, torque_limit_nm=cap)))


def cmd_rig(a) -> int:
    from .nodes import run_rig_process
    from .rigfile import load_rig

    rig = load_rig(a.rig, driver_overrides(a))
    injections = tuple(parse_injection(f) for f in a.fault)
    if any(i.kind == "estop" for i in injections):
        raise UsageError("the E-stop is the operator's: use `flexrig ctl estop` (or `flexrig sim --fault estop@S`)")
    bus = open_bus(a)
    try:
        out = run_rig_process(rig, bus, a.realtime, a.duration, a.log, a.summary, a.idle_exit, injections)
    finally:
        bus.shutdown()
    print(json.dumps(out))
    return 0


def cmd_firmware(a) -> int:
    from .nodes import dry_run, run_firmware_process
    from .rigfile import load_rig

    rig = apply_torque_cap(load_rig(a.rig, driver_overrides(a), deploy=True), a.torque_cap)
    bus = open_bus(a)
    try:
        if a.dry_run:
            ok, report = dry_run(rig, bus, a.listen, a.log)
            print(json.dumps(report) if a.json else report["text"])
            return 0 if ok else 1
        engine = c_engine_or_exit(rig) if a.engine == "c" else "python"
        out = run_firmware_process(rig, bus, a.realtime, a.duration, a.log, a.telemetry, engine=engine)
    finally:
        bus.shutdown()
    print(json.dumps(out))
    return 0


def cmd_ctl(a) -> int:
    from .ctl import CtlTimeout, Operator, describe

    if a.action == "setpoint" and a.value is None:
        raise UsageError("setpoint needs a value in rad, e.g. `flexrig ctl setpoint 0.5`")
    if a.action != "setpoint" and a.value is not None:
        raise UsageError(f"{a.action} takes no value")
    if a.action == "gains" and (a.kp is None or a.kv is None or not a.kf):
        raise UsageError("gains needs --kp, --kv and one --kf per channel, e.g. `flexrig ctl gains --kp 14.58 --kv 5.83 --kf 500`")
    if a.action != "gains" and (a.kp is not None or a.kv is not None or a.kf):
        raise UsageError("--kp, --kv and --kf go with `flexrig ctl gains`")
    if a.kf and len(a.kf) > 3:
        raise UsageError("GainConfig carries at most 3 channel gains (--kf given 4 or more times)")
    bus = open_bus(a)
    op = Operator(bus)
    try:
        if a.action == "estop":
            latest = op.estop(a.timeout)
        elif a.action == "status":
            latest = op.status(a.timeout)
        elif a.action == "gains":
            latest = op.gains(a.kp, a.kv, a.kf, a.timeout)
        else:
            latest = op.request(a.action, a.value or 0.0, a.timeout)
    except CtlTimeout as e:
        print(f"flexrig ctl: error: {e}", file=sys.stderr)
        return 3
    finally:
        op.close()
        bus.shutdown()
    st = describe(op.codec, latest)
    print(json.dumps(st) if a.json else "\n".join(f"{k:16s} {v}" for k, v in st.items()))
    if a.action in ("arm", "disarm", "reset", "setpoint", "gains") and st.get("ConfigResult") != "ACCEPTED":
        return 1
    return 0

def cmd_sweep(a) -> int:
    from .simrun import progress_bar
    from .sweep import AXES, build_cases, plot, run_cases, write_table

    specs = {k: getattr(a, k) for k in AXES if getattr(a, k, None) is not None}
    cases, rows = build_cases(specs, a.random, a.seed)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    import time as _t

    t0 = _t.perf_counter()
    results = run_cases(cases, a.duration, a.model, a.modes, a.workers, a.dask, progress=None if a.json else progress_bar())
    wall = _t.perf_counter() - t0
    table = out / f"sweep.{a.format}"
    write_table(table, rows, results)
    plot(out / "sweep.png", rows, results)
    ticks = sum(int(round(a.duration * c.rate_hz)) for c in cases)
    summ = {"cases": len(cases), "wall_s": round(wall, 3), "case_ticks_per_s": ticks / wall, "table": str(table)}
    print(json.dumps(summ) if a.json else "\n".join(f"{k:18s} {v}" for k, v in summ.items()))
    return 0


def cmd_firmware_c(a) -> int:
    """Build the C firmware for the host and the Cortex-M4F, run the target on a recorded vector
    under QEMU and report its size, stack and instructions per tick."""
    from firmware_c.build import CBuildError
    from firmware_c.target import format_report, main_report

    try:
        report = main_report(a.seconds)
    except CBuildError as e:
        raise UsageError(str(e)) from None
    print(json.dumps(report, indent=2) if a.json else format_report(report))
    return 0


def cmd_bench(a) -> int:
    from .bench import main as bench_main

    return bench_main(a.quick, a.json)


def add_node_parser(sub, name: str, help_: str, realtime_help: str, duration_help: str) -> Parser:
    """The options `flexrig rig` and `flexrig firmware` share: rig file, timing, log, bus."""
    p = sub.add_parser(name, help=help_)
    p.add_argument("--rig", help="rig file (TOML)")
    p.add_argument("--realtime", action="store_true", help=realtime_help)
    p.add_argument("--duration", type=positive_float, help=duration_help)
    p.add_argument("--log", help="log file (.log candump, .blf, .asc, ...)")
    p.add_argument("--driver", choices=sorted(PROFILES), help="motor driver protocol (default: the rig file's, else flexrig)")
    p.add_argument("--node-id", type=count(0, 62), help="the driver's CAN node ID (odrive; default 3)")
    add_bus_arguments(p)
    return p


def build_parser() -> Parser:
    p = Parser(prog="flexrig", description="Strain-feedback control of a flexible arm: plant, firmware, CAN rig.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=Parser)

    m = sub.add_parser("modes", help="natural frequencies of the hub-beam system")
    add_plant_options(m)
    m.add_argument("--json", action="store_true")
    m.set_defaults(func=cmd_modes)

    pa = sub.add_parser("paper", help="reproduce the paper's simulation study (Figs. 2-8)")
    pa.add_argument("--out", default="paper-out", help="output folder (default ./paper-out)")
    pa.add_argument("--workers", type=count(1, 64), default=2, help="processes (default 2)")
    pa.set_defaults(func=cmd_paper)

    s = sub.add_parser("sim", help="the rig and the firmware over CAN in one process (lockstep), or --direct")
    s.add_argument("--direct", action="store_true", help="in-process, no bus (the fast path for studies)")
    s.add_argument("--engine", choices=("auto", "firmware", "compiled", "c"), default="auto",
                   help="with --direct: the firmware object, or the compiled loop (numba; the same trajectory, "
                        "falls back to the firmware object if a tick leaves the healthy path); auto: compiled "
                        f"from {COMPILED_MIN_TICKS} ticks when numba is installed. On the CAN rig: c runs the C firmware "
                        "(firmware_c/, built with the system C compiler at first use)")
    s.add_argument("--rig", help="rig file (TOML); default: the paper's kf = 500 case")
    s.add_argument("--out", help="output folder (default: a fresh sim-out-* folder here)")
    s.add_argument("--kp", type=finite_float, help="N m/rad (default 14.58)")
    s.add_argument("--kv", type=finite_float, help="N m s/rad (default 5.83)")
    s.add_argument("--kf", type=finite_float, help="base-strain gain, N m^3/rad (default 500)")
    s.add_argument("--x-s", type=finite_float, help="strain gauge location in m (default 0)")
    s.add_argument("--feedback", type=channel_spec, action="append", help="feedback channel KIND:X:KF (repeatable; replaces --kf)")
    s.add_argument("--theta-f", type=finite_float, help="setpoint in rad (default 0.5)")
    s.add_argument("--rate", type=finite_float, help="loop rate in Hz (default 1000)")
    s.add_argument("--duration", type=positive_float, help="simulated seconds (default 10)")
    s.add_argument("--torque-limit", type=finite_float, help="N m (default 10)")
    s.add_argument("--accumulation", choices=["increment", "rectangular"])
    s.add_argument("--driver", choices=sorted(PROFILES), help="motor driver protocol of the simulated rig (default flexrig)")
    s.add_argument("--node-id", type=count(0, 62), help="the driver's CAN node ID (odrive; default 3)")
    s.add_argument("--json", action="store_true", help="print the summary as JSON")
    s.add_argument("--fault", action="append", default=[], metavar="KIND@S[:D]",
                   help="inject a fault at S seconds (for D seconds); repeatable. KIND: " + ", ".join(sorted(KINDS)))
    add_plant_options(s, overrides=True)
    add_bus_arguments(s)
    s.set_defaults(func=cmd_sim)

    r = add_node_parser(sub, "rig", "the virtual rig (motor driver, strain amplifier, accelerometer) as a CAN process",
                        "free-running on the wall clock (default: lockstep)", "stop this many simulated seconds after the drive is enabled")
    r.add_argument("--idle-exit", type=positive_float, default=10.0, help="stop after this many wall seconds without commands")
    r.add_argument("--summary", help="write the plant's metrics as JSON here on exit")
    r.add_argument("--fault", action="append", default=[], metavar="KIND@S[:D]",
                   help="inject a fault S seconds after the drive is enabled (for D seconds); repeatable")
    r.set_defaults(func=cmd_rig)

    f = add_node_parser(sub, "firmware", "the firmware loop as a CAN process",
                        "fixed rate on the wall clock (default: lockstep, paced by the rig)", "stop this many seconds after entering RUNNING")
    f.add_argument("--telemetry", help="write per-tick telemetry CSV here as it runs")
    f.add_argument("--engine", choices=("python", "c"), default="python", help="the firmware model (python) or the C firmware (c)")
    f.add_argument("--torque-cap", type=positive_float, metavar="NM", help="a lower torque limit for a first run (N m, hub side)")
    f.add_argument("--dry-run", action="store_true", help="listen only: report every device's feedback, rate and age; send nothing")
    f.add_argument("--listen", type=positive_float, default=2.0, help="seconds the dry run listens (default 2)")
    f.add_argument("--json", action="store_true", help="dry run: print the report as JSON")
    f.set_defaults(func=cmd_firmware)

    w = sub.add_parser("sweep", help="many closed loops at once (vectorised, the firmware's law on the ZOH plant)")
    for opt, help_ in (("kp", "N m/rad"), ("kv", "N m s/rad"), ("kf", "base-strain channel gain"), ("x-s", "gauge location, m"),
                       ("rate", "loop rate, Hz"), ("noise", "strain noise RMS, 1/m"), ("theta-f", "setpoint, rad"),
                       ("length", "L, m"), ("EI", "EI, N m^2"), ("rho", "rho, kg/m"), ("hub-inertia", "I_h, kg m^2"),
                       ("tip-mass", "M_t, kg"), ("damping", "modal damping ratio")):
        w.add_argument(f"--{opt}", metavar="SPEC", help=f"{help_}: value, LO:HI:N grid, or LO:HI with --random")
    w.add_argument("--random", type=count(1, 10_000_000), help="draw this many random cases from the LO:HI ranges")
    w.add_argument("--seed", type=count(0, 2**31), default=0)
    w.add_argument("--duration", type=positive_float, default=10.0, help="simulated seconds per case")
    w.add_argument("--model", choices=["amm", "fem"], default="amm")
    w.add_argument("--modes", type=count(1, 30), default=4)
    w.add_argument("--workers", type=count(1, 256), default=2, help="local processes (default 2)")
    w.add_argument("--dask", metavar="ADDRESS", help="send chunks to this Dask scheduler, e.g. tcp://127.0.0.1:8786")
    w.add_argument("--format", choices=["csv", "parquet"], default="csv")
    w.add_argument("--out", default="sweep-out", help="output folder (default ./sweep-out)")
    w.add_argument("--json", action="store_true")
    w.set_defaults(func=cmd_sweep)

    fc = sub.add_parser("firmware-c", help="build the C firmware (host and Cortex-M4F), run the target under QEMU: size, stack, instructions per tick")
    fc.add_argument("--seconds", type=positive_float, default=2.0, help="simulated seconds of the recorded kf500 vector (default 2)")
    fc.add_argument("--json", action="store_true")
    fc.set_defaults(func=cmd_firmware_c)

    b = sub.add_parser("bench", help="speed figures beside their baselines (tick, real time, lockstep, ZOH, bus load, sweep, memory)")
    b.add_argument("--quick", action="store_true", help="a shortened run (under a minute)")
    b.add_argument("--json", action="store_true")
    b.set_defaults(func=cmd_bench)

    from .monitor import add_parser as add_monitor_parser

    add_monitor_parser(sub)

    c = sub.add_parser("ctl", help="operator host: arm, disarm, setpoint X, estop, reset, status, gains")
    c.add_argument("action", choices=["arm", "disarm", "setpoint", "estop", "reset", "status", "gains"])
    c.add_argument("value", nargs="?", type=finite_float, help="setpoint in rad")
    c.add_argument("--kp", type=finite_float, help="gains: N m/rad")
    c.add_argument("--kv", type=finite_float, help="gains: N m s/rad")
    c.add_argument("--kf", type=finite_float, action="append", help="gains: one per channel, in channel order (IDLE only)")
    c.add_argument("--timeout", type=positive_float, default=3.0, help="seconds to wait for the firmware")
    c.add_argument("--json", action="store_true")
    add_bus_arguments(c)
    c.set_defaults(func=cmd_ctl)
    return p


def main(argv: list[str] | None = None) -> int:
    import logging

    # python-can reports optional-backend import problems as warnings; our own error line says it.
    logging.getLogger("can").setLevel(logging.ERROR)
    parser = build_parser()
    a = parser.parse_args(argv)
    try:
        return a.func(a)
    except (UsageError, ConfigError, ParameterError, RigFileError, BusError, InjectionError, SweepError, DriverSetupError) as e:
        print(f"flexrig {a.command}: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"flexrig {a.command}: interrupted", file=sys.stderr)
        return 130
