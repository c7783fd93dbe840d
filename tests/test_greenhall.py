"""Greenhall's equivalent degrees of freedom (analysis/greenhall.py) against
allantools.edf_greenhall, the independent reference, in every case of the
algorithm: the exact sum (with the averaging filter and with its limit), the
tables' asymptotic form, and the truncated sum between them."""

import math

import allantools
import numpy as np
import pytest

from analysis.greenhall import J_MAX, edf


def _reference(alpha, d, m, n, overlapping):
    return allantools.edf_greenhall(alpha=alpha, d=d, m=m, N=n, overlapping=overlapping, modified=False)


def _kind(alpha, d, m, n, overlapping):
    """Which branch of the algorithm a case takes."""
    s = m if overlapping else 1
    big_m = 1 + math.floor(s * (n - 1 - m * d) / m)
    j, r = min(big_m, (d + 1) * s), big_m / s
    return "sum" if j <= J_MAX else "table" if r > d + 1 else "truncated"


# alpha = -4 beyond the exact sum is left out: allantools 2024.06 asserts
# against table 2's last row there (its lookup admits six of the seven rows)
CASES = [(alpha, d, m, n, overlapping)
         for d in (1, 2, 3)
         for alpha in range(-4, 3) if alpha + 2 * d > 1
         for m in (1, 2, 7, 33, 34, 100, 1000, 12_345)
         for n in (50, 1000, 20_001, 50_000, 3_600_001)
         for overlapping in (True, False)
         if n > (d + 2) * m and not (alpha == -4 and _kind(alpha, d, m, n, overlapping) != "sum")]


def test_equals_allantools_on_the_whole_grid():
    wrong = []
    for case in CASES:
        try:
            expected = _reference(*case)
        except NotImplementedError:  # white PM with too few strides: refused by both
            with pytest.raises(ValueError, match="white PM"):
                edf(*case)
            continue
        got = edf(*case)
        if not got == pytest.approx(expected, rel=1e-12):
            wrong.append((case, got, expected))
    assert len(CASES) > 500 and not wrong


def test_every_branch_is_on_the_grid():
    """The grid reaches the exact sum, both asymptotic forms and the truncated sum."""
    kinds = {(alpha == 1, _kind(alpha, d, m, n, overlapping)) for alpha, d, m, n, overlapping in CASES}
    assert {(a, k) for a in (False, True) for k in ("sum", "table", "truncated")} <= kinds


def test_outside_the_domain_is_refused():
    with pytest.raises(ValueError, match="alpha"):
        edf(-2, 1, 10, 1000)
    assert np.isfinite(edf(-2, 2, 10, 1000))
