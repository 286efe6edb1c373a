"""Bring-up on an ODrive as it comes out of the box: the DBCs against ODrive's published layouts,
the factory-default simulated drive (refused, the dry run's odrivetool lines, then armed once
configured as they say), the velocity limiter's torque shortfall and the torque check, staleness
per message cycle, unknown status values, and the drive's firmware-version semantics."""
import math
import re
import time
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from firmware_model import Fault, State
from flexrig.nodes import dry_run
from flexrig.rigfile import RigFileError, load_rig, rig_from_dict
from flexrig.simrun import make_driver_profile, run_embedded
from hal.drivers import DriverSetup, codec_for
from hal.drivers.odrive import DBC_FILES, ODriveDriver, choice, choices
from hal.drivers.odrive_config import ODriveConfig
from sim_plant.odrive_sim import SimODrive, SimODriveConfig

from .test_odrive import KT, publishing_rig

ROOT = Path(__file__).resolve().parents[1]
FACTORY = load_rig(ROOT / "examples" / "odrive-factory.toml")
CONFIGURED = load_rig(ROOT / "examples" / "odrive.toml")

# ---- ODrive's published layouts ---------------------------------------------------------------
# Written down from the DBCs ODrive publishes: odriverobotics/ODrive fw-v0.5.6 tools/odrive-cansimple.dbc
# (VERSION "0.5.6") and odrive-cansimple-0.6.10.dbc (as rendered by its cantools dump); per command ID:
# name, DLC, and each signal's (start bit, length, kind): f float32, u unsigned, s signed x 0.001.
F, U = "f", "u"
COMMON = {
    7: ("Set_Axis_State", 8, {"Axis_Requested_State": (0, 32, U)}),
    9: ("Get_Encoder_Estimates", 8, {"Pos_Estimate": (0, 32, F), "Vel_Estimate": (32, 32, F)}),
    11: ("Set_Controller_Mode", 8, {"Control_Mode": (0, 32, U), "Input_Mode": (32, 32, U)}),
    12: ("Set_Input_Pos", 8, {"Input_Pos": (0, 32, F), "Vel_FF": (32, 16, "s"), "Torque_FF": (48, 16, "s")}),
    13: ("Set_Input_Vel", 8, {"Input_Vel": (0, 32, F), "Input_Torque_FF": (32, 32, F)}),
    14: ("Set_Input_Torque", 8, {"Input_Torque": (0, 32, F)}),
    15: ("Set_Limits", 8, {"Velocity_Limit": (0, 32, F), "Current_Limit": (32, 32, F)}),
    17: ("Set_Traj_Vel_Limit", 8, {"Traj_Vel_Limit": (0, 32, F)}),
    18: ("Set_Traj_Accel_Limits", 8, {"Traj_Accel_Limit": (0, 32, F), "Traj_Decel_Limit": (32, 32, F)}),
    19: ("Set_Traj_Inertia", 8, {"Traj_Inertia": (0, 32, F)}),
    20: ("Get_Iq", 8, {"Iq_Setpoint": (0, 32, F), "Iq_Measured": (32, 32, F)}),
    23: ("Get_Bus_Voltage_Current", 8, {"Bus_Voltage": (0, 32, F), "Bus_Current": (32, 32, F)}),
    26: ("Set_Pos_Gain", 8, {"Pos_Gain": (0, 32, F)}),
    27: ("Set_Vel_Gains", 8, {"Vel_Gain": (0, 32, F), "Vel_Integrator_Gain": (32, 32, F)}),
}
PUBLISHED = {
    "0.5": {**COMMON,
            1: ("Heartbeat", 8, {"Axis_Error": (0, 32, U), "Axis_State": (32, 8, U), "Motor_Error_Flag": (40, 1, U),
                                 "Encoder_Error_Flag": (48, 1, U), "Controller_Error_Flag": (56, 1, U), "Trajectory_Done_Flag": (63, 1, U)}),
            3: ("Get_Motor_Error", 8, {"Motor_Error": (0, 32, U)}), 4: ("Get_Encoder_Error", 8, {"Encoder_Error": (0, 32, U)}),
            5: ("Get_Sensorless_Error", 8, {"Sensorless_Error": (0, 32, U)}), 6: ("Set_Axis_Node_ID", 8, {"Axis_Node_ID": (0, 32, U)}),
            10: ("Get_Encoder_Count", 8, {"Shadow_Count": (0, 32, U), "Count_in_CPR": (32, 32, U)}), 16: ("Start_Anticogging", 0, {}),
            21: ("Get_Sensorless_Estimates", 8, {"Sensorless_Pos_Estimate": (0, 32, F), "Sensorless_Vel_Estimate": (32, 32, F)}),
            22: ("Reboot", 0, {}), 24: ("Clear_Errors", 0, {}), 25: ("Set_Linear_Count", 8, {"Position": (0, 32, "i")}),
            28: ("Get_ADC_Voltage", 8, {"ADC_Voltage": (0, 32, F)}), 29: ("Get_Controller_Error", 8, {"Controller_Error": (0, 32, U)})},
    "0.6": {**COMMON,
            0: ("Get_Version", 8, {n: (8 * i, 8, U) for i, n in enumerate(["Protocol_Version", "Hw_Version_Major", "Hw_Version_Minor",
                                   "Hw_Version_Variant", "Fw_Version_Major", "Fw_Version_Minor", "Fw_Version_Revision", "Fw_Version_Unreleased"])}),
            1: ("Heartbeat", 8, {"Axis_Error": (0, 32, U), "Axis_State": (32, 8, U), "Procedure_Result": (40, 8, U), "Trajectory_Done_Flag": (48, 1, U)}),
            2: ("Estop", 0, {}), 3: ("Get_Error", 8, {"Active_Errors": (0, 32, U), "Disarm_Reason": (32, 32, U)}),
            4: ("RxSdo", 8, {"Opcode": (0, 8, U), "Endpoint_ID": (8, 16, U), "Reserved": (24, 8, U), "Value": (32, 32, U)}),
            5: ("TxSdo", 8, {"Reserved0": (0, 8, U), "Endpoint_ID": (8, 16, U), "Reserved1": (24, 8, U), "Value": (32, 32, U)}),
            6: ("Address", 8, {"Node_ID": (0, 8, U), "Serial_Number": (8, 48, U)}),
            21: ("Get_Temperature", 8, {"FET_Temperature": (0, 32, F), "Motor_Temperature": (32, 32, F)}),
            22: ("Reboot", 1, {"Action": (0, 8, U)}), 24: ("Clear_Errors", 1, {"Identify": (0, 8, U)}),
            25: ("Set_Absolute_Position", 8, {"Position": (0, 32, F)}),
            28: ("Get_Torques", 8, {"Torque_Target": (0, 32, F), "Torque_Estimate": (32, 32, F)}),
            29: ("Get_Powers", 8, {"Electrical_Power": (0, 32, F), "Mechanical_Power": (32, 32, F)}), 31: ("Enter_DFU_Mode", 0, {})},
}
# flexrig's one addition: 0.5.6's firmware handles Estop (can_simple.cpp MSG_ODRIVE_ESTOP), its DBC lacks it
ADDED = {"0.5": {2: ("Estop", 0, {})}, "0.6": {}}


