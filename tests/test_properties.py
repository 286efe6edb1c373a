"""The paper's claims as properties that hypothesis searches for counter-examples to.

| # | claim | property |
|---|---|---|
| 1 | Theorem 1 | continuous closed loop: V(t) - V(0) = -int kv thetadot^2 (damping: <=) |
| 2 | Remark 4 | the same with arbitrary noise and quantization on f |
| 3 | Remark 4, sampled | the firmware's exact per-tick identity on the ZOH plant |
| 4 | sampled-data condition | inside it V rises by O(dt^3) at most per tick; far outside V grows |
| 5 | practical regulation | encoder quantization: the hub ends inside the derived band |
| 6 | Remark 3 | the paper's gains regulate plants moved +-50% in every parameter |
| 7 | all of it through the DBC | the same with the schema's real quantization |
| 8 | safe torque | any frames, however malformed: torque finite, within limit, state documented |
| 9 | honest negative | noise on thetadot breaks the identity of property 1 |
"""
import math

import can
import numpy as np
from hypothesis import assume, example, given
from hypothesis import strategies as st

from firmware_model import Channel, Fault, Firmware, FirmwareConfig, Gains, Loop, SimulatedClock, State
from flexrig.rigfile import load_rig
from hal.bus import Port
from hal.codec import Codec
from hal.firmware_io import FirmwareBus
from hal.loopback import CodecLoopback
from sim_plant import BeamParams, build_model
from sim_plant.closed_loop import simulate_continuous
from sim_plant.direct import run_direct
from sim_plant.invariants import discrete_identity, sampled_rise_bound

from .oracles import max_increase

from .strategies import (DBC_ENCODER_STEP, budget, firmware_config, gains, noisy_sensor, plants, rates, setpoints,
                         strain_noise)

SLOW = budget(12)
NO_FEEDTHROUGH = ("strain", "deflection", "rotation", "shear")
PAPER = BeamParams()
PAPER_GAINS = Gains(14.58, 5.83, (Channel("strain", 0.0, 500.0),))


def continuous(model, g, theta_f, duration=1.0, rtol=1e-9, atol=1e-12, method="DOP853", **kw):
    chans = [(c.kind, c.location_m, c.kf) for c in g.channels]
    return simulate_continuous(model, g.kp_nm_per_rad, g.kv_nms_per_rad, chans, theta_f, duration=duration, dt_out=1e-3,
                               rtol=rtol, atol=atol, method=method, **kw)


def theorem1_residual(tr, quad):
    V = tr.lyapunov
    return V - V[0] + quad.dissipation, V[0]


# ---- 1. Theorem 1 -------------------------------------------------------------------------
@SLOW
@given(st.data())
def test_1_theorem1_V_decreases_by_exactly_the_joint_damping(data):
    model = data.draw(plants(max_omega=1500.0))
    g = data.draw(gains(model.params.length_m, kinds=NO_FEEDTHROUGH))
    tr, quad = continuous(model, g, data.draw(setpoints))
    res, V0 = theorem1_residual(tr, quad)
    if model.params.damping_ratio == 0:
        assert np.max(np.abs(res)) <= 1e-6 * V0
    else:
        assert np.max(res) <= 1e-6 * V0  # structural damping only removes more


# ---- 2. Remark 4 --------------------------------------------------------------------------
@budget(8)
@given(st.data(), st.floats(0.0, 0.3), st.sampled_from([0.0, 1e-3, 1e-2]), st.floats(5.0, 300.0))
def test_2_remark4_noise_and_quantization_on_f_keep_the_identity(data, sigma, step, freq):
    model = data.draw(plants(damped=False, max_omega=1500.0))
    g = data.draw(gains(model.params.length_m, kinds=NO_FEEDTHROUGH))

    def sensor(t, f):
        noisy = f + sigma * np.sin(freq * t + np.arange(len(f))) + 0.5 * sigma * np.sign(np.sin(2.3 * freq * t))
        return np.round(noisy / step) * step if step else noisy

    # quantization makes f discontinuous: RK45 at a looser tolerance gets through it in seconds
    tr, quad = continuous(model, g, data.draw(setpoints), duration=0.5, rtol=1e-7, atol=1e-10, method="RK45", sensor=sensor)
    res, V0 = theorem1_residual(tr, quad)
    assert np.max(np.abs(res)) <= 1e-5 * V0


