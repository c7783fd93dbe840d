"""Overlapping Allan deviation of rate data, fast and sound on hours of 1-2 kHz data.

For rate samples ``y_k`` at ``fs`` (any unit: rad/s, m/s^2, fractional
frequency), with the integrated series ``X_j = sum_{k<j} (y_k - mean(y))``::

    sigma^2(m / fs) = sum_{j=0}^{N-2m} (X_{j+2m} - 2 X_{j+m} + X_j)^2 / (2 m^2 (N - 2m))

(NIST SP 1065 eq. 11 written in samples; ``N = n + 1`` integrated points.) The
mean is removed before integrating, which leaves the second differences
unchanged in exact arithmetic but keeps the running sum small: a float32
cumulative sum of a 2 deg/s bias over 1e7 samples was measured here to be
wrong by orders of magnitude. Input is cast to float64 first.

Two paths compute the sums of squares, equal to ~1e-15 relative (tested
against each other and allantools to 1e-9). The numpy path, always there:
second differences in chunks of CHUNK and a dot product, BLAS pinned to one
thread (many-threaded dot products inside per-tau loops were measured to
stall a 2-core machine); sharing its taus between two threads gained 6 %:
its loop is bound by memory bandwidth, so it stays serial. Memory: one
float64 copy of a channel and the chunk buffer, and at the shortest taus two
more copies for the noise identification's block means (a peak of three: 229
MiB for 1e7 samples). The compiled path (numba, the extra ``fast``), taken
for calls of at least NUMBA_MIN_SAMPLES samples (all channels) unless the
environment variable IMU_BENCH_NO_NUMBA is set: one fused loop over blocks
of BLOCK second differences, each block's sum vectorised, then added; all
taus up to GROUP_M samples in one pass over the series, block by block, each
block's three streams staying in cache for all of them (bound by arithmetic
there), each longer tau a pass of its own (bound by memory); the j range
split between THREADS threads (2 cores idle: the sums 1.6-1.8x faster, the
whole call 1.6-1.7x; on cores busy with other work neither gain nor loss);
the noise identification in one pass each, without copies. Memory: one
float64 copy of a channel. Speed: docs/noise.md (10 h at 1 kHz in 1.1-2.4 s,
the numpy path 5-11 s, on this 2-core machine). Numba caches the compiled
kernels on disk (``__pycache__`` beside this file, else ``~/.cache/numba``,
or NUMBA_CACHE_DIR): the first use after installing or editing this file
compiles them, 2.1-2.5 s; a later process loads them (with numba's import) in
0.4-0.5 s, which a series of NUMBA_MIN_SAMPLES takes back at once (the numpy
path 1.0 s, this one 0.3 s); where no cache directory is writable they
compile in every process and serve only from NUMBA_MIN_SAMPLES_UNCACHED
samples.

Confidence intervals: chi-square with Greenhall's equivalent degrees of
freedom (Greenhall and Riley, 2003: what Stable32 uses; :mod:`analysis.greenhall`,
equal to allantools' implementation), the noise type at each tau identified
by the lag-1 autocorrelation method (Riley and Greenhall, 2004) among the types of rate
data, alpha 0 (white rate noise), -1 (flicker) and -2 (rate random walk), by
default. Where fewer than 32 blocks leave the method nothing to go on, the
type of these giving the fewest degrees of freedom is taken (the widest
bounds, never a type carried from a shorter tau); a fitted noise model gives
better ones (:func:`with_edf`, as ``bench noise`` does). On the Stable32 OCXO
reference, with Stable32's noise types, the bounds agree with Stable32's to
4e-4.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from contextlib import nullcontext
from dataclasses import dataclass, replace
from functools import cache, lru_cache
from types import SimpleNamespace

import numpy as np
from scipy.special import chdtri  # chi-square quantiles: scipy.stats would cost 0.3 s to import
from threadpoolctl import threadpool_limits

from analysis import greenhall

RATE_TYPES = (-2, 0)  # noise exponents of rate data: rate random walk, flicker, white rate noise
CHUNK = 1 << 13  # second differences evaluated at once: 64 KiB, measured fastest here (5.1 s vs 6-7 s for 16-64 Ki)
# the compiled kernel (numba, optional: the extra `fast`)
NO_NUMBA = "IMU_BENCH_NO_NUMBA"  # set to 1 (any value but "" or "0"): always the numpy path
NUMBA_MIN_SAMPLES = 1 << 22  # fewer (all channels of a call) take the numpy path: loading numba and the kernels costs 0.5 s
NUMBA_MIN_SAMPLES_UNCACHED = 1 << 25  # the same where no cache directory is writable: compiling them costs 2.1-2.5 s
GROUP_M = 1 << 16  # averaging factors up to this share one pass over the series (their three streams stay in cache)
BLOCK = 1 << 12  # second differences per block of the kernel: 32 KiB a stream
THREADS = 2  # the kernel's threads at most (measured on 2 cores; fewer where fewer CPUs are ours)
# no nnan/ninf (NaN and inf propagate as in numpy), no arcp (divisions exact): reordered sums (vectorised) and FMAs only
FASTMATH = frozenset({"reassoc", "contract", "nsz"})


@dataclass(frozen=True, eq=False)
class AllanDeviation:
    """``taus_s`` (k,) averaging times used, s; ``adev`` (k,) or (k, channels)
    in the unit of the input, with the 68.3 % confidence bounds ``low`` and
    ``high``, the equivalent degrees of freedom ``edf`` and the noise-type
    exponent ``alpha`` used for them (same shape); ``n_terms`` (k,) second
    differences averaged."""

    taus_s: np.ndarray
    adev: np.ndarray
    low: np.ndarray
    high: np.ndarray
    edf: np.ndarray
    alpha: np.ndarray
    n_terms: np.ndarray


def averaging_factors(n: int, rate_hz: float, taus_s=None, count: int = 100) -> np.ndarray:
    """Averaging factors m (samples): about ``count`` log-spaced from 1 to
    (n - 1) // 2 by default, else ``round(tau * rate_hz)`` for each tau given
    (duplicates dropped); every m leaves at least one second difference."""
    m_max = (n - 1) // 2
    if m_max < 1:
        raise ValueError(f"{n} samples are too few for an Allan deviation")
    if taus_s is None:
        m = np.round(np.logspace(0, np.log10(m_max), count)).astype(np.int64)
    else:
        m = np.round(np.asarray(taus_s, dtype=float) * rate_hz).astype(np.int64)
        if np.any(m < 1) or np.any(m > m_max):
            raise ValueError(f"taus must lie between {1 / rate_hz:g} s and {m_max / rate_hz:g} s for {n} samples at {rate_hz:g} Hz")
    return np.unique(m)


def _integrated(y: np.ndarray) -> np.ndarray:
    x = np.empty(len(y) + 1)
    x[0] = 0.0
    x[1:] = y  # casts float32 and others to float64
    x[1:] -= np.mean(x[1:])
    np.cumsum(x[1:], out=x[1:])
    return x


def _avar(x: np.ndarray, m: int, buffer: np.ndarray) -> float:
    terms = len(x) - 2 * m
    size = len(buffer)
    subtract, add, dot = np.subtract, np.add, np.dot  # the loop runs ~1e6 times on long records
    total = 0.0
    for start in range(0, terms, size):
        stop = min(start + size, terms)
        b = buffer if stop - start == size else buffer[: stop - start]
        middle = x[start + m : stop + m]
        subtract(x[start + 2 * m : stop + 2 * m], middle, out=b)
        subtract(b, middle, out=b)
        add(b, x[start:stop], out=b)
        total += dot(b, b)
    return float(total) / (2.0 * m * m * terms)


# The compiled path. These two are plain Python (correct but slow as such); _compiled() hands them to
# numba.njit. They call nothing of the module, so each compiles (and caches) on its own.


def _sum_squares_kernel(x, m, group_m, block, part, parts):
    """Share ``part`` of ``parts`` (contiguous ranges of j, one a thread) of the sums over j of
    (x[j+2m] - 2 x[j+m] + x[j])^2, one for each m (ascending), in blocks of ``block`` second
    differences summed apart (vectorised, then added: the rounding of a pairwise sum). All m up
    to ``group_m`` in one pass over the series, block by block, each block's x[s:s + block + 2m]
    staying in cache for all of them; each larger m in a pass of its own."""
    n_x = len(x)
    k = len(m)
    total = np.zeros(k)

    def block_sum(s, mi, count):  # one block's sum, vectorised (numba inlines it)
        x0 = x[s:]
        x1 = x[s + mi:]
        x2 = x[s + 2 * mi:]
        acc = 0.0
        for j in range(count):
            d = x2[j] - 2.0 * x1[j] + x0[j]
            acc += d * d
        return acc

    grouped = 0
    while grouped < k and m[grouped] <= group_m:
        grouped += 1
    if grouped:
        blocks = (n_x - 2 * m[0] + block - 1) // block
        for b in range(blocks * part // parts, blocks * (part + 1) // parts):
            s = b * block
            for i in range(grouped):
                count = min(block, n_x - 2 * m[i] - s)
                if count <= 0:
                    continue  # this m's second differences have ended
                total[i] += block_sum(s, m[i], count)
    for i in range(grouped, k):
        terms = n_x - 2 * m[i]
        blocks = (terms + block - 1) // block
        for b in range(blocks * part // parts, blocks * (part + 1) // parts):
            s = b * block
            total[i] += block_sum(s, m[i], min(block, terms - s))
    return total


def _lag1_kernel(xs, d):
    """:func:`noise_exponent`'s r1: the lag-1 autocorrelation of the centred d-th difference (d <= 2)
    of the block sums u_k = xs[k+1] - xs[k] (xs: x at stride m; r1 does not see the 1/m of the
    means), in one pass: the mean by telescoping (the sum of the d-th differences of u is the
    (d-1)-th difference of its ends). 0 where all are 0, as numpy's ``any``; NaN goes on."""
    length = len(xs) - 1 - d
    if d == 0:
        mean = (xs[length] - xs[0]) / length
    elif d == 1:
        mean = ((xs[length + 1] - xs[length]) - (xs[1] - xs[0])) / length
    else:
        mean = (((xs[length + 2] - xs[length + 1]) - (xs[length + 1] - xs[length])) - ((xs[2] - xs[1]) - (xs[1] - xs[0]))) / length
    lag = 0.0
    power = 0.0
    if d == 0:  # one loop for each d: each vectorises
        for k in range(length - 1):
            w0 = (xs[k + 1] - xs[k]) - mean
            w1 = (xs[k + 2] - xs[k + 1]) - mean
            lag += w0 * w1
            power += w0 * w0
    elif d == 1:
        for k in range(length - 1):
            u0 = xs[k + 1] - xs[k]
            u1 = xs[k + 2] - xs[k + 1]
            u2 = xs[k + 3] - xs[k + 2]
            w0 = (u1 - u0) - mean
            w1 = (u2 - u1) - mean
            lag += w0 * w1
            power += w0 * w0
    else:
        for k in range(length - 1):
            u0 = xs[k + 1] - xs[k]
            u1 = xs[k + 2] - xs[k + 1]
            u2 = xs[k + 3] - xs[k + 2]
            u3 = xs[k + 4] - xs[k + 3]
            w0 = ((u2 - u1) - (u1 - u0)) - mean
            w1 = ((u3 - u2) - (u2 - u1)) - mean
            lag += w0 * w1
            power += w0 * w0
    k = length - 1  # the last one has no successor
    u = xs[k + 1] - xs[k]
    if d >= 1:
        u1 = xs[k + 2] - xs[k + 1]
        u = u1 - u if d == 1 else ((xs[k + 3] - xs[k + 2]) - u1) - (u1 - u)
    w = u - mean
    power += w * w
    return lag / power if power != 0.0 else 0.0  # NaN != 0


