"""Procedure files: parsing, defaults, includes and sweep/repeat expansion.

:func:`load_procedure` turns a procedure YAML into a flat tuple of
:class:`StepSpec`, every field checked and converted to SI, every step knowing
the file and line it came from. Nothing here knows the station; resolving
attitudes and checking limits is :mod:`bench.plan`'s job. The format is
documented in ``docs/procedures.md``.

Work is bounded (:class:`Bounds`): the number of steps a procedure expands
to is checked before each sweep or repeat is expanded, from its size, so a
``repeat: {count: 1e9}`` is refused at once rather than after filling memory.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from scipy.spatial.transform import Rotation

from common import units as u
from bench.schema import read_axis, read_bounded, read_label, read_rotation
from common.errors import ConfigError
from common.yamlfile import Node, load_file

ANALYSES = ("calibration", "noise")  # run by `bench run` at the end of a complete run
CONSTRUCTS = ("sweep", "repeat", "include")

_SETTLE_FIELDS = ["tolerance", "time", "timeout"]
_FIELDS = {
    "position": ["name", "tags", "angles", "attitude", "settle", "record"],
    "rate": ["name", "tags", "axis", "about", "imu", "rate", "acceleration", "settle", "record", "revolutions", "whole_revolutions"],
    "wait": ["name", "tags", "duration"],
    "prompt": ["name", "tags", "message", "fixture"],
    "temperature": ["name", "tags", "setpoint", "ramp", "soak", "timeout", "record", "wait"],
}
_DEFAULTABLE = {
    "position": ["settle", "record"],
    "rate": ["acceleration", "settle", "record", "revolutions", "whole_revolutions"],
}
# Built-in defaults, used where neither the step nor any defaults block says.
POSITION_SETTLE_TOLERANCE = math.radians(0.01)
RATE_SETTLE_TOLERANCE = math.radians(0.05)
SETTLE_TIME = 1.0
MAX_ANGLE = 2 * math.pi  # rad: a target or tilt beyond a full turn is a mistake
_DAY = 86_400.0


@dataclass(frozen=True)
class Bounds:
    """How much work a procedure may ask for; a top-level ``bounds`` block
    raises them up to :data:`BOUNDS_CAP`. Times in s."""

    max_steps: int = 100_000  # steps after every sweep, repeat and include is expanded
    max_step_duration: float = _DAY  # one step's record (or wait), settle time or settle timeout
    max_duration: float = 7 * _DAY  # the plan's estimated duration


BOUNDS_CAP = Bounds(max_steps=1_000_000, max_step_duration=7 * _DAY, max_duration=31 * _DAY)


def _hours(seconds: float) -> str:
    return f"{seconds / 3600:g} h"


@dataclass(frozen=True, eq=False)
class Attitude:
    """An IMU attitude: body axis ``up`` pointing up, the body then turned by
    ``tilt`` about its own axis ``tilt_about``, then by ``turn`` about the local
    vertical (right-hand, i.e. counter-clockwise seen from above). ``turn`` None
    leaves the azimuth free for the table to choose."""

    up: np.ndarray
    tilt_about: np.ndarray | None
    tilt: float
    turn: float | None
    imu: str | None
    text: str

    def reference_axis(self) -> np.ndarray:
        """The body axis that points along the base x axis before tilt and turn."""
        if self.tilt_about is not None:
            return self.tilt_about
        i = int(np.argmax(np.abs(self.up)))
        return np.eye(3)[(i + 1) % 3]

    def body_to_level(self, turn: float = 0.0) -> Rotation:
        """Rotation from body to the level base frame (z up) for a given turn."""
        ref = self.reference_axis()
        level = Rotation.from_matrix(np.vstack([ref, np.cross(self.up, ref), self.up]))
        if self.tilt_about is not None:
            level = level * Rotation.from_rotvec(self.tilt_about * self.tilt)
        return Rotation.from_rotvec([0.0, 0.0, turn]) * level


@dataclass(frozen=True, eq=False)
class StepSpec:
    """One step as written, SI units, before it meets a station: what every
    kind has. Each kind is a subclass holding only its own fields; ``kind``
    is its name in the procedure file."""

    kind: ClassVar[str]
    name: str
    tags: tuple[str, ...]
    node: Node  # where it was written, for errors found later

    @property
    def where(self) -> str:
        return f"{self.node.file}:{self.node.line}"


@dataclass(frozen=True, eq=False)
class PositionSpec(StepSpec):
    """Hold the table at ``angles`` (rad, by axis name) or the IMU at ``attitude``;
    settle within ``settle_tolerance`` (rad) for ``settle_time`` (s), then record."""

    kind: ClassVar[str] = "position"
    angles: dict[str, float] | None
    attitude: Attitude | None
    settle_tolerance: float
    settle_time: float
    settle_timeout: float | None
    record: float


@dataclass(frozen=True, eq=False)
class RateSpec(StepSpec):
    """Turn table ``axis``, or the one aligned with IMU axis ``about`` (a unit
    vector in the body frame of IMU ``imu``), at ``rate`` (rad/s) after a ramp
    of ``acceleration`` (rad/s^2, None: the axis limit); settle within
    ``settle_tolerance`` (rad/s), then record ``record`` s (``revolutions`` turns)."""

    kind: ClassVar[str] = "rate"
    axis: str | None
    about: np.ndarray | None
    about_text: str | None
    imu: str | None
    rate: float
    acceleration: float | None
    settle_tolerance: float
    settle_time: float
    settle_timeout: float | None
    record: float
    revolutions: int | None
    whole_revolutions: bool


@dataclass(frozen=True, eq=False)
class WaitSpec(StepSpec):
    """Record ``record`` s wherever the table is."""

    kind: ClassVar[str] = "wait"
    record: float


@dataclass(frozen=True, eq=False)
class TemperatureSpec(StepSpec):
    """Bring the chamber to ``setpoint`` degC at ``ramp`` degC/min (0: as fast
    as it can), then soak: the DUT's temperature (as its IMUs report it)
    changing by less than ``soak_rate`` degC/min (None: no criterion, a fixed
    soak) for ``soak_time`` s; fail after ``timeout`` s (None: the plan's
    estimate, doubled, plus a margin); then record ``record`` s."""

    kind: ClassVar[str] = "temperature"
    setpoint: float
    ramp: float
    soak_rate: float | None
    soak_time: float
    timeout: float | None
    record: float
    wait: bool = True  # False: command the ramp and go on; the steps that follow run while the chamber ramps


@dataclass(frozen=True, eq=False)
class PromptSpec(StepSpec):
    """Ask the operator to confirm ``message``; ``fixture`` (IMU name or None
    for all, new body-to-platform rotation) is the mount change it asks for."""

    kind: ClassVar[str] = "prompt"
    message: str
    fixture: tuple[str | None, Rotation] | None


STEP_TYPES: tuple[type[StepSpec], ...] = (PositionSpec, RateSpec, WaitSpec, PromptSpec, TemperatureSpec)
STEP_KINDS = tuple(t.kind for t in STEP_TYPES)


@dataclass(frozen=True)
class SourceFile:
    path: str
    text: str

    @property
    def sha256(self) -> str:
        return hashlib.sha256(self.text.encode()).hexdigest()


@dataclass(frozen=True)
class Procedure:
    name: str
    description: str
    steps: tuple[StepSpec, ...]
    files: tuple[SourceFile, ...]  # the procedure file first, then every included file
    analyses: tuple[str, ...] = ()
    bounds: Bounds = Bounds()
    temperature_order: int | None = None  # calibration over temperature: the polynomials' order (None: the data's)

    @property
    def path(self) -> str:
        return self.files[0].path

    @property
    def text(self) -> str:
        return self.files[0].text

    @property
    def sha256(self) -> str:
        """SHA-256 over every file the procedure is made of, in load order."""
        h = hashlib.sha256()
        for f in self.files:
            h.update(f.text.encode())
        return h.hexdigest()


@dataclass
class _Budget:
    """The procedure's bounds and the steps expanded so far, shared by every
    file and construct of one procedure."""

    bounds: Bounds
    steps: int = 0
    loaded: dict[str, tuple[Node, str]] = field(default_factory=dict)  # included files, read once

    def check(self, n: int, node: Node, what: str) -> None:
        """Refuse ``what`` at ``node`` if ``n`` more steps exceed bounds.max_steps."""
        if self.steps + n > self.bounds.max_steps:
            raise node.error(f"{what} expands the procedure to more than {self.bounds.max_steps:,} steps "
                             f"(at least {self.steps + n:,}); the limit is bounds.max_steps "
                             f"(a top-level 'bounds' block may raise it to {BOUNDS_CAP.max_steps:,})")

    def take(self, node: Node, what: str) -> None:
        self.check(1, node, what)
        self.steps += 1


@dataclass
class _Context:
    defaults: dict[str, dict[str, Node]]
    tags: tuple[str, ...]
    stack: tuple[str, ...]  # files being included, to catch cycles
    files: list[SourceFile]
    budget: _Budget


_TOP_LEVEL = ["procedure", "description", "tags", "analyses", "calibration", "bounds", "defaults", "steps"]
MAX_TEMPERATURE_ORDER = 3  # analysis.thermal_calibration.MAX_ORDER, without importing scipy to read a procedure (tested)


def load_procedure(path: str | Path) -> Procedure:
    """Read, validate and expand a procedure file (raises ConfigError)."""
    path = Path(path)
    root, text = load_file(path)
    root.mapping(_TOP_LEVEL, required=["procedure", "steps"])
    bounds = _bounds(root["bounds"]) if "bounds" in root else Bounds()
    ctx = _Context({}, (), (str(path.resolve()),), [SourceFile(str(path), text)], _Budget(bounds))
    name, description, steps = _procedure(root, path, ctx)
    if not steps:
        raise root.error("the procedure has no steps")
    analyses = tuple(n.choice(ANALYSES) for n in root["analyses"].seq()) if "analyses" in root else ()
    order = None
    if "calibration" in root:
        options = root["calibration"].mapping(["temperature_order"])
        if "calibration" not in analyses:
            raise root["calibration"].error("calibration options need the calibration analysis (analyses: [calibration])")
        if "temperature_order" in options:
            order = int(options["temperature_order"].number(integer=True, minimum=0, maximum=MAX_TEMPERATURE_ORDER))
    return Procedure(name, description, tuple(steps), tuple(ctx.files), analyses, bounds, order)


def _bounds(node: Node) -> Bounds:
    """A ``bounds`` block: each limit positive and at most BOUNDS_CAP's."""
    node.mapping(["max_steps", "max_step_duration", "max_duration"])
    d, cap = Bounds(), BOUNDS_CAP
    steps = int(node["max_steps"].number(integer=True, minimum=1, maximum=cap.max_steps)) if "max_steps" in node else d.max_steps

    def duration(key: str) -> float:
        if key not in node:
            return getattr(d, key)
        return read_bounded(node[key], u.TIME, 0.0, getattr(cap, key), "h", above=True)

    return Bounds(steps, duration("max_step_duration"), duration("max_duration"))


