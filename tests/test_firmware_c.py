"""The C firmware (host build, double) back to back against the model: the same frames in, the
same frames out, byte for byte, every tick; and the same per-tick records bit for bit.

Vectors are recorded from the Python firmware in `flexrig sim`'s embedded runs (the paper's
five cases, every fault kind), then mutated (fuzzing) or extended with operator requests
(hypothesis); the model is replayed on the same frames wherever the stream was changed."""
from __future__ import annotations

import dataclasses
import random
import subprocess

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_c.engine import available

NO_C = available()
pytestmark = pytest.mark.skipif(bool(NO_C), reason=f"no C firmware here: {NO_C}")

from firmware_c.vectors import (Tick, Vector, first_difference, operator_frames, record_embedded, replay_c,  # noqa: E402
                                replay_model, same_records)
from flexrig.cli import build_parser, rig_from_args  # noqa: E402
from hal.codec import Codec, profile2_crc  # noqa: E402
from rig.injection import KINDS, Injection  # noqa: E402
from sim_plant.paper import CASES  # noqa: E402
from tests.test_cross_process import answering, ctl, flexrig, reaping, remote_bus  # noqa: E402,F401  (the cross-process fixtures)


def sim_rig(*args: str):
    return rig_from_args(build_parser().parse_args(["sim", *args]))


def assert_back_to_back(vec: Vector, expected: list | None = None, records: list | None = None) -> None:
    """C against the model: every transmitted frame and every record."""
    exp = expected if expected is not None else [tk.tx for tk in vec.ticks]
    got, c_records = replay_c(vec)
    assert not (msg := first_difference(exp, got, vec.ticks)), f"{vec.name}: {msg}"
    assert not (msg := same_records(records if records is not None else vec.records, c_records)), f"{vec.name}: {msg}"


_RECORDED: dict = {}


def recorded(name: str, rig, duration_s: float, injections: tuple = ()) -> Vector:
    key = (name, duration_s)
    if key not in _RECORDED:
        _RECORDED[key] = record_embedded(name, rig, duration_s, injections)
    return _RECORDED[key]


# ---- the paper's five cases -------------------------------------------------------------------
@pytest.mark.parametrize("case", list(CASES))
def test_paper_case_byte_identical(case):
    kp, kv, kf = CASES[case]
    vec = recorded(case, sim_rig("--kp", str(kp), "--kv", str(kv), "--kf", str(kf)), 10.0)
    assert len(vec.ticks) >= 10_000 and vec.records[-1].state == 3  # the tare, then the whole run, ending RUNNING
    assert_back_to_back(vec)


def test_replaying_the_model_reproduces_its_live_run():
    """The harness itself: the model replayed on the recorded frames sends what it sent live,
    so a replay's output is the model's answer to a changed stream."""
    vec = recorded("kf500", sim_rig(), 2.0)
    out, records = replay_model(vec)
    assert not first_difference([tk.tx for tk in vec.ticks], out, vec.ticks)
    assert not same_records(vec.records, records)


# ---- every fault kind -------------------------------------------------------------------------
@pytest.mark.parametrize("kind", sorted(KINDS))
def test_fault_kind_byte_identical(kind):
    base = recorded("healthy", sim_rig("--duration", "1.2"), 1.2)
    inj = (Injection(kind, 0.4, 0.3),) if kind != "estop" else (Injection("estop", 0.5),)
    vec = record_embedded(kind, sim_rig("--duration", "1.2"), 1.2, inj)
    assert [tk.rx for tk in vec.ticks] != [tk.rx for tk in base.ticks]  # the fault reached the firmware's frames
    assert_back_to_back(vec)


def test_channel_fade_and_recovery_byte_identical():
    """A strain loss in RUNNING: DEGRADED, the term fading over 50 ms, back after 200 ms."""
    vec = record_embedded("strain-loss", sim_rig("--duration", "1.5"), 1.5, (Injection("strain-loss", 0.3, 0.2),))
    flags = [r.faults for r in vec.records]
    assert any(f & 0x200 for f in flags) and flags[-1] == 0  # degraded, then recovered
    assert_back_to_back(vec)


