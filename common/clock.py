"""Bench clocks: seconds since the run started.

Hardware runs on :class:`RealClock`. The in-process simulation runs on
:class:`VirtualClock`, whose ``sleep`` only advances the time, so that a
45-minute procedure simulates in seconds; simulated devices read the same
clock, so every device agrees on what "now" is.
"""

from __future__ import annotations

import math
import time
from datetime import datetime, timezone
from typing import Protocol


class Clock(Protocol):
    virtual: bool
    tick: float  # how long the sequencer sleeps between polls, s

    def now(self) -> float: ...

    def sleep(self, seconds: float) -> None: ...


class RealClock:
    """``origin`` is the time it starts at: a resumed run continues its file's time."""

    virtual = False

    def __init__(self, tick: float = 0.05, origin: float = 0.0):
        self.tick = tick
        self._t0 = time.monotonic() - origin

    def now(self) -> float:
        return time.monotonic() - self._t0

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)


class PacedClock(RealClock):
    """Real time ``speed`` times faster: a simulated bench shown as it runs
    (the operator station), where :class:`VirtualClock` would be over in
    seconds. The sequencer polls every ``tick`` of bench time, 50 ms of wall time."""

    def __init__(self, speed: float = 1.0):
        if not (math.isfinite(speed) and 0.1 <= speed <= 1000):
            raise ValueError(f"a paced clock's speed {speed!r} is not between 0.1 and 1000")
        super().__init__(tick=0.05 * speed)
        self.speed = speed

    def now(self) -> float:
        return super().now() * self.speed

    def sleep(self, seconds: float) -> None:
        super().sleep(seconds / self.speed)


class VirtualClock:
    virtual = True

    def __init__(self, tick: float = 10.0):
        self.tick = tick
        self._now = 0.0

    def now(self) -> float:
        return self._now

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            self._now += seconds

    def set(self, now: float) -> None:
        """Put the clock at ``now`` (a replay follows the recording's time)."""
        self._now = now


def utc_now() -> str:
    """The wall-clock time now, UTC, ISO 8601 to the millisecond with a ``Z``."""
    return datetime.now(timezone.utc).isoformat(timespec="milliseconds").replace("+00:00", "Z")
