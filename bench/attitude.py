"""Table axis angles that put an IMU in a requested attitude.

Closed-form inverse kinematics for chains of one to three axes, each along a
basis axis of its parent frame (what rate tables are):

- three axes: an Euler decomposition (scipy) of the full target rotation;
- two axes: Paden-Kahan subproblem 2 brings the IMU's "up" direction to the
  vertical. Where one axis leaves the up direction where it is (a vertical
  outer axis, or an inner axis along the IMU's up direction) that axis is
  free: it takes the requested ``turn``, or stays where it was;
- one axis: subproblem 1, possible only when the fixture already holds the
  "up" direction at the right angle to the axis (a vertical axis is free).

With ``turn`` omitted only the up direction is fixed (the azimuth, and with
it where ``tilt_about`` points, is the table's choice). When ``turn`` is
given a candidate is kept only if it reproduces the full rotation. Every
candidate is moved by whole turns into the axis ranges and the one closest
to the previous position wins.

Tolerances are angles (rad), not differences of dot products: ``TOLERANCE``
is far below any table's positioning resolution and far above rounding.
Subproblem 2's square root turns a rounding error of 1e-16 into 1e-8 rad,
so a discriminant below ``(TOLERANCE / 10)^2`` is taken as zero.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from analysis.kinematics import AxisChain, wrap_angle
from bench.procedure import Attitude
from drivers.table.config import AxisConfig

_UP = np.array([0.0, 0.0, 1.0])
TOLERANCE = 1e-7  # rad (0.02 arcsec)


def _angle_between(a: np.ndarray, b: np.ndarray) -> float:
    """Angle between two vectors, rad, accurate near 0 and pi (unlike acos of a dot product)."""
    return math.atan2(float(np.linalg.norm(np.cross(a, b))), float(np.dot(a, b)))


def _parallel(a: np.ndarray, b: np.ndarray) -> bool:
    return min(_angle_between(a, b), _angle_between(a, -b)) < TOLERANCE


def _sp1(w: np.ndarray, p: np.ndarray, q: np.ndarray) -> float:
    """Angle about unit axis ``w`` turning ``p`` onto ``q`` (their components
    along ``w`` being equal)."""
    pp = p - w * np.dot(w, p)
    qq = q - w * np.dot(w, q)
    return math.atan2(np.dot(w, np.cross(pp, qq)), np.dot(pp, qq))


def _sp1_all(w: np.ndarray, p: np.ndarray, q: np.ndarray) -> list[float]:
    """[the angle of subproblem 1], or [] when no turn about ``w`` takes ``p`` to ``q``."""
    return [_sp1(w, p, q)] if abs(_angle_between(w, p) - _angle_between(w, q)) < TOLERANCE else []


def _sp2(w1: np.ndarray, w2: np.ndarray, p: np.ndarray, q: np.ndarray) -> list[tuple[float, float]]:
    """All (t1, t2) with Rot(w1, t1) Rot(w2, t2) p = q, for unit, non-parallel axes."""
    k = float(np.dot(w1, w2))
    cross = np.cross(w1, w2)
    denom = 1.0 - k * k
    alpha = (np.dot(w1, q) - k * np.dot(w2, p)) / denom
    beta = (np.dot(w2, p) - k * np.dot(w1, q)) / denom
    gamma2 = (np.dot(p, p) - alpha**2 - beta**2 - 2 * alpha * beta * k) / np.dot(cross, cross)
    floor = (TOLERANCE / 10) ** 2
    if gamma2 < -floor:
        return []
    g = math.sqrt(gamma2) if gamma2 > floor else 0.0
    out = []
    for gamma in ([g, -g] if g > 0 else [0.0]):
        c = alpha * w1 + beta * w2 + gamma * cross
        out.append((_sp1(w1, c, q), _sp1(w2, p, c)))
    return out


def _angle_about(w: np.ndarray, rotation: Rotation) -> float:
    """The angle of ``rotation`` about ``w``, for a rotation (nearly) about ``w``."""
    return float(np.dot(rotation.as_rotvec(), w))


def _two_axis_candidates(w1: np.ndarray, w2: np.ndarray, up: np.ndarray, target: Rotation, turn_given: bool,
                         previous: np.ndarray) -> list[np.ndarray]:
    """Angles (outer t1, inner t2) bringing platform direction ``up`` to the vertical."""
    if _parallel(w1, _UP):  # the outer axis turns about the vertical: t2 alone brings up up, t1 is the azimuth
        out = []
        for t2 in _sp1_all(w2, up, _UP):
            t1 = _angle_about(w1, target * Rotation.from_rotvec(w2 * t2).inv()) if turn_given else previous[0]
            out.append(np.array([t1, t2]))
        return out
    if _parallel(w2, up):  # the inner axis lies along the up direction: t1 alone brings it up, t2 is the azimuth
        out = []
        for t1 in _sp1_all(w1, up, _UP):
            t2 = _angle_about(w2, Rotation.from_rotvec(w1 * t1).inv() * target) if turn_given else previous[1]
            out.append(np.array([t1, t2]))
        return out
    return [np.array(c) for c in _sp2(w1, w2, up, _UP)]


def _one_axis_candidates(w: np.ndarray, up: np.ndarray, target: Rotation, turn_given: bool,
                         previous: np.ndarray) -> list[np.ndarray]:
    if _parallel(w, _UP):  # a turntable: up must already be up, the angle is the azimuth
        if _angle_between(up, _UP) >= TOLERANCE:
            return []
        return [np.array([_angle_about(w, target) if turn_given else previous[0]])]
    return [np.array([t]) for t in _sp1_all(w, up, _UP)]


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
    return (a.inv() * b).magnitude() < TOLERANCE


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
        options = [nearest + 2 * math.pi * k for k in range(-10, 11)]
        options = [x for x in options if lo - TOLERANCE <= x <= hi + TOLERANCE]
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
    to platform rotation ``mount``, or a sentence saying why it is unreachable.
    ``previous``: the angles the table holds (rad), which free axes keep."""
    platform_target = attitude.body_to_level(attitude.turn or 0.0) * mount.inv()
    up_in_platform = platform_target.inv().apply(_UP)
    turn_given = attitude.turn is not None
    if chain.n == 3:
        candidates = _euler_candidates(chain, platform_target)
    elif chain.n == 2:
        candidates = _two_axis_candidates(chain.axes[0], chain.axes[1], up_in_platform, platform_target, turn_given, previous)
    else:
        candidates = _one_axis_candidates(chain.axes[0], up_in_platform, platform_target, turn_given, previous)
    if turn_given or chain.n == 3:
        candidates = [c for c in candidates if _same(chain.platform_to_base(c)[0], platform_target)]
    else:
        candidates = [c for c in candidates if _angle_between(chain.platform_to_base(c)[0].apply(up_in_platform), _UP) < TOLERANCE]
    if not candidates:
        what = "with this turn" if turn_given else "(no table axis can bring that IMU direction up)"
        return f"attitude '{attitude.text}' is not reachable on this {chain.n}-axis table {what}; change the fixture with a prompt step"
    fitted = [_fit_to_limits(c, previous, axes) for c in candidates]
    good = [f for f in fitted if not isinstance(f, str)]
    if not good:
        return f"attitude '{attitude.text}': " + fitted[0]
    return min(good, key=lambda f: float(np.max(np.abs(wrap_angle(f - previous)))))


def aligned_axis(chain: AxisChain, mount: Rotation, angles: np.ndarray, about: np.ndarray,
                 continuous: Sequence[bool] = ()) -> tuple[int, float] | None:
    """The table axis along body direction ``about`` at ``angles`` (within
    0.1 deg), and the sign (+1/-1) relating a rate about the body axis to the
    table axis' rate. Where two axes are aligned (a z-x-z chain at middle 0)
    one that is ``continuous`` (a slip ring: it can carry a rate) is chosen."""
    in_body = mount.inv().apply(chain.axes_in_platform(angles)[0])
    dots = in_body @ about
    aligned = [i for i in range(len(dots)) if abs(dots[i]) >= math.cos(math.radians(0.1))]
    if not aligned:
        return None
    i = max(aligned, key=lambda k: (bool(continuous[k]) if k < len(continuous) else False, abs(dots[k])))
    return i, math.copysign(1.0, dots[i])
