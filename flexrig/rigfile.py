"""The rig file (TOML): plant, sensors, driver, firmware gains, loop and bus, in one place.

Every key carries its unit in its name; unknown keys and bad values are one clear error naming
the file, the table and the key.  With no file, the defaults are the paper's kf = 500 case."""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, fields, replace
from pathlib import Path

from firmware_model import Channel, ConfigError, FirmwareConfig, Gains, Limits
from hal.drivers import PROFILES, DriverSetup, DriverSetupError, Mounting, codec_for
from hal.drivers.odrive_config import ODriveConfig, ODriveConfigError
from hal.ports import ChannelSource
from sim_plant import BeamParams, ParameterError
from sim_plant.rig import AccelConfig, DriverConfig, GaugeConfig


class RigFileError(ValueError):
    """The rig file is unreadable or invalid; one line naming where."""


@dataclass(frozen=True)
class ModelConfig:
    kind: str = "amm"
    modes: int = 4
    elements: int = 8


@dataclass(frozen=True)
class RunConfig:
    rate_hz: float = 1000.0
    duration_s: float = 10.0
    mode: str = "lockstep"  # or "realtime"


@dataclass(frozen=True)
class BusConfig:
    interface: str = "virtual"
    channel: str = "flexrig"
    bitrate: int = 1_000_000


@dataclass(frozen=True)
class Rig:
    plant: BeamParams = BeamParams()
    model: ModelConfig = ModelConfig()
    run: RunConfig = RunConfig()
    firmware: FirmwareConfig = FirmwareConfig()
    driver: DriverConfig = DriverConfig()
    mounting: Mounting = Mounting()
    strain_gauges: tuple[GaugeConfig, ...] = (GaugeConfig(),)
    accelerometer: AccelConfig = AccelConfig()
    bus: BusConfig = BusConfig()
    source: str = "<defaults>"

    def driver_setup(self) -> DriverSetup:
        d = self.driver
        drive = d.odrive_config if d.odrive_config is not None or d.profile != "odrive" else ODriveConfig(d.firmware)
        return DriverSetup(d.profile, d.node_id, self.mounting, d.firmware, drive, d.velocity_limit_turns_s, d.torque_tolerance_nm,
                           d.torque_tolerance_s, 1.0 / self.run.rate_hz, self.bus.bitrate)

    def codec(self):
        """A node's codec for this rig: flexrig.dbc plus the driver profile's DBC at its IDs."""
        return codec_for(self.driver_setup())

    def channel_sources(self) -> list[ChannelSource]:
        """Map each firmware channel to the device that measures it (the rig's wiring)."""
        out = []
        L = self.plant.length_m
        for i, ch in enumerate(self.firmware.gains.channels):
            if ch.kind == "strain":
                idx = [j for j, g in enumerate(self.strain_gauges) if abs(g.location_m - ch.location_m) < 1e-9]
                if not idx:
                    raise RigFileError(f"{self.source}: firmware channel {i} reads strain at {ch.location_m} m but no strain gauge is fitted there")
                g = self.strain_gauges[idx[0]]
                out.append(ChannelSource("StrainSample", f"Strain{idx[0]}", 1e-6 / g.neutral_axis_m, "AmpStatus"))
            elif ch.kind == "acceleration":
                if abs(ch.location_m - L) > 1e-9:
                    raise RigFileError(f"{self.source}: firmware channel {i}: the accelerometer is at the tip ({L} m), not at {ch.location_m} m")
                out.append(ChannelSource("TipAccel", "TipAcceleration", 1.0, "AccelStatus"))
            else:
                raise RigFileError(f"{self.source}: firmware channel {i}: no device on the rig measures {ch.kind!r} (use --direct)")
        return out


def _table(cls, data, where: str):
    if not isinstance(data, dict):
        raise RigFileError(f"{where} must be a table")
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise RigFileError(f"{where}: unknown key(s) {', '.join(unknown)} (known: {', '.join(sorted(known))})")
    for f in fields(cls):
        if f.name in data and f.type in ("float", "int") and (isinstance(data[f.name], bool) or not isinstance(data[f.name], (int, float))):
            raise RigFileError(f"{where}.{f.name} must be a number, got {data[f.name]!r}")
    try:
        obj = cls(**data)
    except (ConfigError, ParameterError, TypeError) as e:
        raise RigFileError(f"{where}: {e}") from None
    return obj


