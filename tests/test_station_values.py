"""Station files: every number within a plausible range, every name a valid
name, each error with file, line and field."""

import pytest

from bench.station import load_station
from common.errors import ConfigError
from tests.conftest import BUILTIN_STATION, ROOT


def line_of(text: str, fragment: str) -> int:
    return text[:text.index(fragment)].count("\n") + 1


def error_of(write, old: str, new: str) -> tuple[ConfigError, str]:
    assert old in BUILTIN_STATION, old
    text = BUILTIN_STATION.replace(old, new, 1)
    path = write("st.yaml", text)
    with pytest.raises(ConfigError) as info:
        load_station(path)
    assert info.value.file == str(path)
    return info.value, text


CASES = [
    # (old, new, field fragment, message fragment)
    ("height: 938 m", "height: 1e9 m", "site.height", "from -500 m to 10000 m"),
    ("height: 938 m", "height: -1 km", "site.height", "unknown unit 'km'"),
    ("height: 938 m", "height: -600 m", "site.height", "from -500 m"),
    ("latitude: 39.93 deg", "latitude: nan deg", "site.latitude", "expected an angle"),
    ("latitude: 39.93 deg", "latitude: 1e400 deg", "site.latitude", "finite"),
    ("latitude: 39.93 deg", "latitude: 95 deg", "site.latitude", "between -90 deg and 90 deg"),
    ("heading: 0 deg", "heading: 1000 deg", "table.heading", "from -360 deg to 360 deg"),
    ("state_rate: 100 Hz", "state_rate: 1e7 Hz", "table.state_rate", "from 0 Hz to 10000 Hz"),
    ("state_rate: 100 Hz", "state_rate: 0 Hz", "table.state_rate", "must be positive"),
    ("in_position_window: 0.001 deg", "in_position_window: 90 deg", "in_position_window", "from 0 deg to 10 deg"),
    ("at_rate_window: 0.01 deg/s", "at_rate_window: -1 deg/s", "at_rate_window", "must be positive"),
    ("rate_limit: 500 deg/s, acceleration_limit: 300", "rate_limit: 1e9 deg/s, acceleration_limit: 300", "axes[0].rate_limit",
     "from 0 deg/s to 36000 deg/s"),
    ("acceleration_limit: 300 deg/s^2", "acceleration_limit: 1e12 deg/s^2", "axes[0].acceleration_limit", "to 100000 deg/s^2"),
    ("range: continuous, rate_limit: 500 deg/s, acceleration_limit: 300", "range: [-1e6 deg, 0 deg], rate_limit: 500 deg/s, "
     "acceleration_limit: 300", "axes[0].range[0]", "from -3600 deg to 3600 deg"),
    ("servo_frequency: 8 Hz", "servo_frequency: 1e6 Hz", "simulation.servo_frequency", "from 0.1 Hz to 200 Hz"),
    ("servo_damping: 0.6", "servo_damping: .nan", "simulation.servo_damping", "finite"),
    ("sample_rate: 1000 Hz", "sample_rate: 1 MHz", "sample_rate", "unknown unit 'MHz'"),
    ("sample_rate: 1000 Hz", "sample_rate: 1e6 Hz", "imus[0].sample_rate", "from 0 Hz to 10000 Hz"),
    ("lever_arm: [0 m, 0 m, 0 m]", "lever_arm: [0 m, 5 m, 0 m]", "lever_arm[1]", "from -2 m to 2 m"),
    ("temperature: 25 degC", "temperature: 1000 degC", "simulation.temperature", "from -60 degC to 150 degC"),
    ("noise_density: 0.00027 g/sqrt(Hz)", "noise_density: -0.00027 g/sqrt(Hz)", "accelerometer.noise_density", "zero or positive"),
    ("correlation_time: 15 s", "correlation_time: 1e9 s", "gyroscope.correlation_time", "at most 1e+06 s"),
    ("scale_factor: [3916 ppm, 3284 ppm, 4733 ppm]", "scale_factor: [.nan, 3284 ppm, 4733 ppm]", "scale_factor[0]", "finite"),
    # names
    ("station: simulated-3axis", "station: '<b>bay 2</b>'", "station", "holds '<', '>'"),
    ("station: simulated-3axis", "station: " + "s" * 81, "station", "81 characters long"),
    ("serial: SIM-0001", "serial: ../../../x", "imus[0].serial", "holds '/'"),
    ("serial: SIM-0001", "serial: " + "7" * 300, "imus[0].serial", "300 characters long"),
    ("serial: SIM-0001", "serial: ''", "imus[0].serial", "is empty"),
    ("- name: imu1", "- name: imu/1", "imus[0].name", "not a valid name"),
    ("- name: imu1", "- name: 1imu", "imus[0].name", "starting with a letter"),
    ("{name: outer,", "{name: outer axis,", "axes[0].name", "not a valid name"),
]


@pytest.mark.parametrize("old, new, field, message", CASES)
def test_station_values_and_names_are_checked(write, old, new, field, message):
    err, text = error_of(write, old, new)
    assert err.line == line_of(text, new), str(err)
    assert field in err.field, str(err)
    assert message in err.message, str(err)


def test_the_builtin_station_is_within_every_range(station):
    assert station.name == "simulated-3axis" and station.imus[0].serial == "SIM-0001"
    assert 9.79 < station.site.gravity < 9.81


@pytest.mark.parametrize("path", sorted(p for p in (ROOT / "stations").glob("*.yaml") if not p.name.startswith("approved")),
                         ids=lambda p: p.name)  # (approved-*.yaml: a station screen's approvals, not a station)
def test_every_shipped_station_loads(path):
    station = load_station(path)
    assert station.imus and station.name
