"""Finding static positions and constant-rate plateaus in a continuous recording.

The paper's processing step 1 ("decomposing position states and angular
rates from test data"), for recordings that do not carry their own steps.
Detection works on the reference columns (what the table did), which are
smooth even when the IMU is noisy, in 0.1 s blocks:

1. consecutive blocks belong to one segment while their mean reference rate
   stays within ``rate_tolerance`` of the segment's first block and, for a
   segment at rest, their mean reference specific force stays within
   ``force_tolerance`` (so a slow tilt is never taken for a position);
2. ``settle`` seconds are cut from the start of every segment (the table
   rings after it stops or reaches rate, and a reference that is the command
   rather than the measured motion does not show it) and one block from the end;
3. a rate plateau is shortened to a whole number of revolutions, when it
   holds one, so that Earth rate and gravity across the axis average out;
4. segments shorter than ``min_duration`` after trimming, or left with
   fewer than two samples, are dropped (never one of non-positive length).

A segment is static when its mean reference rate is below ``static_rate``
(Earth rate is 0.004 deg/s), a rate plateau otherwise. Units SI.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from common.units import STANDARD_GRAVITY

BLOCK = 0.1  # s


@dataclass(frozen=True)
class Segment:
    kind: str  # static | dynamic
    start: float  # s, first sample time kept
    end: float  # s, last sample time kept
    first: int  # index of the first sample kept
    stop: int  # one past the last sample kept
    rate: np.ndarray  # mean reference angular rate, rad/s (3,)

    @property
    def duration(self) -> float:
        return self.end - self.start


def find_segments(
    time: np.ndarray,
    ref_rate: np.ndarray,
    ref_force: np.ndarray,
    rate_tolerance: float = math.radians(0.05),
    force_tolerance: float = 1e-3 * STANDARD_GRAVITY,
    static_rate: float = math.radians(0.1),
    settle: float = 1.0,
    min_duration: float = 2.0,
) -> list[Segment]:
    """Static and constant-rate segments of a recording sampled at ``time`` (n,),
    with reference rate and specific force (n, 3) in the body frame."""
    n = len(time)
    if n < 2:
        return []
    dt = float(np.median(np.diff(time)))
    per_block = max(1, int(round(BLOCK / dt)))
    n_blocks = n // per_block
    edges = np.arange(n_blocks + 1) * per_block
    rate_b = np.add.reduceat(ref_rate[: edges[-1]], edges[:-1], axis=0) / per_block
    force_b = np.add.reduceat(ref_force[: edges[-1]], edges[:-1], axis=0) / per_block
    # Within a block the reference must itself be steady, or the block is a transition.
    spread = np.maximum.reduceat(ref_rate[: edges[-1]], edges[:-1], axis=0) - np.minimum.reduceat(ref_rate[: edges[-1]], edges[:-1], axis=0)
    steady = np.all(spread <= rate_tolerance, axis=1)

    segments: list[Segment] = []
    start = 0
    while start < n_blocks:
        if not steady[start]:
            start += 1
            continue
        end = start + 1
        at_rest = np.linalg.norm(rate_b[start]) < static_rate
        while end < n_blocks and steady[end] and np.all(np.abs(rate_b[end] - rate_b[start]) <= rate_tolerance):
            if at_rest and np.any(np.abs(force_b[end] - force_b[start]) > force_tolerance):
                break
            end += 1
        segment = _trim(time, edges[start], edges[end], rate_b[start:end].mean(axis=0), at_rest, settle, min_duration, dt)
        if segment is not None:
            segments.append(segment)
        start = end
    return segments


def _trim(time, first, stop, rate, at_rest, settle, min_duration, dt) -> Segment | None:
    t0 = time[first] + settle
    t1 = time[stop - 1] - BLOCK
    if t1 - t0 < min_duration:
        return None
    if not at_rest:
        period = 2 * math.pi / np.linalg.norm(rate)
        turns = math.floor((t1 - t0 + dt) / period)
        if turns >= 1:
            t1 = t0 + turns * period - dt
    lo = int(np.searchsorted(time, t0, side="left"))
    hi = int(np.searchsorted(time, t1, side="right"))
    if hi - lo < 2:
        return None
    return Segment("static" if at_rest else "dynamic", float(time[lo]), float(time[hi - 1]), lo, hi, rate)
