"""End to end through the real protocols, as the README runs them: ``bench
simulate`` in one process, ``bench run --station stations/virtual-bench.yaml``
in another talking Modbus TCP to its table and reading STIM300 datagrams
from its pty, in real time; the calibration agrees with the same procedure
run in-process within the estimates' sigmas."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from tests.benchmarks.kill_safety import differences, step_data
from tests.conftest import VIRTUAL_BENCH_SEED, VIRTUAL_BENCH_STATION

ROOT = Path(__file__).resolve().parent.parent
PROCEDURE = ROOT / "procedures" / "quick-calibration.yaml"
STATION, SEED = VIRTUAL_BENCH_STATION, VIRTUAL_BENCH_SEED  # the virtual_bench fixture's (tests/conftest.py)


def _bench(*args, **kwargs):
    return subprocess.run([sys.executable, "-m", "bench", *args], cwd=ROOT, capture_output=True, text=True, **kwargs)


def _calibration(run_dir: Path) -> tuple[dict, Path]:
    runs = sorted(run_dir.glob("*.h5"))
    assert len(runs) == 1
    return json.loads((runs[0].with_suffix("") / "SIM-0001" / "calibration.json").read_text()), runs[0]


def _parameters(doc) -> tuple[np.ndarray, np.ndarray]:
    values, sigmas = [], []
    for triad, keys in (("accelerometer", ("bias", "matrix")), ("gyroscope", ("bias", "matrix", "g_sensitivity"))):
        for key in keys:
            v = np.array(doc[triad][key], float).ravel()
            s = np.array([np.nan if x is None else x for x in np.array(doc[triad][key + "_sigma"], object).ravel()], float)
            fitted = np.isfinite(s) & (s > 0)  # sigma 0: held at zero (a diagonal G's off-diagonal terms)
            values.append(v[fitted])
            sigmas.append(s[fitted])
    return np.concatenate(values), np.concatenate(sigmas)


@pytest.mark.slow
def test_calibration_over_modbus_and_stim300_matches_in_process(virtual_bench, tmp_path):
    hw = _bench("run", str(PROCEDURE), "--station", str(virtual_bench), "--out", str(tmp_path / "hw"), "-q", timeout=400)
    assert hw.returncode == 0, hw.stdout + hw.stderr
    sim = _bench("run", str(PROCEDURE), "--seed", str(SEED), "--out", str(tmp_path / "sim"), "-q", timeout=400)
    assert sim.returncode == 0, sim.stdout + sim.stderr
    hw_doc, hw_run = _calibration(tmp_path / "hw")
    sim_doc, _ = _calibration(tmp_path / "sim")
    with h5py.File(hw_run) as f:
        assert f.attrs["mode"] == "hardware" and f.attrs["status"] == "complete"
        assert f["table"].attrs["backend"] == "modbus" and f["imus/imu1"].attrs["backend"] == "stim300"
        imu = f["imus/imu1"].attrs
        assert imu["link_datagrams"] > 50_000
        assert imu["link_crc_errors"] == imu["link_dropped_datagrams"] == imu["link_resyncs"] == 0
    a, sa = _parameters(hw_doc)
    b, sb = _parameters(sim_doc)
    z = (a - b) / np.hypot(sa, sb)
    assert len(z) == 12 + 3 + 9 + 3  # accel 3 + 9, gyro 3 + 9 + diagonal g-sensitivity
    assert np.all(np.abs(z) < 4.0), np.round(z, 2)
    assert np.mean(np.abs(z) > 2.0) < 0.25, np.round(z, 2)

    # the run recorded through the real protocols replays bit for bit
    rep = _bench("replay", str(hw_run), "--out", str(tmp_path / "replay"), "-q", timeout=400)
    assert rep.returncode == 0, rep.stdout + rep.stderr
    replay_doc, replayed = _calibration(tmp_path / "replay")
    assert differences(step_data(replayed), step_data(hw_run)) == []
    assert {k: v for k, v in replay_doc.items() if k != "run_id"} == {k: v for k, v in hw_doc.items() if k != "run_id"}


@pytest.mark.slow
def test_a_killed_hardware_run_resumes_on_the_virtual_bench(virtual_bench, tmp_path):
    """SIGKILL `bench run` mid-procedure on the real drivers: the controller's
    watchdog stops the table; `--resume` resets the trip, continues at the step
    in flight (kept under /interrupted) and finishes with every step intact."""
    import signal

    from bench.runstore import check_run

    out = tmp_path / "runs"
    proc = subprocess.Popen([sys.executable, "-m", "bench", "run", str(PROCEDURE), "--station", str(virtual_bench),
                             "--out", str(out), "-q"], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    time.sleep(20)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    run = next(out.glob("*.h5"))
    listing = _bench("runs", str(out))
    assert " interrupted " in listing.stdout, listing.stdout
    done_before = sum(c.status == "complete" for c in check_run(run))
    assert 1 <= done_before < 17
    r = _bench("run", "--resume", str(run), "--station", str(virtual_bench), "-q", timeout=400)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "watchdog had tripped" in r.stderr and f"resuming run {run.stem} at step {done_before}" in r.stderr
    checks = check_run(run)
    assert len(checks) == 17 and all(c.intact for c in checks)
    with h5py.File(run) as f:
        assert f.attrs["status"] == "complete"
        assert list(f["interrupted"]) == [f"{done_before:04d}-0"]
        starts = [float(f["steps"][k].attrs["t_start"]) for k in sorted(f["steps"])]
        assert np.all(np.diff(starts) > 0)  # the resumed part continues the file's time
        assert json.loads(f.attrs["resumes"])[0]["from_step"] == done_before
