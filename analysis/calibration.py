"""Deterministic calibration fits with their covariances (the paper's eq. 8, 9).

Inputs are, per step, the mean sensor output over the step's record window,
the mean reference input over the same window (:mod:`analysis.reference`) and
the window's mid-time; all body frame, SI. Every fit is a least-squares
problem per sensor row, solved by :func:`analysis.least_squares.fit_ar1`, so
that the reported 1-sigma allow for a bias that drifts from step to step.

- :func:`fit_accelerometer`: ``a = K f + b`` from static positions (12 parameters).
- :func:`fit_gyro_static`: ``w - K w_ref = b + G f`` from static positions, the
  Earth rate removed through a given ``K`` (identity if none is known yet).
- :func:`fit_gyro_dynamic`: ``w - G f = K w_ref + b`` from rate plateaus, the
  g-term removed through a given ``G``.
- :func:`fit_gyro`: both at once, ``w = K w_ref + b + G f`` over static and
  dynamic steps, so that K, b and G are consistent by construction.

``G`` is diagonal (the paper's model) unless ``full_g=True``.

``session`` (optional, one integer per step) names the session of a resumed
run each step was recorded in. Between sessions an IMU may have been
switched off and on, and a MEMS bias does not come back to the same value
(IEEE Std 1293-2018 and 952-1997 call the spread turn-on to turn-on
repeatability, often larger than the in-run drift), so each earlier session
gets its own bias, fitted as an offset from the last session's: ``bias`` is
the bias of the last session (the unit as it left the table), ``bias_offset[s]``
the bias of the s-th earlier session minus it. An offset the steps cannot
separate from another parameter takes that parameter with it into
``not_estimated``; the offset itself is then assumed 0.

Before a fit, its design is screened (:mod:`analysis.identifiability`): a
parameter the steps cannot determine (no rate plateaus about an axis, gravity
never turned through an axis) is not fitted; it keeps its assumed value
(K = I, b = 0, G = 0), its sigma is NaN and a :class:`NotEstimated` names it
and says what is missing. :func:`accelerometer_not_estimated` and
:func:`gyro_not_estimated` give the same verdicts from the reference inputs
alone, before anything is measured.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from analysis.identifiability import DesignColumn, undetermined
from analysis.least_squares import fit_ar1
from common.units import STANDARD_GRAVITY

# Least independent excitation (root-sum-square over the steps) for a parameter to count as determined:
# its sigma is then at most (equation error) / excitation, e.g. 0.001 deg/s / 1 deg/s = 1000 ppm.
RATE_EXCITATION = math.radians(1.0)  # rad/s; the Earth rate (7.3e-5 rad/s) alone is far below it
FORCE_EXCITATION = 0.1 * STANDARD_GRAVITY  # m/s^2
CONSTANT_EXCITATION = 1.0  # one equation's worth, for a bias
_AXES = "xyz"
_FIELDS = ("matrix", "bias", "g_sensitivity")
NUISANCE = "bias_offset"  # per-session bias offsets: in the fit, never a published parameter


@dataclass(frozen=True)
class NotEstimated:
    """A parameter the steps did not determine, carried at ``assumed`` (SI).

    ``name`` as the acceptance limits name it (``gyro.scale_factor.z``),
    ``label`` as the summary shows it; ``field`` and ``index`` locate it in
    :class:`TriadCalibration` (``matrix[i][j]``, ``bias[i]``, ``g_sensitivity[i][j]``)."""

    name: str
    label: str
    field: str
    index: tuple[int, ...]
    assumed: float
    reason: str


@dataclass(frozen=True, eq=False)
class TriadCalibration:
    """Estimated deterministic errors of one sensor triad, SI, body frame.

    ``matrix`` is K (rows are sensor axes). A sigma is NaN where the element
    was not estimated (see ``not_estimated`` for why); a whole sigma array is
    None when the quantity was given to the fit rather than fitted (K in
    :func:`fit_gyro_static`, G in :func:`fit_gyro_dynamic`); off-diagonal G
    elements of the diagonal model are 0 with sigma 0 (not part of the model).
    ``covariances[i]`` is the covariance of row i's estimated parameters, in
    the order named by ``parameters[i]``.
    """

    matrix: np.ndarray
    bias: np.ndarray
    matrix_sigma: np.ndarray | None
    bias_sigma: np.ndarray
    g_sensitivity: np.ndarray | None = None
    g_sensitivity_sigma: np.ndarray | None = None
    parameters: tuple[tuple[str, ...], ...] = ()
    covariances: tuple[np.ndarray, ...] = ()
    residual_sigma: np.ndarray | None = None  # per row, one equation's error
    tau: float = 0.0  # correlation time of the equation errors, s (0: independent)
    n_equations: int = 0
    not_estimated: tuple[NotEstimated, ...] = ()
    # resumed runs: (sessions - 1, 3) bias of each earlier session minus the last one's, with sigmas (NaN: assumed 0)
    bias_offset: np.ndarray | None = None
    bias_offset_sigma: np.ndarray | None = None
    sessions: tuple[int, ...] = ()  # the session numbers, as given, in the order of bias_offset's rows, then the last


@dataclass(frozen=True, eq=False)
class Term:
    """One parameter of a row's design: where it goes in :class:`TriadCalibration`
    (``field``, ``index``), its column, its name and the value it keeps when not estimated."""

    field: str
    index: tuple[int, ...]
    column: DesignColumn
    name: str
    assumed: float


def _check(*arrays: np.ndarray) -> int:
    n = len(arrays[0])
    for a in arrays:
        if len(a) != n:
            raise ValueError("all inputs need one row per step")
        if not np.all(np.isfinite(a)):
            raise ValueError("inputs contain NaN or infinite values")
    return n


def parameter_names(sensor: str, field: str, i: int, j: int | None) -> tuple[str, str]:
    a, b = _AXES[i], None if j is None else _AXES[j]
    if field == "bias":
        return f"{sensor}.bias.{a}", f"{sensor} {a} bias"
    if field == "matrix":
        return (f"{sensor}.scale_factor.{a}", f"{sensor} {a} scale factor") if i == j else \
               (f"{sensor}.misalignment.{a}{b}", f"{sensor} misalignment {a}{b}")
    return f"gyro.g_sensitivity.{a}" + ("" if i == j else b), f"gyro g-sensitivity {a}{b}"


def _term(sensor: str, field: str, i: int, j: int | None, values: np.ndarray, assumed: float) -> Term:
    name, label = parameter_names(sensor, field, i, j)
    if field == "bias":
        column = DesignColumn(values, CONSTANT_EXCITATION, label)
    elif field == "matrix" and sensor == "gyro":
        column = DesignColumn(values, RATE_EXCITATION, label, f"no rate plateaus about {_AXES[j]}",
                              f"the rate about {_AXES[j]} is the same in every step")
    else:
        text = f"gravity is never turned through {_AXES[j]}"
        column = DesignColumn(values, FORCE_EXCITATION, label, text, text)
    return Term(field, (i,) if j is None else (i, j), column, name, assumed)


def _offsets(sensor: str, i: int, session: np.ndarray | None) -> list[Term]:
    """Row i's bias offsets of every session but the last (see the module doc)."""
    if session is None:
        return []
    terms = []
    for k, s in enumerate(np.unique(session)[:-1]):
        label = f"{sensor} {_AXES[i]} bias offset of session {s}"
        column = DesignColumn((session == s).astype(float), CONSTANT_EXCITATION, label)
        terms.append(Term(NUISANCE, (k, i), column, f"{sensor}.bias_offset.{s}.{_AXES[i]}", 0.0))
    return terms