# ---- fuzzed frame streams ---------------------------------------------------------------------
def _sealed_random(rng: random.Random, codec: Codec) -> tuple:
    """A frame of a random DBC message with random signal bytes and a correct CRC (an
    ExperimentRequest excepted: the C firmware refuses every experiment where the model may run a
    forged one; test_an_experiment_request_is_refused_by_name_in_c_and_run_by_the_model covers it)."""
    spec = rng.choice([s for s in codec.by_id.values() if s.name != "ExperimentRequest"])
    data = bytearray(rng.getrandbits(8) for _ in range(spec.length))
    if spec.e2e:
        data[0] = profile2_crc(data, spec.data_id)
    return (spec.frame_id, bytes(data), False, False, False, False)


def _garbage(rng: random.Random) -> tuple:
    ext = rng.random() < 0.2
    fd = rng.random() < 0.1
    n = rng.choice([0, 1, 2, 4, 6, 7, 8, 12, 64]) if fd else rng.randint(0, 8)
    return (rng.getrandbits(29 if ext else 11), bytes(rng.getrandbits(8) for _ in range(n)), ext, rng.random() < 0.1,
            rng.random() < 0.05, fd)


def fuzz(vec: Vector, seed: int, rate: float) -> Vector:
    """The recorded stream with frames flipped, dropped, repeated, forged (valid CRC, random
    content), garbage added, and the torque send failing in runs of ticks."""
    rng = random.Random(seed)
    codec = Codec()
    ticks = []
    fail_left = 0
    for tk in vec.ticks:
        rx = []
        for f in tk.rx:
            r = rng.random()
            if r < rate * 0.3:
                continue  # lost
            if r < rate * 0.6 and f[1]:
                b = bytearray(f[1])
                b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
                f = (f[0], bytes(b), *f[2:])
            rx.append(f)
            if rng.random() < rate * 0.2:
                rx.append(f)  # repeated
        while rng.random() < rate:
            rx.insert(rng.randint(0, len(rx)), _sealed_random(rng, codec) if rng.random() < 0.6 else _garbage(rng))
        if fail_left == 0 and rng.random() < rate * 0.05:
            fail_left = rng.randint(1, 6)
        ticks.append(Tick(tk.t, tk.period, rx, [], fail_left == 0))
        fail_left = max(0, fail_left - 1)
    return Vector(f"{vec.name}-fuzz{seed}", vec.rig, ticks)


@pytest.mark.parametrize("seed,rate", [(1, 0.02), (2, 0.1), (3, 0.3), (4, 0.6)])
def test_fuzzed_stream_byte_identical(seed, rate):
    vec = fuzz(recorded("kf500", sim_rig(), 2.0), seed, rate)
    model_said, c_said = [], []
    expected, records = replay_model(vec, model_said)
    assert len({r.state for r in records}) >= 2  # the fuzz moved the state machine
    assert_back_to_back(vec, expected, records)
    replay_c(vec, said=c_said)
    for k, (a, b) in enumerate(zip(model_said, c_said)):  # the same reasons and refusals, in the same words
        assert a == b, f"tick {k}: the model says {a}, the C {b}"
    assert any(r.faults for r in records)


def _lying_encoder(vec: Vector, k0: int, ticks: int, change, message: str = "MotorFeedback") -> Vector:
    """The recorded stream with a device's samples (the hub driver's by default) from tick k0 on
    changed by change(values, tick), each re-sealed with its own AliveCounter (a device that lies,
    not a corrupted frame)."""
    codec = Codec()
    spec = codec.spec(message)
    out = []
    for k, tk in enumerate(vec.ticks):
        rx = list(tk.rx)
        if k0 <= k < k0 + ticks:
            for j, f in enumerate(rx):
                if f[0] == spec.frame_id:
                    v = spec.message.decode(f[1], decode_choices=False)
                    codec.set_counter(message, int(v.pop("AliveCounter")))
                    v.pop("CRC")
                    rx[j] = operator_frames(codec, message, change(v) if change.__code__.co_argcount == 1 else change(v, k))
        out.append(Tick(tk.t, tk.period, rx, [], True))
    return Vector(vec.name + "-lying", vec.rig, out)