def kind(sig) -> str:
    if sig.is_float:
        return F
    if sig.is_signed:
        return "s" if sig.scale == 0.001 else "i"
    return U


@pytest.mark.parametrize("firmware", ["0.5", "0.6"])
def test_each_dbc_is_odrives_published_one_message_for_message_and_signal_for_signal(firmware):
    db = cantools.database.load_file(str(DBC_FILES[firmware]), strict=True)
    ours = {m.frame_id: (m.name, m.length, {s.name: (s.start, s.length, kind(s)) for s in m.signals}) for m in db.messages}
    assert ours == PUBLISHED[firmware] | ADDED[firmware]
    assert all(s.byte_order == "little_endian" for m in db.messages for s in m.signals)
    # the factory cyclic rates are the DBCs' cycle times
    assert (db.get_message_by_name("Heartbeat").cycle_time, db.get_message_by_name("Get_Encoder_Estimates").cycle_time) == (100, 10)


def test_value_tables_are_complete_for_each_version():
    c5, c6 = (codec_for(DriverSetup("odrive", 3, firmware=v)) for v in ("0.5", "0.6"))
    s6 = choices(c6, "Heartbeat", "Axis_State")
    assert {5: "SENSORLESS_CONTROL", 14: "ANTICOGGING_CALIBRATION", 15: "HARMONIC_CALIBRATION", 16: "HARMONIC_CALIBRATION_COMMUTATION"}.items() <= s6.items()
    assert 5 not in choices(c5, "Heartbeat", "Axis_State")  # removed in 0.5.2 (odrive package enums.py)
    for c in (c5, c6):
        assert choices(c, "Set_Controller_Mode", "Input_Mode")[8] == "TUNING"
        assert choices(c, "Set_Axis_State", "Axis_Requested_State") == choices(c, "Heartbeat", "Axis_State")
    e6, e5 = choices(c6, "Heartbeat", "Axis_Error"), choices(c5, "Heartbeat", "Axis_Error")
    assert e6[1 << 17] == "REQUESTED_CURRENT_TOO_HIGH" and e6[1 << 24] == "WATCHDOG_TIMER_EXPIRED" and e6[1 << 25] == "ESTOP_REQUESTED"
    assert e5[0x800] == "WATCHDOG_TIMER_EXPIRED" and e5[0x4000] == "ESTOP_REQUESTED" and e5[0x200] == "CONTROLLER_FAILED"
    assert choices(c6, "Heartbeat", "Procedure_Result")[16] == "REQUESTED_CURRENT_TOO_HIGH"


