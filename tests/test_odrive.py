"""The odrive driver profile: CAN Simple frames byte for byte, node IDs, mounting conversions,
the regulation through the simulated ODrive, arming refusals, and the exit paths.  The rig is
examples/odrive.toml: an ODrive configured as its dry run says (tests/test_odrive_bringup.py
walks a factory-fresh one there)."""
import math
import threading
import time

import can
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from firmware_model import CommandResult, Fault, Firmware, FirmwareConfig, Inputs, Limits, State
from flexrig.cli import UsageError, apply_torque_cap
from flexrig.nodes import dry_run
from flexrig.rigfile import RigFileError, load_rig, rig_from_dict
from flexrig.simrun import make_firmware, make_rig, rig_node, run_embedded
from hal.bus import Port
from hal.codec import E2EReceiver
from hal.drivers import DriverSetup, DriverSetupError, Mounting, codec_for
from hal.drivers.odrive import choice, choices, flag_names
from rig.injection import parse_injection
from tests.oracles import assert_regulates_alike, running_index

EXAMPLE = "examples/odrive.toml"
RIG = load_rig(EXAMPLE)
ODRIVE = {"profile": "odrive", "node_id": 3, "velocity_limit_turns_s": 10.0, "odrive_config": dict(RIG.driver.odrive_config.declared)}
KT = {"torque_constant_nm_per_a": RIG.mounting.torque_constant_nm_per_a}
FLEX = load_rig(None)
CODEC = RIG.codec()
AXIS_IDLE = choice(CODEC, "Heartbeat", "Axis_State", "IDLE")
AXIS_CLOSED_LOOP = choice(CODEC, "Heartbeat", "Axis_State", "CLOSED_LOOP_CONTROL")
ESTOP_REQUESTED = choice(CODEC, "Heartbeat", "Axis_Error", "ESTOP_REQUESTED")
WATCHDOG_TIMER_EXPIRED = choice(CODEC, "Heartbeat", "Axis_Error", "WATCHDOG_TIMER_EXPIRED")


def error_names(bits: int) -> str:
    return flag_names(choices(CODEC, "Heartbeat", "Axis_Error"), bits)


# ---- the DBC against the protocol's documented layout -----------------------------------------
# Bytes worked out by hand from the protocol description: ID = node_id << 5 | cmd_id, little-endian,
# IEEE-754 single floats (1.5 = 0x3FC00000, 1.0 = 0x3F800000, -2.5 = 0xC0200000, 100 = 0x42C80000,
# 10 = 0x41200000); every command with a payload is 8 bytes, as both published DBCs define them.
@pytest.mark.parametrize("firmware,name,values,frame_id,data", [
    ("0.6", "Set_Input_Torque", {"Input_Torque": 1.5}, 0x06E, "0000c03f00000000"),
    ("0.6", "Set_Axis_State", {"Axis_Requested_State": 8}, 0x067, "0800000000000000"),
    ("0.6", "Set_Controller_Mode", {"Control_Mode": 1, "Input_Mode": 1}, 0x06B, "0100000001000000"),
    ("0.6", "Set_Limits", {"Velocity_Limit": 100.0, "Current_Limit": 10.0}, 0x06F, "0000c84200002041"),
    ("0.6", "Clear_Errors", {"Identify": 0}, 0x078, "00"),
    ("0.6", "Estop", {}, 0x062, ""),
    ("0.5", "Set_Input_Torque", {"Input_Torque": 1.5}, 0x06E, "0000c03f00000000"),
    ("0.5", "Set_Axis_State", {"Axis_Requested_State": 8}, 0x067, "0800000000000000"),
    ("0.5", "Clear_Errors", {}, 0x078, ""),  # 0.5.6: no payload
    ("0.5", "Estop", {}, 0x062, ""),
])
def test_commands_encode_to_the_documented_bytes(firmware, name, values, frame_id, data):
    fid, payload = codec_for(DriverSetup("odrive", 3, firmware=firmware)).encode(name, values)
    assert (fid, payload.hex()) == (frame_id, data)


