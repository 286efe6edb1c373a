"""One test per row of the fault table (README): inject it on the rig, check the firmware's
response, the flags on the bus, and that the torque stayed finite and within its limit."""
import json
import subprocess
import sys
import time
from dataclasses import replace

import can
import cantools
import numpy as np
import pytest

from firmware_model import Channel, Fault, Gains, State
from flexrig.rigfile import load_rig
from flexrig.simrun import make_firmware, run_embedded
from hal.bus import Port
from hal.codec import DEFAULT_DBC, Codec
from sim_plant.injection import InjectionError, parse_injection
from sim_plant.rig import DRIVER_STATUS

DB = cantools.database.load_file(str(DEFAULT_DBC))
RIG = load_rig(None)
LIMIT = RIG.firmware.limits.torque_limit_nm


def run(tmp_path, *faults, rig=RIG, duration=4.0):
    """The run and its logged frames, stamped from the start of regulation (as the injections are;
    the log itself keeps bus time, from the boot and the arm before the zeroing window)."""
    log = tmp_path / "can.log"
    r = run_embedded(rig, duration, log_path=log, injections=tuple(parse_injection(f) for f in faults))
    frames = list(can.LogReader(str(log)))
    for f in frames:
        f.timestamp -= r.start_s
    return r, frames


def applied(r):
    """(t from the start of regulation, torque the rig applied)."""
    t, _, tau = r.rig.trajectory_arrays()
    return t - r.start_s, tau


def decoded(frames, name):
    msg = DB.get_message_by_name(name)
    return [(f.timestamp, msg.decode(f.data, decode_choices=False)) for f in frames if f.arbitration_id == msg.frame_id and len(f.data) == msg.length]


def torque_safe(r):
    tau = np.array([rec.tau_nm for rec in r.records])
    assert np.all(np.isfinite(tau)) and np.max(np.abs(tau)) <= LIMIT
    return tau


def flags_on_bus(frames, t0, t1):
    return [(t, int(v["FaultFlags"]), int(v["ActiveChannels"]), int(v["FwState"])) for t, v in decoded(frames, "FwStatus") if t0 <= t <= t1]


@pytest.fixture(scope="module")
def clean():
    r = run_embedded(RIG, 10.0)
    return r, np.array([rec.tau_nm for rec in r.records])


def max_step(tau, k0=2):
    return float(np.max(np.abs(np.diff(tau[k0:]))))


def test_strain_loss_during_the_move_degrades_to_pd_without_a_jump_and_still_ends_at_theta_f(tmp_path, clean):
    r, frames = run(tmp_path, "strain-loss@0.3", duration=10.0)
    tau = torque_safe(r)
    assert r.firmware.state is State.RUNNING
    on_bus = flags_on_bus(frames, 0.35, 10.0)
    assert on_bus and all(f & Fault.DEGRADED and f & Fault.CHANNEL_STALE and act == 0 and st == State.RUNNING for _, f, act, st in on_bus)
    k = int(0.3 * 1000)
    assert max_step(tau[k - 5 : k + 80], 0) <= 1.5 * max_step(clean[1][k - 5 : k + 80], 0)  # the term fades out: no jump
    assert abs(r.trajectory.theta[-1] - 0.5) < 0.01  # joint PD alone still regulates (Remark 1)


def test_strain_recovers_after_the_documented_time_without_a_jump(tmp_path, clean):
    r, frames = run(tmp_path, "strain-loss@1:1")
    tau = torque_safe(r)
    recover = 2.0 + RIG.firmware.channel_recover_s
    before = flags_on_bus(frames, 1.05, recover - 0.02)
    after = flags_on_bus(frames, recover + 0.02, 4.0)
    assert all(act == 0 for *_, act, _ in before) and all(act == 1 and not f & Fault.DEGRADED for _, f, act, _ in after)
    k = int(recover * 1000)
    assert max_step(tau[k - 20 : k + 20], 0) <= max(1e-3, 1.5 * max_step(clean[1][k - 20 : k + 20], 0))  # I restarts at 0
    assert r.firmware.law_state.integrals[0] != 0.0  # the channel is accumulating again


def test_accelerometer_loss_drops_that_channel(tmp_path):
    fw = replace(RIG.firmware, gains=Gains(14.58, 5.83, (Channel("strain", 0.0, 500.0), Channel("acceleration", 1.0, 2.0))))
    rig = replace(RIG, firmware=fw)
    r, frames = run(tmp_path, "accel-loss@0.5", rig=rig, duration=6.0)
    torque_safe(r)
    on_bus = flags_on_bus(frames, 0.6, 6.0)
    assert all(f & Fault.DEGRADED and act == 0b01 for _, f, act, _ in on_bus)  # strain still in service
    assert r.firmware.state is State.RUNNING and abs(r.trajectory.theta[-1] - 0.5) < 0.01


