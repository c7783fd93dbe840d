"""Acceptance limits files (``reports/limits/*.yaml``) and their comparisons.

```yaml
limits: tactical-mems          # name
model: tactical MEMS           # the DUT model the limits are for
parameters:
  accel.bias: {compare: GELE, low: -500 mg, high: 500 mg, marginal: 10 %}
  gyro.scale_factor.z: {compare: LE, high: 20000 ppm}
  gyro.noise_density: {compare: LE, high: 0.002 deg/s/sqrt(Hz), required: true}
```

A key names a measurement (``accel.bias.x``) or a group of them
(``accel.bias`` for x, y and z); see :data:`PARAMETERS`. Comparison types as
test sequencers use them: ``GELE`` (low <= v <= high), ``GTLT`` (low < v <
high), ``LE``, ``LT``, ``GE``, ``GT``, and ``EQT`` (|v - nominal| <=
tolerance). ``marginal`` (a quantity in the parameter's unit, or a percentage
of the limit span, of |limit| for one-sided limits) marks a passing value that
close to a limit as marginal. ``required: true`` makes a limit that was not
measured fail the DUT; otherwise it is reported as not measured. Values are
compared in SI and shown in the unit the file uses. Errors name file, line
and field, like procedure errors.
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass
from pathlib import Path

from bench import units as u
from bench.yamlfile import Node, load_file

COMPARES = ("GELE", "GTLT", "LE", "LT", "GE", "GT", "EQT")
_AXES = ("x", "y", "z")
_MIS = ("xy", "xz", "yx", "yz", "zx", "zy")

# group -> (dimension, members, display unit used when the file gives none)
PARAMETERS: dict[str, tuple[u.Dim, tuple[str, ...]]] = {
    "accel.bias": (u.ACCELERATION, _AXES),
    "accel.bias_sigma": (u.ACCELERATION, _AXES),
    "accel.scale_factor": (u.DIMENSIONLESS, _AXES),
    "accel.scale_factor_sigma": (u.DIMENSIONLESS, _AXES),
    "accel.misalignment": (u.ANGLE, _MIS),
    "accel.misalignment_sigma": (u.ANGLE, _MIS),
    "accel.residual": (u.ACCELERATION, _AXES),
    "gyro.bias": (u.RATE, _AXES),
    "gyro.bias_sigma": (u.RATE, _AXES),
    "gyro.scale_factor": (u.DIMENSIONLESS, _AXES),
    "gyro.scale_factor_sigma": (u.DIMENSIONLESS, _AXES),
    "gyro.misalignment": (u.ANGLE, _MIS),
    "gyro.misalignment_sigma": (u.ANGLE, _MIS),
    "gyro.g_sensitivity": (u.G_SENSITIVITY, _AXES),
    "gyro.g_sensitivity_sigma": (u.G_SENSITIVITY, _AXES),
    "gyro.residual": (u.RATE, _AXES),
    "gyro.noise_density": (u.GYRO_NOISE_DENSITY, _AXES),
    "gyro.angle_random_walk": (u.GYRO_NOISE_DENSITY, _AXES),
    "gyro.bias_instability": (u.RATE, _AXES),
    "gyro.gauss_markov_sigma": (u.RATE, _AXES),
    "gyro.gauss_markov_tau": (u.TIME, _AXES),
    "accel.noise_density": (u.ACCEL_NOISE_DENSITY, _AXES),
    "accel.velocity_random_walk": (u.ACCEL_NOISE_DENSITY, _AXES),
    "accel.bias_instability": (u.ACCELERATION, _AXES),
    "accel.gauss_markov_sigma": (u.ACCELERATION, _AXES),
    "accel.gauss_markov_tau": (u.TIME, _AXES),
}


@dataclass(frozen=True)
class Limit:
    """One measurement's limit, SI; ``unit`` and ``unit_factor`` (SI per unit)
    for display. ``marginal`` is an absolute band in SI (0 for none)."""

    name: str
    compare: str
    low: float | None
    high: float | None
    nominal: float | None
    tolerance: float | None
    marginal: float
    required: bool
    unit: str
    unit_factor: float
    where: str

    def evaluate(self, value: float | None) -> tuple[str, float | None]:
        """(outcome, margin): outcome pass / marginal / fail / not measured;
        margin the SI distance to the nearest limit, positive inside."""
        if value is None:
            return ("fail" if self.required else "not measured"), None
        if self.compare == "EQT":
            margin = self.tolerance - abs(value - self.nominal)
            inside = margin >= 0
        else:
            margins, strict = [], self.compare in ("GTLT", "LT", "GT")
            if self.low is not None:
                margins.append(value - self.low)
            if self.high is not None:
                margins.append(self.high - value)
            margin = min(margins)
            inside = margin > 0 if strict else margin >= 0
        if not inside:
            return "fail", margin
        return ("marginal" if margin < self.marginal else "pass"), margin


@dataclass(frozen=True)
class Limits:
    name: str
    model: str
    path: str
    text: str
    limits: tuple[Limit, ...]

    @property
    def sha256(self) -> str:
        return hashlib.sha256(self.text.encode()).hexdigest()


def _unit_of(text: str) -> tuple[str, float]:
    m = re.match(r"^\s*[-+]?[0-9.eE+-]+\s*(.*)$", text)
    unit = m.group(1).strip() if m else ""
    return unit, (u.parse_any(f"1 {unit}").value if unit else 1.0)


def load_limits(path: str | Path) -> Limits:
    root, text = load_file(path)
    root.mapping(["limits", "model", "description", "version", "parameters"], required=["limits", "parameters"])
    out: list[Limit] = []
    seen: dict[str, str] = {}
    for key, node in root["parameters"].items():
        group, members = _resolve(key, node)
        dim = PARAMETERS[group][0]
        for limit in _limit(f"{group}.{{}}", members, dim, node):
            if limit.name in seen:
                raise node.error(f"{limit.name} already has a limit (at {seen[limit.name]})")
            seen[limit.name] = limit.where
            out.append(limit)
    if not out:
        raise root["parameters"].error("no limits given")
    return Limits(root["limits"].text(), root["model"].text() if "model" in root else "", str(path), text, tuple(out))


def _resolve(key: str, node: Node) -> tuple[str, tuple[str, ...]]:
    if key in PARAMETERS:
        return key, PARAMETERS[key][1]
    group, _, member = key.rpartition(".")
    if group in PARAMETERS and member in PARAMETERS[group][1]:
        return group, (member,)
    import difflib

    names = list(PARAMETERS)
    close = difflib.get_close_matches(group or key, names, n=1)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    raise node.error(f"unknown parameter {key!r}{hint} (see reports/limits.py PARAMETERS or docs/acceptance.md)")


def _limit(template: str, members, dim, node: Node) -> list[Limit]:
    node.mapping(["compare", "low", "high", "nominal", "tolerance", "marginal", "required"], required=["compare"])
    compare = node["compare"].choice(COMPARES)
    need = {"GELE": ("low", "high"), "GTLT": ("low", "high"), "LE": ("high",), "LT": ("high",), "GE": ("low",),
            "GT": ("low",), "EQT": ("nominal", "tolerance")}[compare]
    for field in ("low", "high", "nominal", "tolerance"):
        if field in node and field not in need:
            raise node[field].error(f"{compare} does not use '{field}' (it takes {', '.join(need)})")
    for field in need:
        if field not in node:
            raise node.error(f"{compare} needs '{field}'")
    values = {f: node[f].quantity(dim) for f in need}
    unit, factor = _unit_of(values[need[0]].text)
    si = {f: q.value for f, q in values.items()}
    if compare in ("GELE", "GTLT") and not si["low"] < si["high"]:
        raise node["high"].error("'high' must be above 'low'")
    if compare == "EQT" and si["tolerance"] < 0:
        raise node["tolerance"].error("the tolerance cannot be negative")
    marginal = 0.0
    if "marginal" in node:
        m = node["marginal"]
        text = m.text().strip()
        if text.endswith("%"):
            fraction = m.si(u.DIMENSIONLESS)
            if not 0 <= fraction < 0.5:
                raise m.error("a marginal band is between 0 % and 50 % of the limit span")
            if compare in ("GELE", "GTLT"):
                span = si["high"] - si["low"]
            elif compare == "EQT":
                span = si["tolerance"]
            else:
                span = abs(si.get("high", si.get("low")))
            marginal = fraction * span
        else:
            marginal = m.si(dim)
            if marginal < 0:
                raise m.error("the marginal band cannot be negative")
    required = node["required"].boolean() if "required" in node else False
    where = f"{node.file}:{node.line}"
    return [
        Limit(template.format(member), compare, si.get("low"), si.get("high"), si.get("nominal"), si.get("tolerance"),
              marginal, required, unit, factor, where)
        for member in members
    ]
