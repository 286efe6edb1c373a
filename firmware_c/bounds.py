"""Float32 rounding bounds for the target build, derived per tick, and the target's check
against the host (double) build.

The target computes the law in single precision (unit roundoff u = 2^-24) from the same frames
the host computes in double.  Everything discrete is the same by construction (states, flags,
requests, schedule: the clock and the decisions on decoded values are double on both builds,
fw_types.h), so the target must match the host exactly there, and each encoded signal within a
bound in LSBs derived here from a first-order forward error analysis along the law's own
operations, with the host's values for the magnitudes:

  decoded inputs     theta, thetadot: 2u|x| (the float scale literal, the product);
                     f: 4u|f| (two literals, two products)
  e = theta - theta_f                         b_e = b_theta + u|theta_f| + u|e|
  accumulator I_i (increment form), from its last reset (arming, or the channel's return):
      per tick      + u|I| + 2u|f step| + |step| b_f           (the add, the product, f's error)
      theta's rounding, summed by parts (it telescopes against the slowly varying f):
                    2u (|f_last||theta_now| + |f_first||theta_first| + sum |theta_k| |f_k - f_k-1|)
      (rectangular form: + |f| dt b_thetadot per tick instead)
  term_i = kf f I                             b = kf (b_f |I| + |f| b_I) + 3u|term|  (frozen while out)
  tau_raw = -kp e - kv thetadot - sum terms   b = kp b_e + kv b_thetadot + sum b_term
                                                  + u (2|kp e| + 2|kv thetadot| + 2|tau_raw| + (n+1) sum|term|)
  v_ctrl, dt_margin likewise; saturation is non-expansive.
  A value x with bound b, encoded at scale q after a float division (u|x/q|): the raw values
  differ by at most floor((b + 2u|x|) / q) + 1 LSB (the +1: both may sit either side of a rounding
  boundary).

The discrete identity (law.py) on the target's own values,
  v[k+1] - v[k] = -tau_raw[k] dtheta - kv thetadot[k] dtheta + 1/2 (kp + sum kf f[k]^2) dtheta^2,
holds up to the rounding of that one tick only (the target's I and e enter both sides):
  |R| <= 8u (|v[k]| + |v[k+1]|) + 2u kp (|e[k]| + |e[k+1]|)^2 + 2u sum kf |I[k+1]| (|I[k+1]| + 2|f dtheta|)
         + 4u (|kp e| + |kv thetadot| + |tau_raw| + sum |term|) |dtheta|
with the target's float gains."""
from __future__ import annotations

import math

import numpy as np

U = 2.0 ** -24


def f32(x: float) -> float:
    return float(np.float32(x))


