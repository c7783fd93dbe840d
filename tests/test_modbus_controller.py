"""The virtual bench's register-map controller, driven through its registers
on a virtual clock (no network): every float of a command checked, RESULT
codes instead of Modbus exceptions, and the rules docs/modbus-register-map.md
fixes where the map was open (input MODE, RESET, GO idle, IN_POSITION)."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

from bench.assembly import build_station
from bench.station import load_station, parse_station
from common.clock import VirtualClock
from common.yamlfile import load_text
from drivers.sim.modbus_server import TableController
from drivers.table import modbus_map as mm
from drivers.table.protocol import AxisFlag
from drivers.table.simulated import CommandRefused
from tests.conftest import with_axes

LIMITED = ("    - {name: outer, axis: +z, range: continuous, rate_limit: 500 deg/s, acceleration_limit: 300 deg/s^2}\n"
           "    - {name: tilt, axis: +y, range: [-90 deg, 90 deg], rate_limit: 100 deg/s, acceleration_limit: 200 deg/s^2}\n")
INF, NAN = math.inf, math.nan


def _bench(config=None):
    st = build_station(config or load_station(), seed=0, clock=VirtualClock())
    return TableController(st.table, threading.Lock()), st.clock


@pytest.fixture
def bench():
    return _bench()


@pytest.fixture
def limited(station_text):
    text = with_axes(station_text, LIMITED)
    return _bench(parse_station(load_text(text, "<limited>"), text, "<limited>"))


def _index(ctrl, axis):
    return ctrl.table.axis_names.index(axis)


def command(ctrl, axis, command, mode=mm.Mode.IDLE, angle=0.0, rate=0.0, slew=None, accel=None):
    """Write an axis' block as the driver does (sequence last); the RESULT the controller reports.
    ``slew`` and ``accel`` default to the axis' limits (deg/s, deg/s^2)."""
    i = _index(ctrl, axis)
    cfg = ctrl.table.config.axes[i]
    slew = math.degrees(cfg.rate_limit) if slew is None else slew
    accel = math.degrees(cfg.acceleration_limit) if accel is None else accel
    seq = ctrl.acks[i][0] % 0xFFFF + 1
    wo = ctrl.word_order
    block = [int(mode), *mm.float_registers(angle, wo), *mm.float_registers(rate, wo), *mm.float_registers(slew, wo),
             *mm.float_registers(accel, wo), int(command), seq]
    ctrl.write(mm.axis_address(i, mm.AxisHolding.MODE), block)
    regs = ctrl.input_registers()
    assert regs[mm.axis_address(i, mm.AxisInput.ACK_SEQUENCE)] == seq
    return mm.Result(regs[mm.axis_address(i, mm.AxisInput.RESULT)])


def axis_inputs(ctrl, axis):
    regs = ctrl.input_registers()
    i = _index(ctrl, axis)
    wo = ctrl.word_order
    at = mm.axis_address(i, 0)
    return {"status": AxisFlag(regs[at + mm.AxisInput.STATUS]), "fault": regs[at + mm.AxisInput.FAULT_CODE],
            "mode": mm.Mode(regs[at + mm.AxisInput.MODE]),
            "angle": mm.registers_float(regs[at + mm.AxisInput.POSITION:at + mm.AxisInput.POSITION + 2], wo),
            "rate": mm.registers_float(regs[at + mm.AxisInput.RATE:at + mm.AxisInput.RATE + 2], wo),
            "global": mm.GlobalStatus(regs[mm.Input.GLOBAL_STATUS])}


GO, POS, RATE = mm.Command.GO, mm.Mode.POSITION, mm.Mode.RATE
OUT, OVER = mm.Result.OUT_OF_RANGE, mm.Result.OVER_LIMIT

