"""The rig on a real Linux vcan0 through python-can's socketcan interface (`-i socketcan -c vcan0`).

Marked `vcan`: the default run leaves them out (these machines' kernel has no CAN); run them with
`pytest -m vcan` as root on a Linux host with the vcan module, or, on a host without it, inside the
project's VM: `python3 tools/vcan_vm.py -- .venv/bin/python -m pytest -m vcan` (what .ci/run does).
vcan0 is created here if it does not exist; a host that cannot create it fails these tests, it
does not skip them.  The scenarios are short: under the VM's emulated CPU a Python process takes
10-20 s to start."""
import json
import math
import subprocess
import sys
import time

import can
import pytest

from firmware_model import CommandResult, State
from flexrig.ctl import CtlTimeout, Operator
from hal.codec import Codec, E2EReceiver
from hal.drivers import DriverSetup, codec_for

pytestmark = pytest.mark.vcan
IFACE = ["-i", "socketcan", "-c", "vcan0"]
SLOW = 600  # s: generous for an emulated CPU


@pytest.fixture(scope="module")
def vcan0():
    created = False
    if subprocess.run(["ip", "link", "show", "vcan0"], capture_output=True).returncode != 0:
        r = subprocess.run(["ip", "link", "add", "dev", "vcan0", "type", "vcan"], capture_output=True, text=True)
        if r.returncode != 0:
            pytest.fail(f"cannot create vcan0 (needs root and the vcan module; use tools/vcan_vm.py): {r.stderr.strip()}")
        created = True
    subprocess.run(["ip", "link", "set", "up", "vcan0"], check=True)
    yield "vcan0"
    if created:
        subprocess.run(["ip", "link", "delete", "vcan0"])


def socketcan():
    return can.Bus(interface="socketcan", channel="vcan0")


def test_every_dbc_message_round_trips_through_the_kernel(vcan0):
    tx_bus, rx_bus = socketcan(), socketcan()
    try:
        for codec in (Codec(), codec_for(DriverSetup("odrive", 3))):
            rx = E2EReceiver(codec)
            for spec in codec.by_name.values():
                values = {s: (lo + hi) / 3 if hi > lo else lo for s, (lo, hi) in spec.ranges.items() if s not in ("CRC", "AliveCounter")}
                fid, payload = codec.encode(spec.name, values)
                tx_bus.send(can.Message(arbitration_id=fid, data=payload, is_extended_id=False))
                m = rx_bus.recv(2.0)
                assert m is not None and m.arbitration_id == fid and bytes(m.data) == payload and m.channel == "vcan0"
                name, got = rx.decode(m.arbitration_id, bytes(m.data))
                assert name == spec.name
                for sig, v in values.items():
                    res = abs(spec.message.get_signal_by_name(sig).scale)
                    assert math.isclose(got[sig], v, abs_tol=res if not spec.message.get_signal_by_name(sig).is_float else 1e-6 * max(1, abs(v)))
            assert rx.stats.dropped_total == 0
    finally:
        tx_bus.shutdown()
        rx_bus.shutdown()


