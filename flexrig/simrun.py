"""Running the rig and the firmware on a bus: the embedded lockstep job (`flexrig sim`) and
the two sides as separate processes (`flexrig rig`, `flexrig firmware`)."""
from __future__ import annotations

import json
import sys
import time
import uuid
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import can
import numpy as np

from firmware_model import Firmware, Loop, SimulatedClock
from hal.bus import Port, open_logger
from hal.codec import Codec, E2EReceiver
from hal.drivers import profile_class
from hal.firmware_io import FirmwareBus
from hal.lockstep_bus import LockstepBus
from sim_plant import build_model
from sim_plant.direct import firmware_integrals, regulation_start
from sim_plant.rig import CanRig
from sim_plant.trajectory import Trajectory, metrics

from .rigfile import Rig, RigFileError


class LockstepClock(SimulatedClock):
    """Simulated time whose advance also advances the world (the rig) to the new time."""

    def __init__(self, advance: Callable[[float], None]):
        super().__init__(0.0)
        self.advance = advance

    def sleep_until(self, deadline: float) -> None:
        super().sleep_until(deadline)
        self.advance(self.t)


def make_model(rig: Rig):
    return build_model(rig.plant, rig.model.kind, rig.model.modes, rig.model.elements)


def make_rig(port: Port, rig: Rig, injections: tuple = ()) -> CanRig:
    return CanRig(port, make_model(rig), 1.0 / rig.run.rate_hz, rig.driver, rig.strain_gauges, rig.accelerometer,
                  injections=injections, mounting=rig.mounting, bus_bitrate=rig.bus.bitrate)


def rig_node(rig: Rig) -> str:
    """The DBC node name of the simulated driver (the rig process listens as it)."""
    return profile_class(rig.driver.profile).device_node


def make_driver_profile(rig: Rig, codec: Codec):
    return profile_class(rig.driver.profile)(rig.driver_setup(), rig.firmware.limits.torque_limit_nm, codec)


def make_firmware(port: Port, rig: Rig, engine: str = "python") -> tuple[Firmware, FirmwareBus]:
    """The firmware and its bus side; the joint encoder's step (for the plausibility checks) is the
    driver profile's.  engine "c": the C firmware (firmware_c/), controller and bus side in one."""
    driver = make_driver_profile(rig, port.codec)
    limits = replace(rig.firmware.limits, encoder_step_rad=driver.encoder_step_rad())
    config = replace(rig.firmware, limits=limits)
    if engine == "c":
        from firmware_c.engine import make_c_firmware

        return make_c_firmware(port, rig, config)
    fw = Firmware(config)
    return fw, FirmwareBus(port, rig.channel_sources(), fw.handle, fw.status, driver=driver)


class SendOnlyPort:
    """The embedded run's operator: it only sends (the ARM at t = 0, E-stops), so its bus is open
    only while it does.  An open python-can virtual bus receives a copy of every frame on its
    channel; one that nobody reads grows for the whole run, and the copies cost a quarter of it."""

    def __init__(self, factory: Callable[[], can.BusABC], codec: Codec, logger: can.Listener | None):
        self.factory, self.codec, self.logger = factory, codec, logger
        self.rx = E2EReceiver(codec, set())  # it receives nothing: its counts stay zero
        self.sent = self.send_errors = 0

    def send(self, name: str, values: dict, t: float, repeat: int = 1) -> None:
        bus = self.factory()
        port = Port(bus, self.codec, set(), self.logger, channel_name="can0", log_received=False)
        try:
            for _ in range(repeat):
                port.send(name, values, t)
        finally:
            self.sent += port.sent
            self.send_errors += port.send_errors
            port.close()
            bus.shutdown()

    def close(self) -> None:
        pass


@dataclass
class EmbeddedRun:
    trajectory: Trajectory  # the regulation, from its first tick (t = 0 there)
    firmware: Firmware
    loop: Loop
    rig: CanRig
    ports: dict[str, Port | SendOnlyPort]
    wall_s: float
    start: int = 0  # the tick regulation started on (after the zeroing window)

    @property
    def records(self):
        """The firmware's records of the regulation, aligned with the trajectory."""
        return self.firmware.records[self.start:]

    @property
    def start_s(self) -> float | None:
        """Bus time of the first regulation tick (None: the firmware never ran)."""
        return self.firmware.running_since


