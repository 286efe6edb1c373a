"""Every bad input is one line on stderr and exit code 2, never a traceback (README, issue 14).

One row per bad input, over every subcommand and every rig-file section: the command line (with
`{rig}` standing for a rig file holding the row's text, `{file}` for a regular file, `{tmp}` for
a scratch folder) and a needle its one line must contain.  Most rows run in-process through
`flexrig.cli.main`; a few run as a user runs them, in their own process.  Then Ctrl-C and
SIGTERM: 130 / 143, a short message, outputs whole, no process left behind."""
from __future__ import annotations

import csv
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import can
import psutil
import pytest

from flexrig.cli import main

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
V = ["-i", "virtual", "-c", "flexrig-bad-input"]  # a bus nobody else is on
CTL = ["--timeout", "0.2", *V]


def _socketcan_needle() -> str:
    """What `-i socketcan` must say here: no SocketCAN at all, or no such interface."""
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except OSError:
        return "this kernel has no SocketCAN"
    return "no CAN interface 'flexrigno0'"


# (command line, rig-file text or None, needle)
ROWS = [
    # ---- the command line: usage -----------------------------------------------------------
    ([], None, "required: command"),
    (["fly"], None, "invalid choice: 'fly'"),
    (["sim", "--bogus"], None, "unrecognized arguments: --bogus"),
    (["bench", "--quick", "extra"], None, "unrecognized arguments: extra"),
    (["sim", "--kp", "abc"], None, "not a number: 'abc'"),
    (["sweep", "--tip-mass", "-1:1", "--random", "3"], None, "--tip-mass=-1:1"),
    # ---- one validation per value: the same rule and words from every entry point -----------
    (["sim", "--direct", "--kp", "-5"], None, "kp must be > 0 N m/rad"),
    (["sweep", "--kp", "-5", "--out", "{tmp}/w"], None, "kp must be > 0 N m/rad"),
    (["sim", "--rig", "{rig}"], "[firmware]\nkp_nm_per_rad = -5.0\n", "kp must be > 0 N m/rad"),
    (["ctl", "gains", "--kp", "-5", "--kv", "5.83", "--kf", "500", *CTL], None, "kp must be > 0 N m/rad"),
    (["sim", "--direct", "--theta-f", "9"], None, "outside the joint limits [-3.2, 3.2]"),
    (["sweep", "--theta-f", "9", "--out", "{tmp}/w"], None, "outside the joint limits [-3.2, 3.2]"),
    (["ctl", "setpoint", "9", "--rig", str(EXAMPLES / "rig.toml"), *CTL], None, "outside the joint limits [-3.2, 3.2]"),
    (["sim", "--direct", "--modes", "31"], None, "modes must be an integer in [1, 30]"),
    (["sweep", "--modes", "31", "--out", "{tmp}/w"], None, "modes must be an integer in [1, 30]"),
    (["sweep", "--rig", "{rig}", "--out", "{tmp}/w"], "[hub]\nviscous_friction_nms_per_rad = -0.1\n", "viscous_friction_nms_per_rad must be >= 0"),
    (["modes", "--modes", "0"], None, "modes must be an integer in [1, 30]"),
    (["sim", "--rig", "{rig}"], "[model]\nmodes = 400\n", "modes must be an integer in [1, 30]"),
    (["modes", "--model", "fem", "--elements", "401"], None, "elements must be an integer in [1, 400]"),
    (["sweep", "--noise", "-1", "--out", "{tmp}/w"], None, "noise must be >= 0"),
    (["sweep", "--rate", "0", "--out", "{tmp}/w"], None, "rate_hz must be > 0 Hz"),
    (["sim", "--direct", "--rate", "0"], None, "rate_hz must be > 0 Hz"),
    (["sim", "--direct", "--kv", "nan"], None, "kv must be a finite number"),
    (["sim", "--direct", "--torque-limit", "0"], None, "torque_limit_nm must be > 0 N m"),
    (["sim", "--torque-limit", "1e9"], None, "does not fit TorqueCommand.TorqueCmd"),
    (["sim", "--direct", "--x-s", "3"], None, "location must be in [0, 1.0] m"),
    (["sim", "--direct", "--tip-mass", "-1"], None, "tip_mass_kg must be >= 0 kg"),
    (["modes", "--damping", "1"], None, "damping_ratio must be < 1"),
    (["modes", "--length", "1e300"], None, "the plant cannot be discretised"),
    (["sim", "--direct", "--feedback", "torsion:0:1"], None, "channel kind must be one of"),
    (["sim", "--direct", "--feedback", "strain:0"], None, "KIND:LOCATION_M:KF"),
    (["sim", "--feedback", "deflection:0.5:1"], None, "no device on the rig measures 'deflection'"),
    (["sim", "--accumulation", "sum"], None, "invalid choice: 'sum'"),
    (["sim", "-i", "virtual", "-c", "x", "-b", "0"], None, "bitrate must be an integer >= 1 bit/s"),
    # ---- runs with no tick, too many cases, identical cases --------------------------------
    (["sim", "--duration", "0.0001"], None, "is 0 ticks: a run needs at least one"),
    (["sim", "--direct", "--rate", "0.001"], None, "is 0 ticks: a run needs at least one"),
    (["sim", "--rate", "1e12"], None, "ticks: a run is at most 604800000"),
    (["sim", "--direct", "--rate", "1e10", "--duration", "0.001"], None, "zero_window_s 0.2 s and duration_s 0.001 s"),
    (["sim", "--rig", "{rig}"], "[run]\nrate_hz = 1e12\nduration_s = 1e-9\n", "are 2e+11 ticks: a run is at most 604800000"),
    (["sweep", "--duration", "1e9", "--out", "{tmp}/w"], None, "ticks: a run is at most 604800000"),
    (["sweep", "--rate", "0.001", "--out", "{tmp}/w"], None, "is 0 ticks: a run needs at least one"),
    (["sweep", "--duration", "0.0001", "--out", "{tmp}/w"], None, "is 0 ticks: a run needs at least one"),
    (["sweep", "--random", "5", "--out", "{tmp}/w"], None, "would run 5 identical cases"),
    (["sweep", "--kf", "500", "--random", "5", "--out", "{tmp}/w"], None, "would run 5 identical cases"),
    (["sweep", "--kf", "0:1000:5000", "--kp", "1:20:5000", "--out", "{tmp}/w"], None, "at most 10000000"),
    (["sweep", "--kf", "900:100", "--random", "3", "--out", "{tmp}/w"], None, "needs LO <= HI"),
    (["sweep", "--kf", "1:2:0", "--out", "{tmp}/w"], None, "N a whole number >= 1"),
    (["sweep", "--kf", "100:900", "--out", "{tmp}/w"], None, "needs --random N"),
    (["sweep", "--dask", "no-port-here", "--out", "{tmp}/w"], None, "cannot connect to a Dask scheduler"),
    (["sweep", "--dask", "", "--out", "{tmp}/w"], None, "--dask needs a scheduler's address"),
    (["tune", "--dask", "", "--out", "{tmp}/w"], None, "--dask needs a scheduler's address"),
    # ---- experiments: the firmware's own rule, checked before anything is sent or run ---------------
    (["ctl", "experiment", "chirp", "--f-low", "20", "--f-high", "5", *CTL], None, "the band must have 0 <= f_low < f_high"),
    (["ctl", "experiment", "chirp", "--amplitude", "2", "--torque-envelope", "1", *CTL], None, "exceeds the torque envelope"),
    (["ctl", "experiment", "step", "--duration", "0", *CTL], None, "duration must be > 0 s"),
    (["ctl", "experiment", "step", "--f-low", "3", *CTL], None, "go with chirp and release, not with step"),
    (["ctl", "experiment", "chirp", "--torque-envelope", "20", "--rig", str(EXAMPLES / "rig.toml"), *CTL], None,
     "must be in (0, torque_limit_nm = 10] N m"),
    (["sim", "--experiment", "step:amplitude=0.1,amplitude=0.2", "--out", "{tmp}/w"], None, "amplitude is given twice"),
    (["sim", "--experiment", "release:f_high=0", "--out", "{tmp}/w"], None, "f_high 0 Hz must be in (0, 250) Hz"),
    (["sim", "--experiment", "chirp:amplitude=2,torque=1", "--out", "{tmp}/w"], None, "exceeds the torque envelope"),
    # ---- identify and tune: logs and identified rig files -------------------------------------------
    (["identify", "{tmp}", "--out", "{tmp}/w"], None, "is a folder, not a log file"),
    (["tune", "--rig", "{rig}", "--out", "{tmp}/w"], "[identification]\nflexural_rigidity_nm2_uncertainty = 3.0\n",
     "must be smaller than the value"),
    # ---- output paths, checked before any work ---------------------------------------------
    (["sim", "--out", "{file}/sub"], None, "--out {file}/sub: cannot write a folder there"),
    (["sim", "--out", "{file}"], None, "is a file, not a folder"),
    (["sim", "--out", "/proc/flexrig-out"], None, "--out /proc/flexrig-out: cannot write a folder there"),
    (["paper", "--out", "{file}/sub"], None, "--out {file}/sub: cannot write a folder there"),
    (["sweep", "--out", "/proc/flexrig-out"], None, "--out /proc/flexrig-out: cannot write a folder there"),
    (["rig", "--log", "{file}/x.log", *V], None, "--log {file}/x.log: cannot write this file"),
    (["rig", "--summary", "/proc/flexrig.json", *V], None, "--summary /proc/flexrig.json: cannot write this file"),
    (["rig", "--summary", "{tmp}", *V], None, "is a folder; give a file name"),
    (["firmware", "--telemetry", "{file}/t.csv", *V], None, "--telemetry {file}/t.csv: cannot write this file"),
    (["firmware", "--log", "{tmp}/fw.xyz", *V], None, 'unknown log format ".xyz"'),
    (["firmware", "--dry-run", "--log", "/proc/flexrig.log", *V], None, "--log /proc/flexrig.log: cannot write this file"),
    # ---- rig and firmware nodes ------------------------------------------------------------
    (["rig", "--fault", "estop@1", *V], None, "use `flexrig ctl estop`"),
    (["rig", "--fault", "melt@1", *V], None, "fault must be KIND@SECONDS"),
    (["sim", "--fault", "strain-loss@-1"], None, "start must be >= 0 s"),
    (["rig", "--idle-exit", "0", *V], None, "--idle-exit: must be a finite number > 0"),
    (["firmware", "--dry-run", "--listen", "nan", *V], None, "--listen: must be a finite number > 0"),
    (["firmware", "--torque-cap", "25", *V], None, "it can only lower it"),
    (["firmware", "--rig", str(EXAMPLES / "odrive.toml"), "--torque-cap", "0", *V], None, "--torque-cap: torque_limit_nm must be > 0 N m"),
    (["firmware", "--driver", "odrive", "--node-id", "99", *V], None, "node_id must be an integer in [0, 62]"),
    (["firmware", "--driver", "odrive", "--node-id", "2", *V], None, "StrainSample"),
    (["firmware", "--driver", "canopen", *V], None, "invalid choice: 'canopen'"),
    (["sim", "--node-id", "5"], None, "node_id (--node-id) applies to vendor drivers"),
    (["ctl", "zero", "1.0", *V], None, "zero takes no value"),
    # ---- the bus ---------------------------------------------------------------------------
    (["ctl", "status", "-i", "socketcan", "-c", "flexrigno0"], None, _socketcan_needle()),
    (["ctl", "status", "-i", "remote", "-c", "ws://127.0.0.1:1/"], None, "cannot open CAN bus"),
    (["ctl", "status", "-i", "carrier-pigeon", "-c", "x"], None, "invalid choice: 'carrier-pigeon'"),
    (["rig", "-i", "virtual", "-c", "x", "--bus-kwargs", "foo"], None, "Unable to parse bus keyword argument"),
    # ---- ctl: refused before anything is sent, by the firmware's rules and the DBC's ranges --
    (["ctl", "gains", "--kp", "14.58", "--kv", "5.83", "--kf", "-500", *CTL], None, "kf must be >= 0, got -500.0"),
    (["ctl", "gains", "--kp", "1000", "--kv", "5.83", "--kf", "500", *CTL], None, "GainConfig.Kp = 1000.0 N m/rad is outside the signal's range [0, 655.35]"),
    (["ctl", "gains", "--kp", "14.58", "--kv", "5.83", "--kf", "100000", *CTL], None, "GainConfig.Kf0 = 100000.0"),
    (["ctl", "gains", "--kp", "14.58", "--kv", "5.83", "--kf", "5", "--kf", "6553.6", *CTL], None, "GainConfigKf.Kf1 = 6553.6"),
    (["ctl", "gains", "--kp", "14.58", "--kv", "5.83", "--kf", "1", "--kf", "2", "--kf", "3", "--kf", "4", *CTL], None, "at most 3 channel gains"),
    (["ctl", "gains", "--kp", "14.58", "--kv", "5.83", "--kf", "500", "--kf", "1", "--rig", str(EXAMPLES / "rig.toml"), *CTL], None,
     "has 1 channel(s) (strain at 0 m)"),
    (["ctl", "gains", "--kp", "14.58", *CTL], None, "gains needs --kp, --kv and one --kf"),
    (["ctl", "arm", "--kf", "1", *CTL], None, "go with `flexrig ctl gains`"),
    (["ctl", "setpoint", "1000", *CTL], None, "OperatorCommand.Setpoint = 1000.0 rad is outside the signal's range"),
    (["ctl", "setpoint", "nan", *CTL], None, "OperatorCommand.Setpoint = nan"),
    (["ctl", "setpoint", *CTL], None, "setpoint needs a value in rad"),
    (["ctl", "arm", "0.5", *CTL], None, "arm takes no value"),
    (["ctl", "status", "--timeout", "0", *V], None, "--timeout: must be a finite number > 0"),
    (["ctl", "status", "--rig", "{rig}", *CTL], "[plant\n", "is not valid TOML"),
    # ---- the rig file: reading it ----------------------------------------------------------
    (["sim", "--rig", "/nonexistent/rig.toml"], None, "No such file or directory"),
    (["sim", "--rig", "{tmp}"], None, "Is a directory"),
    (["sim", "--rig", "/dev/zero"], None, "not a regular file"),
    (["sim", "--rig", "{rig}"], b"[plant]\nlength_m = 1.0 # \xff\xfe\n", "is not UTF-8 text (TOML must be): byte 0xff"),
    (["sim", "--rig", "{rig}"], "[plant\nlength_m = 1.0\n", "is not valid TOML"),
    (["sim", "--rig", "{rig}"], "a = " + "[" * 2000 + "]" * 2000 + "\n", "nest too deeply"),
    (["sim", "--rig", "{rig}"], "[firmware]\nkp_nm_per_rad = 1" + "0" * 40 + "\n", "integer outside the 64-bit range"),
    (["sim", "--rig", "{rig}"], "[plantt]\n", "unknown table(s) plantt"),
    # ---- the rig file: every section --------------------------------------------------------
    (["sim", "--rig", "{rig}"], "plant = 3\n", "[plant] must be a table, got an integer (3)"),
    (["sim", "--rig", "{rig}"], "[plant]\nlength = 1.0\n", "unknown key(s) length"),
    (["sim", "--rig", "{rig}"], "[plant]\nlength_m = nan\n", "length_m must be finite, got nan m"),
    (["sim", "--rig", "{rig}"], "[plant]\nlength_m = \"one\"\n", "length_m must be a number in m"),
    (["sim", "--rig", "{rig}"], "[model]\nkind = \"spline\"\n", "model kind must be one of amm, fem"),
    (["sim", "--rig", "{rig}"], "[model]\nmodes = 4.5\n", "modes must be an integer in [1, 30], got 4.5"),
    (["sim", "--rig", "{rig}"], "[run]\nrate_hz = 0.001\n", "is 0 ticks: a run needs at least one"),
    (["sim", "--rig", "{rig}"], "[run]\nmode = \"turbo\"\n", "run mode must be one of lockstep, realtime"),
    (["sim", "--rig", "{rig}"], "[run]\nduration_s = -inf\n", "duration_s must be finite"),
    (["sim", "--rig", "{rig}"], "firmware = 3\n", "[firmware] must be a table"),
    (["sim", "--rig", "{rig}"], "[firmware]\nkf = 500.0\n", "unknown key(s) kf"),
    (["sim", "--rig", "{rig}"], "[firmware]\nchannels = \"x\"\n", "channels must be an array of tables ([[...]] sections), got a string"),
    (["sim", "--rig", "{rig}"], "[firmware]\nchannels = [3]\n", "channels[0] must be a table, got an integer (3)"),
    (["sim", "--rig", "{rig}"], "[[firmware.channels]]\nkf = -5.0\n", "channels[0]: kf must be >= 0"),
    (["sim", "--rig", "{rig}"], "[[firmware.channels]]\nkf = inf\n", "kf must be a finite number"),
    (["sim", "--rig", "{rig}"], "[[firmware.channels]]\n" * 4, "at most 3 channel gains"),
    (["sim", "--rig", "{rig}"], "[firmware]\ntheta_min_rad = 5.0\ntheta_max_rad = 4.0\n", "must be < theta_max_rad"),
    (["sim", "--rig", "{rig}"], "[firmware]\ntheta_margin_rad = -1.0\n", "theta_margin_rad must be >= 0 rad"),
    (["sim", "--rig", "{rig}"], "[firmware]\nmax_hub_velocity_rad_s = 1000.0\n", "does not fit MotorFeedback.HubVelocity"),
    (["sim", "--rig", "{rig}"], "[firmware]\noverrun_fault_count = true\n", "overrun_fault_count must be an integer >= 1"),
    (["sim", "--rig", "{rig}"], "[firmware]\naccumulation = 3\n", "accumulation must be one of"),
    (["sim", "--rig", "{rig}"], "driver = \"odrive\"\n", "[driver] must be a table, got a string ('odrive')"),
    (["sim", "--rig", "{rig}"], "[driver]\nprofile = \"canopen\"\n", "driver profile must be one of flexrig, odrive"),
    (["sim", "--rig", "{rig}"], "[driver]\nvelocity_noise_rad_s = nan\n", "velocity_noise_rad_s must be finite"),
    (["sim", "--rig", "{rig}"], "[driver]\nvelocity_noise_rad_s = -1.0\n", "velocity_noise_rad_s must be >= 0 rad/s"),
    (["sim", "--rig", "{rig}"], "[driver]\nwatchdog_s = 0.0\n", "watchdog_s must be > 0 s"),
    (["sim", "--rig", "{rig}"], "[driver]\ndrive_torque_limit_nm = \"ten\"\n", "drive_torque_limit_nm must be a number in N m"),
    (["sim", "--rig", "{rig}"], "[driver]\ntorque_limit_nm = 5\n", "unknown key(s) torque_limit_nm (known: "),
    (["sim", "--rig", "{rig}"], "[driver]\nprofile = \"odrive\"\nnode_id = \"three\"\n", "node_id must be an integer >= 0"),
    (["sim", "--rig", "{rig}"], "mounting = 1\n", "[mounting] must be a table"),
    (["sim", "--rig", "{rig}"], "[mounting]\ngear_ratio = 0.0\n", "gear_ratio must be a finite number > 0"),
    (["sim", "--rig", "{rig}"], "strain_gauges = 3\n", "[[strain_gauges]] must be an array of tables ([[...]] sections), got an integer (3)"),
    (["sim", "--rig", "{rig}"], "[strain_gauges]\nlocation_m = 0.0\n", "[[strain_gauges]] must be an array of tables ([[...]] sections), got a table"),
    (["sim", "--rig", "{rig}"], "[[strain_gauges]]\n" * 3, "the strain amplifier has 2 inputs"),
    (["sim", "--rig", "{rig}"], "[[strain_gauges]]\nnoise_ustrain = nan\n", "noise_ustrain must be finite, got nan microstrain"),
    (["sim", "--rig", "{rig}"], "[[strain_gauges]]\nnoise_ustrain = -1.0\n", "noise_ustrain must be >= 0 microstrain"),
    (["sim", "--rig", "{rig}"], "[[strain_gauges]]\nbias_ustrain = inf\n", "bias_ustrain must be finite, got inf microstrain"),
    (["sim", "--rig", "{rig}"], "[[strain_gauges]]\nlocation_m = 5.0\n", "location_m must be in [0, L = 1.0) m"),
    (["sim", "--rig", "{rig}"], "[[strain_gauges]]\nneutral_axis_m = 0.0\n", "neutral_axis_m must be > 0 m"),
    (["sim", "--rig", "{rig}"], "[[strain_gauges]]\nlatency_samples = 1.5\n", "latency_samples must be an integer >= 0 samples"),
    (["sim", "--rig", "{rig}"], "accelerometer = [1, 2]\n", "[accelerometer] must be a table, got an array"),
    (["sim", "--rig", "{rig}"], "[[strain_gauges]]\ndrift_ustrain_per_s = nan\n", "drift_ustrain_per_s must be finite, got nan microstrain/s"),
    (["sim", "--rig", "{rig}"], "[accelerometer]\nnoise_m_s2 = nan\n", "noise_m_s2 must be finite"),
    (["sim", "--rig", "{rig}"], "[accelerometer]\nbias_m_s2 = -inf\n", "bias_m_s2 must be finite"),
    (["sim", "--rig", "{rig}"], "[firmware]\nzero_window_s = -1.0\n", "zero_window_s"),
    (["sim", "--rig", "{rig}"], "[accelerometer]\nrange_m_s2 = -50.0\n", "range_m_s2 must be > 0 m/s^2"),
    (["sim", "--rig", "{rig}"], "[bus]\nbitrate = \"fast\"\n", "bitrate must be an integer >= 1 bit/s"),
    (["sim", "--rig", "{rig}"], "[bus]\ninterface = 5\n", "bus interface must be a non-empty string"),
    (["rig", "--rig", "{rig}", *V], "[[strain_gauges]]\nbias_ustrain = nan\n", "bias_ustrain must be finite"),
    (["firmware", "--rig", "{rig}", *V], "[firmware]\ntorque_limit_nm = 0.0\n", "torque_limit_nm must be > 0 N m"),
]


