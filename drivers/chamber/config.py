"""A chamber's configuration as its drivers take it: the range it may be
set to, its heating and cooling limits, its safe setpoint, the simulated
thermal model and the backend's link. degC, degC/min, s."""

from __future__ import annotations

import math
from dataclasses import dataclass, field


@dataclass(frozen=True)
class ThermalModel:
    """The chamber and the DUT in it (the simulated chamber's truth, a real one's plan
    estimate): the air follows the working setpoint with time constant ``air_tau`` s, no
    faster than the chamber's heating and cooling limits; the DUT's internal temperature
    follows the air with ``dut_tau`` s, ``self_heating`` degC above it at equilibrium."""

    air_tau: float = 60.0
    dut_tau: float = 600.0
    self_heating: float = 3.0
    start: float = 23.0  # degC: air and DUT (plus self-heating) when the simulation starts


@dataclass(frozen=True)
class F4TLink:
    """Where the Watlow F4T answers Modbus TCP (``docs/chamber.md``):
    ``host``, ``port`` (502), ``unit``, ``timeout`` s per request,
    ``word_order`` of its floats (``little``, low word first, the F4T's
    default), ``door_input`` the register of the digital input the door
    switch is wired to (0: none)."""

    host: str = "127.0.0.1"
    port: int = 502
    unit: int = 1
    timeout: float = 1.0
    word_order: str = "little"
    door_input: int = 33758
    virtual_bench: bool = False  # port: virtual-bench, the user's own running bench simulate's

    @property
    def address(self) -> str:
        return f"tcp://{self.host}:{'virtual-bench' if self.virtual_bench else self.port}"


@dataclass(frozen=True)
class ChamberConfig:
    """``backend`` ``simulated`` or ``f4t``; ``range`` (low, high) degC the
    plan may set; ``heat_rate`` and ``cool_rate`` degC/min the air can change
    at most; ``safe_setpoint`` degC where a run leaves it."""

    backend: str
    range: tuple[float, float] = (-40.0, 85.0)
    heat_rate: float = 5.0
    cool_rate: float = 3.0
    safe_setpoint: float = 23.0
    model: str = ""
    thermal: ThermalModel = field(default_factory=ThermalModel)
    link: F4TLink | None = None

    def refusal(self, setpoint: float, ramp: float) -> str | None:
        """Why the chamber refuses ``setpoint`` degC at ``ramp`` degC/min, or None."""
        low, high = self.range
        if not (math.isfinite(setpoint) and low <= setpoint <= high):
            return f"setpoint {setpoint:g} degC is outside the chamber's range {low:g} to {high:g} degC"
        if not (math.isfinite(ramp) and ramp >= 0):
            return f"ramp {ramp:g} degC/min: expected 0 (a step) or a positive rate"
        return None
