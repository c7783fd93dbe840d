"""`bench spc` on a results database whose every number is known: yields,
capability per station against analysis.spc on the same values, a drift
flagged on the drifting station only, the page in a browser, and the
command's refusals."""

from __future__ import annotations

import json

import numpy as np
import pytest
import sqlalchemy as sa

from analysis.spc import capability, individuals_chart
from bench.cli import main
from bench.db.engine import Target, open_database
from bench.db.index import Entry, write_entry
from bench.spc import study

NAME = "gyro.scale_factor.x"


def _run(i, station, serial, started):
    return {"run_id": f"run-{i:03d}", "path": f"/runs/run-{i:03d}.h5", "file_sha256": "0" * 64, "status": "complete",
            "reason": "", "stopped_by": "", "mode": "sim", "station_name": station, "station_sha256": "1" * 64,
            "procedure_name": "quick-calibration", "procedure_sha256": "2" * 64, "operator": "op", "software_version": "0.4.0",
            "seed": str(i), "started_utc": started, "ended_utc": started, "steps_planned": 17, "steps_completed": 17}


def _record(i, serial, outcome, value, limits="line", imu="imu1"):
    rid = f"rec-{i:03d}"
    rows = {"records": [{"record_id": rid, "run_id": f"run-{i:03d}", "previous_record_id": None, "outcome": outcome,
                         "rule": "guarded", "k": 2.0, "limits_name": limits, "limits_sha256": "3" * 64,
                         "run_file_sha256": "0" * 64, "analyses_sha256": "4" * 64, "record_sha256": "5" * 64,
                         "operator": "op", "software_version": "0.4.0", "evaluated_utc": f"2026-12-{1 + i // 40:02d}T12:00:00.000Z",
                         "path": f"/runs/run-{i:03d}/records/{rid}.json", "document": "{}"}],
            "record_duts": [{"record_id": rid, "imu": imu, "serial": serial, "outcome": outcome}],
            "measurements": [{"record_id": rid, "imu": imu, "name": NAME, "value": value, "sigma": 5.0, "unit": "ppm",
                              "low": -16000.0, "high": 16000.0, "outcome": outcome, "marginal": False, "tur": 10.0,
                              "note": ""}]}
    return rows


