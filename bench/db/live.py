"""A run's rows in the results database while it runs.

:class:`LiveRows` follows the run's events (:mod:`bench.events`) in the
run's process and turns a few of them into small messages: the run and its
DUTs when it starts, each step as it ends, the run's status when it is
over. A process forked before the run writes them, each batch in one
transaction, and marks the run's row heard (``heard_utc``) every
:data:`bench.db.HEARTBEAT_S` while the run goes on. The run's process neither imports
the database nor waits for it: a message is put on a queue and the run
goes on. A database that does not answer is tried again (with growing
pauses) and the messages wait; what never lands is written from the run's
files when the command ends (:func:`bench.db.sync.index_paths`), as before,
and that index is the truth: :meth:`LiveRows.close` ends the writer first,
so a late live write can never go over it.

A run killed with its process (kill -9, a power cut) leaves its row
``running`` and unheard: the queries show it as ``silent`` once
:data:`bench.db.SILENT_AFTER_S` has passed without a sign, and ``bench db sync`` of
its folder reads the file it left (status ``interrupted``).

Rows are those of :mod:`bench.db.index` (steps as the run store keeps them);
the step a resumed simulated run executes again unrecorded is not written.
"""

from __future__ import annotations

import multiprocessing
import os
import queue
import signal
import sys
import time
from datetime import datetime, timedelta, timezone
from pathlib import Path

from bench.db import HEARTBEAT_S
from bench.events import Event, ImuBlock, RunFinished, RunOpened, RunStarted, StepFinished, StepStarted, StepTimes
from common.process import die_with_parent

CLOSE_WAIT_S = 1.0  # how long the command waits for the writer's last write before it ends it
RETRY_S = (1.0, 2.0, 5.0, 10.0, 15.0)  # pauses after failed writes; the last one repeats
_CLOSE = "close"


def utc_text(moment: datetime) -> str:
    """ISO 8601, UTC, milliseconds (as the run store writes times)."""
    return moment.astimezone(timezone.utc).isoformat(timespec="milliseconds").replace("+00:00", "Z")


class LiveRows:
    """A subscriber that has the run's rows written while it runs, into the
    database ``option`` (``--db``, or None: :func:`bench.db.engine.resolve`
    decides) for runs in ``folder``. Does nothing unless ``real_time`` (a
    simulated run on its virtual clock is over in seconds, and a writer's
    imports and writes on the other core would slow it and its analyses by
    about 7 %), nor where no process can be forked: the rows then come from
    the files when the command ends."""

    def __init__(self, option: str | None, folder: str | Path, real_time: bool = True):
        self._process = None
        self._step: dict | None = None
        self._completed = 0
        if not real_time or not sys.platform.startswith("linux"):  # fork is only safe enough there
            return
        context = multiprocessing.get_context("fork")
        self._queue = context.Queue()
        self._queue.cancel_join_thread()  # at exit, never wait for a writer that is gone or stuck
        self._connected = context.Event()
        try:
            self._process = context.Process(target=_writer, name="bench-live-rows", daemon=True,
                                            args=(os.getpid(), self._queue, self._connected, option, str(folder)))
            self._process.start()
        except OSError:  # no process to be had: no live rows
            self._process = None

    def _put(self, message) -> None:
        self._queue.put(message)

    def __call__(self, event: Event) -> None:
        if self._process is None:
            return
        match event:
            case ImuBlock(samples=samples):
                if self._step is not None:
                    self._step["samples"] += len(samples)
            case StepStarted(step=step, t=t, stored=stored):
                # a step a resumed simulation executes again, unrecorded: its row is there from before
                # None: a window not yet known (NULL if the step ends before its table settles)
                self._step = None if stored else {"step_index": step.index, "kind": step.kind, "name": step.name,
                                                  "status": "running", "t_start_s": t, "t_end_s": None,
                                                  "record_start_s": None, "record_end_s": None, "samples": 0}
            case StepTimes(record_start=start, record_end=end):
                if self._step is not None:
                    self._step.update(record_start_s=start, record_end_s=end)
            case StepFinished(status=status, t=t):
                if self._step is not None:
                    self._completed += status == "complete"
                    self._put(("step", dict(self._step, status=status, t_end_s=t), self._completed))
                    self._step = None
            case RunOpened(run_id=run_id, path=path, plan=plan, attrs=attrs, first_step=first):
                self._completed = first
                self._put(("opened", run_id, str(Path(os.path.abspath(path))), attrs,
                           [{"imu": i.name, "serial": i.serial, "model": i.model, "sample_rate_hz": i.sample_rate_hz}
                            for i in plan.station.imus]))
            case RunStarted(t=t):
                # as the run store sets it: the UTC time of bench time 0 (a resumed run keeps its own)
                self._put(("started", utc_text(datetime.now(timezone.utc) - timedelta(seconds=t))))
            case RunFinished(status=status, reason=reason, stopped_by=by):
                self._put(("finished", status, reason, by, utc_text(datetime.now(timezone.utc)), self._completed))

    def close(self) -> None:
        """The run is over: a writer with its database open makes its last
        write (within :data:`CLOSE_WAIT_S`) and ends; one that has not got
        that far (a short run, a database that does not answer) is ended at
        once. Call before the run is indexed from its files."""
        if self._process is None:
            return
        if self._connected.is_set():
            self._put(_CLOSE)
            self._process.join(CLOSE_WAIT_S)
        if self._process.is_alive():  # the index from the files follows at once: it writes the same rows
            self._process.kill()
            self._process.join()
        self._queue.close()
        self._process = None


