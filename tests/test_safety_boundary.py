"""The safety boundary on the firmware's side: what a lying sensor, a frame in the wrong format or
a value outside its signal does to a RUNNING firmware.  Each case ends in a refusal or a named
fault with its reason, never in a different value silently used."""
import math
import time

import can
import pytest

from firmware_model import CommandResult, Fault, State
from flexrig.rigfile import RigFileError, load_rig, rig_from_dict
from flexrig.simrun import make_firmware
from hal.bus import Port
from hal.codec import NOT_AVAILABLE, OUT_OF_RANGE, Codec, Drop, SignalRangeError

RIG = load_rig(None)
DT = 1e-3


class Bench:
    """A firmware on a virtual bus with the devices and the operator as plain ports: each tick the
    devices send their frames (or what a test puts in their place), the firmware reads, updates
    and writes, as its loop would."""

    def __init__(self, rig=RIG):
        channel = f"safety-{time.monotonic_ns()}"
        self.channel = channel
        self.buses = [can.Bus(interface="virtual", channel=channel) for _ in range(3)]
        codec = Codec()
        self.port = Port(self.buses[0], codec, codec.messages_for("FIRMWARE"))
        self.dev_codec = Codec()
        self.dev = Port(self.buses[1], self.dev_codec, set())
        self.op_codec = Codec()
        self.op = Port(self.buses[2], self.op_codec, self.op_codec.messages_for("OPERATOR"))
        self.fw, self.hw = make_firmware(self.port, rig)
        self.fw.boot()
        self.k = 0
        self.theta = 0.5

    def devices(self, theta=None, thetadot=0.0, strain=0.0, status=1):
        self.dev.send("MotorFeedback", {"EncoderAngle": self.theta if theta is None else theta, "HubVelocity": thetadot, "DriverStatus": status})
        self.dev.send("StrainSample", {"Strain0": strain, "Strain1": 0.0, "AmpStatus": 0})

    def tick(self, **devices):
        if devices.get("send", True):
            devices.pop("send", None)
            self.devices(**devices)
        t = self.k * DT
        cmd = self.fw.update(t, DT, self.hw.read(t, DT))
        self.hw.write(t, DT, cmd)
        self.k += 1
        return cmd

    def running(self):
        self.tick()
        assert self.fw.arm() is CommandResult.ACCEPTED
        for _ in range(self.fw.config.zero_ticks + 20):  # the tare, then RUNNING
            self.tick(strain=5.0)
        assert self.fw.state is State.RUNNING
        return self

    def close(self):
        for p in (self.port, self.dev, self.op):
            p.close()
        for b in self.buses:
            b.shutdown()


@pytest.fixture
def bench():
    b = Bench()
    yield b
    b.close()


# ---- measured values are checked for plausibility --------------------------------------------
@pytest.mark.parametrize("lie", [100.0, 3000.0, -5.0])
def test_a_valid_frame_with_an_angle_far_outside_the_joint_limits_is_encoder_invalid(bench, lie):
    bench.running()
    before = bench.fw.law_state.integrals
    cmd = bench.tick(theta=lie)  # valid CRC, the next counter: only its value is wrong
    assert cmd.torque_nm == 0.0 and bench.fw.state is State.FAULT and Fault.ENCODER_INVALID in bench.fw.faults
    assert bench.fw.law_state.integrals == before  # the accumulator never saw it
    why = bench.fw.fault_reasons[Fault.ENCODER_INVALID]
    assert "joint limits" in why and float(why.split()[2]) == pytest.approx(lie, abs=1e-3)  # the encoder's count nearest the lie
    assert bench.fw.status().theta_rad == pytest.approx(0.5, abs=1e-3)  # the status keeps the last plausible angle
    for _ in range(5):  # latched: back at 0.5 rad the torque stays off until a reset
        assert bench.tick().torque_nm == 0.0
    assert bench.fw.state is State.FAULT


