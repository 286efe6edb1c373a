"""The metrics of a regulation run (the paper study's table), defined once and computed online:
each sample updates a small state vector, so a run of any length needs no history.

    theta_settle_s, tip_settle_s  from the first sample until |err| <= 2 % of |theta_f| for good:
                                  the time after the last sample outside the band (0 if none was,
                                  the end time if the last one was)
    tip_overshoot_pct             max(0, max tip/theta_f - 1) * 100 (0 for theta_f = 0)
    peak_base_strain, peak_torque the largest |y''(0)| and |tau|
    final_theta_error             |theta - theta_f| at the last sample
    lyapunov_max_increase         max over t of V(t) - min_{s <= t} V(s)

The update and result functions are plain scalar code: Python runs them as they are (rig, runs,
Trajectory.metrics) and the compiled sweep kernels compile these same functions with numba."""
from __future__ import annotations

import math

KEYS = ("theta_settle_s", "tip_settle_s", "tip_overshoot_pct", "peak_base_strain", "peak_torque", "final_theta_error",
        "lyapunov_max_increase")
BAND = 0.02  # settling band, a fraction of |theta_f|

# the state vector: indices
_N, _LAST_TH, _LAST_TIP, _MAX_RATIO, _PEAK_S, _PEAK_T, _VMIN, _VRISE, _LAST_ERR = range(9)
SIZE = 9


def start(m) -> None:
    """Reset a state vector (length SIZE: a list, or a float array in a kernel) for a new run."""
    m[_N] = 0.0
    m[_LAST_TH] = -1.0
    m[_LAST_TIP] = -1.0
    m[_MAX_RATIO] = -math.inf
    m[_PEAK_S] = 0.0
    m[_PEAK_T] = 0.0
    m[_VMIN] = math.inf
    m[_VRISE] = 0.0
    m[_LAST_ERR] = math.nan


def observe(m, theta: float, tip: float, strain: float, tau: float, v: float, theta_f: float) -> None:
    """One sample: hub angle, tip angle p(L)/L, base strain y''(0), torque and V."""
    k = m[_N]
    band = BAND * abs(theta_f)
    if abs(theta - theta_f) > band:
        m[_LAST_TH] = k
    if abs(tip - theta_f) > band:
        m[_LAST_TIP] = k
    if theta_f != 0.0:
        m[_MAX_RATIO] = max(m[_MAX_RATIO], tip / theta_f)
    m[_PEAK_S] = max(m[_PEAK_S], abs(strain))
    m[_PEAK_T] = max(m[_PEAK_T], abs(tau))
    m[_VMIN] = min(m[_VMIN], v)
    m[_VRISE] = max(m[_VRISE], v - m[_VMIN])
    m[_LAST_ERR] = abs(theta - theta_f)
    m[_N] = k + 1.0


def result(m, dt: float, theta_f: float, out) -> None:
    """The metrics, in KEYS order, into out (samples dt apart, the first at t = 0).  A settling
    time is the time of the sample after the last one outside the band (calls only what numba
    compiles with the kernels: no helper functions)."""
    last_th, last_tip, end = m[_LAST_TH], m[_LAST_TIP], m[_N] - 1.0
    out[0] = 0.0 if last_th < 0.0 else min(last_th + 1.0, end) * dt
    out[1] = 0.0 if last_tip < 0.0 else min(last_tip + 1.0, end) * dt
    out[2] = max(0.0, m[_MAX_RATIO] - 1.0) * 100.0 if theta_f != 0.0 else 0.0
    out[3] = m[_PEAK_S]
    out[4] = m[_PEAK_T]
    out[5] = m[_LAST_ERR]
    out[6] = m[_VRISE]


class OnlineMetrics:
    """The metrics of a run as it goes: O(1) memory.  v is None when V is not known (a rig
    process does not see the firmware's accumulators): lyapunov_max_increase is then None."""

    def __init__(self, theta_f: float, dt: float):
        self.theta_f, self.dt = theta_f, dt
        self.m = [0.0] * SIZE  # (a list: Python indexes it faster than an array; the kernels pass arrays)
        self.has_v = True
        start(self.m)

    def observe(self, theta: float, tip: float, strain: float, tau: float, v: float | None = None) -> None:
        if v is None:
            self.has_v, v = False, 0.0
        observe(self.m, theta, tip, strain, tau, v, self.theta_f)

    @property
    def samples(self) -> int:
        return int(self.m[_N])

    def result(self) -> dict[str, float | None]:
        out = [0.0] * len(KEYS)
        result(self.m, self.dt, self.theta_f, out)
        d = {k: float(v) for k, v in zip(KEYS, out)}
        if not self.has_v:
            d["lyapunov_max_increase"] = None
        return d
