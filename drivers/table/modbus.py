"""Rate-table driver for controllers that implement the bench's Modbus
register map (``docs/modbus-register-map.md``), over Modbus TCP or RTU.

A poller thread reads every axis' input block in one request at the station's
state rate and stamps each state with the bench clock at the middle of its
request, and writes the host heartbeat the controller's watchdog expects.
Commands are written as one block per axis, sequence number last, and
confirmed by the controller's acknowledged sequence and result. Connection
loss, timeouts, exception responses and replies that are no valid reply to
the request (garbage, a wrong length, a bad CRC, another function code or
unit, too few registers) become :class:`DeviceError` naming the server, the
request and what came back: a controller that answered wrongly is never
reported as one that did not answer. On connecting, the driver checks the map
version, the axis count and the word order (the controller's uptime must
advance by the time that passes), so a mismatched station fails at once
with the setting to change, not later as a table that never settles.
"""

from __future__ import annotations

import ipaddress
import logging
import math
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, replace

import numpy as np

from analysis.kinematics import wrap_angle
from common.errors import DeviceError
from drivers.sim import instance
from drivers.table import modbus_map as mm
from drivers.table.protocol import FAULT_FLAGS, AxisFlag, TableStates

log = logging.getLogger("bench")
logging.getLogger("pymodbus").setLevel(logging.CRITICAL)  # it logs every retry; our errors say what happened

ACK_TIMEOUT = 1.0  # s for the controller to acknowledge a command
UPTIME_PROBE = 0.5  # s at most spent at connect waiting for the controller's uptime to advance
SEQUENCE_SKIP = 256  # a new session's first sequence number per axis, past the controller's last acknowledged


@dataclass(frozen=True)
class ModbusLink:
    """Where and how to reach the table controller.

    ``transport`` ``tcp`` (``host``, ``port``) or ``rtu`` (``device``, a serial
    port path or pyserial URL, ``baudrate``, ``parity``); ``unit`` the Modbus
    device id; ``timeout`` s per request; ``watchdog`` s written to the
    controller (0 turns it off); ``word_order`` of float32 registers.
    ``virtual_bench``: the port is that of the user's own running ``bench
    simulate`` (station ``port: virtual-bench``), found when connecting; a
    ``device`` may likewise be ``virtual-bench://table-rtu``.
    """

    transport: str = "tcp"
    host: str = "127.0.0.1"
    port: int = 502
    device: str = ""
    baudrate: int = 115200
    parity: str = "N"
    unit: int = 1
    timeout: float = 0.5
    watchdog: float = 1.0
    word_order: str = "big"
    virtual_bench: bool = False

    @property
    def address(self) -> str:
        if self.transport == "tcp":
            return f"tcp://{self.host}:{instance.PORT_TOKEN if self.virtual_bench else self.port}"
        return f"rtu:{self.device}@{self.baudrate}"

    def resolved(self) -> "ModbusLink":
        """This link with a ``virtual-bench`` port or device replaced by the
        user's running virtual bench's (DeviceError when none runs)."""
        try:
            if self.transport == "tcp" and self.virtual_bench:
                return replace(self, port=instance.resolve_port(), virtual_bench=False)
            if self.transport == "rtu":
                return replace(self, device=instance.resolve_device(self.device))
        except DeviceError as exc:
            raise DeviceError(f"cannot connect to the table's Modbus server at {self.address}: {exc}") from None
        return self

    def might_be_the_virtual_bench(self) -> bool:
        if self.transport == "rtu":
            return instance.is_virtual_device(self.device)
        try:
            return self.host == "localhost" or ipaddress.ip_address(self.host).is_loopback
        except ValueError:
            return False


class _NoAnswer(DeviceError):
    """A request the controller did not answer within the link's timeout."""


