"""Identification experiments the firmware runs itself (issue 18): a bounded excitation inside a
torque and angle envelope given in the request, under every check of RUNNING.

    step     a joint-PD step: tau = -kp (theta - (theta0 + A)) - kv thetadot     (A in rad)
    chirp    a torque chirp around the held angle: tau = -kp (theta - theta0) - kv thetadot
             + A sin(2 pi (f_low t + (f_high - f_low) t^2 / (2 T)))                  (A in N m)
    release  a torque doublet, +A for 0.5 / f_high s (a whole number of loop periods, at least
             one) then -A as long, then zero torque: the arm
             vibrates freely at the hub-beam frequencies, the hub free (its angular momentum
             returns to zero with the doublet)                                   (A in N m)

theta0 is the hub angle at the experiment's first RUNNING tick, t the time since, T the duration.
A request outside the envelope or the envelope outside the Limits is refused with a sentence
(`problem`); while running, a torque beyond the envelope or the hub beyond theta0 +- the angle
envelope stops the experiment (back to IDLE, torque off): never clipped (`breach`).

Pure functions of plain values: the firmware (firmware.py) owns the state and calls these."""
from __future__ import annotations

import math
from dataclasses import dataclass

from .config import Limits

KINDS = ("step", "chirp", "release")


@dataclass(frozen=True, slots=True)
class ExperimentSpec:
    """One experiment request, as plain values (the hal decodes ExperimentRequest into this)."""

    kind: str
    amplitude: float  # step: rad; chirp, release: N m
    torque_envelope_nm: float
    angle_envelope_rad: float
    duration_s: float
    f_low_hz: float = 0.0
    f_high_hz: float = 0.0

    def problem(self, limits: Limits, theta_rad: float, rate_hz: float) -> str:
        """Why the firmware refuses this request with the hub at theta_rad ('' if it does not)."""
        why = self.request_problem(limits, rate_hz)
        if why:
            return why
        if not math.isfinite(theta_rad):
            return f"{self.kind}: the hub angle is not known yet (no plausible encoder sample)"
        lo, hi = theta_rad - self.angle_envelope_rad, theta_rad + self.angle_envelope_rad
        if not (limits.theta_min_rad <= lo and hi <= limits.theta_max_rad):
            return (f"{self.kind}: the angle envelope [{lo:.4f}, {hi:.4f}] rad around the hub's {theta_rad:.4f} rad leaves the joint "
                    f"limits [{limits.theta_min_rad}, {limits.theta_max_rad}] rad")
        return ""

    def request_problem(self, limits: Limits | None, rate_hz: float | None) -> str:
        """What is wrong with the request itself, wherever the hub is ('' if nothing): the part of
        the firmware's rule an operator host checks before sending (without the limits or the
        rate where it does not know them)."""
        if self.kind not in KINDS:
            return f"unknown experiment {self.kind!r} (known: {', '.join(KINDS)})"
        vals = (self.amplitude, self.torque_envelope_nm, self.angle_envelope_rad, self.duration_s, self.f_low_hz, self.f_high_hz)
        if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in vals):
            return f"{self.kind}: every value of the request must be a finite number, got {vals}"
        lim = limits.torque_limit_nm if limits is not None else math.inf
        if lim is None:
            return "no torque limit is set (torque_limit_nm in the rig file): no experiment can run"
        if not 0 < self.torque_envelope_nm <= lim:
            return f"{self.kind}: torque envelope {self.torque_envelope_nm:g} N m must be in (0, torque_limit_nm = {lim:g}] N m"
        if not self.angle_envelope_rad > 0:
            return f"{self.kind}: angle envelope must be > 0 rad, got {self.angle_envelope_rad:g}"
        if limits is not None and 2 * self.angle_envelope_rad > limits.theta_max_rad - limits.theta_min_rad:
            return (f"{self.kind}: the angle envelope +-{self.angle_envelope_rad:g} rad leaves the joint limits "
                    f"[{limits.theta_min_rad}, {limits.theta_max_rad}] rad wherever the hub is")
        if not self.duration_s > 0:
            return f"{self.kind}: duration must be > 0 s, got {self.duration_s:g}"
        if self.amplitude == 0:
            return f"{self.kind}: amplitude must not be 0"
        if self.kind == "step":
            if abs(self.amplitude) >= self.angle_envelope_rad:
                return f"step: the step {self.amplitude:g} rad must stay inside the angle envelope {self.angle_envelope_rad:g} rad"
            return ""
        if abs(self.amplitude) > self.torque_envelope_nm:
            return f"{self.kind}: amplitude {self.amplitude:g} N m exceeds the torque envelope {self.torque_envelope_nm:g} N m"
        if self.kind == "chirp" and not 0 <= self.f_low_hz < self.f_high_hz:
            return f"chirp: the band must have 0 <= f_low < f_high, got {self.f_low_hz:g} .. {self.f_high_hz:g} Hz"
        top = 0.25 * rate_hz if rate_hz is not None else math.inf
        if not 0 < self.f_high_hz < top:
            return f"{self.kind}: f_high {self.f_high_hz:g} Hz must be in (0, {top:g}) Hz (half the Nyquist frequency at {rate_hz:g} Hz)" \
                if rate_hz is not None else f"{self.kind}: f_high must be > 0 Hz, got {self.f_high_hz:g}"
        if self.kind == "release" and 1.0 / self.f_high_hz >= self.duration_s:
            return f"release: the doublet (1 / f_high = {1.0 / self.f_high_hz:g} s) must be shorter than the duration {self.duration_s:g} s"
        return ""


def excitation(spec: ExperimentSpec, t: float, theta: float, thetadot: float, theta0: float, kp: float, kv: float,
               period: float) -> float:
    """The torque the experiment asks for at t s after its start (before the envelope check), the
    loop running every period s."""
    if spec.kind == "step":
        return -kp * (theta - (theta0 + spec.amplitude)) - kv * thetadot
    if spec.kind == "chirp":
        sweep = (spec.f_high_hz - spec.f_low_hz) * t * t / (2.0 * spec.duration_s)
        return -kp * (theta - theta0) - kv * thetadot + spec.amplitude * math.sin(2.0 * math.pi * (spec.f_low_hz * t + sweep))
    half = max(1, round(0.5 / (spec.f_high_hz * period))) * period - 0.5 * period  # release (ticks at 0, period, ...)
    if t < half:
        return spec.amplitude
    if t < 2.0 * half + 0.5 * period:
        return -spec.amplitude
    return 0.0


def breach(spec: ExperimentSpec, tau: float, theta: float, theta0: float) -> str:
    """Why the experiment must stop now ('' if it need not): the torque it asks for is beyond the
    torque envelope, or the hub beyond the angle envelope around theta0."""
    if not (math.isfinite(tau) and abs(tau) <= spec.torque_envelope_nm):
        return f"{spec.kind}: the torque {tau:.4g} N m would exceed the torque envelope {spec.torque_envelope_nm:g} N m"
    if not abs(theta - theta0) <= spec.angle_envelope_rad:
        return f"{spec.kind}: the hub moved {theta - theta0:+.4f} rad from its start, beyond the angle envelope {spec.angle_envelope_rad:g} rad"
    return ""
