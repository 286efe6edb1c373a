"""The driver-profile boundary admits a third profile with one module and one DBC and no change
to the firmware: a CiA-402-like drive (PDOs at 0x180/0x200 + node) is written here, in the test
file alone, and the unchanged firmware arms, regulates and stops through it."""
import math
import time
from pathlib import Path

import can
import pytest

from firmware_model import CommandResult, Firmware, FirmwareConfig, State
from flexrig.rigfile import load_rig
from hal import drivers
from hal.bus import Port
from hal.drivers import DriverProfile, DriverSetup, JointReading, Mounting, codec_for
from hal.firmware_io import FirmwareBus

ROOT = Path(__file__).resolve().parents[1]
COUNTS_PER_TURN = 4096
RATED_TORQUE_NM = 2.0

PDO_DBC = """VERSION ""
NS_ :
BS_:
BU_: FIRMWARE DRIVE
BO_ 384 TxPDO1: 8 DRIVE
 SG_ Statusword : 0|16@1+ (1,0) [0|65535] "" FIRMWARE
 SG_ PositionActual : 16|32@1- (1,0) [-2147483648|2147483647] "counts" FIRMWARE
 SG_ VelocityActual : 48|16@1- (0.01,0) [-327.68|327.67] "turns/s" FIRMWARE
BO_ 512 RxPDO1: 4 FIRMWARE
 SG_ Controlword : 0|16@1+ (1,0) [0|65535] "" DRIVE
 SG_ TargetTorque : 16|16@1- (1,0) [-32768|32767] "per mille" DRIVE
"""


class Cia402Like(DriverProfile):
    name = "cia402"
    feedback = ("TxPDO1",)
    joint_message = "TxPDO1"
    command_message = "RxPDO1"
    replaces = ("TorqueCommand", "MotorFeedback")
    dbc_path: Path | None = None

    @staticmethod
    def dbc(setup):
        return ((Cia402Like.dbc_path, setup.node_id),)

    def joint(self, t):
        p, m = self.sensors["TxPDO1"], self.mounting
        sw = int(p.get("Statusword", 0))
        return JointReading(m.hub_angle_rad(p.get("PositionActual") / COUNTS_PER_TURN), m.hub_velocity_rad_s(p.get("VelocityActual")),
                            p.age(t), fault=bool(sw & 0x08), ready=(sw & 0x6F) == 0x27)

    def write(self, port, t, torque_nm, state):
        live = state in (State.ARMED, State.RUNNING)
        tq = self.mounting.motor_torque_nm(torque_nm) / RATED_TORQUE_NM * 1000 if state is State.RUNNING else 0.0
        return port.send("RxPDO1", {"Controlword": 0x0F if live else 0x06, "TargetTorque": round(tq)}, t)

    def safe_stop(self, port, t):
        for _ in range(3):
            port.send("RxPDO1", {"Controlword": 0x06, "TargetTorque": 0}, t)

    def problem(self, t):
        return "" if self.sensors["TxPDO1"].updates else "no TxPDO1"

    def describe_feedback(self, name, v):
        return f"statusword {int(v['Statusword']):#06x}"


def test_a_third_profile_plugs_in_without_touching_the_firmware(tmp_path, monkeypatch):
    Cia402Like.dbc_path = tmp_path / "pdo.dbc"
    Cia402Like.dbc_path.write_text(PDO_DBC)
    monkeypatch.setitem(drivers.PROFILES, "cia402", Cia402Like)
    setup = DriverSetup("cia402", 5, Mounting(gear_ratio=4.0, direction=-1))
    codec, drive_codec = codec_for(setup), codec_for(setup)
    assert codec.spec("TxPDO1").frame_id == 0x185 and codec.spec("RxPDO1").frame_id == 0x205
    channel = f"cia-{time.monotonic_ns()}"
    fw_bus, drive_bus = can.Bus(interface="virtual", channel=channel), can.Bus(interface="virtual", channel=channel)
    try:
        port = Port(fw_bus, codec, codec.messages_for("FIRMWARE"))
        drive = Port(drive_bus, drive_codec, drive_codec.messages_for("DRIVE"))
        fw = Firmware(FirmwareConfig())
        hw = FirmwareBus(port, load_rig(None).channel_sources(), fw.handle, fw.status, driver=Cia402Like(setup, 10.0, codec))
        controlword, torque = 0x06, []

        def tick(k):
            nonlocal controlword
            for name, v in drive.poll():
                controlword = int(v["Controlword"])
                torque.append(v["TargetTorque"])
            enabled = controlword == 0x0F
            # the hub at +0.1 rad: the motor at -0.1 * 4 / 2 pi turns (direction -1, gear 4)
            drive.send("TxPDO1", {"Statusword": 0x27 if enabled else 0x21, "PositionActual": round(-0.1 * 4 / (2 * math.pi) * COUNTS_PER_TURN),
                                  "VelocityActual": 0.0})
            drive.send("StrainSample", {"Strain0": 0.0, "Strain1": 0.0, "AmpStatus": 0})  # the strain amplifier, on flexrig's DBC
            t = k * 1e-3
            cmd = fw.update(t, 1e-3, hw.read(t, 1e-3))
            hw.write(t, 1e-3, cmd)
            return cmd

        for k in range(3):
            tick(k)
        inp = hw.read(3e-3, 1e-3)
        assert math.isclose(inp.theta_rad, 0.1, abs_tol=2 * math.pi / COUNTS_PER_TURN / 4)
        assert fw.arm() is CommandResult.ACCEPTED
        states = [tick(k).state for k in range(3, 10 + fw.config.zero_ticks)]  # the tare, then RUNNING
        assert State.RUNNING in states and fw.state is State.RUNNING
        # theta 0.1 < theta_f 0.5: positive hub torque, negative at the motor (direction -1)
        assert torque[-1] < 0
        hw.driver.safe_stop(port, None)
        last = [v for name, v in drive.poll() if name == "RxPDO1"][-1]
        assert last == {"Controlword": 0x06, "TargetTorque": 0}
    finally:
        fw_bus.shutdown()
        drive_bus.shutdown()


def test_the_firmware_knows_no_driver_protocol():
    text = "\n".join(p.read_text() for p in (ROOT / "firmware_model").rglob("*.py")).lower()
    for word in ("odrive", "motorfeedback", "torquecommand", "heartbeat", "cansimple"):
        assert word not in text


def test_the_odrive_example_rig_file_loads_for_deployment():
    rig = load_rig(ROOT / "examples" / "odrive.toml", deploy=True)
    assert rig.driver.profile == "odrive" and rig.firmware.limits.torque_limit_nm == 10.0
    assert rig.mounting.torque_constant_nm_per_a == pytest.approx(0.0827)
