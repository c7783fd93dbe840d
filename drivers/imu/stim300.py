"""STIM300 IMU driver: normal-mode datagrams over a serial link (pyserial).

A reader thread drains the port in pieces of at most ``READ_TIMEOUT`` and
parses them as they come (:class:`~drivers.imu.stim300_format.StreamParser`),
so the port's buffer never fills at 2000 Hz. ``port`` may be a device path
(``/dev/ttyUSB0``, a pty) or any pyserial URL (``socket://host:port``).

Sample times: the unit samples on its own crystal; sample ``k`` (the
unwrapped counter) is given the bench time ``offset + k / rate``, where
``offset`` is the smallest ``arrival - latency - k / rate`` seen over the
last ``OFFSET_WINDOW`` seconds: arrival times only ever run late, so their
lower envelope is the transport delay's floor, and the window follows a
slow drift between the unit's clock and the bench's. The offset slews
towards a new floor by at most ``OFFSET_SLEW`` of a period per sample, so
sample times always increase. See ``docs/stim300.md``.
"""

from __future__ import annotations

import collections
import logging
import threading
from dataclasses import dataclass

import numpy as np

from common.errors import DeviceError
from drivers.imu import stim300_format as fmt
from drivers.imu.protocol import ImuSamples
from drivers.sim import instance

log = logging.getLogger("bench")

READ_TIMEOUT = 0.005  # s: the longest a reader-thread read waits
OFFSET_WINDOW = 10.0  # s of arrivals the time offset is the minimum over
OFFSET_SLEW = 0.1  # the offset changes by at most this fraction of a sample period per sample
G = 9.80665  # m/s^2 per g, the STIM300's own definition
IDENTIFY_AFTER = 8192  # bytes received without one good datagram before the stream is examined
CRLF_EVIDENCE = 8  # datagrams followed by CR LF, with termination off, before the station is called wrong


@dataclass(frozen=True)
class Stim300Link:
    """Serial settings. ``port`` a device, pyserial URL or
    ``virtual-bench://NAME`` (the pty the user's running ``bench simulate``
    serves as NAME); ``datagram`` the configured normal-mode identifier,
    ``termination`` whether CR LF follows each datagram,
    ``accelerometer_range`` in g (5, 10, 30, 80), ``counter_step`` how much
    the counter advances per datagram."""

    port: str
    baudrate: int = 921600
    datagram: int = 0x93
    termination: bool = False
    accelerometer_range: int = 10
    counter_step: int = 1


