"""Test design: a procedure tuned so that every calibration parameter meets
its target in the least table time (`bench design`, docs/test-design.md).

Targets come from limits: a limit on a parameter's value asks for a test
uncertainty ratio of at least ``target_tur`` (half the tolerance over
U = k u, so u <= half / (k tur)); a limit on its sigma asks that the sigma
the calibration reports, itself an estimate, meets the limit for 19 units in
20: u <= limit / (1 + 1.645 / sqrt(2 dof)) (the relative scatter of a sigma
estimated from dof residual degrees of freedom is about 1 / sqrt(2 dof)).

What is chosen, from the procedure's own steps (their order, settling and
attitudes are kept):

- the dwell of the static positions (one factor on every static record) and
  of the rate plateaus (one factor on every rate record, rounded up again to
  whole revolutions where the procedure asks for them);
- the size of each family: a run of positions of the same sweep (same
  ``up`` and ``tilt_about``, tilts spread evenly) is thinned to fewer
  positions spread over the same range, ends kept; a run of rate plateaus
  about one axis is thinned to fewer rate magnitudes (both signs of each
  kept, the largest always kept: it carries the most scale-factor
  information).

The search is the budget's own arithmetic (:mod:`bench.budget`): the static
part first (positions and dwell for the accelerometer and the gyro bias and
g-sensitivity, rates as given), then the rate part for the gyro, then the
static dwell again if the gyro's bias or g-sensitivity needs more; each
factor by bisection, each family size tried in turn. Every candidate is
compiled on the station, so its timing, settling and revolutions are those
``bench run`` will have.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from analysis.deterministic import NotEnoughData
from analysis.uncertainty_budget import UncertaintyBudget, predict_calibration
from bench.budget import ImuNoise
from bench.coverage import plan_steps
from bench.plan import Plan, compile_plan
from bench.procedure import PositionSpec, Procedure, PromptSpec, RateSpec, WaitSpec
from common.errors import BenchError
from reports.limits import Limits

SCALE_RANGE = (0.02, 50.0)  # the dwell factors searched
MIN_RECORD = 0.5  # s: no measurement shorter
BISECTIONS = 9
CONFIDENCE_Z = 1.645  # a sigma limit met by the reported sigma for 19 units in 20


@dataclass(frozen=True)
class Targets:
    """{parameter: the largest predicted 1-sigma that meets its limits (SI)}, and why."""

    sigma: dict[str, float]
    reason: dict[str, str]


def targets_of(limits: Limits, target_tur: float, dof: dict[str, int]) -> Targets:
    """The 1-sigma each calibration parameter of ``limits`` may have; ``dof`` the residual degrees of
    freedom of each triad's fit ("accel", "gyro") for limits on sigmas."""
    sigma, reason = {}, {}

    def tighter(name: str, value: float, why: str) -> None:
        if value < sigma.get(name, math.inf):
            sigma[name], reason[name] = value, why

    for limit in limits.limits:
        if limit.analysis != "calibration" or "residual" in limit.name:
            continue
        group, member = limit.name.rsplit(".", 1)
        if group.endswith("_sigma"):
            if limit.high is None:
                continue
            free = max(dof.get(group.split(".")[0], 1), 1)
            tighter(f"{group[:-len('_sigma')]}.{member}", limit.high / (1.0 + CONFIDENCE_Z / math.sqrt(2.0 * free)),
                    f"its sigma limit {limit.high / limit.unit_factor:.4g} {limit.unit}, met by 19 units in 20")
        elif (half := limit.half_tolerance) is not None:
            tighter(limit.name, half / (limits.rule.k * target_tur), f"TUR {target_tur:g}:1 on its limit")
    return Targets(sigma, reason)


@dataclass(frozen=True)
class Family:
    """Steps of the procedure (indices) that thin together: a sweep of positions or the rates about one axis."""

    kind: str  # position | rate
    members: tuple[int, ...]  # step indices, in order
    sizes: tuple[int, ...]  # the sizes it may take, largest (all) first


