"""Sign-off that can be trusted: decision rules, outcomes, immutable sealed records, names as data."""

import json
import os
import re
import shutil
import stat
import subprocess

import h5py
import pytest

from bench.cli import main
from bench.runstore import file_sha256
from common.errors import ConfigError
from reports.limits import DecisionRule, Limit, load_limits
from tests.conftest import PROCEDURES, ROOT

LIMITS = ROOT / "reports" / "limits"
GUARDED = DecisionRule("guarded", 2.0)


def limit(compare, low=None, high=None, nominal=None, tolerance=None, marginal=0.0, nonnegative=False):
    return Limit("x", compare, low, high, nominal, tolerance, marginal, False, "", 1.0, "here", "calibration", nonnegative)


@pytest.mark.parametrize("compare, kw, value, sigma, outcome", [
    # two-sided, w = 2 * 0.125 = 0.25 (exact in binary, so the boundary cases are exact)
    ("GELE", {"low": -1, "high": 1}, 0.75, 0.125, "pass"),      # 0.75 + 0.25 = 1.0: on the limit, inside for GELE
    ("GTLT", {"low": -1, "high": 1}, 0.75, 0.125, "conditional"),  # strict: on the limit is not inside
    ("GELE", {"low": -1, "high": 1}, 0.81, 0.1, "conditional"),  # band crosses the limit, value inside
    ("GELE", {"low": -1, "high": 1}, 1.1, 0.1, "conditional"),   # value outside, band reaches inside
    ("GELE", {"low": -1, "high": 1}, 1.21, 0.1, "fail"),         # band wholly outside
    ("GELE", {"low": -1, "high": 1}, -1.1, 0.1, "conditional"),
    ("GTLT", {"low": -1, "high": 1}, 1.25, 0.125, "fail"),  # strict: band touching the limit from outside fails
    ("LE", {"high": 2}, 1.5, 0.3, "conditional"), ("LE", {"high": 2}, 1.3, 0.3, "pass"),
    ("GE", {"low": 2}, 2.5, 0.3, "conditional"), ("GE", {"low": 2}, 1.3, 0.3, "fail"),
    ("EQT", {"nominal": 5, "tolerance": 0.5}, 5.25, 0.125, "pass"), ("EQT", {"nominal": 5, "tolerance": 0.5}, 5.4, 0.1, "conditional"),
    ("EQT", {"nominal": 5, "tolerance": 0.5}, 4.2, 0.1, "fail"),
    ("LE", {"high": 2}, 1.99, None, "pass"),                    # no uncertainty: compared as it is
])
def test_guarded_rule(compare, kw, value, sigma, outcome):
    verdict = limit(compare, **kw).evaluate(value, sigma, GUARDED)
    assert verdict.outcome == outcome
    assert verdict.guard == pytest.approx(0.0 if sigma is None else 2 * sigma)
    assert limit(compare, **kw).evaluate(value, sigma, DecisionRule("simple")).outcome in ("pass", "fail")


def test_conditional_says_on_which_side_and_tur():
    inside = limit("GELE", low=-1, high=1).evaluate(0.9, 0.1, GUARDED)
    outside = limit("GELE", low=-1, high=1).evaluate(1.1, 0.1, GUARDED)
    assert "inside the limits" in inside.detail and "outside the limits" in outside.detail
    assert limit("GELE", low=-1, high=1).tur(0.1, 2.0) == pytest.approx(5.0)   # half-tolerance 1 / U 0.2
    assert limit("EQT", nominal=0, tolerance=0.5).tur(0.1, 2.0) == pytest.approx(2.5)
    assert limit("LE", high=1, nonnegative=True).tur(0.1, 2.0) == pytest.approx(2.5)  # zone [0, 1]
    assert limit("LE", high=1).tur(0.1, 2.0) is None  # one-sided with no natural bound: no zone
    assert limit("GELE", low=-1, high=1).tur(None, 2.0) is None


