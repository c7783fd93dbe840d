"""Benchmark: overlapping Allan deviation, project vs allantools, in the same run, at two sizes.

Rate data at 1 kHz (white noise, a Gauss-Markov bias and a 2 deg/s offset,
float64) at the project's default taus (``averaging_factors``: ~100
log-spaced, to half the record): 1e7 samples, then 10 h (3.6e7). For each
size: the best of two times and the peak memory (tracemalloc, in a separate
call: numpy reports its buffers) of the project (the path it takes by itself:
the numba kernel where installed) and of allantools, and one time of the
project's numpy path (IMU_BENCH_NO_NUMBA=1); the speed ratio (target: project
>= 5x faster than allantools at both sizes) and the largest relative
difference (target: <= 1e-9).

The floor: this machine's read bandwidth (the best of several streaming
reads of a 400 MB array: numpy's dot with one and two BLAS threads, a numba
loop where numba is installed; a copy is shown too) and the bytes the
algorithm must read: the integrated series (8 bytes a point) once for each
pass over it. One pass per tau is the floor of any per-tau algorithm; the
kernel makes one pass for all taus up to ``GROUP_M`` samples and one for each
longer tau. The kernel's own time (the sums of squares alone) is set against
its floor; the whole call also integrates (at least 24 bytes a sample: the
mean, then the sum) and identifies noise types.

    python tests/benchmarks/allan.py [--sizes 1e7 3.6e7] [--repeat 2]

Exits 1 and says "targets missed" if any target is missed.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import os
import sys
import time
import tracemalloc
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

FS = 1000.0


def measure(fn, repeat: int = 2, memory: bool = True):
    """Best time of ``repeat`` calls (as timeit does), then the peak memory of
    one more call: tracemalloc slows code that makes many small allocations,
    so it must not be on while timing."""
    elapsed = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        result = fn()
        elapsed = min(elapsed, time.perf_counter() - t0)
    peak = float("nan")
    if memory:
        tracemalloc.start()
        fn()
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    return result, elapsed, peak


def bandwidth(repeat: int = 5) -> dict[str, float]:
    """Streaming read and copy bandwidths of a 400 MB array, bytes/s, best of ``repeat``."""
    from threadpoolctl import threadpool_limits

    a = np.random.default_rng(1).random(50_000_000)
    b = np.empty_like(a)
    best = lambda fn: measure(fn, repeat, memory=False)[1]  # noqa: E731
    out = {}
    for threads in (1, 2):
        with threadpool_limits(limits=threads):
            out[f"read (numpy dot, {threads} BLAS thread{'s' if threads > 1 else ''})"] = a.nbytes / best(lambda: np.dot(a, a))
    try:
        import numba
    except ImportError:
        pass
    else:
        @numba.njit(fastmath=True)
        def total(v):
            s = 0.0
            for i in range(len(v)):
                s += v[i]
            return s

        total(a[:10])
        out["read (numba loop, 1 thread)"] = a.nbytes / best(lambda: total(a))
    out["copy (numpy, read + write)"] = 2 * a.nbytes / best(lambda: np.copyto(b, a))
    return out


def rate_data(n: int) -> np.ndarray:
    from scipy.signal import lfilter

    rng = np.random.default_rng(0)
    phi = math.exp(-1 / (FS * 15.0))
    bias = lfilter([1.0], [1.0, -phi], rng.normal(0, 8.7e-5 * math.sqrt(1 - phi * phi), n))
    return math.radians(2.0) + bias + rng.normal(0, 5.9e-4, n)


def numpy_path(fn):
    """``fn()`` with the numba kernel switched off."""
    from analysis.allan import NO_NUMBA

    before = os.environ.get(NO_NUMBA)
    os.environ[NO_NUMBA] = "1"
    try:
        return fn()
    finally:
        if before is None:
            del os.environ[NO_NUMBA]
        else:
            os.environ[NO_NUMBA] = before


def run_size(n: int, repeat: int, read_bw: float) -> bool:
    import allantools

    from analysis import allan

    y = rate_data(n)
    m = allan.averaging_factors(n, FS)
    taus = m / FS
    n_x = n + 1
    kernels = allan._kernels(n)
    if kernels is not None:
        path = f"numba kernel, {allan._threads()} thread(s)" + ("" if kernels.cached else ", not cached")
        allan.overlapping_adev(y[: 1 << 22], FS)  # compiles or loads the kernels: not part of the timing
    elif os.environ.get(allan.NO_NUMBA, "") not in ("", "0"):
        path = f"numpy ({allan.NO_NUMBA} set)"
    elif importlib.util.find_spec("numba") is None:
        path = "numpy (numba is not installed: pip install 'imu-bench[fast]')"
    else:
        path = "numpy (too few samples for the kernel, or numba's JIT disabled)"
    print(f"\n{n:.3g} samples at {FS:g} Hz, {len(taus)} taus from {taus[0]:g} s to {taus[-1]:g} s; the project's path: {path}")

    def project():
        allan._edf_greenhall.cache_clear()  # each call computes its degrees of freedom, as a first call does
        return allan.overlapping_adev(y, FS, taus)

    ours, t_ours, m_ours = measure(project, repeat)
    (t2, ad, _, _), t_ref, m_ref = measure(lambda: allantools.oadev(y, rate=FS, data_type="freq", taus=taus), repeat)
    rows = [("project", t_ours, m_ours), ("allantools", t_ref, m_ref)]
    between = 0.0
    if kernels is not None:
        plain, t_plain, _ = numpy_path(lambda: measure(project, 1, memory=False))
        rows.insert(1, ("numpy path", t_plain, float("nan")))
        between = float(np.max(np.abs(ours.adev / plain.adev - 1)))
    diff = float(np.max(np.abs(ours.adev / ad - 1)))
    ratio = t_ref / t_ours
    print(f"{'':<12} {'time':>9} {'peak memory':>12}")
    for name, t, mem in rows:
        print(f"{name:<12} {t:8.2f}s {mem / 2**20:10.0f}MiB" if mem == mem else f"{name:<12} {t:8.2f}s {'':>12}")
    print(f"speed ratio {ratio:.1f}x (target >= 5x), input {y.nbytes / 2**20:.0f} MiB, max relative difference {diff:.2e} (target <= 1e-9)")
    if kernels is not None:
        print(f"numba kernel vs numpy path: {rows[1][1] / t_ours:.1f}x faster, max relative difference {between:.2e}")
    # the floor
    grouped = int(np.sum(m <= allan.GROUP_M)) if kernels is not None else 0
    passes = (1 if grouped else 0) + len(m) - grouped
    per_pass = 8.0 * n_x
    floor_per_tau = len(m) * per_pass / read_bw
    floor_kernel = passes * per_pass / read_bw
    floor_call = floor_kernel + 24.0 * n / read_bw
    passes_are = f"the kernel: {passes} passes ({grouped} taus up to {allan.GROUP_M} samples in one)" if kernels is not None else f"numpy: {passes} passes"
    print(f"floor at {read_bw / 1e9:.1f} GB/s: one pass per tau {len(m)} x {per_pass / 1e6:.0f} MB = {len(m) * per_pass / 1e9:.1f} GB = {floor_per_tau:.2f} s; "
          f"{passes_are} = {passes * per_pass / 1e9:.1f} GB = {floor_kernel:.2f} s, with the integration (24 bytes a sample) {floor_call:.2f} s")
    if kernels is not None:
        x = allan._integrated(y)
        threads = allan._threads()
        with ThreadPoolExecutor(threads) as pool:
            _, t_kernel, _ = measure(lambda: allan._sum_squares(kernels, x, m, pool, threads), repeat, memory=False)
        print(f"time against the floor: the kernel's sums {t_kernel:.2f} s = {t_kernel / floor_kernel:.1f}x its floor ({t_kernel / floor_per_tau:.2f}x the one-pass-per-tau floor); "
              f"the whole call {t_ours:.2f} s = {t_ours / floor_call:.1f}x its floor")
        del x
    else:
        print(f"time against the floor: the whole call {t_ours:.2f} s = {t_ours / floor_call:.1f}x its floor")
    return ratio >= 5 and diff <= 1e-9 and between <= 1e-9 and bool(np.allclose(t2, ours.taus_s))


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--sizes", type=float, nargs="+", default=[1e7, 3.6e7], help="samples at 1 kHz (3.6e7: 10 h)")
    parser.add_argument("--repeat", type=int, default=2, help="timed calls of each, the best counts")
    args = parser.parse_args()
    print(f"{time.strftime('%Y-%m-%d')}, {os.cpu_count()} CPUs; memory bandwidth (400 MB, best of 5):")
    bw = bandwidth()
    for name, value in bw.items():
        print(f"  {name:<32} {value / 1e9:6.1f} GB/s")
    read_bw = max(v for k, v in bw.items() if k.startswith("read"))
    ok = [run_size(int(n), args.repeat, read_bw) for n in args.sizes]
    print("\nall targets met" if all(ok) else "\ntargets missed")
    return 0 if all(ok) else 1


if __name__ == "__main__":
    sys.exit(main())