def flexrig(*args):
    return subprocess.Popen([sys.executable, "-m", "flexrig", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_for_firmware(timeout_s: float = SLOW) -> dict:
    """The firmware's FwStatus, read in this process (a new process costs 20 s under emulation)."""
    bus = socketcan()
    op = Operator(bus)
    deadline = time.monotonic() + timeout_s
    try:
        while True:
            try:
                return op.status(2.0)
            except CtlTimeout:
                if time.monotonic() > deadline:
                    raise
    finally:
        op.close()
        bus.shutdown()


def wait_for_boot_up(node_id: int, timeout_s: float = SLOW) -> None:
    """A CANopen drive's boot-up message (0x700 + node, one byte 0): the drive is powered and
    listening.  An operator powers the drive before starting the master; the master's own wait
    for it (BOOT_WAIT_S of wall time) is shorter than a Python process's start under emulation."""
    bus = socketcan()
    bus.set_filters([{"can_id": 0x700 + node_id, "can_mask": 0x7FF}])
    deadline = time.monotonic() + timeout_s
    try:
        while time.monotonic() < deadline:
            m = bus.recv(1.0)
            if m is not None and bytes(m.data) == b"\x00":
                return
        pytest.fail(f"no boot-up message from node {node_id} within {timeout_s} s")
    finally:
        bus.shutdown()


def ctl_arm():
    return subprocess.run([sys.executable, "-m", "flexrig", "ctl", "arm", "--json", "--timeout", "30", *IFACE],
                          capture_output=True, text=True, timeout=SLOW)


def run_pair(tmp_path, rig_args=(), duration="2", rig_file=None, boot_node=None):
    summary = tmp_path / "rig.json"
    file = ("--rig", rig_file) if rig_file else ()
    rig = flexrig("rig", *file, *IFACE, "--summary", str(summary), "--idle-exit", "20", "--log", str(tmp_path / "rig.log"), *rig_args)
    fw = None
    try:
        if boot_node is not None:
            wait_for_boot_up(boot_node)
        fw = flexrig("firmware", *file, *IFACE, "--duration", duration, "--log", str(tmp_path / "fw.log"))
        wait_for_firmware()
        armed = ctl_arm()
        if armed.returncode != 0:
            fw.kill()
            pytest.fail(f"arm: {armed.stdout}{armed.stderr}\nfirmware: {fw.communicate(timeout=SLOW)[1]}")
        assert json.loads(armed.stdout)["ConfigResult"] == "ACCEPTED"
        fw_out, fw_err = fw.communicate(timeout=SLOW)
        rig_out, rig_err = rig.communicate(timeout=SLOW)
    finally:
        for p in (rig, fw):
            if p is not None and p.poll() is None:
                p.kill()
    assert fw.returncode == 0, fw_err
    assert rig.returncode == 0, rig_err
    return json.loads(fw_out), json.loads(summary.read_text())


def last_torque_command(log):
    codec = Codec()
    spec = codec.spec("TorqueCommand")
    frames = [m for m in can.LogReader(str(log)) if m.arbitration_id == spec.frame_id]
    return spec.message.decode(bytes(frames[-1].data)), len(frames)


def test_rig_and_firmware_processes_on_vcan0_regulate_to_theta_f_and_log_candump(vcan0, tmp_path):
    fw, rig = run_pair(tmp_path)
    assert fw["final_state"] == "RUNNING" and fw["frames_dropped"] == 0
    assert abs(rig["final_theta_rad"] - 0.5) < 0.02 and rig["tip_overshoot_pct"] < 2.0
    lines = (tmp_path / "fw.log").read_text().splitlines()
    assert len(lines) > 1000 and all(line.startswith("(") and " vcan0 " in line for line in lines[:50])  # candump -L
    last, n = last_torque_command(tmp_path / "fw.log")
    assert n > 1000 and last["TorqueCmd"] == 0.0 and last["DriveEnable"] == 0  # the safe stop


def test_an_encoder_going_silent_on_vcan0_faults_the_firmware_and_removes_torque(vcan0, tmp_path):
    # 30 ms of silence: stale after max_input_age_s (10 ms); each silent tick costs the firmware's
    # lockstep pacing its 0.5-s wait, so the outage is kept short
    fw, rig = run_pair(tmp_path, ("--fault", "encoder-loss@0.5:0.03"), duration="1")
    assert fw["final_state"] == "FAULT" and fw["faults"] & 1  # ENCODER_STALE
    fb = Codec().spec("MotorFeedback").frame_id
    t = [m.timestamp for m in can.LogReader(str(tmp_path / "rig.log")) if m.arbitration_id == fb]
    assert max(b - a for a, b in zip(t, t[1:])) > 0.025  # the gap is on the wire
    last, _ = last_torque_command(tmp_path / "fw.log")
    assert last["TorqueCmd"] == 0.0 and last["DriveEnable"] == 0
    assert rig["driver_status"] in (0, 2)  # disabled (or its watchdog tripped): no torque at the end


def test_the_firmware_answers_on_vcan0_and_refuses_to_arm_without_inputs(vcan0, tmp_path):
    fw = flexrig("firmware", *IFACE, "--realtime")
    try:
        st = wait_for_firmware()
        assert st["FwStatus"]["FwState"] == State.IDLE
        r = ctl_arm()
        assert r.returncode == 1 and json.loads(r.stdout)["ConfigResult"] == CommandResult.REJECTED_NOT_READY.name
    finally:
        fw.terminate()
        out, err = fw.communicate(timeout=SLOW)
    assert fw.returncode == 143, err  # SIGTERM: a clean, safe stop, reported as such
    assert "arm refused: ENCODER_STALE" in err
    assert json.loads(out)["final_state"] == "IDLE"


def test_a_cia402_drive_on_vcan0_is_brought_up_regulates_and_is_left_disabled(vcan0, tmp_path):
    """examples/cia402.toml over the kernel's CAN: NMT, SDO and the PDO exchange of the simulated
    CiA 402 drive; at the end zero torque and disable voltage with their SYNCs, then pre-operational."""
    # the rig waits for the firmware from its boot-up: a process start (10-20 s emulated) and the bring-up
    fw, rig = run_pair(tmp_path, ("--idle-exit", "60"), rig_file="examples/cia402.toml", boot_node=3)
    assert fw["final_state"] == "RUNNING" and fw["frames_dropped"] == 0
    assert abs(rig["final_theta_rad"] - 0.5) < 0.02 and rig["tip_overshoot_pct"] < 2.0
    assert rig["driver_status"] == 0x0240  # switch on disabled
    sent = [(m.arbitration_id, bytes(m.data)) for m in can.LogReader(str(tmp_path / "fw.log"))
            if m.arbitration_id in (0x000, 0x080, 0x203)]
    assert sent[0] == (0x000, bytes([0x82, 3])) and sent[-7:] == [(0x203, bytes(4)), (0x080, b"")] * 3 + [(0x000, bytes([0x80, 3]))]
