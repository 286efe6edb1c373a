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

from firmware_model import Firmware, Loop, SimulatedClock
from firmware_model.telemetry import TelemetryStream
from hal.bus import Port, open_logger
from hal.codec import Codec, E2EReceiver
from hal.firmware_io import FirmwareBus
from hal.lockstep_bus import LockstepBus
from rig import RigNode
from sim_plant import build_model
from sim_plant.direct import Regulation, regulation_start
from sim_plant.metrics import KEYS
from sim_plant.observers import History, RegulationObserver
from sim_plant.trajectory import Trajectory

from .rigfile import Rig


def make_model(rig: Rig):
    return build_model(rig.plant, rig.model.kind, rig.model.modes, rig.model.elements)


def make_rig(port: Port, rig: Rig, injections: tuple = (), pace_s: float | None = None, faults_from_enable: bool = False) -> RigNode:
    return RigNode(port, make_model(rig), 1.0 / rig.run.rate_hz, rig.driver, rig.strain_gauges, rig.accelerometer,
                   injections=injections, mounting=rig.mounting, bus_bitrate=rig.bus.bitrate, pace_s=pace_s,
                   faults_from_enable=faults_from_enable, hub=rig.hub)


def rig_node(rig: Rig) -> str:
    """The DBC node name of the simulated driver (the rig process listens as it)."""
    return rig.profile.device_node


def make_driver_profile(rig: Rig, codec: Codec):
    return rig.profile(rig.driver_setup(), rig.firmware.limits.torque_limit_nm, codec)


def make_firmware(port: Port, rig: Rig, engine: str = "python", start: bool = True,
                  serve: Callable[[], None] | None = None) -> tuple[Firmware, FirmwareBus]:
    """The firmware and its bus side; the joint encoder's step (for the plausibility checks) is the
    driver profile's.  engine "c": the C firmware (firmware_c/), controller and bus side in one.
    With start, the driver is brought up first (a CANopen drive's NMT, SDO and PDO mapping, before
    the loop's first tick; serve: a one-process run's rig, which answers)."""
    driver = make_driver_profile(rig, port.codec)
    if start:
        driver.start(port, 0.0, serve)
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
        with self.factory() as bus, Port(bus, self.codec, set(), self.logger, channel_name="can0", log_received=False) as port:
            try:
                for _ in range(repeat):
                    port.send(name, values, t)
            finally:
                self.sent += port.sent
                self.send_errors += port.send_errors

    def close(self) -> None:
        pass


class Lockstep:
    """The rig's loop and the firmware's on one simulated clock, ticked in that order each period:
    the rig takes the torque sent at t_{k-1}, steps to t_k and publishes the frames of t_k; the
    firmware reads them and sends its torque."""

    def __init__(self, node: RigNode, fw: Firmware, hw: FirmwareBus, rate_hz: float, keep: int | None = None):
        self.clock = SimulatedClock()
        self.rig = Loop(node, node, self.clock, rate_hz, keep=1)
        self.firmware = Loop(fw, hw, self.clock, rate_hz, keep=keep)
        self.period = self.firmware.period

    def tick(self):
        self.rig.tick()
        return self.firmware.tick()

    def run(self, ticks: int) -> None:
        for _ in range(ticks):
            self.tick()


class FaultTimeline:
    """When each fault flag was first raised and, if it went away, when it cleared, observed tick
    by tick (no history kept)."""

    def __init__(self):
        self.first: dict[str, float] = {}
        self.cleared: dict[str, float | None] = {}
        self._on = 0

    def observe(self, t: float, flags: int) -> None:
        if flags == self._on:
            return
        from firmware_model import Fault

        for name, flag in Fault.__members__.items():
            if not flag:
                continue
            now, was = bool(flags & flag), bool(self._on & flag)
            if now and not was:
                self.first.setdefault(name, t)
                self.cleared[name] = None
            elif was and not now:
                self.cleared[name] = t
        self._on = flags

    def report(self, t0: float | None) -> list[dict]:
        """Seconds from t0 (the start of regulation, as the injections are timed; negative: during
        the zeroing)."""
        t0 = t0 or 0.0
        rows = [{"flag": n, "at_s": round(t - t0, 6), "cleared_s": None if self.cleared[n] is None else round(self.cleared[n] - t0, 6)}
                for n, t in self.first.items()]
        return sorted(rows, key=lambda d: d["at_s"])


