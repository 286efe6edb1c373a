"""`flexrig` console script.  Bad input: one line on stderr, exit code 2; never a traceback.

Only the standard library is imported here at load time: the project's modules (numpy, scipy,
cantools, python-can behind them) are imported inside main's protected region, so a Ctrl-C or
SIGTERM at any moment, the first half second included, ends in one line and 130 / 143."""
from __future__ import annotations

import argparse
import json
import math
import signal
import sys
from pathlib import Path

from .errors import Interrupted, UsageError
from .outputs import command_outputs

EXIT_USAGE = 2


class Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, not argparse's usage block
        if message.endswith("expected one argument"):  # (argparse takes a value such as -1:1 for an option)
            message += " (a value that starts with '-' goes with '=', e.g. --tip-mass=-1:1)"
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


def number(text: str) -> float:
    """A number as typed; what it may be (finite, positive, in a range) is the config's to say."""
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None


def integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None


def positive_float(text: str) -> float:
    """For the command line's own values (timeouts, listening times), which no config holds."""
    v = number(text)
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return v


def count(lo: int, hi: int):
    """For the command line's own integers (worker processes, seeds)."""
    def parse(text: str) -> int:
        v = integer(text)
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"must be in [{lo}, {hi}], got {v}")
        return v

    return parse


def channel_spec(text: str):
    """KIND:X:KF, e.g. strain:0:500 or acceleration:1.0:2."""
    from firmware_model import Channel, ConfigError

    parts = text.split(":")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"channel must be KIND:LOCATION_M:KF, got {text!r}")
    try:
        return Channel(parts[0], number(parts[1]), number(parts[2]))
    except (ConfigError, argparse.ArgumentTypeError) as e:
        raise argparse.ArgumentTypeError(f"channel {text!r}: {e}") from None


def add_plant_options(p: argparse.ArgumentParser, overrides: bool = False) -> None:
    """Plant options; with overrides, unset options keep the rig file's values (default None)."""
    from sim_plant import BeamParams

    d = BeamParams()
    g = p.add_argument_group("plant (defaults: the paper's Section IV)")
    if overrides:
        d = None
    g.add_argument("--model", choices=["amm", "fem"], default=None if overrides else "amm", help="assumed modes or finite elements")
    g.add_argument("--modes", type=integer, default=None if overrides else 4, help="assumed modes (default 4)")
    g.add_argument("--elements", type=integer, default=None, help="finite elements (default max(2*modes, 8))")
    g.add_argument("--length", type=number, default=d and d.length_m, help="L in m")
    g.add_argument("--EI", type=number, default=d and d.flexural_rigidity_nm2, help="EI in N m^2")
    g.add_argument("--rho", type=number, default=d and d.linear_density_kg_per_m, help="rho in kg/m")
    g.add_argument("--hub-inertia", type=number, default=d and d.hub_inertia_kgm2, help="I_h in kg m^2")
    g.add_argument("--tip-mass", type=number, default=d and d.tip_mass_kg, help="M_t in kg")
    g.add_argument("--damping", type=number, default=d and d.damping_ratio, help="modal damping ratio")


def check_model(kind: str, modes: int, elements: int | None) -> None:
    """The model options, by the rig file's own rules (sim_plant.ModelConfig)."""
    from sim_plant import ModelConfig

    ModelConfig(kind, modes, ModelConfig.elements if elements is None else elements)


def plant_from_args(a):
    from sim_plant import BeamParams, build_model

    params = BeamParams(a.length, a.EI, a.rho, a.hub_inertia, a.tip_mass, a.damping)
    check_model(a.model, a.modes, a.elements)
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
    from sim_plant.paper import format_table, run_all, write_study
    from sim_plant.trajectory import metrics

    from .outputs import output_dir, writing

    out = output_dir(a.out, "--out")
    if getattr(a, "hub", None):
        return paper_hub(a, out)
    trs = run_all(a.workers)
    table = {name: metrics(tr) for name, tr in trs.items()}
    with writing(out, "the figures and metrics.json"):
        write_study(out, trs, table)
    print(format_table(table))
    print(f"wrote {a.out}/metrics.json and {a.out}/fig2.png .. fig8.png")
    return 0


def paper_hub(a, out) -> int:
    """`flexrig paper --hub RIGFILE`: the five cases with the rig file's real hub, effect by effect."""
    from sim_plant.hub_study import format_hub_table, run_hub_study

    from .outputs import writing
    from .rigfile import load_rig

    hub = load_rig(a.hub).hub
    if hub.ideal:
        raise UsageError(f"--hub {a.hub}: its [hub] table turns no effect on (see examples/real-hub.toml)")
    with writing(out, "hub-study.json and hub-study.png"):
        table = run_hub_study(hub, out, a.workers)
    print(format_hub_table(table))
    print(f"wrote {a.out}/hub-study.json and {a.out}/hub-study.png")
    return 0