@cache
def _compiled():
    """The kernels compiled by numba, or None without numba (or with its JIT disabled). Compiled
    on first use and cached on disk (numba's cache: __pycache__ beside this file, else a user-wide
    directory such as ~/.cache/numba, or NUMBA_CACHE_DIR); ``cached`` is False where no cache
    directory is writable (then they compile in every process)."""
    try:
        import numba
    except ImportError:
        return None
    if numba.config.DISABLE_JIT:  # NUMBA_DISABLE_JIT=1: the kernels would run as Python loops
        return None
    options = dict(fastmath=set(FASTMATH), boundscheck=False, nogil=True)
    try:
        sum_squares, lag1 = (numba.njit(cache=True, **options)(f) for f in (_sum_squares_kernel, _lag1_kernel))
        cached = True
    except RuntimeError:  # "cannot cache function ...: no locator available"
        sum_squares, lag1 = (numba.njit(**options)(f) for f in (_sum_squares_kernel, _lag1_kernel))
        cached = False
    return SimpleNamespace(sum_squares=sum_squares, lag1=lag1, cached=cached)


def _kernels(samples: int):
    """The compiled kernels for ``samples`` (all channels of a call), or None: the numpy path
    (numba absent, the environment variable NO_NUMBA set, or too few samples to pay for loading
    numba, or for compiling the kernels where they cannot be cached)."""
    if os.environ.get(NO_NUMBA, "") not in ("", "0") or samples < NUMBA_MIN_SAMPLES:
        return None
    kernels = _compiled()
    if kernels is None or (not kernels.cached and samples < NUMBA_MIN_SAMPLES_UNCACHED):
        return None
    return kernels


