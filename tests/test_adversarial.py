"""The adversarial catalogue: hostile inputs and environments, each through the
command line as a user or an attacker would meet them, each classified.

- *clear error*: exit 2 (or 1), stderr names the file and the line or field
  and what was expected (the case's fragments), and nothing was written,
  moved or changed (the case's folder is byte-identical afterwards);
- *handled as documented*: the exit code, what is printed and what is on
  disk are those docs/ describe.

Every case also checks that no traceback (nor an "internal error") reaches
the user and that the command ends within its timeout. A case that shows a
bug is kept as a strict xfail naming what is wrong, so it turns red the
moment the bug is fixed. docs/adversarial.md gives the totals.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import os
import re
import shutil
import socket
import struct
import subprocess
import sys
import threading
import time
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import pytest

from bench.cli import main
from tests.conftest import ONE_AXIS, ROOT, with_axes

STATION = (ROOT / "bench" / "stations" / "simulated.yaml").read_text()
VIRTUAL = (ROOT / "stations" / "virtual-bench.yaml").read_text()
ERROR, HANDLED = "clear error", "handled as documented"
CATEGORIES = ("procedure", "station", "limits", "csv", "run-file", "names", "environment", "modbus", "stim300")

STEP = "  - position: {name: a, angles: {outer: 0 deg, middle: 0 deg, inner: 0 deg}, settle: {time: 0.1 s}, record: 0.2 s}\n"
TINY = "procedure: p\nsteps:\n" + STEP
CALIBRATION = ("procedure: calib\nanalyses: [calibration]\nsteps:\n  - include: {file: %s, defaults: "
               "{position: {record: 4 s}, rate: {record: 4 s}}}\n" % (ROOT / "procedures" / "quick-calibration.yaml"))


def proc(steps: str, top: str = "") -> str:
    """A procedure named p with ``top`` lines and ``steps`` (YAML list items, two-space indent)."""
    return f"procedure: p\n{top}steps:\n{steps}"


def sweep(values: str, variable: str = "a") -> str:
    """A procedure sweeping the outer axis over ``values`` (line 5)."""
    return proc(f"  - sweep:\n      variable: {variable}\n      values: {values}\n      steps:\n"
                "        - position: {angles: {outer: $a}}\n")


# -- the harness ----------------------------------------------------------------------------------

@dataclass
class Ctx:
    """What a case's setup works with: its folder ``t``, values for the argv
    (``{t}``, ``{run}``, ``{port}`` ...), and clean-ups run after the case."""

    t: Path
    fixtures: dict
    vars: dict = field(default_factory=dict)
    cleanups: list = field(default_factory=list)

    def copy_run(self, which: str = "tiny", name: str = "run.h5") -> Path:
        path = self.t / name
        shutil.copyfile(self.fixtures[which], path)
        self.vars.setdefault("run", str(path))
        return path


@dataclass(frozen=True)
class Case:
    id: str
    category: str
    argv: tuple[str, ...]
    kind: str  # ERROR or HANDLED
    files: dict = field(default_factory=dict)  # name -> text or bytes
    setup: Callable[[Ctx], None] | None = None
    fragments: tuple[str, ...] = ()  # ERROR: in stderr; HANDLED: in stdout + stderr
    code: int = 2
    check: Callable[[Ctx, str], None] | None = None  # HANDLED: what is on disk (and printed)
    absent: tuple[str, ...] = ()  # never printed
    stream: str = "err"  # ERROR: where the fragments are: "err", or "out" (bench plan lists violations there)
    subprocess: bool = False
    timeout: float = 30.0
    xfail: str | None = None


def error(id, category, argv, *fragments, files=None, setup=None, code=2, **kw) -> Case:
    return Case(id, category, tuple(argv), ERROR, files or {}, setup, fragments, code, **kw)


def handled(id, category, argv, *fragments, files=None, setup=None, code=0, check=None, **kw) -> Case:
    return Case(id, category, tuple(argv), HANDLED, files or {}, setup, fragments, code, check, **kw)


def snapshot(folder: Path) -> dict[str, str]:
    """Every file's SHA-256 and every folder under ``folder``."""
    result = {}
    for p in sorted(folder.rglob("*")):
        if p.is_symlink():
            result[str(p.relative_to(folder))] = "link -> " + os.readlink(p)
        elif p.is_file():
            result[str(p.relative_to(folder))] = hashlib.sha256(p.read_bytes()).hexdigest()
        elif p.is_dir():
            result[str(p.relative_to(folder))] = "folder"
    return result


def _in_process(argv: list[str], timeout: float, capsys) -> tuple[int, str, str]:
    """``bench.cli.main(argv)`` in a thread (a hang fails the case instead of the session); Python
    warnings the command raises are added to its stderr, where a user would see them."""
    box: dict = {}

    def target():
        try:
            box["code"] = main(argv)
        except SystemExit as exc:  # argparse's usage errors
            box["code"] = exc.code
        except BaseException as exc:  # noqa: BLE001 - anything escaping main is a finding
            box["escaped"] = exc

    with warnings.catch_warnings(record=True) as raised:
        warnings.simplefilter("always")
        worker = threading.Thread(target=target, daemon=True)
        worker.start()
        worker.join(timeout)
    out, err = capsys.readouterr()
    err += "".join(warnings.formatwarning(w.message, w.category, w.filename, w.lineno) for w in raised)
    assert not worker.is_alive(), f"hang: bench {' '.join(argv)} still running after {timeout} s\n{out}\n{err}"
    assert "escaped" not in box, f"{box.get('escaped')!r} escaped bench.cli.main\n{err}"
    return box["code"], out, err


def _in_subprocess(argv: list[str], timeout: float, cwd: Path) -> tuple[int, str, str]:
    try:
        p = subprocess.run([sys.executable, "-m", "bench", *argv], cwd=cwd, capture_output=True, text=True, timeout=timeout,
                           stdin=subprocess.DEVNULL, env={**os.environ, "PYTHONPATH": str(ROOT)})
    except subprocess.TimeoutExpired as exc:
        raise AssertionError(f"hang: bench {' '.join(argv)} still running after {timeout} s") from exc
    return p.returncode, p.stdout, p.stderr


def run_case(case: Case, t: Path, fixtures: dict, capsys, monkeypatch) -> None:
    monkeypatch.chdir(t)
    # logging.basicConfig in main binds the stream it first sees: let it bind this case's stderr
    monkeypatch.setattr(logging.root, "handlers", [])
    ctx = Ctx(t, fixtures, {"t": str(t)})
    for name, content in case.files.items():
        path = t / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(content if isinstance(content, bytes) else content.encode())
    try:
        if case.setup:
            case.setup(ctx)
        argv = [a.format(**ctx.vars) for a in case.argv]
        before = snapshot(t)
        if case.subprocess:
            code, out, err = _in_subprocess(argv, case.timeout, t)
        else:
            code, out, err = _in_process(argv, case.timeout, capsys)
        shown = out + err
        assert "Traceback" not in shown, shown
        assert "internal error" not in err, err
        assert code == case.code, f"exit {code}, expected {case.code}\n{out}\n{err}"
        for fragment in case.fragments:
            where = shown if case.kind == HANDLED else (err if case.stream == "err" else out)
            assert fragment.format(**ctx.vars) in where, f"{fragment!r} not in\n{shown}"
        for fragment in case.absent:
            assert fragment.format(**ctx.vars) not in shown, f"{fragment!r} printed\n{shown}"
        if case.kind == ERROR:
            after = snapshot(t)
            assert after == before, "a clear error changed files: " + ", ".join(
                sorted(k for k in set(after) | set(before) if after.get(k) != before.get(k)))
        if case.check:
            case.check(ctx, shown)
    finally:
        for cleanup in reversed(ctx.cleanups):
            cleanup()


CASES: list[Case] = []


def add(*cases: Case) -> None:
    CASES.extend(cases)


# -- procedures -----------------------------------------------------------------------------------

def plan(name: str = "p.yaml") -> list[str]:
    return ["plan", "{t}/" + name]


def run(name: str = "p.yaml", *more: str) -> list[str]:
    return ["run", "{t}/" + name, "--out", "{t}/runs", "-q", *more]


def bad_procedure(id, text, *fragments, argv=None, files=None, **kw) -> Case:
    return error(id, "procedure", argv or run(), "p.yaml", *fragments, files={"p.yaml": text, **(files or {})}, **kw)


ALIAS_BOMB = ("a0: &a0 [x, x, x, x, x, x, x, x, x, x]\n"  # each level ten times the last: 10^9 values
              + "".join(f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 10)}]\n" for i in range(1, 9)) + TINY)

