"""The bad-input catalogue: every kind of bad input a user can hand the bench,
each through the command line as users meet it, with its clear error (file,
line or field, and what was expected), exit status 2, and nothing moved,
created or written over."""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import h5py
import pytest

from bench.cli import main
from tests.conftest import ROOT, with_axes

PROCEDURES = ROOT / "procedures"
STATION = (ROOT / "bench" / "stations" / "simulated.yaml").read_text()
VIRTUAL = (ROOT / "stations" / "virtual-bench.yaml").read_text()
POSITION = "procedure: p\nsteps:\n  - position: {name: a, angles: {outer: 0 deg, middle: 0 deg, inner: 0 deg}}\n"


def snapshot(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def refused(capsys, argv: list[str], folder: Path, *fragments: str) -> str:
    """Run the CLI; it must exit 2 with every fragment in its error and leave ``folder`` as it was."""
    before = snapshot(folder)
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2, err
    for fragment in fragments:
        assert fragment in err, err
    assert snapshot(folder) == before, "something was written"
    return err


def _file(folder: Path, name: str, text: str) -> str:
    path = folder / name
    path.write_text(text)
    return str(path)


# -- procedure and station files ------------------------------------------------------------------

PROCEDURE_CASES = {
    "yaml syntax": ("procedure: p\nsteps:\n  - position: {name: a, angles: {outer: 0 deg\n", ["p.yaml:", "YAML"]),
    "not a mapping": ("- just\n- a list\n", ["p.yaml:1", "expected a mapping"]),
    "unknown step kind": ("procedure: p\nsteps:\n  - spin: {rate: 10 deg/s}\n", ["p.yaml:3", "spin"]),
    "wrong unit": ("procedure: p\nsteps:\n  - position: {name: a, angles: {outer: 10 s}}\n", ["p.yaml:3", "angle"]),
    "unknown axis": ("procedure: p\nsteps:\n  - position: {name: a, angles: {outer: 0 deg, upper: 5 deg}}\n", ["upper"]),
    "missing include": ("procedure: p\nsteps:\n  - include: nowhere.yaml\n", ["p.yaml:3", "nowhere.yaml"]),
}


@pytest.mark.parametrize("case", sorted(PROCEDURE_CASES))
def test_bad_procedures(case, tmp_path, capsys):
    text, fragments = PROCEDURE_CASES[case]
    path = _file(tmp_path, "p.yaml", text)
    refused(capsys, ["run", path, "--out", str(tmp_path / "runs")], tmp_path, *fragments)
    assert not (tmp_path / "runs").exists()


STATION_CASES = {
    "yaml syntax": (STATION.replace("latitude: 39.93 deg", "latitude: [39.93 deg"), ["st.yaml:", "YAML"]),
    "unknown backend": (STATION.replace("backend: simulated\n  model", "backend: acme\n  model"),
                        ["st.yaml:14: table.backend: expected one of simulated, modbus, got 'acme'"]),
    "latitude out of range": (STATION.replace("latitude: 39.93 deg", "latitude: 95 deg"), ["site.latitude", "between -90 deg and 90 deg"]),
    "missing field": (STATION.replace("    serial: SIM-0001\n", ""), ["imus[0]", "serial"]),
    "rate limit not positive": (STATION.replace("rate_limit: 500 deg/s, acceleration_limit: 300", "rate_limit: 0 deg/s, acceleration_limit: 300"),
                                ["rate_limit", "must be positive"]),
    "stim300 without port": (VIRTUAL.replace("    port: virtual-bench://imu1\n", ""), ["imus[0].stim300", "port"]),
    "modbus without address": (VIRTUAL.replace("    host: 127.0.0.1\n", ""), ["table.modbus", "needs 'host' and 'port'"]),
}


@pytest.mark.parametrize("case", sorted(STATION_CASES))
def test_bad_stations(case, tmp_path, capsys):
    text, fragments = STATION_CASES[case]
    station = _file(tmp_path, "st.yaml", text)
    refused(capsys, ["run", str(PROCEDURES / "multiposition.yaml"), "--station", station, "--out", str(tmp_path / "runs")],
            tmp_path, *fragments)
    assert not (tmp_path / "runs").exists()


def test_targets_outside_the_tables_range(tmp_path, capsys):
    axes = ("    - {name: outer, axis: +z, range: continuous, rate_limit: 500 deg/s, acceleration_limit: 300 deg/s^2}\n"
            "    - {name: middle, axis: +y, range: [-30 deg, 30 deg], rate_limit: 500 deg/s, acceleration_limit: 500 deg/s^2}\n"
            "    - {name: inner, axis: +x, range: continuous, rate_limit: 1000 deg/s, acceleration_limit: 1000 deg/s^2}\n")
    station = _file(tmp_path, "st.yaml", with_axes(STATION, axes))
    procedure = _file(tmp_path, "p.yaml", POSITION.replace("middle: 0 deg", "middle: 45 deg"))
    refused(capsys, ["run", procedure, "--station", station, "--out", str(tmp_path / "runs")], tmp_path,
            "middle", "45", "range")
    assert not (tmp_path / "runs").exists()


# -- devices that are not there -------------------------------------------------------------------

def test_missing_serial_port(tmp_path, capsys):
    """The IMU's port does not exist: nothing connects, no run file, the table is not moved
    (its Modbus server is not there either, so the first error is the table's: then the port's)."""
    from bench.station import load_station
    from bench.virtual_bench import VirtualBench, VirtualBenchOptions

    with VirtualBench(load_station(), VirtualBenchOptions(port=0)) as vb:
        text = vb.station_text().replace(vb.emitters["imu1"].path, "/dev/ttyUSB-not-there")
        station = _file(tmp_path, "st.yaml", text)
        commands = len(vb.station.table.commands)
        refused(capsys, ["run", str(PROCEDURES / "quick-calibration.yaml"), "--station", station, "--out", str(tmp_path / "runs")],
                tmp_path, "IMU imu1: cannot open serial port '/dev/ttyUSB-not-there'")
        assert len(vb.station.table.commands) == commands  # nothing moved
        assert not vb.controller.holding[1]  # and the watchdog the driver set was turned off again on close
    assert not (tmp_path / "runs").exists()


def test_unreachable_table_controller(tmp_path, capsys):
    station = _file(tmp_path, "st.yaml", VIRTUAL.replace("port: virtual-bench\n", "port: 1\n"))
    refused(capsys, ["run", str(PROCEDURES / "quick-calibration.yaml"), "--station", station, "--out", str(tmp_path / "runs")],
            tmp_path, "cannot connect to the table's Modbus server at tcp://127.0.0.1:1")
    assert not (tmp_path / "runs").exists()


# -- run files ------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def good_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("good")
    assert main(["run", str(PROCEDURES / "multiposition.yaml"), "--seed", "1", "--out", str(out), "-q"]) == 0
    return next(out.glob("*.h5"))


def _bad_run_files(folder: Path, good: Path) -> dict[str, tuple]:
    """Each case: (a function making its bad file in ``folder`` from the good
    run ``good``, returning its path; the message expected). Made only when
    asked for: copying the run twelve times for each test was most of this
    file's time."""

    def truncated() -> Path:
        path = folder / "truncated.h5"
        data = good.read_bytes()
        path.write_bytes(data[: len(data) // 2])
        return path

    def text() -> Path:
        path = folder / "notes.h5"
        path.write_text("these are my notes, not a run\n")
        return path

    def other() -> Path:
        path = folder / "other.h5"
        with h5py.File(path, "w") as f:
            f.attrs["format"] = "someone-elses"
        return path

    def broken(name: str, change):
        def make() -> Path:
            path = folder / f"{name}.h5"
            shutil.copyfile(good, path)
            with h5py.File(path, "a") as f:
                change(f)
            return path
        return make

    return {
        "no dut_serials": (broken("noserials", lambda f: f.attrs.__delitem__("dut_serials")), "it lacks dut_serials"),
        "bad json": (broken("badjson", lambda f: f.attrs.__setitem__("dut_serials", "{imu1: ")), "dut_serials is not valid JSON"),
        "serials not strings": (broken("numbers", lambda f: f.attrs.__setitem__("dut_serials", '{"imu1": 7}')),
                                "dut_serials must map IMU names to serial strings"),
        "version one": (broken("one", lambda f: f.attrs.__setitem__("format_version", "one")),
                        "format_version is 'one', expected a whole number"),
        "no site": (broken("nosite", lambda f: f.__delitem__("site")), "it lacks /site"),
        "no steps": (broken("nosteps", lambda f: f.__delitem__("steps")), "it lacks /steps"),
        "bad status": (broken("status", lambda f: f.attrs.__setitem__("status", "great")), "status is 'great', expected one of"),
        "truncated": (truncated, "not a readable HDF5 file"),
        "not hdf5": (text, "not a readable HDF5 file"),
        "newer format": (broken("newer", lambda f: f.attrs.__setitem__("format_version", 99)),
                         "format version 99 is newer than this software reads (2); upgrade bench"),
        "not a run file": (other, "not a bench run file (format attribute is 'someone-elses'"),
        "missing": (lambda: folder / "nowhere.h5", "no such file"),
    }


@pytest.mark.parametrize("command", ["show", "analyze", "noise", "report", "replay", "resume", "export"])
@pytest.mark.parametrize("case", ["truncated", "not hdf5", "newer format", "not a run file", "missing", "no dut_serials", "bad json",
                                  "serials not strings", "version one", "no site", "no steps", "bad status"])
def test_bad_run_files(command, case, good_run, tmp_path, capsys):
    make, message = _bad_run_files(tmp_path, good_run)[case]
    path = make()
    argv = {"show": ["show", str(path)], "analyze": ["analyze", str(path)], "noise": ["noise", str(path)],
            "report": ["report", str(path)], "replay": ["replay", str(path)], "resume": ["run", "--resume", str(path)],
            "export": ["export", str(path), str(tmp_path / "out.csv")]}[command]
    refused(capsys, argv, tmp_path, str(path), message)


def test_one_bad_file_does_not_hide_the_others_in_bench_runs(good_run, tmp_path, capsys):
    folder = tmp_path / "runs"
    folder.mkdir()
    for make, _ in _bad_run_files(folder, good_run).values():
        make()
    (folder / good_run.name).write_bytes(good_run.read_bytes())
    assert main(["runs", str(folder)]) == 0
    out, err = capsys.readouterr()
    lines = out.splitlines()
    assert "Traceback" not in err and sum("unreadable" in line for line in lines) == len(list(folder.glob("*.h5"))) - 1
    good = next(line for line in lines if good_run.name in line)
    assert "complete" in good and "SIM-0001" in good and "multiposition" in good


def test_a_complete_run_is_not_resumed(good_run, tmp_path, capsys):
    refused(capsys, ["run", "--resume", str(good_run)], good_run.parent, "the run is complete; only an aborted or interrupted run")


def test_resume_refuses_a_different_procedure_station_or_dut(good_run, tmp_path, capsys):
    run = tmp_path / "interrupted.h5"
    run.write_bytes(good_run.read_bytes())
    with h5py.File(run, "a") as f:
        f.attrs["status"] = "running"
        del f["steps/0026"]
    other = _file(tmp_path, "p.yaml", (PROCEDURES / "multiposition.yaml").read_text().replace("record: 10 s", "record: 11 s"))
    refused(capsys, ["run", str(other), "--resume", str(run)], tmp_path, "is not the one the run was started with")
    station = _file(tmp_path, "st.yaml", STATION.replace("height: 938 m", "height: 939 m"))
    refused(capsys, ["run", "--resume", str(run), "--station", station], tmp_path, "station", "is not the one the run was started with")
    refused(capsys, ["run", "--resume", str(run), "--dut", "SN-OTHER"], tmp_path, "DUT serials", "SN-OTHER", "SIM-0001")


# -- recording CSVs -------------------------------------------------------------------------------

HEADER = ("time_s,gyro_x_dps,gyro_y_dps,gyro_z_dps,accel_x_g,accel_y_g,accel_z_g,"
          "ref_gyro_x_dps,ref_gyro_y_dps,ref_gyro_z_dps,ref_accel_x_g,ref_accel_y_g,ref_accel_z_g")
ROW = ",0.1,0.1,0.1,0,0,1,0,0,0,0,0,1"

CSV_CASES = {
    "nan": (f"{HEADER}\n0{ROW}\n0.01{ROW.replace(',1,0', ',nan,0', 1)}\n0.02{ROW}\n", [":3:", "NaN"]),
    "missing column": (f"{HEADER.rsplit(',', 1)[0]}\n0{ROW.rsplit(',', 1)[0]}\n0.01{ROW.rsplit(',', 1)[0]}\n", [":1:", "missing column(s) ref_accel_z_g"]),
    "duplicate time": (f"{HEADER}\n0{ROW}\n0{ROW}\n0.01{ROW}\n", [":3:", "time_s", "repeats"]),
    "backwards time": (f"{HEADER}\n0{ROW}\n0.02{ROW}\n0.01{ROW}\n", [":4:", "time_s", "goes backwards"]),
}


@pytest.mark.parametrize("case", sorted(CSV_CASES))
def test_bad_recordings(case, tmp_path, capsys):
    text, fragments = CSV_CASES[case]
    path = _file(tmp_path, "rec.csv", text)
    refused(capsys, ["analyze", path, "--latitude", "39.93"], tmp_path, "rec.csv", *fragments)
