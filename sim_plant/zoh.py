"""Stepping the plant over a sample period with the torque held (zero-order hold): exactly, by the
matrix exponential, or by scipy's solve_ivp (the baseline the exact step is measured against)."""
from __future__ import annotations

import numpy as np

from .model import PlantModel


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