class ModbusTable:
    """A :class:`~drivers.table.protocol.RateTable` over Modbus.

    ``axes`` are the station's axis configs (names, ranges, limits), ``clock``
    the bench clock that stamps states.
    """

    def __init__(self, link: ModbusLink, axes, state_rate_hz: float, clock):
        from pymodbus.client import ModbusSerialClient, ModbusTcpClient

        self.link = link = link.resolved()
        self.axes = tuple(axes)
        self.axis_names = tuple(a.name for a in self.axes)
        self.clock = clock
        self._period = 1.0 / state_rate_hz
        self._sent = self._heard = b""  # the last request's frame and the bytes that came back for it
        if link.transport == "tcp":
            self.client = ModbusTcpClient(link.host, port=link.port, timeout=link.timeout, retries=0, trace_packet=self._trace)
        else:
            self.client = ModbusSerialClient(link.device, baudrate=link.baudrate, parity=link.parity, timeout=link.timeout,
                                             retries=0, trace_packet=self._trace)
        self._io = threading.Lock()  # one request at a time on the link
        self._buffer: list[tuple[float, np.ndarray]] = []
        self._buffer_lock = threading.Lock()
        self._error: DeviceError | None = None
        self._closing = threading.Event()
        self._sequence = [0] * len(self.axes)
        self._fault_codes = np.zeros(len(self.axes), np.uint16)
        self._heartbeat = 0
        self.statistics = {"requests": 0, "polls": 0}
        if not self.client.connect():
            hint = (" (nothing serves there: if it is the virtual bench, start `bench simulate` first)"
                    if link.might_be_the_virtual_bench() else "")
            raise DeviceError(f"cannot connect to the table's Modbus server at {link.address}{hint}")
        try:
            self._handshake()
        except DeviceError:
            self.client.close()
            raise
        self._poller = threading.Thread(target=self._poll_loop, name="modbus-table-poller", daemon=True)
        self._poller.start()

    # -- requests ---------------------------------------------------------------------------------
    def _trace(self, sending: bool, data: bytes) -> bytes:
        """pymodbus's hook on the wire, kept for the error of a failed request:
        pymodbus drops bytes it cannot frame and reports only a timeout."""
        if sending:
            self._sent, self._heard = data, b""
        else:  # pymodbus passes its unconsumed buffer: new bytes extend it, or follow a frame it consumed
            self._heard = data if data.startswith(self._heard) else self._heard + data
        return data

    def _request(self, what: str, call, *args, **kwargs):
        from pymodbus.exceptions import ConnectionException, ModbusException

        with self._io:
            self.statistics["requests"] += 1
            try:
                response = call(*args, device_id=self.link.unit, **kwargs)
            except ConnectionException as exc:
                raise DeviceError(f"lost the Modbus connection to the table at {self.link.address} ({what}): {exc}") from exc
            except ModbusException as exc:
                if self._heard:
                    problem = reply_problem(self._sent, self._heard, self.link.transport == "rtu")
                    raise DeviceError(f"the table at {self.link.address} answered {what} with {problem}") from exc
                raise _NoAnswer(f"the table at {self.link.address} did not answer {what} within {self.link.timeout:g} s: {exc}") from exc
            except OSError as exc:
                raise DeviceError(f"lost the Modbus link to the table at {self.link.address} ({what}): {exc}") from exc
            function = self._sent[1 if self.link.transport == "rtu" else 7]
        if response.function_code & 0x7F != function:  # pymodbus decodes any known function's reply
            raise DeviceError(f"the table at {self.link.address} answered {what} with "
                              f"{_function_problem(response.function_code, function)}")
        if response.isError():
            code = getattr(response, "exception_code", None)
            hint = (f": no device answers there as unit {self.link.unit}; check the station's table.modbus.unit"
                    if code in (10, 11) else "")
            raise DeviceError(f"the table at {self.link.address} answered {what} with Modbus exception {code} "
                              f"({_EXCEPTIONS.get(code, 'unknown')}){hint}")
        return response

    def _read_inputs(self, start: int, count: int) -> np.ndarray:
        what = f"reading input registers {start}-{start + count - 1}"
        r = self._request(what, self.client.read_input_registers, start, count=count)
        if len(r.registers) != count:
            raise DeviceError(f"the table at {self.link.address} answered {what} with "
                              f"{_count(len(r.registers), 'register')} where {count} were asked for")
        return np.asarray(r.registers, dtype=np.uint16)

    def _write(self, address: int, values: list[int], what: str) -> None:
        what = f"{what} (writing holding registers {address}-{address + len(values) - 1})"
        r = self._request(what, self.client.write_registers, address, values)
        if (r.address, r.count) != (address, len(values)):  # the reply echoes what was written
            raise DeviceError(f"the table at {self.link.address} answered {what} by confirming "
                              f"{_count(r.count, 'register')} at {r.address}")

    def _handshake(self) -> None:
        try:
            head = self._read_inputs(0, mm.AXIS_BASE)  # the global block alone: any map version has it
        except _NoAnswer as exc:
            raise DeviceError(f"{exc} (a controller does not answer requests for another unit id: "
                              f"is {self.link.unit}, the station's table.modbus.unit, its id?)") from None
        if head[mm.Input.MAP_VERSION] != mm.MAP_VERSION:
            raise DeviceError(
                f"the table at {self.link.address} implements register map version {head[mm.Input.MAP_VERSION]}, "
                f"this driver version {mm.MAP_VERSION}")
        if head[mm.Input.AXIS_COUNT] != len(self.axes):
            raise DeviceError(
                f"the table at {self.link.address} has {head[mm.Input.AXIS_COUNT]} axes, the station file names {len(self.axes)}")
        self._check_word_order()
        inputs = self._read_inputs(0, mm.input_count(len(self.axes)))
        # continue each axis' sequence past the controller's last one, far enough that a command a previous
        # session left in flight (sent, never acknowledged) cannot share its number with a new one
        self._sequence = [(int(inputs[mm.axis_address(i, mm.AxisInput.ACK_SEQUENCE)]) + SEQUENCE_SKIP) % 0xFFFF
                          for i in range(len(self.axes))]
        if head[mm.Input.GLOBAL_STATUS] & mm.GlobalStatus.WATCHDOG_TRIPPED:
            # the table stopped itself when a previous host went away; it is at rest
            log.warning("the table's watchdog had tripped (a previous session ended without closing); resetting it")
            # off first: the previous session's period still runs, and would trip again between the resets
            # and this session's first heartbeat on a slow host
            self._write(mm.Holding.WATCHDOG_MS, [0], "turning the watchdog off while resetting it")
            for i in range(len(self.axes)):
                self._command(i, mm.Command.RESET)
        self._write(mm.Holding.WATCHDOG_MS, [round(self.link.watchdog * 1000)], "setting the watchdog")
        self._beat()

    def _check_word_order(self) -> None:
        """The controller's UPTIME_MS, read in the station's word order, must
        advance by about the time that passes; read with the words swapped it
        jumps by 65536 times that. A controller whose uptime does not move
        within UPTIME_PROBE cannot be checked this way (it is logged)."""
        at = mm.Input.UPTIME_MS
        t0 = time.monotonic()
        first = tuple(map(int, self._read_inputs(at, 2)))
        while True:
            now = tuple(map(int, self._read_inputs(at, 2)))
            elapsed_ms = (time.monotonic() - t0) * 1000
            if now != first or elapsed_ms > UPTIME_PROBE * 1000:
                break
            time.sleep(0.002)
        if now == first:
            log.warning("the table at %s: its uptime (input registers %d-%d) does not advance; the station's "
                        "word order cannot be checked", self.link.address, at, at + 1)
            return

        def plausible(order: str) -> bool:
            advance = (mm.registers_uint32(now, order) - mm.registers_uint32(first, order)) % 2**32
            return advance <= 2 * elapsed_ms + 100  # ms; generous for a coarse PLC tick

        other = next(o for o in mm.WORD_ORDERS if o != self.link.word_order)
        if not plausible(self.link.word_order) and plausible(other):
            raise DeviceError(
                f"the table at {self.link.address} sends its 32-bit registers in the other word order: its uptime "
                f"only makes sense read as '{other}'; set table.modbus.word_order: {other} in the station file")

    def _beat(self) -> None:
        self._heartbeat = (self._heartbeat + 1) & 0xFFFF
        self._write(mm.Holding.HEARTBEAT, [self._heartbeat], "writing the heartbeat")
        self._last_beat = time.monotonic()

    # -- polling ----------------------------------------------------------------------------------
    def _poll_once(self) -> None:
        t0 = self.clock.now()
        regs = self._read_inputs(0, mm.input_count(len(self.axes)))
        t = 0.5 * (t0 + self.clock.now())
        with self._buffer_lock:
            self._buffer.append((t, regs))
        self.statistics["polls"] += 1

    def _poll_loop(self) -> None:
        next_poll = time.monotonic()
        beat_every = self.link.watchdog / 4 if self.link.watchdog else 0.25
        while not self._closing.is_set():
            try:
                self._poll_once()
                if time.monotonic() - self._last_beat >= beat_every:
                    self._beat()
            except DeviceError as exc:
                self._error = exc
                return
            except Exception as exc:  # a bug must end the run with its cause, not look like a silent table
                self._error = DeviceError(f"the table poller failed: {type(exc).__name__}: {exc}")
                return
            next_poll = max(next_poll + self._period, time.monotonic())
            self._closing.wait(next_poll - time.monotonic())

    def read_states(self) -> TableStates:
        with self._buffer_lock:
            rows, self._buffer = self._buffer, []
        if not rows and self._error is not None:
            raise self._error
        n = len(self.axes)
        if not rows:
            return TableStates.empty(n)
        regs = np.stack([r for _, r in rows])
        wo = self.link.word_order
        angle = np.radians(np.stack([mm.axis_floats(r, mm.AxisInput.POSITION, n, wo) for r in regs]))
        rate = np.radians(np.stack([mm.axis_floats(r, mm.AxisInput.RATE, n, wo) for r in regs]))
        base = mm.AXIS_BASE + mm.AXIS_STRIDE * np.arange(n)
        status = regs[:, base + mm.AxisInput.STATUS]
        self._fault_codes = regs[-1, base + mm.AxisInput.FAULT_CODE]
        return TableStates(np.array([t for t, _ in rows]), angle, rate, status.astype(np.uint16))

    # -- commands ---------------------------------------------------------------------------------
    def _index(self, axis: str) -> int:
        if axis not in self.axis_names:
            raise DeviceError(f"the table has no axis {axis!r} (axes: {', '.join(self.axis_names)})")
        return self.axis_names.index(axis)

    def _command(self, i: int, command: mm.Command, mode: mm.Mode = mm.Mode.IDLE, angle: float = 0.0,
                 rate: float = 0.0, slew: float = 0.0, acceleration: float = 0.0) -> None:
        """Write axis ``i``'s block (angles in deg) and wait for its acknowledgement."""
        self._sequence[i] = (self._sequence[i] % 0xFFFF) + 1
        wo = self.link.word_order
        block = [int(mode), *mm.float_registers(angle, wo), *mm.float_registers(rate, wo), *mm.float_registers(slew, wo),
                 *mm.float_registers(acceleration, wo), int(command), self._sequence[i]]
        what = f"{command.name} on axis {self.axis_names[i]}"
        self._write(mm.axis_address(i, mm.AxisHolding.MODE), block, what)
        deadline = time.monotonic() + ACK_TIMEOUT
        ack_at = mm.axis_address(i, mm.AxisInput.ACK_SEQUENCE)
        while True:
            ack, result = self._read_inputs(ack_at, 2)
            if ack == self._sequence[i]:
                break
            if time.monotonic() > deadline:
                raise DeviceError(f"the table at {self.link.address} did not acknowledge {what} within {ACK_TIMEOUT:g} s")
            time.sleep(0.005)
        if result != mm.Result.ACCEPTED:
            name = mm.Result(result).name if result in mm.Result._value2member_map_ else str(result)
            detail = self._why_not_ready() if result == mm.Result.NOT_READY else ""
            raise DeviceError(f"the table rejected {what}: {name}{detail}")

    def _why_not_ready(self) -> str:
        """Which axes keep the table from moving, as the controller reports them now."""
        regs = self._read_inputs(0, mm.input_count(len(self.axes)))
        reasons = []
        for i, name in enumerate(self.axis_names):
            status = int(regs[mm.axis_address(i, mm.AxisInput.STATUS)])
            faults = status & int(FAULT_FLAGS)
            if faults:
                flags = "|".join(f.name for f in AxisFlag if f & faults)
                reasons.append(f"axis {name} reports {flags} ({_fault(int(regs[mm.axis_address(i, mm.AxisInput.FAULT_CODE)]))})")
            elif not status & AxisFlag.ENABLED:
                reasons.append(f"axis {name} is disabled")
        return f" ({'; '.join(reasons)})" if reasons else ""

    def move_to(self, targets: Mapping[str, float]) -> None:
        for axis, angle in targets.items():
            i = self._index(axis)
            cfg = self.axes[i]
            if cfg.continuous:  # the map takes one turn at most; the axis goes the short way anyway
                angle = float(wrap_angle(angle))
            self._command(i, mm.Command.GO, mm.Mode.POSITION, angle=math.degrees(angle),
                          slew=math.degrees(cfg.rate_limit), acceleration=math.degrees(cfg.acceleration_limit))

    def set_rate(self, axis: str, rate: float, acceleration: float) -> None:
        i = self._index(axis)
        self._command(i, mm.Command.GO, mm.Mode.RATE, rate=math.degrees(rate), acceleration=math.degrees(acceleration))

    def stop(self) -> None:
        """STOP every axis; raises on the first one that cannot be reached, after trying them all."""
        errors = []
        for i in range(len(self.axes)):
            try:
                self._command(i, mm.Command.STOP)
            except DeviceError as exc:
                errors.append(exc)
        if errors:
            raise errors[0]

    def close(self) -> None:
        """Stop polling and, if the link still works, turn the watchdog off: a
        clean close is not a lost host."""
        self._closing.set()
        if self._poller.is_alive():
            self._poller.join(timeout=2 * self.link.timeout + 1)
        if self._error is None:
            try:
                self._write(mm.Holding.WATCHDOG_MS, [0], "turning the watchdog off")
            except DeviceError as exc:
                log.warning("%s", exc)
        self.client.close()

    def describe_fault(self, axis: int) -> str:
        """The controller's fault code of axis ``axis`` at the last poll."""
        return _fault(int(self._fault_codes[axis]))

    def link_statistics(self) -> dict[str, int]:
        return dict(self.statistics)