def accel_rows(force: np.ndarray, session: np.ndarray | None = None) -> list[list[Term]]:
    ones = np.ones(len(force))
    return [[_term("accel", "matrix", i, j, force[:, j], float(i == j)) for j in range(3)]
            + [_term("accel", "bias", i, None, ones, 0.0)] + _offsets("accel", i, session) for i in range(3)]


def gyro_rows(omega, force, full_g: bool, matrix=None, g_sensitivity=None, session=None) -> list[list[Term]]:
    """Rows of ``gyro = K omega + b + G force``; K (or G) given is left out of the design."""
    ones = np.ones(len(force))
    rows = []
    for i in range(3):
        row = [] if matrix is not None else [_term("gyro", "matrix", i, j, omega[:, j], float(i == j)) for j in range(3)]
        row.append(_term("gyro", "bias", i, None, ones, 0.0))
        row += _offsets("gyro", i, session)
        if g_sensitivity is None:
            row += [_term("gyro", "g_sensitivity", i, j, force[:, j], 0.0) for j in (range(3) if full_g else (i,))]
        rows.append(row)
    return rows


def _screen(sensor: str, rows: list[list[Term]], n: int) -> tuple[list[list[Term]], list[NotEstimated]]:
    """The terms each row can determine, and the others with their reasons."""
    kept, dropped = [], []
    for row in rows:
        reasons = undetermined([t.column for t in row])
        kept.append([t for k, t in enumerate(row) if k not in reasons])
        dropped += [NotEstimated(t.name, t.column.label, t.field, t.index, t.assumed, reasons[k])
                    for k, t in enumerate(row) if k in reasons and t.field != NUISANCE]
        if len(kept[-1]) >= n:
            raise ValueError(f"{n} steps cannot determine the {len(kept[-1])} parameters of a {sensor} row")
    if not any(kept):
        causes = [d.reason for d in dropped if not d.reason.startswith("cannot be separated")] or [d.reason for d in dropped]
        why = "; ".join(dict.fromkeys(causes))
        raise ValueError(f"the steps determine no {'accelerometer' if sensor == 'accel' else 'gyroscope'} parameter: {why}")
    return kept, dropped


