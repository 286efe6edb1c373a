"""Fault flags, declared once.  Each has a one-line description; the DBC's value tables use the
same names.  LATCHING faults stop torque (FAULT state) until an explicit reset; CHANNEL_FLAGS
take a feedback channel out of service (DEGRADED, joint PD on the rest) while they last."""
from __future__ import annotations

from enum import IntFlag


class Fault(IntFlag):
    NONE = 0
    ENCODER_STALE = 1 << 0
    ENCODER_INVALID = 1 << 1
    CHANNEL_STALE = 1 << 2
    CHANNEL_INVALID = 1 << 3
    TORQUE_INVALID = 1 << 4
    OVERRUN = 1 << 5
    ESTOP = 1 << 6
    DRIVER_FAULT = 1 << 7
    BUS_ERROR = 1 << 8
    DEGRADED = 1 << 9


DESCRIPTIONS: dict[Fault, str] = {
    Fault.ENCODER_STALE: "hub angle/velocity older than max_input_age_s",
    Fault.ENCODER_INVALID: "hub angle or velocity is not a finite number",
    Fault.CHANNEL_STALE: "a feedback channel's sample is older than max_input_age_s (channel out of service)",
    Fault.CHANNEL_INVALID: "a feedback channel's sample is not finite, out of range, or flagged by its device (channel out of service)",
    Fault.TORQUE_INVALID: "the control law produced a non-finite torque (refused, zero torque sent)",
    Fault.OVERRUN: "overrun_fault_count consecutive ticks missed their deadline",
    Fault.ESTOP: "emergency stop requested by the operator",
    Fault.DRIVER_FAULT: "the motor driver reports a fault (or its status is missing), or it left its torque-applying state while RUNNING",
    Fault.BUS_ERROR: "the bus could not carry the command (bus_fault_ticks ticks in a row after retries)",
    Fault.DEGRADED: "running without one or more feedback channels (joint PD on the rest)",
}

LATCHING = Fault.ENCODER_STALE | Fault.ENCODER_INVALID | Fault.TORQUE_INVALID | Fault.OVERRUN | Fault.DRIVER_FAULT | Fault.BUS_ERROR
# Not latching: they describe the channels' condition now, and clear when the channel recovers.
CHANNEL_FLAGS = Fault.CHANNEL_STALE | Fault.CHANNEL_INVALID | Fault.DEGRADED


def describe(flags: Fault) -> list[str]:
    """'NAME: description' for every flag set."""
    return [f"{f.name}: {DESCRIPTIONS[f]}" for f in Fault if f and f in flags]
