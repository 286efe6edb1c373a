"""The control law of Lemma 1 (equation (10)) in discrete time.  Pure: no clock, no bus, no I/O.

    tau[k] = -kp (theta[k] - theta_f) - kv thetadot[k] - sum_i kf_i f_i[k] I_i[k]

The accumulator I_i[k] holds the samples up to k - 1 and is advanced at the start of tick k:

    increment   (default)  I_i[k] = I_i[k-1] + f_i[k-1] (theta[k] - theta[k-1])
    rectangular            I_i[k] = I_i[k-1] + f_i[k-1] thetadot[k-1] dt

The increment form needs no velocity.  With the plant's exact ZOH step and no damping,
E[k+1] - E[k] = tau[k] dtheta[k] exactly, and with V[k] = E[k] + kp/2 e[k]^2 + sum kf_i/2 I_i[k]^2
(the sampled (11)) it gives, for any values of f (noise, quantization, bias):

    V[k+1] - V[k] = -kv thetadot[k] dtheta[k] + 1/2 (kp + sum_i kf_i f_i[k]^2) dtheta[k]^2
                    + (tau[k] - tau_raw[k]) dtheta[k]                       (saturation only)

since e[k+1]^2 - e[k]^2 = (2 e[k] + dtheta) dtheta and I[k+1]^2 - I[k]^2 = (2 I[k] + f dtheta) f dtheta.
With dtheta ~ thetadot dt the right side is negative when

    dt < 2 kv / (kp + sum_i kf_i f_i^2)          (the sampled-data condition)

and `dt_margin` = 1 - dt (kp + sum kf_i f_i^2) / (2 kv) reports how far inside it the tick is.
The rectangular form is the textbook Euler rule; it has no such exact identity (its error in I
is O(dt) per unit time), which is why it is not the default.
"""
from __future__ import annotations

import math
from typing import NamedTuple

from .config import Gains


# ---- the law's arithmetic, defined once ---------------------------------------------------------
# Plain scalar functions: the firmware's control_step below uses them, and the compiled kernels
# (sim_plant/direct_jit.py, sim_plant/sweep_jit.py) compile these very functions with numba, so
# a change to the law is one edit here (tests/test_kernels.py checks the kernels follow one).
def increment(integral: float, f_prev: float, step: float) -> float:
    """I_i[k] = I_i[k-1] + f_i[k-1] step (step: theta[k] - theta[k-1], or thetadot[k-1] dt)."""
    return integral + f_prev * step


def channel_term(kf: float, f: float, integral: float) -> float:
    """kf_i f_i I_i: channel i's part of the torque (equation (10))."""
    return kf * f * integral


def raw_torque(kp: float, kv: float, e: float, thetadot: float, strain_term: float) -> float:
    """-kp (theta - theta_f) - kv thetadot - sum_i kf_i f_i I_i, before saturation."""
    return -kp * e - kv * thetadot - strain_term


def saturate(tau_raw: float, limit: float) -> float:
    return min(max(tau_raw, -limit), limit)


def v_ctrl(kp: float, e: float, v_int: float) -> float:
    """The controller's part of V: kp/2 e^2 + sum_i kf_i/2 I_i^2 (v_int = sum kf_i I_i^2)."""
    return 0.5 * kp * e * e + 0.5 * v_int


def margin(dt: float, kp: float, kv: float, curv: float) -> float:
    """1 - dt (kp + sum kf_i f_i^2) / (2 kv) (curv = sum kf_i f_i^2): > 0 inside the sampled-data condition."""
    return 1.0 - dt * (kp + curv) / (2.0 * kv)


