"""flexrig sweep: the compiled kernels equal the firmware's own loop, case by case; the
command writes its table and plot; chunks run on local processes or a Dask cluster."""
import csv
import json

import pytest

from firmware_model import Channel
from flexrig.cli import main
from flexrig.sweep import build_cases, run_cases
from sim_plant import BeamParams, build_model
from sim_plant.direct import run_direct
from sim_plant.sweep import Case, case_config, run_batch
from sim_plant.trajectory import METRIC_KEYS, metrics


def firmware_metrics(c: Case, duration):
    return metrics(run_direct(build_model(c.params), case_config(c), duration).trajectory)


@pytest.mark.parametrize("heterogeneous", [False, True])
def test_compiled_kernels_equal_the_firmware_loop(heterogeneous):
    if heterogeneous:  # different plants and channel kinds: the batched-matrix path
        cases = [Case(params=BeamParams(tip_mass_kg=0.0), channels=(Channel("strain", 0.2, 300.0),), theta_f=-0.3),
                 Case(params=BeamParams(length_m=1.3, damping_ratio=0.02), channels=(Channel("acceleration", 1.3, 1.0),)),
                 Case(params=BeamParams(hub_inertia_kgm2=0.3), kp=30.0, kv=3.0, channels=(Channel("rotation", 1.0, 2000.0),), torque_limit=2.0)]
    else:
        cases = [Case(channels=(Channel("strain", 0.0, kf),)) for kf in (0.0, 200.0, 500.0, 1000.0)]
    got = run_batch(cases, 3.0, kernel="jit")
    for c, m in zip(cases, got):
        ref = firmware_metrics(c, 3.0)
        for k in METRIC_KEYS:
            assert m[k] == pytest.approx(ref[k], rel=1e-9, abs=1e-12), k


def test_grid_and_random_case_building():
    cases, rows = build_cases({"kf": "0:1000:3", "kp": "10:20:2"}, None)
    assert len(cases) == 6 and {r["kf"] for r in rows} == {0.0, 500.0, 1000.0}
    assert cases[5].kp == 20.0 and cases[5].channels[0].kf == 1000.0
    cases, rows = build_cases({"kf": "100:900", "tip_mass": "0:0.2", "rate": "1000"}, random_n=20, seed=3)
    assert len(cases) == 20 and all(100 <= c.channels[0].kf <= 900 and 0 <= c.params.tip_mass_kg <= 0.2 for c in cases)


def test_sweep_command_writes_table_and_plot(tmp_path, capsys):
    assert main(["sweep", "--kf", "0:1000:5", "--duration", "3", "--out", str(tmp_path), "--json", "--workers", "2"]) == 0
    s = json.loads(capsys.readouterr().out)
    rows = list(csv.DictReader(open(tmp_path / "sweep.csv")))
    assert s["cases"] == 5 and len(rows) == 5 and rows[2]["kf"] == "500.0"
    over = [float(r["tip_overshoot_pct"]) for r in rows]
    assert over[2] < over[0]  # strain feedback reduces the tip overshoot (the paper's trend)
    assert (tmp_path / "sweep.png").read_bytes()[:4] == b"\x89PNG"


def test_local_processes_give_the_same_results_as_one():
    cases, _ = build_cases({"kf": "0:1000:6", "noise": "0:0.01:2"}, None)
    one = run_cases(cases, 1.0, workers=1, chunk=4)
    two = run_cases(cases, 1.0, workers=2, chunk=4)
    assert one == two


@pytest.mark.parametrize("bad", [["--kf", "abc"], ["--kf", "0:1"], ["--kf", "0:1:2.5"], ["--kp", "nan"]])
def test_bad_specs_are_one_line(bad, tmp_path, capsys):
    assert main(["sweep", *bad, "--out", str(tmp_path)]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_sweep_on_a_local_dask_cluster_on_loopback():
    import distributed  # in the test extras

    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None) as cluster:
        cases, _ = build_cases({"kf": "0:1000:4"}, None)
        remote = run_cases(cases, 1.0, dask_address=cluster.scheduler_address, chunk=2)
    local = run_cases(cases, 1.0, workers=1, chunk=2)
    assert remote == local