# ---- sim ---------------------------------------------------------------------------------
def rig_from_args(a):
    """The rig file (or the defaults) with the command-line overrides applied."""
    from dataclasses import replace

    from firmware_model import Channel, Gains

    from .rigfile import check_run_length, load_rig, validate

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
    fw = replace(fw, gains=gains, limits=limits, theta_f_rad=a.theta_f if a.theta_f is not None else fw.theta_f_rad,
                 accumulation=a.accumulation or fw.accumulation)
    run = replace(rig.run, rate_hz=rate, duration_s=a.duration if a.duration is not None else rig.run.duration_s)  # (the firmware's rate follows: Rig)
    bus = replace(rig.bus, bitrate=a.bitrate) if getattr(a, "bitrate", None) is not None else rig.bus
    rig = replace(rig, firmware=fw, run=run, bus=bus)
    return check_run_length(rig) if a.direct else validate(rig)


def print_summary(summ: dict, as_json: bool) -> None:
    if as_json:
        print(json.dumps(summ))
        return
    for k, v in summ.items():
        print(f"{k:26s} {v}")


def cmd_sim(a) -> int:
    from rig.injection import parse_injection


    rig = rig_from_args(a)
    if a.experiment:
        return cmd_sim_experiments(a, rig)
    injections = tuple(parse_injection(f) for f in a.fault)
    if a.direct and a.driver is not None:
        raise UsageError("--driver chooses the CAN rig's motor driver protocol; --direct has no bus")
    if a.direct and a.engine == "c":
        raise UsageError("--engine c runs the C firmware on the CAN rig (it reads frames); leave out --direct")
    if a.direct and injections:
        raise UsageError("--fault acts on the CAN rig's devices and frames; it cannot be combined with --direct")
    if a.direct:
        print_summary(direct_summary(a, rig), a.json)
        return 0
    if a.engine not in ("auto", "c"):
        raise UsageError("--engine firmware|compiled chooses how --direct runs; on the CAN rig --engine c runs the C firmware")
    engine = c_engine_or_exit(rig) if a.engine == "c" else "python"
    from hal.bus import open_bus

    from .outputs import output_dir, writing
    from .simrun import run_embedded, sim_summary, write_outputs

    out = output_dir(a.out or fresh_out_dir(), "--out")
    factory = None
    if getattr(a, "interface", None) is not None:
        open_bus(a).shutdown()  # fail early with one line if the bus cannot be opened
        factory = lambda: open_bus(a)  # noqa: E731
    run = run_embedded(rig, rig.run.duration_s, log_path=out / "can.log", progress=None if a.json else progress_bar(),
                       bus_factory=factory, injections=injections, history=False, engine=engine, telemetry_path=out / "telemetry.csv",
                       log_max_bytes=log_max_bytes(a), log_max_seconds=a.log_split_s or 0.0)
    summ = sim_summary(run, rig, injections, out, engine)
    with writing(out, "the run's summary and plot"):
        write_outputs(out, run, summ)
    print_summary(summ, a.json)
    return 0


def cmd_sim_experiments(a, rig) -> int:
    """`flexrig sim --experiment ...`: the identification experiments on the CAN rig, logged."""
    from .experiments import check_requests, parse_experiment, run_experiments
    from .outputs import output_dir, writing

    if a.direct or a.fault or a.engine not in ("auto",):
        raise UsageError("--experiment runs on the CAN rig with the Python firmware (the C firmware refuses experiments): "
                         "leave out --direct, --fault and --engine")
    specs = [s for text in a.experiment for s in parse_experiment(text)]
    check_requests(rig, specs)
    out = output_dir(a.out or fresh_out_dir(), "--out")
    run = run_experiments(rig, specs, out / "can.log")
    summ = {"experiments": run.experiments, "final_state": run.final_state, "wall_s": round(run.wall_s, 3), "log": str(out / "can.log")}
    with writing(out, "the run's summary"):
        (out / "summary.json").write_text(json.dumps(summ, indent=2) + "\n")
    print(json.dumps(summ) if a.json else "\n".join(
        f"{e['kind']:8s} {e.get('result', '?'):22s} {e.get('started_s', '-')!s:>8} .. {e.get('ended_s', '-')!s:>8} s  {e.get('outcome', '')}"
        for e in run.experiments) + f"\nlog {out / 'can.log'}")
    return 0


def log_max_bytes(a) -> int:
    return int(round(a.log_max_mb * 1e6)) if getattr(a, "log_max_mb", None) else 0


def c_engine_or_exit(rig) -> str:
    """'c' when the C firmware builds and loads here and runs this rig, else a one-line UsageError (exit 2)."""
    from firmware_c.engine import available

    if rig.driver.profile != "flexrig":
        raise UsageError(f"--engine c runs the flexrig driver profile only (this rig's driver is {rig.driver.profile})")
    why = available()
    if why:
        raise UsageError(f"--engine c: {why}")
    return "c"


