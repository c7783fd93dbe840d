import math

import numpy as np
import pytest

from analysis.earth import EARTH_RATE, Site, earth_rate_enu, normal_gravity


def grs80_series(lat):
    """The GRS80 international gravity formula (series form, ~1e-6 m/s^2), independent of Somigliana's closed form."""
    s = math.sin(lat)
    return 9.780327 * (1 + 0.0053024 * s * s - 0.0000058 * math.sin(2 * lat) ** 2)


def test_wgs84_defining_values_at_equator_and_pole():
    # NIMA TR8350.2, table 3.4
    assert normal_gravity(0.0) == pytest.approx(9.7803253359, abs=1e-10)
    assert normal_gravity(math.pi / 2) == pytest.approx(9.8321849378, abs=1e-9)


def somigliana_original(lat):
    """Somigliana's formula in its original form from a, b, gamma_e and gamma_p (TR8350.2 eq. 4-1)."""
    a = 6378137.0
    b = a * (1 - 1 / 298.257223563)
    ge, gp = 9.7803253359, 9.8321849378
    c2, s2 = math.cos(lat) ** 2, math.sin(lat) ** 2
    return (a * ge * c2 + b * gp * s2) / math.sqrt(a * a * c2 + b * b * s2)


@pytest.mark.parametrize("lat_deg", [0, 15, 30, 39.93, 45, 60, 75, 90, -40])
def test_normal_gravity_agrees_with_somigliana_and_the_1980_formula(lat_deg):
    lat = math.radians(lat_deg)
    assert normal_gravity(lat) == pytest.approx(somigliana_original(lat), abs=1e-9)
    # the 1980 series is GRS80, a slightly different ellipsoid: agreement to 0.5 mGal
    assert normal_gravity(lat) == pytest.approx(grs80_series(lat), abs=5e-6)


def test_free_air_gradient():
    lat = math.radians(40)
    gradient = (normal_gravity(lat, 1000.0) - normal_gravity(lat, 0.0)) / 1000.0
    assert gradient == pytest.approx(-3.086e-6, rel=3e-3)


def test_earth_rate_in_enu():
    lat = math.radians(39.93)
    w = earth_rate_enu(lat)
    assert w[0] == 0.0
    assert np.linalg.norm(w) == pytest.approx(7.292115e-5, rel=1e-15)
    assert w[2] / w[1] == pytest.approx(math.tan(lat))
    assert EARTH_RATE == 7.292115e-5


def test_site_gravity_is_not_nine_eighty_one():
    site = Site(math.radians(39.93), 938.0)
    assert abs(site.gravity - 9.81) > 0.01
    assert site.gravity == pytest.approx(normal_gravity(math.radians(39.93), 938.0))
