"""Time-optimal motion profiles of a table axis and the settling of its servo.

A profile is a list of constant-acceleration pieces (duration s,
acceleration rad/s^2) that respects the axis' rate and acceleration limits;
:class:`Servo` is the second-order closed loop (natural frequency ``wn``,
damping ``zeta``) an axis follows its profile through, with the times its
ringing takes to settle. The planner estimates step durations with them and
the simulated table moves by them. Units: rad, rad/s, rad/s^2, s. Pure
Python.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

Pieces = list[tuple[float, float]]  # (duration s, acceleration rad/s^2)


def plan_move(x0: float, v0: float, target: float, v_max: float, a_max: float) -> Pieces:
    """Time-optimal pieces from angle ``x0`` at rate ``v0`` to rest at ``target``."""
    pieces: Pieces = []
    d_stop = v0 * abs(v0) / (2.0 * a_max)
    gap = target - x0 - d_stop
    if abs(gap) < 1e-15:
        return [(abs(v0) / a_max, -math.copysign(a_max, v0))] if v0 else []
    s = math.copysign(1.0, gap)
    u = s * v0  # speed towards the target, may be negative
    if u > v_max:  # only above the limit on entry: brake to it first
        t = (u - v_max) / a_max
        pieces.append((t, -s * a_max))
        x0 += v0 * t - 0.5 * s * a_max * t * t
        u = v_max
    distance = s * (target - x0)
    peak = math.sqrt(max(a_max * distance + 0.5 * u * u, 0.0))
    if peak <= v_max:
        pieces += [((peak - u) / a_max, s * a_max), (peak / a_max, -s * a_max)]
    else:
        cruise = (distance - (v_max * v_max - u * u) / (2 * a_max) - v_max * v_max / (2 * a_max)) / v_max
        pieces += [((v_max - u) / a_max, s * a_max), (cruise, 0.0), (v_max / a_max, -s * a_max)]
    return [(t, a) for t, a in pieces if t > 0]


def plan_rate(v0: float, rate: float, acceleration: float) -> Pieces:
    """One constant-acceleration ramp from rate ``v0`` to ``rate``."""
    if rate == v0:
        return []
    return [(abs(rate - v0) / acceleration, math.copysign(acceleration, rate - v0))]


def duration(pieces: Pieces) -> float:
    return sum(t for t, _ in pieces)


@dataclass(frozen=True)
class Servo:
    """Closed-loop dynamics of an axis: natural frequency ``wn`` rad/s, damping ``zeta``."""

    wn: float = 2 * math.pi * 8.0
    zeta: float = 0.6

    @property
    def sigma(self) -> float:
        return self.zeta * self.wn

    @property
    def wd(self) -> float:
        return self.wn * math.sqrt(1.0 - self.zeta**2)

    def settle_time(self, acceleration_step: float, tolerance: float) -> float:
        """Time after a step in acceleration until the ringing stays below ``tolerance`` rad."""
        amplitude = abs(acceleration_step) / self.wn**2 / math.sqrt(1.0 - self.zeta**2)
        return max(0.0, math.log(amplitude / tolerance) / self.sigma) if amplitude > tolerance else 0.0

    def rate_settle_time(self, acceleration_step: float, tolerance: float) -> float:
        """Time after a step in acceleration until the rate ringing stays below ``tolerance`` rad/s."""
        amplitude = abs(acceleration_step) / self.wd
        return math.log(amplitude / tolerance) / self.sigma if amplitude > tolerance else 0.0