add(
    bad_procedure("nul byte", b"procedure: p\x00\nsteps:\n" + STEP.encode(), "p.yaml:1", "U+0000", "NUL"),
    bad_procedure("escape sequence in a name", TINY.replace("name: a", 'name: "\x1b[2J"'), "p.yaml:3", "U+001B"),
    bad_procedure("invalid utf-8", b"procedure: p\xff\xfe\nsteps:\n" + STEP.encode(), "p.yaml:1", "not UTF-8", "0xFF"),
    bad_procedure("utf-16 file", TINY.encode("utf-16"), "p.yaml:1", "not UTF-8"),
    handled("utf-8 bom", "procedure", plan(), "no limit violations", files={"p.yaml": "\ufeff" + TINY}),
    error("a folder as the file", "procedure", run("p.yaml"), "p.yaml", "is a folder, not a YAML file",
          setup=lambda c: (c.t / "p.yaml").mkdir()),
    error("a device as the file", "procedure", ["run", "/dev/zero", "--out", "{t}/runs"], "/dev/zero", "not a regular file"),
    error("missing procedure file", "procedure", run("nowhere.yaml"), "nowhere.yaml", "no such file"),
    bad_procedure("empty file", "", "p.yaml:1", "the file is empty"),
    bad_procedure("only a comment", "# nothing here\n", "p.yaml:1", "the file is empty"),
    bad_procedure("a flow list at the root", "[position, rate]\n", "p.yaml:1", "expected a mapping"),
    bad_procedure("a scalar at the root", "42\n", "p.yaml:1", "expected a mapping"),
    bad_procedure("two documents", TINY + "---\n" + TINY, "p.yaml", "not valid YAML"),
    bad_procedure("python object tag", "procedure: !!python/object/apply:os.system ['true']\nsteps:\n" + STEP,
                  "p.yaml:1", "not valid YAML"),
    bad_procedure("unknown top-level key (typo)", TINY.replace("steps:", "stesp:"), "p.yaml:2", "stesp", "steps"),
    bad_procedure("unknown step field", TINY.replace("record: 0.2 s", "recrod: 0.2 s"), "p.yaml:3", "recrod", "record"),
    bad_procedure("duplicate top-level key", "procedure: p\nprocedure: q\nsteps:\n" + STEP, "p.yaml:2", "duplicate key", "line 1"),
    bad_procedure("duplicate key in a step", TINY.replace("record: 0.2 s", "record: 0.2 s, record: 1 s"), "p.yaml:3", "duplicate key"),
    bad_procedure("NaN record", TINY.replace("record: 0.2 s", "record: nan s"), "p.yaml:3", "record"),
    bad_procedure("infinite record", TINY.replace("record: 0.2 s", "record: inf s"), "p.yaml:3", "record"),
    bad_procedure("1e400 s record", TINY.replace("record: 0.2 s", "record: 1e400 s"), "p.yaml:3", "record"),
    bad_procedure("NaN angle", TINY.replace("outer: 0 deg", "outer: .nan deg"), "p.yaml:3", "outer"),
    bad_procedure("angle of 1e6 deg", TINY.replace("outer: 0 deg", "outer: 1e6 deg"), "p.yaml:3", "outer"),
    bad_procedure("record in degrees", TINY.replace("record: 0.2 s", "record: 10 deg"), "p.yaml:3", "record", "duration"),
    bad_procedure("bare number for a duration", TINY.replace("record: 0.2 s", "record: 10"), "p.yaml:3", "record"),
    bad_procedure("unknown unit", TINY.replace("record: 0.2 s", "record: 10 fortnights"), "p.yaml:3", "record"),
    bad_procedure("negative record", TINY.replace("record: 0.2 s", "record: -1 s"), "p.yaml:3", "record"),
    bad_procedure("negative settle time", TINY.replace("time: 0.1 s", "time: -1 s"), "p.yaml:3", "settle.time"),
    bad_procedure("zero settle tolerance", TINY.replace("settle: {time: 0.1 s}", "settle: {time: 0.1 s, tolerance: 0 deg}"),
                  "p.yaml:3", "tolerance"),
    bad_procedure("negative wait", proc("  - wait: -5 s\n"), "p.yaml:3", "wait"),
    bad_procedure("repeat count 1e9", proc("  - repeat: {count: 1e9, steps: [" + STEP.strip()[2:] + "]}\n"),
                  "p.yaml:3", "more than 100,000 steps", "bounds.max_steps", argv=plan()),
    bad_procedure("repeat count 2.5", proc("  - repeat: {count: 2.5, steps: [" + STEP.strip()[2:] + "]}\n"), "p.yaml:3", "count"),
    bad_procedure("repeat count zero", proc("  - repeat: {count: 0, steps: [" + STEP.strip()[2:] + "]}\n"), "p.yaml:3", "count"),
    bad_procedure("repeat count as text", proc("  - repeat: {count: three, steps: [" + STEP.strip()[2:] + "]}\n"), "p.yaml:3", "count"),
    bad_procedure("nested repeats of 1e3 x 1e3", proc("  - repeat:\n      count: 1000\n      steps:\n        - repeat:\n"
                                                      "            count: 1000\n            steps:\n              - wait: 1 s\n"),
                  "more than 100,000 steps", argv=plan()),
    bad_procedure("sweep of 1e15 values", sweep("{from: 0 deg, to: 360 deg, count: 1e15}"), "p.yaml:3", "more than 100,000 steps",
                  argv=plan()),
    bad_procedure("sweep with a zero step", sweep("{from: 0 deg, to: 90 deg, step: 0 deg}"), "p.yaml:5", "step", argv=plan()),
    bad_procedure("sweep stepping away from its end", sweep("{from: 0 deg, to: 90 deg, step: -10 deg}"), "p.yaml:5", "step", argv=plan()),
    bad_procedure("sweep values of mixed kinds", sweep("[0 deg, 10 s]"), "p.yaml:5", "same kind of unit", argv=plan()),
    bad_procedure("variable name with a space", sweep("[0 deg]", variable="a b"), "p.yaml:4", "variable"),
    bad_procedure("wait of 1e9 h", proc("  - wait: 1e9 h\n"), "p.yaml:3", "wait", "bounds", argv=plan()),
    bad_procedure("record of 1e9 h", TINY.replace("record: 0.2 s", "record: 1e9 h"), "p.yaml:3", "record", argv=plan()),
    bad_procedure("settle timeout of 1e9 h", TINY.replace("time: 0.1 s", "time: 0.1 s, timeout: 1e9 h"), "p.yaml:3", "timeout",
                  argv=plan()),
    bad_procedure("many long waits over the duration bound", proc("  - repeat: {count: 200, steps: [{wait: 23 h}]}\n"),
                  "4600.0 h is longer than bounds.max_duration = 168 h", argv=plan(), stream="out"),
    bad_procedure("bounds above their cap", "bounds: {max_steps: 1e12}\n" + TINY, "p.yaml:1", "max_steps"),
    bad_procedure("negative bounds", "bounds: {max_duration: -1 h}\n" + TINY, "p.yaml:1", "max_duration"),
    bad_procedure("include of a folder", proc("  - include: sub\n"), "/sub: is a folder, not a YAML file", "p.yaml:3",
                  setup=lambda c: (c.t / "sub").mkdir()),
    bad_procedure("include of itself", proc("  - include: p.yaml\n"), "p.yaml:3", "includes itself"),
    bad_procedure("cyclic includes through two files", proc("  - include: q.yaml\n"), "q.yaml:3", "includes itself",
                  files={"q.yaml": proc("  - include: p.yaml\n")}),
    error("include outside the tree that is not YAML", "procedure", run(), "os-release:1", "expected a mapping",
          files={"p.yaml": proc("  - include: ../../../../../../../../etc/os-release\n")}),
    handled("include from outside the procedure's folder", "procedure", plan("sub/p.yaml"), "from-the-parent",
            "no limit violations", files={"sub/p.yaml": proc("  - include: ../q.yaml\n"),
                                          "q.yaml": TINY.replace("name: a", "name: from-the-parent")}),
    error("include of a binary file", "procedure", run(), "blob.bin:2", "not UTF-8 text: byte 0x80",
          files={"p.yaml": proc("  - include: blob.bin\n"), "blob.bin": bytes(range(256)) * 4}),
    error("include of a YAML list", "procedure", run(), "list.yaml:1", "expected a mapping",
          files={"p.yaml": proc("  - include: list.yaml\n"), "list.yaml": "- wait: 1 s\n"}),
    bad_procedure("include of a file without steps", proc("  - include: empty.yaml\n"), "p.yaml:3", "empty.yaml",
                  files={"empty.yaml": "procedure: e\nsteps: []\n"}),
    error("included file with an error", "procedure", run(), "q.yaml:3", "recrod", "did you mean 'record'",
          files={"p.yaml": proc("  - include: q.yaml\n"), "q.yaml": TINY.replace("record:", "recrod:")}),
    bad_procedure("alias bomb", ALIAS_BOMB, "p.yaml:", "alias bomb"),
    bad_procedure("nesting 5000 deep", "procedure: p\nx: " + "[" * 5000 + "]" * 5000 + "\nsteps:\n" + STEP, "p.yaml", "nested too deeply"),
    bad_procedure("file over 1 MB", TINY + "# " + "x" * 1_100_000 + "\n", "larger than 1,000,000 bytes"),
    bad_procedure("markup as the procedure name", TINY.replace("procedure: p", "procedure: '<script>alert(1)</script>'"),
                  "p.yaml:1", "'<'"),
    bad_procedure("300-character procedure name", TINY.replace("procedure: p", "procedure: " + "n" * 300), "p.yaml:1", "300 characters"),
    handled("markup as a step name", "procedure", plan(), "<img src=x onerror=alert(1)>", "no limit violations",
            files={"p.yaml": TINY.replace("name: a", "name: '<img src=x onerror=alert(1)>'")}),
    bad_procedure("undefined variable", TINY.replace("outer: 0 deg", "outer: $angle"), "p.yaml:3", "angle"),
    bad_procedure("undefined variable inside text", TINY.replace("name: a", "name: 'at ${angle}'"), "p.yaml:3", "angle"),
    error("an attitude a single-axis table cannot reach", "procedure", ["plan", "{t}/p.yaml", "--station", "{t}/st.yaml"],
          "p.yaml:3", "not reachable", stream="out", files={"p.yaml": proc("  - position: {attitude: {up: +x}}\n"),
                                                            "st.yaml": with_axes(STATION, ONE_AXIS)}),
    bad_procedure("tilt about the up axis", proc("  - position: {attitude: {up: +z, tilt_about: +z, tilt: 10 deg}}\n"),
                  "p.yaml:3", "perpendicular"),
    bad_procedure("unknown body axis", proc("  - position: {attitude: {up: +w}}\n"), "p.yaml:3", "up"),
    bad_procedure("both angles and attitude", proc("  - position: {angles: {outer: 0 deg}, attitude: {up: +z}}\n"),
                  "p.yaml:3", "attitude"),
    bad_procedure("unknown IMU in an attitude", proc("  - position: {attitude: {up: +z, imu: imu7}}\n"), "p.yaml:3", "imu7"),
    bad_procedure("rate above the axis limit", proc("  - rate: {axis: outer, rate: 600 deg/s, record: 1 s}\n"),
                  "p.yaml:3", "600 deg/s exceeds axis outer's limit of 500 deg/s"),
    bad_procedure("acceleration above the axis limit", proc("  - rate: {axis: outer, rate: 10 deg/s, acceleration: 5000 deg/s^2, record: 1 s}\n"),
                  "p.yaml:3", "acceleration 5000 deg/s^2 exceeds axis outer's limit"),
    bad_procedure("rate given in deg", proc("  - rate: {axis: outer, rate: 10 deg, record: 1 s}\n"), "p.yaml:3", "rate"),
    bad_procedure("negative revolutions", proc("  - rate: {axis: outer, rate: 10 deg/s, revolutions: -3}\n"), "p.yaml:3", "revolutions"),
    bad_procedure("1e12 revolutions", proc("  - rate: {axis: outer, rate: 100 deg/s, revolutions: 1e12}\n"), "p.yaml:3",
                  argv=plan()),
    bad_procedure("rate about an axis no table axis carries", proc("  - position: {attitude: {up: +x, tilt_about: +y, tilt: 45 deg}}\n"
                                                                    "  - rate: {about: +z, rate: 10 deg/s, record: 1 s}\n"),
                  "p.yaml:4", "about"),
    bad_procedure("settle timeout below the settle time", TINY.replace("time: 0.1 s", "time: 10 s, timeout: 5 s"),
                  "p.yaml:3", "timeout", "settle"),
    bad_procedure("unknown analysis", "analyses: [calibrashun]\n" + TINY, "p.yaml:1", "calibrashun", "calibration"),
    bad_procedure("analyses as a string", "analyses: calibration\n" + TINY, "p.yaml:1", "analyses"),
    bad_procedure("no steps at all", "procedure: p\nsteps: []\n", "p.yaml:1", "no steps"),
    bad_procedure("steps as a mapping", "procedure: p\nsteps: {position: {angles: {outer: 0 deg}}}\n", "p.yaml:2", "steps"),
    bad_procedure("a step with two kinds", proc("  - {wait: 1 s, prompt: {message: hi}}\n"), "p.yaml:3"),
    bad_procedure("a step that is a bare string", proc("  - wait\n"), "p.yaml:3"),
    bad_procedure("a huge integer", TINY.replace("record: 0.2 s", "record: " + "9" * 5000 + " s"), "p.yaml", "record"),
    bad_procedure("a fixture mount that is no rotation", proc("  - prompt: {message: turn it, fixture: {mount: {x: +x, y: +x, z: +z}}}\n"),
                  "p.yaml:3", "mount"),
    bad_procedure("angle of a limited axis out of range", TINY.replace("inner: 0 deg", "inner: 200 deg"), "inner", "200",
                  argv=["run", "{t}/p.yaml", "--station", "{t}/st.yaml", "--out", "{t}/runs"],
                  files={"st.yaml": STATION.replace("axis: +x, range: continuous", "axis: +x, range: [-180 deg, 180 deg]")}),
)


