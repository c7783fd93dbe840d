"""Temperature steps: planned against the station's chamber, run on the simulated bench with the
DUT's temperature from its IMUs, stored with the chamber's readings, replayed bit for bit, and
their faults (an alarm, a soak that never settles) ending the run as what they are."""

from __future__ import annotations

import json
import re

import h5py
import numpy as np
import pytest

from bench.assembly import build_station
from bench.plan import TemperatureStep, compile_plan
from bench.procedure import load_procedure
from bench.runner import run_plan
from bench.operator import AutoOperator
from bench.station import load_station
from drivers.chamber.protocol import ChamberAlarm
from tests.conftest import BUILTIN_STATION
from tests.test_chamber import SIMULATED_CHAMBER

THERMAL = """procedure: thermal-smoke
steps:
  - temperature: {setpoint: 40 degC, ramp: 2 degC/min, soak: {rate: 0.05 degC/min, time: 5 min}}
  - position: {attitude: {up: +z}, record: 10 s}
  - temperature: {setpoint: 23 degC, soak: {time: 2 min}}
  - position: {attitude: {up: -z}, record: 10 s}
"""


@pytest.fixture
def thermal_station(write):
    """The built-in station in the chamber of tests/test_chamber.py, its IMU at 100 Hz (hours of plateaus in seconds)."""
    assert "sample_rate: 1000 Hz" in BUILTIN_STATION
    return write("thermal-station.yaml", BUILTIN_STATION.replace("sample_rate: 1000 Hz", "sample_rate: 100 Hz") + SIMULATED_CHAMBER)


def test_the_plan_checks_temperature_steps_against_the_chamber(write, thermal_station):
    bad = write("bad.yaml", """procedure: bad
steps:
  - temperature: {setpoint: 120 degC, soak: {time: 1 min}}
  - temperature: {setpoint: 0 degC, ramp: 5 degC/min, soak: {time: 1 min}}
  - temperature: {setpoint: 80 degC, soak: {time: 10 min}, timeout: 5 min}
""")
    plan = compile_plan(load_procedure(bad), load_station(thermal_station))
    text = "\n".join(plan.violations)
    assert "step 0 (temperature 120 degC): setpoint 120 degC is outside the chamber's range -40 to 85 degC" in text
    assert "step 1 (temperature 0 degC): ramp 5 degC/min is faster than the chamber cools (2 degC/min)" in text
    assert "step 2 (temperature 80 degC): timeout 300 s is shorter than the ramp at the chamber's rate" in text
    no_chamber = compile_plan(load_procedure(write("t.yaml", THERMAL)), load_station())
    assert any("has no chamber; a temperature step needs one" in v for v in no_chamber.violations)


def test_a_temperature_step_s_estimate_is_its_ramp_lag_and_soak(write, thermal_station):
    plan = compile_plan(load_procedure(write("t.yaml", THERMAL)), load_station(thermal_station))
    step = plan.steps[0]
    assert isinstance(step, TemperatureStep) and step.timeout == pytest.approx(2 * step.estimated_duration + 600)
    # 17 degC at 2 degC/min (510 s), the air's minute, the DUT's 12 min to slow from 2 to 0.05 degC/min, 5 min
    assert step.estimated_duration == pytest.approx(510 + 60 + 720 * np.log(40) + 300)


def _run(tmp_path, procedure, station_path, **kwargs):
    plan = compile_plan(load_procedure(procedure), load_station(station_path))
    assert plan.ok, plan.violations
    station = build_station(plan.station, seed=2)
    outcome = run_plan(plan, tmp_path / "runs", AutoOperator(), seed=2, station=station, **kwargs)
    return plan, station, outcome


