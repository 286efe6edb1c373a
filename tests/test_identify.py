"""`flexrig identify` (issue 18) on logs the project's own rig produced from a plant that is not the
paper's, with sensor noise, quantisation and damping: every identified value lies within its
stated uncertainty of the truth, the uncertainties are small enough to mean something, the rig
file written loads; a log without the experiments it needs and bad input are one line, exit 2."""
from __future__ import annotations

import json

import pytest

from flexrig.cli import main
from flexrig.experiments import parse_experiment, run_experiments
from flexrig.identify import fitted_parameters
from flexrig.rigfile import load_rig

TRUTH = """
[plant]
length_m = 0.8
flexural_rigidity_nm2 = 2.6
linear_density_kg_per_m = 0.13
tip_mass_kg = 0.08
hub_inertia_kgm2 = 0.35
damping_ratio = 0.012

[driver]
velocity_noise_rad_s = 0.002

[[strain_gauges]]
location_m = 0.0
neutral_axis_m = 0.0012
noise_ustrain = 0.5
adc_step_ustrain = 0.5

[[strain_gauges]]
location_m = 0.3
neutral_axis_m = 0.0009
noise_ustrain = 0.5
adc_step_ustrain = 0.5

[accelerometer]
noise_m_s2 = 0.02
"""
# what the lab knows before identifying: the geometry and where the gauges are; the rest is the
# paper's values (a start 30 % and more off)
START = """
[plant]
length_m = 0.8

[[strain_gauges]]
location_m = 0.0
adc_step_ustrain = 0.5

[[strain_gauges]]
location_m = 0.3
adc_step_ustrain = 0.5
"""


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    d = tmp_path_factory.mktemp("identify")
    (d / "truth.toml").write_text(TRUTH)
    (d / "start.toml").write_text(START)
    truth = load_rig(d / "truth.toml")
    specs = parse_experiment("step:duration=1.5") + parse_experiment("chirp:duration=5") + parse_experiment("release:duration=4")
    run = run_experiments(truth, specs, d / "can.log")
    assert [e["outcome"] for e in run.experiments] == ["completed"] * 3
    return d, truth


@pytest.fixture(scope="module")
def identified(lab):
    d, truth = lab
    out = d / "out"
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["identify", str(d / "can.log"), "--rig", str(d / "start.toml"), "--out", str(out), "--json"]) == 0
    return out, json.loads(buf.getvalue()), truth


def test_every_identified_value_is_within_its_stated_uncertainty_of_the_truth(identified):
    out, summ, truth = identified
    for p in fitted_parameters(truth):
        got = summ[p.key]
        true = p.get(truth)
        assert abs(got["value"] - true) <= got["uncertainty"], f"{p.key}: {got} against the truth {true}"
        assert got["uncertainty"] < 0.05 * true, f"{p.key}: an uncertainty of {got['uncertainty']} says little"
    start = load_rig(out.parent / "start.toml")
    assert abs(start.plant.hub_inertia_kgm2 - truth.plant.hub_inertia_kgm2) > 0.1  # (the fit moved far from where it started)


def test_the_modes_measured_are_the_plants(identified):
    from flexrig.identify import model_modes

    out, summ, truth = identified
    f_true, z_true = model_modes(truth)
    assert len(summ["modes_hz"]) >= 2
    rig = load_rig(out / "identified.toml")
    info = rig.identification
    for f, u, ft in zip(info.mode_frequencies_hz, info.mode_frequency_uncertainties_hz, f_true):
        assert abs(f - ft) <= u
    for z, u, zt in zip(info.mode_damping_ratios, info.mode_damping_uncertainties, z_true):
        assert abs(z - zt) <= u


def test_the_identified_rig_file_loads_with_the_fitted_plant_and_its_uncertainties(identified):
    out, summ, truth = identified
    rig = load_rig(out / "identified.toml")
    assert rig.plant.flexural_rigidity_nm2 == pytest.approx(summ["plant.flexural_rigidity_nm2"]["value"], rel=1e-5)
    assert rig.strain_gauges[1].neutral_axis_m == pytest.approx(summ["strain_gauges[1].neutral_axis_m"]["value"], rel=1e-5)
    assert rig.identification.tip_mass_kg_uncertainty == pytest.approx(summ["plant.tip_mass_kg"]["uncertainty"], rel=1e-2)
    assert len(rig.identification.neutral_axis_m_uncertainty) == 2
    report = (out / "report.md").read_text()
    assert "| 1 |" in report and "RMS residual" in report
    assert all((out / f).stat().st_size > 1000 for f in ("modes.png", "records.png", "residuals.png"))