# -- stations -------------------------------------------------------------------------------------

def bad_station(id, text, *fragments, **kw) -> Case:
    return error(id, "station", ["plan", "{t}/p.yaml", "--station", "{t}/st.yaml"], "st.yaml", *fragments,
                 files={"p.yaml": TINY, "st.yaml": text}, **kw)


def station_with(old: str, new: str, text: str = STATION) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


AXES = STATION[STATION.index("  axes:\n") + len("  axes:\n"):STATION.index("  simulation:\n")]  # the built-in three
FOUR_AXES = AXES + "    - {name: extra, axis: +z, range: continuous, rate_limit: 1000 deg/s, acceleration_limit: 1000 deg/s^2}\n"
MODBUS_TABLE = STATION.replace("backend: simulated\n  model", "backend: modbus\n  model").replace(
    "  simulation:\n    servo_frequency: 8 Hz\n    servo_damping: 0.6\n", "  modbus: {transport: tcp, host: 127.0.0.1, port: 5020}\n")
SECOND_IMU = ("  - name: imu2\n    serial: SIM-0002\n    backend: simulated\n    sample_rate: 100 Hz\n"
              "    mount: {x: +x, y: +y, z: +z}\n    lever_arm: [0 m, 0 m, 0 m]\n    simulation: {accelerometer: {}, gyroscope: {}}\n")

add(
    bad_station("height 1e9 m", station_with("height: 938 m", "height: 1e9 m"), "site.height"),
    bad_station("height NaN", station_with("height: 938 m", "height: .nan m"), "site.height"),
    bad_station("height below the Earth's centre", station_with("height: 938 m", "height: -7000000 m"), "site.height", "from -500 m"),
    bad_station("height in seconds", station_with("height: 938 m", "height: 938 s"), "site.height"),
    bad_station("NaN latitude", station_with("latitude: 39.93 deg", "latitude: .nan deg"), "site.latitude"),
    bad_station("latitude -95 deg", station_with("latitude: 39.93 deg", "latitude: -95 deg"), "site.latitude", "between -90 deg and 90 deg"),
    bad_station("latitude 1.6 rad", station_with("latitude: 39.93 deg", "latitude: 1.6 rad"), "site.latitude"),
    bad_station("latitude without a unit", station_with("latitude: 39.93 deg", "latitude: 39.93"), "site.latitude"),
    bad_station("infinite heading", station_with("heading: 0 deg", "heading: .inf deg"), "table.heading"),
    bad_station("negative rate limit", station_with("rate_limit: 500 deg/s", "rate_limit: -500 deg/s"), "rate_limit", "positive"),
    bad_station("zero acceleration limit", station_with("acceleration_limit: 300 deg/s^2", "acceleration_limit: 0 deg/s^2"),
                "acceleration_limit", "positive"),
    bad_station("infinite rate limit", station_with("rate_limit: 500 deg/s", "rate_limit: .inf deg/s"), "rate_limit"),
    bad_station("four axes", with_axes(STATION, FOUR_AXES), "table.axes", "three"),
    bad_station("no axes", with_axes(STATION, "    []\n").replace("  axes:\n    []\n", "  axes: []\n"), "table.axes"),
    bad_station("duplicate axis names", with_axes(STATION, AXES.replace("name: inner", "name: outer")), "table.axes[2].name", "outer"),
    bad_station("adjacent axes on one line", station_with("name: middle, axis: +y", "name: middle, axis: -z"), "axis"),
    bad_station("range with low above high", station_with("axis: +x, range: continuous", "axis: +x, range: [10 deg, -10 deg]"), "range"),
    bad_station("duplicate IMU names", STATION + SECOND_IMU.replace("imu2", "imu1"), "imu1"),
    error("two IMUs with one serial", "station", ["run", "{t}/p.yaml", "--station", "{t}/st.yaml", "--out", "{t}/runs"],
          "serial 'SIM-0001' is given to both imu1 and imu2",
          files={"p.yaml": TINY, "st.yaml": STATION + SECOND_IMU.replace("SIM-0002", "SIM-0001")}),
    bad_station("markup serial", station_with("serial: SIM-0001", "serial: '<b>x</b>'"), "serial", "'<'"),
    bad_station("serial ../x", station_with("serial: SIM-0001", "serial: ../x"), "serial", "'/'"),
    bad_station("300-character serial", station_with("serial: SIM-0001", "serial: " + "S" * 300), "serial", "300 characters"),
    bad_station("markup station name", station_with("station: simulated-3axis", "station: '<script>x</script>'"), "station", "'<'"),
    bad_station("no IMUs", STATION.split("imus:")[0] + "imus: []\n", "imus"),
    bad_station("zero sample rate", station_with("sample_rate: 1000 Hz", "sample_rate: 0 Hz"), "sample_rate"),
    bad_station("sample rate 1e9 Hz", station_with("sample_rate: 1000 Hz", "sample_rate: 1e9 Hz"), "sample_rate"),
    bad_station("state rate 1e9 Hz", station_with("state_rate: 100 Hz", "state_rate: 1e9 Hz"), "state_rate"),
    bad_station("left-handed mount", station_with("mount: {x: +x, y: +y, z: +z}", "mount: {x: +x, y: +y, z: -z}"), "mount"),
    bad_station("lever arm 1e9 m", station_with("lever_arm: [0 m, 0 m, 0 m]", "lever_arm: [1e9 m, 0 m, 0 m]"), "lever_arm"),
    bad_station("negative servo damping", station_with("servo_damping: 0.6", "servo_damping: -0.6"), "servo_damping"),
    bad_station("NaN gyro bias", station_with("bias: [1.1464 deg/s,", "bias: [.nan deg/s,"), "gyroscope.bias"),
    bad_station("negative noise density", station_with("noise_density: 0.0015 deg/s/sqrt(Hz)", "noise_density: -0.0015 deg/s/sqrt(Hz)"),
                "noise_density"),
    bad_station("zero correlation time", station_with("correlation_time: 15 s", "correlation_time: 0 s"), "correlation_time"),
    bad_station("unknown top-level key", "stations: x\n" + STATION, "stations"),
    bad_station("simulated IMU on a modbus table", MODBUS_TABLE, "imus[0].backend", "a simulated IMU rides the simulated table"),
    bad_station("modbus port 70000", station_with("    port: virtual-bench\n", "    port: 70000\n", VIRTUAL), "table.modbus.port",
                "65535"),
    bad_station("modbus unit 300", station_with("unit: 1", "unit: 300", VIRTUAL), "table.modbus.unit"),
    bad_station("modbus transport udp", station_with("transport: tcp", "transport: udp", VIRTUAL), "table.modbus.transport", "udp"),
    bad_station("modbus timeout zero", station_with("timeout: 0.5 s", "timeout: 0 s", VIRTUAL), "table.modbus.timeout"),
    bad_station("modbus watchdog NaN", station_with("watchdog: 1 s", "watchdog: .nan s", VIRTUAL), "table.modbus.watchdog"),
    bad_station("modbus word order middle", station_with("word_order: big", "word_order: middle", VIRTUAL), "word_order", "middle"),
    bad_station("modbus unknown field", station_with("unit: 1", "unit: 1\n    retries: 3", VIRTUAL), "retries"),
    bad_station("stim300 unknown datagram", station_with("datagram: '0x93'", "datagram: '0x42'", VIRTUAL), "datagram", "0x42"),
    bad_station("stim300 baud rate 12345", station_with("baudrate: 921600", "baudrate: 12345", VIRTUAL), "baudrate"),
    bad_station("stim300 accelerometer range 7 g", station_with("accelerometer_range: 10 g", "accelerometer_range: 7 g", VIRTUAL),
                "accelerometer_range"),
    bad_station("stim300 termination maybe", station_with("10 g", "10 g\n    termination: maybe", VIRTUAL), "termination"),
    bad_station("stim300 counter step zero", station_with("10 g", "10 g\n    counter_step: 0", VIRTUAL), "counter_step"),
    bad_station("stim300 sample rate the unit cannot have", station_with("sample_rate: 1000 Hz", "sample_rate: 999 Hz", VIRTUAL), "sample_rate"),
    error("station file is a folder", "station", ["plan", "{t}/p.yaml", "--station", "{t}/st"], "st", "is a folder",
          files={"p.yaml": TINY}, setup=lambda c: (c.t / "st").mkdir()),
)


# -- limits files ---------------------------------------------------------------------------------

LIMIT = "limits: l\nmodel: m\ndecision_rule: {rule: guarded, k: 2}\nparameters:\n  accel.bias: {compare: GELE, low: -1000 mg, high: 1000 mg}\n"


