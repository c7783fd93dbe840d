"""Overlapping Allan deviation of rate data, fast and sound on hours of 1-2 kHz data.

For rate samples ``y_k`` at ``fs`` (any unit: rad/s, m/s^2, fractional
frequency), with the integrated series ``X_j = sum_{k<j} (y_k - mean(y))``::

    sigma^2(m / fs) = sum_{j=0}^{N-2m} (X_{j+2m} - 2 X_{j+m} + X_j)^2 / (2 m^2 (N - 2m))

(NIST SP 1065 eq. 11 written in samples; ``N = n + 1`` integrated points.) The
mean is removed before integrating, which leaves the second differences
unchanged in exact arithmetic but keeps the running sum small: a float32
cumulative sum of a 2 deg/s bias over 1e7 samples was measured here to be
wrong by orders of magnitude. Input is cast to float64 first. Memory: one
float64 copy of a channel plus a fixed chunk buffer; BLAS is pinned to one
thread (many-threaded dot products inside per-tau loops were measured to
stall a 2-core machine). Sharing the taus between two threads was measured
here to gain 6 %: the loop is bound by memory bandwidth, so it stays serial.

Confidence intervals: chi-square with Greenhall's equivalent degrees of
freedom (Greenhall and Riley, 2003: what Stable32 uses; allantools'
implementation), the noise type at each tau identified by the lag-1
autocorrelation method (Riley and Greenhall, 2004) among the types of rate
data, alpha 0 (white rate noise), -1 (flicker) and -2 (rate random walk), by
default. Where fewer than 32 blocks leave the method nothing to go on, the
type of these giving the fewest degrees of freedom is taken (the widest
bounds, never a type carried from a shorter tau); a fitted noise model gives
better ones (:func:`with_edf`, as ``bench noise`` does). On the Stable32 OCXO
reference, with Stable32's noise types, the bounds agree with Stable32's to
4e-4.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import allantools
import numpy as np
from scipy.stats import chi2
from threadpoolctl import threadpool_limits

RATE_TYPES = (-2, 0)  # noise exponents of rate data: rate random walk, flicker, white rate noise
CHUNK = 1 << 13  # second differences evaluated at once: 64 KiB, measured fastest here (5.1 s vs 6-7 s for 16-64 Ki)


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


def edf_overlapping(n_phase: int, m: int, alpha: int) -> float:
    """Equivalent degrees of freedom of the overlapping Allan variance for
    power-law noise of exponent ``alpha`` (2 white PM ... -2 random-walk FM;
    for rate data of an IMU: 0 white rate noise, -1 flicker, -2 rate random
    walk), ``n_phase`` integrated points, averaging factor ``m``: Greenhall's
    algorithm (allantools.edf_greenhall)."""
    return float(allantools.edf_greenhall(alpha=int(alpha), d=2, m=int(m), N=int(n_phase), overlapping=True, modified=False))


def noise_exponent(x: np.ndarray, m: int, alpha_range: tuple[int, int] = RATE_TYPES) -> int | None:
    """Power-law exponent alpha of rate (frequency) data at averaging factor m
    by the lag-1 autocorrelation method (Riley and Greenhall, 2004), from the
    integrated series ``x`` (:func:`_integrated`): average in blocks of m
    (differences of x at stride m, so this costs n/m), difference until the
    lag-1 autocorrelation r1 gives delta = r1 / (1 + r1) < 0.25 (at most
    twice), alpha = -2 (delta + d), clipped to ``alpha_range``. None with
    fewer than 32 blocks: too few to tell."""
    blocks = (len(x) - 1) // m
    if blocks < 32:
        return None
    z = np.diff(x[: blocks * m + 1 : m]) / m
    for d in range(3):
        z = z - z.mean()
        r1 = float(np.dot(z[:-1], z[1:]) / np.dot(z, z)) if np.any(z) else 0.0
        delta = r1 / (1.0 + r1)
        if delta < 0.25 or d == 2:
            return int(np.clip(round(-2.0 * (delta + d)), *alpha_range))
        z = np.diff(z)
    return None  # not reached


def _bounds(adev: float, edf: float, confidence: float = 0.683) -> tuple[float, float]:
    """Chi-square confidence interval of a deviation with ``edf`` degrees of freedom."""
    lo_q, hi_q = chi2.ppf(0.5 + confidence / 2, edf), chi2.ppf(0.5 - confidence / 2, edf)
    return adev * float(np.sqrt(edf / lo_q)), adev * float(np.sqrt(edf / hi_q))


def select(adev: AllanDeviation, keep: np.ndarray) -> AllanDeviation:
    """The Allan deviation at the taus ``keep`` (a boolean mask or indices over ``adev.taus_s``)."""
    return AllanDeviation(*(getattr(adev, f)[keep] for f in AllanDeviation.__dataclass_fields__))


def with_edf(adev: AllanDeviation, edf: np.ndarray) -> AllanDeviation:
    """The same Allan deviation with its bounds from other degrees of freedom
    (same shape as ``adev.adev``), e.g. those of a fitted noise model."""
    edf = np.asarray(edf, dtype=float)
    low, high = np.empty_like(edf), np.empty_like(edf)
    for idx in np.ndindex(edf.shape):
        low[idx], high[idx] = _bounds(float(adev.adev[idx]), float(edf[idx]))
    return replace(adev, low=low, high=high, edf=edf)


def overlapping_adev(rate, rate_hz: float, taus_s=None, alpha=None, alpha_range: tuple[int, int] = RATE_TYPES) -> AllanDeviation:
    """Overlapping Allan deviation of ``rate`` (n,) or (n, channels) sampled at
    ``rate_hz``, with 68.3 % confidence intervals. ``alpha`` fixes the noise
    exponent per tau (an int or one per tau, as Stable32 lists it); by default
    it is identified from the data at every tau, among ``alpha_range``
    (the rate-data types; (-2, 2) for an oscillator's frequency data)."""
    y = np.asarray(rate)
    single = y.ndim == 1
    y2 = y.reshape(len(y), -1)
    m = averaging_factors(len(y2), rate_hz, taus_s)
    shape = (len(m), y2.shape[1])
    out, low, high, edf, alphas = (np.empty(shape) for _ in range(5))
    given = None if alpha is None else np.broadcast_to(np.asarray(alpha, dtype=int), (len(m),))
    buffer = np.empty(min(CHUNK, len(y2)))
    with threadpool_limits(limits=1):
        for c in range(y2.shape[1]):
            x = _integrated(y2[:, c])
            for k, mk in enumerate(m):
                out[k, c] = np.sqrt(_avar(x, int(mk), buffer))
                a = int(given[k]) if given is not None else noise_exponent(x, int(mk), alpha_range)
                if a is None:  # too few blocks to identify: the type of the widest bounds
                    a = min(range(alpha_range[0], alpha_range[1] + 1), key=lambda t: edf_overlapping(len(x), int(mk), t))
                alphas[k, c] = a
                edf[k, c] = edf_overlapping(len(x), int(mk), a)
                low[k, c], high[k, c] = _bounds(out[k, c], edf[k, c])
            del x
    pick = (lambda v: v[:, 0]) if single else (lambda v: v)
    return AllanDeviation(m / rate_hz, pick(out), pick(low), pick(high), pick(edf), pick(alphas), len(y2) + 1 - 2 * m)
