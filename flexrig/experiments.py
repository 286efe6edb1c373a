"""Identification experiments on the virtual rig (`flexrig sim --experiment ...`): the rig, the
firmware and the operator in lockstep on one bus, as `flexrig sim` runs them, but the operator
sends ExperimentRequest frames instead of an ARM, one after the other (each once the firmware is
back in IDLE and a gap has passed), and the run ends after the last.  Every frame is logged, so
the log is what `flexrig identify` reads, as it would read a real rig's.

The standard plan (`--experiment all`) runs the three experiments with defaults scaled to the rig
(DEFAULTS): a step, a chirp across the beam's first modes, a release."""
from __future__ import annotations

import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

from firmware_model import CommandResult, State
from firmware_model.experiment import KINDS, ExperimentSpec
from hal.bus import Port, open_logger
from hal.firmware_io import EXPERIMENT_MESSAGE, experiment_values
from hal.lockstep_bus import LockstepBus

from .errors import UsageError
from .rigfile import Rig
from .simrun import Lockstep, SendOnlyPort, close_run, make_firmware, make_rig, rig_node

# kind -> the request's values (amplitude: rad for a step, N m otherwise).  The envelopes are the
# experiment's own bounds, inside the rig's limits (the firmware refuses wider ones).
DEFAULTS: dict[str, dict[str, float]] = {
    "step": dict(amplitude=0.2, torque_envelope_nm=5.0, angle_envelope_rad=0.5, duration_s=4.0, f_low_hz=0.0, f_high_hz=0.0),
    "chirp": dict(amplitude=0.6, torque_envelope_nm=5.0, angle_envelope_rad=0.5, duration_s=10.0, f_low_hz=0.5, f_high_hz=45.0),
    "release": dict(amplitude=2.0, torque_envelope_nm=2.5, angle_envelope_rad=0.5, duration_s=6.0, f_low_hz=0.0, f_high_hz=20.0),
}
GAP_S = 0.5  # IDLE between experiments (the arm at rest again before the next tare)
REST_WAIT_S = 5.0  # after the gap, the operator waits at most this long for the hub to be still (half the tare's limit)
KEYS = {"amplitude": "amplitude", "torque": "torque_envelope_nm", "angle": "angle_envelope_rad", "duration": "duration_s",
        "f_low": "f_low_hz", "f_high": "f_high_hz"}


def parse_experiment(text: str) -> list[ExperimentSpec]:
    """KIND[:key=value,...] (keys: amplitude, torque, angle, duration, f_low, f_high), or 'all'."""
    kind, _, rest = text.partition(":")
    if kind == "all":
        if rest:
            raise UsageError("--experiment all takes no values (give each experiment with its own --experiment)")
        return [ExperimentSpec(k, **DEFAULTS[k]) for k in KINDS]
    if kind not in KINDS:
        raise UsageError(f"--experiment {text!r}: the kind must be one of {', '.join(KINDS)} or all")
    values = dict(DEFAULTS[kind])
    seen = set()
    for item in filter(None, rest.split(",")):
        key, eq, v = item.partition("=")
        if not eq or key not in KEYS:
            raise UsageError(f"--experiment {text!r}: {item!r} is not KEY=VALUE with KEY one of {', '.join(KEYS)}")
        if key in seen:
            raise UsageError(f"--experiment {text!r}: {key} is given twice")
        if kind == "step" and key in ("f_low", "f_high"):
            raise UsageError(f"--experiment {text!r}: {key} goes with chirp and release, not with step")
        seen.add(key)
        try:
            values[KEYS[key]] = float(v)
        except ValueError:
            raise UsageError(f"--experiment {text!r}: {key} is not a number: {v!r}") from None
    return [ExperimentSpec(kind, **values)]


@dataclass
class ExperimentRun:
    log: Path | None
    experiments: list[dict] = field(default_factory=list)  # per request: kind, times, result, outcome
    wall_s: float = 0.0
    final_state: str = ""


