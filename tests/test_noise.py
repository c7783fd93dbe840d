"""Noise-term fits against simulated truth, field units, and `bench noise` on a static run."""

import json
import math
import subprocess
import sys

import h5py
import numpy as np
import pytest

from analysis.allan import overlapping_adev
from analysis.error_model import Stochastic
from analysis.noise_terms import correlation_time_acf, fit_noise_terms, gm_avar_shape
from drivers.sim.stochastic import TriadNoise
from reports.noise_summary import field_units
from tests.conftest import BUILTIN_STATION, ROOT

D, G0 = math.pi / 180, 9.80665


def gm_plus_white(sigma, tau, density, fs, seconds, seed):
    g = TriadNoise(Stochastic(sigma, tau, density), fs, np.random.SeedSequence(seed))
    n = int(seconds * fs)
    return (g.bias_block(n) + g.white_block(n))[:, 0]


def test_gauss_markov_allan_shape_limits():
    tau = np.array([1e-3, 1e3])
    short, long = gm_avar_shape(tau, 1.0)
    assert short == pytest.approx(2 * 1e-3 / 3, rel=1e-3)  # rate-random-walk-like: K^2 tau / 3 with K^2 = 2 s^2 / T
    assert long == pytest.approx(2 / 1e3, rel=2e-3)  # white-like: 2 s^2 T / tau


@pytest.mark.parametrize("sigma, tau, density, unit", [
    (0.005 * D, 15.0, 0.0015 * D, "gyro"),  # paper Table III
    (0.5e-3 * G0, 1.0, 0.00027 * G0, "accel"),
])
def test_fits_recover_white_noise_and_gauss_markov(sigma, tau, density, unit):
    """Median over five 2 h records (200 Hz) of the absolute relative error, against the issue's targets."""
    fs = 200.0
    errors = []
    for seed in range(5):
        y = gm_plus_white(sigma, tau, density, fs, 7200.0, seed)
        terms = fit_noise_terms(overlapping_adev(y, fs))
        errors.append([terms.noise_density / density - 1, terms.gm_sigma / sigma - 1, terms.gm_tau / tau - 1,
                       correlation_time_acf(y, fs) / tau - 1])
        # the Allan floor / 0.664 is a different quantity from the Gauss-Markov sigma
        assert abs(terms.allan_floor_over_0664 / terms.gm_sigma - 1) > 0.2
        assert terms.gm_sigma_sigma > 0 and terms.random_walk_sigma > 0
    median = np.median(np.abs(errors), axis=0)
    assert median[0] < 0.05 and median[1] < 0.15 and median[2] < 0.25 and median[3] < 0.25, median


def test_field_units():
    from analysis.noise_terms import NoiseTerms

    zero = {f: 0.0 for f in NoiseTerms.__dataclass_fields__}
    t = NoiseTerms(**{**zero, "random_walk": 1e-4, "gm_sigma": 1e-4, "gm_tau": 10.0, "bias_instability": 1e-5})
    g = field_units("gyro_x", t)
    assert g["angle_random_walk"]["value"] == pytest.approx(1e-4 / D * 60)
    assert g["noise_density"]["value"] == pytest.approx(math.sqrt(2) * 1e-4 / D)  # one-sided
    assert g["bias_instability"]["value"] == pytest.approx(1e-5 / D * 3600) and g["bias_instability"]["unit"] == "deg/h"
    a = field_units("accel_z", t)
    assert a["noise_density"]["value"] == pytest.approx(math.sqrt(2) * 1e-4 / 9.80665e-6) and a["noise_density"]["unit"] == "ug/sqrt(Hz)"
    assert a["velocity_random_walk"]["value"] == pytest.approx(1e-4 * 60) and a["gauss_markov_sigma"]["unit"] == "mg"


def test_bench_noise_on_a_static_run(tmp_path, write):
    station = write("s.yaml", BUILTIN_STATION.replace("sample_rate: 1000 Hz", "sample_rate: 200 Hz"))
    proc = write("static.yaml", "procedure: short-static\nanalyses: [noise]\nsteps:\n"
                                "  - position: {attitude: {up: +z}, record: 30 min, tags: [noise]}\n")
    out = tmp_path / "runs"
    r = subprocess.run([sys.executable, "-m", "bench", "run", str(proc), "--station", str(station), "--out", str(out),
                        "-q", "--seed", "5"], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "gauss_markov_sigma" in r.stdout and "deg/sqrt(h)" in r.stdout and "ug/sqrt(Hz)" in r.stdout
    (path,) = out.glob("*.h5")
    doc = json.loads((out / path.stem / "SIM-0001" / "noise.json").read_text())
    assert doc["format"] == "bench-noise" and sorted(doc["channels"]) == sorted(
        ["gyro_x", "gyro_y", "gyro_z", "accel_x", "accel_y", "accel_z"])
    gz = doc["channels"]["gyro_z"]
    assert gz["noise_density_si"] == pytest.approx(0.0015 * D, rel=0.05)
    assert gz["kalman_convergence_s"] <= 60 and doc["channels"]["accel_x"]["kalman_convergence_s"] <= 1.0
    assert gz["residual_rms_after_si"] < gz["residual_rms_before_si"]
    from bench.runstore import analysis_path, read_analysis_tables

    g = read_analysis_tables(path, "noise", "imu1")  # stored beside the run file, which is never written again
    assert analysis_path(path).exists()
    assert g["adev"].shape[1] == 6 and np.all(g["adev_low"] <= g["adev"]) and np.all(g["adev"] <= g["adev_high"])
    assert g["kalman_estimate"].shape[1] == 6 and abs(g["kalman_estimate"].shape[0] - 30 * 60 * 10) <= 1
    # with the unit's calibration, the filter sees compensated outputs minus the reference
    with h5py.File(path) as f:
        truth = {k: np.array(v) for k, v in f["imus/imu1/truth"].attrs.items()}
    cal = tmp_path / "cal.json"
    cal.write_text(json.dumps({"format": "bench-calibration", "version": 1, "dut": "SIM-0001", "run_id": "x", "software_version": "x",
                               "accelerometer": {"bias": truth["accel_bias"].tolist(), "matrix": truth["accel_matrix"].tolist()},
                               "gyroscope": {"bias": truth["gyro_bias"].tolist(), "matrix": truth["gyro_matrix"].tolist(),
                                             "g_sensitivity": truth["g_sensitivity"].tolist()}}))
    r = subprocess.run([sys.executable, "-m", "bench", "noise", str(path), "--calibration", f"imu1={cal}", "--out", str(tmp_path / "n2")],
                       capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert r.returncode == 0, r.stderr
    doc2 = json.loads((tmp_path / "n2" / "SIM-0001" / "noise.json").read_text())
    # compensated minus reference leaves the bias instability and noise only: RMS close to the white sigma
    white = 0.0015 * D * math.sqrt(100.0)
    assert doc2["channels"]["gyro_x"]["residual_rms_before_si"] == pytest.approx(math.hypot(white, 0.005 * D), rel=0.2)
