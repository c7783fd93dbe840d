"""The operator station (`bench serve`, station_app/) through its HTTP API,
on a real server process: a run started from the station goes through the
same run store, analyses and records as `bench run`; refusals of what an
operator may not do; the live stream; Abort."""

from __future__ import annotations

import json
import time

import h5py
import numpy as np
import pytest
import sqlalchemy as sa

from bench.cli import main
from bench.sequencer import SettleTracker
from tests.station_server import FULL, QUICK, StationClient, station_server


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    out = tmp_path_factory.mktemp("station") / "runs"
    with station_server(out) as base:
        yield base, out


def test_a_run_started_at_the_station_is_signed_off_as_bench_run_would(server, capsys):
    base, out = server
    client = StationClient(base)
    assert client.post("/api/start", {"test": QUICK, "serials": ["ST-QUICK"]}).status_code == 200
    seen = client.follow()
    kinds = [m["type"] for m in seen]
    assert kinds[0] == "state" and seen[0]["state"]["phase"] == "running"
    assert "points" in kinds and "links" in kinds and kinds[-1] == "result"
    assert kinds.count("step") == 2 * len(seen[0]["state"]["steps"])  # each step started, then finished
    result = seen[-1]["result"]
    assert result["status"] == "complete" and result["batch"] in ("pass", "fail", "conditional")
    (dut,) = result["duts"]
    assert dut["serial"] == "ST-QUICK" and sorted(dut["files"]) == ["ST-QUICK/calibration.h", "ST-QUICK/calibration.json"]
    run = out / result["run_file"]
    record = json.loads((run.with_suffix("") / result["record"]).read_text())
    assert record["outcome"] == result["batch"] and record["operator"] == "local" and record["duts"][0]["serial"] == "ST-QUICK"
    with h5py.File(run) as f:
        assert f.attrs["status"] == "complete" and f.attrs["operator"] == "local"
        assert f.attrs["station_app_test"] == "Quick calibration, tactical MEMS limits"
        assert f.attrs["station_app_started_by"] == "local" and len(f.attrs["station_app_approvals_sha256"]) == 64
    # the record verifies as any record does, and the files it names are served
    assert main(["verify", str(run.with_suffix("") / result["record"])]) == 0
    report = client.http.get(f"/runs/{result['run_id']}/{result['report']}")
    assert report.status_code == 200 and "ST-QUICK" in report.text
    # the points are decimated for display: one per 0.05 s of bench time, time-ordered, in deg/s
    gyro = [row for m in seen if m["type"] == "points" for row in m["series"].get("imu1 gyro", [])]
    times = [row[0] for row in gyro]
    assert times == sorted(times) and len(gyro) > 50 and all(len(row) == 4 for row in gyro)
    assert all(abs(b - a - 0.05) < 1e-6 for a, b in zip(times, times[1:]) if b - a < 0.075)
    assert all(m["arrived"] <= time.time() for m in seen if m["type"] == "points")
    # the table's angles as each bucket's mean direction, in deg within [-180, 180]: the quick calibration's
    # positions put its inner axis at +-90 deg, and its rate steps turn every axis through the whole circle
    angles = np.array([row[1:] for m in seen if m["type"] == "points" for row in m["series"].get("table angle", [])])
    assert angles.shape[1] == 3 and np.all(np.abs(angles) <= 180.0) and len(angles) > 50
    assert np.any(np.abs(np.abs(angles) - 90.0) < 0.5) and np.ptp(angles) > 300
    # the results database has it, as after bench run
    capsys.readouterr()
    assert main(["db", "history", "ST-QUICK", "--runs", str(out)]) == 0
    history = capsys.readouterr().out
    assert result["run_id"] in history and "complete" in history and result["batch"] in history
    # the start is on record, with who and when, in the station's journal and the database
    journal = [json.loads(line) for line in (out / "station-actions.jsonl").read_text().splitlines()]
    (started,) = [a for a in journal if a["action"] == "start" and a["run_id"] == result["run_id"]]
    assert started["user_name"] == "local" and started["role"] == "engineer" and "imu1=ST-QUICK" in started["detail"]
    import sqlalchemy as sa
    engine = sa.create_engine(f"sqlite:///{out / 'bench.sqlite'}")
    with engine.connect() as c:
        rows = c.execute(sa.text("SELECT user_name, action FROM station_actions WHERE run_id = :r"),
                         {"r": result["run_id"]}).all()
    engine.dispose()
    assert ("local", "start") in rows
    # the history page lists it, found by its serial; a hostile search is escaped
    page = client.http.get("/history", params={"serial": "ST-QUICK"})
    assert page.status_code == 200 and "ST-QUICK" in page.text and "results database" in page.text
    hostile = client.http.get("/history", params={"serial": "<script>alert(1)</script>"})
    assert hostile.status_code == 200 and "<script>alert(1)" not in hostile.text and "&lt;script&gt;" in hostile.text