def run_embedded(rig: Rig, duration_s: float, log_path: Path | None = None, progress: Callable[[float], None] | None = None,
                 bus_factory: Callable[[], can.BusABC] | None = None, injections: tuple = (), engine: str = "python") -> EmbeddedRun:
    """Rig, firmware and operator in one process on python-can's virtual bus, in lockstep.

    Each tick: the clock advances the rig to t_k (it takes the torque sent at t_{k-1}, steps the
    exact ZOH plant and publishes the sensor frames of t_k), then the firmware reads those frames,
    computes and sends its torque.  Every frame is logged once, by its sender, at simulated time.

    t = 0 is the boot and the arm; the firmware zeroes its channels (zero_window_s), then regulates
    for duration_s.  Injected faults are timed from the start of regulation, as `flexrig rig
    --fault` is from the drive's enabling; the log, the records and the telemetry keep bus time."""
    codec_fw, codec_rig, codec_op = rig.codec(), rig.codec(), rig.codec()  # each node keeps its own counters
    channel = f"flexrig-{uuid.uuid4().hex[:8]}"
    factory = bus_factory or (lambda: LockstepBus(channel=channel))
    logger = open_logger(str(log_path)) if log_path else None
    buses = [factory() for _ in range(2)]
    ports = {
        "firmware": Port(buses[0], codec_fw, codec_fw.messages_for("FIRMWARE"), logger, channel_name="can0", log_received=False),
        "rig": Port(buses[1], codec_rig, codec_rig.messages_for(rig_node(rig)), logger, channel_name="can0", log_received=False),
        "operator": SendOnlyPort(factory, codec_op, logger),
    }
    try:
        canrig = make_rig(ports["rig"], rig, injections)
        fw, hw = make_firmware(ports["firmware"], rig, engine)
        estops = sorted(i.start_s for i in injections if i.kind == "estop")
        canrig.injections = ()  # armed at the start of regulation

        def advance(t: float) -> None:
            t_run = fw.running_since
            if t_run is not None and injections and not canrig.injections:
                canrig.injections = tuple(replace(i, start_s=i.start_s + t_run) for i in injections)
            while t_run is not None and estops and t + 1e-12 >= estops[0] + t_run:  # the operator's E-stop, as `flexrig ctl estop`
                estops.pop(0)
                ports["operator"].send("EStop", {"EStopActive": 1}, t, repeat=3)
            canrig.advance_to(t)

        loop = Loop(fw, hw, LockstepClock(advance), rig.run.rate_hz)
        fw.boot()
        ports["operator"].send("OperatorCommand", {"Request": 1, "Setpoint": 0.0}, 0.0)  # ARM, as `flexrig ctl arm` would
        ticks = int(round(duration_s * rig.run.rate_hz))
        # regulation normally starts after the zeroing window; a driver may take up to its ready timeout
        cap = rig.firmware.zero_ticks + ticks + int(round(rig.firmware.driver_ready_timeout_s * rig.run.rate_hz))
        regulated = lambda: regulation_ticks(fw, loop) >= ticks  # noqa: E731
        t0 = time.perf_counter()
        report = (lambda n: progress(min(1.0, regulation_ticks(fw, loop) / ticks))) if progress else None
        loop.run(ticks=cap, until=regulated, progress=report)
        loop.clock.sleep_until(loop.deadline(loop.stats.ticks))  # the plant takes the last command
        wall = time.perf_counter() - t0
    finally:
        for p in ports.values():
            p.close()
        for b in buses:
            b.shutdown()
        if logger is not None:
            logger.stop()
    start = regulation_start(fw, loop.period)
    t, X, tau = canrig.trajectory_arrays()
    I = firmware_integrals(fw, len(t) - start, start)
    n = min(len(t) - start, len(I))
    g = fw.gains
    tr = Trajectory(canrig.model, np.arange(n) * loop.period, X[start:start + n], tau[start:start + n], I[:n], g.kp_nm_per_rad, g.kf, fw.theta_f)
    return EmbeddedRun(tr, fw, loop, canrig, ports, wall, start)


