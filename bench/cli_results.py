"""``bench db``, ``bench spc`` and ``bench reanalyze``: the CLI's commands over
the results database (docs/production-data.md). Their work is in
:mod:`bench.db`, :mod:`bench.spc` and :mod:`bench.reanalysis`; here they are
parsed, run and printed, as :mod:`bench.cli` does for the others (whose exit
codes and error handling they share)."""

from __future__ import annotations

import math
import os
import sys
from collections import Counter
from pathlib import Path

from bench import __version__
from bench.cli import EXIT_ABORTED, EXIT_OK, _load_limits
from common.errors import BenchError


def db_option(parser) -> None:
    parser.add_argument("--db", metavar="URL", help="results database: sqlite:///PATH, postgresql+psycopg://USER@HOST/DB, "
                        "or none (default: $BENCH_DB_URL, ~/.config/bench/database.yaml, else bench.sqlite in the runs folder)")


def _db_source_options(parser) -> None:
    parser.add_argument("--runs", default="runs", metavar="FOLDER",
                        help="the runs folder whose bench.sqlite is the default database (default: ./runs)")
    db_option(parser)


def _db_query_options(parser) -> None:
    _db_source_options(parser)
    parser.add_argument("--csv", metavar="FILE", help="write the table as CSV to FILE (- for standard output)")


def _period_options(parser) -> None:
    parser.add_argument("--since", metavar="YYYY-MM-DD", help="runs started on or after this day (UTC)")
    parser.add_argument("--until", metavar="YYYY-MM-DD", help="runs started on or before this day (UTC)")


def add_commands(sub) -> None:
    """The ``db``, ``spc`` and ``reanalyze`` commands of ``bench``'s parser."""
    db = sub.add_parser("db", help="the results database: index run files, query runs and a unit's history (docs/production-data.md)")
    dbs = db.add_subparsers(dest="db_command", required=True)
    sync = dbs.add_parser("sync", help="index the run files and records of a folder (and below); twice changes nothing")
    sync.add_argument("folder", help="folder of run files (RUN.h5 with RUN/ beside it)")
    db_option(sync)
    sync.set_defaults(func=cmd_db_sync)
    found = dbs.add_parser("runs", help="runs by date, station, procedure, operator, DUT serial or outcome")
    found.add_argument("--station")
    found.add_argument("--procedure", help="procedure name (its file name without .yaml)")
    found.add_argument("--operator")
    found.add_argument("--serial", help="runs with this DUT")
    found.add_argument("--outcome", choices=("pass", "fail", "conditional", "incomplete", "aborted", "not evaluated", "none"),
                       help="the newest record's outcome (none: runs with no record)")
    _period_options(found)
    _db_query_options(found)
    found.set_defaults(func=cmd_db_runs)
    history = dbs.add_parser("history", help="a unit's history: its runs, its records and each parameter over time")
    history.add_argument("serial")
    history.add_argument("--what", choices=("all", "runs", "records", "parameters"), default="all",
                         help="which table (default all; --csv writes one)")
    history.add_argument("--parameters", default="*", metavar="GLOB",
                         help="parameters to show, a glob over measurement names (gyro.scale_factor.*; default all)")
    _db_query_options(history)
    history.set_defaults(func=cmd_db_history)

    spc = sub.add_parser("spc", help="yield, capability (Cp, Cpk) and control charts across units, from the results database")
    spc.add_argument("--limits-name", help="the limits set (default: the one most records of the period use)")
    spc.add_argument("--measurement", default="*", metavar="GLOB",
                     help="measurements to study and chart, a glob over names (gyro.scale_factor.*; default all with limits)")
    spc.add_argument("--by", choices=("station", "position", "none"), default="station",
                     help="split by station, by DUT position on the fixture (IMU name), or not (default station)")
    _period_options(spc)
    spc.add_argument("--procedure", help="only runs of this procedure (its name)")
    spc.add_argument("--baseline", type=int, metavar="N", help="control limits from each group's first N units (default all)")
    spc.add_argument("--reanalysis", metavar="ID", help="study a re-analysis' records instead of the runs' own")
    spc.add_argument("--out", default="spc", metavar="FOLDER",
                     help="folder for spc-TIME.html and spc-TIME.json, new files each time (default ./spc)")
    _db_source_options(spc)
    spc.set_defaults(func=cmd_spc)

    re = sub.add_parser("reanalyze", help="the analyses and acceptance of stored runs again, beside their own, on Dask "
                        "(docs/production-data.md)")
    re.add_argument("runs", nargs="+", help="run files, or folders of them")
    re.add_argument("--id", help="the re-analysis' name: the same again resumes it (default: the time and this version)")
    re.add_argument("--limits", help="limits file for every run (default: each run's own, as its current record has them)")
    re.add_argument("--out", default="reanalyses", metavar="FOLDER",
                    help="folder for ID/RUN/ (analyses, records, certificates; default ./reanalyses)")
    re.add_argument("--scheduler", metavar="tcp://HOST:8786", help="a running Dask scheduler (default: a local cluster)")
    re.add_argument("--workers", type=int, default=len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 2,
                    help="local cluster worker processes (default: one per core; 0: this process alone, no Dask)")
    re.add_argument("-q", "--quiet", action="store_true", help="no progress output")
    db_option(re)
    re.set_defaults(func=cmd_reanalyze)