def _check_positive(where: str, obj, names) -> None:
    for n in names:
        v = getattr(obj, n)
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise RigFileError(f"{where}.{n} must be a finite number > 0, got {v!r}")


FIRMWARE_KEYS = {"kp_nm_per_rad", "kv_nms_per_rad", "theta_f_rad", "torque_limit_nm", "theta_min_rad", "theta_max_rad",
                 "theta_margin_rad", "max_hub_velocity_rad_s", "accumulation", "max_input_age_s", "overrun_fault_count", "channels",
                 "zero_window_s", "zero_max_velocity_rad_s", "drift_window_s"}


def _firmware(data: dict, rate_hz: float, where: str, limit_required: bool = False) -> FirmwareConfig:
    if not isinstance(data, dict):
        raise RigFileError(f"{where} must be a table")
    unknown = sorted(set(data) - FIRMWARE_KEYS)
    if unknown:
        raise RigFileError(f"{where}: unknown key(s) {', '.join(unknown)} (known: {', '.join(sorted(FIRMWARE_KEYS))})")
    d = FirmwareConfig()
    chans = data.get("channels")
    try:
        channels = d.gains.channels if chans is None else tuple(_table(Channel, c, f"{where}.channels[{i}]") for i, c in enumerate(chans))
        gains = Gains(data.get("kp_nm_per_rad", d.gains.kp_nm_per_rad), data.get("kv_nms_per_rad", d.gains.kv_nms_per_rad), channels)
        # a vendor driver moves real hardware: no default torque limit (unset, the firmware refuses to arm)
        default_limit = None if limit_required else d.limits.torque_limit_nm
        limits = Limits(data.get("torque_limit_nm", default_limit), data.get("theta_min_rad", d.limits.theta_min_rad),
                        data.get("theta_max_rad", d.limits.theta_max_rad), data.get("theta_margin_rad", d.limits.theta_margin_rad),
                        data.get("max_hub_velocity_rad_s", d.limits.max_hub_velocity_rad_s))
        return FirmwareConfig(rate_hz=rate_hz, gains=gains, limits=limits, theta_f_rad=data.get("theta_f_rad", d.theta_f_rad),
                              accumulation=data.get("accumulation", d.accumulation),
                              max_input_age_s=data.get("max_input_age_s", d.max_input_age_s),
                              overrun_fault_count=data.get("overrun_fault_count", d.overrun_fault_count),
                              zero_window_s=data.get("zero_window_s", d.zero_window_s),
                              zero_max_velocity_rad_s=data.get("zero_max_velocity_rad_s", d.zero_max_velocity_rad_s),
                              drift_window_s=data.get("drift_window_s", d.drift_window_s))
    except (ConfigError, TypeError) as e:
        raise RigFileError(f"{where}: {e}") from None


# [driver] keys that belong to one kind of driver: the rig's own simulated driver, or an ODrive
# (whose own watchdog and torque limit are the drive's configuration, [driver.odrive_config])
FLEXRIG_ONLY = {"torque_limit_nm": "the drive's current limit comes from Set_Limits (the firmware's torque_limit_nm)",
                "watchdog_s": "set axis0.config.enable_watchdog and axis0.config.watchdog_timeout in [driver.odrive_config]"}
ODRIVE_ONLY = ("firmware", "velocity_limit_turns_s", "torque_tolerance_nm", "torque_tolerance_s", "odrive_config")


def _driver(data, where: str) -> DriverConfig:
    if not isinstance(data, dict):
        raise RigFileError(f"{where} must be a table")
    profile = data.get("profile", DriverConfig.profile)
    if profile == "odrive":
        for key, instead in FLEXRIG_ONLY.items():
            if key in data:
                raise RigFileError(f"{where}.{key} does not apply to an ODrive: {instead}")
    else:
        for key in ODRIVE_ONLY:
            if key in data:
                raise RigFileError(f"{where}.{key} applies to the odrive driver only (profile is {profile!r})")
    data = dict(data)
    table = data.pop("odrive_config", None)
    for key in ("velocity_limit_turns_s", "torque_tolerance_nm", "torque_tolerance_s"):
        v = data.get(key)
        if key in data and (isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0)):
            raise RigFileError(f"{where}.{key} must be a finite number > 0, got {v!r}")
    driver = _table(DriverConfig, data, where)
    if profile == "odrive":
        try:
            drive = ODriveConfig.from_mapping(driver.firmware, {} if table is None else table)
        except ODriveConfigError as e:
            raise RigFileError(f"{where.removesuffix('[driver]')}[driver.odrive_config]: {e}") from None
        driver = replace(driver, odrive_config=drive)
    return driver