def test_a_thermal_run_soaks_on_the_dut_s_reported_temperature_and_keeps_the_chamber_s_readings(
        tmp_path, write, thermal_station):
    from tests.test_replay import differences, step_data
    from tests.test_cli import bench

    # the procedure sets the order over temperature: the run file keeps it for bench analyze, as its replay does
    procedure = write("t.yaml", THERMAL.replace("steps:", "analyses: [calibration]\ncalibration: {temperature_order: 1}\nsteps:", 1))
    plan, station, outcome = _run(tmp_path, procedure, thermal_station)
    assert outcome.result.status == "complete", outcome.result.reason
    assert plan.procedure.temperature_order == 1 and not plan.warnings
    path = outcome.path
    with h5py.File(path) as f:
        soak = f["steps/0000"]
        chamber = {k: v[()] for k, v in soak["chamber"].items()}
        temperature = soak["imu/imu1/temperature"][()]
        t = soak["imu/imu1/time"][()]
        end = soak.attrs["record_start"]
        # the air reached 40 degC; the DUT (self-heating 2.5 K) is within its soak rate at the end
        assert chamber["air"][-1] == pytest.approx(40.0, abs=0.05) and np.all(chamber["alarms"] == 0)
        assert np.all(np.diff(chamber["time"]) >= 1.0 - 1e-9) and chamber["setpoint"][-1] == 40.0
        last_minute = (t > end - 60) & (t <= end)
        first_minute = (t > end - 120) & (t <= end - 60)
        rate = (temperature[last_minute].mean() - temperature[first_minute].mean())  # degC per minute
        assert abs(rate) < 0.05 and temperature[last_minute].mean() == pytest.approx(42.5, abs=0.5)
        assert soak.attrs["settled_at"] < end - 300 + 1e-6  # held the criterion for the soak time
        assert f["steps/0001/chamber/air"].shape[0] >= 2  # the air through every step (a reading per poll, >= 1 s apart)
    # the run leaves the chamber at its safe setpoint
    assert station.chamber.read_state().setpoint == 23.0
    from analysis.deterministic import NotEnoughData
    from bench.analyze import analyze_run

    with pytest.raises(NotEnoughData, match="found 2 static position"):
        analyze_run(path)  # over temperature as at one: the positions must determine the calibration
    r = bench("replay", str(path), "--out", str(tmp_path / "replay"), "-q")
    assert "cannot calibrate: found 2 static position(s)" in r.stderr, r.stderr  # its declared analysis, refused as above
    (replayed,) = (tmp_path / "replay").glob("*.h5")
    assert differences(step_data(replayed), step_data(path)) == []
    with h5py.File(path) as f, h5py.File(replayed) as g:
        assert f.attrs["calibration_temperature_order"] == g.attrs["calibration_temperature_order"] == 1
        for key in f["steps"]:
            for column in ("time", "air", "setpoint", "working_setpoint", "alarms"):
                assert np.array_equal(f[f"steps/{key}/chamber/{column}"], g[f"steps/{key}/chamber/{column}"])


def test_a_soak_that_never_settles_times_out_and_the_run_says_so(tmp_path, write, thermal_station):
    procedure = write("t.yaml", """procedure: never
steps:
  - temperature: {setpoint: 60 degC, soak: {rate: 0.0001 degC/min, time: 30 min}, timeout: 40 min}
""")
    plan, station, outcome = _run(tmp_path, procedure, thermal_station)
    assert outcome.result.status == "aborted" and outcome.result.table_stopped
    assert "StepTimeout: step 0 (temperature 60 degC): the DUT did not soak at 60 degC within 2400 s" in outcome.result.reason
    with h5py.File(outcome.path) as f:
        assert f.attrs["status"] == "aborted" and f["steps/0000"].attrs["status"] == "incomplete"
        assert f["steps/0000/chamber/time"].shape[0] >= 2400 / 5  # what was read is kept (a reading every 5 s soaking)
    assert station.chamber.read_state().setpoint == 23.0


def test_an_open_door_aborts_the_run_with_the_table_stopped_and_the_chamber_safe(tmp_path, write, thermal_station):
    from bench.events import ChamberBlock

    procedure = write("t.yaml", THERMAL)
    plan = compile_plan(load_procedure(procedure), load_station(thermal_station))
    station = build_station(plan.station, seed=2)

    def open_at_1000_s(event):
        if isinstance(event, ChamberBlock) and event.states[-1].time > 1000 and not station.chamber.door_open:
            station.chamber.open_door()

    outcome = run_plan(plan, tmp_path / "runs", AutoOperator(), seed=2, station=station, subscribers=(open_at_1000_s,))
    assert outcome.result.status == "aborted" and outcome.result.table_stopped
    assert re.search(r"DeviceError: the chamber reports door open at t = 10[0-9][0-9]\.[0-9] s \(air 3[0-9]\.[0-9]+ degC\)", outcome.result.reason)
    with h5py.File(outcome.path) as f:
        alarms = f["steps/0000/chamber/alarms"][()]
        assert alarms[-1] == ChamberAlarm.DOOR_OPEN and np.all(alarms[:-1] == 0)
    state = station.chamber.read_state()
    assert state.setpoint == 23.0 and state.alarms == ChamberAlarm.DOOR_OPEN


