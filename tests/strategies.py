"""Hypothesis strategies for plants, gains, channels and disturbances: one module, reused by
every property test."""
from __future__ import annotations

import math

import numpy as np
from hypothesis import strategies as st

from firmware_model import Channel, FirmwareConfig, Gains, Limits
from hal.codec import Codec
from sim_plant import BeamParams, build_model

CODEC = Codec()


def log_uniform(lo: float, hi: float):
    return st.floats(math.log(lo), math.log(hi)).map(math.exp)


def highest_clamped_omega(p: BeamParams, modes: int) -> float:
    """Upper estimate of the highest clamped frequency of `modes` modes (the M_t = 0 value)."""
    return ((modes + 0.5) * math.pi / p.length_m) ** 2 * math.sqrt(p.flexural_rigidity_nm2 / p.linear_density_kg_per_m)


@st.composite
def beam_params(draw, damped: bool | None = None):
    damping = draw(st.sampled_from([0.0]) if damped is False else st.floats(0.005, 0.05) if damped else st.one_of(st.just(0.0), st.floats(0.005, 0.05)))
    return BeamParams(
        length_m=draw(st.floats(0.3, 2.0)),
        flexural_rigidity_nm2=draw(log_uniform(0.5, 50.0)),
        linear_density_kg_per_m=draw(log_uniform(0.02, 1.0)),
        hub_inertia_kgm2=draw(log_uniform(0.05, 5.0)),
        tip_mass_kg=draw(st.one_of(st.just(0.0), log_uniform(0.001, 1.0))),
        damping_ratio=damping,
    )


@st.composite
def plants(draw, damped: bool | None = None, max_omega: float | None = None, max_modes: int = 6):
    """A plant model: assumed modes (1-6) or finite elements (2-8 elements), random physics.
    max_omega bounds the stiffness for the continuous (explicit RK) properties."""
    p = draw(beam_params(damped))
    kind = draw(st.sampled_from(["amm", "fem"]))
    if kind == "amm":
        modes = draw(st.integers(1, max_modes))
        n_eff = modes
    else:
        elements = draw(st.integers(2, 8))
        modes, n_eff = 4, 2 * elements
    if max_omega is not None:
        # shrink the model until its highest mode is slow enough for an explicit integrator
        while n_eff > 1 and highest_clamped_omega(p, n_eff) > max_omega:
            n_eff -= 1
        if kind == "fem":
            kind, modes = "amm", n_eff
        else:
            modes = n_eff
    return build_model(p, kind, modes, None if kind == "amm" else elements)


def channel(L: float, kinds=("strain", "acceleration", "deflection", "rotation", "shear")):
    """One channel of Lemma 1 at an admissible location (strain in [0, L): y''(L) = 0)."""

    @st.composite
    def make(draw):
        kind = draw(st.sampled_from(kinds))
        x = draw(st.floats(0.0, 0.95 * L)) if kind in ("strain", "shear") else draw(st.floats(0.1 * L, L))
        # kf across decades, scaled to the kind so kf f^2 spans the same range as the paper's case
        scale = {"strain": 1.0, "shear": 0.1, "rotation": 4.0, "deflection": 20.0, "acceleration": 0.002}[kind]
        kf = draw(st.one_of(st.just(0.0), log_uniform(1.0, 2000.0).map(lambda k: k * scale)))
        return Channel(kind, x, kf)

    return make()


@st.composite
def gains(draw, L: float, max_channels: int = 3, kinds=("strain", "acceleration", "deflection", "rotation", "shear")):
    n = draw(st.integers(1, max_channels))
    chans = tuple(draw(channel(L, kinds)) for _ in range(n))
    return Gains(draw(log_uniform(0.5, 100.0)), draw(log_uniform(0.5, 50.0)), chans)


def firmware_config(g: Gains, theta_f: float, rate_hz: float, torque_limit: float = 1e6, max_velocity: float = 1e3) -> FirmwareConfig:
    """The properties are of the law on any plant: the joint's plausibility bounds (a real rig's
    hub speed and travel) are set wide enough not to act, unless a test asks for them."""
    limits = Limits(torque_limit_nm=torque_limit, theta_margin_rad=1e3, max_hub_velocity_rad_s=max_velocity)
    return FirmwareConfig(rate_hz=rate_hz, gains=g, limits=limits, theta_f_rad=theta_f)


setpoints = st.floats(-1.5, 1.5).filter(lambda v: abs(v) > 0.05)
rates = st.sampled_from([200.0, 500.0, 1000.0, 2000.0, 5000.0])

# quantization steps: the DBC's own resolutions (converted to f units) and coarser
DBC_STRAIN_STEP = CODEC.resolution("StrainSample", "Strain0") * 1e-6 / 0.001  # y'' step at c = 1 mm
DBC_ENCODER_STEP = CODEC.resolution("MotorFeedback", "EncoderAngle")
quant_steps = st.sampled_from([0.0, DBC_STRAIN_STEP, 10 * DBC_STRAIN_STEP, 1e-2, 5e-2])


@st.composite
def strain_noise(draw):
    """(kind, sigma, step, seed, latency): random Gaussian noise, or an adversarial bounded
    sequence (a square wave at the sample rate, the worst case for a sampled integrator), then
    quantization, then a latency of 0-3 samples."""
    return (draw(st.sampled_from(["gauss", "adversarial"])), draw(st.floats(0.0, 0.2)), draw(quant_steps),
            draw(st.integers(0, 2**16)), draw(st.integers(0, 3)))


def noisy_sensor(noise, n_channels: int):
    from collections import deque

    kind, sigma, step, seed, latency = noise
    rng = np.random.default_rng(seed)
    k = [0]
    late: deque = deque(maxlen=latency + 1)

    def q(v):
        return round(v / step) * step if step else v

    def sensor(theta, thetadot, f):
        k[0] += 1
        if kind == "gauss":
            n = rng.normal(0.0, sigma, size=len(f)) if sigma else np.zeros(len(f))
        else:
            n = np.full(len(f), sigma * (1 if k[0] % 2 else -1))
        late.append(tuple(q(v + float(e)) for v, e in zip(f, n)))
        return theta, thetadot, late[0]

    return sensor


def budget(n: int, **kw):
    """Settings for an expensive property: n examples in the `ci` profile, 40 n in `thorough`
    (FLEXRIG_HYPOTHESIS_PROFILE=thorough); other settings come from the loaded profile."""
    import os

    from hypothesis import HealthCheck, settings

    factor = 40 if os.environ.get("FLEXRIG_HYPOTHESIS_PROFILE") == "thorough" else 1
    return settings(max_examples=n * factor, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large], **kw)
