"""`flexrig` console script.  Bad input: one line on stderr, exit code 2; never a traceback."""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from firmware_model import Channel, ConfigError, FirmwareConfig, Gains, Limits
from sim_plant import BeamParams, ParameterError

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


def add_plant_options(p: argparse.ArgumentParser) -> None:
    d = BeamParams()
    g = p.add_argument_group("plant (defaults: the paper's Section IV)")
    g.add_argument("--model", choices=["amm", "fem"], default="amm", help="assumed modes or finite elements")
    g.add_argument("--modes", type=count(1, 30), default=4, help="assumed modes (default 4)")
    g.add_argument("--elements", type=count(1, 400), default=None, help="finite elements (default max(2*modes, 8))")
    g.add_argument("--length", type=finite_float, default=d.length_m, help="L in m")
    g.add_argument("--EI", type=finite_float, default=d.flexural_rigidity_nm2, help="EI in N m^2")
    g.add_argument("--rho", type=finite_float, default=d.linear_density_kg_per_m, help="rho in kg/m")
    g.add_argument("--hub-inertia", type=finite_float, default=d.hub_inertia_kgm2, help="I_h in kg m^2")
    g.add_argument("--tip-mass", type=finite_float, default=d.tip_mass_kg, help="M_t in kg")
    g.add_argument("--damping", type=finite_float, default=d.damping_ratio, help="modal damping ratio")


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


# ---- sim -----------------------------------------------------------------------------------
def firmware_config_from_args(a) -> FirmwareConfig:
    channels = tuple(a.channel) if a.channel else ((Channel("strain", a.x_s, a.kf),) if a.kf > 0 else ())
    gains = Gains(a.kp, a.kv, channels)
    return FirmwareConfig(rate_hz=a.rate, gains=gains, limits=Limits(torque_limit_nm=a.torque_limit),
                          theta_f_rad=a.theta_f, accumulation=a.accumulation)


def cmd_sim(a) -> int:
    from sim_plant.direct import run_direct
    from sim_plant.trajectory import metrics

    if not a.direct:
        raise UsageError("the CAN rig is not available yet; run with --direct")
    model = plant_from_args(a)
    cfg = firmware_config_from_args(a)
    for c in cfg.gains.channels:
        model.output(c.kind, c.location_m)  # validates the location against the beam
    run = run_direct(model, cfg, a.duration)
    summary = metrics(run.trajectory)
    summary.update(ticks=run.loop.stats.ticks, rate_hz=cfg.rate_hz, overruns=run.loop.stats.overruns,
                   final_state=run.firmware.state.name)
    if a.json:
        print(json.dumps(summary))
    else:
        for k, v in summary.items():
            print(f"{k:24s} {v}")
    return 0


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

    s = sub.add_parser("sim", help="run the firmware against the simulated plant")
    s.add_argument("--direct", action="store_true", help="in-process, no bus (the fast path)")
    s.add_argument("--kp", type=finite_float, default=14.58, help="N m/rad")
    s.add_argument("--kv", type=finite_float, default=5.83, help="N m s/rad")
    s.add_argument("--kf", type=finite_float, default=500.0, help="base-strain gain, N m^3/rad")
    s.add_argument("--x-s", type=finite_float, default=0.0, help="strain gauge location in m")
    s.add_argument("--channel", type=channel_spec, action="append", help="KIND:X:KF (repeatable; replaces --kf)")
    s.add_argument("--theta-f", type=finite_float, default=0.5, help="setpoint in rad")
    s.add_argument("--rate", type=finite_float, default=1000.0, help="loop rate in Hz")
    s.add_argument("--duration", type=positive_float, default=10.0, help="simulated seconds")
    s.add_argument("--torque-limit", type=finite_float, default=10.0, help="N m")
    s.add_argument("--accumulation", choices=["increment", "rectangular"], default="increment")
    s.add_argument("--json", action="store_true", help="print the summary as JSON")
    add_plant_options(s)
    s.set_defaults(func=cmd_sim)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    a = parser.parse_args(argv)
    try:
        return a.func(a)
    except (UsageError, ConfigError, ParameterError) as e:
        print(f"flexrig {a.command}: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"flexrig {a.command}: interrupted", file=sys.stderr)
        return 130
