"""Simulated rate-table backend: commands shape the world's axis motion, and
the table reports its state on a fixed grid, as a controller would.

Every motion command is checked before anything moves (finite values, the
axis' travel, positive rates and accelerations within its limits, no latched
fault); a refused command raises :class:`CommandRefused`, whose ``reason`` the
virtual bench's Modbus controller turns into its RESULT code."""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from analysis.kinematics import wrap_angle
from common.errors import DeviceError
from drivers.sim.world import World
from drivers.table.config import TableConfig
from drivers.table.protocol import AxisFlag, TableStates

_AT_REST = 1e-9  # rad/s: below this the axis is not moving
_MARGIN = 1 + 1e-6  # limits compared with room for a float32 round trip over Modbus


class CommandRefused(DeviceError):
    """A motion command the table refuses, nothing moved. ``reason``:
    ``not_ready`` (a latched fault), ``range`` (target angle not finite or
    outside the axis' travel), ``limit`` (rate or acceleration not finite,
    not positive or over the axis' limit), ``continuous`` (rate mode on an
    axis with limited travel)."""

    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason


def _within(value: float, limit: float) -> bool:
    """0 < value <= limit, false for NaN and infinities."""
    return math.isfinite(value) and 0 < value <= limit * _MARGIN


class SimulatedTable:
    """A table whose axes follow :class:`~drivers.sim.motion.AxisMotion`.

    ``read_states`` returns the state at every multiple of ``1/state_rate``
    since the last read. Flags follow each axis' mode history, so a state
    sampled before a command reports the mode it was in: ``idle`` (at start,
    after a stop), ``position`` or ``rate``.
    """

    def __init__(self, world: World, config: TableConfig):
        self.world = world
        self.config = config
        self.axis_names = config.axis_names
        self._period = 1.0 / config.state_rate_hz
        self._next = math.floor(world.now() / self._period) + 1
        # per axis: command times and (mode, target, profile end) from then on
        self._history: list[tuple[list[float], list[tuple[str, float, float]]]] = [
            ([-math.inf], [("idle", 0.0, -math.inf)]) for _ in config.axes
        ]
        self._faults = np.zeros(len(config.axes), np.uint16)
        self.commands: list[tuple[float, str, dict]] = []  # what was commanded, for tests and logs

    def _index(self, axis: str) -> int:
        if axis not in self.axis_names:
            raise DeviceError(f"the table has no axis {axis!r} (axes: {', '.join(self.axis_names)})")
        return self.axis_names.index(axis)

    def _record(self, i: int, t: float, mode: str | None = None) -> None:
        motion = self.world.axes[i]
        times, modes = self._history[i]
        times.append(t)
        modes.append((mode or motion.mode, motion.target, motion.profile_end))

    def _check_ready(self) -> None:
        # one latched fault stops the whole table moving: the other axes carry the faulted one
        faulted = [f"{name} ({'|'.join(f.name for f in AxisFlag if f & int(flags))})"
                   for name, flags in zip(self.axis_names, self._faults) if flags]
        if faulted:
            raise CommandRefused("not_ready", f"the table is in fault (axis {', '.join(faulted)}); it accepts no motion command")

    def check_position(self, axis: str, angle: float, rate_limit: float | None = None,
                       acceleration: float | None = None) -> tuple[int, float, float]:
        """Check a position move of ``axis`` to ``angle`` (rad) at ``rate_limit``
        (rad/s) and ``acceleration`` (rad/s^2), which default to the axis'
        limits; returns (axis index, rate, acceleration) or raises
        :class:`CommandRefused`."""
        self._check_ready()
        i = self._index(axis)
        cfg = self.config.axes[i]
        if not math.isfinite(angle):
            raise CommandRefused("range", f"axis {axis}: target {angle} is not an angle")
        if cfg.range is not None and not cfg.range[0] <= angle <= cfg.range[1]:
            raise CommandRefused("range", f"axis {axis}: target {math.degrees(angle):.4f} deg is outside its range")
        v_max = cfg.rate_limit if rate_limit is None else rate_limit
        a_max = cfg.acceleration_limit if acceleration is None else acceleration
        if not (_within(v_max, cfg.rate_limit) and _within(a_max, cfg.acceleration_limit)):
            raise CommandRefused("limit", f"axis {axis}: slew rate or acceleration outside the table's limits "
                                          f"(got {v_max!r} rad/s, {a_max!r} rad/s^2)")
        return i, v_max, a_max

    def check_rate(self, axis: str, rate: float, acceleration: float) -> int:
        """Check rate mode of ``axis`` at ``rate`` (rad/s) reached at
        ``acceleration`` (rad/s^2); returns the axis index or raises
        :class:`CommandRefused`."""
        self._check_ready()
        i = self._index(axis)
        cfg = self.config.axes[i]
        if cfg.range is not None:
            raise CommandRefused("continuous", f"axis {axis} has a limited range and cannot turn continuously")
        if not (math.isfinite(rate) and abs(rate) <= cfg.rate_limit * _MARGIN and _within(acceleration, cfg.acceleration_limit)):
            raise CommandRefused("limit", f"axis {axis}: rate or acceleration outside the table's limits "
                                          f"(got {rate!r} rad/s, {acceleration!r} rad/s^2)")
        return i

    def move_to(self, targets: Mapping[str, float], rate_limit: float | None = None, acceleration: float | None = None) -> None:
        """Position moves; ``rate_limit`` (rad/s) and ``acceleration`` (rad/s^2)
        default to each axis' limits and may not exceed them."""
        checked = [(angle, *self.check_position(axis, angle, rate_limit, acceleration)) for axis, angle in targets.items()]
        t = self.world.now()
        self.commands.append((t, "move_to", dict(targets)))
        for angle, i, v_max, a_max in checked:
            self.world.axes[i].command_position(t, angle, v_max, a_max)
            self._record(i, t)

    def set_rate(self, axis: str, rate: float, acceleration: float) -> None:
        i = self.check_rate(axis, rate, acceleration)
        t = self.world.now()
        self.commands.append((t, "set_rate", {"axis": axis, "rate": rate, "acceleration": acceleration}))
        self.world.axes[i].command_rate(t, rate, acceleration)
        self._record(i, t)

    def stop(self, axes: tuple[str, ...] | None = None) -> None:
        """Decelerate the named axes (all by default) at their acceleration limit and hold."""
        t = self.world.now()
        self.commands.append((t, "stop", {"axes": list(axes)} if axes else {}))
        for i, cfg in enumerate(self.config.axes):
            if axes is None or cfg.name in axes:
                self.world.axes[i].command_stop(t, cfg.acceleration_limit)
                self._record(i, t, "idle")

    def inject_fault(self, axis: str, flag: AxisFlag = AxisFlag.FAULT) -> None:
        """Raise a fault bit on an axis from now on (fault injection), latched
        until :meth:`clear_faults`."""
        self._faults[self._index(axis)] |= flag

    def clear_faults(self, axes: tuple[str, ...] | None = None) -> None:
        """Clear the latched fault bits of the named axes (all by default)."""
        for axis in self.axis_names if axes is None else axes:
            self._faults[self._index(axis)] = 0

    def read_states(self) -> TableStates:
        last = math.floor(self.world.now() / self._period + 1e-9)
        if last < self._next:
            return TableStates.empty(len(self.axis_names))
        t = np.arange(self._next, last + 1) * self._period
        self._next = last + 1
        return self.states_at(t)

    def states_at(self, t: np.ndarray) -> TableStates:
        """The table's state at sorted times ``t`` (s), without consuming the stream."""
        angle, rate, _ = self.world.axis_motion(t)
        flags = np.empty(angle.shape, np.uint16)
        for i, cfg in enumerate(self.config.axes):
            flags[:, i] = self._flags(i, t, angle[:, i], rate[:, i])
            if cfg.continuous:
                angle[:, i] = wrap_angle(angle[:, i])
        return TableStates(t, angle, rate, flags)

    def _flags(self, i: int, t: np.ndarray, angle: np.ndarray, rate: np.ndarray) -> np.ndarray:
        times, modes = self._history[i]
        flags = np.full(len(t), AxisFlag.ENABLED | AxisFlag.HOMED, np.uint16)
        flags[np.abs(rate) > _AT_REST] |= np.uint16(AxisFlag.MOVING)
        idx = np.searchsorted(times, t, side="right") - 1  # the mode each state was sampled in
        for m in np.unique(idx):
            sel = idx == m
            mode, target, end = modes[m]
            done = t[sel] >= end
            if mode == "position":  # in the window and settled: an axis ringing through its target is not in position
                ok = done & (np.abs(wrap_angle(angle[sel] - target)) <= self.config.in_position_window) & (
                    np.abs(rate[sel]) <= self.config.at_rate_window)
                flags[sel] |= np.where(ok, np.uint16(AxisFlag.IN_POSITION), np.uint16(0))
            elif mode == "rate":
                ok = done & (np.abs(rate[sel] - target) <= self.config.at_rate_window)
                flags[sel] |= np.where(ok, np.uint16(AxisFlag.AT_RATE), np.uint16(0))
        return flags | self._faults[i]

    def close(self) -> None:
        pass
