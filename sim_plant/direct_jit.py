"""The direct run compiled with numba: the firmware's healthy tick and the exact ZOH
step in one numba loop, for long studies.  The Python firmware object stays the reference.

Scope: ideal sensors (no sensor or actuator model), a torque limit set, any hub (sim_plant.hub:
its linear effects as one exact matrix step, dry friction, cogging and backlash by HubPlant's own
step, sim_plant.hub_kernel, compiled), and a plant at rest while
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

import functools

import numpy as np

from firmware_model import FirmwareConfig, law

from . import metrics

from .direct import channel_outputs
from . import hub_kernel
from .hub import HubConfig, HubPlant, drive_command, linear_arrays
from .model import PlantModel
from .trajectory import Trajectory

try:
    import numba
except ImportError:  # the firmware object serves
    numba = None


def _kernel(AB, C, d, kp, kv, kf, range_f, theta_f, lim, dt, by_increment, x0, ticks, X, TAU, INT, keep, m, TIP, S0, H, quantum, slew,
            hub, NZ, watch):
    """With keep: X[k] = state at tick k, TAU[k] = torque applied over tick k, INT[k] = accumulators
    used at tick k.  Without: nothing per tick is kept, and the metrics' state m (sim_plant.metrics)
    observes every tick and the final state (V from the plant's energy, x' H x with H = diag(K, M)/2,
    and the law's v_ctrl): a run of any length in fixed memory.  Returns -1 when every tick stayed
    healthy, else the first tick that did not.

    The plant's state is s: with a hub of linear effects (or the ideal one), s = [p, u],
    p = [x, (the drive's lagged torque)], stepped with the held command u as s[:-1] = AB @ s
    (sim_plant.hub.linear_arrays; the ideal hub: p = x) after the drive's command passes its
    resolution and slew limit (hub.drive_command; 0: none).  With any other hub (hub[0]), s is
    HubPlant's augmented state z in its mode, stepped by hub_kernel.step, HubPlant's own step, on
    HubPlant's arrays.  Either way x = s[XI], the encoder reads s[ENC[0]], s[ENC[1]], and
    NETS[mode] is the net hub torque's row in s (an acceleration channel's feedthrough).

    NZ: empty, or the sensor noise per tick and channel, added to what the firmware reads (the
    sweep's noisy cases: the very numbers its firmware object's sensor would draw).

    watch = (ticks per block, the still velocity, each channel's drift_limit_f, the plausible hub
    angles lo, hi, max_hub_velocity_rad_s): the firmware's drift watch
    (firmware_model.zeroing.Zeroing.watch: the mean of each block of samples with the hub still),
    summed as it sums, and its plausibility bounds on the encoder's angle and velocity; a block
    whose mean would take a channel out of service (a stuck hub is still, its beam may ring), or a
    sample the firmware would call implausible (a motor-side encoder rebounding in the gear's
    play), ends the run off the healthy path."""
    (on, z0, mi, XI, ENC, NETS, F, G, GT, TOL, NG, TC, TF, HROW, HSUB, E, LAD, NL, INTS, REALS, AMPS, HARMS,
     SEG_MODE, SEG_S, SEG_Z) = hub
    n2 = x0.shape[0]
    n = n2 // 2
    nch = kf.shape[0]
    if on:
        s = z0.copy()
        npl = 0
    else:
        npl = AB.shape[0]
        s = np.zeros(npl + 1)
        for i in range(n2):
            s[i] = x0[i]
    xs = np.zeros(n2)
    xn = np.zeros(max(npl, 1))
    I = np.zeros(nch)
    f = np.zeros(nch)
    fprev = np.zeros(nch)
    th_prev = 0.0
    thd_prev = 0.0
    d_ticks, still, d_limit, th_lo, th_hi, v_max = watch
    d_sum = np.zeros(nch)
    d_count = 0
    for k in range(ticks):
        for i in range(n2):
            xs[i] = s[XI[i]]
        th = s[ENC[0]]
        thd = s[ENC[1]]
        if not (np.isfinite(th) and np.isfinite(thd)) or not (th_lo <= th <= th_hi) or abs(thd) > v_max:
            return k
        tau_net = np.dot(NETS[mi], s)  # (dot products as numpy's: HubPlant.tau, OutputMap)
        for j in range(nch):  # f = C x + d tau_net (OutputMap)
            f[j] = np.dot(C[j], xs) + d[j] * tau_net
            if NZ.shape[0] > 0:
                f[j] = f[j] + NZ[k, j]
            if not (np.isfinite(f[j]) and abs(f[j]) <= range_f[j]):
                return k
        if abs(thd) > still:  # the drift watch (Zeroing.watch): a moving hub discards the block
            if d_count:
                d_sum[:] = 0.0
                d_count = 0
        else:
            for j in range(nch):
                d_sum[j] += f[j]
            d_count += 1
            if d_count >= d_ticks:
                for j in range(nch):
                    if abs(d_sum[j] / d_count) > d_limit[j]:
                        return k
                d_sum[:] = 0.0
                d_count = 0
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
                X[k, i] = xs[i]
            TAU[k] = tau
            for j in range(nch):
                INT[k, j] = I[j]
        else:
            _observe(m, xs, n2, tau, I, kf, kp, theta_f, TIP, S0, H)
        for j in range(nch):
            fprev[j] = f[j]
        th_prev = th
        thd_prev = thd
        if on:  # HubPlant.step
            mi, _, _, _ = hub_step(s, mi, tau, dt, F, G, GT, TOL, NG, TC, TF, HROW, HSUB, E, LAD, NL, INTS, REALS, AMPS, HARMS,
                                   SEG_MODE, SEG_S, SEG_Z)
        else:  # the ZOH step on [p, u] (ZohPlant.step, HubPlant's linear modes)
            s[npl] = command(tau, s[npl], quantum, slew, dt)
            for i in range(npl):
                acc = 0.0
                for l in range(npl + 1):
                    acc += AB[i, l] * s[l]
                xn[i] = acc
            for i in range(npl):
                s[i] = xn[i]
    for i in range(n2):
        xs[i] = s[XI[i]]
    if keep:
        for i in range(n2):
            X[ticks, i] = xs[i]
    else:
        tau_net = np.dot(NETS[mi], s)
        _observe(m, xs, n2, tau_net, I, kf, kp, theta_f, TIP, S0, H)  # the final state, with the plant's torque and the last accumulators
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
    hub_step = hub_kernel.compiled()  # (HubPlant steps with the same compiled function)
    _observe = numba.njit(inline="always", cache=True)(_observe_state)
kernel = numba.njit(cache=True)(_kernel) if numba is not None else None


def in_scope(config: FirmwareConfig, x0: np.ndarray | None = None, hub: HubConfig = HubConfig()) -> bool:
    """The compiled engine's scope (every hub effect is in it: HubPlant's own step is compiled)."""
    at_rest = x0 is None or not np.any(x0)
    return kernel is not None and config.limits.torque_limit_nm is not None and (at_rest or config.zero_ticks == 0)


def watch_args(config: FirmwareConfig) -> tuple:
    """The kernel's watch argument: the firmware's drift block (Firmware: drift_window_s at the
    rate), its still velocity, each channel's drift_limit_f, and its plausible hub angle and velocity."""
    ticks = max(1, int(round(config.drift_window_s * config.rate_hz)))
    lo, hi = config.limits.plausible_theta_rad
    return (ticks, float(config.zero_max_velocity_rad_s), np.array([c.drift_limit_f for c in config.gains.channels], dtype=float),
            float(lo), float(hi), float(config.limits.max_hub_velocity_rad_s))


def _no_hub(n: int, net: np.ndarray) -> tuple:
    """The kernel's hub argument for the ideal hub or one of linear effects (s = [p, u]): x = s[:2n],
    the encoder on the hub, the net torque's one row; HubPlant's arrays unused (of their types)."""
    i, f = np.int64, float
    return (False, np.zeros(1), 0, np.arange(2 * n, dtype=i), np.array([0, n], i), np.ascontiguousarray(net[None, :]),
            np.zeros((1, 1, 1)), np.zeros((1, 1, 1)), np.zeros((1, 1, 1)), np.zeros((1, 1)), np.zeros(1, i), np.zeros((1, 1), i),
            np.zeros((1, 1), i), np.zeros((1, 1)), np.ones(1), np.zeros((1, 1, 1)), np.zeros((1, 1, 1, 1)), np.zeros(1, i),
            np.zeros(6, i), np.zeros(6), np.zeros(0, f), np.zeros(0, f), np.zeros(0, i), np.zeros(0), np.zeros((0, 1)))


@functools.lru_cache(maxsize=32)
def _at_rest(model: PlantModel, hub: HubConfig, dt: float) -> tuple[np.ndarray, tuple]:
    """plant_arrays from rest, kept for the next run of the same model, hub and tick (a sweep's
    cases share them; the kernel copies the state it starts from and writes none of them)."""
    return plant_arrays(model, hub, dt)


def plant_arrays(model: PlantModel, hub: HubConfig, dt: float, x0: np.ndarray | None = None) -> tuple[np.ndarray, tuple]:
    """(AB, the kernel's hub argument): the exact ZOH on [x, u] for the ideal hub, HubPlant's
    linear step for a hub of linear effects (hub.linear_arrays), else HubPlant's arrays for
    hub_kernel.step with its state and mode at the start (x0: HubPlant's own placing)."""
    n = model.n_dof
    if hub.ideal:
        Ad, Bd = model.zoh(dt)
        AB = np.ascontiguousarray(np.hstack([Ad, Bd[:, None]]))
        NET = np.zeros(AB.shape[1])
        NET[-1] = 1.0  # the held torque itself
        return AB, _no_hub(n, NET)
    if hub.linear:
        AB, NET = linear_arrays(model, hub, dt)
        return AB, _no_hub(n, NET)
    p = HubPlant(model, hub, x0)
    A = p.arrays(dt)
    NETS = p._static_arrays()[8]
    k = n if p.backlash and hub.encoder_side == "motor" else 0
    XI = np.array(list(range(n)) + list(range(p.ne, p.ne + n)), dtype=np.int64)
    return np.zeros((1, 1)), (True, p.z.copy(), p.mode_index, XI, np.array([k, p.ne + k], np.int64), NETS) + A


def _run(model: PlantModel, config: FirmwareConfig, duration_s: float, x0: np.ndarray | None, keep: bool, hub: HubConfig = HubConfig(),
         noise: np.ndarray | None = None):
    """The kernel on the model's arrays: (X, tau, I, m) or None (out of scope, or a tick left the
    healthy path).  noise: (ticks, channels) added to the channels' samples, or None."""
    if not in_scope(config, x0, hub):
        return None
    dt = config.period_s
    ticks = int(round(duration_s * config.rate_hz))
    if ticks < 1:
        return None
    AB, hub_args = plant_arrays(model, hub, dt, x0) if x0 is not None and np.any(x0) else _at_rest(model, hub, dt)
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
                 dt, config.accumulation == "increment", x_init, ticks, X, tau, I, keep, m, TIP / L, S0, H,
                 float(hub.torque_quantum_nm), float(hub.torque_slew_nm_per_s), hub_args,
                 np.zeros((0, nch)) if noise is None else np.ascontiguousarray(noise, dtype=float).reshape(ticks, nch),
                 watch_args(config))
    if bad >= 0:
        return None
    return X, tau, I, m, ticks


def run_direct_compiled(model: PlantModel, config: FirmwareConfig, duration_s: float, x0: np.ndarray | None = None,
                        hub: HubConfig = HubConfig(), noise: np.ndarray | None = None) -> Trajectory | None:
    """The trajectory run_direct would give, or None when the compiled path does not apply (out of
    scope, numba missing, or a tick left the healthy path): then use run_direct.  noise (ticks,
    channels): added to each tick's channel samples, as run_direct's sensor model adding them."""
    got = _run(model, config, duration_s, x0, keep=True, hub=hub, noise=noise)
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
