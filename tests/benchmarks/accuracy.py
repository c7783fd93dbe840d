"""Benchmark: accuracy and honesty of the deterministic calibration.

A Monte Carlo over simulated units with the paper's Table I-III errors (the
built-in station, a new noise seed per unit): each unit runs the shipped
`procedures/calibration.yaml` at its default dwell on the simulated bench,
then the run is analysed as `bench analyze` does. Printed per parameter
group: the RMS error against truth, the mean reported 1-sigma, the fraction
of parameters off by more than 2 sigma (Gaussian: 4.6 %), and the paper's own
Table I/II error for the group. Parameters the procedure does not determine
(reported as not estimated, NaN sigma) are counted, not scored: with
``--procedure`` a procedure lacking some excitation shows that what it does
estimate stays honest.

    python tests/benchmarks/accuracy.py [--units 30] [--jobs 2] [--procedure procedures/calibration.yaml]
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

D, G0 = math.pi / 180, 9.80665
OFF = ~np.eye(3, dtype=bool)
DIAG = np.eye(3, dtype=bool)
# group: (triad, field, selector, unit factor from SI, unit, paper's Table I/II error)
GROUPS = [
    ("accel bias", "accel", "bias", None, 1e3 / G0, "mg", 0.25),
    ("accel scale factor", "accel", "matrix", DIAG, 1e6, "ppm", 230.0),
    ("accel misalignment", "accel", "matrix", OFF, 1e3, "mrad", 0.24),
    ("gyro bias", "gyro", "bias", None, 1 / D, "deg/s", 0.016),
    ("gyro scale factor", "gyro", "matrix", DIAG, 1e6, "ppm", 55.0),
    ("gyro misalignment", "gyro", "matrix", OFF, 1e3, "mrad", 0.015),
    ("gyro g-sensitivity", "gyro", "g_sensitivity", DIAG, G0 / D, "deg/s/g", 0.0026),
]


def one_unit(job: tuple[int, str]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    from analysis.deterministic import calibrate
    from bench.analyze import run_step_means, run_truth
    from bench.operator import AutoOperator
    from bench.plan import compile_plan
    from bench.procedure import load_procedure
    from bench.runner import run_plan
    from bench.station import load_station

    seed, procedure = job
    plan = compile_plan(load_procedure(procedure), load_station())
    with tempfile.TemporaryDirectory() as tmp:
        outcome = run_plan(plan, tmp, AutoOperator(), seed=seed)
        assert outcome.result.status == "complete", outcome.result.reason
        cal = calibrate(run_step_means(outcome.path)["imu1"])
        truth = run_truth(outcome.path)["imu1"]
    triads = {"accel": cal.accelerometer, "gyro": cal.gyroscope}
    out = {}
    for name, triad, field, sel, *_ in GROUPS:
        est = getattr(triads[triad], field)
        sigma = getattr(triads[triad], field + "_sigma")
        true = truth[f"{triad}_{field}"] if field != "g_sensitivity" else truth["g_sensitivity"]
        err = est - true
        out[name] = (err if sel is None else err[sel], sigma if sel is None else sigma[sel])
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--units", type=int, default=30)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--procedure", default=str(ROOT / "procedures" / "calibration.yaml"))
    args = parser.parse_args()
    with ProcessPoolExecutor(args.jobs) as pool:
        units = list(pool.map(one_unit, [(seed, args.procedure) for seed in range(1000, 1000 + args.units)]))
    print(f"{args.units} simulated units, paper Table I-III truth, {args.procedure} at default dwell\n")
    print(f"{'group':<22} {'unit':<8} {'RMS error':>10} {'mean sigma':>11} {'> 2 sigma':>10} {'paper':>8}  target  not estimated")
    ok = True
    all_exceed = []
    for name, _, _, _, factor, unit, paper in GROUPS:
        err = np.concatenate([u[name][0].ravel() for u in units]) * factor
        sigma = np.concatenate([u[name][1].ravel() for u in units]) * factor
        estimated = np.isfinite(sigma)
        missing, err, sigma = int((~estimated).sum()), err[estimated], sigma[estimated]
        if not len(err):
            print(f"{name:<22} {unit:<8} {'':>10} {'':>11} {'':>10} {paper:8.4g}  {'':6}  all {missing}")
            continue
        rms = float(np.sqrt(np.mean(err**2)))
        exceed = float(np.mean(np.abs(err) > 2 * sigma))
        all_exceed.append(np.abs(err) > 2 * sigma)
        target = min(paper, 0.0025) if name == "gyro g-sensitivity" else paper
        met = rms <= target
        ok &= met
        print(f"{name:<22} {unit:<8} {rms:10.4g} {np.mean(sigma):11.4g} {100 * exceed:9.1f}% {paper:8.4g}  "
              f"{'met' if met else 'MISSED':6}  {missing or ''}")
    overall = float(np.mean(np.concatenate(all_exceed)))
    print(f"\nall parameters: {100 * overall:.1f} % beyond 2 sigma (Gaussian 4.6 %)")
    honest = 0.02 <= overall <= 0.08
    print("all targets met" if ok and honest else "targets missed")
    return 0 if ok and honest else 1


if __name__ == "__main__":
    sys.exit(main())
