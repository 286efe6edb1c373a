"""The firmware's identification experiments (issue 18): refused outside IDLE and outside the
Limits with a named reason, run under every check of RUNNING, ending in IDLE (or in the state a
fault or an E-stop puts it in) with the torque off; the request over the bus (ExperimentRequest,
E2E-protected) and the virtual rig's runs of them."""
from __future__ import annotations

import json
import math

import pytest

from firmware_model import CommandResult, Fault, FirmwareConfig, Inputs, Limits, State
from firmware_model.experiment import ExperimentSpec, excitation
from firmware_model.firmware import Firmware, Request
from flexrig.cli import main
from flexrig.experiments import parse_experiment, run_experiments
from flexrig.rigfile import load_rig
from hal.codec import Codec, Drop, E2EReceiver
from hal.firmware_io import EXPERIMENT_MESSAGE, experiment_kinds, experiment_spec, experiment_values

DT = 1e-3
STEP = ExperimentSpec("step", 0.1, 5.0, 0.5, 0.5)
CHIRP = ExperimentSpec("chirp", 0.5, 5.0, 0.5, 0.5, 1.0, 20.0)
RELEASE = ExperimentSpec("release", 1.0, 2.0, 0.5, 0.5, 0.0, 40.0)


class Arm:
    """A firmware with a rigid hub (J theta'' = tau) as its plant, ticked by hand."""

    def __init__(self, **config):
        self.fw = Firmware(FirmwareConfig(zero_window_s=0.0, **config))
        self.fw.boot()
        self.theta, self.vel, self.t, self.J = 0.0, 0.0, 0.0, 0.6
        self.torques: list[float] = []
        self.extra: dict = {}

    def tick(self, n: int = 1) -> None:
        for _ in range(n):
            cmd = self.fw.update(self.t, DT, Inputs(self.theta, self.vel, 0.0, (0.0,), (0.0,), **self.extra))
            self.torques.append(cmd.torque_nm)
            self.vel += cmd.torque_nm / self.J * DT
            self.theta += self.vel * DT
            self.t += DT


@pytest.mark.parametrize("spec", [STEP, CHIRP, RELEASE], ids=lambda s: s.kind)
def test_an_experiment_runs_its_excitation_then_returns_to_idle(spec):
    arm = Arm()
    arm.tick(5)
    assert arm.fw.handle(Request("experiment", experiment=spec)) is CommandResult.ACCEPTED
    arm.tick(3)
    assert arm.fw.state is State.RUNNING and arm.fw.experiment is spec
    arm.tick(int(spec.duration_s / DT) + 5)
    assert arm.fw.state is State.IDLE and arm.fw.experiment_outcome == "completed"
    live = [t for t in arm.torques if t != 0.0]
    n = 1.0 / spec.f_high_hz / DT if spec.kind == "release" else spec.duration_s / DT  # a release: the doublet, then none
    assert 0.9 * n <= len(live) <= n + 1  # the excitation, for its duration, and no longer
    assert max(abs(t) for t in live) <= spec.torque_envelope_nm
    assert arm.torques[-1] == 0.0
    if spec.kind == "release":  # the doublet returns the momentum: the hub ends at rest
        assert abs(arm.vel) < 1e-9


def test_the_excitation_is_the_documented_one():
    assert excitation(STEP, 0.0, 0.0, 0.0, 0.0, 10.0, 2.0, DT) == pytest.approx(1.0)  # kp * A
    assert excitation(CHIRP, 0.01, 0.0, 0.0, 0.0, 10.0, 2.0, DT) == pytest.approx(0.5 * math.sin(2 * math.pi * (0.01 + 19 * 1e-4 / (2 * 0.5))))
    doublet = [excitation(RELEASE, k * DT, 0, 0, 0, 1, 1, DT) for k in range(40)]  # 0.5 / 40 Hz = 12.5 periods: 12 up, 12 down
    assert doublet == [1.0] * 12 + [-1.0] * 12 + [0.0] * 16


