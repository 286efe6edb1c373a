"""`flexrig monitor`: from the bus alone, beside a rig and a firmware, its rows are the firmware's
own telemetry to the DBC's resolution, with either driver profile; it never sends a frame; the
command writes its CSV and PNG headless."""
import csv
import json
import threading
import uuid
from pathlib import Path

import can
import numpy as np
import pytest

from firmware_model import State
from flexrig.monitor import COLUMNS, Monitor
from flexrig.rigfile import load_rig
from flexrig.simrun import make_driver_profile, run_embedded
from hal.codec import Codec
from hal.lockstep_bus import LockstepBus

from .test_cross_process import answering, ctl, flexrig, reaping, remote_bus  # noqa: F401  (the python-can-remote fixture)

ROOT = Path(__file__).resolve().parents[1]
RIGS = {"flexrig": load_rig(None), "odrive": load_rig(ROOT / "examples" / "odrive.toml")}


class ListenOnly(can.BusABC):
    """A stock virtual bus that fails the test if anything is sent through it."""

    def __init__(self, channel: str):
        self.inner = can.Bus(interface="virtual", channel=channel)
        super().__init__(channel=channel)

    def send(self, msg, timeout=None):
        raise AssertionError("the monitor sent a frame")

    def _recv_internal(self, timeout):
        return self.inner.recv(timeout), False

    def shutdown(self):
        self.inner.shutdown()
        super().shutdown()


def monitored_run(rig, with_rig_codec: bool, duration: float = 1.5):
    channel = f"mon-{uuid.uuid4().hex[:8]}"
    bus = ListenOnly(channel)
    codec = rig.codec() if with_rig_codec else None
    mon = Monitor(bus, codec, make_driver_profile(rig, rig.codec()) if with_rig_codec else None)
    stop = threading.Event()
    th = threading.Thread(target=mon.run, kwargs={"stop": stop}, daemon=True)
    th.start()
    try:  # the senders keep their (simulated) timestamps, so the monitor's times are the loop's
        r = run_embedded(rig, duration, bus_factory=lambda: LockstepBus(channel=channel, preserve_timestamps=True))
    finally:
        stop.set()
        th.join(30)
        bus.shutdown()
    return r, mon


@pytest.mark.parametrize("profile,with_rig", [("flexrig", False), ("odrive", False), ("odrive", True)])
def test_the_monitors_rows_are_the_firmwares_telemetry(profile, with_rig):
    rig = RIGS[profile]
    r, mon = monitored_run(rig, with_rig)
    recs = r.firmware.records
    assert len(mon.rows) >= len(recs) // 10 - 1 and mon.rx.stats.dropped_total == 0
    codec = Codec()
    res = {c: codec.resolution(m, s) for c, (m, s) in {"hub_angle_rad": ("FwStatus", "HubAngleFw"), "torque_nm": ("FwTelemetry", "TorqueFw"),
                                                       "v_ctrl_J": ("FwTelemetry", "LyapunovCtrl"), "dt_margin": ("FwTelemetry", "DtMargin"),
                                                       "setpoint_rad": ("FwSetpoint", "SetpointFw")}.items()}
    by_t = {round(rec.t_s, 6): rec for rec in recs}
    c = rig.strain_gauges[0].neutral_axis_m
    checked = 0
    for row in mon.rows:
        rec = by_t[round(row["t_s"], 6)]  # a row is one firmware tick (its status frames go out together)
        assert row["fw_state"] == State(rec.state).name
        if rec.state != State.RUNNING:
            continue
        assert abs(row["hub_angle_rad"] - rec.theta_rad) <= res["hub_angle_rad"] / 2 + 1e-12
        assert abs(row["torque_nm"] - rec.tau_nm) <= res["torque_nm"] / 2 + 1e-12
        assert abs(row["v_ctrl_J"] - rec.v_ctrl) <= res["v_ctrl_J"] / 2 + 1e-12
        assert abs(row["dt_margin"] - rec.dt_margin) <= res["dt_margin"] / 2 + 1e-12
        assert abs(row["setpoint_rad"] - rec.setpoint_rad) <= res["setpoint_rad"] / 2 + 1e-12
        raw = rec.f[0] + r.firmware.zeroing.offsets[0]  # the amplifier's reading: the firmware removed its tare offset
        assert abs(row["base_strain_ustrain"] - raw * c * 1e6) <= 0.05 + 1e-9  # the amplifier's 0.1 ustrain step
        checked += 1
    assert checked > 100
    assert 80 < mon.rates()["FwTelemetry"] < 120  # the firmware's 10 ms status cycle, in the loop's time
    line = mon.status_line()
    assert "firmware RUNNING  faults NONE" in line and "drops 0" in line
    if profile == "odrive":
        assert ("Heartbeat: axis state CLOSED_LOOP_CONTROL  errors NONE" in line.replace("\n  ", " ")) is with_rig
        assert (mon.foreign > 0) is not with_rig  # without the rig file its frames are another protocol's