# ---- 3. the firmware's exact discrete identity -------------------------------------------
@budget(20)
@given(st.data())
def test_3_exact_discrete_identity_under_any_noise_and_quantization(data):
    model = data.draw(plants())
    g = data.draw(gains(model.params.length_m))
    cfg = firmware_config(g, data.draw(setpoints), data.draw(rates), torque_limit=data.draw(st.sampled_from([1e6, 5.0, 0.5])))
    run = run_direct(model, cfg, 0.4, sensor=noisy_sensor(data.draw(strain_noise()), len(g.channels)))
    assume(run.firmware.state is State.RUNNING)  # a huge random gain may overflow: that is property 8's business
    dV, rhs = discrete_identity(run)
    scale = np.max(np.abs(run.trajectory.lyapunov)) + 1e-300
    if model.params.damping_ratio == 0:
        assert np.max(np.abs(dV - rhs)) <= 1e-10 * scale
    else:
        assert np.max(dV - rhs) <= 1e-10 * scale


# ---- 4. the sampled-data condition --------------------------------------------------------
@budget(20)
@given(st.data())
def test_4_inside_the_sampled_data_condition_V_rises_at_most_O_dt3(data):
    model = data.draw(plants())
    g = data.draw(gains(model.params.length_m))
    cfg = firmware_config(g, data.draw(setpoints), data.draw(rates))
    run = run_direct(model, cfg, 0.5, sensor=noisy_sensor(data.draw(strain_noise()), len(g.channels)))
    margins = np.array([r.dt_margin for r in run.records])
    assume(run.firmware.state is State.RUNNING and np.all(margins > 0.05))
    dV, bound = sampled_rise_bound(run)
    V = run.trajectory.lyapunov
    assert np.all(dV <= bound + 1e-10 * np.max(np.abs(V)))
    assert V[-1] <= V[0] * (1 + 1e-9)


def test_4_far_outside_the_condition_V_grows():
    """kf so large that dt > 2 kv / (kp + kf f^2) at 1 kHz: the sampled loop pumps energy in, until
    the hub turns faster than it plausibly can and the firmware takes the torque off."""
    g = Gains(14.58, 5.83, (Channel("strain", 0.0, 2e6),))
    run = run_direct(build_model(PAPER, "amm", 4), firmware_config(g, 0.5, 1000.0, max_velocity=10.0), 2.0)
    margins = np.array([r.dt_margin for r in run.records])
    V = run.trajectory.lyapunov
    assert run.firmware.state is State.FAULT and run.firmware.faults == Fault.ENCODER_INVALID
    assert "max_hub_velocity_rad_s" in run.firmware.fault_reasons[Fault.ENCODER_INVALID]
    assert np.nanmin(margins) < -1.0
    assert max_increase(V) > 0.1 * V[0]
    dV, bound = sampled_rise_bound(run)
    assert np.any(dV > 0) and np.all(np.isinf(bound[margins[:-1] < 0]))


# ---- 5. encoder quantization --------------------------------------------------------------
def quantization_band(q: float, g: Gains, J: float, dt: float) -> float:
    """|theta - theta_f| at rest with encoder step q.  The measured angle sits on the grid, so no
    equilibrium exists unless theta_f is on it: the hub creeps to the boundary of the grid cell
    next to theta_f (within q of theta_f) under a restoring torque of at most 1.5 kp q, at a
    damped speed of at most 1.5 kp q / kv, and coasts past it by at most that speed times one
    sample plus the mechanical time constant J / kv:
        band = q (1 + 1.5 (kp / kv) (dt + J / kv))."""
    kp, kv = g.kp_nm_per_rad, g.kv_nms_per_rad
    return q * (1.0 + 1.5 * (kp / kv) * (dt + J / kv))


