"""The hub motor as a real one (issue 21, sim_plant/hub.py): the ideal hub stays the exact plant,
each effect does what its physics says (the stick phase holds the hub at exactly zero velocity,
breakaway at the static torque, the current loop's lag, the play), energy only leaves through
friction and the mesh, the rig and --direct step the same plant, and the stepping's accuracy
against solve_ivp with event detection."""
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flexrig.cli import main
from flexrig.rigfile import load_rig
from flexrig.simrun import make_model, run_embedded
from sim_plant import BeamParams, ParameterError, build_model
from sim_plant.direct import run_direct
from sim_plant.hub import HubConfig, HubPlant, make_plant
from sim_plant.sweep import Case, case_config, run_batch
from sim_plant.zoh import ZohPlant

from .hub_reference import reference_run

ROOT = Path(__file__).resolve().parents[1]
MODEL = build_model(BeamParams(), "amm", 4)
REAL = load_rig(ROOT / "examples" / "real-hub.toml").hub
DT = 1e-3


def deflected(m, seed=0, hub_velocity=0.0):
    rng = np.random.default_rng(seed)
    x0 = np.zeros(2 * m.n_dof)
    x0[1:m.n_dof] = 0.01 * rng.normal(size=m.n_dof - 1) / (1.0 + np.diag(m.K)[1:] / 100.0)
    x0[m.n_dof] = hub_velocity
    return x0


# ---- the ideal hub --------------------------------------------------------------------------------
def test_the_ideal_hub_is_the_plain_exact_plant_and_the_main_example_is_ideal():
    assert type(make_plant(MODEL, HubConfig())) is ZohPlant
    assert load_rig(ROOT / "examples" / "rig.toml").hub.ideal
    assert not REAL.ideal and all(not REAL.only(e).ideal for e in ("friction", "current_loop", "cogging", "backlash"))


def test_hubplant_with_no_effect_steps_as_the_exact_zoh():
    """The augmented, moded stepping reduces to the exact ZOH: no approximation in the linear part."""
    x0 = deflected(MODEL, 1, 0.2)
    a, b = ZohPlant(MODEL, x0), HubPlant(MODEL, HubConfig(), x0)
    rng = np.random.default_rng(2)
    for _ in range(300):
        tau = float(rng.uniform(-2, 2))
        a.step(tau, DT)
        b.step(tau, DT)
    assert np.allclose(a.x, b.x, rtol=0, atol=1e-12)
    assert b.events == 0


def test_viscous_friction_is_linear_and_exact():
    h = HubConfig(viscous_friction_nms_per_rad=0.3)
    D = MODEL.D.copy()
    D[0, 0] += 0.3
    damped = replace(MODEL, D=D)
    x0 = deflected(MODEL, 3, 0.4)
    a, b = ZohPlant(damped, x0), make_plant(MODEL, h, x0)
    for k in range(200):
        a.step(math.sin(0.05 * k), DT)
        b.step(math.sin(0.05 * k), DT)
    assert np.allclose(a.x, b.x, rtol=0, atol=1e-12)


# ---- friction: stick, breakaway, stop -------------------------------------------------------------
def test_a_stuck_hub_has_exactly_zero_velocity_while_the_beam_rings():
    p = make_plant(MODEL, HubConfig(coulomb_friction_nm=0.5, static_friction_nm=2.0), deflected(MODEL, 4))
    th0 = p.theta
    ring = []
    for _ in range(500):
        p.step(0.3, DT)
        assert p.thetadot == 0.0 and p.theta == th0
        ring.append(p.x[1])
    assert np.ptp(ring) > 1e-4  # the clamped beam vibrates meanwhile
    assert p.mode[1] == 0


def test_breakaway_happens_when_the_torque_passes_the_static_friction():
    Fs = 0.8
    p = make_plant(MODEL, HubConfig(coulomb_friction_nm=0.5, static_friction_nm=Fs))
    moved_at = None
    for k in range(2000):
        tau = 1e-3 * k  # a slow ramp: 1 N m/s
        p.step(tau, DT)
        if p.thetadot != 0.0:
            moved_at = tau
            break
    assert moved_at is not None and Fs < moved_at <= Fs + 1e-3  # in the first tick whose torque exceeds it


