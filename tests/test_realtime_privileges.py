"""flexrig.realtime: what it takes, what threads started inside inherit, and that it gives it all back."""
from __future__ import annotations

import gc
import os
import sys
import threading

from flexrig.realtime import SWITCH_INTERVAL_S, describe_privileges, realtime_privileges


def test_privileges_are_taken_inherited_and_restored():
    policy, interval = os.sched_getscheduler(0), sys.getswitchinterval()
    seen = {}
    with realtime_privileges(disable_gc=True) as got:
        assert abs(sys.getswitchinterval() - SWITCH_INTERVAL_S) < 1e-9  # (held in whole microseconds)
        assert not gc.isenabled() and gc.get_freeze_count() > 0
        t = threading.Thread(target=lambda: seen.update(policy=os.sched_getscheduler(0)))  # like python-can's Notifier
        t.start()
        t.join()
        if got["sched_fifo"]:
            assert os.sched_getscheduler(0) == os.SCHED_FIFO
            assert seen["policy"] == os.SCHED_FIFO  # the thread inherited it: no priority inversion on the GIL
        else:  # refused (no privilege): nothing changed, and the report says so
            assert os.sched_getscheduler(0) == policy and "SCHED_FIFO refused" in describe_privileges(got)
    assert os.sched_getscheduler(0) == policy
    assert abs(sys.getswitchinterval() - interval) < 1e-9
    assert gc.isenabled() and gc.get_freeze_count() == 0


def test_the_collector_stays_on_by_default():
    with realtime_privileges() as got:
        assert gc.isenabled() and not got["gc_disabled"] and "collector on" in describe_privileges(got)
    assert gc.isenabled()