def _procedure(root: Node, path: Path, ctx: _Context, overrides: Node | None = None) -> tuple[str, str, list[StepSpec]]:
    """One procedure file; ``overrides`` are an including site's defaults,
    which win over the file's own. An included file's ``bounds`` are checked
    but the outermost file's govern the whole procedure."""
    root.mapping(_TOP_LEVEL, required=["procedure", "steps"])
    if "bounds" in root:
        _bounds(root["bounds"])
    name = read_label(root["procedure"], "the procedure name")
    description = root["description"].text() if "description" in root else ""
    tags = ctx.tags + (_tags(root["tags"]) if "tags" in root else ())
    defaults = _defaults(root["defaults"], ctx.defaults) if "defaults" in root else ctx.defaults
    if overrides is not None:
        defaults = _defaults(overrides, defaults)
    return name, description, _steps(root["steps"], path, _Context(defaults, tags, ctx.stack, ctx.files, ctx.budget))


def _tags(node: Node) -> tuple[str, ...]:
    if node.is_sequence():
        return tuple(n.text() for n in node.seq())
    return (node.text(),)


def _defaults(node: Node, parent: dict[str, dict[str, Node]]) -> dict[str, dict[str, Node]]:
    node.mapping(list(_DEFAULTABLE))
    merged = {kind: dict(values) for kind, values in parent.items()}
    for kind, block in node.items():
        block.mapping(_DEFAULTABLE[kind])
        target = merged.setdefault(kind, {})
        for key, value in block.items():
            if key == "settle":
                value.mapping(_SETTLE_FIELDS)
                for sub, subvalue in value.items():
                    target[f"settle.{sub}"] = subvalue
            else:
                target[key] = value
    return merged


