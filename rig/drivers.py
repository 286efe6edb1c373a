"""The [driver] table and the simulated drive for each driver profile that has one."""
from __future__ import annotations

from dataclasses import dataclass

from hal.codec import Codec
from hal.drivers import PROFILES, Mounting
from sim_plant.params import ParameterError, check_count, check_positive

from .cia402 import SimCia402
from .cia402 import sim_config as cia402_sim_config
from .hub_driver import HubDriver
from .odrive import SimODrive, sim_config


@dataclass(frozen=True)
class DriverConfig:
    profile: str = "flexrig"  # the driver's protocol: flexrig (the rig's own), odrive (CAN Simple) or cia402 (CANopen)
    node_id: int = 3  # odrive: the axis's CAN node ID
    drive_torque_limit_nm: float = 10.0  # flexrig: the simulated drive's own hub torque limit (its current limit)
    watchdog_s: float = 0.02  # flexrig: no command for this long, torque off
    velocity_noise_rad_s: float = 0.0
    firmware: str = "0.6"  # odrive: the drive's firmware version, "0.5" or "0.6"
    velocity_limit_turns_s: float | None = None  # odrive: motor turns/s, sent in Set_Limits (required)
    torque_tolerance_nm: float = 0.5  # odrive: commanded vs achieved hub torque ...
    torque_tolerance_s: float = 0.05  # ... beyond the tolerance this long while RUNNING: "torque not achieved"
    odrive_config: object | None = None  # odrive: what was set on the drive with odrivetool (hal.drivers.odrive_config.ODriveConfig)
    cia402_config: object | None = None  # cia402: the drive's EDS/DCF and heartbeat (hal.drivers.cia402.Cia402Config)

    def __post_init__(self) -> None:
        if self.profile not in PROFILES:
            raise ParameterError(f"driver profile must be one of {', '.join(PROFILES)}, got {self.profile!r}")
        check_count("node_id", self.node_id, 0)  # (its range is the profile's: checked with its IDs)
        check_positive("drive_torque_limit_nm", self.drive_torque_limit_nm, "N m")
        check_positive("watchdog_s", self.watchdog_s, "s", allow_zero=self.profile != "flexrig")  # the flexrig driver's cannot be disabled
        check_positive("velocity_noise_rad_s", self.velocity_noise_rad_s, "rad/s RMS", allow_zero=True)
        if self.firmware not in ("0.5", "0.6"):
            raise ParameterError(f"driver firmware must be \"0.5\" or \"0.6\" (the ODrive's firmware version), got {self.firmware!r}")
        if self.velocity_limit_turns_s is not None:
            check_positive("velocity_limit_turns_s", self.velocity_limit_turns_s, "turns/s")
        check_positive("torque_tolerance_nm", self.torque_tolerance_nm, "N m")
        check_positive("torque_tolerance_s", self.torque_tolerance_s, "s")


def make_driver(cfg: DriverConfig, mounting: Mounting, codec: Codec, bus_bitrate: int = 1_000_000) -> HubDriver | SimODrive | SimCia402:
    """The simulated driver for the profile (each profile that has one)."""
    if cfg.profile == "cia402":
        return SimCia402(cia402_sim_config(cfg.cia402_config, mounting, cfg.node_id))
    if cfg.profile == "odrive":
        return SimODrive(sim_config(cfg.odrive_config, mounting, cfg.firmware, cfg.node_id, bus_bitrate), codec)
    if cfg.profile == "flexrig":
        return HubDriver(cfg, codec)
    raise ParameterError(f"the virtual rig has no simulated driver for profile {cfg.profile!r} (it has: flexrig, odrive, cia402)")