def test_no_state_or_error_table_is_copied_into_python():
    text = "\n".join((ROOT / p).read_text() for p in ("hal/drivers/odrive.py", "sim_plant/odrive_sim.py"))
    assert "AXIS_STATES" not in text and "ERROR_BITS" not in text
    for name in ("CLOSED_LOOP_CONTROL", "WATCHDOG_TIMER_EXPIRED", "TORQUE_CONTROL"):
        assert not re.search(rf"{name}\W+\s*[:=]\s*(0x)?\d", text), name  # names map to numbers only through the DBC


@pytest.mark.parametrize("firmware", ["0.5", "0.6"])
def test_a_runs_log_decodes_with_the_published_layouts_and_no_frame_has_the_wrong_size(tmp_path, firmware):
    rig = configured(firmware)
    log = tmp_path / "can.log"
    r = run_embedded(rig, 0.5, log_path=log, injections=())
    assert r.firmware.state is State.RUNNING
    db = cantools.database.load_file(str(DBC_FILES[firmware]))
    seen = set()
    for m in can.LogReader(str(log)):
        if m.arbitration_id >> 5 != rig.driver.node_id:
            continue
        cmd = m.arbitration_id & 0x1F
        name, dlc, _ = PUBLISHED[firmware].get(cmd) or ADDED[firmware][cmd]
        assert len(m.data) == dlc, f"{name}: {len(m.data)} bytes, published {dlc}"
        db.decode_message(cmd, bytes(m.data))  # cantools with the version's DBC: no "Wrong data size"
        seen.add(name)
    assert {"Heartbeat", "Get_Encoder_Estimates", "Get_Iq", "Set_Limits", "Set_Controller_Mode", "Set_Axis_State", "Set_Input_Torque"} <= seen