def direct_summary(a, rig) -> dict:
    """`flexrig sim --direct`: the compiled engine or the firmware object, metrics online (memory
    that does not grow with the run)."""
    from sim_plant.direct import run_direct

    from .simrun import make_model, peak_rss_mb

    model = make_model(rig)
    for c in rig.firmware.gains.channels:
        model.output(c.kind, c.location_m)  # validates the location against the beam
    got = None
    if direct_engine(a.engine, rig) == "compiled":
        from sim_plant.direct_jit import direct_metrics_compiled

        got = direct_metrics_compiled(model, rig.firmware, rig.run.duration_s, rig.hub)  # None: a tick left the healthy path
    if got is not None:  # (it starts at regulation: the zeroing of ideal sensors at rest finds offsets 0)
        summ, ticks = got
        summ.update(ticks=ticks, rate_hz=rig.run.rate_hz, overruns=0, regulation_start_s=rig.firmware.zero_ticks / rig.run.rate_hz,
                    final_state="RUNNING", engine="compiled")
    else:
        run = run_direct(model, rig.firmware, rig.run.duration_s, history=False, hub=rig.hub)
        summ = run.metrics
        summ.update(ticks=run.observer.metrics.samples - 1 if run.observer.metrics else 0, rate_hz=rig.run.rate_hz,
                    overruns=run.loop.stats.overruns, regulation_start_s=run.firmware.running_since, final_state=run.firmware.state.name,
                    engine="firmware")
    summ.update(peak_rss_mb=peak_rss_mb(), hub=rig.hub.effects_on())
    return summ


COMPILED_MIN_TICKS = 60_000  # below this, importing numba costs more than the firmware object saves
HUB_COMPILED_MIN_TICKS = 5_000  # the same with dry friction, cogging or backlash (HubPlant's tick costs more; it imports numba too)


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
    ticks = rig.run.duration_s * rig.run.rate_hz
    long_run = ticks >= (COMPILED_MIN_TICKS if rig.hub.linear else HUB_COMPILED_MIN_TICKS)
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

    from firmware_model import ConfigError

    if cap is None:
        return rig
    lim = rig.firmware.limits.torque_limit_nm
    if lim is not None and cap > lim:
        raise UsageError(f"--torque-cap {cap} N m is above the configured torque_limit_nm {lim} N m; it can only lower it")
    try:
        limits = replace(rig.firmware.limits, torque_limit_nm=cap)
    except ConfigError as e:
        raise UsageError(f"--torque-cap: {e}") from None
    return replace(rig, firmware=replace(rig.firmware, limits=limits))


def check_node_outputs(a) -> None:
    """--log, --summary, --telemetry: writable (and a log format python-can writes), before the bus opens."""
    from .outputs import log_file, output_file

    if a.log:
        log_file(a.log, "--log")
    for option in ("summary", "telemetry"):
        if getattr(a, option, None):
            output_file(getattr(a, option), f"--{option}")


def report_node(out: dict) -> int:
    """Print a node's summary; a node stopped by a signal still prints it, then ends as interrupted."""
    print(json.dumps(out), flush=True)
    if out.get("stopped_by"):
        raise Interrupted(signal.Signals[out["stopped_by"]])
    return 0


def cmd_rig(a) -> int:
    from hal.bus import open_bus
    from rig.injection import parse_injection

    from .nodes import run_rig_process
    from .rigfile import load_rig

    rig = load_rig(a.rig, driver_overrides(a))
    injections = tuple(parse_injection(f) for f in a.fault)
    if any(i.kind == "estop" for i in injections):
        raise UsageError("the E-stop is the operator's: use `flexrig ctl estop` (or `flexrig sim --fault estop@S`)")
    check_node_outputs(a)
    with open_bus(a) as bus:
        out = run_rig_process(rig, bus, a.realtime, a.duration, a.log, a.summary, a.idle_exit, injections,
                              log_split=(log_max_bytes(a), a.log_split_s or 0.0))
    return report_node(out)


def cmd_firmware(a) -> int:
    from hal.bus import open_bus

    from .nodes import dry_run, run_firmware_process
    from .rigfile import load_rig

    rig = apply_torque_cap(load_rig(a.rig, driver_overrides(a), deploy=True), a.torque_cap)
    check_node_outputs(a)
    with open_bus(a) as bus:
        if a.dry_run:
            ok, report = dry_run(rig, bus, a.listen, a.log)
            print(json.dumps(report) if a.json else report["text"])
            return 0 if ok else 1
        engine = c_engine_or_exit(rig) if a.engine == "c" else "python"
        out = run_firmware_process(rig, bus, a.realtime, a.duration, a.log, a.telemetry, engine=engine, log_split=(log_max_bytes(a), a.log_split_s or 0.0))
    return report_node(out)


def setpoint_or_kind(text: str):
    """ctl's value: a setpoint in rad, or an experiment's kind (`flexrig ctl experiment step`)."""
    from firmware_model.experiment import KINDS

    return text if text in KINDS else number(text)