def accelerometer_not_estimated(force_ref: np.ndarray) -> tuple[NotEstimated, ...]:
    """What :func:`fit_accelerometer` would leave not estimated, from the static
    steps' reference specific force (n, 3) alone; ValueError where it refuses."""
    return tuple(_screen("accel", accel_rows(force_ref), len(force_ref))[1])


def gyro_not_estimated(omega_ref: np.ndarray, force_ref: np.ndarray, full_g: bool = False) -> tuple[NotEstimated, ...]:
    """What :func:`fit_gyro` would leave not estimated, from the steps' reference inputs alone."""
    return tuple(_screen("gyro", gyro_rows(omega_ref, force_ref, full_g), len(force_ref))[1])


@dataclass(frozen=True, eq=False)
class RowDesign:
    """One output row of a fit as it will be solved: the names of the parameters it
    estimates (those of calibration.json's measurements, reports/measurements.py) and
    their design (n, p), one equation per step; ``axis`` the sensor axis (0 x, 1 y, 2 z)
    whose output it fits."""

    axis: int
    names: tuple[str, ...]
    design: np.ndarray


def _designs(sensor: str, rows: list[list[Term]], n: int) -> tuple[tuple[RowDesign, ...], tuple[NotEstimated, ...]]:
    kept, dropped = _screen(sensor, rows, n)
    return tuple(RowDesign(i, tuple(t.name for t in row), np.column_stack([t.column.values for t in row]))
                 for i, row in enumerate(kept) if row), tuple(dropped)


def accelerometer_design(force_ref: np.ndarray) -> tuple[tuple[RowDesign, ...], tuple[NotEstimated, ...]]:
    """The rows :func:`fit_accelerometer` will solve for static steps of reference specific
    force ``force_ref`` (n, 3), and what it will leave not estimated; before anything is measured."""
    return _designs("accel", accel_rows(force_ref), len(force_ref))


def gyro_design(omega_ref: np.ndarray, force_ref: np.ndarray, full_g: bool = False
                ) -> tuple[tuple[RowDesign, ...], tuple[NotEstimated, ...]]:
    """The rows :func:`fit_gyro` will solve for steps of reference rate ``omega_ref`` and specific
    force ``force_ref`` (n, 3 each), and what it will leave not estimated."""
    return _designs("gyro", gyro_rows(omega_ref, force_ref, full_g), len(force_ref))


def solve_rows(sensor: str, rows: list[list[Term]], targets: list[np.ndarray], time: np.ndarray):
    """Screen the rows' terms and fit the determined ones of every row by
    :func:`analysis.least_squares.fit_ar1` (the others at their assumed values,
    moved to the target side): ``(kept terms per row, NotEstimated list, the
    indices of the rows fitted, the Ar1Fit)``."""
    kept, dropped = _screen(sensor, rows, len(time))
    designs, ys, fit_rows = [], [], []
    for i, (row, use) in enumerate(zip(rows, kept)):
        if use:
            designs.append(np.column_stack([t.column.values for t in use]))
            ys.append(targets[i] - sum((t.assumed * t.column.values for t in row if t not in use), np.zeros(len(time))))
            fit_rows.append(i)
    return kept, dropped, fit_rows, fit_ar1(designs, ys, time)