def test_fault_flags_are_named_from_the_dbc_value_table():
    mon = Monitor(can.Bus(interface="virtual", channel=f"n-{uuid.uuid4().hex[:8]}"))
    try:
        assert mon.faults(0) == [] and sorted(mon.faults(128 | 1)) == ["DRIVER_FAULT", "ENCODER_STALE"]
    finally:
        mon.bus.shutdown()


def test_monitor_command_headless_beside_the_rig_and_firmware_processes(remote_bus, tmp_path):  # noqa: F811
    out, tel = tmp_path / "mon", tmp_path / "tel.csv"
    rig = flexrig("rig", "--rig", "examples/odrive.toml", *remote_bus, "--idle-exit", "3")
    fw = flexrig("firmware", "--rig", "examples/odrive.toml", *remote_bus, "--duration", "2", "--telemetry", str(tel))
    mon = flexrig("monitor", "--rig", "examples/odrive.toml", *remote_bus, "--out", str(out), "--duration", "25")
    with reaping(rig, fw, mon):
        answering(remote_bus)
        assert ctl(remote_bus, "arm").returncode == 0
        fw_out, fw_err = fw.communicate(timeout=180)
        mon_out, mon_err = mon.communicate(timeout=120)
    assert fw.returncode == 0 and mon.returncode == 0, fw_err + mon_err
    assert json.loads(fw_out)["final_state"] == "RUNNING"
    rows = list(csv.DictReader(open(out / "monitor.csv")))
    assert list(rows[0]) == COLUMNS and (out / "monitor.png").stat().st_size > 10_000
    running = [r for r in rows if r["fw_state"] == "RUNNING"]
    assert len(running) > 100
    telemetry = list(csv.DictReader(open(tel)))
    codec = Codec()
    res = {"hub_angle_rad": codec.resolution("FwStatus", "HubAngleFw"), "torque_nm": codec.resolution("FwTelemetry", "TorqueFw")}
    # every RUNNING row the monitor saw is a tick of the firmware's own telemetry, to the DBC's resolution
    tel_theta = np.array([float(t["theta_rad"]) for t in telemetry if t["state"] == "3"])
    tel_tau = np.array([float(t["tau_nm"]) for t in telemetry if t["state"] == "3"])
    for r in running:  # (the two clocks differ across processes: match by value, both signals at once)
        near = (np.abs(tel_theta - float(r["hub_angle_rad"])) <= res["hub_angle_rad"] / 2 + 1e-12) & (np.abs(tel_tau - float(r["torque_nm"])) <= res["torque_nm"] / 2 + 1e-12)
        assert near.any(), r
    assert abs(float(running[-1]["hub_angle_rad"]) - 0.5) < 0.01 and float(running[-1]["setpoint_rad"]) == 0.5
    assert "Heartbeat: axis state" in mon_out and "drops 0" in mon_out