def families(procedure: Procedure) -> list[Family]:
    out: list[Family] = []
    steps = procedure.steps
    i = 0
    while i < len(steps):
        s = steps[i]
        key = _family_key(s)
        j = i + 1
        while key is not None and j < len(steps) and _family_key(steps[j]) == key:
            j += 1
        members = tuple(range(i, j))
        if key is not None and key[0] == "position" and len(members) >= 3:
            out.append(Family("position", members, tuple(range(len(members), 2, -1))))
        elif key is not None and key[0] == "rate":
            pairs = len({abs(round(steps[k].rate, 9)) for k in members})
            out.append(Family("rate", members, tuple(range(pairs, 0, -1))))
        i = j
    return out


def _family_key(s):
    if isinstance(s, PositionSpec) and s.attitude is not None and s.record > 0:
        a = s.attitude
        return ("position", tuple(np.round(a.up, 6)), None if a.tilt_about is None else tuple(np.round(a.tilt_about, 6)),
                a.turn, a.imu)
    if isinstance(s, RateSpec) and s.record > 0:
        return ("rate", s.axis, None if s.about is None else tuple(np.round(s.about, 6)), s.imu)
    return None


def _thin(procedure: Procedure, family: Family, size: int) -> set[int]:
    """The step indices of ``family`` dropped to leave ``size``."""
    members = list(family.members)
    if family.kind == "position":
        keep = {members[int(round(k))] for k in np.linspace(0, len(members) - 1, size)}
    else:
        magnitudes = sorted({abs(round(procedure.steps[k].rate, 9)) for k in members})
        chosen = {magnitudes[int(round(k))] for k in np.linspace(len(magnitudes) - 1, 0, size)} if size > 1 \
            else {magnitudes[-1]}
        keep = {k for k in members if abs(round(procedure.steps[k].rate, 9)) in chosen}
    return set(members) - keep


def _scaled(spec, factor: float):
    record = max(math.ceil(spec.record * factor * 100.0) / 100.0, MIN_RECORD)  # whole hundredths of a second
    if isinstance(spec, RateSpec):
        if spec.revolutions is not None:
            period = 2.0 * math.pi / abs(spec.rate)
            turns = max(1, math.ceil(record / period - 1e-9))
            return replace(spec, record=turns * period, revolutions=turns)
    return replace(spec, record=record)


@dataclass(frozen=True)
class Design:
    """A candidate: a dwell factor for static and for rate steps, and a size per family."""

    static: float = 1.0
    rate: float = 1.0
    sizes: tuple[int, ...] = ()


def build(procedure: Procedure, fams: list[Family], design: Design) -> Procedure:
    dropped: set[int] = set()
    for family, size in zip(fams, design.sizes or tuple(f.sizes[0] for f in fams)):
        dropped |= _thin(procedure, family, size)
    steps = []
    for k, spec in enumerate(procedure.steps):
        if k in dropped:
            continue
        if isinstance(spec, RateSpec) and spec.record > 0:
            spec = _scaled(spec, design.rate)
        elif isinstance(spec, PositionSpec) and spec.record > 0:
            spec = _scaled(spec, design.static)
        steps.append(spec)
    return replace(procedure, steps=tuple(steps))


@dataclass(frozen=True)
class Evaluation:
    design: Design
    plan: Plan
    budgets: dict[str, UncertaintyBudget]
    worst: dict[str, float]  # parameter -> the largest predicted sigma over the IMUs / its target
    ok: bool
    reasons: dict[str, str]  # parameter -> which limit sets its target

    @property
    def duration(self) -> float:
        return self.plan.estimated_duration


