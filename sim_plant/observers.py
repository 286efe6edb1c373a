"""What a run keeps of the plant's samples (t, state, torque held over the step), handed over by
whatever steps the plant (the virtual rig on the bus, the direct rig): in memory that does not grow
with the run's length, the regulation's metrics online (sim_plant.metrics) and a decimated trace
of fixed size for plots; or, for studies and tests, every sample (History)."""
from __future__ import annotations

import math
from typing import Callable

import numpy as np

from firmware_model.law import v_ctrl

from .metrics import OnlineMetrics
from .model import PlantModel
from .trajectory import Trajectory

Observer = Callable[[float, np.ndarray, float], None]  # (t, plant state [q, q'], torque held over the step)


class History:
    """Every sample (studies and tests; a long run observes online instead)."""

    def __init__(self):
        self.t: list[float] = []
        self.X: list[np.ndarray] = []
        self.tau: list[float] = []

    def __call__(self, t: float, x: np.ndarray, tau: float) -> None:
        self.t.append(t)
        self.X.append(x.copy())
        self.tau.append(tau)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return np.array(self.t), np.array(self.X), np.array(self.tau)


class DecimatedTrace:
    """At most `capacity` rows of a signal of any length: every sample until it is full, then every
    second one of those and every second new one, and so on (the stride doubles), so the trace
    always spans the whole run at an even spacing."""

    def __init__(self, width: int, capacity: int = 4096):
        if capacity < 2 or capacity % 2:
            raise ValueError(f"capacity must be an even number >= 2, got {capacity}")
        self.rows = np.empty((capacity, width))
        self.n = 0
        self.stride = 1
        self._skip = 0

    def append(self, row) -> None:
        if self._skip:
            self._skip -= 1
            return
        if self.n == len(self.rows):
            self.rows[: self.n // 2] = self.rows[0 : self.n : 2]
            self.n //= 2
            self.stride *= 2
        self.rows[self.n] = row
        self.n += 1
        self._skip = self.stride - 1

    def array(self) -> np.ndarray:
        return self.rows[: self.n].copy()


class RegulationObserver:
    """Observes the rig's samples from the start of regulation: the metrics online and a trace
    for the run's plot (t from the start, state, torque, the firmware's accumulators).

    started() gives the rig time regulation started at (None: not yet); setpoint() the setpoint
    now (a change starts the metrics afresh: they are those of the last step); controller() the
    firmware's accumulators used at the sample, or None where the firmware is not in the same
    process (V unknown: lyapunov_max_increase None)."""

    def __init__(self, model: PlantModel, kp: float, kf: tuple[float, ...], started: Callable[[], float | None],
                 setpoint: Callable[[], float], controller: Callable[[], tuple[float, ...]] | None = None, dt: float = 1e-3,
                 capacity: int = 4096):
        self.model, self.kp, self.kf = model, kp, np.asarray(kf, dtype=float)
        self.started, self.setpoint, self.controller = started, setpoint, controller
        self.dt = dt
        n = model.n_dof
        L = model.params.length_m
        tip = np.zeros(2 * n)
        tip[:n] = model._q_row(L, 0)
        tip[0] = L
        self._tip = tip / L
        self._strain = np.zeros(2 * n)
        self._strain[:n] = model._q_row(0.0, 2)
        self._H = np.zeros((2 * n, 2 * n))
        self._H[:n, :n], self._H[n:, n:] = 0.5 * model.K, 0.5 * model.M
        self.trace = DecimatedTrace(1 + 2 * n + 1 + len(self.kf), capacity)
        self.metrics: OnlineMetrics | None = None
        self.t0 = None
        self._theta_f = math.nan

    def __call__(self, t: float, x: np.ndarray, tau: float) -> None:
        t0 = self.started()
        if t0 is None or t < t0 - 1e-12:
            return
        theta_f = self.setpoint()
        if self.metrics is None or theta_f != self._theta_f:
            self.metrics, self._theta_f, self.t0 = OnlineMetrics(theta_f, self.dt), theta_f, t
        integrals = self.controller() if self.controller is not None else ()
        v = None
        if self.controller is not None:
            v = float(x @ self._H @ x) + v_ctrl(self.kp, float(x[0]) - theta_f, float(np.dot(self.kf, np.square(integrals))) if len(integrals) else 0.0)
        self.metrics.observe(float(x[0]), float(self._tip @ x), float(self._strain @ x), tau, v)
        self.trace.append((t - self.t0, *x, tau, *(integrals or (0.0,) * len(self.kf))))

    def result(self) -> dict:
        return self.metrics.result() if self.metrics is not None else {}

    def plot_trajectory(self) -> Trajectory | None:
        """The trace as a Trajectory (decimated), for plots."""
        rows = self.trace.array()
        if not len(rows):
            return None
        n2 = 2 * self.model.n_dof
        return Trajectory(self.model, rows[:, 0], rows[:, 1:1 + n2], rows[:, 1 + n2], rows[:, 2 + n2:], self.kp, tuple(self.kf), self._theta_f)