class _Rows:
    """What the writer knows of the run, and what it has not written yet."""

    def __init__(self):
        self.run: dict | None = None
        self.duts: list[dict] = []
        self.steps: dict[int, dict] = {}  # not yet written, by index
        self.changed = False  # the run row has news

    def take(self, message) -> None:
        kind = message[0]
        if kind == "opened":
            from bench.db.index import run_row  # here, in the writer: the run's process imports no database

            _, run_id, path, a, duts = message
            # the file's own row as it is at the start; stopped_by: a resumed file still holds its last session's
            self.run = dict(run_row(Path(path), a, "running", run_id, None), stopped_by="")
            self.duts = [dict(d, run_id=run_id) for d in duts]
        elif self.run is None:  # the run file could not be opened: nothing to follow
            return
        elif kind == "started":
            self.run["started_utc"] = self.run["started_utc"] or message[1]
        elif kind == "step":
            _, row, completed = message
            self.steps[row["step_index"]] = dict(row, run_id=self.run["run_id"])
            self.run["steps_completed"] = completed
        elif kind == "finished":
            _, status, reason, by, ended, completed = message
            self.run.update(status=status, reason=reason, stopped_by=by, ended_utc=ended, steps_completed=completed)
        self.changed = True


def _writer(parent: int, messages, connected, option: str | None, folder: str) -> None:
    """The writing process: takes messages, writes what is new (and the
    heartbeat), retries what failed, until the run's process says close or dies."""
    die_with_parent(parent)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a Ctrl-C is the run's, which then closes this
    from bench.db.engine import resolve

    try:
        target = resolve(option, folder)
    except Exception:  # the database's settings are not readable: the command's own index says why
        os._exit(0)
    if target.url is None:
        os._exit(0)
    rows, engine = _Rows(), None
    due = 0.0  # monotonic time of the next write attempt
    pauses = iter(RETRY_S)  # from the first failure on: 1, 2, 5, 10, then every 15 s
    closing = failed = False
    while True:
        now = time.monotonic()
        try:
            message = messages.get(timeout=max(0.0, min(due - now, HEARTBEAT_S)) if rows.run else None)
            while True:
                if message == _CLOSE:
                    closing = True
                else:
                    rows.take(message)
                message = messages.get_nowait()
        except queue.Empty:
            pass
        except (EOFError, OSError):  # the run's process is gone
            closing = True
        if closing and (failed or not rows.changed):
            break
        if rows.run is None or time.monotonic() < due and not closing:
            continue
        try:
            if engine is None:
                engine = _open(target)
                connected.set()
            _write(engine, rows)
            failed, pauses = False, iter(RETRY_S)
            due = time.monotonic() + HEARTBEAT_S
        except Exception:  # down, busy or refusing: tried again later, and the index from the files follows anyway
            failed = True
            if engine is not None:
                engine.dispose()
                engine = None
            due = time.monotonic() + next(pauses, RETRY_S[-1])
        if closing:
            break
    if engine is not None:
        engine.dispose()
    os._exit(0)


def _open(target):
    from bench.db.engine import open_database

    return open_database(target)


def _write(engine, rows: _Rows) -> None:
    """Write the run's news (or only the heartbeat) in one transaction, as upserts
    (:func:`bench.db.index.write_entry`: the run's, its DUTs' and its steps' rows)."""
    from bench.db.index import Entry, write_entry

    run = dict(rows.run, heard_utc=utc_text(datetime.now(timezone.utc)))
    if not run["started_utc"]:  # opened, not yet started: the file's creation is the best time there is
        run["started_utc"] = run["heard_utc"]
    found = {name: [] for name in ("analyses", "parameters", "records", "record_duts", "measurements")}
    found.update(runs=[run], run_duts=rows.duts if rows.changed else [],
                 steps=list(rows.steps.values()) if rows.changed else [])
    with engine.begin() as connection:
        write_entry(connection, Entry(run["run_id"], found))
    rows.steps.clear()
    rows.changed = False
