"""Firmware configuration: frozen dataclasses whose fields carry their units, validated on
construction.  A bad value raises ConfigError with one sentence naming the field."""
from __future__ import annotations

import math
from dataclasses import dataclass

from .errors import ConfigurationError

# The measurement kinds of Lemma 1.  f must vanish when the arm is static and undeformed.
CHANNEL_KINDS = ("strain", "acceleration", "deflection", "rotation", "shear")
ACCUMULATIONS = ("increment", "rectangular")


class ConfigError(ConfigurationError):
    """A configuration value is invalid; the message names it."""


def _finite(name: str, value, unit: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{name} must be a finite number in {unit}, got {value!r}")
    return float(value)


def _positive(name: str, value, unit: str) -> None:
    if _finite(name, value, unit) <= 0:
        raise ConfigError(f"{name} must be > 0 {unit}, got {value!r}")


def _at_least(name: str, value, unit: str, lo: float = 0.0) -> None:
    if _finite(name, value, unit) < lo:
        raise ConfigError(f"{name} must be >= {lo:g} {unit}, got {value!r}")


# Tare and drift limits per measurement kind, in the kind's f units (Lemma 1 needs f = 0 at rest):
# (largest offset a working sensor has, largest spread of a still arm's samples, drift that warns,
# drift that takes the channel out).  Strain is y'' in 1/m: with a gauge 1 mm from the neutral axis
# (the paper's rig) 1 1/m is 1000 microstrain, so 2000, 50, 20 and 50 microstrain; acceleration in
# m/s^2 (a MEMS part's zero-g offset is about 0.5).  The other kinds have no sensor on the rig.
ZERO_LIMITS: dict[str, tuple[float, float, float, float]] = {
    "strain": (2.0, 0.05, 0.02, 0.05),
    "acceleration": (2.0, 0.5, 0.2, 0.5),
    "deflection": (0.02, 1e-3, 5e-4, 1e-3),
    "rotation": (0.05, 2e-3, 1e-3, 2e-3),
    "shear": (20.0, 0.5, 0.2, 0.5),
}


@dataclass(frozen=True)
class Channel:
    """One feedback channel of Lemma 1: tau gets -kf * f * integral(thetadot f dt).

    kf is in N m / (rad * unit(f)^2): for strain (f = y'' in 1/m) that is N m^3 / rad."""

    kind: str = "strain"
    location_m: float = 0.0
    kf: float = 500.0
    range_f: float = math.inf  # |f| beyond this is out of range: the channel goes out of service
    # tare and drift, in f's unit (None: the kind's default, ZERO_LIMITS)
    zero_max_offset_f: float | None = None  # a larger offset at zeroing means a broken or unbalanced sensor: arming refused
    zero_max_spread_f: float | None = None  # a larger standard deviation over the zeroing window: arming refused
    drift_warn_f: float | None = None  # a settled mean beyond this while RUNNING: CHANNEL_DRIFT
    drift_limit_f: float | None = None  # beyond this: the channel leaves service until the next zeroing

    def __post_init__(self) -> None:
        if self.kind not in CHANNEL_KINDS:
            raise ConfigError(f"channel kind must be one of {', '.join(CHANNEL_KINDS)}, got {self.kind!r}")
        names = ("zero_max_offset_f", "zero_max_spread_f", "drift_warn_f", "drift_limit_f")
        for name, default in zip(names, ZERO_LIMITS[self.kind]):
            v = getattr(self, name)
            if v is None:
                object.__setattr__(self, name, default)
            elif isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0:
                raise ConfigError(f"channel {name} must be > 0 (inf for no limit), got {v!r}")
        if not self.drift_warn_f <= self.drift_limit_f:
            raise ConfigError(f"channel drift_warn_f ({self.drift_warn_f}) must be <= drift_limit_f ({self.drift_limit_f})")
        _finite("channel location_m", self.location_m, "m")
        if self.location_m < 0:
            raise ConfigError(f"channel location_m must be >= 0 m, got {self.location_m!r}")
        if _finite("kf", self.kf, "N m/(rad f^2)") < 0:
            raise ConfigError(f"kf must be >= 0, got {self.kf!r}")
        if isinstance(self.range_f, bool) or not isinstance(self.range_f, (int, float)) or not self.range_f > 0:
            raise ConfigError(f"channel range_f must be > 0 (inf for none), got {self.range_f!r}")


@dataclass(frozen=True)
class Gains:
    """Joint PD gains and the strain-feedback channels (equation (10))."""

    kp_nm_per_rad: float = 14.58
    kv_nms_per_rad: float = 5.83
    channels: tuple[Channel, ...] = (Channel(),)

    def __post_init__(self) -> None:
        _positive("kp", self.kp_nm_per_rad, "N m/rad")
        _positive("kv", self.kv_nms_per_rad, "N m s/rad")
        if not isinstance(self.channels, tuple) or not all(isinstance(c, Channel) for c in self.channels):
            raise ConfigError("channels must be a tuple of Channel")
        object.__setattr__(self, "_kf", tuple(c.kf for c in self.channels))  # read every tick: built once

    @property
    def kf(self) -> tuple[float, ...]:
        return self._kf


@dataclass(frozen=True)
class Limits:
    """Actuator and joint limits enforced by the firmware, and what the joint can plausibly do.

    A hub sample is implausible (ENCODER_INVALID: safe torque off, latched) when its angle lies
    beyond the joint limits by more than theta_margin_rad, when |thetadot| exceeds
    max_hub_velocity_rad_s, or when the angle moved from the previous sample by more than
    max_hub_velocity_rad_s times the time between them (plus one period: a sample is seen up to
    a period after it was taken) plus one encoder step.  Arming needs the hub inside the limits."""

    torque_limit_nm: float | None = 10.0  # None: not set, and the firmware refuses to arm
    theta_min_rad: float = -3.2
    theta_max_rad: float = 3.2
    theta_margin_rad: float = 0.1  # how far past a joint limit a sample may lie (overtravel to the hard stop)
    max_hub_velocity_rad_s: float = 10.0  # the fastest the hub can turn (the paper's cases peak below 1 rad/s)
    encoder_step_rad: float = 0.0  # one count of the joint encoder (the driver profile's resolution)

    def __post_init__(self) -> None:
        if self.torque_limit_nm is not None:
            _positive("torque_limit_nm", self.torque_limit_nm, "N m")
        _finite("theta_min_rad", self.theta_min_rad, "rad")
        _finite("theta_max_rad", self.theta_max_rad, "rad")
        if not self.theta_min_rad < self.theta_max_rad:
            raise ConfigError(f"theta_min_rad ({self.theta_min_rad}) must be < theta_max_rad ({self.theta_max_rad})")
        if _finite("theta_margin_rad", self.theta_margin_rad, "rad") < 0:
            raise ConfigError(f"theta_margin_rad must be >= 0 rad, got {self.theta_margin_rad!r}")
        _positive("max_hub_velocity_rad_s", self.max_hub_velocity_rad_s, "rad/s")
        if _finite("encoder_step_rad", self.encoder_step_rad, "rad") < 0:
            raise ConfigError(f"encoder_step_rad must be >= 0 rad, got {self.encoder_step_rad!r}")

    @property
    def plausible_theta_rad(self) -> tuple[float, float]:
        """The angles a hub sample may take: the joint limits widened by the margin."""
        return self.theta_min_rad - self.theta_margin_rad, self.theta_max_rad + self.theta_margin_rad

    def check_setpoint(self, theta_f: float) -> None:
        _finite("setpoint theta_f", theta_f, "rad")
        if not self.theta_min_rad <= theta_f <= self.theta_max_rad:
            raise ConfigError(
                f"setpoint theta_f {theta_f!r} rad is outside the joint limits [{self.theta_min_rad}, {self.theta_max_rad}] rad"
            )


@dataclass(frozen=True)
class FirmwareConfig:
    """Everything the firmware needs; defaults are the paper's kf = 500 case at 1 kHz."""

    rate_hz: float = 1000.0
    gains: Gains = Gains()
    limits: Limits = Limits()
    theta_f_rad: float = 0.5
    accumulation: str = "increment"  # see law.py: increment (exact identity) or rectangular
    max_input_age_s: float = 0.01  # an input older than this is stale
    overrun_fault_count: int = 10  # this many consecutive overruns latch OVERRUN
    channel_fade_s: float = 0.05  # a lost channel's last term fades to zero over this time
    channel_recover_s: float = 0.2  # a lost channel returns after being healthy this long
    driver_ready_timeout_s: float = 1.0  # after arming, the driver must be ready (closed loop) within this
    zero_window_s: float = 0.2  # at arming each channel is averaged this long and that offset removed (0: no zeroing)
    zero_max_velocity_rad_s: float = 0.05  # the hub counts as still below this (zeroing, drift watch)
    drift_window_s: float = 1.0  # while RUNNING and still, each channel's mean over this long is checked for drift

    def __post_init__(self) -> None:
        _positive("rate_hz", self.rate_hz, "Hz")
        _positive("max_input_age_s", self.max_input_age_s, "s")
        _positive("channel_fade_s", self.channel_fade_s, "s")
        _positive("channel_recover_s", self.channel_recover_s, "s")
        _positive("driver_ready_timeout_s", self.driver_ready_timeout_s, "s")
        _at_least("zero_window_s", self.zero_window_s, "s")
        if self.zero_window_s >= self.driver_ready_timeout_s:
            raise ConfigError(f"zero_window_s ({self.zero_window_s} s) must be shorter than driver_ready_timeout_s ({self.driver_ready_timeout_s} s)")
        _positive("zero_max_velocity_rad_s", self.zero_max_velocity_rad_s, "rad/s")
        _positive("drift_window_s", self.drift_window_s, "s")
        if self.accumulation not in ACCUMULATIONS:
            raise ConfigError(f"accumulation must be one of {', '.join(ACCUMULATIONS)}, got {self.accumulation!r}")
        if isinstance(self.overrun_fault_count, bool) or not isinstance(self.overrun_fault_count, int) or self.overrun_fault_count < 1:
            raise ConfigError(f"overrun_fault_count must be an integer >= 1, got {self.overrun_fault_count!r}")
        self.limits.check_setpoint(self.theta_f_rad)

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def zero_ticks(self) -> int:
        """Samples in the zeroing window (0: no zeroing)."""
        return int(round(self.zero_window_s * self.rate_hz))
