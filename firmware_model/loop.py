"""The loop owner: the one place that owns time.  Each tick is read -> update -> write
(ros2_control's cycle) on absolute deadlines t_k = t_0 + k * period, so it never drifts.

Two clocks give the same loop simulated time (lockstep: the clock jumps to the deadline) or
wall-clock time (sleep to the absolute deadline, then spin the last stretch).

Overrun policy: a tick that ends after the next deadline is an overrun.  The loop does not try
to catch up with a burst of late ticks; it skips to the next deadline still ahead on the same
grid (so later ticks keep their phase), passes the real elapsed period to the next update, and
tells the controller how many overruns came in a row (K in a row latches Fault.OVERRUN)."""
from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable, Protocol

from .firmware import Command, Inputs


class Hardware(Protocol):
    def read(self, t: float, period: float) -> Inputs | None: ...
    def write(self, t: float, period: float, command: Command) -> None: ...


class Controller(Protocol):
    def update(self, t: float, period: float, inputs: Inputs | None) -> Command: ...
    def note_overruns(self, consecutive: int) -> None: ...


class SimulatedClock:
    """Lockstep time: now() is simulated time; sleeping to a deadline jumps to it."""

    realtime = False

    def __init__(self, t0: float = 0.0):
        self.t = t0

    def now(self) -> float:
        return self.t

    def sleep_until(self, deadline: float) -> None:
        self.t = max(self.t, deadline)


class RealTimeClock:
    """Wall-clock time from time.monotonic(), zero at construction.

    sleep_until sleeps to `spin_s` before the deadline and busy-waits the rest: the OS sleep
    alone overshoots by tens of microseconds.  The busy-wait yields (sleep(0)) on every turn, so
    the process's other threads (python-can's Notifier, a rig) are not starved of the GIL."""

    realtime = True

    def __init__(self, spin_s: float = 100e-6):
        self._t0 = time.perf_counter()
        self.spin_s = spin_s

    def now(self) -> float:
        return time.perf_counter() - self._t0

    def sleep_until(self, deadline: float) -> None:
        remaining = deadline - self.now()
        if remaining > self.spin_s:
            time.sleep(remaining - self.spin_s)
        while self.now() < deadline:
            time.sleep(0)


@dataclass
class LoopStats:
    """Counts, and per-tick timing of the last `keep` ticks (bounded, for long real-time runs)."""

    keep: int | None = None
    ticks: int = 0
    overruns: int = 0
    consecutive_overruns: int = 0
    compute_s: deque = field(default_factory=deque)
    period_err_s: deque = field(default_factory=deque)
    overrun_count: deque = field(default_factory=deque)

    def __post_init__(self) -> None:
        self.compute_s, self.period_err_s, self.overrun_count = (deque(maxlen=self.keep) for _ in range(3))

    def timing_rows(self):
        return zip(self.compute_s, self.period_err_s, self.overrun_count)

    def last(self) -> tuple[float, float, int]:
        return self.compute_s[-1], self.period_err_s[-1], self.overrun_count[-1]


class Loop:
    def __init__(self, controller: Controller, hardware: Hardware, clock, rate_hz: float, keep: int | None = None,
                 after_tick: Callable[[], None] | None = None):
        if not (isinstance(rate_hz, (int, float)) and math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz must be a finite number > 0, got {rate_hz!r}")
        self.controller = controller
        self.hardware = hardware
        self.clock = clock
        self.period = 1.0 / rate_hz
        self.stats = LoopStats(keep)
        self.after_tick = after_tick  # e.g. stream telemetry; runs outside the measured compute time
        self._k = 0  # index of the next deadline on the grid
        self._t0 = clock.now()
        self._last_due: float | None = None

    def deadline(self, k: int) -> float:
        return self._t0 + k * self.period

    def tick(self) -> Command:
        due = self.deadline(self._k)
        self.clock.sleep_until(due)
        start = self.clock.now()
        # The sample interval is the grid distance since the last tick (a multiple of the period
        # after an overrun), the same in simulated and wall-clock time.
        period = self.period if self._last_due is None else due - self._last_due
        c0 = time.perf_counter()
        inputs = self.hardware.read(due, period)
        cmd = self.controller.update(due, period, inputs)
        self.hardware.write(due, period, cmd)
        compute = time.perf_counter() - c0
        self._last_due = due
        s = self.stats
        s.ticks += 1
        s.compute_s.append(compute)
        s.period_err_s.append(start - due)
        # Next deadline: the next grid point still ahead (skip any we already missed).
        k_next = self._k + 1
        if self.clock.realtime:
            now = self.clock.now()
            if now > self.deadline(k_next):
                missed = math.floor((now - self._t0) / self.period) - self._k
                s.overruns += 1
                s.consecutive_overruns += 1
                k_next = self._k + max(1, missed) + 1
                self.controller.note_overruns(s.consecutive_overruns)
            else:
                s.consecutive_overruns = 0
        s.overrun_count.append(s.overruns)
        self._k = k_next
        if self.after_tick is not None:
            self.after_tick()
        return cmd

    def run(self, ticks: int | None = None, until: Callable[[], bool] | None = None, progress: Callable[[int], None] | None = None) -> LoopStats:
        """Run `ticks` ticks (or until until() is true).  Returns the timing stats."""
        n = 0
        while (ticks is None or n < ticks) and not (until and until()):
            self.tick()
            n += 1
            if progress and n % 500 == 0:
                progress(n)
        return self.stats
