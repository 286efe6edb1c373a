"""firmware_model.law: the pure control law of Lemma 1 against hand-computed values."""
import math

import pytest

from firmware_model import Channel, ConfigError, FirmwareConfig, Gains, Limits, LawState, Measurement, control_step

G = Gains(2.0, 1.0, (Channel("strain", 0.0, 10.0),))
PRIMED = LawState(integrals=(0.5,), prev_theta=0.1, prev_thetadot=0.3, prev_f=(0.2,), primed=True)
MEAS = Measurement(0.3, 0.4, (0.25,))


def test_increment_form_against_hand_computation():
    state, out = control_step(PRIMED, MEAS, 1.0, G, 100.0, 0.01, "increment")
    # I = 0.5 + 0.2 (0.3 - 0.1) = 0.54;  tau = -2 (0.3 - 1) - 0.4 - 10 * 0.25 * 0.54 = -0.35
    assert state.integrals == pytest.approx((0.54,))
    assert out.tau_nm == pytest.approx(-0.35)
    assert out.v_ctrl == pytest.approx(0.5 * 2 * 0.49 + 0.5 * 10 * 0.54**2)
    assert out.dt_margin == pytest.approx(1 - 0.01 * (2 + 10 * 0.25**2) / 2)
    assert (state.prev_theta, state.prev_thetadot, state.prev_f) == (0.3, 0.4, (0.25,))


def test_rectangular_form_against_hand_computation():
    state, out = control_step(PRIMED, MEAS, 1.0, G, 100.0, 0.01, "rectangular")
    # I = 0.5 + 0.2 * 0.3 * 0.01 = 0.5006
    assert state.integrals == pytest.approx((0.5006,))
    assert out.tau_nm == pytest.approx(1.4 - 0.4 - 10 * 0.25 * 0.5006)


def test_first_sample_after_arming_does_not_accumulate():
    state, out = control_step(LawState.zero(1), MEAS, 1.0, G, 100.0, 0.01)
    assert state.integrals == (0.0,) and state.primed
    assert out.tau_nm == pytest.approx(1.4 - 0.4)


def test_joint_pd_is_the_kf_zero_case():
    pd = Gains(2.0, 1.0, ())
    zero = Gains(2.0, 1.0, (Channel("strain", 0.0, 0.0),))
    _, a = control_step(LawState.zero(0), Measurement(0.3, 0.4), 1.0, pd, 100.0, 0.01)
    _, b = control_step(PRIMED, MEAS, 1.0, zero, 100.0, 0.01)
    assert a.tau_nm == b.tau_nm == pytest.approx(-2 * (0.3 - 1) - 0.4)


def test_several_channels_sum_channel_by_channel():
    g = Gains(2.0, 1.0, (Channel("strain", 0.0, 10.0), Channel("acceleration", 1.0, 3.0)))
    st = LawState((0.5, -1.0), 0.1, 0.3, (0.2, 2.0), True)
    state, out = control_step(st, Measurement(0.3, 0.4, (0.25, -1.5)), 1.0, g, 100.0, 0.01)
    i0, i1 = 0.5 + 0.2 * 0.2, -1.0 + 2.0 * 0.2
    assert state.integrals == pytest.approx((i0, i1))
    assert out.tau_nm == pytest.approx(1.4 - 0.4 - 10 * 0.25 * i0 - 3 * (-1.5) * i1)


def test_torque_saturates_at_the_limit():
    _, out = control_step(LawState.zero(0), Measurement(-5.0, 0.0), 1.0, Gains(2.0, 1.0, ()), 3.0, 0.01)
    assert out.tau_raw_nm == pytest.approx(12.0) and out.tau_nm == 3.0 and out.saturated


@pytest.mark.parametrize("bad", [Measurement(math.nan, 0, (0.1,)), Measurement(0, math.inf, (0.1,)),
                                 Measurement(0, 0, (math.nan,)), Measurement(0, 0, ())])
def test_non_finite_or_missing_input_is_refused_with_zero_torque(bad):
    state, out = control_step(PRIMED, bad, 1.0, G, 100.0, 0.01)
    assert not out.valid and out.tau_nm == 0.0 and state is PRIMED


def test_overflowing_torque_is_refused():
    st = LawState((1e308,), 0.0, 0.0, (1e10,), True)
    _, out = control_step(st, Measurement(1.0, 0.0, (1e300,)), 0.0, G, 10.0, 0.01)
    assert not out.valid and out.tau_nm == 0.0


@pytest.mark.parametrize(
    "make,needle",
    [(lambda: Gains(0.0, 1.0), "kp"), (lambda: Gains(1.0, -1.0), "kv"), (lambda: Gains(1.0, float("nan")), "kv"),
     (lambda: Channel("strain", 0.0, -1.0), "kf"), (lambda: Channel("torsion", 0.0, 1.0), "kind"),
     (lambda: FirmwareConfig(rate_hz=0), "rate_hz"), (lambda: FirmwareConfig(theta_f_rad=9.0), "setpoint"),
     (lambda: Limits(torque_limit_nm=float("inf")), "torque_limit_nm"), (lambda: FirmwareConfig(accumulation="trapezoid"), "accumulation")],
)
def test_bad_configuration_is_rejected_whole_with_a_reason(make, needle):
    with pytest.raises(ConfigError, match=needle):
        make()
