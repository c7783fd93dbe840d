"""Compiling a procedure against a station into a plan that can be dry-run.

:func:`compile_plan` resolves every attitude to table angles and every
"rate about an IMU axis" to a table axis, checks table limits (range, rate,
acceleration) and reachability, and estimates each step's duration with the
same motion profiles the simulator uses. Violations are collected, not
raised, so ``bench plan`` can show them all; ``bench run`` refuses a plan
that has any. Warnings are what will probably, not surely, go wrong.
Nothing here touches a device.

Settle timeouts: a timeout shorter than the settle time, or than the
time-optimal move at the axis limits plus the settle time, cannot be met by
any table and is a violation; one shorter than the estimate that adds the
servo's ringing is a warning (a real servo rings differently).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
from scipy.spatial.transform import Rotation

from analysis.motion_profile import Servo, duration, plan_move, plan_rate
from bench.attitude import aligned_axis, solve_attitude
from bench.procedure import (BOUNDS_CAP, PositionSpec, Procedure, PromptSpec, RateSpec, StepSpec, TemperatureSpec,
                             WaitSpec)
from bench.station import StationConfig

SETTLE_MARGIN = 30.0  # s added to the estimated move and settle time for the default timeout
SOAK_MARGIN = 600.0  # s added to twice a temperature step's estimate for its default timeout
AIR_BAND = 1.0  # degC: the soak starts once the ramp is done and the chamber's air is this close to the setpoint


@dataclass(frozen=True, eq=False)
class PlanStep:
    """One executable step: what every kind has. Times s.

    Each kind is a subclass with only its own fields, its table command
    (:meth:`command`, stored with the step) and its one-line description
    (:meth:`describe`, for ``bench plan``). ``record`` is the recording
    length after settling (0 for none); ``refused``: the step has a
    violation (its command is incomplete or as far as it could be resolved).
    """

    kind: ClassVar[str]
    index: int
    name: str
    tags: tuple[str, ...]
    source: str
    estimated_start: float
    estimated_duration: float
    refused: bool

    def command(self, axis_names: tuple[str, ...]) -> dict:
        """The step's command in SI, JSON-ready (stored with the step)."""
        return {"kind": self.kind, "record_s": self.record}

    def command_json(self, axis_names: tuple[str, ...]) -> str:
        return json.dumps(self.command(axis_names))

    def describe(self, axis_names: tuple[str, ...]) -> str:
        """The command in one line; a refused step says so."""
        return self._describe(axis_names) + ("  [refused: see the violations]" if self.refused else "")

    def _describe(self, axis_names: tuple[str, ...]) -> str:
        raise NotImplementedError

    @property
    def fixture_changes(self) -> tuple[tuple[str, Rotation], ...]:
        """(IMU, new body-to-platform rotation) for every mount the step changes."""
        return ()


@dataclass(frozen=True, eq=False)
class _Settling:
    """When a table step's measurement may start: within ``settle_tolerance``
    (rad or rad/s; None where the step could not be resolved) for
    ``settle_time`` s, no later than ``settle_timeout`` s after the command."""

    settle_tolerance: float | None
    settle_time: float
    settle_timeout: float

    def _settle_command(self) -> dict:
        if self.settle_tolerance is None:
            return {}
        return {"settle_tolerance": self.settle_tolerance, "settle_time_s": self.settle_time,
                "settle_timeout_s": self.settle_timeout}


@dataclass(frozen=True, eq=False)
class PositionStep(_Settling, PlanStep):
    """Hold every axis at ``targets`` (rad, absolute, in axis order), then record.
    ``attitude``: the IMU attitude the targets were solved for, as written."""

    kind: ClassVar[str] = "position"
    targets: tuple[float, ...]
    attitude: str | None
    record: float

    def command(self, axis_names: tuple[str, ...]) -> dict:
        out: dict = {"kind": self.kind, "targets_rad": dict(zip(axis_names, self.targets))}
        if self.attitude:
            out["attitude"] = self.attitude
        return out | self._settle_command() | {"record_s": self.record}

    def _describe(self, axis_names: tuple[str, ...]) -> str:
        angles = ", ".join(f"{n} {math.degrees(a):8.3f}" for n, a in zip(axis_names, self.targets))
        return f"angles [{angles}] deg"