def test_what_an_operator_may_not_do_is_refused(server):
    base, out = server
    client = StationClient(base)
    before = sorted(out.glob("*.h5")) if out.exists() else []
    for body, code, said in (
        ({"test": 9, "serials": ["X"]}, 400, "not one of this station's approved tests"),
        ({"test": "../../procedures/static.yaml", "serials": ["X"]}, 400, "not one of this station's approved tests"),
        ({"test": QUICK, "serials": ["<b>x</b>"]}, 400, "DUT serial of imu1"),
        ({"test": QUICK, "serials": ["A", "B"]}, 400, "expected 1 DUT serial"),
        ({"test": QUICK, "serials": "X"}, 400, "expected 1 DUT serial"),
        ({"test": True, "serials": ["X"]}, 400, "not one of this station's approved tests"),  # JSON true is not 1
        ({"test": 1.5, "serials": ["X"]}, 400, "not one of this station's approved tests"),
        ({"test": 1e308, "serials": ["X"]}, 400, "not one of this station's approved tests"),
        ({"test": QUICK, "serials": [7]}, 400, "expected text"),
        ({"test": QUICK, "serials": ["A" * 60000]}, 400, "60000 characters long"),
        ({"test": QUICK, "serials": ["A" * 100000]}, 413, "a request of more than 65536 bytes is refused"),
    ):
        r = client.post("/api/start", body)
        assert r.status_code == code and said in r.json()["error"], (body, r.text)
    r = client.http.post("/api/start", content=b"{not json", headers={"X-CSRF-Token": client.csrf})
    assert r.status_code == 400 and r.json()["error"] == "expected a JSON object of UTF-8 text"
    for hostile in (b"[" * 30000 + b"]" * 30000, b'{"test": 0, "serials": ["\\ud800x"]}'):  # deep; a lone surrogate
        r = client.http.post("/api/start", content=hostile, headers={"X-CSRF-Token": client.csrf})
        assert r.status_code == 400 and "expected a JSON object" in r.json()["error"], r.text
    r = client.http.post("/api/start", json={"test": QUICK, "serials": ["X"]})  # no CSRF token
    assert r.status_code == 403 and "CSRF" in r.json()["error"]
    for origin in ("http://evil.example", "null", base.replace("http://", "https://")):  # another site, or scheme
        r = client.post("/api/start", {"test": QUICK, "serials": ["X"]}, headers={"Origin": origin})
        assert r.status_code == 403 and "another site" in r.json()["error"], origin
    r = client.http.get("/", headers={"Host": "rebound.example:80"})
    assert r.status_code == 421
    for path in ("/runs/..%2F..%2Fetc/passwd", "/runs/x/../../../etc/passwd", "/runs/%2E%2E/secret", "/runs/x/%00",
                 "/nowhere"):
        r = client.http.get(path)
        assert r.status_code == 404 and "error" in r.json(), path
    assert (sorted(out.glob("*.h5")) if out.exists() else []) == before  # nothing ran
    r = client.post("/api/abort")
    assert r.status_code == 409 and "no run is going" in r.json()["error"]


