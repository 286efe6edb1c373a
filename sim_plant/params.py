"""Physical parameters of the hub-beam-payload plant, with units, validated on construction."""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

from firmware_model.errors import ConfigurationError


class ParameterError(ConfigurationError):
    """A physical or model parameter is out of its admissible range (one-line message)."""


def check_positive(name: str, value: float, unit: str, allow_zero: bool = False) -> None:
    """Raise ParameterError unless value is a finite number > 0 (or >= 0 with allow_zero)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterError(f"{name} must be a number in {unit}, got {value!r}")
    if not math.isfinite(value):
        raise ParameterError(f"{name} must be finite, got {value!r} {unit}")
    if value < 0 or (value == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ParameterError(f"{name} must be {bound} {unit}, got {value!r}")


def check_finite(name: str, value: float, unit: str) -> None:
    """Raise ParameterError unless value is a finite number (of either sign)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterError(f"{name} must be a number in {unit}, got {value!r}")
    if not math.isfinite(value):
        raise ParameterError(f"{name} must be finite, got {value!r} {unit}")


def check_count(name: str, value: int, lo: int, hi: int | None = None, unit: str = "") -> None:
    """Raise ParameterError unless value is an integer in [lo, hi] (no upper bound with hi None)."""
    unit = f" {unit}" if unit else ""
    span = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
    if isinstance(value, bool) or not isinstance(value, int) or value < lo or (hi is not None and value > hi):
        raise ParameterError(f"{name} must be an integer {span}{unit}, got {value!r}")


def from_table(cls, data: dict, what: str):
    """A frozen config dataclass from a table (a TOML table, a dict), its unknown keys rejected by
    name: `what` names them in the sentence ("unknown hub key(s): ...")."""
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ParameterError(f"unknown {what}(s): {', '.join(unknown)} (known: {', '.join(sorted(known))})")
    return cls(**data)


@dataclass(frozen=True)
class BeamParams:
    """The single-link flexible arm of the paper (Section II); defaults are its Section IV values."""

    length_m: float = 1.0  # L
    flexural_rigidity_nm2: float = 2.0  # EI
    linear_density_kg_per_m: float = 0.1  # rho
    hub_inertia_kgm2: float = 0.5  # I_h
    tip_mass_kg: float = 0.05  # M_t
    damping_ratio: float = 0.0  # modal structural damping; 0 in the paper

    def __post_init__(self) -> None:
        check_positive("length_m", self.length_m, "m")
        check_positive("flexural_rigidity_nm2", self.flexural_rigidity_nm2, "N m^2")
        check_positive("linear_density_kg_per_m", self.linear_density_kg_per_m, "kg/m")
        check_positive("hub_inertia_kgm2", self.hub_inertia_kgm2, "kg m^2")
        check_positive("tip_mass_kg", self.tip_mass_kg, "kg", allow_zero=True)
        check_positive("damping_ratio", self.damping_ratio, "(-)", allow_zero=True)
        if self.damping_ratio >= 1.0:
            raise ParameterError(f"damping_ratio must be < 1 (underdamped modes), got {self.damping_ratio!r}")

    @classmethod
    def from_mapping(cls, data: dict) -> "BeamParams":
        """Build from a dict (e.g. a TOML table); unknown keys are rejected by name."""
        return from_table(cls, data, "plant parameter")

    @property
    def rigid_inertia_kgm2(self) -> float:
        """I_h + rho L^3 / 3 + M_t L^2: the inertia about the hub if the beam were rigid."""
        L = self.length_m
        return self.hub_inertia_kgm2 + self.linear_density_kg_per_m * L**3 / 3 + self.tip_mass_kg * L**2