@st.composite
def paper_plants(draw):
    """The paper's plant with every parameter moved by up to +-50%, and some structural damping."""
    k = [draw(st.floats(0.5, 1.5)) for _ in range(5)]
    return BeamParams(PAPER.length_m * k[0], PAPER.flexural_rigidity_nm2 * k[1], PAPER.linear_density_kg_per_m * k[2],
                      PAPER.hub_inertia_kgm2 * k[3], PAPER.tip_mass_kg * k[4], draw(st.floats(0.02, 0.05)))


# Found by hypothesis on property 7 (15 s was too short for this long, soft beam to come to rest):
SOFT_LONG = BeamParams(1.5, 1.0, 0.1, 0.5, 0.05, 0.046875)
REST_S = 30.0  # long enough for the slowest +-50% plant to come to rest


def peak_to_peak(x):
    return float(np.max(x) - np.min(x))


@SLOW
@given(paper_plants(), st.sampled_from([DBC_ENCODER_STEP, 1e-3, 5e-3]), st.floats(-1.0, 1.0))
@example(SOFT_LONG, DBC_ENCODER_STEP, 0.5)
def test_5_encoder_quantization_ends_inside_the_derived_band(p, q, theta_f):
    assume(abs(theta_f) > 0.05)
    model = build_model(p, "amm", 4)

    def encoder(theta, thetadot, f):
        return round(theta / q) * q, thetadot, f

    run = run_direct(model, firmware_config(PAPER_GAINS, theta_f, 1000.0), REST_S, sensor=encoder)
    th = run.trajectory.theta
    band = quantization_band(q, PAPER_GAINS, p.rigid_inertia_kgm2, 1e-3)
    assert np.max(np.abs(th[-2000:] - theta_f)) <= band
    n = len(th) // 5
    assert peak_to_peak(th[-n:]) <= peak_to_peak(th[-2 * n : -n]) + 2 * q  # no growing oscillation


# ---- 6. Remark 3 ------------------------------------------------------------------------
@SLOW
@given(paper_plants(), st.sampled_from(["amm", "fem"]))
@example(SOFT_LONG, "amm")
def test_6_paper_gains_regulate_every_plant_within_50_percent(p, kind):
    model = build_model(p, kind, 4, 8)
    run = run_direct(model, firmware_config(PAPER_GAINS, 0.5, 1000.0), REST_S)
    tr = run.trajectory
    assert abs(tr.theta[-1] - 0.5) < 0.005
    strain = np.abs(tr.base_strain)
    assert np.max(strain[-1000:]) < 0.02 * np.max(strain)
    assert max_increase(tr.lyapunov) <= 1e-9 * tr.lyapunov[0]


# ---- 7. through the codec ---------------------------------------------------------------
@budget(6)
@given(paper_plants(), st.floats(0.1, 1.0))
@example(SOFT_LONG, 0.5)
def test_7_through_the_dbc_the_hub_regulates_within_the_schemas_quantization(p, theta_f):
    model = build_model(p, "amm", 4)
    rig = load_rig(None)
    loop = CodecLoopback(rig.channel_sources())
    run = run_direct(model, firmware_config(PAPER_GAINS, theta_f, 1000.0, torque_limit=10.0), REST_S, sensor=loop.sensor,
                     actuator=loop.actuator)
    tr = run.trajectory
    codec = loop.codec
    dv = codec.resolution("MotorFeedback", "HubVelocity")
    band = quantization_band(DBC_ENCODER_STEP, PAPER_GAINS, p.rigid_inertia_kgm2, 1e-3) + PAPER_GAINS.kv_nms_per_rad * dv / (2 * PAPER_GAINS.kp_nm_per_rad)
    assert run.firmware.state is State.RUNNING
    assert np.max(np.abs(tr.theta[-2000:] - theta_f)) <= band
    assert np.all(np.isfinite(tr.tau)) and np.max(np.abs(tr.tau)) <= 10.0
    # V tends to kf/2 I_inf^2, not 0.  Through the schema the increments are quantized, so V may
    # rise where the samples disagree with the plant; we allow the work of the peak torque over
    # four encoder counts (measured worst case so far: 0.14 of that, on SOFT_LONG).
    V = tr.lyapunov
    assert max_increase(V) <= 4 * np.max(np.abs(tr.tau)) * DBC_ENCODER_STEP and V[-1] < V[0]
    assert loop.rx.stats.dropped_total == 0


