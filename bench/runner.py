"""One run, start to end: build the station, open the run file, sequence the plan.

The CLI's ``bench run`` and the tests both come through :func:`run_plan`, so
that what is tested is what users run.
"""

from __future__ import annotations

import secrets
import signal
import threading
from dataclasses import dataclass
from pathlib import Path

from bench import __version__
from bench.assembly import Station, build_station, clock_for
from bench.operator import Operator
from bench.plan import Plan
from bench.progress import Progress
from bench.resume import ResumePoint
from bench.runstore import RunMeta, RunWriter, new_run_id
from bench.sequencer import RunResult, Sequencer, StopRequest
from common.clock import RealClock, VirtualClock
from common.errors import PlanRefused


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
    progress: Progress | None = None,
    resume: ResumePoint | None = None,
    mode: str | None = None,
    attrs: dict | None = None,
) -> RunOutcome:
    """Run ``plan`` and store it under ``out_dir``; refuses a plan with violations.
    ``resume`` continues an interrupted run in its own file instead. ``mode``
    overrides the run's mode (``replay``), ``attrs`` are added to the new
    file's root attributes.

    ``station`` may be given already built (tests inject faults this way);
    otherwise it is built from ``plan.station`` with ``seed``. Ctrl-C and
    SIGTERM end the run at the next tick: table stopped, data kept, run
    marked aborted.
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
            writer = RunWriter(path, plan, meta)
            writer.file.attrs.update(attrs or {})
        stop = StopRequest()
        handled = (signal.SIGINT, signal.SIGTERM)
        in_main_thread = threading.current_thread() is threading.main_thread()
        previous = {s: signal.signal(s, stop) for s in handled} if in_main_thread else {}
        try:
            result = Sequencer(plan, station, writer, operator, progress, stop,
                               fast_forward=resume is not None and plan.station.simulated).run()
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)
    finally:
        station.close()
    return RunOutcome(result, path, run_id, seed, writer.broken)
