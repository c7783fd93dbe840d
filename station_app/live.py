"""What the station screen shows of a run, as it happens.

:class:`Hub` holds the screen's state (the run, its steps, the last minutes
of plotted points, link counters, faults, the open prompt, the outcome) and
hands every change, as a small JSON-ready message, to each connected
browser's queue (server-sent events, station_app/app.py). A browser that
connects mid-run is sent the state first, so it shows the run as it stands.

:class:`ScreenFeed` is the run's event subscriber (bench/events.py) that
feeds it, in the run's thread: samples are decimated for display to one
point per :data:`DISPLAY_S` of bench time per series (block means; table
rate in deg/s, gyro in deg/s, accelerometer in m/s^2, each in its sensor's
frame; table angles as the mean direction, deg in [-180, 180)) and sent every
:data:`SEND_EVERY_S` of wall time at most, so that
a 1 kHz IMU costs the page 20 points a second per series, never a thousand;
a sample waits at most the rest of its bucket and one send interval
(measured: tests/benchmarks/station_latency.py, docs/station-app.md).
"""

from __future__ import annotations

import asyncio
import math
import threading
import time
from collections import deque

import numpy as np

from bench.events import (Event, Fault, ImuBlock, LinkStatistics, RunFinished, RunOpened, StepFinished, StepStarted,
                          TableBlock)

DISPLAY_S = 0.05  # bench time per plotted point
SEND_EVERY_S = 0.05  # wall time between point messages at most
KEPT_POINTS = 6000  # per series, for a browser that connects mid-run (5 min of bench time)
QUEUE_LIMIT = 2000  # messages waiting for one browser; a browser that falls further behind is sent the state anew
_DEG = 180.0 / math.pi


class Hub:
    """The screen's state and the browsers following it (thread-safe: the run's thread publishes, the server's loop reads)."""

    def __init__(self):
        self._lock = threading.Lock()
        self._listeners: set[tuple[asyncio.AbstractEventLoop, asyncio.Queue]] = set()
        self.state: dict = {"phase": "idle"}
        self.points: dict[str, deque] = {}

    # -- the run's side -------------------------------------------------------------------------
    def reset(self, state: dict) -> None:
        with self._lock:
            self.state = state
            self.points = {}
        self._send({"type": "state", "state": self.snapshot()})

    def update(self, message: dict, **state) -> None:
        """Change the state by ``state`` and send ``message``."""
        with self._lock:
            self.state.update(state)
        self._send(message)

    def step(self, index: int, **fields) -> None:
        with self._lock:
            steps = self.state.get("steps", [])
            if 0 <= index < len(steps):
                steps[index].update(fields)
        self._send({"type": "step", "index": index, **fields})

    def add_points(self, series: dict[str, list[list[float]]], arrived: float) -> None:
        """``series``: name -> rows of [bench time, values...]; ``arrived``: the wall time (epoch s)
        the oldest sample among them reached the server (the page measures the delay from it: the
        longest any sample shown waited)."""
        with self._lock:
            for name, rows in series.items():
                self.points.setdefault(name, deque(maxlen=KEPT_POINTS)).extend(rows)
        self._send({"type": "points", "series": series, "arrived": arrived})

    # -- the browsers' side ---------------------------------------------------------------------
    def snapshot(self) -> dict:
        with self._lock:
            return {**self.state, "points": {k: list(v) for k, v in self.points.items()}}

    def listen(self) -> asyncio.Queue:
        """A queue of messages for one browser (call from the server's loop), the state first."""
        queue: asyncio.Queue = asyncio.Queue()
        with self._lock:
            self._listeners.add((asyncio.get_running_loop(), queue))
        queue.put_nowait({"type": "state", "state": self.snapshot()})
        return queue

    def leave(self, queue: asyncio.Queue) -> None:
        with self._lock:
            self._listeners = {(loop, q) for loop, q in self._listeners if q is not queue}

    def _send(self, message: dict) -> None:
        with self._lock:
            listeners = list(self._listeners)
        for loop, queue in listeners:
            try:
                loop.call_soon_threadsafe(_offer, queue, message, self)
            except RuntimeError:  # that loop is closed: the server is stopping
                pass