def _steps(node: Node, path: Path, ctx: _Context) -> list[StepSpec]:
    out: list[StepSpec] = []
    for item in node.seq():
        if not item.is_mapping() or len(item.value) != 1:
            raise item.error(f"each step is a mapping with one key, one of {', '.join(STEP_KINDS + CONSTRUCTS)}")
        (kind,) = item.value.keys()
        item.mapping(STEP_KINDS + CONSTRUCTS)
        body = item[kind]
        if kind == "sweep":
            out += _sweep(body, path, ctx)
        elif kind == "repeat":
            out += _repeat(body, path, ctx)
        elif kind == "include":
            out += _include(body, path, ctx)
        else:
            ctx.budget.take(body, f"this {kind} step")
            out.append(_step(kind, body, ctx))
    return out


def _body(node: Node) -> Node:
    node["steps"].seq(min_items=1)  # an empty body would let a huge count loop doing nothing
    return node["steps"]


def _sweep(node: Node, path: Path, ctx: _Context) -> list[StepSpec]:
    node.mapping(["variable", "values", "both_signs", "steps"], required=["variable", "values", "steps"])
    var = _variable_name(node["variable"])
    both = "both_signs" in node and node["both_signs"].boolean()
    listed = _values(node["values"]) if node["values"].is_sequence() else None  # a list is no longer than its file
    count = (len(listed) if listed is not None else _value_count(node["values"])) * (2 if both else 1)
    body = _body(node)
    ctx.budget.check(count * _least_steps(body), node, f"this sweep of {count:,} values")
    values = listed if listed is not None else _values(node["values"])
    if both:
        # interleaved (v1, -v1, v2, -v2, ...) so that a slow bias drift does not
        # line up with the values and leak into a fitted slope
        values = [x for q in values for x in (q, u.Quantity(-q.value, q.dim, q.text[1:] if q.text.startswith("-") else "-" + q.text))]
    return _iterate(body, [{var: q} for q in values], path, ctx)


