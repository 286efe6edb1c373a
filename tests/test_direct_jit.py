"""The compiled direct engine gives the firmware object's trajectory, or declines: with the ideal hub
and with every effect of the real one (sim_plant.hub)."""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from firmware_model import Channel, Fault, FirmwareConfig, Gains, Limits
from flexrig.rigfile import load_rig
from flexrig.simrun import make_model
from sim_plant import BeamParams, build_model
from sim_plant.direct import run_direct
from sim_plant.direct_jit import numba, run_direct_compiled

pytestmark = pytest.mark.skipif(numba is None, reason="numba (a dependency) did not import on this platform")

MODEL = build_model(BeamParams(), "amm", 4)
BASE = FirmwareConfig()
TWO = Gains(14.58, 5.83, (Channel("strain", 0.0, 500.0), Channel("acceleration", 1.0, 2.0)))


def same(cfg: FirmwareConfig, seconds: float = 2.0, x0=None) -> None:
    fast = run_direct_compiled(MODEL, cfg, seconds, x0=x0)
    ref = run_direct(MODEL, cfg, seconds, x0=x0)
    assert fast is not None
    assert ref.firmware.state.name == "RUNNING" and int(ref.firmware.faults) == 0
    np.testing.assert_array_equal(fast.t, ref.trajectory.t)
    # the plant step's matrix product sums in another order than numpy's: a few ulps, no more
    np.testing.assert_allclose(fast.X, ref.trajectory.X, rtol=0, atol=1e-12)
    np.testing.assert_allclose(fast.tau, ref.trajectory.tau, rtol=0, atol=1e-11)
    np.testing.assert_allclose(fast.integrals, ref.trajectory.integrals, rtol=0, atol=1e-13)


@pytest.mark.parametrize("cfg", [
    BASE,
    replace(BASE, gains=TWO),
    replace(BASE, gains=Gains(14.58, 5.83, ())),  # joint PD alone
    replace(BASE, gains=Gains(14.58, 5.83, (Channel("strain", 0.2, 0.0),))),  # a channel with kf = 0
    replace(BASE, accumulation="rectangular"),
    replace(BASE, limits=Limits(torque_limit_nm=2.0)),  # saturates for the first tenths of a second
    replace(BASE, rate_hz=500.0, theta_f_rad=-1.0),
], ids=["paper-kf500", "strain+accel", "pd-only", "kf0", "rectangular", "saturating", "500Hz"])
def test_compiled_matches_firmware_object(cfg):
    same(cfg)


def test_compiled_matches_from_a_deformed_start():
    x0 = np.zeros(2 * MODEL.n_dof)
    x0[1], x0[MODEL.n_dof + 2] = 0.01, -0.5
    no_zeroing = replace(BASE, zero_window_s=0.0)  # a vibrating beam cannot be zeroed: a study of the law alone
    same(no_zeroing, 1.0, x0=x0)
    assert run_direct_compiled(MODEL, BASE, 1.0, x0=x0) is None  # with zeroing it declines: the firmware refuses the tare
    assert run_direct(MODEL, BASE, 1.0, x0=x0).firmware.zeroing.state.name.startswith("REFUSED")


def test_declines_when_a_channel_would_go_out_of_service():
    cfg = replace(BASE, gains=Gains(14.58, 5.83, (Channel("strain", 0.0, 500.0, range_f=0.05),)))
    assert run_direct_compiled(MODEL, cfg, 2.0) is None
    ref = run_direct(MODEL, cfg, 2.0)  # what the caller then runs: the firmware's channel policy acts
    assert any(r.faults & Fault.CHANNEL_INVALID for r in ref.firmware.records)


def test_declines_without_a_torque_limit():
    cfg = replace(BASE, limits=Limits(torque_limit_nm=None))
    assert run_direct_compiled(MODEL, cfg, 0.1) is None


# ---- the real hub (sim_plant.hub): every effect, HubPlant's own step compiled into the loop ---------
ROOT = Path(__file__).resolve().parents[1]
RIG = load_rig(ROOT / "examples" / "real-hub.toml")  # the paper's kf = 500 case, zeroing 0.2 s, the encoder on the motor
REAL = RIG.hub


def _real(effect: str):
    return REAL if effect == "all" else REAL.only(effect)


@pytest.mark.parametrize("effect,gains", [("friction", None), ("cogging", None), ("backlash", None), ("all", None), ("all", TWO)],
                         ids=["friction", "cogging", "backlash", "all", "all-strain+accel"])
