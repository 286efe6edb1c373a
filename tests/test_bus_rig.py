"""The rig and the firmware over CAN (python-can virtual bus): regulation against the direct
path, logs that python-can and cantools read, the rig's devices, rig files."""
import csv
import json
import subprocess
import sys
from pathlib import Path

import can
import numpy as np
import pytest

from flexrig.cli import main
from flexrig.rigfile import RigFileError, load_rig, rig_from_dict
from flexrig.simrun import make_model, run_embedded
from hal.bus import Port
from hal.codec import Codec
from sim_plant.direct import run_direct
from sim_plant.rig import DRIVER_STATUS, AccelConfig, CanRig, DriverConfig, GaugeConfig, HubDriver
from sim_plant.trajectory import METRIC_KEYS

ROOT = Path(__file__).resolve().parents[1]
ENC_LSB = Codec().resolution("MotorFeedback", "EncoderAngle")


@pytest.fixture(scope="module")
def paper_runs():
    rig = load_rig(None)
    bus = run_embedded(rig, 10.0)
    direct = run_direct(make_model(rig), rig.firmware, 10.0)
    return bus, direct


def test_lockstep_over_the_bus_matches_the_direct_path_within_quantization(paper_runs):
    bus, direct = paper_runs
    e, d = bus.trajectory, direct.trajectory
    assert np.array_equal(e.t, d.t)
    # Measured: 1.2e-4 rad on theta (a third of an encoder count), 3e-4 rad on the tip angle.
    assert np.max(np.abs(e.theta - d.theta)) < ENC_LSB
    assert np.max(np.abs(e.tip_angle - d.tip_angle)) < 2 * ENC_LSB
    assert abs(e.theta[-1] - 0.5) < ENC_LSB  # the encoder's resolution bounds the final error
    assert bus.firmware.state.name == "RUNNING"
    counts = {n: p.rx.stats for n, p in bus.ports.items()}
    assert all(s.dropped_total == 0 and s.lost == 0 for s in counts.values())


