"""The progress a long command shows: one live tqdm line on a terminal (stderr),
plain log lines without one, nothing with -q (bench/progress.py)."""

from __future__ import annotations

import fcntl
import io
import logging
import os
import pty
import re
import struct
import subprocess
import sys
import termios
import time

import numpy as np
import pytest
from scipy.signal import lfilter

import bench.progress as progress_module
from bench.cli import main
from bench.events import RunFinished, RunStarted, StepStarted, TableBlock
from bench.operator import AutoOperator
from bench.plan import compile_plan
from bench.procedure import load_procedure
from bench.progress import Phases, Progress, is_terminal
from bench.runner import run_plan
from drivers.table.protocol import TableStates
from tests.conftest import ROOT

STEPS = """
procedure: three
defaults:
  position: {settle: {time: 0.1 s}, record: 1 s}
steps:
  - position: {name: x up, attitude: {up: +x}}
  - position: {name: y up, attitude: {up: +y}}
  - position: {name: z up, attitude: {up: +z}}
"""
CALIBRATION = ("procedure: calib\nsteps:\n  - include: {file: %s, defaults: "
               "{position: {record: 1 s}, rate: {record: 1 s}}}\n" % (ROOT / "procedures" / "quick-calibration.yaml"))


class Terminal(io.StringIO):
    """A stream that says it is a terminal."""

    def isatty(self) -> bool:
        return True


@pytest.fixture
def plan(write, station):
    return compile_plan(load_procedure(write("three.yaml", STEPS)), station)


@pytest.fixture
def every_draw(monkeypatch):
    """Draw on every update (no 0.1 s pacing), so that what a line shows can be checked at once."""
    monkeypatch.setattr(progress_module, "MININTERVAL", 0.0)


def _table(t0: float, t1: float) -> TableBlock:
    t = np.linspace(t0, t1, 5)
    return TableBlock(TableStates(t, np.zeros((5, 3)), np.zeros((5, 3)), np.zeros((5, 3), np.uint16)))


def _events(plan, upto: int | None = None, stored: int = 0, status: str = "complete"):
    """The events of a run of ``plan``: each step started and its table drained
    over its estimated duration; the first ``stored`` steps re-simulated."""
    yield RunStarted(0.0, 0)
    for step in plan.steps[:upto]:
        t0 = step.estimated_start
        yield StepStarted(step, t0, {}, stored=step.index < stored)
        yield _table(t0, t0 + 0.5 * step.estimated_duration)
        yield _table(t0 + 0.5 * step.estimated_duration, t0 + step.estimated_duration)
    if status:
        yield RunFinished(status, "" if status == "complete" else "Ctrl-C", True, "operator")


def _last_line(text: str) -> str:
    return text.rstrip("\n").split("\r")[-1]


# -- a run: bench run, bench run --resume, bench replay ------------------------------------------

def test_a_run_on_a_terminal_shows_one_line_with_the_step_percent_and_eta(plan, every_draw):
    stream = Terminal()
    progress = Progress(len(plan.steps), plan.estimated_duration, stream=stream)
    events = list(_events(plan, upto=2, status=""))
    for e in events[:-1]:
        progress(e)
    time.sleep(0.02)  # wall time passes: the ETA is a time, not "?"
    progress(events[-1])  # step 1 has run its estimate: two thirds of the estimated run time
    text = stream.getvalue()
    assert "\n" not in text  # one line, redrawn in place
    line = _last_line(text)
    assert "step 1 (the 2nd of 3) y up" in line
    done = plan.steps[1].estimated_start + plan.steps[1].estimated_duration
    assert f"{100 * done / plan.estimated_duration:3.0f}%|" in line
    assert re.search(r"run \d\d:\d\d/\d\d:\d\d  elapsed \d\d:\d\d  ETA \d\d:\d\d ", line), line
    assert "step 0 (the 1st of 3) x up" in text  # drawn while step 0 ran