@dataclass(frozen=True, eq=False)
class RateStep(_Settling, PlanStep):
    """Turn ``rate_axis`` at ``rate`` (rad/s) after a ramp of ``acceleration``
    (rad/s^2), then record; the three None where no axis could carry it.
    ``about``: the IMU axis asked for, as written; ``revolutions``: the
    record as a number of turns."""

    kind: ClassVar[str] = "rate"
    rate_axis: str | None
    rate: float | None
    acceleration: float | None
    about: str | None
    revolutions: int | None
    record: float

    def command(self, axis_names: tuple[str, ...]) -> dict:
        out: dict = {"kind": self.kind}
        if self.rate_axis is not None:
            out.update(axis=self.rate_axis, rate_rad_s=self.rate, acceleration_rad_s2=self.acceleration)
            if self.about:
                out["about"] = self.about
            if self.revolutions:
                out["revolutions"] = self.revolutions
        return out | self._settle_command() | {"record_s": self.record}

    def _describe(self, axis_names: tuple[str, ...]) -> str:
        if self.rate is None:
            return f"about {self.about or '?'}: no table axis"
        text = f"{self.rate_axis} at {math.degrees(self.rate):8.3f} deg/s, ramp {math.degrees(self.acceleration):g} deg/s^2"
        return text + (f", {self.revolutions} rev" if self.revolutions else "")


@dataclass(frozen=True, eq=False)
class WaitStep(PlanStep):
    """Record ``record`` s wherever the table is."""

    kind: ClassVar[str] = "wait"
    record: float

    def _describe(self, axis_names: tuple[str, ...]) -> str:
        return "hold"


@dataclass(frozen=True, eq=False)
class PromptStep(PlanStep):
    """Ask the operator to confirm ``message``, then apply ``fixture``."""

    kind: ClassVar[str] = "prompt"
    message: str
    fixture: tuple[tuple[str, Rotation], ...]
    record: ClassVar[float] = 0.0

    def command(self, axis_names: tuple[str, ...]) -> dict:
        out: dict = {"kind": self.kind, "record_s": self.record, "message": self.message}
        if self.fixture:
            out["fixture"] = {name: rot.as_matrix().tolist() for name, rot in self.fixture}
        return out

    def _describe(self, axis_names: tuple[str, ...]) -> str:
        return f"prompt: {self.message}" + (" (fixture change)" if self.fixture else "")

    @property
    def fixture_changes(self) -> tuple[tuple[str, Rotation], ...]:
        return self.fixture


@dataclass(frozen=True, eq=False)
class TemperatureStep(PlanStep):
    """Bring the chamber to ``setpoint`` degC at ``ramp`` degC/min (0: its
    fastest); the soak starts once the ramp has reached the setpoint and the
    air is within :data:`AIR_BAND` of it, and ends when the DUT's temperature
    has changed by less than ``soak_rate`` degC/min (None: at all, a fixed
    soak) for ``soak_time`` s; ``timeout`` s after the command the step fails.
    Then it records ``record`` s wherever the table is."""

    kind: ClassVar[str] = "temperature"
    setpoint: float
    ramp: float
    soak_rate: float | None
    soak_time: float
    timeout: float
    record: float
    wait: bool = True  # False: a continuous ramp; the step ends once the chamber is commanded
    ramp_time: float = 0.0  # s, the ramp at the slower of the step's and the chamber's rate (estimated)

    def command(self, axis_names: tuple[str, ...]) -> dict:
        return {"kind": self.kind, "setpoint_degC": self.setpoint, "ramp_degC_min": self.ramp,
                "soak_rate_degC_min": self.soak_rate, "soak_time_s": self.soak_time, "timeout_s": self.timeout,
                "record_s": self.record} | ({} if self.wait else {"wait": False})

    def _describe(self, axis_names: tuple[str, ...]) -> str:
        ramp = f"at {self.ramp:g} degC/min" if self.ramp else "at the chamber's fastest"
        if not self.wait:
            return f"chamber to {self.setpoint:g} degC {ramp} ({self.ramp_time:.0f} s); the steps after it run while it ramps"
        soak = (f"soak until the DUT changes less than {self.soak_rate:g} degC/min for {self.soak_time:g} s"
                if self.soak_rate is not None else f"soak {self.soak_time:g} s")
        return f"chamber to {self.setpoint:g} degC {ramp}, {soak}"


