"""The virtual rig as one node on the bus, driven by firmware_model.Loop as the firmware is:

    read(t)    take the command frames that arrived (the drive applies them)
    update(t)  step the exact ZOH plant to t with the torque the drive holds; every sample
               (t, state, torque) goes to the observers (metrics, a plot buffer, a history)
    write(t)   publish the device frames due at t, through whatever faults are injected

The same node runs under the lockstep clock (the embedded run, or a process paced by the
firmware's torque commands) and the real-time clock.  It keeps no history of its own: what a run
wants to keep, it observes."""
from __future__ import annotations

import time
from collections import deque

import numpy as np

from hal.bus import Port, Schedule
from hal.drivers import Mounting
from sim_plant.model import PlantModel
from sim_plant.observers import Observer
from sim_plant.hub import HubConfig, make_plant

from .accelerometer import AccelConfig, TipAccelerometer
from .drivers import DriverConfig, make_driver
from .injection import Injection, Injector
from .strain_amp import GaugeConfig, StrainAmp

DELAY_TICKS = 5  # the delay fault holds device frames this many periods
FLOOD_PER_TICK = 20  # frames the frame-flood fault adds a tick
# A device whose reading does not fit its frame's signal sends full scale and says so in its status
# signal (an amplifier's OVERRANGE, a drive's FAULT), as real converters do; the codec never clips.
OVERRANGE_STATUS = {"MotorFeedback": ("DriverStatus", "FAULT"), "StrainSample": ("AmpStatus", "OVERRANGE"),
                    "TipAccel": ("AccelStatus", "OVERRANGE")}


