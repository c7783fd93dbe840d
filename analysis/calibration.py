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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from analysis.least_squares import Ar1Fit, fit_ar1


@dataclass(frozen=True, eq=False)
class TriadCalibration:
    """Estimated deterministic errors of one sensor triad, SI, body frame.

    ``matrix`` is K (rows are sensor axes); a quantity that the data did not
    determine (K from static data alone, G from rate data alone) is carried at
    its assumed value with ``None`` as its sigma. ``covariances[i]`` is the
    covariance of row i's parameters, in the order named by ``parameters``.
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


def _check(*arrays: np.ndarray) -> int:
    n = len(arrays[0])
    for a in arrays:
        if len(a) != n:
            raise ValueError("all inputs need one row per step")
        if not np.all(np.isfinite(a)):
            raise ValueError("inputs contain NaN or infinite values")
    return n


def _assemble(fit: Ar1Fit, layout: list[dict[str, tuple]], matrix0, g0, with_matrix: bool, with_g: bool) -> TriadCalibration:
    """Collect row fits into matrices. ``layout[i]`` maps parameter name to
    (kind, column) with kind 'k' (K[i, column]), 'b' or 'g' (G[i, column])."""
    matrix = np.array(matrix0, dtype=float)
    g = None if g0 is None else np.array(g0, dtype=float)
    bias, bias_sigma = np.zeros(3), np.zeros(3)
    matrix_sigma = np.zeros((3, 3)) if with_matrix else None
    g_sigma = np.zeros((3, 3)) if with_g else None
    for i, (row, names) in enumerate(zip(fit.rows, layout)):
        std = row.std
        for k, (kind, col) in enumerate(names.values()):
            if kind == "k":
                matrix[i, col], matrix_sigma[i, col] = row.beta[k], std[k]
            elif kind == "b":
                bias[i], bias_sigma[i] = row.beta[k], std[k]
            else:
                g[i, col], g_sigma[i, col] = row.beta[k], std[k]
    return TriadCalibration(
        matrix=matrix, bias=bias, matrix_sigma=matrix_sigma, bias_sigma=bias_sigma, g_sensitivity=g,
        g_sensitivity_sigma=g_sigma, parameters=tuple(tuple(names) for names in layout),
        covariances=tuple(r.covariance for r in fit.rows), residual_sigma=np.array([r.sigma for r in fit.rows]),
        tau=fit.tau, n_equations=fit.n,
    )


def _g_columns(force: np.ndarray, i: int, full_g: bool) -> tuple[np.ndarray, dict[str, tuple]]:
    if full_g:
        return force, {f"G{i}{j}": ("g", j) for j in range(3)}
    return force[:, i : i + 1], {f"G{i}{i}": ("g", i)}


def fit_accelerometer(force_ref: np.ndarray, accel: np.ndarray, time: np.ndarray) -> TriadCalibration:
    """K and b of ``accel = K force_ref + b`` from static steps (n, 3) each."""
    n = _check(force_ref, accel, time)
    x = np.column_stack([force_ref, np.ones(n)])
    if np.linalg.matrix_rank(x) < 4:
        raise ValueError("the static positions do not turn gravity through all three axes: K and b cannot be separated")
    layout = [{f"K{i}0": ("k", 0), f"K{i}1": ("k", 1), f"K{i}2": ("k", 2), f"b{i}": ("b", None)} for i in range(3)]
    fit = fit_ar1([x] * 3, [accel[:, i] for i in range(3)], time)
    return _assemble(fit, layout, np.eye(3), None, with_matrix=True, with_g=False)


def fit_gyro_static(omega_ref, force_ref, gyro, time, matrix=None, full_g: bool = False) -> TriadCalibration:
    """b and G of ``gyro - K omega_ref = b + G force_ref`` from static steps.

    ``matrix`` (K) removes the Earth rate; identity when not known yet."""
    n = _check(omega_ref, force_ref, gyro, time)
    k = np.eye(3) if matrix is None else np.asarray(matrix, dtype=float)
    y = gyro - omega_ref @ k.T
    designs, layout = [], []
    for i in range(3):
        cols, names = _g_columns(force_ref, i, full_g)
        designs.append(np.column_stack([np.ones(n), cols]))
        layout.append({f"b{i}": ("b", None), **names})
    fit = fit_ar1(designs, [y[:, i] for i in range(3)], time)
    return _assemble(fit, layout, k, np.zeros((3, 3)), with_matrix=False, with_g=True)


def fit_gyro_dynamic(omega_ref, force_ref, gyro, time, g_sensitivity=None) -> TriadCalibration:
    """K and b of ``gyro - G force_ref = K omega_ref + b`` from rate plateaus."""
    n = _check(omega_ref, force_ref, gyro, time)
    g = np.zeros((3, 3)) if g_sensitivity is None else np.asarray(g_sensitivity, dtype=float)
    x = np.column_stack([omega_ref, np.ones(n)])
    if np.linalg.matrix_rank(x) < 4:
        raise ValueError("the rate plateaus do not turn the IMU about all three axes at two or more rates")
    y = gyro - force_ref @ g.T
    layout = [{f"K{i}0": ("k", 0), f"K{i}1": ("k", 1), f"K{i}2": ("k", 2), f"b{i}": ("b", None)} for i in range(3)]
    fit = fit_ar1([x] * 3, [y[:, i] for i in range(3)], time)
    result = _assemble(fit, layout, np.eye(3), None, with_matrix=True, with_g=False)
    return TriadCalibration(**{**result.__dict__, "g_sensitivity": g})


def fit_gyro(omega_ref, force_ref, gyro, time, full_g: bool = False) -> TriadCalibration:
    """K, b and G of ``gyro = K omega_ref + b + G force_ref`` over static and
    rate steps together (rows of all steps stacked)."""
    n = _check(omega_ref, force_ref, gyro, time)
    designs, layout = [], []
    for i in range(3):
        cols, names = _g_columns(force_ref, i, full_g)
        x = np.column_stack([omega_ref, np.ones(n), cols])
        if np.linalg.matrix_rank(x) < x.shape[1]:
            raise ValueError("the steps do not determine K, b and G together: they need static positions and rates about every axis")
        designs.append(x)
        layout.append({f"K{i}0": ("k", 0), f"K{i}1": ("k", 1), f"K{i}2": ("k", 2), f"b{i}": ("b", None), **names})
    fit = fit_ar1(designs, [gyro[:, i] for i in range(3)], time)
    return _assemble(fit, layout, np.eye(3), np.zeros((3, 3)), with_matrix=True, with_g=True)