class Designer:
    """The search of the module docstring, for one procedure, station, noise and limits."""

    def __init__(self, procedure: Procedure, station, noise: dict[str, ImuNoise], limits: Limits, target_tur: float):
        self.procedure, self.station, self.noise, self.limits = procedure, station, noise, limits
        self.target_tur = target_tur
        self.fams = families(procedure)
        self.evaluations = 0

    def evaluate(self, design: Design) -> Evaluation | None:
        """The candidate's plan and budgets, None where it cannot run or calibrate at all."""
        self.evaluations += 1
        plan = compile_plan(build(self.procedure, self.fams, design), self.station)
        if not plan.ok:
            return None
        budgets = {}
        try:
            for name, steps in plan_steps(plan).items():
                model = self.noise[name]
                budgets[name] = predict_calibration(steps, model.accel, model.gyro)
        except NotEnoughData:
            return None
        worst: dict[str, float] = {}
        reasons: dict[str, str] = {}
        for budget in budgets.values():
            dof = {"accel": budget.n_static - 4, "gyro": budget.n_static + budget.n_dynamic - 5}
            targets = targets_of(self.limits, self.target_tur, dof)
            reasons.update(targets.reason)
            for name, target in targets.sigma.items():
                if name not in budget.sigma and name not in budget.not_determined:
                    continue  # a quantity the budget has no prediction of (the scale factors' shape): no target to design for
                sigma = budget.sigma.get(name, math.inf)  # not determined: never meets a target
                worst[name] = max(worst.get(name, 0.0), sigma / target)
        return Evaluation(design, plan, budgets, worst, all(v <= 1.0 for v in worst.values()), reasons)

    def _meets(self, evaluation: Evaluation | None, prefix: tuple[str, ...]) -> bool:
        return evaluation is not None and all(v <= 1.0 for k, v in evaluation.worst.items() if k.startswith(prefix))

    def _least_factor(self, make, prefix: tuple[str, ...]) -> Evaluation | None:
        """The candidate of the least factor (bisection, log scale) whose parameters of ``prefix`` meet their targets."""
        lo, hi = (math.log(x) for x in SCALE_RANGE)
        best = self.evaluate(make(math.exp(hi)))
        if not self._meets(best, prefix):
            return None
        for _ in range(BISECTIONS):
            mid = (lo + hi) / 2.0
            found = self.evaluate(make(math.exp(mid)))
            if self._meets(found, prefix):
                hi, best = mid, found
            else:
                lo = mid
        return best

    def run(self) -> Evaluation:
        start = self.evaluate(Design())
        if start is None:
            raise BenchError("the procedure cannot be calibrated on this station as it is (bench plan says why)")
        missing = sorted({name for budget in start.budgets.values() for name in budget.not_determined}
                         & set(start.worst))
        if missing:
            reasons = next(iter(start.budgets.values())).not_determined
            raise BenchError("the limits ask for parameters these steps cannot determine, whatever their dwell: "
                             + "; ".join(f"{n} ({reasons.get(n, 'not determined')})" for n in missing[:6]))
        static_groups = ("accel.", "gyro.bias.", "gyro.g_sensitivity.")
        full = tuple(f.sizes[0] for f in self.fams)
        positions = [i for i, f in enumerate(self.fams) if f.kind == "position"]
        rates = [i for i, f in enumerate(self.fams) if f.kind == "rate"]

        def sizes(static_size: int | None, rate_size: int | None) -> tuple[int, ...]:
            out = list(full)
            for i in positions:
                out[i] = min(static_size, self.fams[i].sizes[0]) if static_size else out[i]
            for i in rates:
                out[i] = min(rate_size, self.fams[i].sizes[0]) if rate_size else out[i]
            return tuple(out)

        def shortest(candidates):
            found = [c for c in candidates if c is not None]
            return min(found, key=lambda e: e.duration) if found else None

        static_sizes = sorted({s for i in positions for s in self.fams[i].sizes}, reverse=True) or [None]
        rate_sizes = sorted({s for i in rates for s in self.fams[i].sizes}, reverse=True) or [None]
        step1 = shortest(self._least_factor(lambda m, n=n: Design(m, 1.0, sizes(n, None)), static_groups)
                         for n in static_sizes)
        if step1 is None:
            raise BenchError("no dwell within 50 times the procedure's own meets the targets of the static "
                             "parameters; the procedure cannot be tuned to these limits (see bench plan --limits)")
        d1 = step1.design
        static_n = next((n for n in static_sizes if sizes(n, None) == d1.sizes), None)
        step2 = shortest(self._least_factor(lambda m, n=n: Design(d1.static, m, sizes(static_n, n)), ("gyro.",))
                         for n in rate_sizes)
        if step2 is None:  # the gyro's bias or g-sensitivity needs more static time than the accelerometer
            step2 = shortest(self._least_factor(lambda m, n=n: Design(m, 1.0, sizes(static_n, n)), ("accel.", "gyro."))
                             for n in rate_sizes)
        if step2 is None:
            raise BenchError("no dwell within 50 times the procedure's own meets every gyro target; the procedure "
                             "cannot be tuned to these limits (see bench plan --limits)")
        if not step2.ok:
            d2 = step2.design
            step2 = self._least_factor(lambda m: Design(m, d2.rate, d2.sizes), ("accel.", "gyro.")) or step2
        return step2