def _database(args):
    """The results database the command names, open at this version's schema."""
    from bench.db.engine import open_database, resolve

    target = resolve(args.db, args.runs)
    if target.url is None:
        raise BenchError("the results database is off (--db none or BENCH_DB_URL=none)")
    if target.source == "default" and not Path(args.runs, "bench.sqlite").is_file():
        raise BenchError(f"no results database in {args.runs} (bench.sqlite): give --runs FOLDER or --db URL, "
                         f"or index run files with bench db sync FOLDER")
    return open_database(target)


def cmd_db_sync(args) -> int:
    from bench.db.engine import resolve
    from bench.db.sync import index_actions, index_paths, missing_runs, run_files

    target = resolve(args.db, args.folder)
    if target.url is None:
        raise BenchError("the results database is off (--db none or BENCH_DB_URL=none): nothing to sync")
    files = run_files(args.folder)
    done = index_paths(target, files)
    for problem in done.problems:
        print(f"warning: {problem}", file=sys.stderr)
    gone = missing_runs(target, args.folder)
    if gone:
        print(f"warning: {len(gone)} run(s) indexed from {args.folder} are no longer there (kept in the database as "
              f"what was): {', '.join(gone[:5])}{' ...' if len(gone) > 5 else ''}", file=sys.stderr)
    running = f"; {len(done.running)} still running, indexed when they end" if done.running else ""
    actions = index_actions(target, args.folder)
    actions = f"; {actions} station action(s) on record" if actions else ""
    print(f"{len(done.indexed)} of {len(files)} run file(s) in {args.folder} indexed in {target.shown}{running}{actions}")
    return EXIT_OK if len(done.indexed) + len(done.running) == len(files) else EXIT_ABORTED


def _show(table, args) -> int:
    if args.csv is None:
        print(table.text() if table.rows else "(none)")
    elif args.csv == "-":
        sys.stdout.write(table.csv())
    else:
        from common.files import create_new

        if not Path(args.csv).parent.is_dir():
            raise BenchError(f"--csv {args.csv}: the folder {Path(args.csv).parent} does not exist")
        create_new(args.csv, table.csv().encode("utf-8"))
        print(f"{len(table.rows)} row(s) -> {args.csv}")
    return EXIT_OK


def cmd_db_runs(args) -> int:
    from bench.db.engine import reading
    from bench.db.queries import find_runs

    engine = _database(args)
    try:
        with reading(engine) as connection:
            table = find_runs(connection, args.station, args.procedure, args.operator, args.outcome, args.serial,
                              args.since, args.until)
    finally:
        engine.dispose()
    return _show(table, args)


def cmd_db_history(args) -> int:
    from bench.db.engine import reading
    from bench.db.queries import unit_parameters, unit_records, unit_runs

    if args.csv is not None and args.what == "all":
        raise BenchError("--csv writes one table: give --what runs, records or parameters")
    engine = _database(args)
    try:
        with reading(engine) as connection:
            tables = {"runs": unit_runs(connection, args.serial), "records": unit_records(connection, args.serial),
                      "parameters": unit_parameters(connection, args.serial, args.parameters)}
    finally:
        engine.dispose()
    if args.what != "all":
        return _show(tables[args.what], args)
    if not tables["runs"].rows:
        print(f"no runs of DUT {args.serial} in the results database")
        return EXIT_OK
    for name, table in tables.items():
        print(f"{name} of DUT {args.serial}:")
        print(table.text() if table.rows else "(none)")
        print()
    return EXIT_OK