@pytest.mark.parametrize("what", ["jump", "too-fast", "outside"])
def test_implausible_hub_samples_byte_identical(what):
    """The safety boundary's plausibility checks, in the same ticks, flags and words."""
    change = {"jump": lambda v: dict(v, EncoderAngle=v["EncoderAngle"] + 0.5),
              "too-fast": lambda v: dict(v, HubVelocity=20.0),
              "outside": lambda v: dict(v, EncoderAngle=3.5)}[what]
    vec = _lying_encoder(recorded("kf500", sim_rig(), 2.0), 800, 5, change)
    model_said, c_said = [], []
    expected, records = replay_model(vec, model_said)
    assert records[-1].state == 4 and records[-1].faults & 0x2  # FAULT, ENCODER_INVALID latched
    assert model_said[-1][0]  # with its reason in words
    assert_back_to_back(vec, expected, records)
    replay_c(vec, said=c_said)
    assert model_said == c_said


def test_arming_outside_the_joint_limits_is_refused_alike():
    """A hub at rest outside the joint limits (but inside the margin): the arm is refused, in the same words."""
    vec = _lying_encoder(recorded("kf500", sim_rig(), 2.0), 0, 2000, lambda v: dict(v, EncoderAngle=3.25, HubVelocity=0.0))
    model_said, c_said = [], []
    expected, records = replay_model(vec, model_said)
    assert records[-1].state == 1 and "outside the joint limits" in model_said[-1][1]
    assert_back_to_back(vec, expected, records)
    replay_c(vec, said=c_said)
    assert model_said == c_said


def _alike(vec: Vector) -> list:
    """Model and C on the stream: frames, records and words the same; returns the model's words."""
    model_said, c_said = [], []
    expected, records = replay_model(vec, model_said)
    assert_back_to_back(vec, expected, records)
    replay_c(vec, said=c_said)
    assert model_said == c_said
    return model_said, records


@pytest.mark.parametrize("what,refusal", [("offset", "exceeds zero_max_offset_f"), ("spread", "exceeds zero_max_spread_f"),
                                          ("moving", "the hub moved at")])
def test_refused_tare_byte_identical(what, refusal):
    """A sensor offset beyond a working sensor's, a noisy (or moving) arm, a moving hub during the
    tare window: the arm is refused with the tare's reason, in the same ticks and words."""
    vec = recorded("kf500", sim_rig(), 2.0)
    if what == "moving":
        vec = _lying_encoder(vec, 50, 20, lambda v: dict(v, HubVelocity=0.2))
    else:
        change = (lambda v: dict(v, Strain0=v["Strain0"] + 2500.0)) if what == "offset" else \
            (lambda v, k: dict(v, Strain0=v["Strain0"] + (100.0 if k % 2 else -100.0)))
        vec = _lying_encoder(vec, 0, 200, change, "StrainSample")
    said, records = _alike(vec)
    assert records[-1].state == 1 and refusal in said[-1][1]


def test_drift_and_a_zero_request_byte_identical():
    """RUNNING with the hub still, the strain's zero creeps beyond drift_limit_f: CHANNEL_DRIFT,
    the channel out of service; then a disarm, a ZERO request in IDLE, and a new arm."""
    vec = recorded("kf500", sim_rig(), 2.0)
    held = []
    vec = _lying_encoder(vec, 400, 2000, lambda v: dict(v, EncoderAngle=(held or held.append(v["EncoderAngle"]) or held)[0],
                                                        HubVelocity=0.0))  # the hub stops where it is (and stays)
    vec = _lying_encoder(vec, 400, 2000, lambda v: dict(v, Strain0=v["Strain0"] + 60.0), "StrainSample")
    op = Codec()
    op.set_counter("OperatorCommand", 1)  # the run's ARM at t = 0 was counter 0
    vec.ticks[1900].rx.append(operator_frames(op, "OperatorCommand", {"Request": 2, "Setpoint": 0.0}))  # disarm
    vec.ticks[1910].rx.append(operator_frames(op, "OperatorCommand", {"Request": 5, "Setpoint": 0.0}))  # zero
    vec.ticks[2150].rx.append(operator_frames(op, "OperatorCommand", {"Request": 1, "Setpoint": 0.0}))  # arm
    said, records = _alike(vec)
    assert any(r.faults & 0x400 for r in records[:1900])  # CHANNEL_DRIFT while RUNNING
    assert records[-1].state in (2, 3) and not records[-1].faults & 0x400  # re-zeroed and armed again