def _repeat(node: Node, path: Path, ctx: _Context) -> list[StepSpec]:
    node.mapping(["count", "variable", "steps"], required=["count", "steps"])
    count = int(node["count"].number(integer=True, minimum=1))
    var = _variable_name(node["variable"]) if "variable" in node else None
    body = _body(node)
    ctx.budget.check(count * _least_steps(body), node, f"this repeat of {count:,} passes")
    envs = [{var: u.Quantity(float(i), u.DIMENSIONLESS, str(i))} if var else {} for i in range(1, count + 1)]
    return _iterate(body, envs, path, ctx)


def _iterate(body: Node, envs: list[dict], path: Path, ctx: _Context) -> list[StepSpec]:
    """Expand ``body`` once per variable binding (each step then counts itself)."""
    out: list[StepSpec] = []
    for env in envs:
        out += _steps(body.with_env(env), path, ctx)
    return out


def _least_steps(steps: Node) -> int:
    """How many steps one pass over ``steps`` expands to at least, read from
    the sizes of its sweeps and repeats without expanding them (an include,
    or a size that needs a variable not yet bound, counts as 1)."""
    total = 0
    for item in steps.seq():
        n = 1
        try:
            (kind,) = item.value.keys()
            body = item[kind]
            if kind == "sweep":
                both = "both_signs" in body and body["both_signs"].value is True
                n = _value_count(body["values"]) * (2 if both else 1) * _least_steps(body["steps"])
            elif kind == "repeat":
                n = int(body["count"].number(integer=True, minimum=1)) * _least_steps(body["steps"])
        except (ConfigError, AttributeError, ValueError):
            pass  # reported with its line when it is expanded
        total += max(n, 1)
    return total


