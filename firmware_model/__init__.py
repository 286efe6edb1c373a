"""The fixed-rate strain-feedback controller firmware model.  Imports neither can nor cantools."""
from .config import Channel, ConfigError, FirmwareConfig, Gains, Limits
from .faults import Fault
from .firmware import Command, CommandResult, Firmware, Inputs, Request, Status
from .law import LawOutput, LawState, Measurement, control_step
from .loop import Loop, RealTimeClock, SimulatedClock
from .states import State

__all__ = [
    "Channel", "Command", "CommandResult", "ConfigError", "Fault", "Firmware", "FirmwareConfig", "Gains",
    "Inputs", "Limits", "Request", "Status", "LawOutput", "LawState", "Loop", "Measurement", "RealTimeClock", "SimulatedClock",
    "State", "control_step",
]