def test_feedback_decodes_from_the_documented_bytes():
    rx = E2EReceiver(CODEC, CODEC.messages_for("FIRMWARE"))
    name, hb = rx.decode(0x061, bytes.fromhex("0100008008000100"))
    assert name == "Heartbeat" and hb["Axis_Error"] == 0x80000001 and hb["Axis_State"] == 8 and hb["Trajectory_Done_Flag"] == 1
    name, enc = rx.decode(0x069, bytes.fromhex("0000803f000020c0"))
    assert name == "Get_Encoder_Estimates" and (enc["Pos_Estimate"], enc["Vel_Estimate"]) == (1.0, -2.5)
    assert rx.stats.dropped_total == 0
    # 0.5.x: bytes 5, 6, 7 are the motor, encoder and controller error flags, bit 63 trajectory done
    c05 = codec_for(DriverSetup("odrive", 3, firmware="0.5"))
    name, hb = E2EReceiver(c05, c05.messages_for("FIRMWARE")).decode(0x061, bytes.fromhex("0008000008000081"))
    assert hb["Axis_Error"] == 0x800 and hb["Axis_State"] == 8 and (hb["Motor_Error_Flag"], hb["Encoder_Error_Flag"]) == (0, 0)
    assert hb["Controller_Error_Flag"] == 1 and hb["Trajectory_Done_Flag"] == 1


@pytest.mark.parametrize("node", [1, 3, 7, 9, 31, 62])
def test_every_id_is_node_shifted_by_five_plus_the_command_id(node):
    base = {"Heartbeat": 0x01, "Estop": 0x02, "Get_Error": 0x03, "Set_Axis_State": 0x07, "Get_Encoder_Estimates": 0x09,
            "Set_Controller_Mode": 0x0B, "Set_Input_Torque": 0x0E, "Set_Limits": 0x0F, "Get_Iq": 0x14, "Clear_Errors": 0x18}
    c = codec_for(DriverSetup("odrive", node))
    assert {n: c.spec(n).frame_id for n in base} == {n: node << 5 | cmd for n, cmd in base.items()}
    assert not any(c.spec(n).e2e for n in base) and c.spec("StrainSample").e2e


@pytest.mark.parametrize("node,clash", [(0, "EStop"), (2, "StrainSample"), (8, "FwStatus"), (16, "OperatorCommand")])
def test_a_node_id_whose_ids_clash_with_flexrig_messages_is_refused(node, clash):
    with pytest.raises(DriverSetupError, match=clash):
        codec_for(DriverSetup("odrive", node))
    with pytest.raises(RigFileError, match=clash):
        load_rig(None, {"profile": "odrive", "node_id": node})


@pytest.mark.parametrize("node", [-1, 63, 3.5, True])
def test_a_node_id_out_of_range_is_one_clear_error(node):
    with pytest.raises(RigFileError, match="node_id"):
        load_rig(None, {"profile": "odrive", "node_id": node})


# ---- mounting --------------------------------------------------------------------------------
mountings = st.builds(Mounting, st.floats(0.1, 100), st.sampled_from([1, -1]), st.floats(-50, 50), st.none() | st.floats(0.01, 1))


@given(mountings, st.floats(-10, 10), st.floats(-50, 50), st.floats(-20, 20))
def test_mounting_conversions_invert_each_other(m, theta, thetadot, tau):
    assert math.isclose(m.hub_angle_rad(m.motor_turns(theta)), theta, abs_tol=1e-9)
    assert math.isclose(m.hub_velocity_rad_s(m.motor_turns_s(thetadot)), thetadot, abs_tol=1e-9)
    assert math.isclose(m.hub_torque_nm(m.motor_torque_nm(tau)), tau, abs_tol=1e-9)


