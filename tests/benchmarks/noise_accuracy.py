"""Benchmark: stochastic characterisation against simulated truth.

Simulated 2 h static runs of the paper's IMU (Table III: gyro 0.005 deg/s,
15 s, 0.0015 deg/s/sqrt(Hz); accelerometer 0.5 mg, 1 s, 0.00027 g/sqrt(Hz))
at 1 kHz, one seed each, through `procedures/static.yaml` and the noise
analysis (with the unit's true calibration for the filter's measurements).
Prints per sensor the median absolute error over seeds of the white-noise
density (target 5 %), the Gauss-Markov sigma (15 %) and correlation time
from the Allan fit (25 %) and from the autocorrelation, and of the Kalman
filter: the fraction of samples inside +-3 sigma of the true bias after
convergence (target >= 99 %), the RMS tracking error, the convergence time (the
paper's 60 s and 1 s are shown, not a target: docs/noise.md).

    python tests/benchmarks/noise_accuracy.py [--seeds 10] [--jobs 2]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
D, G0 = math.pi / 180, 9.80665
TRUTH = {"sigma": np.array([0.005 * D] * 3 + [0.5e-3 * G0] * 3), "tau": np.array([15.0] * 3 + [1.0] * 3),
         "density": np.array([0.0015 * D] * 3 + [0.00027 * G0] * 3)}


def _value(x) -> float:
    return math.nan if x is None else x  # a term not estimated counts as a miss (nan fails every target)


def one_seed(seed: int) -> dict[str, np.ndarray]:
    import h5py

    from bench.assembly import build_station
    from common.clock import VirtualClock
    from bench.noise import noise_of_imu
    from bench.operator import AutoOperator
    from bench.plan import compile_plan
    from bench.procedure import load_procedure
    from bench.runner import run_plan
    from bench.station import load_station

    config = load_station()
    plan = compile_plan(load_procedure(ROOT / "procedures" / "static.yaml"), config)
    station = build_station(config, seed, VirtualClock())
    imu = station.imus["imu1"]
    imu.truth_bias = []
    with tempfile.TemporaryDirectory() as tmp:
        outcome = run_plan(plan, tmp, AutoOperator(), seed=seed, station=station)
        with h5py.File(outcome.path) as f:
            truth = {k: np.array(v) for k, v in f["imus/imu1/truth"].attrs.items()}
            start, end = f["steps/0000"].attrs["record_start"], f["steps/0000"].attrs["record_end"]
            t = f["steps/0000/imu/imu1/time"][()]
        cal = Path(tmp) / "cal.json"
        cal.write_text(json.dumps({"format": "bench-calibration", "version": 1, "accelerometer": {
            "bias": truth["accel_bias"].tolist(), "matrix": truth["accel_matrix"].tolist()}, "gyroscope": {
            "bias": truth["gyro_bias"].tolist(), "matrix": truth["gyro_matrix"].tolist(),
            "g_sensitivity": truth["g_sensitivity"].tolist()}}))
        r = noise_of_imu(outcome.path, "imu1", cal, keep_tracks=True)
    bias = np.concatenate(imu.truth_bias)[np.searchsorted(t, start, "left"):np.searchsorted(t, end, "right")]
    settled = int(np.max(r.kalman.convergence_s) * r.rate_hz)
    estimate = np.column_stack([x.estimate for x in r.full_tracks])
    variance = np.column_stack([x.variance for x in r.full_tracks])
    err = estimate[settled:] - bias[settled:]
    return {
        "density": np.array([_value(x.noise_density) for x in r.terms]),
        "sigma": np.array([_value(x.value("gm_sigma")) for x in r.terms]),
        "tau": np.array([_value(x.value("gm_tau")) for x in r.terms]), "acf_tau": r.acf_tau_s,
        "inside": np.mean(np.abs(err) <= 3 * np.sqrt(variance[settled:]), axis=0),
        "rms": np.sqrt(np.mean(err**2, axis=0)), "convergence": r.kalman.convergence_s,
        "before": r.residual_before, "after": r.residual_after,
    }


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--jobs", type=int, default=2)
    args = parser.parse_args()
    with ProcessPoolExecutor(args.jobs) as pool:
        runs = list(pool.map(one_seed, range(7000, 7000 + args.seeds)))
    stack = {k: np.array([r[k] for r in runs]) for k in runs[0]}
    med = {k: np.median(np.abs(stack[k] / TRUTH[k.replace("acf_", "")] - 1), axis=0)
           for k in ("density", "sigma", "tau", "acf_tau")}
    print(f"{args.seeds} simulated 2 h static runs at 1 kHz, paper Table III truth; median absolute errors over seeds\n")
    print(f"{'sensor':<8} {'density':>8} {'GM sigma':>9} {'GM tau':>8} {'tau ACF':>8} {'in 3 sigma':>11} {'RMS err/sigma':>14} "
          f"{'converged':>10} {'residual before':>16} {'after':>10}")
    names = ["gyro x", "gyro y", "gyro z", "accel x", "accel y", "accel z"]
    for c, name in enumerate(names):
        print(f"{name:<8} {100 * med['density'][c]:7.2f}% {100 * med['sigma'][c]:8.2f}% {100 * med['tau'][c]:7.2f}% "
              f"{100 * med['acf_tau'][c]:7.2f}% {100 * stack['inside'][:, c].min():10.2f}% "
              f"{np.median(stack['rms'][:, c]) / TRUTH['sigma'][c]:14.3f} {np.max(stack['convergence'][:, c]):9.3f}s "
              f"{np.median(stack['before'][:, c]):16.4g} {np.median(stack['after'][:, c]):10.4g}")
    ok = (np.all(med["density"] < 0.05) and np.all(med["sigma"] < 0.15) and np.all(med["tau"] < 0.25)
          and np.all(stack["inside"] >= 0.99))
    print("\n(in 3 sigma: the worst seed; converged: the slowest seed. The paper's 60 s and 1 s are not a target:"
          " docs/noise.md, 'The paper's convergence times')")
    print("all targets met" if ok else "targets missed")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
