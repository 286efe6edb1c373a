"""The virtual rig: one CAN node per device, each publishing on its DBC cycle time.

- HubDriver: applies TorqueCommand within its own torque limit; a command watchdog removes
  torque when commands stop (latched until a DriveEnable = 0 command); E-stop disables it.
  With [driver] profile = "odrive", a simulated ODrive (odrive_sim.py) takes its place, as
  configured by [driver.odrive_config] (a factory-default drive when that is empty).
- StrainAmp: gauges at locations on the beam, each at distance c from the neutral axis:
  strain = c * y''(x) (in microstrain), plus bias and noise, quantised to the ADC step, delayed.
- TipAccelerometer: x theta'' + y''(L) at the tip, plus noise, clipped to its range, delayed.

`advance_to(t)` is the rig's whole cycle: take the commands that arrived, step the exact ZOH
plant to t with the torque the driver holds, publish the frames that are due."""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from hal.bus import Port, Schedule
from hal.drivers import PROFILES, Mounting

from .direct import ZohPlant
from .injection import DELAY_TICKS, FLOOD_PER_TICK, NOISE_BURST_USTRAIN, Injection
from .model import PlantModel
from .odrive_sim import SimODrive, sim_config
from .params import ParameterError, check_count, check_finite, check_positive

SENSOR_TX = ["StrainSample", "TipAccel"]
DRIVER_STATUS = {"DISABLED": 0, "ENABLED": 1, "WATCHDOG_TRIPPED": 2, "FAULT": 3}  # DBC VAL_ DriverStatus
# A device whose reading does not fit its frame's signal sends full scale and says so in its status
# signal (an amplifier's OVERRANGE, a drive's FAULT), as real converters do; the codec never clips.
OVERRANGE_STATUS = {"MotorFeedback": ("DriverStatus", "FAULT"), "StrainSample": ("AmpStatus", "OVERRANGE"),
                    "TipAccel": ("AccelStatus", "OVERRANGE")}


@dataclass(frozen=True)
class DriverConfig:
    profile: str = "flexrig"  # the driver's protocol: flexrig (the rig's own) or odrive (CAN Simple)
    node_id: int = 3  # odrive: the axis's CAN node ID
    torque_limit_nm: float = 10.0  # flexrig: the rig's driver's own hub torque limit
    watchdog_s: float = 0.02  # flexrig: no command for this long, torque off
    velocity_noise_rad_s: float = 0.0
    firmware: str = "0.6"  # odrive: the drive's firmware version, "0.5" or "0.6"
    velocity_limit_turns_s: float | None = None  # odrive: motor turns/s, sent in Set_Limits (required)
    torque_tolerance_nm: float = 0.5  # odrive: commanded vs achieved hub torque ...
    torque_tolerance_s: float = 0.05  # ... beyond the tolerance this long while RUNNING: "torque not achieved"
    odrive_config: object | None = None  # odrive: what was set on the drive with odrivetool (hal.drivers.odrive_config.ODriveConfig)

    def __post_init__(self) -> None:
        if self.profile not in PROFILES:
            raise ParameterError(f"driver profile must be one of {', '.join(PROFILES)}, got {self.profile!r}")
        check_count("node_id", self.node_id, 0)  # (its range is the profile's: checked with its IDs)
        check_positive("driver torque_limit_nm", self.torque_limit_nm, "N m")
        check_positive("watchdog_s", self.watchdog_s, "s", allow_zero=self.profile != "flexrig")  # the flexrig driver's cannot be disabled
        check_positive("velocity_noise_rad_s", self.velocity_noise_rad_s, "rad/s RMS", allow_zero=True)
        if self.firmware not in ("0.5", "0.6"):
            raise ParameterError(f"driver firmware must be \"0.5\" or \"0.6\" (the ODrive's firmware version), got {self.firmware!r}")
        if self.velocity_limit_turns_s is not None:
            check_positive("velocity_limit_turns_s", self.velocity_limit_turns_s, "turns/s")
        check_positive("torque_tolerance_nm", self.torque_tolerance_nm, "N m")
        check_positive("torque_tolerance_s", self.torque_tolerance_s, "s")


