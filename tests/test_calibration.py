"""Deterministic calibration: fits against truth, honest sigmas, Earth rate, compensation."""

import math

import numpy as np
import pytest

from analysis.calibration import fit_accelerometer, fit_gyro_dynamic, fit_gyro_static
from analysis.deterministic import NotEnoughData, StepMeans, calibrate, fit_gyro_parts, residuals
from analysis.least_squares import fit_ar1
from bench.analyze import run_step_means, run_truth
from bench.operator import AutoOperator
from bench.plan import compile_plan
from bench.procedure import load_procedure
from bench.runner import run_plan
from bench.station import parse_station
from bench.yamlfile import load_text
from tests.conftest import BUILTIN_STATION, PROCEDURES

D, G0 = math.pi / 180, 9.80665


def random_positions(rng, n):
    v = rng.standard_normal((n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True) * 9.8


def test_accelerometer_fit_recovers_k_and_b_with_calibrated_sigmas():
    rng = np.random.default_rng(0)
    k = np.eye(3) + rng.normal(0, 5e-3, (3, 3))
    b = rng.normal(0, 0.1, 3)
    f = random_positions(rng, 27)
    t = np.arange(27) * 12.0
    z = []
    for _ in range(300):
        a = f @ k.T + b + rng.normal(0, 2e-3, (27, 3))
        fit = fit_accelerometer(f, a, t)
        z.append(np.concatenate([((fit.matrix - k) / fit.matrix_sigma).ravel(), (fit.bias - b) / fit.bias_sigma]))
    z = np.array(z)
    # sigma widened for the 23 degrees of freedom: unit variance, about Gaussian tails
    assert np.mean(np.abs(z) > 2) == pytest.approx(0.046, abs=0.015)
    assert np.std(z) == pytest.approx(1.0, abs=0.05)


def test_ar1_errors_get_wider_sigmas_than_ols_and_they_are_honest():
    rng = np.random.default_rng(1)
    n, tau = 40, 30.0
    t = np.arange(n) * 10.0
    x = np.column_stack([np.ones(n), np.sin(np.arange(n) * 0.4), np.linspace(-1, 1, n)])
    corr = np.exp(-np.abs(t[:, None] - t[None, :]) / tau)
    chol = np.linalg.cholesky(corr)
    z_gls, z_ols = [], []
    for _ in range(300):
        beta = np.array([1.0, 2.0, 3.0])
        ys = [x @ beta + chol @ rng.standard_normal(n) for _ in range(3)]
        fit = fit_ar1([x] * 3, ys, t)
        ols = fit_ar1([x] * 3, ys, t, taus=np.array([0.0]))
        for r_gls, r_ols in zip(fit.rows, ols.rows):
            z_gls.append((r_gls.beta - beta) / r_gls.std)
            z_ols.append((r_ols.beta - beta) / r_ols.std)
    # strongly correlated errors (tau = 3 step spacings), few steps: OLS is badly overconfident,
    # the AR(1) fit close to Gaussian (its tau, estimated from 40 points, is a little short)
    ols_rate, gls_rate = np.mean(np.abs(np.array(z_ols)) > 2), np.mean(np.abs(np.array(z_gls)) > 2)
    assert ols_rate > 0.15 and 0.03 < gls_rate < 0.09 and ols_rate > 2 * gls_rate


def test_fits_refuse_data_that_cannot_determine_them():
    f = np.tile([[0, 0, 9.8]], (12, 1)) + np.random.default_rng(2).normal(0, 1e-3, (12, 3)) * 0
    with pytest.raises(ValueError, match="all three axes"):
        fit_accelerometer(f, f, np.arange(12.0))
    w = np.zeros((12, 3))
    with pytest.raises(ValueError, match="about all three axes"):
        fit_gyro_dynamic(w, f, w, np.arange(12.0))
    with pytest.raises(ValueError, match="NaN"):
        fit_accelerometer(f * np.nan, f, np.arange(12.0))
    steps = [StepMeans("static", np.zeros(3), np.zeros(3), np.zeros(3), np.array([0, 0, 9.8]), float(i)) for i in range(5)]
    with pytest.raises(NotEnoughData, match="found 5 static position"):
        calibrate(steps)


def station_100hz():
    text = BUILTIN_STATION.replace("sample_rate: 1000 Hz", "sample_rate: 100 Hz").replace("state_rate: 100 Hz", "state_rate: 20 Hz")
    return parse_station(load_text(text, "station-100hz"), text, "station-100hz")


def simulate_unit(tmp_path, seed, station=None, procedure="calibration.yaml"):
    plan = compile_plan(load_procedure(PROCEDURES / procedure), station or station_100hz())
    outcome = run_plan(plan, tmp_path, AutoOperator(), seed=seed)
    return run_step_means(outcome.path)["imu1"], run_truth(outcome.path)["imu1"], outcome.path


def errors_and_sigmas(cal, truth):
    a, g = cal.accelerometer, cal.gyroscope
    pairs = [
        (a.bias - truth["accel_bias"], a.bias_sigma), (a.matrix - truth["accel_matrix"], a.matrix_sigma),
        (g.bias - truth["gyro_bias"], g.bias_sigma), (g.matrix - truth["gyro_matrix"], g.matrix_sigma),
        (np.diag(g.g_sensitivity - truth["g_sensitivity"]), np.diag(g.g_sensitivity_sigma)),
    ]
    return np.concatenate([e.ravel() for e, _ in pairs]), np.concatenate([s.ravel() for _, s in pairs])


def _beyond_two_sigma(seed: int) -> np.ndarray:
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as tmp:
        steps, truth, _ = simulate_unit(Path(tmp), seed)
    err, sigma = errors_and_sigmas(calibrate(steps), truth)
    return np.abs(err) > 2 * sigma


def test_monte_carlo_two_sigma_exceedance_is_gaussian():
    """24 simulated units of the paper's IMU through the shipped calibration:
    the fraction of the 27 parameters beyond 2 sigma is close to 4.6 %."""
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(2) as pool:
        beyond = list(pool.map(_beyond_two_sigma, range(500, 524)))
    rate = np.mean(beyond)
    assert 0.02 <= rate <= 0.08, rate


def test_one_unit_beats_the_paper_and_earth_rate_is_removed(tmp_path):
    steps, truth, _ = simulate_unit(tmp_path, 7)
    cal = calibrate(steps)
    err, sigma = errors_and_sigmas(cal, truth)
    assert np.all(np.abs(err) < 4.5 * sigma)
    g_err = np.diag(cal.gyroscope.g_sensitivity - truth["g_sensitivity"]) * G0 / D
    assert np.all(np.abs(g_err) < 0.0026 * 2)
    # Ignoring the Earth rate biases G: its vertical part alone by Omega sin(lat) / g, 5 % of the paper's 0.05 deg/s/g
    static = [s for s in steps if s.kind == "static"]
    w = np.array([s.omega_ref for s in static])
    f = np.array([s.force_ref for s in static])
    gy = np.array([s.gyro for s in static])
    t = np.array([s.time for s in static])
    honest = fit_gyro_static(w, f, gy, t, matrix=cal.gyroscope.matrix)
    ignored = fit_gyro_static(np.zeros_like(w), f, gy, t)
    shift = np.diag(ignored.g_sensitivity - honest.g_sensitivity) * G0 / D
    expected = 7.292115e-5 * math.sin(math.radians(39.93)) / 9.7987 * G0 / D
    assert np.all(np.abs(shift) > 0.5 * expected) and np.abs(shift).max() == pytest.approx(expected, rel=0.15)


def test_separate_fits_agree_with_the_joint_fit(tmp_path):
    steps, truth, _ = simulate_unit(tmp_path, 9)
    joint = calibrate(steps).gyroscope
    static, dynamic = fit_gyro_parts(steps)
    assert np.all(np.abs(dynamic.matrix - joint.matrix) < 3 * joint.matrix_sigma)
    assert np.all(np.abs(static.bias - joint.bias) < 3 * static.bias_sigma)
    assert np.all(np.abs(np.diag(static.g_sensitivity - joint.g_sensitivity)) < 3 * np.diag(static.g_sensitivity_sigma))


def test_full_g_sensitivity_option(tmp_path):
    steps, truth, _ = simulate_unit(tmp_path, 11)
    g = calibrate(steps, full_g=True).gyroscope
    assert g.g_sensitivity_sigma.shape == (3, 3) and np.all(g.g_sensitivity_sigma > 0)
    assert np.all(np.abs(g.g_sensitivity - truth["g_sensitivity"]) < 4.5 * g.g_sensitivity_sigma)


def test_compensation_improves_like_the_paper(tmp_path):
    steps, _, _ = simulate_unit(tmp_path, 13)
    res = residuals(calibrate(steps), steps)
    assert res.accel_improvement > 99.0 and res.gyro_improvement > 95.0
    assert np.all(res.accel_after < 1e-3 * G0 * 0.01 * 100)  # below 1 mg per axis


def test_compensation_streams_sample_by_sample_as_on_blocks(tmp_path):
    from analysis.error_model import compensate

    steps, _, _ = simulate_unit(tmp_path, 15, procedure="multiposition.yaml")
    model = calibrate(steps).model()
    rng = np.random.default_rng(3)
    gyro, accel = rng.normal(0, 1, (50, 3)), rng.normal(0, 9.8, (50, 3))
    w_block, f_block = compensate(model, gyro, accel)
    for k in range(50):
        w, f = compensate(model, gyro[k], accel[k])
        assert np.allclose(w, w_block[k], rtol=0, atol=1e-15) and np.allclose(f, f_block[k], rtol=0, atol=1e-13)
    # and it inverts the forward model
    g2, a2 = model.deterministic_outputs(w_block, f_block)
    assert np.allclose(g2, gyro, atol=1e-14) and np.allclose(a2, accel, atol=1e-12)