def test_a_log_without_a_release_is_refused_naming_it(tmp_path, capsys):
    run_experiments(load_rig(None), parse_experiment("step:duration=0.5"), tmp_path / "step.log")
    (tmp_path / "kept").mkdir()
    for out in (tmp_path / "o" / "deeper", tmp_path / "kept"):
        assert main(["identify", str(tmp_path / "step.log"), "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "lacks a release experiment" in err and "flexrig ctl experiment release" in err
    assert not (tmp_path / "o").exists()  # the refusal leaves no empty folder of its own making behind
    assert (tmp_path / "kept").is_dir()  # and removes none it did not make


def test_a_log_of_a_regulation_run_is_refused_naming_both_experiments(tmp_path, capsys):
    assert main(["sim", "--duration", "0.3", "--out", str(tmp_path), "--json"]) == 0
    capsys.readouterr()
    assert main(["identify", str(tmp_path / "can.log"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "lacks a release experiment" in err


@pytest.mark.parametrize("content, name, needle", [
    (None, "absent.log", "no such log file"),
    (b"this is not a candump line\n", "garbage.log", "not a CAN log python-can reads"),
    (b"\x00\x01\x02", "frames.xyz", "not a CAN log python-can reads"),
    (b"", "empty.log", "holds no CAN frames"),
    (bytes(range(256)) * 20, "garbage.blf", "not a CAN log python-can reads"),  # (the BLF reader's own error)
    (b"(0.000000) can0 123#00\n", "foreign.log", "has no TorqueCommand, MotorFeedback, StrainSample, TipAccel frames"),
])
def test_bad_input_is_one_line_exit_2(tmp_path, capsys, content, name, needle):
    p = tmp_path / name
    if content is not None:
        p.write_bytes(content)
    assert main(["identify", str(p), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err, err


def test_a_start_far_off_still_finds_the_plant(lab, tmp_path, capsys):
    """EI twice the truth and no tip mass at all: the measured modes move the start (EI and the
    tip mass to the frequencies) before the fit over the records."""
    d, truth = lab
    (tmp_path / "far.toml").write_text(START.replace("length_m = 0.8", "length_m = 0.8\nflexural_rigidity_nm2 = 5.0\ntip_mass_kg = 0.0"))
    assert main(["identify", str(d / "can.log"), "--rig", str(tmp_path / "far.toml"), "--out", str(tmp_path / "o"), "--json"]) == 0
    summ = json.loads(capsys.readouterr().out)
    assert summ["chi2"] < 4
    for p in fitted_parameters(truth):
        assert abs(summ[p.key]["value"] - p.get(truth)) <= summ[p.key]["uncertainty"], p.key


def identify_hub_lab(tmp_path, capsys, truth_hub: str, start_hub: str):
    """The lab's TRUTH and START with these [hub] lines; the truth's step, chirp and release logged
    and identified from the start.  (truth, start, the summary)."""
    (tmp_path / "truth.toml").write_text(TRUTH + "\n[hub]\n" + truth_hub)
    (tmp_path / "start.toml").write_text(START + "\n[hub]\n" + start_hub)
    truth, start = load_rig(tmp_path / "truth.toml"), load_rig(tmp_path / "start.toml")
    specs = parse_experiment("step:duration=1.5") + parse_experiment("chirp:duration=3") + parse_experiment("release:duration=3")
    run_experiments(truth, specs, tmp_path / "can.log")
    assert main(["identify", str(tmp_path / "can.log"), "--rig", str(tmp_path / "start.toml"), "--out", str(tmp_path / "o"), "--json"]) == 0
    summ = json.loads(capsys.readouterr().out)
    for p in fitted_parameters(truth):
        assert abs(summ[p.key]["value"] - p.get(truth)) <= summ[p.key]["uncertainty"], (p.key, summ[p.key], p.get(truth))
    return truth, start, summ


# issue 21: the hub's viscous friction (a bearing and gear's, not the paper's ideal hub) is fitted
# when the rig file starts it nonzero; the start here is 50 % high
def test_the_hubs_viscous_friction_is_fitted_within_its_stated_uncertainty(tmp_path, capsys):
    truth, start, summ = identify_hub_lab(tmp_path, capsys, "viscous_friction_nms_per_rad = 0.03\n", "viscous_friction_nms_per_rad = 0.045\n")
    assert [p.key for p in fitted_parameters(start)][-1] == "hub.viscous_friction_nms_per_rad"
    assert "hub.viscous_friction_nms_per_rad" not in [p.key for p in fitted_parameters(load_rig(None))]  # (the ideal hub: not fitted)
    got = summ["hub.viscous_friction_nms_per_rad"]
    assert abs(got["value"] - 0.03) <= got["uncertainty"] < 0.3 * 0.03, got
    rig = load_rig(tmp_path / "o" / "identified.toml")
    assert rig.hub.viscous_friction_nms_per_rad == pytest.approx(got["value"], rel=1e-5)
    assert rig.identification.viscous_friction_nms_per_rad_uncertainty == pytest.approx(got["uncertainty"], rel=1e-2)


# issue 21: the hub's Coulomb friction (with a breakaway level a quarter above it, and viscous
# friction) is fitted in a second stage through HubPlant, stick and slip located; the start a third
# low, its static level at the same ratio
def test_the_hubs_coulomb_friction_is_fitted_within_its_stated_uncertainty(tmp_path, capsys):
    truth, start, summ = identify_hub_lab(tmp_path, capsys, "coulomb_friction_nm = 0.06\nstatic_friction_nm = 0.075\nviscous_friction_nms_per_rad = 0.03\n",
                                          "coulomb_friction_nm = 0.04\nstatic_friction_nm = 0.05\nviscous_friction_nms_per_rad = 0.045\n")
    assert [p.key for p in fitted_parameters(start)][-2:] == ["hub.viscous_friction_nms_per_rad", "hub.coulomb_friction_nm"]
    assert summ["chi2"] < 4
    got = summ["hub.coulomb_friction_nm"]
    assert abs(got["value"] - 0.06) <= got["uncertainty"] < 0.05 * 0.06, got
    rig = load_rig(tmp_path / "o" / "identified.toml")
    assert rig.hub.coulomb_friction_nm == pytest.approx(got["value"], rel=1e-5)
    assert rig.hub.static_friction_nm == pytest.approx(1.25 * got["value"], rel=1e-5)  # (not fitted: the start's ratio)
    assert rig.identification.coulomb_friction_nm_uncertainty == pytest.approx(got["uncertainty"], rel=1e-2)
    assert "static_friction_nm` is not fitted" in (tmp_path / "o" / "report.md").read_text()


@pytest.mark.parametrize("hub, needle", [
    ("cogging_amplitudes_nm = [0.01]\ncogging_harmonics = [84]", "not cogging_amplitudes_nm"),
    ("backlash_rad = 0.004\ncontact_stiffness_nm_per_rad = 1e4\nmotor_inertia_kgm2 = 1e-4", "not backlash_rad"),
    ("static_friction_nm = 0.05", "give coulomb_friction_nm a start"),
])
def test_a_start_with_cogging_or_backlash_is_refused_in_one_line(lab, tmp_path, capsys, hub, needle):
    d, _ = lab
    (tmp_path / "start.toml").write_text(START + "\n[hub]\n" + hub + "\n")
    assert main(["identify", str(d / "can.log"), "--rig", str(tmp_path / "start.toml"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err, err


def test_a_record_with_frames_lost_to_corruption_is_refused_not_fitted(lab, tmp_path, capsys):
    """Frames the E2E checks drop leave holes in a record: beyond MAX_MISSING of a signal's
    samples the record is refused with the count, never fitted as if the torque had been zero."""
    d, _ = lab
    lines = (d / "can.log").read_text().splitlines()
    t_end = float(lines[-1].split()[0][1:-1])
    bad = []
    for i, line in enumerate(lines):  # every 20th frame of the last two seconds (the release): all 0xFF, the CRC fails
        stamp, channel, frame, *flags = line.split()
        if i % 20 == 0 and float(stamp[1:-1]) > t_end - 2.0:
            ident, _, data = frame.partition("#")
            line = " ".join([stamp, channel, f"{ident}#{'FF' * (len(data) // 2)}", *flags])
        bad.append(line)
    (tmp_path / "corrupt.log").write_text("\n".join(bad) + "\n")
    assert main(["identify", str(tmp_path / "corrupt.log"), "--rig", str(d / "start.toml"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "the release experiment" in err and "dropped by the E2E checks): record it again" in err, err