@dataclass(frozen=True)
class GaugeConfig:
    """A strain gauge on its bridge amplifier.  Like a real one it is not zero at rest: an
    installation offset (tens to hundreds of microstrain) and a slow thermal drift."""

    location_m: float = 0.0
    neutral_axis_m: float = 0.001
    adc_step_ustrain: float = 0.1
    noise_ustrain: float = 0.0
    bias_ustrain: float = 100.0  # the bridge's installation offset
    drift_ustrain_per_s: float = 0.01  # warm-up drift of bridge and amplifier (36 microstrain an hour)
    latency_samples: int = 0

    def __post_init__(self) -> None:
        check_positive("gauge location_m", self.location_m, "m", allow_zero=True)  # (its end is the beam's: the rig checks)
        check_positive("neutral_axis_m", self.neutral_axis_m, "m")
        check_positive("adc_step_ustrain", self.adc_step_ustrain, "microstrain")
        check_positive("noise_ustrain", self.noise_ustrain, "microstrain RMS", allow_zero=True)
        check_finite("bias_ustrain", self.bias_ustrain, "microstrain")
        check_finite("drift_ustrain_per_s", self.drift_ustrain_per_s, "microstrain/s")
        check_count("latency_samples", self.latency_samples, 0, unit="samples")


@dataclass(frozen=True)
class AccelConfig:
    """A MEMS accelerometer at the tip: zero-g offset (bias) and range as a real part has."""

    range_m_s2: float = 50.0
    noise_m_s2: float = 0.0
    bias_m_s2: float = 0.2  # zero-g offset
    latency_samples: int = 0

    def __post_init__(self) -> None:
        check_positive("range_m_s2", self.range_m_s2, "m/s^2")
        check_positive("noise_m_s2", self.noise_m_s2, "m/s^2 RMS", allow_zero=True)
        check_finite("bias_m_s2", self.bias_m_s2, "m/s^2")
        check_count("latency_samples", self.latency_samples, 0, unit="samples")


class HubDriver:
    tx = ("MotorFeedback",)
    joint_message = "MotorFeedback"
    command_message = "TorqueCommand"

    def __init__(self, cfg: DriverConfig):
        self.cfg = cfg
        self.enabled = False
        self.tripped = False
        self.estopped = False
        self.tau_cmd = 0.0
        self.last_cmd_t = -np.inf

    def on_frame(self, name: str, v: dict, t: float) -> None:
        if name == "EStop" and v.get("EStopActive"):
            self.estopped = True
        elif name == "TorqueCommand":
            enable = bool(v["DriveEnable"])
            if not enable:
                self.tripped = self.estopped = False  # a disable command clears the latches
            self.enabled = enable
            self.tau_cmd = float(v["TorqueCmd"])
            self.last_cmd_t = t

    def torque(self, t: float, theta: float = 0.0, thetadot: float = 0.0) -> float:
        if self.enabled and not self.tripped and t - self.last_cmd_t > self.cfg.watchdog_s:
            self.tripped = True
        if not self.enabled or self.tripped or self.estopped:
            return 0.0
        lim = self.cfg.torque_limit_nm
        return min(max(self.tau_cmd, -lim), lim)

    @property
    def status(self) -> int:
        if self.estopped:
            return DRIVER_STATUS["FAULT"]
        if self.tripped:
            return DRIVER_STATUS["WATCHDOG_TRIPPED"]
        return DRIVER_STATUS["ENABLED" if self.enabled else "DISABLED"]

    def sample(self, name: str, theta: float, thetadot: float) -> dict[str, float]:
        return {"EncoderAngle": theta, "HubVelocity": thetadot, "DriverStatus": self.status}


def make_driver(cfg: DriverConfig, mounting: Mounting = Mounting(), codec=None, bus_bitrate: int = 1_000_000) -> HubDriver | SimODrive:
    """The simulated driver for the profile (each profile that has one)."""
    if cfg.profile == "odrive":
        return SimODrive(sim_config(cfg.odrive_config, mounting, cfg.firmware, cfg.node_id, bus_bitrate), codec)
    if cfg.profile == "flexrig":
        return HubDriver(cfg)
    raise ValueError(f"the virtual rig has no simulated driver for profile {cfg.profile!r} (it has: flexrig, odrive)")