def test_a_coasting_hub_stops_once_and_stays_stopped_without_chattering():
    p = make_plant(MODEL, HubConfig(coulomb_friction_nm=0.3), deflected(MODEL, 5, 0.5))
    v = []
    for _ in range(8000):
        p.step(0.0, DT)
        v.append(p.thetadot)
    v = np.array(v)
    stopped = np.flatnonzero(v == 0.0)
    assert len(stopped) and np.all(v[stopped[0]:] == 0.0)  # once stuck, exactly stuck (the beam's pull is below 0.3 N m)
    assert np.all(v[:stopped[0]] > 0)  # no reversal on the way: friction never pushes


def test_steady_state_error_of_pd_is_within_coulomb_over_kp():
    hub = HubConfig(coulomb_friction_nm=0.4, static_friction_nm=0.5)
    rig = load_rig(None)
    run = run_direct(MODEL, rig.firmware, 6.0, hub=hub)
    err = abs(run.trajectory.theta[-1] - rig.firmware.theta_f_rad)
    kp = rig.firmware.gains.kp_nm_per_rad
    assert err <= hub.static_nm / kp + 1e-9
    assert err > 1e-4  # friction does leave an error (the ideal hub's is ~5e-5 rad)


# ---- the drive's current loop ---------------------------------------------------------------------
def test_the_current_loop_is_a_first_order_lag_exactly():
    bw = 50.0
    p = make_plant(MODEL, HubConfig(current_loop_bandwidth_hz=bw))
    w = 2 * math.pi * bw
    for k in range(1, 40):
        p.step(1.0, DT)
        assert p.motor_torque == pytest.approx(1.0 - math.exp(-w * k * DT), abs=1e-12)


def test_torque_quantum_and_slew_limit():
    p = make_plant(MODEL, HubConfig(torque_quantum_nm=0.01, torque_slew_nm_per_s=100.0))
    assert p.command(0.01449, DT) == pytest.approx(0.01)
    p.step(5.0, DT)
    assert p.motor_torque == pytest.approx(0.1)  # 100 N m/s for 1 ms
    for _ in range(100):
        p.step(0.123456, DT)
    assert p.motor_torque == pytest.approx(0.12)


# ---- cogging, backlash ----------------------------------------------------------------------------
def test_cogging_torque_is_the_harmonic_series_in_the_motor_angle():
    h = HubConfig(gear_ratio=5.0, motor_inertia_kgm2=1e-4, cogging_amplitudes_nm=[0.02, 0.01], cogging_harmonics=[6, 12])
    x0 = np.zeros(2 * MODEL.n_dof)
    x0[0] = 0.123
    p = make_plant(MODEL, h, x0)
    p.step(0.0, DT)  # (the held value is the one at the step's start)
    want = 5.0 * (0.02 * math.sin(6 * 5.0 * 0.123) + 0.01 * math.sin(12 * 5.0 * 0.123))
    assert p.z[p.i_cg] == pytest.approx(want, rel=1e-12)


def test_inside_the_play_the_hub_does_not_feel_the_motor():
    h = replace(REAL.only("backlash"), contact_damping_nms_per_rad=0.0)
    p = make_plant(MODEL, h)
    touched_at = None
    for k in range(400):
        p.step(0.05, DT)
        if touched_at is None and p.mode[0] == 0:
            assert np.all(p.x == 0.0) and p.z[p.n] > 0.0  # the motor turns, the hub and beam untouched until the gap closes
        elif touched_at is None:
            touched_at = k
            assert p.z[p.n] - p.z[0] > h.backlash_rad / 2  # in contact, pressing
    J = h.motor_inertia_kgm2 * h.gear_ratio ** 2
    t_close = math.sqrt(2 * J * h.backlash_rad / 2 / 0.05)  # the motor alone under 0.05 N m
    assert touched_at == int(t_close / DT)
    assert p.x[0] > 0.0
    assert p.theta == p.z[p.n]  # the encoder on the motor side