# ---- a factory-fresh drive, the dry run, the configuration -------------------------------------
def configured(firmware: str = "0.6", **drive) -> object:
    """examples/odrive.toml for the firmware version (its properties under that version's names)."""
    from hal.drivers.odrive_config import PROPERTIES

    role = {p.path: r for r, p in PROPERTIES["0.6"].items()}
    table = {PROPERTIES[firmware][role[k]].path: v for k, v in CONFIGURED.driver.odrive_config.declared}
    table.update({PROPERTIES[firmware][k].path: v for k, v in drive.items()})
    d = {"profile": "odrive", "firmware": firmware, "node_id": 3, "velocity_limit_turns_s": 10.0, "odrive_config": table}
    return rig_from_dict({"driver": d, "mounting": KT, "firmware": {"torque_limit_nm": 10.0}})


def odrivetool_settings(lines: list[str]) -> dict:
    """The property assignments of odrivetool lines, as a user would copy them into the rig file."""
    out = {}
    for line in lines:
        m = re.match(r"odrv0\.(\S+) = (\S+)", line)
        if m:
            v = m.group(2)
            out[m.group(1)] = {"True": True, "False": False}.get(v, float(v) if "." in v else int(v) if v.isdigit() else v)
    return out


def test_a_factory_default_drive_is_not_heard_and_is_refused_with_the_reason():
    """Out of the box an ODrive talks at 250 kbit/s at node 0: on the rig's 1 Mbit/s bus at node 3
    it is not heard at all."""
    r = run_embedded(FACTORY, 0.5)
    assert r.firmware.state is State.IDLE and not any(rec.state == State.RUNNING for rec in r.firmware.records)
    assert "DRIVER_FAULT" in r.firmware.refusal
    problem = r.loop.hardware.driver.problem(r.rig.t)
    assert problem.startswith("no Heartbeat from ODrive node 3") and "can.config.baud_rate" in problem
    assert np.all(np.array(r.rig.tau_rec) == 0.0) and r.rig.driver.tx == ()  # the drive never applied torque, never spoke


def test_a_drive_heard_at_its_factory_rates_is_refused_for_its_encoder_rate():
    r = run_embedded(on_the_bus(), 1.0)
    assert r.firmware.state is State.IDLE and "DRIVER_FAULT" in r.firmware.refusal
    problem = r.loop.hardware.driver.problem(r.rig.t)
    assert "Get_Encoder_Estimates every 10.0 ms" in problem and "encoder_msg_rate_ms = 1" in problem


def on_the_bus():
    """A factory drive whose bit rate and node ID have been set (all else factory)."""
    return rig_from_dict({"driver": {"profile": "odrive", "node_id": 3, "velocity_limit_turns_s": 10.0,
                                     "odrive_config": {"can.config.baud_rate": 1_000_000, "axis0.config.can.node_id": 3}},
                          "mounting": KT, "firmware": {"torque_limit_nm": 10.0}})


def listen(rig, seconds: float) -> dict:
    channel = f"dry-{time.monotonic_ns()}"
    fw_bus = can.Bus(interface="virtual", channel=channel)
    _, close = publishing_rig(channel, rig)
    try:
        good, report = dry_run(rig, fw_bus, seconds)
    finally:
        close()
        fw_bus.shutdown()
    assert not good and "ready to arm: no" in report["text"] and report["frames_sent"] == 0
    return report


REST = [
    "odrv0.axis0.config.can.iq_msg_rate_ms = 10",  # measured: no Get_Iq
    "odrv0.axis0.config.enable_watchdog = True",  # rig file: not declared
    "odrv0.axis0.config.watchdog_timeout = 0.02",
    "odrv0.axis0.controller.config.enable_torque_mode_vel_limit = False",  # rig file: 10 turns/s x 1/6 = 1.667 N m cap
    "odrv0.axis0.config.motor.torque_constant = 0.0827",  # rig file: the motor's, not the factory 0.04
    "odrv0.save_configuration()"]


def code(lines):
    return [line.split("#")[0].strip() for line in lines]