class Delay:
    """A sensor's latency in samples."""

    def __init__(self, n: int):
        self.buf: deque = deque(maxlen=n + 1)

    def __call__(self, v):
        self.buf.append(v)
        return self.buf[0]


class CanRig:
    def __init__(self, port: Port, model: PlantModel, dt: float, driver: DriverConfig = DriverConfig(),
                 gauges: tuple[GaugeConfig, ...] = (GaugeConfig(),), accel: AccelConfig = AccelConfig(), seed: int = 0,
                 injections: tuple[Injection, ...] = (), mounting: Mounting = Mounting(), bus_bitrate: int = 1_000_000):
        self.port = port
        self.model = model
        self.plant = ZohPlant(model)
        self.dt = dt
        self.driver_cfg = driver
        self.driver = make_driver(driver, mounting, port.codec, bus_bitrate)
        self.tx = list(self.driver.tx) + SENSOR_TX
        # each device's own cycle: a configured drive's (the simulated ODrive's rates), else the DBC's
        own = getattr(self.driver, "cycles_s", {})
        cycles = {n: own[n] if n in own else port.codec.spec(n).cycle_s for n in self.tx}
        self._every_step = [n for n in self.tx if (cycles[n] or 0) <= dt + 1e-12]
        self.gauges = gauges
        self.gauge_maps = [model.output("strain", g.location_m) for g in gauges]
        self.accel_cfg = accel
        self.accel_map = model.output("acceleration", model.params.length_m)
        self.rng = np.random.default_rng(seed)
        self.strain_delay = Delay(max((g.latency_samples for g in gauges), default=0))
        self.accel_delay = Delay(accel.latency_samples)
        self.schedule = Schedule(port.codec, self.tx, cycles=cycles)
        self.k = 0
        self.t_rec: list[float] = []
        self.X_rec: list[np.ndarray] = []
        self.tau_rec: list[float] = []
        self._strain_signals = [f"Strain{i}" for i in range(len(gauges))]
        self.injections = injections
        self._last_payload: dict[str, tuple[int, bytes]] = {}
        self._delayed: deque = deque()
        self.injected_frames = 0

    def _on(self, kind: str) -> bool:
        if not self.injections:  # the usual case, asked several times a frame
            return False
        return any(i.kind == kind and i.active(self.t) for i in self.injections)

    @property
    def t(self) -> float:
        return self.k * self.dt

    def advance_to(self, t: float) -> None:
        """The rig's cycle: commands in, plant to t, due frames out."""
        self.take_frames()
        self.step_to(t)
        self.publish()

    def take_frames(self) -> int:
        """Apply every pending command frame; returns how many torque commands came."""
        n = 0
        lost = self._on("command-loss")
        cmd = self.driver.command_message
        for name, v in self.port.poll(self.t):
            if lost and name == cmd:
                continue
            self.driver.on_frame(name, v, self.t)
            n += name == cmd
        return n

    def step_to(self, t: float) -> None:
        dt = self.dt
        while (now := self.k * dt) + 0.5 * dt <= t:
            tau = self.driver.torque(now, self.plant.theta, self.plant.thetadot)
            self.t_rec.append(now)
            self.X_rec.append(self.plant.x.copy())
            self.tau_rec.append(tau)
            self.plant.step(tau, dt)
            self.k += 1

    def publish(self, force: bool = False) -> None:
        """Send the frames due at the rig's time (with force, every per-tick frame too: one per
        lockstep step; slower ones such as the ODrive's Heartbeat keep their cycle)."""
        due = self.schedule.due_now(self.t)
        names = list(dict.fromkeys(self._every_step + due)) if force else due
        for name in names:
            self._emit(name, *self.port.codec.encode(name, self._at_full_scale(name, self.sample(name))))
        if self._on("frame-flood"):
            self._flood()
        if self._delayed and not self._on("delay"):
            while self._delayed:  # the late frames arrive when the delay ends
                self.port.send_raw(*self._delayed.popleft(), self.t)

    def _emit(self, name: str, fid: int, payload: bytes) -> None:
        """Send one device frame through whatever faults are injected."""
        if not self.injections:
            self._last_payload[name] = (fid, payload)
            self.port.send_raw(fid, payload, self.t)
            return
        lost = {self.driver.joint_message: "encoder-loss", "StrainSample": "strain-loss", "TipAccel": "accel-loss"}.get(name)
        if lost and self._on(lost):
            return
        if name == "StrainSample" and self._on("strain-freeze") and name in self._last_payload:
            fid, payload = self._last_payload[name]  # stuck: the very same bytes, counter included
        self._last_payload[name] = (fid, payload)
        if self._on("crc-corrupt"):
            payload = bytes([payload[0] ^ 0xA5]) + payload[1:]
        copies = 2 if self._on("duplicate") else 1
        for _ in range(copies):
            if self._on("delay"):
                self._delayed.append((fid, payload))
                if len(self._delayed) > DELAY_TICKS * len(self.tx):
                    self.port.send_raw(*self._delayed.popleft(), self.t)
            else:
                self.port.send_raw(fid, payload, self.t)

    def _flood(self) -> None:
        for _ in range(FLOOD_PER_TICK):
            fid = int(self.rng.integers(0, 0x800))
            data = bytes(self.rng.integers(0, 256, size=int(self.rng.integers(0, 9)), dtype=np.uint8))
            self.port.send_raw(fid, data, self.t)
            self.injected_frames += 1

    def _at_full_scale(self, name: str, values: dict[str, float]) -> dict[str, float]:
        """values, with any reading beyond its signal's range sent at full scale and the device's
        status set to its over-range value (from the DBC's value table)."""
        spec = self.port.codec.spec(name)
        over = [sig for sig, v in values.items() if not spec.ranges[sig][0] <= v <= spec.ranges[sig][1]]
        if not over:
            return values
        out = dict(values)
        for sig in over:
            lo, hi = spec.ranges[sig]
            v = out[sig]
            if v == v:  # (a NaN reading would be a bug of the rig: left for encode to refuse)
                out[sig] = lo if v < lo else hi
        status = OVERRANGE_STATUS.get(name)
        if status is not None:
            sig, label = status
            out[sig] = next(k for k, v in spec.message.get_signal_by_name(sig).choices.items() if str(v) == label)
        return out

    # ---- sensors ---------------------------------------------------------------------------
    def sample(self, name: str) -> dict[str, float]:
        p = self.plant
        if name in self.driver.tx:
            noise = self.driver_cfg.velocity_noise_rad_s
            vel = p.thetadot + (self.rng.normal(0.0, noise) if noise and name == self.driver.joint_message else 0.0)
            return self.driver.sample(name, p.theta, vel)
        if name == "StrainSample":
            return self._strain()
        return self._accel()

    def _strain(self) -> dict[str, float]:
        vals = []
        x, tau = self.plant.x, self.plant.tau
        for g, m in zip(self.gauges, self.gauge_maps):
            eps = g.neutral_axis_m * m(x, tau) * 1e6 + g.bias_ustrain + g.drift_ustrain_per_s * self.t
            sigma = g.noise_ustrain + (NOISE_BURST_USTRAIN if self._on("noise-burst") else 0.0)
            if sigma:
                eps += self.rng.normal(0.0, sigma)
            eps = round(eps / g.adc_step_ustrain) * g.adc_step_ustrain
            vals.append(eps)
        vals = self.strain_delay(tuple(vals))
        out = dict(zip(self._strain_signals, vals))
        out["AmpStatus"] = 0  # (OVERRANGE when a reading does not fit the frame: _at_full_scale)
        return out

    def _accel(self) -> dict[str, float]:
        c = self.accel_cfg
        a = self.accel_map(self.plant.x, self.plant.tau) + c.bias_m_s2
        if c.noise_m_s2:
            a += self.rng.normal(0.0, c.noise_m_s2)
        over = abs(a) > c.range_m_s2
        a = self.accel_delay(min(max(a, -c.range_m_s2), c.range_m_s2))
        return {"TipAcceleration": a, "AccelStatus": 1 if over else 0}

    def trajectory_arrays(self):
        """(t, X, tau) at the rig's steps, plus the current state one step later."""
        t = np.array(self.t_rec + [self.t])
        X = np.array(self.X_rec + [self.plant.x.copy()])
        tau = np.array(self.tau_rec + [self.tau_rec[-1] if self.tau_rec else 0.0])
        return t, X, tau
