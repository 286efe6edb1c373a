"""The rig's own driver protocol (flexrig.dbc): MotorFeedback in hub units, TorqueCommand with
DriveEnable, both E2E protected.  The default profile."""
from __future__ import annotations

import math

from firmware_model import State

from ..bus import Port
from .base import DriverProfile, DriverSetupError, JointReading, Mounting

DRIVER_FAULT_STATES = {2: "WATCHDOG_TRIPPED", 3: "FAULT"}  # DriverStatus (DBC value table)


class FlexrigDriver(DriverProfile):
    name = "flexrig"
    feedback = ("MotorFeedback",)
    joint_message = "MotorFeedback"
    command_message = "TorqueCommand"
    device_node = "HUB_DRIVER"
    torque_signal = ("TorqueCommand", "TorqueCmd")
    motor_side = False

    @classmethod
    def check(cls, setup, codec) -> None:
        if setup.mounting != Mounting():
            raise DriverSetupError("[mounting] applies to vendor drivers; the flexrig driver reports the hub angle itself")

    def joint(self, t: float) -> JointReading:
        fb = self.sensors["MotorFeedback"]
        v = fb.values
        return JointReading(float(v.get("EncoderAngle", math.nan)), float(v.get("HubVelocity", math.nan)), t - fb.seen_t,
                            v.get("DriverStatus", 0) in DRIVER_FAULT_STATES, True)

    def write(self, port: Port, t: float, torque_nm: float, state: State) -> bool:
        return port.send("TorqueCommand", {"TorqueCmd": torque_nm, "DriveEnable": int(state is State.RUNNING)}, t)

    def safe_stop(self, port: Port, t: float | None) -> None:
        for _ in range(3):
            port.send("TorqueCommand", {"TorqueCmd": 0.0, "DriveEnable": 0}, t)

    def problem(self, t: float) -> str:
        fb = self.sensors["MotorFeedback"]
        if not fb.updates:
            return "no MotorFeedback from the hub driver"
        st = int(fb.get("DriverStatus", 0))
        return f"hub driver reports {DRIVER_FAULT_STATES[st]}" if st in DRIVER_FAULT_STATES else ""

    def describe(self, name: str, v: dict) -> str:
        return f"theta {v['EncoderAngle']:+.4f} rad  thetadot {v['HubVelocity']:+.3f} rad/s  status {int(v['DriverStatus'])}"
