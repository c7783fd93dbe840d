"""A run's rows in the results database while it runs (bench/db/live.py):
there step by step as the run goes, the same rows its files give when it
ends, nothing lost or slowed when the database does not answer, and a
killed run shown for what it is and settled by a sync, on SQLite and on a
real PostgreSQL server alike."""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import time
from datetime import datetime, timedelta, timezone

import pytest
import sqlalchemy as sa

from bench.assembly import build_station
from bench.cli import main
from bench.db import HEARTBEAT_S, SILENT_AFTER_S, schema
from bench.db.engine import Target
from bench.db.live import CLOSE_WAIT_S, LiveRows
from bench.db.queries import shown_status
from bench.db.sync import index_paths, run_files
from bench.events import StepFinished, StepStarted
from bench.operator import AutoOperator
from bench.plan import compile_plan
from bench.procedure import load_procedure
from bench.runner import run_plan
from bench.station import load_station
from common.clock import VirtualClock
from tests.conftest import ROOT
from tests.test_database import dump
from tests.test_run import SHORT


def _rows(url: str, table: str) -> list:
    engine = sa.create_engine(url, poolclass=sa.pool.NullPool)
    try:
        with engine.connect() as c:
            t = schema.metadata.tables[table]
            return [r._asdict() for r in c.execute(sa.select(t).order_by(*t.primary_key.columns)).all()]
    except (sa.exc.OperationalError, sa.exc.ProgrammingError):  # not made yet
        return []
    finally:
        engine.dispose()


