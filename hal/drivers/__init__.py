"""Driver profiles: the firmware's joint feedback and torque through a motor driver's protocol.

    flexrig  the rig's own MotorFeedback / TorqueCommand (flexrig.dbc), the default
    odrive   ODrive CAN Simple (odrive_cansimple_0.5.dbc or _0.6.dbc, by firmware version) at a node ID

A third (say CiA 402 through the `canopen` library) is one module with a DriverProfile subclass
and one DBC or object dictionary, added to PROFILES; firmware_model does not change."""
from __future__ import annotations

from ..codec import DEFAULT_DBC, Codec
from .base import DriverProfile, DriverSetup, DriverSetupError, JointReading, Mounting
from .flexrig import FlexrigDriver
from .odrive import ODriveDriver

PROFILES: dict[str, type[DriverProfile]] = {"flexrig": FlexrigDriver, "odrive": ODriveDriver}

__all__ = ["PROFILES", "DriverProfile", "FlexrigDriver", "ODriveDriver", "DriverSetup", "DriverSetupError", "JointReading", "Mounting", "profile_class",
           "codec_for"]


def profile_class(name: str) -> type[DriverProfile]:
    try:
        return PROFILES[name]
    except KeyError:
        raise DriverSetupError(f"unknown driver profile {name!r} (known: {', '.join(PROFILES)})") from None


def codec_for(setup: DriverSetup) -> Codec:
    """A node's codec: flexrig.dbc plus the profile's DBC at its IDs, checked for conflicts."""
    cls = profile_class(setup.profile)
    extra = cls.dbc(setup)
    try:
        codec = Codec(DEFAULT_DBC, extra, drop=cls.replaces)  # the replaced messages are not on its bus
    except ValueError as e:
        raise DriverSetupError(f"driver {setup.profile} at node_id {setup.node_id}: {e}") from None
    cls.check(setup, codec)
    return codec
