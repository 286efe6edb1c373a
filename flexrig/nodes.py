"""The rig and the firmware as separate processes on any python-can bus, lockstep or real time:
each a firmware_model.Loop over its node (the Firmware with its FirmwareBus; the RigNode).

Lockstep across processes (a simulated clock in each): the rig's read waits for the firmware's
torque command and its update steps the plant one period, then it publishes its sensor frames;
the firmware's read waits until the sensor frames of the tick have arrived (or a wall-clock
timeout, when the inputs go stale).  Real time: both loops run on the wall clock.  The clocks only
keep time; the waiting is the nodes' reading."""
from __future__ import annotations

import json
import math
import signal
import sys
import time
from pathlib import Path

import can

from firmware_model import Fault, Loop, RealTimeClock, SimulatedClock, State
from firmware_model.telemetry import TelemetryStream
from hal.bus import Port, flush_logger, open_logger
from sim_plant.metrics import KEYS
from sim_plant.observers import RegulationObserver

from .outputs import writing
from .realtime import describe_privileges
from .realtime import freeze_heap, realtime_privileges
from .rigfile import Rig
from .simrun import frame_counts, peak_rss_mb, make_firmware, make_rig, rig_node


class Stop:
    """SIGINT/SIGTERM set a flag; the loops check it between ticks and shut down safely.  The
    first signal is kept (`signame`): the command line reports it and ends with 130 / 143."""

    def __init__(self):
        self.flag = False
        self.signame: str | None = None
        self._previous = {sig: signal.signal(sig, self._set) for sig in (signal.SIGINT, signal.SIGTERM)}

    def _set(self, signum, _frame):
        self.flag = True
        self.signame = self.signame or signal.Signals(signum).name

    def restore(self) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


def _port(bus: can.BusABC, rig: Rig, node: str, log: str | None, threaded: bool, also: tuple[str, ...] = (),
          log_split: tuple[int, float] = (0, 0.0)) -> Port:
    codec = rig.codec()
    logger = open_logger(log, *log_split) if log else None
    return Port(bus, codec, codec.messages_for(node) | set(also), logger, threaded=threaded, channel_name=log_channel(bus), owns_logger=True)


def log_channel(bus: can.BusABC) -> str:
    """The channel column of a candump log: the bus's own name when it is one (vcan0), else can0."""
    ch = getattr(bus, "channel", None)
    return ch if isinstance(ch, str) and ch.isidentifier() else "can0"


def run_firmware_process(rig: Rig, bus: can.BusABC, realtime: bool, duration_s: float | None, log: str | None,
                         telemetry: str | None, pace_timeout_s: float = 0.5, log_split: tuple[int, float] = (0, 0.0), engine: str = "python") -> dict:
    return _maybe_privileged("firmware", realtime, _firmware_process, rig, bus, realtime, duration_s, log, telemetry, pace_timeout_s, log_split, engine)


def _maybe_privileged(who: str, realtime: bool, run, *args):
    """run(*args), under the real-time privileges when realtime (taken before the process makes
    its port, so the port's Notifier thread inherits the policy), saying on stderr what it got."""
    if not realtime:
        return run(*args)
    with realtime_privileges() as got:
        print(f"flexrig {who}: real-time: {describe_privileges(got)}", file=sys.stderr, flush=True)
        return run(*args)


