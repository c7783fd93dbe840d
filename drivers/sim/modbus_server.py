"""The simulated table behind the bench's Modbus register map.

:class:`TableController` is the controller logic a PLC in front of the servo
drives would run: it decodes holding-register writes into commands on a
:class:`~drivers.table.simulated.SimulatedTable`, fills the input registers
from the table's state at the moment of each read, and runs the host-heartbeat
watchdog. :func:`serve_tcp` and :func:`serve_rtu` put it on the wire with
pymodbus' server. Faults can be injected for tests (``stall``, ``fault``,
``mute``).
"""

from __future__ import annotations

import asyncio
import logging
import math
import threading
import time

import numpy as np

from drivers.table import modbus_map as mm
from drivers.table.protocol import AxisFlag
from drivers.table.simulated import CommandRefused, SimulatedTable

logging.getLogger("pymodbus").setLevel(logging.CRITICAL)  # its per-request debug lines are not ours to show

WATCHDOG_POLL = 0.02  # s between watchdog checks
_REFUSALS = {"not_ready": mm.Result.NOT_READY, "range": mm.Result.OUT_OF_RANGE, "limit": mm.Result.OVER_LIMIT,
             "continuous": mm.Result.NOT_CONTINUOUS}


class TableController:
    """Register-map controller for a simulated table.

    ``lock`` serialises access to the shared simulated world with the IMU
    emitters. ``word_order`` is the float32 register order (``big``/``little``).
    Per axis it keeps the mode the axis is in (changed by executed commands
    only), its latched fault code and its watchdog trip; the rules the map
    leaves to the controller are those of ``docs/modbus-register-map.md``.
    """

    def __init__(self, table: SimulatedTable, lock: threading.Lock, word_order: str = "big"):
        self.table = table
        self.lock = lock
        self.word_order = word_order
        self.n_axes = len(table.axis_names)
        self.holding = [0] * mm.input_count(self.n_axes)
        self.acks = [(0, mm.Result.ACCEPTED)] * self.n_axes
        self.enabled = [True] * self.n_axes
        self.modes = [mm.Mode.IDLE] * self.n_axes
        self.fault_codes = [mm.FaultCode.NONE] * self.n_axes
        self.tripped = [False] * self.n_axes  # watchdog trip, cleared by each axis' own RESET
        self.stalled: set[int] = set()
        self._heartbeat_at = time.monotonic()
        self._t0 = time.monotonic()
        self.muted = threading.Event()  # set: requests are lost (a cut link)
        self.requests = 0

    @property
    def watchdog_tripped(self) -> bool:
        return any(self.tripped)

    # -- pymodbus' hook ---------------------------------------------------------------------------
    async def action(self, function_code, start_address, address, count, registers, set_values):
        """Called by pymodbus for every register access, before a write is applied."""
        if self.muted.is_set():
            # the link is down: the request is lost, neither applied nor answered. Holding it until the
            # link returns would apply a closed session's stale command over the next session's
            raise asyncio.CancelledError
        self.requests += 1
        if function_code == 4:
            values = self.input_registers()
            registers[address - start_address:address - start_address + count] = values[address:address + count]
        elif set_values is not None and function_code in (6, 16, 23):
            self.write(address, list(set_values))

    # -- holding registers ------------------------------------------------------------------------
    def write(self, address: int, values: list[int]) -> None:
        last_beat = self.holding[mm.Holding.HEARTBEAT]
        self.holding[address:address + len(values)] = values
        if self.holding[mm.Holding.HEARTBEAT] != last_beat:
            self._heartbeat_at = time.monotonic()
        if address <= mm.Holding.WATCHDOG_MS < address + len(values):
            self._heartbeat_at = time.monotonic()  # the timeout counts from when it is set
        for i in range(self.n_axes):
            seq = mm.axis_address(i, mm.AxisHolding.SEQUENCE)
            if address <= seq < address + len(values) and self.holding[seq] != self.acks[i][0]:
                self.acks[i] = (self.holding[seq], self._execute(i))

    def _float(self, axis: int, offset: int) -> float:
        a = mm.axis_address(axis, offset)
        return mm.registers_float(self.holding[a:a + 2], self.word_order)

    def _execute(self, i: int) -> mm.Result:
        name = self.table.axis_names[i]
        try:
            command = mm.Command(self.holding[mm.axis_address(i, mm.AxisHolding.COMMAND)])
        except ValueError:
            return mm.Result.BAD_COMMAND
        with self.lock:
            if command == mm.Command.STOP:
                self._stop(i)
            elif command == mm.Command.RESET:  # this axis only: a fault elsewhere needs its own RESET
                self.table.clear_faults((name,))
                self.fault_codes[i] = mm.FaultCode.NONE
                self.tripped[i] = False
                self._heartbeat_at = time.monotonic()
            elif command in (mm.Command.ENABLE, mm.Command.DISABLE):
                if command == mm.Command.DISABLE:
                    self._stop(i)
                self.enabled[i] = command == mm.Command.ENABLE
            else:
                return self._go(i)
        return mm.Result.ACCEPTED

    def _stop(self, i: int) -> None:
        self.table.stop((self.table.axis_names[i],))
        self.modes[i] = mm.Mode.IDLE

    def _go(self, i: int) -> mm.Result:
        """GO with axis ``i``'s block; every float is checked before anything moves."""
        name = self.table.axis_names[i]
        # one latched fault or watchdog trip anywhere stops the whole table moving
        if not self.enabled[i] or self.watchdog_tripped or any(self.fault_codes):
            return mm.Result.NOT_READY
        try:
            mode = mm.Mode(self.holding[mm.axis_address(i, mm.AxisHolding.MODE)])
        except ValueError:
            return mm.Result.BAD_COMMAND
        angle, rate, slew, accel = (self._float(i, offset) for offset in (
            mm.AxisHolding.TARGET_ANGLE, mm.AxisHolding.TARGET_RATE, mm.AxisHolding.RATE_LIMIT, mm.AxisHolding.ACCELERATION))
        if not math.isfinite(angle):
            return mm.Result.OUT_OF_RANGE
        if not all(map(math.isfinite, (rate, slew, accel))):
            return mm.Result.OVER_LIMIT
        if mode == mm.Mode.IDLE:  # a stop, at the axis' own limit: a host value cannot make it longer
            self._stop(i)
            return mm.Result.ACCEPTED
        try:
            if mode == mm.Mode.POSITION:
                if self.table.config.axes[i].continuous and abs(angle) > mm.CONTINUOUS_TARGET_LIMIT:
                    return mm.Result.OUT_OF_RANGE
                target, v_max, a_max = (math.radians(v) for v in (angle, slew, accel))
                self.table.check_position(name, target, v_max, a_max)  # a stalled axis checks, and does not move
                if i not in self.stalled:
                    self.table.move_to({name: target}, v_max, a_max)
            else:
                self.table.check_rate(name, math.radians(rate), math.radians(accel))
                if i not in self.stalled:
                    self.table.set_rate(name, math.radians(rate), math.radians(accel))
        except CommandRefused as exc:
            return _REFUSALS[exc.reason]
        self.modes[i] = mode
        return mm.Result.ACCEPTED

    # -- input registers --------------------------------------------------------------------------
    def input_registers(self) -> list[int]:
        wo = self.word_order
        with self.lock:
            now = self.table.world.now()
            states = self.table.states_at(np.array([now]))
        regs = [0] * mm.input_count(self.n_axes)
        regs[mm.Input.MAP_VERSION] = mm.MAP_VERSION
        regs[mm.Input.AXIS_COUNT] = self.n_axes
        regs[mm.Input.HEARTBEAT_ECHO] = self.holding[mm.Holding.HEARTBEAT]
        status = mm.GlobalStatus(0)
        if self.watchdog_tripped:
            status |= mm.GlobalStatus.WATCHDOG_TRIPPED
        if self.holding[mm.Holding.WATCHDOG_MS]:
            status |= mm.GlobalStatus.WATCHDOG_ENABLED
        regs[mm.Input.GLOBAL_STATUS] = int(status)
        up = mm.Input.UPTIME_MS
        regs[up:up + 2] = mm.uint32_registers(int((time.monotonic() - self._t0) * 1000), wo)
        for i, cfg in enumerate(self.table.config.axes):
            flags = int(states.flags[0, i])
            if not self.enabled[i]:
                flags &= ~int(AxisFlag.ENABLED | AxisFlag.IN_POSITION | AxisFlag.AT_RATE)
            if self.tripped[i]:
                flags |= int(AxisFlag.WATCHDOG_TRIPPED)
            angle = math.degrees(states.angle[0, i])
            if cfg.continuous:
                angle = (angle + 180.0) % 360.0 - 180.0
            base = mm.axis_address(i, 0)
            seq, result = self.acks[i]
            regs[base + mm.AxisInput.STATUS] = flags & 0xFFFF
            regs[base + mm.AxisInput.FAULT_CODE] = int(self.fault_codes[i])
            regs[base + mm.AxisInput.ACK_SEQUENCE] = seq
            regs[base + mm.AxisInput.RESULT] = int(result)
            regs[base + mm.AxisInput.MODE] = int(self.modes[i])
            at = base + mm.AxisInput.POSITION
            regs[at:at + 2] = mm.float_registers(angle, wo)
            at = base + mm.AxisInput.RATE
            regs[at:at + 2] = mm.float_registers(math.degrees(states.rate[0, i]), wo)
        return regs

    # -- watchdog and faults ----------------------------------------------------------------------
    def check_watchdog(self) -> None:
        timeout_ms = self.holding[mm.Holding.WATCHDOG_MS]
        if timeout_ms and not self.watchdog_tripped and time.monotonic() - self._heartbeat_at > timeout_ms / 1000:
            with self.lock:
                for i in range(self.n_axes):
                    self._stop(i)
            self.tripped = [True] * self.n_axes
            self.fault_codes = [mm.FaultCode.WATCHDOG] * self.n_axes

    def fault(self, axis: str, code: mm.FaultCode = mm.FaultCode.DRIVE) -> None:
        """Latch a fault on an axis: its FAULT bit and code, and the axis stops."""
        i = self.table.axis_names.index(axis)
        with self.lock:
            self.table.inject_fault(axis, AxisFlag.FAULT)
            self._stop(i)
        self.fault_codes[i] = code

    def stall(self, axis: str) -> None:
        """The axis accepts commands and stays where it is (a seized bearing, a
        drive that lost its motor)."""
        self.stalled.add(self.table.axis_names.index(axis))
        with self.lock:
            self.table.stop((axis,))

    def at_rest(self) -> bool:
        with self.lock:
            states = self.table.states_at(np.array([self.table.world.now()]))
        return bool(np.all(np.abs(states.rate) < 1e-6))