def _wait_for(what, timeout: float = 30.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        found = what()
        if found:
            return found
        time.sleep(0.05)
    raise AssertionError(f"not seen within {timeout} s")


def _run(tmp_path, write, url, subscribers=(), prepare=None):
    config = load_station()
    plan = compile_plan(load_procedure(write("p.yaml", SHORT)), config)
    station = build_station(config, 3, VirtualClock())
    if prepare:
        prepare(station)
    live = LiveRows(url, tmp_path / "runs")
    try:
        outcome = run_plan(plan, tmp_path / "runs", AutoOperator(), seed=3, station=station,
                           subscribers=(live, *subscribers))
    finally:
        live.close()
    return plan, outcome


@pytest.mark.parametrize("db_url", ["sqlite", pytest.param("postgresql", marks=pytest.mark.slow)], indirect=True)
def test_a_run_s_rows_are_in_the_database_step_by_step_while_it_runs(tmp_path, write, db_url, monkeypatch):
    monkeypatch.setattr("bench.db.live.HEARTBEAT_S", 1.0)  # the writer's pace (forked, it takes this one)
    seen = {}

    def watch(event):  # holds the run at the end of its third step until the database shows it
        if isinstance(event, StepFinished) and event.index == 2:
            seen["steps"] = _wait_for(lambda: len(_rows(db_url, "steps")) == 3 and _rows(db_url, "steps"))
            seen["run"] = _rows(db_url, "runs")[0]
            seen["duts"] = _rows(db_url, "run_duts")

    plan, outcome = _run(tmp_path, write, db_url, (watch,))
    assert outcome.result.status == "complete"
    run = seen["run"]
    assert (run["run_id"], run["status"], run["steps_completed"], run["steps_planned"]) == (
        outcome.run_id, "running", 3, len(plan.steps))
    assert run["path"] == str(outcome.path.resolve()) and run["file_sha256"] is None and run["mode"] == "sim"
    heard = datetime.fromisoformat(run["heard_utc"])
    assert abs((datetime.now(timezone.utc) - heard).total_seconds()) < 30
    assert shown_status(run["status"], run["heard_utc"]) == "running"
    assert [(d["imu"], d["serial"]) for d in seen["duts"]] == [("imu1", "SIM-0001")]
    assert [s["status"] for s in seen["steps"]] == ["complete"] * 3

    # when the run is over its row says so at once, before the command indexes its files
    ended = _rows(db_url, "runs")[0]
    assert (ended["status"], ended["steps_completed"], ended["file_sha256"]) == ("complete", len(plan.steps), None)
    live = dump(db_url)
    assert index_paths(Target(db_url, "test"), [outcome.path]).problems == ()
    final = dump(db_url)
    # the live steps are the steps the file holds, to the sample; the file's index adds its hash and ends the heartbeat
    assert final["steps"] == live["steps"] and final["run_duts"] == live["run_duts"] and len(final["steps"]) == len(plan.steps)
    run = _rows(db_url, "runs")[0]
    assert run["file_sha256"] and run["heard_utc"] is None and run["status"] == "complete"
    assert run["started_utc"] == ended["started_utc"] or abs(
        (datetime.fromisoformat(run["started_utc"]) - datetime.fromisoformat(ended["started_utc"])).total_seconds()) < 0.01


def test_a_database_that_comes_back_gets_the_rows_it_missed(tmp_path, write, monkeypatch):
    """The writer retries: a database that cannot be opened when the run starts (its folder
    is not there) is made available at the second step, and the rows of the steps before
    it land there within the retry's pause, while the run goes on."""
    monkeypatch.setattr("bench.db.live.HEARTBEAT_S", 1.0)
    folder = tmp_path / "later"
    url = f"sqlite:///{folder / 'results.sqlite'}"
    seen = {}

    def watch(event):
        if isinstance(event, StepStarted) and event.step.index == 1:
            seen["before"] = _rows(url, "steps")
            folder.mkdir()  # the database is back
        if isinstance(event, StepFinished) and event.index == 2:
            seen["steps"] = _wait_for(lambda: len(_rows(url, "steps")) == 3 and _rows(url, "steps"), timeout=20.0)

    plan, outcome = _run(tmp_path, write, url, (watch,))
    assert outcome.result.status == "complete"
    assert seen["before"] == [] and [s["status"] for s in seen["steps"]] == ["complete"] * 3
    assert _rows(url, "runs")[0]["run_id"] == outcome.run_id


def test_a_step_cut_off_before_its_table_settled_has_no_window_live_or_from_its_file(tmp_path, write):
    """A fault during the move to a position: the step ends incomplete with no
    measurement window; its row says so (NULL), both live and from the file."""
    url = f"sqlite:///{tmp_path / 'r.sqlite'}"
    moving = {}

    def prepare(station):
        original = station.imus["imu1"].read

        def read():
            if moving:
                raise OSError("link lost")
            return original()

        station.imus["imu1"].read = read

    def cut(event):
        if isinstance(event, StepStarted) and event.step.index == 0:  # a run on real time would give the writer time
            _wait_for(lambda: _rows(url, "runs"))
        if isinstance(event, StepStarted) and event.step.index == 3:  # the move to the tilted position begins
            moving["now"] = True

    _, outcome = _run(tmp_path, write, url, (cut,), prepare)
    assert outcome.result.status == "aborted" and "link lost" in outcome.result.reason
    live = _rows(url, "steps")
    assert [s["status"] for s in live] == ["complete"] * 3 + ["incomplete"]
    assert live[3]["record_start_s"] is None and live[3]["record_end_s"] is None and live[3]["t_end_s"] > 0
    assert _rows(url, "runs")[0]["status"] == "aborted"
    assert index_paths(Target(url, "test"), [outcome.path]).problems == ()
    assert _rows(url, "steps") == live and _rows(url, "runs")[0]["reason"] == outcome.result.reason


@pytest.mark.parametrize("answer", ["refused", "silent"])
def test_a_database_that_does_not_answer_costs_the_run_nothing(tmp_path, write, answer):
    """Nothing listening (refused at once), or a server that takes the
    connection and never answers: the run completes, its file whole; the
    writer is ended when the run is over, within CLOSE_WAIT_S."""
    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    port = listener.getsockname()[1]
    if answer == "silent":
        listener.listen(8)  # the kernel accepts the connection; nobody ever speaks
    else:
        listener.close()
    url = f"postgresql+psycopg://bench@127.0.0.1:{port}/nothing"
    config = load_station()
    plan = compile_plan(load_procedure(write("p.yaml", SHORT)), config)
    live = LiveRows(url, tmp_path / "runs")
    outcome = run_plan(plan, tmp_path / "runs", AutoOperator(), seed=3, station=build_station(config, 3, VirtualClock()),
                       subscribers=(live,))
    process = live._process
    started = time.monotonic()
    live.close()
    assert time.monotonic() - started < CLOSE_WAIT_S + 0.5 and not process.is_alive()
    listener.close()
    assert outcome.result.status == "complete" and outcome.result.steps_completed == len(plan.steps)


def test_a_silent_running_row_is_shown_as_silent():
    heard = datetime(2026, 12, 22, 10, 0, 0, tzinfo=timezone.utc)
    text = heard.isoformat(timespec="milliseconds").replace("+00:00", "Z")
    assert shown_status("running", text, heard + timedelta(seconds=SILENT_AFTER_S - 1)) == "running"
    assert shown_status("running", text, heard + timedelta(seconds=SILENT_AFTER_S + 1)) == "silent"
    assert shown_status("running", None) == "silent" and shown_status("complete", None) == "complete"
    assert HEARTBEAT_S * 3 <= SILENT_AFTER_S  # a missed beat or two is not silence


@pytest.mark.slow
def test_a_killed_hardware_run_goes_silent_and_sync_then_resume_settle_it(tmp_path, db_url, virtual_bench, capsys):
    """`bench run` on the real drivers (`bench simulate`, real time) killed
    with -9 mid-run: its row stays running, its writer died with it (no more
    heartbeats), the queries say silent once the heartbeat is old, `bench db
    sync` leaves it while it runs and reads the file it left afterwards
    (interrupted), and `bench run --resume` brings the row to complete."""
    procedure = tmp_path / "short.yaml"
    procedure.write_text(SHORT)
    out = tmp_path / "runs"
    env = {**os.environ, "BENCH_DB_URL": db_url}
    run = subprocess.Popen([sys.executable, "-m", "bench", "run", str(procedure), "--station", str(virtual_bench),
                            "--out", str(out), "-q"], cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        _wait_for(lambda: len(_rows(db_url, "steps")) >= 2, timeout=120)
        capsys.readouterr()
        assert main(["db", "sync", str(out), "--db", db_url]) == 0  # a live run is not a sync's problem
        assert "0 of 1 run file(s) in" in (o := capsys.readouterr().out) and "1 still running" in o and _rows(db_url, "runs")[0]["status"] == "running"
    finally:
        run.send_signal(signal.SIGKILL)
        run.communicate(timeout=60)
    (row,) = _rows(db_url, "runs")
    done = row["steps_completed"]
    assert row["status"] == "running" and 2 <= done < 6 and row["mode"] == "hardware"
    time.sleep(HEARTBEAT_S + 3)
    assert _rows(db_url, "runs")[0]["heard_utc"] == row["heard_utc"]  # its writer is gone with it
    old = (datetime.now(timezone.utc) - timedelta(seconds=SILENT_AFTER_S + 5)).isoformat(timespec="milliseconds")
    engine = sa.create_engine(db_url, poolclass=sa.pool.NullPool)
    with engine.begin() as c:  # as if a minute had passed
        c.execute(sa.update(schema.runs).values(heard_utc=old.replace("+00:00", "Z")))
    engine.dispose()
    capsys.readouterr()
    assert main(["db", "runs", "--db", db_url]) == 0
    assert " silent " in capsys.readouterr().out

    assert main(["db", "sync", str(out), "--db", db_url]) == 0
    assert [r["status"] for r in _rows(db_url, "runs")] == ["interrupted"]
    (path,) = run_files(out)
    resumed = subprocess.run([sys.executable, "-m", "bench", "run", "--resume", str(path), "--station", str(virtual_bench),
                              "-q"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    (row,) = _rows(db_url, "runs")
    assert (row["status"], row["steps_completed"], row["heard_utc"]) == ("complete", 6, None) and row["file_sha256"]
    steps = _rows(db_url, "steps")
    assert [s["status"] for s in steps] == ["complete"] * 6 and all(math.isfinite(s["record_end_s"]) for s in steps)