def test_decision_rule_and_marginal_band_in_limits_files(write):
    base = "limits: t\n{rule}parameters:\n  accel.bias: {{compare: GELE, low: -10 mg, high: 10 mg{extra}}}\n"
    assert load_limits(write("a.yaml", base.format(rule="", extra=""))).rule == DecisionRule("guarded", 2.0)
    assert load_limits(write("b.yaml", base.format(rule="decision_rule: simple\n", extra=""))).rule.rule == "simple"
    assert load_limits(write("c.yaml", base.format(rule="decision_rule: {rule: guarded, k: 3}\n", extra=""))).rule.k == 3.0
    for rule, message in (("decision_rule: lenient\n", "expected one of simple, guarded"),
                          ("decision_rule: {rule: guarded, k: 0}\n", "between 0 and 10"),
                          ("decision_rule: {rule: guarded, kk: 2}\n", "unknown")):
        with pytest.raises(ConfigError, match=message):
            load_limits(write("d.yaml", base.format(rule=rule, extra="")))
    # a marginal band as wide as half the zone makes every passing value marginal: refused, with the line
    with pytest.raises(ConfigError, match="every value would be marginal") as info:
        load_limits(write("e.yaml", base.format(rule="", extra=", marginal: 10 mg")))
    assert info.value.line == 3
    assert load_limits(write("f.yaml", base.format(rule="", extra=", marginal: 2 mg"))).limits[0].marginal > 0
    with pytest.raises(ConfigError, match="every value would be marginal"):
        load_limits(write("g.yaml", "limits: t\nparameters:\n  gyro.bias_sigma: {compare: LE, high: 0.01 deg/s, marginal: 0.02 deg/s}\n"))
    with pytest.raises(ConfigError, match="holds '<'"):
        load_limits(write("h.yaml", "limits: <b>t</b>\nparameters:\n  accel.bias: {compare: LE, high: 1 mg}\n"))


@pytest.fixture(scope="module")
def one_position(tmp_path_factory):
    """A procedure that declares a calibration but holds one position: a complete run nothing can be calibrated from."""
    folder = tmp_path_factory.mktemp("one")
    proc = folder / "one.yaml"
    proc.write_text("procedure: one-position\nanalyses: [calibration]\nsteps:\n  - position: {attitude: {up: +z}, record: 1 s}\n")
    assert main(["run", str(proc), "--out", str(folder / "runs"), "-q", "--seed", "3"]) == 1  # calibration fails
    (path,) = (folder / "runs").glob("*.h5")
    return path


def test_nothing_measured_is_never_a_pass(one_position, capsys):
    code = main(["report", str(one_position), "--limits", str(LIMITS / "tactical-mems.yaml")])
    out = capsys.readouterr().out
    record = json.loads((one_position.with_suffix("") / "report.json").read_text())
    assert code == 1 and "PASS" not in out and "DUT SIM-0001: INCOMPLETE" in out and "batch INCOMPLETE" in out
    assert record["outcome"] == "incomplete" and record["duts"][0]["outcome"] == "incomplete"
    assert any("calibration analysis left no result" in r for r in record["duts"][0]["reasons"])
    rows = {m["name"]: m for m in record["duts"][0]["measurements"]}
    assert rows["accel.bias.x"]["note"].startswith("not measured: the calibration analysis left no result")
    assert "static recording" in rows["gyro.noise_density.x"]["note"] and not rows["gyro.noise_density.x"]["counts"]


def test_without_limits_a_run_is_not_evaluated_and_never_green(one_position, capsys):
    code = main(["report", str(one_position)])
    out = capsys.readouterr().out
    html = (one_position.with_suffix("") / "report.html").read_text()
    assert code == 0 and "batch NOT EVALUATED" in out
    assert 'class="badge notevaluated">NOT EVALUATED' in html and 'badge pass' not in html


def test_records_are_never_replaced_and_chain(one_position, capsys):
    records = one_position.with_suffix("") / "records"
    main(["report", str(one_position), "--limits", str(LIMITS / "tactical-mems.yaml")])
    first = {p: p.read_bytes() for p in records.glob("*.json")}
    main(["report", str(one_position), "--limits", str(LIMITS / "strict-example.yaml")])
    after = sorted(records.glob("*.json"))
    assert len(after) == len(first) + 1 and all(p.read_bytes() == b for p, b in first.items())
    newest = json.loads(after[-1].read_text())
    assert newest["previous_record_id"] == json.loads(after[-2].read_text())["record_id"]
    assert json.loads((one_position.with_suffix("") / "report.json").read_text()) == newest  # the current one
    assert after[-1].with_suffix(".html").exists()
    capsys.readouterr()
    assert main(["show", str(one_position)]) == 0
    shown = capsys.readouterr().out
    assert f"{len(after)} acceptance record(s)" in shown and newest["record_id"] in shown


