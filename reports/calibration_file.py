"""``calibration.json`` and its C header: the design's contract for a DUT's calibration.

```
{"format": "bench-calibration", "version": 1, "dut": ..., "run_id": ..., "software_version": ...,
 "model": ..., "units": {...},
 "accelerometer": {"bias", "matrix", "bias_sigma", "matrix_sigma"},
 "gyroscope": {"bias", "matrix", "g_sensitivity", "bias_sigma", "matrix_sigma", "g_sensitivity_sigma"},
 "not_estimated": [{"parameter", "label", "triad", "field", "index", "assumed", "reason"}, ...],
 "sessions": {"sessions", "accelerometer": {"bias_offset", "bias_offset_sigma"}, "gyroscope": {...}}}
```

Version 2 is a calibration over temperature (:mod:`analysis.thermal_calibration`):
the blocks above hold K, b and G at the reference temperature ``T0``, and

```
"thermal": {"reference_degC", "valid_range_degC": [low, high], "model", "order_set_by_procedure",
            "accelerometer": {"order", "matrix_temp", "bias_temp", "matrix_temp_sigma", "bias_temp_sigma", "order_tests"},
            "gyroscope": {...}}
```

``matrix_temp[j-1]`` (3x3) and ``bias_temp[j-1]`` (3) are the coefficients of
``(T - T0)^j`` per degC^j, j = 1..order, ``T`` the IMU's reported internal
temperature; outside ``valid_range_degC`` the polynomials are extrapolations.
Not-estimated coefficients are listed with ``field`` ``matrix_temp`` or
``bias_temp`` and their index in those arrays. A room-temperature
calibration stays version 1 (a reader of version 1 would apply a version-2
file's K and b at every temperature, so the version says it cannot).

SI units (m/s^2, rad/s, rad/s per m/s^2); ``matrix`` is K in ``output = K @ true
+ bias (+ G @ specific_force)``. A parameter the data did not determine keeps
its assumed value (identity, zero), its sigma is ``null`` and
``not_estimated`` says why; a sigma array none of whose elements was
estimated is ``null`` as a whole (as version 1 always wrote the gyro K of a
static-only calibration). ``model``, ``units``, ``not_estimated`` and ``sessions`` are
additions within version 1: a reader of the earlier files ignores them.
``linearity`` (an addition within version 1 too) holds each triad's
scale-factor asymmetry and nonlinearity (:mod:`analysis.scale_factor_linearity`):

```
"linearity": {"definition",
              "accelerometer": {"asymmetry", "asymmetry_sigma", "nonlinearity", "nonlinearity_sigma",
                                "full_scale", "at_input"},
              "gyroscope": {...}}
```

three values each (null: not estimated, ``not_estimated`` says why, with
``field`` ``scale_factor_asymmetry`` or ``scale_factor_nonlinearity``);
asymmetry and nonlinearity dimensionless (nonlinearity of the full-scale
output), ``full_scale`` the largest input tested and ``at_input`` the input
of the largest deviation, SI. The compensation does not use them.
``sessions`` is there only for a resumed hardware run: ``bias`` is then the
last session's and ``bias_offset[k]`` (one row per earlier session) the
bias of session ``sessions[k]`` minus it (:mod:`analysis.calibration`).
docs/calibration.md has the details.

:func:`write_calibration` writes ``calibration.json`` and ``calibration.h``
together, each atomically (:mod:`common.files`).
"""

from __future__ import annotations

import json
import re
import zlib
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from analysis.deterministic import Calibration
from analysis.error_model import ImuErrorModel, ThermalErrors
from analysis.scale_factor_linearity import TriadLinearity
from common import units as u
from common.files import json_text, write_json_atomic, write_text_atomic
from common.names import safe_filename

if TYPE_CHECKING:  # for the annotation only: the writers of version 1 need none of the thermal fit
    from analysis.thermal_calibration import ThermalCalibration