class Stim300:
    """An :class:`~drivers.imu.protocol.Imu` reading a STIM300.

    ``clock`` is the bench clock that stamps arrivals. Samples: gyro rad/s,
    accel m/s^2 (NaN for datagrams without accelerometers), temperature the
    mean of the gyro temperatures in degC (NaN without temperatures), status
    the gyro status byte in bits 0-7 and the accelerometer's in bits 8-15.
    """

    def __init__(self, name: str, serial_number: str, sample_rate_hz: float, link: Stim300Link, clock):
        import serial

        self.name = name
        self.serial = serial_number
        self.sample_rate_hz = sample_rate_hz
        self.link = link
        self.clock = clock
        self.layout = fmt.layout(link.datagram, link.termination)
        try:
            self.port = serial.serial_for_url(instance.resolve_device(link.port), baudrate=link.baudrate, timeout=READ_TIMEOUT)
        except DeviceError as exc:  # a virtual-bench:// port and no virtual bench
            raise DeviceError(f"IMU {name}: cannot open serial port {link.port!r}: {exc}") from None
        except (serial.SerialException, ValueError, OSError) as exc:
            hint = (" (if it is the virtual bench's, start `bench simulate` first)"
                    if instance.is_virtual_device(link.port) else "")
            raise DeviceError(f"IMU {name}: cannot open serial port {link.port!r}: {exc}{hint}") from exc
        self._lock = threading.Lock()
        self._blocks: list[ImuSamples] = []
        self._thread: threading.Thread | None = None
        self._running = threading.Event()
        self._error: DeviceError | None = None
        self._reset()

    def _reset(self) -> None:
        self.parser = fmt.StreamParser(self.layout, self.link.accelerometer_range)
        self._bytes = 0
        self._dropped = 0
        self._flagged = 0
        self._last_raw: int | None = None
        self._last_index = -1
        self._suspect_gaps = 0
        self._offsets: collections.deque[tuple[float, float]] = collections.deque()
        self._offset: float | None = None
        self._tail = b""

    # -- Imu protocol ---------------------------------------------------------------------------
    def start(self) -> None:
        if self._thread is not None:
            return
        self.port.reset_input_buffer()
        self._reset()
        self._running.set()
        self._thread = threading.Thread(target=self._read_loop, name=f"stim300-{self.name}", daemon=True)
        self._thread.start()

    def read(self) -> ImuSamples:
        with self._lock:
            blocks, self._blocks = self._blocks, []
        if not blocks:
            if self._error is not None:
                raise self._error
            if self._bytes >= IDENTIFY_AFTER and self.parser.counters.datagrams == 0:
                raise DeviceError(self._identify())
            return ImuSamples.empty()
        crlf = self.parser.crlf_gaps
        if not self.link.termination and crlf >= CRLF_EVIDENCE and 2 * crlf >= self.parser.counters.datagrams:
            raise DeviceError(
                f"IMU {self.name} on {self.link.port!r}: its 0x{self.link.datagram:02X} datagrams are each followed by "
                "CR LF, and the station says termination: false; set termination: true in its stim300 block")
        if len(blocks) == 1:
            return blocks[0]
        return ImuSamples(*(np.concatenate([getattr(b, f) for b in blocks]) for f in ImuSamples.__dataclass_fields__))

    def stop(self) -> None:
        self._running.clear()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self._thread = None

    def close(self) -> None:
        self.stop()
        self.port.close()

    def link_statistics(self) -> dict[str, int]:
        c = self.parser.counters
        return {"bytes": self._bytes, "datagrams": c.datagrams, "crc_errors": c.crc_errors, "resyncs": c.resyncs,
                "garbage_bytes": c.garbage_bytes, "unsynced_bytes": c.unsynced_bytes,
                "dropped_datagrams": self._dropped, "suspect_gaps": self._suspect_gaps, "status_flagged": self._flagged}

    # -- reader thread --------------------------------------------------------------------------
    def _read_loop(self) -> None:
        while self._running.is_set():
            try:
                data = self.port.read(65536)
            except Exception as exc:  # pyserial raises SerialException, OSError or TypeError on a vanished port
                self._error = DeviceError(f"IMU {self.name}: lost serial port {self.link.port!r}: {exc}")
                return
            if not data:
                continue
            arrival = self.clock.now()
            self._bytes += len(data)
            try:
                if self.parser.counters.datagrams == 0:
                    self._tail = (self._tail + data)[-IDENTIFY_AFTER:]
                datagrams, _ = self.parser.feed(data)
                if len(datagrams):
                    samples = self._samples(datagrams, arrival)
                    with self._lock:
                        self._blocks.append(samples)
            except Exception as exc:  # a bug must end the run with its cause, not look like a silent IMU
                self._error = DeviceError(f"IMU {self.name}: the reader failed on {len(data)} bytes: {type(exc).__name__}: {exc}")
                return

    def _samples(self, d: fmt.Datagrams, arrival: float) -> ImuSamples:
        raw = d.counter.astype(np.int64)
        step, fs, n = self.link.counter_step, self.sample_rate_hz, len(d)
        advance = np.diff(raw) % 256  # counter units from each datagram to the next
        advance[advance == 0] = 256
        head = 0 if self._last_raw is None else int(raw[0] - self._last_raw) % 256 or 256
        increments = np.concatenate([[head], advance]) // step
        index = self._last_index + (self._last_raw is None) + np.cumsum(increments)
        lost = increments[1:] - 1 if self._last_raw is None else increments - 1
        self._dropped += int(lost[lost > 0].sum())
        self._last_raw, self._last_index = int(raw[-1]), int(index[-1])
        candidate = float(np.min(arrival - d.latency_us * 1e-6 - index / fs))
        if self._offsets and candidate - self._offsets[-1][1] > 0.9 * 256 * step / fs:
            # late by a whole counter turn or more: a silence in which >= 256 datagrams were lost, or a
            # transport delay that long; the counter cannot tell them apart, so it is counted, not guessed
            self._suspect_gaps += 1
        self._offsets.append((arrival, candidate))
        while self._offsets[0][0] < arrival - OFFSET_WINDOW:
            self._offsets.popleft()
        target = min(c for _, c in self._offsets)
        if self._offset is None:
            offset = np.full(n, target)
        else:  # slew towards the new floor, so that sample times never go backwards
            limit = OFFSET_SLEW * np.arange(1, n + 1) / fs
            offset = self._offset + np.clip(target - self._offset, -limit, limit)
        self._offset = float(offset[-1])
        status = d.status["gyro"].astype(np.uint16)
        if "accel" in d.status:
            status |= d.status["accel"].astype(np.uint16) << 8
        flagged = np.zeros(n, bool)
        for s in (*d.status.values(), *d.temperature_status.values()):
            flagged |= s != 0
        self._flagged += int(flagged.sum())
        accel = d.values["accel"] * G if "accel" in d.values else np.full((n, 3), np.nan)
        temperature = d.temperature["gyro"].mean(axis=1) if "gyro" in d.temperature else np.full(n, np.nan)
        return ImuSamples(offset + index / fs, index, np.radians(d.values["gyro"]), accel, temperature, status)

    def _identify(self) -> str:
        """Why no datagram came: another configured datagram type, or no datagrams at all."""
        found = {}  # ident -> termination; a terminated stream also parses unterminated, so that is tried second
        for ident in fmt.IDENTIFIERS:
            for termination in (True, False):
                if len(fmt.StreamParser(fmt.layout(ident, termination)).feed(self._tail)[0]) >= 3:
                    found[ident] = termination
                    break
        configured = f"0x{self.link.datagram:02X} datagram" + (" with CR LF" if self.link.termination else "")
        where = f"IMU {self.name} on {self.link.port!r}: {self._bytes} bytes received and no valid {configured}"
        if self.link.datagram in found:  # the right datagram, the other termination
            crlf = found[self.link.datagram]
            return (f"{where}; the unit sends 0x{self.link.datagram:02X} datagrams {'with' if crlf else 'without'} CR LF: "
                    f"set termination: {'true' if crlf else 'false'} in the station's stim300 block")
        if found:
            held = ", ".join(f"0x{i:02X}" + (" with CR LF" if t else "") for i, t in found.items())
            return f"{where}; the stream holds {held} datagrams: set the station's datagram (and termination) to match the unit"
        return f"{where}, nor any other STIM300 datagram: check the baud rate ({self.link.baudrate}) and the wiring"