def cmd_ctl_experiment(a) -> int:
    """`flexrig ctl experiment step|chirp|release [--amplitude ...]`: checked here against the
    firmware's own rule (with the rig file's limits when given) and the frame's ranges, then sent."""
    from firmware_model.experiment import KINDS, ExperimentSpec
    from hal.bus import open_bus
    from hal.codec import Codec
    from hal.firmware_io import EXPERIMENT_MESSAGE, experiment_values

    from .ctl import Operator, status_fields
    from .experiments import DEFAULTS
    from .rigfile import load_rig

    if not isinstance(a.value, str):
        raise UsageError(f"experiment needs its kind, one of {', '.join(KINDS)}, e.g. `flexrig ctl experiment chirp`")
    d = DEFAULTS[a.value]
    given = {"amplitude": a.amplitude, "torque_envelope_nm": a.torque_envelope, "angle_envelope_rad": a.angle_envelope,
             "duration_s": a.exp_duration, "f_low_hz": a.f_low, "f_high_hz": a.f_high}
    if a.value == "step" and (a.f_low is not None or a.f_high is not None):
        raise UsageError("--f-low and --f-high go with chirp and release, not with step")
    spec = ExperimentSpec(a.value, **{k: d[k] if v is None else v for k, v in given.items()})
    rig = load_rig(a.rig) if a.rig else None
    why = spec.request_problem(rig.firmware.limits if rig else None, rig.run.rate_hz if rig else None)
    if why:  # the firmware's own rule, before anything is sent (the hub's angle is checked below, with --rig)
        raise UsageError(why)
    codec = Codec()
    for sig, v in experiment_values(codec, spec).items():
        codec.check_range(EXPERIMENT_MESSAGE, sig, v)
    with open_bus(a) as bus, Operator(bus, codec) as op:
        if rig is not None:  # the firmware's rule with the rig file's limits, around the hub angle it reports
            theta = float(op.status(a.timeout)["FwStatus"]["HubAngleFw"])
            why = spec.problem(rig.firmware.limits, theta, rig.run.rate_hz)
            if why:
                raise UsageError(why)
        latest = op.experiment(spec, a.timeout)
    st = status_fields(op.codec, latest)
    print(json.dumps(st) if a.json else "\n".join(f"{k:16s} {v}" for k, v in st.items()))
    return 0 if st.get("ConfigResult") == "ACCEPTED" else 1


def cmd_ctl(a) -> int:
    from hal.bus import open_bus
    from hal.codec import Codec

    from .ctl import Operator, check_gains, check_setpoint, status_fields
    from .rigfile import load_rig

    if a.action == "experiment":
        return cmd_ctl_experiment(a)
    if any(getattr(a, k) is not None for k in ("amplitude", "torque_envelope", "angle_envelope", "exp_duration", "f_low", "f_high")):
        raise UsageError("--amplitude, --torque-envelope, --angle-envelope, --duration, --f-low and --f-high go with `flexrig ctl experiment`")
    if isinstance(a.value, str):
        raise UsageError(f"{a.action}: {a.value!r} is an experiment's kind (`flexrig ctl experiment {a.value}`)")
    if a.action == "setpoint" and a.value is None:
        raise UsageError("setpoint needs a value in rad, e.g. `flexrig ctl setpoint 0.5`")
    if a.action != "setpoint" and a.value is not None:
        raise UsageError(f"{a.action} takes no value")
    if a.action == "gains" and (a.kp is None or a.kv is None or not a.kf):
        raise UsageError("gains needs --kp, --kv and one --kf per channel, e.g. `flexrig ctl gains --kp 14.58 --kv 5.83 --kf 500`")
    if a.action != "gains" and (a.kp is not None or a.kv is not None or a.kf):
        raise UsageError("--kp, --kv and --kf go with `flexrig ctl gains`")
    # Refused here, before anything is sent, by the firmware's own rules and the DBC's ranges (the
    # firmware checks again what it receives); the rig file, when given, adds its joint limits and channels.
    rig = load_rig(a.rig) if a.rig else None
    codec = Codec()
    if a.action == "gains":
        check_gains(codec, a.kp, a.kv, a.kf, rig.firmware.gains.channels if rig else None)
    if a.action == "setpoint":
        check_setpoint(codec, a.value, rig.firmware.limits if rig else None)
    with open_bus(a) as bus, Operator(bus, codec) as op:
        if a.action == "estop":
            latest = op.estop(a.timeout)
        elif a.action == "status":
            latest = op.status(a.timeout)
        elif a.action == "gains":
            latest = op.gains(a.kp, a.kv, a.kf, a.timeout)
        elif a.action == "zero":
            latest = op.zero(a.timeout)
        else:
            latest = op.request(a.action, a.value or 0.0, a.timeout)
    st = status_fields(op.codec, latest)
    print(json.dumps(st) if a.json else "\n".join(f"{k:16s} {v}" for k, v in st.items()))
    if a.action in ("arm", "disarm", "reset", "setpoint", "gains", "zero") and st.get("ConfigResult") != "ACCEPTED":
        return 1
    if a.action == "zero" and st.get("ZeroState") != "ZEROED":
        return 1  # the tare was refused: ZeroState says why
    return 0


