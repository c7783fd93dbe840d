"""Scale-factor asymmetry and nonlinearity (IEEE Std 952 / 1293): the figures of
known curves, their recovery from simulated units with sigmas that hold, what
the steps cannot determine, the station's truth block, and the whole bench:
bench run, calibration.json, the summary, the report and limits naming them."""

from __future__ import annotations

import json
import math

import h5py
import numpy as np
import pytest

from analysis.deterministic import StepMeans
from analysis.error_model import ImuErrorModel, ScaleFactorNonlinearity
from analysis.scale_factor_linearity import curve_linearity, fit_linearity, true_linearity
from tests.conftest import BUILTIN_STATION
from tests.thermal_units import D, G, plateau_steps

RATES = tuple(r * s for r in range(20, 201, 20) for s in (1, -1))  # deg/s: the shipped multirate test's
INPUTS = np.radians(RATES)


def test_a_straight_line_has_neither():
    lin = curve_linearity(np.array([1.01, 0.0, 0.0, 0.0]), np.zeros((4, 4)), INPUTS)
    assert lin.asymmetry == pytest.approx(0.0, abs=1e-15) and lin.nonlinearity == pytest.approx(0.0, abs=1e-15)
    assert lin.full_scale == pytest.approx(math.radians(200))


def test_the_figures_of_known_curves():
    """Asymmetry a|u|: SF+ - SF- = 2a exactly, and its deviation from the line through both
    signs is a (|u| - mean |u|); a cubic's deviation from its line, computed directly."""
    k, a = 1.0, 3e-4
    lin = curve_linearity(np.array([k, a, 0.0, 0.0]), np.zeros((4, 4)), INPUTS)
    assert lin.asymmetry == pytest.approx(2 * a / k, rel=1e-12)
    full = np.abs(INPUTS).max()
    assert lin.nonlinearity == pytest.approx(a * np.abs(np.abs(INPUTS) - np.abs(INPUTS).mean()).max() / (k * full), rel=1e-9)
    c = 5e-4
    lin = curve_linearity(np.array([k, 0.0, 0.0, c]), np.zeros((4, 4)), INPUTS)
    y = k * INPUTS + c * INPUTS**3 / full**2
    slope, intercept = np.polyfit(INPUTS, y, 1)
    deviation = y - (slope * INPUTS + intercept)
    assert lin.asymmetry == pytest.approx(0.0, abs=1e-12)
    assert lin.nonlinearity == pytest.approx(np.abs(deviation).max() / (slope * full), rel=1e-9)
    assert abs(lin.at_input) == pytest.approx(full)  # a cubic departs most at the ends


def test_the_sigma_is_the_first_order_propagation():
    """Coefficients drawn from a covariance give figures whose scatter is the reported sigma."""
    rng = np.random.default_rng(3)
    mean = np.array([1.0, 2e-4, 1e-4, -3e-4])
    cov = np.diag([1e-5, 1e-5, 1e-5, 1e-5]) ** 2
    lin = curve_linearity(mean, cov, INPUTS)
    draws = [curve_linearity(c, cov, INPUTS) for c in rng.multivariate_normal(mean, cov, 2000)]
    assert np.std([d.asymmetry for d in draws]) == pytest.approx(lin.asymmetry_sigma, rel=0.08)
    assert np.std([d.nonlinearity for d in draws]) == pytest.approx(lin.nonlinearity_sigma, rel=0.08)


def _unit(rng, shape: bool = True) -> ImuErrorModel:
    def nonlinearity(full):
        return ScaleFactorNonlinearity(full, *(rng.normal(0, 500e-6, 3) for _ in range(3))) if shape else None

    return ImuErrorModel(accel_matrix=np.eye(3) + rng.normal(0, 3e-3, (3, 3)), accel_bias=rng.normal(0, 0.05, 3),
                         gyro_matrix=np.eye(3) + rng.normal(0, 3e-3, (3, 3)), gyro_bias=rng.normal(0, 0.5 * D, 3),
                         g_sensitivity=np.diag(rng.normal(0, 0.05 * D / G, 3)),
                         accel_nonlinearity=nonlinearity(G), gyro_nonlinearity=nonlinearity(200 * D))


