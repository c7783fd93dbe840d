import math

import pytest

from common import units as u


@pytest.mark.parametrize(
    "text, dim, expected",
    [
        ("22.5 deg", u.ANGLE, math.radians(22.5)),
        ("7.5879 mrad", u.ANGLE, 7.5879e-3),
        ("10 s", u.TIME, 10.0),
        ("2 h", u.TIME, 7200.0),
        ("1 kHz", u.FREQUENCY, 1000.0),
        ("200 deg/s", u.RATE, math.radians(200)),
        ("100 deg/s^2", u.ANGULAR_ACCELERATION, math.radians(100)),
        ("0.5 mg", u.ACCELERATION, 0.5e-3 * 9.80665),
        ("3916 ppm", u.DIMENSIONLESS, 3916e-6),
        ("0.0015 deg/s/sqrt(Hz)", u.GYRO_NOISE_DENSITY, math.radians(0.0015)),
        ("0.15 deg/sqrt(h)", u.GYRO_NOISE_DENSITY, math.radians(0.15) / 60.0),
        ("0.00027 g/sqrt(Hz)", u.ACCEL_NOISE_DENSITY, 0.00027 * 9.80665),
        ("0.05 deg/s/g", u.G_SENSITIVITY, math.radians(0.05) / 9.80665),
        ("-1.5e-3 rad", u.ANGLE, -1.5e-3),
        ("938 m", u.LENGTH, 938.0),
        (3, u.DIMENSIONLESS, 3.0),
    ],
)
def test_quantities_convert_to_si(text, dim, expected):
    assert u.parse_quantity(text, dim).value == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize(
    "text, dim, message",
    [
        ("10 deg", u.TIME, "expected a duration"),
        ("10", u.ANGLE, "bare number"),
        (10, u.ANGLE, "bare number"),
        ("10 furlong", u.LENGTH, "unknown unit 'furlong'"),
        ("deg", u.ANGLE, "expected an angle"),
        ("1 deg/s^x", u.RATE, "exponents"),
        ("1 sqrt(Hz", u.FREQUENCY, "ends too early"),
        (True, u.DIMENSIONLESS, "expected"),
    ],
)
def test_bad_quantities_say_what_was_expected(text, dim, message):
    with pytest.raises(u.UnitError, match=message.replace("(", r"\(")):
        u.parse_quantity(text, dim)


def test_g_is_standard_gravity_not_local():
    assert u.parse_quantity("1 g", u.ACCELERATION).value == 9.80665


def test_parse_any_infers_dimension():
    q = u.parse_any("20 deg/s")
    assert q.dim == u.RATE and q.value == pytest.approx(math.radians(20))


@pytest.mark.parametrize(
    "text, dim",
    [
        ("nan deg", u.ANGLE),
        ("inf s", u.TIME),
        ("-inf s", u.TIME),
        ("1e400 deg/s", u.RATE),
        ("1e308 h", u.TIME),  # finite as written, infinite in SI
        (float("nan"), u.DIMENSIONLESS),  # YAML .nan
        (float("inf"), u.DIMENSIONLESS),  # YAML .inf
        (10**400, u.DIMENSIONLESS),  # a YAML integer beyond float range
    ],
)
def test_non_finite_values_are_refused(text, dim):
    with pytest.raises(u.UnitError, match="finite|expected"):
        u.parse_quantity(text, dim)


@pytest.mark.parametrize("text", ["1e400 deg", "nan deg", float("nan"), 10**400])
def test_sweep_values_are_finite_too(text):
    with pytest.raises(u.UnitError):
        u.parse_any(text)


def test_huge_exponents_are_refused_rather_than_overflowing():
    with pytest.raises(u.UnitError, match="exponents"):
        u.parse_quantity("1 h^1000", u.TIME)
    assert u.parse_quantity("1 d", u.TIME).value == 86400.0
