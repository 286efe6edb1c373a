"""The firmware state machine: every transition, latching, and zero torque outside RUNNING."""
import math

from hypothesis import given
from hypothesis import strategies as st

from firmware_model import Channel, CommandResult, Fault, Firmware, FirmwareConfig, Gains, Inputs, State

CFG = FirmwareConfig(zero_window_s=0.0)  # the transitions alone; the tare before RUNNING is tested in test_zeroing.py
GOOD = Inputs(0.1, 0.2, 0.0, (0.05,), (0.0,))
STALE = Inputs(0.1, 0.2, 1.0, (0.05,), (0.0,))


def running():
    fw = Firmware(CFG)
    fw.boot()
    assert fw.arm() is CommandResult.ACCEPTED and fw.state is State.ARMED
    fw.update(0.0, 1e-3, GOOD)
    assert fw.state is State.RUNNING
    return fw


def test_boot_to_idle_on_the_first_tick():
    fw = Firmware(CFG)
    assert fw.state is State.BOOT
    cmd = fw.update(0.0, 1e-3, GOOD)
    assert fw.state is State.IDLE and cmd.torque_nm == 0.0


def test_arm_run_disarm():
    fw = running()
    assert fw.update(1e-3, 1e-3, GOOD).torque_nm != 0.0
    assert fw.disarm() is CommandResult.ACCEPTED and fw.state is State.IDLE
    assert fw.update(2e-3, 1e-3, GOOD).torque_nm == 0.0


def test_arm_is_refused_outside_idle():
    fw = running()
    assert fw.arm() is CommandResult.REJECTED_STATE and fw.last_result is CommandResult.REJECTED_STATE
    assert fw.state is State.RUNNING


def test_accumulators_reset_on_arming():
    fw = running()
    for k in range(1, 20):
        fw.update(k * 1e-3, 1e-3, Inputs(0.1 + 0.01 * k, 0.2, 0.0, (0.05,), (0.0,)))
    assert fw.law_state.integrals[0] != 0.0
    fw.disarm()
    fw.arm()
    assert fw.law_state.integrals == (0.0,)


def test_estop_from_every_state_latches_until_reset():
    for prep in ("boot", "idle", "running", "fault"):
        fw = Firmware(CFG)
        if prep != "boot":
            fw.boot()
        if prep == "running":
            fw = running()
        if prep == "fault":
            fw = running()
            fw.update(1e-3, 1e-3, STALE)
        assert fw.estop() is CommandResult.ACCEPTED and fw.state is State.ESTOP
        assert fw.update(1.0, 1e-3, GOOD).torque_nm == 0.0 and fw.state is State.ESTOP
        assert fw.arm() is CommandResult.REJECTED_STATE
        assert fw.reset() is CommandResult.ACCEPTED and fw.state is State.IDLE and fw.faults == Fault.NONE


def test_stale_encoder_faults_and_latches_and_reset_needs_the_cause_gone():
    fw = running()
    cmd = fw.update(1e-3, 1e-3, STALE)
    assert fw.state is State.FAULT and cmd.torque_nm == 0.0 and Fault.ENCODER_STALE in cmd.faults
    assert fw.reset() is CommandResult.REJECTED_CAUSE_PRESENT
    fw.update(2e-3, 1e-3, GOOD)
    assert fw.state is State.FAULT  # latched: healthy inputs alone do not clear it
    assert fw.reset() is CommandResult.ACCEPTED and fw.state is State.IDLE


def test_non_finite_joint_input_faults_instead_of_becoming_a_torque():
    fw = running()
    cmd = fw.update(1e-3, 1e-3, Inputs(math.nan, 0, 0, (0.0,), (0.0,)))
    assert fw.state is State.FAULT and cmd.torque_nm == 0.0 and Fault.ENCODER_INVALID in cmd.faults


def test_non_finite_or_missing_channel_degrades_to_joint_pd():
    for bad in (Inputs(0.1, 0.2, 0, (math.inf,), (0.0,)), Inputs(0.1, 0.2, 0, (), ())):
        fw = running()
        cmd = fw.update(1e-3, 1e-3, bad)
        assert fw.state is State.RUNNING and Fault.CHANNEL_INVALID in cmd.faults and Fault.DEGRADED in cmd.faults
        assert math.isfinite(cmd.torque_nm) and fw.status().active_channels == 0


def test_missing_inputs_in_idle_do_not_fault_but_do_in_running():
    fw = Firmware(CFG)
    fw.update(0.0, 1e-3, None)
    assert fw.state is State.IDLE
    fw = running()
    fw.update(1e-3, 1e-3, None)
    assert fw.state is State.FAULT


def test_setpoint_change_while_running_is_accepted_and_used():
    fw = running()
    assert fw.set_setpoint(0.1) is CommandResult.ACCEPTED
    cmd = fw.update(1e-3, 1e-3, Inputs(0.1, 0.0, 0.0, (0.0,), (0.0,)))
    assert cmd.torque_nm == 0.0 + 0.0  # at the new setpoint, at rest, no strain: zero torque
    assert fw.set_setpoint(10.0) is CommandResult.REJECTED_VALUE and fw.theta_f == 0.1
    assert fw.set_setpoint(math.nan) is CommandResult.REJECTED_VALUE
    fw.estop()
    assert fw.set_setpoint(0.1) is CommandResult.REJECTED_STATE


def test_gains_are_accepted_in_idle_only_and_whole():
    fw = running()
    new = Gains(5.0, 2.0, (Channel("strain", 0.0, 100.0),))
    assert fw.set_gains(new) is CommandResult.REJECTED_STATE and fw.gains is CFG.gains
    fw.disarm()
    assert fw.set_gains(Gains(5.0, 2.0, ())) is CommandResult.REJECTED_VALUE  # channel count is fixed
    assert fw.set_gains(new) is CommandResult.ACCEPTED and fw.gains is new


events = st.sampled_from(["arm", "disarm", "estop", "reset", "setpoint", "tick_good", "tick_stale", "tick_nan", "tick_none"])


@given(st.lists(events, max_size=60), st.floats(-5, 5), st.floats(-50, 50))
def test_torque_is_zero_outside_running_and_always_within_limits(seq, theta, thetadot):
    fw = Firmware(CFG)
    t = 0.0
    for ev in seq:
        t += 1e-3
        if ev.startswith("tick"):
            inp = {"tick_good": Inputs(theta, thetadot, 0.0, (0.3,), (0.0,)), "tick_stale": STALE,
                   "tick_nan": Inputs(math.nan, 0.0, 0.0, (0.3,), (0.0,)), "tick_none": None}[ev]
            cmd = fw.update(t, 1e-3, inp)
            assert math.isfinite(cmd.torque_nm) and abs(cmd.torque_nm) <= CFG.limits.torque_limit_nm
            if cmd.state is not State.RUNNING:
                assert cmd.torque_nm == 0.0
        elif ev == "setpoint":
            fw.set_setpoint(theta / 2)
        else:
            getattr(fw, ev)()
        assert fw.state in State