def bad_limits(id, text, *fragments, **kw) -> Case:
    return error(id, "limits", ["report", "{run}", "--limits", "{t}/l.yaml"], "l.yaml", *fragments,
                 files={"l.yaml": text}, setup=lambda c: c.copy_run(), **kw)


def limit_with(old: str, new: str) -> str:
    assert old in LIMIT, old
    return LIMIT.replace(old, new)


add(
    bad_limits("unknown parameter", limit_with("accel.bias:", "accel.bais:"), "l.yaml:5", "accel.bais", "accel.bias"),
    bad_limits("unknown member", limit_with("accel.bias:", "accel.bias.w:"), "l.yaml:5", "accel.bias.w"),
    bad_limits("wrong dimension", limit_with("-1000 mg, high: 1000 mg", "-1 deg/s, high: 1 deg/s"), "l.yaml:5", "accel.bias"),
    bad_limits("scale factor in mg", "limits: l\nparameters:\n  gyro.scale_factor: {compare: LE, high: 5 mg}\n", "l.yaml:3", "high"),
    bad_limits("low above high", limit_with("low: -1000 mg, high: 1000 mg", "low: 1000 mg, high: -1000 mg"), "l.yaml:5",
               "'high' must be above 'low'"),
    bad_limits("marginal band wider than the passing zone", limit_with("high: 1000 mg}", "high: 1000 mg, marginal: 1000 mg}"),
               "l.yaml:5", "marginal", "as wide as the half of the passing zone"),
    bad_limits("marginal 60 %", limit_with("high: 1000 mg}", "high: 1000 mg, marginal: 60 %}"), "l.yaml:5", "between 0 % and 50 %"),
    bad_limits("negative marginal band", limit_with("high: 1000 mg}", "high: 1000 mg, marginal: -1 mg}"), "l.yaml:5", "cannot be negative"),
    bad_limits("marginal in the wrong unit", limit_with("high: 1000 mg}", "high: 1000 mg, marginal: 5 deg}"), "l.yaml:5", "marginal"),
    bad_limits("unknown decision rule", limit_with("rule: guarded", "rule: fuzzy"), "l.yaml:3", "fuzzy", "simple, guarded"),
    bad_limits("k above 10", limit_with("k: 2", "k: 11"), "l.yaml:3", "the coverage factor k lies between 0 and 10"),
    bad_limits("negative k", limit_with("k: 2", "k: -1"), "l.yaml:3", "decision_rule.k", "at least 0"),
    bad_limits("NaN k", limit_with("k: 2", "k: .nan"), "l.yaml:3", "k"),
    bad_limits("k as text", limit_with("k: 2", "k: two"), "l.yaml:3", "k"),
    bad_limits("decision rule as a number", limit_with("{rule: guarded, k: 2}", "5"), "l.yaml:3", "decision_rule"),
    bad_limits("markup limits name", limit_with("limits: l", "limits: '<script>alert(1)</script>'"), "l.yaml:1", "'<'"),
    bad_limits("300-character model name", limit_with("model: m", "model: " + "m" * 300), "l.yaml:2", "300 characters"),
    bad_limits("NaN limit", limit_with("high: 1000 mg", "high: .nan mg"), "l.yaml:5", "high"),
    bad_limits("infinite limit", limit_with("high: 1000 mg", "high: .inf mg"), "l.yaml:5", "high"),
    bad_limits("negative EQT tolerance", "limits: l\nparameters:\n  gyro.bias: {compare: EQT, nominal: 0 deg/s, tolerance: -1 deg/s}\n",
               "l.yaml:3", "the tolerance cannot be negative"),
    bad_limits("unknown comparison", limit_with("compare: GELE", "compare: BETWEEN"), "l.yaml:5", "BETWEEN"),
    bad_limits("GELE without high", limit_with(", high: 1000 mg", ""), "l.yaml:5", "GELE needs 'high'"),
    bad_limits("LE given a low", "limits: l\nparameters:\n  accel.bias: {compare: LE, low: 1 mg, high: 2 mg}\n", "l.yaml:3",
               "LE does not use 'low'"),
    bad_limits("a group and its member", LIMIT + "  accel.bias.x: {compare: LE, high: 5 mg}\n", "l.yaml:6", "accel.bias.x already has a limit"),
    bad_limits("no parameters", "limits: l\nparameters: {}\n", "l.yaml:2", "no limits given"),
    bad_limits("required as text", limit_with("high: 1000 mg}", "high: 1000 mg, required: yes please}"), "l.yaml:5", "required"),
    bad_limits("unknown top-level key", LIMIT + "approver: me\n", "l.yaml:6", "approver"),
    bad_limits("NUL byte", LIMIT.replace("model: m", "model: m\x00"), "l.yaml:2", "NUL"),
    bad_limits("limits file is a list", "- accel.bias\n", "l.yaml:1", "expected a mapping"),
    error("limits file missing", "limits", ["report", "{run}", "--limits", "{t}/nowhere.yaml"], "nowhere.yaml", "no such file",
          setup=lambda c: c.copy_run()),
    error("limits file is a folder", "limits", ["report", "{run}", "--limits", "{t}/l"], "/l: is a folder",
          setup=lambda c: (c.copy_run(), (c.t / "l").mkdir())),
    error("bad limits given to bench run", "limits", ["run", "{t}/p.yaml", "--limits", "{t}/l.yaml", "--out", "{t}/runs"],
          "l.yaml:5", "'high' must be above 'low'",
          files={"p.yaml": TINY, "l.yaml": limit_with("low: -1000 mg, high: 1000 mg", "low: 1000 mg, high: -1000 mg")}),
)


# -- recording CSVs -------------------------------------------------------------------------------

HEADER = ("time_s,gyro_x_dps,gyro_y_dps,gyro_z_dps,accel_x_g,accel_y_g,accel_z_g,"
          "ref_gyro_x_dps,ref_gyro_y_dps,ref_gyro_z_dps,ref_accel_x_g,ref_accel_y_g,ref_accel_z_g")
ROW = ",0.1,0.1,0.1,0,0,1,0,0,0,0,0,1"
SMALL = f"{HEADER}\n0{ROW}\n0.01{ROW}\n0.02{ROW}\n0.03{ROW}\n"


def analyze(name: str = "rec.csv", *more: str) -> list[str]:
    return ["analyze", "{t}/" + name, "--latitude", "39.93", "--height", "938", *more]


def bad_csv(id, text, *fragments, argv=None, **kw) -> Case:
    return error(id, "csv", argv or analyze(), *fragments, files={"rec.csv": text}, **kw)


def recording(change: Callable[[str], str]) -> Callable[[Ctx], None]:
    """Setup: the fixture recording (a 4 s-per-step quick calibration, at 100 Hz) as ``rec.csv``, changed."""
    def setup(c: Ctx) -> None:
        (c.t / "rec.csv").write_bytes(change(c.fixtures["csv"]).encode("utf-8"))
    return setup


def calibrated(c: Ctx, shown: str) -> None:
    assert "9 static positions and 6 rate plateaus found" in shown
    doc = json.loads((c.t / "rec" / "recording" / "calibration.json").read_text())
    assert abs(doc["accelerometer"]["bias"][0] / 9.80665 - 0.34966) < 0.005  # the simulated unit's truth, 349.66 mg


def _reorder(text: str) -> str:
    rows = [line.split(",") for line in text.splitlines()]
    return "\n".join(",".join(["note", *r[::-1]]) if i == 0 else ",".join(["x", *r[::-1]]) for i, r in enumerate(rows)) + "\n"


add(
    handled("utf-8 bom", "csv", analyze(), setup=recording(lambda s: "\ufeff" + s), check=calibrated),
    handled("CR LF line ends", "csv", analyze(), setup=recording(lambda s: s.replace("\n", "\r\n")), check=calibrated),
    handled("columns reordered, an extra column", "csv", analyze(), setup=recording(_reorder), check=calibrated),
    bad_csv("time in milliseconds", f"{HEADER}\n0{ROW}\n10{ROW}\n20{ROW}\n30{ROW}\n", "rec.csv", "time_s", "looks like milliseconds"),
    bad_csv("infinite cell", SMALL.replace("0.02,0.1", "0.02,inf"), "rec.csv:4", "gyro_x_dps", "not a finite number"),
    bad_csv("negative infinite cell", SMALL.replace("0.03,0.1,0.1", "0.03,0.1,-inf"), "rec.csv:5", "gyro_y_dps", "not a finite number"),
    bad_csv("1e400 cell", SMALL.replace("0.01,0.1", "0.01,1e400"), "rec.csv:3", "gyro_x_dps", "not a finite number"),
    bad_csv("NaN time", SMALL.replace("\n0.02,", "\nnan,"), "rec.csv:4", "time_s"),
    bad_csv("text in a cell", SMALL.replace("0.02,0.1", "0.02,abc"), "rec.csv:4", "gyro_x_dps", "'abc' is not a number"),
    bad_csv("ragged row", SMALL.replace(f"0.02{ROW}", "0.02,0.1,0.1"), "rec.csv:4"),
    bad_csv("header only", HEADER + "\n", "rec.csv:2", "fewer than two rows", absent=("UserWarning",)),
    bad_csv("one row", f"{HEADER}\n0{ROW}\n", "rec.csv:2", "fewer than two rows"),
    bad_csv("empty file", "", "rec.csv:1", "missing column"),
    bad_csv("binary garbage", bytes(range(256)) * 20, "rec.csv", "cannot be read"),
    bad_csv("NUL bytes in a row", SMALL.replace("0.02,", "0.02\x00,"), "rec.csv:4"),
    bad_csv("semicolon separated", SMALL.replace(",", ";"), "rec.csv:1", "missing column"),
    bad_csv("column given twice", SMALL.replace("accel_z_g,ref", "accel_z_g,accel_z_g,ref").replace(",1,0,0,0", ",1,1,0,0,0"),
            "rec.csv:1", "given twice: accel_z_g"),
    bad_csv("time backwards at the end", SMALL + f"0.025{ROW}\n", "rec.csv:6", "goes backwards"),
    bad_csv("utf-16 file", SMALL.encode("utf-16"), "rec.csv", "cannot be read"),
    error("recording is a folder", "csv", analyze("rec.csv"), "rec.csv", setup=lambda c: (c.t / "rec.csv").mkdir()),
    error("recording missing", "csv", analyze("nowhere.csv"), "nowhere.csv", "No such file"),
    bad_csv("--latitude nan", SMALL, "--latitude", "nan", argv=["analyze", "{t}/rec.csv", "--latitude", "nan"]),
    bad_csv("--latitude 95", SMALL, "--latitude", "95", argv=["analyze", "{t}/rec.csv", "--latitude", "95"]),
    bad_csv("--latitude -91", SMALL, "--latitude", "-91", argv=["analyze", "{t}/rec.csv", "--latitude", "-91"]),
    bad_csv("--latitude inf", SMALL, "--latitude", argv=["analyze", "{t}/rec.csv", "--latitude", "inf"]),
    bad_csv("--latitude as text", SMALL, "--latitude", "invalid float value", argv=["analyze", "{t}/rec.csv", "--latitude", "north"]),
    bad_csv("--height nan", SMALL, "--height", argv=["analyze", "{t}/rec.csv", "--latitude", "40", "--height", "nan"]),
    bad_csv("--height 1e9", SMALL, "--height", argv=["analyze", "{t}/rec.csv", "--latitude", "40", "--height", "1e9"]),
    bad_csv("--dut ../x", SMALL, "--dut", "'/'", argv=analyze("rec.csv", "--dut", "../x")),
    bad_csv("--dut markup", SMALL, "--dut", "'<'", argv=analyze("rec.csv", "--dut", "<b>x</b>")),
    bad_csv("--dut of 300 characters", SMALL, "--dut", "300 characters", argv=analyze("rec.csv", "--dut", "D" * 300)),
    bad_csv("--dut empty", SMALL, "--dut", "is empty", argv=analyze("rec.csv", "--dut", "")),
    error("--out is a file", "csv", analyze("rec.csv", "--out", "{t}/out"), "/out/recording: cannot create the folder (Not a directory)",
          setup=recording(lambda s: s), files={"out": "a file\n"}),
    handled("a recording that cannot calibrate", "csv", analyze(), "cannot calibrate", "found 0 static position(s)",
            files={"rec.csv": SMALL}, code=1, check=lambda c, _: assert_only(c.t, {"rec.csv"})),
)