def test_a_hardware_run_does_not_resume_inside_a_temperature_plateau(write, thermal_station):
    from bench.resume import _check_temperature
    from bench.virtual_bench import VirtualBench, VirtualBenchOptions
    from common.errors import BenchError

    served = write("served.yaml", BUILTIN_STATION + SIMULATED_CHAMBER)  # a STIM300's rate
    with VirtualBench(load_station(served), VirtualBenchOptions(port=0)) as vb:
        hardware = load_station(write("virtual.yaml", vb.station_text()))
    assert not hardware.simulated and hardware.chamber.backend == "f4t"
    plan = compile_plan(load_procedure(write("t.yaml", THERMAL)), hardware)
    for first in (0, 2, 4):  # before the first plateau, at a temperature step, after the last step
        _check_temperature(plan.steps[0].source, plan, first)
    with pytest.raises(BenchError, match="cannot resume at step 3: it belongs to the 23 degC plateau of step 2"):
        _check_temperature("run.h5", plan, 3)
    ramp = THERMAL.replace("{setpoint: 23 degC, soak: {time: 2 min}}", "{setpoint: 23 degC, ramp: 1 degC/min, wait: false}")
    assert ramp != THERMAL
    with pytest.raises(BenchError, match="cannot resume at step 3: it belongs to the 23 degC ramp of step 2"):
        _check_temperature("run.h5", compile_plan(load_procedure(write("r.yaml", ramp)), hardware), 3)
    simulated = compile_plan(load_procedure(write("t2.yaml", THERMAL)), load_station(thermal_station))
    _check_temperature("run.h5", simulated, 3)  # a simulated run executes the plateau again


THERMAL_ERRORS = """      thermal:
        accelerometer:
          bias: [[0.05 mg/K, -0.04 mg/K, 0.03 mg/K], [0.5 ug/K^2, 0 ug/K^2, -0.3 ug/K^2]]
          scale_factor: [[20 ppm/K, -15 ppm/K, 10 ppm/K]]
          misalignment: [{xy: 2 urad/K, zx: -1 urad/K}]
"""


def test_the_simulated_unit_s_errors_follow_its_temperature_in_the_chamber(tmp_path, write):
    text = BUILTIN_STATION.replace("      temperature: 25 degC\n", "      temperature: 25 degC\n" + THERMAL_ERRORS, 1)
    assert THERMAL_ERRORS in text
    config = load_station(write("s.yaml", text + SIMULATED_CHAMBER))
    th = config.imus[0].truth.thermal
    assert th.reference == 25.0 and th.accel_bias.shape == (2, 3) and th.gyro_bias.shape == (0, 3)
    assert th.accel_matrix[0, 0, 1] == pytest.approx(2e-6) and th.accel_matrix[0, 2, 2] == pytest.approx(10e-6)
    plan = compile_plan(load_procedure(write("t.yaml", THERMAL)), config)
    station = build_station(plan.station, seed=2, noise=False)
    outcome = run_plan(plan, tmp_path / "runs", AutoOperator(), seed=2, station=station)
    assert outcome.result.status == "complete", outcome.result.reason
    model, imu = config.imus[0].truth, config.imus[0]
    with h5py.File(outcome.path) as f:
        truth = f["imus/imu1/truth"].attrs
        assert np.array_equal(truth["thermal_accel_bias"], th.accel_bias) and truth["thermal_reference_degC"] == 25.0
        g = f["steps/0001/imu/imu1"]  # +z up at the 40 degC plateau
        t, accel, gyro, temperature = g["time"][()], g["accel"][()], g["gyro"][()], g["temperature"][()].astype(float)
    assert temperature.mean() == pytest.approx(42.5, abs=0.6)  # soaked to within the criterion of 40 + 2.5 K
    omega, force = station.world.imu_inputs(t, imu.mount, imu.lever_arm)
    expected_gyro, expected_accel = model.deterministic_outputs(omega, force, temperature)
    # to the float32 the temperature is stored in (4e-6 degC at 40 degC: 1e-9 m/s^2 through 20 ppm/K)
    np.testing.assert_allclose(accel, expected_accel, rtol=0, atol=1e-8)
    np.testing.assert_allclose(gyro, expected_gyro, rtol=0, atol=1e-12)
    _, room = model.deterministic_outputs(omega, force)
    # about 17 K from the reference: 0.03 mg/K and 10 ppm/K of 1 g on z, less the quadratic term
    dt = temperature.mean() - 25.0
    shift = (accel - room)[:, 2].mean() / 9.80665e-3
    assert shift == pytest.approx(0.03 * dt - 0.3e-3 * dt ** 2 + 10e-6 * dt * 1e3, rel=0.01)


