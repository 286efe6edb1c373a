"""The paper's study through `flexrig paper`: files, metrics and the paper's qualitative claims."""
import json

import numpy as np
import pytest

from flexrig.cli import main
from sim_plant.paper import run_case
from sim_plant.trajectory import METRIC_KEYS

from .oracles import full_history_metrics, max_increase, settle_time

CASES = ["PD1", "PD2", "kf200", "kf500", "kf1000"]


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    assert main(["paper", "--out", str(out)]) == 0
    return out, json.loads((out / "metrics.json").read_text())


def test_paper_writes_every_figure_and_the_metrics(study):
    out, table = study
    for i in range(2, 9):
        png = out / f"fig{i}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    assert sorted(table) == sorted(CASES)
    for m in table.values():
        assert set(m) == set(METRIC_KEYS) and all(np.isfinite(v) for v in m.values())


def test_faster_pd_excites_the_tip_more(study):
    _, t = study
    assert t["PD2"]["theta_settle_s"] < t["PD1"]["theta_settle_s"]
    assert t["PD2"]["tip_overshoot_pct"] > 3 * t["PD1"]["tip_overshoot_pct"]


@pytest.mark.parametrize("case", ["kf200", "kf500", "kf1000"])
def test_strain_feedback_improves_the_tip_without_slowing_the_joint(study, case):
    _, t = study
    assert t[case]["tip_overshoot_pct"] < t["PD2"]["tip_overshoot_pct"]
    assert t[case]["tip_settle_s"] < t["PD2"]["tip_settle_s"]
    assert t[case]["theta_settle_s"] <= t["PD2"]["theta_settle_s"]
    assert t[case]["peak_base_strain"] < t["PD2"]["peak_base_strain"]


def test_kf500_is_negligible_overshoot_and_kf1000_makes_it_visible(study):
    _, t = study
    assert t["kf500"]["tip_overshoot_pct"] < 1.0
    assert t["kf1000"]["tip_overshoot_pct"] > t["kf500"]["tip_overshoot_pct"]


def test_lyapunov_function_never_rises(study):
    _, t = study
    for case in CASES:
        assert t[case]["lyapunov_max_increase"] < 1e-6
        assert t[case]["final_theta_error"] < 1e-3


def test_theorem_1_dV_equals_minus_kv_thetadot_squared():
    tr = run_case("kf500")
    V = tr.lyapunov
    dissipated = np.concatenate([[0.0], np.cumsum(0.5 * (tr.thetadot[1:] ** 2 + tr.thetadot[:-1] ** 2) * np.diff(tr.t))]) * 5.83
    assert np.max(np.abs(V - V[0] + dissipated)) < 2e-4 * V[0]  # trapezoid on a 1 ms grid


def test_settle_time_and_max_increase_definitions():
    t = np.arange(6.0)
    assert settle_time(t, np.array([5, 3, 0.1, 2, 0.1, 0.0]), 0.5) == 4.0
    assert settle_time(t, np.zeros(6), 0.5) == 0.0
    assert max_increase(np.array([3.0, 2.0, 2.5, 1.0, 1.2])) == pytest.approx(0.5)


def test_online_metrics_equal_the_full_history_ones_on_the_paper_cases(study):
    """The project computes its metrics online, sample by sample (sim_plant.metrics); the
    summaries must keep exactly the values the full-history definitions give."""
    _, table = study
    for case in CASES:
        ref = full_history_metrics(run_case(case))
        assert table[case] == pytest.approx(ref, rel=1e-12, abs=1e-15), case