@dataclass(frozen=True, eq=False)
class Plan:
    procedure: Procedure
    station: StationConfig
    steps: tuple[PlanStep, ...]
    violations: tuple[str, ...]
    initial_mounts: dict[str, Rotation] = field(default_factory=dict)
    warnings: tuple[str, ...] = ()

    @property
    def estimated_duration(self) -> float:
        return sum(s.estimated_duration for s in self.steps)

    @property
    def ok(self) -> bool:
        return not self.violations


def compile_plan(procedure: Procedure, station: StationConfig) -> Plan:
    """Resolve, check and time every step of ``procedure`` on ``station``."""
    planner = _Planner(station)
    steps: list[PlanStep] = []
    clock = 0.0
    for spec in procedure.steps:
        step = planner.plan(spec, len(steps), clock)
        steps.append(step)
        clock += step.estimated_duration
    violations = planner.violations
    planner.warnings += _ramps_covered(steps) + _order_covered(procedure, steps)
    limit = procedure.bounds.max_duration
    if clock > limit:
        violations.append(f"{procedure.path}: the estimated duration {clock / 3600:.1f} h is longer than "
                          f"bounds.max_duration = {limit / 3600:g} h (a top-level 'bounds' block may raise it to "
                          f"{BOUNDS_CAP.max_duration / 3600:g} h)")
    return Plan(procedure, station, tuple(steps), tuple(violations), {imu.name: imu.mount for imu in station.imus},
                tuple(planner.warnings))


def _ramps_covered(steps: list[PlanStep]) -> list[str]:
    """A warning for each continuous ramp (``wait: false``) that outlasts the steps after it (up to the
    next temperature step): the rest of the ramp would not be measured."""
    out = []
    for k, step in enumerate(steps):
        if isinstance(step, TemperatureStep) and not step.wait:
            after = 0.0
            for later in steps[k + 1:]:
                if isinstance(later, TemperatureStep):
                    break
                after += later.estimated_duration
            if after < step.ramp_time:
                out.append(f"step {step.index} ({step.name}): the ramp takes {step.ramp_time:.0f} s and the steps after it "
                           f"{after:.0f} s; the last {100 * (1 - after / step.ramp_time):.0f} % of it is not measured")
    return out


def _order_covered(procedure: Procedure, steps: list[PlanStep]) -> list[str]:
    """A warning where the procedure's order over temperature needs more plateaus than it has
    (a continuous ramp measures between its setpoints, so it is not counted so)."""
    order = procedure.temperature_order
    temperatures = [s for s in steps if isinstance(s, TemperatureStep)]
    plateaus = {s.setpoint for s in temperatures}
    if order is None or not temperatures or not all(s.wait for s in temperatures) or len(plateaus) > order:
        return []
    return [f"{procedure.path}: calibration.temperature_order {order} needs at least {order + 1} temperature plateaus; "
            f"the procedure has {len(plateaus)}: the coefficients above order {len(plateaus) - 1} will not be estimated"]