class LawState(NamedTuple):
    """Accumulators, the previous sample the next increment needs, and each channel's last term
    (what fades out if the channel is taken out of service)."""

    integrals: tuple[float, ...]
    prev_theta: float = 0.0
    prev_thetadot: float = 0.0
    prev_f: tuple[float, ...] = ()
    primed: bool = False  # False until one sample has been taken since arming
    active: tuple[bool, ...] = ()  # channels in service on the previous tick
    terms: tuple[float, ...] = ()  # kf_i f_i I_i of the previous tick

    @classmethod
    def zero(cls, n_channels: int) -> "LawState":
        return cls(integrals=(0.0,) * n_channels, prev_f=(0.0,) * n_channels, active=(True,) * n_channels,
                   terms=(0.0,) * n_channels)


class Measurement(NamedTuple):
    """Plain values in SI units: the hub angle, its rate and one f_i per channel."""

    theta_rad: float
    thetadot_rad_s: float
    f: tuple[float, ...] = ()


class LawOutput(NamedTuple):
    tau_raw_nm: float  # before saturation
    tau_nm: float  # saturated to the torque limit
    v_ctrl: float  # kp/2 e^2 + sum kf_i/2 I_i^2: the controller's part of V
    dt_margin: float  # sampled-data condition margin (> 0: inside)
    saturated: bool
    valid: bool  # False: a non-finite input; torque is 0 and the state is unchanged


_INVALID = LawOutput(0.0, 0.0, math.nan, math.nan, False, False)


def control_step(
    state: LawState,
    meas: Measurement,
    theta_f: float,
    gains: Gains,
    torque_limit: float,
    dt: float,
    accumulation: str = "increment",
    active: tuple[bool, ...] | None = None,
    fade: tuple[float, ...] | None = None,
) -> tuple[LawState, LawOutput]:
    """One tick of equation (10).  Returns the new state and the torque to apply.

    `active[i]` False takes channel i out of service: its sample is not used (it may be NaN),
    its accumulator is frozen, and its last term is applied scaled by `fade[i]` (1 -> 0 over the
    fade time, so the torque stays continuous).  A channel coming back into service restarts
    from I_i = 0, so its term starts at zero: no torque jump.  With every channel active this is
    exactly the law and the identity of the module docstring."""
    kf = gains.kf
    n = len(kf)
    theta, thetadot, fs = meas
    if len(fs) != n or not (math.isfinite(theta) and math.isfinite(thetadot)):
        return state, _INVALID
    integrals0, prev_theta, prev_thetadot, prev_f, primed, was, old_terms = state
    if active is None:
        active = (True,) * n
    for v, a in zip(fs, active):
        if a and not math.isfinite(v):
            return state, _INVALID
    was = was or (True,) * n
    prev_f = prev_f or (0.0,) * n
    old_terms = old_terms or (0.0,) * n
    if primed:
        step = theta - prev_theta if accumulation == "increment" else prev_thetadot * dt
    else:
        step = 0.0
    e = theta - theta_f
    kp = gains.kp_nm_per_rad
    kv = gains.kv_nms_per_rad
    strain_term = v_int = curv = 0.0
    integrals, terms, f_used = [], [], []
    for i in range(n):
        k, I = kf[i], integrals0[i]
        if active[i]:
            I = increment(I, prev_f[i], step) if was[i] else 0.0  # back in service: restart from I = 0
            f = fs[i]
            term = channel_term(k, f, I)
            curv += k * f * f
            strain_term += term
        else:
            f, term = 0.0, old_terms[i]  # frozen at its last value while out of service
            strain_term += term * (fade[i] if fade else 0.0)
        v_int += k * I * I
        integrals.append(I)
        terms.append(term)
        f_used.append(f)
    tau_raw = raw_torque(kp, kv, e, thetadot, strain_term)
    if not math.isfinite(tau_raw):  # e.g. an accumulator driven to overflow: refuse, never output it
        return state, _INVALID
    tau = saturate(tau_raw, torque_limit)
    out = LawOutput(tau_raw, tau, v_ctrl(kp, e, v_int), margin(dt, kp, kv, curv), tau != tau_raw, True)
    new_state = LawState(tuple(integrals), theta, thetadot, tuple(f_used), True, tuple(active), tuple(terms))
    return new_state, out
