"""The simulated chamber against closed-form thermal responses, and its alarms."""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest

from common.clock import VirtualClock
from drivers.chamber.config import ChamberConfig, ThermalModel
from drivers.chamber.protocol import Chamber, ChamberAlarm
from drivers.chamber.simulated import LIMIT_MARGIN, SetpointRefused, SimulatedChamber


def chamber(**kwargs) -> tuple[SimulatedChamber, VirtualClock]:
    clock = VirtualClock()
    thermal = kwargs.pop("thermal", ThermalModel(air_tau=60.0, dut_tau=600.0, self_heating=3.0, start=23.0))
    return SimulatedChamber(ChamberConfig("simulated", thermal=thermal, **kwargs), clock), clock


def test_it_is_a_chamber():
    assert isinstance(chamber()[0], Chamber)


def test_a_small_step_is_the_first_order_response_of_air_and_dut():
    """Without rate limits the air is exp(-t/Ta) towards the setpoint, and the DUT
    the two-pole response (Ta e^-t/Ta - Td e^-t/Td) / (Ta - Td) around its self-heating."""
    c, clock = chamber(heat_rate=1e6, cool_rate=1e6)
    c.set_temperature(28.0, 0.0)  # 5 degC step
    t = np.arange(0, 3600, 30.0)
    air, dut = [], []
    for now in t:
        clock.set(float(now))
        air.append(c.read_state().air)
        dut.append(c.dut_temperature(np.array([now]))[0])
    ta, td = 60.0, 600.0
    np.testing.assert_allclose(air, 28.0 - 5.0 * np.exp(-t / ta), atol=2e-3)
    expected = 26.0 + 5.0 * (1 - (td * np.exp(-t / td) - ta * np.exp(-t / ta)) / (td - ta))
    np.testing.assert_allclose(dut, expected, atol=0.02)


def test_a_ramp_is_followed_within_the_chamber_s_heating_and_cooling_limits():
    c, clock = chamber(heat_rate=2.0, cool_rate=1.0)  # degC/min
    c.set_temperature(85.0, 0.0)  # a step: the heaters' limit sets the slope
    clock.set(600.0)
    s = c.read_state()
    assert s.air == pytest.approx(23.0 + 2.0 * 10, abs=0.01) and s.working_setpoint == 85.0
    clock.set(4 * 3600.0)
    assert c.read_state().air == pytest.approx(85.0, abs=1e-6)
    c.set_temperature(-40.0, 0.5)  # a ramp slower than cooling: the working setpoint leads, air lags by ramp * Ta
    clock.set(4 * 3600.0 + 3600.0)
    s = c.read_state()
    assert s.working_setpoint == pytest.approx(85.0 - 30.0, abs=1e-9)
    assert s.air == pytest.approx(s.working_setpoint + 0.5 / 60.0 * 60.0, abs=0.01)


def test_the_dut_s_temperature_between_readings_is_its_history_and_memory_stays_bounded():
    c, clock = chamber()
    c.set_temperature(60.0, 1.0)
    clock.set(8 * 3600.0)
    late = c.dut_temperature(np.array([8 * 3600.0 - 10.0, 8 * 3600.0]))
    assert late[1] == pytest.approx(63.0, abs=0.05) and abs(late[0] - late[1]) < 0.01
    assert len(c._history) <= 3600 / 1.0 + 2


def test_setpoints_outside_the_range_or_not_finite_are_refused_and_nothing_changes():
    c, _ = chamber(range=(-40.0, 85.0))
    for bad, ramp in ((90.0, 1.0), (-41.0, 1.0), (math.nan, 1.0), (20.0, -1.0), (20.0, math.inf)):
        with pytest.raises(SetpointRefused):
            c.set_temperature(bad, ramp)
    assert c.read_state().setpoint == 23.0


