"""Full-history definitions of the run metrics, written independently of sim_plant.metrics (which
computes them online, sample by sample): the oracle the online metrics are tested against, and
array tools for the tests."""
from __future__ import annotations

import numpy as np


def settle_time(t: np.ndarray, err: np.ndarray, band: float) -> float:
    """Earliest time after which |err| <= band until the end (the end time if it never settles
    before the last sample, 0 if always inside)."""
    outside = np.nonzero(np.abs(err) > band)[0]
    if outside.size == 0:
        return float(t[0])
    return float(t[min(outside[-1] + 1, len(t) - 1)])


def max_increase(v: np.ndarray) -> float:
    """max over t of V(t) - min_{s <= t} V(s): how far V ever climbs above its running minimum."""
    return float(np.max(v - np.minimum.accumulate(v)))


def overshoot_pct(angle: np.ndarray, target: float) -> float:
    if target == 0:
        return 0.0
    return float(max(0.0, np.max(angle / target) - 1.0) * 100.0)


def full_history_metrics(tr) -> dict[str, float]:
    tf = tr.theta_f
    band = 0.02 * abs(tf)
    tip = tr.tip_angle
    return {
        "theta_settle_s": settle_time(tr.t, tr.theta - tf, band),
        "tip_settle_s": settle_time(tr.t, tip - tf, band),
        "tip_overshoot_pct": overshoot_pct(tip, tf),
        "peak_base_strain": float(np.max(np.abs(tr.base_strain))),
        "peak_torque": float(np.max(np.abs(tr.tau))),
        "final_theta_error": float(abs(tr.theta[-1] - tf)),
        "lyapunov_max_increase": max_increase(tr.lyapunov),
    }


def running_index(run) -> int:
    """The first of a run's firmware records in RUNNING (regulation's first tick)."""
    from firmware_model import State

    return next(i for i, rec in enumerate(run.firmware.records) if rec.state == State.RUNNING)


def assert_regulates_alike(reference, run, codec, gains) -> None:
    """Two runs of the same rig through different drivers regulate alike from their first RUNNING
    tick: they differ by the reference's DBC quantization only (a vendor driver's signals are
    float32), the hub angle by less than one encoder step, the torque by what the PD makes of one
    angle and one velocity step (twice) and one torque step."""
    a, b = running_index(reference), running_index(run)
    n = min(len(reference.firmware.records) - a, len(run.firmware.records) - b)
    ref, got = reference.firmware.records[a:a + n], run.firmware.records[b:b + n]
    enc, vel, tq = (codec.resolution(m, s) for m, s in (("MotorFeedback", "EncoderAngle"), ("MotorFeedback", "HubVelocity"),
                                                         ("TorqueCommand", "TorqueCmd")))
    assert np.max(np.abs(np.array([x.theta_rad for x in ref]) - [x.theta_rad for x in got])) < enc
    assert np.max(np.abs(np.array([x.tau_nm for x in ref]) - [x.tau_nm for x in got])) < 2 * (gains.kp_nm_per_rad * enc + gains.kv_nms_per_rad * vel) + tq
