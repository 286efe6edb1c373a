"""The rig file (TOML): plant, sensors, driver, firmware gains, loop and bus, in one place.

Every key carries its unit in its name; unknown keys and bad values are one clear error naming
the file, the table and the key.  With no file, the defaults are the paper's kf = 500 case."""
from __future__ import annotations

import tomllib
from dataclasses import dataclass, fields, replace
from pathlib import Path

from firmware_model import Channel, ConfigError, FirmwareConfig, Gains, Limits
from firmware_model.errors import ConfigurationError
from hal.drivers import PROFILES, DriverSetup, DriverSetupError, Mounting, codec_for
from hal.drivers.cia402 import Cia402Config, Cia402ConfigError
from hal.drivers.odrive_config import ODriveConfig, ODriveConfigError
from hal.samples import ChannelSource
from rig import AccelConfig, DriverConfig, GaugeConfig
from sim_plant import BeamParams, ModelConfig, ParameterError
from sim_plant.hub import HubConfig
from sim_plant.params import check_count, check_positive

MAX_RIG_FILE_BYTES = 1 << 20  # a rig file is a few kB; this bounds what a wrong path (/dev/zero) can cost
RUN_MODES = ("lockstep", "realtime")
MAX_TICKS = 604_800_000  # a week at 1 kHz: runs keep bounded memory, so this only turns a typo (duration_s = 1e9) into an error


class RigFileError(ConfigurationError):
    """The rig file is unreadable or invalid; one line naming where."""


@dataclass(frozen=True)
class RunConfig:
    rate_hz: float = 1000.0
    duration_s: float = 10.0
    mode: str = "lockstep"  # or "realtime"

    def __post_init__(self) -> None:
        check_positive("rate_hz", self.rate_hz, "Hz")
        check_positive("duration_s", self.duration_s, "s")
        if self.mode not in RUN_MODES:
            raise ParameterError(f"run mode must be one of {', '.join(RUN_MODES)}, got {self.mode!r}")
        if self.ticks < 1:
            raise ParameterError(f"duration_s {self.duration_s:g} s at rate_hz {self.rate_hz:g} Hz is {self.ticks} ticks: a run needs at least one "
                                 f"(duration_s >= 1/rate_hz = {1 / self.rate_hz:g} s)")
        if self.ticks > MAX_TICKS:
            raise ParameterError(f"duration_s {self.duration_s:g} s at rate_hz {self.rate_hz:g} Hz is {self.ticks:.3g} ticks: a run is at most "
                                 f"{MAX_TICKS} (a week at 1 kHz)")

    @property
    def ticks(self) -> int:
        return int(round(self.duration_s * self.rate_hz))


@dataclass(frozen=True)
class BusConfig:
    interface: str = "virtual"
    channel: str = "flexrig"
    bitrate: int = 1_000_000

    def __post_init__(self) -> None:
        for name in ("interface", "channel"):
            if not isinstance(getattr(self, name), str) or not getattr(self, name):
                raise ParameterError(f"bus {name} must be a non-empty string, got {getattr(self, name)!r}")
        check_count("bitrate", self.bitrate, 1, unit="bit/s")


def _floats(name: str, v, allow_empty: bool = True) -> tuple[float, ...]:
    if not isinstance(v, (list, tuple)) or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
        raise ParameterError(f"{name} must be an array of numbers, got {v!r}")
    for x in v:
        check_positive(name, x, "", allow_zero=True)
    return tuple(float(x) for x in v)