def test_a_second_start_is_refused_and_abort_stops_the_run_keeping_its_data(server):
    base, out = server
    client = StationClient(base)
    assert client.post("/api/start", {"test": FULL, "serials": ["ST-ABORT"]}).status_code == 200
    second = client.post("/api/start", {"test": QUICK, "serials": ["ST-2"]})
    assert second.status_code == 409 and "one run at a time" in second.json()["error"]

    def abort_after_two_steps(message):
        if message["type"] == "step" and message["index"] == 2 and message.get("status") == "complete":
            assert client.post("/api/abort").status_code == 200

    seen = client.follow(on=abort_after_two_steps)
    result = seen[-1]["result"]
    assert result["status"] == "aborted" and "aborted by local at the station screen" in result["reason"]
    assert result["batch"] == "aborted" and 3 <= result["steps_completed"] < 60
    with h5py.File(out / result["run_file"]) as f:
        assert f.attrs["status"] == "aborted" and f.attrs["stopped_by"] == "operator"
        assert "aborted by local" in f.attrs["abort_reason"]
        assert int(f.attrs["steps_completed"]) == result["steps_completed"]
    # a browser that connects now is sent the run as it ended
    state = StationClient(base).http.get("/api/state").json()
    assert state["phase"] == "done" and state["result"]["run_id"] == result["run_id"]
    # the abort is on record with who did it, in the journal and (bench db sync reads the journal) the database
    journal = [json.loads(line) for line in (out / "station-actions.jsonl").read_text().splitlines()]
    (abort,) = [a for a in journal if a["action"] == "abort" and a["run_id"] == result["run_id"]]
    assert abort["user_name"] == "local" and "aborted by local" in abort["detail"]
    assert main(["db", "sync", str(out)]) == 0
    engine = sa.create_engine(f"sqlite:///{out / 'bench.sqlite'}", poolclass=sa.pool.NullPool)
    with engine.connect() as c:
        rows = [tuple(r) for r in c.execute(sa.text("SELECT user_name, action, run_id FROM station_actions")).all()]
    engine.dispose()
    assert ("local", "abort", result["run_id"]) in rows and any(r[:2] == ("local", "start") for r in rows)
    assert len(rows) == len(journal)  # a line lands once, however often it is synced


def test_without_a_database_the_history_comes_from_the_run_files(tmp_path):
    with station_server(tmp_path / "runs", "--db", "none") as base:
        client = StationClient(base)
        assert client.post("/api/start", {"test": QUICK, "serials": ["ST-FILES"]}).status_code == 200
        result = client.follow()[-1]["result"]
        page = client.http.get("/history")
        found = client.http.get("/history", params={"serial": "ST-FILES"})
        other = client.http.get("/history", params={"serial": "NOT-THERE"})
    assert not (tmp_path / "runs" / "bench.sqlite").exists()
    assert page.status_code == 200 and result["run_id"] in page.text and "run files" in page.text
    assert result["run_id"] in found.text and result["run_id"] not in other.text


def test_bad_settings_are_refused_before_anything_serves(tmp_path, capsys):
    assert main(["serve", "--approved", "nope.yaml", "--port", "0"]) == 2
    assert "nope.yaml" in capsys.readouterr().err
    bad = tmp_path / "approved.yaml"
    bad.write_text("approved:\n  - name: x\n    procedure: missing.yaml\n    approved_by: eng\n")
    assert main(["serve", "--approved", str(bad), "--port", "0"]) == 2
    err = capsys.readouterr().err
    assert f"{bad}:3" in err and "missing.yaml" in err
    assert main(["serve", "--approved", str(bad), "--host", "0.0.0.0"]) == 2
    assert "beyond 127.0.0.1 everyone logs in: give --users FILE" in capsys.readouterr().err
    assert main(["serve", "--approved", str(bad), "--speed", "nan"]) == 2


def test_settling_counts_only_states_from_the_step_s_start(write):
    """On real time a step's first drain holds the states since the last one:
    a table already at its target must not have settled before the step began."""
    import numpy as np

    from bench.plan import compile_plan
    from bench.procedure import load_procedure
    from bench.station import load_station
    from drivers.table.protocol import TableStates
    from tests.test_run import SHORT

    plan = compile_plan(load_procedure(write("p.yaml", SHORT)), load_station())
    step = plan.steps[0]
    t = np.arange(0.0, 3.0, 0.01)
    at_target = TableStates(time=t, angle=np.tile(step.targets, (len(t), 1)), rate=np.zeros((len(t), 3)),
                            flags=np.zeros((len(t), 3), np.uint16))
    assert SettleTracker(step, plan.station.table.axis_names).update(at_target) == pytest.approx(step.settle_time)
    assert SettleTracker(step, plan.station.table.axis_names, 2.0).update(at_target) == pytest.approx(2.0 + step.settle_time)



