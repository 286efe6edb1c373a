"""An ODrive's own configuration, as odrivetool sets it: the properties flexrig's bring-up depends
on, by their odrivetool paths, with the factory value of each firmware version.

The rig file's `[driver.odrive_config]` table declares what was set on the drive (the keys are
these paths, e.g. `"axis0.config.can.encoder_msg_rate_ms" = 1`); the same declaration configures
the simulated ODrive, so a simulated drive is configured only in the ways a real one can be.  An
undeclared property has its factory value.

Factory values and paths, with their sources:
- 0.5.x: odriverobotics/ODrive fw-v0.5.6, Firmware/MotorControl/axis.hpp (CANConfig_t:
  heartbeat_rate_ms 100, encoder_rate_ms 10, iq_rate_ms 0; watchdog_timeout 0 s, enable_watchdog
  false), controller.hpp (vel_limit 2 turn/s, vel_limit_tolerance 1.2, vel_gain 1/6 N m/(turn/s),
  pos_gain 20 (turn/s)/turn, enable_overspeed_error true, enable_torque_mode_vel_limit true),
  motor.hpp (current_lim 10 A, torque_constant 0.04 N m/A), communication/can/odrive_can.hpp
  (baud_rate 250000).
- 0.6.x: the same controller defaults and CAN rates under the 0.6 names of ODrive's 0.6
  documentation: axis0.config.can.heartbeat_msg_rate_ms / encoder_msg_rate_ms / iq_msg_rate_ms,
  axis0.config.motor.current_soft_max, axis0.config.motor.torque_constant."""
from __future__ import annotations

import math
from dataclasses import dataclass
from types import MappingProxyType

from firmware_model.errors import ConfigurationError

FIRMWARE_VERSIONS = ("0.5", "0.6")


class ODriveConfigError(ConfigurationError):
    """A declared ODrive property is unknown or its value is invalid; one line naming it."""


@dataclass(frozen=True)
class Property:
    path: str  # odrivetool path below odrv0
    kind: type  # int, float or bool
    factory: object
    lo: float = -math.inf
    hi: float = math.inf
    unit: str = ""


def _props(version: str) -> dict[str, Property]:
    """role -> Property: the roles are flexrig's names, the paths the firmware version's."""
    v05 = version == "0.5"
    rate = "rate_ms" if v05 else "msg_rate_ms"
    motor = "axis0.motor.config" if v05 else "axis0.config.motor"
    return {
        "baud_rate": Property("can.config.baud_rate", int, 250_000, 125_000, 1_000_000, "bit/s"),
        "node_id": Property("axis0.config.can.node_id", int, 0, 0, 0x3F),
        "heartbeat_rate_ms": Property(f"axis0.config.can.heartbeat_{rate}", int, 100, 0, 10_000, "ms"),
        "encoder_rate_ms": Property(f"axis0.config.can.encoder_{rate}", int, 10, 0, 10_000, "ms"),
        "iq_rate_ms": Property(f"axis0.config.can.iq_{rate}", int, 0, 0, 10_000, "ms"),
        "enable_watchdog": Property("axis0.config.enable_watchdog", bool, False),
        "watchdog_timeout_s": Property("axis0.config.watchdog_timeout", float, 0.0, 0.0, 60.0, "s"),
        "vel_limit_turns_s": Property("axis0.controller.config.vel_limit", float, 2.0, 0.0, 1e6, "turn/s"),
        "vel_limit_tolerance": Property("axis0.controller.config.vel_limit_tolerance", float, 1.2, 1.0, math.inf),
        "vel_gain": Property("axis0.controller.config.vel_gain", float, 1.0 / 6.0, 0.0, 1e6, "N m/(turn/s)"),
        "pos_gain": Property("axis0.controller.config.pos_gain", float, 20.0, 0.0, 1e6, "(turn/s)/turn"),
        "enable_overspeed_error": Property("axis0.controller.config.enable_overspeed_error", bool, True),
        "enable_torque_mode_vel_limit": Property("axis0.controller.config.enable_torque_mode_vel_limit", bool, True),
        "current_limit_a": Property(f"{motor}.current_lim" if v05 else f"{motor}.current_soft_max", float, 10.0, 0.0, 1e4, "A"),
        "torque_constant_nm_per_a": Property(f"{motor}.torque_constant", float, 0.04, 1e-6, 100.0, "N m/A"),
    }


