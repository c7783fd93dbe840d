"""Calibration over temperature: K and b of each triad as polynomials of the DUT's temperature.

The model is :mod:`analysis.error_model`'s (:class:`~analysis.error_model.ThermalErrors`),
per triad, rows sensor axes, SI, body frame, ``T`` the DUT's internal temperature (degC)::

    accel = K_a(T) f + b_a(T)
    gyro  = K_g(T) w + b_g(T) + G f
    K(T) = K_0 + sum_j C_j (T - T0)^j,  b(T) = b_0 + sum_j c_j (T - T0)^j,  j = 1..k

``G`` does not depend on temperature. The model is linear in its
coefficients, so it is fitted in one piece to every step mean, each at its
own mean DUT temperature (:attr:`analysis.deterministic.StepMeans.temperature`):
the design of :mod:`analysis.calibration` with each K and b column repeated
times ``(T - T0)^j``, solved by the same AR(1) generalised least squares
(:func:`analysis.least_squares.fit_ar1`, so that the sigmas allow for a bias
that drifts from step to step) and screened by the same identifiability rules
(a coefficient the temperatures cannot determine is not estimated, with its
reason). Why one fit rather than a calibration per plateau fitted across
temperature: for plateaus at constant temperature the two are the same
estimator (the plateau's calibration is a sufficient statistic of its step
means in a linear Gaussian model, so weighting the plateaus by their
covariances gives the joint GLS back), but only the joint fit uses each
step's own temperature where it drifts inside a plateau, and only it can fit
a continuous ramp, where no two steps share a temperature;
``tests/benchmarks/thermal_mc.py`` compares both on the same simulated units.

The order k of each triad is the data's unless given: from the highest the
temperatures allow (:data:`MAX_ORDER`, and one less than the number of
distinct temperatures), the top order is dropped while its coefficients,
together, are not significant (Wald chi-square over the triad's rows at
:data:`ORDER_ALPHA`); the tests are kept in :attr:`ThermalTriad.order_tests`.

Temperatures are centred on ``T0`` and scaled by their largest distance from
it inside the fit (for conditioning); coefficients and covariances are
returned per degC^j.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.special import chdtri

from analysis.calibration import (NUISANCE, NotEstimated, Term, TriadCalibration, accel_rows, gyro_rows, parameter_names,
                                  session_array, solve_rows)
from analysis.deterministic import STATIC, Calibration, NotEnoughData, Residuals, StepMeans, compensated_residuals, static_steps
from analysis.error_model import ImuErrorModel, ThermalErrors, compensate
from analysis.identifiability import DesignColumn

MAX_ORDER = 3
ORDER_ALPHA = 0.01  # a higher order is kept only when its coefficients are this unlikely to be all zero
DISTINCT_DEGC = 1.0  # degC: temperatures in one bin this wide count as one for the order the steps allow
_THERMAL_FIELDS = ("matrix", "bias")


@dataclass(frozen=True, eq=False)
class ThermalTriad:
    """One triad's coefficients over temperature, SI per degC^j.

    ``matrix`` (k+1, 3, 3): ``[0]`` is K at the reference temperature,
    ``[j]`` C_j; ``bias`` (k+1, 3) likewise; sigmas the same shapes (NaN: not
    estimated, see ``not_estimated``); ``g_sensitivity`` (3, 3) G for the gyro
    (None for the accelerometer). ``parameters[i]`` and ``covariances[i]``: the
    names and covariance of row i's estimated coefficients (a name ending
    ``.temp{j}`` is the coefficient of (T - T0)^j). ``order_tests``: per
    order tried above the one kept, downwards, ``(order, statistic, threshold,
    degrees of freedom)``; the order is dropped when statistic < threshold."""

    order: int
    matrix: np.ndarray
    bias: np.ndarray
    matrix_sigma: np.ndarray
    bias_sigma: np.ndarray
    g_sensitivity: np.ndarray | None
    g_sensitivity_sigma: np.ndarray | None
    parameters: tuple[tuple[str, ...], ...]
    covariances: tuple[np.ndarray, ...]
    residual_sigma: np.ndarray
    tau: float
    n_equations: int
    not_estimated: tuple[NotEstimated, ...]
    order_tests: tuple[tuple[int, float, float, int], ...] = ()
    top_order_test: tuple[float, int] = (0.0, 0)  # Wald chi-square of the order-k coefficients against zero, its dof
    bias_offset: np.ndarray | None = None
    bias_offset_sigma: np.ndarray | None = None

    def at(self, dt) -> tuple[np.ndarray, np.ndarray]:
        """(K (N, 3, 3), b (N, 3)) at temperatures ``dt`` (N,) degC from the reference."""
        dt = np.atleast_1d(np.asarray(dt, dtype=float))
        powers = dt[:, None] ** np.arange(self.order + 1)
        return np.einsum("nj,jab->nab", powers, self.matrix), powers @ self.bias


@dataclass(frozen=True, eq=False)
class ThermalCalibration:
    """A calibration of one IMU over temperature: ``reference`` T0 and the
    ``range`` (lowest, highest) of the steps' DUT temperatures, degC; outside
    that range the polynomials are extrapolations and are not to be used."""

    accelerometer: ThermalTriad
    gyroscope: ThermalTriad
    reference: float
    range: tuple[float, float]
    n_static: int
    n_dynamic: int

    @property
    def not_estimated(self) -> tuple[NotEstimated, ...]:
        return self.accelerometer.not_estimated + self.gyroscope.not_estimated

    def model_at(self, temperature: float) -> ImuErrorModel:
        """The deterministic error model at one temperature, degC."""
        ka, ba = self.accelerometer.at(temperature - self.reference)
        kg, bg = self.gyroscope.at(temperature - self.reference)
        g = self.gyroscope.g_sensitivity
        return ImuErrorModel(accel_matrix=ka[0], accel_bias=ba[0], gyro_matrix=kg[0], gyro_bias=bg[0],
                             g_sensitivity=np.zeros((3, 3)) if g is None else g)

    def error_model(self) -> ImuErrorModel:
        """The whole estimated model: K and b at the reference with :class:`ThermalErrors`
        holding the higher coefficients (what the simulator takes as truth)."""
        base = self.model_at(self.reference)
        return replace(base, thermal=ThermalErrors(
            self.reference, self.accelerometer.matrix[1:], self.accelerometer.bias[1:],
            self.gyroscope.matrix[1:], self.gyroscope.bias[1:]))

    def compensate(self, gyro: np.ndarray, accel: np.ndarray, temperature: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Estimated true ``(omega, specific_force)`` (N, 3) from raw outputs (N, 3)
        each at its own temperature (N,), degC: the model evaluated per sample and inverted."""
        return compensate(self.error_model(), gyro, accel, temperature)

    def at_reference(self) -> Calibration:
        """The calibration at the reference temperature, as :func:`analysis.deterministic.calibrate`
        gives one (its coefficients of (T - T0)^0), for what reports and limits read of a calibration."""
        def base(t: ThermalTriad) -> TriadCalibration:
            return TriadCalibration(
                matrix=t.matrix[0], bias=t.bias[0], matrix_sigma=t.matrix_sigma[0], bias_sigma=t.bias_sigma[0],
                g_sensitivity=t.g_sensitivity, g_sensitivity_sigma=t.g_sensitivity_sigma, residual_sigma=t.residual_sigma,
                tau=t.tau, n_equations=t.n_equations, not_estimated=tuple(
                    n if n.field not in _THERMAL_FIELDS else replace(n, index=n.index[1:])
                    for n in t.not_estimated if n.field not in _THERMAL_FIELDS or n.index[0] == 0),
                bias_offset=t.bias_offset, bias_offset_sigma=t.bias_offset_sigma)

        return Calibration(base(self.accelerometer), base(self.gyroscope), self.n_static, self.n_dynamic)