def test_a_door_opened_is_an_alarm_and_pulls_the_air_towards_the_room():
    c, clock = chamber(heat_rate=1e6, cool_rate=1e6)
    c.set_temperature(80.0, 0.0)
    clock.set(3600.0)
    c.open_door()
    clock.set(3600.0 + 600.0)
    s = c.read_state()
    assert s.alarms == ChamberAlarm.DOOR_OPEN and s.air < 60.0
    c.open_door(False)
    assert not c.read_state().alarmed


def test_the_limit_trips_beyond_the_range_and_then_the_chamber_refuses_setpoints_until_reset():
    c, clock = chamber(range=(-40.0, 85.0), heat_rate=1e6, cool_rate=1e6)
    c.set_temperature(85.0, 0.0)
    clock.set(3600.0)
    assert not c.read_state().alarmed
    c.air = 85.0 + LIMIT_MARGIN + 1.0  # a stuck heater relay: nothing the controller commanded
    clock.set(3601.0)
    s = c.read_state()
    assert ChamberAlarm.OVER_TEMPERATURE in s.alarms
    with pytest.raises(SetpointRefused, match="over temperature"):
        c.set_temperature(23.0, 0.0)
    clock.set(3601.0 + 6000.0)
    assert c.read_state().air < s.air - 20.0  # heating cut: the air drifts towards the room
    c.reset()
    c.set_temperature(23.0, 0.0)
    assert not c.read_state().alarmed


def test_make_safe_sends_it_to_its_safe_setpoint_at_once():
    c, clock = chamber(safe_setpoint=25.0)
    c.set_temperature(-40.0, 2.0)
    clock.set(600.0)
    c.make_safe()
    s = c.read_state()
    assert s.setpoint == s.working_setpoint == 25.0


# -- the Watlow F4T over Modbus TCP, against the simulated chamber served as one ----------------------------

from drivers.chamber import f4t_map as fm  # noqa: E402
from drivers.chamber.config import F4TLink  # noqa: E402
from drivers.chamber.f4t import F4TChamber  # noqa: E402
from drivers.sim.f4t_server import F4TController  # noqa: E402
from drivers.table.modbus_map import float_registers  # noqa: E402
from common.errors import DeviceError  # noqa: E402
from tests.f4t_server import served  # noqa: E402


def f4t(port: int, clock, word_order: str = "little", **kwargs) -> F4TChamber:
    config = ChamberConfig("f4t", link=F4TLink(port=port, word_order=word_order, timeout=1.0), **kwargs)
    return F4TChamber(config, clock)


def test_the_f4t_driver_sets_ramps_and_reads_the_chamber_through_its_registers():
    sim, clock = chamber(heat_rate=2.0, cool_rate=1.0)
    controller = F4TController(sim)
    with served(controller) as port:
        driver = f4t(port, clock)
        assert isinstance(driver, Chamber)
        driver.set_temperature(60.0, 1.5)
        assert controller.holding[fm.RAMP_ACTION] == fm.Code.RAMP_ON_SET_POINT
        assert controller.holding[fm.RAMP_SCALE] == fm.Code.RAMP_PER_MINUTE
        assert (sim.setpoint, sim.ramp) == (60.0, 1.5)
        clock.set(600.0)
        s = driver.read_state()
        truth = sim.read_state()
        assert s.setpoint == 60.0 and s.working_setpoint == pytest.approx(23.0 + 15.0, abs=1e-4)
        assert s.air == pytest.approx(truth.air, abs=1e-4) and s.alarms == ChamberAlarm(0)
        # the float on the wire is low word first (the F4T's default)
        assert [controller.holding[fm.SET_POINT], controller.holding[fm.SET_POINT + 1]] == float_registers(60.0, "little")
        driver.make_safe()
        assert sim.read_state().setpoint == 23.0 and sim.ramp == 0.0
        driver.close()