# ---- 8. any frames: safe torque -----------------------------------------------------------
CODEC = Codec()
RX_NAMES = sorted(CODEC.messages_for("FIRMWARE"))


@st.composite
def frames(draw):
    """Valid frames with extreme values, frames with their bytes corrupted, and garbage."""
    kind = draw(st.sampled_from(["valid", "corrupt", "garbage"]))
    if kind == "garbage":
        return draw(st.integers(0, 0x7FF)), draw(st.binary(max_size=8))
    name = draw(st.sampled_from(RX_NAMES))
    spec = CODEC.spec(name)
    values = {s: draw(st.one_of(st.just(lo), st.just(hi), st.floats(lo, hi))) for s, (lo, hi) in spec.ranges.items()
              if s not in ("CRC", "AliveCounter")}
    fid, payload = CODEC.encode(name, values)
    if kind == "corrupt":
        payload = draw(st.one_of(st.binary(min_size=spec.length, max_size=spec.length), st.binary(max_size=8)))
    return fid, payload


@budget(30)
@given(st.lists(frames(), min_size=1, max_size=60))
def test_8_malformed_frames_never_make_an_unsafe_torque(frame_list):
    channel = f"fuzz-{id(frame_list)}"
    fw_bus, tx = can.Bus(interface="virtual", channel=channel), can.Bus(interface="virtual", channel=channel)
    try:
        codec = Codec()
        port = Port(fw_bus, codec, codec.messages_for("FIRMWARE"))
        fw = Firmware(FirmwareConfig())
        hw = FirmwareBus(port, load_rig(None).channel_sources(), fw.handle, fw.status)
        sent = []
        loop = Loop(fw, _Capture(hw, sent), SimulatedClock(), 1000.0)
        fw.boot()
        fw.arm()
        for fid, data in frame_list:
            tx.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
            loop.tick()
        s = port.rx.stats
        assert s.received == len(frame_list) == s.accepted + s.ignored + s.dropped_total
        for tau, state in sent:
            assert math.isfinite(tau) and abs(tau) <= fw.config.limits.torque_limit_nm and state in State
            assert state is State.RUNNING or tau == 0.0
    finally:
        fw_bus.shutdown()
        tx.shutdown()


class _Capture:
    """Hardware wrapper that records every command the firmware writes."""

    def __init__(self, hw, sent):
        self.hw, self.sent = hw, sent

    def read(self, t, p):
        return self.hw.read(t, p)

    def write(self, t, p, cmd):
        self.sent.append((cmd.torque_nm, cmd.state))
        self.hw.write(t, p, cmd)


# ---- 9. the honest negative ---------------------------------------------------------------
@budget(8)
@given(st.floats(0.05, 0.5), st.floats(20.0, 200.0))
def test_9_noise_on_thetadot_breaks_theorem1(sigma, freq):
    model = build_model(PAPER, "amm", 2)
    tr, quad = continuous(model, PAPER_GAINS, 0.5, velocity=lambda t, v: v + sigma * math.sin(freq * t))
    res, V0 = theorem1_residual(tr, quad)
    assert np.max(np.abs(res)) > 100 * 1e-6 * V0  # far outside the tolerance property 1 holds to