def test_mounting_scales_and_signs():
    m = Mounting(gear_ratio=10.0, direction=-1, encoder_zero_turns=0.25, torque_constant_nm_per_a=0.05)
    assert m.hub_angle_rad(0.25) == 0.0 and math.isclose(m.hub_angle_rad(10.25), -2 * math.pi)
    assert math.isclose(m.motor_torque_nm(5.0), -0.5) and math.isclose(m.current_a(-0.5), 10.0)


@pytest.mark.parametrize("key,value", [("gear_ratio", 0), ("gear_ratio", -2.0), ("direction", 2), ("encoder_zero_turns", math.inf),
                                       ("torque_constant_nm_per_a", -0.1), ("bogus", 1)])
def test_bad_mounting_is_one_clear_error(key, value):
    with pytest.raises(RigFileError, match=r"\[mounting\]"):
        rig_from_dict({"driver": ODRIVE, "mounting": {**KT, key: value}})


def test_mounting_with_the_flexrig_driver_is_refused():
    with pytest.raises(RigFileError, match="vendor drivers"):
        rig_from_dict({"mounting": {"gear_ratio": 2.0}})


# ---- the whole regulation --------------------------------------------------------------------
@pytest.fixture(scope="module")
def flexrig_run():
    return run_embedded(FLEX, 4.0)


@pytest.mark.parametrize("firmware,mounting", [("0.6", KT), ("0.6", {"gear_ratio": 12.5, "direction": -1, "encoder_zero_turns": 3.7,
                                                                     "torque_constant_nm_per_a": 0.08}), ("0.5", KT)])
def test_regulation_through_the_odrive_matches_the_flexrig_profile(flexrig_run, firmware, mounting):
    drive = dict(ODRIVE["odrive_config"]) | {RIG.driver.odrive_config.path("torque_constant_nm_per_a"): mounting["torque_constant_nm_per_a"]}
    if firmware == "0.5":  # the same settings under 0.5.x's property names
        from hal.drivers.odrive_config import PROPERTIES
        by_path = {p.path: role for role, p in PROPERTIES["0.6"].items()}
        drive = {PROPERTIES["0.5"][by_path[k]].path: v for k, v in drive.items()}
    rig = rig_from_dict({"driver": ODRIVE | {"firmware": firmware, "odrive_config": drive}, "mounting": mounting,
                         "firmware": {"torque_limit_nm": 10.0}})
    r = run_embedded(rig, 4.0)
    assert r.firmware.state is State.RUNNING and r.firmware.faults == Fault.NONE
    a, b = running_index(flexrig_run), running_index(r)
    assert a == FLEX.firmware.zero_ticks and a <= b <= a + 102  # after the zeroing, and the first Heartbeat (factory 100 ms cycle) showing closed loop
    assert_regulates_alike(flexrig_run, r, FLEX.codec(), FLEX.firmware.gains)
    assert abs(r.trajectory.theta[-1] - 0.5) < 2e-3


def test_the_odrive_rig_applies_torque_only_in_closed_loop_torque_control():
    r = run_embedded(RIG, 0.2)
    drv = r.rig.driver
    assert drv.axis_state == AXIS_CLOSED_LOOP and drv.enabled and drv.axis_error == 0
    k = running_index(r)
    tau_applied = np.array(r.history.tau)
    assert np.all(tau_applied[:k - 1] == 0.0) and np.any(tau_applied[k + 1:] != 0.0)


# ---- exit paths: zero torque and IDLE on the bus ------------------------------------------------
def odrive_frames(tmp_path, faults=(), duration=1.0, rig=RIG):
    log = tmp_path / "can.log"
    r = run_embedded(rig, duration, log_path=log, injections=tuple(parse_injection(f) for f in faults))
    rx = E2EReceiver(codec_for(rig.driver_setup()))
    out = []
    for m in can.LogReader(str(log)):
        d = rx.decode(m.arbitration_id, bytes(m.data))
        if isinstance(d, tuple):
            out.append((m.timestamp, *d))
    return r, out


