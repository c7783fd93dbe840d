"""Reference inputs: what an ideal IMU would have sensed during a step.

From the recorded table state, the axis chain, the IMU's mount and lever arm
and the site, the true angular rate (relative to inertial space, Earth rate
included) and specific force in the IMU body frame, and their means over a
step's record window. Frames and units as in :mod:`analysis.kinematics`.

What is averaged over what: a static step's reference is constant, its mean
is the value. A rate step records over whole revolutions of one axis, so the
components of Earth rate and gravity perpendicular to that axis turn once or
more in the body frame and their mean over the window is (nearly) zero; the
mean is nevertheless computed from the recorded table angles, not assumed,
so a window that is not an exact number of turns is still referenced right.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from analysis.earth import Site
from analysis.kinematics import AxisChain, lever_arm_acceleration


@dataclass(frozen=True, eq=False)
class StepReference:
    """Mean reference inputs over one record window, body frame.

    ``omega`` rad/s, ``force`` m/s^2 (3,); ``time`` the window's mid-time, s.
    """

    omega: np.ndarray
    force: np.ndarray
    time: float


def body_inputs(
    chain: AxisChain, site: Site, mount: np.ndarray, lever_arm: np.ndarray, angles: np.ndarray, rates: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """True body-frame angular rate and specific force at each table state.

    ``angles``, ``rates`` (N, n_axes) as recorded; ``mount`` the 3x3 body to
    platform matrix. The table's angular acceleration is taken as zero (the
    states used are settled plateaus), so a lever arm contributes its
    centripetal term only.
    """
    enu_to_platform = np.swapaxes(chain.platform_to_enu_matrix(angles), 1, 2)
    omega_p, _ = chain.motion(angles, rates)
    force_p = enu_to_platform @ np.array([0.0, 0.0, site.gravity])
    if np.any(lever_arm):
        force_p = force_p + lever_arm_acceleration(omega_p, np.zeros_like(omega_p), lever_arm)
    omega_p = omega_p + enu_to_platform @ site.earth_rate_enu
    return omega_p @ mount, force_p @ mount


def step_reference(
    chain: AxisChain,
    site: Site,
    mount: np.ndarray,
    lever_arm: np.ndarray,
    time: np.ndarray,
    angles: np.ndarray,
    rates: np.ndarray,
    window: tuple[float, float],
) -> StepReference:
    """Mean reference over the table states inside ``window`` (start, end) s."""
    inside = (time >= window[0]) & (time <= window[1])
    if not inside.any():
        raise ValueError(f"no table state inside the record window {window[0]:.3f}-{window[1]:.3f} s")
    omega, force = body_inputs(chain, site, mount, lever_arm, angles[inside], rates[inside])
    return StepReference(omega.mean(axis=0), force.mean(axis=0), 0.5 * (window[0] + window[1]))
