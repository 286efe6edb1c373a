"""The firmware state machine.  Torque is zero in every state but RUNNING.

    BOOT    --(first tick, config valid)-->      IDLE
    IDLE    --arm-->                             ARMED    (accumulators reset)
    ARMED   --(tick with fresh, valid inputs and the driver ready)--> RUNNING
    ARMED   --(a bad input, or the driver not ready within driver_ready_timeout_s)--> IDLE
                                                 (the arm request is refused: REJECTED_NOT_READY)
    ARMED, RUNNING --disarm-->                   IDLE
    any     --estop-->                           ESTOP    (latched)
    BOOT, IDLE, ARMED, RUNNING --latching fault--> FAULT  (latched)
    FAULT, ESTOP --reset (cause gone)-->         IDLE

A setpoint change is accepted in IDLE, ARMED and RUNNING (inside the joint limits); in RUNNING it
takes effect on the next tick and V jumps by kp/2 ((theta - new)^2 - (theta - old)^2), after which
the decrease of V resumes.  Gains are accepted in IDLE only.
"""
from __future__ import annotations

from enum import IntEnum


class State(IntEnum):
    BOOT = 0
    IDLE = 1
    ARMED = 2
    RUNNING = 3
    FAULT = 4
    ESTOP = 5


class Event(IntEnum):
    BOOTED = 0
    ARM = 1
    READY = 2
    DISARM = 3
    ESTOP = 4
    FAULT = 5
    RESET = 6


_ACTIVE = (State.BOOT, State.IDLE, State.ARMED, State.RUNNING)
TRANSITIONS: dict[tuple[State, Event], State] = {
    (State.BOOT, Event.BOOTED): State.IDLE,
    (State.IDLE, Event.ARM): State.ARMED,
    (State.ARMED, Event.READY): State.RUNNING,
    (State.ARMED, Event.DISARM): State.IDLE,
    (State.RUNNING, Event.DISARM): State.IDLE,
    **{(s, Event.ESTOP): State.ESTOP for s in State},
    **{(s, Event.FAULT): State.FAULT for s in _ACTIVE},
    (State.FAULT, Event.RESET): State.IDLE,
    (State.ESTOP, Event.RESET): State.IDLE,
}


def next_state(state: State, event: Event) -> State | None:
    """The state after event, or None if the event is not allowed in state."""
    return TRANSITIONS.get((state, event))