# ---- energy ---------------------------------------------------------------------------------------
@st.composite
def real_hubs(draw):
    """A hub with every effect on, each at a drawn value."""
    n = draw(st.integers(1, 2))
    return HubConfig(
        coulomb_friction_nm=draw(st.floats(0.05, 0.5)), static_friction_nm=draw(st.just(0.0) | st.floats(0.5, 1.0)),
        stribeck_velocity_rad_s=draw(st.floats(0.005, 0.1)), viscous_friction_nms_per_rad=draw(st.floats(0.001, 0.1)),
        current_loop_bandwidth_hz=draw(st.floats(20.0, 2000.0)), torque_quantum_nm=draw(st.floats(1e-4, 0.01)),
        torque_slew_nm_per_s=draw(st.floats(50.0, 5000.0)), gear_ratio=draw(st.floats(1.0, 30.0)), motor_inertia_kgm2=draw(st.floats(1e-5, 1e-3)),
        cogging_amplitudes_nm=tuple(draw(st.lists(st.floats(1e-3, 0.02), min_size=n, max_size=n))), cogging_harmonics=(12, 24)[:n],
        backlash_rad=draw(st.floats(1e-4, 0.01)), contact_stiffness_nm_per_rad=draw(st.floats(1e2, 1e5)),
        contact_damping_nms_per_rad=draw(st.floats(0.1, 5.0)), encoder_side=draw(st.sampled_from(["hub", "motor"])))


@given(hub=real_hubs(), seed=st.integers(0, 2**16), v0=st.floats(-1.0, 1.0))
def test_energy_only_leaves_through_friction_and_the_mesh(hub, seed, v0):
    """E[k+1] - E[k] <= the drive's and the held cogging torque's work over the tick (Van Loan,
    exact): dry friction, viscous friction and the mesh's damper only remove energy."""
    p = HubPlant(MODEL, hub, deflected(MODEL, seed, v0), ledger=True)
    rng = np.random.default_rng(seed)
    lost, moved = 0.0, False
    for k in range(200):
        tau = float(rng.uniform(-1.5, 1.5)) if k % 20 == 0 else p.z[p.i_u]
        e, w = p.energy(), p.work_in
        p.step(tau, DT)
        de, dw = p.energy() - e, p.work_in - w
        assert de <= dw + 1e-12 * (1.0 + abs(e)), (k, de, dw, p.mode)
        lost += dw - de
        moved |= p.z[p.ne + p.body] != 0.0
    assert p.capped == 0
    assert lost > 0.0 if moved else lost > -1e-12  # (a drive too weak to break the friction: nothing moves, nothing lost)


def test_with_no_dissipation_the_energy_balance_is_an_identity():
    """Backlash with an undamped mesh, cogging, the current loop: nothing dissipates, so the
    balance of the test above holds with equality (what the inequality is measured against)."""
    h = replace(REAL, coulomb_friction_nm=0.0, static_friction_nm=0.0, viscous_friction_nms_per_rad=0.0, contact_damping_nms_per_rad=0.0)
    p = HubPlant(MODEL, h, deflected(MODEL, 6, 0.3), ledger=True)
    rng = np.random.default_rng(7)
    e0 = p.energy()
    for k in range(400):
        p.step(float(rng.uniform(-1, 1)), DT)
    assert p.events > 4  # the play was crossed
    assert p.energy() - e0 == pytest.approx(p.work_in, abs=1e-9 * (e0 + abs(p.work_in)))


# ---- one plant for the rig, --direct and the sweeps -----------------------------------------------
def _replay(model, hub, tau, dt):
    p = make_plant(model, hub)
    X = [p.x]
    for t in tau[:-1]:
        p.step(float(t), dt)
        X.append(p.x)
    return np.array(X)


@pytest.mark.parametrize("effect", ["friction", "current_loop", "cogging", "backlash", "all"])
def test_the_rig_on_the_bus_and_direct_step_the_same_hub_plant(effect):
    hub = REAL if effect == "all" else REAL.only(effect)
    rig = replace(load_rig(ROOT / "examples" / "real-hub.toml"), hub=hub)
    bus = run_embedded(rig, 0.6)
    direct = run_direct(make_model(rig), rig.firmware, 0.6, hub=hub)
    for run in (bus, direct):  # each run's states are the plant's response to the torques it applied
        _, X, tau = run.history.arrays()  # (to round-off: BLAS's sums may depend on the arrays' alignment)
        assert np.allclose(X, _replay(make_model(rig), hub, tau, 1.0 / rig.run.rate_hz), rtol=0, atol=1e-10)
    # and they regulate alike (the bus quantizes every signal)
    assert abs(bus.trajectory.theta[-1] - direct.trajectory.theta[-1]) < 5e-3