TOP = {"plant", "model", "run", "firmware", "driver", "mounting", "strain_gauges", "accelerometer", "bus"}


def load_rig(path: str | Path | None, driver: dict | None = None, deploy: bool = False) -> Rig:
    """The rig file (None: the defaults), with `driver` overriding keys of its [driver] table.

    deploy: the firmware will drive hardware through a vendor driver, so the torque limit has no
    default there (unset, the firmware refuses to arm); a simulation keeps the 10 N m default."""
    if path is None:
        data, source = {}, "<defaults>"
    else:
        p = Path(path)
        try:
            data = tomllib.loads(p.read_text())
        except OSError as e:
            raise RigFileError(f"cannot read rig file {p}: {e.strerror}") from None
        except tomllib.TOMLDecodeError as e:
            raise RigFileError(f"rig file {p} is not valid TOML: {e}") from None
        source = str(p)
    if driver:
        if not isinstance(data.get("driver", {}), dict):
            raise RigFileError(f"{source} [driver] must be a table")
        data = {**data, "driver": {**data.get("driver", {}), **driver}}
    return rig_from_dict(data, source, deploy)


def rig_from_dict(data: dict, source: str = "<dict>", deploy: bool = False) -> Rig:
    unknown = sorted(set(data) - TOP)
    if unknown:
        raise RigFileError(f"{source}: unknown table(s) {', '.join(unknown)} (known: {', '.join(sorted(TOP))})")
    try:
        plant = BeamParams.from_mapping(data.get("plant", {}))
    except (ParameterError, TypeError) as e:
        raise RigFileError(f"{source} [plant]: {e}") from None
    run = _table(RunConfig, data.get("run", {}), f"{source} [run]")
    gauges = data.get("strain_gauges")
    driver = _driver(data.get("driver", {}), f"{source} [driver]")
    mounting = data.get("mounting", {})
    if not isinstance(mounting, dict):
        raise RigFileError(f"{source} [mounting] must be a table")
    try:
        mounting = _table(Mounting, mounting, f"{source} [mounting]")
    except DriverSetupError as e:
        raise RigFileError(f"{source} [mounting]: {e}") from None
    rig = Rig(
        plant=plant,
        model=_table(ModelConfig, data.get("model", {}), f"{source} [model]"),
        run=run,
        firmware=_firmware(data.get("firmware", {}), run.rate_hz, f"{source} [firmware]", limit_required=deploy and driver.profile != "flexrig"),
        driver=driver,
        mounting=mounting,
        strain_gauges=Rig.strain_gauges if gauges is None else tuple(_table(GaugeConfig, g, f"{source} [[strain_gauges]][{i}]") for i, g in enumerate(gauges)),
        accelerometer=_table(AccelConfig, data.get("accelerometer", {}), f"{source} [accelerometer]"),
        bus=_table(BusConfig, data.get("bus", {}), f"{source} [bus]"),
        source=source,
    )
    return validate(rig)