def _firmware_process(rig: Rig, bus: can.BusABC, realtime: bool, duration_s: float | None, log: str | None,
                      telemetry: str | None, pace_timeout_s: float, log_split: tuple[int, float], engine: str = "python") -> dict:
    port = _port(bus, rig, "FIRMWARE", log, realtime, log_split=log_split)
    fw, hw = make_firmware(port, rig, engine)
    fw.record = False  # a process may run for hours: stream telemetry, keep nothing per tick
    clock = RealTimeClock() if realtime else SimulatedClock()
    hw.pace_timeout_s = None if realtime else pace_timeout_s  # lockstep: each read waits for the tick's sensor frames
    stream = TelemetryStream(telemetry, len(fw.gains.channels)) if telemetry else None
    flush_every = max(1, int(rig.run.rate_hz))
    loop = Loop(fw, hw, clock, rig.run.rate_hz, keep=10_000)

    refused = [""]
    told: set = set()
    latched = [fw.faults]
    zero = [fw.zeroing.state]

    def after_tick() -> None:
        if stream is not None:
            stream.write(fw.last_record, loop.stats.last())
        if loop.stats.ticks % flush_every == 0:
            flush_logger(port.logger)  # at least once a second of loop time
        if fw.faults != latched[0]:  # a driver fault in the driver's own words (the firmware has none for it)
            new, latched[0] = fw.faults & ~latched[0], fw.faults
            if new & Fault.DRIVER_FAULT:
                print(f"flexrig firmware: {fw.state.name}: DRIVER_FAULT: {hw.driver.problem(clock.now())}", file=sys.stderr, flush=True)
        if fw.refusal != refused[0]:  # say why an arm request was refused, once per new reason
            refused[0] = fw.refusal
            if fw.refusal:
                detail = hw.driver.problem(clock.now())
                print(f"flexrig firmware: arm refused: {fw.refusal}" + (f" ({detail})" if detail else ""), file=sys.stderr, flush=True)
        if fw.zeroing.state is not zero[0]:  # the tare's outcome, with its offsets or why it was refused
            zero[0] = z = fw.zeroing.state
            if z.name == "ZEROED":
                print(f"flexrig firmware: zeroed: offsets {', '.join(f'{o:.6g}' for o in fw.zeroing.offsets)} (f units)", file=sys.stderr, flush=True)
            elif z.name.startswith("REFUSED"):
                print(f"flexrig firmware: zeroing refused ({z.name}): {fw.zeroing.reason}", file=sys.stderr, flush=True)
        if len(fw.fault_reasons) != len(told):  # say why a fault latched, once per fault (until a reset clears them)
            told.intersection_update(fw.fault_reasons)
            for flag, why in fw.fault_reasons.items():
                if flag not in told:
                    told.add(flag)
                    print(f"flexrig firmware: {fw.state.name}: {flag.name}: {why}", file=sys.stderr, flush=True)

    loop.after_tick = after_tick
    stop = Stop()
    started: list[float] = []

    def done() -> bool:
        if fw.state is State.RUNNING and not started:
            started.append(clock.now())
        return stop.flag or (duration_s is not None and bool(started) and clock.now() - started[0] >= duration_s)

    fw.boot()
    if realtime:
        freeze_heap()  # again: the port, codec and firmware made since the privileges were taken
    try:
        loop.run(until=done)
    finally:
        hw.driver.safe_stop(port, clock.now() if not realtime else None)
        port.close()
        stop.restore()
        if stream is not None:
            stream.close()
    return {"final_state": fw.state.name, "faults": int(fw.faults), "fault_reasons": {f.name: w for f, w in fw.fault_reasons.items()},
            "ticks": loop.stats.ticks, "overruns": loop.stats.overruns,
            "theta_rad": th if math.isfinite(th := fw.status().theta_rad) else None, **frame_counts({"firmware": port}),
            "stopped_by": stop.signame, "peak_rss_mb": peak_rss_mb()}


def run_rig_process(rig: Rig, bus: can.BusABC, realtime: bool, duration_s: float | None, log: str | None,
                    summary_path: str | None, idle_exit_s: float = 10.0, injections: tuple = (), log_split: tuple[int, float] = (0, 0.0)) -> dict:
    """The virtual rig as a process.  Injected faults' times count from the drive's first enabling
    (as --duration does): the firmware may idle for any time before it is armed.  The summary's
    metrics are of the regulation to the setpoint in force (a `flexrig ctl setpoint` starts them
    afresh), from the drive's enabling; the rig does not see the firmware's accumulators, so
    lyapunov_max_increase is null.  With realtime it takes the same privileges as the firmware (it
    stands in for devices with their own timers)."""
    return _maybe_privileged("rig", realtime, _rig_process, rig, bus, realtime, duration_s, log, summary_path, idle_exit_s, injections, log_split)


