"""The command line's own exceptions (a minimal start; one tree for the whole project comes later).

UsageError is bad input the user can fix: one sentence, exit code 2.  Interrupted is SIGINT or
SIGTERM received: a KeyboardInterrupt, so no `except Exception` swallows it on the way out and
every `finally` runs; the command line ends with 128 + the signal's number (130, 143)."""
from __future__ import annotations

import signal

from firmware_model.errors import ConfigurationError


class UsageError(ConfigurationError):
    """A command-line value, path or combination is wrong; the message is one sentence."""


class Interrupted(KeyboardInterrupt):
    """A signal asked the process to stop."""

    def __init__(self, signum: int = signal.SIGINT):
        super().__init__(signal.Signals(signum).name)
        self.signum = int(signum)

    @property
    def exit_code(self) -> int:
        return 128 + self.signum
