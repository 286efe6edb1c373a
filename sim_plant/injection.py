"""Fault injection on the virtual rig: `KIND@START[:DURATION]` (seconds of simulated time;
without a duration the fault lasts to the end)."""
from __future__ import annotations

import math
from dataclasses import dataclass

KINDS = {
    "strain-loss": "the strain amplifier stops sending",
    "accel-loss": "the accelerometer stops sending",
    "encoder-loss": "the motor driver stops sending feedback",
    "command-loss": "torque commands no longer reach the driver (its watchdog trips)",
    "crc-corrupt": "every rig frame goes out with a corrupted CRC",
    "frame-flood": "another node floods the bus with unknown and malformed frames",
    "estop": "the operator presses the E-stop",
    "strain-freeze": "the strain amplifier is stuck: it repeats its last frame, counter and all",
    "noise-burst": "the strain signal gets 100 microstrain RMS of noise",
    "delay": "sensor frames arrive 5 periods late",
    "duplicate": "every sensor frame is sent twice",
}
NOISE_BURST_USTRAIN = 100.0
DELAY_TICKS = 5
FLOOD_PER_TICK = 20


class InjectionError(ValueError):
    pass


@dataclass(frozen=True)
class Injection:
    kind: str
    start_s: float
    duration_s: float = math.inf

    def active(self, t: float) -> bool:
        return self.start_s <= t + 1e-12 < self.start_s + self.duration_s

    def as_dict(self) -> dict:
        end = self.start_s + self.duration_s
        return {"kind": self.kind, "at_s": self.start_s, "until_s": end if math.isfinite(end) else None}


def parse_injection(text: str) -> Injection:
    kind, sep, when = text.partition("@")
    if kind not in KINDS or not sep:
        raise InjectionError(f"fault must be KIND@SECONDS[:DURATION] with KIND one of {', '.join(sorted(KINDS))}; got {text!r}")
    start, _, dur = when.partition(":")
    try:
        s = float(start)
        d = float(dur) if dur else math.inf
    except ValueError:
        raise InjectionError(f"fault {text!r}: times must be numbers of seconds") from None
    if not (math.isfinite(s) and s >= 0) or not d > 0:
        raise InjectionError(f"fault {text!r}: start must be >= 0 s and duration > 0 s")
    return Injection(kind, s, d)
