"""`flexrig monitor`: a live view of a running rig from the bus alone, the way `odrivetool
liveplotter` shows a drive.  It listens (it has no way to send a frame) and shows, scrolling: the
firmware's hub angle and setpoint, the base strain, the tip acceleration, the torque, the
controller's V and the sampled-data margin; with the firmware's state, its fault flags in words
(the DBC's value tables), each message's frame rate and the drops.

One row per FwTelemetry frame (the firmware's 10 ms status cycle), with the latest of every other
message at that moment: FwStatus and FwTelemetry of a tick go out together, so a row is one
firmware tick.  With --rig the driver's own protocol is decoded too (an ODrive's
axis state and errors in the words of its DBC); without, its frames are counted as foreign."""
from __future__ import annotations

import csv
import math
import sys
import textwrap
import time
from collections import deque
from pathlib import Path

import can

from hal.codec import Codec, Drop, E2EReceiver

COLUMNS = ["t_s", "fw_state", "faults", "hub_angle_rad", "setpoint_rad", "base_strain_ustrain", "tip_accel_m_s2", "torque_nm",
           "v_ctrl_J", "dt_margin"]
# column <- (message, signal): every number comes from the DBC's scaling
SOURCES = {"hub_angle_rad": ("FwStatus", "HubAngleFw"), "setpoint_rad": ("FwSetpoint", "SetpointFw"),
           "base_strain_ustrain": ("StrainSample", "Strain0"), "tip_accel_m_s2": ("TipAccel", "TipAcceleration"),
           "torque_nm": ("FwTelemetry", "TorqueFw"), "v_ctrl_J": ("FwTelemetry", "LyapunovCtrl"), "dt_margin": ("FwTelemetry", "DtMargin")}
PLOTS = [("hub angle (rad)", ("hub_angle_rad", "setpoint_rad")), ("base strain (ustrain)", ("base_strain_ustrain",)),
         ("tip accel (m/s^2)", ("tip_accel_m_s2",)), ("torque (N m)", ("torque_nm",)), ("V ctrl (J)", ("v_ctrl_J",)),
         ("dt margin", ("dt_margin",))]