def cmd_sweep(a) -> int:
    import time as _t

    from .outputs import output_dir, writing
    from .sweep import AXES, build_cases, check_durations, check_format, dask_client, plot, rig_case, run_cases, write_table

    rig = None
    if a.rig is not None:
        from .rigfile import load_rig

        rig = load_rig(a.rig)
    a.model = a.model or (rig.model.kind if rig else "amm")
    a.modes = a.modes if a.modes is not None else (rig.model.modes if rig else 4)
    check_model(a.model, a.modes, None)
    specs = {k: getattr(a, k) for k in AXES if getattr(a, k, None) is not None}
    cases, rows = build_cases(specs, a.random, a.seed, base=rig_case(rig) if rig else None)
    check_durations(cases, a.duration)
    check_format(a.format)
    out = output_dir(a.out, "--out")
    client = dask_client(a.dask) if a.dask is not None else None  # connects now: an unreachable scheduler fails before any work
    try:
        t0 = _t.perf_counter()
        results = run_cases(cases, a.duration, a.model, a.modes, a.workers, client=client, progress=None if a.json else progress_bar())
        wall = _t.perf_counter() - t0
    finally:
        if client is not None:
            client.close()
    table = out / f"sweep.{a.format}"
    with writing(out, "the sweep's table and plot"):
        write_table(table, rows, results)
        plot(out / "sweep.png", rows, results, random=a.random is not None)
    ticks = sum(int(round(a.duration * c.rate_hz)) for c in cases)
    summ = {"cases": len(cases), "wall_s": round(wall, 3), "case_ticks_per_s": ticks / wall, "table": str(table)}
    print(json.dumps(summ) if a.json else "\n".join(f"{k:18s} {v}" for k, v in summ.items()))
    return 0


def cmd_identify(a) -> int:
    """`flexrig identify LOG [--rig RIG] --out DIR`: the plant from a log of the firmware's experiments."""
    import time as _t

    from .identify import identified_toml, identify, write_report
    from .outputs import output_dir, writing
    from .rigfile import load_rig

    rig = load_rig(a.rig)
    log = Path(a.log)
    out = output_dir(a.out, "--out")
    t0 = _t.perf_counter()
    idf = identify(log, rig)
    wall = _t.perf_counter() - t0
    with writing(out, "identified.toml and the report"):
        (out / "identified.toml").write_text(identified_toml(idf, rig, log))
        write_report(out, idf, rig, log, wall)
    fit = idf.fit
    if not fit.explains:
        print(f"flexrig identify: warning: the fit leaves residuals {math.sqrt(fit.chi2):.2g} times the sensors' noise: the model does not "
              "explain the log and the uncertainties are not to be trusted (report.md)", file=sys.stderr)
    summ = {"experiments": [r.kind for r in idf.recs], "modes_hz": [round(float(f), 5) for f in idf.modes.f_hz], "chi2": round(fit.chi2, 3),
            **{p.key: {"value": float(f"{v:.6g}"), "uncertainty": float(f"{3 * s:.3g}")} for p, v, s in zip(fit.params, fit.values, fit.std)},
            "wall_s": round(wall, 3), "rig_file": str(out / "identified.toml"), "report": str(out / "report.md")}
    print(json.dumps(summ) if a.json else "\n".join(f"{k:38s} {v}" for k, v in summ.items()))
    return 0 if fit.explains else 1  # (the outputs are written: the report shows what did not fit)


