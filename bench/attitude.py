"""Table axis angles that put an IMU in a requested attitude.

Closed-form inverse kinematics for chains of one to three axes, each along a
basis axis of its parent frame (what rate tables are):

- three axes: an Euler decomposition (scipy) of the full target rotation;
- two axes: Paden-Kahan subproblem 2 brings the IMU's "up" direction to the
  vertical, the azimuth being whatever the chain allows;
- one axis: subproblem 1, possible only when the fixture already holds the
  "up" direction at the right angle to the axis.

When the attitude's ``turn`` is given, a candidate is kept only if it
reproduces the full rotation. Every candidate is moved by whole turns to the
axis ranges and the closest to the previous position wins.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from analysis.kinematics import AxisChain, wrap_angle
from bench.procedure import Attitude
from bench.station import AxisConfig

_UP = np.array([0.0, 0.0, 1.0])
_TOL = 1e-9


def _sp1(w: np.ndarray, p: np.ndarray, q: np.ndarray) -> float:
    """Angle about unit axis ``w`` turning ``p`` onto ``q`` (their components
    along ``w`` being equal)."""
    pp = p - w * np.dot(w, p)
    qq = q - w * np.dot(w, q)
    return math.atan2(np.dot(w, np.cross(pp, qq)), np.dot(pp, qq))


def _sp2(w1: np.ndarray, w2: np.ndarray, p: np.ndarray, q: np.ndarray) -> list[tuple[float, float]]:
    """All (t1, t2) with Rot(w1, t1) Rot(w2, t2) p = q, for unit, non-parallel axes."""
    k = float(np.dot(w1, w2))
    cross = np.cross(w1, w2)
    denom = 1.0 - k * k
    alpha = (np.dot(w1, q) - k * np.dot(w2, p)) / denom
    beta = (np.dot(w2, p) - k * np.dot(w1, q)) / denom
    gamma2 = (np.dot(p, p) - alpha**2 - beta**2 - 2 * alpha * beta * k) / np.dot(cross, cross)
    if gamma2 < -1e-12:
        return []
    g = math.sqrt(max(gamma2, 0.0))
    out = []
    for gamma in ([g, -g] if g > 0 else [0.0]):
        c = alpha * w1 + beta * w2 + gamma * cross
        out.append((_sp1(w1, c, q), _sp1(w2, p, c)))
    return out


def _euler_candidates(chain: AxisChain, target: Rotation) -> list[np.ndarray]:
    letters, signs = [], []
    for axis in chain.axes:
        i = int(np.argmax(np.abs(axis)))
        letters.append("xyz"[i])
        signs.append(math.copysign(1.0, axis[i]))
    seq = "".join(letters).upper()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # gimbal lock: scipy still returns a valid solution
        a, b, c = target.as_euler(seq)
    second = (a + math.pi, -b if seq[0] == seq[2] else math.pi - b, c + math.pi)
    return [np.array([a, b, c]) * signs, np.array(second) * signs]


def _same(a: Rotation, b: Rotation) -> bool:
    return (a.inv() * b).magnitude() < 1e-8


def _fit_to_limits(candidate: np.ndarray, previous: np.ndarray, axes: Sequence[AxisConfig]) -> np.ndarray | str:
    """Move each angle by whole turns next to the previous one within its range;
    returns the angles or the reason none fits."""
    out = np.empty_like(candidate)
    for i, cfg in enumerate(axes):
        if cfg.range is None:  # the table takes the shortest way round
            out[i] = wrap_angle(candidate[i])
            continue
        nearest = previous[i] + wrap_angle(candidate[i] - previous[i])
        lo, hi = cfg.range
        options = [nearest + 2 * math.pi * k for k in range(-2, 3)]
        options = [x for x in options if lo - _TOL <= x <= hi + _TOL]
        if not options:
            return (
                f"axis {cfg.name} would need {math.degrees(nearest):.4f} deg, outside its range "
                f"[{math.degrees(lo):g}, {math.degrees(hi):g}] deg"
            )
        out[i] = min(max(min(options, key=lambda x: abs(x - previous[i])), lo), hi)
    return out


def solve_attitude(
    chain: AxisChain, axes: Sequence[AxisConfig], mount: Rotation, attitude: Attitude, previous: np.ndarray
) -> np.ndarray | str:
    """Table angles (rad, one per axis) giving ``attitude`` to an IMU with body
    to platform rotation ``mount``, or a sentence saying why it is unreachable."""
    platform_target = attitude.body_to_level(attitude.turn or 0.0) * mount.inv()
    up_in_platform = platform_target.inv().apply(_UP)
    if chain.n == 3:
        candidates = _euler_candidates(chain, platform_target)
    elif chain.n == 2:
        candidates = [np.array(c) for c in _sp2(chain.axes[0], chain.axes[1], up_in_platform, _UP)]
    else:
        w = chain.axes[0]
        if abs(np.dot(w, up_in_platform) - np.dot(w, _UP)) > 1e-9:
            candidates = []
        else:
            candidates = [np.array([_sp1(w, up_in_platform, _UP)])]
    if attitude.turn is not None or chain.n == 3:
        candidates = [c for c in candidates if _same(chain.platform_to_base(c)[0], platform_target)]
    else:
        candidates = [c for c in candidates if np.allclose(chain.platform_to_base(c)[0].apply(up_in_platform), _UP, atol=1e-9)]
    if not candidates:
        what = "with this turn" if attitude.turn is not None else "(no table axis can bring that IMU direction up)"
        return f"attitude '{attitude.text}' is not reachable on this {chain.n}-axis table {what}; change the fixture with a prompt step"
    fitted = [_fit_to_limits(c, previous, axes) for c in candidates]
    good = [f for f in fitted if not isinstance(f, str)]
    if not good:
        return f"attitude '{attitude.text}': " + fitted[0]
    return min(good, key=lambda f: float(np.max(np.abs(wrap_angle(f - previous)))))


def aligned_axis(chain: AxisChain, mount: Rotation, angles: np.ndarray, about: np.ndarray) -> tuple[int, float] | None:
    """The table axis along body direction ``about`` at ``angles``, and the
    sign (+1/-1) relating a rate about the body axis to the table axis' rate."""
    in_body = mount.inv().apply(chain.axes_in_platform(angles)[0])
    dots = in_body @ about
    i = int(np.argmax(np.abs(dots)))
    if abs(dots[i]) < math.cos(math.radians(0.1)):
        return None
    return i, math.copysign(1.0, dots[i])