def _z_scores(model: ImuErrorModel, steps: list[StepMeans]) -> list[float]:
    z = []
    accel, gyro = fit_linearity(steps)
    for triad, shape, k in ((accel, model.accel_nonlinearity, model.accel_matrix),
                            (gyro, model.gyro_nonlinearity, model.gyro_matrix)):
        for i, axis in enumerate(triad.axes):
            truth = true_linearity(k[i, i], shape.full_scale, shape.asymmetry[i], shape.quadratic[i], shape.cubic[i],
                                   axis.inputs)
            z += [(axis.asymmetry - truth.asymmetry) / axis.asymmetry_sigma,
                  (axis.nonlinearity - truth.nonlinearity) / axis.nonlinearity_sigma]
    return z


def test_units_with_random_shapes_are_recovered_within_their_sigmas():
    """A Monte Carlo of 25 units with new asymmetries and nonlinearities each (500 ppm
    1-sigma per term), the 27 positions and the 60 rates at one temperature."""
    z = []
    for seed in range(25):
        rng = np.random.default_rng(100 + seed)
        model = _unit(rng)
        z += _z_scores(model, plateau_steps(model, rng, plateaus=(25.0,), rates=RATES))
    z = np.array(z)
    assert len(z) == 25 * 12
    assert np.mean(np.abs(z) > 2) < 0.09, np.mean(np.abs(z) > 2)  # 4.6 % expected; s.e. 1.2 points
    assert 0.8 < np.std(z) < 1.15, np.std(z)


def test_a_straight_unit_shows_no_asymmetry():
    rng = np.random.default_rng(7)
    model = _unit(rng, shape=False)
    accel, gyro = fit_linearity(plateau_steps(model, rng, plateaus=(25.0,), rates=RATES))
    for axis in accel.axes + gyro.axes:
        assert abs(axis.asymmetry) < 3 * axis.asymmetry_sigma
        assert axis.nonlinearity < 4 * axis.nonlinearity_sigma  # the largest of 20 noisy deviations: biased up


def test_what_the_steps_cannot_determine_is_named():
    """One rate pair about each axis: the gyro's curve has one magnitude, asymmetry and
    nonlinearity are not estimated, with the screen's reason; the accelerometer's are."""
    rng = np.random.default_rng(1)
    model = _unit(rng)
    accel, gyro = fit_linearity(plateau_steps(model, rng, plateaus=(25.0,), rates=(-100.0, 100.0)))
    assert all(a is not None for a in accel.axes) and not accel.not_estimated
    assert gyro.axes == (None, None, None)
    names = {n.name: n.reason for n in gyro.not_estimated}
    assert set(names) == {f"gyro.scale_factor_{q}.{a}" for q in ("asymmetry", "nonlinearity") for a in "xyz"}
    assert all("cannot be separated" in r or "proportional" in r for r in names.values()), names


def test_rates_of_one_sign_give_no_asymmetry():
    rng = np.random.default_rng(2)
    model = _unit(rng)
    _, gyro = fit_linearity(plateau_steps(model, rng, plateaus=(25.0,), rates=(50.0, 100.0, 150.0, 200.0)))
    assert gyro.axes == (None, None, None)
    assert {n.name for n in gyro.not_estimated} >= {"gyro.scale_factor_asymmetry.x", "gyro.scale_factor_nonlinearity.z"}


LINEARITY = """        linearity:
          full_scale: 200 deg/s
          asymmetry: [4000 ppm, -2500 ppm, 1500 ppm]
          quadratic: [1500 ppm, -1000 ppm, 800 ppm]
          cubic: [-3000 ppm, 2000 ppm, 2500 ppm]
"""
GYRO_LAST = "        noise_density: 0.0015 deg/s/sqrt(Hz)\n"


@pytest.mark.parametrize("old, new, message", [
    ("full_scale: 200 deg/s", "full_scale: 200 deg", "an angular rate such as '200 deg/s'"),
    ("full_scale: 200 deg/s", "full_scale: -1 deg/s", "positive"),
    ("[4000 ppm, -2500 ppm, 1500 ppm]", "[4000 ppm, -2500 ppm, 15 %]", "at most 100,000 ppm in size"),
    ("cubic:", "quartic:", "unknown field"),
])
def test_the_station_s_linearity_block_is_checked(write, old, new, message):
    from bench.station import load_station
    from common.errors import ConfigError

    assert BUILTIN_STATION.endswith(GYRO_LAST)
    with pytest.raises(ConfigError) as info:
        load_station(write("s.yaml", BUILTIN_STATION + LINEARITY.replace(old, new)))
    assert "imus[0].simulation.gyroscope.linearity" in info.value.field and info.value.line is not None
    assert message in str(info.value), str(info.value)


