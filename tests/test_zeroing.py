"""Sensor zeroing (tare) before RUNNING and the drift watch while RUNNING (Lemma 1 needs f_i = 0
at rest): the offset a real bridge has is removed, a moving arm or a broken sensor refuses the
arm, drift raises CHANNEL_DRIFT and then takes the channel out."""
import math

import can
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from firmware_model import CommandResult, Fault, FirmwareConfig, State
from firmware_model.zeroing import ZeroState
from flexrig.rigfile import load_rig, rig_from_dict
from flexrig.simrun import run_embedded
from hal.codec import Codec
from sim_plant import BeamParams, build_model
from sim_plant.direct import run_direct
from sim_plant.trajectory import metrics

from .strategies import budget
from .test_safety_boundary import Bench

RIG = load_rig(None)
C_M = RIG.strain_gauges[0].neutral_axis_m  # f = strain / c: 1 microstrain is 1e-3 1/m at c = 1 mm
USTRAIN = 1e-6 / C_M
MODEL = build_model(BeamParams(), "amm", 4)
PAPER = {"theta_settle_s": 1.01, "tip_settle_s": 0.95, "tip_overshoot_pct": 0.56}  # the paper study's kf500 row (README)


def gauge(**kw):
    return rig_from_dict({"strain_gauges": [kw]})


@pytest.fixture(scope="module")
def ideal():
    return metrics(run_embedded(gauge(bias_ustrain=0.0, drift_ustrain_per_s=0.0), 6.0).trajectory)


@pytest.mark.parametrize("bias,drift,noise", [(1900.0, 1.0, 1.0), (-1900.0, -1.5, 2.0)])
def test_offsets_up_to_the_sane_limit_and_drift_within_the_threshold_keep_the_paper_case(ideal, bias, drift, noise):
    r = run_embedded(gauge(bias_ustrain=bias, drift_ustrain_per_s=drift, noise_ustrain=noise), 6.0)
    fw = r.firmware
    assert fw.state is State.RUNNING and fw.zeroing.state is ZeroState.ZEROED and not fw.faults
    assert fw.zeroing.offsets[0] == pytest.approx(bias * USTRAIN, abs=3 * noise * USTRAIN / math.sqrt(fw.config.zero_ticks) + 0.05 * USTRAIN)
    m = metrics(r.trajectory)
    # the tolerances the ideal sensors meet (tests/test_cli.py, tests/test_paper_study.py)
    assert m["tip_overshoot_pct"] < 2.0 and m["final_theta_error"] < 0.01
    for k in ("theta_settle_s", "tip_settle_s"):
        assert m[k] == pytest.approx(ideal[k], abs=0.01) and m[k] == pytest.approx(PAPER[k], abs=0.05)
    assert m["tip_overshoot_pct"] == pytest.approx(ideal["tip_overshoot_pct"], abs=0.1)


def test_without_zeroing_the_same_bias_spoils_the_strain_feedback(ideal):
    """The issue's table: 100 microstrain of bias, not zeroed, and the tip overshoots by about 30 %."""
    rig = rig_from_dict({"strain_gauges": [{"bias_ustrain": 100.0, "drift_ustrain_per_s": 0.0}], "firmware": {"zero_window_s": 0.0}})
    m = metrics(run_embedded(rig, 6.0).trajectory)
    assert m["tip_overshoot_pct"] > 20.0 and m["final_theta_error"] > 10 * ideal["final_theta_error"]