# (axis, block fields, RESULT): one case per field class and kind of bad value
BAD_FLOATS = {
    "target NaN": ("outer", dict(mode=POS, angle=NAN), OUT),
    "target +inf": ("outer", dict(mode=POS, angle=INF), OUT),
    "target -inf": ("tilt", dict(mode=POS, angle=-INF), OUT),
    "target beyond a turn on a continuous axis": ("outer", dict(mode=POS, angle=400.0), OUT),
    "target outside a limited axis' travel": ("tilt", dict(mode=POS, angle=95.0), OUT),
    "slew NaN": ("outer", dict(mode=POS, angle=10.0, slew=NAN), OVER),
    "slew inf": ("outer", dict(mode=POS, angle=10.0, slew=INF), OVER),
    "slew zero": ("outer", dict(mode=POS, angle=10.0, slew=0.0), OVER),
    "slew negative": ("outer", dict(mode=POS, angle=10.0, slew=-100.0), OVER),
    "slew over the limit": ("outer", dict(mode=POS, angle=10.0, slew=600.0), OVER),
    "acceleration NaN (position)": ("outer", dict(mode=POS, angle=10.0, accel=NAN), OVER),
    "acceleration inf (position)": ("outer", dict(mode=POS, angle=10.0, accel=INF), OVER),
    "acceleration zero (position)": ("outer", dict(mode=POS, angle=10.0, accel=0.0), OVER),
    "acceleration NaN (rate)": ("outer", dict(mode=RATE, rate=50.0, accel=NAN), OVER),
    "acceleration negative (rate)": ("outer", dict(mode=RATE, rate=50.0, accel=-10.0), OVER),
    "acceleration over the limit (rate)": ("outer", dict(mode=RATE, rate=50.0, accel=301.0), OVER),
    "rate NaN": ("outer", dict(mode=RATE, rate=NAN, accel=100.0), OVER),
    "rate -inf": ("outer", dict(mode=RATE, rate=-INF, accel=100.0), OVER),
    "rate over the limit": ("outer", dict(mode=RATE, rate=-501.0, accel=100.0), OVER),
    "an unused float NaN (rate in a position move)": ("outer", dict(mode=POS, angle=10.0, rate=NAN), OVER),
    "an unused float NaN (target in a rate step)": ("outer", dict(mode=RATE, rate=10.0, angle=NAN, accel=100.0), OUT),
    "an unused float inf (GO idle)": ("outer", dict(mode=mm.Mode.IDLE, slew=INF), OVER),
}


@pytest.mark.parametrize("case", sorted(BAD_FLOATS))
def test_every_float_of_a_command_is_checked(limited, case):
    ctrl, clock = limited
    axis, fields, expected = BAD_FLOATS[case]
    before = len(ctrl.table.commands)
    assert command(ctrl, axis, GO, **fields) == expected
    assert len(ctrl.table.commands) == before  # refused before anything moved
    clock.sleep(1.0)
    state = axis_inputs(ctrl, axis)
    assert state["mode"] == mm.Mode.IDLE and state["rate"] == 0.0 and math.isfinite(state["angle"])


def test_a_refused_nan_target_leaves_nothing_behind(bench):
    """The reported hole: a NaN target accepted, surviving RESET, and a later GO spinning the axis."""
    ctrl, clock = bench
    assert command(ctrl, "outer", GO, POS, angle=NAN) == OUT
    assert command(ctrl, "outer", mm.Command.RESET) == mm.Result.ACCEPTED
    assert command(ctrl, "outer", GO, POS, angle=20.0) == mm.Result.ACCEPTED
    clock.sleep(2.0)
    state = axis_inputs(ctrl, "outer")
    assert state["angle"] == pytest.approx(20.0, abs=1e-3) and abs(state["rate"]) < 1e-3
    world = ctrl.table.world.axis_motion(np.array([clock.now()]))
    assert np.all(np.isfinite(np.concatenate(world)))


def test_the_in_process_table_refuses_non_finite_commands(bench):
    ctrl, _ = bench
    table = ctrl.table
    before = len(table.commands)
    for call in (lambda: table.move_to({"outer": NAN}), lambda: table.move_to({"outer": INF}),
                 lambda: table.set_rate("outer", NAN, 1.0), lambda: table.set_rate("outer", 1.0, NAN),
                 lambda: table.move_to({"outer": 1.0}, rate_limit=NAN)):
        with pytest.raises(CommandRefused):
            call()
    assert len(table.commands) == before


def test_a_fault_on_one_axis_refuses_go_on_another_with_a_result(bench):
    ctrl, _ = bench
    ctrl.fault("middle")
    assert command(ctrl, "outer", GO, POS, angle=10.0) == mm.Result.NOT_READY  # not a Modbus exception
    assert command(ctrl, "inner", GO, RATE, rate=10.0, accel=100.0) == mm.Result.NOT_READY
    assert command(ctrl, "outer", mm.Command.STOP) == mm.Result.ACCEPTED  # a stop is always taken
    with pytest.raises(CommandRefused, match=r"axis middle \(FAULT\)"):  # the in-process table names it too
        ctrl.table.move_to({"outer": 0.1})


def test_input_mode_follows_executed_commands_not_the_holding_register(bench):
    ctrl, _ = bench
    mode_at = mm.axis_address(0, mm.AxisHolding.MODE)
    ctrl.write(mode_at, [int(mm.Mode.RATE)])  # no SEQUENCE written: no command
    assert axis_inputs(ctrl, "outer")["mode"] == mm.Mode.IDLE
    assert command(ctrl, "outer", GO, POS, angle=10.0) == mm.Result.ACCEPTED
    ctrl.write(mode_at, [int(mm.Mode.IDLE)])
    assert axis_inputs(ctrl, "outer")["mode"] == mm.Mode.POSITION
    assert command(ctrl, "outer", GO, RATE, rate=10.0, accel=100.0) == mm.Result.ACCEPTED
    assert axis_inputs(ctrl, "outer")["mode"] == mm.Mode.RATE
    assert command(ctrl, "outer", mm.Command.STOP) == mm.Result.ACCEPTED
    assert axis_inputs(ctrl, "outer")["mode"] == mm.Mode.IDLE
    assert command(ctrl, "outer", GO, RATE, rate=NAN, accel=100.0) == OVER  # a refused GO changes nothing
    assert axis_inputs(ctrl, "outer")["mode"] == mm.Mode.IDLE


