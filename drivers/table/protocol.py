"""What the sequencer sees of a rate table.

A table is a streaming device: it accepts commands and, between them, keeps a
buffer of its own state (time, per-axis angle, rate and status flags), which
the sequencer drains with :meth:`RateTable.read_states`. Angles in rad, rates
in rad/s, accelerations in rad/s^2, times in s on the bench clock.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


class AxisFlag(enum.IntFlag):
    """Per-axis status bits, as the table reports them (bit positions are part
    of the run-file format)."""

    ENABLED = 1 << 0
    MOVING = 1 << 1
    IN_POSITION = 1 << 2
    AT_RATE = 1 << 3
    HOMED = 1 << 4
    FAULT = 1 << 5
    INTERLOCK_OPEN = 1 << 6
    WATCHDOG_TRIPPED = 1 << 7
    LIMIT_POSITIVE = 1 << 8
    LIMIT_NEGATIVE = 1 << 9


FAULT_FLAGS = AxisFlag.FAULT | AxisFlag.INTERLOCK_OPEN | AxisFlag.WATCHDOG_TRIPPED | AxisFlag.LIMIT_POSITIVE | AxisFlag.LIMIT_NEGATIVE


@dataclass(frozen=True, eq=False)
class TableStates:
    """A block of table states: ``time`` (n,), ``angle`` and ``rate`` (n, axes),
    ``flags`` (n, axes) of :class:`AxisFlag` bits."""

    time: np.ndarray
    angle: np.ndarray
    rate: np.ndarray
    flags: np.ndarray

    def __len__(self) -> int:
        return len(self.time)

    @staticmethod
    def empty(n_axes: int) -> "TableStates":
        return TableStates(np.empty(0), np.empty((0, n_axes)), np.empty((0, n_axes)), np.empty((0, n_axes), np.uint16))


@runtime_checkable
class RateTable(Protocol):
    """A multi-axis rate table.

    ``axis_names`` are ordered from the base outwards. ``move_to`` puts the
    named axes in position mode towards absolute angles; ``set_rate`` puts one
    axis in rate mode with the given acceleration; ``stop`` brings every axis
    to rest and holds it there. A table must never be left moving: the
    sequencer calls ``stop`` in a ``finally``.
    """

    axis_names: tuple[str, ...]

    def move_to(self, targets: Mapping[str, float]) -> None: ...

    def set_rate(self, axis: str, rate: float, acceleration: float) -> None: ...

    def stop(self) -> None: ...

    def read_states(self) -> TableStates: ...

    def close(self) -> None: ...