async def _watchdog(controller: TableController) -> None:
    while True:
        controller.check_watchdog()
        await asyncio.sleep(WATCHDOG_POLL)


async def _absent(*_args) -> None:
    # pymodbus hands a request for an id it has no device for to device 0: this one is not there
    from pymodbus.exceptions import NoSuchIdException

    raise NoSuchIdException("no such unit")


def _devices(controller: TableController, unit: int):
    """The controller at ``unit``, and a stand-in at id 0 that refuses every
    other id: TCP answers exception 11 (gateway target failed to respond),
    RTU stays silent, as a slave on a shared line must."""
    from pymodbus.simulator import SimData, SimDevice
    from pymodbus.simulator.simdata import DataType

    n = mm.input_count(controller.n_axes)

    def device(device_id: int, action) -> SimDevice:
        bits = [SimData(0, count=1, values=False, datatype=DataType.BITS)]
        registers = [SimData(0, count=n, values=0, datatype=DataType.REGISTERS)]
        inputs = [SimData(0, count=n, values=0, datatype=DataType.REGISTERS)]
        return SimDevice(id=device_id, simdata=(bits, bits, registers, inputs), action=action)

    return [device(unit, controller.action)] + ([device(0, _absent)] if unit != 0 else [])


async def serve_tcp(controller: TableController, host: str, port: int, unit: int, ready) -> None:
    """Serve ``controller`` on Modbus TCP until cancelled; ``ready(port)`` is
    called with the bound port (``port`` 0 picks a free one)."""
    from pymodbus.server import ModbusTcpServer

    server = ModbusTcpServer(_devices(controller, unit), address=(host, port))
    await server.serve_forever(background=True)
    ready(server.transport.sockets[0].getsockname()[1])
    await _serve(server, controller)


async def serve_rtu(controller: TableController, device: str, baudrate: int, unit: int, ready) -> None:
    """Serve ``controller`` on Modbus RTU over the serial device ``device``."""
    from pymodbus.server import ModbusSerialServer

    server = ModbusSerialServer(_devices(controller, unit), port=device, baudrate=baudrate, timeout=1,
                                ignore_missing_devices=True)
    await server.serve_forever(background=True)
    ready(device)
    await _serve(server, controller)


async def _serve(server, controller: TableController) -> None:
    try:
        await _watchdog(controller)
    finally:
        await server.shutdown()