def test_reset_clears_only_its_own_axis(bench):
    ctrl, _ = bench
    ctrl.fault("outer")
    ctrl.fault("inner")
    assert command(ctrl, "outer", mm.Command.RESET) == mm.Result.ACCEPTED
    assert not axis_inputs(ctrl, "outer")["status"] & AxisFlag.FAULT and axis_inputs(ctrl, "outer")["fault"] == 0
    inner = axis_inputs(ctrl, "inner")
    assert inner["status"] & AxisFlag.FAULT and inner["fault"] == mm.FaultCode.DRIVE
    assert command(ctrl, "outer", GO, POS, angle=10.0) == mm.Result.NOT_READY  # inner still holds the table
    assert command(ctrl, "inner", mm.Command.RESET) == mm.Result.ACCEPTED
    assert command(ctrl, "outer", GO, POS, angle=10.0) == mm.Result.ACCEPTED


def test_a_watchdog_trip_is_reset_axis_by_axis(bench):
    ctrl, _ = bench
    ctrl.write(mm.Holding.WATCHDOG_MS, [1])
    time.sleep(0.01)
    ctrl.check_watchdog()
    assert all(axis_inputs(ctrl, a)["status"] & AxisFlag.WATCHDOG_TRIPPED for a in ctrl.table.axis_names)
    ctrl.write(mm.Holding.WATCHDOG_MS, [0])
    assert command(ctrl, "outer", mm.Command.RESET) == mm.Result.ACCEPTED
    assert not axis_inputs(ctrl, "outer")["status"] & AxisFlag.WATCHDOG_TRIPPED
    middle = axis_inputs(ctrl, "middle")
    assert middle["status"] & AxisFlag.WATCHDOG_TRIPPED and middle["global"] & mm.GlobalStatus.WATCHDOG_TRIPPED
    assert command(ctrl, "outer", GO, POS, angle=10.0) == mm.Result.NOT_READY
    for axis in ("middle", "inner"):
        command(ctrl, axis, mm.Command.RESET)
    assert not axis_inputs(ctrl, "outer")["global"] & mm.GlobalStatus.WATCHDOG_TRIPPED
    assert command(ctrl, "outer", GO, POS, angle=10.0) == mm.Result.ACCEPTED


def test_go_idle_stops_at_the_axes_limit_whatever_the_blocks_acceleration(bench):
    ctrl, clock = bench
    assert command(ctrl, "inner", GO, RATE, rate=90.0, accel=1000.0) == mm.Result.ACCEPTED
    clock.sleep(1.0)
    assert axis_inputs(ctrl, "inner")["rate"] == pytest.approx(90.0, abs=1e-3)
    assert command(ctrl, "inner", GO, mm.Mode.IDLE, accel=1.0) == mm.Result.ACCEPTED  # 1 deg/s^2 would take 90 s
    clock.sleep(0.09 + 0.5)  # 90 deg/s at the axis' 1000 deg/s^2, then the servo settles
    state = axis_inputs(ctrl, "inner")
    assert abs(state["rate"]) < 0.01 and state["mode"] == mm.Mode.IDLE


def test_in_position_only_in_position_mode_and_settled(bench):
    ctrl, clock = bench
    table, window, rate_window = ctrl.table, ctrl.table.config.in_position_window, ctrl.table.config.at_rate_window
    clock.sleep(0.5)
    assert not table.states_at(np.array([clock.now()])).flags[0, 0] & AxisFlag.IN_POSITION  # idle at start
    t0 = clock.now()
    assert command(ctrl, "outer", GO, POS, angle=90.0) == mm.Result.ACCEPTED
    clock.sleep(3.0)
    t = np.arange(t0, clock.now(), 1e-4)
    states = table.states_at(t)
    target = math.radians(90.0)
    inside = np.abs(states.angle[:, 0] - target) <= window
    ringing = inside & (np.abs(states.rate[:, 0]) > rate_window)
    assert ringing.any()  # the servo swings through the window faster than the at-rate window ...
    flagged = (states.flags[:, 0] & AxisFlag.IN_POSITION) != 0
    assert not flagged[ringing].any()  # ... and is not in position then
    assert flagged[-1] and np.all(np.abs(states.rate[flagged, 0]) <= rate_window)
    assert command(ctrl, "outer", mm.Command.STOP) == mm.Result.ACCEPTED
    clock.sleep(1.0)
    assert not table.states_at(np.array([clock.now()])).flags[0, 0] & AxisFlag.IN_POSITION  # idle after a stop
