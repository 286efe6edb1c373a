"""The loop owner: absolute deadlines, one cycle order, overrun counting and its policy."""
import pytest

from firmware_model import Command, Fault, Firmware, FirmwareConfig, Inputs, Loop, RealTimeClock, SimulatedClock, State


class Recorder:
    """Hardware double that logs the order of calls and can make a tick slow."""

    def __init__(self, clock=None, slow_ticks=(), slow_s=0.0):
        self.calls, self.clock, self.slow_ticks, self.slow_s, self.n = [], clock, set(slow_ticks), slow_s, 0

    def read(self, t, period):
        self.calls.append(("read", t, period))
        return Inputs(0.0, 0.0, 0.0, (0.0,), (0.0,))

    def write(self, t, period, cmd: Command):
        self.calls.append(("write", t, period))
        if self.n in self.slow_ticks:
            self.clock.t += self.slow_s
        self.n += 1


class FakeRealClock(SimulatedClock):
    """Simulated time that behaves like wall-clock time: work takes time, sleeping never goes back."""

    realtime = True


def test_lockstep_ticks_sit_exactly_on_the_grid_in_read_update_write_order():
    hw = Recorder()
    fw = Firmware(FirmwareConfig())
    loop = Loop(fw, hw, SimulatedClock(), 1000.0)
    loop.run(ticks=5)
    assert [c[0] for c in hw.calls] == ["read", "write"] * 5
    assert [c[1] for c in hw.calls[::2]] == [k * 1e-3 for k in range(5)]
    assert [r.t_s for r in fw.records] == [k * 1e-3 for k in range(5)]
    assert loop.stats.ticks == 5 and loop.stats.overruns == 0


def test_overrun_skips_missed_deadlines_and_keeps_the_grid():
    clock = FakeRealClock()
    hw = Recorder(clock, slow_ticks={2}, slow_s=3.5e-3)
    loop = Loop(Firmware(FirmwareConfig()), hw, clock, 1000.0)
    loop.run(ticks=5)
    starts = [c[1] for c in hw.calls[::2]]
    assert starts == pytest.approx([0.0, 1e-3, 2e-3, 6e-3, 7e-3])  # 3, 4, 5 ms were missed
    assert hw.calls[6][2] == pytest.approx(4e-3)  # the update after it sees the real elapsed period
    assert loop.stats.overruns == 1 and loop.stats.consecutive_overruns == 0


def test_k_consecutive_overruns_latch_the_overrun_fault():
    clock = FakeRealClock()
    cfg = FirmwareConfig(overrun_fault_count=3)
    fw = Firmware(cfg)
    fw.boot()
    fw.arm()
    hw = Recorder(clock, slow_ticks={0, 1, 2}, slow_s=1.5e-3)
    Loop(fw, hw, clock, 1000.0).run(ticks=4)
    assert fw.state is State.FAULT and Fault.OVERRUN in fw.faults


def test_real_time_clock_runs_on_absolute_deadlines():
    hw = Recorder()
    loop = Loop(Firmware(FirmwareConfig()), hw, RealTimeClock(), 1000.0)
    stats = loop.run(ticks=50)
    assert stats.ticks == 50 and len(stats.compute_s) == 50
    assert min(stats.period_err_s) >= 0.0  # a tick never starts before its deadline
    k = [(c[1] - hw.calls[0][1]) / 1e-3 for c in hw.calls[::2]]
    assert all(abs(m - round(m)) < 1e-6 for m in k)  # every tick on the grid t0 + m * period
    assert all(round(b - a) >= 1 for a, b in zip(k, k[1:]))  # strictly later, skipping only missed ones


@pytest.mark.parametrize("rate", [0, -1.0, float("nan"), float("inf")])
def test_loop_rejects_a_bad_rate(rate):
    with pytest.raises(ValueError, match="rate_hz"):
        Loop(Firmware(FirmwareConfig()), Recorder(), SimulatedClock(), rate)