def test_the_line_ends_with_a_newline_when_the_run_ends(plan, every_draw):
    stream = Terminal()
    progress = Progress(len(plan.steps), plan.estimated_duration, stream=stream)
    for e in _events(plan, status=""):
        progress(e)
    assert not stream.getvalue().endswith("\n")
    progress(RunFinished("complete", "", True, ""))
    text = stream.getvalue()
    assert text.endswith("\n") and text.count("\n") == 1
    assert "100%|" in _last_line(text) and "step 2 (the 3rd of 3) z up" in _last_line(text)
    progress.close()  # the CLI closes it again on its way out: nothing more is written
    assert stream.getvalue() == text


def test_an_aborted_run_keeps_where_it_stopped_and_ends_the_line(plan, every_draw):
    stream = Terminal()
    progress = Progress(len(plan.steps), plan.estimated_duration, stream=stream)
    for e in _events(plan, upto=1, status="aborted"):
        progress(e)
    text = stream.getvalue()
    assert text.endswith("\n") and "step 0 (the 1st of 3) x up" in _last_line(text) and "100%" not in text


def test_re_simulated_stored_steps_are_labelled_as_such(plan, every_draw):
    stream = Terminal()
    progress = Progress(len(plan.steps), plan.estimated_duration, stream=stream)
    for e in _events(plan, stored=2):
        progress(e)
    text = stream.getvalue()
    assert "re-simulating step 0 (the 1st of 3) x up (stored)" in text
    assert "re-simulating step 1 (the 2nd of 3) y up (stored)" in text
    assert "step 2 (the 3rd of 3) z up" in text and "re-simulating step 2" not in text


def test_the_line_is_redrawn_at_most_about_ten_times_a_second(plan):
    stream = Terminal()
    progress = Progress(len(plan.steps), plan.estimated_duration, stream=stream)
    step = plan.steps[0]
    progress(StepStarted(step, 0.0, {}))
    start = time.monotonic()
    for k in range(20_000):  # a fast simulation drains the table thousands of times a second
        progress(_table(0.0, step.estimated_duration * k / 20_000))
    elapsed = time.monotonic() - start
    progress(RunFinished("aborted", "", True, ""))
    draws = stream.getvalue().count("\r")
    assert draws <= 3 + 10 * elapsed * 1.5, (draws, elapsed)


def test_without_a_terminal_a_run_logs_one_line_per_step_and_draws_nothing(plan, caplog):
    stream = io.StringIO()
    progress = Progress(len(plan.steps), plan.estimated_duration, stream=stream)
    with caplog.at_level(logging.INFO, logger="bench"):
        for e in _events(plan, stored=1):
            progress(e)
    assert stream.getvalue() == ""
    assert [r.getMessage() for r in caplog.records] == [
        "re-simulating step 0 (the 1st of 3) x up (stored)", "step 1 (the 2nd of 3) y up", "step 2 (the 3rd of 3) z up"]
    assert not any("\r" in r.getMessage() for r in caplog.records)


@pytest.mark.parametrize("tty", [True, False])
def test_quiet_shows_nothing(plan, caplog, tty):
    stream = Terminal() if tty else io.StringIO()
    with caplog.at_level(logging.DEBUG):
        progress = Progress(len(plan.steps), plan.estimated_duration, stream=stream, enabled=False)
        for e in _events(plan):
            progress(e)
        with Phases(stream=stream, enabled=False) as phases:
            phases.count(3, "steps")
            phases.phase("reading")
            phases.advance()
    assert stream.getvalue() == "" and caplog.records == []


def test_a_dumb_terminal_is_no_terminal(monkeypatch):
    monkeypatch.setenv("TERM", "xterm")
    assert is_terminal(Terminal()) and not is_terminal(io.StringIO())
    monkeypatch.setenv("TERM", "dumb")
    assert not is_terminal(Terminal())


