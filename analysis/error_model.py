"""The IMU error model, defined once (the paper's eq. 1-2, generalised).

For each sensor triad, in the IMU body frame, rows are sensor axes::

    accel_out = K_a @ f + b_a + bi_a(t) + n_a
    gyro_out  = K_g @ w + b_g + G @ f + bi_g(t) + n_g

``f`` is the true specific force (m/s^2), ``w`` the true angular rate relative
to inertial space (rad/s, Earth rate included). ``K = I + S + M``: the
diagonal holds 1 + scale-factor error, the off-diagonal terms the
misalignments (rad). ``G`` is the gyro g-sensitivity in (rad/s)/(m/s^2).
``bi`` is the first-order Gauss-Markov bias instability (stationary sigma,
correlation time) and ``n`` white noise with a one-sided, continuous-time
density. With :class:`ThermalErrors`, ``K`` and ``b`` of each triad are
polynomials of the sensor's internal temperature ``T`` (degC) about a
reference ``T0``: ``K(T) = K + sum_j C_j (T - T0)^j``, ``b(T) = b + sum_j
c_j (T - T0)^j``, j = 1..3 (PX4's thermal calibration uses the same form).
With :class:`ScaleFactorNonlinearity`, each sensor's output departs from a
straight line in its own linear response (asymmetry and nonlinearity, IEEE
Std 952 / 1293). The simulator applies the model forward; compensation applies
the inverse of its linear part (:func:`compensate`).

Noise-density convention
------------------------
A white noise of one-sided power spectral density ``N**2`` sampled at ``fs``
with its band limited to Nyquist has per-sample variance ``N**2 * fs / 2``;
its Allan deviation is ``N / sqrt(2 * tau)`` and its random-walk coefficient
(angle or velocity random walk, ``sigma(t) = ARW * sqrt(t)``) is ``N / sqrt(2)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


def _vec(x) -> np.ndarray:
    a = np.broadcast_to(np.asarray(x, dtype=float), (3,)).copy()
    a.setflags(write=False)
    return a


def _mat(x) -> np.ndarray:
    a = np.array(x, dtype=float).reshape(3, 3)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Stochastic:
    """Random errors of one triad, per axis, SI units.

    ``bias_instability``: stationary 1-sigma of the Gauss-Markov bias;
    ``correlation_time``: its time constant Tc, s; ``noise_density``: one-sided
    white-noise density (rad/s/sqrt(Hz) or m/s^2/sqrt(Hz)); ``quantisation``:
    output resolution (0 for none).
    """

    bias_instability: np.ndarray = field(default_factory=lambda: _vec(0))
    correlation_time: np.ndarray = field(default_factory=lambda: _vec(1))
    noise_density: np.ndarray = field(default_factory=lambda: _vec(0))
    quantisation: np.ndarray = field(default_factory=lambda: _vec(0))

    def __post_init__(self):
        for name in ("bias_instability", "correlation_time", "noise_density", "quantisation"):
            object.__setattr__(self, name, _vec(getattr(self, name)))
        if np.any(self.correlation_time <= 0):
            raise ValueError("correlation_time must be positive")

    def white_sigma(self, rate_hz: float) -> np.ndarray:
        """Per-sample standard deviation of the white noise at ``rate_hz``."""
        return white_noise_sigma(self.noise_density, rate_hz)


def white_noise_sigma(noise_density, rate_hz: float) -> np.ndarray:
    """Per-sample sigma of white noise with one-sided density ``noise_density``
    sampled at ``rate_hz`` (band limited to Nyquist): ``N * sqrt(fs / 2)``."""
    return np.asarray(noise_density, dtype=float) * math.sqrt(rate_hz / 2.0)


def _coefficients(x, shape: tuple[int, ...]) -> np.ndarray:
    a = np.array(x, dtype=float).reshape((-1, *shape))
    if len(a) > 3:
        raise ValueError("thermal polynomials are of order 3 at most")
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class ThermalErrors:
    """How an IMU's deterministic errors move with its internal temperature.

    ``reference`` degC; per triad, ``*_matrix`` (k, 3, 3) the coefficients
    C_j of ``K`` per degC^j (diagonal: scale factor, off-diagonal:
    misalignment, rad) and ``*_bias`` (k, 3) those of ``b`` (m/s^2 or rad/s
    per degC^j), j = 1..k, k at most 3 (fewer rows: a lower order)."""

    reference: float = 25.0
    accel_matrix: np.ndarray = field(default_factory=lambda: _coefficients([], (3, 3)))
    accel_bias: np.ndarray = field(default_factory=lambda: _coefficients([], (3,)))
    gyro_matrix: np.ndarray = field(default_factory=lambda: _coefficients([], (3, 3)))
    gyro_bias: np.ndarray = field(default_factory=lambda: _coefficients([], (3,)))
    # thermal hysteresis of the biases: + these (SI) times the state of :func:`hysteresis_states`
    hysteresis_accel: np.ndarray = field(default_factory=lambda: _vec(0))
    hysteresis_gyro: np.ndarray = field(default_factory=lambda: _vec(0))
    hysteresis_width: float = 10.0  # degC of travel for the state to go 63 % of the way to a new direction

    def __post_init__(self):
        for name in ("accel_matrix", "gyro_matrix"):
            object.__setattr__(self, name, _coefficients(getattr(self, name), (3, 3)))
        for name in ("accel_bias", "gyro_bias"):
            object.__setattr__(self, name, _coefficients(getattr(self, name), (3,)))
        for name in ("hysteresis_accel", "hysteresis_gyro"):
            object.__setattr__(self, name, _vec(getattr(self, name)))
        if not (math.isfinite(self.hysteresis_width) and self.hysteresis_width > 0):
            raise ValueError("hysteresis_width must be positive")

    @property
    def has_hysteresis(self) -> bool:
        return bool(np.any(self.hysteresis_accel) or np.any(self.hysteresis_gyro))

    @staticmethod
    def _poly(coefficients: np.ndarray, dt: np.ndarray) -> np.ndarray:
        """sum_j c_j dt^j over the rows, for each temperature: (N, *shape)."""
        out = np.zeros((len(dt), *coefficients.shape[1:]))
        for j, c in enumerate(coefficients, start=1):
            out += np.multiply.outer(dt ** j, c)
        return out

    def changes(self, temperature: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """At each temperature (N,) degC: (dK_accel (N,3,3), db_accel (N,3), dK_gyro, db_gyro)."""
        dt = np.asarray(temperature, dtype=float) - self.reference
        return (self._poly(self.accel_matrix, dt), self._poly(self.accel_bias, dt),
                self._poly(self.gyro_matrix, dt), self._poly(self.gyro_bias, dt))


def hysteresis_states(temperature: np.ndarray, state: float, previous: float, width: float) -> np.ndarray:
    """The thermal-hysteresis state (-1 to 1) at each temperature (N,) degC, from ``state`` at
    temperature ``previous``: each change ``dT`` moves it toward ``sign(dT)`` by the fraction ``1 -
    exp(-|dT| / width)`` (a bias that lags its temperature's direction: after a long rise it sits
    at +1, after a long fall at -1, and between the two legs at one temperature it differs by up
    to twice its size). Exact for any steps; the temperatures' order is time order."""
    t = np.asarray(temperature, dtype=float)
    change = np.diff(np.concatenate([[previous], t]))
    keep, toward = np.exp(-np.abs(change) / width), np.sign(change)
    out = np.empty(len(t))
    # s_k = keep_k s_(k-1) + (1 - keep_k) toward_k, solved in stretches short enough for exp(-sum log keep)
    travel = np.cumsum(np.abs(change)) / width
    edges = np.searchsorted(travel, np.arange(30.0, travel[-1] + 30.0, 30.0)) if len(t) else []
    lo = 0
    for hi in [*edges, len(t)]:
        if hi <= lo:
            continue
        log_keep = np.cumsum(np.log(keep[lo:hi]))
        out[lo:hi] = np.exp(log_keep) * (state + np.cumsum((1 - keep[lo:hi]) * toward[lo:hi] * np.exp(-log_keep)))
        state, lo = float(out[hi - 1]), hi
    return out