def running_bounds(records: list, active: list[int], kf: tuple, kp: float, kv: float, dt_s: float, increment: bool = True) -> list[dict]:
    """Per tick: absolute bounds on the target's tau, v_ctrl, dt_margin, theta and each I_i."""
    n = len(kf)
    E = [0.0] * n  # accumulated bound on I_i (excluding theta's telescoped part)
    Q = [0.0] * n  # sum |theta_k| |f_k - f_k-1| since the reset
    first = [None] * n  # (|f|, |theta|) at the reset
    frozen = [0.0] * n  # bound on a frozen term
    prev = None
    out = []
    for k, r in enumerate(records):
        th, thd = r.theta_rad, r.thetadot_rad_s
        running = r.state == 3 and prev is not None and prev.state == 3
        fresh = not running  # the law was (re)primed: I = 0 and no step
        b_th = 2 * U * abs(th) if math.isfinite(th) else 0.0
        b_thd = 2 * U * abs(thd) if math.isfinite(thd) else 0.0
        bI = [0.0] * n
        b_terms = []
        S = 0.0
        sum_abs_terms = 0.0
        for i in range(n):
            on = active[k] >> i & 1
            was = prev is not None and active[k - 1] >> i & 1
            I = r.integrals[i]
            f = r.f[i] if math.isfinite(r.f[i]) else 0.0
            if fresh or not on or not was:
                if on and (fresh or not was):
                    E[i], Q[i], first[i] = 0.0, 0.0, (abs(f), abs(th))
                if not on:
                    bI[i] = E[i] + Q[i]
                    b_terms.append(frozen[i])
                    continue
            else:
                fp = prev.f[i]
                step = th - prev.theta_rad if increment else prev.thetadot_rad_s * dt_s
                E[i] += U * abs(I) + 2 * U * abs(fp * step) + abs(step) * 4 * U * abs(fp)
                if increment:
                    fpp = records[k - 2].f[i] if k >= 2 and active[k - 2] >> i & 1 and records[k - 2].state == 3 else fp
                    Q[i] += 2 * U * abs(prev.theta_rad) * abs(fp - fpp)
                else:
                    E[i] += abs(fp) * dt_s * 2 * U * abs(prev.thetadot_rad_s)
            f0, th0 = first[i] or (0.0, 0.0)
            tele = 2 * U * (abs(prev.f[i] if prev is not None and math.isfinite(prev.f[i]) else 0.0) * abs(th) + f0 * th0) if increment else 0.0
            bI[i] = E[i] + Q[i] + tele
            term = kf[i] * f * I
            b_term = kf[i] * (4 * U * abs(f) * abs(I) + abs(f) * bI[i]) + 3 * U * abs(term)
            frozen[i] = b_term
            b_terms.append(b_term)
            S += term
            sum_abs_terms += abs(term)
        e = th - r.setpoint_rad if math.isfinite(th) else 0.0
        b_e = b_th + U * abs(r.setpoint_rad) + U * abs(e)
        tau_raw = r.tau_raw_nm
        b_tau = kp * b_e + kv * b_thd + sum(b_terms) + U * (2 * abs(kp * e) + 2 * abs(kv * thd if math.isfinite(thd) else 0.0)
                                                           + 2 * abs(tau_raw) + (n + 1) * sum_abs_terms)
        v_int = sum(kf[i] * r.integrals[i] ** 2 for i in range(n))
        b_v = kp * abs(e) * b_e + sum(kf[i] * abs(r.integrals[i]) * bI[i] for i in range(n)) + 5 * U * 0.5 * kp * e * e \
            + 4 * U * 0.5 * v_int + U * abs(r.v_ctrl if math.isfinite(r.v_ctrl) else 0.0)
        fs = [r.f[i] if math.isfinite(r.f[i]) else 0.0 for i in range(n)]
        curv = sum(kf[i] * fs[i] ** 2 for i in range(n))
        b_curv = sum(kf[i] * 2 * abs(fs[i]) * 4 * U * abs(fs[i]) for i in range(n)) + (3 + n) * U * curv
        b_m = dt_s / (2 * kv) * (b_curv + 5 * U * (kp + curv)) + 2 * U * (1 + abs(r.dt_margin if math.isfinite(r.dt_margin) else 0.0))
        out.append({"tau": b_tau, "v_ctrl": b_v, "dt_margin": b_m, "theta": b_th, "I": bI})
        prev = r
    return out


def lsb_bound(x: float, b: float, q: float) -> int:
    """Raw-value difference allowed for a value x known to within b, encoded at scale q."""
    return int((b + 2 * U * abs(x)) // q) + 1


def identity_residuals(target: list[dict], kf: tuple, kp: float, kv: float) -> list[tuple[int, float, float]]:
    """(tick, |R|, bound) of the discrete identity on the target's own float values, for every
    pair of consecutive healthy RUNNING ticks (all channels in, no saturation, same setpoint)."""
    kp32, kv32, kf32 = f32(kp), f32(kv), tuple(f32(k) for k in kf)
    out = []
    for k in range(1, len(target) - 1):
        a, b = target[k], target[k + 1]
        if not (a["state"] == b["state"] == 3 and a["has_out"] == b["has_out"] == 1 and a["faults"] == b["faults"] == 0):
            continue
        if a["tau"] != a["tau_raw"] or a["setpoint"] != b["setpoint"] or not target[k - 1]["state"] == 3:
            continue
        dth = b["theta"] - a["theta"]
        n = len(kf)
        e0, e1 = a["theta"] - a["setpoint"], b["theta"] - b["setpoint"]
        rhs = -a["tau_raw"] * dth - kv32 * a["thetadot"] * dth + 0.5 * (kp32 + sum(kf32[i] * a["f"][i] ** 2 for i in range(n))) * dth * dth
        R = (b["v_ctrl"] - a["v_ctrl"]) - rhs
        terms = sum(abs(kf32[i] * a["f"][i] * a["integrals"][i]) for i in range(n))
        bound = 8 * U * (abs(a["v_ctrl"]) + abs(b["v_ctrl"])) + 2 * U * kp32 * (abs(e0) + abs(e1)) ** 2 \
            + 2 * U * sum(kf32[i] * abs(b["integrals"][i]) * (abs(b["integrals"][i]) + 2 * abs(a["f"][i] * dth)) for i in range(n)) \
            + 4 * U * (abs(kp32 * e0) + abs(kv32 * a["thetadot"]) + abs(a["tau_raw"]) + terms) * abs(dth)
        out.append((k, abs(R), bound))
    return out