def after(frames, t0, name):
    return [(t, v) for t, n, v in frames if n == name and t >= t0 - 1e-9]


def test_a_fault_sends_zero_torque_and_idle_and_the_odrive_goes_idle(tmp_path):
    r, frames = odrive_frames(tmp_path, ["encoder-loss@0.3"])
    assert r.firmware.state is State.FAULT and Fault.ENCODER_STALE in r.firmware.faults
    t_fault = next(rec.t_s for rec in r.firmware.records if rec.state == State.FAULT)
    assert [v["Axis_Requested_State"] for _, v in after(frames, t_fault, "Set_Axis_State")][:1] == [AXIS_IDLE]
    assert all(v["Input_Torque"] == 0.0 for _, v in after(frames, t_fault, "Set_Input_Torque"))
    assert r.rig.driver.axis_state == AXIS_IDLE and r.rig.driver.torque(r.rig.t) == 0.0


def test_estop_sends_the_odrive_estop_once_and_the_odrive_disarms(tmp_path):
    r, frames = odrive_frames(tmp_path, ["estop@0.3"])
    assert r.firmware.state is State.ESTOP
    assert len([1 for _, n, _ in frames if n == "Estop"]) == 1
    t_stop = next(rec.t_s for rec in r.firmware.records if rec.state == State.ESTOP)
    assert all(v["Input_Torque"] == 0.0 for _, v in after(frames, t_stop, "Set_Input_Torque"))
    drv = r.rig.driver
    assert drv.axis_state == AXIS_IDLE and drv.axis_error & ESTOP_REQUESTED and "ESTOP_REQUESTED" in error_names(drv.axis_error)


def test_the_odrive_watchdog_trips_when_commands_stop_and_the_firmware_faults(tmp_path):
    r, _ = odrive_frames(tmp_path, ["command-loss@0.3"])
    assert r.rig.driver.axis_error & WATCHDOG_TIMER_EXPIRED and r.rig.driver.axis_state == AXIS_IDLE
    assert r.firmware.state is State.FAULT and Fault.DRIVER_FAULT in r.firmware.faults


def lockstep_rig_thread(bus, rig):
    """The rig as `flexrig rig` runs it in lockstep: one plant step per torque command."""
    codec = rig.codec()
    port = Port(bus, codec, codec.messages_for(rig_node(rig)))
    canrig = make_rig(port, rig)
    stop = threading.Event()

    def run():
        canrig.publish(force=True)
        while not stop.is_set():
            if port.wait(0.02) and canrig.take_frames():
                canrig.step_to(canrig.t + canrig.dt)
                canrig.publish(force=True)

    th = threading.Thread(target=run, daemon=True)
    th.start()

    def close():
        stop.set()
        th.join(2)

    return canrig, close


def test_an_exception_in_the_loop_still_leaves_zero_torque_and_idle(monkeypatch):
    from flexrig import nodes

    channel = f"exc-{time.monotonic_ns()}"
    fw_bus, rig_bus, mon = (can.Bus(interface="virtual", channel=channel) for _ in range(3))
    canrig, close = lockstep_rig_thread(rig_bus, RIG)
    real = nodes.Loop.tick
    calls = [0]

    def tick(self):
        calls[0] += 1
        if calls[0] == 300:
            raise RuntimeError("boom")
        if calls[0] == 50:
            self.controller.arm()
        return real(self)

    monkeypatch.setattr(nodes.Loop, "tick", tick)
    try:
        with pytest.raises(RuntimeError, match="boom"):
            nodes.run_firmware_process(RIG, fw_bus, False, None, None, None)
        time.sleep(0.1)
        seen = []
        while (m := mon.recv(0.1)) is not None:
            seen.append(m)
    finally:
        close()
        for b in (fw_bus, rig_bus, mon):
            b.shutdown()
    rx = E2EReceiver(RIG.codec())
    dec = [d for m in seen if isinstance(d := rx.decode(m.arbitration_id, bytes(m.data)), tuple)]
    cmds = [(n, v) for n, v in dec if n in ("Set_Input_Torque", "Set_Axis_State")]
    assert ("Set_Axis_State", {"Axis_Requested_State": AXIS_CLOSED_LOOP}) in cmds  # it had engaged
    assert any(n == "Set_Input_Torque" and v["Input_Torque"] != 0.0 for n, v in cmds)  # and applied torque
    assert cmds[-2:] == [("Set_Input_Torque", {"Input_Torque": 0.0}), ("Set_Axis_State", {"Axis_Requested_State": AXIS_IDLE})]
    assert canrig.driver.axis_state == AXIS_IDLE