FORMAT, VERSION = "bench-calibration", 2  # the newest version read; written: 1, or 2 over temperature
THERMAL_MODEL = "K(T) = matrix + sum_j matrix_temp[j-1] (T - T0)^j; bias(T) = bias + sum_j bias_temp[j-1] (T - T0)^j"
MODEL = "output = K @ true + bias (+ G @ specific_force for the gyroscope)"
UNITS = {
    "accelerometer": {"bias": "m/s^2", "matrix": "1", "true": "specific force, m/s^2"},
    "gyroscope": {"bias": "rad/s", "matrix": "1", "g_sensitivity": "rad/s per m/s^2", "true": "angular rate, rad/s",
                  "specific_force": "m/s^2"},
    "frame": "IMU body frame as printed on the unit; rows of K are sensor axes",
    "scale_factor_ppm": "(K[i][i] - 1) * 1e6", "misalignment_mrad": "K[i][j] * 1e3",
}
_TRIADS = (("accelerometer", "accel"), ("gyroscope", "gyro"))


def _sigma_list(x):
    """Sigmas as JSON: NaN (not estimated) as null, and null for the whole when none was estimated."""
    if x is None:
        return None
    x = np.asarray(x, dtype=float)
    if np.isnan(x).all():
        return None
    return [None if np.isnan(v) else float(v) for v in x] if x.ndim == 1 else [_sigma_list(row) or [None] * 3 for row in x]


def _list(x):
    return None if x is None else np.asarray(x, dtype=float).tolist()


def calibration_document(cal: Calibration, dut: str, run_id: str, software_version: str) -> dict:
    a, g = cal.accelerometer, cal.gyroscope
    return {
        "format": FORMAT, "version": 1, "dut": dut, "run_id": run_id, "software_version": software_version,
        "model": MODEL, "units": UNITS,
        "accelerometer": {"bias": _list(a.bias), "matrix": _list(a.matrix), "bias_sigma": _sigma_list(a.bias_sigma),
                          "matrix_sigma": _sigma_list(a.matrix_sigma)},
        "gyroscope": {"bias": _list(g.bias), "matrix": _list(g.matrix), "g_sensitivity": _list(g.g_sensitivity),
                      "bias_sigma": _sigma_list(g.bias_sigma), "matrix_sigma": _sigma_list(g.matrix_sigma),
                      "g_sensitivity_sigma": _sigma_list(g.g_sensitivity_sigma)},
        "not_estimated": [
            {"parameter": n.name, "label": n.label, "triad": key, "field": n.field, "index": list(n.index), "assumed": n.assumed,
             "reason": n.reason}
            for key, triad in (("accelerometer", a), ("gyroscope", g)) for n in triad.not_estimated
        ],
    } | session_document(cal)


def thermal_document(cal: ThermalCalibration, dut: str, run_id: str, software_version: str,
                     order_set: bool = False) -> dict:
    """calibration.json version 2 of a calibration over temperature (see the module doc);
    ``order_set``: its order was the procedure's, not the data's."""
    doc = calibration_document(cal.at_reference(), dut, run_id, software_version)
    block = {"reference_degC": cal.reference, "valid_range_degC": list(cal.range), "model": THERMAL_MODEL,
             "order_set_by_procedure": order_set}
    for key, triad in (("accelerometer", cal.accelerometer), ("gyroscope", cal.gyroscope)):
        block[key] = {"order": triad.order, "matrix_temp": _list(triad.matrix[1:]), "bias_temp": _list(triad.bias[1:]),
                      "matrix_temp_sigma": [_sigma_list(m) or [[None] * 3] * 3 for m in triad.matrix_sigma[1:]],
                      "bias_temp_sigma": [_sigma_list(b) or [None] * 3 for b in triad.bias_sigma[1:]],
                      "order_tests": [{"order": k, "statistic": stat, "threshold": limit, "dof": dof}
                                      for k, stat, limit, dof in triad.order_tests]}
        doc["not_estimated"] += [
            {"parameter": n.name, "label": n.label, "triad": key, "field": f"{n.field}_temp", "index": [n.index[0] - 1, *n.index[1:]],
             "assumed": n.assumed, "reason": n.reason}
            for n in triad.not_estimated if n.field in ("matrix", "bias") and n.index[0] > 0]
    return doc | {"version": 2, "thermal": block}


