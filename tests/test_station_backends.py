"""Station files for the real backends: the modbus table and stim300 IMUs,
their defaults, and clear errors (file:line: field) for bad settings."""

from __future__ import annotations

import pytest

from bench.station import load_station, parse_station
from bench.virtual_bench import VirtualBench, VirtualBenchOptions
from common.errors import ConfigError
from common.yamlfile import load_text
from tests.conftest import ROOT

SHIPPED = ROOT / "stations" / "virtual-bench.yaml"


def _parse(text):
    return parse_station(load_text(text, "st.yaml"), text, "st.yaml")


def test_shipped_virtual_bench_station_matches_bench_simulate(station):
    from drivers.sim.instance import user_folder

    config = load_station(SHIPPED)
    assert config.table.backend == "modbus" and config.table.link.virtual_bench
    assert config.table.link.address == "tcp://127.0.0.1:virtual-bench"
    imu = config.imus[0]
    assert imu.backend == "stim300" and imu.link.port == "virtual-bench://imu1" and imu.link.datagram == 0x93
    assert config.table.axes == station.table.axes and config.site == station.site
    # what `bench simulate` with its defaults serves: the file stays true to the command
    vb = VirtualBench(station, VirtualBenchOptions(link_dir=str(user_folder())))
    try:
        generated = vb.station_text()
    finally:
        vb.close()
    assert SHIPPED.read_text().endswith(generated)


def test_rtu_link_and_stim300_options():
    text = SHIPPED.read_text().replace(
        "    transport: tcp\n    host: 127.0.0.1\n    port: virtual-bench\n",
        "    transport: rtu\n    device: /dev/ttyUSB1\n    baudrate: 57600\n    parity: E\n",
    ).replace("    datagram: '0x93'\n", "    datagram: 0xA7\n    termination: true\n    counter_step: 2\n").replace(
        "accelerometer_range: 10 g", "accelerometer_range: 30 g").replace("word_order: big", "word_order: little")
    config = _parse(text)
    link = config.table.link
    assert (link.transport, link.device, link.baudrate, link.parity, link.word_order) == ("rtu", "/dev/ttyUSB1", 57600, "E", "little")
    s = config.imus[0].link
    assert (s.datagram, s.termination, s.counter_step, s.accelerometer_range) == (0xA7, True, 2, 30)


BAD = [
    ("    transport: tcp\n", "    transport: udp\n", r"st.yaml:\d+: table.modbus.transport: expected one of tcp, rtu, got 'udp'"),
    ("    host: 127.0.0.1\n    port: virtual-bench\n", "", r"table.modbus: Modbus TCP needs 'host' and 'port'"),
    ("    port: virtual-bench\n", "    port: fifty\n", r"table.modbus.port: expected a whole number, got 'fifty'"),
    ("    word_order: big\n", "    word_order: middle\n", r"table.modbus.word_order: expected one of big, little"),
    ("    datagram: '0x93'\n", "    datagram: '0x95'\n", r"imus\[0\].stim300.datagram: expected a STIM300 normal-mode datagram identifier \(0x90,"),
    ("accelerometer_range: 10 g", "accelerometer_range: 20 g", r"accelerometer_range: expected one of 5 g, 10 g, 30 g, 80 g"),
    ("  sample_rate: 1000 Hz\n", "  sample_rate: 800 Hz\n", r"imus\[0\].sample_rate: a STIM300 samples at 125 Hz, 250 Hz, 500 Hz, 1000 Hz, 2000 Hz"),
    ("    port: virtual-bench://imu1\n", "", r"imus\[0\].stim300: missing required field 'port'"),
    ("    baudrate: 921600\n", "    baudrate: 921600\n    parity: N\n", r"st.yaml:\d+: imus\[0\].stim300.parity: unknown field"),
]


@pytest.mark.parametrize("find, replace, message", BAD)
def test_bad_backend_settings(find, replace, message):
    text = SHIPPED.read_text()
    assert find in text
    with pytest.raises(ConfigError, match=message):
        _parse(text.replace(find, replace, 1))


def test_baud_rate_must_carry_the_datagrams():
    text = SHIPPED.read_text().replace("  sample_rate: 1000 Hz\n", "  sample_rate: 2000 Hz\n")
    assert _parse(text).imus[0].sample_rate_hz == 2000  # 38 bytes x 10 bits x 2000 Hz fit in 921600 bit/s
    with pytest.raises(ConfigError, match=r"st.yaml:\d+: imus\[0\].stim300.baudrate: datagram 0x93 at 2000 Hz needs "
                                          r"760,000 bit/s; the baud rate 460800 is too low"):
        _parse(text.replace("baudrate: 921600", "baudrate: 460800"))


def test_backend_blocks_belong_to_their_backend(station_text):
    with pytest.raises(ConfigError, match=r"table.modbus: a 'modbus' block belongs to the modbus backend, not 'simulated'"):
        _parse(station_text.replace("  simulation:\n    servo_frequency", "  modbus: {transport: tcp}\n  simulation:\n    servo_frequency"))
    with pytest.raises(ConfigError, match=r"table: a modbus table needs a 'modbus' block"):
        _parse(station_text.replace("  backend: simulated\n  model: 3-axis", "  backend: modbus\n  model: 3-axis"))
    with pytest.raises(ConfigError, match=r"imus\[0\]: a stim300 IMU needs a 'stim300' block"):
        _parse(station_text.replace("    backend: simulated\n    model: tactical", "    backend: stim300\n    model: tactical"))


def test_simulated_imu_needs_the_simulated_table():
    text = SHIPPED.read_text().replace("  backend: stim300\n", "  backend: simulated\n").replace(
        "  stim300:\n", "  simulation: {accelerometer: {}, gyroscope: {}}\n  unused:\n")
    text = text[:text.index("  unused:\n")]
    with pytest.raises(ConfigError, match=r"imus\[0\].backend: a simulated IMU rides the simulated table; this station's table is 'modbus'"):
        _parse(text)