@pytest.mark.parametrize("noise", [0.0, 0.01])
def test_sweep_cases_with_a_real_hub_run_as_run_direct(noise):
    """A case with a real hub runs in the compiled direct engine (kernel "auto" and "jit"), its noise
    the very draws the firmware object's sensor makes: the metrics are run_direct's, to the bit."""
    c = Case(hub=REAL, noise=noise, seed=7)
    rng = np.random.default_rng(c.seed)

    def sensor(theta, thetadot, f):
        return theta, thetadot, tuple(v + noise * rng.standard_normal() for v in f)

    want = run_direct(MODEL, case_config(c), 1.0, hub=REAL, sensor=sensor if noise else None)
    from sim_plant.trajectory import metrics

    m = metrics(want.trajectory)
    from sim_plant.direct_jit import run_direct_compiled
    from sim_plant.sweep import _noise

    assert run_direct_compiled(MODEL, case_config(c), 1.0, hub=REAL, noise=_noise(c, 1000, 1)) is not None  # (compiled, not declined)
    for kernel in ("auto", "jit", "firmware"):
        got = run_batch([c], 1.0, kernel=kernel)[0]
        assert all(got[k] == m[k] for k in m), kernel
    both = run_batch([Case(), c], 1.0, kernel="jit")  # the ideal case in the sweep kernels, the other in the direct engine
    assert all(both[1][k] == m[k] for k in m) and both[0] == run_batch([Case()], 1.0, kernel="jit")[0]


