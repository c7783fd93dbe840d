"""The helper process that does a run's analyses and report while the run's
own process waits (bench/postrun.py): its work, its Ctrl-C, its death with
the process that made it."""

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from bench.postrun import PostRun
from tests.conftest import PROCEDURES, ROOT


def _gone(pid: int, within: float = 10.0) -> bool:
    """Whether process ``pid`` has ended (a zombie nobody reaps counts as ended)."""
    deadline = time.monotonic() + within
    while time.monotonic() < deadline:
        try:
            with open(f"/proc/{pid}/status") as f:
                if any(line.startswith("State:") and "Z" in line.split()[1] for line in f):
                    return True
        except FileNotFoundError:
            return True
        time.sleep(0.05)
    return False


def test_the_helper_imports_then_works_on_the_value_it_is_handed(tmp_path):
    sys.modules.pop("tabnanny", None)
    mark = tmp_path / "done"

    def work(value):
        mark.write_text(f"{value} {'tabnanny' in sys.modules} {os.getpid()}")
        return 7

    helper = PostRun(work, ("tabnanny",))
    assert helper.pid not in (None, os.getpid())
    assert helper.hand_over(42) == 7
    value, imported, pid = mark.read_text().split()
    assert value == "42" and imported == "True" and int(pid) != os.getpid()
    assert "tabnanny" not in sys.modules  # imported there, not here


def test_a_cancelled_helper_exits_without_working(tmp_path):
    mark = tmp_path / "done"
    helper = PostRun(lambda value: mark.write_text("worked") or 5, ())
    pid = helper.pid
    helper.cancel()
    assert _gone(pid) and not mark.exists()
    assert helper.hand_over(1) is None  # nothing left to hand over to: the caller does the work


SCRIPT = textwrap.dedent("""
    import os, signal, sys, time
    sys.path.insert(0, {root!r})
    from bench.postrun import PostRun

    def work(value):
        try:
            print("working", flush=True)
            time.sleep(60)
            return 0
        except KeyboardInterrupt:
            print("helper interrupted", flush=True)
            return 130

    helper = PostRun(work, ())
    print("helper", helper.pid, flush=True)
    if sys.argv[1] == "die-before":
        os.kill(os.getpid(), signal.SIGKILL)
    code = helper.hand_over(1)
    print("parent got", code, flush=True)
    sys.exit(code)
""")


def _start(tmp_path, mode: str) -> tuple[subprocess.Popen, int]:
    script = tmp_path / "helper.py"
    script.write_text(SCRIPT.format(root=str(ROOT)))
    p = subprocess.Popen([sys.executable, str(script), mode], stdout=subprocess.PIPE, text=True, start_new_session=True)
    first = p.stdout.readline().split()
    assert first[0] == "helper", first
    return p, int(first[1])


def test_ctrl_c_while_the_helper_works_ends_both_with_the_helpers_code(tmp_path):
    p, _ = _start(tmp_path, "work")
    assert p.stdout.readline().strip() == "working"
    os.killpg(p.pid, signal.SIGINT)  # what a terminal does: the whole foreground group
    rest = p.stdout.read()
    assert p.wait(timeout=30) == 130
    assert "helper interrupted" in rest and "parent got 130" in rest


@pytest.mark.parametrize("mode", ["die-before", "die-while-working"])
def test_the_helper_dies_with_the_runs_process(tmp_path, mode):
    p, helper = _start(tmp_path, mode)
    if mode == "die-while-working":
        assert p.stdout.readline().strip() == "working"
        p.kill()  # kill -9 of the bench process while its helper analyses
    p.wait(timeout=30)
    assert p.returncode == -signal.SIGKILL
    assert _gone(helper), "the helper outlived the process that made it"


@pytest.mark.slow
def test_ctrl_c_during_the_analyses_after_a_run_keeps_the_run_and_says_so(tmp_path):
    """End to end: `bench run` of the 2 h static procedure, Ctrl-C to the
    terminal's group once the run is complete and its noise analysis runs."""
    out = tmp_path / "runs"
    p = subprocess.Popen([sys.executable, "-m", "bench", "run", str(PROCEDURES / "static.yaml"), "--out", str(out), "-q"],
                         cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    line = p.stdout.readline()
    assert "complete, 1/1 steps" in line, line
    time.sleep(0.3)
    os.killpg(p.pid, signal.SIGINT)
    _, stderr = p.communicate(timeout=120)
    assert p.returncode == 130 and "bench: interrupted" in stderr and "Traceback" not in stderr
    from bench.runstore import read_run_info

    (path,) = out.glob("*.h5")
    assert read_run_info(path).status == "complete"  # the run is what it was; only its analysis was stopped
