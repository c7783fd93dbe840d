"""The uncertainty budget (`bench plan`) and test design (`bench design`):
the covariance of window means against brute-force integrals and the
simulator's noise, the propagation against a Monte Carlo of the fit itself,
parameters the steps cannot determine, the CLI; and (slow) the budget
against 100 fully simulated units each of the shipped calibration and of
the procedure `bench design` tunes from it."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from analysis.deterministic import calibrate
from analysis.uncertainty_budget import AxisNoise, predict_calibration, triad_noise, window_covariance
from bench.budget import plan_budget, station_noise
from bench.cli import main
from bench.coverage import plan_steps
from bench.plan import compile_plan
from bench.procedure import load_procedure
from bench.station import load_station
from tests.conftest import PROCEDURES, ROOT

TACTICAL = ROOT / "reports" / "limits" / "tactical-mems.yaml"


def _brute(start, end, kernel, n=400):
    """The covariance of window means by the midpoint rule on an n x n grid per pair of windows."""
    out = np.empty((len(start), len(start)))
    for i, (a, b) in enumerate(zip(start, end)):
        s = a + (np.arange(n) + 0.5) * (b - a) / n
        for j, (c, d) in enumerate(zip(start, end)):
            t = c + (np.arange(n) + 0.5) * (d - c) / n
            out[i, j] = kernel(s[:, None], t[None, :]).mean()
    return out


def test_window_covariance_is_the_double_integral_of_each_process():
    start, end = np.array([0.5, 3.0, 4.0, 20.0]), np.array([2.5, 3.5, 14.0, 21.0])
    gm = AxisNoise(gm_sigma=2.0, gm_tau=3.0)
    assert window_covariance(start, end, gm) == pytest.approx(
        _brute(start, end, lambda s, t: 4.0 * np.exp(-np.abs(s - t) / 3.0)), rel=1e-4)
    walk = AxisNoise(rate_random_walk=0.7)
    assert window_covariance(start, end, walk) == pytest.approx(
        _brute(start, end, lambda s, t: 0.49 * np.minimum(s, t)), rel=1e-4)
    white = window_covariance(start, end, AxisNoise(density=0.3, quantisation=0.01, sample_rate_hz=100.0,
                                                    angle_quantisation=0.002))
    expected = 0.09 / (2 * (end - start)) + 1e-4 / (12 * 100 * (end - start)) + 2 * 4e-6 / (end - start) ** 2
    assert np.allclose(white, np.diag(expected))
    with pytest.raises(ValueError, match="without overlap"):
        window_covariance(np.array([0.0, 1.0]), np.array([2.0, 3.0]), gm)


def test_the_white_term_is_the_simulator_s_noise_averaged_over_a_window():
    from analysis.error_model import Stochastic
    from drivers.sim.stochastic import TriadNoise

    stochastic = Stochastic(bias_instability=np.zeros(3), correlation_time=np.ones(3),
                            noise_density=np.array([2e-3, 2e-3, 2e-3]), quantisation=np.zeros(3))
    noise = TriadNoise(stochastic, 200.0, np.random.SeedSequence(4))
    means = noise.white_block(200 * 5 * 4000).reshape(4000, 1000, 3).mean(axis=1)[:, 0]  # 5 s windows
    predicted = window_covariance(np.array([0.0]), np.array([5.0]), triad_noise(stochastic, 200.0)[0])[0, 0]
    assert np.var(means) == pytest.approx(predicted, rel=0.06)


def _draws(steps, noise, rng):
    """Exact Gaussian errors of the step means (n, 3) for one triad."""
    t = np.array([s.time for s in steps])
    d = np.array([s.duration for s in steps])
    return np.column_stack([np.linalg.cholesky(window_covariance(t - d / 2, t + d / 2, noise[i])) @ rng.standard_normal(len(t))
                            for i in range(3)])


@pytest.mark.slow
def test_the_prediction_is_the_fit_s_own_error_by_monte_carlo_through_calibrate():
    """Means with errors drawn from the budget's own covariance, fitted by
    calibrate as the analysis does (its tau picked per draw): the realised
    RMS error of each group is the predicted sigma."""
    station = load_station()
    plan = compile_plan(load_procedure(PROCEDURES / "quick-calibration.yaml"), station)
    steps = plan_steps(plan)["imu1"]
    imu = station.imus[0]
    accel, gyro = (triad_noise(s, imu.sample_rate_hz) for s in (imu.truth.accel_stochastic, imu.truth.gyro_stochastic))
    budget = predict_calibration(steps, accel, gyro)
    truth, rng = imu.truth, np.random.default_rng(8)
    errors = {name: [] for name in budget.sigma}
    for _ in range(400):
        eg, ea = _draws(steps, gyro, rng), _draws(steps, accel, rng)
        fake = [replace(s, gyro=truth.gyro_matrix @ s.omega_ref + truth.gyro_bias + truth.g_sensitivity @ s.force_ref + e1,
                        accel=truth.accel_matrix @ s.force_ref + truth.accel_bias + e2) for s, e1, e2 in zip(steps, eg, ea)]
        cal = calibrate(fake)
        for triad, fit, k, b in (("accel", cal.accelerometer, truth.accel_matrix, truth.accel_bias),
                                 ("gyro", cal.gyroscope, truth.gyro_matrix, truth.gyro_bias)):
            for i, x in enumerate("xyz"):
                errors[f"{triad}.bias.{x}"].append(fit.bias[i] - b[i])
                errors[f"{triad}.scale_factor.{x}"].append(fit.matrix[i, i] - k[i, i])
                for j, y in enumerate("xyz"):
                    if i != j:
                        errors[f"{triad}.misalignment.{x}{y}"].append(fit.matrix[i, j] - k[i, j])
        for i, x in enumerate("xyz"):
            errors[f"gyro.g_sensitivity.{x}"].append(cal.gyroscope.g_sensitivity[i, i] - truth.g_sensitivity[i, i])
    for group in ("accel.bias", "accel.scale_factor", "accel.misalignment", "gyro.bias", "gyro.scale_factor",
                  "gyro.misalignment", "gyro.g_sensitivity"):
        names = [n for n in budget.sigma if n.startswith(group + ".")]
        realised = math.sqrt(np.mean([e ** 2 for n in names for e in errors[n]]))
        predicted = math.sqrt(np.mean([budget.sigma[n] ** 2 for n in names]))
        assert realised == pytest.approx(predicted, rel=0.1), group


def test_what_the_steps_cannot_determine_is_named_never_given_a_sigma(write):
    procedure = write("no-z-rates.yaml", (PROCEDURES / "quick-calibration.yaml").read_text().replace(
        "  - rate: {about: +z, rate: 180 deg/s}\n  - rate: {about: +z, rate: -180 deg/s}\n", ""))
    plan = compile_plan(load_procedure(procedure), load_station())
    budget = plan_budget(plan, station_noise(plan))["imu1"]
    for name in ("gyro.scale_factor.z", "gyro.misalignment.xz", "gyro.misalignment.yz"):
        assert name not in budget.sigma and budget.not_determined[name] == "no rate plateaus about z"
    assert "gyro.scale_factor.x" in budget.sigma and "accel.bias.z" in budget.sigma


def test_bench_plan_prints_the_budget_with_its_tur_and_sigma_limits(capsys, tmp_path):
    assert main(["plan", str(PROCEDURES / "quick-calibration.yaml"), "--limits", str(TACTICAL)]) == 0
    out = capsys.readouterr().out
    assert "predicted 1-sigma of the calibration" in out and "guarded, w = 2 u" in out and "2.3 %" in out
    row = next(line for line in out.splitlines() if line.strip().startswith("gyro.scale_factor.x"))
    assert "ppm" in row and ":1" in row and "sigma limit 55 ppm" in row
    # a noise analysis's model instead of the station's: a document of the format bench noise writes
    def terms(white, gm_sigma, gm_tau):
        entry = lambda v: {"status": "estimated" if v else "not found", "value": v or None, "sigma": None,  # noqa: E731
                           "upper_95": None, "partner": None}
        return {"terms_si": {"random_walk": entry(white), "gm_sigma": entry(gm_sigma), "gm_tau": entry(gm_tau),
                             "quantization": entry(0), "rate_random_walk": entry(0), "bias_instability": entry(0)}}
    doc = {"format": "bench-noise", "version": 2, "dut": "SN-7", "rate_hz": 1000.0,
           "channels": {**{f"gyro_{a}": terms(1e-5, 2e-5, 20.0) for a in "xyz"},
                        **{f"accel_{a}": terms(2e-3, 1e-3, 2.0) for a in "xyz"}}}
    noise = tmp_path / "noise.json"
    noise.write_text(json.dumps(doc))
    assert main(["plan", str(PROCEDURES / "quick-calibration.yaml"), "--noise", str(noise)]) == 0
    out = capsys.readouterr().out
    assert f"noise from {noise} (DUT SN-7)" in out and "gyro.bias.x" in out
    noisier = next(line for line in out.splitlines() if line.strip().startswith("gyro.bias.x"))
    assert main(["plan", str(PROCEDURES / "quick-calibration.yaml")]) == 0
    own = next(line for line in capsys.readouterr().out.splitlines() if line.strip().startswith("gyro.bias.x"))
    assert noisier != own
    noise.write_text('{"format": "bench-noise", "version": 2}')
    assert main(["plan", str(PROCEDURES / "quick-calibration.yaml"), "--noise", str(noise)]) == 2
    assert "not a noise analysis (noise.json) this version reads" in capsys.readouterr().err


LIMITS_OF_EVERY_KIND = """limits: kinds
decision_rule: {rule: simple}
parameters:
  gyro.scale_factor: {compare: GELE, low: -16000 ppm, high: 16000 ppm}
  accel.scale_factor: {compare: GELE, low: -150 ppm, high: 150 ppm}
  gyro.g_sensitivity: {compare: LE, high: 0.1 deg/s/g}
  gyro.scale_factor_asymmetry: {compare: GELE, low: -1000 ppm, high: 1000 ppm}
