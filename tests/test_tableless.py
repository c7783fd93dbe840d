"""Calibration without a table: six orientations and three turns (analysis/tableless.py), against
simulated truth by Monte Carlo, against imucal on its published session, the sections and
turns it refuses, imucal's calibration JSON both ways, and the commands."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from analysis.error_model import compensate
from analysis.tableless import calibrate_tableless
from bench.cli import main
from reports.calibration_file import model_from_document
from reports.imucal_file import from_imucal, to_imucal
from tests.conftest import ROOT
from tests.tableless_sessions import G, noise_models, random_truth, session

IMUCAL = ROOT / "tests" / "data" / "imucal"
CSV, SECTIONS = IMUCAL / "example_ferraris_session.csv", IMUCAL / "example_ferraris_session_list.json"


def _z(cal, truth) -> dict[str, np.ndarray]:
    a, g = cal.accelerometer, cal.gyroscope
    return {"accel K": ((a.matrix - truth["k_a"]) / a.matrix_sigma).ravel(), "accel b": (a.bias - truth["b_a"]) / a.bias_sigma,
            "gyro K": ((g.matrix - truth["k_g"]) / g.matrix_sigma).ravel(), "gyro b": (g.bias - truth["b_g"]) / g.bias_sigma,
            "gyro G": np.diag((g.g_sensitivity - truth["g"])) / np.diag(g.g_sensitivity_sigma)}


def test_thirty_simulated_sessions_are_within_their_sigmas():
    """Hand-like turns, white and Gauss-Markov noise, the Earth rate at an unknown heading: every
    parameter group's z-scores have a standard deviation near 1 and about 4.6 % beyond 2 sigma."""
    accel_noise, gyro_noise = noise_models()
    found: dict[str, list] = {}
    for seed in range(30):
        rng = np.random.default_rng(seed)
        truth = random_truth(rng)
        result = calibrate_tableless(*session(rng, truth), G, accel_noise, gyro_noise)
        assert result.rejected == () and result.calibration.n_dynamic == 3
        for group, z in _z(result.calibration, truth).items():
            found.setdefault(group, []).extend(z)
    every = np.concatenate([np.array(v) for v in found.values()])
    assert len(every) == 30 * 27 and 0.03 < np.mean(np.abs(every) > 2) < 0.07, np.mean(np.abs(every) > 2)
    for group, z in found.items():
        assert 0.8 < np.std(z) < 1.2 and abs(np.mean(z)) < 0.3, (group, np.std(z), np.mean(z))


def test_a_turn_that_is_not_the_one_declared_is_reported_not_fitted():
    rng = np.random.default_rng(3)
    truth = random_truth(rng)
    static, rotations = session(rng, truth, turns={"y": -math.pi})  # half a turn, declared as a whole one
    result = calibrate_tableless(static, rotations, G, *noise_models())
    (label, why), = result.rejected
    assert label == "y_rot" and "deg about its axis, not the -360 deg declared" in why and "turned -17" in why
    cal = result.calibration
    assert cal.n_dynamic == 2 and np.isnan(cal.gyroscope.matrix_sigma[:, 1]).all()
    names = {n.name: n.reason for n in cal.not_estimated}
    assert names["gyro.scale_factor.y"] == "no rotation about y that looks like the turn declared"
    assert {"gyro.misalignment.xy", "gyro.misalignment.zy"} <= set(names)
    # a unit that does not end where it started (moved during the turn)
    tipped = rotations[0].first_direction + np.array([0.0, 0.2, 0.0])  # 11.3 deg from where it started
    moved = rotations[0].__class__(**{**rotations[0].__dict__, "last_direction": tipped / np.linalg.norm(tipped)})
    result = calibrate_tableless(static, [moved, rotations[2]], G, *noise_models())
    assert "ends 11.3 deg from the orientation it started in" in result.rejected[0][1]


