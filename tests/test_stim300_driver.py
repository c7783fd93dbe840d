"""The STIM300 driver on a pty fed by the simulated STIM300, and on a TCP
socket through pyserial's socket:// URL: counters, drops, corruption,
timing, throughput at 2000 Hz, and clear errors."""

from __future__ import annotations

import socket
import threading
import time
from dataclasses import replace

import numpy as np
import pytest

from bench.assembly import build_station
from common.clock import RealClock
from common.errors import DeviceError
from drivers.imu import stim300_format as f
from drivers.imu.stim300 import Stim300, Stim300Link
from drivers.sim.stim300_emitter import Stim300Emitter


def _emitter(station, rate_hz=1000.0, ident=0x93, seed=0):
    config = replace(station, imus=tuple(replace(i, sample_rate_hz=rate_hz) for i in station.imus))
    clock = RealClock()
    sim = build_station(config, seed, clock)
    lock = threading.Lock()
    emitter = Stim300Emitter(sim.imus["imu1"], ident, lock, seed=seed)
    return emitter, clock


def _collect(imu, seconds):
    blocks, end = [], time.monotonic() + seconds
    while time.monotonic() < end:
        time.sleep(0.05)
        blocks.append(imu.read())
    blocks.append(imu.read())
    return {k: np.concatenate([getattr(b, k) for b in blocks]) for k in ("time", "counter", "gyro", "accel", "status")}


@pytest.fixture
def emitter(station):
    e, clock = _emitter(station)
    e.start()
    yield e, clock
    e.close()


def test_samples_arrive_complete_and_in_si(emitter):
    e, clock = emitter
    imu = Stim300("imu1", "SN1", 1000.0, Stim300Link(port=e.path), clock)
    imu.start()
    try:
        s = _collect(imu, 1.5)
    finally:
        imu.close()
    n = len(s["counter"])
    assert n > 1200
    assert np.array_equal(s["counter"], np.arange(s["counter"][0], s["counter"][0] + n))  # no gap, unwrapped past 255
    # the time offset slews to its floor by at most 10 % of a period per sample: times always increase
    dt = np.diff(s["time"])
    assert np.all(dt >= 0.9e-3 - 1e-12) and np.all(dt <= 1.1e-3 + 1e-12)
    assert np.median(dt) == pytest.approx(1e-3, abs=1e-9)
    # at rest with z up: about +1 g on z plus the paper's 250 mg bias; gyro z bias 1.682 deg/s + g-term 0.05 deg/s
    assert np.mean(s["accel"][:, 2]) == pytest.approx(9.80 + 0.25 * 9.80665, abs=0.05)
    assert np.mean(s["gyro"][:, 2]) == pytest.approx(np.radians(1.682 + 0.05), abs=np.radians(0.02))
    assert not s["status"].any()
    stats = imu.link_statistics()
    assert stats["crc_errors"] == stats["dropped_datagrams"] == stats["resyncs"] == 0
    # bench time of each sample: never ahead of its arrival, and late by less than a few ms
    assert s["time"][-1] <= clock.now()


def test_drops_and_corruption_are_counted_exactly(emitter):
    e, clock = emitter
    imu = Stim300("imu1", "SN1", 1000.0, Stim300Link(port=e.path), clock)
    imu.start()
    try:
        time.sleep(0.3)
        e.drop_probability, e.corrupt_probability = 0.02, 0.02
        time.sleep(1.5)
        e.drop_probability = e.corrupt_probability = 0.0
        time.sleep(0.3)
        s = _collect(imu, 0.1)
    finally:
        imu.close()
    stats = imu.link_statistics()
    assert e.counts["corrupted"] > 5 and e.counts["dropped_injected"] > 5
    assert stats["crc_errors"] == e.counts["corrupted"]
    assert stats["dropped_datagrams"] == e.counts["corrupted"] + e.counts["dropped_injected"]
    missing = np.setdiff1d(np.arange(s["counter"][0], s["counter"][-1] + 1), s["counter"])
    assert len(missing) == stats["dropped_datagrams"]


def test_keeps_up_with_2000_hz(station):
    e, clock = _emitter(station, rate_hz=2000.0, ident=0xA7)
    e.start()
    imu = Stim300("imu1", "SN1", 2000.0, Stim300Link(port=e.path, datagram=0xA7), clock)
    try:
        imu.start()
        overflow_before = e.counts["dropped_overflow"]
        s = _collect(imu, 3.0)
    finally:
        imu.close()
        e.close()
    assert len(s["counter"]) > 5500
    assert imu.link_statistics()["dropped_datagrams"] == 0
    assert e.counts["dropped_overflow"] == overflow_before  # the reader never let the pty fill