LINEARITY_DEFINITION = ("IEEE Std 952-1997 / 1293-2018: asymmetry (SF+ - SF-) / mean, each the least-squares slope about "
                        "the zero-input output over inputs of one sign; nonlinearity the largest deviation from the "
                        "least-squares straight line over the inputs tested, of the full-scale output (slope x full_scale)")
_LINEARITY_FIELDS = ("asymmetry", "asymmetry_sigma", "nonlinearity", "nonlinearity_sigma", "full_scale", "at_input")


def with_linearity(doc: dict, accel: TriadLinearity, gyro: TriadLinearity) -> dict:
    """``doc`` with its ``linearity`` block and the linearity's not-estimated entries (see the module doc)."""
    block: dict = {"definition": LINEARITY_DEFINITION}
    added = []
    for key, triad in (("accelerometer", accel), ("gyroscope", gyro)):
        block[key] = {f: [None if a is None else float(getattr(a, f)) for a in triad.axes] for f in _LINEARITY_FIELDS}
        added += [{"parameter": n.name, "label": n.label, "triad": key, "field": n.field, "index": list(n.index),
                   "assumed": None, "reason": n.reason} for n in triad.not_estimated]
    return doc | {"linearity": block, "not_estimated": doc["not_estimated"] + added}


def session_document(cal: Calibration) -> dict:
    """``{"sessions": ...}`` of calibration.json for a calibration over several sessions, else {}."""
    a, g = cal.accelerometer, cal.gyroscope
    if a.bias_offset is None and g.bias_offset is None:
        return {}
    out = {"sessions": list(a.sessions or g.sessions)}
    for key, triad in (("accelerometer", a), ("gyroscope", g)):
        if triad.bias_offset is not None:
            out[key] = {"bias_offset": _list(triad.bias_offset),
                        "bias_offset_sigma": [_sigma_list(row) or [None] * 3 for row in triad.bias_offset_sigma]}
    return {"sessions": out}


def session_notes(doc: dict) -> list[str]:
    """What a calibration over several sessions means, and each earlier
    session's bias offset that exceeds 3 sigma, in mg and deg/s."""
    sessions = doc.get("sessions")
    if not sessions:
        return []
    last = sessions["sessions"][-1]
    notes = [f"the run was recorded in {len(sessions['sessions'])} sessions (resumed): each session has its own biases "
             f"(the IMU may have been switched off and on); the biases given are session {last}'s"]
    for key, unit, factor in (("accelerometer", "mg", 1e3 / u.STANDARD_GRAVITY), ("gyroscope", "deg/s", 1.0 / u.DEGREE)):
        for session, values, sigmas in zip(sessions["sessions"], sessions.get(key, {}).get("bias_offset", []),
                                           sessions.get(key, {}).get("bias_offset_sigma", [])):
            moved = [f"{axis} {v * factor:+.4g} ± {e * factor:.2g} {unit}" for axis, v, e in zip("xyz", values, sigmas)
                     if e is not None and abs(v) > 3 * e]
            if moved:
                notes.append(f"{key} bias in session {session} differed from session {last}'s beyond 3 sigma: "
                             + ", ".join(moved))
    return notes


def thermal_notes(thermal: dict | None) -> list[str]:
    """What a calibration over temperature (calibration.json's ``thermal`` block) means for the values shown."""
    if not thermal:
        return []
    lo, hi = thermal["valid_range_degC"]
    orders = ", ".join(f"{short} {thermal[key]['order']}" for key, short in (("accelerometer", "accel"), ("gyroscope", "gyro")))
    return [f"over temperature: DUT at {lo:.1f} to {hi:.1f} degC (the valid range); polynomial order {orders} "
            f"({'set by the procedure' if thermal.get('order_set_by_procedure') else 'chosen by the data'}); "
            f"the values below are at {thermal['reference_degC']:g} degC, "
            "the temperature coefficients are in calibration.json"]


