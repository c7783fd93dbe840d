"""Tracking Gauss-Markov bias instability with the paper's Kalman filter.

The paper (sec. V, its second eq. 9) tracks the six sensors' bias
instabilities with a 6-state Kalman filter: ``x_k = F x_(k-1) + w_k``,
``z_k = H x_k + v_k`` with

- ``F = diag(exp(-dt / Tc))`` from the correlation times (eq. 3);
- ``Q = diag(sigma^2 (1 - exp(-2 dt / Tc)))``, the driving noise of eq. 5;
- ``H = I``: the measurements are the deterministically compensated outputs
  minus the reference inputs, which leave the bias (plus noise);
- ``R = diag(N^2 fs / 2)``: the white noise of one-sided density N sampled at
  fs (the convention of :mod:`analysis.error_model`);
- ``P0 = diag((3 sigma)^2)``, ``x0 = 0``; predict, then update, every sample.

Every matrix is diagonal, so the filter is one scalar filter per channel, and
its gain does not depend on the data: the Riccati recursion converges to a
steady-state gain. :func:`track` computes the exact gain sequence while it
still changes (a scalar recursion per distinct parameter set), solves the
time-varying state recursion over that stretch in closed form, then runs the
remaining samples, where the filter is linear and time-invariant to machine
precision, through :class:`analysis.recursion.FirstOrder` (what
``scipy.signal.lfilter`` gives, without its 0.4 s import). It agrees with
``filterpy.kalman.KalmanFilter`` run the same way (tested to 1e-9).
:class:`Tracker` is the same filter for one sample at a time (real-time use).
Units: whatever the inputs are in, consistently (SI in the bench).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from analysis.error_model import white_noise_sigma
from analysis.recursion import FirstOrder

GAIN_CONVERGED = 1e-15  # relative change of the gain below which the filter is taken as stationary
CONVERGED_WITHIN = 0.05  # posterior deviation within 5 % of steady state counts as converged


@dataclass(frozen=True, eq=False)
class FilterModel:
    """Per-channel scalar filter coefficients (arrays of shape (channels,))."""

    phi: np.ndarray  # state transition exp(-dt/Tc)
    q: np.ndarray  # process noise variance per step
    r: np.ndarray  # measurement noise variance
    p0: np.ndarray  # initial variance (3 sigma)^2

    @staticmethod
    def from_parameters(rate_hz: float, sigma, tau_s, noise_density) -> "FilterModel":
        sigma = np.atleast_1d(np.asarray(sigma, dtype=float))
        tau = np.atleast_1d(np.asarray(tau_s, dtype=float))
        if np.any(tau <= 0) or np.any(sigma <= 0):
            raise ValueError("sigma and tau_s must be positive")
        phi = np.exp(-1.0 / (rate_hz * tau))
        r = white_noise_sigma(np.atleast_1d(noise_density), rate_hz) ** 2
        if np.any(r <= 0):
            raise ValueError("noise_density must be positive")
        shape = np.broadcast_shapes(sigma.shape, tau.shape, r.shape)
        return FilterModel(*(np.broadcast_to(a, shape).astype(float) for a in (phi, sigma**2 * (1 - phi**2), r, (3 * sigma) ** 2)))


@dataclass(frozen=True, eq=False)
class TrackResult:
    """``estimate`` and ``variance`` (samples, channels): the posterior bias
    estimate and its variance after each sample; ``steady_variance``
    (channels,) the stationary posterior variance; ``transient`` the number of
    samples run as a time-varying filter; ``convergence_s`` (channels,) the
    convergence time, s: from then on the posterior deviation (the filter's
    own error estimate, honest for a consistent filter) stays within 5 % of
    its steady-state value."""

    estimate: np.ndarray
    variance: np.ndarray
    steady_variance: np.ndarray
    transient: int
    convergence_s: np.ndarray


def _scalar_gains(phi: float, q: float, r: float, p0: float, n: int) -> tuple[list[float], list[float]]:
    """Gains and posterior variances of one scalar filter until the gain stops
    changing (or n samples). Plain floats: this loop is the filter's only
    per-sample Python work."""
    gains, variances = [], []
    p, previous = p0, -1.0
    for _ in range(n):
        prior = phi * phi * p + q
        gain = prior / (prior + r)
        p = (1.0 - gain) * prior
        gains.append(gain)
        variances.append(p)
        if abs(gain - previous) <= GAIN_CONVERGED * gain:
            break
        previous = gain
    return gains, variances


def _gains(model: FilterModel, n: int) -> tuple[np.ndarray, np.ndarray, int]:
    """Per-sample gains and posterior variances (k, channels) while they still
    change; row k-1 is stationary for every channel. Channels with the same
    parameters share one computation; a channel that settles sooner is held at
    its steady values, which differ from its exact ones by < 1e-15 relative."""
    cache: dict[tuple, tuple[list[float], list[float]]] = {}
    columns = []
    for params in zip(model.phi, model.q, model.r, model.p0):
        key = tuple(float(v) for v in params)
        if key not in cache:
            cache[key] = _scalar_gains(*key, n)
        columns.append(cache[key])
    k = max(len(g) for g, _ in columns)
    gains = np.array([g + g[-1:] * (k - len(g)) for g, _ in columns]).T
    variances = np.array([v + v[-1:] * (k - len(v)) for _, v in columns]).T
    return gains, variances, k


def _transient_states(a: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Solve x_i = a_i x_(i-1) + u_i from x_(-1) = 0, (k, channels), without a
    per-sample loop: x_i = A_i sum_(j<=i) u_j / A_j with A the running product
    of a, in blocks short enough that A stays far from under- or overflow."""
    log_a = np.log(a)
    worst = np.cumsum(log_a.min(axis=1))
    out = np.empty_like(u)
    x = np.zeros(u.shape[1])
    start, k = 0, len(a)
    while start < k:
        base = worst[start - 1] if start else 0.0
        stop = min(max(int(np.searchsorted(-worst, -(base - 600.0), side="right")), start + 1), k)
        product = np.exp(np.cumsum(log_a[start:stop], axis=0))
        out[start:stop] = product * (x + np.cumsum(u[start:stop] / product, axis=0))
        x = out[stop - 1]
        start = stop
    return out