HYSTERESIS = """        hysteresis: {width: 4 K, accelerometer: [0.2 mg, -0.1 mg, 0.3 mg], gyroscope: 0.01 deg/s}
"""


def test_a_ramp_up_and_a_ramp_down_disagree_by_the_unit_s_thermal_hysteresis(write):
    """The simulated unit's biases lag the direction its temperature moves: at one temperature,
    on the way up and on the way down, its outputs differ by twice the hysteresis (after 25 K of
    travel the state is within e^-6 of its side); the truth stores it; a bad width is refused."""
    from common.clock import VirtualClock
    from common.errors import ConfigError

    text = BUILTIN_STATION.replace("      temperature: 25 degC\n", "      temperature: 25 degC\n" + THERMAL_ERRORS + HYSTERESIS, 1)
    config = load_station(write("s.yaml", text + SIMULATED_CHAMBER))
    th = config.imus[0].truth.thermal
    assert th.hysteresis_width == 4.0 and th.hysteresis_accel[2] == pytest.approx(0.3e-3 * 9.80665)
    clock = VirtualClock()
    station = build_station(config, seed=1, clock=clock, noise=False)
    imu = station.imus["imu1"]
    imu.thermal = lambda t: 10.0 + 5.0 * np.minimum(t, 20.0 - t)  # 10 -> 60 degC in 10 s, then back
    imu.start()
    clock.sleep(20.0)
    samples = imu.read()
    station.close()
    up, down = samples.time < 10.0, samples.time > 10.0
    at = 35.0  # 25 K from either end
    i = np.flatnonzero(up)[np.argmin(np.abs(samples.temperature[up] - at))]
    j = np.flatnonzero(down)[np.argmin(np.abs(samples.temperature[down] - at))]
    assert abs(samples.temperature[i] - samples.temperature[j]) < 0.01
    np.testing.assert_allclose(samples.accel[i] - samples.accel[j], 2 * th.hysteresis_accel, rtol=0.01, atol=1e-6)
    np.testing.assert_allclose(samples.gyro[i] - samples.gyro[j], 2 * th.hysteresis_gyro, rtol=0.01)
    with pytest.raises(ConfigError, match="above 0 K") as info:
        load_station(write("b.yaml", text.replace("width: 4 K", "width: 0 K") + SIMULATED_CHAMBER))
    assert "thermal.hysteresis.width" in info.value.field


def test_the_unit_reports_its_temperature_with_noise_and_its_errors_follow_the_true_one(write):
    from common.clock import VirtualClock

    text = BUILTIN_STATION.replace("      temperature: 25 degC\n",
                                   "      temperature: 25 degC\n      temperature_noise: 0.05 K\n" + THERMAL_ERRORS, 1)
    config = load_station(write("s.yaml", text.replace("sample_rate: 1000 Hz", "sample_rate: 100 Hz") + SIMULATED_CHAMBER))
    assert config.imus[0].temperature_noise == 0.05
    clock = VirtualClock()
    station = build_station(config, seed=3, clock=clock)
    imu = station.imus["imu1"]
    imu.start()
    clock.sleep(60.0)
    samples = imu.read()
    true = station.chamber.dut_temperature(samples.time)
    station.close()
    assert np.std(samples.temperature - true) == pytest.approx(0.05, rel=0.1) and abs(np.mean(samples.temperature - true)) < 0.01
    # the deterministic part of the outputs is the model's at the true temperature, not at the reported one
    omega, force = station.world.imu_inputs(samples.time, config.imus[0].mount, config.imus[0].lever_arm)
    at_true = config.imus[0].truth.deterministic_outputs(omega, force, true)[1]
    at_reported = config.imus[0].truth.deterministic_outputs(omega, force, samples.temperature)[1]
    error = samples.accel - at_true  # the unit's noise alone
    assert np.allclose(error.mean(axis=0), 0.0, atol=2e-3) and not np.allclose(at_true, at_reported, rtol=0, atol=1e-9)
    quiet = build_station(config, seed=3, clock=VirtualClock(), noise=False)
    assert quiet.imus["imu1"]._temperature_noise is None
    quiet.close()