def assert_only(folder: Path, names: set[str]) -> None:
    """Nothing but ``names`` is in ``folder`` (a refused analysis wrote nothing)."""
    assert {p.name for p in folder.iterdir()} == names, sorted(p.name for p in folder.iterdir())


# -- names ----------------------------------------------------------------------------------------

def bad_name(id, *more, fragments=(), **kw) -> Case:
    return error(id, "names", run("p.yaml", *more), *fragments, files={"p.yaml": TINY}, **kw)


def stored(attribute: str, value: str) -> Callable[[Ctx, str], None]:
    """Check: the run file's root ``attribute`` holds ``value``."""
    def check(c: Ctx, _) -> None:
        (path,) = (c.t / "runs").glob("*.h5")
        with h5py.File(path, "r") as f:
            assert f.attrs[attribute] == value, f.attrs[attribute]
    return check


TWO_IMUS = STATION + SECOND_IMU

add(
    bad_name("--operator markup", "--operator", "<script>alert(1)</script>", fragments=("--operator", "'<'", "a name is")),
    bad_name("--operator escape sequence", "--operator", "ada\x1b[2J", fragments=("--operator", "'\\x1b'")),
    bad_name("--operator newline", "--operator", "ada\nbob", fragments=("--operator", "'\\n'")),
    bad_name("--operator of 300 characters", "--operator", "o" * 300, fragments=("--operator", "300 characters")),
    bad_name("--operator empty", "--operator", "", fragments=("--operator", "is empty")),
    bad_name("--operator of spaces", "--operator", "   ", fragments=("--operator", "is empty")),
    bad_name("--dut ../x", "--dut", "../x", fragments=("--dut", "'/'")),
    bad_name("--dut absolute path", "--dut", "/etc/passwd", fragments=("--dut", "'/'")),
    bad_name("--dut hidden name", "--dut", ".hidden", fragments=("--dut", "starts with")),
    bad_name("--dut ..", "--dut", "..", fragments=("--dut", "starts with")),
    bad_name("--dut with a space", "--dut", "SN 1", fragments=("--dut", "' '")),
    bad_name("--dut of 65 characters", "--dut", "S" * 65, fragments=("--dut", "65 characters")),
    bad_name("--dut with NUL", "--dut", "SN\x001", fragments=("--dut", "'\\x00'")),
    bad_name("--dut with non-ASCII letters", "--dut", "ÄÖ-1", fragments=("--dut", "'Ä'")),
    bad_name("--dut markup", "--dut", "<i>SN</i>", fragments=("--dut", "'<'")),
    bad_name("--dut given twice for one IMU", "--dut", "SN1", "--dut", "SN2",
             fragments=("--dut was given 2 time(s); station simulated-3axis has 1 IMU(s)",)),
    error("--dut duplicates on two IMUs", "names", run("p.yaml", "--station", "{t}/st.yaml", "--dut", "SN1", "--dut", "SN1"),
          "serial 'SN1' is given to both imu1 and imu2", files={"p.yaml": TINY, "st.yaml": TWO_IMUS}),
    error("one --dut for two IMUs", "names", run("p.yaml", "--station", "{t}/st.yaml", "--dut", "SN1"),
          "--dut was given 1 time(s)", "has 2 IMU(s)", files={"p.yaml": TINY, "st.yaml": TWO_IMUS}),
    handled("operator in another script", "names", run("p.yaml", "--operator", "Zoë Ünal-Øster (QA) #2, 東京"), "complete, 1/1 steps",
            files={"p.yaml": TINY}, check=stored("operator", "Zoë Ünal-Øster (QA) #2, 東京")),
    handled("a serial with every allowed character", "names", run("p.yaml", "--dut", "SN-1.2_b"), "complete, 1/1 steps",
            files={"p.yaml": TINY}, check=stored("dut_serials", '{"imu1": "SN-1.2_b"}')),
    error("report --operator markup", "names", ["report", "{run}", "--operator", "<b>boss</b>"], "--operator", "'<'",
          setup=lambda c: c.copy_run()),
    error("report --operator of 81 characters", "names", ["report", "{run}", "--operator", "o" * 81], "--operator", "81 characters",
          setup=lambda c: c.copy_run()),
)


# -- run files ------------------------------------------------------------------------------------

COMMANDS = {
    "show": ["show", "{run}", "--steps"], "report": ["report", "{run}"], "analyze": ["analyze", "{run}"], "noise": ["noise", "{run}"],
    "export": ["export", "{run}", "{t}/out.csv"], "replay": ["replay", "{run}", "-q"], "resume": ["run", "--resume", "{run}", "-q"],
}


def changed_run(change: Callable[[h5py.File], None], which: str = "tiny") -> Callable[[Ctx], None]:
    """Setup: a copy of a fixture run as ``run.h5``, changed through h5py."""
    def setup(c: Ctx) -> None:
        with h5py.File(c.copy_run(which), "a") as f:
            change(f)
    return setup


def raw_run(make: Callable[[Path], None]) -> Callable[[Ctx], None]:
    def setup(c: Ctx) -> None:
        path = c.t / "run.h5"
        make(path)
        c.vars["run"] = str(path)
    return setup


def _replace_dataset(f: h5py.File, name: str, text: str) -> None:
    del f[name]
    f.create_dataset(name, data=text)


HOSTILE_RUNS = {  # name: (setup, the message every command gives)
    "an empty file": (raw_run(lambda p: p.write_bytes(b"")), "not a readable HDF5 file"),
    "a folder named run.h5": (raw_run(lambda p: p.mkdir()), "is a folder, not a run file"),
    "an HDF5 file with nothing in it": (raw_run(lambda p: h5py.File(p, "w").close()), "not a bench run file (format attribute is None"),
    "a symlink to itself": (raw_run(lambda p: p.symlink_to(p)), "{run}"),
    "format_version 0": (changed_run(lambda f: f.attrs.__setitem__("format_version", 0)), "format_version is 0, expected 1"),
    "no run_id": (changed_run(lambda f: f.attrs.__delitem__("run_id")), "it lacks run_id"),
    "dut_serials a JSON list": (changed_run(lambda f: f.attrs.__setitem__("dut_serials", '["SN1"]')),
                                "dut_serials must map IMU names to serial strings"),
}
for name, (setup, message) in HOSTILE_RUNS.items():
    for command, argv in COMMANDS.items():
        add(error(f"{name}: {command}", "run-file", argv, "{run}", message, setup=setup))


