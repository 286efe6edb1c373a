"""The direct run compiled with numba: the firmware's healthy tick and the exact ZOH
step in one numba loop, for long studies.  The Python firmware object stays the reference.

Scope: ideal sensors (no sensor or actuator model), a torque limit set, of a real hub
(sim_plant.hub) its linear effects only (viscous friction, the motor's inertia, the current loop,
the torque's resolution and slew: HubConfig.linear), and a plant at rest while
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

from . import metrics

from .direct import channel_outputs
from .hub import HubConfig, drive_command, linear_arrays
from .model import PlantModel
from .trajectory import Trajectory

try:
    import numba
except ImportError:  # the firmware object serves
    numba = None


def _kernel(AB, C, d, kp, kv, kf, range_f, theta_f, lim, dt, by_increment, x0, ticks, X, TAU, INT, keep, m, TIP, S0, H, NET, quantum, slew):
    """With keep: X[k] = state at tick k, TAU[k] = torque applied over tick k, INT[k] = accumulators
    used at tick k.  Without: nothing per tick is kept, and the metrics' state m (sim_plant.metrics)
    observes every tick and the final state (V from the plant's energy, x' H x with H = diag(K, M)/2,
    and the law's v_ctrl): a run of any length in fixed memory.  Returns -1 when every tick stayed
    healthy, else the first tick that did not.

    The plant is p = [x, (the drive's lagged torque)], stepped with the held command u as
    p_next = AB @ [p, u] (sim_plant.hub.linear_arrays; the ideal hub: p = x); NET is the net hub
    torque's row in [p, u] (an acceleration channel's feedthrough), and the drive's command passes
    its resolution and slew limit (hub.drive_command; 0: none)."""
    n2 = x0.shape[0]
    n = n2 // 2
    npl = AB.shape[0]
    nch = kf.shape[0]
    xa = np.zeros(npl + 1)
    xn = np.zeros(npl)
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
        tau_net = 0.0
        for i in range(npl + 1):
            tau_net += NET[i] * xa[i]
        for j in range(nch):  # f = C x + d tau_net (OutputMap)
            acc = 0.0
            for i in range(n2):
                acc += C[j, i] * xa[i]
            f[j] = acc + d[j] * tau_net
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
        if keep:
            for i in range(n2):
                X[k, i] = xa[i]
            TAU[k] = tau
            for j in range(nch):
                INT[k, j] = I[j]
        else:
            _observe(m, xa, n2, tau, I, kf, kp, theta_f, TIP, S0, H)
        for j in range(nch):
            fprev[j] = f[j]
        th_prev = th
        thd_prev = thd
        xa[npl] = command(tau, xa[npl], quantum, slew, dt)  # the ZOH step on [p, u] (ZohPlant.step, HubPlant's linear modes)
        for i in range(npl):
            acc = 0.0
            for l in range(npl + 1):
                acc += AB[i, l] * xa[l]
            xn[i] = acc
        for i in range(npl):
            xa[i] = xn[i]
    if keep:
        for i in range(n2):
            X[ticks, i] = xa[i]
    else:
        tau_net = 0.0
        for i in range(npl + 1):
            tau_net += NET[i] * xa[i]
        _observe(m, xa, n2, tau_net, I, kf, kp, theta_f, TIP, S0, H)  # the final state, with the plant's torque and the last accumulators
    return -1


def _observe_state(m, xa, n2, tau, I, kf, kp, theta_f, TIP, S0, H):
    """One sample into the metrics (their one definition, compiled): tip angle, base strain and
    V = E + v_ctrl of the state x = xa[:n2]."""
    tip = 0.0
    strain = 0.0
    E = 0.0
    for i in range(n2):
        tip += TIP[i] * xa[i]
        strain += S0[i] * xa[i]
        hx = 0.0
        for l in range(n2):
            hx += H[i, l] * xa[l]
        E += xa[i] * hx
    v_int = 0.0
    for j in range(I.shape[0]):
        v_int += kf[j] * I[j] * I[j]
    observe(m, xa[0], tip, strain, tau, E + v_ctrl(kp, xa[0] - theta_f, v_int), theta_f)


if numba is not None:  # the law's and the metrics' one definitions, compiled into the kernel
    increment, channel_term, raw_torque, saturate, v_ctrl = (numba.njit(inline="always", cache=True)(f) for f in (
        law.increment, law.channel_term, law.raw_torque, law.saturate, law.v_ctrl))
    observe = numba.njit(inline="always", cache=True)(metrics.observe)
    command = numba.njit(inline="always", cache=True)(drive_command)
    _observe = numba.njit(inline="always", cache=True)(_observe_state)
kernel = numba.njit(cache=True)(_kernel) if numba is not None else None


def in_scope(config: FirmwareConfig, x0: np.ndarray | None = None, hub: HubConfig = HubConfig()) -> bool:
    """The compiled engine's scope; of a real hub, the linear effects (HubConfig.linear)."""
    at_rest = x0 is None or not np.any(x0)
    return kernel is not None and config.limits.torque_limit_nm is not None and (at_rest or config.zero_ticks == 0) and hub.linear


def _run(model: PlantModel, config: FirmwareConfig, duration_s: float, x0: np.ndarray | None, keep: bool, hub: HubConfig = HubConfig()):
    """The kernel on the model's arrays: (X, tau, I, m) or None (out of scope, or a tick left the
    healthy path)."""
    if not in_scope(config, x0, hub):
        return None
    dt = config.period_s
    ticks = int(round(duration_s * config.rate_hz))
    if ticks < 1:
        return None
    if hub.ideal:
        Ad, Bd = model.zoh(dt)
        AB = np.ascontiguousarray(np.hstack([Ad, Bd[:, None]]))
        NET = np.zeros(AB.shape[1])
        NET[-1] = 1.0  # the held torque itself
    else:
        AB, NET = linear_arrays(model, hub, dt)
    maps = channel_outputs(model, config)
    n, n2, nch = model.n_dof, 2 * model.n_dof, len(maps)
    C = np.array([m.C for m in maps], dtype=float).reshape(nch, n2)
    d = np.array([m.d for m in maps], dtype=float)
    g = config.gains
    kf = np.array(g.kf, dtype=float)
    range_f = np.array([c.range_f for c in g.channels], dtype=float)
    rows = ticks + 1 if keep else 1
    X, tau, I = np.empty((rows, n2)), np.empty(rows), np.empty((rows, nch))
    L = model.params.length_m
    TIP = np.zeros(n2)
    TIP[:n] = model._q_row(L, 0)
    TIP[0] = L
    S0 = np.zeros(n2)
    S0[:n] = model._q_row(0.0, 2)
    H = np.zeros((n2, n2))
    H[:n, :n], H[n:, n:] = 0.5 * model.K, 0.5 * model.M
    m = np.empty(metrics.SIZE)
    metrics.start(m)
    x_init = np.zeros(n2) if x0 is None else np.asarray(x0, dtype=float)
    bad = kernel(AB, C, d, g.kp_nm_per_rad, g.kv_nms_per_rad, kf, range_f, config.theta_f_rad, float(config.limits.torque_limit_nm),
                 dt, config.accumulation == "increment", x_init, ticks, X, tau, I, keep, m, TIP / L, S0, H, NET,
                 float(hub.torque_quantum_nm), float(hub.torque_slew_nm_per_s))
    if bad >= 0:
        return None
    return X, tau, I, m, ticks


def run_direct_compiled(model: PlantModel, config: FirmwareConfig, duration_s: float, x0: np.ndarray | None = None,
                        hub: HubConfig = HubConfig()) -> Trajectory | None:
    """The trajectory run_direct would give, or None when the compiled path does not apply (out of
    scope, numba missing, or a tick left the healthy path): then use run_direct."""
    got = _run(model, config, duration_s, x0, keep=True, hub=hub)
    if got is None:
        return None
    X, tau, I, _, ticks = got
    tau[ticks] = tau[ticks - 1]
    I[ticks] = I[ticks - 1]
    t = np.arange(ticks + 1) * config.period_s  # (as direct_trajectory)
    g = config.gains
    return Trajectory(model, t, X, tau, I, g.kp_nm_per_rad, g.kf, config.theta_f_rad)


def direct_metrics_compiled(model: PlantModel, config: FirmwareConfig, duration_s: float,
                            hub: HubConfig = HubConfig()) -> tuple[dict, int] | None:
    """The metrics run_direct would give (and the ticks), in memory that does not grow with the
    run, or None when the compiled path does not apply."""
    got = _run(model, config, duration_s, None, keep=False, hub=hub)
    if got is None:
        return None
    *_, m, ticks = got
    out = [0.0] * len(metrics.KEYS)
    metrics.result(m, config.period_s, config.theta_f_rad, out)
    return dict(zip(metrics.KEYS, out)), ticks