def _include(node: Node, path: Path, ctx: _Context) -> list[StepSpec]:
    if node.is_mapping():
        node.mapping(["file", "defaults"], required=["file"])
        file_node, overrides = node["file"], node.get("defaults")
    else:
        file_node, overrides = node, None
    target = (path.parent / file_node.text()).resolve()
    if str(target) in ctx.stack:
        raise file_node.error(f"{file_node.text()} includes itself (through {' -> '.join(Path(s).name for s in ctx.stack)})")
    if str(target) not in ctx.budget.loaded:  # a sweep over an include reads the file once and stores it once
        ctx.budget.loaded[str(target)] = _load_included(target, file_node)
        ctx.files.append(SourceFile(str(target), ctx.budget.loaded[str(target)][1]))
    root = ctx.budget.loaded[str(target)][0]
    inner = _Context(ctx.defaults, ctx.tags, ctx.stack + (str(target),), ctx.files, ctx.budget)
    steps = _procedure(root, target, inner, overrides)[2]
    if not steps:
        raise file_node.error(f"the included file {file_node.text()} has no steps")
    return steps


def _load_included(target: Path, where: Node) -> tuple[Node, str]:
    """The included file's root node and text; a file that cannot be loaded is
    reported at the including line ``where``, with the loader's own error (its
    file and line) quoted: the include is what the user wrote and may fix."""
    try:
        return load_file(target)
    except ConfigError as exc:
        if exc.message == "no such file":
            raise where.error(f"included file {target} does not exist") from None
        raise where.error(f"cannot include {exc}") from None


def _variable_name(node: Node) -> str:
    name = node.text()
    if not name.isidentifier():
        raise node.error(f"a variable name is letters, digits and '_', got {name!r}")
    return name


def _range(node: Node) -> tuple[u.Quantity, u.Quantity, float | None, int]:
    """A ``{from, to, step | count}`` range: its ends, its step (None for a
    count) and its number of values, found without listing them."""
    node.mapping(["from", "to", "step", "count"], required=["from", "to"])
    start, stop = _any(node["from"]), _any(node["to"])
    if stop.dim != start.dim:
        raise node["to"].error(f"'to' must have the same kind of unit as 'from' ({start.text!r})")
    if ("step" in node) == ("count" in node):
        raise node.error("give exactly one of 'step' or 'count'")
    if "count" in node:
        return start, stop, None, int(node["count"].number(integer=True, minimum=1))
    step = node["step"].quantity(start.dim).value
    if step == 0 or (stop.value - start.value) * step < 0:
        raise node["step"].error("the step must be non-zero and go from 'from' towards 'to'")
    n = (stop.value - start.value) / step
    if not math.isfinite(n):
        raise node["step"].error(f"the step is too small for the range from {start.text!r} to {stop.text!r}")
    return start, stop, step, int(math.floor(n + 1e-9)) + 1


def _value_count(node: Node) -> int:
    """How many values a sweep's ``values`` give (nothing is listed)."""
    return len(node.seq(min_items=1)) if node.is_sequence() else _range(node)[3]