def validate(rig: Rig) -> Rig:
    s = rig.source
    if rig.model.kind not in ("amm", "fem"):
        raise RigFileError(f"{s} [model].kind must be 'amm' or 'fem', got {rig.model.kind!r}")
    for n in ("modes", "elements"):
        v = getattr(rig.model, n)
        if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= 400:
            raise RigFileError(f"{s} [model].{n} must be an integer in [1, 400], got {v!r}")
    _check_positive(f"{s} [run]", rig.run, ["rate_hz", "duration_s"])
    if rig.run.mode not in ("lockstep", "realtime"):
        raise RigFileError(f"{s} [run].mode must be 'lockstep' or 'realtime', got {rig.run.mode!r}")
    _check_positive(f"{s} [driver]", rig.driver, ["torque_limit_nm"])
    d = rig.driver
    if d.firmware not in ("0.5", "0.6"):
        raise RigFileError(f"{s} [driver].firmware must be \"0.5\" or \"0.6\" (the ODrive's firmware version), got {d.firmware!r}")
    if isinstance(d.watchdog_s, bool) or not isinstance(d.watchdog_s, (int, float)) or not (math.isfinite(d.watchdog_s) and d.watchdog_s >= 0):
        raise RigFileError(f"{s} [driver].watchdog_s must be a finite number >= 0 s, got {d.watchdog_s!r}")
    if d.profile not in PROFILES:
        raise RigFileError(f"{s} [driver].profile must be one of {', '.join(PROFILES)}, got {d.profile!r}")
    if d.profile == "flexrig" and d.watchdog_s == 0:
        raise RigFileError(f"{s} [driver].watchdog_s must be > 0 for the flexrig driver (its watchdog cannot be disabled)")
    try:
        codec = rig.codec()  # the profile's own checks: its IDs beside flexrig's, its mounting
        PROFILES[d.profile].check_setup(rig.driver_setup())  # the values it needs to arm
    except DriverSetupError as e:
        raise RigFileError(f"{s} [driver]: {e}") from None
    check_signal_ranges(rig, codec)
    if len(rig.strain_gauges) > 2:
        raise RigFileError(f"{s}: the strain amplifier has 2 inputs (StrainSample.Strain0/1), {len(rig.strain_gauges)} gauges given")
    for i, g in enumerate(rig.strain_gauges):
        w = f"{s} [[strain_gauges]][{i}]"
        _check_positive(w, g, ["neutral_axis_m", "adc_step_ustrain"])
        if not 0 <= g.location_m < rig.plant.length_m:
            raise RigFileError(f"{w}.location_m must be in [0, L = {rig.plant.length_m}) m, got {g.location_m!r}")
        if g.noise_ustrain < 0 or not isinstance(g.latency_samples, int) or g.latency_samples < 0:
            raise RigFileError(f"{w}: noise_ustrain and latency_samples must be >= 0 (latency an integer)")
    a = rig.accelerometer
    _check_positive(f"{s} [accelerometer]", a, ["range_m_s2"])
    if a.noise_m_s2 < 0 or not isinstance(a.latency_samples, int) or a.latency_samples < 0:
        raise RigFileError(f"{s} [accelerometer]: noise_m_s2 and latency_samples must be >= 0 (latency an integer)")
    rig.channel_sources()  # the wiring must exist
    return rig


def check_signal_ranges(rig: Rig, codec) -> None:
    """Every value the firmware may send or report must fit its signal (encode refuses what does
    not): the torque limit the driver's torque signal and TorqueFw, the joint's plausible angles
    HubAngleFw, and, with the flexrig driver, its angle and velocity MotorFeedback's."""
    fw, s = rig.firmware, rig.source
    lim = fw.limits.torque_limit_nm
    drv = PROFILES[rig.driver.profile]
    fits = []
    if lim is not None:
        carried = abs(rig.mounting.motor_torque_nm(lim)) if drv.motor_side else lim
        if drv.torque_signal is not None:
            fits.append(("torque_limit_nm", carried, drv.torque_signal))
        fits.append(("torque_limit_nm", lim, ("FwTelemetry", "TorqueFw")))
    lo, hi = fw.limits.plausible_theta_rad
    fits += [("theta_min_rad - theta_margin_rad", lo, ("FwStatus", "HubAngleFw")), ("theta_max_rad + theta_margin_rad", hi, ("FwStatus", "HubAngleFw"))]
    if drv.joint_message == "MotorFeedback":
        fits += [("theta_min_rad - theta_margin_rad", lo, ("MotorFeedback", "EncoderAngle")),
                 ("theta_max_rad + theta_margin_rad", hi, ("MotorFeedback", "EncoderAngle")),
                 ("max_hub_velocity_rad_s", fw.limits.max_hub_velocity_rad_s, ("MotorFeedback", "HubVelocity"))]
    for key, v, (msg, sig) in fits:
        a, b = codec.signal_range(msg, sig)
        if not (a <= v <= b and a <= -v <= b):
            raise RigFileError(f"{s} [firmware]: {key} = {v:g} does not fit {msg}.{sig}, whose range is [{a:g}, {b:g}]")


def with_overrides(rig: Rig, **fw) -> Rig:
    """The rig with firmware fields replaced (used by command-line options)."""
    return replace(rig, firmware=replace(rig.firmware, **fw))
