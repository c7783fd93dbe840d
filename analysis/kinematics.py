"""Geometry of a rate table's axis chain and of the IMUs mounted on it.

Frames
------
- base: fixed to the table's foundation; z is local Up; at heading 0 it is ENU.
- frame i: carried by table axis i (axis 0 is the outermost). Axis i turns
  frame i relative to frame i-1 about the unit vector ``axes[i]``, which has the
  same coordinates in both frames. The innermost frame is the platform.
- body: the IMU case frame as printed on the unit; the mount rotation takes
  body coordinates to platform coordinates.

All angles in rad, rates in rad/s, accelerations in rad/s^2. Functions take
arrays of shape (N, n_axes) and return arrays over the same N samples.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

BASIS = {"x": np.array([1.0, 0.0, 0.0]), "y": np.array([0.0, 1.0, 0.0]), "z": np.array([0.0, 0.0, 1.0])}


def wrap_angle(angle):
    """Angle(s) wrapped to [-pi, pi), rad."""
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


def skew(v: np.ndarray) -> np.ndarray:
    """The cross-product matrix: ``skew(v) @ u = v x u``, and ``u @ skew(v) = u x v`` for rows ``u``."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def axis_vector(name: str) -> np.ndarray:
    """Unit vector for ``'+x'``, ``'-y'``, ``'z'`` ... (sign optional)."""
    name = name.strip()
    sign = -1.0 if name.startswith("-") else 1.0
    letter = name.lstrip("+-").lower()
    if letter not in BASIS:
        raise ValueError(f"expected an axis such as +x, -y or z, got {name!r}")
    return sign * BASIS[letter]


@dataclass(frozen=True, eq=False)
class AxisChain:
    """Table axes from the base outwards, and the base's heading.

    ``axes`` (n, 3): unit rotation axis of each table axis in its parent frame.
    ``heading``: azimuth of the base y axis clockwise from true North, rad.
    """

    names: tuple[str, ...]
    axes: np.ndarray
    heading: float = 0.0

    @property
    def n(self) -> int:
        return len(self.names)

    def base_to_enu(self) -> Rotation:
        # A clockwise turn seen from above is a negative rotation about Up.
        return Rotation.from_rotvec([0.0, 0.0, -self.heading])

    def _axis_matrices(self, angles: np.ndarray) -> list[np.ndarray]:
        angles = np.atleast_2d(angles)
        return [Rotation.from_rotvec(angles[:, i, None] * self.axes[i]).as_matrix() for i in range(self.n)]

    def platform_to_base_matrix(self, angles: np.ndarray) -> np.ndarray:
        """Matrices (N, 3, 3) taking platform coordinates to base coordinates.

        Composed as matrices: for blocks of samples this is an order of
        magnitude faster than composing Rotation objects.
        """
        matrices = self._axis_matrices(angles)
        result = matrices[0]
        for m in matrices[1:]:
            result = result @ m
        return result

    def platform_to_base(self, angles: np.ndarray) -> Rotation:
        return Rotation.from_matrix(self.platform_to_base_matrix(angles))

    def platform_to_enu_matrix(self, angles: np.ndarray) -> np.ndarray:
        return self.base_to_enu().as_matrix() @ self.platform_to_base_matrix(angles)

    def in_platform(self, angles: np.ndarray, base_vectors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Vectors fixed in the base, ``base_vectors`` (k, 3) in base
        coordinates, and every table axis, in platform coordinates at each
        sample, component-major: ``(vectors (k, 3, N), axes (n, 3, N))``.

        Each vector is turned back through the chain axis by axis
        (Rodrigues), never through 3x3 matrices per sample: an axis whose
        angle does not change over the block costs one rotation, so a block
        with one axis turning costs a few multiply-adds per sample. Samples
        are the last, contiguous axis, so that per-sample factors broadcast
        along whole rows (numpy is several times slower broadcasting over a
        trailing axis of length 3).
        """
        angles = np.atleast_2d(angles)
        k, n_samples = len(base_vectors), len(angles)
        carried = np.empty((k + self.n, 3, n_samples))
        carried[:k] = np.asarray(base_vectors, dtype=float)[:, :, None]
        for i in range(self.n):
            a = self.axes[i]
            theta = angles[:, i]
            v = carried[: k + i]
            if not (theta != theta[0]).any():
                # one angle over the block: one matrix, R^T v
                v[:] = np.einsum("ji,mjn->min", Rotation.from_rotvec(theta[0] * a).as_matrix(), v)
            else:
                along = a[:, None] * np.einsum("j,mjn->mn", a, v)[:, None, :]
                # R(a, theta)^T v = v cos - (a x v) sin + a (a . v)(1 - cos)
                v[:] = (v - along) * np.cos(theta) + np.einsum("ij,mjn->min", skew(a), v) * -np.sin(theta) + along
            carried[k + i] = a[:, None]  # axis i has the same coordinates in frames i - 1 and i
        return carried[:k], carried[k:]

    def axes_in_platform(self, angles: np.ndarray) -> np.ndarray:
        """Direction of every table axis in platform coordinates, shape (N, n, 3)."""
        return self.in_platform(angles, np.empty((0, 3)))[1].transpose(2, 0, 1)

    def motion(self, angles: np.ndarray, rates: np.ndarray, accelerations: np.ndarray | None = None):
        """Platform angular velocity and acceleration relative to the base.

        Returns ``(omega, alpha)`` in platform coordinates, each (N, 3); ``alpha``
        is None when ``accelerations`` is None. ``alpha`` is the time derivative
        of the platform-frame components of ``omega``, which equals the
        platform-frame components of the base-frame angular acceleration.
        """
        omega, alpha = self.motion_of_axes(self.in_platform(angles, np.empty((0, 3)))[1], rates, accelerations)
        return omega.T, None if alpha is None else alpha.T

    def motion_of_axes(self, axes: np.ndarray, rates: np.ndarray, accelerations: np.ndarray | None = None):
        """:meth:`motion` from the axes in platform coordinates, component-major
        (n, 3, N) as :meth:`in_platform` gives them; returns (3, N) arrays."""
        rates = np.atleast_2d(rates).T  # (n, N)
        per_axis = axes * rates[:, None, :]  # angular velocity contributed by each axis
        omega = per_axis.sum(axis=0)
        if accelerations is None:
            return omega, None
        alpha = (axes * np.atleast_2d(accelerations).T[:, None, :]).sum(axis=0)
        # An axis fixed in frame i seen from the platform turns with -omega_{n/i},
        # the angular velocity of the axes inside it.
        inside = np.zeros_like(omega)
        turning = rates.any(axis=1)
        for i in range(self.n - 1, -1, -1):
            if turning[i] and inside.any():  # the cross product is the costly part: skip the zeros
                alpha -= np.cross(inside, per_axis[i], axis=0)
            if turning[i]:
                inside = inside + per_axis[i]
        return omega, alpha


def lever_arm_acceleration(omega: np.ndarray, alpha: np.ndarray, lever_arm: np.ndarray) -> np.ndarray:
    """Acceleration of a point at ``lever_arm`` (platform frame, m, from the
    intersection of the table axes) relative to the base, in platform
    coordinates: alpha x r + omega x (omega x r), m/s^2."""
    r = np.asarray(lever_arm, dtype=float)
    return np.cross(alpha, r) + np.cross(omega, np.cross(omega, r))
