"""The `flexrig` command line: modes, sim --direct, and one-line errors with exit code 2."""
import json
import subprocess
import sys

import numpy as np
import pytest

from flexrig.cli import main
from sim_plant.trajectory import METRIC_KEYS


def test_modes_json(capsys):
    assert main(["modes", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["model"] == "amm" and out["modes"] == 4 and len(out["omega_rad_s"]) == 4
    assert 9.0 < out["omega_rad_s"][0] < 10.5 and np.all(np.diff(out["omega_rad_s"]) > 0)


def test_modes_fem_agrees_with_amm(capsys):
    main(["modes", "--json", "--modes", "3"])
    amm = json.loads(capsys.readouterr().out)["omega_rad_s"]
    main(["modes", "--json", "--modes", "3", "--model", "fem", "--elements", "40"])
    fem = json.loads(capsys.readouterr().out)["omega_rad_s"]
    np.testing.assert_allclose(amm, fem, rtol=1e-5)


def test_sim_direct_json_has_the_paper_metrics_and_run_facts():
    # Through the installed console script, as a user runs it.
    r = subprocess.run([sys.executable, "-m", "flexrig", "sim", "--direct", "--json", "--duration", "3"], capture_output=True, text=True, check=True)
    s = json.loads(r.stdout)
    assert set(METRIC_KEYS) <= set(s) and s["ticks"] == 3000 and s["rate_hz"] == 1000.0 and s["overruns"] == 0
    assert s["tip_overshoot_pct"] < 2.0 and s["final_theta_error"] < 0.01


def test_sim_direct_feedback_option(capsys):
    assert main(["sim", "--direct", "--json", "--duration", "2", "--feedback", "strain:0:500", "--feedback", "acceleration:1:1"]) == 0
    assert json.loads(capsys.readouterr().out)["ticks"] == 2000


def test_sim_direct_engines_agree(capsys):
    pytest.importorskip("numba")
    out = {}
    for engine in ("firmware", "compiled"):
        assert main(["sim", "--direct", "--json", "--duration", "3", "--engine", engine]) == 0
        out[engine] = json.loads(capsys.readouterr().out)
    fw, jit = out["firmware"], out["compiled"]
    assert (fw.pop("engine"), jit.pop("engine")) == ("firmware", "compiled")
    fw.pop("peak_rss_mb"), jit.pop("peak_rss_mb")  # the processes' own memory (numba's compiler), not the run's
    assert fw.keys() == jit.keys()
    for k, v in fw.items():
        if isinstance(v, float):
            assert jit[k] == pytest.approx(v, rel=1e-9, abs=1e-12), k
        else:
            assert jit[k] == v, k


@pytest.mark.parametrize(
    "args,needle",
    [(["--kp", "-1"], "kp"), (["--kv", "nan"], "kv"), (["--rate", "0"], "rate"), (["--duration", "-2"], "duration"),
     (["--theta-f", "7"], "setpoint"), (["--x-s", "3"], "location"), (["--feedback", "strain:0"], "channel"),
     (["--feedback", "torsion:0:1"], "kind"), (["--modes", "0"], "modes"), (["--tip-mass", "-1"], "tip_mass"),
     (["--kf", "abc"], "kf")],
)
def test_bad_options_are_one_line_and_exit_2(args, needle):
    r = subprocess.run([sys.executable, "-m", "flexrig", "sim", "--direct", *args], capture_output=True, text=True)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in r.stderr


@pytest.mark.parametrize(
    "args,needle",
    [(["sim", "--driver", "odrive", "--node-id", "2"], "StrainSample"), (["sim", "--driver", "odrive", "--node-id", "99"], "node_id"),
     (["sim", "--driver", "canopen"], "driver"), (["sim", "--direct", "--driver", "odrive", "--rig", "examples/odrive.toml"], "--direct"),
     (["sim", "--engine", "compiled"], "--engine"), (["sim", "--direct", "--engine", "jit"], "engine"),
     (["firmware", "--rig", "examples/odrive.toml", "--torque-cap", "0"], "torque-cap"),
     (["firmware", "--torque-cap", "25", "-i", "virtual", "-c", "x"], "only lower"),
     (["firmware", "--driver", "odrive", "--node-id", "0", "--dry-run", "-i", "virtual", "-c", "x"], "EStop"),
     (["ctl", "gains", "--kp", "1", "-i", "virtual", "-c", "x"], "--kv"), (["ctl", "arm", "--kp", "1", "-i", "virtual", "-c", "x"], "gains"),
     (["rig", "--fault", "estop@1", "-i", "virtual", "-c", "x"], "ctl estop")],
)
def test_bad_driver_options_are_one_line_and_exit_2(args, needle):
    r = subprocess.run([sys.executable, "-m", "flexrig", *args], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stdout + r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in r.stderr


def test_sim_through_the_odrive_profile_end_to_end(tmp_path):
    r = subprocess.run([sys.executable, "-m", "flexrig", "sim", "--rig", "examples/odrive.toml", "--duration", "2", "--json", "--out",
                        str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["final_state"] == "RUNNING" and s["frames_dropped"] == 0 and abs(s["final_theta_error"]) < 0.01
    # at the drive's configured rates (encoder 1 ms, Get_Iq 10 ms, heartbeat 100 ms) and ODrive's DLC 8
    # commands: 53.6 % of 1 Mbit/s (README), over the flexrig bus's 47 %
    assert 53.0 < s["bus_load_pct"] < 54.0
    assert s["arm_refused"] is None and s["driver_problem"] is None
    log = (tmp_path / "can.log").read_text()
    assert " can0 06E#" in log and " can0 069#" in log  # Set_Input_Torque and Get_Encoder_Estimates at node 3


def test_sim_with_a_factory_fresh_odrive_says_why_it_never_armed(tmp_path):
    r = subprocess.run([sys.executable, "-m", "flexrig", "sim", "--rig", "examples/odrive-factory.toml", "--duration", "0.5", "--json",
                        "--out", str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["final_state"] == "IDLE" and "DRIVER_FAULT" in s["arm_refused"]
    assert s["driver_problem"].startswith("no Heartbeat from ODrive node 3") and "can.config.baud_rate" in s["driver_problem"]


def test_dry_run_on_an_empty_bus_reports_every_device_missing_and_exits_1():
    r = subprocess.run([sys.executable, "-m", "flexrig", "firmware", "--rig", "examples/odrive.toml", "--dry-run", "--listen", "0.3", "--json",
                        "-i", "virtual", "-c", "nobody-here"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 1, r.stderr
    rep = json.loads(r.stdout)
    assert rep["frames_sent"] == 0 and not rep["ok"]
    assert {m["message"]: m["status"] for m in rep["messages"]} == {"Heartbeat": "MISSING", "Get_Encoder_Estimates": "MISSING",
                                                                    "Get_Iq": "MISSING", "StrainSample": "MISSING"}
    assert "no Heartbeat from ODrive node 3" in rep["driver_problem"]