PROPERTIES = MappingProxyType({v: MappingProxyType(_props(v)) for v in FIRMWARE_VERSIONS})


def _check_value(prop: Property, value, where: str):
    if prop.kind is bool:
        if not isinstance(value, bool):
            raise ODriveConfigError(f"{where}{prop.path} must be true or false, got {value!r}")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)) or (prop.kind is int and not float(value).is_integer()):
        raise ODriveConfigError(f"{where}{prop.path} must be {'an integer' if prop.kind is int else 'a number'}"
                                f"{' in ' + prop.unit if prop.unit else ''}, got {value!r}")
    if not (math.isfinite(value) and prop.lo <= value <= prop.hi):
        raise ODriveConfigError(f"{where}{prop.path} must be in [{prop.lo:g}, {prop.hi:g}]{' ' + prop.unit if prop.unit else ''}, got {value!r}")
    return prop.kind(value)


@dataclass(frozen=True)
class ODriveConfig:
    """What was set on the drive with odrivetool (path -> value), for one firmware version;
    validated on construction: an unknown path or a bad value is one ODriveConfigError."""

    firmware: str = "0.6"
    declared: tuple[tuple[str, object], ...] = ()

    def __post_init__(self) -> None:
        if self.firmware not in FIRMWARE_VERSIONS:
            raise ODriveConfigError(f"ODrive firmware must be one of {', '.join(map(repr, FIRMWARE_VERSIONS))}, got {self.firmware!r}")
        by_path = {p.path: p for p in PROPERTIES[self.firmware].values()}
        clean = []
        for path, value in self.declared:
            if path not in by_path:
                raise ODriveConfigError(f"unknown ODrive {self.firmware} property {path!r} (known: {', '.join(sorted(by_path))})")
            clean.append((path, _check_value(by_path[path], value, "")))
        object.__setattr__(self, "declared", tuple(sorted(clean)))
        if self.get("enable_watchdog") and not self.get("watchdog_timeout_s") > 0:
            raise ODriveConfigError(f"{self.path('enable_watchdog')} = true needs {self.path('watchdog_timeout_s')} > 0 s")

    @classmethod
    def from_mapping(cls, firmware: str, table) -> "ODriveConfig":
        if not isinstance(table, dict):
            raise ODriveConfigError("[driver.odrive_config] must be a table of odrivetool paths, e.g. \"axis0.config.enable_watchdog\" = true")
        return cls(firmware, tuple(table.items()))

    def prop(self, role: str) -> Property:
        return PROPERTIES[self.firmware][role]

    def path(self, role: str) -> str:
        return self.prop(role).path

    def get(self, role: str):
        """The declared value, else the factory one."""
        p = self.prop(role)
        return dict(self.declared).get(p.path, p.factory)

    def is_declared(self, role: str) -> bool:
        return self.prop(role).path in dict(self.declared)

    def rate_s(self, role: str) -> float | None:
        """A cyclic message's period in s (None: the drive does not send it)."""
        ms = self.get(role)
        return ms / 1000.0 if ms else None


def odrivetool_line(prop: Property, value) -> str:
    """`odrv0.<path> = <value>` as typed in odrivetool (Python literals)."""
    if prop.kind is bool:
        text = "True" if value else "False"
    elif prop.kind is int:
        text = str(int(value))
    else:
        text = f"{value:.6g}"
    return f"odrv0.{prop.path} = {text}"