def test_an_angle_step_faster_than_the_hub_can_turn_is_encoder_invalid(bench):
    bench.running()
    lim = RIG.firmware.limits
    bound = lim.max_hub_velocity_rad_s * 2 * DT + bench.fw.config.limits.encoder_step_rad
    bench.tick(theta=0.5 + 0.9 * bound)  # inside the bound: accepted
    assert bench.fw.state is State.RUNNING
    bench.tick(theta=0.5 + 0.9 * bound + 1.1 * bound)  # one sample later, a jump beyond it
    assert bench.fw.state is State.FAULT and "jumped" in bench.fw.fault_reasons[Fault.ENCODER_INVALID]


def test_the_encoder_step_slack_is_the_drivers_resolution(bench):
    assert bench.fw.config.limits.encoder_step_rad == Codec().resolution("MotorFeedback", "EncoderAngle")


def test_a_velocity_beyond_the_maximum_is_encoder_invalid(bench):
    bench.running()
    bench.tick(thetadot=RIG.firmware.limits.max_hub_velocity_rad_s * 1.5)
    assert bench.fw.state is State.FAULT and "max_hub_velocity_rad_s" in bench.fw.fault_reasons[Fault.ENCODER_INVALID]


def test_an_implausible_sample_in_idle_refuses_arming_with_the_reason_and_latches_nothing(bench):
    bench.tick()
    bench.tick(theta=40.0)
    assert bench.fw.state is State.IDLE and bench.fw.faults == Fault.NONE
    assert bench.fw.arm() is CommandResult.REJECTED_NOT_READY and "40" in bench.fw.refusal


def test_arming_is_refused_while_the_hub_is_outside_the_joint_limits(bench):
    lim = RIG.firmware.limits
    bench.theta = lim.theta_max_rad + 0.5 * lim.theta_margin_rad  # plausible (overtravel), but past the limit
    bench.tick()
    assert bench.fw.faults == Fault.NONE
    assert bench.fw.arm() is CommandResult.REJECTED_NOT_READY and "outside the joint limits" in bench.fw.refusal
    # an arm accepted before any tick is checked on the first tick in ARMED
    b2 = Bench()
    try:
        b2.theta = bench.theta
        assert b2.fw.arm() is CommandResult.ACCEPTED
        b2.tick()
        assert b2.fw.state is State.IDLE and b2.fw.last_result is CommandResult.REJECTED_NOT_READY
    finally:
        b2.close()


def test_fwstatus_reports_the_hub_angle_over_the_whole_plausible_range(bench):
    lim = RIG.firmware.limits
    bench.theta = lim.theta_max_rad + 0.9 * lim.theta_margin_rad  # 3.29 rad: the old signal saturated at 3.2767
    seen = []
    for _ in range(12):
        bench.tick()
        seen += [v for n, v in bench.op.poll() if n == "FwStatus"]
    assert seen and seen[-1]["HubAngleFw"] == pytest.approx(bench.theta, abs=1e-3)


def test_status_markers_say_not_available_rather_than_an_invented_zero(bench):
    bench.tick()
    frames = {}
    for _ in range(11):
        bench.tick()
        frames.update(bench.op.poll())
    codec = Codec()
    acc = codec.spec("FwAccum").message.get_signal_by_name("Accum1")
    raw = acc.conversion.scaled_to_raw(frames["FwAccum"]["Accum1"])
    assert str(acc.choices[raw]) == NOT_AVAILABLE  # the rig has one channel: Accum1 does not exist
    v = codec.spec("FwTelemetry").message.get_signal_by_name("LyapunovCtrl")
    assert str(v.choices[v.conversion.scaled_to_raw(frames["FwTelemetry"]["LyapunovCtrl"])]) == NOT_AVAILABLE  # IDLE: no law ran


def test_an_undefined_driver_status_is_a_driver_fault(bench):
    bench.tick()
    bench.tick(status=9)  # DriverStatus 9: not in the DBC's value table
    assert Fault.DRIVER_FAULT in bench.fw.active_causes and "does not define" in bench.hw.driver.problem(bench.k * DT)
    assert bench.fw.arm() is CommandResult.REJECTED_NOT_READY


def test_an_undefined_request_code_is_rejected(bench):
    bench.tick()
    bench.op.send("OperatorCommand", {"Request": 9, "Setpoint": 0.0})
    bench.tick()
    assert bench.fw.last_result is CommandResult.REJECTED_VALUE and bench.fw.state is State.IDLE