@pytest.mark.parametrize("spec, needle", [
    (ExperimentSpec("step", 0.1, 20.0, 0.5, 1.0), "torque_limit_nm = 10"),
    (ExperimentSpec("step", 0.6, 5.0, 0.5, 1.0), "inside the angle envelope"),
    (ExperimentSpec("chirp", 3.0, 2.0, 0.5, 1.0, 1.0, 20.0), "exceeds the torque envelope"),
    (ExperimentSpec("chirp", 0.5, 2.0, 0.5, 1.0, 20.0, 10.0), "f_low < f_high"),
    (ExperimentSpec("chirp", 0.5, 2.0, 0.5, 1.0, 1.0, 400.0), "half the Nyquist"),
    (ExperimentSpec("release", 0.5, 2.0, 3.5, 1.0, 0.0, 40.0), "leaves the joint limits"),
    (ExperimentSpec("release", 0.5, 2.0, 0.5, 0.0, 0.0, 40.0), "duration must be > 0"),
    (ExperimentSpec("release", 0.5, 2.0, 0.5, 1.0, 0.0, math.nan), "finite"),
])
def test_a_request_outside_the_envelope_or_the_limits_is_refused_by_name(spec, needle):
    arm = Arm()
    arm.tick(2)
    assert arm.fw.start_experiment(spec) is CommandResult.REJECTED_VALUE
    assert needle in arm.fw.refusal and arm.fw.state is State.IDLE
    arm.tick(50)
    assert set(arm.torques) == {0.0}


def test_refused_outside_idle_and_without_a_torque_limit():
    arm = Arm()
    arm.tick(2)
    assert arm.fw.arm() is CommandResult.ACCEPTED
    arm.tick(3)
    assert arm.fw.start_experiment(STEP) is CommandResult.REJECTED_STATE  # RUNNING: not while regulating
    assert arm.fw.experiment is None
    none = Arm(limits=Limits(torque_limit_nm=None))
    none.tick(2)
    assert none.fw.start_experiment(STEP) is CommandResult.REJECTED_VALUE and "no torque limit" in none.fw.refusal
    fresh = Firmware(FirmwareConfig())
    fresh.boot()
    assert fresh.start_experiment(STEP) is CommandResult.REJECTED_VALUE and "not known yet" in fresh.refusal  # no hub sample yet


def test_leaving_the_envelope_stops_the_experiment_never_clips():
    arm = Arm()
    arm.tick(2)
    assert arm.fw.start_experiment(ExperimentSpec("step", 0.45, 2.0, 0.5, 2.0)) is CommandResult.ACCEPTED  # kp * 0.45 = 6.6 N m > 2
    arm.tick(10)
    assert arm.fw.state is State.IDLE and "exceed the torque envelope 2" in arm.fw.experiment_outcome
    assert set(arm.torques) == {0.0}  # stopped before any torque beyond the envelope went out
    slow = Arm()
    slow.tick(2)
    assert slow.fw.start_experiment(ExperimentSpec("release", 2.0, 2.0, 0.01, 3.0, 0.0, 1.0)) is CommandResult.ACCEPTED
    slow.tick(1000)
    assert slow.fw.state is State.IDLE and "beyond the angle envelope 0.01" in slow.fw.experiment_outcome
    stop = max(i for i, t in enumerate(slow.torques) if t != 0.0) + 1
    assert stop < 1000 and set(slow.torques[stop:]) == {0.0}  # torque off from the tick the hub left the envelope (it coasts)


def test_every_running_check_applies_during_an_experiment():
    arm = Arm()
    arm.tick(2)
    arm.fw.start_experiment(CHIRP)
    arm.tick(50)
    arm.extra = {"driver_fault": True}
    arm.tick(1)
    assert arm.fw.state is State.FAULT and arm.fw.faults & Fault.DRIVER_FAULT and arm.torques[-1] == 0.0
    assert arm.fw.experiment is None and arm.fw.experiment_outcome == "stopped in FAULT"
    e = Arm()
    e.tick(2)
    e.fw.start_experiment(CHIRP)
    e.tick(50)
    e.fw.estop()
    e.tick(1)
    assert e.fw.state is State.ESTOP and e.torques[-1] == 0.0 and e.fw.experiment is None


