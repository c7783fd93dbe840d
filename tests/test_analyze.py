"""bench analyze on run files and recording CSVs; the CSV import contract."""

import hashlib
import json
import math
import subprocess
import sys

import h5py
import numpy as np
import pytest

from analysis.deterministic import calibrate
from analysis.segmentation import find_segments
from bench.analyze import analyze_run, run_recording, run_step_means
from bench.errors import ConfigError
from bench.recording import COLUMNS, read_recording, step_means, write_recording
from reports.calibration_file import read_calibration
from tests.conftest import ROOT
from tests.test_calibration import D, G0, simulate_unit


@pytest.fixture(scope="module")
def calibration_run(tmp_path_factory):
    steps, truth, path = simulate_unit(tmp_path_factory.mktemp("cal"), 21)
    return path


def steps_digest(path):
    h = hashlib.sha256()
    with h5py.File(path, "r") as f:
        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                h.update(name.encode())
                h.update(obj[()].tobytes())
        f["steps"].visititems(visit)
    return h.hexdigest()


def test_analyze_run_writes_the_contract_and_stores_results(calibration_run, tmp_path):
    before = steps_digest(calibration_run)
    (result,) = analyze_run(calibration_run, tmp_path / "out")
    doc = json.loads(result.path.read_text())
    assert result.path == tmp_path / "out" / "SIM-0001" / "calibration.json"
    assert doc["format"] == "bench-calibration" and doc["version"] == 1 and doc["dut"] == "SIM-0001"
    assert set(doc["accelerometer"]) == {"bias", "matrix", "bias_sigma", "matrix_sigma"}
    assert set(doc["gyroscope"]) == {"bias", "matrix", "g_sensitivity", "bias_sigma", "matrix_sigma", "g_sensitivity_sigma"}
    assert np.array(doc["gyroscope"]["matrix"]).shape == (3, 3)
    # SI: accelerometer bias in m/s^2 (paper: ~350 mg), gyro bias in rad/s (~1.15 deg/s)
    assert doc["accelerometer"]["bias"][0] == pytest.approx(0.34966 * G0, abs=0.01)
    assert doc["gyroscope"]["bias"][0] == pytest.approx(1.1464 * D, abs=0.01 * D)
    model = read_calibration(result.path)
    assert np.allclose(model.gyro_matrix, doc["gyroscope"]["matrix"])
    with h5py.File(calibration_run, "r") as f:
        g = f["analysis/calibration/imu1"]
        assert json.loads(g.attrs["calibration_json"]) == doc
        assert g.attrs["accel_improvement_percent"] > 99 and g["omega_ref"].shape == (87, 3)
    assert steps_digest(calibration_run) == before  # raw data untouched
    analyze_run(calibration_run, tmp_path / "again")  # a second analysis replaces the first
    with h5py.File(calibration_run, "r") as f:
        assert list(f["analysis/calibration"]) == ["imu1"]


