"""sim_plant: eigenfunctions, both discretisations, their agreement and convergence, outputs."""
import numpy as np
import pytest

from sim_plant import BeamParams, ParameterError, build_model
from sim_plant.amm import ClampedModes, clamped_roots

CLASSICAL = [1.8751, 4.6941, 7.8548, 10.9955]  # clamped-free beta L, no tip mass


def test_clamped_free_roots_match_classical_values():
    np.testing.assert_allclose(clamped_roots(4, 0.0), CLASSICAL, atol=1e-4)


def test_fem_clamped_frequencies_match_classical_values_without_tip_mass():
    p = BeamParams(tip_mass_kg=0.0)
    fem = build_model(p, "fem", elements=40)
    beta_L = np.sqrt(fem.clamped_omega[:4] / np.sqrt(p.flexural_rigidity_nm2 / p.linear_density_kg_per_m)) * p.length_m
    np.testing.assert_allclose(beta_L, CLASSICAL, atol=1e-4)


@pytest.mark.parametrize("tip_mass", [0.0, 0.05, 0.5, 5.0])
def test_tip_mass_roots_agree_with_fem_and_fall_with_mass(tip_mass):
    p = BeamParams(tip_mass_kg=tip_mass)
    amm = build_model(p, "amm", 4)
    fem = build_model(p, "fem", elements=48)
    np.testing.assert_allclose(amm.clamped_omega, fem.clamped_omega[:4], rtol=2e-5)
    if tip_mass > 0:
        assert np.all(clamped_roots(4, tip_mass / 0.1) < CLASSICAL)


def test_modes_are_orthonormal_under_the_mass_inner_product():
    m = build_model(BeamParams(), "amm", 6)
    np.testing.assert_allclose(m.M[1:, 1:], np.eye(6), atol=1e-10)


def test_eigenfunctions_satisfy_the_boundary_conditions():
    p = BeamParams()
    modes = ClampedModes(p, 6)
    L = p.length_m
    np.testing.assert_allclose(modes.values(0.0, 0), 0.0, atol=1e-9)  # (5)
    np.testing.assert_allclose(modes.values(0.0, 1), 0.0, atol=1e-9)  # (6)
    np.testing.assert_allclose(modes.values(L, 2), 0.0, atol=1e-7 * np.abs(modes.values(0.0, 2)).max())  # (7)
    # (8) for a free vibration: EI phi'''(L) = -M_t omega^2 phi(L)
    lhs = p.flexural_rigidity_nm2 * modes.values(L, 3)[0]
    rhs = -p.tip_mass_kg * modes.omega**2 * modes.values(L, 0)[0]
    np.testing.assert_allclose(lhs, rhs, rtol=1e-8)


def test_amm_and_fem_agree_on_hub_beam_frequencies():
    p = BeamParams()
    amm = build_model(p, "amm", 8).hub_beam_frequencies()[:4]
    fem = build_model(p, "fem", elements=40).hub_beam_frequencies()[:4]
    np.testing.assert_allclose(amm, fem, rtol=1e-5)


@pytest.mark.parametrize("model,sizes", [("amm", [1, 2, 4, 8]), ("fem", [2, 4, 8, 16, 32])])
def test_frequencies_converge_from_above_as_the_model_grows(model, sizes):
    p = BeamParams()
    ref = build_model(p, "fem", elements=64).hub_beam_frequencies()[0]
    first = [build_model(p, model, modes=n, elements=n).hub_beam_frequencies()[0] for n in sizes]
    err = np.array(first) - ref
    assert np.all(err > -1e-9 * ref), "Rayleigh-Ritz frequencies must not undershoot the converged value"
    assert np.all(np.diff(err) <= 1e-12 * ref) and err[-1] < err[0]


@pytest.mark.parametrize("model", ["amm", "fem"])
def test_field_derivatives_are_consistent(model):
    m = build_model(BeamParams(), model, modes=4, elements=16)
    x = np.array([0.03, 0.21, 0.4, 0.58, 0.77, 0.9])  # inside elements: FEM y'' jumps at nodes
    h = 1e-6
    for d in (0, 1):
        fd = (m.field(x + h, d) - m.field(x - h, d)) / (2 * h)
        np.testing.assert_allclose(fd, m.field(x, d + 1), rtol=1e-5, atol=1e-5 * np.abs(m.field(x, d + 1)).max())


@pytest.mark.parametrize(
    "field,value",
    [("length_m", 0.0), ("flexural_rigidity_nm2", -2.0), ("linear_density_kg_per_m", float("nan")),
     ("hub_inertia_kgm2", float("inf")), ("tip_mass_kg", -0.1), ("damping_ratio", 1.5)],
)
def test_bad_parameters_are_one_clear_error_naming_the_parameter(field, value):
    with pytest.raises(ParameterError, match=field):
        BeamParams(**{field: value})


def test_unknown_parameter_keys_are_rejected_by_name():
    with pytest.raises(ParameterError, match="stiffnes"):
        BeamParams.from_mapping({"length_m": 1.0, "stiffnes": 3})


def test_outputs_reject_unknown_kind_and_location():
    m = build_model(BeamParams(), "amm", 2)
    with pytest.raises(ParameterError, match="kind"):
        m.output("torsion", 0.0)
    with pytest.raises(ParameterError, match="location"):
        m.output("strain", 1.5)


def test_tip_acceleration_output_matches_the_equations_of_motion():
    m = build_model(BeamParams(), "amm", 4)
    rng = np.random.default_rng(1)
    x, tau = rng.normal(size=2 * m.n_dof), 0.7
    n = m.n_dof
    qdd = np.linalg.solve(m.M, m.b * tau - m.D @ x[n:] - m.K @ x[:n])
    expected = m.params.length_m * qdd[0] + m.field(np.array([1.0]), 0)[0] @ qdd[1:]
    assert m.output("acceleration", 1.0)(x, tau) == pytest.approx(expected, rel=1e-10)