@dataclass
class EmbeddedRun(Regulation):
    firmware: Firmware
    loop: Loop  # the firmware's
    rig: RigNode
    ports: dict[str, Port | SendOnlyPort]
    wall_s: float
    observer: RegulationObserver
    timeline: FaultTimeline
    history: History | None = None
    start: int = 0

    @property
    def plant_model(self):
        return self.rig.model

    @property
    def start_s(self) -> float | None:
        """Bus time of the first regulation tick (None: the firmware never ran)."""
        return self.firmware.running_since


def run_embedded(rig: Rig, duration_s: float, log_path: Path | None = None, progress: Callable[[float], None] | None = None,
                 bus_factory: Callable[[], can.BusABC] | None = None, injections: tuple = (), history: bool = True,
                 telemetry_path: Path | None = None, log_max_bytes: int = 0, log_max_seconds: float = 0.0,
                 engine: str = "python") -> EmbeddedRun:
    """Rig, firmware and operator in one process on python-can's virtual bus, in lockstep.

    Each period the rig's loop ticks (it takes the torque sent at t_{k-1}, steps the exact ZOH
    plant and publishes the sensor frames of t_k), then the firmware's (it reads those frames,
    computes and sends its torque): two Loops on one simulated clock.  Every frame is logged once,
    by its sender, at simulated time.

    t = 0 is the boot and the arm; the firmware zeroes its channels (zero_window_s), then regulates
    for duration_s.  Injected faults are timed from the start of regulation, as `flexrig rig
    --fault` is from the drive's enabling; the log, the records and the telemetry keep bus time.

    Memory does not grow with the run: the metrics are online, the plot's trace decimated, the
    telemetry streamed to telemetry_path.  history=True also keeps every sample and record (tests,
    studies: EmbeddedRun.trajectory and .records)."""
    codec_fw, codec_rig, codec_op = rig.codec(), rig.codec(), rig.codec()  # each node keeps its own counters
    channel = f"flexrig-{uuid.uuid4().hex[:8]}"
    factory = bus_factory or (lambda: LockstepBus(channel=channel))
    logger = open_logger(str(log_path), log_max_bytes, log_max_seconds) if log_path else None
    buses = [factory() for _ in range(2)]
    ports = {
        "firmware": Port(buses[0], codec_fw, codec_fw.messages_for("FIRMWARE"), logger, channel_name="can0", log_received=False),
        "rig": Port(buses[1], codec_rig, codec_rig.messages_for(rig_node(rig)), logger, channel_name="can0", log_received=False),
        "operator": SendOnlyPort(factory, codec_op, logger),
    }
    stream = None
    try:
        node = make_rig(ports["rig"], rig, injections)
        fw, hw = make_firmware(ports["firmware"], rig, engine, serve=lambda: node.advance_to(node.t))  # (the rig answers the bring-up at t = 0)
        fw.record = history
        lockstep = Lockstep(node, fw, hw, rig.run.rate_hz, keep=None if history else 1000)  # (bounded: the last second of timing)
        loop, clock = lockstep.firmware, lockstep.clock
        g = fw.gains
        observer = RegulationObserver(node.model, g.kp_nm_per_rad, g.kf, started=lambda: fw.running_since, setpoint=lambda: fw.theta_f,
                                      controller=lambda: fw.law_state.integrals, dt=loop.period)
        node.observers.append(observer)
        hist = History() if history else None
        if hist is not None:
            node.observers.append(hist)
        timeline = FaultTimeline()
        stream = TelemetryStream(str(telemetry_path), len(g.channels)) if telemetry_path else None
        estops = sorted(i.start_s for i in injections if i.kind == "estop")
        fw.boot()
        ports["operator"].send("OperatorCommand", {"Request": 1, "Setpoint": 0.0}, 0.0)  # ARM, as `flexrig ctl arm` would
        ticks = int(round(duration_s * rig.run.rate_hz))
        # regulation normally starts after the zeroing window; a driver may take up to its ready timeout
        cap = rig.firmware.zero_ticks + ticks + int(round(rig.firmware.driver_ready_timeout_s * rig.run.rate_hz))
        t0 = time.perf_counter()
        started = False
        for k in range(cap):
            t_run = fw.running_since
            if t_run is not None and not started:
                node.start_faults(t_run)
                started = True
            while t_run is not None and estops and k * loop.period + 1e-12 >= estops[0] + t_run:  # the operator's E-stop, as `flexrig ctl estop`
                estops.pop(0)
                ports["operator"].send("EStop", {"EStopActive": 1}, k * loop.period, repeat=3)
            cmd = lockstep.tick()
            timeline.observe(clock.now(), int(cmd.faults))
            if stream is not None:
                stream.write(fw.last_record, loop.stats.last())
            done = regulation_ticks(fw, loop)
            if progress and k % 500 == 0:
                progress(min(1.0, done / ticks))
            if done >= ticks:
                break
        lockstep.rig.tick()  # the plant takes the last command
        node.finish()
        wall = time.perf_counter() - t0
        if progress:
            progress(1.0)
    finally:
        close_run(ports, buses, logger)
        if stream is not None:
            stream.close()
    return EmbeddedRun(fw, loop, node, ports, wall, observer, timeline, hist, regulation_start(fw, loop.period))


