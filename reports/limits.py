"""Acceptance limits files (``reports/limits/*.yaml``) and their comparisons.

```yaml
limits: tactical-mems          # name
model: tactical MEMS           # the DUT model the limits are for
decision_rule: {rule: guarded, k: 2}   # or: simple (default: guarded, k = 2, ISO 14253-1)
parameters:
  accel.bias: {compare: GELE, low: -500 mg, high: 500 mg, marginal: 10 %}
  gyro.scale_factor.z: {compare: LE, high: 20000 ppm}
  gyro.noise_density: {compare: LE, high: 0.002 deg/s/sqrt(Hz), required: true}
```

A key names a measurement (``accel.bias.x``) or a group of them
(``accel.bias`` for x, y and z); see :data:`reports.measurements.GROUPS`. Comparison types as
test sequencers use them: ``GELE`` (low <= v <= high), ``GTLT`` (low < v <
high), ``LE``, ``LT``, ``GE``, ``GT``, and ``EQT`` (|v - nominal| <=
tolerance). ``marginal`` (a quantity in the parameter's unit, or a percentage
of the limit span, of |limit| for one-sided limits) marks a passing value that
close to a limit as marginal. ``required: true`` makes a limit that was not
measured leave the DUT incomplete even when the procedure does not run the
analysis that measures it. Values are compared in SI and shown in the unit
the file uses. Errors name file, line and field, like procedure errors.

The decision rule (ILAC-G8:2019, ISO 14253-1) says how a value's standard
uncertainty ``u`` enters: ``simple`` compares the value alone; ``guarded``
(the default) puts a guard band ``w = k u`` inside every limit, so a value
passes only when ``value ± w`` lies inside the limits, fails only when it
lies wholly outside, and is otherwise *conditional*. See docs/acceptance.md.
"""

from __future__ import annotations

import hashlib
import math
import re
from dataclasses import dataclass
from pathlib import Path

from common import units as u
from common.names import label_problem
from common.yamlfile import Node, load_file
from reports.measurements import CALIBRATION, GROUPS, Group

COMPARES = ("GELE", "GTLT", "LE", "LT", "GE", "GT", "EQT")

RULES = ("simple", "guarded")
DEFAULT_K = 2.0
TUR_WARNING = 4.0  # a test uncertainty ratio below 4:1 is flagged


@dataclass(frozen=True)
class DecisionRule:
    """How uncertainty enters a decision: ``simple`` or ``guarded`` with guard
    band ``w = k u``; ``k`` is also the coverage factor of the expanded
    uncertainty ``U = k u`` the record states (about 95 % for k = 2)."""

    rule: str = "guarded"
    k: float = DEFAULT_K

    @property
    def coverage(self) -> float:
        """Coverage probability of ``U = k u`` for a normal distribution."""
        return math.erf(self.k / math.sqrt(2.0))

    def to_json(self) -> dict:
        return {"rule": self.rule, "k": self.k, "coverage_probability": round(self.coverage, 4),
                "guard_band": "w = k u" if self.rule == "guarded" else "none",
                "standards": "ILAC-G8:2019, ISO 14253-1:2017"}


@dataclass(frozen=True)
class Verdict:
    """One comparison's result. ``outcome`` pass / conditional / fail;
    ``margin`` the SI distance of the value to the nearest limit (positive
    inside); ``guard`` the guard band w used, SI; ``detail`` says on which
    side of the limit a conditional value lies."""

    outcome: str
    margin: float
    guard: float
    marginal: bool
    detail: str = ""


@dataclass(frozen=True)
class Limit:
    """One measurement's limit, SI; ``unit`` and ``unit_factor`` (SI per unit)
    for display. ``marginal`` is an absolute band in SI (0 for none);
    ``analysis`` names the analysis that measures it."""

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
    analysis: str = CALIBRATION
    nonnegative: bool = False
    uncertain: bool = True  # an estimate that carries a standard uncertainty (not a sigma or a residual itself)

    def margin(self, value: float) -> float:
        """SI distance of ``value`` to the nearest limit, positive inside."""
        if self.compare == "EQT":
            return self.tolerance - abs(value - self.nominal)
        margins = []
        if self.low is not None:
            margins.append(value - self.low)
        if self.high is not None:
            margins.append(self.high - value)
        return min(margins)

    def evaluate(self, value: float, sigma: float | None = None, rule: DecisionRule = DecisionRule("simple")) -> Verdict:
        """Compare a measured ``value`` (SI) with standard uncertainty ``sigma``
        under ``rule``. Without an uncertainty (a sigma or residual, which
        carry none) the guard band is 0 and the rule is the simple one."""
        margin = self.margin(value)
        guard = rule.k * sigma if rule.rule == "guarded" and sigma is not None and math.isfinite(sigma) else 0.0
        strict = self.compare in ("GTLT", "LT", "GT")
        if (margin > guard) if strict else (margin >= guard):
            return Verdict("pass", margin, guard, margin < self.marginal)
        if (margin <= -guard) if strict else (margin < -guard):
            return Verdict("fail", margin, guard, False)
        inside = margin > 0 if strict else margin >= 0
        side = "inside the limits, but the uncertainty band crosses a limit" if inside else \
            "outside the limits, but the uncertainty band reaches inside"
        return Verdict("conditional", margin, guard, False, f"value {side} (guard band w = {rule.k:g} u)")

    @property
    def half_tolerance(self) -> float | None:
        """Half the tolerance zone, SI: the span for two-sided limits, from 0 for a
        one-sided limit on a non-negative quantity; None where there is no zone."""
        if self.compare == "EQT":
            return self.tolerance
        if self.low is not None and self.high is not None:
            return (self.high - self.low) / 2.0
        if self.nonnegative and self.high is not None:
            return self.high / 2.0
        return None

    def tur(self, sigma: float | None, k: float) -> float | None:
        """Test uncertainty ratio: half-tolerance over U = k u (None if either is unknown)."""
        half = self.half_tolerance
        if half is None or sigma is None or not sigma > 0:
            return None
        return half / (k * sigma)


