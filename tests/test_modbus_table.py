"""The Modbus table driver against the simulated controller, over TCP on
127.0.0.1 and RTU on a pty pair: commands, states, word order, rejections,
handshake errors, lost and silent servers, and the watchdog."""

from __future__ import annotations

import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from bench.clock import RealClock
from bench.errors import DeviceError
from bench.station import parse_station
from bench.yamlfile import load_text
from drivers.sim.virtual_bench import VirtualBench, VirtualBenchOptions
from drivers.table import modbus_map as mm
from drivers.table.modbus import ModbusLink, ModbusTable
from drivers.table.protocol import AxisFlag
from tests.conftest import with_axes

LIMITED = ("    - {name: outer, axis: +z, range: continuous, rate_limit: 500 deg/s, acceleration_limit: 300 deg/s^2}\n"
           "    - {name: tilt, axis: +y, range: [-90 deg, 90 deg], rate_limit: 100 deg/s, acceleration_limit: 200 deg/s^2}\n")


@pytest.fixture(scope="module")
def bench(station):
    with VirtualBench(station, VirtualBenchOptions(port=0, rtu=True)) as vb:
        yield vb


def _table(bench, transport="tcp", **link):
    text = bench.station_text(transport)
    config = parse_station(load_text(text, "<virtual>"), text, "<virtual>")
    base = config.table.link
    return ModbusTable(replace(base, **link), config.table.axes, config.table.state_rate_hz, RealClock())


def _wait_states(table, seconds):
    blocks, end = [], time.monotonic() + seconds
    while time.monotonic() < end:
        time.sleep(0.05)
        blocks.append(table.read_states())
    return blocks


@pytest.mark.parametrize("transport", ["tcp", "rtu"])
def test_move_rate_stop(bench, transport):
    table = _table(bench, transport)
    try:
        table.move_to({"outer": math.radians(30), "middle": math.radians(-45)})
        blocks = _wait_states(table, 1.5)
        last = blocks[-1]
        assert np.degrees(last.angle[-1, :2]) == pytest.approx([30, -45], abs=1e-4)  # float32 on the wire
        assert last.flags[-1, 0] & AxisFlag.IN_POSITION and last.flags[-1, 0] & AxisFlag.ENABLED
        times = np.concatenate([b.time for b in blocks])
        assert np.all(np.diff(times) > 0)
        assert 1 / np.median(np.diff(times)) > 40  # polled at up to the station's 100 Hz state rate
        table.set_rate("inner", math.radians(90), math.radians(500))
        last = _wait_states(table, 0.8)[-1]
        assert np.degrees(last.rate[-1, 2]) == pytest.approx(90, abs=1e-4)
        assert last.flags[-1, 2] & AxisFlag.AT_RATE
        table.stop()
        last = _wait_states(table, 1.5)[-1]
        assert np.all(np.abs(last.rate[-1]) < 1e-6) and not (last.flags[-1] & AxisFlag.MOVING).any()
    finally:
        table.close()


def test_little_endian_word_order(station):
    with VirtualBench(station, VirtualBenchOptions(port=0, word_order="little")) as vb:
        table = _table(vb)
        try:
            table.move_to({"middle": math.radians(12.5)})
            last = _wait_states(table, 1.0)[-1]
            assert np.degrees(last.angle[-1, 1]) == pytest.approx(12.5, abs=1e-4)
        finally:
            table.close()


@pytest.mark.parametrize("server, station_order", [("little", "big"), ("big", "little")])
def test_a_word_order_mismatch_is_named_at_connect(station, server, station_order):
    """Read in the wrong order, limits of 500 deg/s arrive as 2e-41 deg/s and a move never settles:
    the driver tells the orders apart at connect, from the controller's uptime."""
    with VirtualBench(station, VirtualBenchOptions(port=0, word_order=server)) as vb:
        commands = len(vb.station.table.commands)
        with pytest.raises(DeviceError, match=rf"other word order.*set table.modbus.word_order: {server} in the station"):
            _table(vb, word_order=station_order)
        assert len(vb.station.table.commands) == commands  # refused before anything was commanded


def test_rejected_commands_are_driver_errors(station, station_text):
    text = with_axes(station_text, LIMITED)
    config = parse_station(load_text(text, "<limited>"), text, "<limited>")
    with VirtualBench(config, VirtualBenchOptions(port=0)) as vb:
        table = _table(vb)
        try:
            with pytest.raises(DeviceError, match="rejected GO on axis tilt: OUT_OF_RANGE"):
                table.move_to({"tilt": math.radians(120)})
            with pytest.raises(DeviceError, match="rejected GO on axis tilt: NOT_CONTINUOUS"):
                table.set_rate("tilt", 0.1, 1.0)
            with pytest.raises(DeviceError, match="rejected GO on axis outer: OVER_LIMIT"):
                table.set_rate("outer", math.radians(900), 1.0)
        finally:
            table.close()


def test_handshake_checks_the_map_and_the_axes(bench, station):
    config = _table(bench)
    config.close()
    link = replace(config.link)
    with pytest.raises(DeviceError, match="has 3 axes, the station file names 2"):
        ModbusTable(link, station.table.axes[:2], 100.0, RealClock())
    with pytest.raises(DeviceError, match=r"cannot connect to the table's Modbus server at tcp://127.0.0.1:1 "
                                          r"\(nothing serves there: if it is the virtual bench, start `bench simulate` first\)"):
        ModbusTable(replace(link, port=1), station.table.axes, 100.0, RealClock())