def regulation_ticks(fw: Firmware, loop: Loop) -> int:
    """Ticks run since regulation started (0 before)."""
    return 0 if fw.running_since is None else loop.stats.ticks - regulation_start(fw, loop.period)


def frame_counts(ports: dict) -> dict:
    sent = sum(p.sent for p in ports.values())
    received = sum(p.rx.stats.accepted for p in ports.values())
    dropped = {}
    for p in ports.values():
        for k, v in p.rx.stats.dropped.items():
            dropped[k] = dropped.get(k, 0) + v
    return {"frames_sent": sent, "frames_received": received, "frames_dropped": sum(dropped.values()),
            "frames_dropped_by_reason": dropped, "frames_lost": sum(p.rx.stats.lost for p in ports.values()),
            "send_errors": sum(p.send_errors for p in ports.values())}


def fault_timeline(fw: Firmware) -> list[dict]:
    """When each fault flag was first raised and, if it went away, when it cleared: seconds from
    the start of regulation, as the injections are timed (negative: during the zeroing)."""
    from firmware_model import Fault

    t0 = fw.running_since or 0.0
    out = []
    for name, flag in Fault.__members__.items():
        if not flag:
            continue
        on = [r.t_s for r in fw.records if r.faults & flag]
        if not on:
            continue
        after = [r.t_s for r in fw.records if r.t_s > on[-1]]
        out.append({"flag": name, "at_s": round(on[0] - t0, 6), "cleared_s": round(after[0] - t0, 6) if after else None})
    return sorted(out, key=lambda d: d["at_s"])


def summary(run: "EmbeddedRun", rate_hz: float, extra: dict) -> dict:
    """The regulation's metrics (durations from its first tick) and the run's facts."""
    s = metrics(run.trajectory)
    fw = run.firmware
    s.update(ticks=len(run.trajectory.t) - 1, rate_hz=rate_hz, overruns=run.loop.stats.overruns,
             regulation_start_s=fw.running_since, zero_state=fw.zeroing.state.name, zero_offsets=list(fw.zeroing.offsets))
    s.update(extra)
    return s


def write_outputs(out: Path, run: EmbeddedRun, summ: dict) -> None:
    from firmware_model.telemetry import write_csv

    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(summ, indent=2) + "\n")
    with open(out / "telemetry.csv", "w", newline="") as fh:
        write_csv(fh, run.firmware.records, run.loop.stats.timing_rows(), len(run.firmware.gains.channels))
    plot_run(out / "run.png", run.trajectory)


def plot_run(path: Path, tr: Trajectory) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(4, 1, figsize=(7, 8), sharex=True, dpi=100)
    ax[0].plot(tr.t, tr.theta, label="hub $\\theta$")
    ax[0].plot(tr.t, tr.tip_angle, "--", label="tip $p(L,t)/L$")
    ax[0].axhline(tr.theta_f, color="k", lw=0.6)
    ax[0].set_ylabel("angle (rad)")
    ax[0].legend()
    ax[1].plot(tr.t, tr.tau)
    ax[1].set_ylabel("torque (N m)")
    ax[2].plot(tr.t, tr.base_strain)
    ax[2].set_ylabel("$y''(0,t)$ (1/m)")
    ax[3].plot(tr.t, tr.lyapunov)
    ax[3].set_ylabel("V (J)")
    ax[3].set_xlabel("time (s)")
    for a in ax:
        a.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def progress_bar(stream=sys.stderr) -> Callable[[float], None]:
    """A text progress bar on stderr: every percent on a terminal, every 25 % in a log."""
    last = [-1]
    step = 1 if stream.isatty() else 25

    def show(frac: float) -> None:
        pct = int(frac * 100)
        if pct == last[0] or (pct % step and pct < 100):
            return
        last[0] = pct
        stream.write(f"\r[{'#' * (pct // 4):25s}] {pct:3d}%" + ("\n" if pct >= 100 else ""))
        stream.flush()

    return show