@dataclass(frozen=True)
class Limits:
    name: str
    model: str
    path: str
    text: str
    limits: tuple[Limit, ...]
    rule: DecisionRule = DecisionRule()

    @property
    def sha256(self) -> str:
        return hashlib.sha256(self.text.encode()).hexdigest()


NO_LIMITS = Limits("(none)", "", "", "", ())


def _unit_of(text: str) -> tuple[str, float]:
    m = re.match(r"^\s*[-+]?[0-9.eE+-]+\s*(.*)$", text)
    unit = m.group(1).strip() if m else ""
    return unit, (u.parse_any(f"1 {unit}").value if unit else 1.0)


def load_limits(path: str | Path) -> Limits:
    root, text = load_file(path)
    root.mapping(["limits", "model", "description", "version", "decision_rule", "parameters"], required=["limits", "parameters"])
    for key in ("limits", "model"):
        if key in root and (problem := label_problem(root[key].text())):
            raise root[key].error(f"the name {problem}")
    name = root["limits"].text()
    rule = _rule(root["decision_rule"]) if "decision_rule" in root else DecisionRule()
    out: list[Limit] = []
    seen: dict[str, str] = {}
    for key, node in root["parameters"].items():
        group, members = _resolve(key, node)
        for limit in _limit(f"{group}.{{}}", members, GROUPS[group], node):
            if limit.name in seen:
                raise node.error(f"{limit.name} already has a limit (at {seen[limit.name]})")
            seen[limit.name] = limit.where
            out.append(limit)
    if not out:
        raise root["parameters"].error("no limits given")
    return Limits(name, root["model"].text() if "model" in root else "", str(path), text, tuple(out), rule)


def _rule(node: Node) -> DecisionRule:
    if not node.is_mapping():
        return DecisionRule(node.choice(RULES))
    node.mapping(["rule", "k"], required=["rule"])
    rule = node["rule"].choice(RULES)
    k = DEFAULT_K
    if "k" in node:
        k = node["k"].number(minimum=0.0)
        if not 0 < k <= 10:
            raise node["k"].error(f"the coverage factor k lies between 0 and 10 (usually 2), got {k:g}")
    return DecisionRule(rule, k)


def _resolve(key: str, node: Node) -> tuple[str, tuple[str, ...]]:
    if key in GROUPS:
        return key, GROUPS[key].members
    group, _, member = key.rpartition(".")
    if group in GROUPS and member in GROUPS[group].members:
        return group, (member,)
    import difflib

    names = list(GROUPS)
    close = difflib.get_close_matches(group or key, names, n=1)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    raise node.error(f"unknown parameter {key!r}{hint} (see reports/measurements.py GROUPS or docs/acceptance.md)")


def _limit(template: str, members, parameter: Group, node: Node) -> list[Limit]:
    dim = parameter.dim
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
            if not marginal >= 0:
                raise m.error("the marginal band cannot be negative")
        # a band as wide as the zone it sits in would make every passing value marginal
        zone = _zone(compare, si, parameter.nonnegative)
        if zone is not None and marginal > 0 and marginal >= zone:
            raise m.error(f"the marginal band ({m.text()}) is as wide as the half of the passing zone it marks "
                          f"({zone / factor:g} {unit}): every value would be marginal")
    required = node["required"].boolean() if "required" in node else False
    where = f"{node.file}:{node.line}"
    return [
        Limit(template.format(member), compare, si.get("low"), si.get("high"), si.get("nominal"), si.get("tolerance"),
              marginal, required, unit, factor, where, parameter.analysis, parameter.nonnegative,
              not template.split(".")[1].endswith(("_sigma", "residual")))
        for member in members
    ]


def _zone(compare: str, si: dict[str, float], nonnegative: bool) -> float | None:
    """Half the passing zone (SI), the most a marginal band may be: half the
    span, the tolerance, or |limit| (from 0 for a non-negative quantity)."""
    if compare in ("GELE", "GTLT"):
        return (si["high"] - si["low"]) / 2.0
    if compare == "EQT":
        return si["tolerance"]
    return abs(si.get("high", si.get("low"))) if nonnegative else None
