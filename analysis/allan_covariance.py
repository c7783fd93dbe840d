"""Expected overlapping Allan variances and their covariance for a given spectrum.

For a stationary Gaussian rate process of two-sided power spectral density
``S(nu)`` in sample units (``nu`` cycles per sample, ``|nu| <= 1/2``; the
sample variance is the integral of ``S`` over ``nu``), the overlapping
Allan variance at averaging factor ``m`` is the mean square of ``d_m / sqrt 2``,
``d_m`` the difference of two adjacent ``m``-sample means, a filter of gain
``G_m(nu) = 4 sin^4(pi m nu) / (m^2 sin^2(pi nu))``::

    E[avar_m] = int_0^{1/2} G_m S dnu
    cov(avar_m, avar_p) = 1 / max(N_m, N_p) int_0^{1/2} G_m G_p S^2 dnu

``N_m`` the number of second differences averaged. The covariance is the
large-sample result for Gaussian data (Isserlis' theorem and Parseval:
Percival and Walden, *Wavelet Methods for Time Series Analysis*, 2000,
sec. 8.3, for the Haar wavelet variance, which is half the Allan variance);
Vaccaro and Zaki (IEEE Trans. Instrum. Meas. 61, 2012) fit rate-gyro noise
with it. It is what makes the variances at neighbouring taus of one record
correlated, and what their error is in the noise-term fit.

Quadrature: composite Gauss-Legendre over panels of half a period of the
fastest filter while the filters still select (``nu < C/m``); beyond,
``sin^4`` is replaced by its mean (3/8, and for the product of two filters
the mean of ``sin^4(x) sin^4(r x)``, exact for integer ratios ``r``), which
leaves a smooth integrand for log-spaced panels. Pure numpy.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import lru_cache

import numpy as np

C = 16  # filter periods integrated exactly before sin^4 is averaged
_NODES, _WEIGHTS = np.polynomial.legendre.leggauss(8)
_LOG_PANELS = 48

Spectrum = Callable[[np.ndarray], np.ndarray]


def haar_gain(m: float, nu: np.ndarray) -> np.ndarray:
    """``|H_m(nu)|^2`` of the difference of two adjacent m-sample means."""
    s = np.sin(np.pi * m * nu)
    return 4.0 * s**4 / (m * m * np.sin(np.pi * nu) ** 2)


def _envelope(m: float, nu: np.ndarray) -> np.ndarray:
    """``haar_gain`` with ``sin^4(pi m nu)`` taken out (to be replaced by a mean)."""
    return 4.0 / (m * m * np.sin(np.pi * nu) ** 2)


def _linear(a: float, b: float, width: float) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes and weights on [a, b] in panels of about ``width``."""
    if b <= a:
        return np.empty(0), np.empty(0)
    panels = max(1, int(np.ceil((b - a) / width)))
    edges = np.linspace(a, b, panels + 1)
    half = np.diff(edges)[:, None] / 2.0
    mid = (edges[:-1] + edges[1:])[:, None] / 2.0
    return (mid + half * _NODES).ravel(), (half * _WEIGHTS).ravel()