def test_the_f4t_reports_door_limit_fault_and_loop_off_as_alarms():
    sim, clock = chamber()
    with served(F4TController(sim)) as port:
        driver = f4t(port, clock)
        sim.open_door()
        assert driver.read_state().alarms == ChamberAlarm.DOOR_OPEN
        sim.open_door(False)
        sim.fault()
        assert driver.read_state().alarms == ChamberAlarm.FAULT
        sim.reset()
        sim.set_running(False)
        assert driver.read_state().alarms == ChamberAlarm.NOT_RUNNING
        driver.set_temperature(30.0, 0.0)  # writing the loop to auto runs it again
        assert driver.read_state().alarms == ChamberAlarm(0)
        sim.air = 85.0 + LIMIT_MARGIN + 5.0
        clock.set(1.0)
        assert ChamberAlarm.OVER_TEMPERATURE in driver.read_state().alarms
        driver.close()


def test_the_f4t_refuses_a_set_point_beyond_its_range_with_exception_3_and_holds_the_old_one():
    sim, clock = chamber(range=(-40.0, 85.0))
    controller = F4TController(sim)
    with served(controller) as port:
        wide = f4t(port, clock, range=(-70.0, 180.0))  # a station file wider than the chamber is
        with pytest.raises(DeviceError, match="exception 3 \\(illegal data value\\)"):
            wide.set_temperature(150.0, 0.0)
        assert sim.read_state().setpoint == 23.0
        assert wide.read_state().setpoint == 23.0
        with pytest.raises(DeviceError, match="outside the chamber's range"):
            f4t(port, clock).set_temperature(150.0, 0.0)  # the station's own range: refused before the wire
        wide.close()


def test_a_station_with_the_wrong_word_order_or_units_fails_at_connect_with_the_setting_to_change():
    sim, clock = chamber()
    controller = F4TController(sim)
    with served(controller) as port:
        with pytest.raises(DeviceError, match="word_order: little"):
            f4t(port, clock, word_order="big")
        original = controller.registers
        controller.registers = lambda: {**original(), fm.MODBUS_TCP_UNITS: fm.Code.FAHRENHEIT}
        with pytest.raises(DeviceError, match="in degF over Modbus TCP .* set its Modbus units to degC"):
            f4t(port, clock)
    with pytest.raises(DeviceError, match="cannot connect to the chamber's F4T at tcp://127.0.0.1"):
        f4t(port, clock)  # nothing serves there any more


def test_a_silent_f4t_is_a_timeout_naming_the_request():
    sim, clock = chamber()
    controller = F4TController(sim)
    with served(controller) as port:
        driver = f4t(port, clock)

        async def silent(*_args):
            await asyncio.sleep(5)

        controller.action = silent
        with pytest.raises(DeviceError, match="did not answer reading register 27586-27587 within 1 s"):
            driver.read_state()
        driver.close()


# -- the station file's chamber, and the station built with it ------------------------------------------------

from bench.assembly import build_station  # noqa: E402
from bench.station import load_station  # noqa: E402
from common.errors import ConfigError  # noqa: E402
from common.units import TEMPERATURE, TEMPERATURE_RATE, UnitError, parse_quantity  # noqa: E402
from tests.conftest import BUILTIN_STATION  # noqa: E402

SIMULATED_CHAMBER = """chamber:
  backend: simulated
  model: simulated chamber
  range: {low: -40 degC, high: 85 degC}
  heat_rate: 4 degC/min
  cool_rate: 2 K/min
  simulation: {air_time_constant: 1 min, dut_time_constant: 12 min, self_heating: 2.5 K}
"""


def test_temperatures_and_their_rates_have_a_dimension_of_their_own():
    assert parse_quantity("2 degC/min", TEMPERATURE_RATE).value == pytest.approx(1 / 30)
    assert parse_quantity("-40 degC", TEMPERATURE).value == -40.0
    for wrong, dim in (("25", TEMPERATURE), ("25 ppm", TEMPERATURE), ("2 Hz", TEMPERATURE_RATE), ("2 degC", TEMPERATURE_RATE)):
        with pytest.raises(UnitError, match="temperature"):
            parse_quantity(wrong, dim)