def _reported_copy(one_position, tmp_path):
    """A copy of the run with one acceptance record: (run file, limits file, record file)."""
    run = tmp_path / one_position.name
    shutil.copy(one_position, run)
    limits = tmp_path / "l.yaml"
    limits.write_text("limits: l\nparameters:\n  accel.bias: {compare: GELE, low: -1000 mg, high: 1000 mg}\n")
    main(["report", str(run), "--limits", str(limits)])
    (record,) = (run.with_suffix("") / "records").glob("*.json")
    return run, limits, record


def test_verify_finds_every_change(one_position, tmp_path, capsys):
    run, limits, record = _reported_copy(one_position, tmp_path)
    assert main(["verify", str(record)]) == 0 and "verified" in capsys.readouterr().out
    limits.write_text(limits.read_text() + "# edited\n")  # the limits file changed since: noted, not a failure
    assert main(["verify", str(record)]) == 0 and "has changed since" in capsys.readouterr().out
    doc = json.loads(record.read_text())
    tampered = tmp_path / "t.json"
    tampered.write_text(json.dumps({**doc, "outcome": "pass"}))
    shutil.copy(tampered, record.with_name("x.json"))
    assert main(["verify", str(record.with_name("x.json"))]) == 1 and "altered after it was written" in capsys.readouterr().out
    with h5py.File(run, "a") as f:
        f.attrs["operator"] = "someone else"
    assert main(["verify", str(record)]) == 1 and "differs from the record" in capsys.readouterr().out


def test_markup_in_every_field_is_escaped(one_position, tmp_path):
    run = tmp_path / one_position.name
    shutil.copy(one_position, run)
    evil = "<script>alert(1)</script>"
    with h5py.File(run, "a") as f:  # a hostile run file: names are only data
        f.attrs.update(operator=evil, procedure_name=evil, station_name=evil, abort_reason=evil,
                       dut_serials=json.dumps({"imu1": evil}))
        f["imus/imu1"].attrs["model"] = evil
    limits = tmp_path / "l.yaml"
    limits.write_text("limits: l\nparameters:\n  accel.bias: {compare: GELE, low: -1000 mg, high: 1000 mg}\n")
    assert main(["report", str(run), "--limits", str(limits)]) == 1
    html = (run.with_suffix("") / "report.html").read_text()
    assert "<script>alert" not in html and "&lt;script&gt;alert(1)&lt;/script&gt;" in html
    assert not [p for p in tmp_path.rglob("*") if "script" in p.name]  # and never a path


def test_names_are_checked_before_anything_moves(tmp_path, capsys):
    for args, message in ((["--operator", "<b>x</b>"], "--operator '<b>x</b>' holds '<', '>'"),
                          (["--dut", "../../../x"], "holds '/'"), (["--dut", "A" * 300], "300 characters long"),
                          (["--dut", ".hidden"], "starting with a letter or digit"), (["--dut", "records"], "is reserved")):
        assert main(["run", str(PROCEDURES / "multiposition.yaml"), "--out", str(tmp_path), *args]) == 2
        assert message in capsys.readouterr().err
    assert not list(tmp_path.iterdir())  # nothing ran, nothing was written


def test_outputs_follow_the_umask(one_position, tmp_path):
    run = tmp_path / one_position.name
    shutil.copy(one_position, run)
    old = os.umask(0o027)
    try:
        main(["report", str(run), "--limits", str(LIMITS / "tactical-mems.yaml")])
    finally:
        os.umask(old)
    folder = run.with_suffix("")
    for p in [folder / "report.json", folder / "report.html", *(folder / "records").iterdir()]:
        assert stat.S_IMODE(p.stat().st_mode) == 0o640, p


@pytest.fixture
def tiny_disk(tmp_path):
    """A 64 MB tmpfs (root only; the reason is given when it cannot be had)."""
    mount = tmp_path / "disk"
    mount.mkdir()
    if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64m", "tmpfs", str(mount)],
                                           capture_output=True).returncode != 0:
        pytest.skip("mounting a small tmpfs needs root; the full-disk case was not exercised")
    yield mount
    subprocess.run(["umount", "-l", str(mount)], check=False)