def _threads() -> int:
    """Threads for the kernel: THREADS, or fewer where fewer CPUs are ours."""
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    return max(1, min(THREADS, cpus))


def _sum_squares(kernels, x: np.ndarray, m: np.ndarray, pool: ThreadPoolExecutor | None = None, threads: int = 1) -> np.ndarray:
    """The compiled kernel's sums of squared second differences of ``x`` at each m, the j range
    shared among ``threads`` threads of ``pool`` (None: this thread alone)."""
    order = np.argsort(m, kind="stable")
    ascending = np.ascontiguousarray(np.asarray(m, dtype=np.int64)[order])
    if pool is None or threads == 1:
        sums = kernels.sum_squares(x, ascending, GROUP_M, BLOCK, 0, 1)
    else:
        sums = sum(pool.map(lambda part: kernels.sum_squares(x, ascending, GROUP_M, BLOCK, part, threads), range(threads)))
    out = np.empty(len(order))
    out[order] = sums
    return out


def edf_overlapping(n_phase: int, m: int, alpha: int) -> float:
    """Equivalent degrees of freedom of the overlapping Allan variance for
    power-law noise of exponent ``alpha`` (2 white PM ... -2 random-walk FM;
    for rate data of an IMU: 0 white rate noise, -1 flicker, -2 rate random
    walk), ``n_phase`` integrated points, averaging factor ``m``: Greenhall's
    algorithm (:mod:`analysis.greenhall`, equal to allantools.edf_greenhall)."""
    return _edf_greenhall(int(n_phase), int(m), int(alpha))


