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
    chain: AxisChain,
    site: Site,
    mount: np.ndarray,
    lever_arm: np.ndarray,
    angles: np.ndarray,
    rates: np.ndarray,
    accelerations: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """True body-frame angular rate relative to inertial space and specific
    force at each table state: ``(omega rad/s, f m/s^2)``, (N, 3) each.

    ``angles``, ``rates`` (N, n_axes) as recorded; ``mount`` the 3x3 body to
    platform matrix. Without ``accelerations`` the table's angular
    acceleration is taken as zero (the states used are settled plateaus), so
    a lever arm contributes its centripetal term only. The simulated world
    senses through the same function, with the accelerations.

    Neglected, being far below any IMU's resolution on a lab table: Coriolis
    acceleration of the lever arm in the Earth frame (~1e-5 m/s^2) and
    transport rate.
    """
    # ENU to base coordinates (row vectors times the base-to-ENU matrix)
    enu = np.array([[0.0, 0.0, site.gravity], site.earth_rate_enu]) @ chain.base_to_enu().as_matrix()
    (force_p, earth_p), axes = chain.in_platform(angles, enu)  # component-major (3, N)
    omega_p, alpha_p = chain.motion_of_axes(axes, rates, accelerations)
    if np.any(lever_arm):
        # relative to the base: normal gravity already holds the Earth's centrifugal term
        alpha_p = np.zeros_like(omega_p) if alpha_p is None else alpha_p
        force_p = force_p + lever_arm_acceleration(omega_p.T, alpha_p.T, lever_arm).T
    omega_p = omega_p + earth_p
    # body coordinates: v_body = M^T v_platform
    return (mount.T @ omega_p).T, (mount.T @ force_p).T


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