def _fill(disk) -> "os.PathLike":
    filler = disk / "filler"
    with open(filler, "wb") as f:
        try:
            while True:
                f.write(b"\0" * (1 << 16))
                f.flush()
        except OSError:
            pass
    return filler


@pytest.mark.slow
def test_full_disk_never_harms_the_run_file(one_position, tiny_disk, tmp_path_factory, capsys):
    """report, analyze and export on a full disk: a clear error, the run file
    byte-identical, no half-written file; with space freed the same commands work."""
    run = tiny_disk / one_position.name
    shutil.copy(one_position, run)
    folder = tmp_path_factory.mktemp("calibratable")
    assert main(["run", str(PROCEDURES / "multiposition.yaml"), "--out", str(folder), "-q", "--seed", "2"]) == 0
    (source,) = folder.glob("*.h5")
    calibratable = tiny_disk / source.name
    shutil.copy(source, calibratable)
    before = {p: file_sha256(p) for p in (run, calibratable)}
    filler = _fill(tiny_disk)
    commands = (["report", str(run), "--limits", str(LIMITS / "tactical-mems.yaml")],
                ["analyze", str(calibratable)], ["export", str(run), str(tiny_disk / "out.csv")])
    capsys.readouterr()
    for argv in commands:
        code = main(argv)
        err = capsys.readouterr().err
        assert code in (1, 2) and "no space left" in err and "Traceback" not in err, (argv, err)
    assert {p: file_sha256(p) for p in before} == before
    assert not (tiny_disk / "out.csv").exists() and not [p for p in tiny_disk.rglob(".*") if p.is_file()]
    filler.unlink()
    assert main(commands[0]) == 1 and len(list((run.with_suffix("") / "records").glob("*.json"))) == 1
    assert main(commands[1]) == 0 and main(commands[2]) == 0 and (tiny_disk / "out.csv").exists()
    assert {p: file_sha256(p) for p in before} == before  # analyses and records live beside it, never in it