def _fault(code: int) -> str:
    name = mm.FaultCode(code).name if code in mm.FaultCode._value2member_map_ else "unknown"
    return f"fault code {code}, {name}"


def reply_problem(sent: bytes, heard: bytes, rtu: bool) -> str:
    """What makes ``heard``, the bytes that came back for the request frame
    ``sent`` (Modbus TCP, or RTU when ``rtu``), no valid reply to it, with the
    likely cause; the bytes themselves are quoted at the end."""
    problem = _rtu_problem(sent, heard) if rtu else _tcp_problem(sent, heard)
    if problem is None:  # well formed as far as the map goes; pymodbus still refused it
        problem = "a reply the Modbus library could not decode"
    return f"{problem} (received {_count(len(heard), 'byte')}: {_hex(heard)})"


def _tcp_problem(sent: bytes, heard: bytes) -> str | None:
    if len(heard) < 8 or heard[2:4] != b"\0\0":  # an MBAP header has protocol id 0
        return ("bytes that are no Modbus TCP frame: does another protocol (or a Modbus RTU device behind a "
                "serial-to-Ethernet converter) answer on that port?")
    size = 6 + int.from_bytes(heard[4:6], "big")
    if len(heard) < size:
        return (f"an incomplete Modbus TCP frame: its header announces {size} bytes, {len(heard)} came "
                "before the timeout")
    if heard[:2] != sent[:2]:
        return (f"a reply to another request (transaction {int.from_bytes(heard[:2], 'big')}, this request's "
                f"{int.from_bytes(sent[:2], 'big')}): a late reply to an earlier request, or another client's")
    if heard[6] != sent[6]:
        return f"a reply from unit {heard[6]}: is {sent[6]}, the station's table.modbus.unit, its id?"
    return _pdu_problem(heard[7:size], sent[7])