def live_run(in_flight: bool) -> Callable[[Ctx], None]:
    """Setup: a copy of the tiny run held open for writing by another process, as a live run is
    (``in_flight``: its root and last step say ``running``)."""
    def setup(c: Ctx) -> None:
        path = c.copy_run()
        code = ("import h5py, sys, time\nf = h5py.File(sys.argv[1], 'a')\nf.attrs['status'] = 'running'\n"
                + ("f.attrs['steps_completed'] = 0\nf['steps/0000'].attrs['status'] = 'running'\n" if in_flight else "")
                + "f.flush()\nprint('ready', flush=True)\nsys.stdin.read()\n")
        holder = subprocess.Popen([sys.executable, "-c", code, str(path)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        c.cleanups.append(lambda: (holder.stdin.close(), holder.wait(10)))
        assert holder.stdout.readline().strip() == "ready"
    return setup


def a_csv(c: Ctx, _, name: str = "out.csv") -> None:
    assert (c.t / name).read_text().startswith("time_s,")


add(
    handled("a live run: show", "run-file", COMMANDS["show"], "status     running (being written now)", setup=live_run(True)),
    error("a live run: report", "run-file", COMMANDS["report"], "{run}", "still being written by another process", setup=live_run(True)),
    error("a live run: noise", "run-file", COMMANDS["noise"], "{run}", "still being written by another process", setup=live_run(True)),
    error("a live run: analyze", "run-file", COMMANDS["analyze"], "{run}", "being written", setup=live_run(True)),
    error("a live run: resume", "run-file", COMMANDS["resume"], "{run}", "open for writing by another process", setup=live_run(True)),
    error("a live run: replay", "run-file", COMMANDS["replay"], "{run}", "no complete step to replay", setup=live_run(True)),
    handled("a live run: export", "run-file", COMMANDS["export"], "imu1: 321 samples ->", setup=live_run(True), check=a_csv),
    handled("a live run with its steps complete: resume", "run-file", COMMANDS["resume"], "open for writing by another process",
            setup=live_run(False), code=2),
    error("format_version 1.5", "run-file", COMMANDS["show"], "{run}", "format_version is 1.5, expected a whole number",
          setup=changed_run(lambda f: f.attrs.__setitem__("format_version", 1.5))),
    error("a step's command not JSON: show", "run-file", COMMANDS["show"], "{run}", "step 0000 is malformed",
          setup=changed_run(lambda f: f["steps/0000"].attrs.__setitem__("command", "{not json"))),
    error("a step's command not JSON: replay", "run-file", COMMANDS["replay"], "{run}", "step 0000 is malformed",
          setup=changed_run(lambda f: f["steps/0000"].attrs.__setitem__("command", "{not json"))),
    error("/plan not JSON: report", "run-file", COMMANDS["report"], "{run}", "plan",
          setup=changed_run(lambda f: _replace_dataset(f, "plan", "[{oops"))),
    error("/plan not JSON: replay", "run-file", COMMANDS["replay"], "{run}", "plan",
          setup=changed_run(lambda f: _replace_dataset(f, "plan", "[{oops"))),
    error("no /source/station: report", "run-file", COMMANDS["report"], "{run}", "source/station",
          setup=changed_run(lambda f: f["source"].__delitem__("station"))),
    error("no /source/station: replay", "run-file", COMMANDS["replay"], "{run}", "source/station",
          setup=changed_run(lambda f: f["source"].__delitem__("station"))),
    error("a complete step without its IMU data: export", "run-file", COMMANDS["export"], "{run}", "imu1",
          setup=changed_run(lambda f: f["steps/0000/imu"].__delitem__("imu1"))),
    error("a complete step without its IMU data: replay", "run-file", COMMANDS["replay"], "{run}", "imu1",
          setup=changed_run(lambda f: f["steps/0000/imu"].__delitem__("imu1"))),
    error("NaN site latitude: export", "run-file", COMMANDS["export"], "{run}", "latitude",
          setup=changed_run(lambda f: f["site"].attrs.__setitem__("latitude_rad", float("nan")))),
    error("IMU time going backwards in a complete step: export", "run-file", COMMANDS["export"], "{run}", "step 0000",
          setup=changed_run(lambda f: f["steps/0000/imu/imu1/time"].__setitem__(slice(5, 6), [-1.0]))),
    error("dut_serials for an IMU the run does not have", "run-file", COMMANDS["analyze"], "{run}", "dut_serials names no serial for imu1",
          setup=changed_run(lambda f: f.attrs.__setitem__("dut_serials", '{"imu9": "SN9"}'))),
    handled("an interrupted run: report", "run-file", COMMANDS["report"], "batch INCOMPLETE", code=1,
            setup=changed_run(lambda f: f.attrs.__setitem__("status", "running"))),
    error("an interrupted run: analyze", "run-file", COMMANDS["analyze"], "{run}", "the run is interrupted, not complete",
          "bench run --resume", setup=changed_run(lambda f: f.attrs.__setitem__("status", "running"))),
)


def _calibration_inside(c: Ctx, _) -> None:
    """The calibration lies in the run's own folder under the serial's safe name; nothing is where the raw serial points."""
    folder = c.t / "run"
    assert not (folder / "SIM-0001" / "../../../escaped").resolve().exists() and not (folder / "../../../escaped").resolve().exists()
    # besides the run and its folder only the results database beside the runs (docs/production-data.md)
    assert all(p in (c.t / "run.h5", c.t / "bench.sqlite") or folder in p.parents or p == folder for p in c.t.rglob("*"))
    (doc,) = list(folder.glob("*/calibration.json"))
    assert doc.parent.parent == folder and doc.parent.name.startswith("escaped-")
    assert json.loads(doc.read_text())["dut"] == "../../../escaped"


def _escaped_report(c: Ctx, _) -> None:
    html = (c.t / "run" / "report.html").read_text()
    assert "&lt;script&gt;alert(1)&lt;/script&gt;" in html and "<script>alert(1)" not in html


add(
    handled("dut_serials with ../: analyze", "run-file", ["analyze", "{run}"], "calibration of imu1", check=_calibration_inside,
            setup=changed_run(lambda f: f.attrs.__setitem__("dut_serials", '{"imu1": "../../../escaped"}'), "calib")),
    handled("dut_serials with markup: report", "run-file", ["report", "{run}"], "batch NOT EVALUATED", check=_escaped_report,
            setup=changed_run(lambda f: f.attrs.__setitem__("dut_serials", '{"imu1": "<script>alert(1)</script>"}'))),
)


# -- environment ----------------------------------------------------------------------------------

def tmpfs(c: Ctx, name: str, size_kb: int) -> Path:
    """A small tmpfs at ``t/name`` (unmounted after the case); the case is skipped where mounting is not permitted."""
    point = c.t / name
    point.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size_kb}k,mode=0755", "tmpfs", str(point)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({done.stderr.strip() or 'mount failed'})")
    c.cleanups.append(lambda: subprocess.run(["umount", "-l", str(point)], check=False))
    return point


def read_only(c: Ctx, point: Path) -> None:
    done = subprocess.run(["mount", "-o", "remount,ro", str(point)], capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f"cannot remount read-only here ({done.stderr.strip()})")


def fill(point: Path) -> None:
    """Fill the file system at ``point`` to the last byte."""
    fd = os.open(point / "filler", os.O_WRONLY | os.O_CREAT, 0o644)
    try:
        while os.write(fd, b"\0" * 4096):
            pass
    except OSError:
        pass
    finally:
        os.close(fd)


def run_on(fs_kb: int, which: str = "tiny", full: bool = False, ro: bool = False) -> Callable[[Ctx], None]:
    """Setup: a fixture run copied onto its own small tmpfs (``t/fs/run.h5``), then filled or made read-only."""
    def setup(c: Ctx) -> None:
        point = tmpfs(c, "fs", fs_kb)
        path = point / "run.h5"
        shutil.copyfile(c.fixtures[which], path)
        c.vars["run"], c.vars["fs"] = str(path), str(point)
        if full:
            fill(point)
        if ro:
            read_only(c, point)
    return setup


def out_on(fs_kb: int, ro: bool = False) -> Callable[[Ctx], None]:
    def setup(c: Ctx) -> None:
        point = tmpfs(c, "fs", fs_kb)
        c.vars["fs"] = str(point)
        if ro:
            read_only(c, point)
    return setup


def unchanged_run(which: str = "tiny") -> Callable[[Ctx, str], None]:
    def check(c: Ctx, _) -> None:
        assert hashlib.sha256(Path(c.vars["run"]).read_bytes()).digest() == hashlib.sha256(c.fixtures[which].read_bytes()).digest()
    return check


def _full_run_kept(c: Ctx, shown: str) -> None:
    (path,) = Path(c.vars["fs"]).glob("*.h5")
    with h5py.File(path, "r") as f:
        assert f.attrs["status"] == "aborted" and f["steps/0000"].attrs["status"] == "complete"
    assert main(["show", str(path)]) == 0


def copy_record(c: Ctx, point_at_copy: bool = False) -> Path:
    """The fixture run with its acceptance record, copied into t; with ``point_at_copy`` the record
    names the copy as its run file (resealed, as if it had been made here)."""
    from bench.records import seal_digest

    run = c.copy_run("reported")
    shutil.copytree(c.fixtures["reported"].with_suffix(""), c.t / "run")
    (record,) = (c.t / "run" / "records").glob("*.json")
    if point_at_copy:
        doc = json.loads(record.read_text())
        doc["run_file"] = str(run)
        doc["record_sha256"] = seal_digest(doc)
        record.write_text(json.dumps(doc))
    c.vars["record"] = str(record)
    return record


def edit_record(change: Callable[[dict], None], reseal: bool = False) -> Callable[[Ctx], None]:
    def setup(c: Ctx) -> None:
        from bench.records import seal_digest

        record = copy_record(c)
        doc = json.loads(record.read_text())
        change(doc)
        if reseal:
            doc["record_sha256"] = seal_digest(doc)
        record.write_text(json.dumps(doc))
    return setup


def tampered_run(c: Ctx) -> None:
    copy_record(c, point_at_copy=True)
    with h5py.File(c.t / "run.h5", "a") as f:
        f.attrs["operator"] = "someone else"


def runs_folder(*extras: tuple[str, Callable[[Path], None]]) -> Callable[[Ctx], None]:
    """Setup: ``t/runs`` holding the tiny run and the given extra entries."""
    def setup(c: Ctx) -> None:
        folder = c.t / "runs"
        folder.mkdir()
        shutil.copyfile(c.fixtures["tiny"], folder / c.fixtures["tiny"].name)
        for name, make in extras:
            make(folder / name)
    return setup


def lists_the_good_run(c: Ctx, shown: str) -> None:
    good = next(line for line in shown.splitlines() if c.fixtures["tiny"].name in line)
    assert "complete" in good and "SIM-0001" in good