@pytest.mark.slow
def test_a_live_run_is_shown_but_not_reported(tmp_path):
    import sys
    import time

    proc = tmp_path / "long.yaml"
    proc.write_text("procedure: long\nsteps:\n  - position: {attitude: {up: +z}, record: 2 h}\n")
    out = tmp_path / "runs"
    p = subprocess.Popen([sys.executable, "-m", "bench", "run", str(proc), "--out", str(out), "-q"], cwd=ROOT,
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not list(out.glob("*.h5")):
            time.sleep(0.05)
        (path,) = out.glob("*.h5")
        bench = [sys.executable, "-m", "bench"]
        show = subprocess.run(bench + ["show", str(path)], capture_output=True, text=True, cwd=ROOT, timeout=60)
        report = subprocess.run(bench + ["report", str(path)], capture_output=True, text=True, cwd=ROOT, timeout=60)
        assert show.returncode == 0 and "running (being written now)" in show.stdout, show.stderr
        assert report.returncode == 2 and "still being written by another process" in report.stderr
        assert "Traceback" not in show.stderr + report.stderr and not path.with_suffix("").exists()
    finally:
        p.terminate()
        p.wait(timeout=60)


def test_a_bug_is_reported_plainly_and_the_traceback_only_with_debug(monkeypatch, capsys):
    import bench.cli as cli

    def broken(args):
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(cli, "cmd_runs", broken)  # the parser is built per call, so it takes this one
    assert main(["runs"]) == 3
    err = capsys.readouterr().err
    assert "internal error: ZeroDivisionError: a bug" in err and "--debug" in err and "Traceback" not in err
    assert main(["--debug", "runs"]) == 3 and "Traceback" in capsys.readouterr().err



def test_the_certificate_names_equipment_due_dates_and_ambient(tmp_path, station_text):
    station = tmp_path / "lab.yaml"
    station.write_text(station_text + "equipment:\n"
                       "  - {role: rate table, model: 3-axis simulator, serial: T-17, calibration_due: 2999-03-31}\n"
                       "  - {role: thermometer, serial: L-4, calibration_due: 2001-06-30}\n"
                       "ambient: {temperature: 23 degC, humidity: 45 %}\n")
    proc = tmp_path / "p.yaml"
    proc.write_text("procedure: p\nsteps:\n  - position: {attitude: {up: +z}, record: 1 s}\n")
    assert main(["run", str(proc), "--station", str(station), "--out", str(tmp_path / "runs"), "-q", "--operator", "Ada"]) == 0
    (run,) = (tmp_path / "runs").glob("*.h5")
    main(["report", str(run)])
    html = (run.with_suffix("") / "report.html").read_text()
    assert "calibration due 2999-03-31</td>" in html.replace("\n", "")
    assert "calibration due 2001-06-30 <span class=\"warn\">OVERDUE" in html
    assert "temperature 23 degC, humidity 45 %" in html and "mean internal temperature" in html
    assert "approved by" in html and "Ada" in html
    bad = tmp_path / "bad.yaml"
    bad.write_text(station_text + "equipment:\n  - {role: rate table, calibration_due: next week}\n")
    with pytest.raises(ConfigError, match="expected a date YYYY-MM-DD"):
        from bench.station import load_station

        load_station(bad)


def test_a_record_whose_current_copy_fails_is_taken_back(one_position, tmp_path, capsys):
    run = tmp_path / one_position.name
    shutil.copy(one_position, run)
    (run.with_suffix("") / "report.json").mkdir(parents=True)  # the current record's place is taken
    assert main(["report", str(run), "--limits", str(LIMITS / "tactical-mems.yaml")]) == 1
    assert "FAILED: the acceptance record could not be stored" in capsys.readouterr().err
    assert not list((run.with_suffix("") / "records").glob("*.json"))  # no record that the message says is not valid


def test_a_version_1_record_is_kept_when_a_new_one_is_made(one_position, tmp_path, capsys):
    run = tmp_path / one_position.name
    shutil.copy(one_position, run)
    old = {"format": "bench-acceptance", "version": 1, "outcome": "pass", "evaluated_utc": "2026-01-02T03:04:05.000Z",
           "limits_name": "tactical-mems", "duts": []}
    (run.with_suffix("")).mkdir()
    (run.with_suffix("") / "report.json").write_text(json.dumps(old))
    main(["report", str(run), "--limits", str(LIMITS / "tactical-mems.yaml")])
    records = sorted((run.with_suffix("") / "records").glob("*.json"))
    assert len(records) == 2 and json.loads(records[0].read_text()) == old  # kept, and listed first (it is older)
    main(["show", str(run)])
    out = capsys.readouterr().out
    assert "simple (version 1, unsealed)" in out and "2 acceptance record(s)" in out


def test_a_later_analysis_of_another_kind_does_not_break_a_record(one_position, tmp_path, capsys):
    from bench.runstore import write_analysis

    run, _, record = _reported_copy(one_position, tmp_path)
    write_analysis(run, "noise", "imu1", {"noise_json": json.dumps({"channels": {}})}, {})  # e.g. bench noise afterwards
    assert main(["verify", str(record)]) == 0


def test_unfitted_noise_terms_and_estimates_without_uncertainty_are_not_judged():
    from reports.acceptance import _row
    from reports.limits import Limits
    from reports.measurements import values_of_noise as _noise_values

    def entry(status, value=None, sigma=None, upper=None, partner=None):
        return {"status": status, "value": value, "sigma": sigma, "upper_95": upper, "partner": partner}

    values = _noise_values({"version": 2, "channels": {"gyro_x": {"terms_si": {
        "noise_density": entry("estimated", 1e-4, 1e-6), "random_walk": entry("estimated", 7e-5, 7e-7),
        "bias_instability": entry("not separable", upper=3e-6, partner="gauss_markov"),
        "gm_sigma": entry("not found"), "gm_tau": entry("not found")}}}})
    assert values["gyro.gauss_markov_sigma.x"][0] is None and "found no such term" in values["gyro.gauss_markov_sigma.x"][2]
    assert values["gyro.gauss_markov_tau.x"][0] is None
    assert values["gyro.noise_density.x"][:2] == (1e-4, 1e-6)
    assert values["gyro.bias_instability.x"][0] is None and "cannot tell" in values["gyro.bias_instability.x"][2]
    old = _noise_values({"channels": {"gyro_x": {"terms_si": {"gm_sigma": 1e-4}}}})  # version 1: terms as plain numbers
    assert old["gyro.gauss_markov_sigma.x"][0] is None and "older version" in old["gyro.gauss_markov_sigma.x"][2]
    guarded = Limits("t", "", "", "", (), GUARDED)
    lim = Limit("gyro.bias.x", "LE", None, 1.0, None, None, 0.0, False, "", 1.0, "here")
    row = _row(lim, (0.5, None, ""), guarded, None, {"calibration"}, {"calibration"})
    assert row.outcome == "not measured" and row.counts and "guarded rule cannot decide" in row.note
    simple = Limits("t", "", "", "", (), DecisionRule("simple"))
    assert _row(lim, (0.5, None, ""), simple, None, {"calibration"}, {"calibration"}).outcome == "pass"  # simple: compared


def test_who_stopped_a_run_is_stored_and_decides_aborted_or_incomplete(tmp_path):
    import io

    from bench.operator import TerminalOperator
    from bench.plan import compile_plan
    from bench.procedure import load_procedure
    from bench.runner import run_plan
    from bench import __version__
    from bench.runstore import read_run_info, read_run_results
    from bench.station import load_station
    from reports.acceptance import evaluate, stop_outcome

    proc = tmp_path / "p.yaml"
    proc.write_text("procedure: p\nsteps:\n  - prompt: {message: Mount the DUT}\n  - position: {attitude: {up: +z}, record: 1 s}\n")
    outcome = run_plan(compile_plan(load_procedure(proc), load_station()), tmp_path, TerminalOperator(io.StringIO("q\n")), seed=1)
    assert read_run_info(outcome.path).attrs["stopped_by"] == "operator"
    assert evaluate(read_run_results(outcome.path), load_limits(LIMITS / "tactical-mems.yaml"), __version__).outcome == "aborted"
    # the stored word wins over the reason's wording; old files without it are judged by the wording
    assert stop_outcome("aborted", "interrupted by the operator (Ctrl-C)", "fault") == "incomplete"
    assert stop_outcome("aborted", "DeviceError: table axis outer reports FAULT", "operator") == "aborted"
    assert stop_outcome("aborted", "stopped by signal SIGTERM") == "aborted"
    assert stop_outcome("aborted", "DeviceError: IMU imu1 has sent no sample") == "incomplete"
    assert stop_outcome("running", "", None) == "incomplete" and stop_outcome("complete", "") is None


def test_a_static_calibration_prints_no_number_for_what_it_did_not_estimate(tmp_path, capsys):
    assert main(["run", str(PROCEDURES / "multiposition.yaml"), "--out", str(tmp_path), "-q", "--seed", "4"]) == 0
    out = capsys.readouterr().out
    assert "nan" not in out.lower() and re.search(r"gyro x scale factor +not estimated", out), out
    assert "g-sensitivity xy" not in out  # not in the diagonal model: neither a value nor a sigma
    (run,) = tmp_path.glob("*.h5")
    doc = json.loads((run.with_suffix("") / "SIM-0001" / "calibration.json").read_text())
    g = doc["gyroscope"]["g_sensitivity_sigma"]
    assert all((g[i][j] is None) == (i != j) for i in range(3) for j in range(3))
    assert doc["gyroscope"]["matrix_sigma"] is None or all(x is None for row in doc["gyroscope"]["matrix_sigma"] for x in row)


def test_a_run_killed_after_its_last_step_is_finished_by_resume(tmp_path, capsys):
    proc = tmp_path / "p.yaml"
    proc.write_text("procedure: p\nsteps:\n  - position: {attitude: {up: +z}, record: 1 s}\n  - position: {attitude: {up: +x}, record: 1 s}\n")
    assert main(["run", str(proc), "--out", str(tmp_path / "runs"), "-q", "--seed", "9"]) == 0
    (run,) = (tmp_path / "runs").glob("*.h5")
    with h5py.File(run, "a") as f:  # what a SIGKILL between the last step's end and the run's end leaves
        f.attrs.update(status="running", ended_utc="")
    capsys.readouterr()
    assert main(["run", "--resume", str(run), "-q"]) == 0
    assert "finishing run" in capsys.readouterr().err
    from bench.runstore import check_run, read_run_info

    info = read_run_info(run)
    assert info.status == "complete" and info.attrs["steps_completed"] == 2 and info.attrs["table_stopped"]
    assert all(c.intact for c in check_run(run))