def _expand(rows: list[list[Term]], u: np.ndarray, order: int) -> list[list[Term]]:
    """Each K and b term of each row repeated for the powers 1..order of the scaled
    temperature ``u``; the others (G, session offsets) as they are."""
    reason = "the steps' DUT temperatures do not vary enough to determine it"
    out = []
    for row in rows:
        terms = []
        for t in row:
            if t.field not in _THERMAL_FIELDS:
                terms.append(t)
                continue
            terms.append(Term(t.field, (0, *t.index), t.column, t.name, t.assumed))
            for j in range(1, order + 1):
                label = f"{t.column.label} (T - T0)^{j} coefficient"
                column = DesignColumn(t.column.values * u ** j, t.column.minimum, label, reason, reason)
                terms.append(Term(t.field, (j, *t.index), column, f"{t.name}.temp{j}", 0.0))
        out.append(terms)
    return out


def _power(t: Term) -> int:
    return t.index[0] if t.field in _THERMAL_FIELDS else 0


def _triad(sensor: str, rows, targets, time, u, scale: float, order: int, n_offsets: int) -> ThermalTriad:
    kept, dropped, fit_rows, fit = solve_rows(sensor, _expand(rows, u, order), targets, time)
    values = {"matrix": np.zeros((order + 1, 3, 3)), "bias": np.zeros((order + 1, 3)),
              "g_sensitivity": np.zeros((3, 3)), NUISANCE: np.zeros((n_offsets, 3))}
    values["matrix"][0] = np.eye(3)
    sigmas = {k: np.full(v.shape, np.nan) for k, v in values.items()}
    covariances, residual_sigma, statistic, dof = [], np.full(3, np.nan), 0.0, 0
    for i, r in zip(fit_rows, fit.rows):
        per_degc = np.array([scale ** -_power(t) for t in kept[i]])
        covariances.append(r.covariance * np.outer(per_degc, per_degc))
        for t, beta, std, s in zip(kept[i], r.beta, r.std, per_degc):
            values[t.field][t.index], sigmas[t.field][t.index] = beta * s, std * s
        residual_sigma[i] = r.sigma
        top = [k for k, t in enumerate(kept[i]) if order and _power(t) == order]
        if top:  # Wald chi-square of the row's highest-order coefficients against zero (scaled units: same value)
            statistic += float(r.beta[top] @ np.linalg.solve(r.covariance[np.ix_(top, top)], r.beta[top]))
            dof += len(top)
    return ThermalTriad(
        order=order, matrix=values["matrix"], bias=values["bias"], matrix_sigma=sigmas["matrix"], bias_sigma=sigmas["bias"],
        g_sensitivity=values["g_sensitivity"] if sensor == "gyro" else None,
        g_sensitivity_sigma=sigmas["g_sensitivity"] if sensor == "gyro" else None,
        parameters=tuple(tuple(t.name for t in kept[i]) for i in fit_rows), covariances=tuple(covariances),
        residual_sigma=residual_sigma, tau=fit.tau, n_equations=fit.n, not_estimated=tuple(dropped),
        bias_offset=values[NUISANCE] if n_offsets else None, bias_offset_sigma=sigmas[NUISANCE] if n_offsets else None,
        top_order_test=(statistic, dof))