class _Planner:
    """What the table does from step to step while a plan is compiled: the
    targets it holds, the rates left running, each IMU's mount; one method
    per step kind turns a spec into its step from there."""

    def __init__(self, station: StationConfig):
        self.station = station
        self.table = station.table
        self.names = station.table.axis_names
        self.servo = Servo(2 * math.pi * self.table.servo.frequency_hz, self.table.servo.damping)
        self.mounts = {imu.name: imu.mount for imu in station.imus}
        n = station.chain.n
        self.angles = np.zeros(n)  # targets the table holds; the run starts from the home position
        self.rates = np.zeros(n)  # rate-mode rates left running by a rate step
        self.violations: list[str] = []
        self.warnings: list[str] = []
        self.chamber_setpoint = station.chamber.safe_setpoint if station.chamber else None  # a run starts from it

    def plan(self, spec: StepSpec, index: int, start: float) -> PlanStep:
        self._label, self._refused = f"{spec.where}: step {index} ({spec.name})", False
        common = {"index": index, "name": spec.name, "tags": spec.tags, "source": spec.where, "estimated_start": start}
        match spec:
            case PositionSpec():
                fields, estimate = self._position(spec)
                cls = PositionStep
            case RateSpec():
                fields, estimate = self._rate(spec)
                cls = RateStep
            case WaitSpec():
                fields, estimate, cls = {"record": spec.record}, spec.record, WaitStep
            case PromptSpec():
                fields, estimate, cls = self._prompt(spec), 0.0, PromptStep
            case TemperatureSpec():
                fields, estimate = self._temperature(spec)
                cls = TemperatureStep
            case _:
                raise TypeError(f"no plan for a {type(spec).__name__}")
        return cls(estimated_duration=estimate, refused=self._refused, **common, **fields)

    def _refuse(self, text: str) -> None:
        self.violations.append(f"{self._label}: {text}")
        self._refused = True

    def _check_timeout(self, spec: PositionSpec | RateSpec, least: float, estimate: float) -> float:
        """The step's settle timeout, checked: ``least`` is the move or ramp at
        the axis limits (s), ``estimate`` with the servo's ringing; without one
        given, twice the estimate plus a margin."""
        timeout = spec.settle_timeout
        if timeout is None:
            return 2 * (estimate + spec.settle_time) + SETTLE_MARGIN
        if timeout < spec.settle_time:
            self._refuse(f"settle timeout {timeout:g} s is shorter than the settle time {spec.settle_time:g} s; "
                         "the step can never settle in time")
        elif timeout < least + spec.settle_time:
            self._refuse(f"settle timeout {timeout:g} s is shorter than the motion at the axis limits ({least:.1f} s) "
                         f"plus the settle time ({spec.settle_time:g} s); no table can settle in time")
        elif timeout < estimate + spec.settle_time:
            self.warnings.append(f"{self._label}: settle timeout {timeout:g} s is shorter than "
                                 f"the estimated motion and ringing ({estimate:.1f} s) plus the settle time "
                                 f"({spec.settle_time:g} s); the step will probably time out")
        return timeout

    def _imu(self, name: str | None) -> str:
        if name is None:
            return self.station.imus[0].name
        if name not in self.mounts:
            self._refuse(f"no IMU named {name!r} on station {self.station.name} (IMUs: {', '.join(self.mounts)})")
            return self.station.imus[0].name
        return name

    def _position(self, spec: PositionSpec) -> tuple[dict, float]:
        names, table, rates = self.names, self.table, self.rates
        target = self.angles.copy()
        if spec.angles is not None:
            for axis, value in spec.angles.items():
                if axis not in names:
                    self._refuse(f"the table has no axis {axis!r} (axes: {', '.join(names)})")
                    continue
                target[names.index(axis)] = value
            for i in np.nonzero(rates)[0]:
                if names[i] not in spec.angles:
                    self._refuse(f"axis {names[i]} is still turning from a rate step; give its angle")
            for i, cfg in enumerate(table.axes):
                if cfg.range is not None and not cfg.range[0] <= target[i] <= cfg.range[1]:
                    self._refuse(f"axis {cfg.name} angle {math.degrees(target[i]):.4f} deg is outside its range "
                                 f"[{math.degrees(cfg.range[0]):g}, {math.degrees(cfg.range[1]):g}] deg")
        else:
            att = spec.attitude
            solved = solve_attitude(self.station.chain, table.axes, self.mounts[self._imu(att.imu)], att, self.angles)
            if isinstance(solved, str):
                self._refuse(solved)
            else:
                target = solved
        move = least = settle = 0.0
        for i, cfg in enumerate(table.axes):
            # an axis leaving a rate step may stop anywhere: allow a full turn (but it takes at least its stop)
            start = target[i] - math.pi if rates[i] else self.angles[i]
            pieces = plan_move(start, rates[i], target[i], cfg.rate_limit, cfg.acceleration_limit)
            move = max(move, duration(pieces))
            least = max(least, abs(rates[i]) / cfg.acceleration_limit if rates[i] else duration(pieces))
            if pieces:
                settle = max(settle, self.servo.settle_time(cfg.acceleration_limit, spec.settle_tolerance))
        timeout = self._check_timeout(spec, least, move + settle)
        self.angles, self.rates = target, np.zeros(len(target))
        fields = {"targets": tuple(float(x) for x in target), "attitude": spec.attitude.text if spec.attitude else None,
                  "settle_tolerance": spec.settle_tolerance, "settle_time": spec.settle_time, "settle_timeout": timeout,
                  "record": spec.record}
        return fields, move + settle + spec.settle_time + spec.record

    def _rate(self, spec: RateSpec) -> tuple[dict, float]:
        names = self.names
        unresolved = {"rate_axis": None, "rate": None, "acceleration": None, "about": spec.about_text,
                      "revolutions": None, "settle_tolerance": None, "settle_time": 0.0, "settle_timeout": math.inf,
                      "record": spec.record}
        axis_index, sign = None, 1.0
        if spec.axis is not None:
            if spec.axis not in names:
                self._refuse(f"the table has no axis {spec.axis!r} (axes: {', '.join(names)})")
            else:
                axis_index = names.index(spec.axis)
        else:
            continuous = [cfg.continuous for cfg in self.table.axes]
            found = aligned_axis(self.station.chain, self.mounts[self._imu(spec.imu)], self.angles, spec.about, continuous)
            if found is None:
                self._refuse(f"no table axis is aligned with IMU axis {spec.about_text} here; position the IMU so that "
                             "one is, or change the fixture with a prompt step")
            else:
                axis_index, sign = found
        if axis_index is None:
            return unresolved, spec.record
        cfg = self.table.axes[axis_index]
        rate = sign * spec.rate
        acceleration = spec.acceleration if spec.acceleration is not None else cfg.acceleration_limit
        if cfg.range is not None:
            self._refuse(f"axis {cfg.name} has a limited range and cannot turn continuously"
                         + (f" (the rate is about IMU axis {spec.about_text}: change the fixture so that a continuous "
                            "axis carries it)" if spec.about_text else ""))
        if abs(rate) > cfg.rate_limit:
            self._refuse(f"rate {math.degrees(abs(rate)):g} deg/s exceeds axis {cfg.name}'s limit of "
                         f"{math.degrees(cfg.rate_limit):g} deg/s")
        if acceleration > cfg.acceleration_limit:
            self._refuse(f"acceleration {math.degrees(acceleration):g} deg/s^2 exceeds axis {cfg.name}'s limit of "
                         f"{math.degrees(cfg.acceleration_limit):g} deg/s^2")
        for i in np.nonzero(self.rates)[0]:
            if i != axis_index:
                self._refuse(f"axis {names[i]} is still turning from a rate step; stop it with a position step first")
        ramp = duration(plan_rate(self.rates[axis_index], rate, acceleration))
        settle = self.servo.rate_settle_time(acceleration, spec.settle_tolerance) if ramp else 0.0
        timeout = self._check_timeout(spec, ramp, ramp + settle)
        self.rates = self.rates.copy()
        self.rates[axis_index] = rate
        fields = unresolved | {"rate_axis": cfg.name, "rate": rate, "acceleration": acceleration,
                               "revolutions": spec.revolutions, "settle_tolerance": spec.settle_tolerance,
                               "settle_time": spec.settle_time, "settle_timeout": timeout}
        return fields, ramp + settle + spec.settle_time + spec.record

    def _prompt(self, spec: PromptSpec) -> dict:
        fixture: tuple[tuple[str, Rotation], ...] = ()
        if spec.fixture is not None:
            who, mount = spec.fixture
            affected = [self._imu(who)] if who is not None else list(self.mounts)
            for name in affected:
                self.mounts[name] = mount
            fixture = tuple((name, mount) for name in affected)
        return {"message": spec.message, "fixture": fixture}

    def _temperature(self, spec: TemperatureSpec) -> tuple[dict, float]:
        """Checked against the station's chamber; the estimate from its thermal model (the simulated
        one's, or a real one's ``estimate`` block, or the defaults): the ramp at the slower of the step's and the
        chamber's rate, the air's approach to the setpoint, the DUT's lag until its rate of change falls
        below the soak criterion, and the soak."""
        fields = {"setpoint": spec.setpoint, "ramp": spec.ramp, "soak_rate": spec.soak_rate,
                  "soak_time": spec.soak_time, "timeout": spec.timeout or math.inf, "record": spec.record}
        chamber = self.station.chamber
        if chamber is None:
            self._refuse(f"station {self.station.name} has no chamber; a temperature step needs one (a 'chamber' "
                         "block in the station file, docs/chamber.md)")
            return fields, spec.soak_time + spec.record
        if (problem := chamber.refusal(spec.setpoint, spec.ramp)) is not None:  # what the chamber itself refuses
            self._refuse(problem)
        change = spec.setpoint - self.chamber_setpoint
        limit = chamber.heat_rate if change > 0 else chamber.cool_rate
        if spec.ramp > limit * (1 + 1e-9):
            self._refuse(f"ramp {spec.ramp:g} degC/min is faster than the chamber {'heats' if change > 0 else 'cools'} "
                         f"({limit:g} degC/min)")
        rate = min(spec.ramp or math.inf, limit)  # degC/min
        model = chamber.thermal
        ramp_s = abs(change) / rate * 60.0
        fields |= {"wait": spec.wait, "ramp_time": ramp_s}
        self.chamber_setpoint = spec.setpoint
        if not spec.wait:  # no soak, so nothing to time out (0 in its command: JSON has no infinity)
            return fields | {"timeout": 0.0}, 0.0
        approach = model.air_tau * math.log(max(abs(change), AIR_BAND) / AIR_BAND) if spec.ramp == 0 else model.air_tau
        lag = 0.0
        if spec.soak_rate is not None and abs(change) > 0:
            # after a ramp at `rate` the DUT's rate of change decays with its own time constant
            lag = model.dut_tau * math.log(max(rate / spec.soak_rate, 1.0))
        estimate = ramp_s + approach + lag + spec.soak_time
        if spec.timeout is None:
            timeout = 2.0 * estimate + SOAK_MARGIN
        else:
            timeout = spec.timeout
            if timeout < ramp_s + spec.soak_time:
                self._refuse(f"timeout {timeout:g} s is shorter than the ramp at the chamber's rate ({ramp_s:.0f} s) "
                             f"plus the soak ({spec.soak_time:g} s); the step can never finish in time")
            elif timeout < estimate:
                self.warnings.append(f"{self._label}: timeout {timeout:g} s is shorter than the estimated ramp, approach "
                                     f"and soak ({estimate:.0f} s); the step will probably time out")
        return fields | {"timeout": timeout}, estimate + spec.record