def _row_id(row) -> str:
    argv, text, _ = row
    words = [w for w in argv if w not in V and w not in CTL]
    return " ".join(words)[:60] + (f" | {text[:30]!r}" if text else "")


def _expand(row, tmp: Path):
    argv, text, needle = row
    rig, regular = tmp / "rig.toml", tmp / "a-file"
    regular.write_text("not a folder\n")
    if text is not None:
        rig.write_bytes(text if isinstance(text, bytes) else text.encode())
    sub = {"{rig}": str(rig), "{file}": str(regular), "{tmp}": str(tmp)}

    def fill(s: str) -> str:
        for k, v in sub.items():
            s = s.replace(k, v)
        return s

    return [fill(w) for w in argv], fill(needle)


@pytest.fixture
def no_can_config(monkeypatch, tmp_path):
    """No python-can configuration from the environment or a config file: only what a row gives."""
    for k in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(k, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.chdir(tmp_path)  # (a run that wrongly went ahead would write its outputs here)


def _one_line(code, err: str, needle: str) -> None:
    lines = err.strip().splitlines()
    assert code == 2, err
    assert "Traceback" not in err
    assert len(lines) == 1, err
    assert needle in lines[0], lines[0]


@pytest.mark.parametrize("row", ROWS, ids=[_row_id(r) for r in ROWS])
def test_bad_input_is_one_line_and_exit_2(row, tmp_path, capsys, no_can_config):
    argv, needle = _expand(row, tmp_path)
    try:
        code = main(argv)
    except SystemExit as e:  # argparse's own errors (still one line: cli.Parser.error)
        code = e.code
    _one_line(code, capsys.readouterr().err, needle)


SUBPROCESS_ROWS = [
    (["rig"], None, "no CAN interface given: use -i/--interface and -c/--channel"),
    (["sim", "--rig", "{rig}", "--duration", "0.1"], b"[[strain_gauges]]\nnoise_ustrain = nan\n\xff", "is not UTF-8 text"),
    (["sim", "--rig", "{rig}", "--duration", "0.1"], "[[strain_gauges]]\nnoise_ustrain = nan\n", "noise_ustrain must be finite"),
    (["ctl", "gains", "--kp", "14.58", "--kv", "5.83", "--kf", "-500", *CTL], None, "kf must be >= 0, got -500.0"),
    (["sweep", "--dask", "tcp://127.0.0.1:1", "--kf", "500", "--out", "{tmp}/w"], None, "cannot connect to a Dask scheduler there within 5 s"),
    (["sim", "--out", "{file}/sub", "--duration", "0.1"], None, "cannot write a folder there"),
]


def _clean_env(tmp: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
    env["HOME"] = str(tmp)
    return env


@pytest.mark.parametrize("row", SUBPROCESS_ROWS, ids=[_row_id(r) for r in SUBPROCESS_ROWS])
def test_bad_input_as_a_user_runs_it(row, tmp_path):
    argv, needle = _expand(row, tmp_path)
    r = subprocess.run([sys.executable, "-m", "flexrig", *argv], capture_output=True, text=True, timeout=120, cwd=tmp_path,
                       env=_clean_env(tmp_path))
    _one_line(r.returncode, r.stderr, needle)
    assert r.stdout == ""


def test_ctl_refuses_bad_gains_before_sending_anything(capsys, no_can_config):
    """The refusal is local: a listener on the bus hears nothing (no GainConfig at kf = 0)."""
    with can.Bus(interface="virtual", channel="flexrig-bad-input", receive_own_messages=False) as listener:
        assert main(["ctl", "gains", "--kp", "14.58", "--kv", "5.83", "--kf", "-500", *CTL]) == 2
        assert main(["ctl", "setpoint", "1000", *CTL]) == 2
        assert listener.recv(0.2) is None
        assert main(["ctl", "setpoint", "1.0", *CTL]) == 3  # the same path, sending a valid one: no answer, but heard
        assert listener.recv(0.2) is None  # (a request first reads the echo: nothing is sent without a firmware)
    assert "kf must be >= 0" in capsys.readouterr().err


# ---- signals -----------------------------------------------------------------------------------
def _start(argv, tmp: Path, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "flexrig", *argv], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=tmp, env=_clean_env(tmp), **kw)


def _wait_for(cond, p: subprocess.Popen, what: str, timeout_s: float = 120.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        assert p.poll() is None, f"exited before {what}: {p.communicate()}"
        assert time.monotonic() < deadline, f"never {what}"
        time.sleep(0.02)


def _catches_sigterm(pid: int) -> bool:
    """The process has installed its SIGTERM handler (cli.main's first act: Python itself leaves SIGTERM alone)."""
    with open(f"/proc/{pid}/status") as fh:
        caught = next(int(line.split()[1], 16) for line in fh if line.startswith("SigCgt:"))
    return bool(caught & (1 << (signal.SIGTERM - 1)))


def _ignores_sigint(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/status") as fh:
            ignored = next(int(line.split()[1], 16) for line in fh if line.startswith("SigIgn:"))
    except (FileNotFoundError, StopIteration):
        return False
    return bool(ignored & (1 << (signal.SIGINT - 1)))


def _ended_by(p: subprocess.Popen, sig: signal.Signals) -> tuple[str, str]:
    out, err = p.communicate(timeout=120)
    assert p.returncode == 128 + sig, err
    assert "Traceback" not in err
    assert err.strip().splitlines()[-1].endswith(f"interrupted by {sig.name}"), err
    return out, err


def test_ctrl_c_while_it_is_still_importing_is_one_line_and_130(tmp_path):
    p = _start(["sim", "--duration", "60", "--out", str(tmp_path / "out")], tmp_path)
    _wait_for(lambda: _catches_sigterm(p.pid), p, "installed its handlers")
    p.send_signal(signal.SIGINT)  # now: in the imports of numpy, scipy, cantools, ... (or just after)
    _, err = _ended_by(p, signal.SIGINT)
    assert len(err.strip().splitlines()) == 1


def test_sigterm_to_a_running_sim_is_143_with_a_whole_can_log(tmp_path):
    out = tmp_path / "out"
    p = _start(["sim", "--duration", "60", "--out", str(out)], tmp_path)
    _wait_for(lambda: (out / "can.log").exists() and (out / "can.log").stat().st_size > 20_000, p, "logged frames")
    p.send_signal(signal.SIGTERM)
    _ended_by(p, signal.SIGTERM)
    text = (out / "can.log").read_text()
    assert text.endswith("\n")
    frames = list(can.LogReader(str(out / "can.log")))  # every line parses
    assert len(frames) == len(text.splitlines()) > 100
    assert not (out / "summary.json").exists()  # an interrupted run does not pretend to have finished


def test_sigterm_to_a_firmware_process_stops_it_safely_with_whole_outputs(tmp_path):
    """The loop's Stop flag: the safe stop goes out, the telemetry and log are closed whole, the
    summary is printed, and the exit code says it was stopped."""
    tel, log = tmp_path / "tel.csv", tmp_path / "fw.log"
    p = _start(["firmware", *V, "--telemetry", str(tel), "--log", str(log)], tmp_path)
    _wait_for(lambda: tel.exists() and len(tel.read_text().splitlines()) >= 3, p, "written telemetry")
    p.send_signal(signal.SIGTERM)
    out, _ = _ended_by(p, signal.SIGTERM)
    summary = json.loads(out)
    assert summary["stopped_by"] == "SIGTERM" and summary["final_state"] == "IDLE"
    rows = list(csv.reader(tel.open()))
    assert rows[0][0] == "t_s" and all(len(r) == len(rows[0]) for r in rows) and len(rows) == summary["ticks"] + 1
    cmd = [m for m in can.LogReader(str(log)) if m.arbitration_id == 0x020]
    assert len(cmd) >= 3 and all(m.data[2:4] == b"\x00\x00" for m in cmd[-3:])  # the safe stop's zero torque


@pytest.mark.parametrize("sig,to_group", [(signal.SIGINT, True), (signal.SIGTERM, False)], ids=["ctrl-c", "sigterm"])
def test_an_interrupted_paper_study_leaves_no_worker_behind(tmp_path, sig, to_group):
    p = _start(["paper", "--out", str(tmp_path / "paper")], tmp_path, start_new_session=True)
    workers: list[psutil.Process] = []

    def started() -> bool:  # the pool's workers exist and have run their initializer (they ignore SIGINT)
        workers[:] = psutil.Process(p.pid).children(recursive=True)
        return len(workers) >= 2 and all(_ignores_sigint(w.pid) for w in workers)

    _wait_for(started, p, "started its workers")
    if to_group:
        os.killpg(p.pid, sig)  # as a terminal's Ctrl-C: the workers get it too
    else:
        p.send_signal(sig)  # as a service manager's stop: the parent alone
    _, err = _ended_by(p, sig)
    assert len(err.strip().splitlines()) == 1  # the workers said nothing
    # The pool is terminated and joined before the parent exits: nothing is left running, even for a moment.
    _, alive = psutil.wait_procs(workers, timeout=1)
    assert alive == []


def test_a_dask_address_where_nothing_answers_the_handshake_is_one_line(tmp_path, capsys):
    """A peer that accepts the connection and never speaks (the kernel accepts into the backlog of a
    socket nobody reads): refused within the connect time, not a hang."""
    with socket.socket() as silent:
        silent.bind(("127.0.0.1", 0))
        silent.listen(8)
        address = f"tcp://127.0.0.1:{silent.getsockname()[1]}"
        assert main(["sweep", "--dask", address, "--kf", "500", "--out", str(tmp_path / "w")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "cannot connect to a Dask scheduler there within 5 s" in err, err
