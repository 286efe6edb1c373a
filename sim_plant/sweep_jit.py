"""The sweep kernels, compiled with numba: many closed loops of the firmware's law on the exact
ZOH plant, cases spread over the cores; a case-tick is tens of nanoseconds.

The law's arithmetic (firmware_model.law), V's controller part and the metrics (sim_plant.metrics)
are not written here: these kernels compile their one definitions (tests/test_kernels.py swaps a
definition and sees the kernels follow).  Two loops: `_kernel`, one case per iteration (each case
its own plant), and `_kernel_shared`, for cases that share one plant, LANES cases at a time
(1.6x the first on the same cases here)."""
from __future__ import annotations

import numpy as np

try:
    import numba
except ImportError:  # run_batch then runs the firmware object, case by case
    numba = None

from firmware_model import law
from sim_plant import metrics

OUT = len(metrics.KEYS)


def _gauss(s):
    """One standard normal from a case's xorshift64* stream (Box-Muller): (next state, value)."""
    s ^= s >> np.uint64(12)
    s ^= s << np.uint64(25)
    s ^= s >> np.uint64(27)
    u1 = ((s * np.uint64(2685821657736338717)) >> np.uint64(11)) * (1.0 / 9007199254740992.0) + 1e-300
    s ^= s >> np.uint64(12)
    s ^= s << np.uint64(25)
    s ^= s >> np.uint64(27)
    u2 = ((s * np.uint64(2685821657736338717)) >> np.uint64(11)) * (1.0 / 9007199254740992.0)
    return s, np.sqrt(-2.0 * np.log(u1)) * np.cos(2.0 * np.pi * u2)


def _inlined(fn):
    return numba.njit(inline="always", cache=True)(fn) if numba is not None else fn


# The law's arithmetic and the metrics: their one definitions (firmware_model.law, sim_plant.metrics),
# compiled into the kernels.
increment, channel_term, raw_torque, saturate, v_ctrl = (_inlined(f) for f in (law.increment, law.channel_term, law.raw_torque,
                                                                               law.saturate, law.v_ctrl))
start, observe, result = (_inlined(f) for f in (metrics.start, metrics.observe, metrics.result))
SIZE = metrics.SIZE
_gauss = _inlined(_gauss)


def _kernel(Ad, Bd, C, D, TIP, S0, H, kp, kv, kf, tf, lim, noise, seeds, ticks, dt, out, dead_out):
    nc = Ad.shape[0]
    n2 = Ad.shape[1]
    n = n2 // 2
    nch = kf.shape[1]
    for c in numba.prange(nc):
        rng_state = np.uint64(seeds[c] * 2654435761 + 1)
        x = np.zeros(n2)
        xn = np.zeros(n2)
        I = np.zeros(nch)
        f = np.zeros(nch)
        fprev = np.zeros(nch)
        m = np.empty(SIZE)
        start(m)
        tau = 0.0
        thprev = 0.0
        dead = False
        for k in range(ticks + 1):
            th = x[0]
            e = th - tf[c]
            if k < ticks:
                for j in range(nch):
                    acc = D[c, j] * tau
                    for i in range(n2):
                        acc += C[c, j, i] * x[i]
                    if noise[c] > 0.0:
                        rng_state, z = _gauss(rng_state)
                        acc += noise[c] * z
                    f[j] = acc
                if k > 0:
                    for j in range(nch):
                        I[j] = increment(I[j], fprev[j], th - thprev)
                strain_term = 0.0
                for j in range(nch):
                    strain_term += channel_term(kf[c, j], f[j], I[j])
                raw = raw_torque(kp[c], kv[c], e, x[n], strain_term)
                if not np.isfinite(raw):
                    dead = True
                tau = 0.0 if dead else saturate(raw, lim[c])
            # observe
            tip = 0.0
            strain = 0.0
            E = 0.0
            for i in range(n2):
                tip += TIP[c, i] * x[i]
                strain += S0[c, i] * x[i]
            for i in range(n):  # H = diag(K, M): only its two blocks are non-zero
                hq = 0.0
                hv = 0.0
                for l in range(n):
                    hq += H[c, i, l] * x[l]
                    hv += H[c, n + i, n + l] * x[n + l]
                E += 0.5 * (x[i] * hq + x[n + i] * hv)
            v_int = 0.0
            for j in range(nch):
                v_int += kf[c, j] * I[j] * I[j]
            observe(m, th, tip, strain, tau, E + v_ctrl(kp[c], e, v_int), tf[c])
            if k < ticks:
                for j in range(nch):
                    fprev[j] = f[j]
                thprev = th
                for i in range(n2):
                    acc = Bd[c, i] * tau
                    for l in range(n2):
                        acc += Ad[c, i, l] * x[l]
                    xn[i] = acc
                for i in range(n2):
                    x[i] = xn[i]
        result(m, dt, tf[c], out[c])
        dead_out[c] = dead


LANES = 64  # cases a thread advances together in the shared-plant kernel


