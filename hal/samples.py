"""A device's latest sample, with the loop time at which it was first seen, and where a channel's f comes from."""
from __future__ import annotations

import math
from dataclasses import dataclass, field


@dataclass
class LatestSample:
    """Latest sample of one device.  Ages are measured on the loop's clock, to the tick: a value
    first seen at the read of tick j has age (k - j) * period at tick k."""

    values: dict[str, float] = field(default_factory=dict)
    seen_t: float = -math.inf
    updates: int = 0

    def put(self, values: dict[str, float], t: float) -> None:
        self.values = values
        self.seen_t = t
        self.updates += 1

    def age(self, t: float) -> float:
        return t - self.seen_t

    def get(self, signal: str, default: float = math.nan) -> float:
        return float(self.values.get(signal, default))


@dataclass(frozen=True)
class ChannelSource:
    """Where channel i's f comes from on the bus: f = signal value * scale (SI units of f)."""

    message: str
    signal: str
    scale: float = 1.0
    status_signal: str | None = None  # the device's status signal; anything but 0 (OK) is invalid