def test_encoder_loss_is_safe_torque_off_latched(tmp_path):
    r, frames = run(tmp_path, "encoder-loss@1", duration=2.0)
    torque_safe(r)
    assert r.firmware.state is State.FAULT and Fault.ENCODER_STALE in r.firmware.faults
    t_fault = 1.0 + RIG.firmware.max_input_age_s
    cmds = decoded(frames, "TorqueCommand")
    assert all(v["TorqueCmd"] == 0 and v["DriveEnable"] == 0 for t, v in cmds if t > t_fault + 1.5e-3)
    assert any(f & Fault.ENCODER_STALE and st == State.FAULT for _, f, _, st in flags_on_bus(frames, 1.02, 2.0))


def test_command_loss_trips_the_drivers_watchdog_which_removes_torque(tmp_path):
    r, frames = run(tmp_path, "command-loss@1", duration=2.0)
    torque_safe(r)
    trip = 1.0 + RIG.driver.watchdog_s
    t, tau_applied = applied(r)
    assert np.all(tau_applied[t > trip + 2e-3] == 0.0)  # the driver itself removed the torque
    status = [v["DriverStatus"] for ts, v in decoded(frames, "MotorFeedback") if ts > trip + 2e-3]
    assert status and all(s == DRIVER_STATUS["WATCHDOG_TRIPPED"] for s in status)
    assert r.firmware.state is State.FAULT and Fault.DRIVER_FAULT in r.firmware.faults


def test_estop_takes_torque_off_at_once_and_latches(tmp_path):
    r, frames = run(tmp_path, "estop@1", duration=2.0)
    assert r.firmware.state is State.ESTOP and Fault.ESTOP in r.firmware.faults
    recs = [rec for rec in r.firmware.records if rec.t_s - r.start_s >= 1.0]
    assert recs[0].tau_nm == 0.0 and recs[0].state == State.ESTOP  # the very tick the E-stop arrived
    t, tau_applied = applied(r)
    assert np.all(tau_applied[t >= 1.0] == 0.0)
    assert r.firmware.handle(__import__("firmware_model").Request("arm")).name == "REJECTED_STATE"
    assert r.firmware.reset().name == "ACCEPTED" and r.firmware.state is State.IDLE


def test_crc_burst_is_dropped_and_counted_and_a_long_one_makes_the_input_stale(tmp_path):
    r, _ = run(tmp_path, "crc-corrupt@1:0.004", duration=2.0)
    assert r.ports["firmware"].rx.stats.dropped["bad_crc"] >= 3 * 4 and r.firmware.state is State.RUNNING
    r, _ = run(tmp_path, "crc-corrupt@1:0.05", duration=2.0)
    assert r.firmware.state is State.FAULT and Fault.ENCODER_STALE in r.firmware.faults


def test_frame_flood_is_dropped_and_counted_and_regulation_is_unaffected(tmp_path, clean):
    r, _ = run(tmp_path, "frame-flood@0.5:2", duration=4.0)
    s = r.ports["firmware"].rx.stats
    assert s.dropped_total > 20_000 and s.received == s.accepted + s.ignored + s.dropped_total
    assert r.firmware.state is State.RUNNING
    assert np.max(np.abs(r.trajectory.theta - clean[0].trajectory.theta[: len(r.trajectory.theta)])) < 2e-3


def test_a_stuck_strain_amplifier_is_detected_by_its_frozen_counter(tmp_path):
    r, frames = run(tmp_path, "strain-freeze@1:0.5", duration=2.0)
    assert r.ports["firmware"].rx.stats.dropped["repeated"] > 400
    on = flags_on_bus(frames, 1.05, 1.45)
    assert on and all(f & Fault.DEGRADED for _, f, _, _ in on)
    assert r.firmware.ch_active == [True]  # back in service after the freeze plus the recovery time


def test_duplicated_and_delayed_frames(tmp_path, clean):
    r, _ = run(tmp_path, "duplicate@1:1", duration=3.0)
    assert r.ports["firmware"].rx.stats.dropped["repeated"] == 3 * 1000 and r.firmware.state is State.RUNNING
    r, _ = run(tmp_path, "delay@1:0.5", duration=3.0)
    assert r.firmware.state is State.RUNNING  # 5 ms late is inside max_input_age_s


class FailingBus(can.BusABC):
    """A virtual bus whose sends fail (bus-off / interface gone) once `fail` is set."""

    def __init__(self, channel):
        self.inner = can.Bus(interface="virtual", channel=channel)
        self.fail = False
        super().__init__(channel=channel)

    def send(self, msg, timeout=None):
        if self.fail:
            raise can.CanOperationError("bus-off")
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout):
        return self.inner.recv(timeout), False

    def shutdown(self):
        self.inner.shutdown()
        super().shutdown()