def test_a_station_describes_its_chamber_and_the_simulated_bench_builds_it(write):
    config = load_station(write("st.yaml", BUILTIN_STATION + SIMULATED_CHAMBER))
    c = config.chamber
    assert (c.backend, c.range, c.heat_rate, c.cool_rate, c.safe_setpoint) == ("simulated", (-40.0, 85.0), 4.0, 2.0, 23.0)
    assert (c.thermal.air_tau, c.thermal.dut_tau, c.thermal.self_heating, c.thermal.start) == (60.0, 720.0, 2.5, 23.0)
    assert config.simulated and load_station().chamber is None
    station = build_station(config, seed=1)
    station.chamber.set_temperature(80.0, 0.0)
    station.clock.sleep(3600.0)
    assert station.chamber.read_state().air == pytest.approx(80.0, abs=0.01)
    station.close()  # leaves it at its safe setpoint
    assert station.chamber.read_state().setpoint == 23.0


@pytest.mark.parametrize("old, new, field, message", [
    ("backend: simulated\n  model", "backend: espec\n  model", "chamber.backend", "simulated, f4t"),
    ("{low: -40 degC, high: 85 degC}", "{low: 85 degC, high: -40 degC}", "chamber.range.high", "must rise"),
    ("{low: -40 degC, high: 85 degC}", "{low: -40, high: 85 degC}", "chamber.range.low", "a temperature such as"),
    ("{low: -40 degC, high: 85 degC}", "{low: -400 degC, high: 85 degC}", "chamber.range.low", "from -100 degC"),
    ("{low: -40 degC, high: 85 degC}", "{low: 30 degC, high: 85 degC}", "chamber", "give its safe_setpoint"),
    ("heat_rate: 4 degC/min", "heat_rate: 4 degC", "chamber.heat_rate", "a temperature rate such as '2 degC/min'"),
    ("heat_rate: 4 degC/min", "heat_rate: 1000 degC/min", "chamber.heat_rate", "to 100 degC/min"),
    ("cool_rate: 2 K/min", "cool_rate: nan K/min", "chamber.cool_rate", "temperature rate"),
    ("self_heating: 2.5 K}", "self_heating: 2.5 K, sun: 1}", "chamber.simulation.sun", "unknown field; expected one of air_time_constant"),
    ("backend: simulated\n  model", "backend: f4t\n  model", "chamber.simulation", "belongs to the simulated chamber"),
])
def test_a_chamber_s_values_are_checked_with_file_line_and_field(write, old, new, field, message):
    text = BUILTIN_STATION + SIMULATED_CHAMBER.replace(old, new)
    assert old in SIMULATED_CHAMBER
    path = write("st.yaml", text)
    with pytest.raises(ConfigError) as info:
        load_station(path)
    err = info.value
    assert err.file == str(path) and err.line is not None and field in err.field and message in err.message, str(err)


def test_a_station_with_an_f4t_chamber_connects_to_it(write):
    sim, clock = chamber(range=(-70.0, 180.0))
    with served(F4TController(sim)) as port:
        text = BUILTIN_STATION + (f"chamber:\n  backend: f4t\n  model: Watlow F4T\n  range: {{low: -70 degC, high: 180 degC}}\n"
                                  f"  modbus: {{host: 127.0.0.1, port: {port}, timeout: 2 s}}\n")
        config = load_station(write("st.yaml", text))
        assert not config.simulated and config.chamber.link.port == port and config.chamber.link.word_order == "little"
        station = build_station(config, seed=1, clock=clock)
        station.chamber.set_temperature(150.0, 5.0)
        assert sim.read_state().setpoint == 150.0 and sim.ramp == 5.0
        station.close()
        assert sim.read_state().setpoint == 23.0  # sent to its safe setpoint over the wire