def _values(node: Node) -> list[u.Quantity]:
    if node.is_sequence():
        items = node.seq(min_items=1)
        values = [_any(i) for i in items]
        for i, q in zip(items, values):
            if q.dim != values[0].dim:
                raise i.error(f"all values of a sweep must have the same kind of unit as {values[0].text!r}")
        return values
    start, stop, step, n = _range(node)
    unit = start.text.split(None, 1)[1] if " " in start.text else ""
    factor = (u.parse_any(f"1 {unit}").value if unit else 1.0) or 1.0
    if step is not None:
        raw = [start.value + i * step for i in range(n)]
    else:
        raw = list(np.linspace(start.value, stop.value, n)) if n > 1 else [start.value]
    return [u.Quantity(v, start.dim, f"{v / factor:.10g} {unit}".strip()) for v in raw]


def _any(node: Node) -> u.Quantity:
    value = node.value
    if isinstance(value, u.Quantity):
        return value
    try:
        return u.parse_any(value)
    except u.UnitError as exc:
        raise node.error(str(exc)) from None


def _lookup(step: Node, ctx: _Context, kind: str, key: str) -> Node | None:
    """A field from the step, else from the defaults in scope."""
    node: Node | None = step
    for part in key.split("."):
        if node is None or not node.is_mapping() or part not in node:
            node = None
            break
        node = node[part]
    if node is not None:
        return node
    default = ctx.defaults.get(kind, {}).get(key)
    return default.with_env(step.env) if default is not None else None


def _step(kind: str, node: Node, ctx: _Context) -> StepSpec:
    if kind == "wait" and not node.is_mapping():
        node = Node({"duration": node.raw}, node.file, node.line, node.field, node.env)
    node.mapping(_FIELDS[kind])
    if "settle" in node:
        node["settle"].mapping(_SETTLE_FIELDS)
    tags = ctx.tags + (_tags(node["tags"]) if "tags" in node else ())
    common: dict[str, Any] = {"tags": tags, "node": node}
    if kind == "position":
        return _position(node, ctx, common)
    if kind == "rate":
        return _rate(node, ctx, common)
    if kind == "wait":
        duration = node["duration"].si(u.TIME)
        if duration <= 0:
            raise node["duration"].error("a wait lasts a positive time")
        _within_step_bound(node["duration"], duration, ctx, "a wait")
        name = node["name"].text() if "name" in node else f"wait {node['duration'].text()}"
        return WaitSpec(name=name, record=duration, **common)
    if kind == "temperature":
        return _temperature(node, ctx, common)
    node.mapping(_FIELDS["prompt"], required=["message"])
    fixture = None
    if "fixture" in node:
        fx = node["fixture"].mapping(["imu", "mount"], required=["mount"])
        fixture = (fx["imu"].text() if "imu" in fx else None, read_rotation(fx["mount"]))
    message = node["message"].text()
    name = node["name"].text() if "name" in node else "prompt"
    return PromptSpec(name=name, message=message, fixture=fixture, **common)


def _settle(node: Node, ctx: _Context, kind: str, tolerance_dim: u.Dim, default_tolerance: float) -> dict[str, Any]:
    def get(key: str, dim: u.Dim, default):
        found = _lookup(node, ctx, kind, f"settle.{key}")
        if found is None:
            return default
        value = found.si(dim)
        if value < 0 or (key != "time" and value == 0):
            raise found.error(f"settle {key} must be positive")
        return _within_step_bound(found, value, ctx, f"a settle {key}") if dim == u.TIME else value

    return {
        "settle_tolerance": get("tolerance", tolerance_dim, default_tolerance),
        "settle_time": get("time", u.TIME, SETTLE_TIME),
        "settle_timeout": get("timeout", u.TIME, None),
    }


def _record(node: Node, ctx: _Context, kind: str) -> float:
    found = _lookup(node, ctx, kind, "record")
    if found is None:
        return 0.0
    value = found.si(u.TIME)
    if value < 0:
        raise found.error("a record duration cannot be negative")
    return _within_step_bound(found, value, ctx, "a record")