def _padded(triad: ThermalTriad, order: int, why: str) -> ThermalTriad:
    """``triad`` with the coefficients of its order + 1 .. ``order`` added as not estimated (0, sigma NaN)."""
    extra = order - triad.order
    if extra <= 0:
        return triad
    sensor = "accel" if triad.g_sensitivity is None else "gyro"
    dropped = [NotEstimated(f"{n}.temp{j}", f"{label} (T - T0)^{j} coefficient", field, (j, *index), 0.0, why)
               for j in range(triad.order + 1, order + 1) for n, label, field, index in _base_terms(sensor)]

    def grow(a, fill):
        return np.concatenate([a, np.full((extra, *a.shape[1:]), fill)])

    return replace(triad, order=order, matrix=grow(triad.matrix, 0.0), bias=grow(triad.bias, 0.0),
                   matrix_sigma=grow(triad.matrix_sigma, np.nan), bias_sigma=grow(triad.bias_sigma, np.nan),
                   not_estimated=triad.not_estimated + tuple(dropped))


def _base_terms(sensor: str):
    """(name, label, field, index) of the triad's K and b elements."""
    return [(*parameter_names(sensor, "matrix", i, j), "matrix", (i, j)) for i in range(3) for j in range(3)] + \
           [(*parameter_names(sensor, "bias", i, None), "bias", (i,)) for i in range(3)]


def _choose(fit_order, highest: int, order: int | None) -> ThermalTriad:
    """The fit at the given order, or the data's (see the module doc)."""
    if order is not None:
        why = (f"the steps are at {highest + 1} distinct temperature(s), which determine a polynomial of order "
               f"{highest} at most")
        return _padded(fit_order(min(order, highest)), order, why)
    tests = []
    k = highest
    triad = fit_order(k)
    while k > 0:
        stat, dof = triad.top_order_test
        threshold = float(chdtri(dof, ORDER_ALPHA)) if dof else math.inf
        tests.append((k, stat, threshold, dof))
        if dof and stat >= threshold:
            break
        k -= 1
        triad = fit_order(k)
    return replace(triad, order_tests=tuple(tests))


