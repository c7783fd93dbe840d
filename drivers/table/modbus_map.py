"""The bench's Modbus register map for rate tables, version 1.

Shared by the Modbus driver (:mod:`drivers.table.modbus`) and the virtual
bench's server (:mod:`drivers.sim.modbus_server`), so both sides read the same
addresses; ``docs/modbus-register-map.md`` is the human version. Addresses are
0-based protocol addresses. Angles on the wire are float32 degrees, rates
deg/s, accelerations deg/s^2 (what PLCs and drive parameters use); the driver
converts to SI at its edge.
"""

from __future__ import annotations

import enum
import struct

import numpy as np

MAP_VERSION = 1
AXIS_BASE = 16  # the first axis block, in both register spaces
AXIS_STRIDE = 16  # registers per axis block: all axes' inputs come in one read
MAX_AXES = 6
CONTINUOUS_TARGET_LIMIT = 360.0  # deg: a continuous axis' TARGET_ANGLE lies within +-one turn


class Holding(enum.IntEnum):
    """Global holding registers (host writes), at their address."""

    HEARTBEAT = 0  # host increments; the watchdog trips when it stops changing
    WATCHDOG_MS = 1  # watchdog timeout in ms, 0 = off


class AxisHolding(enum.IntEnum):
    """Per-axis holding registers, at ``axis_address(i, offset)``."""

    MODE = 0  # Mode
    TARGET_ANGLE = 1  # float32 deg, 2 registers
    TARGET_RATE = 3  # float32 deg/s
    RATE_LIMIT = 5  # float32 deg/s, slew rate of position moves
    ACCELERATION = 7  # float32 deg/s^2
    COMMAND = 9  # Command
    SEQUENCE = 10  # written different from ACK_SEQUENCE: executes COMMAND with this block's values


class Input(enum.IntEnum):
    """Global input registers (controller reports)."""

    MAP_VERSION = 0
    AXIS_COUNT = 1
    HEARTBEAT_ECHO = 2
    GLOBAL_STATUS = 3  # GlobalStatus bits
    UPTIME_MS = 4  # uint32, 2 registers, same word order as the floats


class AxisInput(enum.IntEnum):
    """Per-axis input registers, at ``axis_address(i, offset)``."""

    STATUS = 0  # drivers.table.protocol.AxisFlag bits
    FAULT_CODE = 1  # FaultCode
    ACK_SEQUENCE = 2  # the last SEQUENCE the controller has acted on
    RESULT = 3  # Result of that command
    MODE = 4  # Mode the axis is in
    POSITION = 5  # float32 deg; continuous axes wrapped to [-180, 180)
    RATE = 7  # float32 deg/s


class Mode(enum.IntEnum):
    IDLE = 0  # at rest, holding position
    POSITION = 1
    RATE = 2


class Command(enum.IntEnum):
    GO = 1  # enter MODE towards TARGET_ANGLE (position) or TARGET_RATE (rate); IDLE stops as STOP does
    STOP = 2  # decelerate at the axis' acceleration limit and hold: IDLE
    RESET = 3  # clear this axis' latched fault and its watchdog trip
    ENABLE = 4
    DISABLE = 5


class Result(enum.IntEnum):
    ACCEPTED = 0
    NOT_READY = 1  # disabled, or this or another axis faulted, watchdog tripped, interlock open
    OUT_OF_RANGE = 2  # target angle not finite or outside the axis' travel
    OVER_LIMIT = 3  # a rate or acceleration not finite, not positive or above the axis' limits
    BAD_COMMAND = 4  # unknown command or mode
    NOT_CONTINUOUS = 5  # rate mode on an axis with limited travel


class FaultCode(enum.IntEnum):
    NONE = 0
    DRIVE = 1
    INTERLOCK = 2
    WATCHDOG = 3
    LIMIT_POSITIVE = 4
    LIMIT_NEGATIVE = 5
    FOLLOWING_ERROR = 6


class GlobalStatus(enum.IntFlag):
    WATCHDOG_TRIPPED = 1 << 0
    WATCHDOG_ENABLED = 1 << 1


WORD_ORDERS = ("big", "little")  # big: high word first (ABCD); little: low word first (CDAB)


def axis_address(axis: int, offset: int) -> int:
    return AXIS_BASE + AXIS_STRIDE * axis + int(offset)


def input_count(n_axes: int) -> int:
    """Registers from 0 that hold the global block and every axis block."""
    return AXIS_BASE + AXIS_STRIDE * n_axes


def float_registers(value: float, word_order: str) -> list[int]:
    """float32 as two registers in ``word_order``."""
    hi, lo = struct.unpack(">HH", struct.pack(">f", value))
    return [hi, lo] if word_order == "big" else [lo, hi]


def uint32_registers(value: int, word_order: str) -> list[int]:
    hi, lo = divmod(int(value) & 0xFFFFFFFF, 0x10000)
    return [hi, lo] if word_order == "big" else [lo, hi]


def registers_float(registers, word_order: str) -> float:
    hi, lo = registers if word_order == "big" else registers[::-1]
    return struct.unpack(">f", struct.pack(">HH", hi, lo))[0]


def registers_uint32(registers, word_order: str) -> int:
    hi, lo = registers if word_order == "big" else registers[::-1]
    return (hi << 16) | lo


def axis_floats(registers: np.ndarray, offset: int, n_axes: int, word_order: str) -> np.ndarray:
    """The float32 at ``offset`` of every axis block in a read from address 0, (n_axes,) float64."""
    idx = AXIS_BASE + AXIS_STRIDE * np.arange(n_axes) + offset
    words = np.stack([registers[idx], registers[idx + 1]], axis=1).astype(">u2")
    if word_order == "little":
        words = words[:, ::-1]
    return np.ascontiguousarray(words).view(">f4").ravel().astype(float)
