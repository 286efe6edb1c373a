"""The sweep kernels compiled with numba (optional extra `fast`): the same semantics as
sweep.run_batch's numpy kernel, cases spread over the cores.  numpy's per-call overhead
(microseconds per operation, tens of operations per tick) caps the vectorised kernel near 5e6
case-ticks/s; compiled, a case-tick is tens of nanoseconds.

Two loops: `_kernel`, one case per iteration (each case its own plant), and `_kernel_shared`,
for cases that share one plant, LANES cases at a time (1.6x the first on the same cases here)."""
from __future__ import annotations

import numpy as np

try:
    import numba
except ImportError:  # the numpy kernel serves
    numba = None

OUT = 7  # theta_settle, tip_settle, tip_overshoot, peak_strain, peak_torque, final_error, v_rise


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


if numba is not None:
    _gauss = numba.njit(inline="always", cache=True)(_gauss)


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
        tau = 0.0
        thprev = 0.0
        dead = False
        band = 0.02 * abs(tf[c])
        last_th = -1
        last_tip = -1
        max_ratio = -np.inf
        peak_s = 0.0
        peak_t = 0.0
        vmin = np.inf
        vrise = 0.0
        for k in range(ticks + 1):
            th = x[0]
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
                        I[j] += fprev[j] * (th - thprev)
                raw = -kp[c] * (th - tf[c]) - kv[c] * x[n]
                for j in range(nch):
                    raw -= kf[c, j] * f[j] * I[j]
                if not np.isfinite(raw):
                    dead = True
                tau = 0.0 if dead else min(max(raw, -lim[c]), lim[c])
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
            if abs(th - tf[c]) > band:
                last_th = k
            if abs(tip - tf[c]) > band:
                last_tip = k
            if tf[c] != 0.0:
                max_ratio = max(max_ratio, tip / tf[c])
            peak_s = max(peak_s, abs(strain))
            peak_t = max(peak_t, abs(tau))
            V = E + 0.5 * kp[c] * (th - tf[c]) ** 2
            for j in range(nch):
                V += 0.5 * kf[c, j] * I[j] * I[j]
            vmin = min(vmin, V)
            vrise = max(vrise, V - vmin)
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
        out[c, 0] = 0.0 if last_th < 0 else min(last_th + 1, ticks) * dt
        out[c, 1] = 0.0 if last_tip < 0 else min(last_tip + 1, ticks) * dt
        out[c, 2] = max(0.0, max_ratio - 1.0) * 100.0 if tf[c] != 0.0 else 0.0
        out[c, 3] = peak_s
        out[c, 4] = peak_t
        out[c, 5] = abs(x[0] - tf[c])
        out[c, 6] = vrise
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
        last_th = np.full(LANES, -1)
        last_tip = np.full(LANES, -1)
        max_ratio = np.full(LANES, -np.inf)
        peak_s = np.zeros(LANES)
        peak_t = np.zeros(LANES)
        vmin = np.full(LANES, np.inf)
        vrise = np.zeros(LANES)
        rng = np.empty(LANES, dtype=np.uint64)
        noisy = False
        for b in range(LANES):
            rng[b] = np.uint64(seeds[c0 + b] * 2654435761 + 1)
            noisy = noisy or noise[c0 + b] > 0.0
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
                            I[j, b] += fprev[j, b] * (x[0, b] - thprev[b])
                for b in range(LANES):
                    c = c0 + b
                    raw = -kp[c] * (x[0, b] - tf[c]) - kv[c] * x[n, b]
                    for j in range(nch):
                        raw -= kf[j, c] * f[j, b] * I[j, b]
                    if not np.isfinite(raw):
                        dead[b] = True
                    tau[b] = 0.0 if dead[b] else min(max(raw, -lim[c]), lim[c])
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
                th = x[0, b]
                band = 0.02 * abs(tf[c])
                if abs(th - tf[c]) > band:
                    last_th[b] = k
                if abs(tip[b] - tf[c]) > band:
                    last_tip[b] = k
                if tf[c] != 0.0:
                    max_ratio[b] = max(max_ratio[b], tip[b] / tf[c])
                peak_s[b] = max(peak_s[b], abs(strain[b]))
                peak_t[b] = max(peak_t[b], abs(tau[b]))
                V = E[b] + 0.5 * kp[c] * (th - tf[c]) ** 2
                for j in range(nch):
                    V += 0.5 * kf[j, c] * I[j, b] * I[j, b]
                vmin[b] = min(vmin[b], V)
                vrise[b] = max(vrise[b], V - vmin[b])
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
            c = c0 + b
            out[c, 0] = 0.0 if last_th[b] < 0 else min(last_th[b] + 1, ticks) * dt
            out[c, 1] = 0.0 if last_tip[b] < 0 else min(last_tip[b] + 1, ticks) * dt
            out[c, 2] = max(0.0, max_ratio[b] - 1.0) * 100.0 if tf[c] != 0.0 else 0.0
            out[c, 3] = peak_s[b]
            out[c, 4] = peak_t[b]
            out[c, 5] = abs(x[0, b] - tf[c])
            out[c, 6] = vrise[b]
            dead_out[c] = dead[b]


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