def test_a_fixture_that_is_not_square_widens_the_sigmas_and_says_so():
    rng = np.random.default_rng(4)
    truth = random_truth(rng)
    static, rotations = session(rng, truth)
    tilted = [s.__class__(**{**s.__dict__, "direction": s.direction}) for s in static]
    tilted[0] = tilted[0].__class__(**{**static[0].__dict__, "accel": static[0].accel + np.array([0.0, 0.1, 0.0])})  # ~0.6 deg
    plain = calibrate_tableless(static, rotations, G, *noise_models())
    wide = calibrate_tableless(tilted, rotations, G, *noise_models())
    assert not any("disagree" in n for n in plain.notes)
    note = next(n for n in wide.notes if n.startswith("accelerometer: the static sections disagree beyond their noise"))
    ratio = wide.calibration.accelerometer.bias_sigma / plain.calibration.accelerometer.bias_sigma
    assert np.allclose(ratio, ratio[0]) and ratio[0] > 3 and f"{ratio[0]:.2f}" in note


@pytest.fixture(scope="module")
def imucal_result():
    """imucal's own Ferraris calibration of its published session (102.4 Hz, m/s^2 and deg/s)."""
    import pandas as pd
    from imucal import FerrarisCalibration, ferraris_regions_from_section_list

    data = pd.read_csv(CSV).set_index("n_samples")
    sections = pd.DataFrame(json.loads(SECTIONS.read_text())).T
    regions = ferraris_regions_from_section_list(data, sections)
    return FerrarisCalibration().compute(regions, sampling_rate_hz=102.4, from_acc_unit="m/s^2", from_gyr_unit="deg/s")


def test_on_imucal_s_published_session_ours_and_imucal_s_agree_within_our_sigmas(tmp_path, imucal_result, capsys):
    """The same data, the same g (imucal's fixed 9.81 m/s^2): K of both triads and the gyro bias
    within our 1-sigma; the accelerometer bias within 2 sigma (imucal takes it from each axis's two
    opposite sections alone, we from all six by least squares: they differ where the sections
    disagree, and here they disagree far beyond the noise, which widens our sigmas and is said)."""
    assert main(["analyze", str(CSV), "--sections", str(SECTIONS), "--rate", "102.4", "--gravity", "9.81",
                 "--dut", "IMUCAL-EX", "--out", str(tmp_path), "-q"]) == 0
    out = capsys.readouterr().out
    assert "6 static sections, 3 rotations (a table-less session)" in out and "the static sections disagree" in out
    doc = json.loads((tmp_path / "IMUCAL-EX" / "calibration.json").read_text())
    theirs = model_from_document(from_imucal(json.loads(imucal_result.to_json()), "IMUCAL-EX", "test"))
    a, g = doc["accelerometer"], doc["gyroscope"]
    d = math.pi / 180
    assert np.all(np.abs(np.array(a["matrix"]) - theirs.accel_matrix) < np.array(a["matrix_sigma"]))
    assert np.all(np.abs(np.array(g["matrix"]) - theirs.gyro_matrix) < np.array(g["matrix_sigma"]))
    assert np.all(np.abs(np.array(g["bias"]) - theirs.gyro_bias) < np.array(g["bias_sigma"]))
    assert np.all(np.abs(np.array(a["bias"]) - theirs.accel_bias) < 2 * np.array(a["bias_sigma"]))
    assert np.all(np.abs(np.diag(np.array(g["g_sensitivity"]) - theirs.g_sensitivity)) < 2 * np.diag(np.array(
        [[s or 0 for s in row] for row in g["g_sensitivity_sigma"]])))
    assert abs(theirs.gyro_bias[0] / d + 0.5997) < 1e-3  # the unit's x gyro bias, deg/s, as imucal gives it