def test_the_dry_run_prints_what_to_set_from_what_it_heard_and_the_rig_file():
    heard = listen(on_the_bus(), 0.8)  # at its factory rates: the encoder every 10 ms, no Get_Iq
    assert code(heard["configure"]) == ["odrv0.axis0.config.can.encoder_msg_rate_ms = 1"] + REST
    every = float(re.search(r"heard every (\d+\.\d) ms", heard["text"]).group(1))  # real time on a loaded machine: about 10
    assert 7.0 < every < 20.0 and "1.667 N m" in heard["text"]
    silent = listen(FACTORY, 0.3)  # not heard: its bit rate and node ID first, then everything
    assert code(silent["configure"]) == ["odrv0.can.config.baud_rate = 1000000", "odrv0.axis0.config.can.node_id = 3",
                                         "odrv0.axis0.config.can.encoder_msg_rate_ms = 1"] + REST


def test_the_configuration_the_dry_run_prints_arms_and_regulates():
    """A user types the factory drive's lines into odrivetool and copies them into the rig file."""
    settings = odrivetool_settings(listen(FACTORY, 0.3)["configure"])
    assert settings == dict(CONFIGURED.driver.odrive_config.declared)  # examples/odrive.toml is that configuration
    rig = rig_from_dict({"driver": {"profile": "odrive", "node_id": 3, "velocity_limit_turns_s": 10.0, "odrive_config": settings},
                         "mounting": KT, "firmware": {"torque_limit_nm": 10.0}})
    r = run_embedded(rig, 4.0)
    assert r.firmware.state is State.RUNNING and r.firmware.faults == Fault.NONE
    assert abs(r.trajectory.theta[-1] - 0.5) < 2e-3


def test_with_the_velocity_limiter_left_on_the_torque_falls_short_and_the_check_names_it():
    rig = configured(enable_torque_mode_vel_limit=True)
    r = run_embedded(rig, 1.0)
    assert r.firmware.state is State.FAULT and Fault.DRIVER_FAULT in r.firmware.faults
    problem = r.loop.hardware.driver.problem(r.rig.t)
    assert problem.startswith("torque not achieved") and "enable_torque_mode_vel_limit is on" in problem
    # the shortfall itself: the firmware asked for far more than the limiter's cap, the plant got the cap
    cap = 10.0 * (1.0 / 6.0)  # (vel_limit - 0) * vel_gain at rest, motor = hub at 1:1
    running = [rec for rec in r.firmware.records if rec.state == State.RUNNING]
    assert max(abs(rec.tau_nm) for rec in running) > cap + 1.0
    assert max(abs(t) for t in r.rig.tau_rec) <= cap + 1e-6
    # it took the tolerance time: the fault came torque_tolerance_s after the first miss, not at once
    assert 0.05 <= len(running) * 1e-3 <= 0.05 + 0.03


def test_a_lost_mode_request_leaves_the_drive_in_position_control_and_the_check_catches_it(monkeypatch):
    """In position control the drive adds Set_Input_Torque as a feed-forward to its own position
    hold (0.5.6 controller.cpp: torque = torque_setpoint + vel_gain v_err, INPUT_MODE_PASSTHROUGH),
    so the torque it makes is off by its holding torque, here pulling the hub back to where closed
    loop began."""
    real = ODriveDriver._engage

    def engage_without_the_mode(self, port, t):
        send = port.send
        port.send = lambda name, v, tt=None: True if name == "Set_Controller_Mode" else send(name, v, tt)
        try:
            real(self, port, t)
        finally:
            port.send = send

    monkeypatch.setattr(ODriveDriver, "_engage", engage_without_the_mode)
    rig = rig_from_dict({"driver": {"profile": "odrive", "velocity_limit_turns_s": 10.0, "torque_tolerance_nm": 0.1,
                                    "odrive_config": dict(CONFIGURED.driver.odrive_config.declared)},
                         "mounting": KT, "firmware": {"torque_limit_nm": 10.0}})
    r = run_embedded(rig, 2.0)
    assert r.rig.driver.control_mode == r.rig.driver.POSITION
    assert r.firmware.state is State.FAULT and Fault.DRIVER_FAULT in r.firmware.faults
    problem = r.loop.hardware.driver.problem(r.rig.t)
    assert problem.startswith("torque not achieved") and "control mode" in problem
    assert run_embedded(replace_tolerance(rig, 0.5), 2.0).firmware.state is State.RUNNING  # within the default 0.5 N m it passes


