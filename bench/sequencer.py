"""The sequencer: runs a compiled plan on a station and tells its event stream.

Every step commands the table, waits until the table has held its target
within the step's tolerance for the settle time, then records for the step's
duration. Samples are drained from every device on every tick and all of
them are published with the step that was running, motion included, so no
sample is ever dropped; the step's ``StepTimes`` say which part is the
measurement. Whatever happens, the ``finally`` path commands the table to
stop and waits for it, and the run ends with ``RunFinished`` saying what
happened (complete, or aborted with the reason). What becomes of the events
is the subscribers' business (:mod:`bench.events`): the run store writes
them, nothing here touches a file.
"""

from __future__ import annotations

import logging
import math
import signal
from dataclasses import dataclass

import numpy as np

from analysis.kinematics import wrap_angle
from bench.assembly import Station
from bench.operator import Operator, OperatorCancelled
from bench.events import (EventStream, Fault, ImuBlock, LinkStatistics, PromptAnswered, RunFinished, RunStarted,
                          StepFinished, StepStarted, StepTimes, TableBlock)
from bench.plan import Plan, PlanStep, PositionStep, PromptStep, RateStep, WaitStep
from common.clock import utc_now
from common.errors import BenchError, DeviceError, RunWriteError, StepTimeout
from drivers.features import DescribesFaults
from drivers.table.protocol import FAULT_FLAGS, AxisFlag, TableStates

log = logging.getLogger("bench")

SETTLE_TICK = 0.25  # s: a settling poll lasts at least this or the step's record, at most the clock's tick
STOPPED_RATE = math.radians(1e-3)  # rad/s: an axis slower than this has stopped
STOP_TIMEOUT = 60.0  # s allowed for the table to come to rest in the finally path


class Interrupted(BenchError):
    """The run was stopped from outside (Ctrl-C, SIGTERM)."""


class StopRequest:
    """Signal handler that asks the sequencer to stop at its next tick.

    Raising from a signal handler can land anywhere, even in a finaliser where
    Python ignores it; setting a flag that the sequencer polls cannot be lost.
    A second signal, or one during a blocking operator prompt, raises
    KeyboardInterrupt at once, except during teardown: stopping the table and
    closing the run file are never cut short.
    """

    def __init__(self):
        self.reason: str | None = None
        self.blocking = False
        self.tearing_down = False

    def __call__(self, signum, frame) -> None:
        first = self.reason is None
        if signum == signal.SIGINT:
            self.reason = "interrupted by the operator (Ctrl-C)"
        else:
            self.reason = f"stopped by signal {signal.Signals(signum).name}"
        if (self.blocking or not first) and not self.tearing_down:
            raise KeyboardInterrupt

    def check(self) -> None:
        if self.reason is not None:
            raise Interrupted(self.reason)


@dataclass(frozen=True)
class RunResult:
    status: str
    reason: str
    steps_completed: int
    table_stopped: bool


class SettleTracker:
    """Finds when the table has stayed within tolerance for ``settle_time``.

    Position steps check every axis' angle against its target (wrapped
    difference), rate steps the rate axis' rate against the commanded rate.
    States from before ``not_before`` (the step's start) do not count: on
    real time, the first drain of a step holds the table's states since the
    last one, and a table already at its target then would have "settled"
    before the step began, its window ending before any sample of it.
    """

    def __init__(self, step: PositionStep | RateStep, axis_names: tuple[str, ...], not_before: float = -np.inf):
        self.step = step
        self.axis = axis_names.index(step.rate_axis) if isinstance(step, RateStep) else None
        self.targets = np.array(step.targets) if isinstance(step, PositionStep) else None
        self.not_before = not_before
        self.since: float | None = None

    def update(self, states: TableStates) -> float | None:
        """Feed a block of states; returns the record start time once settled."""
        keep = states.time >= self.not_before
        if not np.any(keep):
            return None
        time = states.time[keep]
        if self.targets is not None:
            ok = np.all(np.abs(wrap_angle(states.angle[keep] - self.targets)) <= self.step.settle_tolerance, axis=1)
        else:
            ok = np.abs(states.rate[keep, self.axis] - self.step.rate) <= self.step.settle_tolerance
        bad = np.nonzero(~ok)[0]
        if len(bad):
            last = bad[-1]
            self.since = float(time[last + 1]) if last + 1 < len(time) else None
        elif self.since is None:
            self.since = float(time[0])
        if self.since is not None and time[-1] - self.since >= self.step.settle_time - 1e-9:
            return self.since + self.step.settle_time
        return None


