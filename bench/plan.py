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

import numpy as np
from scipy.spatial.transform import Rotation

from analysis.motion_profile import Servo, duration, plan_move, plan_rate
from bench.attitude import aligned_axis, solve_attitude
from bench.procedure import BOUNDS_CAP, Procedure, StepSpec
from bench.station import StationConfig

SETTLE_MARGIN = 30.0  # s added to the estimated move and settle time for the default timeout


@dataclass(frozen=True, eq=False)
class PlanStep:
    """One executable step. Angles rad, rates rad/s, accelerations rad/s^2, times s.

    ``targets`` holds every axis' absolute target for a position step;
    ``rate_axis``/``rate``/``acceleration`` the table command of a rate step;
    ``record`` the recording length after settling (0 for none).
    """

    index: int
    kind: str
    name: str
    tags: tuple[str, ...]
    source: str
    targets: tuple[float, ...] | None = None
    rate_axis: str | None = None
    rate: float | None = None
    acceleration: float | None = None
    about: str | None = None
    revolutions: int | None = None
    settle_tolerance: float | None = None
    settle_time: float = 0.0
    settle_timeout: float = math.inf
    record: float = 0.0
    message: str | None = None
    fixture: tuple[tuple[str, Rotation], ...] = ()
    attitude: str | None = None
    estimated_start: float = 0.0
    estimated_duration: float = 0.0
    refused: bool = False  # the step has a violation (its command is incomplete or as far as it could be resolved)

    def command(self, axis_names: tuple[str, ...]) -> dict:
        """The step's command in SI, JSON-ready (stored with the step)."""
        out: dict = {"kind": self.kind}
        if self.targets is not None:
            out["targets_rad"] = dict(zip(axis_names, self.targets))
        if self.attitude:
            out["attitude"] = self.attitude
        if self.rate_axis is not None:
            out.update(axis=self.rate_axis, rate_rad_s=self.rate, acceleration_rad_s2=self.acceleration)
            if self.about:
                out["about"] = self.about
            if self.revolutions:
                out["revolutions"] = self.revolutions
        if self.settle_tolerance is not None:
            out.update(settle_tolerance=self.settle_tolerance, settle_time_s=self.settle_time, settle_timeout_s=self.settle_timeout)
        out["record_s"] = self.record
        if self.message is not None:
            out["message"] = self.message
        if self.fixture:
            out["fixture"] = {name: rot.as_matrix().tolist() for name, rot in self.fixture}
        return out

    def command_json(self, axis_names: tuple[str, ...]) -> str:
        return json.dumps(self.command(axis_names))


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
    table = station.table
    chain = station.chain
    names = table.axis_names
    servo = Servo(2 * math.pi * table.servo.frequency_hz, table.servo.damping)
    mounts = {imu.name: imu.mount for imu in station.imus}
    default_imu = station.imus[0].name
    angles = np.zeros(chain.n)  # targets the table holds; the run starts from the home position
    rates = np.zeros(chain.n)  # rate-mode rates left running by a rate step
    continuous = [cfg.continuous for cfg in table.axes]
    violations: list[str] = []
    warnings: list[str] = []
    steps: list[PlanStep] = []
    clock = 0.0

    def refuse(spec: StepSpec, text: str) -> None:
        violations.append(f"{spec.where}: step {len(steps)} ({spec.name}): {text}")
        kw["refused"] = True  # the step being compiled

    def check_timeout(spec: StepSpec, least: float, estimate: float) -> None:
        """``least``: the move or ramp at the axis limits (s); ``estimate``: with the servo's ringing."""
        timeout = spec.settle_timeout
        if timeout is None:
            return
        if timeout < spec.settle_time:
            refuse(spec, f"settle timeout {timeout:g} s is shorter than the settle time {spec.settle_time:g} s; "
                         "the step can never settle in time")
        elif timeout < least + spec.settle_time:
            refuse(spec, f"settle timeout {timeout:g} s is shorter than the motion at the axis limits ({least:.1f} s) "
                         f"plus the settle time ({spec.settle_time:g} s); no table can settle in time")
        elif timeout < estimate + spec.settle_time:
            warnings.append(f"{spec.where}: step {len(steps)} ({spec.name}): settle timeout {timeout:g} s is shorter than "
                            f"the estimated motion and ringing ({estimate:.1f} s) plus the settle time ({spec.settle_time:g} s); "
                            "the step will probably time out")

    def imu_name(spec: StepSpec, name: str | None) -> str:
        if name is None:
            return default_imu
        if name not in mounts:
            refuse(spec, f"no IMU named {name!r} on station {station.name} (IMUs: {', '.join(mounts)})")
            return default_imu
        return name

    for spec in procedure.steps:
        kw: dict = {"index": len(steps), "kind": spec.kind, "name": spec.name, "tags": spec.tags, "source": spec.where}
        if spec.kind == "position":
            target = angles.copy()
            if spec.angles is not None:
                for axis, value in spec.angles.items():
                    if axis not in names:
                        refuse(spec, f"the table has no axis {axis!r} (axes: {', '.join(names)})")
                        continue
                    target[names.index(axis)] = value
                for i in np.nonzero(rates)[0]:
                    if names[i] not in spec.angles:
                        refuse(spec, f"axis {names[i]} is still turning from a rate step; give its angle")
                for i, cfg in enumerate(table.axes):
                    if cfg.range is not None and not cfg.range[0] <= target[i] <= cfg.range[1]:
                        refuse(spec, f"axis {cfg.name} angle {math.degrees(target[i]):.4f} deg is outside its range "
                               f"[{math.degrees(cfg.range[0]):g}, {math.degrees(cfg.range[1]):g}] deg")
            else:
                att = spec.attitude
                solved = solve_attitude(chain, table.axes, mounts[imu_name(spec, att.imu)], att, angles)
                if isinstance(solved, str):
                    refuse(spec, solved)
                else:
                    target = solved
                kw["attitude"] = att.text
            move = least = settle = 0.0
            for i, cfg in enumerate(table.axes):
                # an axis leaving a rate step may stop anywhere: allow a full turn (but it takes at least its stop)
                start = target[i] - math.pi if rates[i] else angles[i]
                pieces = plan_move(start, rates[i], target[i], cfg.rate_limit, cfg.acceleration_limit)
                move = max(move, duration(pieces))
                least = max(least, abs(rates[i]) / cfg.acceleration_limit if rates[i] else duration(pieces))
                if pieces:
                    settle = max(settle, servo.settle_time(cfg.acceleration_limit, spec.settle_tolerance))
            check_timeout(spec, least, move + settle)
            timeout = spec.settle_timeout if spec.settle_timeout is not None else 2 * (move + settle + spec.settle_time) + SETTLE_MARGIN
            kw.update(targets=tuple(float(x) for x in target), settle_tolerance=spec.settle_tolerance,
                      settle_time=spec.settle_time, settle_timeout=timeout, record=spec.record)
            estimate = move + settle + spec.settle_time + spec.record
            angles, rates = target, np.zeros(chain.n)
        elif spec.kind == "rate":
            axis_index, sign = None, 1.0
            kw.update(about=spec.about_text, record=spec.record)
            if spec.axis is not None:
                if spec.axis not in names:
                    refuse(spec, f"the table has no axis {spec.axis!r} (axes: {', '.join(names)})")
                else:
                    axis_index = names.index(spec.axis)
            else:
                found = aligned_axis(chain, mounts[imu_name(spec, spec.imu)], angles, spec.about, continuous)
                if found is None:
                    refuse(spec, f"no table axis is aligned with IMU axis {spec.about_text} here; position the IMU so that one is, "
                                 "or change the fixture with a prompt step")
                else:
                    axis_index, sign = found
            estimate = spec.record
            if axis_index is not None:
                cfg = table.axes[axis_index]
                rate = sign * spec.rate
                acceleration = spec.acceleration if spec.acceleration is not None else cfg.acceleration_limit
                if cfg.range is not None:
                    refuse(spec, f"axis {cfg.name} has a limited range and cannot turn continuously"
                                 + (f" (the rate is about IMU axis {spec.about_text}: change the fixture so that a continuous axis "
                                    "carries it)" if spec.about_text else ""))
                if abs(rate) > cfg.rate_limit:
                    refuse(spec, f"rate {math.degrees(abs(rate)):g} deg/s exceeds axis {cfg.name}'s limit of {math.degrees(cfg.rate_limit):g} deg/s")
                if acceleration > cfg.acceleration_limit:
                    refuse(spec, f"acceleration {math.degrees(acceleration):g} deg/s^2 exceeds axis {cfg.name}'s limit of "
                           f"{math.degrees(cfg.acceleration_limit):g} deg/s^2")
                for i in np.nonzero(rates)[0]:
                    if i != axis_index:
                        refuse(spec, f"axis {names[i]} is still turning from a rate step; stop it with a position step first")
                ramp = duration(plan_rate(rates[axis_index], rate, acceleration))
                settle = servo.rate_settle_time(acceleration, spec.settle_tolerance) if ramp else 0.0
                check_timeout(spec, ramp, ramp + settle)
                timeout = spec.settle_timeout if spec.settle_timeout is not None else 2 * (ramp + settle + spec.settle_time) + SETTLE_MARGIN
                kw.update(rate_axis=cfg.name, rate=rate, acceleration=acceleration,
                          revolutions=spec.revolutions, settle_tolerance=spec.settle_tolerance,
                          settle_time=spec.settle_time, settle_timeout=timeout, record=spec.record)
                estimate = ramp + settle + spec.settle_time + spec.record
                rates = rates.copy()
                rates[axis_index] = rate
        elif spec.kind == "wait":
            kw["record"] = spec.record
            estimate = spec.record
        else:  # prompt
            kw["message"] = spec.message
            estimate = 0.0
            if spec.fixture is not None:
                name = imu_name(spec, spec.fixture[0])
                affected = [name] if spec.fixture[0] is not None else list(mounts)
                for n in affected:
                    mounts[n] = spec.fixture[1]
                kw["fixture"] = tuple((n, spec.fixture[1]) for n in affected)
        steps.append(PlanStep(estimated_start=clock, estimated_duration=estimate, **kw))
        clock += estimate
    limit = procedure.bounds.max_duration
    if clock > limit:
        violations.append(f"{procedure.path}: the estimated duration {clock / 3600:.1f} h is longer than "
                          f"bounds.max_duration = {limit / 3600:g} h (a top-level 'bounds' block may raise it to "
                          f"{BOUNDS_CAP.max_duration / 3600:g} h)")
    return Plan(procedure, station, tuple(steps), tuple(violations), {imu.name: imu.mount for imu in station.imus},
                tuple(warnings))