class RigNode:
    def __init__(self, port: Port, model: PlantModel, dt: float, driver: DriverConfig = DriverConfig(),
                 gauges: tuple[GaugeConfig, ...] = (GaugeConfig(),), accel: AccelConfig = AccelConfig(), seed: int = 0,
                 injections: tuple[Injection, ...] = (), mounting: Mounting = Mounting(), bus_bitrate: int = 1_000_000,
                 pace_s: float | None = None, faults_from_enable: bool = False, hub: HubConfig = HubConfig()):
        """pace_s: lockstep across processes, read() waits up to this long (wall clock) for the
        firmware's torque command before the plant steps.  faults_from_enable: injected faults
        are timed from the drive's first enabling (a rig process, which cannot see when the
        firmware starts regulating); else the caller starts them (start_faults).  hub: the hub
        motor's drive train (sim_plant.hub): every drive's torque goes through it."""
        self.port = port
        self.model = model
        self.plant = make_plant(model, hub)
        self.dt = dt
        self.driver_cfg = driver
        self.driver = make_driver(driver, mounting, port.codec, bus_bitrate)
        if hasattr(self.driver, "attach"):  # a drive with its own protocol stack (CANopen) joins the port itself
            self.driver.attach(port)
        self.rng = np.random.default_rng(seed)
        self.strain = StrainAmp(gauges, model, self.rng)
        self.accel = TipAccelerometer(accel, model, self.rng)
        self.tx = list(self.driver.tx) + [self.strain.message, self.accel.message]
        # each device's own cycle: a configured drive's (the simulated ODrive's rates), else the DBC's
        own = getattr(self.driver, "cycles_s", {})
        cycles = {n: own[n] if n in own else port.codec.spec(n).cycle_s for n in self.tx}
        self._every_step = [n for n in self.tx if (cycles[n] or 0) <= dt + 1e-12]
        self.schedule = Schedule(port.codec, self.tx, cycles=cycles)
        self._planned = Injector(injections, self.driver.joint_message)
        self.faults = Injector(joint_message=self.driver.joint_message)  # none until started
        self.faults_from_enable = faults_from_enable
        self.enabled_at: float | None = None  # rig time of the drive's first enabling
        self.observers: list[Observer] = []
        self.setpoint: float | None = None  # the firmware's, when its FwSetpoint is heard (a rig process scores against it)
        self.commands_taken = 0  # torque commands taken on the last read
        self.k = 0
        self.pace_s = pace_s
        self.idle = False  # paced: no command came within pace_s
        self._published = False
        self._last_payload: dict[str, tuple[int, bytes]] = {}
        self._delayed: deque = deque()

    @property
    def t(self) -> float:
        return self.k * self.dt

    def start_faults(self, t0: float) -> None:
        """Arm the injected faults, timed from t0 on the rig's clock (the start of regulation)."""
        self.faults = self._planned.shifted(t0)

    # ---- the loop's roles -------------------------------------------------------------------
    def read(self, t: float, period: float) -> None:
        if self.pace_s is not None and self._published:
            self.idle = not self._wait_for_command()
            if self.idle:
                self.commands_taken = 0
                return
        self.take_frames()

    def _paced_step(self) -> bool:
        """Paced by the commands: a tick steps (one period, whatever the loop's clock) and publishes
        only when a torque command came; other frames (a setpoint) are taken without a step."""
        return not self._published or self.commands_taken > 0

    def update(self, t: float, period: float, _inputs=None) -> None:
        if self.pace_s is None:
            self.step_to(t)
        elif self._published and self.commands_taken:
            self.step_to(self.t + self.dt)

    def write(self, t: float, period: float, _command=None) -> None:
        if self.pace_s is None or self._paced_step():
            self.publish(force=self.pace_s is not None)

    def advance_to(self, t: float) -> None:
        """One tick of the rig at t (read, update, write), for a caller that is its own loop."""
        self.read(t, self.dt)
        self.update(t, self.dt)
        self.write(t, self.dt)

    def note_overruns(self, consecutive: int) -> None:
        pass  # the devices have no overrun policy: their frames are late, the firmware's checks say so

    # ---- the cycle ---------------------------------------------------------------------------
    def _wait_for_command(self) -> bool:
        """Lockstep across processes: block until a frame is pending (the firmware's command of
        this tick), up to pace_s of wall time."""
        deadline = time.monotonic() + self.pace_s
        while not self.port.wait(min(0.05, max(0.0, deadline - time.monotonic()))):
            if time.monotonic() >= deadline:
                return False
        return True

    def take_frames(self) -> int:
        """Apply every pending command frame; returns how many torque commands came."""
        n = 0
        deaf = self.faults.on("deaf", self.t)
        cmd = self.driver.command_message
        for name, v in self.port.poll(self.t):
            if name == "FwSetpoint":
                self.setpoint = float(v["SetpointFw"])
                continue
            if deaf and name == cmd:
                continue
            self.driver.on_frame(name, v, self.t)
            n += name == cmd
        if hasattr(self.driver, "take_syncs"):  # a SYNC-driven drive's cycles (its frames went to its own stack)
            n += self.driver.take_syncs()
        self.commands_taken = n
        if self.enabled_at is None and self.driver.enabled:
            self.enabled_at = self.t  # before the first enabled step
            if self.faults_from_enable:
                self.start_faults(self.t)
        return n

    def step_to(self, t: float) -> None:
        dt = self.dt
        plant = self.plant
        while (now := self.k * dt) + 0.5 * dt <= t:
            tau = self.driver.torque(now, plant.theta, plant.thetadot)
            for ob in self.observers:
                ob(now, plant.x, tau)
            plant.step(tau, dt)
            self.k += 1

    def finish(self) -> None:
        """The observers' last sample: the state after the last step, with the last torque."""
        for ob in self.observers:
            ob(self.t, self.plant.x, self.plant.tau)

    def publish(self, force: bool = False) -> None:
        """Send the frames due at the rig's time (with force, every per-tick frame too: one per
        lockstep step; slower ones such as the ODrive's Heartbeat keep their cycle)."""
        self._published = True
        due = self.schedule.due_now(self.t)
        names = list(dict.fromkeys(self._every_step + due)) if force else due
        for name in names:
            self._emit(name, *self.port.codec.encode(name, self._at_full_scale(name, self.sample(name))))
        if hasattr(self.driver, "publish"):  # a SYNC-driven drive answers the SYNCs it took, sampled now
            self.driver.publish(self.t, self.plant.theta, self.plant.thetadot)
        if not self.faults:
            return
        if self.faults.on("flood", self.t):
            self._flood()
        if self._delayed and not self.faults.on("delay", self.t):
            while self._delayed:  # the late frames arrive when the delay ends
                self.port.send_raw(*self._delayed.popleft(), self.t)

    def _emit(self, name: str, fid: int, payload: bytes) -> None:
        """Send one device frame through whatever faults are injected."""
        f, t = self.faults, self.t
        if not f:
            self._last_payload[name] = (fid, payload)
            self.port.send_raw(fid, payload, t)
            return
        if f.on("silence", t, name):
            return
        if f.on("freeze", t, name) and name in self._last_payload:
            fid, payload = self._last_payload[name]  # stuck: the very same bytes, counter included
        self._last_payload[name] = (fid, payload)
        if f.on("corrupt", t):
            payload = bytes([payload[0] ^ 0xA5]) + payload[1:]
        for _ in range(2 if f.on("duplicate", t) else 1):
            if f.on("delay", t):
                self._delayed.append((fid, payload))
                if len(self._delayed) > DELAY_TICKS * len(self.tx):
                    self.port.send_raw(*self._delayed.popleft(), t)
            else:
                self.port.send_raw(fid, payload, t)

    def _flood(self) -> None:
        for _ in range(FLOOD_PER_TICK):
            fid = int(self.rng.integers(0, 0x800))
            data = bytes(self.rng.integers(0, 256, size=int(self.rng.integers(0, 9)), dtype=np.uint8))
            self.port.send_raw(fid, data, self.t)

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

    def sample(self, name: str) -> dict[str, float]:
        p = self.plant
        if name in self.driver.tx:
            noise = self.driver_cfg.velocity_noise_rad_s
            vel = p.thetadot + (self.rng.normal(0.0, noise) if noise and name == self.driver.joint_message else 0.0)
            return self.driver.sample(name, p.theta, vel)
        if name == self.strain.message:
            return self.strain.sample(p.x, p.tau, self.t, self.faults)
        return self.accel.sample(p.x, p.tau)