def track(z, rate_hz: float, sigma, tau_s, noise_density) -> TrackResult:
    """Run the paper's Gauss-Markov Kalman filter over measurements ``z``
    (samples, channels), parameters one per channel (or one for all)."""
    z = np.asarray(z, dtype=float)
    single = z.ndim == 1
    z2 = z.reshape(len(z), -1)
    n, c = z2.shape
    model = FilterModel.from_parameters(rate_hz, sigma, tau_s, noise_density)
    model = FilterModel(*(np.broadcast_to(a, (c,)).copy() for a in (model.phi, model.q, model.r, model.p0)))
    gains, variances, k = _gains(model, n)
    estimate = np.empty((n, c))
    # time-varying part, exactly as the filter runs: x_i = phi (1 - K_i) x_(i-1) + K_i z_i
    estimate[:k] = _transient_states(model.phi * (1.0 - gains), gains * z2[:k])
    x = estimate[k - 1]
    variance = np.empty((n, c))
    variance[:k] = variances
    if k < n:
        steady_gain = gains[-1]
        a = model.phi * (1.0 - steady_gain)
        steady = estimate[k:].T  # filled in place: no copy of a long record
        np.multiply(steady_gain[:, None], z2[k:].T, out=steady)
        FirstOrder(a)(steady, x, out=steady)
        variance[k:] = variances[-1]
    convergence = _convergence(variances) / rate_hz
    if single:
        estimate, variance = estimate[:, 0], variance[:, 0]
    return TrackResult(estimate, variance, variances[-1], k, convergence)


def _convergence(variances: np.ndarray, tolerance: float = CONVERGED_WITHIN) -> np.ndarray:
    """Samples until the posterior deviation stays within ``tolerance`` of its steady value."""
    ratio = np.sqrt(variances / variances[-1]) - 1.0
    outside = np.abs(ratio) > tolerance
    return np.array([np.nonzero(col)[0][-1] + 1 if col.any() else 0 for col in outside.T], dtype=float)


class Tracker:
    """The same filter, one sample at a time: ``update(z)`` with ``z`` of
    shape (channels,) returns the posterior (estimate, variance)."""

    def __init__(self, rate_hz: float, sigma, tau_s, noise_density):
        self.model = FilterModel.from_parameters(rate_hz, sigma, tau_s, noise_density)
        self.x = np.zeros_like(self.model.phi)
        self.p = self.model.p0.copy()

    def update(self, z) -> tuple[np.ndarray, np.ndarray]:
        m = self.model
        x_prior = m.phi * self.x
        p_prior = m.phi * m.phi * self.p + m.q
        gain = p_prior / (p_prior + m.r)
        self.x = x_prior + gain * (np.asarray(z, dtype=float) - x_prior)
        self.p = (1.0 - gain) * p_prior
        return self.x.copy(), self.p.copy()
