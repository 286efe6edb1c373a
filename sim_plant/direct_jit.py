"""The direct run compiled with numba: the firmware's healthy tick and the exact ZOH
step in one numba loop, for long studies.  The Python firmware object stays the reference.

Scope: ideal sensors (no sensor or actuator model), a torque limit set, and a plant at rest while
the firmware zeroes (or zeroing off): the zeroing of ideal sensors at rest finds offsets of exactly
0, so regulation starts from the same state with nothing to subtract.  In that scope the
firmware, once armed, runs every tick as RUNNING with all channels in service, and the tick is
the control law of firmware_model.law with every channel active; nothing else can happen unless
an input or the torque leaves the healthy path (a non-finite value, or |f| beyond a channel's
range_f).  The kernel stops at the first such tick and reports it, and the caller reruns the case
on the firmware object, which knows the fault policy; so a compiled run is either the
firmware's trajectory (tests/test_direct_jit.py checks them equal) or not taken.

The law's arithmetic is not written here: the kernel compiles firmware_model.law's functions, the
ones law.control_step calls, in the same order, without fastmath."""
from __future__ import annotations

import numpy as np

from firmware_model import FirmwareConfig, law

from .direct import channel_outputs
from .model import PlantModel
from .trajectory import Trajectory

try:
    import numba
except ImportError:  # the firmware object serves
    numba = None


def _kernel(AB, C, d, kp, kv, kf, range_f, theta_f, lim, dt, by_increment, x0, ticks, X, TAU, INT):
    """X[k] = state at tick k, TAU[k] = torque applied over tick k, INT[k] = accumulators used at
    tick k.  Returns -1 when every tick stayed healthy, else the first tick that did not."""
    n2 = x0.shape[0]
    n = n2 // 2
    nch = kf.shape[0]
    xa = np.zeros(n2 + 1)
    xn = np.zeros(n2)
    for i in range(n2):
        xa[i] = x0[i]
    I = np.zeros(nch)
    f = np.zeros(nch)
    fprev = np.zeros(nch)
    th_prev = 0.0
    thd_prev = 0.0
    for k in range(ticks):
        th = xa[0]
        thd = xa[n]
        if not (np.isfinite(th) and np.isfinite(thd)):
            return k
        for j in range(nch):  # f = C x + d tau_held (OutputMap)
            acc = 0.0
            for i in range(n2):
                acc += C[j, i] * xa[i]
            f[j] = acc + d[j] * xa[n2]
            if not (np.isfinite(f[j]) and abs(f[j]) <= range_f[j]):
                return k
        if k == 0:
            step = 0.0  # the first sample since arming primes the increment
        elif by_increment:
            step = th - th_prev
        else:
            step = thd_prev * dt
        strain_term = 0.0
        for j in range(nch):
            I[j] = increment(I[j], fprev[j], step)
            strain_term += channel_term(kf[j], f[j], I[j])
        raw = raw_torque(kp, kv, th - theta_f, thd, strain_term)
        if not np.isfinite(raw):
            return k
        tau = saturate(raw, lim)
        for i in range(n2):
            X[k, i] = xa[i]
        TAU[k] = tau
        for j in range(nch):
            INT[k, j] = I[j]
            fprev[j] = f[j]
        th_prev = th
        thd_prev = thd
        xa[n2] = tau  # the ZOH step on the augmented state [x, tau] (ZohPlant.step)
        for i in range(n2):
            acc = 0.0
            for l in range(n2 + 1):
                acc += AB[i, l] * xa[l]
            xn[i] = acc
        for i in range(n2):
            xa[i] = xn[i]
    for i in range(n2):
        X[ticks, i] = xa[i]
    return -1


if numba is not None:  # the law's one definition, compiled into the kernel
    increment, channel_term, raw_torque, saturate = (numba.njit(inline="always", cache=True)(f) for f in (
        law.increment, law.channel_term, law.raw_torque, law.saturate))
kernel = numba.njit(cache=True)(_kernel) if numba is not None else None


def in_scope(config: FirmwareConfig, x0: np.ndarray | None = None) -> bool:
    at_rest = x0 is None or not np.any(x0)
    return kernel is not None and config.limits.torque_limit_nm is not None and (at_rest or config.zero_ticks == 0)


def run_direct_compiled(model: PlantModel, config: FirmwareConfig, duration_s: float, x0: np.ndarray | None = None) -> Trajectory | None:
    """The trajectory run_direct would give, or None when the compiled path does not apply (out of
    scope, numba missing, or a tick left the healthy path): then use run_direct."""
    if not in_scope(config, x0):
        return None
    dt = config.period_s
    ticks = int(round(duration_s * config.rate_hz))
    if ticks < 1:
        return None
    Ad, Bd = model.zoh(dt)
    AB = np.ascontiguousarray(np.hstack([Ad, Bd[:, None]]))
    maps = channel_outputs(model, config)
    n2 = 2 * model.n_dof
    nch = len(maps)
    C = np.array([m.C for m in maps], dtype=float).reshape(nch, n2)
    d = np.array([m.d for m in maps], dtype=float)
    g = config.gains
    kf = np.array(g.kf, dtype=float)
    range_f = np.array([c.range_f for c in g.channels], dtype=float)
    X = np.empty((ticks + 1, n2))
    tau = np.empty(ticks + 1)
    I = np.empty((ticks + 1, nch))
    x_init = np.zeros(n2) if x0 is None else np.asarray(x0, dtype=float)
    bad = kernel(AB, C, d, g.kp_nm_per_rad, g.kv_nms_per_rad, kf, range_f, config.theta_f_rad, float(config.limits.torque_limit_nm),
                 dt, config.accumulation == "increment", x_init, ticks, X, tau, I)
    if bad >= 0:
        return None
    tau[ticks] = tau[ticks - 1]
    I[ticks] = I[ticks - 1]
    t = np.arange(ticks + 1) * dt  # (as direct_trajectory)
    return Trajectory(model, t, X, tau, I, g.kp_nm_per_rad, g.kf, config.theta_f_rad)