def regulation_ticks(fw: Firmware, loop: Loop) -> int:
    """Ticks run since regulation started (0 before)."""
    return 0 if fw.running_since is None else loop.stats.ticks - regulation_start(fw, loop.period)


def close_run(ports: dict, buses: list, logger) -> None:
    """A lockstep run's teardown: its ports, then its buses, then the CAN log."""
    for p in ports.values():
        p.close()
    for b in buses:
        b.shutdown()
    if logger is not None:
        logger.stop()


def peak_rss_mb() -> float:
    """This process's peak resident memory so far (the soak benchmark reads it from the summaries).

    On Linux the high-water mark of this process's own address space (VmHWM): getrusage's
    ru_maxrss keeps the parent's at fork + exec, so a child of a large process would report its
    parent's size.  Elsewhere ru_maxrss (KiB on Linux and the BSDs, bytes on macOS)."""
    try:
        with open("/proc/self/status", "rb") as f:
            for line in f:
                if line.startswith(b"VmHWM:"):
                    return round(int(line.split()[1]) / 1024.0, 1)
    except OSError:
        pass
    import resource
    import sys

    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return round(rss / (1024.0 * 1024.0 if sys.platform == "darwin" else 1024.0), 1)


def frame_counts(ports: dict) -> dict:
    sent = sum(p.sent for p in ports.values())
    received = sum(p.rx.stats.accepted + getattr(p, "tapped", 0) for p in ports.values())  # (tapped: CANopen frames, decoded by canopen)
    dropped = {}
    for p in ports.values():
        for k, v in p.rx.stats.dropped.items():
            dropped[k] = dropped.get(k, 0) + v
    return {"frames_sent": sent, "frames_received": received, "frames_dropped": sum(dropped.values()),
            "frames_dropped_by_reason": dropped, "frames_lost": sum(p.rx.stats.lost for p in ports.values()),
            "send_errors": sum(p.send_errors for p in ports.values()), "receive_errors": sum(getattr(p, "recv_errors", 0) for p in ports.values())}


def summary(run: "EmbeddedRun", rate_hz: float, extra: dict) -> dict:
    """The regulation's metrics (durations from its first tick) and the run's facts."""
    s = run.metrics or {k: None for k in KEYS}
    fw = run.firmware
    m = run.observer.metrics
    s.update(ticks=m.samples - 1 if m is not None else 0, rate_hz=rate_hz, overruns=run.loop.stats.overruns,
             regulation_start_s=fw.running_since, zero_state=fw.zeroing.state.name, zero_offsets=list(fw.zeroing.offsets))
    s.update(extra)
    return s