def test_socket_url_and_counter_gaps():
    """pyserial's socket:// transport. A 200-sample silence is counted exactly;
    a 600-sample one (two counter turns and more) cannot be told from a
    transport delay by the 8-bit counter: it is flagged as a suspect gap."""
    lay = f.layout(0x91)
    server = socket.create_server(("127.0.0.1", 0))
    port = server.getsockname()[1]

    def serve():
        conn, _ = server.accept()
        with conn:
            for k in range(0, 1600, 10):
                if not (300 <= k < 500 or 800 <= k < 1400):
                    idx = np.arange(k, k + 10)
                    zeros = np.zeros((10, 3))
                    status = {"accel": np.full(10, f.StatusBit.OVERLOAD | f.StatusBit.Z, np.uint8)} if k == 100 else None
                    conn.sendall(f.encode(lay, idx, np.full(10, 100), {"gyro": zeros, "accel": zeros}, status).tobytes())
                time.sleep(0.01)
            time.sleep(1.0)

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    imu = Stim300("imu1", "SN1", 1000.0, Stim300Link(port=f"socket://127.0.0.1:{port}", datagram=0x91), RealClock())
    imu.start()
    try:
        s = _collect(imu, 2.2)
        thread.join(5.0)
    finally:
        imu.close()
        server.close()
    steps = np.diff(s["counter"])  # the first datagrams may go before the driver starts: look at the steps
    assert sorted(steps[steps != 1]) == [600 % 256 + 1, 201]
    stats = imu.link_statistics()
    assert stats["dropped_datagrams"] == 200 + 600 % 256
    assert stats["suspect_gaps"] == 1
    # the accelerometer's status byte (overload on z) in bits 8-15 of the samples' status, and counted
    assert stats["status_flagged"] == 10
    assert set(s["status"][s["status"] != 0]) == {(0x10 | 0x04) << 8}


def test_wrong_datagram_type_is_named(emitter):
    e, clock = emitter
    imu = Stim300("imu1", "SN1", 1000.0, Stim300Link(port=e.path, datagram=0x91), clock)
    imu.start()
    try:
        deadline = time.monotonic() + 5
        with pytest.raises(DeviceError, match=r"no valid 0x91 datagram; the stream holds 0x93 datagrams"):
            while time.monotonic() < deadline:
                imu.read()
                time.sleep(0.05)
    finally:
        imu.close()


def test_missing_port_is_a_clear_error():
    with pytest.raises(DeviceError, match=r"IMU imu1: cannot open serial port '/dev/does-not-exist'") as error:
        Stim300("imu1", "SN1", 1000.0, Stim300Link(port="/dev/does-not-exist"), RealClock())
    assert "bench simulate" not in str(error.value)  # a real port: no virtual-bench hint


@pytest.mark.parametrize("unit_sends_crlf", [True, False])
def test_a_termination_mismatch_is_named(station, unit_sends_crlf):
    """CR LF read with termination: false decodes (CR LF is outside the CRC) with a resync per
    datagram: the driver says so; the opposite finds no datagram and says which setting is wrong."""
    config = replace(station, imus=tuple(replace(i, sample_rate_hz=1000.0) for i in station.imus))
    clock = RealClock()
    sim = build_station(config, 0, clock)
    e = Stim300Emitter(sim.imus["imu1"], 0x93, threading.Lock(), termination=unit_sends_crlf)
    e.start()
    imu = Stim300("imu1", "SN1", 1000.0, Stim300Link(port=e.path, termination=not unit_sends_crlf), clock)
    imu.start()
    expected = (r"0x93 datagrams are each followed by CR LF, and the station says termination: false; set termination: true"
                if unit_sends_crlf else
                r"no valid 0x93 datagram with CR LF; the unit sends 0x93 datagrams without CR LF: set termination: false")
    try:
        deadline = time.monotonic() + 5
        with pytest.raises(DeviceError, match=expected):
            while time.monotonic() < deadline:
                imu.read()
                time.sleep(0.05)
    finally:
        imu.close()
        e.close()


def test_a_missing_virtual_bench_port_suggests_bench_simulate(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path))
    with pytest.raises(DeviceError, match=r"cannot open serial port 'virtual-bench://imu1': no bench simulate of yours "
                                          r"is running: start `bench simulate`"):
        Stim300("imu1", "SN1", 1000.0, Stim300Link(port="virtual-bench://imu1"), RealClock())
    link = str(tmp_path / "imu-bench" / "imu1")  # a link a --write-station file names, its bench gone
    with pytest.raises(DeviceError, match=r"cannot open serial port .*\(if it is the virtual bench's, "
                                          r"start `bench simulate` first\)"):
        Stim300("imu1", "SN1", 1000.0, Stim300Link(port=link), RealClock())
