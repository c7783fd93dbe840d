"""Every quantity acceptance can limit, declared once: its name, dimension,
display unit, meaning and how it is taken from a stored result.

A measurement is ``GROUP.MEMBER`` (``gyro.scale_factor.z``,
``accel.misalignment.xy``, ``gyro.bias_instability.x``). Limits files name
groups or measurements (:mod:`reports.limits`), acceptance takes their values
from the calibration and noise documents with :func:`values_of_calibration`
and :func:`values_of_noise` (:mod:`reports.acceptance`), the certificate
shows them in the group's display unit (:mod:`reports.html_report`). Values
SI: m/s^2, rad/s, rad, rad/s per m/s^2, s; scale factor as K[i][i] - 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from common import units as u

CALIBRATION, NOISE = "calibration", "noise"
AXES = ("x", "y", "z")
PAIRS = ("xy", "xz", "yx", "yz", "zx", "zy")
_TRIADS = {"accel": "accelerometer", "gyro": "gyroscope"}

Value = tuple[float | None, float | None, str]  # (value SI or None, its sigma SI or None, why there is none)


@dataclass(frozen=True)
class Group:
    """A group of measurements, one per member (axis or axis pair).

    ``analysis`` measures it; ``nonnegative`` a quantity non-negative by
    nature (a sigma, a residual, a noise term), which gives a one-sided limit
    a tolerance zone from 0; ``unit`` the display unit where the limits name
    none; ``term`` the noise document's term it is taken from."""

    dim: u.Dim
    members: tuple[str, ...]
    analysis: str
    meaning: str
    unit: str
    nonnegative: bool = False
    term: str = ""


def _sigma_of(group: str, meaning: str, unit: str) -> Group:
    g = GROUPS[group]
    return Group(g.dim, g.members, CALIBRATION, f"standard uncertainty of the {meaning}", unit, True)