def _rig_process(rig: Rig, bus: can.BusABC, realtime: bool, duration_s: float | None, log: str | None,
                 summary_path: str | None, idle_exit_s: float, injections: tuple, log_split: tuple[int, float]) -> dict:
    # the rig also hears the firmware's setpoint, to score the regulation against the one in force
    port = _port(bus, rig, rig_node(rig), log, realtime, also=("FwSetpoint",), log_split=log_split)
    # lockstep: one plant step per torque command (read waits for it in slices of 50 ms)
    node = make_rig(port, rig, injections, pace_s=None if realtime else 0.05, faults_from_enable=True)
    observer = RegulationObserver(node.model, rig.firmware.gains.kp_nm_per_rad, (), started=lambda: node.enabled_at,
                                  setpoint=lambda: node.setpoint if node.setpoint is not None else rig.firmware.theta_f_rad, dt=node.dt, capacity=2)
    node.observers.append(observer)
    clock = RealTimeClock() if realtime else SimulatedClock()
    loop = Loop(node, node, clock, rig.run.rate_hz, keep=1)
    flush_every = max(1, int(rig.run.rate_hz))
    stop = Stop()
    last_cmd_wall = [time.monotonic()]

    def after_tick() -> None:
        if node.commands_taken:
            last_cmd_wall[0] = time.monotonic()
        if loop.stats.ticks % flush_every == 0:
            flush_logger(port.logger)

    def finished() -> bool:
        if stop.flag or time.monotonic() - last_cmd_wall[0] > idle_exit_s:
            return True
        return duration_s is not None and node.enabled_at is not None and node.t - node.enabled_at >= duration_s

    loop.after_tick = after_tick
    try:
        if realtime:
            freeze_heap()
        loop.run(until=finished)
        node.finish()
    finally:
        port.close()
        stop.restore()
    out = observer.result() or {k: None for k in KEYS}
    out.update(steps=int(node.k), final_theta_rad=float(node.plant.theta), driver_status=int(node.driver.status))
    out.update(frame_counts({"rig": port}), stopped_by=stop.signame, peak_rss_mb=peak_rss_mb())
    if summary_path:
        with writing(summary_path, "the rig's summary"):
            Path(summary_path).write_text(json.dumps(out, indent=2) + "\n")
    return out