def drivers(evaluation: Evaluation, limit: float = 0.9) -> list[tuple[str, float, str]]:
    """The parameters whose targets set the design's time: (name, predicted sigma / target, the limit
    behind the target), largest first."""
    return sorted(((k, v, evaluation.reasons.get(k, "")) for k, v in evaluation.worst.items() if v >= limit),
                  key=lambda kv: -kv[1])


def _axis_text(vector) -> str:
    v = np.asarray(vector, dtype=float)
    i = int(np.argmax(np.abs(v)))
    return ("+" if v[i] > 0 else "-") + "xyz"[i]


def _deg(x: float, unit: str = "deg") -> str:
    return f"{math.degrees(x):.12g} {unit}"


def _settle(spec, unit: str) -> dict:
    out = {"tolerance": _deg(spec.settle_tolerance, unit), "time": f"{spec.settle_time:.12g} s"}
    if spec.settle_timeout is not None:
        out["timeout"] = f"{spec.settle_timeout:.12g} s"
    return out


def _spec_entry(spec) -> dict:
    head = {"name": spec.name, **({"tags": list(spec.tags)} if spec.tags else {})}
    if isinstance(spec, PositionSpec):
        body = dict(head)
        if spec.attitude is not None:
            a = spec.attitude
            attitude = {"up": _axis_text(a.up)}
            if a.tilt_about is not None:
                attitude.update(tilt_about=_axis_text(a.tilt_about), tilt=_deg(a.tilt))
            if a.turn is not None:
                attitude["turn"] = _deg(a.turn)
            if a.imu is not None:
                attitude["imu"] = a.imu
            body["attitude"] = attitude
        else:
            body["angles"] = {axis: _deg(value) for axis, value in spec.angles.items()}
        body.update(settle=_settle(spec, "deg"), record=f"{spec.record:.12g} s")
        return {"position": body}
    if isinstance(spec, RateSpec):
        body = dict(head)
        if spec.axis is not None:
            body["axis"] = spec.axis
        else:
            body["about"] = _axis_text(spec.about)
            if spec.imu is not None:
                body["imu"] = spec.imu
        body["rate"] = _deg(spec.rate, "deg/s")
        if spec.acceleration is not None:
            body["acceleration"] = _deg(spec.acceleration, "deg/s^2")
        body["settle"] = _settle(spec, "deg/s")
        if spec.revolutions is not None:
            body["revolutions"] = int(spec.revolutions)
        else:
            body["record"] = f"{spec.record:.12g} s"
        return {"rate": body}
    if isinstance(spec, WaitSpec):
        return {"wait": {**head, "duration": f"{spec.record:.12g} s"}}
    if isinstance(spec, PromptSpec):
        body = {**head, "message": spec.message}
        if spec.fixture is not None:
            imu, rotation = spec.fixture
            angles = rotation.as_euler("ZYX", degrees=True)
            body["fixture"] = {**({"imu": imu} if imu else {}),
                               "mount": {"sequence": "ZYX", "angles": [f"{a:.12g} deg" for a in angles]}}
        return {"prompt": body}
    raise BenchError(f"bench design cannot write a {type(spec).__name__} step")


def procedure_text(procedure: Procedure, note: str) -> str:
    """``procedure`` as a procedure file of its steps, one by one (sweeps and includes written out)."""
    import yaml

    document = {"procedure": procedure.name, "description": procedure.description or procedure.name}
    if procedure.analyses:
        document["analyses"] = list(procedure.analyses)
    document["steps"] = [_spec_entry(s) for s in procedure.steps]
    header = "".join(f"# {line}\n" for line in note.splitlines())
    return header + yaml.safe_dump(document, sort_keys=False, allow_unicode=True, width=120)