def test_the_offsets_are_reported_on_the_bus_and_in_the_summary(tmp_path, capsys):
    from flexrig.cli import main

    assert main(["sim", "--out", str(tmp_path), "--duration", "1", "--json"]) == 0
    import json

    s = json.loads(capsys.readouterr().out)
    assert s["zero_state"] == "ZEROED" and s["zero_offsets"][0] == pytest.approx(RIG.strain_gauges[0].bias_ustrain * USTRAIN, abs=1e-6)
    assert s["regulation_start_s"] == pytest.approx(RIG.firmware.zero_window_s)
    db = Codec().db
    msg = db.get_message_by_name("FwZero")
    frames = [msg.decode(m.data) for m in can.LogReader(str(tmp_path / "can.log")) if m.arbitration_id == msg.frame_id]
    assert str(frames[0]["ZeroState"]) == "ZEROING" and str(frames[-1]["ZeroState"]) == "ZEROED"
    assert frames[-1]["ZeroOffset0"] == pytest.approx(s["zero_offsets"][0], abs=1e-4)
    assert str(frames[-1]["ZeroOffset1"]) == "NOT_AVAILABLE"  # one channel


# ---- refusals -----------------------------------------------------------------------------------
def arm_and_wait(b: Bench, **devices):
    b.tick(**devices)
    assert b.fw.arm() is CommandResult.ACCEPTED
    for _ in range(b.fw.config.zero_ticks + 5):
        b.tick(**devices)
        if b.fw.state is not State.ARMED:
            break
    return b.fw


@pytest.mark.parametrize("devices,state,needle", [
    ({"thetadot": 0.2}, ZeroState.REFUSED_MOVING, "moved"),
    ({"strain": 2500.0}, ZeroState.REFUSED_OFFSET, "broken or unbalanced"),
])
def test_arming_is_refused_when_the_arm_moves_or_the_offset_is_insane(devices, state, needle):
    b = Bench()
    try:
        fw = arm_and_wait(b, **devices)
        assert fw.state is State.IDLE and fw.last_result is CommandResult.REJECTED_NOT_READY and fw.faults == Fault.NONE
        assert fw.zeroing.state is state and needle in fw.refusal
    finally:
        b.close()


def test_arming_is_refused_when_the_spread_is_too_large():
    b = Bench()
    rng = np.random.default_rng(1)
    try:
        b.tick()
        assert b.fw.arm() is CommandResult.ACCEPTED
        while b.fw.state is State.ARMED:
            b.tick(strain=float(np.round(rng.normal(0.0, 100.0), 1)))  # 100 microstrain RMS: a loose gauge
        assert b.fw.zeroing.state is ZeroState.REFUSED_SPREAD and "spread" in b.fw.refusal
    finally:
        b.close()


def test_zero_request_in_idle_only_and_offsets_never_change_while_running():
    b = Bench()
    try:
        b.tick(strain=40.0)
        b.op.send("OperatorCommand", {"Request": 5, "Setpoint": 0.0})  # ZERO, as `flexrig ctl zero`
        for _ in range(b.fw.config.zero_ticks + 2):
            b.tick(strain=40.0)
        assert b.fw.last_result is CommandResult.ACCEPTED and b.fw.zeroing.state is ZeroState.ZEROED
        assert b.fw.zeroing.offsets[0] == pytest.approx(40.0 * USTRAIN)
        b.running()  # arming zeroes again (at 5 microstrain)
        offsets = b.fw.zeroing.offsets
        b.op.send("OperatorCommand", {"Request": 5, "Setpoint": 0.0})
        for _ in range(50):
            b.tick(strain=25.0)
        assert b.fw.last_result is CommandResult.REJECTED_STATE and b.fw.zeroing.offsets == offsets
    finally:
        b.close()