def cmd_spc(args) -> int:
    from datetime import datetime, timezone

    from bench.db.engine import reading
    from bench.db.queries import printable
    from bench.spc import study
    from common.files import create_new, ensure_folder, json_text
    from reports.spc_report import charted, render

    if args.baseline is not None and args.baseline < 3:
        raise BenchError(f"--baseline {args.baseline}: expected at least 3 units")
    engine = _database(args)
    try:
        with reading(engine) as connection:
            doc = study(connection, args.limits_name, args.measurement, args.by, args.since, args.until, args.procedure,
                        args.baseline, reanalysis=args.reanalysis)
    finally:
        engine.dispose()
    if not doc["measurements"]:
        raise BenchError(f"no measurement with limits matches {args.measurement!r} under limits {doc['limits_name']!r}")
    y = doc["yield"]
    print(f"limits {doc['limits_name']}: {y['units']} unit(s), {doc['records']} record(s); first-pass yield "
          f"{100 * y['first_pass_yield']:.1f} % ({y['first_pass']}), final yield {100 * y['final_yield']:.1f} % ({y['final']})")
    if args.by != "none":
        print(f"  by {args.by}: " + "; ".join(
            f"{printable(key)} {_percent(g['first_pass_yield'])} first pass of {g['first_units']}, "
            f"{_percent(g['final_yield'])} final of {g['final_units']}" for key, g in y["groups"].items()))
    if doc["limits_changed"]:
        print(f"warning: the limits of {len(doc['limits_changed'])} measurement(s) changed within the period "
              f"({', '.join(doc['limits_changed'][:4])}{' ...' if len(doc['limits_changed']) > 4 else ''}): "
              "capability is against the newest record's", file=sys.stderr)
    rows = []
    for m in doc["measurements"]:
        for key, g in m["groups"].items():
            c, chart = g["capability"], g["chart"]
            flagged = sorted({i for found in chart["signals"].values() for i in found}) if chart else []
            rows.append((c["cpk"] if c["cpk"] is not None else math.inf, m["name"], key, c, flagged, g["points"],
                         g["yield"]["first_pass_yield"]))
    rows.sort(key=lambda r: (r[0], r[1], r[2]))
    print(f"{'measurement':<30} {args.by if args.by != 'none' else 'group':<16} {'n':>4} {'Cpk':>7} {'interval':>17}  "
          f"{'1st pass':>8}  run-rule signals")
    for cpk, name, key, c, flagged, points, first_pass in rows[:15] if args.measurement == "*" else rows:
        interval = "" if c["cpk_interval"] is None else f"[{c['cpk_interval'][0]:.2f}, {c['cpk_interval'][1]:.2f}]"
        first = f"{len(flagged)}, first at {printable(points[flagged[0]]['serial'])}" if flagged else "none"
        print(f"{name:<30} {printable(key):<16} {c['n']:>4} {'-' if c['cpk'] is None else format(c['cpk'], '.2f'):>7} {interval:>17}  "
              f"{_percent(first_pass):>8}  {first}")
    if args.measurement == "*" and len(rows) > 15:
        print(f"... {len(rows) - 15} more in the page (the 15 lowest Cpk above)")
    charts = charted(doc) if args.measurement == "*" else doc["measurements"][:24]
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%S.%fZ")  # to the microsecond: two studies never share a name
    folder = ensure_folder(args.out)
    page = create_new(folder / f"spc-{stamp}.html", render(doc, charts).encode("utf-8"))
    data = create_new(folder / f"spc-{stamp}.json", json_text(doc).encode("utf-8"))
    print(f"page {page}\ndata {data}")
    return EXIT_OK


def _percent(share: float | None) -> str:
    return "-" if share is None else f"{100 * share:.1f} %"


def cmd_reanalyze(args) -> int:
    from datetime import datetime, timezone

    from bench.db.engine import resolve
    from bench.db.sync import run_files
    from bench.progress import Phases
    from bench.reanalysis import reanalyze
    from common.names import check_label

    if args.workers < 0:
        raise BenchError(f"--workers {args.workers}: expected 0 (this process) or more")
    if args.scheduler is not None and not args.scheduler.startswith(("tcp://", "tls://")):
        raise BenchError(f"--scheduler {args.scheduler!r}: expected a Dask scheduler address, tcp://HOST:PORT")
    reanalysis = args.id or datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ") + f"-v{__version__}"
    check_label(reanalysis, "--id")
    if "/" in reanalysis or reanalysis.startswith(".") or len(reanalysis) > 64:
        raise BenchError(f"--id {reanalysis[:80]!r}: expected a name of at most 64 characters, not a path")
    if args.limits:
        _load_limits(args.limits)  # refused here, before any work, if it is not a limits file
    paths = []
    for given in args.runs:
        p = Path(given)
        if not p.exists():
            raise BenchError(f"{p}: no such file or folder")
        paths += run_files(p) if p.is_dir() else [p]
    first = Path(args.runs[0])
    target = resolve(args.db, first if first.is_dir() else first.parent)
    if target.url is None:
        raise BenchError("bench reanalyze writes its results to the results database, which is off (--db none)")
    with Phases(enabled=not args.quiet) as progress:
        summary = reanalyze(paths, args.out, reanalysis, args.limits, target, args.scheduler, args.workers, progress)
    for f in summary.failed:
        print(f"bench: {f.path}: not re-analysed: {f.problem}", file=sys.stderr)
    outcomes = Counter(d.outcome for d in summary.done)
    rate = len(summary.done) / summary.wall_s * 60 if summary.wall_s > 0 else 0.0
    print(f"re-analysis {summary.reanalysis}: {len(summary.done)} run(s) done in {summary.wall_s:.0f} s "
          f"({rate:.1f} per minute), {len(summary.skipped)} done before, {len(summary.failed)} failed -> {summary.folder}")
    if outcomes:
        print("outcomes: " + ", ".join(f"{k} {v}" for k, v in sorted(outcomes.items())))
    print(f"in {target.shown}: bench spc --reanalysis {summary.reanalysis}, bench db history SERIAL")
    return EXIT_OK if not summary.failed else EXIT_ABORTED