# ---- arming refusals ---------------------------------------------------------------------------
GOOD = Inputs(0.1, 0.0, 0.0, (0.0,), (0.0,))


def idle_after(inp):
    fw = Firmware(FirmwareConfig(zero_window_s=0.0))  # (the tare before RUNNING: test_zeroing.py)
    fw.update(0.0, 1e-3, inp)
    return fw


@pytest.mark.parametrize("inp,flag", [
    (Inputs(0.1, 0.0, 0.5, (0.0,), (0.0,)), "ENCODER_STALE"),
    (Inputs(math.nan, 0.0, 0.0, (0.0,), (0.0,)), "ENCODER_INVALID"),
    (Inputs(0.1, 0.0, 0.0, (0.0,), (0.5,)), "CHANNEL_STALE"),
    (Inputs(0.1, 0.0, 0.0, (0.0,), (0.0,), driver_fault=True), "DRIVER_FAULT"),
])
def test_arming_is_refused_with_the_reason_when_an_input_or_the_driver_is_bad(inp, flag):
    fw = idle_after(inp)
    assert fw.arm() is CommandResult.REJECTED_NOT_READY and fw.state is State.IDLE and flag in fw.refusal
    # armed before the problem showed: the next tick refuses it (back to IDLE, nothing latched)
    fw = idle_after(GOOD)
    assert fw.arm() is CommandResult.ACCEPTED
    fw.update(1e-3, 1e-3, inp)
    assert fw.state is State.IDLE and fw.last_result is CommandResult.REJECTED_NOT_READY and flag in fw.refusal
    assert fw.faults == Fault.NONE or fw.faults & Fault.CHANNEL_STALE


def test_arming_is_refused_without_a_torque_limit():
    fw = idle_after(GOOD)
    fw.config = FirmwareConfig(limits=Limits(torque_limit_nm=None))
    assert fw.arm() is CommandResult.REJECTED_NOT_READY and "torque limit" in fw.refusal
    deploy = rig_from_dict({"driver": ODRIVE, "mounting": KT}, deploy=True)
    assert deploy.firmware.limits.torque_limit_nm is None  # a vendor driver gets no default limit
    assert load_rig(None, deploy=True).firmware.limits.torque_limit_nm == 10.0  # the rig's own driver keeps it


def test_a_driver_that_never_gets_ready_is_refused_after_the_timeout():
    fw = idle_after(GOOD)
    fw.arm()
    not_ready = Inputs(0.1, 0.0, 0.0, (0.0,), (0.0,), driver_ready=False)
    t = 0.0
    while fw.state is State.ARMED and t < 2.0:
        t += 1e-3
        assert fw.update(t, 1e-3, not_ready).torque_nm == 0.0
    assert fw.state is State.IDLE and "did not become ready" in fw.refusal and math.isclose(t, 1.0 + 1e-3, abs_tol=2e-3)