def sim_summary(run: EmbeddedRun, rig: Rig, injections: tuple, out: Path, engine: str = "python") -> dict:
    """`flexrig sim`'s summary: the regulation's metrics, the run's facts, the faults injected and
    detected, the bus load of the rig's own profile."""
    from hal.busload import bus_load

    summ = summary(run, rig.run.rate_hz, frame_counts(run.ports))
    driver = run.loop.hardware.driver
    load = bus_load(run.ports["firmware"].codec, rig.bus.bitrate, exclude=rig.profile.replaces,
                    cycles=driver.cycle_overrides(), frames=driver.bus_frames())
    fw = run.firmware
    summ.update(faults={"injected": [i.as_dict() for i in injections], "detected": run.timeline.report(fw.running_since),
                        "reasons": {f.name: w for f, w in fw.fault_reasons.items()}})
    summ.update(arm_refused=fw.refusal or None, driver_problem=driver.problem(run.rig.t) or None)
    g = fw.gains
    summ.update(peak_rss_mb=peak_rss_mb(), hub=rig.hub.effects_on())
    summ.update(engine=engine, final_state=fw.state.name, bitrate=rig.bus.bitrate, bus_load_pct=round(load["percent"], 2), wall_s=round(run.wall_s, 3),
                out_dir=str(out), gains=f"kp {g.kp_nm_per_rad:g}, kv {g.kv_nms_per_rad:g}, kf " + (", ".join(f"{c.kind}@{c.location_m:g} m {c.kf:g}" for c in g.channels) or "none"))
    return summ


def write_outputs(out: Path, run: EmbeddedRun, summ: dict) -> None:
    """summary.json and run.png (the telemetry was streamed during the run)."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(summ, indent=2) + "\n")
    tr = run.observer.plot_trajectory()
    if tr is not None:
        plot_run(out / "run.png", tr, summ)


def plot_run(path: Path, tr: Trajectory, summ: dict | None = None) -> None:
    """The run's picture: hub and tip angle against the setpoint, torque, base strain and V, with
    the injected faults and the flags the firmware raised marked on the time axis (t = 0: the
    start of regulation)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    summ = summ or {}
    fig, ax = plt.subplots(4, 1, figsize=(7.5, 8.5), sharex=True, dpi=100)
    ax[0].plot(tr.t, tr.theta, label="hub $\\theta$")
    ax[0].plot(tr.t, tr.tip_angle, "--", label="tip $p(L,t)/L$")
    ax[0].axhline(tr.theta_f, color="k", lw=0.7, ls=":", label=f"setpoint $\\theta_f$ = {tr.theta_f:g} rad")
    ax[0].set_ylabel("angle (rad)")
    ax[1].plot(tr.t, tr.tau)
    ax[1].set_ylabel("torque $\\tau$ (N m)")
    ax[2].plot(tr.t, tr.base_strain)
    ax[2].set_ylabel("base strain $y''(0,t)$ (1/m)")
    ax[3].plot(tr.t, tr.lyapunov)
    ax[3].set_ylabel("V (J)")
    ax[3].set_xlabel("time from the start of regulation (s)")
    faults = summ.get("faults", {})
    for i, inj in enumerate(faults.get("injected", [])):
        for a in ax:
            a.axvspan(inj["at_s"], inj["until_s"] if inj["until_s"] is not None else tr.t[-1], color="C3", alpha=0.08)
        ax[0].annotate(f"injected {inj['kind']}", (inj["at_s"], 1.0), xycoords=("data", "axes fraction"), fontsize=7, color="C3",
                       va="top", rotation=90)
    for d in faults.get("detected", []):
        if d["at_s"] >= 0:
            for a in ax:
                a.axvline(d["at_s"], color="C1", lw=0.6, ls="--")
            ax[3].annotate(d["flag"], (d["at_s"], 0.0), xycoords=("data", "axes fraction"), fontsize=7, color="C1", va="bottom", rotation=90)
    gains = summ.get("gains", "")
    title = f"{summ.get('case', 'flexrig sim')}: " + (gains or f"kp {tr.kp:g}, kf {', '.join(f'{k:g}' for k in tr.kf) or 'none'}")
    ax[0].set_title(title + (f"; ends {summ['final_state']}" if "final_state" in summ else ""), fontsize=10)
    ax[0].legend(fontsize=8, loc="lower right")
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
