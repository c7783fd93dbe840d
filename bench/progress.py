"""Progress on the terminal, for the commands that take a while.

On a terminal, ONE live line drawn by tqdm on stderr (stdout carries the
results users pipe): the step or phase, done/total, elapsed wall time and an
ETA, redrawn at most every ``MININTERVAL`` seconds, and closed with a newline
when the work ends (completed, faulted, interrupted or failed) so that what
is printed next starts on a fresh line; log messages meanwhile are printed
above it. Without a terminal (a pipe, CI, ``TERM=dumb``) the same progress
as plain log lines: one per step of a run, one per phase of an analysis.
With ``-q`` (``enabled=False``) nothing.

- :class:`Progress` follows a run: a subscriber of the run's events
  (:mod:`bench.events`), used by ``bench run``, ``bench run --resume`` and
  ``bench replay``.
- :class:`Phases` follows an analysis (``bench analyze``, ``bench noise``,
  ``bench export``): the code that does the work names its phases and counts
  what it has done; ``Phases.silent()`` (the default of those functions)
  shows nothing.
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
import threading
import time
from typing import TYPE_CHECKING

from tqdm import tqdm

if TYPE_CHECKING:
    from bench.events import Event

log = logging.getLogger("bench")

MININTERVAL = 0.1  # s: the line is redrawn at most this often
TICK = 1.0  # s: a phase's line is redrawn at least this often (its elapsed time goes on)


def is_terminal(stream) -> bool:
    """Whether ``stream`` is a terminal that can redraw a line: ``isatty()``,
    and not one that says it is dumb (``TERM=dumb``: Emacs shells, some CI
    consoles)."""
    try:
        tty = bool(stream.isatty())
    except (AttributeError, ValueError):  # no isatty, or a closed stream
        return False
    return tty and os.environ.get("TERM") != "dumb"


def _ordinal(n: int) -> str:
    suffix = "th" if 10 <= n % 100 <= 20 else {1: "st", 2: "nd", 3: "rd"}.get(n % 10, "th")
    return f"{n}{suffix}"


def step_number(index: int, n_steps: int) -> str:
    """How every message names a step: by its plan index, 0-based as in ``bench
    plan``, ``bench show`` and the run file, with its place in the plan, e.g.
    ``step 5 (the 6th of 90)``."""
    return f"step {index} (the {_ordinal(index + 1)} of {n_steps})"


class _Line(tqdm):
    """tqdm's line with bench's fields for ``bar_format``: ``{wall}``, the wall
    time since the line was made (tqdm's ``{elapsed}`` restarts with each
    count), and whatever is in ``fields``."""

    monitor_interval = 0  # no monitor thread: miniters are fixed (0), tqdm's mininterval alone paces the redraws

    def __init__(self, stream, bar_format: str, total=None, fields: dict[str, str] | None = None, **kw):
        self.fields = dict(fields or {})
        self.wall0 = time.monotonic()
        super().__init__(file=stream, total=total, bar_format=bar_format, mininterval=MININTERVAL, miniters=0,
                         smoothing=0, dynamic_ncols=True, leave=True, disable=False, **kw)

    @property
    def format_dict(self):
        d = super().format_dict
        if not d.get("ncols"):  # a terminal that gives no width (a new pty): no trimming rather than tqdm's own layout
            d["ncols"] = None
        d["wall"] = self.format_interval(time.monotonic() - self.wall0)
        d.update(self.fields)
        return d


class _Redirect:
    """While a line is drawn, log records go through tqdm.write: printed above
    the line, which is then drawn again, rather than into it."""

    def __init__(self):
        from tqdm.contrib.logging import logging_redirect_tqdm  # only with a terminal: it imports asyncio (30 ms)

        self._stack = contextlib.ExitStack()
        self._stack.enter_context(logging_redirect_tqdm(tqdm_class=_Line))

    def close(self) -> None:
        self._stack.close()


def _end(line: _Line | None, redirect: _Redirect | None) -> None:
    """Close a line (its last state and a newline) and then its log redirection; nothing without a line."""
    if line is not None:
        try:
            line.close()
        finally:
            redirect.close()


class Progress:
    """The progress of a run, from its events. ``estimated`` is the plan's
    duration in run time (s); the fraction done is measured by it (a step
    counts up to its estimated duration). ``stream`` defaults to stderr."""

    FORMAT = "{percentage:3.0f}%|{bar:20}| run {run_done}/{run_total}  elapsed {wall}  ETA {remaining}  {desc}"

    def __init__(self, n_steps: int, estimated: float, stream=None, enabled: bool = True):
        self.n_steps = n_steps
        self.estimated = max(estimated, 1e-9)
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.terminal = enabled and is_terminal(self.stream)
        self.step_label = ""
        self.done_before = 0.0  # estimated run time of the steps already finished
        self._step_t0, self._step_estimate = 0.0, 0.0
        self.line: _Line | None = None
        self._redirect: _Redirect | None = None
        if self.terminal:
            self.line = _Line(self.stream, self.FORMAT, total=self.estimated,
                              fields={"run_done": _Line.format_interval(0), "run_total": _Line.format_interval(self.estimated)})
            self._redirect = _Redirect()

    def __call__(self, event: Event) -> None:
        # here, not at the top: the analyses import this module for Phases, and need none of the run's types
        from bench.events import RunFinished, StepStarted, TableBlock

        match event:
            case StepStarted(step=step, t=t, stored=stored):
                self._step_t0, self._step_estimate = t, step.estimated_duration
                self.step(step.index, step.name, step.estimated_start, stored)
            case TableBlock(states=states):
                self.update(float(states.time[-1]) - self._step_t0, self._step_estimate)
            case RunFinished(status=status):
                if status == "complete" and self.line is not None:
                    self._advance(self.estimated)  # every step done: the last one may have ended short of its estimate
                self.close()

    def step(self, index: int, name: str, estimated_start: float, stored: bool = False) -> None:
        """Step ``index`` begins; ``stored``: a resumed simulated run re-simulates
        a step the file already holds (and keeps nothing of it)."""
        label = f"{step_number(index, self.n_steps)} {name}"
        self.step_label = f"re-simulating {label} (stored)" if stored else label
        self.done_before = estimated_start
        if self.line is not None:
            self.line.set_description_str(self.step_label, refresh=False)  # drawn with the step's first progress
            self._advance(estimated_start)
        elif self.enabled:
            log.info("%s", self.step_label)

    def update(self, run_time_in_step: float, estimated_step: float) -> None:
        """The running step has run ``run_time_in_step`` of its ``estimated_step`` s."""
        if self.line is not None:
            self._advance(self.done_before + min(max(run_time_in_step, 0.0), estimated_step))

    def _advance(self, done: float) -> None:
        line = self.line
        done = min(max(done, line.n), self.estimated)
        line.fields["run_done"] = line.format_interval(done)
        line.update(done - line.n)  # drawn when tqdm's mininterval has passed since the last time

    def close(self) -> None:
        """End the line with its last state and a newline (once; later calls do nothing)."""
        line, self.line = self.line, None
        _end(line, self._redirect)


class Phases:
    """The progress of an analysis, phase by phase.

    ``phase(label)`` says what is being done now (on a terminal the line shows
    it, in a pipe it is logged); ``count(total, unit)`` starts counting the
    ``total`` units of what follows (channels, steps, samples) so that the line
    shows done/total, a bar and an ETA; ``advance(n)`` counts n of them done;
    ``show(label)`` changes the label on the terminal only (the step being
    read, say), not worth a log line of its own. A thread redraws the line
    when it has changed (at most every ``MININTERVAL``) and every ``TICK``
    otherwise, so that it stays live through a long computation. Use it as a
    context manager, or call ``close()``."""

    COUNTED = "{percentage:3.0f}%|{bar:20}| {n_fmt}/{total_fmt} {unit}  elapsed {wall}  ETA {remaining}  {desc}"
    COUNTED_RATE = "{percentage:3.0f}%|{bar:20}| {n_fmt}/{total_fmt} {unit}  {rate_fmt}  elapsed {wall}  ETA {remaining}  {desc}"
    UNCOUNTED = "elapsed {wall}  {desc}"

    def __init__(self, stream=None, enabled: bool = True):
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.terminal = enabled and is_terminal(self.stream)
        self.label = ""
        self.total: int | None = None
        self.unit = ""
        self.done = 0
        self._logged: int | None = None  # the count in the last log line (a pipe's lines repeat it only when it changed)
        self._lock = threading.Lock()
        self._changed = threading.Event()
        self._stop = threading.Event()
        self.line: _Line | None = None
        self._redirect: _Redirect | None = None
        self._thread: threading.Thread | None = None
        if self.terminal:
            self.line = _Line(self.stream, self.UNCOUNTED)
            self._redirect = _Redirect()
            self._thread = threading.Thread(target=self._redraw, name="bench-progress", daemon=True)
            self._thread.start()

    @classmethod
    def silent(cls) -> Phases:
        return cls(enabled=False)

    def __enter__(self) -> Phases:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def phase(self, label: str) -> None:
        """What is being done now."""
        self.label = label
        if self.line is not None:
            self._set(lambda line: line.set_description_str(label, refresh=False))
        elif self.enabled:
            counted = self.total is not None and self.done not in (0, self._logged)
            log.info("%s", f"{label} ({self.done}/{self.total} {self.unit} done)" if counted else label)
            self._logged = self.done if self.total is not None else None

    def show(self, label: str) -> None:
        """What is being done now, on the terminal only."""
        self.label = label
        if self.line is not None:
            self._set(lambda line: line.set_description_str(label, refresh=False))

    def count(self, total: int, unit: str, rate: bool = False) -> None:
        """Count ``total`` ``unit`` from here (a new count: its own ETA);
        ``rate``: the line shows the units done per second too."""
        self.total, self.unit, self.done, self._logged = int(total), unit, 0, None
        if self.line is not None:
            def start(line: _Line) -> None:
                line.bar_format, line.unit = self.COUNTED_RATE if rate else self.COUNTED, unit
                line.unit_scale = self.total >= 10_000  # 1.65M/7.21M samples; 17/90 steps
                line.reset(total=self.total)  # draws it at once: a count starts a few times per command at most
            self._set(start)

    def advance(self, n: int = 1) -> None:
        """``n`` more units of the count are done."""
        self.done += n
        if self.line is not None:
            def add(line: _Line) -> None:
                line.n += n  # drawn by the thread: no draw in the caller's loop
            self._set(add)

    def _set(self, change) -> None:
        with self._lock:
            if self.line is not None:
                change(self.line)
        self._changed.set()

    def _redraw(self) -> None:
        """The thread's loop: redraw on a change (at most every MININTERVAL), else every TICK."""
        last = time.monotonic()
        while True:
            self._changed.wait(TICK)
            wait = MININTERVAL - (time.monotonic() - last)
            if self._stop.is_set() or (wait > 0 and self._stop.wait(wait)):
                return
            self._changed.clear()
            with self._lock:
                if self.line is None:
                    return
                self.line.refresh()
            last = time.monotonic()

    def close(self) -> None:
        """End the line with its last state and a newline (once)."""
        if self._thread is not None:
            self._stop.set()
            self._changed.set()
            self._thread.join()
            self._thread = None
        with self._lock:
            line, self.line = self.line, None
        _end(line, self._redirect)
