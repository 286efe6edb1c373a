"""Fault flags, declared once.  Each has a one-line description; the DBC's value tables use the
same names.  LATCHING faults stop torque (FAULT state) until an explicit reset; the channel
flags take a feedback channel out of service (DEGRADED, joint PD on the rest) while they last."""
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
    CHANNEL_DRIFT = 1 << 10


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
    Fault.CHANNEL_DRIFT: "a channel's settled mean moved from zero beyond drift_warn_f (beyond drift_limit_f it leaves service until the next zeroing)",
}

LATCHING = Fault.ENCODER_STALE | Fault.ENCODER_INVALID | Fault.TORQUE_INVALID | Fault.OVERRUN | Fault.DRIVER_FAULT | Fault.BUS_ERROR
# The others describe the channels' condition now, and clear when the channel recovers.


def explain(flags: Fault) -> list[str]:
    """'NAME: description' for every flag set."""
    return [f"{f.name}: {DESCRIPTIONS[f]}" for f in Fault if f and f in flags]