@dataclass(frozen=True)
class IdentificationInfo:
    """What `flexrig identify` found besides the fitted values themselves ([plant], the gauges'
    neutral_axis_m): each value's uncertainty (three standard deviations; 0: not identified, as
    the paper's values are given) and the modes measured in the release experiment.  `flexrig
    tune` checks its gains across these ranges; a simulation ignores them."""

    log: str = ""
    flexural_rigidity_nm2_uncertainty: float = 0.0
    linear_density_kg_per_m_uncertainty: float = 0.0
    tip_mass_kg_uncertainty: float = 0.0
    hub_inertia_kgm2_uncertainty: float = 0.0
    damping_ratio_uncertainty: float = 0.0
    viscous_friction_nms_per_rad_uncertainty: float = 0.0  # the hub's ([hub]), when fitted
    coulomb_friction_nm_uncertainty: float = 0.0  # the hub's ([hub]), when fitted
    neutral_axis_m_uncertainty: tuple[float, ...] = ()  # per strain gauge
    mode_frequencies_hz: tuple[float, ...] = ()
    mode_frequency_uncertainties_hz: tuple[float, ...] = ()
    mode_damping_ratios: tuple[float, ...] = ()
    mode_damping_uncertainties: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if not isinstance(self.log, str):
            raise ParameterError(f"log must be a string (the log identified from), got {self.log!r}")
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "log":
                continue
            if f.type.startswith("tuple"):
                object.__setattr__(self, f.name, _floats(f.name, v))
            else:
                check_positive(f.name, v, "(the value's unit)", allow_zero=True)
        n = len(self.mode_frequencies_hz)
        for name in ("mode_frequency_uncertainties_hz", "mode_damping_ratios", "mode_damping_uncertainties"):
            if len(getattr(self, name)) not in (0, n):
                raise ParameterError(f"{name} must have one value per mode ({n}), got {len(getattr(self, name))}")

    def plant_uncertainty(self, key: str) -> float:
        """The uncertainty of a [plant] key (0: none stated)."""
        return getattr(self, f"{key}_uncertainty", 0.0)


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
    hub: HubConfig = HubConfig()  # the hub motor's friction, current loop, cogging, backlash (sim): all off, the paper's ideal hub
    source: str = "<defaults>"
    identification: IdentificationInfo = IdentificationInfo()

    def __post_init__(self) -> None:
        # The loop rate has one home, [run].rate_hz: the firmware runs at it (FirmwareConfig carries
        # the rate it is built for, so it is derived here, never set twice by hand).
        if self.firmware.rate_hz != self.run.rate_hz:
            try:
                object.__setattr__(self, "firmware", replace(self.firmware, rate_hz=self.run.rate_hz))
            except ConfigError as e:
                raise RigFileError(f"{self.source} [run]: {e}") from None

    @property
    def profile(self):
        """The driver profile's class (hal.drivers.PROFILES: one look-up, here)."""
        return PROFILES[self.driver.profile]

    def driver_setup(self) -> DriverSetup:
        d = self.driver
        drive = d.odrive_config if d.odrive_config is not None or d.profile != "odrive" else ODriveConfig(d.firmware)
        if d.profile == "cia402":
            drive = d.cia402_config or Cia402Config()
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
    """A config dataclass from a TOML table: unknown keys refused by name, every value checked by
    the class itself (its __post_init__), the error prefixed with where it is in the file."""
    if not isinstance(data, dict):
        raise RigFileError(f"{where} must be a table, got {_toml_type(data)}")
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise RigFileError(f"{where}: unknown key(s) {', '.join(unknown)} (known: {', '.join(sorted(known))})")
    try:
        return cls(**data)
    except (ConfigError, ParameterError, DriverSetupError, TypeError) as e:
        raise RigFileError(f"{where}: {e}") from None


def _table_array(cls, data, where: str) -> tuple:
    """An array of tables ([[name]]), each a config dataclass."""
    if not isinstance(data, list):
        raise RigFileError(f"{where} must be an array of tables ([[...]] sections), got {_toml_type(data)}")
    return tuple(_table(cls, d, f"{where}[{i}]") for i, d in enumerate(data))


