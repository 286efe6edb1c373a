"""The stability invariants as functions of a run, shared by the tests and the studies."""
from __future__ import annotations

import numpy as np

from .direct import DirectRun


def discrete_identity(run: DirectRun) -> tuple[np.ndarray, np.ndarray]:
    """(V[k+1] - V[k], right side of the exact per-tick identity) for every tick of a direct run.

    Right side: -kv thetadot[k] dtheta[k] + 1/2 (kp + sum kf_i f_i[k]^2) dtheta[k]^2
    + (tau[k] - tau_raw[k]) dtheta[k], with the samples the firmware actually used.  Equal to
    floating-point accuracy on the undamped ZOH plant; damping makes the left side smaller."""
    tr, fw = run.trajectory, run.firmware
    g = fw.gains
    rec = run.records
    n = len(rec) - 1
    V = tr.lyapunov[: n + 1]
    f = np.array([r.f for r in rec[:n]]).reshape(n, len(g.kf))
    v = np.array([r.thetadot_rad_s for r in rec[:n]])
    raw = np.array([r.tau_raw_nm for r in rec[:n]])
    tau = np.array([r.tau_nm for r in rec[:n]])
    dth = np.diff(tr.theta)[:n]
    rhs = -g.kv_nms_per_rad * v * dth + 0.5 * (g.kp_nm_per_rad + (f**2) @ np.asarray(g.kf, dtype=float)) * dth**2 + (tau - raw) * dth
    return np.diff(V), rhs


def sampled_rise_bound(run: DirectRun) -> tuple[np.ndarray, np.ndarray]:
    """(V[k+1] - V[k], its bound) inside the sampled-data condition.

    From the identity, with r = dtheta - thetadot dt and margin m = 1 - c dt / (2 kv) > 0,
    c = kp + sum kf f^2 (maximising over thetadot):

        V[k+1] - V[k] <= (kv r^2 / dt) (1 + 1 / (4 m))

    and r = O(dt^2), so inside the condition V can rise by O(dt^3) per tick at most (only where
    the velocity reverses within a tick); outside it (m < 0) the bound is void."""
    tr, fw = run.trajectory, run.firmware
    g = fw.gains
    rec = run.records
    n = len(rec) - 1
    dt = fw.config.period_s
    dV, _ = discrete_identity(run)
    v = np.array([r.thetadot_rad_s for r in rec[:n]])
    m = np.array([r.dt_margin for r in rec[:n]])
    r = np.diff(tr.theta)[:n] - v * dt
    bound = np.where(m > 0, g.kv_nms_per_rad * r**2 / dt * (1.0 + 1.0 / (4.0 * np.maximum(m, 1e-300))), np.inf)
    return dV, bound
