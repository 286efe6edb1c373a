"""Fault injection on the virtual rig: `KIND@START[:DURATION]` (seconds from the start of
regulation; without a duration the fault lasts to the end).

Each kind is one effect on one device (or on the bus), declared once in KINDS; the rig's node asks
an Injector "is this effect on now, for this message?" and never compares kind names itself."""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

from firmware_model.errors import ConfigurationError

JOINT = "joint"  # stands for the driver profile's joint-feedback message (MotorFeedback, Get_Encoder_Estimates, ...)

# kind: (what it does, effect, the device message it acts on (None: every rig frame or the bus))
KINDS: dict[str, tuple[str, str, str | None]] = {
    "strain-loss": ("the strain amplifier stops sending", "silence", "StrainSample"),
    "accel-loss": ("the accelerometer stops sending", "silence", "TipAccel"),
    "encoder-loss": ("the motor driver stops sending feedback", "silence", JOINT),
    "command-loss": ("torque commands no longer reach the driver (its watchdog trips)", "deaf", None),
    "crc-corrupt": ("every rig frame goes out with a corrupted CRC", "corrupt", None),
    "frame-flood": ("another node floods the bus with unknown and malformed frames", "flood", None),
    "estop": ("the operator presses the E-stop", "operator", None),
    "strain-freeze": ("the strain amplifier is stuck: it repeats its last frame, counter and all", "freeze", "StrainSample"),
    "noise-burst": ("the strain signal gets 100 microstrain RMS of noise", "noise", "StrainSample"),
    "delay": ("sensor frames arrive 5 periods late", "delay", None),
    "duplicate": ("every sensor frame is sent twice", "duplicate", None),
}
NOISE_BURST_USTRAIN = 100.0
DELAY_TICKS = 5
FLOOD_PER_TICK = 20


class InjectionError(ConfigurationError):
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


def describe_kinds() -> str:
    return ", ".join(sorted(KINDS))


def parse_injection(text: str) -> Injection:
    kind, sep, when = text.partition("@")
    if kind not in KINDS or not sep:
        raise InjectionError(f"fault must be KIND@SECONDS[:DURATION] with KIND one of {describe_kinds()}; got {text!r}")
    start, _, dur = when.partition(":")
    try:
        s = float(start)
        d = float(dur) if dur else math.inf
    except ValueError:
        raise InjectionError(f"fault {text!r}: times must be numbers of seconds") from None
    if not (math.isfinite(s) and s >= 0) or not d > 0:
        raise InjectionError(f"fault {text!r}: start must be >= 0 s and duration > 0 s")
    return Injection(kind, s, d)


class Injector:
    """The injected faults of a run, asked by effect: on(effect, t, message) is True while an
    injection of that effect on that message (or on every frame) is active."""

    def __init__(self, injections: tuple[Injection, ...] = (), joint_message: str = ""):
        self.injections = tuple(injections)
        self.joint_message = joint_message
        self._effects = [(i, KINDS[i.kind][1], KINDS[i.kind][2]) for i in self.injections if i.kind in KINDS]

    def __bool__(self) -> bool:
        return bool(self._effects)

    def on(self, effect: str, t: float, message: str | None = None) -> bool:
        if not self._effects:  # the usual case, asked several times a frame
            return False
        for inj, eff, target in self._effects:
            if eff == effect and inj.active(t):
                if target is None or message is None or target == message or (target == JOINT and message == self.joint_message):
                    return True
        return False

    def shifted(self, t0: float) -> "Injector":
        """The same injections timed from t0 (the start of regulation on the rig's clock)."""
        return Injector(tuple(replace(i, start_s=i.start_s + t0) for i in self.injections), self.joint_message)