LIMITS = """limits: linearity-example
decision_rule: {rule: guarded, k: 2}
parameters:
  gyro.scale_factor_asymmetry: {compare: GELE, low: -1000 ppm, high: 1000 ppm}
  gyro.scale_factor_nonlinearity: {compare: LE, high: 1000 ppm}
"""
PROCEDURE = """procedure: linearity
analyses: [calibration]
steps:
  - include: PROCEDURES/quick-calibration.yaml
  - sweep:
      variable: r
      values: [50 deg/s, 100 deg/s, 150 deg/s]
      both_signs: true
      steps:
        - rate: {about: +z, rate: $r, record: 2 s, whole_revolutions: true}
"""


def test_a_run_reports_the_gyro_s_asymmetry_and_nonlinearity_and_limits_judge_them(tmp_path, write):
    """bench run on a unit whose gyros are asymmetric and nonlinear (ten times the shipped
    example): calibration.json's linearity block holds the truth within 3 sigma where
    four rate magnitudes are tested (z), names the axes of one magnitude (x, y) as not
    estimated, and the limits fail z's asymmetry and nonlinearity and cannot judge x's."""
    from tests.conftest import PROCEDURES
    from tests.test_replay import bench

    station = write("s.yaml", BUILTIN_STATION.replace("sample_rate: 1000 Hz", "sample_rate: 100 Hz") + LINEARITY)
    procedure = write("p.yaml", PROCEDURE.replace("PROCEDURES", str(PROCEDURES)))
    r = bench("run", str(procedure), "--station", str(station), "--limits", str(write("l.yaml", LIMITS)),
              "--out", str(tmp_path / "runs"))
    assert r.returncode != 0 and "FAIL" in r.stdout, r.stdout + r.stderr
    assert "gyro z scale factor asymmetry" in r.stdout and "gyro x scale factor nonlinearity" in r.stdout
    (path,) = (tmp_path / "runs").glob("*.h5")
    folder = path.with_suffix("")
    doc = json.loads((folder / "SIM-0001" / "calibration.json").read_text())
    block = doc["linearity"]["gyroscope"]
    assert block["asymmetry"][:2] == [None, None] and block["nonlinearity"][:2] == [None, None]
    assert {"gyro.scale_factor_asymmetry.x", "gyro.scale_factor_nonlinearity.y"} <= {n["parameter"] for n in doc["not_estimated"]}
    with h5py.File(path) as f:
        truth = {k: np.array(v) for k, v in f["imus/imu1/truth"].attrs.items()}
    with h5py.File(folder / "analysis.h5") as f:
        rates = f["calibration/imu1/omega_ref"][:]
    inputs = rates[np.abs(rates[:, 2]) >= math.radians(1), 2]
    expected = true_linearity(truth["gyro_matrix"][2, 2], float(truth["gyro_linearity_full_scale"]),
                              *(float(truth[f"gyro_linearity_{q}"][2]) for q in ("asymmetry", "quadratic", "cubic")), inputs)
    assert abs(block["asymmetry"][2] - expected.asymmetry) < 3 * block["asymmetry_sigma"][2]
    assert abs(block["nonlinearity"][2] - expected.nonlinearity) < 3 * block["nonlinearity_sigma"][2]
    assert block["full_scale"][2] == pytest.approx(math.radians(180), rel=1e-3)  # the quick calibration's rate pair
    record = json.loads(next((folder / "records").glob("*.json")).read_text())
    outcomes = {m["name"]: m["outcome"] for d in record["duts"] for m in d["measurements"]}
    assert outcomes["gyro.scale_factor_asymmetry.z"] == "fail" and outcomes["gyro.scale_factor_nonlinearity.z"] == "fail"
    assert outcomes["gyro.scale_factor_asymmetry.x"] == "not measured"
    report = (folder / "report.html").read_text()
    assert "Scale factor linearity (IEEE Std 952 / 1293)" in report