# ---- a frame is acted on only in its message's format ----------------------------------------
@pytest.mark.parametrize("kind,reason", [("fd", Drop.WRONG_FORMAT), ("remote", Drop.REMOTE_FRAME), ("error", Drop.ERROR_FRAME)])
def test_an_estop_in_the_wrong_format_is_dropped_and_counted(bench, kind, reason):
    bench.running()
    fid, payload = bench.op_codec.encode("EStop", {"EStopActive": 1})  # a valid E-stop payload
    msg = {"fd": can.Message(arbitration_id=fid, data=payload, is_extended_id=False, is_fd=True),
           "remote": can.Message(arbitration_id=fid, is_extended_id=False, is_remote_frame=True, dlc=len(payload)),
           "error": can.Message(arbitration_id=fid, is_extended_id=False, is_error_frame=True)}[kind]
    bench.buses[2].send(msg)
    bench.tick()
    assert bench.fw.state is State.RUNNING and bench.port.rx.stats.dropped[reason.value] == 1
    bench.op.send("EStop", {"EStopActive": 1})  # the same E-stop as a classic data frame acts at once
    bench.tick()
    assert bench.fw.state is State.ESTOP


# ---- values outside their signal are refused, never clipped ------------------------------------
def test_encode_refuses_a_value_outside_its_signal_naming_signal_value_and_range():
    c = Codec()
    with pytest.raises(SignalRangeError) as e:
        c.encode("GainConfig", {"Kp": 1000.0, "Kv": 5.0, "Kf0": 500.0})
    assert str(e.value) == "GainConfig.Kp = 1000.0 N m/rad is outside the signal's range [0, 655.35] N m/rad"
    for bad in (-500.0, math.nan, math.inf):
        with pytest.raises(SignalRangeError, match="Kf0"):
            c.encode("GainConfig", {"Kp": 14.58, "Kv": 5.83, "Kf0": bad})
    with pytest.raises(SignalRangeError):  # a marked status signal is refused too, unless marking is asked for
        c.encode("FwTelemetry", {"LyapunovCtrl": 99.0})
    _, p = c.encode("FwTelemetry", {"LyapunovCtrl": 99.0, "DtMargin": math.nan}, mark_out_of_range=True)
    dec = c.spec("FwTelemetry").message.decode(p)
    assert (str(dec["LyapunovCtrl"]), str(dec["DtMargin"])) == (OUT_OF_RANGE, NOT_AVAILABLE)
    with pytest.raises(SignalRangeError, match="TorqueFw"):  # no marker: refused even so
        c.encode("FwTelemetry", {"TorqueFw": 99.0}, mark_out_of_range=True)


def test_a_rig_whose_limits_do_not_fit_their_signals_is_refused_at_load():
    with pytest.raises(RigFileError, match="TorqueCmd"):
        rig_from_dict({"firmware": {"torque_limit_nm": 40.0}, "driver": {"drive_torque_limit_nm": 40.0}})
    with pytest.raises(RigFileError, match="HubAngleFw"):
        rig_from_dict({"firmware": {"theta_min_rad": -40.0, "theta_max_rad": 40.0}})
    with pytest.raises(RigFileError, match="HubVelocity"):
        rig_from_dict({"firmware": {"max_hub_velocity_rad_s": 50.0}})


def test_a_gain_for_a_channel_the_rig_has_not_fitted_is_rejected_not_dropped(bench):
    bench.tick()
    bench.op.send("GainConfigKf", {"Kf1": 50.0, "Kf2": 0.0})  # the rig has one channel
    bench.op.send("GainConfig", {"Kp": 14.58, "Kv": 5.83, "Kf0": 100.0})
    bench.tick()
    assert bench.fw.last_result is CommandResult.REJECTED_VALUE and bench.fw.gains.kf == RIG.firmware.gains.kf
    bench.op.send("GainConfigKf", {"Kf1": 0.0, "Kf2": 0.0})
    bench.op.send("GainConfig", {"Kp": 14.58, "Kv": 5.83, "Kf0": 100.0})
    bench.tick()
    assert bench.fw.last_result is CommandResult.ACCEPTED and bench.fw.gains.kf == (100.0,)
