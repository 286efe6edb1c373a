"""The rig and the firmware as separate processes on any python-can bus, lockstep or real time.

Lockstep across processes: the rig steps its plant by one period each time a TorqueCommand
arrives and then publishes its sensor frames; the firmware's clock advances by one period each
time all the sensor frames it needs have arrived (or after a wall-clock timeout, when the inputs
go stale).  Real time: both run their own absolute-deadline loops on the wall clock."""
from __future__ import annotations

import json
import math
import signal
import time
from pathlib import Path

import can
import numpy as np

from firmware_model import Loop, RealTimeClock, SimulatedClock, State
from firmware_model.telemetry import TelemetryStream
from hal.bus import Port, flush_logger, open_logger
from hal.codec import Codec
from hal.firmware_io import FirmwareBus
from sim_plant.rig import CanRig
from sim_plant.trajectory import METRIC_KEYS, Trajectory, metrics

from .rigfile import Rig
from .simrun import check_torque_range, frame_counts, make_firmware, make_rig


class Stop:
    """SIGINT/SIGTERM set a flag; the loops check it between ticks and shut down safely."""

    def __init__(self):
        self.flag = False
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._set)

    def _set(self, *_):
        self.flag = True


class PacedClock(SimulatedClock):
    """Simulated time paced by the rig's frames (cross-process lockstep)."""

    def __init__(self, hw: FirmwareBus, timeout_s: float):
        super().__init__(0.0)
        self.hw, self.timeout_s = hw, timeout_s

    def sleep_until(self, deadline: float) -> None:
        super().sleep_until(deadline)
        self.hw.wait_fresh(self.t, self.timeout_s)


def _port(bus: can.BusABC, node: str, log: str | None, threaded: bool) -> Port:
    codec = Codec()
    logger = open_logger(log) if log else None
    return Port(bus, codec, codec.messages_for(node), logger, threaded=threaded, channel_name=log_channel(bus))


def log_channel(bus: can.BusABC) -> str:
    """The channel column of a candump log: the bus's own name when it is one (vcan0), else can0."""
    ch = getattr(bus, "channel", None)
    return ch if isinstance(ch, str) and ch.isidentifier() else "can0"


def run_firmware_process(rig: Rig, bus: can.BusABC, realtime: bool, duration_s: float | None, log: str | None,
                         telemetry: str | None, pace_timeout_s: float = 0.5) -> dict:
    port = _port(bus, "FIRMWARE", log, realtime)
    check_torque_range(rig, port.codec)
    fw, hw = make_firmware(port, rig)
    fw.record = False  # a process may run for hours: stream telemetry, keep nothing per tick
    clock = RealTimeClock() if realtime else PacedClock(hw, pace_timeout_s)
    stream = TelemetryStream(telemetry, len(fw.gains.channels)) if telemetry else None
    flush_every = max(1, int(rig.run.rate_hz))
    loop = Loop(fw, hw, clock, rig.run.rate_hz, keep=10_000)

    def after_tick() -> None:
        if stream is not None:
            stream.write(fw.last_record, loop.stats.last())
        if loop.stats.ticks % flush_every == 0:
            flush_logger(port.logger)  # at least once a second of loop time

    loop.after_tick = after_tick
    stop = Stop()
    started: list[float] = []

    def done() -> bool:
        if fw.state is State.RUNNING and not started:
            started.append(clock.now())
        return stop.flag or (duration_s is not None and bool(started) and clock.now() - started[0] >= duration_s)

    fw.boot()
    try:
        loop.run(until=done)
    finally:
        safe_stop(port, clock.now() if not realtime else None)
        port.close(stop_logger=True)
        if stream is not None:
            stream.close()
    return {"final_state": fw.state.name, "faults": int(fw.faults), "ticks": loop.stats.ticks, "overruns": loop.stats.overruns,
            "theta_rad": th if math.isfinite(th := fw.status().theta_rad) else None, **frame_counts({"firmware": port})}


def safe_stop(port: Port, t: float | None) -> None:
    """Zero torque with the drive disabled, sent a few times so a lossy bus still carries one."""
    for _ in range(3):
        port.send("TorqueCommand", {"TorqueCmd": 0.0, "DriveEnable": 0}, t)


def run_rig_process(rig: Rig, bus: can.BusABC, realtime: bool, duration_s: float | None, log: str | None,
                    summary_path: str | None, idle_exit_s: float = 10.0) -> dict:
    port = _port(bus, "HUB_DRIVER", log, realtime)
    canrig = make_rig(port, rig)
    flush_every = max(1, int(rig.run.rate_hz))
    stop = Stop()
    enabled_at: list[float] = []
    last_cmd_wall = time.monotonic()

    def take() -> bool:
        got = canrig.take_frames()
        if canrig.driver.enabled and not enabled_at:
            enabled_at.append(canrig.t)  # before the first enabled step: metrics start here
        return got > 0

    def finished() -> bool:
        if stop.flag or time.monotonic() - last_cmd_wall > idle_exit_s:
            return True
        return duration_s is not None and bool(enabled_at) and canrig.t - enabled_at[0] >= duration_s

    try:
        if realtime:
            clock, k = RealTimeClock(), 0
            while not finished():
                clock.sleep_until(k * canrig.dt)
                if take():
                    last_cmd_wall = time.monotonic()
                canrig.step_to(k * canrig.dt)
                canrig.publish()
                k += 1
                if k % flush_every == 0:
                    flush_logger(port.logger)
        else:
            canrig.publish(force=True)
            while not finished():
                if not port.wait(0.05):
                    continue
                if take():
                    last_cmd_wall = time.monotonic()
                    canrig.step_to(canrig.t + canrig.dt)
                    canrig.publish(force=True)
                    if canrig.k % flush_every == 0:
                        flush_logger(port.logger)
    finally:
        port.close(stop_logger=True)
    out = rig_summary(canrig, rig, enabled_at[0] if enabled_at else 0.0)
    out.update(frame_counts({"rig": port}))
    if summary_path:
        Path(summary_path).write_text(json.dumps(out, indent=2) + "\n")
    return out


def rig_summary(canrig: CanRig, rig: Rig, t_start: float) -> dict:
    """Plant metrics from the true state, from the first enabled command on.  The rig does not
    see the firmware's accumulators, so lyapunov_max_increase is null here."""
    t, X, tau = canrig.trajectory_arrays()
    keep = t >= t_start - 1e-12
    if keep.sum() < 2:
        return {k: None for k in METRIC_KEYS} | {"steps": int(canrig.k)}
    g = rig.firmware.gains
    tr = Trajectory(canrig.model, t[keep] - t_start, X[keep], tau[keep], np.zeros((int(keep.sum()), 0)), g.kp_nm_per_rad, (), rig.firmware.theta_f_rad)
    m = metrics(tr)
    m["lyapunov_max_increase"] = None
    m.update(steps=int(canrig.k), final_theta_rad=float(tr.theta[-1]), driver_status=int(canrig.driver.status))
    return m