class Sequencer:
    def __init__(self, plan: Plan, station: Station, operator: Operator, events: EventStream,
                 stop: StopRequest | None = None, first_step: int = 0, fast_forward: bool = False):
        """Run ``plan`` on ``station``, publishing what happens to ``events``
        (:mod:`bench.events`). ``first_step`` > 0 resumes an interrupted run
        there: steps before it are skipped (their fixture changes applied),
        or, with ``fast_forward`` (a simulated station), executed again and
        published as ``stored`` so the simulation reaches the state the
        interrupted run had."""
        self.plan = plan
        self.events = events
        self.first_step = first_step
        self.fast_forward = fast_forward
        self.stop = stop or StopRequest()
        self.station = station
        self.operator = operator
        self.clock = station.clock
        self.axis_names = station.config.table.axis_names
        self.mounts = {name: rot.as_matrix() for name, rot in plan.initial_mounts.items()}
        self.current: PlanStep | None = None  # the step started and not yet finished
        self.completed = first_step
        self._last_sample: dict[str, float] = {}  # bench time of each IMU's last sample (set when the run starts)
        self._last_state = 0.0
        self._started = -np.inf  # bench time the run started (set when it does)
        periods = [1.0 / station.config.table.state_rate_hz] + [1.0 / i.sample_rate_hz for i in station.config.imus]
        self._slowest_period = max(periods)

    # -- the run -----------------------------------------------------------------------------------
    def run(self) -> RunResult:
        status, reason, stopped_by = "aborted", "", "fault"  # stopped_by: who ended an aborted run (acceptance reads it)
        try:
            # silence is measured from now: a resumed hardware run's clock does not start at 0
            started = self._started = self.clock.now()
            self.events.publish(RunStarted(started, self.first_step))
            self._last_sample = dict.fromkeys(self.station.imus, started)
            self._last_state = started
            for imu in self.station.imus.values():
                imu.start()
            for step in self.plan.steps:
                if step.index < self.first_step and not self.fast_forward:
                    self._apply_fixture(step)
                else:
                    self._run_step(step)
            status = "complete"
        except KeyboardInterrupt:
            reason, stopped_by = self.stop.reason or "interrupted by the operator (Ctrl-C)", "operator"
        except Interrupted as exc:
            reason, stopped_by = str(exc), "operator"
        except OperatorCancelled as exc:
            reason, stopped_by = f"{type(exc).__name__}: {exc}", "operator"
        except RunWriteError as exc:  # the run store could not keep a sample: its message says why
            reason = str(exc)
        except BenchError as exc:
            reason = f"{type(exc).__name__}: {exc}"
        except Exception as exc:  # a bug must still leave the table stopped and the data stored
            log.debug("unexpected error during the run", exc_info=True)  # the traceback only with --verbose
            reason = f"unexpected {type(exc).__name__}: {exc}"
        finally:
            self.stop.tearing_down = True
            if reason:
                self._publish_quietly(Fault(reason, stopped_by))
            stopped = self._stop_table()
            self._close_devices()
            if self.current is not None:
                self.events.publish(StepFinished(self.current.index, "incomplete", self.clock.now()))
                self.current = None
            self._link_statistics()
            self.events.publish(RunFinished(status, reason, stopped, "" if status == "complete" else stopped_by))
        if reason:
            log.error("run aborted: %s", reason)
        return RunResult(status, reason, self.completed, stopped)

    def _run_step(self, step: PlanStep) -> None:
        self.station.begin_step(step)
        t0 = self.clock.now()
        self.current = step
        self.events.publish(StepStarted(step, t0, dict(self.mounts), stored=step.index < self.first_step))
        tracker = None
        match step:
            case PositionStep():
                self.station.table.move_to(dict(zip(self.axis_names, step.targets)))
                tracker = SettleTracker(step, self.axis_names, t0)
            case RateStep():
                self.station.table.set_rate(step.rate_axis, step.rate, step.acceleration)
                tracker = SettleTracker(step, self.axis_names, t0)
            case WaitStep():
                pass
            case PromptStep():
                self.stop.blocking = True
                try:
                    answered = self.operator.confirm(step.message)
                finally:
                    self.stop.blocking = False
                self.events.publish(PromptAnswered(str(answered or ""), utc_now()))
                self._apply_fixture(step)
            case _:
                raise TypeError(f"the sequencer cannot run a {type(step).__name__}")
        record_start: float | None = None
        if tracker is None:  # nothing moves: the measurement starts with the step
            record_start = t0
            self.events.publish(StepTimes(record_start, record_start + step.record))
        while True:
            states = self._poll()
            self.stop.check()
            now = self.clock.now()
            if record_start is None:
                record_start = tracker.update(states)
                if record_start is not None:
                    self.events.publish(StepTimes(record_start, record_start + step.record, record_start - step.settle_time))
                elif now - t0 > step.settle_timeout:
                    raise StepTimeout(
                        f"step {step.index} ({step.name}): the table did not settle within "
                        f"{step.settle_timeout:.1f} s (tolerance {step.settle_tolerance:.3g}, settle time {step.settle_time:g} s)"
                    )
            if record_start is not None and self._have_data_until(record_start + step.record):
                break
            if record_start is None:
                # Not settled by the last state: the record cannot end within `record` of it, so a poll that
                # long cannot overrun the step (a virtual clock polls in few, large blocks).
                dt = min(self.clock.tick, max(SETTLE_TICK, step.record - self._slowest_period))
            else:
                dt = min(self.clock.tick, max(record_start + step.record - now, 0.0) + self._slowest_period)
            self.clock.sleep(dt)
        self._link_statistics()
        self.events.publish(StepFinished(step.index, "complete", self.clock.now()))
        self.current = None  # only now: a step whose end could not be stored is finished as incomplete
        if step.index >= self.first_step:
            self.completed += 1

    def _apply_fixture(self, step: PlanStep) -> None:
        """The mounts a step changes (a skipped step's still hold on a resume)."""
        for name, mount in step.fixture_changes:
            self.station.apply_fixture(name, mount)
            self.mounts[name] = mount.as_matrix()

    # -- data ------------------------------------------------------------------------------------
    def _poll(self) -> TableStates:
        """Drain the table and every IMU into the running step; check faults."""
        states = self.station.table.read_states()
        if len(states) and states.time[0] < self._started:
            # what a simulated table made between its start and the run's (a paced clock runs meanwhile)
            keep = states.time >= self._started
            states = TableStates(time=states.time[keep], angle=states.angle[keep], rate=states.rate[keep],
                                 flags=states.flags[keep])
        if len(states):
            self._last_state = float(states.time[-1])
            self.events.publish(TableBlock(states))
        now = self.clock.now()
        for name, imu in self.station.imus.items():
            samples = imu.read()
            if len(samples):
                self._last_sample[name] = float(samples.time[-1])
                self.events.publish(ImuBlock(name, samples))
            elif now - self._last_sample[name] > max(1.0, 20.0 / imu.sample_rate_hz) + self.clock.tick:
                raise DeviceError(f"IMU {name} has sent no sample since t = {self._last_sample[name]:.3f} s")
        faults = states.flags & np.uint16(FAULT_FLAGS) if len(states) else None
        if faults is not None and faults.any():
            row, axis = map(int, np.argwhere(faults)[0])
            names = "|".join(f.name for f in AxisFlag if f & int(faults[row, axis]))
            table = self.station.table
            detail = f" ({table.describe_fault(axis)})" if isinstance(table, DescribesFaults) else ""
            raise DeviceError(f"table axis {self.axis_names[axis]} reports {names}{detail} at t = {states.time[row]:.3f} s")
        return states

    def _have_data_until(self, t: float) -> bool:
        return self._last_state >= t - 1e-9 and all(last >= t - 1e-9 for last in self._last_sample.values())

    def _link_statistics(self) -> None:
        self._publish_quietly(LinkStatistics(self.station.link_statistics()), "the link statistics")

    def _publish_quietly(self, event, what: str = "") -> None:
        """Publish where a failure must not become the run's: counters are
        diagnostics, and a fault is already the reason the run ends."""
        try:
            self.events.publish(event)
        except Exception as exc:
            log.error("could not store %s: %s", what or type(event).__name__, exc)

    # -- teardown --------------------------------------------------------------------------------
    def _stop_table(self) -> bool:
        """Command a stop and wait, bounded, until every axis is at rest.
        Never raises: this runs in the ``finally`` path."""
        try:
            self.station.table.stop()
        except Exception as exc:
            log.error("could not command the table to stop: %s", exc)
            return False
        deadline = self.clock.now() + STOP_TIMEOUT
        while self.clock.now() < deadline:
            try:
                states = self.station.table.read_states()
            except Exception as exc:
                log.error("lost the table while it was stopping: %s", exc)
                return False
            if self.current is not None:
                if len(states):
                    self.events.publish(TableBlock(states))
                for name, imu in self.station.imus.items():
                    try:
                        samples = imu.read()
                        if len(samples):
                            self.events.publish(ImuBlock(name, samples))
                    except Exception as exc:  # the IMU's fault is already the run's; the table still must stop
                        log.warning("IMU %s while the table was stopping: %s", name, exc)
            if len(states) and np.all(np.abs(states.rate[-1]) < STOPPED_RATE) and not (states.flags[-1] & AxisFlag.MOVING).any():
                return True
            self.clock.sleep(min(self.clock.tick, SETTLE_TICK))
        log.error("the table did not come to rest within %.0f s of the stop command", STOP_TIMEOUT)
        return False

    def _close_devices(self) -> None:
        for name, imu in self.station.imus.items():
            try:
                imu.stop()
            except Exception as exc:
                log.error("could not stop IMU %s: %s", name, exc)
