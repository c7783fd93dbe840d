"""The simulated table's reported state: grid, wrapping, flags, limits, faults."""

import math

import numpy as np
import pytest

from bench.assembly import build_station
from bench.station import load_station
from common.clock import VirtualClock
from common.errors import DeviceError
from drivers.table.protocol import AxisFlag, RateTable


@pytest.fixture
def table():
    st = build_station(load_station(), seed=0, clock=VirtualClock())
    assert isinstance(st.table, RateTable)
    return st


def flags_of(states, axis, flag):
    return (states.flags[:, axis] & np.uint16(flag)) != 0


def test_states_on_a_fixed_grid_with_motion_flags(table):
    st = table
    st.table.move_to({"outer": math.radians(90)})
    st.clock.sleep(3.0)
    states = st.table.read_states()
    assert np.allclose(np.diff(states.time), 0.01) and states.time[0] == pytest.approx(0.01)
    moving = flags_of(states, 0, AxisFlag.MOVING)
    in_pos = flags_of(states, 0, AxisFlag.IN_POSITION)
    assert moving[:50].all() and not in_pos[:50].any()
    assert in_pos[-1] and not moving[-1]
    assert states.angle[-1, 0] == pytest.approx(math.radians(90), abs=math.radians(0.001))
    assert np.all(flags_of(states, 1, AxisFlag.ENABLED))


def test_rate_mode_reports_at_rate_and_wrapped_angles(table):
    st = table
    st.table.set_rate("outer", math.radians(200), math.radians(300))
    st.clock.sleep(5.0)
    states = st.table.read_states()
    assert flags_of(states, 0, AxisFlag.AT_RATE)[-1]
    assert np.all(states.angle[:, 0] >= -math.pi) and np.all(states.angle[:, 0] < math.pi)
    assert states.rate[-1, 0] == pytest.approx(math.radians(200), abs=1e-9)


def test_commands_outside_limits_and_faults_are_refused(table, station_text, write):
    st = table
    with pytest.raises(DeviceError, match="outside the table's limits"):
        st.table.set_rate("outer", math.radians(600), math.radians(100))
    with pytest.raises(DeviceError, match="no axis 'tilt'"):
        st.table.move_to({"tilt": 0.0})
    st.table.inject_fault("inner")
    st.clock.sleep(0.1)
    assert flags_of(st.table.read_states(), 2, AxisFlag.FAULT).all()
    with pytest.raises(DeviceError, match="in fault"):
        st.table.move_to({"outer": 0.0})
    st.table.stop()  # a stop is always accepted