def _within_step_bound(node: Node, seconds: float, ctx: _Context, what: str) -> float:
    """``seconds`` if at most bounds.max_step_duration; a day of 1 kHz samples is already gigabytes."""
    bounds = ctx.budget.bounds
    if seconds > bounds.max_step_duration:
        raise node.error(f"{what} of {_hours(seconds)} is longer than bounds.max_step_duration = {_hours(bounds.max_step_duration)} "
                         f"(a top-level 'bounds' block may raise it to {_hours(BOUNDS_CAP.max_step_duration)})")
    return seconds


def _position(node: Node, ctx: _Context, common: dict[str, Any]) -> StepSpec:
    if ("angles" in node) == ("attitude" in node):
        raise node.error("a position step gives exactly one of 'angles' (table axis angles) or 'attitude' (IMU attitude)")
    angles = attitude = None
    if "angles" in node:
        angles = {name: _angle(value) for name, value in node["angles"].items()}
        if not angles:
            raise node["angles"].error("name at least one table axis and its angle")
        label = ", ".join(f"{k} {v.text()}" for k, v in node["angles"].items())
    else:
        attitude = _attitude(node["attitude"])
        label = attitude.text
    name = node["name"].text() if "name" in node else f"position {label}"
    return PositionSpec(
        name=name,
        angles=angles,
        attitude=attitude,
        record=_record(node, ctx, "position"),
        **_settle(node, ctx, "position", u.ANGLE, POSITION_SETTLE_TOLERANCE),
        **common,
    )


def _angle(node: Node) -> float:
    return read_bounded(node, u.ANGLE, -MAX_ANGLE, MAX_ANGLE, "deg")


def _attitude(node: Node) -> Attitude:
    node.mapping(["imu", "up", "tilt_about", "tilt", "turn"], required=["up"])
    up = read_axis(node["up"])
    tilt_about = read_axis(node["tilt_about"]) if "tilt_about" in node else None
    if tilt_about is not None and abs(np.dot(up, tilt_about)) > 0.5:
        raise node["tilt_about"].error("the tilt axis must be perpendicular to the 'up' axis")
    if ("tilt" in node) != (tilt_about is not None):
        raise node.error("'tilt' and 'tilt_about' go together")
    tilt = _angle(node["tilt"]) if "tilt" in node else 0.0
    turn = _angle(node["turn"]) if "turn" in node else None
    parts = [f"{node['up'].text()} up"]
    if tilt_about is not None:
        parts.append(f"tilted {node['tilt'].text()} about {node['tilt_about'].text()}")
    if turn is not None:
        parts.append(f"turned {node['turn'].text()}")
    imu = node["imu"].text() if "imu" in node else None
    return Attitude(up, tilt_about, tilt, turn, imu, ", ".join(parts))


def _rate(node: Node, ctx: _Context, common: dict[str, Any]) -> StepSpec:
    node.mapping(_FIELDS["rate"], required=["rate"])
    if ("axis" in node) == ("about" in node):
        raise node.error("a rate step gives exactly one of 'axis' (a table axis) or 'about' (an IMU axis such as +x)")
    rate = node["rate"].si(u.RATE)
    acceleration = None
    found = _lookup(node, ctx, "rate", "acceleration")
    if found is not None:
        acceleration = found.si(u.ANGULAR_ACCELERATION)
        if acceleration <= 0:
            raise found.error("the ramp acceleration must be positive")
    revolutions = None
    found = _lookup(node, ctx, "rate", "revolutions")
    if found is not None:
        revolutions = int(found.number(integer=True, minimum=1))
    whole = _lookup(node, ctx, "rate", "whole_revolutions")
    whole_revolutions = whole.boolean() if whole is not None else False
    record = _record(node, ctx, "rate")
    if revolutions is not None and "record" in node:
        raise node.error("give 'record' (a duration) or 'revolutions' (a count), not both")
    if revolutions is not None or whole_revolutions:
        if rate == 0:
            raise node["rate"].error("revolutions need a non-zero rate")
    if revolutions is not None:
        record = _within_step_bound(found, revolutions * 2 * math.pi / abs(rate), ctx, f"a record of {revolutions} revolutions")
    elif whole_revolutions and record > 0:
        turns = max(1, math.ceil(record * abs(rate) / (2 * math.pi) - 1e-9))
        revolutions = turns
        record = _within_step_bound(node["rate"], turns * 2 * math.pi / abs(rate), ctx, "a record rounded up to whole revolutions")
    axis = node["axis"].text() if "axis" in node else None
    about = read_axis(node["about"]) if "about" in node else None
    about_text = node["about"].text() if "about" in node else None
    name = node["name"].text() if "name" in node else f"rate {node['rate'].text()} about {about_text or axis}"
    return RateSpec(
        name=name,
        axis=axis,
        about=about,
        about_text=about_text,
        imu=node["imu"].text() if "imu" in node else None,
        rate=rate,
        acceleration=acceleration,
        record=record,
        revolutions=revolutions,
        whole_revolutions=whole_revolutions,
        **_settle(node, ctx, "rate", u.RATE, RATE_SETTLE_TOLERANCE),
        **common,
    )


