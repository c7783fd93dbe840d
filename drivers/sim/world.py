"""The simulated world: table motion and the true inputs of every IMU on it.

One :class:`World` holds the clock, the site, the table's axis chain and the
motion of each axis; simulated table and IMU backends are views of it, so that
what the table reports and what the IMUs sense always agree. Units SI.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from analysis.earth import Site
from analysis.kinematics import AxisChain, lever_arm_acceleration
from analysis.motion_profile import Servo
from drivers.sim.motion import AxisMotion


class World:
    """Truth model of the bench.

    ``clock`` gives the current time (``now()``, s); ``servo`` the closed-loop
    dynamics of every axis; ``continuous[i]`` whether axis i is on a slip ring.
    """

    def __init__(self, clock, site: Site, chain: AxisChain, continuous: tuple[bool, ...], servo: Servo):
        self.clock = clock
        self.site = site
        self.chain = chain
        self.axes = [AxisMotion(servo, c) for c in continuous]
        self._up_force = np.array([0.0, 0.0, site.gravity])  # specific force at rest, ENU
        self._earth_rate = site.earth_rate_enu

    def now(self) -> float:
        return self.clock.now()

    def axis_motion(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Unwrapped angles, rates and accelerations of every axis, each (N, n_axes)."""
        columns = [axis.evaluate(t) for axis in self.axes]
        return tuple(np.column_stack([c[k] for c in columns]) for k in range(3))

    def imu_inputs(self, t: np.ndarray, mount: Rotation, lever_arm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """True angular rate relative to inertial space and specific force of an
        IMU, body frame, at times ``t``: ``(omega rad/s, f m/s^2)``, (N, 3) each.

        Neglected, being far below any IMU's resolution on a lab table:
        Coriolis acceleration of the lever arm in the Earth frame (~1e-5 m/s^2)
        and transport rate.
        """
        angles, rates, accelerations = self.axis_motion(t)
        n = len(t)
        still = n > 1 and not rates.any() and not accelerations.any() and not np.ptp(angles, axis=0).any()
        if still:  # a table at rest: one evaluation serves the whole block
            angles, rates, accelerations = angles[:1], rates[:1], accelerations[:1]
        enu_to_platform = np.swapaxes(self.chain.platform_to_enu_matrix(angles), 1, 2)
        omega_p, alpha_p = self.chain.motion(angles, rates, accelerations)
        f_p = enu_to_platform @ self._up_force
        if np.any(lever_arm):
            # relative to the base: normal gravity already holds the Earth's centrifugal term
            f_p = f_p + lever_arm_acceleration(omega_p, alpha_p, lever_arm)
        omega_p = omega_p + enu_to_platform @ self._earth_rate
        # body coordinates: v_body = M^T v_platform, i.e. row vectors times M
        m = mount.as_matrix()
        omega_b = omega_p @ m
        f_b = f_p @ m
        if still:
            omega_b = np.repeat(omega_b, n, axis=0)
            f_b = np.repeat(f_b, n, axis=0)
        return omega_b, f_b

