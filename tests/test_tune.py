"""`flexrig tune` (issue 18): on the paper's plant it finds gains at least as good as the paper's
kf = 500 case by its own objective and says by how much; the gains it writes meet every limit when
run again, independently, on the sweep kernel and across the uncertainty box of an identified rig."""
from __future__ import annotations

import contextlib
import io
import json
import tomllib
from dataclasses import replace

import pytest

from firmware_model import Channel
from flexrig.cli import main
from sim_plant.sweep import Case, run_batch


def _tune(*args: str) -> dict:
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(["tune", *args, "--json"])
    assert code == 0
    return _strict(buf.getvalue())


def _strict(text: str) -> dict:
    """JSON as any strict parser reads it: Infinity and NaN are not JSON."""
    def refuse(name):
        raise AssertionError(f"{name} in the summary")
    return json.loads(text, parse_constant=refuse)


def test_rig_file_gains_outside_the_limits_are_reported_as_such_in_strict_json(tmp_path):
    # kf = 500 overshoots 0.54 %: under --max-overshoot 0.3 the rig file's gains are infeasible
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(["tune", "--max-overshoot", "0.3", "--out", str(tmp_path), "--json"])
    summ = _strict(buf.getvalue())
    assert code == (0 if summ["feasible"] else 1)
    assert summ["rig_file_feasible"] is False and "overshoot" in summ["rig_file_why"]
    assert summ["rig_file_tip_settle_s"] == pytest.approx(run_batch([Case()], 10.0)[0]["tip_settle_s"])  # measured, though infeasible
    assert summ["improvement_pct"] is None  # no objective to compare against


@pytest.fixture(scope="module")
def paper(tmp_path_factory):
    out = tmp_path_factory.mktemp("tune")
    return out, _tune("--out", str(out))


def test_on_the_paper_plant_it_is_at_least_as_good_as_kf500_and_says_by_how_much(paper):
    out, summ = paper
    kf500 = run_batch([Case()], 10.0)[0]  # the paper's kf = 500 case, as the sweep kernel runs it
    assert summ["rig_file_tip_settle_s"] == pytest.approx(kf500["tip_settle_s"])
    assert summ["tip_settle_s"] <= kf500["tip_settle_s"] and summ["improvement_pct"] >= 0
    report = (out / "report.md").read_text()
    assert f"{summ['improvement_pct']:.1f} % better than the rig file's" in report
    assert (out / "tradeoff.png").stat().st_size > 5000 and (out / "response.png").stat().st_size > 5000


def test_the_fragment_holds_gains_that_meet_every_limit_when_run_again(paper):
    out, summ = paper
    frag = tomllib.loads((out / "gains.toml").read_text())["firmware"]
    kp, kv, kf = frag["kp_nm_per_rad"], frag["kv_nms_per_rad"], frag["channels"][0]["kf"]
    m = run_batch([Case(kp=kp, kv=kv, channels=(Channel(kf=kf),))], 10.0)[0]
    assert not m["faulted"] and m["tip_overshoot_pct"] <= 5.0 and m["peak_torque"] <= 0.95 * 10.0
    assert m["tip_settle_s"] == pytest.approx(summ["tip_settle_s"], rel=1e-3, abs=2e-3)
    assert 1 - 1e-3 * (kp + kf * m["peak_base_strain"] ** 2) / (2 * kv) >= 0.5 and summ["firmware_dt_margin"] >= 0.5


def test_an_identified_rig_is_tuned_across_its_uncertainty(tmp_path):
    from flexrig.rigfile import load_rig
    from flexrig.tune import corners

    rig_file = tmp_path / "identified.toml"
    rig_file.write_text("[plant]\nlength_m = 0.8\nflexural_rigidity_nm2 = 2.6\nlinear_density_kg_per_m = 0.13\ntip_mass_kg = 0.08\n"
                        "hub_inertia_kgm2 = 0.35\ndamping_ratio = 0.012\n\n[identification]\nflexural_rigidity_nm2_uncertainty = 0.2\n"
                        "tip_mass_kg_uncertainty = 0.01\n")
    summ = _tune("--rig", str(rig_file), "--out", str(tmp_path / "o"), "--max-overshoot", "3")
    assert summ["plants"] == 5  # the nominal and the four corners of EI and the tip mass
    rig = load_rig(rig_file)
    frag = tomllib.loads((tmp_path / "o" / "gains.toml").read_text())["firmware"]
    ch = (replace(Channel(), kf=frag["channels"][0]["kf"]),)
    runs = run_batch([Case(params=p, kp=frag["kp_nm_per_rad"], kv=frag["kv_nms_per_rad"], channels=ch) for p in corners(rig, 0.0)], 10.0)
    assert all(m["tip_overshoot_pct"] <= 3.0 and m["peak_torque"] <= 9.5 and not m["faulted"] for m in runs)
    assert max(m["tip_settle_s"] for m in runs) == pytest.approx(summ["tip_settle_s"], rel=1e-3, abs=2e-3)


@pytest.mark.parametrize("args, needle", [
    (["--torque-fraction", "1.5"], "--torque-fraction must be in"),
    (["--spread", "-0.1"], "--spread must be in"),
    (["--rig", "/nonexistent.toml"], "cannot read rig file"),
])
def test_bad_options_are_one_line_exit_2(args, needle, tmp_path, capsys):
    assert main(["tune", *args, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err


def test_on_a_local_dask_cluster_it_chooses_the_same_gains(paper, tmp_path):
    distributed = pytest.importorskip("distributed")  # (in the test extras: installed wherever the suite runs)
    out, local = paper
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None) as cluster:
        remote = _tune("--out", str(tmp_path), "--dask", cluster.scheduler_address)
    assert (remote["kp"], remote["kv"], remote["kf"], remote["tip_settle_s"]) == (local["kp"], local["kv"], local["kf"], local["tip_settle_s"])


def test_the_cases_tune_runs_carry_the_rig_files_hub():
    from flexrig.rigfile import load_rig
    from flexrig.tune import Candidate, _cases, corners

    rig = load_rig("examples/real-hub.toml")
    g = rig.firmware.gains
    cands = [Candidate(g.kp_nm_per_rad, g.kv_nms_per_rad, tuple(c.kf for c in g.channels))]
    cases = _cases(rig, cands, corners(rig, 0.1))
    assert len(cases) > 1 and all(c.hub == rig.hub and not c.hub.ideal for c in cases)
    assert all(c.hub.ideal for c in _cases(load_rig(None), cands, [load_rig(None).plant]))