def replace_tolerance(rig, tol):
    from dataclasses import replace

    return replace(rig, driver=replace(rig.driver, torque_tolerance_nm=tol))


def test_arming_always_sends_set_limits_with_the_rig_files_limits(tmp_path):
    log = tmp_path / "can.log"
    run_embedded(CONFIGURED, 0.2, log_path=log)
    codec = CONFIGURED.codec()
    spec = codec.spec("Set_Limits")
    sent = [spec.message.decode(bytes(m.data)) for m in can.LogReader(str(log)) if m.arbitration_id == spec.frame_id]
    assert len(sent) == 1
    assert sent[0]["Velocity_Limit"] == pytest.approx(10.0)
    assert sent[0]["Current_Limit"] == pytest.approx(10.0 / 0.0827, rel=1e-6)  # torque limit / gear / torque constant


@pytest.mark.parametrize("drop,key", [("velocity_limit_turns_s", "velocity_limit_turns_s"), ("kt", "torque_constant_nm_per_a")])
def test_a_profile_without_the_values_it_needs_is_refused_at_load(drop, key):
    d = {"profile": "odrive", "velocity_limit_turns_s": 10.0}
    m = dict(KT)
    if drop == "kt":
        m = {}
    else:
        del d[drop]
    with pytest.raises(RigFileError, match=re.escape(key)) as e:
        rig_from_dict({"driver": d, "mounting": m})
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("driver,needle", [
    ({"odrive_config": {"axis0.config.bogus": 1}}, "unknown ODrive 0.6 property 'axis0.config.bogus'"),
    ({"odrive_config": {"axis0.config.can.encoder_rate_ms": 1}}, "unknown ODrive 0.6 property"),  # the 0.5 name
    ({"firmware": "0.5", "odrive_config": {"axis0.config.can.encoder_msg_rate_ms": 1}}, "unknown ODrive 0.5 property"),
    ({"odrive_config": {"axis0.config.enable_watchdog": 1}}, "must be true or false"),
    ({"odrive_config": {"axis0.config.can.encoder_msg_rate_ms": 1.5}}, "must be an integer"),
    ({"odrive_config": {"axis0.config.watchdog_timeout": -1.0}}, "must be in [0, 60] s"),
    ({"odrive_config": {"axis0.config.enable_watchdog": True}}, "needs axis0.config.watchdog_timeout > 0"),
    ({"odrive_config": {"axis0.config.can.node_id": 5}}, "node_id is 3"),
    ({"odrive_config": 3}, "must be a table"),
    ({"firmware": "0.7"}, "firmware"),
    ({"watchdog_s": 0.02}, "axis0.config.enable_watchdog"),
    ({"torque_limit_nm": 5.0}, "does not apply to an ODrive"),
    ({"torque_tolerance_nm": 0}, "torque_tolerance_nm must be > 0 N m"),
])
def test_bad_odrive_settings_are_one_clear_error(driver, needle):
    d = {"profile": "odrive", "velocity_limit_turns_s": 10.0} | driver
    with pytest.raises(RigFileError) as e:
        rig_from_dict({"driver": d, "mounting": KT})
    assert needle in str(e.value) and "\n" not in str(e.value)


def test_odrive_keys_with_the_flexrig_driver_are_refused():
    with pytest.raises(RigFileError, match="odrive driver only"):
        rig_from_dict({"driver": {"odrive_config": {}}})


# ---- the profile's view: cycles and value tables --------------------------------------------
def profile(rig=CONFIGURED) -> ODriveDriver:
    return make_driver_profile(rig, rig.codec())


