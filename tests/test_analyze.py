"""bench analyze on run files and recording CSVs; the CSV import contract."""

import hashlib
import json
import math
import subprocess
import sys
import zlib

import h5py
import numpy as np
import pytest

from analysis.deterministic import calibrate
from analysis.segmentation import find_segments
from bench.analyze import analyze_run, run_recording, run_step_means
from bench.recording import COLUMNS, analyze_recording, read_recording, step_means, write_recording
from bench.runstore import read_analysis, read_analysis_tables
from common.errors import BenchError, ConfigError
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
    assert doc["model"].startswith("output = K @ true + bias") and doc["units"]["gyroscope"]["bias"] == "rad/s"
    assert doc["not_estimated"] == []  # the full calibration determines every parameter
    assert result.header == result.path.with_name("calibration.h")
    assert f"CRC32 0x{zlib.crc32(result.path.read_bytes()):08X}UL" in result.header.read_text()
    assert set(doc["accelerometer"]) == {"bias", "matrix", "bias_sigma", "matrix_sigma"}
    assert set(doc["gyroscope"]) == {"bias", "matrix", "g_sensitivity", "bias_sigma", "matrix_sigma", "g_sensitivity_sigma"}
    assert np.array(doc["gyroscope"]["matrix"]).shape == (3, 3)
    # SI: accelerometer bias in m/s^2 (paper: ~350 mg), gyro bias in rad/s (~1.15 deg/s)
    assert doc["accelerometer"]["bias"][0] == pytest.approx(0.34966 * G0, abs=0.01)
    assert doc["gyroscope"]["bias"][0] == pytest.approx(1.1464 * D, abs=0.01 * D)
    model = read_calibration(result.path)
    assert np.allclose(model.gyro_matrix, doc["gyroscope"]["matrix"])
    attrs = read_analysis(calibration_run, "calibration")["imu1"]
    assert json.loads(attrs["calibration_json"]) == doc
    assert attrs["accel_improvement_percent"] > 99 and read_analysis_tables(calibration_run, "calibration", "imu1")["omega_ref"].shape == (87, 3)
    assert steps_digest(calibration_run) == before  # raw data untouched
    analyze_run(calibration_run, tmp_path / "again")  # a second analysis replaces the first
    assert list(read_analysis(calibration_run, "calibration")) == ["imu1"]