def test_sim_writes_summary_log_telemetry_and_plots(tmp_path, capsys):
    assert main(["sim", "--out", str(tmp_path), "--duration", "2", "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    summ = json.loads((tmp_path / "summary.json").read_text())
    assert printed == summ
    for k in (*METRIC_KEYS, "ticks", "rate_hz", "overruns", "frames_sent", "frames_received", "frames_dropped", "bus_load_pct"):
        assert k in summ
    assert summ["ticks"] == 2000 and summ["frames_dropped"] == 0 and 0 < summ["bus_load_pct"] <= 50
    rows = list(csv.reader(open(tmp_path / "telemetry.csv")))
    zeroing = summ["regulation_start_s"] * summ["rate_hz"]  # the tare's ticks come first, in bus time
    assert rows[0][:4] == ["t_s", "state", "faults", "theta_rad"] and len(rows) == 1 + round(zeroing) + 2000
    assert float(rows[1 + round(zeroing)][0]) == pytest.approx(summ["regulation_start_s"]) and rows[1 + round(zeroing)][1] == "3"
    assert (tmp_path / "run.png").read_bytes()[:4] == b"\x89PNG"
    log = tmp_path / "can.log"
    frames = list(can.LogReader(str(log)))
    assert len(frames) == summ["frames_sent"]
    ts = [f.timestamp for f in frames]
    assert ts == sorted(ts) and ts[-1] == pytest.approx(summ["regulation_start_s"] + 2.0, abs=2e-3)  # simulated bus time


def test_cantools_decode_and_can_player_read_the_log(tmp_path):
    main(["sim", "--out", str(tmp_path), "--duration", "0.05", "--json"])
    log = (tmp_path / "can.log").read_text()
    r = subprocess.run([sys.executable, "-m", "cantools", "decode", str(ROOT / "dbc/flexrig.dbc")], input=log,
                       capture_output=True, text=True, check=True)
    assert "MotorFeedback(" in r.stdout and "TorqueCmd:" in r.stdout and "Request: ARM" in r.stdout
    p = subprocess.run([sys.executable, "-m", "can.player", "-i", "virtual", "-c", "replay", "--ignore-timestamps",
                        str(tmp_path / "can.log")], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr


def test_hub_driver_limits_torque_and_its_watchdog_removes_it():
    d = HubDriver(DriverConfig(torque_limit_nm=2.0, watchdog_s=0.02))
    assert d.torque(0.0) == 0.0 and d.status == DRIVER_STATUS["DISABLED"]
    d.on_frame("TorqueCommand", {"TorqueCmd": 5.0, "DriveEnable": 1}, 0.0)
    assert d.torque(0.01) == 2.0 and d.status == DRIVER_STATUS["ENABLED"]
    assert d.torque(0.03) == 0.0 and d.status == DRIVER_STATUS["WATCHDOG_TRIPPED"]
    d.on_frame("TorqueCommand", {"TorqueCmd": 1.0, "DriveEnable": 1}, 0.04)
    assert d.torque(0.04) == 0.0  # latched until a disable command
    d.on_frame("TorqueCommand", {"TorqueCmd": 0.0, "DriveEnable": 0}, 0.05)
    d.on_frame("TorqueCommand", {"TorqueCmd": -1.0, "DriveEnable": 1}, 0.06)
    assert d.torque(0.06) == -1.0
    d.on_frame("EStop", {"EStopActive": 1}, 0.07)
    assert d.torque(0.07) == 0.0 and d.status == DRIVER_STATUS["FAULT"]


def test_strain_amplifier_and_accelerometer_models():
    bus = can.Bus(interface="virtual", channel="dev-test")
    model = make_model(load_rig(None))
    g = GaugeConfig(location_m=0.2, neutral_axis_m=0.002, adc_step_ustrain=0.5, bias_ustrain=3.0)
    rig = CanRig(Port(bus, Codec()), model, 1e-3, gauges=(g,), accel=AccelConfig(range_m_s2=1.0))
    rig.plant.x[1] = 0.01  # bend the first mode
    rig.plant.x[model.n_dof] = 0.0
    ypp = model.output("strain", 0.2)(rig.plant.x, 0.0)
    s = rig.sample("StrainSample")
    expected = round((0.002 * ypp * 1e6 + 3.0) / 0.5) * 0.5
    assert s["Strain0"] == pytest.approx(expected) and s["AmpStatus"] == 0
    rig.plant.tau = 50.0  # a large torque: the tip acceleration exceeds the 1 m/s^2 range
    a = rig.sample("TipAccel")
    assert abs(a["TipAcceleration"]) == 1.0 and a["AccelStatus"] == 1
    bus.shutdown()


def test_sensor_latency_delays_samples_by_whole_periods():
    bus = can.Bus(interface="virtual", channel="lat-test")
    model = make_model(load_rig(None))
    rig = CanRig(Port(bus, Codec()), model, 1e-3, gauges=(GaugeConfig(latency_samples=2),))
    seen = []
    for k in range(4):
        rig.plant.x[1] = 0.001 * (k + 1)
        seen.append(rig.sample("StrainSample")["Strain0"])
    assert seen[0] == seen[1] == seen[2] and seen[3] != seen[0]
    bus.shutdown()


def test_example_rig_file_is_the_default_case():
    rig = load_rig(ROOT / "examples/rig.toml")
    d = load_rig(None)
    assert (rig.plant, rig.firmware, rig.driver, rig.strain_gauges, rig.accelerometer) == (d.plant, d.firmware, d.driver, d.strain_gauges, d.accelerometer)


@pytest.mark.parametrize(
    "data,needle",
    [({"plant": {"lenght_m": 1}}, "lenght_m"), ({"plnt": {}}, "plnt"), ({"firmware": {"kp_nm_per_rad": -1}}, "kp"),
     ({"run": {"rate_hz": 0}}, "rate_hz"), ({"strain_gauges": [{"location_m": 0.3}]}, "no strain gauge"),
     ({"firmware": {"channels": [{"kind": "shear", "location_m": 0, "kf": 1}]}}, "shear"),
     ({"strain_gauges": [{"neutral_axis_m": 0}]}, "neutral_axis_m"), ({"run": {"mode": "fast"}}, "mode"),
     ({"driver": {"watchdog_s": "1"}}, "watchdog_s"), ({"firmware": {"theta_f_rad": 5.0}}, "setpoint")],
)
def test_bad_rig_files_are_one_clear_error(data, needle):
    with pytest.raises(RigFileError, match=needle):
        rig_from_dict(data, "test.toml")


def test_bad_rig_file_on_the_command_line_is_one_line_exit_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[plant\nlength_m = 1")
    for path in (bad, tmp_path / "missing.toml"):
        r = subprocess.run([sys.executable, "-m", "flexrig", "sim", "--rig", str(path), "--out", str(tmp_path / "o")], capture_output=True, text=True)
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "rig file" in r.stderr


def test_bus_factory_honours_python_can_environment_and_reports_bad_buses(tmp_path):
    env = {**__import__("os").environ, "CAN_INTERFACE": "virtual", "CAN_CHANNEL": "nobody-here"}
    r = subprocess.run([sys.executable, "-m", "flexrig", "ctl", "status", "--timeout", "0.3"], capture_output=True, text=True, env=env)
    assert r.returncode == 3 and "no answer from the firmware" in r.stderr  # the bus opened from CAN_* env
    r = subprocess.run([sys.executable, "-m", "flexrig", "ctl", "status", "-i", "socketcan", "-c", "nosuchcan9"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "cannot open CAN bus" in r.stderr