@dataclass(frozen=True, eq=False)
class ScaleFactorNonlinearity:
    """How one triad's outputs depart from a straight line in their input.

    Sensor axis i turns its linear response ``s = (K x)_i`` (``x`` the rate or
    specific force, SI) into ``s + asymmetry_i / 2 |s| + quadratic_i s^2 / F +
    cubic_i s^3 / F^2`` with ``F = full_scale`` (SI): its scale factor is
    ``(1 +- asymmetry_i / 2) K_ii`` for positive and negative inputs (IEEE Std
    952-1997 and 1293-2018 define asymmetry as their difference over their mean),
    and ``quadratic_i`` and ``cubic_i`` are the output's relative departures
    at full scale. All dimensionless, per axis."""

    full_scale: float
    asymmetry: np.ndarray = field(default_factory=lambda: _vec(0))
    quadratic: np.ndarray = field(default_factory=lambda: _vec(0))
    cubic: np.ndarray = field(default_factory=lambda: _vec(0))

    def __post_init__(self):
        if not (math.isfinite(self.full_scale) and self.full_scale > 0):
            raise ValueError("full_scale must be positive")
        for name in ("asymmetry", "quadratic", "cubic"):
            object.__setattr__(self, name, _vec(getattr(self, name)))

    def apply(self, linear: np.ndarray) -> np.ndarray:
        """The outputs (N, 3) of linear responses ``linear`` (N, 3)."""
        x = linear / self.full_scale
        return linear + self.full_scale * (0.5 * self.asymmetry * np.abs(x) + self.quadratic * x**2 + self.cubic * x**3)


