"""The Earth as a calibration reference: WGS-84 normal gravity and Earth rate.

Frames: local level ENU (x East, y North, z Up) at geodetic latitude.
Units: SI, angles in radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

EARTH_RATE = 7.292115e-5
"""WGS-84 angular rate of the Earth, rad/s."""

# WGS-84 defining and derived constants (NIMA TR8350.2, 3rd ed., tables 3.1-3.4)
WGS84_A = 6378137.0  # semi-major axis, m
WGS84_F = 1.0 / 298.257223563  # flattening
WGS84_GAMMA_E = 9.7803253359  # normal gravity at the equator, m/s^2
WGS84_K = 0.00193185265241  # Somigliana's constant
WGS84_E2 = 0.00669437999013  # first eccentricity squared
WGS84_M = 0.00344978650684  # omega^2 a^2 b / GM


HEIGHT_RANGE = (-500.0, 10_000.0)
"""m: heights for which :func:`normal_gravity` (with its height terms) is used
for a bench: from below the Dead Sea shore (-430 m) to above any laboratory."""


def normal_gravity(latitude_rad: float, height_m: float = 0.0) -> float:
    """WGS-84 normal gravity magnitude in m/s^2 (Somigliana, with the
    second-order height correction of TR8350.2 eq. 4-3).

    Normal gravity includes the centrifugal effect of the Earth's rotation and
    acts along the ellipsoid normal, i.e. along -Up of the geodetic ENU frame.
    """
    s2 = math.sin(latitude_rad) ** 2
    gamma0 = WGS84_GAMMA_E * (1.0 + WGS84_K * s2) / math.sqrt(1.0 - WGS84_E2 * s2)
    h = height_m
    correction = 1.0 - 2.0 / WGS84_A * (1.0 + WGS84_F + WGS84_M - 2.0 * WGS84_F * s2) * h + 3.0 * h * h / WGS84_A**2
    return gamma0 * correction


def earth_rate_enu(latitude_rad: float) -> np.ndarray:
    """Earth rotation rate vector in ENU, rad/s: Omega * (0, cos(lat), sin(lat))."""
    return EARTH_RATE * np.array([0.0, math.cos(latitude_rad), math.sin(latitude_rad)])


@dataclass(frozen=True)
class Site:
    """Where the table stands.

    ``latitude`` geodetic, rad; ``height`` above the WGS-84 ellipsoid, m;
    ``heading`` is the azimuth of the table base frame's y axis, clockwise from
    true North, rad (at 0 the base frame is ENU).
    """

    latitude: float
    height: float = 0.0
    heading: float = 0.0

    @property
    def gravity(self) -> float:
        """Local normal gravity magnitude, m/s^2."""
        return normal_gravity(self.latitude, self.height)

    @property
    def earth_rate_enu(self) -> np.ndarray:
        return earth_rate_enu(self.latitude)
