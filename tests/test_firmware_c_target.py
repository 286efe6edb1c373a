"""The C firmware's target build (float, Cortex-M4F) under qemu-system-arm on recorded vectors,
against the host build (double, itself byte-identical to the model): the same states and flags
every tick, every frame's discrete fields equal, each signal within the float32 bound derived in
firmware_c/bounds.py (in LSBs, per tick), and the discrete identity within its bound.

Marked `target` (left out of the default run; `.ci/run` runs it after the suite, installing the
toolchain and QEMU with apt where missing): `.venv/bin/python -m pytest -m target tests/test_firmware_c_target.py`."""
from __future__ import annotations

import math

import pytest

from firmware_c.engine import available
from firmware_c.target import missing_tools

pytestmark = [pytest.mark.target,
              pytest.mark.skipif(bool(available() or missing_tools()), reason=f"target build impossible here: {available() or missing_tools()}")]

from firmware_c import bounds, target  # noqa: E402
from firmware_c.vectors import operator_frames, record_embedded, replay_c  # noqa: E402
from hal.codec import Codec  # noqa: E402
from rig.injection import KINDS, Injection  # noqa: E402
from sim_plant.paper import CASES  # noqa: E402
from tests.test_firmware_c import fuzz, sim_rig  # noqa: E402

# signal -> which bound applies (the rest of every frame must be equal)
BOUNDED = {("TorqueCommand", "TorqueCmd"): "tau", ("FwStatus", "HubAngleFw"): "theta", ("FwTelemetry", "TorqueFw"): "tau",
           ("FwTelemetry", "LyapunovCtrl"): "v_ctrl", ("FwTelemetry", "DtMargin"): "dt_margin",
           ("FwAccum", "Accum0"): 0, ("FwAccum", "Accum1"): 1, ("FwAccum", "Accum2"): 2,
           # the tare's offsets are double on both builds, rounded to float once to be encoded
           ("FwZero", "ZeroOffset0"): "offset", ("FwZero", "ZeroOffset1"): "offset", ("FwZero", "ZeroOffset2"): "offset",
           ("FwSetpoint", "SetpointFw"): "offset"}  # (theta_f: the decoded setpoint, float on the target)
CODEC = Codec()


@pytest.fixture(scope="module")
def image(tmp_path_factory):
    return target.build(tmp_path_factory.mktemp("target"))


def host_value(rec, which, i=None):
    if which == "tau":
        return rec.tau_nm
    if which == "theta":
        return rec.theta_rad if math.isfinite(rec.theta_rad) else 0.0
    if which in ("v_ctrl", "dt_margin"):
        v = getattr(rec, which)
        return v if math.isfinite(v) else 0.0
    return rec.integrals[which] if which < len(rec.integrals) else 0.0


