"""A calibration as a table in the field's units, with 1-sigma."""

from __future__ import annotations

import numpy as np

from analysis.deterministic import Calibration, Residuals
from common import units as u
from reports.calibration_file import session_document, session_notes, thermal_notes

_D, _G0 = u.DEGREE, u.STANDARD_GRAVITY
_AXES = "xyz"


def _pm(value: float, sigma, fmt: str) -> str:
    text = format(value, fmt)
    return f"{text} ± {format(sigma, fmt)}" if sigma is not None else f"{text} (given)"


def _sigma(sigmas, index, factor: float):
    """The sigma in display units; None for a quantity the fit did not estimate
    (no sigma array, or NaN: not estimated, or not in the model)."""
    if sigmas is None or not np.isfinite(sigmas[index]):
        return None
    return sigmas[index] * factor


def _triad_rows(name: str, matrix, matrix_sigma, bias, bias_sigma, bias_factor: float, bias_unit: str, bias_fmt: str):
    rows = []
    for i, ax in enumerate(_AXES):
        rows.append((f"{name} {ax} bias", bias[i] * bias_factor, _sigma(bias_sigma, i, bias_factor), bias_fmt, bias_unit))
    for i, ax in enumerate(_AXES):
        rows.append((f"{name} {ax} scale factor", (matrix[i, i] - 1) * 1e6, _sigma(matrix_sigma, (i, i), 1e6), ".1f", "ppm"))
    for i in range(3):
        for j in range(3):
            if i != j:
                rows.append((f"{name} misalignment {_AXES[i]}{_AXES[j]}", matrix[i, j] * 1e3,
                             _sigma(matrix_sigma, (i, j), 1e3), ".4f", "mrad"))
    return rows


def summary_rows(cal: Calibration) -> list[tuple[str, str, str]]:
    """(parameter, value with 1-sigma or "not estimated", unit and, for a
    parameter the data did not determine, its assumed value and why)."""
    a, g = cal.accelerometer, cal.gyroscope
    rows = _triad_rows("accel", a.matrix, a.matrix_sigma, a.bias, a.bias_sigma, 1e3 / _G0, "mg", ".4f")
    rows += _triad_rows("gyro", g.matrix, g.matrix_sigma, g.bias, g.bias_sigma, 1 / _D, "deg/s", ".5f")
    if g.g_sensitivity is not None:
        gs = g.g_sensitivity * _G0 / _D
        for i in range(3):
            for j in range(3):
                sig = _sigma(g.g_sensitivity_sigma, (i, j), _G0 / _D)
                if i == j or gs[i, j] != 0 or (sig is not None and sig != 0):
                    rows.append((f"gyro g-sensitivity {_AXES[i]}{_AXES[j]}", gs[i, j], sig, ".5f", "deg/s/g"))
    reasons = {n.label: n.reason for n in cal.not_estimated}
    out = []
    for name, value, sigma, fmt, unit in rows:
        if name in reasons:
            out.append((name, "not estimated", f"(assumed {format(value, fmt)} {unit}: {reasons[name]})"))
        else:
            out.append((name, _pm(value, sigma, fmt), unit))
    return out


def linearity_rows(linearity: dict | None, reasons: dict[str, str]) -> list[tuple[str, str, str]]:
    """Rows as :func:`summary_rows` gives them of calibration.json's ``linearity`` block
    (``reasons``: {label: why} of what was not estimated), ppm."""
    rows = []
    blocks = [b for b in (linearity or {}).values() if isinstance(b, dict)]
    if blocks and all(v is None for b in blocks for v in b["asymmetry"] + b["nonlinearity"]):
        why = {r for name, r in reasons.items() if "asymmetry" in name or "nonlinearity" in name}
        return [("scale factor asymmetry, nonlinearity", "not estimated", f"({'; '.join(sorted(why)) or 'not determined'})")]
    for key, triad, unit, factor in (("accelerometer", "accel", "g", 1 / _G0), ("gyroscope", "gyro", "deg/s", 1 / _D)):
        block = (linearity or {}).get(key)
        if block is None:
            continue
        for i, ax in enumerate(_AXES):
            for quantity, label in (("asymmetry", "asymmetry"), ("nonlinearity", "nonlinearity")):
                name = f"{triad} {ax} scale factor {label}"
                value, sigma = block[quantity][i], block[f"{quantity}_sigma"][i]
                if value is None or sigma is None:
                    rows.append((name, "not estimated", f"({reasons.get(name, 'not determined by these steps')})"))
                    continue
                where = f" of full scale ({block['full_scale'][i] * factor:.4g} {unit})" if quantity == "nonlinearity" else ""
                rows.append((name, _pm(value * 1e6, sigma * 1e6, ".1f"), f"ppm{where}"))
    return rows


def format_summary(title: str, cal: Calibration, residuals: Residuals | None = None, document: dict | None = None) -> str:
    """The calibration as printed; ``document`` its calibration.json, for the scale factors'
    asymmetry and nonlinearity and, of a version 2, the temperature it holds the values at."""
    document = document or {}
    thermal = document.get("thermal") if document.get("version", 1) >= 2 else None
    reasons = {n["label"]: n["reason"] for n in document.get("not_estimated", [])}
    rows = summary_rows(cal) + linearity_rows(document.get("linearity"), reasons)
    width = max(len(r[0]) for r in rows)
    session = document.get("session")
    if session:  # a table-less session (analysis/tableless.py)
        lines = [title, f"  {cal.n_static} static sections, {cal.n_dynamic} rotations (a table-less session); "
                 f"gravity {session['gravity_m_s2']:.5f} m/s^2"]
    else:
        lines = [title, f"  {cal.n_static} static positions, {cal.n_dynamic} rate plateaus; "
                 f"error correlation time: accel {_tau(cal.accelerometer.tau)}, gyro {_tau(cal.gyroscope.tau)}"]
    lines += [f"  {note}" for note in thermal_notes(thermal)]
    lines += [f"  {note}" for note in session_notes(session_document(cal))]
    if cal.not_estimated:
        lines.append(f"  {len(cal.not_estimated)} parameter(s) not estimated: the steps do not determine them; "
                     "they keep their assumed values")
    lines += [f"  {name:<{width}}  {value:>28} {unit}" for name, value, unit in rows]
    if residuals is not None:
        lines.append(
            f"  residual RMS over steps, raw -> compensated: accel {np.linalg.norm(residuals.accel_before) * 1e3 / _G0:.3f} -> "
            f"{np.linalg.norm(residuals.accel_after) * 1e3 / _G0:.4f} mg ({residuals.accel_improvement:.2f} % better), "
            f"gyro {np.linalg.norm(residuals.gyro_before) / _D:.4f} -> {np.linalg.norm(residuals.gyro_after) / _D:.5f} deg/s "
            f"({residuals.gyro_improvement:.2f} % better)"
        )
    return "\n".join(lines)


def _tau(tau: float) -> str:
    """A correlation time at the top of the fit's search grid is a bound, not a value."""
    from analysis.least_squares import TAU_GRID

    if tau >= TAU_GRID[-1]:
        return f">= {TAU_GRID[-1]:.3g} s (the search limit: the step errors drift slower than these steps can tell)"
    return f"{tau:.3g} s"