@pytest.mark.parametrize("old, new, message", [
    ("[[0.05 mg/K, -0.04 mg/K, 0.03 mg/K],", "[[0.05 mg, -0.04 mg/K, 0.03 mg/K],", "an acceleration per degC such as '0.05 mg/K'"),
    ("[0.5 ug/K^2, 0 ug/K^2, -0.3 ug/K^2]]", "[0.5 ug/K, 0 ug/K^2, -0.3 ug/K^2]]", "per degC^2 such as '0.05 mg/K^2'"),
    ("[[20 ppm/K, -15 ppm/K, 10 ppm/K]]", "[[20 ppm/K], [1 ppm/K^2], [1 ppm/K^3], [1 ppm/K^4]]", "one entry per order, 1 to 3"),
    ("{xy: 2 urad/K, zx: -1 urad/K}", "{xy: 2 urad/K, xx: -1 urad/K}", "unknown field"),
])
def test_thermal_errors_are_checked_with_file_line_and_field(write, old, new, message):
    from common.errors import ConfigError

    assert old in THERMAL_ERRORS
    text = BUILTIN_STATION.replace("      temperature: 25 degC\n", "      temperature: 25 degC\n" + THERMAL_ERRORS.replace(old, new), 1)
    with pytest.raises(ConfigError) as info:
        load_station(write("s.yaml", text))
    assert "imus[0].simulation.thermal.accelerometer" in info.value.field and info.value.line is not None
    assert message in info.value.message, str(info.value)


# the multi-position test and a pair of rates about each axis, at each temperature (a sweep's or repeat's steps)
CALIBRATION_PASS = """        - include: PROCEDURES/multiposition.yaml
        - rate: {about: +x, rate: 100 deg/s, record: 5 s}
        - rate: {about: +x, rate: -100 deg/s, record: 5 s}
        - position: {attitude: {up: +y}, record: 0 s}
        - rate: {about: +y, rate: 100 deg/s, record: 5 s}
        - rate: {about: +y, rate: -100 deg/s, record: 5 s}
        - position: {attitude: {up: +z}, record: 0 s}
        - rate: {about: +z, rate: 100 deg/s, record: 5 s}
        - rate: {about: +z, rate: -100 deg/s, record: 5 s}
"""
THREE_PLATEAUS = """procedure: thermal-three
analyses: [calibration]
steps:
  - sweep:
      variable: T
      values: [0 degC, 30 degC, 60 degC]
      steps:
        - temperature: {setpoint: $T, soak: {rate: 0.1 degC/min, time: 2 min}}
""" + CALIBRATION_PASS


def _coefficient_z_scores(doc: dict, truth: dict) -> np.ndarray:
    """(estimate - truth) / sigma of calibration.json version 2's coefficients, every order."""
    z = []
    for key, pre in (("accelerometer", "accel"), ("gyroscope", "gyro")):
        block, k = doc["thermal"][key], doc["thermal"][key]["order"]
        for field, shape in (("matrix", (3, 3)), ("bias", (3,))):
            true = np.zeros((k + 1, *shape))
            true[0] = truth[f"{pre}_{field}"]
            higher = truth[f"thermal_{pre}_{field}"][:k]
            true[1:1 + len(higher)] = higher
            est = np.concatenate([[doc[key][field]], block[f"{field}_temp"]]) if k else np.array([doc[key][field]])
            sig = np.concatenate([[doc[key][f"{field}_sigma"]], block[f"{field}_temp_sigma"]]) if k else np.array(
                [doc[key][f"{field}_sigma"]])
            z.append(((est - true) / np.array(sig, dtype=float)).ravel())
    z = np.concatenate(z)
    return z[np.isfinite(z)]


