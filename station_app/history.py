"""The station's runs for its history page: from the results database when
there is one (this station's runs, or a unit's by serial), from the run
files in its runs folder otherwise."""

from __future__ import annotations

import json

from bench.db.queries import Table, find_runs, unit_runs
from bench.runstore import is_being_written, read_run_info
from common.errors import BenchError

HEADER = ("run id", "started (UTC)", "status", "procedure", "operator", "DUTs")


def station_history(session, serial: str = "") -> tuple[Table, str]:
    """(runs, where they came from), newest first."""
    from bench.db.engine import open_database, reading, resolve

    try:
        target = resolve(session.db, session.out)
        if target.url is not None and (not target.url.startswith("sqlite:///")
                                       or (session.out / "bench.sqlite").exists() or target.source != "default"):
            engine = open_database(target)
            try:
                with reading(engine) as connection:
                    table = unit_runs(connection, serial) if serial else find_runs(connection,
                                                                                  station=session.station.name)
            finally:
                engine.dispose()
            return Table(table.header, tuple(reversed(table.rows))), f"results database {target.shown}"
    except BenchError as exc:
        source = f"run files in {session.out} (results database: {exc})"
    else:
        source = f"run files in {session.out}"
    return _from_files(session, serial), source


def _from_files(session, serial: str) -> Table:
    rows = []
    for path in sorted(session.out.glob("*.h5"), reverse=True) if session.out.is_dir() else []:
        try:
            info = read_run_info(path)
        except Exception:  # noqa: BLE001 - one unreadable file never hides the others
            rows.append((path.stem, "", "unreadable", "", "", ""))
            continue
        a = info.attrs
        duts = list(json.loads(a.get("dut_serials") or "{}").values())
        if serial and serial not in duts:
            continue
        status = "running" if is_being_written(path) else info.shown_status
        rows.append((str(a["run_id"]), str(a["started_utc"]) or "-", status, str(a["procedure_name"]),
                     str(a.get("operator", "")), ",".join(duts)))
    return Table(HEADER, tuple(rows))