def test_a_real_chamber_s_thermal_model_sets_the_plan_s_estimate(write):
    """An f4t chamber's 'estimate' block: the plan's temperature steps take its time constants
    (a slower DUT soaks longer); a simulated chamber refuses one (its model is its simulation)."""
    from bench.plan import compile_plan
    from bench.procedure import load_procedure

    base = (BUILTIN_STATION + "chamber:\n  backend: f4t\n  range: {low: -40 degC, high: 85 degC}\n"
            "  modbus: {host: 127.0.0.1, port: 1502}\n")
    slow = base + "  estimate: {air_time_constant: 2 min, dut_time_constant: 30 min, self_heating: 1 K}\n"
    procedure = load_procedure(write("t.yaml", "procedure: t\nsteps:\n  - temperature: {setpoint: 60 degC, ramp: 2 degC/min, "
                                               "soak: {rate: 0.05 degC/min, time: 5 min}}\n"))
    model = load_station(write("slow.yaml", slow)).chamber.thermal
    assert (model.air_tau, model.dut_tau, model.self_heating) == (120.0, 1800.0, 1.0)
    default = compile_plan(procedure, load_station(write("d.yaml", base)))
    slower = compile_plan(procedure, load_station(write("s.yaml", slow)))
    assert default.ok and slower.ok
    # the DUT's lag after the ramp, Td ln(R / rate), with Td 30 min against 10 min
    assert slower.steps[0].estimated_duration - default.steps[0].estimated_duration == pytest.approx(
        (1800.0 - 600.0) * math.log(2.0 / 0.05) + 60.0, rel=0.05)
    with pytest.raises(ConfigError, match="an 'estimate' block belongs to a real chamber") as info:
        load_station(write("bad.yaml", BUILTIN_STATION + SIMULATED_CHAMBER + "  estimate: {dut_time_constant: 30 min}\n"))
    assert "chamber.estimate" in info.value.field


def test_the_virtual_bench_serves_the_station_s_chamber_as_an_f4t_and_its_station_text_reaches_it(write):
    from bench.virtual_bench import VirtualBench, VirtualBenchOptions

    config = load_station(write("st.yaml", BUILTIN_STATION + SIMULATED_CHAMBER))
    with VirtualBench(config, VirtualBenchOptions(port=0)) as vb:
        served_config = load_station(write("virtual.yaml", vb.station_text()))
        assert served_config.chamber.backend == "f4t" and served_config.chamber.link.port == vb.chamber_port
        assert served_config.chamber.range == (-40.0, 85.0) and served_config.chamber.heat_rate == 4.0
        station = build_station(served_config, seed=1)
        try:
            station.chamber.set_temperature(40.0, 2.0)
            assert vb.station.chamber.setpoint == 40.0 and vb.station.chamber.ramp == 2.0
            state = station.chamber.read_state()
            assert state.air == pytest.approx(23.0, abs=0.1) and state.setpoint == 40.0 and not state.alarmed
        finally:
            station.close()
        assert vb.station.chamber.setpoint == 23.0  # closing the station left it at its safe setpoint


def test_the_user_s_own_virtual_bench_is_found_by_port_virtual_bench(write, tmp_path, monkeypatch):
    from bench.virtual_bench import VirtualBench, VirtualBenchOptions
    from drivers.sim import instance

    runtime = tmp_path / "run"
    runtime.mkdir(mode=0o700)
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(runtime))
    config = load_station(write("st.yaml", BUILTIN_STATION + SIMULATED_CHAMBER))
    text = None
    with VirtualBench(config, VirtualBenchOptions(port=0, link_dir=str(instance.user_folder()))) as vb:
        text = vb.station_text()
        assert "port: virtual-bench" in text.split("chamber:")[1]
        served_config = load_station(write("virtual.yaml", text))
        assert served_config.chamber.link.virtual_bench
        station = build_station(served_config, seed=1)
        try:
            assert station.chamber.link.port == vb.chamber_port
        finally:
            station.close()
    with pytest.raises(DeviceError, match="cannot connect to the chamber's F4T at tcp://127.0.0.1:virtual-bench: no bench simulate"):
        F4TChamber(served_config.chamber, VirtualClock())