def test_bus_errors_are_retried_then_fault_never_raise():
    bus = FailingBus(f"fail-{time.monotonic_ns()}")
    codec = Codec()
    port = Port(bus, codec, codec.messages_for("FIRMWARE"))
    fw, hw = make_firmware(port, replace(RIG, firmware=replace(RIG.firmware, zero_window_s=0.0)))  # RUNNING on the first tick
    fw.boot()
    fw.arm()
    from firmware_model import Inputs

    good = Inputs(0.1, 0.0, 0.0, (0.0,), (0.0,))
    fw.update(0.0, 1e-3, good)
    bus.fail = True  # from here every send raises, as on bus-off
    for k in range(1, 6):
        t = k * 1e-3
        inp = good._replace(bus_fault=hw.read(t, 1e-3).bus_fault)  # the hal's verdict on the bus
        hw.write(t, 1e-3, fw.update(t, 1e-3, inp))
    assert port.send_errors >= 3 * (1 + port.send_retries)
    assert fw.state is State.FAULT and Fault.BUS_ERROR in fw.faults
    bus.shutdown()


def test_gains_and_setpoints_are_answered_on_the_bus(tmp_path):
    channel = f"cfg-{time.monotonic_ns()}"
    fw_bus, op_bus = can.Bus(interface="virtual", channel=channel), can.Bus(interface="virtual", channel=channel)
    codec, op_codec = Codec(), Codec()
    port = Port(fw_bus, codec, codec.messages_for("FIRMWARE"))
    op = Port(op_bus, op_codec, op_codec.messages_for("OPERATOR"))
    fw, hw = make_firmware(port, RIG)
    fw.boot()

    def answer(name, values, t):
        op.send(name, values)
        hw.read(t, 1e-3)
        return fw.last_result.name

    try:
        assert answer("GainConfig", {"Kp": 0.0, "Kv": 5.0, "Kf0": 100.0}, 0.0) == "REJECTED_VALUE"
        assert fw.gains is RIG.firmware.gains  # rejected whole
        assert answer("GainConfig", {"Kp": 10.0, "Kv": 5.0, "Kf0": 100.0}, 1e-3) == "ACCEPTED"
        assert fw.gains.kp_nm_per_rad == 10.0 and fw.gains.channels[0].kf == 100.0
        assert answer("OperatorCommand", {"Request": 1, "Setpoint": 0.0}, 2e-3) == "ACCEPTED"  # arm
        assert answer("GainConfig", {"Kp": 20.0, "Kv": 5.0, "Kf0": 100.0}, 3e-3) == "REJECTED_STATE"
        assert answer("OperatorCommand", {"Request": 4, "Setpoint": 3.25}, 4e-3) == "REJECTED_VALUE"  # beyond the joint limit
        # the same bytes from an unexpected sender ID (extended frame) are not acted on
        fid, payload = op_codec.encode("OperatorCommand", {"Request": 2, "Setpoint": 0.0})
        op_bus.send(can.Message(arbitration_id=fid, data=payload, is_extended_id=True))
        hw.read(5e-3, 1e-3)
        assert fw.state is State.ARMED and port.rx.stats.dropped["unknown_id"] == 1
    finally:
        fw_bus.shutdown()
        op_bus.shutdown()


def test_fault_option_errors_are_one_line(tmp_path):
    for bad in ("nonsense@1", "strain-loss", "estop@-1", "estop@x"):
        with pytest.raises(InjectionError):
            parse_injection(bad)
    r = subprocess.run([sys.executable, "-m", "flexrig", "sim", "--fault", "melt@1", "--out", str(tmp_path)], capture_output=True, text=True)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "KIND@SECONDS" in r.stderr
    r = subprocess.run([sys.executable, "-m", "flexrig", "sim", "--direct", "--fault", "estop@1"], capture_output=True, text=True)
    assert r.returncode == 2 and "--direct" in r.stderr


def test_sim_summary_reports_faults_and_final_state(tmp_path, capsys):
    from flexrig.cli import main

    assert main(["sim", "--out", str(tmp_path), "--duration", "2", "--json", "--fault", "strain-loss@0.5:0.5", "--fault", "estop@1.5"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["final_state"] == "ESTOP"
    assert [i["kind"] for i in s["faults"]["injected"]] == ["strain-loss", "estop"]
    seen = {d["flag"]: d for d in s["faults"]["detected"]}
    assert seen["DEGRADED"]["at_s"] == pytest.approx(0.5 + RIG.firmware.max_input_age_s, abs=2e-3)
    assert seen["DEGRADED"]["cleared_s"] == pytest.approx(1.0 + RIG.firmware.channel_recover_s, abs=3e-3)
    assert seen["ESTOP"]["at_s"] == pytest.approx(1.5, abs=1e-3) and seen["ESTOP"]["cleared_s"] is None
