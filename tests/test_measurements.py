"""The declared table of measurements (reports/measurements.py) and what
takes values by it: every group has a display unit of its dimension, the
calibration and noise documents give a value (or a reason) for exactly the
declared measurements, and limits and the certificate use the same names."""

from __future__ import annotations

import json

import numpy as np
import pytest

from analysis.deterministic import calibrate, residuals
from common import units as u
from analysis.scale_factor_linearity import fit_linearity
from reports.calibration_file import calibration_document, with_linearity
from reports.limits import load_limits
from reports.measurements import CALIBRATION, GROUPS, NOISE, values_of_calibration, values_of_noise
from tests.conftest import ROOT
from tests.test_calibration import simulate_unit


def declared(analysis: str, triads=("accel", "gyro")) -> set[str]:
    return {f"{name}.{m}" for name, g in GROUPS.items() if g.analysis == analysis and name.split(".")[0] in triads
            for m in g.members}


@pytest.mark.parametrize("name", sorted(GROUPS))
def test_every_group_is_shown_in_a_unit_of_its_dimension(name):
    group = GROUPS[name]
    assert u.parse_any(f"1 {group.unit}").dim == group.dim
    assert group.meaning and group.analysis in (CALIBRATION, NOISE)


@pytest.fixture(scope="module")
def calibration_doc(tmp_path_factory):
    steps, truth, _ = simulate_unit(tmp_path_factory.mktemp("m"), 3)
    cal = calibrate(steps)
    r = residuals(cal, steps)
    attrs = {"accel_residual_after": r.accel_after, "gyro_residual_after": r.gyro_after}
    doc = with_linearity(calibration_document(cal, "SN1", "run", "0"), *fit_linearity(steps))
    return json.loads(json.dumps(doc)), attrs, truth


def test_a_calibration_gives_a_value_for_every_declared_calibration_measurement(calibration_doc):
    doc, attrs, truth = calibration_doc
    values = values_of_calibration(doc, attrs)
    assert set(values) == declared(CALIBRATION)
    thermal = {n for n in values if "temperature_coefficient" in n}
    assert len(thermal) == 12 and all(values[n][0] is None and "at one temperature" in values[n][2] for n in thermal)
    assert all(v[0] is not None and np.isfinite(v[0]) for n, v in values.items() if n not in thermal)
    # taken from the right element: scale factor K[i][i] - 1, misalignment K[i][j], sigma beside its value
    value, sigma, _ = values["gyro.scale_factor.z"]
    assert value == pytest.approx(truth["gyro_matrix"][2][2] - 1.0, abs=5 * sigma)
    assert values["accel.misalignment.yz"][0] == pytest.approx(truth["accel_matrix"][1][2], abs=5 * values["accel.misalignment.yz"][1])
    assert values["accel.bias_sigma.x"] == (doc["accelerometer"]["bias_sigma"][0], None, "")
    assert values["gyro.residual.y"][0] == pytest.approx(float(attrs["gyro_residual_after"][1]))


def test_without_residuals_stored_the_residual_is_not_given(calibration_doc):
    doc, _, _ = calibration_doc
    assert set(values_of_calibration(doc, {})) == declared(CALIBRATION) - {n for n in declared(CALIBRATION) if ".residual." in n}


def test_a_noise_document_gives_a_value_or_a_reason_for_every_declared_noise_measurement():
    terms = {"noise_density": {"status": "estimated", "value": 1e-4, "sigma": 1e-7},
             "random_walk": {"status": "estimated", "value": 7e-5, "sigma": 7e-8},
             "bias_instability": {"status": "not found", "upper_95": 2e-6},
             "gm_sigma": {"status": "estimated", "value": 9e-5, "sigma": 3e-6},
             "gm_tau": {"status": "estimated", "value": 15.0, "sigma": 0.5}}
    doc = {"version": 2, "channels": {f"{t}_{a}": {"terms_si": terms} for t in ("gyro", "accel") for a in "xyz"}}
    values = values_of_noise(doc)
    assert set(values) == declared(NOISE)
    assert values["accel.velocity_random_walk.z"] == (7e-5, 7e-8, "")
    assert values["gyro.gauss_markov_tau.x"] == (15.0, 0.5, "")
    assert values["gyro.bias_instability.y"][0] is None and "upper bound 2e-06" in values["gyro.bias_instability.y"][2]


@pytest.mark.parametrize("path", sorted((ROOT / "reports" / "limits").glob("*.yaml"))
                         + sorted((ROOT / "tests" / "benchmarks").glob("line-limits*.yaml")), ids=lambda p: p.name)
def test_shipped_limits_name_declared_measurements_in_units_of_their_dimension(path):
    for limit in load_limits(path).limits:
        group, member = limit.name.rsplit(".", 1)
        assert member in GROUPS[group].members and limit.analysis == GROUPS[group].analysis


def test_the_temperature_coefficients_of_a_calibration_over_temperature(tmp_path):
    """calibration.json version 2's first-order coefficients, SI per degC, with their sigmas; a
    triad that kept order 0 has none, and says why."""
    from bench.analyze import calibration_of
    from tests.thermal_units import plateau_steps, random_unit

    rng = np.random.default_rng(8)
    model = random_unit(rng, order=2)
    _, _, doc = calibration_of(plateau_steps(model, rng), "SN", "run", over_temperature=True)
    values = values_of_calibration(json.loads(json.dumps(doc)), {})
    block = doc["thermal"]["gyroscope"]
    value, sigma, _ = values["gyro.scale_factor_temperature_coefficient.y"]
    assert (value, sigma) == (block["matrix_temp"][0][1][1], block["matrix_temp_sigma"][0][1][1])
    assert abs(value - model.thermal.gyro_matrix[0][1][1]) < 4 * sigma
    value, sigma, _ = values["accel.bias_temperature_coefficient.z"]
    assert abs(value - model.thermal.accel_bias[0][2]) < 4 * sigma
    doc["thermal"]["accelerometer"]["order"] = 0
    value, _, note = values_of_calibration(doc, {})["accel.bias_temperature_coefficient.x"]
    assert value is None and "kept order 0" in note
    (tmp_path / "l.yaml").write_text("""limits: thermal
decision_rule: {rule: guarded, k: 2}
parameters:
  accel.bias_temperature_coefficient: {compare: GELE, low: -0.2 mg/K, high: 0.2 mg/K}
  gyro.scale_factor_temperature_coefficient: {compare: GELE, low: -100 ppm/K, high: 100 ppm/K}
""")
    limits = load_limits(tmp_path / "l.yaml")
    assert {lim.name for lim in limits.limits} >= {"accel.bias_temperature_coefficient.x", "gyro.scale_factor_temperature_coefficient.z"}
