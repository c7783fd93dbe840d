"""``bench reanalyze``: the analyses and acceptance of stored runs done again
(after a software update or a limits change), beside the runs' own, on Dask.

A re-analysis never writes over anything of a run's. Each run gets a view
of its own in the re-analysis' folder, ``FOLDER/ID/RUN.h5``, a symbolic link
to the run file (read only, never copied: its SHA-256 is the run's), whose
``FOLDER/ID/RUN/`` receives what ``bench run`` would have written beside it:
the analyses, the calibration files, a sealed acceptance record and its
certificate, through the same code (:mod:`bench.pipeline`). The database
gets those analyses and records marked with the re-analysis' id, as a new
version beside the run's own (:mod:`bench.db.schema`); the queries and
``bench spc`` leave them out unless asked for that id.

The work is a Dask task per run (:func:`reanalyse_run`), on a local cluster
of worker processes by default or on a running scheduler (``--scheduler
tcp://HOST:8786``): workers need this software and the run files and the
folder at the same paths (a shared file system). A task returns the run's
database rows; the command writes them, one transaction per run, as they
come. A run that fails is reported with its reason and the others go on.
Run again with the same ``--id``, a re-analysis skips the runs it has in the
database and indexes without recomputing those whose record is on disk
already (interrupted between the two).

Limits: ``--limits FILE`` for every run, else each run's own, as its current
record embeds them (``limits_text``): the limits it was signed off with.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

from bench.db.index import Entry, checked_run_id, read_entry
from bench.records import list_records
from bench.runstore import open_run, read_sources, run_folder
from common.errors import BenchError

AS_RECORDED = "as recorded"


@dataclass(frozen=True)
class Outcome:
    """What a task did with one run: its rows (None when it failed: ``problem`` says why)."""

    path: str
    run_id: str
    entry: Entry | None
    outcome: str = ""  # the new record's outcome
    problem: str = ""
    refused: str = ""  # declared analyses the data refused (the record says what that leaves unmeasured)
    seconds: float = 0.0
    bytes_read: int = 0  # by this task's process, from /proc/self/io (Linux; 0 elsewhere)
    reused: bool = False  # the record was on disk already: indexed, not recomputed


def _read_bytes() -> int:
    try:
        with open("/proc/self/io") as f:
            return next(int(line.split()[1]) for line in f if line.startswith("rchar"))
    except (OSError, StopIteration, ValueError):
        return 0


def run_id_of(path: str | Path) -> str:
    """The run id of the run file at ``path`` (checked: the view is named by it)."""
    with open_run(path) as f:
        value = f.attrs["run_id"]
    return checked_run_id(value.decode() if isinstance(value, bytes) else value, path)


def _declared(path: Path) -> tuple[str, ...]:
    import yaml

    from bench.pipeline import ANALYSES

    doc = yaml.safe_load(read_sources(path).procedure_files[0][1])
    names = doc.get("analyses", []) if isinstance(doc, dict) else []
    return tuple(n for n in names if n in ANALYSES)


def _limits_as_recorded(run: Path, view: Path):
    """The limits of the run's current record, written into the view's folder (None: it had none)."""
    from reports.limits import load_limits

    valid = [r for r in list_records(run) if not r.problem]
    if not valid:
        return None
    doc = json.loads(valid[-1].path.read_text(encoding="utf-8"))
    if not doc.get("limits_text"):
        return None
    path = run_folder(view) / "limits-as-recorded.yaml"
    if not path.exists():
        from common.files import write_text_atomic

        write_text_atomic(path, doc["limits_text"])
    return load_limits(path)


def reanalyse_run(path: str, folder: str, reanalysis: str, limits_path: str | None) -> Outcome:
    """One run's re-analysis (a Dask task; see the module docstring). Never raises for the run's own faults."""
    from bench.pipeline import analyse, sign_off
    from common.files import ensure_folder

    t0, read0 = time.perf_counter(), _read_bytes()
    run = Path(path).resolve()
    run_id = ""
    try:
        run_id = run_id_of(run)
        view = Path(folder) / reanalysis / f"{run_id}.h5"
        ensure_folder(view.parent)
        if not view.is_symlink():
            os.symlink(run, view)
        elif view.resolve() != run:
            raise BenchError(f"{view}: already the view of another run file ({view.resolve()})")
        reused = any(not r.problem for r in list_records(view))
        outcome, refused = "", []
        if not reused:
            ensure_folder(run_folder(view))
            if limits_path is not None:
                from reports.limits import load_limits

                limits = load_limits(limits_path)
            else:
                limits = _limits_as_recorded(run, view)
            refused = [o.refused for o in analyse(view, _declared(run)) if not o.ok]
            done = sign_off(view, limits, None)
            if done.record_path is None:
                raise BenchError(done.failure)
            outcome = done.record.outcome
        entry = read_entry(view, reanalysis=reanalysis)
        if reused and entry.rows["records"]:
            outcome = entry.rows["records"][-1]["outcome"]
        return Outcome(str(run), run_id, entry, outcome, "", "; ".join(refused),
                       time.perf_counter() - t0, _read_bytes() - read0, reused)
    except Exception as exc:  # noqa: BLE001 - one run's failure is reported, never the whole re-analysis'
        return Outcome(str(run), run_id, None, problem=f"{type(exc).__name__}: {exc}" if not isinstance(exc, BenchError)
                       else str(exc), seconds=time.perf_counter() - t0)


@dataclass(frozen=True)
class Summary:
    reanalysis: str
    folder: Path
    done: tuple[Outcome, ...]  # indexed by this command
    skipped: tuple[str, ...]  # run ids the database had already
    failed: tuple[Outcome, ...]
    wall_s: float
    startup_s: float = 0.0  # of it, starting the cluster or reaching the scheduler, and the workers' imports


def reanalyze(paths, folder: str | Path, reanalysis: str, limits_path: str | None, target, scheduler: str | None = None,
              workers: int = 2, progress=None) -> Summary:
    """Re-analyse the run files ``paths`` into ``folder``/``reanalysis`` and
    the database ``target`` (module docstring). ``scheduler``: a Dask
    scheduler's address; else a local cluster of ``workers`` processes, or,
    with ``workers`` 0, this process alone (no Dask). ``progress``: a
    :class:`bench.progress.Phases`."""
    from sqlalchemy import select
    from sqlalchemy.exc import SQLAlchemyError

    from bench import __version__
    from bench.db.engine import database_error, open_database, reading
    from bench.db.index import dialect_insert, write_entry
    from bench.db.schema import reanalyses, records, runs
    from bench.db.sync import index_paths
    from bench.progress import Phases
    from common.clock import utc_now

    progress = progress or Phases.silent()
    t0 = time.perf_counter()
    folder = Path(folder).resolve()
    limits = str(Path(limits_path).resolve()) if limits_path else None
    lock = _claim(folder / reanalysis)
    engine = open_database(target)
    failed: list[Outcome] = []
    try:
        with engine.begin() as c:
            c.execute(dialect_insert(c, reanalyses).on_conflict_do_nothing(),
                      [{"reanalysis": reanalysis, "created_utc": utc_now(), "software_version": __version__,
                        "limits": limits or AS_RECORDED, "folder": str(folder / reanalysis)}])
            known = c.execute(select(reanalyses.c.limits, reanalyses.c.folder)
                              .where(reanalyses.c.reanalysis == reanalysis)).one()
        if known.limits != (limits or AS_RECORDED) or known.folder != str(folder / reanalysis):
            raise BenchError(f"re-analysis {reanalysis!r} exists with limits {known.limits} in {known.folder}: "
                             "give the same to resume it, or another --id")
        progress.phase("reading the run files")
        todo: dict[str, str] = {}
        for path in paths:
            try:
                todo.setdefault(run_id_of(path), str(Path(path).resolve()))
            except Exception as exc:  # noqa: BLE001 - a file that is not a run is reported, not fatal
                failed.append(Outcome(str(path), "", None, problem=str(exc)))
        with reading(engine) as c:
            done = set(c.execute(select(records.c.run_id).where(records.c.reanalysis == reanalysis)).scalars())
            indexed = set(c.execute(select(runs.c.run_id)).scalars())
        skipped = tuple(sorted(set(todo) & done))
        todo = {k: v for k, v in todo.items() if k not in done}
        missing = [p for k, p in todo.items() if k not in indexed]
        if missing:  # a re-analysis' rows stand beside the run's own: those must be there first
            progress.phase(f"indexing {len(missing)} run(s) the database does not have yet")
            report = index_paths(target, missing)
            for k, p in list(todo.items()):
                if k not in indexed and k not in report.indexed:
                    failed.append(Outcome(p, k, None, problem="the run itself could not be indexed first: "
                                          + "; ".join(report.problems)))
                    del todo[k]
        progress.phase(f"re-analysing {len(todo)} run(s)" + (f" ({len(skipped)} done before)" if skipped else ""))
        progress.count(len(todo), "runs", rate=True)
        written: list[Outcome] = []

        def take(outcome: Outcome) -> None:
            if outcome.entry is None:
                failed.append(outcome)
            else:
                try:
                    with engine.begin() as c:
                        write_entry(c, outcome.entry)
                except SQLAlchemyError as exc:
                    raise database_error(target, exc, f"run {outcome.run_id} not written: ") from None
                written.append(outcome)
            progress.advance()
            said = outcome.outcome + (f" ({outcome.refused})" if outcome.refused else "") if outcome.entry else outcome.problem
            progress.phase(f"{outcome.run_id or outcome.path}: {said}")

        args = [(p, str(folder), reanalysis, limits) for p in todo.values()]
        startup = 0.0
        if workers == 0 and scheduler is None:
            for a in args:
                take(reanalyse_run(*a))
        elif args:
            startup = _on_dask(args, scheduler, workers, take)
        return Summary(reanalysis, folder / reanalysis, tuple(written), skipped, tuple(failed), time.perf_counter() - t0,
                       startup)
    except SQLAlchemyError as exc:
        raise database_error(target, exc) from None
    finally:
        engine.dispose()
        os.close(lock)


def _claim(folder: Path) -> int:
    """Hold the re-analysis folder's lock (its descriptor; released when
    closed or when this process ends): two commands of one re-analysis at once
    would each make every run's record."""
    import fcntl

    from common.files import ensure_folder

    ensure_folder(folder)
    fd = os.open(folder / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise BenchError(f"re-analysis {folder.name!r} is being run by another process ({folder}); "
                         "run it again with the same --id once that one has ended: it goes on where it stopped") from None
    return fd


def _warm_up() -> None:
    """On each worker before its first task: the analyses' imports (1-2 s), once."""
    import importlib

    for name in ("bench.db.index", "bench.pipeline"):
        importlib.import_module(name)


def _on_dask(args, scheduler: str | None, workers: int, take) -> float:
    """Each of ``args`` as a task of :func:`reanalyse_run`, ``take`` called with
    each result as it comes; returns the seconds until the workers were ready."""
    import logging

    from distributed import Client, LocalCluster, as_completed

    logging.getLogger("distributed").setLevel(logging.WARNING)  # its INFO lines are the cluster's, not the user's
    t0 = time.perf_counter()
    cluster = None
    if scheduler is None:
        # the workers' processes, everything on loopback: the scheduler's HTTP routes (health, metrics) on a free
        # port of 127.0.0.1 rather than the fixed 8787, which a second re-analysis at once would find taken
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address="127.0.0.1:0", silence_logs=50)
    try:
        with Client(cluster or scheduler, timeout=30) as client:
            client.run(_warm_up)
            startup = time.perf_counter() - t0
            futures = [client.submit(reanalyse_run, *a, pure=False, key=f"reanalyse-{a[2]}-{Path(a[0]).name}")
                       for a in args]
            for future in as_completed(futures):
                try:
                    take(future.result())
                except Exception as exc:  # noqa: BLE001 - a task that died with its worker: that run failed
                    if isinstance(exc, BenchError):
                        raise
                    take(Outcome(args[futures.index(future)][0], "", None, problem=f"the task failed: {exc}"))
                future.release()
    finally:
        if cluster is not None:
            cluster.close()
    return startup
