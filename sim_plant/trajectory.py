"""A closed-loop trajectory on a time grid and the metrics of `flexrig paper`."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from firmware_model.law import v_ctrl

from .metrics import KEYS, OnlineMetrics
from .model import PlantModel


@dataclass(frozen=True, eq=False)
class Trajectory:
    model: PlantModel
    t: np.ndarray  # (T,) s
    X: np.ndarray  # (T, 2n) plant state
    tau: np.ndarray  # (T,) N m applied
    integrals: np.ndarray  # (T, N) the controller's I_i (as used for V)
    kp: float
    kf: tuple[float, ...]
    theta_f: float

    @property
    def theta(self) -> np.ndarray:
        return self.X[:, 0]

    @property
    def thetadot(self) -> np.ndarray:
        return self.X[:, self.model.n_dof]

    @property
    def tip_angle(self) -> np.ndarray:
        """p(L, t) / L in rad."""
        return self.model.tip_position(self.X) / self.model.params.length_m

    @property
    def base_strain(self) -> np.ndarray:
        """y''(0, t) in 1/m."""
        return self.model.base_moment(self.X) / self.model.params.flexural_rigidity_nm2

    @property
    def lyapunov(self) -> np.ndarray:
        """V of (11) / Remark 7: E_k + E_p + kp/2 (theta - theta_f)^2 + sum kf_i/2 I_i^2."""
        v_int = self.integrals**2 @ np.asarray(self.kf) if self.integrals.size else 0.0
        return self.model.energy(self.X) + v_ctrl(self.kp, self.theta - self.theta_f, v_int)


def metrics(tr: Trajectory) -> dict[str, float]:
    """The run's metrics (sim_plant.metrics: their one definition) over the trajectory's samples."""
    m = OnlineMetrics(tr.theta_f, float(tr.t[1] - tr.t[0]) if len(tr.t) > 1 else 0.0)
    for th, tip, strain, tau, v in zip(tr.theta.tolist(), tr.tip_angle.tolist(), tr.base_strain.tolist(), tr.tau.tolist(), tr.lyapunov.tolist()):
        m.observe(th, tip, strain, tau, v)
    return m.result()


METRIC_KEYS = KEYS
