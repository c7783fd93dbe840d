"""Progress of a run on the terminal: a bar with the step and an ETA when the
output is a terminal, one log line per step otherwise. A subscriber of the
run's events (:mod:`bench.events`)."""

from __future__ import annotations

import logging
import sys
import time

from bench.events import Event, RunFinished, StepStarted, TableBlock

log = logging.getLogger("bench")


def _clock(seconds: float) -> str:
    seconds = max(0, int(round(seconds)))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


def _ordinal(n: int) -> str:
    suffix = "th" if 10 <= n % 100 <= 20 else {1: "st", 2: "nd", 3: "rd"}.get(n % 10, "th")
    return f"{n}{suffix}"


def step_number(index: int, n_steps: int) -> str:
    """How every message names a step: by its plan index, 0-based as in ``bench
    plan``, ``bench show`` and the run file, with its place in the plan, e.g.
    ``step 5 (the 6th of 90)``."""
    return f"step {index} (the {_ordinal(index + 1)} of {n_steps})"


class Progress:
    """``estimated`` is the plan's duration in run time (s)."""

    def __init__(self, n_steps: int, estimated: float, stream=None, enabled: bool = True):
        self.n_steps = n_steps
        self.estimated = max(estimated, 1e-9)
        self.stream = stream or sys.stderr
        self.bar = enabled and hasattr(self.stream, "isatty") and self.stream.isatty()
        self.enabled = enabled
        self.wall0 = time.monotonic()
        self._last_draw = 0.0
        self.step_label = ""
        self.done_before = 0.0  # estimated run time of the steps already finished
        self._step_t0, self._step_estimate = 0.0, 0.0

    def __call__(self, event: Event) -> None:
        match event:
            case StepStarted(step=step, t=t, stored=stored):
                self._step_t0, self._step_estimate = t, step.estimated_duration
                self.step(step.index, step.name, step.estimated_start, stored)
            case TableBlock(states=states):
                self.update(float(states.time[-1]) - self._step_t0, self._step_estimate)
            case RunFinished():
                self.close()

    def step(self, index: int, name: str, estimated_start: float, stored: bool = False) -> None:
        """Step ``index`` begins; ``stored``: a resumed simulated run re-simulates
        a step the file already holds (and keeps nothing of it)."""
        label = f"{step_number(index, self.n_steps)} {name}"
        self.step_label = f"re-simulating {label} (stored)" if stored else label
        self.done_before = estimated_start
        if self.enabled and not self.bar:
            log.info("%s", self.step_label)

    def update(self, run_time_in_step: float, estimated_step: float) -> None:
        if not self.bar:
            return
        now = time.monotonic()
        if now - self._last_draw < 0.1:
            return
        self._last_draw = now
        done = min(self.done_before + min(run_time_in_step, estimated_step), self.estimated)
        fraction = done / self.estimated
        wall = now - self.wall0
        eta = wall / fraction * (1 - fraction) if fraction > 0.001 else float("nan")
        width = 24
        filled = int(round(fraction * width))
        eta_text = _clock(eta) if eta == eta else "--:--"
        line = (f"\r[{'#' * filled}{'.' * (width - filled)}] {fraction:4.0%} {self.step_label[:56]:<56} "
                f"run {_clock(done)}/{_clock(self.estimated)}  ETA {eta_text}")
        self.stream.write(line)
        self.stream.flush()

    def close(self) -> None:
        if self.bar:
            self.stream.write("\n")
            self.stream.flush()