def _logarithmic(a: float, b: float) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes and weights on [a, b], panels equal in log(nu)."""
    if b <= a:
        return np.empty(0), np.empty(0)
    u, w = _linear(np.log(a), np.log(b), (np.log(b) - np.log(a)) / _LOG_PANELS)
    nu = np.exp(u)
    return nu, w * nu


def _mean_product(ratio: float) -> float:
    """Mean of sin^4(x) sin^4(ratio x) over x."""
    if ratio == 1.0:
        return 35.0 / 128.0
    if ratio == 2.0:
        return 7.0 / 64.0
    return 9.0 / 64.0


def expected_avar(m: np.ndarray, spectrum: Spectrum) -> np.ndarray:
    """``E[avar_m]`` for each averaging factor ``m`` (samples) of a process of
    two-sided spectrum ``spectrum(nu)`` (sample units)."""
    out = []
    for mk in np.atleast_1d(m).astype(float):
        edge = min(C / mk, 0.5)
        nu, w = _linear(0.0, edge, 0.5 / mk)
        total = float(np.sum(w * haar_gain(mk, nu) * spectrum(nu)))
        nu, w = _logarithmic(edge, 0.5)
        total += float(np.sum(w * 0.375 * _envelope(mk, nu) * spectrum(nu)))
        out.append(total)
    return np.array(out)


def _pair_rule(m: float, p: float) -> tuple[np.ndarray, np.ndarray]:
    """Nodes and weights, the filters' gains included, of
    ``int_0^{1/2} G_m G_p S^2 dnu = sum(weights * S(nodes)^2)`` for m <= p."""
    near = p <= 8.0 * m
    exact_to = min(C / (m if near else p), 0.5)
    nodes, weights = [], []
    nu, w = _linear(0.0, exact_to, 0.5 / p)
    nodes.append(nu)
    weights.append(w * haar_gain(m, nu) * haar_gain(p, nu))
    if not near:  # the slower filter averaged (3/8), the faster one exact
        nu, w = _linear(exact_to, min(C / m, 0.5), 0.5 / m)
        nodes.append(nu)
        weights.append(w * haar_gain(m, nu) * 0.375 * _envelope(p, nu))
    nu, w = _logarithmic(min(C / m, 0.5), 0.5)
    nodes.append(nu)
    weights.append(w * _mean_product(p / m) * _envelope(m, nu) * _envelope(p, nu))
    return np.concatenate(nodes), np.concatenate(weights)


@lru_cache(maxsize=2)  # ~55 MB each for 93 taus
def _rules(pairs: tuple[tuple[float, float], ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rules of every pair, end to end, and where each pair's starts: the
    same for every channel of a record and every model fitted to it (they do
    not depend on the spectrum), so the spectrum is evaluated once per
    covariance, on all nodes together."""
    rules = [_pair_rule(m, p) for m, p in pairs]
    starts = np.cumsum([0] + [len(nu) for nu, _ in rules[:-1]])
    return np.concatenate([nu for nu, _ in rules]), np.concatenate([w for _, w in rules]), starts


def _pairs(pairs: list[tuple[float, float]], spectrum: Spectrum) -> np.ndarray:
    """``int_0^{1/2} G_m G_p S^2 dnu`` for each pair (m, p), m <= p."""
    nu, w, starts = _rules(tuple(pairs))
    return np.add.reduceat(w * spectrum(nu) ** 2, starts)


def avar_covariance(m: np.ndarray, n_terms: np.ndarray, spectrum: Spectrum) -> np.ndarray:
    """Covariance (k, k) of the overlapping Allan variance estimates at
    averaging factors ``m`` (k,), each the mean of ``n_terms`` (k,) second
    differences, for a Gaussian process of two-sided spectrum ``spectrum``
    (sample units); in the square of the Allan variance's unit."""
    m = np.asarray(m, dtype=float)
    n_terms = np.asarray(n_terms, dtype=float)
    i, j = np.triu_indices(len(m))
    values = _pairs([tuple(sorted((float(m[a]), float(m[b])))) for a, b in zip(i, j)], spectrum)
    out = np.empty((len(m), len(m)))
    out[i, j] = out[j, i] = values / np.maximum(n_terms[i], n_terms[j])
    return out


def avar_variance(m: np.ndarray, n_terms: np.ndarray, spectrum: Spectrum) -> np.ndarray:
    """The diagonal of :func:`avar_covariance` alone (k,)."""
    return _pairs([(float(mk), float(mk)) for mk in m], spectrum) / np.asarray(n_terms, dtype=float)


def model_edf(m: np.ndarray, n_terms: np.ndarray, spectrum: Spectrum) -> np.ndarray:
    """Equivalent degrees of freedom ``2 E[avar]^2 / var(avar)`` of the overlapping
    Allan variance at averaging factors ``m`` for a process of this spectrum:
    for a mixture of noises what a single power-law type only approximates."""
    mean = expected_avar(m, spectrum)
    return 2.0 * mean**2 / avar_variance(m, n_terms, spectrum)