@pytest.mark.slow  # the continuous ramp below is the default set's end-to-end case
def test_a_run_at_three_temperatures_is_calibrated_over_temperature(tmp_path, write):
    """bench run of a sweep over three setpoints on a unit whose errors move with its temperature:
    calibration.json version 2, the data's order, coefficients that hold the truth, a header that compensates."""
    from tests.conftest import PROCEDURES
    from tests.test_replay import bench

    text = BUILTIN_STATION.replace("sample_rate: 1000 Hz", "sample_rate: 50 Hz").replace(
        "      temperature: 25 degC\n", "      temperature: 25 degC\n" + THERMAL_ERRORS, 1)
    station = write("s.yaml", text + SIMULATED_CHAMBER)
    procedure = write("t.yaml", THREE_PLATEAUS.replace("PROCEDURES", str(PROCEDURES)))
    # (seed 4 puts the gyro's order-1 coefficients at the 1 % test level that keeps an order: 26.7 against 26.2)
    r = bench("run", str(procedure), "--station", str(station), "--seed", "2", "--out", str(tmp_path / "runs"))
    assert r.returncode == 0, r.stderr
    assert "over temperature: DUT at" in r.stdout and "polynomial order accel 2, gyro 0 (chosen by the data)" in r.stdout
    (path,) = (tmp_path / "runs").glob("*.h5")
    doc = json.loads((path.with_suffix("") / "SIM-0001" / "calibration.json").read_text())
    assert doc["version"] == 2 and doc["thermal"]["reference_degC"] == 25.0
    lo, hi = doc["thermal"]["valid_range_degC"]
    assert 0.0 < lo < 5.0 and 60.0 < hi < 65.0  # the DUT's own: the air's plus self-heating
    with h5py.File(path) as f:
        truth = {k: np.array(v) for k, v in f["imus/imu1/truth"].attrs.items()}
    z = _coefficient_z_scores(doc, truth)
    assert len(z) == 12 * 3 + 12 and np.max(np.abs(z)) < 4.0, z  # accel K and b of orders 0-2, the gyro's of 0
    assert "BENCH_SIM_0001_compensate" in (path.with_suffix("") / "SIM-0001" / "calibration.h").read_text()


@pytest.mark.parametrize("options, message", [
    ("{temperature_order: 4}", "at most 3"),
    ("{temperature_order: 1.5}", "whole number"),
    ("{order: 2}", "unknown field"),
])
def test_the_order_over_temperature_is_checked_with_its_line(write, options, message):
    from common.errors import ConfigError

    text = f"procedure: t\nanalyses: [calibration]\ncalibration: {options}\nsteps:\n  - position: {{attitude: {{up: +z}}}}\n"
    with pytest.raises(ConfigError, match=re.escape(message)) as info:
        load_procedure(write("t.yaml", text))
    assert "t.yaml:3" in str(info.value) and "calibration" in info.value.field


def test_an_order_over_temperature_needs_the_calibration_and_enough_plateaus(write, thermal_station):
    from analysis.thermal_calibration import MAX_ORDER
    from bench.procedure import MAX_TEMPERATURE_ORDER
    from common.errors import ConfigError

    assert MAX_TEMPERATURE_ORDER == MAX_ORDER
    with pytest.raises(ConfigError, match="calibration options need the calibration analysis"):
        load_procedure(write("a.yaml", THERMAL.replace("steps:", "calibration: {temperature_order: 1}\nsteps:", 1)))
    ordered = THERMAL.replace("steps:", "analyses: [calibration]\ncalibration: {temperature_order: 2}\nsteps:", 1)
    plan = compile_plan(load_procedure(write("b.yaml", ordered)), load_station(thermal_station))
    assert plan.ok and any("calibration.temperature_order 2 needs at least 3 temperature plateaus; the procedure has 2: "
                           "the coefficients above order 1 will not be estimated" in w for w in plan.warnings), plan.warnings


