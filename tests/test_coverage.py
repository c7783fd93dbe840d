"""bench.coverage: what a procedure's calibration determines, predicted from the plan before anything moves."""

import numpy as np
import pytest

from analysis.deterministic import calibrate
from bench.coverage import calibration_coverage, plan_steps
from bench.plan import compile_plan
from bench.procedure import load_procedure
from bench.station import load_station
from tests.conftest import PROCEDURES
from tests.test_calibration import NO_Z_PLATEAUS, NOT_Z, simulate_unit, station_100hz


def coverage(path, station=None):
    return calibration_coverage(compile_plan(load_procedure(path), station or load_station()))


def test_the_full_calibrations_determine_everything():
    assert coverage(PROCEDURES / "calibration.yaml") == []
    assert coverage(PROCEDURES / "quick-calibration.yaml") == []


def test_a_static_procedure_says_the_gyro_k_is_not_determined_as_expected():
    (message,) = coverage(PROCEDURES / "multiposition.yaml")
    assert message.startswith("gyro scale factors and misalignments: not determined by static positions")
    assert "as expected of a static calibration" in message and "not estimated" in message


def test_procedures_without_a_calibration_are_not_judged():
    assert coverage(PROCEDURES / "static.yaml") == [] and coverage(PROCEDURES / "multirate.yaml") == []


def test_missing_z_plateaus_are_named_before_the_run(write):
    (message,) = coverage(write("noz.yaml", NO_Z_PLATEAUS))
    assert message == ("gyro misalignment xz, gyro misalignment yz, gyro z scale factor: not determined "
                       "(no rate plateaus about z); will be reported as not estimated")


def test_a_procedure_the_calibration_refuses_is_said_so(write):
    (message,) = coverage(write("one.yaml", "procedure: one\nanalyses: [calibration]\nsteps:\n"
                                            "  - position: {attitude: {up: +z}, record: 2 s}\n"))
    assert message.startswith("the calibration will be refused: found 1 static position(s)")


def test_the_prediction_is_what_the_run_measures(write, tmp_path):
    """The plan's predicted references are the run's (same kinematics), and the run's calibration
    leaves exactly the predicted parameters not estimated."""
    path = write("noz.yaml", NO_Z_PLATEAUS)
    station = station_100hz()
    predicted = plan_steps(compile_plan(load_procedure(path), station))["imu1"]
    steps, _, _ = simulate_unit(tmp_path, 3, station=station, procedure=path)
    assert [s.kind for s in predicted] == [s.kind for s in steps] and len(steps) == 27 + 16
    for p, s in zip(predicted, steps):
        assert np.allclose(p.force_ref, s.force_ref, atol=2e-3) and np.allclose(p.omega_ref, s.omega_ref, atol=1e-5)
        assert p.time == pytest.approx(s.time, abs=max(5.0, 0.05 * s.time))
    assert {n.name for n in calibrate(steps).not_estimated} == NOT_Z