def _fit_rows(sensor: str, rows: list[list[Term]], targets: list[np.ndarray], time: np.ndarray,
              matrix0: np.ndarray, g0: np.ndarray | None, session: np.ndarray | None = None) -> TriadCalibration:
    """Screen, fit the determined terms of every row (the others at their assumed
    values, moved to the target side) and collect the triad."""
    kept, dropped, fit_rows, fit = solve_rows(sensor, rows, targets, time)
    fitted = {t.field for row in rows for t in row}
    sessions = () if session is None else tuple(int(s) for s in np.unique(session))
    n_offsets = max(len(sessions) - 1, 0)
    values = {"matrix": np.array(matrix0, dtype=float), "bias": np.zeros(3),
              "g_sensitivity": None if g0 is None else np.array(g0, dtype=float), NUISANCE: np.zeros((n_offsets, 3))}
    # NaN (null in calibration.json) for every element not fitted: not estimated, or not in the model at all
    # (the off-diagonal g-sensitivity of the diagonal model is an assumption, not a zero known exactly)
    sigmas = {f: (np.full(3 if f == "bias" else (3, 3), np.nan) if f in fitted else None) for f in _FIELDS}
    sigmas[NUISANCE] = np.full((n_offsets, 3), np.nan)
    residual_sigma = np.full(3, np.nan)
    for i, r in zip(fit_rows, fit.rows):
        for t, beta, std in zip(kept[i], r.beta, r.std):
            values[t.field][t.index], sigmas[t.field][t.index] = beta, std
        residual_sigma[i] = r.sigma
    return TriadCalibration(
        matrix=values["matrix"], bias=values["bias"], matrix_sigma=sigmas["matrix"], bias_sigma=sigmas["bias"],
        g_sensitivity=values["g_sensitivity"], g_sensitivity_sigma=sigmas["g_sensitivity"],
        parameters=tuple(tuple(t.name for t in kept[i]) for i in fit_rows), covariances=tuple(r.covariance for r in fit.rows),
        residual_sigma=residual_sigma, tau=fit.tau, n_equations=fit.n, not_estimated=tuple(dropped),
        bias_offset=values[NUISANCE] if n_offsets else None, bias_offset_sigma=sigmas[NUISANCE] if n_offsets else None,
        sessions=sessions,
    )


def session_array(session, n: int) -> np.ndarray | None:
    """``session`` as an integer array, None when every step is in one session."""
    if session is None:
        return None
    session = np.asarray(session)
    if session.shape != (n,) or not np.issubdtype(session.dtype, np.integer):
        raise ValueError("session needs one integer per step")
    return session if len(np.unique(session)) > 1 else None


def fit_accelerometer(force_ref: np.ndarray, accel: np.ndarray, time: np.ndarray, session=None) -> TriadCalibration:
    """K and b of ``accel = K force_ref + b`` from static steps (n, 3) each;
    ``session`` (n,) integers for a resumed run (see the module doc)."""
    n = _check(force_ref, accel, time)
    session = session_array(session, n)
    return _fit_rows("accel", accel_rows(force_ref, session), [accel[:, i] for i in range(3)], time, np.eye(3), None,
                     session)


def fit_gyro_static(omega_ref, force_ref, gyro, time, matrix=None, full_g: bool = False) -> TriadCalibration:
    """b and G of ``gyro - K omega_ref = b + G force_ref`` from static steps.

    ``matrix`` (K) removes the Earth rate; identity when not known yet."""
    _check(omega_ref, force_ref, gyro, time)
    k = np.eye(3) if matrix is None else np.asarray(matrix, dtype=float)
    y = gyro - omega_ref @ k.T
    return _fit_rows("gyro", gyro_rows(omega_ref, force_ref, full_g, matrix=k), [y[:, i] for i in range(3)], time, k,
                     np.zeros((3, 3)))


def fit_gyro_dynamic(omega_ref, force_ref, gyro, time, g_sensitivity=None) -> TriadCalibration:
    """K and b of ``gyro - G force_ref = K omega_ref + b`` from rate plateaus."""
    _check(omega_ref, force_ref, gyro, time)
    g = np.zeros((3, 3)) if g_sensitivity is None else np.asarray(g_sensitivity, dtype=float)
    y = gyro - force_ref @ g.T
    return _fit_rows("gyro", gyro_rows(omega_ref, force_ref, False, g_sensitivity=g), [y[:, i] for i in range(3)], time,
                     np.eye(3), g)


def fit_gyro(omega_ref, force_ref, gyro, time, full_g: bool = False, session=None) -> TriadCalibration:
    """K, b and G of ``gyro = K omega_ref + b + G force_ref`` over static and
    rate steps together (rows of all steps stacked); ``session`` as in
    :func:`fit_accelerometer`."""
    n = _check(omega_ref, force_ref, gyro, time)
    session = session_array(session, n)
    return _fit_rows("gyro", gyro_rows(omega_ref, force_ref, full_g, session=session), [gyro[:, i] for i in range(3)],
                     time, np.eye(3), np.zeros((3, 3)), session)