def test_gains_for_a_channel_not_fitted_are_rejected_alike():
    """A staged kf for a channel the rig has not fitted makes the whole set a wrong request
    (REJECTED_VALUE); staged zeros do not."""
    vec = recorded("kf500", sim_rig(), 2.0)  # one channel
    op = Codec()
    op.set_counter("OperatorCommand", 1)  # the run's ARM at t = 0 was counter 0
    for k, (name, values) in [(300, ("OperatorCommand", {"Request": 2, "Setpoint": 0.0})),
                              (310, ("GainConfigKf", {"Kf1": 100.0, "Kf2": 0.0})), (320, ("GainConfig", {"Kp": 20.0, "Kv": 5.0, "Kf0": 300.0})),
                              (400, ("GainConfigKf", {"Kf1": 0.0, "Kf2": 0.0})), (410, ("GainConfig", {"Kp": 20.0, "Kv": 5.0, "Kf0": 300.0}))]:
        vec.ticks[k].rx.append(operator_frames(op, name, values))
    expected, records = replay_model(vec)
    assert_back_to_back(vec, expected, records)
    spec = Codec().spec("FwStatus")
    results = {k: spec.message.decode(d)["ConfigResult"] for k in (390, 490) for fid, d in expected[k] if fid == spec.frame_id}
    assert str(results[390]) == "REJECTED_VALUE" and str(results[490]) == "ACCEPTED"


def test_square_root_is_pythons():
    """The tare's spread: the C's integer square root is correctly rounded (math.sqrt's value) on
    random doubles of every magnitude, subnormals, exact squares and their neighbours."""
    import ctypes
    import math
    import struct

    from firmware_c.engine import library

    lib = library()
    lib.fw_sqrt_wide.restype = ctypes.c_double
    lib.fw_sqrt_wide.argtypes = [ctypes.c_double]
    rng = random.Random(5)
    xs = [struct.unpack("<d", struct.pack("<Q", rng.getrandbits(63)))[0] for _ in range(20000)]
    xs += [rng.random() * 10 ** rng.randint(-12, 12) for _ in range(20000)]
    xs += [float(k * k) for k in range(1, 2000)] + [math.nextafter(float(k * k), 0) for k in range(1, 2000)] + [5e-324, 2.2e-308, 1.7e308]
    xs = [x for x in xs if math.isfinite(x)]
    bad = [(x, lib.fw_sqrt_wide(x), math.sqrt(x)) for x in xs if lib.fw_sqrt_wide(x) != math.sqrt(x)]
    assert not bad, bad[:3]


def test_fuzzed_two_channel_stream_byte_identical():
    """Two channels (strain + tip acceleration), fuzzed: GainConfigKf staging, the second source."""
    rig = sim_rig("--feedback", "strain:0:500", "--feedback", "acceleration:1.0:2", "--duration", "1.0")
    vec = fuzz(record_embedded("two-channel", rig, 1.0), 7, 0.3)
    expected, records = replay_model(vec)
    assert_back_to_back(vec, expected, records)


# ---- hypothesis: gains, noise, quantization, setpoints, requests --------------------------
REQUESTS = st.one_of(
    st.tuples(st.just("OperatorCommand"), st.fixed_dictionaries({"Request": st.integers(0, 15), "Setpoint": st.floats(-3.2768, 3.2767)})),
    st.tuples(st.just("GainConfig"), st.fixed_dictionaries({"Kp": st.floats(0, 655.35), "Kv": st.floats(0, 655.35), "Kf0": st.floats(0, 6553.5)})),
    st.tuples(st.just("GainConfigKf"), st.fixed_dictionaries({"Kf1": st.floats(0, 6553.5), "Kf2": st.floats(0, 6553.5)})),
    st.tuples(st.just("EStop"), st.fixed_dictionaries({"EStopActive": st.integers(0, 1)})),
)


@settings(max_examples=12)
@given(kp=st.floats(1.0, 60.0), kv=st.floats(0.5, 20.0), kf=st.floats(0.0, 2000.0), theta_f=st.floats(-1.5, 1.5),
       noise=st.floats(0.0, 50.0), adc=st.sampled_from([0.1, 1.0, 5.0]), accumulation=st.sampled_from(["increment", "rectangular"]),
       requests=st.lists(st.tuples(st.integers(0, 499), REQUESTS), max_size=12))
