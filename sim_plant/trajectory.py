"""A closed-loop trajectory on a time grid and the metrics of `flexrig paper`."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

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
        e = self.theta - self.theta_f
        v = self.model.energy(self.X) + 0.5 * self.kp * e**2
        if self.integrals.size:
            v = v + 0.5 * self.integrals**2 @ np.asarray(self.kf)
        return v


def settle_time(t: np.ndarray, err: np.ndarray, band: float) -> float:
    """Earliest time after which |err| <= band until the end (the end time if it never settles
    before the last sample, 0 if always inside)."""
    outside = np.nonzero(np.abs(err) > band)[0]
    if outside.size == 0:
        return float(t[0])
    last = outside[-1]
    return float(t[min(last + 1, len(t) - 1)])


def max_increase(v: np.ndarray) -> float:
    """max over t of V(t) - min_{s <= t} V(s): how far V ever climbs above its running minimum."""
    return float(np.max(v - np.minimum.accumulate(v)))


def overshoot_pct(angle: np.ndarray, target: float) -> float:
    """max(0, max_t angle/target - 1) * 100: how far past the target (in its direction) it went."""
    if target == 0:
        return 0.0
    return float(max(0.0, np.max(angle / target) - 1.0) * 100.0)


def metrics(tr: Trajectory) -> dict[str, float]:
    tf = tr.theta_f
    band = 0.02 * abs(tf)
    tip = tr.tip_angle
    return {
        "theta_settle_s": settle_time(tr.t, tr.theta - tf, band),
        "tip_settle_s": settle_time(tr.t, tip - tf, band),
        "tip_overshoot_pct": overshoot_pct(tip, tf),
        "peak_base_strain": float(np.max(np.abs(tr.base_strain))),
        "peak_torque": float(np.max(np.abs(tr.tau))),
        "final_theta_error": float(abs(tr.theta[-1] - tf)),
        "lyapunov_max_increase": max_increase(tr.lyapunov),
    }


METRIC_KEYS = tuple(
    ["theta_settle_s", "tip_settle_s", "tip_overshoot_pct", "peak_base_strain", "peak_torque", "final_theta_error", "lyapunov_max_increase"]
)