def cmd_tune(a) -> int:
    """`flexrig tune --rig RIG --out DIR [--dask ADDRESS]`: kp, kv, kf for the rig file's plant."""
    import shlex

    from .outputs import output_dir, writing
    from .rigfile import load_rig
    from .sweep import dask_client, run_cases
    from .tune import Limits, check_on_firmware, fragment, tune, write_report

    rig = load_rig(a.rig)
    if rig.firmware.limits.torque_limit_nm is None:
        raise UsageError(f"{rig.source}: tune needs torque_limit_nm in [firmware] (the peak torque is held against it)")
    if not rig.firmware.gains.channels:
        raise UsageError(f"{rig.source}: tune chooses each channel's kf: the rig file's [firmware] has no channels")
    for name, v, lo, hi in (("--max-overshoot", a.max_overshoot, 0.0, 100.0), ("--torque-fraction", a.torque_fraction, 0.0, 1.0),
                            ("--min-margin", a.min_margin, 0.0, 1.0), ("--spread", a.spread, 0.0, 0.5)):
        if not (math.isfinite(v) and lo <= v <= hi and (v > 0 or name in ("--spread", "--max-overshoot"))):
            raise UsageError(f"{name} must be in ({lo:g}, {hi:g}], got {v!r}" if name not in ("--spread", "--max-overshoot") else
                             f"{name} must be in [{lo:g}, {hi:g}], got {v!r}")
    lim = Limits(a.max_overshoot, a.torque_fraction, a.min_margin, a.spread)
    out = output_dir(a.out, "--out")
    client = dask_client(a.dask) if a.dask is not None else None
    try:
        res = tune(rig, lim, lambda cases: run_cases(cases, lim.duration_s, rig.model.kind, rig.model.modes, a.workers, client=client))
    finally:
        if client is not None:
            client.close()
    res.firmware_margin, tr = check_on_firmware(rig, res.chosen)
    if res.chosen.feasible and not res.firmware_margin >= lim.min_margin:  # (the screen bounds base-strain channels only)
        res.chosen.feasible, res.chosen.why = False, f"the firmware's DtMargin {res.firmware_margin:.3f} is below --min-margin"
    res.responses = {f"chosen (kp {res.chosen.kp:.3g}, kv {res.chosen.kv:.3g}, kf {', '.join(f'{k:.3g}' for k in res.chosen.kf)})": tr,
                     "rig file's gains": check_on_firmware(rig, res.own)[1]}
    argv = "flexrig tune " + " ".join(shlex.quote(x) for x in (a.argv or []))
    with writing(out, "the gains and the report"):
        (out / "gains.toml").write_text(fragment(rig, res.chosen))
        write_report(out, rig, res, lim, argv)
    ch, own = res.chosen, res.own

    def settle(c) -> float | None:  # the measured (worst-case) tip settling, feasible or not; None where it never settles
        v = (c.worst if c.worst is not None else c.nominal).get("tip_settle_s", math.nan)
        return round(v, 4) if math.isfinite(v) else None

    summ = {"kp": round(ch.kp, 5), "kv": round(ch.kv, 5), "kf": [round(k, 4) for k in ch.kf], "feasible": ch.feasible,
            "tip_settle_s": settle(ch), "rig_file_tip_settle_s": settle(own), "rig_file_feasible": own.feasible,
            **({"rig_file_why": own.why} if not own.feasible else {}),
            "improvement_pct": round((own.objective - ch.objective) / own.objective * 100, 2) if math.isfinite(own.objective) and ch.feasible else None,
            "plants": len(res.plants), "cases": res.cases, "sweep_s": round(res.sweep_s, 3), "firmware_dt_margin": round(res.firmware_margin, 4),
            "fragment": str(out / "gains.toml"), "report": str(out / "report.md")}
    print(json.dumps(summ) if a.json else "\n".join(f"{k:22s} {v}" for k, v in summ.items()))
    return 0 if ch.feasible else 1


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


def add_log_split_options(p) -> None:
    p.add_argument("--log-max-mb", type=positive_float, metavar="MB", help="split the CAN log into files of this size (python-can's rotating logger)")
    p.add_argument("--log-split-s", type=positive_float, metavar="S", help="split the CAN log every S seconds of bus time")


def add_node_parser(sub, name: str, help_: str, realtime_help: str, duration_help: str) -> Parser:
    """The options `flexrig rig` and `flexrig firmware` share: rig file, timing, log, bus."""
    from hal.bus import add_bus_arguments
    from hal.drivers import PROFILES

    p = sub.add_parser(name, help=help_)
    p.add_argument("--rig", help="rig file (TOML)")
    p.add_argument("--realtime", action="store_true", help=realtime_help)
    p.add_argument("--duration", type=positive_float, help=duration_help)
    p.add_argument("--log", help="log file (.log candump, .blf, .asc, ...)")
    add_log_split_options(p)
    p.add_argument("--driver", choices=sorted(PROFILES), help="motor driver protocol (default: the rig file's, else flexrig)")
    p.add_argument("--node-id", type=integer, help="the driver's CAN node ID (odrive 0-62, cia402 1-127; default 3)")
    add_bus_arguments(p)
    return p