def test_an_order_the_procedure_sets_is_the_calibration_s_and_said_so():
    from bench.analyze import calibration_of
    from reports.calibration_file import thermal_notes
    from tests.thermal_units import plateau_steps, random_unit

    rng = np.random.default_rng(5)
    steps = plateau_steps(random_unit(rng, order=2), rng)
    _, _, doc = calibration_of(steps, "SN", "run", over_temperature=True, order=1)
    assert doc["thermal"]["accelerometer"]["order"] == doc["thermal"]["gyroscope"]["order"] == 1
    assert doc["thermal"]["order_set_by_procedure"] and "(set by the procedure)" in thermal_notes(doc["thermal"])[0]
    _, _, doc = calibration_of(steps, "SN", "run", over_temperature=True)
    assert doc["thermal"]["accelerometer"]["order"] == 2 and "(chosen by the data)" in thermal_notes(doc["thermal"])[0]


def test_the_shipped_thermal_procedure_plans_on_the_shipped_chamber_station():
    from tests.test_replay import bench

    r = bench("plan", "procedures/thermal.yaml", "--station", "stations/thermal-chamber.yaml")
    assert r.returncode == 0, r.stderr
    assert re.search(r"455 steps, estimated duration 8h\d\dm", r.stdout) and "no limit violations" in r.stdout
    assert "chamber to -40 degC" in r.stdout and "chamber to 85 degC" in r.stdout
    # the uncertainty budget covers a calibration at one temperature: none is printed for this one, and none designed
    assert "imu1: no prediction: a calibration over temperature (5 chamber setpoints)" in r.stdout
    r = bench("design", "procedures/thermal.yaml", "--station", "stations/thermal-chamber.yaml",
              "--limits", "reports/limits/tactical-mems.yaml")
    assert r.returncode == 2 and "a calibration over temperature (5 chamber setpoints)" in r.stderr, r.stderr


@pytest.mark.slow
def test_the_shipped_thermal_calibration_runs_in_under_two_minutes_and_holds_the_truth(tmp_path):
    """As docs/chamber.md shows it: 8 hours of bench time at five temperatures, simulated."""
    import time

    from tests.test_replay import bench

    started = time.monotonic()
    # a seed of its own: the order is chosen by a test at 1 % per triad, which about one run in fifty fails by chance
    r = bench("run", "procedures/thermal.yaml", "--station", "stations/thermal-chamber.yaml", "--out", str(tmp_path), "-q",
              "--seed", "1")
    elapsed = time.monotonic() - started
    assert r.returncode == 0, r.stderr
    assert elapsed < 120.0, elapsed  # the target: an 8-hour thermal procedure in under 2 minutes
    (path,) = tmp_path.glob("*.h5")
    doc = json.loads((path.with_suffix("") / "SIM-0001" / "calibration.json").read_text())
    assert (doc["thermal"]["accelerometer"]["order"], doc["thermal"]["gyroscope"]["order"]) == (2, 2)
    with h5py.File(path) as f:
        truth = {k: np.array(v) for k, v in f["imus/imu1/truth"].attrs.items()}
    z = _coefficient_z_scores(doc, truth)
    assert len(z) == 72 and np.mean(np.abs(z) > 2) < 0.12 and np.max(np.abs(z)) < 4.0, z


RAMP = """procedure: thermal-ramp-short
analyses: [calibration]
steps:
  - temperature: {setpoint: 0 degC, soak: {rate: 0.1 degC/min, time: 2 min}}
  - temperature: {setpoint: 60 degC, ramp: 2 degC/min, wait: false}
  - repeat:
      count: 7
      steps:
""" + CALIBRATION_PASS


@pytest.mark.parametrize("step, message", [
    ("{setpoint: 60 degC, ramp: 2 degC/min, wait: false, soak: {time: 1 min}}", "with 'wait: false' ends as soon as"),
    ("{setpoint: 60 degC, wait: false}", "'wait: false' needs a ramp such as '0.5 degC/min'"),
    ("{setpoint: 60 degC}", "a temperature step needs a soak"),
    ("{setpoint: 60 degC, ramp: 2 degC/min, wait: perhaps, soak: {time: 1 min}}", "wait"),
])
def test_a_continuous_ramp_s_step_is_checked_with_its_line(write, step, message):
    from common.errors import ConfigError

    with pytest.raises(ConfigError, match=re.escape(message)) as info:
        load_procedure(write("t.yaml", f"procedure: bad\nsteps:\n  - temperature: {step}\n"))
    assert "t.yaml:3" in str(info.value)