def healthy(drv: ODriveDriver, t: float, **hb) -> None:
    drv.ingest("Heartbeat", {"Axis_Error": 0, "Axis_State": drv.idle, "Procedure_Result": 0, "Trajectory_Done_Flag": 1} | hb, t)


def feed(drv, t_end: float) -> None:
    for k in range(int(round(t_end / 1e-3)) + 1):
        t = k * 1e-3
        drv.ingest("Get_Encoder_Estimates", {"Pos_Estimate": 0.0, "Vel_Estimate": 0.0}, t)
        if k % 10 == 0:
            drv.ingest("Get_Iq", {"Iq_Setpoint": 0.0, "Iq_Measured": 0.0}, t)


def test_heartbeat_staleness_follows_its_cycle_not_a_fixed_count():
    drv = profile()
    feed(drv, 0.5)
    for t in (0.0, 0.1, 0.2, 0.3, 0.4):  # the factory 100 ms cycle, measured
        healthy(drv, t)
    assert drv.problem(0.5) == ""  # 100 ms old: one cycle, fine (5 x 10 ms would call it stale)
    assert drv.problem(0.4 + 3 * 0.1 - 0.002) == "" or "Get_Iq" in drv.problem(0.698)
    assert "Heartbeat is" in drv.problem(0.4 + 3 * 0.1 + 0.002)
    fast = profile()
    feed(fast, 0.05)
    for k in range(6):  # a drive set to 10 ms: stale after 3 x 10 ms (plus a tick)
        healthy(fast, k * 0.01)
    assert fast.problem(0.05 + 0.02) == "" and "Heartbeat is" in fast.problem(0.05 + 0.032)


@pytest.mark.parametrize("signal,value", [("Axis_State", 77), ("Procedure_Result", 200)])
def test_a_status_value_outside_the_dbc_value_table_is_a_driver_fault(signal, value):
    drv = profile()
    feed(drv, 0.02)
    healthy(drv, 0.02)
    assert drv.problem(0.02) == "" and not drv.joint(0.02).fault
    healthy(drv, 0.021, **{signal: value})
    j = drv.joint(0.021)
    assert j.fault and not j.ready and f"{signal} {value} is not in firmware 0.6's value table" in drv.problem(0.021)


def test_a_0_5_drives_error_flags_are_faults_named_from_its_table():
    drv = profile(configured("0.5"))
    feed(drv, 0.02)
    drv.ingest("Heartbeat", {"Axis_Error": 0, "Axis_State": drv.idle, "Motor_Error_Flag": 0, "Encoder_Error_Flag": 0,
                             "Controller_Error_Flag": 0, "Trajectory_Done_Flag": 1}, 0.02)
    assert drv.problem(0.02) == ""
    drv.ingest("Heartbeat", {"Axis_Error": 0x200, "Axis_State": drv.idle, "Motor_Error_Flag": 0, "Encoder_Error_Flag": 0,
                             "Controller_Error_Flag": 1, "Trajectory_Done_Flag": 1}, 0.021)
    p = drv.problem(0.021)
    assert drv.joint(0.021).fault and "CONTROLLER_FAILED" in p and "controller error flag (Get_Controller_Error says which)" in p


# ---- the simulated drive's firmware semantics ----------------------------------------------
def sim(firmware: str, **drive) -> SimODrive:
    from hal.drivers.odrive_config import PROPERTIES

    props = PROPERTIES[firmware]
    drive = {"baud_rate": 1_000_000, "node_id": 3} | drive  # on the bus: the rest as given, else factory
    cfg = ODriveConfig(firmware, tuple((props[k].path, v) for k, v in drive.items()))
    return SimODrive(SimODriveConfig(cfg, CONFIGURED.mounting), codec_for(DriverSetup("odrive", 3, firmware=firmware)))