# ---- drift ------------------------------------------------------------------------------------
def test_drift_beyond_each_threshold_raises_the_flag_then_takes_the_channel_out(tmp_path):
    rate = 5.0  # microstrain/s: the warn threshold (20) after 4 s, the limit (50) after 10 s
    log = tmp_path / "can.log"
    r = run_embedded(gauge(drift_ustrain_per_s=rate), 13.0, log_path=log)
    assert r.firmware.state is State.RUNNING  # joint PD on, as for any channel out of service
    msg = Codec().db.get_message_by_name("FwStatus")
    on_bus = [(m.timestamp - r.start_s, msg.decode(m.data, decode_choices=False)) for m in can.LogReader(str(log))
              if m.arbitration_id == msg.frame_id]
    warn = RIG.firmware.gains.channels[0].drift_warn_f / (rate * USTRAIN)
    limit = RIG.firmware.gains.channels[0].drift_limit_f / (rate * USTRAIN)
    block = RIG.firmware.drift_window_s

    def flags(t0, t1):
        return [(int(v["FaultFlags"]), int(v["ActiveChannels"])) for t, v in on_bus if t0 <= t <= t1]

    assert all(not f & Fault.CHANNEL_DRIFT and a == 1 for f, a in flags(0.0, warn - 0.5 * block))  # block means lag the drift by half a block
    assert all(f & Fault.CHANNEL_DRIFT and f & Fault.DEGRADED and a == 1 for f, a in flags(warn + 1.5 * block, limit - 0.5 * block))
    out = flags(limit + 1.5 * block, 13.0)
    assert out and all(f & Fault.CHANNEL_DRIFT and a == 0 for f, a in out)
    assert abs(r.trajectory.theta[-1] - 0.5) < 0.01


# ---- the equilibrium, for any offset ----------------------------------------------------------
@budget(6)
@given(bias=st.floats(-1.9, 1.9), sigma=st.sampled_from([0.0, 1e-3, 3e-3]), seed=st.integers(0, 2**16))
def test_for_any_offset_zeroing_restores_the_offset_free_loop(bias, sigma, seed):
    """f = true + bias + noise.  The tare's estimate is off by the window's mean noise only,
    |r| <= 4 sigma / sqrt(N) (4 sigma of a mean of N samples), and the zeroed loop is the loop
    with no offset at all, sample for sample: so its equilibrium is the offset-free one, theta_f up
    to kp e = -kf r I (I the final accumulator, r the residual above)."""

    def sensor(b):
        rng = np.random.default_rng(seed)  # the same noise in both runs
        return lambda theta, thetadot, f: (theta, thetadot, tuple(x + b + sigma * rng.standard_normal() for x in f))

    cfg = FirmwareConfig()
    run, clean = run_direct(MODEL, cfg, 3.0, sensor=sensor(bias)), run_direct(MODEL, cfg, 3.0, sensor=sensor(0.0))
    assert run.firmware.state is State.RUNNING and run.firmware.zeroing.state is ZeroState.ZEROED
    r_max = 4 * sigma / math.sqrt(cfg.zero_ticks)
    assert abs(run.firmware.zeroing.offsets[0] - bias) <= r_max + 1e-12
    np.testing.assert_allclose(run.trajectory.X, clean.trajectory.X, rtol=0, atol=1e-9)  # the offset is gone
    assert abs(clean.firmware.zeroing.offsets[0]) <= r_max + 1e-15  # the offset-free run's residual: its noise mean


def test_ctl_zero_asks_for_a_tare_and_reports_its_outcome():
    """`flexrig ctl zero`'s Operator against a firmware ticking in a thread (the devices at 40
    microstrain): ACCEPTED, then FwZero shows the window running and then ZEROED."""
    import threading

    from flexrig.ctl import Operator, status_fields

    b = Bench()
    stop = threading.Event()

    def run():
        while not stop.is_set():
            b.tick(strain=40.0)

    th = threading.Thread(target=run, daemon=True)
    th.start()
    try:
        op = Operator(b.buses[2])  # the operator's bus (the bench's own operator port is not read here)
        st = status_fields(op.codec, op.zero(timeout_s=10.0))
        assert st["ConfigResult"] == "ACCEPTED" and st["ZeroState"] == "ZEROED"
        assert st["ZeroOffset0"] == pytest.approx(40.0 * USTRAIN, abs=1e-4)
    finally:
        stop.set()
        th.join(5)
        b.close()
