"""The run-file contract and its readers."""

import hashlib
import json
from datetime import datetime, timezone

import h5py
import numpy as np
import pytest

from bench.operator import AutoOperator
from bench.plan import compile_plan
from bench.procedure import load_procedure
from bench.runner import run_plan
from bench.runstore import FORMAT_VERSION, TABLE_RUN_VERSION, open_run, read_run_info
from bench.station import load_station
from common.errors import RunFileError

PROC = "procedure: tiny\nsteps:\n  - position: {attitude: {up: +z}, record: 1 s}\n  - wait: 0.5 s\n"


@pytest.fixture
def run_file(write, tmp_path):
    proc = write("tiny.yaml", PROC)
    plan = compile_plan(load_procedure(proc), load_station())
    outcome = run_plan(plan, tmp_path / "runs", AutoOperator(), seed=9, operator_name="ada")
    return outcome.path, proc


def test_root_attributes_follow_the_contract(run_file):
    path, proc = run_file
    with h5py.File(path) as f:
        a = f.attrs
        assert a["format"] == "bench-run" and a["format_version"] == TABLE_RUN_VERSION
        assert a["status"] == "complete" and a["mode"] == "sim" and a["operator"] == "ada" and a["seed"] == 9
        assert a["run_id"] in str(path)
        times = [datetime.fromisoformat(a[key].replace("Z", "+00:00")) for key in ("created_utc", "started_utc", "ended_utc")]
        assert times == sorted(times) and all(t.tzinfo == timezone.utc for t in times)
        assert f["source/procedure"][()].decode() == proc.read_text()
        assert a["procedure_sha256"] == hashlib.sha256(proc.read_text().encode()).hexdigest()
        station_text = f["source/station"][()].decode()
        assert a["station_sha256"] == hashlib.sha256(station_text.encode()).hexdigest()
        assert json.loads(a["dut_serials"]) == {"imu1": "SIM-0001"}
        assert len(json.loads(f["plan"][()])) == 2
        assert f["site"].attrs["gravity_m_s2"] == pytest.approx(9.7987, abs=1e-3)
        assert list(f["table"].attrs["axis_names"]) == ["outer", "middle", "inner"]
        assert np.allclose(f["imus/imu1"].attrs["mount"], np.eye(3))
        assert f["imus/imu1/truth"].attrs["gyro_bias"][0] == pytest.approx(np.radians(1.1464))


def test_steps_hold_every_column_with_units(run_file):
    path, _ = run_file
    with h5py.File(path) as f:
        assert sorted(f["steps"]) == ["0000", "0001"]
        g = f["steps/0000"]
        assert g.attrs["kind"] == "position" and g.attrs["status"] == "complete"
        assert json.loads(g.attrs["command"])["record_s"] == 1.0
        imu = g["imu/imu1"]
        units = {name: ds.attrs["unit"] for name, ds in imu.items()}
        assert units == {"time": "s", "counter": "1", "gyro": "rad/s", "accel": "m/s^2", "temperature": "degC",
                         "status": "device status bits, 0 = ok"}
        n = imu["time"].shape[0]
        assert imu["gyro"].shape == (n, 3) and imu["accel"].shape == (n, 3) and imu.attrs["n_samples"] == n
        assert g["table/angle"].shape[1] == 3 and g["table"].attrs["n_samples"] == g["table/time"].shape[0]
        assert f["steps/0001"].attrs["kind"] == "wait"


def test_readers_refuse_what_is_not_a_run(tmp_path):
    text = tmp_path / "x.h5"
    text.write_text("not hdf5")
    with pytest.raises(RunFileError, match="not a readable HDF5 file"):
        open_run(text)
    with pytest.raises(RunFileError, match="no such file"):
        open_run(tmp_path / "missing.h5")
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f.attrs["format"] = "something-else"
    with pytest.raises(RunFileError, match="not a bench run file"):
        open_run(other)


def test_newer_format_versions_are_refused(run_file, tmp_path):
    path, _ = run_file
    with h5py.File(path, "a") as f:
        f.attrs["format_version"] = FORMAT_VERSION + 1
    with pytest.raises(RunFileError, match="newer than this software reads"):
        read_run_info(path)


def test_a_run_file_is_never_overwritten(write, tmp_path):
    from bench.runstore import RunMeta, RunWriter

    plan = compile_plan(load_procedure(write("tiny.yaml", PROC)), load_station())
    path = tmp_path / "r.h5"
    RunWriter(path, plan, RunMeta("a", "sim", "0")).finish("complete")
    with pytest.raises(FileExistsError):
        RunWriter(path, plan, RunMeta("b", "sim", "0"))
    assert read_run_info(path).attrs["run_id"] == "a"