def _offer(queue: asyncio.Queue, message: dict, hub: Hub) -> None:
    if queue.qsize() >= QUEUE_LIMIT:  # a browser this far behind gets the state instead of the backlog
        while not queue.empty():
            queue.get_nowait()
        message = {"type": "state", "state": hub.snapshot()}
    queue.put_nowait(message)


class ScreenFeed:
    """The run's event subscriber that feeds :class:`Hub` (see the module docstring)."""

    def __init__(self, hub: Hub):
        self.hub = hub
        self._sums: dict[str, list] = {}  # series -> [bucket index, count, sum vector]
        self._pending: dict[str, list] = {}
        self._sent = time.monotonic()
        self._oldest = math.inf  # wall time the oldest sample among the pending points arrived

    def __call__(self, event: Event) -> None:
        match event:
            case TableBlock(states=states):
                if len(states):
                    self._add("table rate", states.time, states.rate * _DEG)
                    # an angle's bucket mean is circular (a turning axis wraps); shown in [-180, 180) deg
                    self._add("table angle", states.time, np.hstack([np.cos(states.angle), np.sin(states.angle)]),
                              circular=True)
            case ImuBlock(imu=imu, samples=samples):
                if len(samples):
                    self._add(f"{imu} gyro", samples.time, samples.gyro * _DEG)
                    self._add(f"{imu} accel", samples.time, samples.accel)
            case StepStarted(step=step, t=t, stored=stored):
                self.hub.step(step.index, status="stored" if stored else "running", t_start=t)
                self.hub.update({"type": "current", "index": step.index, "t": t}, current=step.index, t=t)
            case StepFinished(index=index, status=status, t=t):
                self._flush()
                self.hub.step(index, status=status, t_end=t)
            case LinkStatistics(counters=counters):
                self.hub.update({"type": "links", "counters": counters}, links=counters)
            case Fault(reason=reason, stopped_by=by):
                self.hub.update({"type": "fault", "reason": reason, "stopped_by": by},
                                faults=self.hub.state.get("faults", []) + [reason])
            case RunOpened(run_id=run_id):
                self.hub.update({"type": "opened", "run_id": run_id}, run_id=run_id)
            case RunFinished(status=status, reason=reason, table_stopped=stopped):
                self._flush()
                self.hub.update({"type": "finished", "status": status, "reason": reason, "table_stopped": stopped},
                                run_status=status, reason=reason, phase="analysing")

    def _add(self, name: str, times: np.ndarray, values: np.ndarray, circular: bool = False) -> None:
        """Block means per DISPLAY_S bucket of bench time; a bucket is sent once the next one begins,
        stamped with the wall time its first sample reached this process. ``circular``: ``values``
        are the cosines then the sines of angles, and a bucket's point is its mean direction in deg."""
        now = time.time()
        buckets = np.floor(times / DISPLAY_S).astype(np.int64)
        rows = []
        current = self._sums.get(name)  # [bucket, count, sum, wall time of its first sample]
        starts = np.flatnonzero(np.diff(buckets, prepend=buckets[0] - 1))
        ends = np.append(starts[1:], len(buckets))
        for lo, hi in zip(starts, ends):
            b = int(buckets[lo])
            total = values[lo:hi].sum(axis=0)
            if current is not None and current[0] == b:
                current[1] += hi - lo
                current[2] = current[2] + total
                continue
            if current is not None:
                rows.append(current)
            current = [b, hi - lo, total, now]
        self._sums[name] = current
        if rows:
            self._oldest = min([self._oldest, *(r[3] for r in rows)])
            means = [r[2] / r[1] for r in rows]
            if circular:
                means = [np.degrees(np.arctan2(m[len(m) // 2:], m[:len(m) // 2])) for m in means]
            self._pending.setdefault(name, []).extend(
                [round((r[0] + 0.5) * DISPLAY_S, 4)] + [round(float(v), 6) for v in m] for r, m in zip(rows, means))
        if time.monotonic() - self._sent >= SEND_EVERY_S:
            self._flush()

    def _flush(self) -> None:
        if self._pending:
            self.hub.add_points(self._pending, self._oldest)
            self._pending, self._oldest = {}, math.inf
        self._sent = time.monotonic()