def test_a_continuous_ramp_is_planned_as_the_steps_after_it_and_warned_when_they_are_too_short(write, thermal_station):
    from tests.conftest import PROCEDURES

    plan = compile_plan(load_procedure(write("t.yaml", RAMP.replace("PROCEDURES", str(PROCEDURES)))), load_station(thermal_station))
    ramp = plan.steps[1]
    assert isinstance(ramp, TemperatureStep) and not ramp.wait and ramp.estimated_duration == 0.0
    assert ramp.ramp_time == pytest.approx(1800.0) and "the steps after it run while it ramps" in ramp.describe(("a", "b", "c"))
    assert plan.ok and not plan.warnings  # 7 cycles of about 7 min: the 30-minute ramp is covered
    short = RAMP.replace("count: 7", "count: 2").replace("PROCEDURES", str(PROCEDURES))
    warned = compile_plan(load_procedure(write("s.yaml", short)), load_station(thermal_station))
    assert any(re.search(r"step 1 \(ramp to 60 degC\): the ramp takes 1800 s and the steps after it \d+ s; the last \d+ % "
                         "of it is not measured", w) for w in warned.warnings), warned.warnings


def test_a_continuous_ramp_run_is_calibrated_over_the_temperatures_its_steps_were_at(tmp_path, write):
    from tests.conftest import PROCEDURES
    from tests.test_replay import bench

    text = BUILTIN_STATION.replace("sample_rate: 1000 Hz", "sample_rate: 50 Hz").replace(
        "      temperature: 25 degC\n", "      temperature: 25 degC\n" + THERMAL_ERRORS, 1)
    station = write("s.yaml", text + SIMULATED_CHAMBER)
    r = bench("run", str(write("t.yaml", RAMP.replace("PROCEDURES", str(PROCEDURES)))), "--station", str(station),
              "--seed", "2", "--out", str(tmp_path / "runs"), "-q")
    assert r.returncode == 0, r.stderr
    assert "over temperature: DUT at" in r.stdout and "polynomial order accel 2, gyro 0 (chosen by the data)" in r.stdout
    (path,) = (tmp_path / "runs").glob("*.h5")
    assert "BENCH_SIM_0001_compensate" in (path.with_suffix("") / "SIM-0001" / "calibration.h").read_text()
    doc = json.loads((path.with_suffix("") / "SIM-0001" / "calibration.json").read_text())
    lo, hi = doc["thermal"]["valid_range_degC"]
    assert lo < 5.0 and hi > 50.0 and doc["thermal"]["accelerometer"]["order"] == 2
    with h5py.File(path) as f:
        truth = {k: np.array(v) for k, v in f["imus/imu1/truth"].attrs.items()}
        temps = [float(np.mean(f[f"steps/{k}/imu/imu1/temperature"][()])) for k in f["steps"] if f[f"steps/{k}"].attrs["kind"] == "position"]
    assert len({round(t) for t in temps}) > 20  # the steps are at many temperatures, not at plateaus
    z = _coefficient_z_scores(doc, truth)
    assert np.max(np.abs(z)) < 4.0, z


@pytest.mark.slow
def test_the_shipped_continuous_ramp_calibration_holds_the_truth(tmp_path):
    """procedures/thermal-ramp.yaml as docs/chamber.md shows it: 6 hours of bench time, the steps on the ramp."""
    from tests.test_replay import bench

    # a seed of its own (as above; an unseeded run of 2026-12-22 found the accelerometer's order 3, not 2)
    r = bench("run", "procedures/thermal-ramp.yaml", "--station", "stations/thermal-chamber.yaml", "--out", str(tmp_path), "-q",
              "--seed", "1")
    assert r.returncode == 0, r.stderr
    (path,) = tmp_path.glob("*.h5")
    doc = json.loads((path.with_suffix("") / "SIM-0001" / "calibration.json").read_text())
    assert (doc["thermal"]["accelerometer"]["order"], doc["thermal"]["gyroscope"]["order"]) == (2, 2)
    assert doc["not_estimated"] == []
    with h5py.File(path) as f:
        truth = {k: np.array(v) for k, v in f["imus/imu1/truth"].attrs.items()}
    z = _coefficient_z_scores(doc, truth)
    assert len(z) == 72 and np.mean(np.abs(z) > 2) < 0.15 and np.max(np.abs(z)) < 4.0, z
