"""What Linux and CPython offer a real-time loop, taken where permitted and reported.

- SCHED_FIFO for the loop's thread, and for the threads it starts afterwards (pthread's default
  is to inherit the creator's policy).  That second part matters as much as the first: python-can's
  Notifier thread holds the GIL while it decodes a frame, and if the ordinary scheduler preempts
  it for another process, the FIFO loop thread waits on the GIL all the same (priority inversion).
- mlockall, so no page of the process is paged out or faulted in lazily mid-loop.
- A GIL switch interval of 100 us instead of 5 ms: a thread that wants the GIL gets it within one.
- The collector: the start-up heap is frozen out of its view (gc.freeze); with `disable_gc` it is
  also off for the loop (the bench's bounded runs; a process that may run for hours keeps it on).
Each falls back cleanly where refused (no privilege, no libc)."""
from __future__ import annotations

import gc
import os
import sys
from contextlib import contextmanager

SWITCH_INTERVAL_S = 1e-4
FIFO_PRIORITY = 50


def freeze_heap() -> None:
    """Collect once, then move every object made so far out of the collector's view, so a full
    collection no longer walks the start-up heap and pauses the loop for tens of milliseconds."""
    gc.collect()
    gc.freeze()


@contextmanager
def realtime_privileges(disable_gc: bool = False):
    got = {"sched_fifo": False, "mlockall": False, "gil_switch_interval_s": SWITCH_INTERVAL_S, "gc_frozen": True,
           "gc_disabled": disable_gc}
    old_policy = None
    try:
        old_policy = os.sched_getscheduler(0), os.sched_getparam(0)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(FIFO_PRIORITY))
        got["sched_fifo"] = True
    except (OSError, AttributeError):
        pass
    libc = None
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        got["mlockall"] = libc.mlockall(3) == 0  # MCL_CURRENT | MCL_FUTURE
    except (OSError, AttributeError):
        pass
    old_interval = sys.getswitchinterval()
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    freeze_heap()
    if disable_gc:
        gc.disable()
    try:
        yield got
    finally:
        if disable_gc:
            gc.enable()
        gc.unfreeze()
        sys.setswitchinterval(old_interval)
        if got["sched_fifo"] and old_policy is not None:
            try:
                os.sched_setscheduler(0, old_policy[0], old_policy[1])
            except OSError:
                pass
        if got["mlockall"] and libc is not None:
            libc.munlockall()


def describe_privileges(got: dict) -> str:
    yes = lambda k: "on" if got[k] else "refused"  # noqa: E731
    return (f"SCHED_FIFO {yes('sched_fifo')}, mlockall {yes('mlockall')}, GIL switch interval {got['gil_switch_interval_s'] * 1e6:.0f} us, "
            f"start-up heap frozen, collector {'off' if got['gc_disabled'] else 'on'}")
