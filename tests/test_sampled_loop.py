"""The firmware at its rate against the exact ZOH plant: the discrete energy identity, agreement
with the continuous loop, and every feedback kind of Lemma 1."""
from dataclasses import replace

import numpy as np
import pytest

from firmware_model import Channel, FirmwareConfig, Gains
from sim_plant import BeamParams, build_model
from sim_plant.closed_loop import simulate_continuous
from sim_plant.direct import run_direct
from sim_plant.invariants import discrete_identity

from .oracles import max_increase

MODEL = build_model(BeamParams(), "amm", 4)
# The identity holds for any f, zeroed or not; with 50 microstrain of noise (the spread limit of a
# still arm) the tare would refuse, so the noisy cases study the law without it.
NO_TARE = FirmwareConfig(zero_window_s=0.0)


def noisy_quantized_strain(seed, sigma=0.05, step=0.01):
    rng = np.random.default_rng(seed)

    def sensor(theta, thetadot, f):
        return theta, thetadot, tuple(float(np.round((v + rng.normal(0, sigma)) / step) * step) for v in f)

    return sensor


def identity_residual(run):
    """V[k+1] - V[k] minus the right side of the exact identity (law.py docstring)."""
    dV, rhs = discrete_identity(run)
    return dV - rhs, run.trajectory.lyapunov


@pytest.mark.parametrize("seed", [0, 1])
def test_exact_discrete_energy_identity_under_strain_noise_and_quantization(seed):
    run = run_direct(MODEL, NO_TARE, 3.0, sensor=noisy_quantized_strain(seed))
    res, V = identity_residual(run)
    assert np.max(np.abs(res)) < 1e-12 * V[0]
    assert np.all(np.array([r.dt_margin for r in run.records]) > 0)


def test_identity_holds_with_saturation_term_when_the_torque_limit_bites():
    cfg = replace(NO_TARE, limits=__import__("firmware_model").Limits(torque_limit_nm=2.0))
    run = run_direct(MODEL, cfg, 2.0, sensor=noisy_quantized_strain(3))
    assert any(r.tau_raw_nm != r.tau_nm for r in run.records)
    res, V = identity_residual(run)
    assert np.max(np.abs(res)) < 1e-12 * V[0]


def test_rectangular_accumulation_has_no_exact_identity():
    cfg = FirmwareConfig(accumulation="rectangular")
    run = run_direct(MODEL, cfg, 3.0, sensor=noisy_quantized_strain(0))
    res, V = identity_residual(run)
    assert np.max(np.abs(res)) > 1e-9 * V[0]


@pytest.mark.parametrize("kf", [0.0, 500.0])
def test_1khz_sampled_loop_reproduces_the_continuous_loop(kf):
    """Tolerance: the ZOH delays the control by half a sample, so |theta_d - theta_c| is of order
    max|thetadot| * dt / 2 (about 5e-4 rad at 1 kHz), and halves when the rate doubles."""
    chans = [("strain", 0.0, kf)] if kf else []
    cont, _ = simulate_continuous(MODEL, 14.58, 5.83, chans, 0.5, rtol=1e-10, atol=1e-12)
    err = {}
    for rate in (1000.0, 2000.0):
        cfg = FirmwareConfig(rate_hz=rate, gains=Gains(14.58, 5.83, (Channel("strain", 0.0, kf),) if kf else ()))
        d = run_direct(MODEL, cfg, 10.0).trajectory
        c_theta = np.interp(d.t, cont.t, cont.theta)
        c_tip = np.interp(d.t, cont.t, cont.tip_angle)
        err[rate] = max(np.max(np.abs(d.theta - c_theta)), np.max(np.abs(d.tip_angle - c_tip)))
    assert err[1000.0] < 1.5e-3
    assert err[2000.0] < 0.6 * err[1000.0]


@pytest.mark.parametrize(
    "kind,x,kf",
    [("strain", 0.0, 500.0), ("strain", 0.5, 2000.0), ("acceleration", 1.0, 1.0), ("deflection", 1.0, 1e4),
     ("rotation", 1.0, 2e3), ("shear", 0.0, 5.0)],
)
def test_every_feedback_kind_regulates_with_V_non_increasing(kind, x, kf):
    cfg = FirmwareConfig(gains=Gains(14.58, 5.83, (Channel(kind, x, kf),)))
    run = run_direct(MODEL, cfg, 8.0)
    tr = run.trajectory
    assert max_increase(tr.lyapunov) < 1e-9
    assert abs(tr.theta[-1] - 0.5) < 0.01
    assert any(abs(r.integrals[0]) > 0 for r in run.records)  # the channel really acted
