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
from dataclasses import dataclass

from .config import Gains


@dataclass(frozen=True, slots=True)
class LawState:
    """Accumulators and the previous sample that the next increment needs."""

    integrals: tuple[float, ...]
    prev_theta: float = 0.0
    prev_thetadot: float = 0.0
    prev_f: tuple[float, ...] = ()
    primed: bool = False  # False until one sample has been taken since arming

    @classmethod
    def zero(cls, n_channels: int) -> "LawState":
        return cls(integrals=(0.0,) * n_channels)


@dataclass(frozen=True, slots=True)
class Measurement:
    """Plain values in SI units: the hub angle, its rate and one f_i per channel."""

    theta_rad: float
    thetadot_rad_s: float
    f: tuple[float, ...] = ()


@dataclass(frozen=True, slots=True)
class LawOutput:
    tau_raw_nm: float  # before saturation
    tau_nm: float  # saturated to the torque limit
    v_ctrl: float  # kp/2 e^2 + sum kf_i/2 I_i^2: the controller's part of V
    dt_margin: float  # sampled-data condition margin (> 0: inside)
    saturated: bool
    valid: bool  # False: a non-finite input; torque is 0 and the state is unchanged


def _finite(m: Measurement) -> bool:
    return math.isfinite(m.theta_rad) and math.isfinite(m.thetadot_rad_s) and all(math.isfinite(v) for v in m.f)


def control_step(
    state: LawState,
    meas: Measurement,
    theta_f: float,
    gains: Gains,
    torque_limit: float,
    dt: float,
    accumulation: str = "increment",
) -> tuple[LawState, LawOutput]:
    """One tick of equation (10).  Returns the new state and the torque to apply."""
    kf = gains.kf
    if len(meas.f) != len(kf) or not _finite(meas):
        return state, LawOutput(0.0, 0.0, math.nan, math.nan, False, False)
    integrals = state.integrals
    if state.primed:
        if accumulation == "increment":
            step = meas.theta_rad - state.prev_theta
        else:
            step = state.prev_thetadot * dt
        integrals = tuple(i + fp * step for i, fp in zip(integrals, state.prev_f))
    e = meas.theta_rad - theta_f
    strain_term = 0.0
    v_int = 0.0
    curv = 0.0
    for k, f, i in zip(kf, meas.f, integrals):
        strain_term += k * f * i
        v_int += k * i * i
        curv += k * f * f
    tau_raw = -gains.kp_nm_per_rad * e - gains.kv_nms_per_rad * meas.thetadot_rad_s - strain_term
    if not math.isfinite(tau_raw):  # e.g. an accumulator driven to overflow: refuse, never output it
        return state, LawOutput(0.0, 0.0, math.nan, math.nan, False, False)
    tau = min(max(tau_raw, -torque_limit), torque_limit)
    kp = gains.kp_nm_per_rad
    out = LawOutput(
        tau_raw_nm=tau_raw,
        tau_nm=tau,
        v_ctrl=0.5 * kp * e * e + 0.5 * v_int,
        dt_margin=1.0 - dt * (kp + curv) / (2.0 * gains.kv_nms_per_rad),
        saturated=tau != tau_raw,
        valid=True,
    )
    new_state = LawState(integrals, meas.theta_rad, meas.thetadot_rad_s, meas.f, True)
    return new_state, out
