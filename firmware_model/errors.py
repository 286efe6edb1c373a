"""The project's one exception tree.  Every error flexrig raises for bad input or a world it
cannot work with is a FlexrigError of one of a few kinds; the command line catches FlexrigError
in one place and prints its one sentence (exit_code: 2, or 3 for a peer that did not answer).

It lives in the firmware model because that is the package every other imports and which
imports none of them.  Inside the firmware's cycle nothing is raised: faults are flags."""
from __future__ import annotations


class FlexrigError(Exception):
    """Something flexrig refuses or cannot do; the message is one sentence naming it."""

    exit_code = 2


class ConfigurationError(FlexrigError, ValueError):
    """A value, an option, a rig file, a fault spec: wrong as given."""


class ProtocolError(FlexrigError, ValueError):
    """A schema (DBC, EDS) that cannot be used, or a frame that cannot be made from a value."""


class BusError(FlexrigError):
    """The bus cannot be opened or used."""


class Refused(FlexrigError):
    """A device refused what was asked of it (a drive's bring-up step)."""


class NoAnswer(FlexrigError):
    """A peer on the bus did not answer in time."""

    exit_code = 3
