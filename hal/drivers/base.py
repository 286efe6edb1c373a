"""The driver-profile boundary: how the firmware's joint feedback and torque reach a motor driver.

The firmware (firmware_model) sees hub-side SI values only: theta in rad, thetadot in rad/s,
torque in N m, plus two flags, `driver_fault` and `driver_ready`.  A profile turns a driver's
own protocol into those, and the firmware's state into the driver's state requests.  The strain
amplifier and the accelerometer keep speaking flexrig's DBC whatever the profile.

A profile is one module with a DriverProfile subclass and one DBC (or object dictionary),
registered in hal/drivers/__init__.py.  Nothing in firmware_model changes to add one."""
from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

from firmware_model import State
from firmware_model.errors import ConfigurationError

from ..bus import Port
from ..codec import Codec
from ..samples import LatestSample

TWO_PI = 2.0 * math.pi


class DriverSetupError(ConfigurationError):
    """The driver setup is invalid (a mounting value, a node ID); one line naming it."""


@dataclass(frozen=True)
class Mounting:
    """How the motor is mounted on the hub; every conversion between the driver's motor-side
    units and the firmware's hub-side SI units is here, done once.

    hub angle  theta = direction * 2 pi (motor_turns - encoder_zero_turns) / gear_ratio
    hub torque tau   = direction * gear_ratio * motor torque  (ideal gearbox)
    motor current    = motor torque / torque_constant_nm_per_a (for drivers that speak current)"""

    gear_ratio: float = 1.0  # motor turns per hub turn
    direction: int = 1  # +1: motor and hub angles have the same sign; -1: opposite
    encoder_zero_turns: float = 0.0  # motor position (turns) at hub angle 0
    torque_constant_nm_per_a: float | None = None  # motor torque per phase current (None: not given)

    def __post_init__(self) -> None:
        if isinstance(self.gear_ratio, bool) or not isinstance(self.gear_ratio, (int, float)) or not (math.isfinite(self.gear_ratio) and self.gear_ratio > 0):
            raise DriverSetupError(f"gear_ratio must be a finite number > 0 (motor turns per hub turn), got {self.gear_ratio!r}")
        if self.direction not in (1, -1) or isinstance(self.direction, bool):
            raise DriverSetupError(f"direction must be 1 or -1, got {self.direction!r}")
        if isinstance(self.encoder_zero_turns, bool) or not isinstance(self.encoder_zero_turns, (int, float)) or not math.isfinite(self.encoder_zero_turns):
            raise DriverSetupError(f"encoder_zero_turns must be a finite number of motor turns, got {self.encoder_zero_turns!r}")
        kt = self.torque_constant_nm_per_a
        if kt is not None and (isinstance(kt, bool) or not isinstance(kt, (int, float)) or not (math.isfinite(kt) and kt > 0)):
            raise DriverSetupError(f"torque_constant_nm_per_a must be a finite number > 0 in N m/A, got {kt!r}")

    # driver -> firmware
    def hub_angle_rad(self, motor_turns: float) -> float:
        return self.direction * TWO_PI * (motor_turns - self.encoder_zero_turns) / self.gear_ratio

    def hub_velocity_rad_s(self, motor_turns_s: float) -> float:
        return self.direction * TWO_PI * motor_turns_s / self.gear_ratio

    def hub_torque_nm(self, motor_torque_nm: float) -> float:
        return self.direction * self.gear_ratio * motor_torque_nm

    # firmware -> driver
    def motor_torque_nm(self, hub_torque_nm: float) -> float:
        return self.direction * hub_torque_nm / self.gear_ratio

    def motor_turns(self, hub_angle_rad: float) -> float:
        return self.direction * hub_angle_rad * self.gear_ratio / TWO_PI + self.encoder_zero_turns

    def motor_turns_s(self, hub_velocity_rad_s: float) -> float:
        return self.direction * hub_velocity_rad_s * self.gear_ratio / TWO_PI

    def current_a(self, motor_torque_nm: float) -> float | None:
        kt = self.torque_constant_nm_per_a
        return None if kt is None else abs(motor_torque_nm) / kt


@dataclass(frozen=True)
class DriverSetup:
    """The firmware side's view of the driver, from the rig file's [driver] and [mounting]."""

    profile: str = "flexrig"
    node_id: int = 3
    mounting: Mounting = Mounting()
    firmware: str = "0.6"  # the driver's firmware version (odrive: "0.5" or "0.6")
    drive_config: object | None = None  # what was set on the drive itself (odrive: an ODriveConfig)
    velocity_limit_turns_s: float | None = None  # motor side, sent to a drive that takes one (odrive: Set_Limits)
    torque_tolerance_nm: float = 0.5  # hub side: commanded minus achieved torque beyond this ...
    torque_tolerance_s: float = 0.05  # ... for this long while RUNNING is a driver fault ("torque not achieved")
    loop_period_s: float = 1e-3  # the firmware's tick (a driver's feedback must come at least this often)
    bus_bitrate: int = 1_000_000  # the bus's bit rate (what the driver must be set to)


