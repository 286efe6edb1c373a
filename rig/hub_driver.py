"""The rig's own hub motor driver (flexrig.dbc's MotorFeedback / TorqueCommand): applies the
commanded torque within its own limit; a command watchdog removes torque when commands stop
(latched until a DriveEnable = 0 command); an E-stop disables it.  Its DriverStatus codes are
the DBC's value table."""
from __future__ import annotations

import math

from hal.codec import Codec


def status_codes(codec: Codec, message: str, signal: str) -> dict[str, int]:
    """name -> code of an enumerated signal, from the DBC's value table."""
    return {str(v): int(k) for k, v in codec.spec(message).message.get_signal_by_name(signal).choices.items()}


class HubDriver:
    tx = ("MotorFeedback",)
    joint_message = "MotorFeedback"
    command_message = "TorqueCommand"

    def __init__(self, cfg, codec: Codec):
        self.cfg = cfg  # rig.drivers.DriverConfig: drive_torque_limit_nm, watchdog_s
        self.codes = status_codes(codec, "MotorFeedback", "DriverStatus")
        self.enabled = False
        self.tripped = False
        self.estopped = False
        self.tau_cmd = 0.0
        self.last_cmd_t = -math.inf

    def on_frame(self, name: str, v: dict, t: float) -> None:
        if name == "EStop" and v.get("EStopActive"):
            self.estopped = True
        elif name == "TorqueCommand":
            enable = bool(v["DriveEnable"])
            if not enable:
                self.tripped = self.estopped = False  # a disable command clears the latches
            self.enabled = enable
            self.tau_cmd = float(v["TorqueCmd"])
            self.last_cmd_t = t

    def torque(self, t: float, theta: float = 0.0, thetadot: float = 0.0) -> float:
        if self.enabled and not self.tripped and t - self.last_cmd_t > self.cfg.watchdog_s:
            self.tripped = True
        if not self.enabled or self.tripped or self.estopped:
            return 0.0
        lim = self.cfg.drive_torque_limit_nm
        return min(max(self.tau_cmd, -lim), lim)  # the drive's own current limit: a physical bound, not a codec's

    @property
    def status(self) -> int:
        if self.estopped:
            return self.codes["FAULT"]
        if self.tripped:
            return self.codes["WATCHDOG_TRIPPED"]
        return self.codes["ENABLED" if self.enabled else "DISABLED"]

    def sample(self, name: str, theta: float, thetadot: float) -> dict[str, float]:
        return {"EncoderAngle": theta, "HubVelocity": thetadot, "DriverStatus": self.status}