GROUPS: dict[str, Group] = {
    "accel.bias": Group(u.ACCELERATION, AXES, CALIBRATION, "accelerometer bias", "mg"),
    "accel.scale_factor": Group(u.DIMENSIONLESS, AXES, CALIBRATION, "accelerometer scale factor error, K[i][i] - 1", "ppm"),
    "accel.misalignment": Group(u.ANGLE, PAIRS, CALIBRATION, "accelerometer misalignment, K[i][j]", "mrad"),
    "accel.residual": Group(u.ACCELERATION, AXES, CALIBRATION, "RMS accelerometer error over the steps after compensation",
                            "mg", True),
    "gyro.bias": Group(u.RATE, AXES, CALIBRATION, "gyro bias", "deg/h"),
    "gyro.scale_factor": Group(u.DIMENSIONLESS, AXES, CALIBRATION, "gyro scale factor error, K[i][i] - 1", "ppm"),
    "gyro.misalignment": Group(u.ANGLE, PAIRS, CALIBRATION, "gyro misalignment, K[i][j]", "mrad"),
    "gyro.g_sensitivity": Group(u.G_SENSITIVITY, AXES, CALIBRATION, "gyro g-sensitivity, G[i][i]", "deg/h/g"),
    "gyro.residual": Group(u.RATE, AXES, CALIBRATION, "RMS gyro error over the steps after compensation", "deg/h", True),
    "accel.scale_factor_asymmetry": Group(u.DIMENSIONLESS, AXES, CALIBRATION, "accelerometer scale factor asymmetry "
                                          "(SF+ - SF-) / mean (IEEE 1293)", "ppm"),
    "accel.scale_factor_nonlinearity": Group(u.DIMENSIONLESS, AXES, CALIBRATION, "accelerometer scale factor nonlinearity, "
                                             "largest deviation from the straight line, of full scale (IEEE 1293)", "ppm", True),
    "gyro.scale_factor_asymmetry": Group(u.DIMENSIONLESS, AXES, CALIBRATION, "gyro scale factor asymmetry (SF+ - SF-) / mean "
                                         "(IEEE 952)", "ppm"),
    "gyro.scale_factor_nonlinearity": Group(u.DIMENSIONLESS, AXES, CALIBRATION, "gyro scale factor nonlinearity, largest "
                                            "deviation from the straight line, of full scale (IEEE 952)", "ppm", True),
    "accel.bias_temperature_coefficient": Group(u.per_temperature(u.ACCELERATION, 1), AXES, CALIBRATION,
                                                "accelerometer bias's first-order temperature coefficient about T0", "mg/K"),
    "accel.scale_factor_temperature_coefficient": Group(u.per_temperature(u.DIMENSIONLESS, 1), AXES, CALIBRATION,
                                                        "accelerometer scale factor's first-order temperature coefficient "
                                                        "about T0", "ppm/K"),
    "gyro.bias_temperature_coefficient": Group(u.per_temperature(u.RATE, 1), AXES, CALIBRATION,
                                               "gyro bias's first-order temperature coefficient about T0", "deg/h/K"),
    "gyro.scale_factor_temperature_coefficient": Group(u.per_temperature(u.DIMENSIONLESS, 1), AXES, CALIBRATION,
                                                       "gyro scale factor's first-order temperature coefficient about T0",
                                                       "ppm/K"),
    "gyro.noise_density": Group(u.GYRO_NOISE_DENSITY, AXES, NOISE, "white rate noise density", "deg/s/sqrt(Hz)", True,
                                "noise_density"),
    "gyro.angle_random_walk": Group(u.GYRO_NOISE_DENSITY, AXES, NOISE, "angle random walk N (IEEE 952)", "deg/sqrt(h)", True,
                                    "random_walk"),
    "gyro.bias_instability": Group(u.RATE, AXES, NOISE, "bias instability B (flicker)", "deg/h", True, "bias_instability"),
    "gyro.gauss_markov_sigma": Group(u.RATE, AXES, NOISE, "Gauss-Markov bias sigma", "deg/h", True, "gm_sigma"),
    "gyro.gauss_markov_tau": Group(u.TIME, AXES, NOISE, "Gauss-Markov correlation time", "s", True, "gm_tau"),
    "accel.noise_density": Group(u.ACCEL_NOISE_DENSITY, AXES, NOISE, "white acceleration noise density", "ug/sqrt(Hz)", True,
                                 "noise_density"),
    "accel.velocity_random_walk": Group(u.ACCEL_NOISE_DENSITY, AXES, NOISE, "velocity random walk N (IEEE 1293)",
                                        "ug/sqrt(Hz)", True, "random_walk"),
    "accel.bias_instability": Group(u.ACCELERATION, AXES, NOISE, "bias instability B (flicker)", "ug", True,
                                    "bias_instability"),
    "accel.gauss_markov_sigma": Group(u.ACCELERATION, AXES, NOISE, "Gauss-Markov bias sigma", "ug", True, "gm_sigma"),
    "accel.gauss_markov_tau": Group(u.TIME, AXES, NOISE, "Gauss-Markov correlation time", "s", True, "gm_tau"),
}
for _name in ("accel.bias", "accel.scale_factor", "accel.misalignment", "gyro.bias", "gyro.scale_factor",
              "gyro.misalignment", "gyro.g_sensitivity", "accel.scale_factor_asymmetry", "accel.scale_factor_nonlinearity",
              "gyro.scale_factor_asymmetry", "gyro.scale_factor_nonlinearity"):
    GROUPS[f"{_name}_sigma"] = _sigma_of(_name, GROUPS[_name].meaning, GROUPS[_name].unit)


_LINEARITY = {"scale_factor_asymmetry": "asymmetry", "scale_factor_nonlinearity": "nonlinearity"}  # calibration.json's names


_TEMPERATURE = {"bias_temperature_coefficient": "bias", "scale_factor_temperature_coefficient": "scale_factor"}


def _temperature_coefficient(doc: dict, key: str, what: str, i: int) -> Value:
    """A first-order temperature coefficient of calibration.json version 2 (SI per degC), or why there is none."""
    thermal = doc.get("thermal") if doc.get("version", 1) >= 2 else None
    if thermal is None:
        return None, None, "not measured: the calibration is at one temperature (no chamber setpoints to fit it over)"
    block = thermal[key]
    if block["order"] < 1:
        return None, None, ("not estimated: the calibration over temperature kept order 0 for the "
                            f"{key} (no temperature dependence the data could show)")
    if what == "bias":
        return _at(block["bias_temp"][0], i), _at(block["bias_temp_sigma"][0], i), ""
    return _at(block["matrix_temp"][0], i, i), _at(block["matrix_temp_sigma"][0], i, i), ""


def _at(matrix, i: int, j: int | None = None):
    """Element of a (possibly null, possibly null-holding) nested list, as float or None."""
    if matrix is None:
        return None
    x = matrix[i] if j is None else (matrix[i][j] if matrix[i] is not None else None)
    return None if x is None or not math.isfinite(float(x)) else float(x)


