"""Benchmark: the Gauss-Markov Kalman filter, project batch path vs filterpy, in the same run.

120 s of 1 kHz measurements on six channels (the paper's Table III gyro and
accelerometer parameters, simulated bias plus white noise), filtered by
``analysis.gauss_markov.track`` and by a ``filterpy.kalman.KalmanFilter``
``predict``/``update`` loop set up as the paper describes. Prints both times,
the ratio (target: project >= 50x faster), the largest difference of the
estimates relative to the bias sigma and of the variances (target <= 1e-9),
and the tracking metrics against the simulated truth.

    python tests/benchmarks/kalman.py [--seconds 120]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))


def main() -> int:
    from analysis.gauss_markov import track
    from tests.test_gauss_markov import DENSITY, FS, SIGMA, TAU, filterpy_reference, simulate

    parser = argparse.ArgumentParser()
    parser.add_argument("--seconds", type=float, default=120.0)
    args = parser.parse_args()
    truth, z = simulate(args.seconds, 42)
    t0 = time.perf_counter()
    ours = track(z, FS, SIGMA, TAU, DENSITY)
    t_ours = time.perf_counter() - t0
    t0 = time.perf_counter()
    xs, ps = filterpy_reference(z)
    t_ref = time.perf_counter() - t0
    d_est = float(np.max(np.abs(ours.estimate - xs) / SIGMA))
    d_var = float(np.max(np.abs(ours.variance / ps - 1)))
    ratio = t_ref / t_ours
    print(f"{len(z)} samples x 6 channels at {FS:g} Hz; time-varying gains for the first {ours.transient} samples")
    print(f"project {t_ours:.3f} s, filterpy {t_ref:.2f} s: {ratio:.0f}x (target >= 50x)")
    print(f"max |estimate difference| / sigma {d_est:.2e}, max relative variance difference {d_var:.2e} (target <= 1e-9)")
    settled = int(ours.convergence_s.max() * FS)
    err = ours.estimate[settled:] - truth[settled:]
    inside = np.mean(np.abs(err) <= 3 * np.sqrt(ours.variance[settled:]), axis=0)
    rms = np.sqrt(np.mean(err**2, axis=0))
    before = np.sqrt(np.mean(z**2, axis=0))
    after = np.sqrt(np.mean((z - ours.estimate) ** 2, axis=0))
    print(f"{'channel':<8} {'converged':>10} {'RMS error/sigma':>16} {'inside 3 sigma':>15} {'residual before':>16} {'after':>10}")
    for c, name in enumerate(["gyro x", "gyro y", "gyro z", "accel x", "accel y", "accel z"]):
        print(f"{name:<8} {ours.convergence_s[c]:9.3f}s {rms[c] / SIGMA[c]:16.3f} {100 * inside[c]:14.2f}% "
              f"{before[c]:16.4g} {after[c]:10.4g}")
    ok = ratio >= 50 and d_est <= 1e-9 and d_var <= 1e-9
    print("all targets met" if ok else "targets missed")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
