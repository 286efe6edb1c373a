"""Sensor zeroing (tare) and drift watch.  Lemma 1 allows any measurement f_i "that must be zero
when the flexible robot is static and undergoes no deformation"; a real strain bridge or
accelerometer is not zero at rest (installation offset, bias), and its offset drifts.

- Tare: over a window of N samples with the hub still, each channel's mean becomes its offset,
  subtracted from then on.  Refused (with the reason) when the hub moves, a channel's sample is
  unusable, its spread is too large for a still arm, or its offset is beyond what a working
  sensor has.  Offsets change only by a new tare, never while RUNNING (the firmware asks for a
  tare only in IDLE and ARMED).
- Drift: while RUNNING with the hub still, each channel's zeroed mean over a block of samples is
  compared with its warn and limit thresholds (CHANNEL_DRIFT; beyond the limit the channel leaves
  service until the next tare).  A block in which the hub moves is discarded.

Running sums only: O(channels) memory, no clock, no history."""
from __future__ import annotations

import math
from enum import IntEnum

from .config import Channel


class ZeroState(IntEnum):
    """Mirrored by the DBC's FwZero.ZeroState value table."""

    NONE = 0  # never zeroed: offsets 0
    ZEROING = 1
    ZEROED = 2
    REFUSED_MOVING = 3
    REFUSED_SPREAD = 4
    REFUSED_OFFSET = 5
    REFUSED_CHANNEL = 6


class Drift(IntEnum):
    OK = 0
    WARN = 1
    LIMIT = 2


class Zeroing:
    def __init__(self, channels: tuple[Channel, ...], window_ticks: int, drift_ticks: int, still_rad_s: float):
        self.channels = channels
        self.window = window_ticks
        self.drift_ticks = drift_ticks
        self.still = still_rad_s
        n = len(channels)
        self._set((0.0,) * n)
        self.state = ZeroState.NONE
        self.reason = ""  # why the last tare was refused
        self.drift = [Drift.OK] * n
        self._reset_sums()
        self._drift_sums = [0.0] * n
        self._drift_count = 0

    def _reset_sums(self) -> None:
        n = len(self.channels)
        self._sum, self._sq, self._count = [0.0] * n, [0.0] * n, 0

    # ---- tare ----------------------------------------------------------------------------
    def start(self) -> None:
        """Begin a tare window (a new tare replaces the offsets when it completes)."""
        n = len(self.channels)
        self._reset_sums()
        self.state = ZeroState.ZEROING if self.window > 0 else ZeroState.ZEROED
        self.reason = ""
        self.drift = [Drift.OK] * n  # (a drifted channel is back with the new offsets)
        self._drift_sums, self._drift_count = [0.0] * n, 0
        if self.window == 0:
            self._set((0.0,) * n)

    @property
    def busy(self) -> bool:
        return self.state is ZeroState.ZEROING

    def add(self, thetadot: float, f_raw: tuple[float, ...], usable: list[bool]) -> None:
        """One sample into the tare window; completes (ZEROED or REFUSED_*) at the window's end."""
        if abs(thetadot) > self.still:
            return self._refuse(ZeroState.REFUSED_MOVING, f"the hub moved at {thetadot:.4g} rad/s during zeroing (it must stay below zero_max_velocity_rad_s {self.still} rad/s)")
        for i, ok in enumerate(usable):
            if not ok:
                return self._refuse(ZeroState.REFUSED_CHANNEL, f"channel {i} ({self.channels[i].kind}) had no usable sample during zeroing")
        for i, v in enumerate(f_raw):
            self._sum[i] += v
            self._sq[i] += v * v
        self._count += 1
        if self._count >= self.window:
            self._finish()

    def _finish(self) -> None:
        n = self._count
        offsets = []
        for i, c in enumerate(self.channels):
            mean = self._sum[i] / n
            spread = math.sqrt(max(0.0, self._sq[i] / n - mean * mean))
            if spread > c.zero_max_spread_f:
                return self._refuse(ZeroState.REFUSED_SPREAD, f"channel {i} ({c.kind}) spread {spread:.4g} over the zeroing window "
                                    f"exceeds zero_max_spread_f {c.zero_max_spread_f:g} (the arm is not still, or the sensor is noisy)")
            if abs(mean) > c.zero_max_offset_f:
                return self._refuse(ZeroState.REFUSED_OFFSET, f"channel {i} ({c.kind}) offset {mean:.4g} exceeds zero_max_offset_f "
                                    f"{c.zero_max_offset_f:g} (a broken or unbalanced sensor)")
            offsets.append(mean)
        self._set(tuple(offsets))
        self.state = ZeroState.ZEROED

    def _set(self, offsets: tuple[float, ...]) -> None:
        self.offsets = offsets
        self.shift = any(offsets)  # (the healthy tick skips the subtraction when there is none)

    def abort(self, reason: str) -> None:
        """A tare in progress ends without new offsets (REFUSED_CHANNEL, with the reason)."""
        if self.busy:
            self._refuse(ZeroState.REFUSED_CHANNEL, reason)

    def _refuse(self, state: ZeroState, reason: str) -> None:
        self.state, self.reason = state, reason  # the offsets of the last good tare stay
        self._reset_sums()

    # ---- drift ---------------------------------------------------------------------------
    def watch(self, thetadot: float, f: tuple[float, ...], usable: bool) -> None:
        """One RUNNING sample (zeroed f) into the drift block; a moving hub or an unusable
        sample discards the block."""
        if not usable or abs(thetadot) > self.still:
            if self._drift_count:
                self._drift_sums = [0.0] * len(f)
                self._drift_count = 0
            return
        sums = self._drift_sums
        for i, v in enumerate(f):
            sums[i] += v
        self._drift_count += 1
        if self._drift_count < self.drift_ticks:
            return
        for i, c in enumerate(self.channels):
            mean = abs(sums[i] / self._drift_count)
            level = Drift.LIMIT if mean > c.drift_limit_f else Drift.WARN if mean > c.drift_warn_f else Drift.OK
            if self.drift[i] is not Drift.LIMIT:  # beyond the limit it stays out until the next tare
                self.drift[i] = level
        self._drift_sums = [0.0] * len(f)
        self._drift_count = 0