def test_hubplant_steps_as_plain_python_without_numba():
    """numba is optional: without it HubPlant runs hub_kernel's functions as Python, the same
    arithmetic (a fresh interpreter where `import numba` fails, against this one's compiled step)."""
    import subprocess
    import sys

    code = ("import sys; sys.modules['numba'] = None\n"
            "import math, numpy as np\n"
            "from flexrig.rigfile import load_rig\n"
            "from sim_plant import BeamParams, build_model\n"
            "from sim_plant import hub_kernel\n"
            "from sim_plant.hub import HubPlant\n"
            "p = HubPlant(build_model(BeamParams(), 'amm', 4), load_rig('examples/real-hub.toml').hub)\n"
            "for k in range(500): p.step(1.2 * math.sin(2 * math.pi * 1.5 * k * 1e-3), 1e-3)\n"
            "assert hub_kernel.compiled() is hub_kernel.step\n"
            "print(repr(p.z.tolist()), p.events)\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    z_txt, events = out.stdout.strip().rsplit(" ", 1)
    p = HubPlant(MODEL, REAL)
    for k in range(500):
        p.step(1.2 * math.sin(2 * math.pi * 1.5 * k * 1e-3), 1e-3)
    assert int(events) == p.events > 10
    np.testing.assert_allclose(np.array(eval(z_txt)), p.z, rtol=0, atol=1e-12)


# ---- accuracy against solve_ivp with event detection ----------------------------------------------
def _theta_error(hub, dt, duration=1.0):
    n = int(round(duration / dt))
    tau = [1.2 * math.sin(2 * math.pi * 1.5 * k * dt) for k in range(n)]
    p = make_plant(MODEL, hub)
    th = []
    for t in tau:
        p.step(t, dt)
        th.append(p.x[0])
    return float(np.max(np.abs(np.array(th) - reference_run(MODEL, hub, tau, dt)[:, 0])))


def test_switching_is_exact_where_nothing_is_held():
    """Backlash alone (the mesh's spring and damper, the motor inside the play): every contact and
    separation located, the result is the event-located solve_ivp's to its tolerance."""
    assert _theta_error(REAL.only("backlash"), 1e-3, 0.5) < 1e-9


@pytest.mark.parametrize("dt", [2e-3, 1e-3, 5e-4])
def test_accuracy_with_every_effect_against_solve_ivp_with_events(dt):
    """The held friction and cogging torques are the approximation (docs/hub.md has the figures:
    1.1e-4, 7.2e-5, 7.6e-5 rad at 2, 1, 0.5 ms, a swing of 0.14 rad)."""
    assert _theta_error(REAL, dt) < 2e-4


# ---- bad input ------------------------------------------------------------------------------------
@pytest.mark.parametrize("text,needle", [
    ("[hub]\ncoulomb_friction_nm = -0.1\n", "coulomb_friction_nm must be >= 0 N m"),
    ("[hub]\nstatic_friction_nm = nan\n", "static_friction_nm must be finite"),
    ("[hub]\ncoulomb_friction_nm = 0.5\nstatic_friction_nm = 0.2\n", "must be >= coulomb_friction_nm"),
    ("[hub]\ncurrent_loop_bandwidth_hz = 1e9\n", "current_loop_bandwidth_hz must be <= 1e+06 Hz"),
    ("[hub]\nbacklash_rad = 0.01\n", "needs contact_stiffness_nm_per_rad > 0"),
    ("[hub]\ncogging_amplitudes_nm = [0.01]\ncogging_harmonics = [1.5]\n", "cogging_harmonics[0] must be an integer"),
    ("[hub]\ncogging_amplitudes_nm = [0.01]\n", "must be as long"),
    ("[hub]\nencoder_side = \"middle\"\n", "encoder_side must be one of hub, motor"),
    ("[hub]\nfriction = 1.0\n", "unknown key(s) friction"),
])
def test_bad_hub_keys_are_one_line_and_exit_2(text, needle, tmp_path, capsys):
    rig = tmp_path / "rig.toml"
    rig.write_text(text)
    code = main(["sim", "--direct", "--rig", str(rig), "--duration", "0.01"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and needle in err[0] and "[hub]" in err[0], err


def test_the_compiled_engine_runs_the_real_hub(capsys):
    """--engine compiled takes every hub effect, and its summary is the firmware object's."""
    import json

    args = ["sim", "--direct", "--rig", str(ROOT / "examples" / "real-hub.toml"), "--duration", "1", "--json", "--engine"]
    assert main(args + ["compiled"]) == 0
    fast = json.loads(capsys.readouterr().out)
    assert main(args + ["firmware"]) == 0
    ref = json.loads(capsys.readouterr().out)
    assert fast["engine"] == "compiled" and ref["engine"] == "firmware"
    for k in ("theta_settle_s", "tip_settle_s", "tip_overshoot_pct", "peak_base_strain", "peak_torque", "final_theta_error"):
        assert fast[k] == ref[k], k
    args[-3] = "5"  # 5000 ticks: auto takes the compiled engine for such a hub (flexrig.cli.HUB_COMPILED_MIN_TICKS)
    assert main(args + ["auto"]) == 0 and json.loads(capsys.readouterr().out)["engine"] == "compiled"


def test_hub_config_refuses_absurd_values():
    with pytest.raises(ParameterError, match="gear_ratio"):
        HubConfig(gear_ratio=0.0)
    with pytest.raises(ParameterError, match="backlash_rad must be <= 0.5"):
        HubConfig(backlash_rad=1.0, contact_stiffness_nm_per_rad=1.0, motor_inertia_kgm2=1e-4)
    with pytest.raises(ParameterError, match="motor_inertia_kgm2 > 0"):
        HubConfig(backlash_rad=0.01, contact_stiffness_nm_per_rad=1.0)


@settings(max_examples=6)
@given(fc=st.floats(0.05, 0.6), fs_extra=st.floats(0.0, 0.3), visc=st.floats(0.0, 0.2), vs=st.floats(0.005, 0.1), kf=st.sampled_from([0.0, 200.0, 500.0]))
def test_the_closed_loop_identity_becomes_an_inequality_with_friction(fc, fs_extra, visc, vs, kf):
    """The firmware's exact per-tick identity (tests/invariants.py) on a hub with friction: the
    drive's torque is the commanded one, so friction is the only difference, and it only removes:
    V[k+1] - V[k] <= the identity's right side, strictly over the run."""
    from firmware_model import Channel, FirmwareConfig, Gains, Limits

    from .invariants import discrete_identity

    hub = HubConfig(coulomb_friction_nm=fc, static_friction_nm=fc + fs_extra, stribeck_velocity_rad_s=vs, viscous_friction_nms_per_rad=visc)
    cfg = FirmwareConfig(gains=Gains(14.58, 5.83, (Channel("strain", 0.0, kf),) if kf else ()), limits=Limits(torque_limit_nm=10.0),
                         zero_window_s=0.0)
    run = run_direct(MODEL, cfg, 2.0, hub=hub)
    dV, rhs = discrete_identity(run)
    assert np.all(dV <= rhs + 1e-10)
    assert np.sum(rhs - dV) > 1e-3  # friction took real energy out


@pytest.mark.parametrize("example", ["odrive.toml", "cia402.toml"])
def test_a_vendor_drive_turns_the_real_hub_through_its_own_gear(example):
    """The simulated ODrive and CiA 402 drive apply their torque through the same hub model; the
    hub's gear must be the mounting's (one gear turns the motor)."""
    import tomllib

    from flexrig.rigfile import RigFileError, rig_from_dict

    data = tomllib.loads((ROOT / "examples" / example).read_text())
    gear = data.get("mounting", {}).get("gear_ratio", 1.0)
    hub = {"coulomb_friction_nm": 0.15, "static_friction_nm": 0.2, "current_loop_bandwidth_hz": 160.0, "gear_ratio": gear,
           "motor_inertia_kgm2": 0.01 / gear ** 2, "backlash_rad": 0.004, "contact_stiffness_nm_per_rad": 1e4,
           "contact_damping_nms_per_rad": 2.0, "encoder_side": "motor"}  # (real-hub.toml's at the hub)
    with pytest.raises(RigFileError, match=r"\[hub\].gear_ratio = .* differs from \[mounting\].gear_ratio"):
        rig_from_dict({**data, "hub": {**hub, "gear_ratio": gear + 1.0}}, str(ROOT / "examples" / example))
    rig = rig_from_dict({**data, "hub": hub}, str(ROOT / "examples" / example))
    run = run_embedded(rig, 1.5)
    assert type(run.rig.plant) is HubPlant and run.firmware.state.name == "RUNNING"
    assert abs(run.trajectory.theta[-1] - rig.firmware.theta_f_rad) < 0.2 / rig.firmware.gains.kp_nm_per_rad + 0.01


def test_a_runs_summary_names_the_hub_effects_on(capsys):
    import json

    assert main(["sim", "--direct", "--rig", str(ROOT / "examples" / "real-hub.toml"), "--duration", "0.05", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["hub"] == "friction, current_loop, cogging, backlash"
    assert main(["sim", "--direct", "--duration", "0.05", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["hub"] == "ideal"


def test_the_hub_study_refuses_an_ideal_hub(tmp_path, capsys):
    code = main(["paper", "--hub", str(ROOT / "examples" / "rig.toml"), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "turns no effect on" in err[0]


def test_the_hub_study_runs_a_case_against_its_bound():
    from sim_plant.hub_study import run_one

    m = run_one(("PD2", "friction", REAL))
    assert 0 < m["final_theta_error"] <= m["coulomb_bound_rad"] == pytest.approx(REAL.static_nm / 14.58)
    assert m["state"] == "RUNNING" and m["gain_margin"] > 1.0


LINEAR = HubConfig(viscous_friction_nms_per_rad=0.05, motor_inertia_kgm2=1e-4, gear_ratio=10.0, current_loop_bandwidth_hz=160.0,
                   torque_quantum_nm=0.002, torque_slew_nm_per_s=1000.0)


@pytest.mark.parametrize("hub", [LINEAR, replace(LINEAR, current_loop_bandwidth_hz=0.0), replace(LINEAR, torque_quantum_nm=0.0, torque_slew_nm_per_s=0.0)],
                         ids=["all-linear", "no-lag", "lag-only-drive"])
@pytest.mark.parametrize("channel", ["strain", "acceleration"])
def test_the_compiled_direct_engine_steps_the_linear_hub_as_the_firmware_object(hub, channel):
    """The compiled engine's scope takes the hub's linear effects: its trajectory is the firmware
    object's on HubPlant (the acceleration channel reads the net hub torque's feedthrough)."""
    from firmware_model import Channel, FirmwareConfig, Gains, Limits
    from sim_plant.direct_jit import run_direct_compiled

    ch = Channel("strain", 0.0, 500.0) if channel == "strain" else Channel("acceleration", 1.0, 2.0)
    cfg = FirmwareConfig(gains=Gains(14.58, 5.83, (ch,)), limits=Limits(torque_limit_nm=10.0))
    fast = run_direct_compiled(MODEL, cfg, 2.0, hub=hub)
    ref = run_direct(MODEL, cfg, 2.0, hub=hub)
    assert fast is not None and ref.firmware.state.name == "RUNNING"
    tr = ref.trajectory
    np.testing.assert_allclose(fast.X, tr.X, rtol=0, atol=1e-11)
    np.testing.assert_allclose(fast.tau[:-1], tr.tau[:-1], rtol=0, atol=1e-10)
    ideal = run_direct(MODEL, cfg, 2.0).trajectory
    assert np.max(np.abs(ideal.theta - tr.theta)) > 1e-4  # the hub's effects were there to model