def build_parser() -> Parser:
    from hal.bus import add_bus_arguments
    from hal.drivers import PROFILES
    from rig.injection import KINDS

    p = Parser(prog="flexrig", description="Strain-feedback control of a flexible arm: plant, firmware, CAN rig.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=Parser)

    m = sub.add_parser("modes", help="natural frequencies of the hub-beam system")
    add_plant_options(m)
    m.add_argument("--json", action="store_true")
    m.set_defaults(func=cmd_modes)

    pa = sub.add_parser("paper", help="reproduce the paper's simulation study (Figs. 2-8)")
    pa.add_argument("--out", default="paper-out", help="output folder (default ./paper-out)")
    pa.add_argument("--hub", metavar="RIGFILE", help="instead: the five cases on the rig file's real hub ([hub]), effect by effect")
    pa.add_argument("--workers", type=count(1, 64), default=2, help="processes (default 2)")
    pa.set_defaults(func=cmd_paper)

    s = sub.add_parser("sim", help="the rig and the firmware over CAN in one process (lockstep), or --direct")
    s.add_argument("--direct", action="store_true", help="in-process, no bus (the fast path for studies)")
    s.add_argument("--engine", choices=("auto", "firmware", "compiled", "c"), default="auto",
                   help="with --direct: the firmware object, or the compiled loop (numba; the same trajectory, "
                        "falls back to the firmware object if a tick leaves the healthy path); auto: compiled "
                        f"from {COMPILED_MIN_TICKS} ticks ({HUB_COMPILED_MIN_TICKS} with dry friction, cogging or backlash in [hub]) "
                        "when numba is installed. On the CAN rig: c runs the C firmware "
                        "(firmware_c/, built with the system C compiler at first use)")
    s.add_argument("--rig", help="rig file (TOML); default: the paper's kf = 500 case")
    s.add_argument("--out", help="output folder (default: a fresh sim-out-* folder here)")
    s.add_argument("--kp", type=number, help="N m/rad (default 14.58)")
    s.add_argument("--kv", type=number, help="N m s/rad (default 5.83)")
    s.add_argument("--kf", type=number, help="base-strain gain, N m^3/rad (default 500)")
    s.add_argument("--x-s", type=number, help="strain gauge location in m (default 0)")
    s.add_argument("--feedback", type=channel_spec, action="append", help="feedback channel KIND:X:KF (repeatable; replaces --kf)")
    s.add_argument("--theta-f", type=number, help="setpoint in rad (default 0.5)")
    s.add_argument("--rate", type=number, help="loop rate in Hz (default 1000)")
    s.add_argument("--duration", type=positive_float, help="simulated seconds (default 10)")
    s.add_argument("--torque-limit", type=number, help="N m (default 10)")
    s.add_argument("--accumulation", choices=["increment", "rectangular"])
    s.add_argument("--driver", choices=sorted(PROFILES), help="motor driver protocol of the simulated rig (default flexrig)")
    s.add_argument("--node-id", type=integer, help="the driver's CAN node ID (odrive 0-62, cia402 1-127; default 3)")
    s.add_argument("--json", action="store_true", help="print the summary as JSON")
    s.add_argument("--experiment", action="append", default=[], metavar="KIND[:K=V,...]",
                   help="run identification experiments instead of regulating (repeatable; KIND step, chirp, release or all; "
                        "K amplitude, torque, angle, duration, f_low, f_high); the log is what `flexrig identify` reads")
    add_log_split_options(s)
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
    f.add_argument("--torque-cap", type=number, metavar="NM", help="a lower torque limit for a first run (N m, hub side)")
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
    w.add_argument("--random", type=integer, help="draw this many random cases from the LO:HI ranges")
    w.add_argument("--seed", type=count(0, 2**31), default=0)
    w.add_argument("--duration", type=positive_float, default=10.0, help="simulated seconds per case")
    w.add_argument("--rig", help="rig file: the base case (plant, gains, channels, setpoint, rate, torque limit, model and its [hub]: "
                   "any hub effect on runs the cases on the firmware object); default: the paper's kf = 500 case")
    w.add_argument("--model", choices=["amm", "fem"], help="default amm (the rig file's with --rig)")
    w.add_argument("--modes", type=integer, help="assumed modes (default 4; the rig file's with --rig)")
    w.add_argument("--workers", type=count(1, 256), default=2, help="local processes (default 2)")
    w.add_argument("--dask", metavar="ADDRESS", help="send chunks to this Dask scheduler, e.g. tcp://127.0.0.1:8786")
    w.add_argument("--format", choices=["csv", "parquet"], default="csv")
    w.add_argument("--out", default="sweep-out", help="output folder (default ./sweep-out)")
    w.add_argument("--json", action="store_true")
    w.set_defaults(func=cmd_sweep)

    idp = sub.add_parser("identify", help="the plant (EI, rho, tip mass, hub inertia, damping, gauge gains) from a log of the firmware's experiments")
    idp.add_argument("log", help="a CAN log python-can reads (.log candump, .blf, .asc) of `flexrig ctl experiment` runs")
    idp.add_argument("--rig", help="the rig file: geometry, sensors and the starting values (default: the paper's)")
    idp.add_argument("--out", default="identify-out", help="output folder (default ./identify-out)")
    idp.add_argument("--json", action="store_true")
    idp.set_defaults(func=cmd_identify)

    tp = sub.add_parser("tune", help="kp, kv and each channel's kf for the rig file's plant (compiled sweep kernel, --dask for a cluster)")
    tp.add_argument("--rig", help="rig file (default: the paper's plant and gains)")
    tp.add_argument("--out", default="tune-out", help="output folder (default ./tune-out)")
    tp.add_argument("--max-overshoot", type=number, default=5.0, metavar="PCT", help="tip overshoot limit in %% (default 5)")
    tp.add_argument("--torque-fraction", type=number, default=0.95, metavar="F", help="peak torque at most F x torque_limit_nm (default 0.95)")
    tp.add_argument("--min-margin", type=number, default=0.5, metavar="M", help="sampled-data margin at the loop rate (default 0.5)")
    tp.add_argument("--spread", type=number, default=0.0, metavar="REL",
                    help="relative +- for plant values the rig file states no uncertainty for ([identification]; default 0)")
    tp.add_argument("--workers", type=count(1, 256), default=2, help="local processes (default 2)")
    tp.add_argument("--dask", metavar="ADDRESS", help="run the candidates on this Dask scheduler, e.g. tcp://127.0.0.1:8786")
    tp.add_argument("--json", action="store_true")
    tp.set_defaults(func=cmd_tune)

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

    c = sub.add_parser("ctl", help="operator host: arm, disarm, setpoint X, estop, reset, status, gains, zero, experiment KIND")
    c.add_argument("action", choices=["arm", "disarm", "setpoint", "estop", "reset", "status", "gains", "zero", "experiment"])
    c.add_argument("value", nargs="?", type=setpoint_or_kind, help="setpoint in rad; experiment: step, chirp or release")
    c.add_argument("--amplitude", type=number, help="experiment: step in rad, chirp/release torque in N m")
    c.add_argument("--torque-envelope", type=number, metavar="NM", help="experiment: stop beyond this torque (<= torque_limit_nm)")
    c.add_argument("--angle-envelope", type=number, metavar="RAD", help="experiment: stop beyond this angle from the start")
    c.add_argument("--duration", dest="exp_duration", type=number, metavar="S", help="experiment: seconds")
    c.add_argument("--f-low", type=number, metavar="HZ", help="chirp: start frequency")
    c.add_argument("--f-high", type=number, metavar="HZ", help="chirp: end frequency; release: the doublet's bandwidth")
    c.add_argument("--kp", type=number, help="gains: N m/rad")
    c.add_argument("--kv", type=number, help="gains: N m s/rad")
    c.add_argument("--kf", type=number, action="append", help="gains: one per channel, in channel order (IDLE only)")
    c.add_argument("--timeout", type=positive_float, default=3.0, help="seconds to wait for the firmware")
    c.add_argument("--rig", help="rig file (TOML): check setpoints against its joint limits and gains against its channels before sending")
    c.add_argument("--json", action="store_true")
    add_bus_arguments(c)
    c.set_defaults(func=cmd_ctl)
    return p


_signalled: list[int] = []
_partial_line = [False]  # a progress bar is mid-line on stderr: a message starts on a fresh one


def progress_bar():
    """simrun's progress bar, remembering whether it has left a line open."""
    from .simrun import progress_bar as bar

    show = bar()

    def update(frac: float) -> None:
        show(frac)
        _partial_line[0] = frac < 1.0

    return update


def _interrupt(signum, frame) -> None:
    """SIGINT/SIGTERM: unwind (every `finally` closes its files, buses and worker pools); a
    repeat while unwinding is ignored, so the cleanup finishes."""
    if _signalled:
        return
    _signalled.append(signum)
    raise Interrupted(signum)


def main(argv: list[str] | None = None) -> int:
    """Exit codes: 0 done, 1 refused (ctl: the firmware rejected the request; firmware --dry-run:
    not ready to arm), 2 bad input, 3 no answer (ctl), 130 SIGINT, 143 SIGTERM."""
    try:
        previous = {sig: signal.signal(sig, _interrupt) for sig in (signal.SIGINT, signal.SIGTERM)}
    except ValueError:  # called from another thread than the main one: signals stay the caller's
        previous = {}
    _signalled.clear()
    _partial_line[0] = False
    prog = "flexrig"
    from firmware_model.errors import FlexrigError  # (the project's one exception tree: one sentence each)

    try:
        import logging

        # python-can reports optional-backend import problems as warnings; our own error line says it.
        logging.getLogger("can").setLevel(logging.ERROR)
        a = build_parser().parse_args(argv)
        a.argv = list(argv if argv is not None else sys.argv[1:])[1:]
        prog = f"flexrig {a.command}"
        with command_outputs():
            return a.func(a)
    except KeyboardInterrupt as e:
        stop = e if isinstance(e, Interrupted) else Interrupted(signal.SIGINT)
        print(("\n" if _partial_line[0] else "") + f"{prog}: interrupted by {signal.Signals(stop.signum).name}", file=sys.stderr)
        return stop.exit_code
    except FlexrigError as e:
        print(("\n" if _partial_line[0] else "") + f"{prog}: error: {e}", file=sys.stderr)
        return e.exit_code
    except MemoryError:
        print(f"{prog}: error: not enough memory for this run (a shorter duration, a lower rate or fewer cases needs less)", file=sys.stderr)
        return EXIT_USAGE
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