class Monitor:
    """Decodes every frame it hears; keeps the rows of the last `keep` status cycles (None: all)."""

    def __init__(self, bus: can.BusABC, codec: Codec | None = None, driver=None, keep: int | None = None):
        self.bus = bus
        self.codec = codec or Codec()
        self.rx = E2EReceiver(self.codec)  # every message of the schema: the monitor is no node
        self.driver = driver  # a driver profile, to put the driver's status into words
        status = self.codec.spec("FwStatus").message
        self.state_names = {int(k): str(v) for k, v in status.get_signal_by_name("FwState").choices.items()}
        self.fault_names = {int(k): str(v) for k, v in status.get_signal_by_name("FaultFlags").choices.items() if k}
        self.latest: dict[str, dict] = {}
        self.heard: dict[str, list[float]] = {}  # name -> [count, first t, last t]
        self.foreign = 0  # frames of IDs outside the schema (another protocol on the bus)
        self.rows: deque = deque(maxlen=keep)
        self.t0: float | None = None

    # ---- receive ---------------------------------------------------------------------------
    def pump(self, timeout: float) -> int:
        """Take every frame pending (waiting up to timeout for the first); returns how many."""
        n = 0
        m = self.bus.recv(timeout)
        while m is not None:
            self.take(m)
            n += 1
            m = self.bus.recv(0.0)
        return n

    def take(self, m: can.Message) -> None:
        d = self.rx.decode(m.arbitration_id, bytes(m.data), m.is_extended_id, bool(m.is_fd), m.is_remote_frame, m.is_error_frame)
        if d is Drop.UNKNOWN_ID:
            self.rx.stats.dropped[Drop.UNKNOWN_ID.value] -= 1  # not a drop of the schema's frames
            self.foreign += 1
            return
        if not isinstance(d, tuple):
            return
        name, values = d
        t = m.timestamp
        if self.t0 is None:
            self.t0 = t
        h = self.heard.setdefault(name, [0, t, t])
        h[0] += 1
        h[2] = t
        self.latest[name] = values
        if name == "FwTelemetry":
            self.rows.append(self._row(t - self.t0))

    def _row(self, t: float) -> dict:
        st = self.latest.get("FwStatus", {})
        row = {"t_s": round(t, 6), "fw_state": self.state_names.get(int(st.get("FwState", -1)), ""),
               "faults": "|".join(self.faults(int(st.get("FaultFlags", 0))))}
        for col, (msg, sig) in SOURCES.items():
            row[col] = self._value(msg, sig) if msg in self.latest else math.nan
        return row

    def _value(self, msg: str, sig: str) -> float:
        """The signal's value; NaN for its NOT_AVAILABLE / OUT_OF_RANGE entries (not numbers)."""
        v = float(self.latest[msg][sig])
        s = self.codec.spec(msg)
        if sig in s.markers:
            signal = s.message.get_signal_by_name(sig)
            if signal.conversion.scaled_to_raw(v) in signal.choices:
                return math.nan
        return v

    def run(self, duration_s: float | None = None, stop=None) -> None:
        """Listen for duration_s of wall time (None: until stop is set and the bus is quiet)."""
        t_end = None if duration_s is None else time.monotonic() + duration_s
        while t_end is None or time.monotonic() < t_end:
            got = self.pump(0.05 if t_end is None else max(0.0, min(0.05, t_end - time.monotonic())))
            if stop is not None and stop.is_set() and not got:
                return

    # ---- words -----------------------------------------------------------------------------
    def faults(self, flags: int) -> list[str]:
        return [n for b, n in self.fault_names.items() if flags & b]

    def rates(self) -> dict[str, float]:
        """Frames per second of each message heard (over its first and last frame)."""
        return {n: (c - 1) / (last - first) if c > 1 and last > first else 0.0 for n, (c, first, last) in self.heard.items()}

    def drops(self) -> dict[str, int]:
        s = self.rx.stats
        out = {k: v for k, v in s.dropped.items() if v and k != Drop.UNKNOWN_ID.value}
        if s.lost:
            out["lost"] = s.lost
        return out

    def status_line(self) -> str:
        """Firmware state and faults; the driver's status (with --rig); the rates and the drops."""
        st = self.latest.get("FwStatus")
        lines = ["no FwStatus heard yet" if st is None else
                 f"firmware {self.state_names.get(int(st['FwState']), st['FwState'])}  faults {'|'.join(self.faults(int(st['FaultFlags']))) or 'NONE'}"]
        if self.driver is not None:
            lines += [f"{name}: {self.driver.describe_feedback(name, self.latest[name])}" for name in self.driver.feedback
                      if name in self.latest and name != self.driver.joint_message]
        drops = self.drops()
        rates = "  ".join(f"{n} {r:.0f} Hz" for n, r in sorted(self.rates().items()) if r > 0)
        lines.append(rates + f"  |  drops {sum(drops.values())}" + (f" {drops}" if drops else "") + (f"  foreign {self.foreign}" if self.foreign else ""))
        return "\n".join(textwrap.fill(line, 130, subsequent_indent="  ") for line in lines)

    # ---- output ----------------------------------------------------------------------------
    def write_csv(self, path: Path) -> int:
        with open(path, "w", newline="") as fh:
            w = csv.DictWriter(fh, COLUMNS)
            w.writeheader()
            for r in self.rows:
                w.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in r.items()})
        return len(self.rows)

    def figure(self, window_s: float | None = None):
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(len(PLOTS), 1, figsize=(10, 11), sharex=True, dpi=100)
        lines = {}
        for ax, (label, cols) in zip(axes, PLOTS):
            for col in cols:
                (lines[col],) = ax.plot([], [], "--" if col == "setpoint_rad" else "-", lw=1, label=col)
            ax.set_ylabel(label, fontsize=8)
            ax.grid(True, alpha=0.3)
        axes[0].legend(fontsize=7, loc="upper right")
        axes[-1].set_xlabel("time (s)")
        title = fig.suptitle("", fontsize=8, family="monospace")
        fig.tight_layout(rect=(0, 0, 1, 0.91))

        def update(*_):
            rows = list(self.rows)
            if rows:
                t = [r["t_s"] for r in rows]
                for col, ln in lines.items():
                    ln.set_data(t, [r[col] for r in rows])
                for ax in axes:
                    ax.relim()
                    ax.autoscale_view()
                lo = t[-1] - window_s if window_s else t[0]
                axes[-1].set_xlim(max(t[0], lo), max(t[-1], t[0] + 1e-3))
            title.set_text(self.status_line())
            return list(lines.values()) + [title]

        return fig, update

    def write_png(self, path: Path) -> None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, update = self.figure()
        update()
        fig.savefig(path)
        plt.close(fig)

    def live(self, window_s: float) -> None:
        """A matplotlib window scrolling the last window_s seconds, until it is closed."""
        import matplotlib.pyplot as plt
        from matplotlib.animation import FuncAnimation

        fig, update = self.figure(window_s)

        def frame(i):
            self.pump(0.0)
            return update()

        anim = FuncAnimation(fig, frame, interval=100, blit=False, cache_frame_data=False)
        plt.show()
        del anim


def cmd_monitor(a) -> int:
    """flexrig monitor -i IF -c CH [--rig FILE] [--out DIR --duration S]."""
    from hal.bus import open_bus

    from .cli import UsageError

    if (a.out is None) != (a.duration is None):
        raise UsageError("--out and --duration go together (headless: write the PNG and CSV after S seconds)")
    codec, driver = None, None
    if a.rig:
        from .rigfile import load_rig
        from .simrun import make_driver_profile

        rig = load_rig(a.rig)
        codec = rig.codec()
        driver = make_driver_profile(rig, codec)
    bus = open_bus(a)
    try:
        mon = Monitor(bus, codec, driver, keep=None if a.out else int(a.window * 100) + 100)
        if a.out is None:
            mon.live(a.window)
            return 0
        mon.run(a.duration)
    finally:
        bus.shutdown()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    n = mon.write_csv(out / "monitor.csv")
    mon.write_png(out / "monitor.png")
    print(mon.status_line())
    print(f"wrote {n} rows to {out / 'monitor.csv'} and {out / 'monitor.png'}", file=sys.stderr)
    return 0


def add_parser(sub) -> None:
    from hal.bus import add_bus_arguments

    from .cli import positive_float

    m = sub.add_parser("monitor", help="live view from the bus alone (sends nothing): angle, setpoint, strain, tip, torque, V, margin")
    m.add_argument("--rig", help="rig file: also decode its driver's protocol (an ODrive's axis state and errors)")
    m.add_argument("--window", type=positive_float, default=10.0, help="seconds shown in the live window (default 10)")
    m.add_argument("--out", help="headless: write monitor.png and monitor.csv here (with --duration)")
    m.add_argument("--duration", type=positive_float, help="headless: listen this many seconds")
    add_bus_arguments(m)
    m.set_defaults(func=cmd_monitor)
