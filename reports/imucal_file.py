"""imucal's calibration JSON (its ``FerrarisCalibrationInfo``, format 2.0) to and from calibration.json.

imucal calibrates with ``a = R_a^-1 K_a^-1 (a_raw - b_a)`` and ``w = R_g^-1 K_g^-1 (w_raw
- K_ga a - b_g)``: ``K_a``, ``K_g`` diagonal scalings, ``R_a``, ``R_g`` matrices of unit
rows, raw values in ``from_acc_unit`` / ``from_gyr_unit``, calibrated ones in
``acc_unit`` / ``gyr_unit``. So its forward model is ``a_raw = K_a R_a a + b_a``,
``w_raw = K_g R_g w + K_ga a + b_g``, ours (:mod:`analysis.error_model`) with, in SI
(``c`` the unit's factor to SI, ``from`` the raw unit, ``to`` the calibrated one)::

    K_accel = (c_from_acc / c_to_acc) K_a R_a          b_accel = c_from_acc b_a
    K_gyro  = (c_from_gyr / c_to_gyr) K_g R_g          b_gyro  = c_from_gyr b_g
    G       = (c_from_gyr / c_to_acc) K_ga

Back, our K's rows give ``K_a`` (their norms, diagonal) and ``R_a = K_a^-1 K`` (unit
rows), in m/s^2 and deg/s both ways. imucal has no uncertainties: a calibration.json
made from one holds null sigmas, which acceptance treats as not measured. Raw
counts (``a.u.``) have no SI meaning and are refused. docs/tableless.md.
"""

from __future__ import annotations

import json
import math

import numpy as np

from common import units as u
from common.errors import BenchError

IMUCAL_FORMAT = "2.0"
_FIELDS = ("K_a", "R_a", "b_a", "K_g", "R_g", "K_ga", "b_g")


def _factor(doc: dict, key: str, dim) -> float:
    unit = doc.get(key)
    try:
        return u.parse_quantity(f"1 {unit}", dim).value
    except Exception:  # noqa: BLE001 - any unit the parser does not take is named the same way
        raise BenchError(f"imucal calibration: {key} {unit!r} is not a unit of {u.DIMENSION_NAMES[dim].split(' such')[0]}"
                         + (" (raw counts have no SI meaning: calibrate data already in physical units)"
                            if unit == "a.u." else "")) from None


def from_imucal(doc: dict, dut: str, software_version: str) -> dict:
    """calibration.json (version 1) of an imucal Ferraris calibration document."""
    version = str(doc.get("_format_version"))
    if doc.get("cal_type") not in ("Ferraris", "Turntable") or version.split(".")[0] != IMUCAL_FORMAT.split(".")[0]:
        raise BenchError(f"not an imucal Ferraris calibration of format {IMUCAL_FORMAT.split('.')[0]}.x (cal_type "
                         f"{doc.get('cal_type')!r}, _format_version {doc.get('_format_version')!r})")
    try:
        m = {f: np.array(doc[f], dtype=float) for f in _FIELDS}
    except (KeyError, TypeError, ValueError) as exc:
        raise BenchError(f"imucal calibration: {exc} is missing or not numbers") from None
    shapes = {"b_a": (3,), "b_g": (3,)}
    for f, value in m.items():
        if value.shape != shapes.get(f, (3, 3)) or not np.all(np.isfinite(value)):
            raise BenchError(f"imucal calibration: {f} is not a finite {'vector of 3' if f in shapes else '3x3 matrix'}")
    fa, ta = _factor(doc, "from_acc_unit", u.ACCELERATION), _factor(doc, "acc_unit", u.ACCELERATION)
    fg, tg = _factor(doc, "from_gyr_unit", u.RATE), _factor(doc, "gyr_unit", u.RATE)
    from reports.calibration_file import FORMAT, MODEL, UNITS

    doc_out = {
        "format": FORMAT, "version": 1, "dut": dut, "run_id": "imucal", "software_version": software_version,
        "model": MODEL, "units": UNITS, "converted_from": f"imucal {doc['cal_type']}CalibrationInfo {IMUCAL_FORMAT}: "
                                                          f"{doc.get('comment') or 'no comment'} (no uncertainties)",
        "accelerometer": {"bias": (fa * m["b_a"]).tolist(), "matrix": (fa / ta * m["K_a"] @ m["R_a"]).tolist(),
                          "bias_sigma": None, "matrix_sigma": None},
        "gyroscope": {"bias": (fg * m["b_g"]).tolist(), "matrix": (fg / tg * m["K_g"] @ m["R_g"]).tolist(),
                      "g_sensitivity": (fg / ta * m["K_ga"]).tolist(), "bias_sigma": None, "matrix_sigma": None,
                      "g_sensitivity_sigma": None},
        "not_estimated": [],
    }
    from analysis.scale_factor_linearity import not_estimated_linearity
    from reports.calibration_file import with_linearity

    why = "not in an imucal calibration"
    return with_linearity(doc_out, not_estimated_linearity("accel", why), not_estimated_linearity("gyro", why))


def _split(k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(diagonal scaling, matrix of unit rows) whose product is ``k``."""
    norms = np.linalg.norm(k, axis=1)
    return np.diag(norms), k / norms[:, None]


def to_imucal(doc: dict) -> dict:
    """imucal's Ferraris calibration document of a calibration.json (m/s^2 and deg/s in and out)."""
    if doc.get("version", 1) >= 2:
        raise BenchError("a calibration over temperature (calibration.json version 2) has no imucal equivalent")
    a, g = doc["accelerometer"], doc["gyroscope"]
    deg = 180.0 / math.pi
    k_a, r_a = _split(np.array(a["matrix"], dtype=float))
    k_g, r_g = _split(np.array(g["matrix"], dtype=float))
    gs = np.zeros((3, 3)) if g.get("g_sensitivity") is None else np.array(g["g_sensitivity"], dtype=float)
    return {"acc_unit": "m/s^2", "gyr_unit": "deg/s", "from_acc_unit": "m/s^2", "from_gyr_unit": "deg/s",
            "comment": f"bench calibration of DUT {doc.get('dut')}, run {doc.get('run_id')}",
            "K_a": k_a.tolist(), "R_a": r_a.tolist(), "b_a": list(map(float, a["bias"])),
            "K_g": k_g.tolist(), "R_g": r_g.tolist(), "K_ga": (gs * deg).tolist(),
            "b_g": [float(x) * deg for x in g["bias"]], "cal_type": "Ferraris", "_format_version": IMUCAL_FORMAT}


def read_json(path) -> dict:
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except OSError as exc:
        raise BenchError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    except ValueError as exc:
        raise BenchError(f"{path}: not JSON ({exc})") from None