def _rtu_problem(sent: bytes, heard: bytes) -> str | None:
    line = "check the wiring, the baud rate and the parity (table.modbus.baudrate, table.modbus.parity)"
    function = sent[1]
    if len(heard) < 2 or heard[1] not in (function, function | 0x80):
        return f"bytes that are no Modbus RTU reply to function {function}: {line}"
    if heard[1] & 0x80:
        size = 5  # unit, function, exception code, CRC
    elif function in (3, 4):
        size = 5 + heard[2] if len(heard) > 2 else len(heard) + 1  # unit, function, byte count, registers, CRC
    else:
        size = 8  # unit, function, address, count, CRC
    if len(heard) < size:
        return f"an incomplete Modbus RTU frame (it stopped before its end): {line}"
    from pymodbus.framer import FramerRTU

    if FramerRTU.compute_CRC(heard[:size - 2]) != int.from_bytes(heard[size - 2:size], "big"):
        return f"a Modbus RTU frame with a bad CRC: {line}"
    if heard[0] != sent[0]:
        return f"a reply from unit {heard[0]}: is {sent[0]}, the station's table.modbus.unit, its id?"
    return _pdu_problem(heard[1:size - 2], function)


def _pdu_problem(pdu: bytes, function: int) -> str | None:
    """What is wrong with the reply PDU to a request of function code
    ``function`` (3 or 4 read, 6 or 16 write), or None."""
    if not pdu or pdu[0] & 0x7F != function:
        return _function_problem(pdu[0] if pdu else None, function)
    if function in (3, 4) and not pdu[0] & 0x80:
        if len(pdu) < 2:
            return "a reply of the wrong length: no byte count"
        if len(pdu) - 2 != pdu[1]:
            return (f"a reply of the wrong length: its byte count announces {pdu[1]} bytes of registers, "
                    f"{len(pdu) - 2} came")
        return None
    due = 2 if pdu[0] & 0x80 else 5
    return None if len(pdu) == due else f"a reply of the wrong length: {_count(len(pdu), 'byte')} of PDU where {due} were due"


def _function_problem(got: int | None, function: int) -> str:
    return (f"function code {'none' if got is None else got} where {function} (or its exception "
            f"{function | 0x80}) was due: does a controller of the bench's register map answer there?")


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}{'' if n == 1 else 's'}"


def _hex(data: bytes, most: int = 16) -> str:
    text = data[:most].hex(" ")
    return text + " ..." if len(data) > most else text


_EXCEPTIONS = {1: "illegal function", 2: "illegal data address", 3: "illegal data value", 4: "server device failure",
               5: "acknowledge", 6: "server device busy", 8: "memory parity error", 10: "gateway path unavailable",
               11: "gateway target failed to respond"}