def _toml_type(v) -> str:
    kind = {dict: "a table", list: "an array", str: "a string", bool: "a boolean", int: "an integer", float: "a number"}.get(type(v), type(v).__name__)
    return f"{kind} ({v!r})" if not isinstance(v, (dict, list)) else kind


# [firmware] is flat: the gains' and the limits' keys beside the firmware's own (every field of
# FirmwareConfig and Limits with its unit in its name, but the ones the rig derives: the loop rate
# is [run]'s, the encoder step the driver profile's).
GAIN_KEYS = ("kp_nm_per_rad", "kv_nms_per_rad", "channels")
LIMIT_KEYS = tuple(f.name for f in fields(Limits) if f.name != "encoder_step_rad")
CONFIG_KEYS = tuple(f.name for f in fields(FirmwareConfig) if f.name not in ("rate_hz", "gains", "limits"))
FIRMWARE_KEYS = set(GAIN_KEYS + LIMIT_KEYS + CONFIG_KEYS)


def _firmware(data: dict, rate_hz: float, where: str, limit_required: bool = False) -> FirmwareConfig:
    if not isinstance(data, dict):
        raise RigFileError(f"{where} must be a table, got {_toml_type(data)}")
    unknown = sorted(set(data) - FIRMWARE_KEYS)
    if unknown:
        raise RigFileError(f"{where}: unknown key(s) {', '.join(unknown)} (known: {', '.join(sorted(FIRMWARE_KEYS))})")
    d = FirmwareConfig()
    chans = data.get("channels")
    try:
        channels = d.gains.channels if chans is None else _table_array(Channel, chans, f"{where}.channels")
        gains = Gains(data.get("kp_nm_per_rad", d.gains.kp_nm_per_rad), data.get("kv_nms_per_rad", d.gains.kv_nms_per_rad), channels)
        limits = {k: data[k] for k in LIMIT_KEYS if k in data}
        if limit_required and "torque_limit_nm" not in limits:
            limits["torque_limit_nm"] = None  # a vendor driver moves real hardware: no default torque limit (the firmware refuses to arm)
        return FirmwareConfig(rate_hz=rate_hz, gains=gains, limits=Limits(**limits), **{k: data[k] for k in CONFIG_KEYS if k in data})
    except (ConfigError, TypeError) as e:
        raise RigFileError(f"{where}: {e}") from None


# [driver] keys that belong to one kind of driver: the rig's own simulated driver, or an ODrive
# (whose own watchdog and torque limit are the drive's configuration, [driver.odrive_config])
FLEXRIG_ONLY = {"drive_torque_limit_nm": "the drive's current limit comes from Set_Limits (the firmware's torque_limit_nm)",
                "watchdog_s": "set axis0.config.enable_watchdog and axis0.config.watchdog_timeout in [driver.odrive_config]"}
ODRIVE_ONLY = ("firmware", "velocity_limit_turns_s", "torque_tolerance_nm", "torque_tolerance_s", "odrive_config")
CIA402_ONLY = ("eds_file", "heartbeat_ms")  # a CiA 402 drive's EDS/DCF (relative to the rig file) and producer heartbeat time


def _cia402(data: dict, where: str, profile: str, base: Path) -> Cia402Config | None:
    """[driver]'s CiA 402 keys (popped from data) as a Cia402Config; refused for other profiles."""
    given = {k: data.pop(k) for k in CIA402_ONLY if k in data}
    if profile != "cia402":
        if given:
            raise RigFileError(f"{where}.{next(iter(given))} applies to the cia402 driver only (profile is {profile!r})")
        return None
    for key, instead in FLEXRIG_ONLY.items():
        if key in data:
            raise RigFileError(f"{where}.{key} does not apply to a CiA 402 drive: its limits are its own objects (max torque 0x6072 is "
                               "written from the firmware's torque_limit_nm; its RPDO timeout is 0x1400:5)")
    eds = given.get("eds_file")
    if eds is not None and not isinstance(eds, str):
        raise RigFileError(f"{where}.eds_file must be a path to an EDS or DCF file, got {eds!r}")
    try:
        cfg = Cia402Config(**({"eds_path": str(base / eds)} if eds else {}), **({"heartbeat_ms": given["heartbeat_ms"]} if "heartbeat_ms" in given else {}))
    except Cia402ConfigError as e:
        raise RigFileError(f"{where}: {e}") from None
    return cfg