def test_cli_analyze_prints_the_field_units(calibration_run, tmp_path):
    r = subprocess.run([sys.executable, "-m", "bench", "analyze", str(calibration_run), "--out", str(tmp_path)],
                       capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 0, r.stderr
    for text in ("accel x bias", " mg", "ppm", "mrad", "deg/s", "deg/s/g", "±", "% better"):
        assert text in r.stdout
    assert (tmp_path / "SIM-0001" / "calibration.json").exists()


def test_a_run_without_static_positions_is_refused(tmp_path, write):
    proc = write("only.yaml", "procedure: only\nsteps:\n  - position: {attitude: {up: +z}, record: 2 s}\n")
    r = subprocess.run([sys.executable, "-m", "bench", "run", str(proc), "--out", str(tmp_path), "-q"],
                       capture_output=True, text=True, cwd=ROOT, timeout=120)
    (path,) = tmp_path.glob("*.h5")
    r = subprocess.run([sys.executable, "-m", "bench", "analyze", str(path)], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 1 and "found 1 static position(s)" in r.stderr


def test_csv_recording_gives_the_same_calibration_within_sigmas(calibration_run, tmp_path):
    imu, columns = run_recording(calibration_run)
    csv = tmp_path / "rec.csv"
    write_recording(csv, *columns)
    rec = read_recording(csv)
    assert np.allclose(rec.gyro, columns[1]) and np.allclose(rec.ref_force, columns[4])
    segments = find_segments(rec.time, rec.ref_rate, rec.ref_force)
    assert sum(s.kind == "static" for s in segments) == 27 and sum(s.kind == "dynamic" for s in segments) == 60
    for s in segments:
        if s.kind == "dynamic":
            turns = (s.end - s.start + 0.01) * np.linalg.norm(s.rate) / (2 * math.pi)
            assert turns == pytest.approx(round(turns), abs=0.02) and round(turns) >= 1
    from_csv = calibrate(step_means(rec, segments))
    from_run = calibrate(run_step_means(calibration_run)["imu1"])
    for triad in ("accelerometer", "gyroscope"):
        a, b = getattr(from_csv, triad), getattr(from_run, triad)
        assert np.all(np.abs(a.bias - b.bias) < b.bias_sigma)
        assert np.all(np.abs(a.matrix - b.matrix) < b.matrix_sigma)
    assert np.all(np.abs(from_csv.gyroscope.g_sensitivity - from_run.gyroscope.g_sensitivity) <= from_run.gyroscope.g_sensitivity_sigma)
    r = subprocess.run([sys.executable, "-m", "bench", "analyze", str(csv), "--latitude", "39.93", "--height", "938", "--dut", "SN9"],
                       capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "27 static positions and 60 rate plateaus found" in r.stdout and "warning" not in r.stderr
    assert json.loads((tmp_path / "rec" / "SN9" / "calibration.json").read_text())["dut"] == "SN9"


def write_csv(path, rows, header=",".join(COLUMNS)):
    path.write_text(header + "\n" + "\n".join(",".join(str(v) for v in row) for row in rows) + "\n")
    return path


GOOD = [[0.0] + [0.1] * 12, [0.01] + [0.1] * 12, [0.02] + [0.1] * 12]


@pytest.mark.parametrize("rows, header, line, column, message", [
    (GOOD, ",".join(COLUMNS[:-1]), 1, "header", "missing column(s) ref_accel_z_g"),
    (GOOD, ",".join(COLUMNS + ("time_s",)), 1, "header", "given twice: time_s"),
    ([GOOD[0], [0.01] + [0.1] * 5 + ["nan"] + [0.1] * 6, GOOD[2]], None, 3, "accel_z_g", "NaN"),
    ([GOOD[0], GOOD[2], GOOD[1]], None, 4, "time_s", "goes backwards"),
    ([GOOD[0], GOOD[0], GOOD[1]], None, 3, "time_s", "repeats"),
    ([GOOD[0]], None, 2, "", "fewer than two rows"),
])
def test_bad_recordings_are_refused_with_line_and_column(tmp_path, rows, header, line, column, message):
    path = write_csv(tmp_path / "r.csv", rows, header or ",".join(COLUMNS))
    with pytest.raises(ConfigError) as info:
        read_recording(path)
    err = info.value
    assert err.file == str(path) and err.line == line and column in err.field and message in err.message


def test_text_in_a_number_column_is_refused(tmp_path):
    path = write_csv(tmp_path / "r.csv", [GOOD[0], [0.01, "abc"] + [0.1] * 11])
    with pytest.raises(ConfigError, match="not a table of numbers"):
        read_recording(path)


def test_segmentation_ignores_ramps_and_trims_settling():
    fs = 100.0
    t = np.arange(0, 60, 1 / fs)
    rate = np.zeros((len(t), 3))
    force = np.tile([0.0, 0.0, 9.8], (len(t), 1))
    # 0-10 s static, 10-12 s ramp to 50 deg/s about z, 12-40 s plateau, 40-42 s ramp down, then static
    ramp_up = (t >= 10) & (t < 12)
    rate[ramp_up, 2] = np.radians(25) * (t[ramp_up] - 10)
    rate[(t >= 12) & (t < 40), 2] = np.radians(50)
    ramp_down = (t >= 40) & (t < 42)
    rate[ramp_down, 2] = np.radians(50) - np.radians(25) * (t[ramp_down] - 40)
    rng = np.random.default_rng(0)
    rate += rng.normal(0, np.radians(0.002), rate.shape)
    segments = find_segments(t, rate, force)
    assert [s.kind for s in segments] == ["static", "dynamic", "static"]
    static, dynamic, last = segments
    assert static.start == pytest.approx(1.0) and static.end < 10
    assert dynamic.start >= 13.0 - 1e-9 and dynamic.end < 40
    assert (dynamic.end - dynamic.start + 0.01) * 50 / 360 == pytest.approx(3, abs=0.01)  # whole turns: 3 of 7.2 s
    assert last.start >= 43.0 - 1e-9


def test_every_dut_of_a_multi_imu_run_gets_its_calibration(tmp_path):
    from bench.station import parse_station
    from bench.yamlfile import load_text
    from tests.test_calibration import BUILTIN_STATION
    from tests.test_run import TWO_IMUS

    text = BUILTIN_STATION.replace("sample_rate: 1000 Hz", "sample_rate: 100 Hz") + TWO_IMUS.replace("500 Hz", "100 Hz")
    station = parse_station(load_text(text, "two"), text, "two")
    _, _, path = simulate_unit(tmp_path, 31, station=station)
    results = {r.serial: r for r in analyze_run(path, tmp_path / "out")}
    assert sorted(results) == ["SIM-0001", "SIM-0002"]
    imu2 = results["SIM-0002"].calibration
    # imu2 is an ideal unit but for 10 mg / 0.1 deg/s biases and 1000 ppm gyro scale factor
    assert np.allclose(imu2.accelerometer.bias, 10e-3 * G0, atol=5 * imu2.accelerometer.bias_sigma.max())
    assert np.allclose(np.diag(imu2.gyroscope.matrix), 1.001, atol=5 * imu2.gyroscope.matrix_sigma.max())
    assert (tmp_path / "out" / "SIM-0002" / "calibration.json").exists()