def _kernel_shared(Ad, Bd, C, D, TIP, S0, K, M, kp, kv, kf, tf, lim, noise, seeds, ticks, dt, out, dead_out):
    """The same loop for cases that share one plant (gain, setpoint and noise sweeps): LANES cases
    at a time with the case index innermost, so every multiply-add of the plant step is one
    matrix entry times a contiguous row of LANES states, which the CPU does in its vector units;
    one case at a time, each step waited on the one before.  Per case the arithmetic is in the
    same order as _kernel's.  kf is [channel, case]; the case count is a multiple of LANES."""
    n2 = Ad.shape[0]
    n = n2 // 2
    nch = kf.shape[0]
    for blk in numba.prange(kp.shape[0] // LANES):
        c0 = blk * LANES
        x = np.zeros((n2, LANES))
        xn = np.empty((n2, LANES))
        f = np.zeros((nch, LANES))
        I = np.zeros((nch, LANES))
        fprev = np.zeros((nch, LANES))
        tau = np.zeros(LANES)
        thprev = np.zeros(LANES)
        hq = np.empty(LANES)
        hv = np.empty(LANES)
        E = np.empty(LANES)
        tip = np.empty(LANES)
        strain = np.empty(LANES)
        dead = np.zeros(LANES, dtype=np.bool_)
        m = np.empty((LANES, SIZE))
        rng = np.empty(LANES, dtype=np.uint64)
        noisy = False
        for b in range(LANES):
            rng[b] = np.uint64(seeds[c0 + b] * 2654435761 + 1)
            noisy = noisy or noise[c0 + b] > 0.0
            start(m[b])
        for k in range(ticks + 1):
            if k < ticks:
                for j in range(nch):
                    for b in range(LANES):
                        f[j, b] = D[j] * tau[b]
                    for i in range(n2):
                        cji = C[j, i]
                        for b in range(LANES):
                            f[j, b] += cji * x[i, b]
                    if noisy:
                        for b in range(LANES):
                            if noise[c0 + b] > 0.0:
                                rng[b], z = _gauss(rng[b])
                                f[j, b] += noise[c0 + b] * z
                if k > 0:
                    for j in range(nch):
                        for b in range(LANES):
                            I[j, b] = increment(I[j, b], fprev[j, b], x[0, b] - thprev[b])
                for b in range(LANES):
                    c = c0 + b
                    strain_term = 0.0
                    for j in range(nch):
                        strain_term += channel_term(kf[j, c], f[j, b], I[j, b])
                    raw = raw_torque(kp[c], kv[c], x[0, b] - tf[c], x[n, b], strain_term)
                    if not np.isfinite(raw):
                        dead[b] = True
                    tau[b] = 0.0 if dead[b] else saturate(raw, lim[c])
            # observe
            for b in range(LANES):
                tip[b] = 0.0
                strain[b] = 0.0
                E[b] = 0.0
            for i in range(n2):
                ti, si = TIP[i], S0[i]
                for b in range(LANES):
                    tip[b] += ti * x[i, b]
                    strain[b] += si * x[i, b]
            for i in range(n):  # H = diag(K, M)
                for b in range(LANES):
                    hq[b] = 0.0
                    hv[b] = 0.0
                for l in range(n):
                    kil, mil = K[i, l], M[i, l]
                    for b in range(LANES):
                        hq[b] += kil * x[l, b]
                        hv[b] += mil * x[n + l, b]
                for b in range(LANES):
                    E[b] += 0.5 * (x[i, b] * hq[b] + x[n + i, b] * hv[b])
            for b in range(LANES):
                c = c0 + b
                v_int = 0.0
                for j in range(nch):
                    v_int += kf[j, c] * I[j, b] * I[j, b]
                observe(m[b], x[0, b], tip[b], strain[b], tau[b], E[b] + v_ctrl(kp[c], x[0, b] - tf[c], v_int), tf[c])
            if k < ticks:
                for j in range(nch):
                    for b in range(LANES):
                        fprev[j, b] = f[j, b]
                for b in range(LANES):
                    thprev[b] = x[0, b]
                for i in range(n2):  # the exact ZOH step, one row of the plant for all lanes
                    bi = Bd[i]
                    for b in range(LANES):
                        xn[i, b] = bi * tau[b]
                    for l in range(n2):
                        ail = Ad[i, l]
                        for b in range(LANES):
                            xn[i, b] += ail * x[l, b]
                for i in range(n2):
                    for b in range(LANES):
                        x[i, b] = xn[i, b]
        for b in range(LANES):
            result(m[b], dt, tf[c0 + b], out[c0 + b])
            dead_out[c0 + b] = dead[b]


# reassociation and contraction only: never 'nnan'/'ninf', the finiteness check must stay real
_FLAGS = {"reassoc", "contract"}
kernel = numba.njit(parallel=True, cache=True, fastmath=_FLAGS)(_kernel) if numba is not None else None
kernel_shared = numba.njit(parallel=True, cache=True, fastmath=_FLAGS)(_kernel_shared) if numba is not None else None


def run_shared(Ad, Bd, C, D, TIP, S0, K, M, kp, kv, kf, tf, lim, noise, seeds, ticks, dt):
    """kernel_shared on one plant's arrays and per-case parameters (kf is [case, channel]); pads
    the cases to whole blocks of LANES.  Returns (out[case, OUT], dead[case])."""
    nc = len(kp)
    pad = (-nc) % LANES

    def per_case(v, dtype=float):
        a = np.asarray(v, dtype=dtype)
        return np.ascontiguousarray(np.concatenate([a, np.repeat(a[-1:], pad, axis=0)]) if pad else a)

    out = np.zeros((nc + pad, OUT))
    dead = np.zeros(nc + pad, dtype=np.bool_)
    f64 = lambda v: np.ascontiguousarray(np.asarray(v, dtype=float))  # noqa: E731
    kernel_shared(f64(Ad), f64(Bd), f64(C), f64(D), f64(TIP), f64(S0), f64(K), f64(M), per_case(kp), per_case(kv),
                  np.ascontiguousarray(per_case(kf).T), per_case(tf), per_case(lim), per_case(noise), per_case(seeds, np.int64),
                  ticks, dt, out, dead)
    return out[:nc], dead[:nc]