def test_a_factory_drive_starts_idle_in_position_control_at_the_factory_rates():
    for v in ("0.5", "0.6"):
        d = sim(v)
        assert d.axis_state == d.IDLE and d.control_mode == d.POSITION and not d.enabled
        assert d.cycles_s == {"Heartbeat": 0.1, "Get_Encoder_Estimates": 0.01, "Get_Iq": None} and d.tx == ("Heartbeat", "Get_Encoder_Estimates")
        silent = SimODrive(SimODriveConfig(ODriveConfig(v), CONFIGURED.mounting), codec_for(DriverSetup("odrive", 3, firmware=v)))
        assert silent.tx == ()  # 250 kbit/s at node 0: nothing on the rig's bus at node 3
        silent.on_frame("Set_Axis_State", {"Axis_Requested_State": silent.CLOSED_LOOP}, 0.0)
        assert silent.axis_state == silent.IDLE


@pytest.mark.parametrize("firmware,latched_in_idle", [("0.5", True), ("0.6", False)])
def test_the_watchdog_is_checked_in_every_state_on_0_5_and_in_closed_loop_only_on_0_6(firmware, latched_in_idle):
    d = sim(firmware, enable_watchdog=True, watchdog_timeout_s=0.02)
    d.on_frame("Set_Input_Torque", {"Input_Torque": 0.0}, 0.0)
    d.torque(0.01)
    assert d.axis_error == 0
    d.torque(0.05)  # the host went quiet 50 ms ago, the drive idle
    assert bool(d.axis_error & d.WATCHDOG) is latched_in_idle
    d = sim(firmware, enable_watchdog=True, watchdog_timeout_s=0.02)
    d.on_frame("Set_Axis_State", {"Axis_Requested_State": d.CLOSED_LOOP}, 0.0)
    d.torque(0.05)
    assert d.axis_error & d.WATCHDOG and d.axis_state == d.IDLE  # in closed loop both trip and disarm


def test_the_closed_loop_holds_position_until_torque_control_is_requested():
    d = sim("0.6")
    d.torque(0.0, 0.0, 0.0)
    d.on_frame("Set_Axis_State", {"Axis_Requested_State": d.CLOSED_LOOP}, 0.0)
    assert d.torque(1e-3, 0.1, 0.0) < 0 < d.torque(2e-3, -0.1, 0.0)  # pushed away from where it entered, it pushes back
    d.on_frame("Set_Controller_Mode", {"Control_Mode": d.TORQUE, "Input_Mode": 1}, 3e-3)
    d.on_frame("Set_Input_Torque", {"Input_Torque": 1.0}, 3e-3)
    # torque mode with the factory limiter: (2 turns/s - 0) x 1/6 at rest
    assert d.torque(4e-3, 0.0, 0.0) == pytest.approx(2.0 / 6.0 * 0.0827 / 0.04, rel=1e-6)  # the drive's kt 0.04, the motor's 0.0827


@pytest.mark.parametrize("firmware,error", [("0.5", "CONTROLLER_FAILED"), ("0.6", "VELOCITY_LIMIT_VIOLATION")])
def test_overspeed_beyond_1_2_times_vel_limit_disarms_with_the_versions_error(firmware, error):
    d = sim(firmware)
    d.on_frame("Set_Axis_State", {"Axis_Requested_State": d.CLOSED_LOOP}, 0.0)
    d.on_frame("Set_Limits", {"Velocity_Limit": 1.0, "Current_Limit": 10.0}, 0.0)
    w = 2 * math.pi  # rad/s per turn/s at 1:1
    d.torque(1e-3, 0.0, 1.19 * w)
    assert d.axis_error == 0 and d.axis_state == d.CLOSED_LOOP
    d.torque(2e-3, 0.0, 1.21 * w)
    codec = codec_for(DriverSetup("odrive", 3, firmware=firmware))
    assert d.axis_error == choice(codec, "Heartbeat", "Axis_Error", error) and d.axis_state == d.IDLE
    assert d.sample("Heartbeat", 0.0, 0.0).get("Controller_Error_Flag", 1) == 1
