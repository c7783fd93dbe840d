"""One run, start to end: build the station, open the run file, sequence the plan.

The CLI's ``bench run`` and the tests both come through :func:`run_plan`, so
that what is tested is what users run.
"""

from __future__ import annotations

import logging
import secrets
import signal
import threading
from dataclasses import dataclass, replace
from pathlib import Path

from bench import __version__
from bench.assembly import Station, build_station, clock_for
from bench.operator import Operator
from bench.plan import Plan
from bench.events import EventStream, RunOpened, Sink
from bench.resume import ResumePoint
from bench.runstore import RunMeta, RunRecorder, RunWriter, new_run_id
from bench.sequencer import RunResult, Sequencer, StopRequest
from common.clock import RealClock, VirtualClock
from common.errors import PlanRefused

log = logging.getLogger("bench")


@dataclass(frozen=True)
class RunOutcome:
    """``file_broken``: a write of the run file failed even in the room kept
    for the end (common/diskspace.py); the file holds what was on disk then,
    is left open, and HDF5 must not be used again in this process."""

    result: RunResult
    path: Path
    run_id: str
    seed: int
    file_broken: bool = False


def run_plan(
    plan: Plan,
    out_dir: str | Path,
    operator: Operator,
    seed: int | None = None,
    operator_name: str = "",
    station: Station | None = None,
    resume: ResumePoint | None = None,
    mode: str | None = None,
    attrs: dict | None = None,
    subscribers: tuple[Sink, ...] = (),
    stop: StopRequest | None = None,
) -> RunOutcome:
    """Run ``plan`` and store it under ``out_dir``; refuses a plan with violations.
    ``resume`` continues an interrupted run in its own file instead. ``mode``
    overrides the run's mode (``replay``), ``attrs`` are added to the new
    file's root attributes.

    ``subscribers`` (the console progress, a test's list) follow the run's
    events (:mod:`bench.events`) beside the run store; none of them can stop it.
    ``station`` may be given already built (tests inject faults this way);
    otherwise it is built from ``plan.station`` with ``seed``. Ctrl-C and
    SIGTERM (in the main thread), and ``stop`` set from another thread (the
    operator station's Abort), end the run at the next tick: table stopped,
    data kept, run marked aborted.
    """
    if not plan.ok:
        raise PlanRefused(list(plan.violations))
    if resume is not None:
        # a simulation restarts from its beginning and re-executes the stored steps unrecorded;
        # hardware continues where it is, its clock counting on from the run's start, gap included
        plan, seed, run_id, path = resume.plan, resume.seed, resume.run_id, resume.path
        clock = VirtualClock() if plan.station.simulated else RealClock(origin=resume.clock_origin())
    else:
        seed = seed if seed is not None else secrets.randbits(63)
        run_id = new_run_id()
        path = Path(out_dir) / f"{run_id}.h5"
        clock = clock_for(plan.station)
    station = station or build_station(plan.station, seed, clock)
    meta = RunMeta(run_id, mode or ("sim" if plan.station.simulated else "hardware"), __version__, operator_name, seed)
    try:
        if resume is not None:
            writer = RunWriter.resume(path, plan, resume.first_step, __version__)
        else:
            writer = RunWriter(path, plan, meta, attrs)
        events = EventStream(critical=(RunRecorder(writer),), others=subscribers)
        events.publish(RunOpened(run_id, path, plan, writer.root_attrs(), writer.first_step))
        stop = stop or StopRequest()
        handled = (signal.SIGINT, signal.SIGTERM)
        in_main_thread = threading.current_thread() is threading.main_thread()
        previous = {s: signal.signal(s, stop) for s in handled} if in_main_thread else {}
        try:
            result = Sequencer(plan, station, operator, events, stop, writer.first_step,
                               fast_forward=resume is not None and plan.station.simulated).run()
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)
    finally:
        station.close()
    result = replace(result, steps_completed=writer.completed)  # what the file holds complete is what counts
    if writer.broken:  # what the file says is what it held when the disk gave out
        if not result.reason:
            log.error("run aborted: %s", writer.failure)
        result = replace(result, status="aborted", reason=result.reason or str(writer.failure))
    return RunOutcome(result, path, run_id, seed, writer.broken)


def record_cancelled(plan: Plan, out_dir: str | Path, operator_name: str, reason: str) -> tuple[str, Path]:
    """The operator cancelled before anything ran: an aborted hardware run file
    with no steps, so that the attempt is on record; returns its id and path."""
    run_id = new_run_id()
    path = Path(out_dir) / f"{run_id}.h5"
    RunWriter(path, plan, RunMeta(run_id, "hardware", __version__, operator_name)).finish(
        "aborted", reason, stopped_by="operator")
    return run_id, path