def test_only_a_loopback_or_virtual_address_suggests_bench_simulate():
    assert ModbusLink(host="localhost").might_be_the_virtual_bench() and ModbusLink(host="::1").might_be_the_virtual_bench()
    assert not ModbusLink(host="192.168.1.20").might_be_the_virtual_bench()
    assert not ModbusLink(host="plc.lab.example").might_be_the_virtual_bench()
    assert ModbusLink(transport="rtu", device="virtual-bench://table-rtu").might_be_the_virtual_bench()
    assert not ModbusLink(transport="rtu", device="/dev/ttyUSB1").might_be_the_virtual_bench()


@pytest.mark.parametrize("transport, match", [
    ("tcp", r"Modbus exception 11 \(gateway target failed to respond\): no device answers there as unit 7; "
            r"check the station's table.modbus.unit"),
    ("rtu", r"did not answer .* within 0.5 s.*is 7, the station's table.modbus.unit, its id\?"),
])
def test_another_unit_id_is_named(bench, transport, match):
    """The controller answers its own unit id only: over TCP others get exception 11 (as from a gateway),
    over RTU silence (a slave on a shared line never answers another address)."""
    with pytest.raises(DeviceError, match=match):
        _table(bench, transport, unit=7)


def test_not_ready_names_the_faulted_axis(station):
    with VirtualBench(station, VirtualBenchOptions(port=0)) as vb:
        table = _table(vb)
        try:
            vb.table_fault("middle")
            with pytest.raises(DeviceError, match=r"rejected GO on axis outer: NOT_READY "
                                                  r"\(axis middle reports FAULT \(fault code 1, DRIVE\)\)"):
                table.move_to({"outer": math.radians(10)})
            table.stop()  # a stop is always accepted
        finally:
            table.close()


def test_exception_response_names_the_request(bench):
    table = _table(bench)
    try:
        with pytest.raises(DeviceError, match=r"Modbus exception 2 \(illegal data address\)"):
            table._read_inputs(mm.input_count(3), 4)  # beyond the last axis block
    finally:
        table.close()


def test_silent_server_and_watchdog(station):
    """A server that stops answering: the driver reports it within its timeout,
    and the controller's watchdog stops the table by itself."""
    with VirtualBench(station, VirtualBenchOptions(port=0)) as vb:
        table = _table(vb, watchdog=0.5)
        try:
            table.set_rate("outer", math.radians(100), math.radians(300))
            _wait_states(table, 0.6)
            vb.mute_modbus()
            t0 = time.monotonic()
            with pytest.raises(DeviceError, match=r"did not answer .* within 0.5 s"):
                while time.monotonic() - t0 < 5:
                    table.read_states()
                    time.sleep(0.05)
            with pytest.raises(DeviceError):
                table.stop()  # the host cannot stop it ...
            deadline = time.monotonic() + 3
            while not vb.table_at_rest() and time.monotonic() < deadline:
                time.sleep(0.05)
            assert vb.table_at_rest()  # ... the watchdog did
            assert vb.controller.watchdog_tripped
        finally:
            vb.mute_modbus(False)
            table.close()
        # the next session finds the trip, resets it (the table is at rest) and can move
        table = _table(vb)
        try:
            assert not vb.controller.watchdog_tripped
            table.move_to({"middle": math.radians(10)})
            last = _wait_states(table, 1.0)[-1]
            assert np.degrees(last.angle[-1, 1]) == pytest.approx(10, abs=1e-4)
        finally:
            table.close()


def test_a_clean_close_turns_the_watchdog_off(bench):
    table = _table(bench)
    assert bench.controller.holding[mm.Holding.WATCHDOG_MS] == 1000
    table.close()
    assert bench.controller.holding[mm.Holding.WATCHDOG_MS] == 0
    time.sleep(1.2)
    assert not bench.controller.watchdog_tripped


def test_lost_connection_is_a_driver_error(station):
    vb = VirtualBench(station, VirtualBenchOptions(port=0)).start()
    table = _table(vb)
    try:
        vb.close()
        with pytest.raises(DeviceError, match="table at tcp://127.0.0.1"):
            t0 = time.monotonic()
            while time.monotonic() - t0 < 5:
                table.read_states()
                time.sleep(0.05)
    finally:
        table.close()


def test_link_defaults_are_documented():
    link = ModbusLink()
    assert (link.port, link.unit, link.word_order, link.watchdog) == (502, 1, "big", 1.0)


SHIPPED = Path(__file__).resolve().parent.parent / "stations" / "virtual-bench.yaml"


@pytest.mark.parametrize("find, replace_with, message", [
    ("    unit: 1\n", "    unit: 256\n", r"table.modbus.unit: expected a value of at most 255, got 256"),
    ("    port: virtual-bench\n", "    port: 70000\n", r"table.modbus.port: expected a value of at most 65535, got 70000"),
    ("    port: virtual-bench\n", "    port: virtual\n", r"table.modbus.port: expected a whole number, got 'virtual'"),
    ("    transport: tcp\n    host: 127.0.0.1\n    port: virtual-bench\n    unit: 1\n",
     "    transport: rtu\n    device: /dev/ttyUSB1\n    unit: 0\n", r"table.modbus.unit: expected a value of at least 1, got 0"),
])
def test_station_link_numbers_are_checked(find, replace_with, message):
    from bench.errors import ConfigError

    text = SHIPPED.read_text()
    assert find in text
    with pytest.raises(ConfigError, match=message):
        parse_station(load_text(text.replace(find, replace_with), "st.yaml"), text, "st.yaml")


def test_a_station_port_number_is_not_the_virtual_bench():
    text = SHIPPED.read_text().replace("    port: virtual-bench\n", "    port: 5020\n")
    link = parse_station(load_text(text, "st.yaml"), text, "st.yaml").table.link
    assert (link.port, link.virtual_bench, link.address) == (5020, False, "tcp://127.0.0.1:5020")
