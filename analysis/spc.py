"""Statistical process control of one measurement across units: process
capability against the limits and individuals / moving-range control charts
with the Western Electric and Nelson run rules.

Capability (ISO 22514-2; Montgomery, *Introduction to Statistical Quality
Control*, 8th ed., ch. 8): ``Cp = (USL - LSL) / 6 s`` and ``Cpk = min(USL -
mean, mean - LSL) / 3 s`` with the sample standard deviation ``s``; with one
limit only ``Cpk`` is that side's index and ``Cp`` is undefined. Confidence
intervals: Cp's exact one from the chi-square distribution of ``s^2``,
Cpk's the normal approximation of Bissell (J. Appl. Stat. 17, 1990), ``Cpk
+/- z sqrt(1/(9n) + Cpk^2/(2(n-1)))``; both assume normally distributed
values, and fewer than :data:`MIN_UNITS` values give no index at all.

Individuals chart (Montgomery ch. 6.4): centre the mean, sigma from the
average moving range ``MRbar / d2`` (d2 = 1.128 for ranges of two), limits
at +/- 3 sigma; the moving-range chart's upper limit ``D4 MRbar`` (D4 =
3.267). The limits may come from a baseline (phase I) and judge every point.
Run rules (Nelson, J. Qual. Technol. 16, 1984; the first, fifth, sixth and
second with eight points are Western Electric's, 1956), each reported at the
point that completes its pattern:

1. one point beyond 3 sigma;  2. nine in a row on one side of the centre;
3. six in a row steadily increasing or decreasing;  4. fourteen in a row
alternating up and down;  5. two of three beyond 2 sigma on one side;
6. four of five beyond 1 sigma on one side;  7. fifteen in a row within 1
sigma;  8. eight in a row beyond 1 sigma, on both sides of the centre.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.special import chdtri, ndtri

D2, D4 = 1.128, 3.267  # control chart constants for moving ranges of two points
MIN_UNITS = 10  # fewer values than this give no capability index: its interval would span most of the axis
RULES = {
    1: "one point beyond 3 sigma",
    2: "nine points in a row on one side of the centre line",
    3: "six points in a row steadily increasing or decreasing",
    4: "fourteen points in a row alternating up and down",
    5: "two of three points beyond 2 sigma on the same side",
    6: "four of five points beyond 1 sigma on the same side",
    7: "fifteen points in a row within 1 sigma",
    8: "eight points in a row beyond 1 sigma, on both sides of the centre line",
}


@dataclass(frozen=True)
class Capability:
    """Process capability of ``n`` values against ``low``/``high`` (either may
    be None), in the values' unit. An index is None where it is undefined
    (Cp with one limit) or cannot be estimated (fewer than MIN_UNITS values,
    no spread); ``*_interval`` is its two-sided ``confidence`` interval."""

    n: int
    mean: float
    std: float
    low: float | None
    high: float | None
    cp: float | None
    cp_interval: tuple[float, float] | None
    cpk: float | None
    cpk_interval: tuple[float, float] | None
    confidence: float


def capability(values, low: float | None, high: float | None, confidence: float = 0.95) -> Capability:
    """Cp and Cpk of ``values`` against the limits, with confidence intervals (see the module docstring)."""
    x = np.asarray(values, dtype=float)
    x = x[np.isfinite(x)]
    n = len(x)
    with np.errstate(over="ignore", invalid="ignore"):  # values near the float range: no spread to speak of, said below
        mean = float(x.mean()) if n else math.nan
        std = float(x.std(ddof=1)) if n > 1 else math.nan
    if n < MIN_UNITS or not _spread(std, x) or (low is None and high is None):
        return Capability(n, mean, std if math.isfinite(std) else math.nan, low, high, None, None, None, None, confidence)
    alpha = 1.0 - confidence
    cp = cp_interval = None
    if low is not None and high is not None:
        cp = (high - low) / (6.0 * std)
        # (n-1) s^2 / sigma^2 ~ chi2(n-1): chdtri gives the upper-tail quantile
        cp_interval = (cp * math.sqrt(chdtri(n - 1, 1 - alpha / 2) / (n - 1)),
                       cp * math.sqrt(chdtri(n - 1, alpha / 2) / (n - 1)))
    sides = [v for v in ((high - mean) if high is not None else None, (mean - low) if low is not None else None)
             if v is not None]
    cpk = min(sides) / (3.0 * std)
    half = -ndtri(alpha / 2) * math.sqrt(1.0 / (9.0 * n) + cpk**2 / (2.0 * (n - 1)))
    return Capability(n, mean, std, low, high, cp, cp_interval, cpk, (cpk - half, cpk + half), confidence)


def _spread(s: float, x: np.ndarray) -> bool:
    """Whether ``s`` (a standard deviation or mean range of ``x``) is a spread
    at all: finite and above the rounding of the values themselves (equal
    values give 1e-17 of them, never 0, once averaged)."""
    return math.isfinite(s) and s > 1e-10 * float(np.max(np.abs(x)))


@dataclass(frozen=True)
class ControlChart:
    """Individuals and moving-range chart of ``values`` in order. ``sigma``
    the short-term sigma MRbar/d2 from the first ``baseline`` values;
    ``signals``: {rule number: indices of the points completing it}."""

    values: tuple[float, ...]
    centre: float
    sigma: float
    lower: float
    upper: float
    moving_ranges: tuple[float, ...]
    mr_centre: float
    mr_upper: float
    baseline: int
    signals: dict[int, tuple[int, ...]]

    @property
    def signalled(self) -> tuple[int, ...]:
        """Every point some rule flags, in order."""
        return tuple(sorted({i for found in self.signals.values() for i in found}))


def individuals_chart(values, baseline: int | None = None) -> ControlChart | None:
    """The I-MR chart of ``values`` (in time order) with limits from the first
    ``baseline`` of them (default all, or all when there are fewer); None for
    fewer than 3 values, a value that is not finite or a baseline without spread."""
    x = np.asarray(values, dtype=float)
    base = len(x) if baseline is None else min(max(int(baseline), 3), len(x))
    if len(x) < 3:
        return None
    with np.errstate(over="ignore", invalid="ignore"):
        mr = np.abs(np.diff(x))
        mr_bar = float(mr[: base - 1].mean())
    if not np.isfinite(x).all() or not _spread(mr_bar, x):
        return None
    centre, sigma = float(x[:base].mean()), mr_bar / D2
    signals = {rule: found for rule, found in run_rules(x, centre, sigma).items() if found}
    mr_high = D4 * mr_bar
    if (mr > mr_high).any():  # a jump between neighbours: rule 1 of the moving-range chart, shown at the later point
        signals.setdefault(1, ())
        signals[1] = tuple(sorted(set(signals[1]) | {int(i) + 1 for i in np.flatnonzero(mr > mr_high)}))
    return ControlChart(tuple(map(float, x)), centre, sigma, centre - 3 * sigma, centre + 3 * sigma, tuple(map(float, mr)),
                        mr_bar, mr_high, base, signals)


def _windows(flags: np.ndarray, length: int, needed: int) -> list[int]:
    """Indices i where at least ``needed`` of flags[i-length+1 .. i] are true (the point itself among them)."""
    if len(flags) < length:
        return []
    counts = np.convolve(flags.astype(int), np.ones(length, dtype=int), mode="valid")
    ends = np.arange(length - 1, len(flags))
    return [int(i) for i in ends[(counts >= needed) & flags[ends]]]


def _runs(flags: np.ndarray, length: int) -> list[int]:
    """Indices completing a run of ``length`` consecutive true flags."""
    return _windows(flags, length, length)


def run_rules(x: np.ndarray, centre: float, sigma: float) -> dict[int, tuple[int, ...]]:
    """The points completing each of Nelson's eight patterns (module docstring)."""
    z = (np.asarray(x, dtype=float) - centre) / sigma
    step = np.sign(np.diff(z))
    found = {
        1: np.flatnonzero(np.abs(z) > 3).tolist(),
        2: sorted(set(_runs(z > 0, 9)) | set(_runs(z < 0, 9))),
        # six points rising: five rises in a row; the point is the sixth
        3: sorted({i + 1 for i in _runs(step > 0, 5)} | {i + 1 for i in _runs(step < 0, 5)}),
        # fourteen alternating points: thirteen differences, each of the other sign than the one before
        4: [i + 2 for i in _runs(step[1:] * step[:-1] < 0, 12)] if len(step) > 1 else [],
        5: sorted(set(_windows(z > 2, 3, 2)) | set(_windows(z < -2, 3, 2))),
        6: sorted(set(_windows(z > 1, 5, 4)) | set(_windows(z < -1, 5, 4))),
        7: _runs(np.abs(z) < 1, 15),
        8: [i for i in _runs(np.abs(z) > 1, 8) if (z[i - 7:i + 1] > 0).any() and (z[i - 7:i + 1] < 0).any()],
    }
    return {rule: tuple(int(i) for i in found[rule]) for rule in RULES}