def test_a_paced_simulated_run_keeps_nothing_from_before_it_started(tmp_path, write):
    """A simulated table on a paced clock makes states from the moment it is
    built; what it made before the run started belongs to no step (the run
    file's check would call the first step damaged, and its analysis refuse)."""
    from bench.assembly import build_station
    from bench.operator import AutoOperator
    from bench.plan import compile_plan
    from bench.procedure import load_procedure
    from bench.runner import run_plan
    from bench.runstore import check_run
    from bench.station import load_station
    from common.clock import PacedClock
    from tests.test_run import SHORT

    config = load_station()
    plan = compile_plan(load_procedure(write("p.yaml", SHORT)), config)
    station = build_station(config, 3, PacedClock(100))
    time.sleep(0.1)  # 10 s of bench time pass before the run starts (a loaded machine, a slow disk)
    outcome = run_plan(plan, tmp_path / "runs", AutoOperator(), seed=3, station=station)
    assert outcome.result.status == "complete"
    checks = check_run(outcome.path)
    assert len(checks) == len(plan.steps) and all(c.problems == () for c in checks), [c.problems for c in checks]


def test_a_long_pause_between_two_steps_leaves_both_intact(tmp_path, write):
    """A paced run whose process stalls between two steps (a slow fsync on a
    loaded disk, seen at --speed 50): the devices' states and samples of the
    pause are the next step's first drain, from before its start; the run
    check must not call that step damaged, nor the calibration refuse it."""
    import h5py

    from bench.assembly import build_station
    from bench.events import StepFinished
    from bench.operator import AutoOperator
    from bench.plan import compile_plan
    from bench.procedure import load_procedure
    from bench.runner import run_plan
    from bench.runstore import check_run
    from bench.station import load_station
    from common.clock import PacedClock
    from tests.test_run import SHORT

    config = load_station()
    plan = compile_plan(load_procedure(write("p.yaml", SHORT)), config)

    def stall(event):
        if isinstance(event, StepFinished) and event.index == 1:
            time.sleep(0.1)  # 10 s of bench time at 100x

    outcome = run_plan(plan, tmp_path / "runs", AutoOperator(), seed=3, station=build_station(config, 3, PacedClock(100)),
                       subscribers=(stall,))
    assert outcome.result.status == "complete"
    with h5py.File(outcome.path) as f:
        step = f["steps"]["0002"]
        first = float(step["imu"]["imu1"]["time"][0])
        before = f["steps"]["0001"]["imu"]["imu1"]["time"]
        gap = first - float(before[-1])
        # the pause's samples are kept, in step 2, continuing step 1's without a gap or a repeat (where
        # step 1's last drain fell before its end depends on the machine's load, so not asserted)
        assert first - float(step.attrs["t_start"]) < -5.0
        assert 0.0 < gap < 1.5 * (float(before[-1]) - float(before[-2]))
    checks = check_run(outcome.path)
    assert all(c.problems == () for c in checks), [c.problems for c in checks]
    # a step that ended, and a next that began, long after the last drain (a prompt answered while the
    # devices' states waited, seen at --speed 20 under load): the next step's rows continue the series
    with h5py.File(outcome.path, "r+") as f:
        first = float(f["steps"]["0002"]["table"]["time"][0])
        f["steps"]["0001"].attrs["t_end"] = first + 10.0
        f["steps"]["0002"].attrs["t_start"] = first + 10.0
    assert all(c.problems == () for c in check_run(outcome.path))
    # and what the check exists for is still caught: a zero-filled first row (a crash's) is damage
    with h5py.File(outcome.path, "r+") as f:
        f["steps"]["0003"]["imu"]["imu1"]["time"][0] = 0.0
    assert check_run(outcome.path)[3].problems