def test_a_driver_leaving_closed_loop_while_running_faults():
    fw = idle_after(GOOD)
    fw.arm()
    fw.update(1e-3, 1e-3, GOOD)
    assert fw.state is State.RUNNING
    fw.update(2e-3, 1e-3, Inputs(0.1, 0.0, 0.0, (0.0,), (0.0,), driver_ready=False))
    assert fw.state is State.FAULT and Fault.DRIVER_FAULT in fw.faults


def test_a_driver_error_refuses_arming_until_the_operators_reset_clears_it():
    codec = RIG.codec()
    channel = f"err-{time.monotonic_ns()}"
    buses = [can.Bus(interface="virtual", channel=channel) for _ in range(3)]
    try:
        fw_port = Port(buses[0], codec, codec.messages_for("FIRMWARE"))
        rig_codec, op_codec = RIG.codec(), RIG.codec()
        canrig = make_rig(Port(buses[1], rig_codec, rig_codec.messages_for("ODRIVE")), RIG)
        op = Port(buses[2], op_codec, op_codec.messages_for("OPERATOR"))
        canrig.driver.axis_error = WATCHDOG_TIMER_EXPIRED  # left over from an earlier session
        fw, hw = make_firmware(fw_port, RIG)

        def ticks(k0, n):
            for k in range(k0, k0 + n):
                canrig.advance_to(k * 1e-3)
                hw.write(k * 1e-3, 1e-3, fw.update(k * 1e-3, 1e-3, hw.read(k * 1e-3, 1e-3)))

        ticks(0, 5)
        assert fw.arm() is CommandResult.REJECTED_NOT_READY and "DRIVER_FAULT" in fw.refusal
        assert "WATCHDOG_TIMER_EXPIRED" in hw.driver.problem(4e-3)
        canrig.driver.on_frame("Set_Axis_State", {"Axis_Requested_State": AXIS_CLOSED_LOOP}, 5e-3)
        assert canrig.driver.axis_state == AXIS_IDLE and canrig.driver.refused_requests == 1  # the ODrive refuses too
        op.send("OperatorCommand", {"Request": 3, "Setpoint": 0.0}, 5e-3)  # flexrig ctl reset
        ticks(5, 105)  # the reset goes out as Clear_Errors; the next Heartbeat (100 ms cycle) shows no error
        assert canrig.driver.axis_error == 0 and fw.last_result is CommandResult.ACCEPTED
        assert fw.arm() is CommandResult.ACCEPTED
        ticks(110, 110 + fw.config.zero_ticks)
        assert fw.state is State.RUNNING and canrig.driver.axis_state == AXIS_CLOSED_LOOP
    finally:
        for b in buses:
            b.shutdown()


def test_torque_cap_lowers_never_raises():
    assert apply_torque_cap(RIG, 2.0).firmware.limits.torque_limit_nm == 2.0
    assert apply_torque_cap(rig_from_dict({"driver": ODRIVE, "mounting": KT}, deploy=True), 1.0).firmware.limits.torque_limit_nm == 1.0
    with pytest.raises(UsageError, match="only lower"):
        apply_torque_cap(RIG, 20.0)


def test_a_capped_run_never_exceeds_the_cap():
    r = run_embedded(apply_torque_cap(RIG, 2.0), 1.0)
    tau = np.array([rec.tau_nm for rec in r.firmware.records])
    assert np.max(np.abs(tau)) == pytest.approx(2.0) and np.max(np.abs(r.history.tau)) <= 2.0 + 1e-6


# ---- dry run ---------------------------------------------------------------------------------
def publishing_rig(channel, rig, skip=()):
    bus = can.Bus(interface="virtual", channel=channel)
    codec = rig.codec()
    canrig = make_rig(Port(bus, codec, codec.messages_for(rig_node(rig))), rig)
    canrig.tx = [n for n in canrig.tx if n not in skip]
    canrig._every_step = [n for n in canrig._every_step if n not in skip]
    canrig.schedule.cycles = {n: c for n, c in canrig.schedule.cycles.items() if n not in skip}
    stop = threading.Event()

    def run():
        t0 = time.monotonic()
        while not stop.is_set():
            canrig.take_frames()
            canrig.step_to(time.monotonic() - t0)
            canrig.publish()
            time.sleep(0.0005)

    th = threading.Thread(target=run, daemon=True)
    th.start()

    def close():
        stop.set()
        th.join(2)
        bus.shutdown()

    return canrig, close