def test_the_request_frame_round_trips_and_is_e2e_protected():
    codec = Codec()
    fid, data = codec.encode(EXPERIMENT_MESSAGE, experiment_values(codec, CHIRP))
    rx = E2EReceiver(Codec(), Codec().messages_for("FIRMWARE"))
    name, v = rx.decode(fid, data)
    spec = experiment_spec(experiment_kinds(codec), v)
    assert name == EXPERIMENT_MESSAGE and spec.kind == "chirp" and spec.f_high_hz == 20.0 and spec.amplitude == pytest.approx(0.5)
    bad = bytes([data[0] ^ 1]) + data[1:]
    assert Codec().spec(EXPERIMENT_MESSAGE).e2e and E2EReceiver(Codec()).decode(fid, bad) is Drop.BAD_CRC


def test_the_virtual_rig_runs_them_in_turn_and_logs_every_frame(tmp_path):
    import can

    specs = parse_experiment("step:duration=0.5") + parse_experiment("release:duration=0.5,torque=0.5")  # the second refused
    run = run_experiments(load_rig(None), specs, tmp_path / "can.log")
    assert [(e["kind"], e["result"]) for e in run.experiments] == [("step", "ACCEPTED"), ("release", "REJECTED_VALUE")]
    assert run.experiments[0]["outcome"] == "completed" and "exceeds the torque envelope" in run.experiments[1]["outcome"]
    assert run.final_state == "IDLE"
    ids = [m.arbitration_id for m in can.LogReader(str(tmp_path / "can.log"))]
    assert ids.count(Codec().spec(EXPERIMENT_MESSAGE).frame_id) == 2


@pytest.mark.parametrize("argv, needle", [
    (["sim", "--experiment", "wobble"], "must be one of step, chirp, release or all"),
    (["sim", "--experiment", "chirp:f_top=3"], "is not KEY=VALUE"),
    (["sim", "--experiment", "step", "--direct"], "leave out --direct"),
    (["sim", "--experiment", "release:amplitude=5"], "ExperimentRequest.Amplitude = 5.0"),
    (["ctl", "experiment"], "experiment needs its kind"),
    (["ctl", "arm", "--amplitude", "1"], "go with `flexrig ctl experiment`"),
])
def test_bad_experiment_options_are_one_line_exit_2(argv, needle, capsys, tmp_path):
    assert main(argv + ["--out", str(tmp_path)] if argv[0] == "sim" else argv) == 2
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) == 1


def test_flexrig_sim_experiment_writes_the_log_and_the_summary(tmp_path, capsys):
    assert main(["sim", "--experiment", "step:duration=0.3", "--out", str(tmp_path), "--json"]) == 0
    summ = json.loads(capsys.readouterr().out)
    assert [(e["kind"], e["outcome"]) for e in summ["experiments"]] == [("step", "completed")]
    assert json.loads((tmp_path / "summary.json").read_text()) == summ and (tmp_path / "can.log").stat().st_size > 10_000


def test_ctl_experiment_is_answered_by_a_firmware_on_the_bus():
    """The operator's side against a firmware ticking on a python-can virtual bus (the safety
    boundary's bench, in a thread): the request goes once, the firmware arms for it."""
    import threading
    import time

    import can

    from flexrig.ctl import Operator, status_fields
    from tests.test_safety_boundary import Bench

    bench = Bench()
    stop = threading.Event()

    def loop():
        while not stop.is_set():
            bench.tick()
            time.sleep(0.0005)

    th = threading.Thread(target=loop, daemon=True)
    th.start()
    try:
        with can.Bus(interface="virtual", channel=bench.channel) as bus, Operator(bus) as op:
            st = status_fields(op.codec, op.experiment(ExperimentSpec("step", 0.1, 5.0, 0.5, 0.5), 5.0))
    finally:
        stop.set()
        th.join(10)
    assert st["ConfigResult"] == "ACCEPTED" and st["FwState"] in ("ARMED", "RUNNING")