def write_calibration(folder: str | Path, doc: dict) -> tuple[Path, Path]:
    """``FOLDER/SAFE_SERIAL/calibration.json`` and ``calibration.h`` (the header
    carries the CRC-32 of exactly this JSON text); returns both paths."""
    folder = Path(folder) / safe_filename(str(doc["dut"]))
    json_path = write_json_atomic(folder / "calibration.json", doc)
    return json_path, write_text_atomic(folder / "calibration.h", c_header(doc))


def read_calibration(path: str | Path) -> ImuErrorModel:
    """The deterministic model of a calibration.json, for :func:`analysis.error_model.compensate`."""
    doc = json.loads(Path(path).read_text(encoding="utf-8"))
    if doc.get("format") != FORMAT or doc.get("version", 0) > VERSION:
        raise ValueError(f"{path}: not a {FORMAT} file of version {VERSION} or older")
    return model_from_document(doc)


def model_from_document(doc: dict) -> ImuErrorModel:
    """The deterministic error model a calibration document describes."""
    a, g = doc["accelerometer"], doc["gyroscope"]
    th = doc.get("thermal") if doc.get("version", 1) >= 2 else None
    thermal = None if th is None else ThermalErrors(
        float(th["reference_degC"]), th["accelerometer"]["matrix_temp"], th["accelerometer"]["bias_temp"],
        th["gyroscope"]["matrix_temp"], th["gyroscope"]["bias_temp"])
    return ImuErrorModel(accel_matrix=a["matrix"], accel_bias=a["bias"], gyro_matrix=g["matrix"], gyro_bias=g["bias"],
                         g_sensitivity=g["g_sensitivity"] if g.get("g_sensitivity") is not None else np.zeros((3, 3)),
                         thermal=thermal)


def _c_comment(text) -> str:
    """``text`` safe inside a C comment: printable ASCII, no comment end."""
    return "".join(c if " " <= c <= "~" else "?" for c in str(text)).replace("/*", "/ *").replace("*/", "* /")


def _c_number(x: float, single: bool) -> str:
    """A C floating literal: 17 significant digits for double (exact), 9 and ``f`` for float."""
    text = f"{x:.9g}" if single else f"{x:.17g}"
    return text + ("" if any(c in text for c in ".e") else ".0") + ("f" if single else "")


def c_prefix(dut: str) -> str:
    """The C name prefix of a DUT's constants: ``BENCH_`` and its serial's safe
    file name in upper case, other characters as ``_`` (``SIM-0001`` -> ``BENCH_SIM_0001``)."""
    return "BENCH_" + re.sub(r"[^A-Za-z0-9]", "_", safe_filename(str(dut))).upper()


def calibration_crc32(doc: dict) -> int:
    """CRC-32 (IEEE 802.3, as zlib and most firmware libraries compute it) of
    the document's ``calibration.json`` text, UTF-8."""
    return zlib.crc32(json_text(doc).encode("utf-8"))