"""


def test_every_kind_of_limit_gets_its_word_in_the_plan_and_the_design(capsys, tmp_path):
    """A ratio below 4:1 is flagged; a one-sided limit on a signed quantity has no ratio and says so; a
    limit the budget cannot predict (the scale factors' shape) says so and sets no design target; the
    simple rule's risk at a limit is 50 %."""
    from bench.budget import noise_models
    from bench.design import Design, Designer, targets_of
    from bench.plan import compile_plan
    from bench.procedure import load_procedure
    from bench.station import load_station
    from reports.limits import load_limits

    limits = tmp_path / "l.yaml"
    limits.write_text(LIMITS_OF_EVERY_KIND)
    assert main(["plan", str(PROCEDURES / "calibration.yaml"), "--limits", str(limits)]) == 0
    out = capsys.readouterr().out
    rows = {line.split()[0]: line for line in out.splitlines() if line.startswith("  ") and line.split()}
    assert "below 4:1" in rows["accel.scale_factor.x"] and "below 4:1" not in rows["gyro.scale_factor.x"]
    assert "no TUR: one-sided limit on a signed quantity" in rows["gyro.g_sensitivity.x"]
    assert "not predicted: the budget covers K, b and G" in rows["gyro.scale_factor_asymmetry.z"]
    assert "simple: a unit at a limit is passed or failed wrongly with 50 % each" in out and "TUR (half-tolerance / 2u)" in out
    targets = targets_of(load_limits(limits), 4.0, {"accel": 23, "gyro": 80})
    assert "gyro.scale_factor.x" in targets.sigma and not any("g_sensitivity" in n for n in targets.sigma)
    plan = compile_plan(load_procedure(PROCEDURES / "calibration.yaml"), load_station())
    evaluation = Designer(plan.procedure, plan.station, noise_models(plan, None), load_limits(limits), 4.0).evaluate(Design())
    assert "gyro.scale_factor.x" in evaluation.worst and not any("asymmetry" in n for n in evaluation.worst)


def test_the_noise_analysis_budget_is_printed_and_shrinks_as_a_longer_record_should(capsys):
    from analysis.noise_terms import predicted_term_sigmas

    assert main(["plan", str(PROCEDURES / "static.yaml"), "--limits", str(TACTICAL)]) == 0
    out = capsys.readouterr().out
    assert "predicted 1-sigma of the noise analysis's terms" in out and "a static record of 7200 s at 1000 Hz" in out
    row = next(line for line in out.splitlines() if line.strip().startswith("gyro.gauss_markov_sigma.x"))
    assert "0.005 deg/s" in row and ":1" in row
    model = {"random_walk": 1e-10, "gauss_markov": 1e-8}
    short, long = (predicted_term_sigmas(model, 10.0, n, 100.0) for n in (100 * 1800, 100 * 7200))
    for term in ("random_walk", "gm_sigma", "gm_tau"):  # four times the record: about half the sigma
        assert 0.4 < long[term] / short[term] < 0.6, term
    with pytest.raises(ValueError, match="white noise"):
        predicted_term_sigmas({"gauss_markov": 1e-8}, 10.0, 1000, 100.0)


def test_bench_design_writes_a_procedure_that_meets_every_target_adding_time_where_it_falls_short(tmp_path, capsys):
    """The quick calibration misses the tactical limits' accelerometer sigma limits: the design
    lengthens its static records until they are met (the shipped calibration, which exceeds
    them, is shortened: the slow test below)."""
    from bench.design import targets_of
    from reports.limits import load_limits

    out = tmp_path / "tuned.yaml"
    assert main(["design", str(PROCEDURES / "quick-calibration.yaml"), "--limits", str(TACTICAL), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "more table time" in printed and "parameters that set the time" in printed
    assert "accel.scale_factor" in printed.split("parameters that set the time")[1].splitlines()[1]
    station = load_station()
    before = compile_plan(load_procedure(PROCEDURES / "quick-calibration.yaml"), station)
    assert main(["plan", str(PROCEDURES / "quick-calibration.yaml"), "--limits", str(TACTICAL)]) == 0
    assert "sigma limit 230 ppm: NOT met" in capsys.readouterr().out
    tuned = compile_plan(load_procedure(out), station)
    assert tuned.ok and tuned.estimated_duration > before.estimated_duration
    budget = plan_budget(tuned, station_noise(tuned))["imu1"]
    targets = targets_of(load_limits(TACTICAL), 4.0, {"accel": budget.n_static - 4,
                                                      "gyro": budget.n_static + budget.n_dynamic - 5})
    assert targets.sigma and all(budget.sigma[name] <= target * 1.0001 for name, target in targets.sigma.items())
    # the written file is the design: the same steps, records and times as the candidate the search chose
    from bench.design import Designer, procedure_text

    found = Designer(before.procedure, station, station_noise(before), load_limits(TACTICAL), 4.0).run()
    again = tmp_path / "again.yaml"
    again.write_text(procedure_text(found.plan.procedure, "a note"))
    written = compile_plan(load_procedure(again), station)
    assert [(s.name, round(s.record, 9)) for s in written.steps] == [(s.name, round(s.record, 9)) for s in found.plan.steps]
    assert written.estimated_duration == pytest.approx(found.duration, abs=1e-6)
    assert main(["design", str(PROCEDURES / "quick-calibration.yaml"), "--limits", str(TACTICAL), "--out", str(out)]) == 2
    assert "never replaced" in capsys.readouterr().err
    assert main(["design", str(PROCEDURES / "static.yaml"), "--limits", str(TACTICAL)]) == 2
    assert main(["design", str(PROCEDURES / "multiposition.yaml"), "--limits", str(TACTICAL)]) == 2
    assert "cannot determine, whatever their dwell: gyro.misalignment.xy (no rate plateaus about y)" in \
        capsys.readouterr().err
    assert main(["design", str(PROCEDURES / "quick-calibration.yaml"), "--limits", str(TACTICAL),
                 "--target-tur", "nan"]) == 2


def test_the_families_of_the_shipped_calibration_thin_evenly_keeping_ends_and_the_largest_rate():
    from bench.design import Design, build, families

    procedure = load_procedure(PROCEDURES / "calibration.yaml")
    fams = families(procedure)
    assert [(f.kind, len(f.members), f.sizes[0]) for f in fams] == [("position", 9, 9)] * 3 + [("rate", 20, 10)] * 3
    thinned = build(procedure, fams, Design(1.0, 1.0, (3, 9, 9, 2, 10, 10)))
    names = [s.name for s in thinned.steps]
    assert [n for n in names if n.startswith("x sweep")] == ["x sweep 0 deg", "x sweep 90 deg", "x sweep 180 deg"]
    x_rates = [s.rate for s in thinned.steps if getattr(s, "axis", None) is None and s.kind == "rate"
               and s.name.endswith("+x")]
    assert sorted(round(math.degrees(r)) for r in x_rates) == [-200, -20, 20, 200]


@pytest.mark.slow
def test_the_budget_holds_on_100_simulated_units_of_the_shipped_and_a_tuned_calibration(tmp_path):
    from tests.benchmarks.budget_validation import TOLERANCE, tuned_procedure, validate

    tuned, tuned_s, original_s = tuned_procedure(tmp_path)
    assert tuned_s < 0.5 * original_s
    for path, seed in ((str(PROCEDURES / "calibration.yaml"), 1000), (str(tuned), 2000)):
        for group, (realised, predicted) in validate(path, 100, seed).items():
            assert abs(realised / predicted - 1.0) <= TOLERANCE, (path, group, realised, predicted)


@pytest.mark.slow
def test_a_noise_analysis_of_a_static_run_predicts_what_the_station_s_own_model_does(tmp_path, capsys):
    """The budget from a real noise.json (a simulated 2 h static run analysed by bench noise) against
    the budget from the unit's true noise: the noise terms bench noise estimated carry their own
    uncertainty, and the predictions agree within it."""
    from bench.budget import document_noise

    assert main(["run", str(PROCEDURES / "static.yaml"), "--out", str(tmp_path / "runs"), "--seed", "3", "--db", "none",
                 "-q"]) == 0
    (noise_json,) = (tmp_path / "runs").glob("*/SIM-0001/noise.json")
    plan = compile_plan(load_procedure(PROCEDURES / "calibration.yaml"), load_station())
    own = plan_budget(plan, station_noise(plan))["imu1"]
    measured = plan_budget(plan, {"imu1": document_noise(noise_json)})["imu1"]
    assert set(measured.sigma) == set(own.sigma)
    ratios = {name: measured.sigma[name] / own.sigma[name] for name in own.sigma}
    assert all(0.8 < r < 1.25 for r in ratios.values()), ratios


@pytest.mark.slow
def test_the_noise_budget_holds_on_30_simulated_static_runs(tmp_path):
    from tests.benchmarks.budget_validation import validate_noise

    # 15 min instead of the shipped 2 h; the validation script runs the 2 h.
    # Over 90 errors the RMS's own standard error is about 8 %: 25 % is three of them. Measured at
    # 1.06-1.19 (docs/test-design.md: the fit's reported sigmas are that much optimistic).
    path = tmp_path / "static.yaml"
    path.write_text((PROCEDURES / "static.yaml").read_text().replace("record: 2 h", "record: 15 min"))
    # one process: beside the suite's workers, two more starved the real-time virtual-bench tests (a table
    # that did not answer within 0.5 s, once)
    for group, (realised, predicted, found) in validate_noise(30, 4000, str(path), workers=1).items():
        assert found == 90, (group, found)  # every term of every axis found in every run
        assert abs(realised / predicted - 1.0) <= 0.25, (group, realised, predicted)