def test_cli_analyze_prints_the_field_units(calibration_run, tmp_path):
    r = subprocess.run([sys.executable, "-m", "bench", "analyze", str(calibration_run), "--out", str(tmp_path)],
                       capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 0, r.stderr
    for text in ("accel x bias", " mg", "ppm", "mrad", "deg/s", "deg/s/g", "±", "% better"):
        assert text in r.stdout
    assert (tmp_path / "SIM-0001" / "calibration.json").exists()
    # the header is written with the JSON every time, --format or not
    assert (tmp_path / "SIM-0001" / "calibration.h").read_text().startswith("/* IMU calibration")
    assert f"C header -> {tmp_path / 'SIM-0001' / 'calibration.h'}" in r.stdout


@pytest.mark.slow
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
    g_sigma = from_run.gyroscope.g_sensitivity_sigma
    assert np.all(np.isnan(g_sigma) == ~np.eye(3, dtype=bool))  # the diagonal model fits the diagonal only: no sigma off it
    assert np.all(np.abs(from_csv.gyroscope.g_sensitivity - from_run.gyroscope.g_sensitivity)[np.eye(3, dtype=bool)] <= np.diag(g_sigma))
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
    with pytest.raises(ConfigError) as info:
        read_recording(path)
    assert (info.value.line, info.value.field, info.value.message) == (3, "gyro_x_dps", "'abc' is not a number")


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
    from common.yamlfile import load_text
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


# -- the cases through the command line ------------------------------------------------------------------------

def analyze(capsys, *args):
    from bench.cli import main

    code = main(["analyze", *map(str, args)])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def no_z_run(tmp_path_factory):
    from tests.test_calibration import NO_Z_PLATEAUS

    folder = tmp_path_factory.mktemp("noz")
    (folder / "noz.yaml").write_text(NO_Z_PLATEAUS)
    _, truth, path = simulate_unit(folder, 23, procedure=folder / "noz.yaml")
    return path


def check_no_z_outputs(folder, out):
    from tests.test_calibration import NOT_Z

    doc = json.loads((folder / "calibration.json").read_text())
    # and the z gyro's asymmetry and nonlinearity, which need rates about z too
    assert {n["parameter"] for n in doc["not_estimated"]} == NOT_Z | {"gyro.scale_factor_asymmetry.z",
                                                                      "gyro.scale_factor_nonlinearity.z"}
    assert {n["reason"] for n in doc["not_estimated"]} == {"no rate plateaus about z"}
    g = doc["gyroscope"]
    assert [row[2] for row in g["matrix_sigma"]] == [None, None, None] and [row[2] for row in g["matrix"]] == [0.0, 0.0, 1.0]
    assert all(v is not None for row in g["matrix_sigma"] for v in row[:2])
    line = next(x for x in out.splitlines() if "gyro z scale factor" in x)
    assert "not estimated" in line and "no rate plateaus about z" in line and "±" not in line
    header = (folder / "calibration.h").read_text()
    assert "NOT ESTIMATED" in header and "gyro z scale factor: BENCH_" in header


def test_a_run_without_z_plateaus_publishes_no_number_for_the_z_gyro_k(no_z_run, tmp_path, capsys):
    code, out, err = analyze(capsys, no_z_run, "--out", tmp_path)
    assert code == 0, err
    check_no_z_outputs(tmp_path / "SIM-0001", out)


def test_a_csv_without_z_plateaus_publishes_no_number_for_the_z_gyro_k(no_z_run, tmp_path, capsys):
    csv = tmp_path / "noz.csv"
    write_recording(csv, *run_recording(no_z_run)[1])
    code, out, err = analyze(capsys, csv, "--dut", "SN-Z")
    assert code == 0, err
    check_no_z_outputs(tmp_path / "noz" / "SN-Z", out)


def copy_with(run, tmp_path, **attrs):
    import shutil

    copy = tmp_path / run.name
    shutil.copyfile(run, copy)
    with h5py.File(copy, "r+") as f:
        f.attrs.update(attrs)
    return copy


def test_an_interrupted_run_is_refused_before_anything_is_written(calibration_run, tmp_path, capsys):
    for status in ("aborted", "running", "failed"):
        copy = copy_with(calibration_run, tmp_path, status=status)
        code, out, err = analyze(capsys, copy, "--out", tmp_path / "out")
        shown = "interrupted" if status == "running" else status
        assert code == 2 and f"the run is {shown}, not complete: it cannot be analysed" in err
        assert not (tmp_path / "out").exists() and not copy.with_suffix("").exists()


def test_a_hostile_serial_in_a_run_file_stays_inside_the_output_folder(calibration_run, tmp_path, capsys):
    from common.names import safe_filename

    copy = copy_with(calibration_run, tmp_path, dut_serials=json.dumps({"imu1": "../../../x"}))
    out = tmp_path / "a" / "b" / "out"
    code, text, err = analyze(capsys, copy, "--out", out)
    assert code == 0, err
    assert not (tmp_path / "x").exists()
    assert sorted(p.relative_to(out).as_posix() for p in out.rglob("*.*")) == [
        f"{safe_filename('../../../x')}/calibration.h", f"{safe_filename('../../../x')}/calibration.json"]


def test_csv_dut_must_be_a_serial(tmp_path, capsys):
    csv = write_csv(tmp_path / "r.csv", GOOD)
    code, out, err = analyze(capsys, csv, "--dut", "../../../x", "--out", tmp_path / "out")
    assert code == 2 and "--dut '../../../x' holds '/'" in err and out == ""
    assert not (tmp_path / "out").exists()
    with pytest.raises(BenchError, match=r"DUT serial \(--dut\) '../../../x' holds '/'"):  # the API checks it too
        analyze_recording(csv, tmp_path / "out", dut="../../../x")


@pytest.mark.parametrize("option, value, message", [
    ("--latitude", "nan", "nan deg is not a latitude"), ("--latitude", "95", "95.0 deg is not a latitude"),
    ("--latitude", "-90.5", "-90.5 deg is not a latitude"), ("--latitude", "inf", "inf deg is not a latitude"),
    ("--height", "1e9", "1000000000.0 m is not a site height"), ("--height", "nan", "nan m is not a site height"),
    ("--height", "-600", "-600.0 m is not a site height"),
])
def test_csv_site_out_of_range_is_refused(tmp_path, capsys, option, value, message):
    csv = write_csv(tmp_path / "r.csv", GOOD)
    extra = [] if option == "--latitude" else ["--latitude", "40"]
    code, out, err = analyze(capsys, csv, option, value, *extra)
    assert code == 2 and f"{csv}: {option}: {message}" in err and out == ""


def test_csv_errors_name_the_file_line(tmp_path, capsys):
    bad = [0.02, 0.1, 0.1, "abc"] + [0.1] * 9
    path = tmp_path / "r.csv"
    path.write_text(",".join(COLUMNS) + "\n" + "\n".join(",".join(map(str, r)) for r in (GOOD[0], GOOD[1])) + "\n\n"
                    + ",".join(map(str, bad)) + "\n")
    code, _, err = analyze(capsys, path)
    assert code == 2 and f"{path}:5: gyro_z_dps: 'abc' is not a number" in err  # header 1, rows 2-3, blank 4
    path.write_text(",".join(COLUMNS) + "\n" + ",".join(map(str, GOOD[0])) + "\n" + ",".join(map(str, GOOD[1][:5])) + "\n")
    code, _, err = analyze(capsys, path)
    assert code == 2 and f"{path}:3: 5 cell(s), expected 13 as in the header" in err
    write_csv(path, [GOOD[0], GOOD[1], GOOD[1]])
    code, _, err = analyze(capsys, path)
    assert code == 2 and f"{path}:4: time_s: time repeats" in err


def synthetic_recording(time_factor=1.0):
    """60 s at 100 Hz: static, a ramp, 28 s at 50 deg/s about z, static; (time, gyro dps, accel g, ref_rate, ref_force)."""
    t = np.arange(0, 60, 0.01)
    rate = np.zeros((len(t), 3))
    rate[:, 2] = np.interp(t, [0, 10, 12, 40, 42, 60], [0, 0, 50, 50, 0, 0])
    force = np.tile([0.0, 0.0, 1.0], (len(t), 1))
    return np.column_stack([t * time_factor, rate + 1.0, force, rate, force])


def test_csv_with_a_byte_order_mark_is_read(tmp_path, capsys):
    path = tmp_path / "bom.csv"
    path.write_text("\ufeff" + ",".join(COLUMNS) + "\n" + "\n".join(",".join(f"{v:.6g}" for v in r) for r in synthetic_recording()),
                    encoding="utf-8")
    code, out, err = analyze(capsys, path)
    assert "2 static positions and 1 rate plateaus found" in out  # read, segmented, then too few positions
    assert code == 1 and "cannot calibrate: found 2 static position(s)" in err


def test_csv_time_in_milliseconds_is_named(tmp_path, capsys):
    path = tmp_path / "ms.csv"
    path.write_text(",".join(COLUMNS) + "\n" + "\n".join(",".join(f"{v:.6g}" for v in r) for r in synthetic_recording(1000.0)))
    code, out, err = analyze(capsys, path)
    assert code == 2 and f"{path}: time_s: the median sample interval is 10 s (0.1 Hz)" in err
    assert "time_s looks like milliseconds" in err and "NaN" not in err


def test_segments_never_have_non_positive_length():
    t = np.arange(0, 600, 10.0)  # 0.1 Hz, as a time in ms read as s: one turn (9.5 s) is shorter than a sample
    rate = np.zeros((len(t), 3))
    rate[20:22, 2] = np.radians(360 / 9.5)
    force = np.tile([0.0, 0.0, 9.8], (len(t), 1))
    for s in find_segments(t, rate, force):
        assert s.stop - s.first >= 2 and s.end > s.start