def check_requests(rig: Rig, specs: list[ExperimentSpec]) -> None:
    """What an operator host refuses before sending: a value the frame cannot carry, then the
    firmware's own rule (the hub's angle is the firmware's to check)."""
    codec = rig.codec()
    for s in specs:
        for sig, v in experiment_values(codec, s).items():
            codec.check_range(EXPERIMENT_MESSAGE, sig, v)
        why = s.request_problem(rig.firmware.limits, rig.run.rate_hz)
        if why:
            raise UsageError(f"--experiment: {why}")


def run_experiments(rig: Rig, specs: list[ExperimentSpec], log_path: Path | None, gap_s: float = GAP_S,
                    bus_factory=None, engine: str = "python") -> ExperimentRun:
    """Run specs one after the other on the virtual rig; every frame into log_path."""
    codec_fw, codec_rig, codec_op = rig.codec(), rig.codec(), rig.codec()
    for s in specs:  # a value the frame cannot carry is refused before the run (hal.codec.SignalRangeError)
        for sig, v in experiment_values(codec_op, s).items():
            codec_op.check_range(EXPERIMENT_MESSAGE, sig, v)
    channel = f"flexrig-{uuid.uuid4().hex[:8]}"
    factory = bus_factory or (lambda: LockstepBus(channel=channel))
    logger = open_logger(str(log_path)) if log_path else None
    buses = [factory() for _ in range(2)]
    ports = {
        "firmware": Port(buses[0], codec_fw, codec_fw.messages_for("FIRMWARE"), logger, channel_name="can0", log_received=False),
        "rig": Port(buses[1], codec_rig, codec_rig.messages_for(rig_node(rig)), logger, channel_name="can0", log_received=False),
        "operator": SendOnlyPort(factory, codec_op, logger),
    }
    out = ExperimentRun(log_path)
    rate = rig.run.rate_hz
    try:
        node = make_rig(ports["rig"], rig)
        fw, hw = make_firmware(ports["firmware"], rig, engine, serve=lambda: node.advance_to(node.t))
        fw.record = False
        lockstep = Lockstep(node, fw, hw, rate, keep=1000)
        period = lockstep.period
        fw.boot()
        # each experiment: the gap, the tare, its duration, the driver's ready time at most
        budget = sum(gap_s + REST_WAIT_S + rig.firmware.zero_window_s + rig.firmware.driver_ready_timeout_s + s.duration_s for s in specs) + gap_s
        cap = int(round(budget * rate)) + 1
        queue = list(specs)
        next_at, current, was_live = gap_s, None, False
        t0 = time.perf_counter()
        for k in range(cap):
            now = k * period
            still = abs(node.plant.thetadot) < 0.5 * rig.firmware.zero_max_velocity_rad_s or now + 1e-12 >= next_at + REST_WAIT_S
            if current is None and queue and fw.state is State.IDLE and now + 1e-12 >= next_at and still:
                spec = queue.pop(0)
                ports["operator"].send(EXPERIMENT_MESSAGE, experiment_values(codec_op, spec), now)
                current = {"kind": spec.kind, "spec": {f: getattr(spec, f) for f in KEYS.values()}, "requested_s": round(now, 6)}
                out.experiments.append(current)
                was_live = False
            lockstep.tick()
            if current is not None:
                if "result" not in current and fw.last_result is not None and k * period >= current["requested_s"]:
                    current["result"] = CommandResult(fw.last_result).name
                    if fw.last_result is not CommandResult.ACCEPTED:
                        current["outcome"] = fw.refusal
                        current, next_at = None, now + gap_s
                        continue
                live = fw.state in (State.ARMED, State.RUNNING)
                if live and fw.running_since is not None and "started_s" not in current:
                    current["started_s"] = round(fw.running_since, 6)
                if was_live and not live:
                    current["ended_s"] = round(now, 6)
                    current["outcome"] = fw.experiment_outcome or fw.refusal or fw.state.name
                    current, next_at = None, now + gap_s
                was_live = was_live or live
            elif not queue and now + 1e-12 >= next_at:
                break
        lockstep.rig.tick()
        node.finish()
        out.wall_s = time.perf_counter() - t0
        out.final_state = fw.state.name
    finally:
        close_run(ports, buses, logger)
    return out