def test_a_log_message_during_the_run_is_printed_above_the_line(plan, every_draw, monkeypatch):
    stream = Terminal()
    monkeypatch.setattr(sys, "stderr", stream)
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(levelname)s %(message)s"))
    root = logging.getLogger()
    root.addHandler(handler)
    try:
        progress = Progress(len(plan.steps), plan.estimated_duration)
        events = list(_events(plan, upto=1, status=""))
        for e in events:
            progress(e)
        logging.getLogger("bench").warning("imu1: 3 datagrams lost")
        progress(RunFinished("complete", "", True, ""))
    finally:
        root.removeHandler(handler)
    lines = stream.getvalue().split("\n")
    assert any(line.split("\r")[-1] == "WARNING imu1: 3 datagrams lost" for line in lines), lines
    assert "step 0 (the 1st of 3) x up" in lines[-2] and lines[-1] == ""  # drawn again below it, then ended


def test_bench_run_ends_the_line_when_the_run_raises(tmp_path, write, monkeypatch):
    """A bug or an exception out of the run: the line is ended before the error is printed."""
    import bench.runner

    def failing_run_plan(plan, *args, subscribers=(), **kw):
        for sink in subscribers:
            sink(StepStarted(plan.steps[0], 0.0, {}))
            sink(_table(0.0, 0.5))
        raise RuntimeError("the table driver fell over")

    monkeypatch.setattr(bench.runner, "run_plan", failing_run_plan)
    stream = Terminal()
    monkeypatch.setattr(sys, "stderr", stream)
    assert main(["run", str(write("three.yaml", STEPS)), "--out", str(tmp_path / "runs")]) == 3
    text = stream.getvalue()
    assert "step 0 (the 1st of 3) x up" in text
    assert "\nbench: internal error: RuntimeError: the table driver fell over" in text


def test_bench_noise_ends_the_line_on_ctrl_c(tmp_path, monkeypatch):
    import bench.noise

    def interrupted(path, out_dir, calibrations, progress):
        progress.count(6, "channels")
        progress.phase("imu1 gyro x: Allan deviation")
        raise KeyboardInterrupt

    monkeypatch.setattr(bench.noise, "analyze_noise", interrupted)
    stream = Terminal()
    monkeypatch.setattr(sys, "stderr", stream)
    assert main(["noise", str(tmp_path / "run.h5")]) == 130
    text = stream.getvalue()
    assert "imu1 gyro x: Allan deviation" in text and "\nbench: interrupted\n" in text


# -- an analysis: bench analyze, bench noise, bench export ---------------------------------------

def test_phases_on_a_terminal_show_the_phase_the_count_and_an_eta(every_draw):
    stream = Terminal()
    with Phases(stream=stream) as phases:
        phases.phase("checking the run file")
        phases.count(6, "channels")
        for c in "xyz":
            phases.phase(f"imu1 gyro {c}: Allan deviation")
            time.sleep(0.02)
            phases.advance()
        time.sleep(0.3)  # the thread draws the last change
        line = _last_line(stream.getvalue())
        assert "\n" not in stream.getvalue()
        assert re.search(r" 50%\|.*\| 3/6 channels  elapsed \d\d:\d\d  ETA \d\d:\d\d  imu1 gyro z: Allan deviation", line), line
    assert stream.getvalue().endswith("\n") and stream.getvalue().count("\n") == 1


def test_a_phase_stays_live_through_a_long_computation():
    """No call for a while (an Allan deviation of a long record): the thread still
    shows the newest phase, and the elapsed time goes on."""
    stream = Terminal()
    with Phases(stream=stream) as phases:
        phases.phase("imu1 gyro x: Allan deviation")
        time.sleep(1.6)  # the computation, in numpy
        shown = stream.getvalue()
    assert "elapsed 00:00  imu1 gyro x: Allan deviation" in shown  # drawn at once
    assert re.search(r"elapsed 00:0[1-9]  imu1 gyro x: Allan deviation", shown), shown  # and again a second later