def check_against_host(image, vec) -> dict:
    """Run the vector on the target; assert the contract; return the largest differences and
    bounds seen, in LSBs, per signal."""
    host_tx, host_rec, host_fw = replay_c(vec, with_firmware=True)
    tr = target.run(image, vec)
    assert len(tr.records) == len(host_rec) == len(vec.ticks)
    g = vec.rig.firmware.gains
    kf = g.kf
    b = bounds.running_bounds(host_rec, host_fw.active, kf, g.kp_nm_per_rad, g.kv_nms_per_rad, vec.rig.firmware.period_s,
                              vec.rig.firmware.accumulation == "increment")
    worst: dict = {"value_to_bound": 0.0}
    for k, (h, t) in enumerate(zip(host_rec, tr.records)):
        assert (t["state"], t["faults"]) == (h.state, h.faults), f"{vec.name} tick {k}: target state/flags {t['state']}/{t['faults']:#x}, host {h.state}/{h.faults:#x}"
        if h.state == 3 and t["has_out"] == 1:  # the law's values themselves, before any quantization
            pairs = [(t["tau_raw"], h.tau_raw_nm, b[k]["tau"]), (t["v_ctrl"], h.v_ctrl, b[k]["v_ctrl"]),
                     (t["dt_margin"], h.dt_margin, b[k]["dt_margin"])]
            pairs += [(t["integrals"][i], h.integrals[i], b[k]["I"][i]) for i in range(len(kf))]
            for j, (tv_, hv_, bnd) in enumerate(pairs):
                assert abs(tv_ - hv_) <= bnd, f"{vec.name} tick {k}: value {j} differs by {abs(tv_ - hv_):.3e}, float32 bound {bnd:.3e}"
                if bnd:
                    worst["value_to_bound"] = max(worst["value_to_bound"], abs(tv_ - hv_) / bnd)
        assert [fid for fid, _ in tr.tx[k]] == [fid for fid, _ in host_tx[k]], f"{vec.name} tick {k}: other frames sent"
        for (fid, td), (_, hd) in zip(tr.tx[k], host_tx[k]):
            spec = CODEC.by_id[fid]
            tv = spec.message.decode(td, scaling=False, decode_choices=False)
            hv = spec.message.decode(hd, scaling=False, decode_choices=False)
            differs = False
            for sig, hraw in hv.items():
                which = BOUNDED.get((spec.name, sig))
                if which is None:
                    if sig != "CRC":
                        assert tv[sig] == hraw, f"{vec.name} tick {k}: {spec.name}.{sig} is {tv[sig]} on the target, {hraw} on the host"
                    continue
                q = CODEC.resolution(spec.name, sig)
                if which == "offset":
                    x = hraw * q
                    bnd = 2 * bounds.U * abs(x)
                else:
                    bnd = b[k]["I"][which] if isinstance(which, int) and which < len(kf) else 0.0 if isinstance(which, int) else b[k][which]
                    x = host_value(h, which)
                allowed = bounds.lsb_bound(x, bnd, q) if (spec.name, sig) != ("FwTelemetry", "LyapunovCtrl") or x else 0
                d = abs(tv[sig] - hraw)
                assert d <= allowed, f"{vec.name} tick {k}: {spec.name}.{sig} differs by {d} LSB, bound {allowed} LSB"
                w = worst.setdefault(sig, [0, 0])
                w[0], w[1] = max(w[0], d), max(w[1], allowed)
                differs = differs or d > 0
            if not differs:
                assert td == hd, f"{vec.name} tick {k}: {spec.name} differs with every signal equal"
    # the discrete identity on the target's own values
    merged = [dict(t, setpoint=h.setpoint_rad) for t, h in zip(tr.records, host_rec)]
    res = bounds.identity_residuals(merged, kf, g.kp_nm_per_rad, g.kv_nms_per_rad)
    for k, r, bound in res:
        assert r <= bound, f"{vec.name} tick {k}: the discrete identity's residual {r:.3e} exceeds its float32 bound {bound:.3e}"
    worst["identity_ticks"] = len(res)
    return worst


@pytest.mark.parametrize("case", list(CASES))
def test_paper_case_on_the_target(image, case):
    kp, kv, kf = CASES[case]
    vec = record_embedded(case, sim_rig("--kp", str(kp), "--kv", str(kv), "--kf", str(kf)), 10.0)
    worst = check_against_host(image, vec)
    assert worst["identity_ticks"] > 9000  # the identity was checked over nearly the whole run
    assert worst["TorqueCmd"][1] <= 3  # the derived bound stays tight (a loose bound would test nothing)
    assert 0.0 < worst["value_to_bound"] <= 1.0  # the target does differ from the host (float), within the bound


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_fault_kind_on_the_target(image, kind):
    inj = (Injection(kind, 0.4, 0.3),) if kind != "estop" else (Injection("estop", 0.5),)
    check_against_host(image, record_embedded(kind, sim_rig("--duration", "1.2"), 1.2, inj))


def test_fuzzed_stream_and_requests_on_the_target(image):
    vec = fuzz(record_embedded("kf500", sim_rig("--duration", "2"), 2.0), 3, 0.3)
    op = Codec()
    op.set_counter("OperatorCommand", 1)  # the run's ARM at t = 0 was counter 0
    for k, (name, values) in enumerate([("OperatorCommand", {"Request": 4, "Setpoint": 3.2}), ("OperatorCommand", {"Request": 4, "Setpoint": -3.2001}),
                                        ("OperatorCommand", {"Request": 2, "Setpoint": 0}), ("GainConfig", {"Kp": 20, "Kv": 4, "Kf0": 300}),
                                        ("OperatorCommand", {"Request": 1, "Setpoint": 0})]):
        vec.ticks[300 + 200 * k].rx.append(operator_frames(op, name, values))  # the setpoints at the joint limits' LSB
    check_against_host(image, vec)


def test_two_channels_on_the_target(image):
    rig = sim_rig("--feedback", "strain:0:500", "--feedback", "acceleration:1.0:2", "--duration", "2")
    check_against_host(image, record_embedded("two-channel", rig, 2.0))


def test_target_meets_its_budgets(image):
    """.text, RAM and stack of the firmware, and the instructions of a tick, on one kf500 run."""
    from flexrig.rigfile import load_rig

    assert image.firmware_text + image.runtime_text <= 32 * 1024
    assert image.firmware_data == image.firmware_bss == 0  # all state is the caller's fw_t
    assert image.state_bytes + image.stack_bytes <= 4 * 1024
    tr = target.run(image, record_embedded("kf500", load_rig(None), 1.0))
    per_tick = max(tr.instructions(c) for c in tr.counts)
    assert 500 < per_tick and target.cpu_share(per_tick, cpi=1.5) <= 5.0