def _temperature(node: Node, ctx: _Context, common: dict[str, Any]) -> StepSpec:
    node.mapping(_FIELDS["temperature"], required=["setpoint"])
    wait = node["wait"].boolean() if "wait" in node else True
    setpoint = node["setpoint"].si(u.TEMPERATURE)  # the station's chamber range is the plan's to check
    ramp = 0.0
    if "ramp" in node:
        ramp = node["ramp"].si(u.TEMPERATURE_RATE) * 60.0
        if ramp <= 0:
            raise node["ramp"].error("a ramp is a positive rate such as '1 degC/min'; leave it out for the chamber's fastest")
    if not wait:  # a continuous ramp: the steps that follow are its measurement
        for key in ("soak", "timeout", "record"):
            if key in node:
                raise node[key].error(f"a temperature step with 'wait: false' ends as soon as the chamber is commanded; "
                                      f"it has no {key} (the steps after it run while the chamber ramps)")
        if "ramp" not in node:
            raise node.error("a temperature step with 'wait: false' needs a ramp such as '0.5 degC/min': the steps "
                             "after it measure while the chamber ramps")
        name = node["name"].text() if "name" in node else f"ramp to {node['setpoint'].text()}"
        return TemperatureSpec(name=name, setpoint=setpoint, ramp=ramp, soak_rate=None, soak_time=0.0, timeout=None,
                               record=0.0, wait=False, **common)
    if "soak" not in node:
        raise node.error("a temperature step needs a soak, e.g. soak: {rate: 0.05 degC/min, time: 10 min} "
                         "(or 'wait: false' with a ramp, for a continuous ramp)")
    soak = node["soak"].mapping(["rate", "time"], required=["time"])
    soak_time = soak["time"].si(u.TIME)
    if soak_time < 0:
        raise soak["time"].error("a soak time cannot be negative")
    _within_step_bound(soak["time"], soak_time, ctx, "a soak")
    soak_rate = None
    if "rate" in soak:
        soak_rate = soak["rate"].si(u.TEMPERATURE_RATE) * 60.0
        if soak_rate <= 0:
            raise soak["rate"].error("the soak criterion is a positive rate of change such as '0.1 degC/min'")
        if soak_time == 0:
            raise soak["time"].error("a soak criterion on the rate of change needs a time it must hold for")
    timeout = None
    if "timeout" in node:
        timeout = node["timeout"].si(u.TIME)
        if timeout <= 0:
            raise node["timeout"].error("a timeout must be positive")
        _within_step_bound(node["timeout"], timeout, ctx, "a temperature step's timeout")
    name = node["name"].text() if "name" in node else f"temperature {node['setpoint'].text()}"
    return TemperatureSpec(name=name, setpoint=setpoint, ramp=ramp, soak_rate=soak_rate, soak_time=soak_time,
                           timeout=timeout, record=_record(node, ctx, "temperature"), **common)