@pytest.mark.parametrize("skip", [(), ("StrainSample",), ("Heartbeat",)])
def test_dry_run_reports_each_device_and_sends_nothing(skip):
    channel = f"dry-{time.monotonic_ns()}"
    fw_bus, mon = can.Bus(interface="virtual", channel=channel), can.Bus(interface="virtual", channel=channel)
    canrig, close = publishing_rig(channel, RIG, skip)
    try:
        good, report = dry_run(RIG, fw_bus, 0.6)
    finally:
        close()
    heard = set()
    while (m := mon.recv(0.05)) is not None:
        heard.add(m.arbitration_id)
    fw_bus.shutdown()
    mon.shutdown()
    rig_ids = {RIG.codec().spec(n).frame_id for n in ("Heartbeat", "Get_Encoder_Estimates", "Get_Iq", "StrainSample", "TipAccel")}
    assert heard <= rig_ids and report["frames_sent"] == 0  # the bus carried only the devices' frames
    rows = {r["message"]: r for r in report["messages"]}
    assert report["ok"] is good
    for name in ("Heartbeat", "Get_Encoder_Estimates", "StrainSample"):
        assert rows[name]["required"]
        if name in skip:
            assert rows[name]["status"] == "MISSING" and rows[name]["count"] == 0
        else:  # heard; whether at full rate depends on this machine's load (feed_status is tested exactly below)
            assert rows[name]["count"] >= (3 if name == "Heartbeat" else 10) and rows[name]["status"] in ("OK", "SLOW")
    assert "theta" in rows["Get_Encoder_Estimates"]["value"] and rows["TipAccel"]["required"] is False
    if skip:
        assert not good and "ready to arm: no" in report["text"]
    else:
        assert "IDLE" in rows["Heartbeat"]["value"]
        assert good is all(rows[n]["status"] == "OK" for n in ("Heartbeat", "Get_Encoder_Estimates", "Get_Iq", "StrainSample"))


@pytest.mark.parametrize("count,first,last,now,status", [
    (1001, 0.0, 1.0, 1.001, "OK"),      # 1 kHz, last frame 1 ms old
    (401, 0.0, 1.0, 1.001, "SLOW"),     # 400 Hz < half of 1 kHz
    (1001, 0.0, 1.0, 1.2, "STALE"),     # last frame 200 ms old
    (1, 0.5, 0.5, 0.51, "SLOW"),        # one frame: no rate
])
def test_feed_status_classifies_rate_and_age_against_the_dbc_cycle(count, first, last, now, status):
    from flexrig.nodes import feed_status
    assert feed_status(0.001, count, first, last, now)[0] == status
    assert feed_status(None, count, first, last, now)[0] == "OK"  # an event message: heard is enough


def test_dry_run_with_the_flexrig_driver_reports_its_motor_feedback():
    channel = f"dryf-{time.monotonic_ns()}"
    fw_bus = can.Bus(interface="virtual", channel=channel)
    _, close = publishing_rig(channel, FLEX)
    try:
        good, report = dry_run(FLEX, fw_bus, 0.5)
    finally:
        close()
        fw_bus.shutdown()
    rows = {r["message"]: r for r in report["messages"]}
    assert rows["MotorFeedback"]["count"] > 10 and "theta" in rows["MotorFeedback"]["value"]
    assert good is all(r["status"] == "OK" for r in report["messages"] if r["required"])
    assert report["frames_sent"] == 0 and "driver flexrig" in report["text"]
