"""The work after a run, in a process forked before it.

A simulated run keeps one core busy; the analyses and the report after it
first import scipy.optimize, matplotlib, Jinja2 and the analysis and report
modules: 0.34-0.38 s for a calibration (measured 2026-12-21 on the 2-core development machine,
docs/simulation.md#speed). A helper forked before the run imports them on
the other core meanwhile and is handed the run's outcome when it ends, so
the analyses start at once.

What stays as it was: the run itself is this process's (the sequencer, the
table, the run file; a kill of this process is a kill of the run). The
helper ignores Ctrl-C until it is handed its work (a Ctrl-C during the run
is the run's); then it handles it as the CLI does, and this process waits
for it whatever is pressed and ends with its exit code. If this process
dies (kill -9 included), the kernel kills the helper too (Linux's parent-
death signal), as a single process would have died. Where no helper can
be had (no fork on this platform, no process left), or it died before it
was handed anything, :meth:`PostRun.hand_over` says so and the caller does
the work itself.
"""

from __future__ import annotations

import importlib
import multiprocessing
import os
import signal
import sys
from typing import Callable

from common.process import die_with_parent, exit_now

SIGNALLED = 3  # the exit code when the helper was killed by a signal: the CLI's internal-error code
INTERRUPTED = 130  # Ctrl-C, as a shell counts it


class PostRun:
    """A helper process that imports ``modules`` now and runs ``work(value)``
    (returning an exit code) once :meth:`hand_over` gives it ``value``."""

    def __init__(self, work: Callable[[object], int], modules: tuple[str, ...]):
        self._process = None
        if not sys.platform.startswith("linux"):  # fork is only safe enough there
            return
        context = multiprocessing.get_context("fork")
        receive, self._send = context.Pipe(duplex=False)
        sys.stdout.flush()
        sys.stderr.flush()
        try:
            # not a daemon: the helper forks again to draw the report's figures
            self._process = context.Process(target=_helper, args=(os.getpid(), receive, self._send, work, modules),
                                            name="bench-post-run")
            self._process.start()
        except OSError:  # no process to be had: the work is done here
            self._process = None
            self._send.close()
        receive.close()

    @property
    def pid(self) -> int | None:
        """The helper's process id (None without one)."""
        return None if self._process is None else self._process.pid

    def hand_over(self, value) -> int | None:
        """Have the helper do its work on ``value`` and wait for it: its exit
        code, or None when there is no helper to do it (the caller does it)."""
        if self._process is None:
            return None
        sys.stdout.flush()
        sys.stderr.flush()
        # from here on a Ctrl-C is the helper's, and it says how it ended (this is called from the main thread)
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
        try:
            try:
                self._send.send(value)
            except (OSError, ValueError):  # the helper is gone
                self.cancel()
                return None
            self._send.close()
            self._process.join()
        finally:
            signal.signal(signal.SIGINT, previous)
        code = self._process.exitcode
        self._process = None
        return code if code >= 0 else SIGNALLED

    def cancel(self) -> None:
        """No work for the helper: it exits."""
        if self._process is not None:
            self._send.close()
            self._process.join()
            self._process = None


def _helper(parent: int, receive, send, work: Callable[[object], int], modules: tuple[str, ...]) -> None:
    die_with_parent(parent)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    send.close()  # this end is the parent's: with it closed here too, a parent gone reads as the end
    for name in modules:
        importlib.import_module(name)
    try:
        value = receive.recv()
    except EOFError:  # no work: the run ended otherwise, or its process died
        os._exit(0)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        code = work(value)
    except KeyboardInterrupt:  # before ``work`` could catch it itself: no traceback, the usual code
        code = INTERRUPTED
    exit_now(code)