def _driver(data, where: str, base: Path = Path(".")) -> DriverConfig:
    if not isinstance(data, dict):
        raise RigFileError(f"{where} must be a table, got {_toml_type(data)}")
    profile = data.get("profile", DriverConfig.profile)
    data = dict(data)
    cia402 = _cia402(data, where, profile, base)
    if profile == "odrive":
        for key, instead in FLEXRIG_ONLY.items():
            if key in data:
                raise RigFileError(f"{where}.{key} does not apply to an ODrive: {instead}")
    else:
        for key in ODRIVE_ONLY:
            if key in data:
                raise RigFileError(f"{where}.{key} applies to the odrive driver only (profile is {profile!r})")
    if profile == "flexrig" and "node_id" in data:
        raise RigFileError(f"{where}.node_id (--node-id) applies to vendor drivers: the flexrig driver's IDs are flexrig.dbc's")
    data = dict(data)
    table = data.pop("odrive_config", None)
    driver = _table(DriverConfig, data, where)
    if profile == "odrive":
        try:
            drive = ODriveConfig.from_mapping(driver.firmware, {} if table is None else table)
        except ODriveConfigError as e:
            raise RigFileError(f"{where.removesuffix('[driver]')}[driver.odrive_config]: {e}") from None
        driver = replace(driver, odrive_config=drive)
    if cia402 is not None:
        driver = replace(driver, cia402_config=cia402)
    return driver


TOP = {"plant", "model", "run", "firmware", "driver", "mounting", "strain_gauges", "accelerometer", "bus", "hub", "identification"}


def load_rig(path: str | Path | None, driver: dict | None = None, deploy: bool = False) -> Rig:
    """The rig file (None: the defaults), with `driver` overriding keys of its [driver] table.

    deploy: the firmware will drive hardware through a vendor driver, so the torque limit has no
    default there (unset, the firmware refuses to arm); a simulation keeps the 10 N m default."""
    if path is None:
        data, source = {}, "<defaults>"
    else:
        data, source = read_rig_file(Path(path)), str(path)
    if driver:
        if not isinstance(data.get("driver", {}), dict):
            raise RigFileError(f"{source} [driver] must be a table, got {_toml_type(data['driver'])}")
        data = {**data, "driver": {**data.get("driver", {}), **driver}}
    return rig_from_dict(data, source, deploy)