def c_header(doc: dict) -> str:
    """A C header with a calibration's matrices and biases, SI, for firmware.

    Every name starts with :func:`c_prefix` so that the headers of several
    DUTs can be included in one translation unit; each array comes as
    ``double`` and as ``float`` (suffix ``_F``). ``PREFIX_FORMAT_VERSION`` and
    ``PREFIX_CRC32`` (:func:`calibration_crc32`) let firmware check that it
    holds the calibration it was given; the include guard holds the CRC too,
    so two DUTs whose prefixes collide fail to compile instead of one header
    being skipped. Parameters that were not estimated are listed in the
    opening comment. Compensation: ``f = K_A_INV (a - B_A)``, ``w = K_G_INV (g - B_G - G_SENS f)``."""
    prefix, crc = c_prefix(doc["dut"]), calibration_crc32(doc)
    a, g = doc["accelerometer"], doc["gyroscope"]
    gs = g["g_sensitivity"] if g.get("g_sensitivity") is not None else np.zeros((3, 3))
    arrays = [("K_A", a["matrix"]), ("K_A_INV", np.linalg.inv(a["matrix"])), ("B_A", a["bias"]),
              ("K_G", g["matrix"]), ("K_G_INV", np.linalg.inv(g["matrix"])), ("B_G", g["bias"]), ("G_SENS", gs)]
    symbol = {("accelerometer", "matrix"): "K_A", ("accelerometer", "bias"): "B_A", ("gyroscope", "matrix"): "K_G",
              ("gyroscope", "bias"): "B_G", ("gyroscope", "g_sensitivity"): "G_SENS"}

    def array(name, value, single: bool):
        v = np.asarray(value, dtype=float)
        decl = f"static const {'float' if single else 'double'} {prefix}_{name}{'_F' if single else ''}"
        if v.ndim == 1:
            return f"{decl}[3] = {{{', '.join(_c_number(x, single) for x in v)}}};"
        rows = ",\n    ".join("{" + ", ".join(_c_number(x, single) for x in row) + "}" for row in v)
        return f"{decl}[3][3] = {{\n    {rows}\n}};"

    th = doc.get("thermal") if doc.get("version", 1) >= 2 else None
    for key, short in (("accelerometer", "A"), ("gyroscope", "G")):
        symbol[key, "matrix_temp"], symbol[key, "bias_temp"] = f"K_{short}_T", f"B_{short}_T"
    missing = [f" *   {_c_comment(n['label'])}: {prefix}_{symbol[n['triad'], n['field']]}"
               f"{''.join(f'[{i}]' for i in n['index'])} = {n['assumed']:g} assumed: {_c_comment(n['reason'])}"
               for n in doc.get("not_estimated", []) if (n["triad"], n["field"]) in symbol]  # not the linearity's: not in it
    guard = f"{prefix}_CALIBRATION_{crc:08X}_H"
    return "\n".join([
        f"/* IMU calibration of DUT {_c_comment(doc['dut'])}, run {_c_comment(doc['run_id'])}, "
        f"bench {_c_comment(doc['software_version'])}.",
        " * SI units: specific force m/s^2, angular rate rad/s, body frame.",
        " * Model: a = K_A f + B_A;  g = K_G w + B_G + G_SENS f.",
        " * Compensation: f = K_A_INV (a - B_A);  w = K_G_INV (g - B_G - G_SENS f).",
        f" * Every name is prefixed {prefix}_; *_F are the float versions of the double arrays.",
        f" * {prefix}_CRC32 is the CRC-32 (IEEE, as zlib) of the calibration.json written with this header.",
        *([" * NOT ESTIMATED (the data did not determine them; they hold their assumed values):", *missing]
          if missing else [" * Every parameter was estimated."]),
        " */",
        f"#ifndef {guard}", f"#define {guard}", "",
        f"#define {prefix}_FORMAT_VERSION {int(doc['version'])}", f"#define {prefix}_CRC32 0x{crc:08X}UL", "",
        *[array(name, value, False) for name, value in arrays], "",
        *[array(name, value, True) for name, value in arrays], "",
        *(_c_thermal(prefix, th) if th else []),
        f"#endif /* {guard} */", "",
    ])