def test_imucal_s_calibration_json_both_ways_compensates_as_imucal_does(tmp_path, imucal_result):
    """imucal's document to ours: our compensation of samples equals imucal's calibrate(); ours to
    imucal's and back: the same numbers; and imucal reads what we write and calibrates with it as we do."""
    from imucal import CalibrationInfo

    rng = np.random.default_rng(0)
    acc, gyr = rng.normal(0, 9.81, (50, 3)), rng.normal(0, 100.0, (50, 3))  # m/s^2, deg/s
    theirs = json.loads(imucal_result.to_json())
    ours = from_imucal(theirs, "SN", "test")
    omega, force = compensate(model_from_document(ours), np.radians(gyr), acc)
    acc_cal, gyr_cal = imucal_result.calibrate(acc, gyr, "m/s^2", "deg/s")
    np.testing.assert_allclose(force, acc_cal, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.degrees(omega), gyr_cal, rtol=1e-12, atol=1e-10)
    back = to_imucal(ours)
    info = CalibrationInfo.from_json(json.dumps(back))
    again = info.calibrate(acc, gyr, "m/s^2", "deg/s")
    np.testing.assert_allclose(again[0], acc_cal, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(again[1], gyr_cal, rtol=1e-12, atol=1e-10)
    ours_again = from_imucal(back, "SN", "test")
    for triad in ("accelerometer", "gyroscope"):
        np.testing.assert_allclose(ours_again[triad]["matrix"], ours[triad]["matrix"], rtol=0, atol=1e-15)
    with pytest.raises(Exception, match="raw counts have no SI meaning"):
        from_imucal({**theirs, "from_acc_unit": "a.u."}, "SN", "test")


def test_bench_convert_writes_each_way_and_never_over_a_file(tmp_path, capsys):
    doc = tmp_path / "calibration.json"
    assert main(["analyze", str(CSV), "--sections", str(SECTIONS), "--rate", "102.4", "--latitude", "49.6", "--height", "280",
                 "--dut", "EX", "--out", str(tmp_path / "cal"), "-q"]) == 0
    doc.write_text((tmp_path / "cal" / "EX" / "calibration.json").read_text())
    assert main(["convert", str(doc), str(tmp_path / "imucal.json")]) == 0
    imucal_doc = json.loads((tmp_path / "imucal.json").read_text())
    assert imucal_doc["cal_type"] == "Ferraris" and imucal_doc["gyr_unit"] == "deg/s"
    assert main(["convert", str(tmp_path / "imucal.json"), str(tmp_path / "back.json"), "--dut", "EX"]) == 0
    back = json.loads((tmp_path / "back.json").read_text())
    assert back["format"] == "bench-calibration" and "(no uncertainties)" in back["converted_from"]
    capsys.readouterr()
    assert main(["convert", str(tmp_path / "imucal.json"), str(tmp_path / "back.json")]) == 2
    assert "exists already and is never replaced" in capsys.readouterr().err


@pytest.mark.parametrize("sections, message", [
    ('{"x_p": {"start": 540, "end": 1271}, "odd": {"start": 1300, "end": 1400}}', "give 'up: +x' (a static section)"),
    ('{"x_p": {"start": 540, "end": 1271}, "x_a": {"start": 1000, "end": 2361}}', "sections 'x_p' and 'x_a' overlap"),
    ('{"x_p": {"start": 540, "end": 99999999}}', "at most 10376"),
    ('{"t": {"start": 1, "end": 500, "about": "+w"}}', "expected an axis such as +x"),
    ('{"t": {"start": 1, "end": 500, "about": "+x", "angle": "0 deg"}}', "the rotation's total angle"),
])
def test_a_bad_section_list_is_refused_with_its_line(tmp_path, capsys, sections, message):
    path = tmp_path / "s.json"
    path.write_text(sections)
    assert main(["analyze", str(CSV), "--sections", str(path), "--rate", "102.4", "--gravity", "9.81", "-q"]) == 2
    err = capsys.readouterr().err
    assert message in err and str(path) in err, err


def test_what_a_session_needs_is_asked_for(tmp_path, capsys):
    assert main(["analyze", str(CSV), "--sections", str(SECTIONS), "--gravity", "9.81"]) == 2
    assert "--rate HZ" in capsys.readouterr().err
    assert main(["analyze", str(CSV), "--sections", str(SECTIONS), "--rate", "102.4"]) == 2
    assert "give the local gravity" in capsys.readouterr().err
    assert main(["analyze", str(CSV), "--sections", str(SECTIONS), "--rate", "102.4", "--latitude", "nan"]) == 2
    assert "--latitude: nan deg is not a latitude" in capsys.readouterr().err
    bad = tmp_path / "bad.csv"
    bad.write_text("gyr_x,gyr_y,gyr_z,acc_x,acc_y,acc_z\n0,0,0,0,0,nan\n")
    assert main(["analyze", str(bad), "--sections", str(SECTIONS), "--rate", "102.4", "--gravity", "9.81"]) == 2
    assert f"{bad}:2: a value is not finite" in capsys.readouterr().err