def dry_run(rig: Rig, bus: can.BusABC, listen_s: float, log: str | None = None) -> tuple[bool, dict]:
    """Bring-up check: listen for listen_s seconds and report, per message the firmware needs
    (the driver profile's feedback and each channel's device) and any other it hears, the count,
    measured rate against the DBC cycle time, age and the last decoded value in firmware units.
    Sends nothing but what the driver's read-only survey needs (a CiA 402 drive: SDO upload
    requests, which change nothing on it).  ok is False when a required message is missing,
    stale or too slow, or the survey says the driver could not arm."""
    port = _port(bus, rig, "FIRMWARE", log, threaded=False)
    try:
        _, hw = make_firmware(port, rig, start=False)
        drv = hw.driver
        survey, survey_ok = drv.survey(port)  # before listening: its answers are not the listening's
        requests = port.sent
        required = [n for n in drv.feedback if n in port.codec.by_name] + sorted({c.message for c in hw.channels})
        seen: dict[str, dict] = {}
        t0 = time.monotonic()
        while (now := time.monotonic()) - t0 < listen_s:
            port.wait(min(0.05, max(0.0, listen_s - (now - t0))))
            t = time.monotonic() - t0
            for name, values in port.poll(t):
                drv.ingest(name, values, t)
                d = seen.setdefault(name, {"count": 0, "first_s": t})
                d.update(count=d["count"] + 1, last_s=t, values=values)
        t_end = time.monotonic() - t0
        rows, ok = [], survey_ok
        wanted = drv.expected_cycles()  # e.g. an ODrive's encoder: every tick, not its factory 10 ms
        for name in required + sorted(set(seen) - set(required)):
            spec = port.codec.spec(name)
            cycle = wanted.get(name, spec.cycle_s)
            d = seen.get(name)
            row = {"message": name, "id": f"{spec.frame_id:#05x}", "required": name in required,
                   "expected_hz": round(1.0 / cycle, 3) if cycle else None}
            if d is None:
                row.update(status="MISSING", count=0)
            else:
                status, rate, age = feed_status(cycle, d["count"], d["first_s"], d["last_s"], t_end)
                row.update(status=status, count=d["count"], rate_hz=round(rate, 1) if rate else None, age_ms=round(age * 1e3, 1),
                           value=_describe(drv, name, d["values"]))
            if row["required"] and row["status"] != "OK":
                ok = False
            rows.append(row)
        rows += drv.feedback_rows(t_end, listen_s)  # (a profile's own frames outside the DBC: its own verdict in survey_ok)
        problem = drv.listen_problem(t_end) if hasattr(drv, "listen_problem") else drv.problem(t_end)
        sent = f"sent {requests} read-only SDO requests" if requests else "sent nothing"
        lines = [f"flexrig firmware --dry-run: listened {t_end:.1f} s as the firmware (driver {drv.name}"
                 + (f", node {rig.driver.node_id}" if drv.name != "flexrig" else "") + f"); {sent}"]
        lines += survey
        lines.append(f"{'message':24s} {'id':6s} {'status':8s} {'count':>6s} {'rate Hz':>9s} {'want Hz':>8s} {'age ms':>8s}  last value")
        for r in rows:
            lines.append(f"{r['message']:24s} {r['id']:6s} {r['status'] + ('' if r['required'] else '*'):8s} {r['count']:6d} "
                         f"{_num(r.get('rate_hz')):>9s} {_num(r['expected_hz']):>8s} {_num(r.get('age_ms')):>8s}  {r.get('value', '')}")
        lines.append("(* not needed by this rig's firmware)")
        if problem:
            lines.append(f"driver: {problem}")
        setup = drv.bring_up(t_end)
        if setup:
            lines.append("configure the drive (odrivetool), then declare the same in the rig file's [driver.odrive_config]:")
            lines += [f"  {line}" for line in setup]
        bad = [r["message"] for r in rows if r["required"] and r["status"] != "OK"]
        lines.append("ready to arm: " + ("yes" if ok and not problem else "no" + (f" ({', '.join(bad)} not OK)" if bad else "")))
        ok = ok and not problem
        return ok, {"ok": ok, "listened_s": round(t_end, 3), "driver": drv.name, "driver_problem": problem, "messages": rows, "configure": setup,
                    "survey": survey, "frames_sent": port.sent, "text": "\n".join(lines)}
    finally:
        port.close()


def feed_status(cycle_s: float | None, count: int, first_s: float, last_s: float, now_s: float) -> tuple[str, float | None, float]:
    """(status, measured rate in Hz, age in s) of a message heard `count` times between first_s
    and last_s: STALE when its last frame is older than 3 cycles (50 ms at least), SLOW below
    half its DBC rate, else OK.  Event messages (no cycle) are OK whenever heard."""
    span = last_s - first_s
    rate = (count - 1) / span if count > 1 and span > 0 else None
    age = now_s - last_s
    if cycle_s is None:
        return "OK", rate, age
    if age > max(3 * cycle_s, 0.05):
        return "STALE", rate, age
    if rate is None or rate < 0.5 / cycle_s:
        return "SLOW", rate, age
    return "OK", rate, age


def _num(v) -> str:
    return "-" if v is None else f"{v:g}"


def _describe(drv, name: str, values: dict) -> str:
    if name in drv.feedback:
        return drv.describe_feedback(name, values)
    return "  ".join(f"{k} {v:g}" if isinstance(v, (int, float)) else f"{k} {v}" for k, v in values.items() if k not in ("CRC", "AliveCounter"))
