"""The simulated world: table motion and the true inputs of every IMU on it.

One :class:`World` holds the clock, the site, the table's axis chain and the
motion of each axis; simulated table and IMU backends are views of it, so that
what the table reports and what the IMUs sense always agree. Units SI.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from analysis.earth import Site
from analysis.kinematics import AxisChain
from analysis.motion_profile import Servo
from analysis.reference import body_inputs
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

    def now(self) -> float:
        return self.clock.now()

    def axis_motion(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Unwrapped angles, rates and accelerations of every axis, each (N, n_axes)."""
        columns = [axis.evaluate(t) for axis in self.axes]
        return tuple(np.column_stack([c[k] for c in columns]) for k in range(3))

    def imu_inputs(self, t: np.ndarray, mount: Rotation, lever_arm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """True angular rate relative to inertial space and specific force of an
        IMU, body frame, at times ``t``: ``(omega rad/s, f m/s^2)``, (N, 3) each
        (:func:`analysis.reference.body_inputs`, with the table's accelerations)."""
        angles, rates, accelerations = self.axis_motion(t)
        n = len(t)
        still = n > 1 and not rates.any() and not accelerations.any() and not (angles != angles[0]).any()  # 14x np.ptp's speed
        if still:  # a table at rest: one evaluation serves the whole block
            angles, rates, accelerations = angles[:1], rates[:1], accelerations[:1]
        omega_b, f_b = body_inputs(self.chain, self.site, mount.as_matrix(), lever_arm, angles, rates, accelerations)
        if still:
            omega_b = np.repeat(omega_b, n, axis=0)
            f_b = np.repeat(f_b, n, axis=0)
        return omega_b, f_b
