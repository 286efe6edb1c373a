"""The sweep kernel compiled with numba (optional extra `fast`): the same semantics as
sweep.run_batch's numpy kernel, one case per loop iteration, cases spread over the cores.
numpy's per-call overhead (microseconds per operation, tens of operations per tick) caps the
vectorised kernel near 5e6 case-ticks/s; compiled, a case-tick is tens of nanoseconds."""
from __future__ import annotations

import numpy as np

try:
    import numba
except ImportError:  # the numpy kernel serves
    numba = None

OUT = 7  # theta_settle, tip_settle, tip_overshoot, peak_strain, peak_torque, final_error, v_rise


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
                    if noise[c] > 0.0:  # Box-Muller on a xorshift64* stream, seeded per case
                        rng_state ^= rng_state >> np.uint64(12)
                        rng_state ^= rng_state << np.uint64(25)
                        rng_state ^= rng_state >> np.uint64(27)
                        u1 = ((rng_state * np.uint64(2685821657736338717)) >> np.uint64(11)) * (1.0 / 9007199254740992.0) + 1e-300
                        rng_state ^= rng_state >> np.uint64(12)
                        rng_state ^= rng_state << np.uint64(25)
                        rng_state ^= rng_state >> np.uint64(27)
                        u2 = ((rng_state * np.uint64(2685821657736338717)) >> np.uint64(11)) * (1.0 / 9007199254740992.0)
                        acc += noise[c] * np.sqrt(-2.0 * np.log(u1)) * np.cos(2.0 * np.pi * u2)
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


# reassociation and contraction only: never 'nnan'/'ninf', the finiteness check must stay real
kernel = numba.njit(parallel=True, cache=True, fastmath={"reassoc", "contract"})(_kernel) if numba is not None else None
