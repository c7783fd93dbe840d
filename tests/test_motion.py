"""Simulated axis motion: time-optimal profiles within limits, continuous servo response."""

import math

import numpy as np
import pytest

from analysis.motion_profile import Servo, duration, plan_move, plan_rate
from drivers.sim.motion import AxisMotion


def integrate(x0, v0, pieces):
    x, v = x0, v0
    peak = abs(v0)
    for t, a in pieces:
        # peak speed within the piece is at an end (constant acceleration)
        x += v * t + 0.5 * a * t * t
        v += a * t
        peak = max(peak, abs(v))
    return x, v, peak


@pytest.mark.parametrize("seed", range(40))
def test_moves_end_at_rest_on_target_within_limits(seed):
    rng = np.random.default_rng(seed)
    x0, target = rng.uniform(-4, 4, 2)
    v_max, a_max = rng.uniform(0.5, 5), rng.uniform(0.5, 10)
    v0 = rng.uniform(-1.5, 1.5) * v_max
    pieces = plan_move(x0, v0, target, v_max, a_max)
    x, v, peak = integrate(x0, v0, pieces)
    assert x == pytest.approx(target, abs=1e-9)
    assert v == pytest.approx(0.0, abs=1e-9)
    assert all(abs(a) <= a_max + 1e-12 for _, a in pieces)
    assert peak <= max(v_max, abs(v0)) + 1e-9


def test_move_from_rest_is_time_optimal():
    # triangular: t = 2 sqrt(D / a); trapezoidal: t = D / v + v / a
    assert duration(plan_move(0, 0, 1.0, 10.0, 4.0)) == pytest.approx(2 * math.sqrt(1.0 / 4.0))
    assert duration(plan_move(0, 0, 10.0, 2.0, 4.0)) == pytest.approx(10.0 / 2.0 + 2.0 / 4.0)
    assert plan_move(1.0, 0.0, 1.0, 1.0, 1.0) == []


def test_rate_ramp():
    assert plan_rate(0.0, 2.0, 4.0) == [(0.5, 4.0)]
    assert plan_rate(2.0, -2.0, 4.0) == [(1.0, -4.0)]


def test_servo_response_is_continuous_and_settles_on_target():
    servo = Servo(2 * math.pi * 8, 0.6)
    axis = AxisMotion(servo, continuous=False)
    axis.command_position(0.0, 1.0, 2.0, 5.0)
    t = np.linspace(0, 3, 300001)
    x, v, a = axis.evaluate(t)
    dt = t[1] - t[0]
    assert np.max(np.abs(np.diff(x))) < 2.5 * dt  # no jumps at breakpoints
    assert np.allclose(np.gradient(x, dt)[1:-1], v[1:-1], atol=1e-4)
    assert np.allclose(np.gradient(v, dt)[1:-1], a[1:-1], atol=1e-2)
    assert x[-1] == pytest.approx(1.0, abs=1e-12) and v[-1] == pytest.approx(0, abs=1e-12)
    end = axis.profile_end
    ring = np.abs(x[t > end] - 1.0)
    assert ring.max() > 1e-5  # the axis does ring after stopping
    assert servo.settle_time(5.0, 1e-6) > 0
    assert np.all(ring[t[t > end] - end > servo.settle_time(5.0, 1e-6)] < 1e-6)


def test_continuous_axis_takes_the_short_way():
    axis = AxisMotion(Servo(), continuous=True)
    axis.command_position(0.0, math.radians(350), 10.0, 10.0)
    assert axis.target == pytest.approx(math.radians(-10))


def test_rate_mode_reaches_the_rate_exactly():
    axis = AxisMotion(Servo(), continuous=True)
    axis.command_rate(0.0, 3.0, 6.0)
    x, v, a = axis.evaluate(np.array([5.0, 6.0]))
    assert v == pytest.approx([3.0, 3.0], abs=1e-12) and a == pytest.approx([0, 0], abs=1e-12)
    assert x[1] - x[0] == pytest.approx(3.0, abs=1e-12)
    axis.command_stop(6.0, 6.0)
    x, v, _ = axis.evaluate(np.array([20.0]))
    assert v[0] == pytest.approx(0.0, abs=1e-12)
