"""The rig and the firmware as separate processes, through a python-can-remote server on
127.0.0.1 (these machines have no vcan), armed by `flexrig ctl`; the hub settles at theta_f."""
import csv
import json
import re
import signal
import socket
import struct
import subprocess
import sys
import time
from contextlib import contextmanager

import can
import cantools
import pytest

from hal.codec import DEFAULT_DBC as DBC


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_listening(port: int, timeout: float = 20.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.1)
    raise RuntimeError("python-can-remote server did not start")


@pytest.fixture
def remote_bus():
    port = free_port()
    server = subprocess.Popen([sys.executable, "-m", "can_remote", "-i", "virtual", "-c", "rig", "-H", "127.0.0.1", "-p", str(port)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        wait_listening(port)
        yield ["-i", "remote", "-c", f"ws://127.0.0.1:{port}/"]
    finally:
        server.terminate()
        server.wait(10)


def flexrig(*args, **kw):
    return subprocess.Popen([sys.executable, "-m", "flexrig", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def ctl(bus, *args, timeout=20.0):
    # (ctl returns on the answer: the long timeout costs nothing unless three busy processes on two
    # cores delay the answer, which is load, not what these tests are about)
    return subprocess.run([sys.executable, "-m", "flexrig", "ctl", *args, "--json", "--timeout", str(timeout), *bus],
                          capture_output=True, text=True, timeout=60)


def answering(bus, timeout_s: float = 60.0):
    """Wait until the firmware answers `ctl status` (it has opened the bus); its status."""
    deadline = time.monotonic() + timeout_s
    while (st := ctl(bus, "status", timeout=1.0)).returncode != 0:
        assert time.monotonic() < deadline, f"the firmware did not answer in {timeout_s} s: {st.stderr}"
    return json.loads(st.stdout)


@contextmanager
def reaping(*procs):
    """The processes, killed at the end if still running (a failed assertion leaves no orphan)."""
    try:
        yield procs
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.communicate(timeout=30)


def arm_and_finish(bus, rig, fw) -> tuple[str, str]:
    """Arm the answering firmware, let both processes end (each has --duration or --idle-exit);
    the firmware's stdout and stderr."""
    answering(bus)
    armed = ctl(bus, "arm")
    assert armed.returncode == 0, armed.stdout + armed.stderr
    fw_out, fw_err = fw.communicate(timeout=180)
    rig.communicate(timeout=60)
    return fw_out, fw_err


def test_rig_and_firmware_processes_regulate_to_theta_f(remote_bus, tmp_path):
    summary = tmp_path / "rig.json"
    rig = flexrig("rig", *remote_bus, "--duration", "3", "--summary", str(summary), "--log", str(tmp_path / "rig.log"))
    fw = flexrig("firmware", *remote_bus, "--duration", "3", "--log", str(tmp_path / "fw.log"))
    with reaping(rig, fw):
        assert answering(remote_bus)["FwState"] == "IDLE"
        armed = ctl(remote_bus, "arm")
        assert armed.returncode == 0, armed.stderr
        a = json.loads(armed.stdout)
        assert a["ConfigResult"] == "ACCEPTED" and a["FwState"] in ("ARMED", "RUNNING")
        rig_out, rig_err = rig.communicate(timeout=180)
        fw_out, fw_err = fw.communicate(timeout=60)
    assert rig.returncode == 0, rig_err
    assert fw.returncode == 0, fw_err
    s = json.loads(summary.read_text())
    assert abs(s["final_theta_rad"] - 0.5) < 0.01 and s["theta_settle_s"] < 2.0 and s["tip_overshoot_pct"] < 2.0
    f = json.loads(fw_out)
    assert f["final_state"] == "RUNNING" and f["frames_dropped"] == 0
    for log in ("rig.log", "fw.log"):
        lines = (tmp_path / log).read_text().splitlines()
        assert len(lines) > 1000 and all(line.startswith("(") for line in lines[:50])
    # the firmware's last frames on the bus: zero torque, drive disabled (its safe stop)
    db = cantools.database.load_file(str(DBC))
    cmd = db.get_message_by_name("TorqueCommand")
    sent = [m for m in can.LogReader(str(tmp_path / "fw.log")) if m.arbitration_id == cmd.frame_id]
    last = cmd.decode(sent[-1].data)
    assert last["TorqueCmd"] == 0.0 and last["DriveEnable"] == 0


def test_ctl_reports_a_rejected_request(remote_bus, tmp_path):
    fw = flexrig("firmware", *remote_bus, "--realtime", "--log", str(tmp_path / "fw.log"))
    try:
        answering(remote_bus)
        r = ctl(remote_bus, "setpoint", "9.0")  # outside the joint limits
        assert r.returncode == 1 and json.loads(r.stdout)["ConfigResult"] == "REJECTED_VALUE"
        r = ctl(remote_bus, "reset")  # nothing to reset in IDLE
        assert r.returncode == 1 and json.loads(r.stdout)["ConfigResult"] == "REJECTED_STATE"
        r = ctl(remote_bus, "gains", "--kp", "0", "--kv", "5", "--kf", "100")  # kp must be > 0: refused before sending
        assert r.returncode == 2 and "kp must be > 0" in r.stderr and not r.stdout
        r = ctl(remote_bus, "gains", "--kp", "10", "--kv", "5", "--kf", "100")
        assert r.returncode == 0 and json.loads(r.stdout)["ConfigResult"] == "ACCEPTED"
        r = ctl(remote_bus, "estop")
        assert r.returncode == 0 and json.loads(r.stdout)["FwState"] == "ESTOP" and "ESTOP" in json.loads(r.stdout)["Faults"]
        r = ctl(remote_bus, "reset")
        assert r.returncode == 0 and json.loads(r.stdout)["FwState"] == "IDLE"
    finally:
        fw.terminate()
        out, err = fw.communicate(timeout=30)
    assert fw.returncode == 143 and err.endswith("interrupted by SIGTERM\n"), err  # SIGTERM is a clean, safe stop
    assert json.loads(out)["final_state"] == "IDLE" and json.loads(out)["stopped_by"] == "SIGTERM"
    cmd = cantools.database.load_file(str(DBC)).get_message_by_name("TorqueCommand")
    sent = [m for m in can.LogReader(str(tmp_path / "fw.log")) if m.arbitration_id == cmd.frame_id]
    assert [cmd.decode(m.data)["DriveEnable"] for m in sent[-3:]] == [0, 0, 0]  # the safe stop's frames


def test_a_killed_firmware_leaves_a_readable_log_and_telemetry(remote_bus, tmp_path):
    log, tel = tmp_path / "fw.log", tmp_path / "tel.csv"
    rig = flexrig("rig", *remote_bus, "--idle-exit", "3")
    fw = flexrig("firmware", *remote_bus, "--log", str(log), "--telemetry", str(tel))
    with reaping(rig, fw):
        answering(remote_bus)
        assert ctl(remote_bus, "arm").returncode == 0
        deadline = time.monotonic() + 120  # run until telemetry has 1000 rows and 100 of them RUNNING (however loaded the machine), then kill

        def running_rows() -> int:
            lines = tel.read_text().splitlines() if tel.exists() else []
            return sum(1 for line in lines[1:] if line.split(",")[1:2] == ["3"]) if len(lines) > 1100 else 0

        while running_rows() < 100:
            assert time.monotonic() < deadline and fw.poll() is None
            time.sleep(0.2)
        fw.send_signal(signal.SIGKILL)
        fw.wait(10)
    frames = list(can.LogReader(str(log)))  # every line parses
    assert len(frames) > 1000 and frames[-1].timestamp >= frames[0].timestamp
    rows = list(csv.reader(open(tel)))
    assert rows[0][0] == "t_s" and len(rows) > 1000
    complete = [r for r in rows[1:] if len(r) == len(rows[0])]
    assert len(complete) >= len(rows) - 2  # at most the line being written was cut
    assert any(int(r[1]) == 3 for r in complete)  # it was RUNNING when killed


def odrive_commands(log):
    """(name, values) of the ODrive commands in a candump log, in order."""
    from flexrig.rigfile import load_rig
    from hal.codec import E2EReceiver

    codec = load_rig("examples/odrive.toml").codec()
    rx = E2EReceiver(codec, codec.messages_for("ODRIVE"))
    out = []
    for m in can.LogReader(str(log)):
        d = rx.decode(m.arbitration_id, bytes(m.data))
        if isinstance(d, tuple):
            out.append(d)
    return out


def no_limit(tmp_path, rate_hz: float | None = None):
    """examples/odrive.toml without its torque limit (a vendor driver gets no default one); with
    rate_hz, at that loop rate."""
    p = tmp_path / "no-limit.toml"
    p.write_text("\n".join(line for line in at_rate("examples/odrive.toml", rate_hz).splitlines() if not line.startswith("torque_limit_nm")))
    return p


def at_rate(rig_file: str, rate_hz: float | None) -> str:
    """A rig file's text, its [run] rate_hz replaced when rate_hz is given."""
    text = open(rig_file).read()
    return text if rate_hz is None else re.sub(r"(?m)^rate_hz = .*$", f"rate_hz = {rate_hz!r}", text)


def test_odrive_rig_and_firmware_processes_regulate_and_stop_in_idle(remote_bus, tmp_path):
    summary = tmp_path / "rig.json"
    rig = flexrig("rig", "--rig", "examples/odrive.toml", *remote_bus, "--summary", str(summary), "--idle-exit", "3")
    fw = flexrig("firmware", "--rig", "examples/odrive.toml", "--node-id", "3", "--torque-cap", "10", *remote_bus, "--duration", "3",
                 "--log", str(tmp_path / "fw.log"))
    with reaping(rig, fw):
        fw_out, fw_err = arm_and_finish(remote_bus, rig, fw)
    assert fw.returncode == 0, fw_err
    assert json.loads(fw_out)["final_state"] == "RUNNING"
    s = json.loads(summary.read_text())
    assert abs(s["final_theta_rad"] - 0.5) < 0.01 and s["tip_overshoot_pct"] < 2.0
    assert s["driver_status"] == 1  # the simulated ODrive ended in IDLE
    cmds = odrive_commands(tmp_path / "fw.log")
    names = [n for n, _ in cmds]
    assert names.index("Set_Controller_Mode") < names.index("Set_Axis_State")  # torque mode, then closed loop
    assert cmds[-2:] == [("Set_Input_Torque", {"Input_Torque": 0.0}), ("Set_Axis_State", {"Axis_Requested_State": 1})]


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_odrive_firmware_without_a_torque_limit_refuses_to_arm_and_a_signal_stops_it_safely(remote_bus, tmp_path, sig):
    # Both free-running at 250 Hz: at 1 kHz the two real-time processes send about 2000 frames a
    # second through the python-can-remote server, which on a loaded 2-core machine relays them
    # seconds late (the arm's answer came 4-14 s after the request); regulation is not tested here.
    factory = tmp_path / "factory.toml"
    factory.write_text(at_rate("examples/odrive-factory.toml", 250.0))
    rig = flexrig("rig", "--rig", str(factory), "--realtime", *remote_bus, "--idle-exit", "30")
    fw = flexrig("firmware", "--rig", str(no_limit(tmp_path, 250.0)), "--realtime", *remote_bus, "--log", str(tmp_path / "fw.log"))
    with reaping(rig, fw):
        answering(remote_bus)
        r = ctl(remote_bus, "arm")
        assert r.returncode == 1 and json.loads(r.stdout)["ConfigResult"] == "REJECTED_NOT_READY"
        fw.send_signal(sig)
        out, err = fw.communicate(timeout=30)
    assert fw.returncode == 128 + sig, err
    assert "arm refused: no torque limit is set" in err and f"interrupted by {sig.name}" in err
    assert json.loads(out)["final_state"] == "IDLE"
    cmds = odrive_commands(tmp_path / "fw.log")
    assert ("Set_Axis_State", {"Axis_Requested_State": 8}) not in cmds  # never engaged
    assert cmds[-2:] == [("Set_Input_Torque", {"Input_Torque": 0.0}), ("Set_Axis_State", {"Axis_Requested_State": 1})]


def cia402_frames(log, node=3):
    """(COB-ID, data) of the CANopen frames the firmware sent in a candump log, in order."""
    return [(m.arbitration_id, bytes(m.data)) for m in can.LogReader(str(log))
            if m.arbitration_id in (0x000, 0x080, 0x200 + node, 0x600 + node)]


def test_cia402_rig_and_firmware_processes_regulate_and_stop_the_drive(remote_bus, tmp_path):
    """The firmware brings the simulated CiA 402 drive up by SDO across processes, walks its power
    state machine when armed, regulates in cyclic synchronous torque and, at the end of
    --duration, leaves it with zero torque, disable voltage and NMT pre-operational."""
    summary = tmp_path / "rig.json"
    rig = flexrig("rig", "--rig", "examples/cia402.toml", *remote_bus, "--summary", str(summary), "--idle-exit", "3")
    fw = flexrig("firmware", "--rig", "examples/cia402.toml", *remote_bus, "--duration", "3", "--log", str(tmp_path / "fw.log"))
    with reaping(rig, fw):
        fw_out, fw_err = arm_and_finish(remote_bus, rig, fw)
    assert fw.returncode == 0, fw_err
    assert json.loads(fw_out)["final_state"] == "RUNNING"
    s = json.loads(summary.read_text())
    assert abs(s["final_theta_rad"] - 0.5) < 0.01 and s["tip_overshoot_pct"] < 2.0
    assert s["driver_status"] == 0x0240  # statusword: switch on disabled (and remote)
    frames = cia402_frames(tmp_path / "fw.log")
    assert frames[0] == (0x000, bytes([0x82, 3]))  # NMT reset communication first
    cws = [struct.unpack_from("<H", d)[0] for i, d in frames if i == 0x203]
    walk = [c for k, c in enumerate(cws) if k == 0 or c != cws[k - 1]]
    assert walk[:4] == [0x0000, 0x0006, 0x0007, 0x000F]
    assert frames[-7:] == [(0x203, bytes(4)), (0x080, b"")] * 3 + [(0x000, bytes([0x80, 3]))]
