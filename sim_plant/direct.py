"""The direct rig: the plant as the firmware loop's hardware, in-process, with no bus.

read() samples the plant's true state at the tick (the acceleration channel sees the torque held
over the previous period), optionally through a sensor model; write() applies the torque and
advances the plant one exact ZOH step.  This is the fast path for studies; the virtual rig on the
bus (the `rig` package) steps the same ZohPlant."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from firmware_model import Command, Firmware, FirmwareConfig, Inputs, Loop, SimulatedClock

from .model import OutputMap, PlantModel
from .observers import History, Observer, RegulationObserver
from .trajectory import Trajectory
from .hub import HubConfig, make_plant
from .zoh import ZohPlant

SensorModel = Callable[[float, float, tuple[float, ...]], tuple[float, float, tuple[float, ...]]]
ActuatorModel = Callable[[float], float]


class DirectRig:
    """Hardware role for Loop: ideal (or modelled) sensors on a ZohPlant; the observers see the
    true state of every tick and the torque held over it."""

    def __init__(self, plant: ZohPlant, outputs: Sequence[OutputMap], sensor: SensorModel | None = None,
                 actuator: ActuatorModel | None = None):
        self.plant = plant
        self.outputs = list(outputs)
        self.sensor = sensor
        self.actuator = actuator
        self.observers: list[Observer] = []
        self._t_next = 0.0

    def read(self, t: float, period: float) -> Inputs:
        p = self.plant
        f = tuple(m(p.x, p.tau) for m in self.outputs)
        theta, thetadot = p.theta, p.thetadot
        if self.sensor is not None:
            theta, thetadot, f = self.sensor(theta, thetadot, f)
        return Inputs(theta, thetadot, 0.0, f, (0.0,) * len(f))

    def write(self, t: float, period: float, command: Command) -> None:
        tau = command.torque_nm if self.actuator is None else self.actuator(command.torque_nm)
        for ob in self.observers:
            ob(t, self.plant.x, tau)
        self.plant.step(tau, period)
        self._t_next = t + period

    def finish(self) -> None:
        """The observers' last sample: the state after the last step, with the last torque."""
        for ob in self.observers:
            ob(self._t_next, self.plant.x, self.plant.tau)


class Regulation:
    """What a run shows of its regulation, whatever ran it (the direct rig, the rig on the bus):
    its online metrics and, for runs with history, its records and trajectory from the first
    regulation tick.  Needs firmware, loop, observer, history, start and plant_model."""

    firmware: Firmware
    loop: Loop
    observer: RegulationObserver
    history: History | None
    start: int  # the tick regulation started on (after the zeroing window)

    @property
    def plant_model(self) -> PlantModel:
        raise NotImplementedError

    @property
    def records(self):
        """The firmware's records of the regulation (history runs), aligned with the trajectory."""
        return self.firmware.records[self.start:]

    @property
    def metrics(self) -> dict:
        return self.observer.result()

    @property
    def trajectory(self) -> Trajectory:
        """The regulation's every sample (history runs only), t = 0 at its first tick."""
        if self.history is None:
            raise ValueError("this run kept no history (run it with history=True)")
        return history_trajectory(self.history, self.firmware, self.loop.period, self.start, self.plant_model)


@dataclass
class DirectRun(Regulation):
    firmware: Firmware
    loop: Loop
    rig: DirectRig
    observer: RegulationObserver
    history: History | None = None
    start: int = 0

    @property
    def plant_model(self) -> PlantModel:
        return self.rig.plant.model


def channel_outputs(model: PlantModel, config: FirmwareConfig) -> list[OutputMap]:
    return [model.output(c.kind, c.location_m) for c in config.gains.channels]


def run_direct(model: PlantModel, config: FirmwareConfig, duration_s: float, sensor: SensorModel | None = None,
               x0: np.ndarray | None = None, progress: Callable[[int], None] | None = None,
               actuator: ActuatorModel | None = None, plant: ZohPlant | None = None, history: bool = True,
               hub: HubConfig | None = None) -> DirectRun:
    """Boot, arm and run the firmware against the ZOH plant: its zeroing window (zero_window_s,
    the plant at rest unless x0 says otherwise), then duration_s of regulation.  The metrics are
    online; with history (studies, tests) the trajectory and `records` keep every tick of the
    regulation, from its first (t = 0 of the trajectory).  hub: the hub motor's drive train
    (sim_plant.hub), stepped as the rig on the bus steps it."""
    fw = Firmware(config)
    fw.record = history
    fw.boot()
    fw.arm()
    rig = DirectRig(plant or make_plant(model, hub or HubConfig(), x0), channel_outputs(model, config), sensor, actuator)
    loop = Loop(fw, rig, SimulatedClock(), config.rate_hz, keep=None if history else 10_000)
    g = fw.gains
    observer = RegulationObserver(model, g.kp_nm_per_rad, g.kf, started=lambda: fw.running_since, setpoint=lambda: fw.theta_f,
                                  controller=lambda: fw.law_state.integrals, dt=loop.period, capacity=2)
    rig.observers.append(observer)
    hist = History() if history else None
    if hist is not None:
        rig.observers.append(hist)
    ticks = int(round(duration_s * config.rate_hz))
    loop.run(ticks=config.zero_ticks + ticks, progress=progress)
    rig.finish()
    return DirectRun(fw, loop, rig, observer, hist, regulation_start(fw, loop.period))


def regulation_start(fw: Firmware, period: float) -> int:
    """The index of the first RUNNING tick since the arm (0 if the firmware never ran)."""
    return 0 if fw.running_since is None else int(round(fw.running_since / period))


def history_trajectory(history: History, fw: Firmware, period: float, start: int, model: PlantModel) -> Trajectory:
    """Every sample from tick `start` on (t = 0 there; the last sample is the state after the last
    tick), with the accumulators the firmware used at each."""
    _, X, tau = history.arrays()
    I = firmware_integrals(fw, len(X) - start, start)
    n = min(len(X) - start, len(I))
    g = fw.gains
    return Trajectory(model, np.arange(n) * period, X[start:start + n], tau[start:start + n], I[:n], g.kp_nm_per_rad, g.kf, fw.theta_f)


def firmware_integrals(fw: Firmware, n_points: int, start: int = 0) -> np.ndarray:
    """The accumulators the firmware used at each tick from `start`, the last repeated for the
    final state (the trajectories carry one point more than there are ticks)."""
    rec = fw.records[start:]
    I = np.array([r.integrals for r in rec]).reshape(len(rec), len(fw.gains.channels))
    I = np.vstack([I, I[-1:]]) if len(I) else np.zeros((0, len(fw.gains.channels)))
    return I[:n_points]
