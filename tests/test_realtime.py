"""Real-time (wall-clock) operation on python-can's virtual bus: the firmware against
cantools' own Tester, and the rig and firmware free-running side by side."""
import gc
import math
import threading
import time

import can
import cantools.tester

from firmware_model import Fault, Loop, RealTimeClock, State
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


TIMING_FAULTS = Fault.ENCODER_STALE | Fault.CHANNEL_STALE | Fault.OVERRUN | Fault.DRIVER_FAULT | Fault.DEGRADED


def test_rig_and_firmware_free_running_in_real_time_keep_what_load_cannot_change():
    """Both loops free-run on the wall clock under one GIL.  Whether they keep up on a loaded
    2-core machine is the bench's to measure (`flexrig bench`: the real-time run's period error,
    missed deadlines and final state); this test checks what load cannot change: ticks start on
    the absolute grid, never early; every torque sent is finite, within the limit and zero
    outside RUNNING; a fault, if timing causes one, is one that timing can cause and takes the
    torque off."""
    channel = f"rt-{time.monotonic_ns()}"
    buses = [can.Bus(interface="virtual", channel=channel) for _ in range(4)]
    fw, hw, port, loop = firmware_on(buses[0])
    codec = Codec()
    rig_port = Port(buses[1], codec, codec.messages_for("HUB_DRIVER"), threaded=True)
    canrig = make_rig(rig_port, load_rig(None))
    op_codec = Codec()
    op = Port(buses[2], op_codec, op_codec.messages_for("OPERATOR"))
    watch = can.BufferedReader()
    notifier = can.Notifier(buses[3], [watch])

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
    states = []
    gc.collect()
    gc.freeze()  # as a real-time process does: no collection pauses the loops
    rig_runner.start()
    fw_runner.start()
    try:
        time.sleep(0.2)
        op.send("OperatorCommand", {"Request": 1, "Setpoint": 0.0})
        deadline = time.monotonic() + 1.5
        while time.monotonic() < deadline:
            states.append(fw.state)
            time.sleep(0.005)
    finally:
        fw_runner.stop = rig_runner.stop = True
        fw_runner.join(5)
        rig_runner.join(5)
        gc.unfreeze()
        notifier.stop()
        for p in (port, rig_port, op):
            p.close()
        for b in buses:
            b.shutdown()
    assert loop.stats.ticks > 100 and min(loop.stats.period_err_s) >= 0.0
    cmd = codec.spec("TorqueCommand")
    sent = [cmd.message.decode(m.data) for m in iter(lambda: watch.get_message(0), None) if m.arbitration_id == cmd.frame_id]
    assert sent and all(math.isfinite(v["TorqueCmd"]) and abs(v["TorqueCmd"]) <= 10.0 for v in sent)
    assert all(v["TorqueCmd"] == 0.0 for v in sent if not v["DriveEnable"])
    assert set(states) <= {State.IDLE, State.ARMED, State.RUNNING, State.FAULT}
    if fw.state is State.FAULT:
        assert fw.faults and not fw.faults & ~TIMING_FAULTS, fw.faults