def distinct_temperatures(temperature: np.ndarray) -> int:
    """How many temperatures the steps were at: the :data:`DISTINCT_DEGC`-wide bins their temperatures
    fall in (a plateau is one or two; a continuous ramp as many as the degrees it spans)."""
    return len(np.unique(np.floor(np.asarray(temperature, dtype=float) / DISTINCT_DEGC)))


def calibrate_over_temperature(steps: list[StepMeans], order: int | None = None, reference: float | None = None,
                               full_g: bool = False) -> ThermalCalibration:
    """Both triads over temperature from static and rate steps (the accelerometer
    from the static ones, as :func:`analysis.deterministic.calibrate`), each
    step at its mean DUT temperature, degC. ``order`` (0..3) for both triads,
    or None for the data's; ``reference`` T0, degC (default 25 when inside the
    steps' range, else the middle of it). Raises NotEnoughData where the steps
    cannot determine the calibration or lack a temperature."""
    temps = np.array([s.temperature for s in steps], dtype=float)
    if not np.all(np.isfinite(temps)):
        missing = [s.label for s, t in zip(steps, temps) if not np.isfinite(t)]
        raise NotEnoughData(f"{len(missing)} step(s) have no DUT temperature (first: {missing[0]}): "
                            "a calibration over temperature needs the IMU's temperature in every step")
    if order is not None and not 0 <= order <= MAX_ORDER:
        raise ValueError(f"the order over temperature must be 0 to {MAX_ORDER}, got {order}")
    lo, hi = float(temps.min()), float(temps.max())
    t0 = float(reference) if reference is not None else (25.0 if lo <= 25.0 <= hi else 0.5 * (lo + hi))
    static = static_steps(steps)
    results = []
    for sensor, chosen in (("accel", static), ("gyro", steps)):
        omega, force, gyro, accel, time = (np.array([getattr(s, f) for s in chosen]) for f in
                                           ("omega_ref", "force_ref", "gyro", "accel", "time"))
        dt = np.array([s.temperature for s in chosen]) - t0
        scale = float(np.max(np.abs(dt))) or 1.0
        session = session_array([s.session for s in chosen], len(chosen))
        n_offsets = 0 if session is None else len(np.unique(session)) - 1
        if sensor == "accel":
            rows, targets = accel_rows(force, session), [accel[:, i] for i in range(3)]
        else:
            rows, targets = gyro_rows(omega, force, full_g, session=session), [gyro[:, i] for i in range(3)]
        highest = min(MAX_ORDER, distinct_temperatures(dt) - 1)
        try:
            results.append(_choose(lambda k: _triad(sensor, rows, targets, time, dt / scale, scale, k, n_offsets), highest, order))
        except ValueError as exc:
            raise NotEnoughData(str(exc)) from None
    n_static = sum(s.kind == STATIC for s in steps)
    return ThermalCalibration(results[0], results[1], t0, (lo, hi), n_static, len(steps) - n_static)


def thermal_residuals(calibration: ThermalCalibration, steps: list[StepMeans]) -> Residuals:
    """RMS over the steps of (output - reference) before and after compensation at each step's temperature."""
    g, a = (np.array([getattr(s, k) for s in steps]) for k in ("gyro", "accel"))
    return compensated_residuals(steps, *calibration.compensate(g, a, np.array([s.temperature for s in steps])))


def at_reference_steps(calibration: ThermalCalibration, steps: list[StepMeans]) -> list[StepMeans]:
    """The steps' mean outputs moved to the reference temperature by the fitted
    model, ``y - (K(T) - K(T0)) x - (b(T) - b(T0))`` per triad, so that what
    does not move with temperature (the scale factors' asymmetry and
    nonlinearity, :mod:`analysis.scale_factor_linearity`) can be fitted on
    them as at one temperature (the coefficients' own uncertainty is left out)."""
    dt = np.array([s.temperature for s in steps]) - calibration.reference
    ka, ba = calibration.accelerometer.at(dt)
    kg, bg = calibration.gyroscope.at(dt)
    out = []
    for k, s in enumerate(steps):
        accel = s.accel - (ka[k] - calibration.accelerometer.matrix[0]) @ s.force_ref - (ba[k] - calibration.accelerometer.bias[0])
        gyro = s.gyro - (kg[k] - calibration.gyroscope.matrix[0]) @ s.omega_ref - (bg[k] - calibration.gyroscope.bias[0])
        out.append(replace(s, accel=accel, gyro=gyro))
    return out