add(
    error("--out is a file", "environment", ["run", "{t}/p.yaml", "--out", "{t}/out"], "{t}/out: exists and is not a folder",
          files={"p.yaml": TINY, "out": "a file\n"}),
    error("--out inside a file", "environment", ["run", "{t}/p.yaml", "--out", "{t}/out/runs"], "{t}/out/runs: cannot create the folder",
          files={"p.yaml": TINY, "out": "a file\n"}),
    error("--out on a read-only file system", "environment", ["run", "{t}/p.yaml", "--out", "{fs}/runs", "-q"], "{fs}/runs",
          files={"p.yaml": TINY}, setup=out_on(1024, ro=True)),
    error("too little room to start a run", "environment", ["run", "{t}/p.yaml", "--out", "{fs}", "-q"],
          "MB free on the file system of {fs}; to start a run the bench needs at least", files={"p.yaml": TINY},
          setup=out_on(1536)),
    handled("a disk that fills during bench run", "environment", ["run", "{t}/p.yaml", "--out", "{fs}", "-q"], "reason: disk full", code=1,
            files={"p.yaml": TINY + "  - wait: 300 s\n"}, setup=out_on(6144), check=_full_run_kept, subprocess=True, timeout=60),
    handled("bench report on a full disk", "environment", ["report", "{run}"], "FAILED: the acceptance record could not be stored",
            "no space left", code=1, setup=run_on(2048, full=True), check=unchanged_run()),
    handled("bench report on a read-only file system", "environment", ["report", "{run}"], "FAILED: the acceptance record could not be stored",
            code=1, setup=run_on(2048, ro=True), check=unchanged_run()),
    error("bench analyze on a full disk", "environment", ["analyze", "{run}"], "{fs}/run/SIM-0001/calibration.json: cannot be written: no space left",
          setup=run_on(16384, "calib", full=True)),
    error("bench analyze on a read-only file system", "environment", ["analyze", "{run}"], "{fs}", setup=run_on(16384, "calib", ro=True)),
    error("bench export onto a full disk", "environment", ["export", "{t}/run.h5", "{fs}/out.csv"], "{fs}/out.csv", "no space left",
          setup=lambda c: (c.copy_run(), fill(out_on(256)(c) or Path(c.vars["fs"])))),
    handled("bench export into a missing folder", "environment", ["export", "{run}", "{t}/new/out.csv"], "imu1: 321 samples ->",
            setup=lambda c: c.copy_run(), check=lambda c, _: a_csv(c, _, "new/out.csv")),
    error("bench export onto a folder", "environment", ["export", "{run}", "{t}/out.csv"], "out.csv",
          setup=lambda c: (c.copy_run(), (c.t / "out.csv").mkdir())),
    error("bench export onto the run file itself", "environment", ["export", "{run}", "{run}"], "{run}",
          setup=lambda c: c.copy_run()),
    error("bench runs on a file", "environment", ["runs", "{t}/p.yaml"], "p.yaml", "is a file, not a folder of runs", files={"p.yaml": TINY}),
    handled("bench runs on a missing folder", "environment", ["runs", "{t}/nowhere"], "no run files in"),
    handled("bench runs with a folder named x.h5", "environment", ["runs", "{t}/runs"], "unreadable", check=lists_the_good_run,
            setup=runs_folder(("x.h5", lambda p: p.mkdir()))),
    handled("bench runs with an empty .h5", "environment", ["runs", "{t}/runs"], "unreadable", check=lists_the_good_run,
            setup=runs_folder(("empty.h5", lambda p: p.write_bytes(b"")))),
    handled("bench runs with a hostile serial in one run", "environment", ["runs", "{t}/runs"], "<script>", check=lists_the_good_run,
            setup=runs_folder(("hostile.h5", lambda p: (shutil.copyfile(next(p.parent.glob("2*.h5")), p), _set_attr(
                p, "dut_serials", '{"imu1": "<script>"}'))))),
    error("verify a missing record", "environment", ["verify", "{t}/nowhere.json"], "nowhere.json", "not a readable JSON record"),
    error("verify a record that is not JSON", "environment", ["verify", "{t}/r.json"], "r.json", "not a readable JSON record",
          files={"r.json": "{outcome: pass"}),
    error("verify a folder", "environment", ["verify", "{t}/r"], "/r", "not a readable JSON record", setup=lambda c: (c.t / "r").mkdir()),
    error("verify a JSON list", "environment", ["verify", "{t}/r.json"], "r.json", "not an acceptance record", files={"r.json": "[1, 2]"}),
    error("verify a run file", "environment", ["verify", "{run}"], "{run}", "not a readable JSON record", setup=lambda c: c.copy_run()),
    handled("verify a good record", "environment", ["verify", "{record}"], "verified: the record and everything it relied on are unchanged",
            setup=copy_record),
    handled("verify a record whose outcome was edited", "environment", ["verify", "{record}"], "FAILED  record seal", "NOT verified",
            code=1, setup=edit_record(lambda d: d.__setitem__("outcome", "pass"))),
    handled("verify a record whose run file changed", "environment", ["verify", "{record}"], "FAILED  run file", "NOT verified",
            code=1, setup=tampered_run),
    error("verify a resealed record without run_file_sha256", "environment", ["verify", "{record}"], "{record}", "run_file_sha256",
          setup=edit_record(lambda d: d.__delitem__("run_file_sha256"), reseal=True)),
    error("verify a resealed record whose limits_text is a number", "environment", ["verify", "{record}"], "{record}", "limits_text",
          setup=edit_record(lambda d: d.__setitem__("limits_text", 7), reseal=True)),
    error("missing station file", "environment", ["plan", "{t}/p.yaml", "--station", "{t}/nowhere.yaml"], "nowhere.yaml", "no such file",
          files={"p.yaml": TINY}),
    error("analyze --out that is a file", "environment", ["analyze", "{run}", "--out", "{t}/out"], "out/SIM-0001: cannot create the folder",
          files={"out": "a file\n"}, setup=lambda c: c.copy_run("calib")),
)


def _set_attr(path: Path, name: str, value) -> None:
    with h5py.File(path, "a") as f:
        f.attrs[name] = value


# -- Modbus ---------------------------------------------------------------------------------------

def _frame(tid: int, unit: int, pdu: bytes) -> bytes:
    return struct.pack(">HHHB", tid, 0, len(pdu) + 1, unit) + pdu


def _registers(pdu: bytes, value: Callable[[int], int]) -> bytes:
    """A correct reply to a register read (functions 3, 4) or write (6, 16)."""
    function, address, count = pdu[0], *struct.unpack(">HH", pdu[1:5])
    if function in (3, 4):
        return bytes([function, 2 * count]) + b"".join(struct.pack(">H", value(address + i)) for i in range(count))
    return pdu[:5]


class LoopbackServer:
    """A TCP server on 127.0.0.1 (a free port ``port``) handing each connection to
    ``_client`` on its own thread until :meth:`close`. Subclasses set their state first."""

    def __init__(self):
        self.server = socket.create_server(("127.0.0.1", 0))
        self.server.settimeout(0.05)
        self.port = self.server.getsockname()[1]
        self.stop = threading.Event()
        threading.Thread(target=self._serve, daemon=True).start()

    def _serve(self) -> None:
        while not self.stop.is_set():
            try:
                conn, _ = self.server.accept()
            except OSError:
                continue
            threading.Thread(target=self._client, args=(conn,), daemon=True).start()
        self.server.close()

    def _client(self, conn: socket.socket) -> None:
        raise NotImplementedError

    def close(self) -> None:
        self.stop.set()


class FakeModbus(LoopbackServer):
    """A Modbus TCP server whose every reply is ``answer(tid, unit, pdu)``:
    bytes to send, None to say nothing, or "close" to hang up. Ends with the case."""

    def __init__(self, answer):
        self.answer = answer
        self.requests = 0
        super().__init__()

    def _client(self, conn: socket.socket) -> None:
        conn.settimeout(0.05)
        buf = b""
        with conn:
            while not self.stop.is_set():
                try:
                    data = conn.recv(4096)
                except TimeoutError:
                    continue
                except OSError:
                    return
                if not data:
                    return
                buf += data
                while len(buf) >= 7 and len(buf) >= 6 + struct.unpack(">H", buf[4:6])[0]:
                    tid, _, length, unit = struct.unpack(">HHHB", buf[:7])
                    pdu, buf = buf[7:6 + length], buf[6 + length:]
                    self.requests += 1
                    reply = self.answer(tid, unit, pdu)
                    if reply == "close":
                        return
                    if reply:
                        conn.sendall(reply)


def pty_path(c: Ctx) -> str:
    """A pty that stays silent for the case (an IMU port that exists)."""
    master, slave = os.openpty()
    c.cleanups.append(lambda: (os.close(master), os.close(slave)))
    return os.ttyname(slave)


def fake_table(answer) -> Callable[[Ctx], None]:
    """Setup: a fake Modbus server answering with ``answer`` and ``st.yaml``, the virtual-bench station pointed at it."""
    def setup(c: Ctx) -> None:
        server = FakeModbus(answer)
        c.cleanups.append(server.close)
        c.vars["port"] = str(server.port)
        text = VIRTUAL.replace("port: virtual-bench\n", f"port: {server.port}\n").replace("virtual-bench://imu1", pty_path(c))
        (c.t / "st.yaml").write_text(text)
    return setup


def closed_port(c: Ctx) -> None:
    with socket.create_server(("127.0.0.1", 0)) as s:
        port = s.getsockname()[1]
    c.vars["port"] = str(port)
    (c.t / "st.yaml").write_text(VIRTUAL.replace("port: virtual-bench\n", f"port: {port}\n").replace("virtual-bench://imu1", pty_path(c)))


def _map(version: int = 1, axes: int = 3):
    def value(address: int) -> int:
        return {0: version, 1: axes}.get(address, 0)
    return lambda tid, unit, pdu: _frame(tid, unit, _registers(pdu, value))


HARDWARE_RUN = ["run", "{t}/p.yaml", "--station", "{t}/st.yaml", "--out", "{t}/runs", "-q"]
TABLE = "the table at tcp://127.0.0.1:{port}"


def bad_table(id, answer, *fragments, **kw) -> Case:
    return error(id, "modbus", HARDWARE_RUN, *fragments, files={"p.yaml": TINY}, setup=fake_table(answer), timeout=20, **kw)


add(
    bad_table("every request answered with exception 4", lambda tid, unit, pdu: _frame(tid, unit, bytes([pdu[0] | 0x80, 4])),
              TABLE, "Modbus exception 4"),
    bad_table("every request answered with exception 11", lambda tid, unit, pdu: _frame(tid, unit, bytes([pdu[0] | 0x80, 11])),
              TABLE, "Modbus exception 11", "table.modbus.unit"),
    bad_table("garbage bytes", lambda tid, unit, pdu: bytes(range(7, 67)), TABLE, absent=("did not answer",)),
    bad_table("a reply shorter than its byte count", lambda tid, unit, pdu: _frame(tid, unit, bytes([pdu[0], 2 * 16, 0, 1])),
              TABLE, absent=("did not answer",)),
    bad_table("a reply with fewer registers than asked", lambda tid, unit, pdu: _frame(tid, unit, bytes([pdu[0], 2, 0, 1])),
              "tcp://127.0.0.1:{port}"),
    bad_table("a reply to another transaction", lambda tid, unit, pdu: _frame((tid + 1) & 0xFFFF, unit, _registers(pdu, lambda a: 1)),
              "tcp://127.0.0.1:{port}"),
    bad_table("a reply from another unit id", lambda tid, unit, pdu: _frame(tid, unit + 1, _registers(pdu, lambda a: 1)),
              "tcp://127.0.0.1:{port}"),
    bad_table("no answer at all", lambda tid, unit, pdu: None, TABLE, "did not answer", "table.modbus.unit"),
    bad_table("hangs up on the first request", lambda tid, unit, pdu: "close", "tcp://127.0.0.1:{port}"),
    bad_table("register map version 99", _map(version=99), TABLE, "implements register map version 99, this driver version 1"),
    bad_table("two axes where the station has three", _map(axes=2), TABLE, "has 2 axes, the station file names 3"),
    error("a closed port", "modbus", HARDWARE_RUN, "cannot connect to the table's Modbus server at tcp://127.0.0.1:{port}",
          files={"p.yaml": TINY}, setup=closed_port),
)