def _not_estimated(doc: dict) -> dict[str, str]:
    """{parameter name: reason} of what a calibration document says it did not estimate."""
    found = doc.get("not_estimated") or {}
    if isinstance(found, dict):
        return {str(k): str(v) for k, v in found.items()}
    return {str(e.get("parameter")): str(e.get("reason", "")) for e in found if isinstance(e, dict)}


def values_of_calibration(doc: dict, attrs: dict) -> dict[str, Value]:
    """{measurement: (value SI, sigma SI, note)} of every calibration group
    from one calibration document (calibration.json) and its stored
    attributes (the residuals); a value is None when the calibration did not
    determine it (the note says why)."""
    out: dict[str, Value] = {}
    reasons = _not_estimated(doc)
    for triad, key in _TRIADS.items():
        t = doc[key]
        assumed = f"not estimated: the {key}'s matrix keeps its assumed value" + (" (no rate plateaus)" if triad == "gyro" else "")
        residual = attrs.get(f"{triad}_residual_after")
        for group, g in GROUPS.items():
            if not group.startswith(f"{triad}.") or g.analysis != CALIBRATION or group.endswith("_sigma"):
                continue
            field = group.split(".", 1)[1]
            for m, member in enumerate(g.members):
                name = f"{group}.{member}"
                if field == "residual":
                    if residual is not None:
                        out[name] = (float(np.asarray(residual)[m]), None, "")
                    continue
                i, j = AXES.index(member[0]), AXES.index(member[-1])
                if field in _TEMPERATURE:
                    value, sigma, note = _temperature_coefficient(doc, key, _TEMPERATURE[field], i)
                    found = value is not None and sigma is not None
                    out[name] = (value, sigma, note) if found else (None, None, reasons.get(name) or note or "not estimated")
                    continue
                if field in _LINEARITY:
                    lin = (doc.get("linearity") or {}).get(key)
                    if lin is None:
                        note = "not measured: the calibration was stored by a version without it; run bench analyze again"
                        out[name] = out[f"{group}_sigma.{member}"] = (None, None, reasons.get(name) or note)
                        continue
                    q = _LINEARITY[field]
                    value, sigma = _at(lin.get(q), i), _at(lin.get(f"{q}_sigma"), i)
                elif field == "bias":
                    value, sigma = _at(t.get("bias"), i), _at(t.get("bias_sigma"), i)
                elif field == "g_sensitivity":
                    value, sigma = _at(t.get("g_sensitivity"), i, i), _at(t.get("g_sensitivity_sigma"), i, i)
                else:
                    value, sigma = _at(t.get("matrix"), i, j), _at(t.get("matrix_sigma"), i, j)
                    if field == "scale_factor" and value is not None:
                        value -= 1.0
                sigma_name = f"{group}_sigma.{member}"
                if value is None or sigma is None:
                    out[name] = out[sigma_name] = (None, None, reasons.get(name) or assumed)
                else:
                    out[name], out[sigma_name] = (value, sigma, ""), (sigma, None, "")
    return out


def values_of_noise(doc: dict) -> dict[str, Value]:
    """{measurement: (value SI, sigma SI, note)} of every noise group from one
    noise document (noise.json): a term not found, or not separable from
    another, has no value and says so."""
    out: dict[str, Value] = {}
    for channel, c in doc["channels"].items():
        triad, ax = channel.split("_")
        for group, g in GROUPS.items():
            if not group.startswith(f"{triad}.") or g.analysis != NOISE:
                continue
            name = f"{group}.{ax}"
            e = c["terms_si"].get(g.term) if doc.get("version", 1) >= 2 else None
            if e is None:
                note = "not measured: the noise analysis was stored by an older version; run bench noise RUN.h5 again"
            elif e["status"] == "estimated":
                out[name] = (float(e["value"]), None if e["sigma"] is None else float(e["sigma"]), "")
                continue
            elif e["status"] == "not separable":
                note = f"not measured: the data cannot tell this term apart from {e['partner']}"
            else:
                bound = e.get("upper_95")
                note = "not estimated: the noise analysis found no such term in the data" + (
                    f" (95 % upper bound {bound:.3g} SI)" if bound is not None else "")
            out[name] = (None, None, note)
    return out


def display_unit(measurement: str) -> tuple[str, float]:
    """(display unit, SI per unit) of a measurement name's group ("SI", 1 for a name of none)."""
    g = GROUPS.get(measurement.rsplit(".", 1)[0])
    if g is None:
        return "SI", 1.0
    return g.unit, u.parse_any(f"1 {g.unit}").value
