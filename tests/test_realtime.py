"""Real-time (wall-clock) operation on python-can's virtual bus: the firmware against
cantools' own Tester, and the rig and firmware free-running side by side."""
import gc
import threading
import time

import can
import cantools.tester
import pytest

from firmware_model import Loop, RealTimeClock, State
from flexrig.rigfile import load_rig
from flexrig.simrun import make_firmware, make_rig
from hal.bus import Port
from hal.codec import Codec


class Runner(threading.Thread):
    def __init__(self, loop):
        super().__init__(daemon=True)
        self.loop, self.stop = loop, False

    def run(self):
        self.loop.run(until=lambda: self.stop)


def firmware_on(bus):
    codec = Codec()
    port = Port(bus, codec, codec.messages_for("FIRMWARE"), threaded=True)
    fw, hw = make_firmware(port, load_rig(None))
    fw.boot()
    return fw, hw, port, Loop(fw, hw, RealTimeClock(), 1000.0)


def test_firmware_against_cantools_tester_rejects_frames_without_e2e():
    channel = f"tester-{time.monotonic_ns()}"
    fw_bus, tester_bus = can.Bus(interface="virtual", channel=channel), can.Bus(interface="virtual", channel=channel)
    fw, hw, port, loop = firmware_on(fw_bus)
    runner = Runner(loop)
    runner.start()
    db = Codec().db
    tester = cantools.tester.Tester("FIRMWARE", db, tester_bus, db.buses[0].name if db.buses else None)
    try:
        status = tester.expect("FwStatus", {"FwState": "IDLE"}, timeout=3.0)
        assert status is not None and status["ConfigResult"] == "ACCEPTED"
        tester.start()  # the Tester sends MotorFeedback, StrainSample, TipAccel at their cycle times, with no E2E
        tester.send("OperatorCommand", {"Request": "ARM"})
        time.sleep(0.3)
        assert tester.expect("FwStatus", {"FwState": "IDLE"}, timeout=2.0) is not None  # the unprotected ARM was not acted on
        assert port.rx.stats.dropped["bad_crc"] > 50
        assert hw.driver.sensors["MotorFeedback"].updates == 0 and fw.state is State.IDLE
    finally:
        tester.stop()
        tester._notifier.stop()  # cantools' Tester has no public close for its Notifier thread
        runner.stop = True
        runner.join(5)
        port.close()
        fw_bus.shutdown()
        tester_bus.shutdown()


def test_rig_and_firmware_free_running_in_real_time_regulate():
    channel = f"rt-{time.monotonic_ns()}"
    buses = [can.Bus(interface="virtual", channel=channel) for _ in range(3)]
    fw, hw, port, loop = firmware_on(buses[0])
    codec = Codec()
    rig_port = Port(buses[1], codec, codec.messages_for("HUB_DRIVER"), threaded=True)
    canrig = make_rig(rig_port, load_rig(None))
    op_codec = Codec()
    op = Port(buses[2], op_codec, op_codec.messages_for("OPERATOR"))

    class RigLoop:
        def update(self, t, period, inputs):
            canrig.take_frames()
            canrig.step_to(t)
            canrig.publish()

        def note_overruns(self, n):
            pass

    class NoHw:
        def read(self, t, p):
            return None

        def write(self, t, p, c):
            pass

    rig_runner = Runner(Loop(RigLoop(), NoHw(), RealTimeClock(), 1000.0))
    fw_runner = Runner(loop)
    # as a real-time process does (flexrig firmware/rig --realtime): the objects made so far (here
    # the whole test session's) leave the collector's view, so no collection pauses the loops
    gc.collect()
    gc.freeze()
    rig_runner.start()
    fw_runner.start()
    try:
        time.sleep(0.2)
        op.send("OperatorCommand", {"Request": 1, "Setpoint": 0.0})
        deadline = time.monotonic() + 20.0
        while fw.state is not State.RUNNING and time.monotonic() < deadline:
            time.sleep(0.01)
        assert fw.state is State.RUNNING
        time.sleep(2.5)  # the paper's case settles in about 1 s
        theta = canrig.plant.theta
    finally:
        fw_runner.stop = rig_runner.stop = True
        fw_runner.join(5)
        rig_runner.join(5)
        gc.unfreeze()
        for p in (port, rig_port, op):
            p.close()
        for b in buses:
            b.shutdown()
    if fw.state is State.FAULT:
        pytest.fail(f"firmware faulted in real time: {fw.faults!r} (overruns {loop.stats.overruns})")
    assert abs(theta - 0.5) < 0.02
    assert loop.stats.ticks > 1500 and min(loop.stats.period_err_s) >= 0.0
