"""Equivalent degrees of freedom of the unmodified Allan-type variances.

C. A. Greenhall and W. J. Riley, "Uncertainty of stability variances based
on finite differences", 35th PTTI meeting, 2003: the algorithm Stable32 and
allantools (``allantools.edf_greenhall``) use. For a variance of ``d``-th
differences (1 first difference, 2 Allan, 3 Hadamard) of ``N`` phase points
at averaging factor ``m``, overlapping (stride 1) or not (stride m), and
power-law noise of exponent ``alpha`` (2 white PM ... -4; for an IMU's rate
data 0 white rate noise, -1 flicker, -2 rate random walk): the paper's
eqs. 7-10 (the exact sum while it has at most ``J_MAX`` terms) and its tables
2 and 3 (the asymptotic form beyond).

Written here from the paper, and tested equal to allantools to 1e-12 on a
grid of every case (tests/test_greenhall.py), because importing allantools
imports scipy.stats and scipy.signal with it: 0.7 s of every noise analysis
(measured 2026-12-21 on the 2-core development machine). Modified
variances (the paper's table 1) are not needed by the bench and not here.
"""

from __future__ import annotations

import math

import numpy as np

J_MAX = 100  # the paper's limit on the terms of the exact sum

# Table 2 (unmodified variances): (a0, a1) per alpha, for d = 1, 2, 3; None where alpha + 2d <= 1
_TABLE2 = {
    1: ((78.6, 25.2), (790.0, 410.0), (9950.0, 6520.0)),
    0: ((2.0 / 3.0, 1.0 / 6.0), (2.0 / 3.0, 1.0 / 3.0), (7.0 / 9.0, 1.0 / 2.0)),
    -1: (None, (0.852, 0.375), (0.997, 0.617)),
    -2: (None, (1.079, 0.368), (1.033, 0.607)),
    -3: (None, None, (1.053, 0.553)),
    -4: (None, None, (1.302, 0.535)),
}
_TABLE3 = ((6.0, 4.0), (15.23, 12.0), (47.8, 40.0))  # alpha = 1: (b0, b1) for d = 1, 2, 3


def _sw(t: np.ndarray, alpha: int) -> np.ndarray:
    """Eq. 7: the generalised autocovariance of the noise, up to a factor."""
    t = np.abs(t)
    power = 3 - alpha  # 2 -> |t|, 1 -> t^2 ln|t|, 0 -> |t|^3, ... -4 -> |t|^7
    if alpha % 2 == 0:
        return -t if alpha == 2 else t**power
    safe = np.where(t > 0, t, 1.0)
    return np.where(t > 0, t**power * np.log(safe), 0.0)


def _sx(t: np.ndarray, f: float, alpha: int) -> np.ndarray:
    """Eq. 8: the averaging filter of factor ``f`` (``inf``: its limit)."""
    if math.isinf(f):
        return _sw(t, alpha + 2)
    return f * f * (2.0 * _sw(t, alpha) - _sw(t - 1.0 / f, alpha) - _sw(t + 1.0 / f, alpha))


def _sz(t: np.ndarray, f: float, alpha: int, d: int) -> np.ndarray:
    """Eq. 9: the d-th difference, sum over k of (-1)^k C(2d, d+k) sx(t + k)."""
    return sum((-1) ** abs(k) * math.comb(2 * d, d + k) * _sx(t + k, f, alpha) for k in range(-d, d + 1))


def _basic_sum(j: int, big_m: float, s: float, f: float, alpha: int, d: int) -> float:
    """Eq. 10."""
    lags = np.arange(1, j)
    inner = 2.0 * np.sum((1.0 - lags / big_m) * _sz(lags / s, f, alpha, d) ** 2)
    ends = _sz(np.array([0.0, j / s]), f, alpha, d) ** 2
    return float(ends[0] + (1.0 - j / big_m) * ends[1] + inner)


def _inverse(j: int, big_m: float, s: float, f: float, alpha: int, d: int) -> float:
    """1/edf from the exact sum, normalised by sz(0)."""
    zero = float(_sz(np.array([0.0]), f, alpha, d)[0])
    return _basic_sum(j, big_m, s, f, alpha, d) / (zero * zero * big_m)


def edf(alpha: int, d: int, m: int, n: int, overlapping: bool = True) -> float:
    """Equivalent degrees of freedom of the unmodified variance of ``d``-th
    differences at averaging factor ``m`` from ``n`` phase points, for
    power-law noise ``alpha`` (integer, ``alpha + 2 d > 1``); overlapping
    (stride 1) or not. Raises ``ValueError`` outside the algorithm's domain
    (as allantools raises ``NotImplementedError`` for white PM with fewer
    than ``d + 1`` strides)."""
    alpha, d, m, n = int(alpha), int(d), int(m), int(n)
    if d not in (1, 2, 3) or not -4 <= alpha <= 2 or alpha + 2 * d <= 1:
        raise ValueError(f"Greenhall's EDF needs d in 1..3, alpha in -4..2 and alpha + 2d > 1, not alpha={alpha}, d={d}")
    s = float(m) if overlapping else 1.0
    big_m = 1.0 + math.floor(s * (n - (1 + m * d)) / m)  # the number of summands
    j = int(min(big_m, (d + 1) * s))
    r = big_m / s
    if alpha == 2:
        if math.ceil(r) <= d:
            raise ValueError(f"Greenhall's EDF for white PM needs more than {d} strides, not {r:g}")
        a0 = math.comb(4 * d, 2 * d) / math.comb(2 * d, d) ** 2
        return 1.0 / ((a0 - d / 2.0 / r) / big_m)
    if j <= J_MAX:
        if alpha == 1:
            return 1.0 / _inverse(j, big_m, s, float(m), alpha, d)
        f = float(m) if m * (d + 1) <= J_MAX else math.inf
        return 1.0 / _inverse(j, big_m, s, f, alpha, d)
    a0, a1 = _TABLE2[alpha][d - 1]
    if alpha == 1:
        b0, b1 = _TABLE3[d - 1]
        log_factor = (b0 + b1 * math.log(m)) ** 2
        if r > d + 1:
            return 1.0 / ((a0 - a1 / r) / (log_factor * r))
        m_prime = J_MAX / r
        return 1.0 / (_basic_sum(J_MAX, J_MAX, m_prime, m_prime, alpha, d) / (log_factor * J_MAX))
    if r > d + 1:
        return 1.0 / ((a0 - a1 / r) / r)
    return 1.0 / _inverse(J_MAX, J_MAX, J_MAX / r, math.inf, alpha, d)