def test_phases_without_a_terminal_log_one_line_per_phase(caplog):
    stream = io.StringIO()
    with caplog.at_level(logging.INFO, logger="bench"), Phases(stream=stream) as phases:
        phases.phase("checking the run file")
        phases.count(2, "channels")
        for c in "xy":
            phases.show(f"imu1 gyro {c}: reading")  # a terminal's detail: no log line
            phases.phase(f"imu1 gyro {c}: Allan deviation")
            phases.phase(f"imu1 gyro {c}: Kalman filter")
            phases.advance()
        phases.phase("writing SIM-0001/noise.json")
    assert stream.getvalue() == ""
    assert [r.getMessage() for r in caplog.records] == [
        "checking the run file", "imu1 gyro x: Allan deviation", "imu1 gyro x: Kalman filter",
        "imu1 gyro y: Allan deviation (1/2 channels done)", "imu1 gyro y: Kalman filter",
        "writing SIM-0001/noise.json (2/2 channels done)"]


class Recorder(Phases):
    """Phases that remember what they were told."""

    def __init__(self):
        super().__init__(enabled=False)
        self.calls: list[tuple[str, object]] = []

    def phase(self, label):
        self.calls.append(("phase", label))

    def show(self, label):
        self.calls.append(("show", label))

    def count(self, total, unit):
        self.calls.append(("count", (total, unit)))

    def advance(self, n=1):
        self.calls.append(("advance", n))


def test_the_noise_analysis_reports_each_channel_s_phases():
    from bench.noise import CHANNELS, analyse_channels

    rng = np.random.default_rng(1)
    n, rate = 6000, 100.0
    phi = np.exp(-1 / rate)  # a 1 s Gauss-Markov bias on gyro x, to be tracked by the filter
    data = rng.normal(size=(n, 6)) * 1e-3
    data[:, 0] += lfilter([1], [1, -phi], rng.normal(size=n)) * 5e-3 * np.sqrt(1 - phi**2)
    recorder = Recorder()
    result = analyse_channels("imu1", "0: static", rate, n, lambda c: data[:, c].copy(), lambda c, y: y - y.mean(),
                              progress=recorder)
    phases = [label for kind, label in recorder.calls if kind == "phase"]
    for name in CHANNELS:
        what = f"imu1 {name.replace('_', ' ')}"
        assert f"{what}: Allan deviation" in phases and f"{what}: fitting the noise terms" in phases
    tracked = [f"imu1 {name.replace('_', ' ')}: Kalman filter" for c, name in enumerate(CHANNELS) if result.terms[c].has_gauss_markov]
    assert "imu1 gyro x: Kalman filter" in tracked and [p for p in phases if "Kalman" in p] == tracked
    assert [c for c in recorder.calls if c[0] == "advance"] == [("advance", 1)] * 6


def test_the_export_counts_the_samples_it_writes_and_writes_the_same_csv(monkeypatch):
    import bench.recording as recording

    rng = np.random.default_rng(2)
    n = 2500
    columns = (np.arange(n) / 100.0, rng.normal(size=(n, 3)), rng.normal(size=(n, 3)), rng.normal(size=(n, 3)),
               rng.normal(size=(n, 3)))
    whole = io.StringIO()
    recording.write_recording(whole, *columns)
    monkeypatch.setattr(recording, "WRITE_BLOCK", 1000)
    recorder, blocks = Recorder(), io.StringIO()
    recording.write_recording(blocks, *columns, progress=recorder)
    assert blocks.getvalue() == whole.getvalue() and whole.getvalue().count("\n") == n + 1
    assert recorder.calls[0] == ("count", (n, "samples"))
    assert [c for c in recorder.calls if c[0] == "advance"] == [("advance", 1000), ("advance", 1000), ("advance", 500)]


# -- end to end: the command on a pseudo-terminal, and in a pipe --------------------------------

