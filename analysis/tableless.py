"""Calibration without a rate table: six (or more) static orientations and rotations
by a known angle (Ferraris et al., 1995, "Procedure for effortless in-field
calibration of three-axis rate gyros and accelerometers", Sensors and Materials
7(5); imucal implements the same method).

The model is :mod:`analysis.error_model`'s, body frame, SI:
``accel = K_a f + b_a``, ``gyro = K_g w + b_g + G f`` (G diagonal).

- **Accelerometer**: each static section s has a known direction ``d_s`` of the
  specific force (the face of the cube that is up) and local gravity ``g``, so
  ``f_s = g d_s``; each row of ``K_a`` and ``b_a`` is a generalised least-squares
  fit of the sections' mean outputs. Six opposite orientations give 18 equations
  for 12 parameters, two spare per row: too few to judge the error level from
  the residuals between positions (what a table run's fit does). So the means'
  errors have a covariance from the noise model instead
  (:func:`analysis.uncertainty_budget.window_covariance`: white noise, the
  Gauss-Markov bias with its correlation between sections, quantisation), and
  the sigmas are the GLS covariance under it. The residuals test it: where
  their chi-square exceeds its 99 % point (orientations off by more than the
  noise, a fixture that is not square) the sigmas are scaled by
  ``sqrt(chi2 / dof)`` (the Birge ratio) and :attr:`TablelessCalibration.notes` says so.
- **Gyro bias and g-sensitivity** from the static sections by the same GLS
  (``gyro_s = b + G f_s``). The Earth rate's projection on each axis depends on
  the unknown heading; it is taken as an error of ``Omega_E / sqrt(3)`` per axis
  and section (a uniformly random orientation), which bounds what a table-less
  session can say about the bias (about 8.7 deg/h).
- **Gyro scale factor and misalignment** from each rotation section r: the
  integral of ``gyro - b - G f`` over it is ``K_g a_r`` (``a_r`` the known rotation
  vector: angle times axis, rad), so column j of ``K_g`` is the integral over the
  rotations about sensor axis j divided by their angle. Its error: the noise
  integrated over the section (``T^2`` times a window mean's variance), the bias
  and g-sensitivity estimates' errors times ``T`` and ``int f dt``, and the Earth
  rate over ``T`` (the bias's error and the integral's are taken as independent:
  the windows do not overlap).
- A rotation that does not look like the turn it is declared to be is reported
  and not fitted: the unit must end in the orientation it started in (the
  accelerometer's direction within :data:`RETURN_DEG`), the integrated angle
  about the axis must be within :data:`ANGLE_TOLERANCE` of the declared one,
  and the rotation must be about that axis (the off-axis part below
  :data:`OFF_AXIS`).

What is left out and said: the orientation of each static section is taken as
exact (a fixture error shows in the chi-square, and widens the sigmas); the
rotation axes as the sensor axes (an axis error goes into the misalignments,
as in the method). Pure numpy/scipy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.stats import chi2 as chi2_dist

from analysis.calibration import NotEstimated, TriadCalibration, accelerometer_design, gyro_design
from analysis.deterministic import Calibration
from analysis.earth import EARTH_RATE
from analysis.uncertainty_budget import AxisNoise, window_covariance

RETURN_DEG = 5.0  # deg: the accelerometer's direction at a rotation's end against its start
ANGLE_TOLERANCE = 0.1  # of the declared angle
OFF_AXIS = 0.1  # of the integrated angle: the part not about the declared axis
CHI2_LEVEL = 0.99  # the residuals' chi-square beyond this quantile: the sections disagree beyond their noise
EARTH_PER_AXIS = EARTH_RATE / math.sqrt(3.0)  # rad/s: the Earth rate's projection on an axis of unknown heading, rms
_AXES = "xyz"


@dataclass(frozen=True, eq=False)
class StaticSection:
    """One static section: ``direction`` (3,) the unit vector of the specific force in the body frame
    (the axis that is up, +x: ``[1, 0, 0]``), the mean outputs (3,) SI over [``start``, ``end``] s."""

    label: str
    direction: np.ndarray
    accel: np.ndarray
    gyro: np.ndarray
    start: float
    end: float


@dataclass(frozen=True, eq=False)
class RotationSection:
    """One rotation: ``axis`` (3,) a unit vector of the body frame, ``angle`` rad (signed, right hand
    about the axis), the integrals of the outputs over it (3,) (rad for the gyro, m/s for the
    accelerometer), its ``start`` and ``end`` s, and the accelerometer's mean direction over its first
    and last ``edge`` s (unit vectors, where the unit starts and ends)."""

    label: str
    axis: np.ndarray
    angle: float
    gyro_integral: np.ndarray
    accel_integral: np.ndarray
    start: float
    end: float
    first_direction: np.ndarray
    last_direction: np.ndarray


@dataclass(frozen=True, eq=False)
class TablelessCalibration:
    """The calibration (:class:`analysis.deterministic.Calibration`, its ``n_dynamic`` the rotations
    fitted), each static fit's ``chi2`` and ``dof`` per triad (accel, gyro; summed over rows), the
    rotations not fitted with why (``rejected``), and ``notes`` for what a reader must know."""

    calibration: Calibration
    chi2: dict[str, tuple[float, int]]
    rejected: tuple[tuple[str, str], ...]
    notes: tuple[str, ...]


def _gls(design: np.ndarray, y: np.ndarray, cov: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """(beta, its covariance, chi-square of the residuals) of ``y = X beta + e``, Cov(e) = ``cov``."""
    chol = np.linalg.cholesky(cov)
    xw, yw = np.linalg.solve(chol, design), np.linalg.solve(chol, y)
    beta, *_ = np.linalg.lstsq(xw, yw, rcond=None)
    return beta, np.linalg.inv(xw.T @ xw), float(np.sum((yw - xw @ beta) ** 2))


def _fit_static(sensor: str, rows, targets: np.ndarray, covariances: list[np.ndarray], notes: list[str]):
    """GLS of every screened row; the Birge ratio where the residuals say the noise model is too small."""
    fits, chi2, dof = {}, 0.0, 0
    for row in rows:
        beta, cov, c = _gls(row.design, targets[:, row.axis], covariances[row.axis])
        fits[row.axis] = [beta, cov]
        chi2, dof = chi2 + c, dof + row.design.shape[0] - row.design.shape[1]
    if dof > 0 and chi2 > chi2_dist.ppf(CHI2_LEVEL, dof):
        scale = chi2 / dof
        for fit in fits.values():
            fit[1] = fit[1] * scale
        notes.append(f"{sensor}: the static sections disagree beyond their noise (chi-square {chi2:.1f} for {dof} degrees "
                     f"of freedom, above its {100 * CHI2_LEVEL:g} % point: orientations off, a fixture not square?); "
                     f"its sigmas are scaled by sqrt(chi2/dof) = {math.sqrt(scale):.2f}")
    return fits, (chi2, dof)


def _triad(rows, fits, dropped, with_g: bool) -> TriadCalibration:
    """The triad of the static fits (K where fitted, b, diagonal G with ``with_g``); NaN sigmas where not."""
    k, ks = np.eye(3), np.full((3, 3), np.nan)
    bias, bias_sigma = np.zeros(3), np.full(3, np.nan)
    g, gs = (np.zeros((3, 3)), np.zeros((3, 3))) if with_g else (None, None)
    if with_g:
        gs[np.diag_indices(3)] = np.nan
    for row in rows:
        beta, cov = fits[row.axis]
        for name, value, sigma in zip(row.names, beta, np.sqrt(np.diag(cov))):
            field, member = name.split(".")[1], name.split(".")[-1]
            i = row.axis
            if field == "bias":
                bias[i], bias_sigma[i] = value, sigma
            elif field == "g_sensitivity":
                g[i, i], gs[i, i] = value, sigma
            else:
                j = _AXES.index(member[-1])
                k[i, j], ks[i, j] = value, sigma
    return TriadCalibration(matrix=k, bias=bias, matrix_sigma=ks, bias_sigma=bias_sigma, g_sensitivity=g,
                            g_sensitivity_sigma=gs, parameters=tuple(row.names for row in rows),
                            covariances=tuple(fits[row.axis][1] for row in rows), n_equations=len(rows[0].design) if rows else 0,
                            not_estimated=tuple(dropped))


def rotation_problem(r: RotationSection) -> str | None:
    """Why rotation ``r`` does not look like the turn it is declared to be (None: it does)."""
    back = math.degrees(math.acos(float(np.clip(r.first_direction @ r.last_direction, -1.0, 1.0))))
    if back > RETURN_DEG:
        return f"the unit ends {back:.1f} deg from the orientation it started in (not a whole turn, or moved)"
    about = float(r.gyro_integral @ r.axis)
    if abs(about - r.angle) > ANGLE_TOLERANCE * abs(r.angle):
        return (f"it turned {math.degrees(about):.0f} deg about its axis, not the {math.degrees(r.angle):.0f} deg "
                "declared")
    off = np.linalg.norm(r.gyro_integral - about * r.axis)
    if off > OFF_AXIS * abs(about):
        return f"{100 * off / abs(about):.0f} % of the turn is about other axes than the declared one"
    return None


def calibrate_tableless(static: list[StaticSection], rotations: list[RotationSection], gravity: float,
                        accel_noise: tuple[AxisNoise, ...], gyro_noise: tuple[AxisNoise, ...]) -> TablelessCalibration:
    """The calibration of the module doc from ``static`` sections (in time order) and ``rotations``;
    ``gravity`` m/s^2 the local magnitude; the noise of each axis (:class:`AxisNoise`, SI)."""
    if len(static) < 2:
        raise ValueError(f"found {len(static)} static section(s); a table-less calibration needs opposite orientations")
    notes: list[str] = []
    start = np.array([s.start for s in static])
    end = np.array([s.end for s in static])
    force = gravity * np.array([s.direction for s in static])
    accel = np.array([s.accel for s in static])
    gyro = np.array([s.gyro for s in static])
    rows_a, dropped_a = accelerometer_design(force)
    cov_a = [window_covariance(start, end, accel_noise[i]) for i in range(3)]
    fits_a, chi2_a = _fit_static("accelerometer", rows_a, accel, cov_a, notes)
    accel_cal = _triad(rows_a, fits_a, dropped_a, with_g=False)

    # gyro: bias and diagonal G from the static sections, the Earth rate's unknown projection an error of each
    rows_g, dropped_g = gyro_design(np.zeros_like(force), force)
    cov_g = [window_covariance(start, end, gyro_noise[i]) + np.eye(len(static)) * EARTH_PER_AXIS ** 2 for i in range(3)]
    fits_g, chi2_g = _fit_static("gyroscope", rows_g, gyro, cov_g, notes)
    static_gyro = _triad(rows_g, fits_g, [d for d in dropped_g if d.field != "matrix"], with_g=True)

    # gyro K from the rotations that look like the turns declared
    rejected, columns = [], {j: [] for j in range(3)}
    for r in rotations:
        problem = rotation_problem(r)
        axis = int(np.argmax(np.abs(r.axis)))
        if problem is None and abs(abs(r.axis[axis]) - 1.0) > 1e-9:
            problem = "its axis is not a sensor axis"
        if problem is not None:
            rejected.append((r.label, problem))
            continue
        columns[axis].append(r)
    k, ks = np.eye(3), np.full((3, 3), np.nan)
    bias, bias_var = static_gyro.bias, np.nan_to_num(static_gyro.bias_sigma, nan=np.inf) ** 2
    g_diag = np.diag(static_gyro.g_sensitivity)
    g_var = np.nan_to_num(np.diag(static_gyro.g_sensitivity_sigma), nan=np.inf) ** 2
    dropped_k = []
    for j in range(3):
        found = columns[j]
        if not found:
            for i in range(3):
                name = f"gyro.{'scale_factor' if i == j else 'misalignment'}.{_AXES[i] if i == j else _AXES[i] + _AXES[j]}"
                label = f"gyro {_AXES[i]} scale factor" if i == j else f"gyro misalignment {_AXES[i]}{_AXES[j]}"
                dropped_k.append(NotEstimated(name, label, "matrix", (i, j), float(i == j),
                                              f"no rotation about {_AXES[j]} that looks like the turn declared"))
            continue
        estimates, variances = [], []
        for r in found:
            length = r.end - r.start
            noise_var = np.array([length ** 2 * window_covariance(np.array([r.start]), np.array([r.end]), gyro_noise[i])[0, 0]
                                  for i in range(3)])
            corrected = r.gyro_integral - length * bias - g_diag * r.accel_integral
            variance = (noise_var + length ** 2 * (bias_var + EARTH_PER_AXIS ** 2) + r.accel_integral ** 2 * g_var)
            estimates.append(corrected / (r.angle * r.axis[j]))
            variances.append(variance / r.angle ** 2)
        weights = 1.0 / np.array(variances)
        k[:, j] = np.sum(weights * np.array(estimates), axis=0) / weights.sum(axis=0)
        ks[:, j] = np.sqrt(1.0 / weights.sum(axis=0))
    gyro_cal = replace(static_gyro, matrix=k, matrix_sigma=ks, not_estimated=static_gyro.not_estimated + tuple(dropped_k))
    notes.append(f"gyro bias includes the Earth rate's projection (heading unknown): +-{math.degrees(EARTH_PER_AXIS) * 3600:.1f} "
                 "deg/h per axis is in its sigma")
    n_rot = sum(len(v) for v in columns.values())
    return TablelessCalibration(Calibration(accel_cal, gyro_cal, len(static), n_rot),
                                {"accel": chi2_a, "gyro": chi2_g}, tuple(rejected), tuple(notes))
