"""The rig's own driver protocol (flexrig.dbc): MotorFeedback in hub units, TorqueCommand with
DriveEnable, both E2E protected.  The default profile."""
from __future__ import annotations

import math

from firmware_model import State

from ..bus import Port
from .base import DriverProfile, DriverSetupError, JointReading, Mounting

HEALTHY = ("DISABLED", "ENABLED")  # DriverStatus entries of a working driver; any other value (in the table or not) is a fault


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

    def __init__(self, setup, torque_limit_nm, codec):
        super().__init__(setup, torque_limit_nm, codec)
        self.status_names = {int(k): str(v) for k, v in codec.spec("MotorFeedback").message.get_signal_by_name("DriverStatus").choices.items()}
        self.healthy = frozenset(k for k, v in self.status_names.items() if v in HEALTHY)

    def joint(self, t: float) -> JointReading:
        fb = self.sensors["MotorFeedback"]
        v = fb.values
        return JointReading(float(v.get("EncoderAngle", math.nan)), float(v.get("HubVelocity", math.nan)), t - fb.seen_t,
                            fb.updates > 0 and v["DriverStatus"] not in self.healthy, True)

    def encoder_step_rad(self) -> float:
        return self.codec.resolution("MotorFeedback", "EncoderAngle")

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
        if st in self.healthy:
            return ""
        return f"hub driver reports {self.status_names[st]}" if st in self.status_names else f"hub driver reports DriverStatus {st}, which its DBC does not define"

    def describe_feedback(self, name: str, v: dict) -> str:
        return f"theta {v['EncoderAngle']:+.4f} rad  thetadot {v['HubVelocity']:+.3f} rad/s  status {int(v['DriverStatus'])}"