@pytest.fixture(scope="module")
def calibration_run(tmp_path_factory, station):
    folder = tmp_path_factory.mktemp("progress")
    (folder / "calib.yaml").write_text(CALIBRATION)
    plan = compile_plan(load_procedure(folder / "calib.yaml"), station)
    return run_plan(plan, folder / "runs", AutoOperator(), seed=7).path


def _bench(args, tty: bool, tmp_path):
    """``bench ARGS`` with stderr on a pseudo-terminal 120 columns wide (or a
    pipe); returns (code, stdout, stderr)."""
    env = {**os.environ, "TERM": "xterm", "OPENBLAS_NUM_THREADS": "1"}
    out = open(tmp_path / "stdout", "w+")
    if not tty:
        r = subprocess.run([sys.executable, "-m", "bench", *args], stdout=out, stderr=subprocess.PIPE, text=True,
                           cwd=ROOT, env=env, timeout=120)
        out.seek(0)
        return r.returncode, out.read(), r.stderr
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 120, 0, 0))
    p = subprocess.Popen([sys.executable, "-m", "bench", *args], stdout=out, stderr=slave, cwd=ROOT, env=env)
    os.close(slave)
    received = []
    while True:
        try:
            chunk = os.read(master, 65536)
        except OSError:  # EIO: the child's end is closed
            break
        if not chunk:
            break
        received.append(chunk)
    os.close(master)
    p.wait(timeout=120)
    out.seek(0)
    return p.returncode, out.read(), b"".join(received).decode()


def test_bench_analyze_on_a_terminal_shows_a_live_line(calibration_run, tmp_path):
    code, stdout, stderr = _bench(["analyze", str(calibration_run), "--out", str(tmp_path / "a")], True, tmp_path)
    assert code == 0, stderr
    assert "calibration of imu1 (DUT SIM-0001)" in stdout and "\r" not in stdout
    assert "\r" in stderr and "INFO" not in stderr
    assert stderr.endswith("\r\n") and stderr.count("\n") == 1  # one line, ended (the terminal shows \n as \r\n)
    last = _last_line(stderr.replace("\r\n", "\n"))
    assert re.search(r"100%\|.*\| 17/17 steps  elapsed \d\d:\d\d  ETA \d\d:\d\d  writing SIM-0001/calibration\.json", last), last
    assert len(last) <= 120


def test_bench_analyze_in_a_pipe_logs_its_phases(calibration_run, tmp_path):
    code, stdout, stderr = _bench(["analyze", str(calibration_run), "--out", str(tmp_path / "a")], False, tmp_path)
    assert code == 0, stderr
    assert "calibration of imu1 (DUT SIM-0001)" in stdout
    assert "\r" not in stderr
    assert stderr.splitlines() == ["INFO checking the run file", "INFO reading 17 steps: means and reference inputs",
                                   "INFO fitting the calibration of imu1 to 15 steps (17/17 steps done)",
                                   "INFO writing SIM-0001/calibration.json and calibration.h"]
    code, quiet_out, quiet_err = _bench(["analyze", str(calibration_run), "--out", str(tmp_path / "b"), "-q"], False,
                                        tmp_path)
    assert code == 0 and quiet_err == "" and quiet_out == stdout.replace(str(tmp_path / "a"), str(tmp_path / "b"))


def test_bench_run_on_a_terminal_shows_the_run_line(write, tmp_path):
    proc = write("three.yaml", STEPS)
    code, stdout, stderr = _bench(["run", str(proc), "--out", str(tmp_path / "runs"), "--seed", "1"], True, tmp_path)
    assert code == 0, stderr
    assert "complete, 3/3 steps" in stdout and "\r" not in stdout
    assert stderr.endswith("\r\n") and stderr.count("\n") == 1 and "INFO" not in stderr
    last = _last_line(stderr.replace("\r\n", "\n"))
    assert re.search(r"100%\|.*\| run 00:\d\d/00:\d\d  elapsed \d\d:\d\d  ETA \d\d:\d\d  step 2 \(the 3rd of 3\) z up", last), last