@lru_cache(maxsize=1 << 12)  # the same for every channel of a record
def _edf_greenhall(n_phase: int, m: int, alpha: int) -> float:
    return greenhall.edf(alpha, 2, m, n_phase, overlapping=True)


def noise_exponent(x: np.ndarray, m: int, alpha_range: tuple[int, int] = RATE_TYPES) -> int | None:
    """Power-law exponent alpha of rate (frequency) data at averaging factor m
    by the lag-1 autocorrelation method (Riley and Greenhall, 2004), from the
    integrated series ``x`` (:func:`_integrated`): average in blocks of m
    (differences of x at stride m, so this costs n/m), difference until the
    lag-1 autocorrelation r1 gives delta = r1 / (1 + r1) < 0.25 (at most
    twice), alpha = -2 (delta + d), clipped to ``alpha_range``. None with
    fewer than 32 blocks: too few to tell."""
    return _noise_exponent(x, m, alpha_range, _kernels(len(x) - 1))


def _noise_exponent(x: np.ndarray, m: int, alpha_range: tuple[int, int], kernels) -> int | None:
    blocks = (len(x) - 1) // m
    if blocks < 32:
        return None
    z = np.diff(x[: blocks * m + 1 : m]) / m if kernels is None else None  # the kernel makes no copy
    for d in range(3):
        if z is None:
            r1 = float(kernels.lag1(x[: blocks * m + 1 : m], d))
        else:
            z = z - z.mean()
            r1 = float(np.dot(z[:-1], z[1:]) / np.dot(z, z)) if np.any(z) else 0.0
        delta = r1 / (1.0 + r1)
        if delta < 0.25 or d == 2:
            return int(np.clip(round(-2.0 * (delta + d)), *alpha_range))
        if z is not None:
            z = np.diff(z)
    return None  # not reached


