"""The direct rig: the plant as the firmware loop's hardware, in-process, with no bus.

read() samples the plant's true state at the tick (the acceleration channel sees the torque held
over the previous period), optionally through a sensor model; write() applies the torque and
advances the plant one exact ZOH step.  This is the fast path for studies; the CAN rig
(sim_plant.rig) wraps the same stepping."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from firmware_model import Command, Firmware, FirmwareConfig, Inputs, Loop, SimulatedClock

from .model import OutputMap, PlantModel
from .trajectory import Trajectory

SensorModel = Callable[[float, float, tuple[float, ...]], tuple[float, float, tuple[float, ...]]]
ActuatorModel = Callable[[float], float]


class ZohPlant:
    """The plant state and its exact ZOH step; the discretisation is cached per period.

    The state lives in an augmented vector [x, tau] so that a step is one matrix-vector product
    with [Ad | Bd] (half the cost of Ad @ x + Bd * tau for these small systems)."""

    def __init__(self, model: PlantModel, x0: np.ndarray | None = None):
        self.model = model
        n2 = 2 * model.n_dof
        self._xa = np.zeros(n2 + 1)
        if x0 is not None:
            self._xa[:n2] = x0
        self._zoh: dict[float, np.ndarray] = {}
        self._dt = None  # the period of the cached discretisation below

    @property
    def x(self) -> np.ndarray:
        """The plant state [q, q'] (a view: writing into it changes the plant)."""
        return self._xa[:-1]

    @x.setter
    def x(self, value) -> None:
        self._xa[:-1] = value

    @property
    def tau(self) -> float:
        """The torque held over the last step."""
        return float(self._xa[-1])

    @tau.setter
    def tau(self, value: float) -> None:
        self._xa[-1] = value

    def step(self, tau: float, dt: float) -> None:
        if dt != self._dt:  # a new period (rare: an overrun, or another rate)
            key = round(dt, 12)
            if key not in self._zoh:
                Ad, Bd = self.model.zoh(dt)
                self._zoh[key] = np.hstack([Ad, Bd[:, None]])
            self._AB = self._zoh[key]
            self._dt = dt
        xa = self._xa
        xa[-1] = tau
        xa[:-1] = self._AB @ xa

    @property
    def theta(self) -> float:
        return float(self.x[0])

    @property
    def thetadot(self) -> float:
        return float(self.x[self.model.n_dof])


class IvpPlant(ZohPlant):
    """The same plant stepped by scipy's solve_ivp over each held-torque interval (the paper's
    adaptive RK4(5) by default): the baseline the exact ZOH step is measured against."""

    def __init__(self, model: PlantModel, x0: np.ndarray | None = None, method: str = "RK45", rtol: float = 1e-6, atol: float = 1e-9):
        super().__init__(model, x0)
        self.method, self.rtol, self.atol = method, rtol, atol

    def step(self, tau: float, dt: float) -> None:
        from scipy.integrate import solve_ivp

        A, B = self.model.A, self.model.B
        sol = solve_ivp(lambda t, x: A @ x + B * tau, (0.0, dt), self.x, method=self.method, rtol=self.rtol, atol=self.atol)
        self.tau = tau
        self.x = sol.y[:, -1].copy()


class DirectRig:
    """Hardware role for Loop: ideal (or modelled) sensors on a ZohPlant; records the true state."""

    def __init__(self, plant: ZohPlant, outputs: Sequence[OutputMap], sensor: SensorModel | None = None,
                 actuator: ActuatorModel | None = None):
        self.plant = plant
        self.outputs = list(outputs)
        self.sensor = sensor
        self.actuator = actuator
        self.t: list[float] = []
        self.X: list[np.ndarray] = []
        self.tau: list[float] = []

    def read(self, t: float, period: float) -> Inputs:
        p = self.plant
        f = tuple(m(p.x, p.tau) for m in self.outputs)
        theta, thetadot = p.theta, p.thetadot
        if self.sensor is not None:
            theta, thetadot, f = self.sensor(theta, thetadot, f)
        return Inputs(theta, thetadot, 0.0, f, (0.0,) * len(f))

    def write(self, t: float, period: float, command: Command) -> None:
        tau = command.torque_nm if self.actuator is None else self.actuator(command.torque_nm)
        self.t.append(t)
        self.X.append(self.plant.x.copy())
        self.tau.append(tau)
        self.plant.step(tau, period)


@dataclass
class DirectRun:
    trajectory: Trajectory  # the regulation, from its first tick
    firmware: Firmware
    loop: Loop
    rig: DirectRig
    start: int = 0  # the tick regulation started on (after the zeroing window)

    @property
    def records(self):
        """The firmware's records of the regulation, aligned with the trajectory."""
        return self.firmware.records[self.start:]


def channel_outputs(model: PlantModel, config: FirmwareConfig) -> list[OutputMap]:
    return [model.output(c.kind, c.location_m) for c in config.gains.channels]


def run_direct(model: PlantModel, config: FirmwareConfig, duration_s: float, sensor: SensorModel | None = None,
               x0: np.ndarray | None = None, progress: Callable[[int], None] | None = None,
               actuator: ActuatorModel | None = None, plant: ZohPlant | None = None) -> DirectRun:
    """Boot, arm and run the firmware against the ZOH plant: its zeroing window (zero_window_s,
    the plant at rest unless x0 says otherwise), then duration_s of regulation.  The trajectory
    and `records` are the regulation's, from its first tick (t = 0 of the trajectory)."""
    fw = Firmware(config)
    fw.boot()
    fw.arm()
    rig = DirectRig(plant or ZohPlant(model, x0), channel_outputs(model, config), sensor, actuator)
    loop = Loop(fw, rig, SimulatedClock(), config.rate_hz)
    ticks = int(round(duration_s * config.rate_hz))
    loop.run(ticks=config.zero_ticks + ticks, progress=progress)
    start = regulation_start(fw, loop.period)
    return DirectRun(direct_trajectory(rig, fw, loop.period, start), fw, loop, rig, start)


def regulation_start(fw: Firmware, period: float) -> int:
    """The index of the first RUNNING tick since the arm (0 if the firmware never ran)."""
    return 0 if fw.running_since is None else int(round(fw.running_since / period))


def direct_trajectory(rig: DirectRig, fw: Firmware, period: float, start: int = 0) -> Trajectory:
    """The true-state trajectory at the tick instants from tick `start` on (t = 0 there), plus the
    final state one period later."""
    n = len(rig.t) - start
    t = np.arange(n + 1) * period
    X = np.array(rig.X[start:] + [rig.plant.x.copy()])
    tau = np.array(rig.tau[start:] + [rig.tau[-1]])
    g = fw.gains
    return Trajectory(rig.plant.model, t, X, tau, firmware_integrals(fw, len(t), start), g.kp_nm_per_rad, g.kf, fw.theta_f)


def firmware_integrals(fw: Firmware, n_points: int, start: int = 0) -> np.ndarray:
    """The accumulators the firmware used at each tick from `start`, the last repeated for the
    final state (the trajectories carry one point more than there are ticks)."""
    rec = fw.records[start:]
    I = np.array([r.integrals for r in rec]).reshape(len(rec), len(fw.gains.channels))
    I = np.vstack([I, I[-1:]]) if len(I) else np.zeros((0, len(fw.gains.channels)))
    return I[:n_points]