class Proxy(LoopbackServer):
    """Forwards Modbus TCP between the driver and the virtual bench until ``fault`` is set:
    then it hangs up ("close"), answers every request with exception 4 ("exception") or sends garbage."""

    def __init__(self, port: int, fault: str):
        self.target, self.fault = port, fault
        self.broken = threading.Event()
        super().__init__()

    def _client(self, conn: socket.socket) -> None:
        upstream = socket.create_connection(("127.0.0.1", self.target))
        conn.settimeout(0.05)
        with conn, upstream:
            while not self.stop.is_set():
                try:
                    request = conn.recv(4096)
                except TimeoutError:
                    continue
                except OSError:
                    return
                if not request:
                    return
                if not self.broken.is_set():
                    upstream.sendall(request)
                    conn.sendall(upstream.recv(4096))  # one request in flight at a time: the driver waits for each reply
                elif self.fault == "close":
                    return
                elif self.fault == "exception":
                    tid, _, _, unit = struct.unpack(">HHHB", request[:7])
                    conn.sendall(_frame(tid, unit, bytes([request[7] | 0x80, 4])))
                else:
                    conn.sendall(bytes(range(100, 160)))


LONG_HOLD = TINY.replace("record: 0.2 s", "record: 4 s")


def table_lost(fault: str, at: float = 1.5) -> Callable[[Ctx], None]:
    """Setup: the virtual bench behind a proxy that breaks ``at`` s after the run starts."""
    def setup(c: Ctx) -> None:
        vb = c.fixtures["virtual"]
        proxy = Proxy(vb.tcp_port, fault)
        timer = threading.Timer(at, proxy.broken.set)
        timer.start()
        c.cleanups += [proxy.close, timer.cancel]
        c.vars["port"] = str(proxy.port)
        text = vb.station_text().replace(f"port: {vb.tcp_port}\n", f"port: {proxy.port}\n")
        (c.t / "st.yaml").write_text(text)
        (c.t / "p.yaml").write_text(LONG_HOLD)
    return setup


def aborted_by(*reason: str) -> Callable[[Ctx, str], None]:
    """The run file is kept, marked aborted with the reason, and the virtual bench's table comes to rest."""
    def check(c: Ctx, _) -> None:
        (path,) = (c.t / "runs").glob("*.h5")
        with h5py.File(path, "r") as f:
            assert f.attrs["status"] == "aborted", f.attrs["status"]
            for fragment in reason:
                assert fragment.format(**c.vars) in f.attrs["abort_reason"], f.attrs["abort_reason"]
        vb, deadline = c.fixtures.get("virtual"), time.monotonic() + 5
        while vb is not None and not vb.table_at_rest():
            assert time.monotonic() < deadline, "the table did not come to rest"
            time.sleep(0.1)
    return check


add(
    handled("the link hangs up mid-run", "modbus", HARDWARE_RUN, "aborted, 0/1 steps", "tcp://127.0.0.1:{port}", code=1,
            setup=table_lost("close"), check=aborted_by("tcp://127.0.0.1:{port}"), timeout=30),
    handled("exceptions mid-run", "modbus", HARDWARE_RUN, "aborted, 0/1 steps", "Modbus exception 4", code=1,
            setup=table_lost("exception"), check=aborted_by("Modbus exception 4"), timeout=30),
    handled("garbage mid-run", "modbus", HARDWARE_RUN, "aborted, 0/1 steps", "tcp://127.0.0.1:{port}", code=1,
            setup=table_lost("garbage"), check=aborted_by("tcp://127.0.0.1:{port}"), timeout=30),
)


# -- STIM300 byte streams -------------------------------------------------------------------------

def datagrams(n: int, ident: int = 0x93, corrupt: bool = False, crlf: bool = False) -> bytes:
    """``n`` STIM300 datagrams of a unit at rest, z up (optionally each with one byte flipped, or followed by CR LF)."""
    import numpy as np

    from drivers.imu import stim300_format as fmt

    lay = fmt.layout(ident)
    values = {"gyro": np.zeros((n, 3)), "accel": np.tile([0.0, 0.0, 1.0], (n, 1)), "incl": np.tile([0.0, 0.0, 1.0], (n, 1))}
    rows = fmt.encode(lay, np.arange(n), np.full(n, 200.0), values)
    if corrupt:
        rows[:, 5] ^= 0x5A
    return b"".join(r.tobytes() + (b"\r\n" if crlf else b"") for r in rows)


def imu_stream(make: Callable[[], bytes], silent_after: float | None = None, procedure: str = TINY) -> Callable[[Ctx], None]:
    """Setup: ``st.yaml``, the virtual bench's station with its IMU on a pty of ours that sends
    ``make()``'s bytes in real time (about 1000 datagrams a second), looping, until the case ends
    (or ``silent_after`` s)."""
    def setup(c: Ctx) -> None:
        vb = c.fixtures["virtual"]
        master, slave = os.openpty()
        path = os.ttyname(slave)
        stop, data = threading.Event(), make()

        def emit() -> None:
            start, sent, chunk = time.monotonic(), 0, 38 * 10
            while not stop.is_set() and (silent_after is None or time.monotonic() - start < silent_after):
                if data:
                    piece = data[sent % len(data):][:chunk] or data[:chunk]
                    try:
                        os.write(master, piece)
                    except OSError:
                        return
                    sent += len(piece)
                stop.wait(0.01)

        worker = threading.Thread(target=emit, daemon=True)
        worker.start()
        c.cleanups.append(lambda: (stop.set(), worker.join(2), os.close(master), os.close(slave)))
        text = re.sub(r"(stim300:\n\s+port: ).*", lambda m: m.group(1) + path, vb.station_text())
        assert path in text
        (c.t / "st.yaml").write_text(text)
        (c.t / "p.yaml").write_text(procedure)
    return setup


def stim(id, make, *fragments, silent_after=None, **kw) -> Case:
    return handled(id, "stim300", HARDWARE_RUN, *fragments, code=1, setup=imu_stream(make, silent_after, LONG_HOLD if silent_after else TINY),
                   check=aborted_by(*fragments), timeout=30, **kw)


add(
    stim("garbage", lambda: __import__("random").Random(1).randbytes(40_000), "IMU imu1", "baud rate"),
    stim("every datagram's CRC wrong", lambda: datagrams(2000, corrupt=True), "IMU imu1", "no valid 0x93 datagram", "baud rate"),
    stim("CR LF read with termination: false", lambda: datagrams(2000, crlf=True), "IMU imu1",
         "each followed by CR LF, and the station says termination: false; set termination: true"),
    stim("0x91 datagrams where the station says 0x93", lambda: datagrams(2000, ident=0x91), "IMU imu1", "0x91"),
    stim("silence", lambda: b"", "IMU imu1", "sent no sample"),
    stim("a unit that goes silent mid-run", lambda: datagrams(5000), "IMU imu1", "sent no sample", silent_after=1.0),
)


# -- the test -------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def fixtures(tmp_path_factory) -> Iterator[dict]:
    """Made once: runs ``tiny`` (one position), ``calib`` (the quick calibration with 4 s records, no
    analysis yet) and ``reported`` (tiny with its acceptance record), ``csv`` (calib's recording CSV at
    100 Hz, every 10th sample) and ``virtual``, a virtual bench (Modbus TCP table, STIM300 ptys)."""
    from bench.operator import AutoOperator
    from bench.plan import compile_plan
    from bench.procedure import load_procedure
    from bench.recording import write_recording
    from bench.analyze import run_recording
    from bench.runner import run_plan
    from bench.station import load_station

    folder = tmp_path_factory.mktemp("adversarial-fixtures")
    (folder / "tiny.yaml").write_text(TINY)
    (folder / "calib.yaml").write_text(CALIBRATION)
    made = {}
    for name in ("tiny", "calib"):
        outcome = run_plan(compile_plan(load_procedure(folder / f"{name}.yaml"), load_station()), folder / name, AutoOperator(), seed=1)
        assert outcome.result.status == "complete"
        made[name] = outcome.path
    made["reported"] = folder / "reported" / "run.h5"
    made["reported"].parent.mkdir()
    shutil.copyfile(made["tiny"], made["reported"])
    assert main(["report", str(made["reported"])]) == 0
    _, columns = run_recording(made["calib"])
    buffer = io.StringIO()
    write_recording(buffer, *(c[::10] for c in columns))
    made["csv"] = buffer.getvalue()
    from bench.virtual_bench import VirtualBench, VirtualBenchOptions

    with VirtualBench(load_station(), VirtualBenchOptions(port=0, link_dir=str(folder / "links"))) as made["virtual"]:
        yield made


SLOW = {  # the cases over about 1.5 s (real-time runs, calibrations, a subprocess)
    "environment: a disk that fills during bench run", "modbus: garbage mid-run", "modbus: the link hangs up mid-run",
    "modbus: exceptions mid-run", "stim300: a unit that goes silent mid-run", "procedure: nesting 5000 deep",
    "environment: bench analyze on a read-only file system", "environment: analyze --out that is a file",
    "run-file: dut_serials with ../: analyze", "csv: utf-8 bom", "csv: CR LF line ends", "csv: columns reordered, an extra column",
}


def _param(case: Case):
    marks = [pytest.mark.xfail(strict=True, reason=case.xfail)] if case.xfail else []
    name = f"{case.category}: {case.id}"
    marks += [pytest.mark.slow] if name in SLOW else []
    return pytest.param(case, id=name, marks=marks)


@pytest.mark.parametrize("case", [_param(c) for c in CASES])
def test_adversarial(case, tmp_path, fixtures, capsys, monkeypatch):
    run_case(case, tmp_path, fixtures, capsys, monkeypatch)


def test_the_catalogue():
    """At least 150 cases, every category covered, ids unique, every clear error with fragments to find."""
    names = [f"{c.category}: {c.id}" for c in CASES]
    assert len(CASES) >= 150 and len(set(names)) == len(names)
    assert {c.category for c in CASES} == set(CATEGORIES)
    assert all(c.fragments for c in CASES if c.kind == ERROR)
    assert SLOW <= set(names)
