"""Scale-factor asymmetry and nonlinearity, as IEEE Std 952-1997 (gyros) and
1293-2018 (accelerometers) define them, with their uncertainties.

- **Asymmetry**: the difference between the scale factors for positive and
  negative inputs, relative to their mean, ``(SF+ - SF-) / ((SF+ + SF-) / 2)``;
  each is the least-squares slope of the output about the zero-input output
  over the inputs of that sign.
- **Nonlinearity**: the largest deviation of the output from its
  least-squares straight line over the tested inputs, relative to the full-scale
  output (the line's slope times the largest input tested).

Both are taken from a fitted curve, not from the raw step means: each sensor
row is fitted by the calibration's own model (:mod:`analysis.calibration`:
``K``, ``b``, ``G``, session offsets, the same AR(1) generalised least squares
and identifiability screen) plus three shape columns in the row's own input
``u`` (rate about the sensor's axis, or specific force along it), scaled by
the largest input tested ``U``::

    |u|        even, the asymmetry (SF+ - SF- = 2 x its coefficient)
    u^2 / U    even, the quadratic nonlinearity
    u^3 / U^2  odd, the cubic nonlinearity

(:class:`analysis.error_model.ScaleFactorNonlinearity` is the same family, so
a simulated unit's truth is recoverable). The deviations and scale factors
above are linear in the curve's coefficients, so their covariance follows
exactly from the fit's; asymmetry and nonlinearity are ratios and a maximum,
propagated to first order at the estimate (at the input of the largest
deviation). A deviation below about two sigma makes the nonlinearity an
overestimate (the largest of several noisy deviations): conservative against
an upper limit, the way such limits are written.

The calibration itself stays linear (its ``K`` is the straight line's
slope, the standards' scale factor): these terms are acceptance quantities,
and the compensation does not undo them. The inputs tested are the steps
where the axis's input is at least the calibration's excitation (1 deg/s of
rate, 0.1 g of specific force): the rate plateaus about it for a gyro, the
positions that tilt it out of the horizontal for an accelerometer.
Pure numpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from analysis.calibration import (FORCE_EXCITATION, RATE_EXCITATION, NotEstimated, Term, accel_rows, gyro_rows,
                                  session_array, solve_rows)
from analysis.deterministic import StepMeans, static_steps
from analysis.identifiability import DesignColumn

_AXES = "xyz"
_SHAPES = ("asymmetry", "quadratic", "cubic")
QUANTITIES = ("scale_factor_asymmetry", "scale_factor_nonlinearity")


@dataclass(frozen=True, eq=False)
class AxisLinearity:
    """One sensor axis: ``asymmetry`` and ``nonlinearity`` (dimensionless, of
    the full-scale output) with their 1-sigma; ``full_scale`` the largest
    input tested (rad/s or m/s^2); ``at_input`` the input of the largest
    deviation; ``inputs`` the tested inputs (k,), ``deviations`` the fitted
    curve's deviation from its straight line there, relative to the full-scale
    output, and ``deviation_sigma`` their 1-sigma."""

    asymmetry: float
    asymmetry_sigma: float
    nonlinearity: float
    nonlinearity_sigma: float
    full_scale: float
    at_input: float
    inputs: np.ndarray
    deviations: np.ndarray
    deviation_sigma: np.ndarray


@dataclass(frozen=True, eq=False)
class TriadLinearity:
    """``axes[i]`` sensor axis i (None: not estimated, ``not_estimated`` says why)."""

    axes: tuple[AxisLinearity | None, ...]
    not_estimated: tuple[NotEstimated, ...]


def curve_linearity(coefficients: np.ndarray, covariance: np.ndarray, inputs: np.ndarray) -> AxisLinearity:
    """Asymmetry and nonlinearity of the curve ``y = k u + a |u| + q u^2 / U + c
    u^3 / U^2`` (``coefficients = (k, a, q, c)``, their covariance (4, 4); a zero
    covariance gives the truth's figures) over the tested ``inputs`` (SI; ``U``
    their largest magnitude). Needs inputs of both signs."""
    x = np.asarray(inputs, dtype=float)
    big = float(np.abs(x).max())
    basis = np.column_stack([x, np.abs(x), x**2 / big, x**3 / big**2])  # curve values = basis @ coefficients
    pos, neg = x > 0, x < 0
    # scale factors about the zero-input output, as linear maps of the coefficients
    sf_pos = (x[pos] @ basis[pos]) / (x[pos] @ x[pos])
    sf_neg = (x[neg] @ basis[neg]) / (x[neg] @ x[neg])
    p, n = sf_pos @ coefficients, sf_neg @ coefficients
    mean = 0.5 * (p + n)
    asymmetry = (p - n) / mean
    d_asym = (sf_pos - sf_neg) / mean - asymmetry / (2 * mean) * (sf_pos + sf_neg)
    # the straight line by least squares over all tested inputs, and the deviations from it
    line = np.column_stack([np.ones_like(x), x])
    hat = line @ np.linalg.pinv(line)
    dev_map = (np.eye(len(x)) - hat) @ basis
    slope_map = np.linalg.pinv(line)[1] @ basis
    slope = slope_map @ coefficients
    deviations = dev_map @ coefficients / (slope * big)
    k = int(np.argmax(np.abs(deviations)))
    nonlinearity = abs(deviations[k])
    d_nl = np.sign(deviations[k]) * dev_map[k] / (slope * big) - nonlinearity / slope * slope_map
    dev_cov = dev_map @ covariance @ dev_map.T / (slope * big) ** 2
    return AxisLinearity(float(asymmetry), float(np.sqrt(d_asym @ covariance @ d_asym)), float(nonlinearity),
                         float(np.sqrt(d_nl @ covariance @ d_nl)), big, float(x[k]), x,
                         deviations, np.sqrt(np.clip(np.diag(dev_cov), 0, None)))


def true_linearity(k: float, full_scale: float, asymmetry: float, quadratic: float, cubic: float,
                   inputs: np.ndarray) -> AxisLinearity:
    """The figures of a simulated axis (:class:`analysis.error_model.ScaleFactorNonlinearity`
    with scale factor ``k`` = K_ii and ``full_scale`` F) over the tested ``inputs``:
    its output ``s + A/2 |s| + q s^2 / F + c s^3 / F^2`` at ``s = k u`` is the fitted family."""
    big = float(np.abs(np.asarray(inputs, dtype=float)).max())
    coefficients = np.array([k, 0.5 * asymmetry * k, quadratic * k**2 * big / full_scale,
                             cubic * k**3 * big**2 / full_scale**2])
    return curve_linearity(coefficients, np.zeros((4, 4)), inputs)


def _shape_terms(sensor: str, i: int, u: np.ndarray, tested: np.ndarray) -> list[Term]:
    a = _AXES[i]
    big = float(np.abs(u[tested]).max()) if tested.any() else 1.0
    minimum = RATE_EXCITATION if sensor == "gyro" else FORCE_EXCITATION
    missing = f"no rate plateaus about {a}" if sensor == "gyro" else f"gravity is never turned through {a}"
    values = (np.abs(u), u**2 / big, u**3 / big**2)
    return [Term("shape", (i, s), DesignColumn(v, minimum, f"{sensor} {a} scale factor {shape}", missing, missing),
                 f"{sensor}.scale_factor_{shape}.{a}", 0.0)
            for s, (shape, v) in enumerate(zip(_SHAPES, values))]


def fit_triad_linearity(sensor: str, inputs: np.ndarray, force: np.ndarray, outputs: np.ndarray, time: np.ndarray,
                        full_g: bool = False, session=None) -> TriadLinearity:
    """Asymmetry and nonlinearity of each axis of one triad from step means (n, 3) each, SI, body frame:
    ``inputs`` the reference input of the sensor (specific force for ``sensor="accel"``, rate for
    ``"gyro"``), ``force`` the reference specific force (for the gyro's G), ``outputs`` the mean
    outputs, ``time`` (n,) the steps' mid-times; ``session`` as in :mod:`analysis.calibration`."""
    n = len(time)
    session = session_array(session, n)
    minimum = RATE_EXCITATION if sensor == "gyro" else FORCE_EXCITATION
    rows = accel_rows(force, session) if sensor == "accel" else gyro_rows(inputs, force, full_g, session=session)
    tested = [np.abs(inputs[:, i]) >= minimum for i in range(3)]
    rows = [row + _shape_terms(sensor, i, inputs[:, i], tested[i]) for i, row in enumerate(rows)]
    try:
        kept, dropped, fit_rows, fit = solve_rows(sensor, rows, [outputs[:, i] for i in range(3)], time)
    except ValueError as exc:  # too few steps for the three terms more than the calibration has
        kept, dropped, fit_rows, fit = [], [], [], None
        shape_reasons = dict.fromkeys(range(3), str(exc))
    else:
        shape_reasons = {d.index[0]: d.reason for d in dropped if d.field == "shape"}
    axes: list[AxisLinearity | None] = [None, None, None]
    out: list[NotEstimated] = []
    for i in range(3):
        a, x = _AXES[i], inputs[tested[i], i]
        reason = shape_reasons.get(i)
        if reason is None and not ((x > 0).any() and (x < 0).any()):
            reason = f"inputs of both signs along {a} are needed"
        if reason is None and i not in fit_rows:
            reason = "the row was not fitted"
        names = [t.name for t in kept[i]] if reason is None else []
        if reason is None and f"{sensor}.scale_factor.{a}" not in names:
            reason = f"the {sensor} {a} scale factor is not estimated"
        if reason is None:
            row = fit.rows[fit_rows.index(i)]
            pick = [names.index(f"{sensor}.scale_factor.{a}")] + [names.index(f"{sensor}.scale_factor_{s}.{a}")
                                                                    for s in _SHAPES]
            axes[i] = curve_linearity(row.beta[pick], row.covariance[np.ix_(pick, pick)], x)
            continue
        for quantity in QUANTITIES:
            label = f"{sensor} {a} {quantity.replace('_', ' ')}"
            out.append(NotEstimated(f"{sensor}.{quantity}.{a}", label, quantity, (i,), 0.0, reason))
    return TriadLinearity(tuple(axes), tuple(out))


def fit_linearity(steps: list[StepMeans], full_g: bool = False) -> tuple[TriadLinearity, TriadLinearity]:
    """(accelerometer, gyro) asymmetry and nonlinearity of one IMU from its step
    means: the accelerometers from the static steps, the gyros from all, as
    :func:`analysis.deterministic.calibrate` fits them."""
    static = static_steps(steps)

    def stack(chosen, name):
        return np.array([getattr(s, name) for s in chosen])

    accel = fit_triad_linearity("accel", stack(static, "force_ref"), stack(static, "force_ref"), stack(static, "accel"),
                                stack(static, "time"), session=[s.session for s in static])
    gyro = fit_triad_linearity("gyro", stack(steps, "omega_ref"), stack(steps, "force_ref"), stack(steps, "gyro"),
                               stack(steps, "time"), full_g=full_g, session=[s.session for s in steps])
    return accel, gyro


def not_estimated_linearity(sensor: str, reason: str) -> TriadLinearity:
    """A triad whose asymmetry and nonlinearity nothing determines, each named with ``reason``."""
    return TriadLinearity((None, None, None), tuple(
        NotEstimated(f"{sensor}.{q}.{a}", f"{sensor} {a} {q.replace('_', ' ')}", q, (i,), 0.0, reason)
        for i, a in enumerate(_AXES) for q in QUANTITIES))
