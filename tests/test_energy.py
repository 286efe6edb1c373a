"""Energy (1)-(2) and identity (13)/(17): E(t) - E(0) = integral tau thetadot dt."""
import numpy as np
import pytest

from sim_plant import BeamParams, build_model
from sim_plant.closed_loop import simulate_continuous
from sim_plant.zoh import ZohPlant


def deformed_state(m, seed=0):
    rng = np.random.default_rng(seed)
    x0 = np.zeros(2 * m.n_dof)
    x0[1 : m.n_dof] = 0.01 * rng.normal(size=m.n_dof - 1) / (1.0 + np.diag(m.K)[1:] / 100.0)  # soft in stiff DOFs
    x0[m.n_dof] = 0.3
    return x0


@pytest.mark.parametrize("model", ["amm", "fem"])
def test_free_motion_conserves_energy(model):
    m = build_model(BeamParams(), model, modes=4, elements=4)
    tr, _ = simulate_continuous(m, 1.0, 1.0, [], 0.0, duration=1.0, x0=deformed_state(m), torque=lambda t: 0.0, rtol=1e-10, atol=1e-13, method="DOP853")
    E = m.energy(tr.X)
    assert np.max(np.abs(E - E[0])) < 1e-7 * E[0]


@pytest.mark.parametrize("model", ["amm", "fem"])
def test_energy_change_equals_motor_work_under_any_torque(model):
    m = build_model(BeamParams(), model, modes=4, elements=4)
    torque = lambda t: 0.8 * np.sin(3.0 * t) + 0.3 * np.sign(np.sin(11.0 * t))
    tr, q = simulate_continuous(m, 1.0, 1.0, [], 0.0, duration=2.0, x0=deformed_state(m, 2), torque=torque, rtol=1e-10, atol=1e-13, method="DOP853")
    E, W = m.energy(tr.X), q.work
    assert np.max(np.abs(W)) > 0.1 * E[0]  # the torque did real work
    assert np.max(np.abs(E - E[0] - W)) < 1e-7 * (E[0] + np.max(np.abs(W)))


def test_zoh_step_obeys_the_energy_identity_exactly():
    m = build_model(BeamParams(), "amm", 4)
    plant = ZohPlant(m, deformed_state(m, 3))
    rng = np.random.default_rng(4)
    for _ in range(500):
        tau = float(rng.uniform(-2, 2))
        e0, th0 = m.energy(plant.x), plant.theta
        plant.step(tau, 1e-3)
        assert m.energy(plant.x) - e0 == pytest.approx(tau * (plant.theta - th0), abs=1e-13)


def test_structural_damping_dissipates_energy():
    m = build_model(BeamParams(damping_ratio=0.02), "fem", elements=8)
    plant = ZohPlant(m, deformed_state(m, 5))
    E = [m.energy(plant.x)]
    for _ in range(2000):
        plant.step(0.0, 1e-3)
        E.append(m.energy(plant.x))
    assert np.all(np.diff(E) <= 1e-15) and E[-1] < 0.9 * E[0]


def test_potential_energy_is_EI_over_2_times_the_integral_of_curvature_squared():
    from sim_plant.amm import gauss_points

    for kind in ("amm", "fem"):
        m = build_model(BeamParams(), kind, modes=4, elements=6)
        x0 = deformed_state(m, 7)
        xs, w = gauss_points(1.0, 200) if kind == "amm" else (None, None)
        if kind == "fem":  # integrate element by element: y'' is linear inside each element
            edges = np.linspace(0, 1, 7)
            pts = [gauss_points(b - a, 4) for a, b in zip(edges[:-1], edges[1:])]
            xs = np.concatenate([a + p[0] for a, p in zip(edges[:-1], pts)])
            w = np.concatenate([p[1] for p in pts])
            xs = np.clip(xs, 0, 1 - 1e-12)
        ypp = m.field(xs, 2) @ x0[1 : m.n_dof]
        assert m.potential_energy(x0) == pytest.approx(0.5 * 2.0 * np.sum(w * ypp**2), rel=1e-9)
        assert m.kinetic_energy(x0) > 0