def test_hypothesis_cases_byte_identical(kp, kv, kf, theta_f, noise, adc, accumulation, requests):
    rig = sim_rig(f"--kp={kp!r}", f"--kv={kv!r}", f"--kf={kf!r}", f"--theta-f={theta_f!r}", "--accumulation", accumulation,
                  "--duration", "0.5")  # (the = form: argparse reads "-0.5" after a space as an option)
    if rig.strain_gauges:
        rig = dataclasses.replace(rig, strain_gauges=(dataclasses.replace(rig.strain_gauges[0], noise_ustrain=noise, adc_step_ustrain=adc),))
    vec = record_embedded("hyp", rig, 0.5)
    assert_back_to_back(vec)  # the live run
    op = Codec()
    op.set_counter("OperatorCommand", 1)  # the run's ARM at t = 0 was counter 0
    for k, (name, values) in sorted(requests, key=lambda r: r[0]):
        vec.ticks[k].rx.append(operator_frames(op, name, values))  # an operator's requests, mid-run
    expected, records = replay_model(vec)
    assert_back_to_back(vec, expected, records)


# ---- the build's promises ---------------------------------------------------------------------
def test_firmware_references_no_libc():
    """No dynamic memory, no libc in the firmware: the library's undefined symbols are only the C
    runtime's own hooks."""
    from firmware_c.build import host_library

    out = subprocess.run(["nm", "-D", "--undefined-only", str(host_library())], capture_output=True, text=True, check=True).stdout
    names = {line.split()[-1].split("@")[0] for line in out.splitlines() if line.strip()}
    assert names <= {"__cxa_finalize", "__gmon_start__", "_ITM_deregisterTMCloneTable", "_ITM_registerTMCloneTable"}, names


# ---- the host engine: flexrig sim / firmware --engine c -----------------------------------------
def test_sim_engine_c_gives_the_model_run_bytes_and_all(tmp_path):
    """`flexrig sim --engine c` with a fault: the same summary (engine and wall time aside), the
    same candump log byte for byte, the same telemetry (timing columns aside)."""
    import csv
    import json

    from flexrig.cli import main

    outs = {}
    for engine in ("auto", "c"):
        out = tmp_path / engine
        assert main(["sim", "--engine", engine, "--duration", "1.5", "--fault", "strain-loss@0.5:0.2", "--json", "--out", str(out)]) == 0
        outs[engine] = out
    py, c = (json.loads((outs[e] / "summary.json").read_text()) for e in ("auto", "c"))
    assert c["engine"] == "c" and py["engine"] == "python" and c["final_state"] == "RUNNING"
    assert c["faults"]["detected"] and c["frames_received"] > 5000
    drop = {"engine", "wall_s", "out_dir", "peak_rss_mb"}  # (the process's peak so far: both runs are in this one)
    assert {k: v for k, v in py.items() if k not in drop} == {k: v for k, v in c.items() if k not in drop}
    assert (outs["auto"] / "can.log").read_bytes() == (outs["c"] / "can.log").read_bytes()
    rows = [[r[:-3] for r in csv.reader(open(outs[e] / "telemetry.csv"))] for e in ("auto", "c")]
    assert rows[0] == rows[1] and len(rows[0]) > 1501  # the tare window, then 1.5 s