def test_the_kernel_and_the_firmware_agree_with_noise_statistically():
    cases = [Case(channels=(Channel("strain", 0.0, 500.0),), noise=0.02, seed=s) for s in range(40)]
    a = [m["tip_overshoot_pct"] for m in run_batch(cases, 2.0, kernel="firmware")]
    b = [m["tip_overshoot_pct"] for m in run_batch(cases, 2.0, kernel="jit")]
    clean = run_batch(cases[:1], 2.0, kernel="jit")[0]["tip_overshoot_pct"]
    assert abs(sum(a) / 40 - sum(b) / 40) < 0.1 * max(1e-3, clean) + 0.05  # different streams, same distribution
    assert len(set(b)) > 30  # the noise really varies per case


def test_shared_plant_lane_kernel_equals_the_per_case_kernel(monkeypatch):
    pytest.importorskip("numba")
    import sim_plant.sweep as sweep

    # 70 cases: one whole block of 64 lanes and a padded one; noise, two channels, saturation, gains and setpoints
    two = (Channel("strain", 0.0, 400.0), Channel("acceleration", 1.0, 1.5))
    cases = [Case(kp=10.0 + i, kv=4.0 + 0.05 * i, channels=two, theta_f=0.5 - 0.01 * i, torque_limit=2.0 + 0.2 * i,
                  noise=0.02 if i % 4 == 0 else 0.0, seed=i) for i in range(70)]
    lanes = run_batch(cases, 1.5, kernel="jit")
    real = sweep._plant_arrays

    def unshared(*a, **k):  # the same arrays, declared per-case: the one-case-per-iteration kernel runs
        out = list(real(*a, **k))
        out[1] = False
        return tuple(out)

    monkeypatch.setattr(sweep, "_plant_arrays", unshared)
    per_case = run_batch(cases, 1.5, kernel="jit")
    assert any(m["peak_torque"] == c.torque_limit for m, c in zip(lanes, cases))  # some cases saturate
    for a, b in zip(lanes, per_case):
        for k in METRIC_KEYS:
            assert a[k] == pytest.approx(b[k], rel=1e-9, abs=1e-12), k  # (the noise streams are the same too)


def test_a_sweep_with_a_rig_file_runs_its_real_hub(tmp_path, capsys):
    """--rig: the rig file's plant, gains and [hub] are the base case; its hub effects change the
    runs (against the same cases with the ideal hub), and the command's table is those runs."""
    from dataclasses import replace

    from flexrig.rigfile import load_rig
    from flexrig.sweep import rig_case
    from sim_plant.hub import HubConfig

    rig = load_rig("examples/real-hub.toml")
    base = rig_case(rig)
    cases, _ = build_cases({"kf": "300:600:2"}, None, base=base)
    assert all(c.hub == rig.hub and not c.hub.ideal and c.params == rig.plant for c in cases)
    assert [c.channels[0].kf for c in cases] == [300.0, 600.0]
    real = run_batch(cases, 1.0)
    ideal = run_batch([replace(c, hub=HubConfig()) for c in cases], 1.0, kernel="firmware")
    assert all(abs(r["peak_torque"] - i["peak_torque"]) > 1e-3 or abs(r["tip_overshoot_pct"] - i["tip_overshoot_pct"]) > 1e-3
               for r, i in zip(real, ideal))
    assert main(["sweep", "--rig", "examples/real-hub.toml", "--kf", "300:600:2", "--duration", "1", "--workers", "1",
                 "--out", str(tmp_path), "--json"]) == 0
    capsys.readouterr()
    rows = list(csv.DictReader(open(tmp_path / "sweep.csv")))
    assert [float(r["peak_torque"]) for r in rows] == pytest.approx([m["peak_torque"] for m in real], rel=1e-12)