def _c_thermal(prefix: str, th: dict) -> list[str]:
    """The temperature coefficients (double) and ``PREFIX_compensate``, which evaluates K(T)
    and b(T) at the IMU's temperature and inverts the model (Cramer's rule: K is near I)."""
    lines = [f"/* Over temperature: K(T) = K + sum_j K_T[j-1] (T - T0)^j, b(T) likewise, T in degC, valid "
             f"{_c_number(th['valid_range_degC'][0], False)} to {_c_number(th['valid_range_degC'][1], False)} degC. */",
             f"#define {prefix}_T0 {_c_number(th['reference_degC'], False)}",
             f"#define {prefix}_T_MIN {_c_number(th['valid_range_degC'][0], False)}",
             f"#define {prefix}_T_MAX {_c_number(th['valid_range_degC'][1], False)}"]
    body = []
    for key, short, out in (("accelerometer", "A", "ka, ba"), ("gyroscope", "G", "kg, bg")):
        order = int(th[key]["order"])
        lines.append(f"#define {prefix}_ORDER_{short} {order}")
        if order == 0:
            continue
        k_rows = ",\n    ".join("{" + ", ".join("{" + ", ".join(_c_number(x, False) for x in row) + "}" for row in m) + "}"
                                for m in th[key]["matrix_temp"])
        b_rows = ",\n    ".join("{" + ", ".join(_c_number(x, False) for x in v) + "}" for v in th[key]["bias_temp"])
        lines += [f"static const double {prefix}_K_{short}_T[{order}][3][3] = {{\n    {k_rows}\n}};",
                  f"static const double {prefix}_B_{short}_T[{order}][3] = {{\n    {b_rows}\n}};"]
        k, b = out.split(", ")
        body += [f"    for (n = 0, p = 1.0; n < {prefix}_ORDER_{short}; n++) {{",
                 "        p *= dt;",
                 "        for (i = 0; i < 3; i++) {",
                 f"            {b}[i] += {prefix}_B_{short}_T[n][i] * p;",
                 f"            for (j = 0; j < 3; j++) {k}[i][j] += {prefix}_K_{short}_T[n][i][j] * p;",
                 "        }", "    }"]
    return lines + [
        "",
        f"static inline void {prefix}_solve3(double m[3][3], const double y[3], double x[3])",
        "{",
        "    double d = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])",
        "             + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);",
        "    int c, r;",
        "    for (c = 0; c < 3; c++) {",
        "        double a[3][3];",
        "        for (r = 0; r < 3; r++) {",
        "            a[r][0] = c == 0 ? y[r] : m[r][0]; a[r][1] = c == 1 ? y[r] : m[r][1]; a[r][2] = c == 2 ? y[r] : m[r][2];",
        "        }",
        "        x[c] = (a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1]) - a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0])",
        "                + a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0])) / d;",
        "    }",
        "}",
        "",
        "/* f (m/s^2) and w (rad/s) from raw a and g at the IMU's temperature t_degC; returns 0, or -1 when",
        " * t_degC is outside the valid range (the result is then an extrapolation). */",
        f"static inline int {prefix}_compensate(const double a[3], const double g[3], double t_degC, double f[3], double w[3])",
        "{",
        f"    double dt = t_degC - {prefix}_T0, p, ka[3][3], ba[3], kg[3][3], bg[3], r[3];",
        "    int i, j, n;",
        "    (void)p; (void)n;",
        "    for (i = 0; i < 3; i++) {",
        f"        ba[i] = {prefix}_B_A[i]; bg[i] = {prefix}_B_G[i];",
        f"        for (j = 0; j < 3; j++) {{ ka[i][j] = {prefix}_K_A[i][j]; kg[i][j] = {prefix}_K_G[i][j]; }}",
        "    }",
        *body,
        "    for (i = 0; i < 3; i++) r[i] = a[i] - ba[i];",
        f"    {prefix}_solve3(ka, r, f);",
        f"    for (i = 0; i < 3; i++) r[i] = g[i] - bg[i] - ({prefix}_G_SENS[i][0] * f[0] + {prefix}_G_SENS[i][1] * f[1]"
        f" + {prefix}_G_SENS[i][2] * f[2]);",
        f"    {prefix}_solve3(kg, r, w);",
        f"    return (t_degC < {prefix}_T_MIN || t_degC > {prefix}_T_MAX) ? -1 : 0;",
        "}",
        "",
    ]