def _bounds(adev, edf, confidence: float = 0.683):
    """Chi-square confidence interval of a deviation with ``edf`` degrees of freedom (floats, or
    arrays of the same shape: element by element, the same values)."""
    lo_q, hi_q = chdtri(edf, 0.5 - confidence / 2), chdtri(edf, 0.5 + confidence / 2)  # chi2.ppf(0.5 +- c/2)
    return adev * np.sqrt(edf / lo_q), adev * np.sqrt(edf / hi_q)


def select(adev: AllanDeviation, keep: np.ndarray) -> AllanDeviation:
    """The Allan deviation at the taus ``keep`` (a boolean mask or indices over ``adev.taus_s``)."""
    return AllanDeviation(*(getattr(adev, f)[keep] for f in AllanDeviation.__dataclass_fields__))


def with_edf(adev: AllanDeviation, edf: np.ndarray) -> AllanDeviation:
    """The same Allan deviation with its bounds from other degrees of freedom
    (same shape as ``adev.adev``), e.g. those of a fitted noise model."""
    edf = np.asarray(edf, dtype=float)
    low, high = _bounds(np.asarray(adev.adev, dtype=float), edf)
    return replace(adev, low=low, high=high, edf=edf)


def overlapping_adev(rate, rate_hz: float, taus_s=None, alpha=None, alpha_range: tuple[int, int] = RATE_TYPES) -> AllanDeviation:
    """Overlapping Allan deviation of ``rate`` (n,) or (n, channels) sampled at
    ``rate_hz``, with 68.3 % confidence intervals. ``alpha`` fixes the noise
    exponent per tau (an int or one per tau, as Stable32 lists it); by default
    it is identified from the data at every tau, among ``alpha_range``
    (the rate-data types; (-2, 2) for an oscillator's frequency data).
    Raises ValueError, naming the first, for samples that are not finite."""
    y = np.asarray(rate)
    single = y.ndim == 1
    y2 = y.reshape(len(y), -1)
    if not np.isfinite(y2).all():
        rows = np.flatnonzero(~np.isfinite(y2).all(axis=1))
        raise ValueError(f"rate: {len(rows)} sample(s) not finite, the first at index {rows[0]}: "
                         "the Allan deviation needs finite samples")
    m = averaging_factors(len(y2), rate_hz, taus_s)
    shape = (len(m), y2.shape[1])
    out, low, high, edf, alphas = (np.empty(shape) for _ in range(5))
    given = None if alpha is None else np.broadcast_to(np.asarray(alpha, dtype=int), (len(m),))
    buffer = np.empty(min(CHUNK, len(y2)))
    kernels = _kernels(y2.size)
    threads = _threads() if kernels is not None else 1
    n_x = len(y2) + 1
    with threadpool_limits(limits=1), (ThreadPoolExecutor(threads) if threads > 1 else nullcontext()) as pool:
        for c in range(y2.shape[1]):
            x = _integrated(y2[:, c])
            sums = None if kernels is None else _sum_squares(kernels, x, m, pool, threads)
            for k, mk in enumerate(m):
                mk = int(mk)
                out[k, c] = np.sqrt(_avar(x, mk, buffer) if sums is None else float(sums[k]) / (2.0 * mk * mk * (n_x - 2 * mk)))
                a = int(given[k]) if given is not None else _noise_exponent(x, mk, alpha_range, kernels)
                if a is None:  # too few blocks to identify: the type of the widest bounds
                    a = min(range(alpha_range[0], alpha_range[1] + 1), key=lambda t: edf_overlapping(n_x, mk, t))
                alphas[k, c] = a
                edf[k, c] = edf_overlapping(n_x, mk, a)
            low[:, c], high[:, c] = _bounds(out[:, c], edf[:, c])
            del x
    pick = (lambda v: v[:, 0]) if single else (lambda v: v)
    return AllanDeviation(m / rate_hz, pick(out), pick(low), pick(high), pick(edf), pick(alphas), len(y2) + 1 - 2 * m)