def test_compiled_steps_every_hub_effect_as_the_firmware_object(effect, gains):
    """The compiled run and the firmware object on HubPlant, case by case over 2 s: the same
    trajectory to 1e-12 (rad, rad/s, N m).  Both call one compiled function (sim_plant.hub_kernel.step)
    on HubPlant's arrays with the same tick length, so they agree to the bit here; the tolerance is
    not widened to the 1e-8 rad that one ulp becomes when it turns a discrete decision (the drive's
    torque quantum, stick or slip) the other way: beyond 1e-12 they no longer compute the same thing."""
    hub = _real(effect)
    cfg = RIG.firmware if gains is None else replace(RIG.firmware, gains=gains)
    model = make_model(RIG)
    fast = run_direct_compiled(model, cfg, 2.0, hub=hub)
    ref = run_direct(model, cfg, 2.0, hub=hub)
    assert fast is not None
    assert ref.firmware.state.name == "RUNNING" and int(ref.firmware.faults) == 0
    tr = ref.trajectory
    np.testing.assert_array_equal(fast.t, tr.t)
    np.testing.assert_allclose(fast.theta, tr.theta, rtol=0, atol=1e-12)
    np.testing.assert_allclose(fast.X, tr.X, rtol=0, atol=1e-12)
    np.testing.assert_allclose(fast.tau[:-1], tr.tau[:-1], rtol=0, atol=1e-12)  # (the last sample: the plant's net torque there)
    np.testing.assert_allclose(fast.integrals, tr.integrals, rtol=0, atol=1e-12)
    assert ref.rig.plant.events > 0 or effect == "cogging"  # switching was located (the play, stick and slip)
    ideal = run_direct_compiled(model, cfg, 2.0)
    assert np.max(np.abs(ideal.theta - tr.theta)) > 1e-4  # the effects were there to model


def test_compiled_real_hub_from_a_deflected_start_and_with_noise():
    """x0 placed as HubPlant places it (the motor mid-play, moving with the hub), no zeroing; and a
    noise array added to the samples as a sensor model adding the same numbers."""
    model = make_model(RIG)
    cfg = replace(RIG.firmware, zero_window_s=0.0)
    x0 = np.zeros(2 * model.n_dof)
    x0[1], x0[model.n_dof] = 0.01, 0.3
    noise = 0.01 * np.random.default_rng(4).standard_normal((1000, 1))
    rows = iter(noise)
    sensor = lambda th, thd, f: (th, thd, tuple(v + e for v, e in zip(f, next(rows))))  # noqa: E731
    fast = run_direct_compiled(model, cfg, 1.0, x0=x0, hub=REAL, noise=noise)
    ref = run_direct(model, cfg, 1.0, x0=x0, hub=REAL, sensor=sensor).trajectory
    np.testing.assert_allclose(fast.X, ref.X, rtol=0, atol=1e-12)
    quiet = run_direct_compiled(model, cfg, 1.0, x0=x0, hub=REAL)
    assert np.max(np.abs(quiet.tau - fast.tau)) > 1e-3  # the noise reached the torque


def test_compiled_declines_a_real_hub_run_that_leaves_the_healthy_path():
    cfg = replace(RIG.firmware, gains=Gains(14.58, 5.83, (Channel("strain", 0.0, 500.0, range_f=0.05),)))
    assert run_direct_compiled(make_model(RIG), cfg, 2.0, hub=REAL) is None


def test_declines_when_the_drift_watch_would_take_a_channel_out():
    """A stuck hub is still, so the firmware's drift watch averages the ringing beam's strain: with a
    tight drift_limit_f a block's mean passes it and the channel leaves service.  The kernel sums
    the blocks as the firmware does and declines that run; with the rig file's limit it runs."""
    tight = Channel("strain", 0.0, 500.0, drift_warn_f=1e-3, drift_limit_f=1e-3)
    cfg = replace(RIG.firmware, gains=Gains(14.58, 5.83, (tight,)))
    ref = run_direct(make_model(RIG), cfg, 3.0, hub=REAL)
    assert any(r.faults & Fault.CHANNEL_DRIFT for r in ref.firmware.records)
    assert run_direct_compiled(make_model(RIG), cfg, 3.0, hub=REAL) is None
    assert run_direct_compiled(make_model(RIG), RIG.firmware, 3.0, hub=REAL) is not None


def test_declines_where_the_firmware_would_call_the_encoder_implausible():
    """The motor-side encoder rebounds in the gear's play at the step's start; with a
    max_hub_velocity_rad_s below that rebound the firmware faults, and the kernel, which checks the
    firmware's bounds on the encoder's angle and velocity, declines instead of running on."""
    model = make_model(RIG)
    peak = np.max(np.abs(run_direct_compiled(model, RIG.firmware, 0.5, hub=REAL).X[:, model.n_dof]))  # the hub's own velocity
    slow = replace(RIG.firmware, limits=replace(RIG.firmware.limits, max_hub_velocity_rad_s=0.5 * peak))
    ref = run_direct(model, slow, 0.5, hub=REAL)
    assert ref.firmware.state.name != "RUNNING" and ref.firmware.faults & Fault.ENCODER_INVALID
    assert run_direct_compiled(model, slow, 0.5, hub=REAL) is None