class JointReading(NamedTuple):
    theta_rad: float
    thetadot_rad_s: float
    age_s: float
    fault: bool  # the driver reports an error (or its status is missing)
    ready: bool  # the driver is in its torque-applying state


class DriverProfile(ABC):
    """One motor driver protocol, seen from the firmware."""

    name: str = ""
    feedback: tuple[str, ...] = ()  # the driver's messages the firmware reads (all required)
    joint_message: str = ""  # the one carrying the encoder: its arrival paces cross-process lockstep
    command_message: str = ""  # the one carrying torque every tick
    replaces: tuple[str, ...] = ()  # flexrig.dbc messages this profile takes the place of (not on its bus)
    torque_signal: tuple[str, str] | None = None  # (message, signal) carrying the torque, to check the limit fits
    motor_side: bool = True  # the torque signal is the motor's (through the mounting), not the hub's
    device_node: str = ""  # the driver's node name in its DBC (what a simulated driver listens as)

    def __init__(self, setup: DriverSetup, torque_limit_nm: float | None, codec: Codec):
        self.setup = setup
        self.codec = codec  # the node's codec (flexrig.dbc plus the profile's DBC)
        self.mounting = setup.mounting
        self.torque_limit_nm = torque_limit_nm
        self.sensors = {n: LatestSample() for n in self.feedback}

    @staticmethod
    def dbc(setup: DriverSetup) -> tuple[tuple[Path, int], ...]:
        """Extra DBC files this profile needs in the node's codec, each with its ID offset."""
        return ()

    @classmethod
    def check(cls, setup: DriverSetup, codec: Codec) -> None:
        """Raise DriverSetupError if the setup cannot work on this bus (e.g. an ID conflict)."""

    @classmethod
    def check_setup(cls, setup: DriverSetup) -> None:
        """Raise DriverSetupError if the rig file lacks a value the profile needs (one line naming the key)."""

    def ingest(self, name: str, values: dict, t: float) -> bool:
        """Take a decoded frame; True if it was the driver's."""
        port = self.sensors.get(name)
        if port is None:
            return False
        port.put(values, t)
        return True

    @abstractmethod
    def joint(self, t: float) -> JointReading: ...

    def encoder_step_rad(self) -> float:
        """One count of the joint encoder at the hub (rad): the slack of the firmware's angle-step
        plausibility check.  0 when the protocol carries an estimate with no fixed step."""
        return 0.0

    @abstractmethod
    def write(self, port: Port, t: float, torque_nm: float, state: State) -> bool:
        """Send this tick's torque (and any state request the firmware state implies); True if
        the torque frame went out."""

    def clear_errors(self, port: Port, t: float | None) -> None:
        """Clear the driver's own errors (sent on an accepted operator reset); none by default."""

    @abstractmethod
    def safe_stop(self, port: Port, t: float | None) -> None:
        """Zero torque and the driver's idle state, sent so that a lossy bus still carries them."""

    @abstractmethod
    def problem(self, t: float) -> str:
        """What would keep the driver from running now, in words ('' if nothing)."""

    @abstractmethod
    def describe_feedback(self, name: str, values: dict) -> str:
        """One line of a feedback message in firmware units (for the dry run)."""

    def start(self, port: Port, t: float, serve=None) -> None:
        """Bring the driver up by its own configuration protocol before the loop's first tick (a
        CANopen drive: NMT, SDO, PDO mapping); nothing by default.  Blocking request/answer only
        (serve() lets a one-process lockstep run's simulated driver answer); a failure is the
        driver's problem(), not an exception."""

    def survey(self, port: Port) -> tuple[list[str], bool]:
        """The dry run's read-only bring-up (requests that change nothing on the driver): lines
        to print and whether it could arm; nothing by default (the dry run sends nothing)."""
        return [], True

    def feedback_rows(self, t: float, listened_s: float) -> list[dict]:
        """The dry run's rows for feedback that is not in a DBC (a CANopen drive's PDOs)."""
        return []

    @classmethod
    def torque_range_nm(cls, setup: DriverSetup) -> tuple[float, float, str] | None:
        """(lo, hi, what) the torque command can carry when it is not a DBC signal (torque_signal
        None), motor side; None: nothing to check."""
        return None

    def bring_up(self, t: float) -> list[str]:
        """What to configure on the driver itself, in its own tool's words, computed from what was
        heard on the bus until t and from the rig file (for the dry run; none by default)."""
        return []

    def cycle_overrides(self) -> dict[str, float | None]:
        """The cycle times the driver is configured to send at, where they differ from its DBC's
        (for the bus load; message -> seconds, None for not sent)."""
        return {}

    def bus_frames(self) -> dict[str, tuple[int, float]]:
        """Cyclic frames outside the DBC, name -> (data bytes, cycle s), for the bus load."""
        return {}

    def expected_cycles(self) -> dict[str, float | None]:
        """The cycle each feedback message must come at for this firmware (for the dry run's
        rate check), where it is not the DBC's."""
        return {}