@dataclass(frozen=True, eq=False)
class ImuErrorModel:
    """Deterministic and stochastic errors of one IMU (body frame, SI)."""

    accel_matrix: np.ndarray = field(default_factory=lambda: _mat(np.eye(3)))
    accel_bias: np.ndarray = field(default_factory=lambda: _vec(0))
    gyro_matrix: np.ndarray = field(default_factory=lambda: _mat(np.eye(3)))
    gyro_bias: np.ndarray = field(default_factory=lambda: _vec(0))
    g_sensitivity: np.ndarray = field(default_factory=lambda: _mat(np.zeros((3, 3))))
    accel_stochastic: Stochastic = field(default_factory=Stochastic)
    gyro_stochastic: Stochastic = field(default_factory=Stochastic)
    thermal: ThermalErrors | None = None
    accel_nonlinearity: ScaleFactorNonlinearity | None = None
    gyro_nonlinearity: ScaleFactorNonlinearity | None = None

    def __post_init__(self):
        for name in ("accel_matrix", "gyro_matrix", "g_sensitivity"):
            object.__setattr__(self, name, _mat(getattr(self, name)))
        for name in ("accel_bias", "gyro_bias"):
            object.__setattr__(self, name, _vec(getattr(self, name)))

    def deterministic_outputs(self, omega: np.ndarray, specific_force: np.ndarray,
                              temperature: np.ndarray | None = None,
                              hysteresis: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Forward model without random terms.

        ``omega`` (N, 3) true angular rate, rad/s; ``specific_force`` (N, 3),
        m/s^2; both body frame; ``temperature`` (N,) the sensor's, degC (used
        with :attr:`thermal`); ``hysteresis`` (N,) its thermal-hysteresis state
        (:func:`hysteresis_states`; None: 0). Returns ``(gyro, accel)`` outputs, (N, 3) each.
        """
        gyro, accel = omega @ self.gyro_matrix.T, specific_force @ self.accel_matrix.T
        bias_g, bias_a = self.gyro_bias, self.accel_bias
        if self.thermal is not None and temperature is not None:
            dka, dba, dkg, dbg = self.thermal.changes(temperature)
            accel = accel + np.einsum("nij,nj->ni", dka, specific_force)
            gyro = gyro + np.einsum("nij,nj->ni", dkg, omega)
            bias_a, bias_g = bias_a + dba, bias_g + dbg
            if hysteresis is not None and self.thermal.has_hysteresis:
                bias_a = bias_a + np.multiply.outer(hysteresis, self.thermal.hysteresis_accel)
                bias_g = bias_g + np.multiply.outer(hysteresis, self.thermal.hysteresis_gyro)
        if self.accel_nonlinearity is not None:
            accel = self.accel_nonlinearity.apply(accel)
        if self.gyro_nonlinearity is not None:
            gyro = self.gyro_nonlinearity.apply(gyro)
        return gyro + specific_force @ self.g_sensitivity.T + bias_g, accel + bias_a


def compensate(model: ImuErrorModel, gyro: np.ndarray, accel: np.ndarray,
               temperature: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Invert the deterministic model: estimated true ``(omega, specific_force)``
    from raw outputs (N, 3) each, body frame, SI. Usable on blocks and on
    single samples (shape (3,)) alike. With :attr:`ImuErrorModel.thermal` and
    ``temperature`` (N,) the sensor's, degC, K and b are evaluated at each
    sample's temperature."""
    if model.thermal is not None and temperature is not None:
        dka, dba, dkg, dbg = model.thermal.changes(np.atleast_1d(temperature))
        accel, gyro = np.atleast_2d(accel), np.atleast_2d(gyro)
        specific_force = np.linalg.solve(model.accel_matrix + dka, (accel - model.accel_bias - dba)[..., None])[..., 0]
        rhs = gyro - model.gyro_bias - dbg - specific_force @ model.g_sensitivity.T
        return np.linalg.solve(model.gyro_matrix + dkg, rhs[..., None])[..., 0], specific_force
    specific_force = np.linalg.solve(model.accel_matrix, (np.asarray(accel) - model.accel_bias).T).T
    omega = np.linalg.solve(
        model.gyro_matrix, (np.asarray(gyro) - model.gyro_bias - specific_force @ model.g_sensitivity.T).T
    ).T
    return omega, specific_force