def test_firmware_process_engine_c_regulates_and_answers_the_operator(remote_bus, tmp_path):
    """`flexrig firmware --engine c` as its own process against `flexrig rig`, through
    python-can-remote on 127.0.0.1, driven by `flexrig ctl`."""
    import json

    import can
    import cantools

    from hal.codec import DEFAULT_DBC

    summary = tmp_path / "rig.json"
    rig = flexrig("rig", *remote_bus, "--duration", "2", "--summary", str(summary))
    fw = flexrig("firmware", "--engine", "c", *remote_bus, "--duration", "2", "--log", str(tmp_path / "fw.log"))
    with reaping(rig, fw):
        answering(remote_bus)
        r = ctl(remote_bus, "setpoint", "9.0")  # outside the joint limits
        assert r.returncode == 1 and json.loads(r.stdout)["ConfigResult"] == "REJECTED_VALUE"
        r = ctl(remote_bus, "arm")
        assert r.returncode == 0 and json.loads(r.stdout)["ConfigResult"] == "ACCEPTED", r.stdout + r.stderr
        r = ctl(remote_bus, "gains", "--kp", "10", "--kv", "5", "--kf", "100")  # gains outside IDLE
        assert r.returncode == 1 and json.loads(r.stdout)["ConfigResult"] == "REJECTED_STATE", r.stdout + r.stderr
        fw_out, fw_err = fw.communicate(timeout=180)
        rig.communicate(timeout=60)
    assert fw.returncode == 0, fw_err
    f = json.loads(fw_out)
    assert f["final_state"] == "RUNNING" and f["frames_dropped"] == 0 and f["frames_received"] > 1000
    s = json.loads(summary.read_text())
    assert abs(s["final_theta_rad"] - 0.5) < 0.02
    cmd = cantools.database.load_file(str(DEFAULT_DBC)).get_message_by_name("TorqueCommand")
    sent = [m for m in can.LogReader(str(tmp_path / "fw.log")) if m.arbitration_id == cmd.frame_id]
    assert all(m.data[0] == profile2_crc(bytes(m.data), 32) for m in sent)  # every C frame sealed
    assert [cmd.decode(m.data)["DriveEnable"] for m in sent[-3:]] == [0, 0, 0]  # the C's safe stop
    counters = [m.data[1] & 15 for m in sent]
    assert all((b - a) & 15 == 1 for a, b in zip(counters, counters[1:]))  # one AliveCounter sequence to the end


def test_engine_c_without_a_compiler_is_one_line_exit_2(tmp_path):
    import os
    import sys

    env = dict(os.environ, CC=str(tmp_path / "no-such-cc"))
    r = subprocess.run([sys.executable, "-m", "flexrig", "sim", "--engine", "c", "--duration", "0.1", "--out", str(tmp_path / "o")],
                       capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "C compiler" in r.stderr, r.stderr


def test_an_experiment_request_is_refused_by_name_in_c_and_run_by_the_model():
    """Issue 18's experiments run in the Python model only: in IDLE the C firmware answers an
    ExperimentRequest REJECTED_UNSUPPORTED (its own ConfigResult, by name) and stays IDLE with the
    torque off, where the model takes it and arms; outside IDLE both answer REJECTED_STATE, byte
    for byte (the bytes are the same up to the request in IDLE)."""
    from hal.firmware_io import EXPERIMENT_MESSAGE, experiment_values
    from firmware_model.experiment import ExperimentSpec

    vec = recorded("kf500", sim_rig(), 2.0)
    vec = dataclasses.replace(vec, ticks=[dataclasses.replace(tk, rx=list(tk.rx)) for tk in vec.ticks])
    op = Codec()
    op.set_counter("OperatorCommand", 1)  # the run's ARM at t = 0 was counter 0
    spec = ExperimentSpec("step", 0.1, 5.0, 0.5, 1.0)
    vec.ticks[200].rx.append(operator_frames(op, EXPERIMENT_MESSAGE, experiment_values(op, spec)))  # while RUNNING: REJECTED_STATE in both
    vec.ticks[300].rx.append(operator_frames(op, "OperatorCommand", {"Request": 2, "Setpoint": 0.0}))  # disarm: IDLE
    vec.ticks[320].rx.append(operator_frames(op, EXPERIMENT_MESSAGE, experiment_values(op, spec)))
    said: list = []
    model_out, model_records = replay_model(vec, said)
    c_out, c_records = replay_c(vec)
    assert not first_difference(model_out[:320], c_out[:320], vec.ticks)
    status = Codec().spec("FwStatus")
    answer = lambda out: [str(status.message.decode(d)["ConfigResult"]) for k in range(321, 400) for fid, d in out[k] if fid == status.frame_id]  # noqa: E731
    assert set(answer(c_out)) == {"REJECTED_UNSUPPORTED"}
    running = [str(status.message.decode(d)["ConfigResult"]) for k in range(201, 290) for fid, d in c_out[k] if fid == status.frame_id]
    assert set(running) == {"REJECTED_STATE"}  # (and the model's bytes the same: the prefix above)
    assert {r.state for r in c_records[321:]} == {1} and {r.tau_nm for r in c_records[321:]} == {0.0}
    # the model takes it as an experiment and arms for it: the recorded arm still swings, so its tare refuses
    assert set(answer(model_out)) == {"REJECTED_NOT_READY"} and "the hub moved" in said[321][1]
