"""Noise terms from an Allan variance: IEEE Std 952 power laws and a Gauss-Markov bias.

Model of the Allan variance of rate data (IEEE Std 952-1997, Annex C, plus
a first-order Gauss-Markov process)::

    AVAR(tau) = 3 Q^2 / tau^2          quantisation
              + N^2 / tau              angle / velocity random walk (white rate noise)
              + (2 ln 2 / pi) B^2      bias instability (flicker)
              + K^2 tau / 3            rate random walk
              + R^2 tau^2 / 2          rate ramp
              + 2 s^2 T / tau [1 - T/(2 tau) (3 - 4 exp(-tau/T) + exp(-2 tau/T))]   Gauss-Markov (s, T)

fitted by weighted least squares on the Allan variance with weights
``edf / (2 AVAR^2)`` (the variance of an Allan variance estimate with ``edf``
degrees of freedom), iterated once with the model's AVAR, the coefficients
kept non-negative (terms the data do not support come out zero) and T found
by a one-dimensional search. 1-sigma from the weighted least-squares
covariance (optimistic: neighbouring overlapping-AVAR points are correlated).

Two quantities are often confused and are reported separately:
``gm_sigma`` is the Gauss-Markov process's stationary standard deviation (the
paper's "bias instability (1 sigma)"), ``allan_floor_over_0664`` the minimum
of the Allan deviation divided by 0.664, which is the flicker bias-instability
coefficient B only when flicker noise makes the floor. ``noise_density`` is
the one-sided white-noise density, ``sqrt(2) N`` (see analysis.error_model).
Units SI: rate units rad/s or m/s^2, N in rate/sqrt(Hz) = rate*sqrt(s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar, nnls

from analysis.allan import AllanDeviation

TERMS = ("quantization", "random_walk", "bias_instability", "rate_random_walk", "rate_ramp", "gauss_markov")
_FLICKER = 2.0 * math.log(2.0) / math.pi


def gm_avar_shape(tau: np.ndarray, t: float) -> np.ndarray:
    """Allan variance of a unit-variance first-order Gauss-Markov process."""
    x = tau / t
    return 2.0 / x * (1.0 - (3.0 - 4.0 * np.exp(-x) + np.exp(-2.0 * x)) / (2.0 * x))


def _basis(tau: np.ndarray, t_gm: float | None, terms: tuple[str, ...]) -> np.ndarray:
    columns = {
        "quantization": 3.0 / tau**2,
        "random_walk": 1.0 / tau,
        "bias_instability": np.full_like(tau, _FLICKER),
        "rate_random_walk": tau / 3.0,
        "rate_ramp": tau**2 / 2.0,
    }
    cols = [columns[name] for name in terms if name != "gauss_markov"]
    if "gauss_markov" in terms:
        cols.append(gm_avar_shape(tau, t_gm))
    return np.column_stack(cols)


@dataclass(frozen=True)
class NoiseTerms:
    """Fitted noise terms of one channel, SI, each with its 1-sigma (``*_sigma``);
    a term absent from the fit, or fitted to zero, is 0 with sigma 0."""

    quantization: float
    random_walk: float
    bias_instability: float
    rate_random_walk: float
    rate_ramp: float
    gm_sigma: float
    gm_tau: float
    quantization_sigma: float
    random_walk_sigma: float
    bias_instability_sigma: float
    rate_random_walk_sigma: float
    rate_ramp_sigma: float
    gm_sigma_sigma: float
    gm_tau_sigma: float
    allan_minimum: float
    allan_minimum_tau: float
    chi2_per_point: float

    @property
    def noise_density(self) -> float:
        """One-sided white-noise density: sqrt(2) N."""
        return math.sqrt(2.0) * self.random_walk

    @property
    def allan_floor_over_0664(self) -> float:
        """min(ADEV) / 0.664: the flicker coefficient B if flicker sets the floor."""
        return self.allan_minimum / 0.664


def _weighted_fit(tau, avar, weights, t_gm, terms):
    a = _basis(tau, t_gm, terms)
    sw = np.sqrt(weights)
    coef, _ = nnls(a * sw[:, None], avar * sw)
    resid = (a @ coef - avar) * sw
    return coef, float(resid @ resid), a


def fit_noise_terms(adev: AllanDeviation, channel: int | None = None, terms: tuple[str, ...] = TERMS) -> NoiseTerms:
    """Fit the noise terms to one channel's Allan deviation (``channel`` for a
    multi-channel result)."""
    pick = (lambda v: v) if channel is None else (lambda v: v[:, channel])
    tau = np.asarray(adev.taus_s, dtype=float)
    dev, edf = np.asarray(pick(adev.adev), dtype=float), np.asarray(pick(adev.edf), dtype=float)
    keep = np.isfinite(dev) & (dev > 0) & (edf > 0)
    tau, avar, edf = tau[keep], dev[keep] ** 2, edf[keep]
    gm = "gauss_markov" in terms
    weights = edf / (2.0 * avar**2)
    t_gm = None
    for _ in range(2):  # weights from the measured AVAR, then from the model's
        if gm:
            log_t = np.log(np.clip(tau, tau[0], tau[-1]))

            def cost(lt, w=weights):
                return _weighted_fit(tau, avar, w, math.exp(lt), terms)[1]

            grid = np.linspace(log_t[0] - 1.0, log_t[-1], 40)
            best = grid[int(np.argmin([cost(g) for g in grid]))]
            t_gm = math.exp(minimize_scalar(cost, bounds=(best - 0.3, best + 0.3), method="bounded").x)
        coef, rss, a = _weighted_fit(tau, avar, weights, t_gm, terms)
        weights = edf / (2.0 * np.maximum(a @ coef, 1e-300) ** 2)
    coef, rss, a = _weighted_fit(tau, avar, weights, t_gm, terms)
    values = dict(zip([t for t in terms if t != "gauss_markov"] + (["gauss_markov"] if gm else []), coef))
    sig = _sigmas(tau, avar, weights, coef, t_gm, terms)
    out = {name: math.sqrt(values.get(name, 0.0)) for name in TERMS if name != "gauss_markov"}
    # d sqrt(c) = dc / (2 sqrt(c))
    out_sigma = {f"{name}_sigma": (sig.get(name, 0.0) / (2 * out[name]) if out[name] > 0 else 0.0)
                 for name in out}
    gm_c = values.get("gauss_markov", 0.0)
    i_min = int(np.argmin(dev[keep]))
    return NoiseTerms(
        **out, gm_sigma=math.sqrt(gm_c), gm_tau=t_gm if gm and gm_c > 0 else 0.0, **out_sigma,
        gm_sigma_sigma=sig.get("gauss_markov", 0.0) / (2 * math.sqrt(gm_c)) if gm_c > 0 else 0.0,
        gm_tau_sigma=sig.get("gm_tau", 0.0) if gm_c > 0 else 0.0,
        allan_minimum=float(dev[keep][i_min]), allan_minimum_tau=float(tau[i_min]), chi2_per_point=rss / len(tau),
    )


def _sigmas(tau, avar, weights, coef, t_gm, terms) -> dict[str, float]:
    """1-sigma of the non-zero coefficients (and of T) from the weighted
    least-squares Jacobian at the solution."""
    names = [t for t in terms if t != "gauss_markov"] + (["gauss_markov"] if "gauss_markov" in terms else [])
    a = _basis(tau, t_gm, terms)
    active = [i for i, c in enumerate(coef) if c > 0]
    cols = [a[:, i] for i in active]
    labels = [names[i] for i in active]
    if "gauss_markov" in labels:
        c_gm = coef[names.index("gauss_markov")]
        h = 1e-4 * t_gm
        cols.append(c_gm * (gm_avar_shape(tau, t_gm + h) - gm_avar_shape(tau, t_gm - h)) / (2 * h))
        labels.append("gm_tau")
    if not cols:
        return {}
    j = np.column_stack(cols) * np.sqrt(weights)[:, None]
    scale = np.linalg.norm(j, axis=0)  # the columns differ by many orders of magnitude
    cov = np.linalg.pinv((j / scale).T @ (j / scale)) / np.outer(scale, scale)
    return {name: float(np.sqrt(max(cov[k, k], 0.0))) for k, name in enumerate(labels)}


def correlation_time_acf(rate: np.ndarray, rate_hz: float, average_s: float = 0.1, max_lag_s: float | None = None) -> float:
    """Second estimate of a Gauss-Markov correlation time: average the rate
    in blocks of ``average_s`` (to tame the white noise), take the
    autocorrelation and find the lag where it falls to 1/e (linear
    interpolation); the white noise only lowers lag 0, which is skipped by
    normalising with the lag-1 value extrapolated back."""
    y = np.asarray(rate, dtype=float)
    m = max(1, int(round(average_s * rate_hz)))
    z = y[: len(y) // m * m].reshape(-1, m).mean(axis=1)
    z = z - z.mean()
    n = len(z)
    spectrum = np.fft.rfft(z, 2 * n)
    acf = np.fft.irfft(spectrum * np.conj(spectrum))[:n] / np.arange(n, 0, -1)
    max_lag = n // 4 if max_lag_s is None else min(n - 1, int(max_lag_s / (m / rate_hz)))
    acf = acf[: max_lag + 1]
    # lag 0 holds the white variance too: scale by an exponential through lags 1 and 2
    if acf[1] <= 0 or acf[2] <= 0:
        return float("nan")
    r0 = acf[1] ** 2 / acf[2]
    below = np.nonzero(acf[1:] / r0 <= math.exp(-1.0))[0]
    if not len(below):
        return float("nan")
    k = below[0] + 1
    r_prev, r_next = acf[k - 1] / r0, acf[k] / r0
    if k == 1:
        r_prev = 1.0
    frac = (r_prev - math.exp(-1.0)) / (r_prev - r_next) if r_prev != r_next else 0.0
    return (k - 1 + frac) * m / rate_hz
