"""Motion of one simulated table axis, commanded as a table controller is.

Each command starts a reference profile (:mod:`analysis.motion_profile`)
made of constant-acceleration pieces that respects the axis' rate and
acceleration limits. The axis follows its
reference through a second-order servo (natural frequency ``wn``, damping
``zeta``): every step ``da`` of the reference acceleration adds the response

    e(tau) = (da / wn^2) * (D(tau) - 1),  D = exp(-s tau)(cos(wd tau) + s/wd sin(wd tau)),

so the angle, rate and acceleration stay continuous, the axis lags during
acceleration and rings briefly when it stops: that ringing is what the
sequencer's settle tolerance waits out. Units: rad, rad/s, rad/s^2, s.
"""

from __future__ import annotations

import math

import numpy as np

from analysis.kinematics import wrap_angle
from analysis.motion_profile import Pieces, Servo, plan_move, plan_rate


class AxisMotion:
    """Reference profile and servo response of one axis over the whole run.

    Breakpoints are kept for the whole run (a procedure has at most thousands
    of them); evaluation is vectorised over sample times.
    """

    def __init__(self, servo: Servo, continuous: bool, angle: float = 0.0):
        self.servo = servo
        self.continuous = continuous
        # breakpoint k: time, reference angle, rate, and acceleration from then on
        self._t = [-math.inf]
        self._x = [angle]
        self._v = [0.0]
        self._a = [0.0]
        self._arrays: tuple[np.ndarray, ...] | None = None
        self.mode = "position"
        self.target = angle  # position-mode target (unwrapped) or rate-mode rate
        self.profile_end = -math.inf

    # -- reference profile ------------------------------------------------------------------------
    def reference(self, t: float) -> tuple[float, float, float]:
        """Reference angle, rate and acceleration at time ``t``."""
        k = int(np.searchsorted(self._t, t, side="right")) - 1
        dt = t - self._t[k] if k > 0 else 0.0
        a = self._a[k]
        return self._x[k] + self._v[k] * dt + 0.5 * a * dt * dt, self._v[k] + a * dt, a

    def _start(self, t: float, pieces: Pieces) -> float:
        """Replace the profile from ``t`` on with ``pieces``; returns the end time."""
        x, v, _ = self.reference(t)
        keep = int(np.searchsorted(self._t, t, side="right"))
        del self._t[keep:], self._x[keep:], self._v[keep:], self._a[keep:]
        for dt, a in pieces + [(0.0, 0.0)]:
            self._t.append(t)
            self._x.append(x)
            self._v.append(v)
            self._a.append(a)
            x += v * dt + 0.5 * a * dt * dt
            v += a * dt
            t += dt
        if self.mode == "position":
            self._v[-1] = 0.0  # exact rest at the target, not round-off
        self._arrays = None
        return t

    def command_position(self, t: float, target: float, v_max: float, a_max: float) -> None:
        x, v, _ = self.reference(t)
        if self.continuous:  # shortest way from where the axis would stop
            stop = x + v * abs(v) / (2 * a_max)
            target = stop + float(wrap_angle(target - stop))
        self.mode, self.target = "position", target
        self.profile_end = self._start(t, plan_move(x, v, target, v_max, a_max))
        self._x[-1] = target

    def command_rate(self, t: float, rate: float, acceleration: float) -> None:
        _, v, _ = self.reference(t)
        self.mode, self.target = "rate", rate
        self.profile_end = self._start(t, plan_rate(v, rate, acceleration))

    def command_stop(self, t: float, a_max: float) -> None:
        x, v, _ = self.reference(t)
        pieces = [(abs(v) / a_max, -math.copysign(a_max, v))] if v else []
        self.mode = "position"
        self.profile_end = self._start(t, pieces)
        self.target = self._x[-1]

    # -- evaluation -------------------------------------------------------------------------------
    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Actual (servo-following) angle, rate and acceleration at sorted times ``t``.

        The angle is unwrapped here; wrapping for display is the table's business.
        """
        if self._arrays is None:
            self._arrays = tuple(np.array(v) for v in (self._t, self._x, self._v, self._a))
        tb, xb, vb, ab = self._arrays
        k = np.searchsorted(tb, t, side="right") - 1
        dt = np.where(k > 0, t - tb[k], 0.0)
        a_ref = ab[k]
        x = xb[k] + vb[k] * dt + 0.5 * a_ref * dt * dt
        v = vb[k] + a_ref * dt
        acc = a_ref.copy()
        s, wd, wn2 = self.servo.sigma, self.servo.wd, self.servo.wn**2
        x -= a_ref / wn2
        # Only acceleration steps of the last ~40 time constants still ring.
        if len(t):
            recent = np.nonzero((tb > t[0] - 40.0 / s) & (tb <= t[-1]))[0]
            for j in recent:
                if j == 0:
                    continue
                da = ab[j] - ab[j - 1]
                if da == 0.0:
                    continue
                tau = t - tb[j]
                on = tau >= 0
                tau = np.where(on, tau, 0.0)
                env = np.exp(-s * tau) * on * (da / wn2)
                c, si = np.cos(wd * tau), np.sin(wd * tau)
                x += env * (c + s / wd * si)
                v += env * (-(wn2 / wd) * si)
                acc += env * (-(wn2 / wd) * (wd * c - s * si))
        return x, v, acc
