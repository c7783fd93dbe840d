"""A rate table's configuration as its drivers take it: the axes from the
base outwards with their limits, the table's own in-position and at-rate
bands, the simulated servo and the backend's link. SI: rad, rad/s, rad/s^2.
The station loader (:mod:`bench.station`) builds it from a station file."""

from __future__ import annotations

from dataclasses import dataclass, field

from drivers.table.modbus import ModbusLink


@dataclass(frozen=True)
class AxisConfig:
    """One table axis. ``range`` is None for a continuous axis (slip ring),
    else (min, max) in rad. Limits in rad/s and rad/s^2."""

    name: str
    axis: tuple[float, float, float]
    range: tuple[float, float] | None
    rate_limit: float
    acceleration_limit: float

    @property
    def continuous(self) -> bool:
        return self.range is None


@dataclass(frozen=True)
class ServoConfig:
    """Simulated closed-loop axis dynamics: natural frequency Hz, damping ratio."""

    frequency_hz: float = 8.0
    damping: float = 0.6


@dataclass(frozen=True)
class TableConfig:
    backend: str
    axes: tuple[AxisConfig, ...]
    state_rate_hz: float
    in_position_window: float  # rad, the table's own IN_POSITION band
    at_rate_window: float  # rad/s, the table's own AT_RATE band
    servo: ServoConfig = field(default_factory=ServoConfig)
    model: str = ""
    link: ModbusLink | None = None  # the modbus backend's connection

    @property
    def axis_names(self) -> tuple[str, ...]:
        return tuple(a.name for a in self.axes)

    def axis(self, name: str) -> AxisConfig:
        return self.axes[self.axis_names.index(name)]