def read_rig_file(p: Path) -> dict:
    """The file's TOML as a dict; every way it can be unreadable is one line naming the file."""
    try:
        if p.exists() and not p.is_dir() and not p.is_file():  # (a FIFO would block, /dev/zero never end)
            raise RigFileError(f"cannot read rig file {p}: not a regular file")
        with open(p, "rb") as fh:
            raw = fh.read(MAX_RIG_FILE_BYTES + 1)
    except OSError as e:
        raise RigFileError(f"cannot read rig file {p}: {e.strerror}") from None
    if len(raw) > MAX_RIG_FILE_BYTES:
        raise RigFileError(f"rig file {p} is larger than {MAX_RIG_FILE_BYTES >> 20} MB: not a rig file")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise RigFileError(f"rig file {p} is not UTF-8 text (TOML must be): byte {raw[e.start]:#04x} at offset {e.start}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise RigFileError(f"rig file {p} is not valid TOML: {e}") from None
    except RecursionError:
        raise RigFileError(f"rig file {p} is not a rig file: its arrays or tables nest too deeply") from None
    _check_integers(data, f"rig file {p}")
    return data


def _check_integers(v, where: str, key: str = "") -> None:
    """TOML integers are 64-bit; Python's parser takes any size, which no float can hold."""
    if isinstance(v, dict):
        for k, x in v.items():
            _check_integers(x, where, f"{key}.{k}" if key else k)
    elif isinstance(v, list):
        for i, x in enumerate(v):
            _check_integers(x, where, f"{key}[{i}]")
    elif isinstance(v, int) and not -(1 << 63) <= v < (1 << 63):
        raise RigFileError(f"{where} is not valid TOML: {key} is an integer outside the 64-bit range")


def rig_from_dict(data: dict, source: str = "<dict>", deploy: bool = False) -> Rig:
    unknown = sorted(set(data) - TOP)
    if unknown:
        raise RigFileError(f"{source}: unknown table(s) {', '.join(unknown)} (known: {', '.join(sorted(TOP))})")
    plant = _table(BeamParams, data.get("plant", {}), f"{source} [plant]")
    run = _table(RunConfig, data.get("run", {}), f"{source} [run]")
    gauges = data.get("strain_gauges")
    base = Path(source).parent if Path(source).is_file() else Path(".")  # a rig file's eds_file is relative to it
    driver = _driver(data.get("driver", {}), f"{source} [driver]", base)
    mounting = _table(Mounting, data.get("mounting", {}), f"{source} [mounting]")
    rig = Rig(
        plant=plant,
        model=_table(ModelConfig, data.get("model", {}), f"{source} [model]"),
        run=run,
        firmware=_firmware(data.get("firmware", {}), run.rate_hz, f"{source} [firmware]", limit_required=deploy and driver.profile != "flexrig"),  # (at [run].rate_hz)
        driver=driver,
        mounting=mounting,
        strain_gauges=Rig.strain_gauges if gauges is None else _table_array(GaugeConfig, gauges, f"{source} [[strain_gauges]]"),
        accelerometer=_table(AccelConfig, data.get("accelerometer", {}), f"{source} [accelerometer]"),
        bus=_table(BusConfig, data.get("bus", {}), f"{source} [bus]"),
        hub=_table(HubConfig, data.get("hub", {}), f"{source} [hub]"),
        source=source,
        identification=_table(IdentificationInfo, data.get("identification", {}), f"{source} [identification]"),
    )
    return validate(rig)


def validate(rig: Rig) -> Rig:
    """What no single table can check: the devices against the beam, the DBC and each other.
    (Each table's own values are checked by its dataclass.)"""
    s = rig.source
    try:
        codec = rig.codec()  # the profile's own checks: its IDs beside flexrig's, its mounting
        rig.profile.check_setup(rig.driver_setup())  # the values it needs to arm
    except DriverSetupError as e:
        raise RigFileError(f"{s} [driver]: {e}") from None
    check_signal_ranges(rig, codec)
    inputs = [sig.name for sig in codec.spec("StrainSample").message.signals if sig.name.startswith("Strain")]
    if len(rig.strain_gauges) > len(inputs):
        raise RigFileError(f"{s}: the strain amplifier has {len(inputs)} inputs (StrainSample.{'/'.join(inputs)}), {len(rig.strain_gauges)} gauges given")
    for i, g in enumerate(rig.strain_gauges):
        if not g.location_m < rig.plant.length_m:
            raise RigFileError(f"{s} [[strain_gauges]][{i}].location_m must be in [0, L = {rig.plant.length_m}) m, got {g.location_m!r}")
    gains = codec.numbered("Kf")
    if len(rig.firmware.gains.channels) > len(gains):
        raise RigFileError(f"{s} [firmware]: the CAN rig carries at most {len(gains)} channel gains "
                           f"({', '.join('.'.join(g) for g in gains)}), {len(rig.firmware.gains.channels)} channels given")
    rig.channel_sources()  # the wiring must exist
    nu = len(rig.identification.neutral_axis_m_uncertainty)
    if nu not in (0, len(rig.strain_gauges)):
        raise RigFileError(f"{s} [identification]: neutral_axis_m_uncertainty has {nu} values for {len(rig.strain_gauges)} strain gauges")
    check_uncertainties(rig)
    check_hub(rig)
    check_run_length(rig)
    return rig


def check_uncertainties(rig: Rig) -> None:
    """Each stated uncertainty leaves its value's lower corner a plant (tune runs the box's corners):
    smaller than a value that must stay positive, at most one that may be zero."""
    idf, s = rig.identification, rig.source
    pairs = [(f"[plant] {k}", getattr(rig.plant, k), idf.plant_uncertainty(k), k == "damping_ratio")
             for k in ("flexural_rigidity_nm2", "linear_density_kg_per_m", "tip_mass_kg", "hub_inertia_kgm2", "damping_ratio")]
    pairs.append(("[hub] viscous_friction_nms_per_rad", rig.hub.viscous_friction_nms_per_rad, idf.viscous_friction_nms_per_rad_uncertainty, True))
    pairs.append(("[hub] coulomb_friction_nm", rig.hub.coulomb_friction_nm, idf.coulomb_friction_nm_uncertainty, True))
    pairs += [(f"[[strain_gauges]][{i}] neutral_axis_m", g.neutral_axis_m, u, False)
              for i, (g, u) in enumerate(zip(rig.strain_gauges, idf.neutral_axis_m_uncertainty))]
    for what, v, u, zero_ok in pairs:
        if u and not (u <= v if zero_ok else u < v):
            raise RigFileError(f"{s} [identification]: the uncertainty {u!r} of {what} = {v!r} must be {'at most' if zero_ok else 'smaller than'} "
                               "the value (the lower corner of the box tune runs must be a plant)")


def check_hub(rig: Rig) -> None:
    """The hub's gear is the mounting's when a vendor drive turns the motor through it."""
    h = rig.hub
    if not h.ideal and rig.profile.motor_side and h.gear_ratio != rig.mounting.gear_ratio:
        raise RigFileError(f"{rig.source} [hub].gear_ratio = {h.gear_ratio:g} differs from [mounting].gear_ratio = "
                           f"{rig.mounting.gear_ratio:g}: one gear turns the motor")


def check_run_length(rig: Rig) -> Rig:
    """A simulation runs the tare window before its duration: both together fit MAX_TICKS."""
    total = rig.run.ticks + rig.firmware.zero_ticks
    if total > MAX_TICKS:
        raise RigFileError(f"{rig.source}: zero_window_s {rig.firmware.zero_window_s:g} s and duration_s {rig.run.duration_s:g} s at "
                           f"rate_hz {rig.run.rate_hz:g} Hz are {total:.3g} ticks: a run is at most {MAX_TICKS} (a week at 1 kHz)")
    return rig



def check_signal_ranges(rig: Rig, codec) -> None:
    """Every value the firmware may send or report must fit its signal (encode refuses what does
    not): the torque limit the driver's torque signal and TorqueFw, the joint's plausible angles
    HubAngleFw, and, with the flexrig driver, its angle and velocity MotorFeedback's."""
    fw, s = rig.firmware, rig.source
    lim = fw.limits.torque_limit_nm
    drv = rig.profile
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
    carried_by = drv.torque_range_nm(rig.driver_setup()) if lim is not None and drv.torque_signal is None else None
    if carried_by is not None:  # a torque that is not a DBC signal (a CiA 402 drive's target torque)
        a, b, what = carried_by
        v = abs(rig.mounting.motor_torque_nm(lim))
        if not (a <= -v and v <= b):
            raise RigFileError(f"{s} [firmware]: torque_limit_nm = {lim:g} ({v:g} N m at the motor) does not fit {what}, "
                               f"whose range is [{a:g}, {b:g}] N m")

