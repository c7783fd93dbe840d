"""The results database (bench/db): schema and migrations, indexing runs and
records, idempotent sync, concurrent stations, a database that is down, and
the queries, on SQLite and on a real PostgreSQL server alike."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
import sqlalchemy as sa

from bench.cli import main
from bench.db import schema
from bench.db.engine import DatabaseError, Target, known_revisions, open_database, resolve
from bench.db.queries import find_runs, unit_parameters, unit_records, unit_runs
from bench.db.sync import index_paths, run_files
from bench.runstore import file_sha256

from tests.conftest import BUILTIN_STATION, PROCEDURES, ROOT

LIMITS = ROOT / "reports" / "limits" / "tactical-mems.yaml"
QUICK = PROCEDURES / "quick-calibration.yaml"


@pytest.fixture(scope="module")
def station(tmp_path_factory):
    """The built-in station at 100 Hz: the same runs, a tenth of the samples."""
    path = tmp_path_factory.mktemp("station") / "station.yaml"
    path.write_text(BUILTIN_STATION.replace("sample_rate: 1000 Hz", "sample_rate: 100 Hz"))
    return str(path)


def dump(url: str) -> dict[str, list[tuple]]:
    """Every row of every table, sorted: what 'the same database' means."""
    engine = sa.create_engine(url, poolclass=sa.pool.NullPool)
    with engine.connect() as c:
        out = {name: sorted(tuple(r) for r in c.execute(sa.select(t)).all()) for name, t in schema.metadata.tables.items()}
    engine.dispose()
    return out


@pytest.fixture(scope="module")
def runs_folder(tmp_path_factory, station):
    """Two quick calibrations of two DUTs, signed off against limits (one
    run evaluated twice), made once for the module with the database off."""
    folder = tmp_path_factory.mktemp("runs")
    for serial, seed in (("DB-1", 1), ("DB-2", 2)):
        assert main(["run", str(QUICK), "--station", station, "--out", str(folder), "--seed", str(seed), "--dut", serial,
                     "--limits", str(LIMITS), "-q", "--db", "none", "--operator", "ana"]) in (0, 1)
    first = run_files(folder)[0]
    assert main(["report", str(first), "--db", "none"]) in (0, 1)  # a second record, without limits
    return folder


def test_a_new_database_gets_the_schema_its_migrations_make(db_url):
    from alembic.autogenerate import compare_metadata
    from alembic.runtime.migration import MigrationContext

    engine = open_database(Target(db_url, "test"))
    with engine.connect() as c:
        assert compare_metadata(MigrationContext.configure(c), schema.metadata) == []
        assert c.execute(sa.text("SELECT version_num FROM alembic_version")).scalar() == schema.REVISION
    engine.dispose()
    assert known_revisions()[-1] == schema.REVISION
    open_database(Target(db_url, "test")).dispose()  # opening again migrates nothing and keeps it


def test_a_database_of_a_newer_schema_is_refused(db_url):
    open_database(Target(db_url, "test")).dispose()
    engine = sa.create_engine(db_url, poolclass=sa.pool.NullPool)
    with engine.begin() as c:
        c.execute(sa.text("UPDATE alembic_version SET version_num = '9999'"))
    engine.dispose()
    with pytest.raises(DatabaseError, match=rf"revision 9999, newer than this version of bench knows \(up to {schema.REVISION}\)"):
        open_database(Target(db_url, "test"))


def test_sync_indexes_runs_analyses_and_records_and_twice_changes_nothing(db_url, runs_folder):
    files = run_files(runs_folder)
    report = index_paths(Target(db_url, "test"), files)
    assert len(report.indexed) == 2 and report.problems == ()
    rows = dump(db_url)
    assert index_paths(Target(db_url, "test"), files).indexed == report.indexed
    assert dump(db_url) == rows

    engine = sa.create_engine(db_url, poolclass=sa.pool.NullPool)
    with engine.connect() as c:
        run = c.execute(sa.select(schema.runs).where(schema.runs.c.path == str(files[0].resolve()))).one()
        assert run.status == "complete" and run.file_sha256 == file_sha256(files[0]) and run.operator == "ana"
        assert run.steps_completed == run.steps_planned == c.execute(
            sa.select(sa.func.count()).select_from(schema.steps).where(schema.steps.c.run_id == run.run_id)).scalar()
        # a parameter is the calibration document's own number, SI
        doc = json.loads(next(iter(files[0].with_suffix("").glob("DB-1/calibration.json"))).read_text())
        value = c.execute(sa.select(schema.parameters.c.value).join(schema.analyses).where(
            schema.analyses.c.run_id == run.run_id, schema.parameters.c.name == "gyro.scale_factor.x")).scalar()
        assert value == pytest.approx(doc["gyroscope"]["matrix"][0][0] - 1, rel=1e-12)
        # both records of the first run, each measurement as its record has it
        assert len(c.execute(sa.select(schema.records).where(schema.records.c.run_id == run.run_id)).all()) == 2
        sealed = sorted(files[0].with_suffix("").glob("records/*.json"))
        record = json.loads(sealed[0].read_text())
        stored = {m.name: m for m in c.execute(sa.select(schema.measurements).where(
            schema.measurements.c.record_id == record["record_id"])).all()}
        assert len(stored) == len(record["duts"][0]["measurements"]) > 20
        for m in record["duts"][0]["measurements"]:
            assert stored[m["name"]].outcome == m["outcome"] and stored[m["name"]].value == pytest.approx(m["value"])
    engine.dispose()


def test_queries_answer_by_serial_station_outcome_and_date(db_url, runs_folder):
    index_paths(Target(db_url, "test"), run_files(runs_folder))
    engine = sa.create_engine(db_url, poolclass=sa.pool.NullPool)
    with engine.connect() as c:
        everything = find_runs(c)
        assert len(everything.rows) == 2
        assert [r[-2] for r in find_runs(c, serial="DB-2").rows] == ["DB-2"]
        assert find_runs(c, station="no such station").rows == ()
        today = everything.rows[0][1][:10]
        assert len(find_runs(c, since=today, until=today).rows) == 2
        assert find_runs(c, until="2000-01-01").rows == ()
        # the first run's newest record has no limits: not evaluated; the second's is its limits' outcome
        first, second = (r[0] for r in everything.rows)
        assert [r[0] for r in find_runs(c, outcome="not evaluated").rows] == [first]
        assert first not in [r[0] for r in find_runs(c, outcome=find_runs(c, serial="DB-2").rows[0][8]).rows]
        assert len(unit_runs(c, "DB-1").rows) == 1 and len(unit_records(c, "DB-1").rows) == 2
        sf = unit_parameters(c, "DB-1", "gyro.scale_factor.*")
        assert [r[0] for r in sf.rows] == ["gyro.scale_factor.x", "gyro.scale_factor.y", "gyro.scale_factor.z"]
        assert all(r[9] == "ppm" and r[6] == "-" and 5e3 < r[7] < 2e4 for r in sf.rows)  # the simulated IMU's 0.5-2 % errors, in ppm
        assert len(find_runs(c, procedure="quick-calibration", operator="ana").rows) == 2
        assert find_runs(c, procedure="calibration").rows == () and find_runs(c, operator="bo").rows == ()
    engine.dispose()


def test_the_database_is_the_option_s_then_the_environment_s_then_the_config_file_s(tmp_path, monkeypatch):
    from bench.db.engine import resolve

    config = tmp_path / "database.yaml"
    config.write_text("url: sqlite:////from/config.sqlite\n")
    monkeypatch.setenv("BENCH_CONFIG", str(config))
    monkeypatch.delenv("BENCH_DB_URL", raising=False)
    assert resolve(None, tmp_path) == Target("sqlite:////from/config.sqlite", str(config))
    monkeypatch.setenv("BENCH_DB_URL", "sqlite:////from/env.sqlite")
    assert resolve(None, tmp_path).url == "sqlite:////from/env.sqlite"
    assert resolve("sqlite:////from/option.sqlite", tmp_path) == Target("sqlite:////from/option.sqlite", "--db")
    assert resolve("none", tmp_path).url is None
    monkeypatch.delenv("BENCH_DB_URL")
    monkeypatch.setenv("BENCH_CONFIG", str(tmp_path / "absent.yaml"))
    assert resolve(None, tmp_path) == Target(f"sqlite:///{(tmp_path / 'bench.sqlite').resolve()}", "default")


def test_a_tampered_record_is_not_indexed_and_said(tmp_path, runs_folder):
    import shutil

    folder = tmp_path / "copy"
    shutil.copytree(runs_folder, folder)
    record = sorted(folder.glob("*/records/*.json"))[0]
    doc = json.loads(record.read_text())
    doc["outcome"] = "pass"
    record.write_text(json.dumps(doc))
    url = f"sqlite:///{tmp_path / 'r.sqlite'}"
    report = index_paths(Target(url, "test"), run_files(folder))
    assert len(report.indexed) == 2
    assert any(record.name in p and "seal does not match" in p for p in report.problems)
    assert doc["record_id"] not in [r[0] for r in dump(url)["records"]]


def test_bench_run_writes_the_default_database_beside_the_runs(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("BENCH_DB_URL", raising=False)
    monkeypatch.setenv("BENCH_CONFIG", str(tmp_path / "no-config.yaml"))
    out = tmp_path / "runs"
    assert main(["run", str(QUICK), "--out", str(out), "--seed", "3", "-q"]) == 0
    assert resolve(None, out).url == f"sqlite:///{(out / 'bench.sqlite').resolve()}"
    rows = dump(f"sqlite:///{out / 'bench.sqlite'}")
    assert [r[3] for r in rows["runs"]] == ["complete"] and len(rows["analyses"]) == 1 and len(rows["records"]) == 1
    capsys.readouterr()
    assert main(["db", "history", "SIM-0001", "--runs", str(out), "--what", "parameters", "--csv", "-",
                 "--parameters", "accel.bias.*"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("parameter,run started (UTC)") and len(lines) == 4 and lines[1].endswith(",mg,")


@pytest.mark.parametrize("db_url", [pytest.param("sqlite", marks=pytest.mark.slow), "postgresql"], indirect=True)
def test_a_database_that_is_down_never_stops_the_run_and_sync_catches_up(tmp_path, capsys, db_url, station):
    out = tmp_path / "runs"
    down = "postgresql+psycopg://bench@127.0.0.1:9/nothing"  # the discard port: nothing listens, refused at once
    assert main(["run", str(QUICK), "--station", station, "--out", str(out), "--seed", "4", "-q", "--db", down]) == 0
    err = capsys.readouterr().err
    assert "results database postgresql+psycopg://bench@127.0.0.1:9/nothing" in err and "bench db sync" in err
    (path,) = run_files(out)
    assert main(["show", str(path)]) == 0 and "complete" in capsys.readouterr().out
    assert main(["db", "sync", str(out), "--db", db_url]) == 0
    assert "1 of 1 run file(s)" in capsys.readouterr().out
    assert [r[3] for r in dump(db_url)["runs"]] == ["complete"]


@pytest.mark.parametrize("db_url", [pytest.param("sqlite", marks=pytest.mark.slow), "postgresql"], indirect=True)
def test_four_stations_writing_at_once_neither_lose_nor_duplicate(tmp_path, db_url, station):
    """Four `bench run` processes on a new database at once (all four migrate it
    first, under the lock), then a sync of what they wrote changes nothing."""
    out = tmp_path / "runs"
    env = {**os.environ, "BENCH_DB_URL": db_url}
    procs = [subprocess.Popen([sys.executable, "-m", "bench", "run", str(QUICK), "--station", station, "--out", str(out),
                               "--seed", str(i), "-q",
                               "--dut", f"ST-{i}", "--limits", str(LIMITS)], cwd=ROOT, env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True) for i in range(4)]
    for p in procs:
        _, err = p.communicate(timeout=300)
        assert p.returncode in (0, 1), err
        assert "warning: results database" not in err, err
    rows = dump(db_url)
    assert sorted(r[0] for r in rows["run_duts"]) == sorted(r[0] for r in rows["runs"]) and len(rows["runs"]) == 4
    assert len(rows["records"]) == 4 and len(rows["analyses"]) == 4
    assert index_paths(Target(db_url, "test"), run_files(out)).problems == ()
    assert dump(db_url) == rows


def test_bad_database_settings_are_named(tmp_path, capsys, monkeypatch):
    config = tmp_path / "database.yaml"
    config.write_text("uri: sqlite:///x\n")
    monkeypatch.delenv("BENCH_DB_URL", raising=False)
    monkeypatch.setenv("BENCH_CONFIG", str(config))
    assert main(["db", "runs"]) == 2
    assert f"{config}:1" in capsys.readouterr().err
    monkeypatch.setenv("BENCH_DB_URL", "nosuchdialect://x")
    assert main(["db", "runs"]) == 2
    assert "database URL 'nosuchdialect://x'" in capsys.readouterr().err
    monkeypatch.setenv("BENCH_DB_URL", f"sqlite:///{tmp_path / 'missing' / 'r.sqlite'}")
    assert main(["db", "sync", str(tmp_path)]) == 2
    assert "does not exist" in capsys.readouterr().err
    monkeypatch.setenv("BENCH_DB_URL", "none")
    assert main(["db", "runs"]) == 2
    assert "is off" in capsys.readouterr().err
    monkeypatch.delenv("BENCH_DB_URL")
    monkeypatch.setenv("BENCH_CONFIG", str(tmp_path / "absent.yaml"))
    assert main(["db", "runs", "--runs", str(tmp_path)]) == 2
    assert "no results database in" in capsys.readouterr().err
    assert main(["db", "runs", "--since", "yesterday", "--db", f"sqlite:///{tmp_path / 'r.sqlite'}"]) == 2
    assert "expected a date YYYY-MM-DD" in capsys.readouterr().err
    existing = tmp_path / "out.csv"
    existing.write_text("mine\n")
    assert main(["db", "runs", "--csv", str(existing), "--db", f"sqlite:///{tmp_path / 'r.sqlite'}"]) == 2
    assert existing.read_text() == "mine\n"


def test_a_database_of_the_first_schema_upgrades_in_place_keeping_every_row(db_url, runs_folder):
    """Made at revision 0001 (before re-analyses and live rows), filled, then opened by this version."""
    from alembic import command

    from bench.db.engine import alembic_config
    from bench.db.index import read_entry

    engine = sa.create_engine(db_url, poolclass=sa.pool.NullPool)
    with engine.begin() as c:
        command.upgrade(alembic_config(c), "0001")
    entry = read_entry(run_files(runs_folder)[0])
    with engine.begin() as c:
        for name in ("runs", "run_duts", "steps", "analyses", "parameters", "records", "record_duts", "measurements"):
            table = sa.Table(name, sa.MetaData(), autoload_with=c)  # the 0001 table, as it is in the database
            c.execute(table.insert(), [{k: v for k, v in r.items() if k in table.c} for r in entry.rows[name]])
    engine.dispose()
    open_database(Target(db_url, "test")).dispose()
    after = dump(db_url)
    assert after["reanalyses"] == [] and len(after["records"]) == 2 and len(after["steps"]) == 17
    engine = sa.create_engine(db_url, poolclass=sa.pool.NullPool)
    with engine.connect() as c:
        assert c.execute(sa.text("SELECT count(*) FROM records WHERE reanalysis IS NULL")).scalar() == 2
        assert c.execute(sa.text("SELECT version_num FROM alembic_version")).scalar() == schema.REVISION == "0004"
        assert c.execute(sa.text("SELECT heard_utc FROM runs")).all() == [(None,)]  # indexed from its file
        c.execute(sa.text("UPDATE steps SET record_start_s = NULL WHERE step_index = 16"))  # 0003: a window not known
    engine.dispose()


def test_hostile_files_and_settings_are_refused_by_name_and_never_leak_a_password(tmp_path, runs_folder, capsys):
    import h5py

    url = f"sqlite:///{tmp_path / 'r.sqlite'}"
    for bad in ("postgresql+psycopg://bob:s3cr3tPW@127.0.0.1:notaport/db", "mysql://bob:s3cr3tPW@127.0.0.1/db",
                "sqlite://bob:s3cr3tPW@/x.sqlite"):
        assert main(["db", "runs", "--db", bad]) == 2
        err = capsys.readouterr().err
        assert "s3cr3tPW" not in err and "bob:***" in err, err
    folder = tmp_path / "runs"
    shutil.copytree(runs_folder, folder, ignore=shutil.ignore_patterns("bench.sqlite"))
    first, second = run_files(folder)
    # a run id that is a path, a record of another run in this run's folder, and a copy of a run elsewhere
    evil = folder / "evil.h5"
    shutil.copy(first, evil)
    with h5py.File(evil, "a") as f:
        f.attrs["run_id"] = "../../evil"
    stray = sorted(second.with_suffix("").glob("records/*.json"))[0]
    shutil.copy(stray, first.with_suffix("") / "records" / "20991231T000000.000000Z-stray0.json")
    (folder / "copy").mkdir()
    shutil.copy(second, folder / "copy" / second.name)
    report = index_paths(Target(url, "test"), run_files(folder))
    assert len(report.indexed) == 2
    text = "\n".join(report.problems)
    assert "its run_id '../../evil' is not a run id" in text
    assert "20991231T000000.000000Z-stray0.json: it is a record of run" in text
    assert f"copy/{second.name}: not indexed: run" in text and "which is still there (a copy?)" in text
    rows = dump(url)
    assert len(rows["runs"]) == 2 and len(rows["records"]) == 3  # the stray record left out, the run's own kept
    assert all("copy" not in r[1] for r in rows["runs"])


def test_dates_at_the_end_of_the_calendar_and_control_characters_in_names(tmp_path, runs_folder, capsys):
    from bench.db.queries import Table

    url = f"sqlite:///{tmp_path / 'r.sqlite'}"
    index_paths(Target(url, "test"), run_files(runs_folder))
    assert main(["db", "runs", "--db", url, "--until", "9999-12-31", "--csv", "-"]) == 0
    assert len(capsys.readouterr().out.splitlines()) == 3
    assert Table(("station",), (("line\x1b[2J\x07",),)).text().splitlines()[1] == "line\\x1b[2J\\x07"


def test_a_reader_neither_waits_for_a_writer_nor_holds_one_up(tmp_path, runs_folder, capsys):
    """SQLite: a station writing (its transaction holds the write lock) while an
    engineer queries; the query reads what was committed, at once."""
    url = f"sqlite:///{tmp_path / 'r.sqlite'}"
    index_paths(Target(url, "test"), run_files(runs_folder))
    writer = open_database(Target(url, "test"))
    with writer.begin() as c:  # BEGIN IMMEDIATE: the write lock, held until the block ends
        c.execute(sa.text("UPDATE runs SET operator = 'busy'"))
        t0 = time.monotonic()
        assert main(["db", "runs", "--db", url, "--csv", "-"]) == 0
        assert time.monotonic() - t0 < 10  # the busy timeout, were it waiting, is 30 s
    writer.dispose()
    assert ",ana," in capsys.readouterr().out  # the committed operator, not the writer's uncommitted one
    assert main(["db", "runs", "--db", url, "--csv", str(tmp_path / "no" / "such" / "x.csv")]) == 2
    assert "does not exist" in capsys.readouterr().err and not (tmp_path / "no").exists()


def test_a_run_whose_rows_fail_half_way_leaves_none_of_them(db_url, runs_folder, monkeypatch):
    """No partial record: the last of a run's rows (a measurement of a DUT its record does not
    have) is refused by the database after every other row was sent; the run is reported, none of
    its rows remain in any table, and the other run is indexed whole."""
    from bench.db import sync

    files = run_files(runs_folder)
    real = sync.read_entry

    def broken(path, *args, **kwargs):
        entry = real(path, *args, **kwargs)
        if Path(path) == files[0].resolve():
            bad = dict(entry.rows["measurements"][-1], imu="no-such-imu")
            entry.rows["measurements"] = entry.rows["measurements"] + [bad]
        return entry

    monkeypatch.setattr(sync, "read_entry", broken)
    report = index_paths(Target(db_url, "test"), files)
    assert len(report.indexed) == 1 and len(report.problems) == 1 and "not indexed" in report.problems[0]
    engine = sa.create_engine(db_url, poolclass=sa.pool.NullPool)
    with engine.connect() as c:
        first = c.execute(sa.select(schema.runs.c.run_id)).scalars().all()
        assert first == list(report.indexed)  # only the other run
        for name, table in schema.metadata.tables.items():
            if "run_id" in table.c:
                ids = set(c.execute(sa.select(table.c.run_id)).scalars())
                assert ids <= set(report.indexed), (name, ids)
        records = set(c.execute(sa.select(schema.records.c.record_id)).scalars())
        measured = c.execute(sa.select(schema.measurements.c.record_id)).scalars().all()
        assert len(measured) > 20 and set(measured) <= records  # the other run's record, whole, and no other's
    engine.dispose()