@pytest.fixture
def line_db(tmp_path):
    """90 runs on three stations, 30 each in turn; line-2 drifts from its 15th
    unit on; unit 7 fails, then passes its retest (run 90); one unit not measured."""
    url = f"sqlite:///{tmp_path / 'line.sqlite'}"
    engine = open_database(Target(url, "test"))
    rng = np.random.default_rng(11)
    values = {}
    with engine.begin() as c:
        for i in range(91):
            unit = 7 if i == 90 else i
            station = f"line-{1 + unit % 3}"
            drift = 400.0 * max(0, unit // 3 - 15) if station == "line-2" else 0.0
            value = float(11000 + rng.normal(0, 800) + drift)
            outcome = "fail" if i == 7 else "pass"
            measured = None if i == 40 else value
            started = f"2026-12-{1 + i // 40:02d}T{i % 24:02d}:{i % 60:02d}:00.000Z"
            rows = {k: [] for k in ("runs", "run_duts", "steps", "analyses", "parameters", "records", "record_duts",
                                    "measurements")}
            rows["runs"].append(_run(i, station, f"U-{unit}", started))
            rows["run_duts"].append({"run_id": f"run-{i:03d}", "imu": "imu1", "serial": f"U-{unit}", "model": "m",
                                     "sample_rate_hz": 250.0})
            for k, v in _record(i, f"U-{unit}", outcome, measured).items():
                rows[k] += v
            write_entry(c, Entry(f"run-{i:03d}", rows))
            values.setdefault(station, []).append((started, measured))
    engine.dispose()
    return url, {s: [v for _, v in sorted(vs) if v is not None] for s, vs in values.items()}


def test_the_study_matches_its_numbers_computed_directly(line_db):
    url, values = line_db
    engine = open_database(Target(url, "test"))
    with engine.connect() as c:
        doc = study(c, by="station", baseline=10)
    engine.dispose()
    assert doc["limits_name"] == "line" and doc["records"] == 91
    groups = doc["yield"].pop("groups")
    assert doc["yield"] == {"units": 90, "first_pass": 89, "final": 90, "first_pass_yield": 89 / 90, "final_yield": 1.0}
    # per station: unit 7 (line-2) failed its first test there and passed its retest there
    assert groups["line-2"] == {"first_units": 30, "first_pass": 29, "first_pass_yield": 29 / 30,
                                "final_units": 30, "final": 30, "final_yield": 1.0}
    assert groups["line-1"]["first_pass_yield"] == groups["line-3"]["final_yield"] == 1.0
    (m,) = doc["measurements"]
    assert m["yield"] == {"first_units": 90, "first_pass": 89, "first_pass_yield": 89 / 90,
                          "final_units": 90, "final": 90, "final_yield": 1.0}
    assert m["groups"]["line-2"]["yield"]["first_pass"] == 29 and m["groups"]["line-1"]["yield"]["first_pass_yield"] == 1.0
    assert m["name"] == NAME and m["unit"] == "ppm" and (m["low"], m["high"]) == (-16000.0, 16000.0)
    for station, g in m["groups"].items():
        x = values[station]
        assert [p["value"] for p in g["points"]] == x  # in run order
        direct = capability(x, -16000.0, 16000.0)
        assert g["capability"]["cpk"] == pytest.approx(direct.cpk) and g["capability"]["n"] == direct.n
        assert g["chart"]["sigma"] == pytest.approx(individuals_chart(x, 10).sigma)
    assert m["groups"]["line-2"]["missing"] == 1  # run 40 is on line-2: counted, not charted
    flagged = sorted({i for f in m["groups"]["line-2"]["chart"]["signals"].values() for i in f})
    # the drift (from line-2's 16th value on, 15th once run 40's is left out), and at most two false alarms before it
    assert len([i for i in flagged if i >= 15]) >= 8 and len([i for i in flagged if i < 15]) <= 2
    for quiet in ("line-1", "line-3"):
        assert len({i for f in m["groups"][quiet]["chart"]["signals"].values() for i in f}) <= 2
    assert doc["measurements"][0]["capability"]["n"] == 90  # every value of every station


def test_the_study_by_position_and_as_one_group(line_db):
    """Every DUT sat at position imu1: one group, the same as --by none's, and the overall figures."""
    url, values = line_db
    engine = open_database(Target(url, "test"))
    with engine.connect() as c:
        by_position, whole = study(c, by="position"), study(c, by="none")
    engine.dispose()
    assert list(by_position["yield"]["groups"]) == ["imu1"] and list(whole["yield"]["groups"]) == ["all"]
    assert by_position["yield"]["groups"]["imu1"]["first_pass"] == whole["yield"]["first_pass"] == 89
    (a,), (b,) = by_position["measurements"], whole["measurements"]
    assert list(a["groups"]) == ["imu1"] and list(b["groups"]) == ["all"]
    assert a["groups"]["imu1"]["capability"] == b["groups"]["all"]["capability"] == a["capability"]
    assert a["capability"]["n"] == sum(len(v) for v in values.values())


def test_bench_spc_writes_a_page_that_renders_and_json_that_reads(line_db, tmp_path, capsys):
    from tests.browser import open_page

    url, _ = line_db
    out = tmp_path / "spc"
    assert main(["spc", "--db", url, "--out", str(out), "--baseline", "10"]) == 0
    text = capsys.readouterr().out
    assert "first-pass yield 98.9 % (89), final yield 100.0 % (90)" in text
    assert "line-2 96.7 % first pass of 30, 100.0 % final of 30" in text
    assert f"{NAME:<30} line-2" in text
    (page,) = out.glob("spc-*.html")
    (data,) = out.glob("spc-*.json")
    assert json.loads(data.read_text())["format"] == "bench-spc"
    dom, images, loaded, errors = open_page(page, tmp_path / "profile")
    assert images == 1 and loaded == 1 and errors == []
    assert "gyro.scale_factor.x" in dom and "line-2" in dom


def test_bench_spc_refuses_what_it_cannot_study(line_db, tmp_path, capsys):
    url, _ = line_db
    assert main(["spc", "--db", url, "--limits-name", "other", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "no acceptance record under limits 'other'" in err and "records there use: line (91)" in err
    assert main(["spc", "--db", url, "--baseline", "2", "--out", str(tmp_path)]) == 2
    assert "--baseline 2: expected at least 3" in capsys.readouterr().err
    assert main(["spc", "--db", url, "--measurement", "accel.*", "--out", str(tmp_path)]) == 2
    assert "no measurement with limits matches 'accel.*'" in capsys.readouterr().err
    assert main(["spc", "--db", url, "--since", "2027-01-01", "--out", str(tmp_path)]) == 2
    assert "no acceptance record with limits" in capsys.readouterr().err
    assert not list(tmp_path.glob("spc-*"))
    empty = f"sqlite:///{tmp_path / 'empty.sqlite'}"
    open_database(Target(empty, "test")).dispose()
    with sa.create_engine(empty).connect() as c:
        assert c.execute(sa.text("SELECT count(*) FROM records")).scalar() == 0
    assert main(["spc", "--db", empty, "--out", str(tmp_path)]) == 2


def test_a_measurement_recorded_in_two_units_is_refused(line_db):
    url, _ = line_db
    engine = open_database(Target(url, "test"))
    with engine.begin() as c:
        c.execute(sa.text("UPDATE measurements SET unit = 'deg/h' WHERE record_id = 'rec-005'"))
    with engine.connect() as c, pytest.raises(Exception, match="recorded in deg/h and ppm under limits 'line'"):
        study(c)
    engine.dispose()
