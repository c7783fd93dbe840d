"""Benchmark: overlapping Allan deviation, project vs allantools, in the same run.

10 h of 1 kHz rate data (3.6e7 samples: white noise, a Gauss-Markov bias and a
2 deg/s offset, float64) at ~100 log-spaced taus. Prints the best of two
times and the peak
memory (tracemalloc, in a separate call: numpy reports its buffers) of each, the speed ratio
(target: project >= 5x faster) and the largest relative difference
(target: <= 1e-9).

    python tests/benchmarks/allan.py [--hours 10]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))


def measure(fn, repeat: int = 2):
    """Best time of ``repeat`` calls (as timeit does), then the peak memory of
    one more call: tracemalloc slows code that makes many small allocations,
    so it must not be on while timing."""
    elapsed = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        result = fn()
        elapsed = min(elapsed, time.perf_counter() - t0)
    tracemalloc.start()
    fn()
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return result, elapsed, peak


def main() -> int:
    import allantools

    from analysis.allan import averaging_factors, overlapping_adev

    parser = argparse.ArgumentParser()
    parser.add_argument("--hours", type=float, default=10.0)
    args = parser.parse_args()
    fs = 1000.0
    n = int(args.hours * 3600 * fs)
    rng = np.random.default_rng(0)
    phi = math.exp(-1 / (fs * 15.0))
    from scipy.signal import lfilter

    bias = lfilter([1.0], [1.0, -phi], rng.normal(0, 8.7e-5 * math.sqrt(1 - phi * phi), n))
    y = math.radians(2.0) + bias + rng.normal(0, 5.9e-4, n)
    taus = averaging_factors(n, fs) / fs
    print(f"{n:.3g} samples at {fs:g} Hz, {len(taus)} taus from {taus[0]:g} s to {taus[-1]:g} s")
    ours, t_ours, m_ours = measure(lambda: overlapping_adev(y, fs, taus))
    (t2, ad, _, _), t_ref, m_ref = measure(lambda: allantools.oadev(y, rate=fs, data_type="freq", taus=taus))
    diff = float(np.max(np.abs(ours.adev / ad - 1)))
    ratio = t_ref / t_ours
    print(f"{'':<12} {'time':>9} {'peak memory':>12}")
    print(f"{'project':<12} {t_ours:8.2f}s {m_ours / 2**20:10.0f}MiB")
    print(f"{'allantools':<12} {t_ref:8.2f}s {m_ref / 2**20:10.0f}MiB")
    print(f"speed ratio {ratio:.1f}x (target >= 5x), input {y.nbytes / 2**20:.0f} MiB, max relative difference {diff:.2e} (target <= 1e-9)")
    ok = ratio >= 5 and diff <= 1e-9 and np.allclose(t2, ours.taus_s)
    print("all targets met" if ok else "targets missed")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
