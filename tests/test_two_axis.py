"""A full calibration on a 2-axis tilt-and-turn table: procedures/calibration-2axis.yaml
plans on both axis orders, runs on the simulated bench and determines every
parameter of the IMU within 4 sigma of the truth."""

import math

import numpy as np
import pytest

from bench.analyze import analyze_run, run_truth
from bench.operator import AutoOperator
from bench.plan import compile_plan
from bench.procedure import load_procedure
from bench.runner import run_plan
from bench.runstore import read_run_info
from bench.station import load_station
from tests.conftest import PROCEDURES, with_axes
from tests.test_calibration import errors_and_sigmas
from tests.test_plan import TILT_TURN, TURN_TILT, body_to_base

PROCEDURE = PROCEDURES / "calibration-2axis.yaml"
ORDERS = {"turn outer, tilt inner": TURN_TILT, "tilt outer, turn inner": TILT_TURN}


def two_axis_station(station_text, write, order, fast=False):
    text = with_axes(station_text, ORDERS[order].lstrip("\n"))
    if fast:  # 100 Hz IMU, 20 Hz table state: the same steps, a tenth of the samples
        text = text.replace("sample_rate: 1000 Hz", "sample_rate: 100 Hz").replace("state_rate: 100 Hz", "state_rate: 20 Hz")
    return load_station(write("two-axis.yaml", text))


@pytest.mark.parametrize("order", ORDERS)
def test_the_2axis_calibration_plans_every_rate_about_each_imu_axis_on_the_turn_axis(station_text, write, order):
    st = two_axis_station(station_text, write, order)
    plan = compile_plan(load_procedure(PROCEDURE), st)
    assert plan.ok, plan.violations
    assert len(plan.steps) == 93 and sum(s.kind == "prompt" and bool(s.fixture) for s in plan.steps) == 3
    assert sum(s.kind == "position" and s.record == 10.0 for s in plan.steps) == 27
    mount, targets, body_rates = st.imus[0].mount, None, {}
    for s in plan.steps:
        if s.fixture_changes:
            mount = s.fixture_changes[0][1]
        elif s.kind == "position":
            targets = s.targets
        elif s.kind == "rate":
            assert s.rate_axis == "turn"
            i = st.table.axis_names.index("turn")
            omega_base = body_to_base(st, tuple(targets[:i]) + (0.0,) * (2 - i), mount.__class__.identity()).apply(
                st.table.axes[i].axis) * s.rate
            omega_body = body_to_base(st, targets, mount).inv().apply(omega_base)
            axis = np.eye(3)["xyz".index(s.about[-1])]
            assert np.allclose(np.cross(omega_body, axis), 0, atol=1e-12)
            body_rates.setdefault(s.about, []).append(math.degrees(float(omega_body @ axis)))
    expected = [sign * 20.0 * k for k in range(1, 11) for sign in (1, -1)]
    assert sorted(body_rates) == ["+x", "+y", "+z"]
    assert all(np.allclose(v, expected, atol=1e-9) for v in body_rates.values())


def assert_every_parameter_within_4_sigma(run_path, out_dir):
    (result,) = analyze_run(run_path, out_dir)
    err, sigma = errors_and_sigmas(result.calibration, run_truth(run_path)["imu1"])
    assert len(err) == 27 and np.all(np.isfinite(sigma)) and np.all(sigma > 0)
    assert np.all(np.abs(err) < 4 * sigma), np.abs(err) / sigma


def test_a_2axis_calibration_run_determines_every_parameter(station_text, write, tmp_path):
    st = two_axis_station(station_text, write, "turn outer, tilt inner", fast=True)
    outcome = run_plan(compile_plan(load_procedure(PROCEDURE), st), tmp_path / "runs", AutoOperator(), seed=11)
    assert outcome.result.status == "complete"
    assert_every_parameter_within_4_sigma(outcome.path, tmp_path / "out")


@pytest.mark.slow
@pytest.mark.parametrize("order", ORDERS)
def test_bench_run_of_the_2axis_calibration_on_both_orders(station_text, write, tmp_path, order, monkeypatch):
    from bench.cli import main

    station = write("two-axis.yaml", with_axes(station_text, ORDERS[order].lstrip("\n")))
    monkeypatch.chdir(tmp_path)
    assert main(["run", "procedures/calibration-2axis.yaml" if False else str(PROCEDURE), "--station", str(station),
                 "--seed", "5", "-q"]) == 0
    (run_path,) = (tmp_path / "runs").glob("*.h5")
    assert read_run_info(run_path).attrs["status"] == "complete"
    assert_every_parameter_within_4_sigma(run_path, tmp_path / "out")
