"""Station assembly: live devices built from a station config.

The only place that maps backend names to driver classes. A simulated station
shares one :class:`~drivers.sim.world.World` between its table and IMUs.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from analysis.motion_profile import Servo
from bench.station import StationConfig
from common.clock import Clock, RealClock, VirtualClock
from drivers.chamber.protocol import Chamber
from drivers.chamber.simulated import SimulatedChamber
from drivers.features import FollowsFixture, ReportsLinkStatistics
from drivers.imu.protocol import Imu
from drivers.imu.simulated import SimulatedImu
from drivers.imu.stim300 import Stim300
from drivers.sim.world import World
from drivers.table.modbus import ModbusTable
from drivers.table.protocol import RateTable
from drivers.table.simulated import SimulatedTable

log = logging.getLogger("bench")


@dataclass
class Station:
    """The devices of a bench, connected and ready."""

    config: StationConfig
    clock: Clock
    table: RateTable
    imus: dict[str, Imu]
    world: World | None = None
    chamber: Chamber | None = None

    def begin_step(self, step) -> None:
        """The sequencer is starting ``step`` (a replay station loads the recorded step here)."""

    def apply_fixture(self, imu: str, mount: Rotation) -> None:
        """A fixture change the operator has made. On the simulated bench the
        simulated operator makes it, instantly; on hardware it already happened."""
        device = self.imus[imu]
        if isinstance(device, FollowsFixture):
            device.apply_fixture(mount)

    def close(self) -> None:
        """Close every device; the chamber is first sent to its safe setpoint (a failure to is logged,
        and the rest still closes)."""
        try:
            if self.chamber is not None:
                try:
                    self.chamber.make_safe()
                except Exception as exc:  # the link may be what failed; the table and IMUs must close regardless
                    log.error("could not send the chamber to its safe setpoint: %s", exc)
                self.chamber.close()
        finally:
            for imu in self.imus.values():
                imu.close()
            self.table.close()

    def link_statistics(self) -> dict[str, dict[str, int]]:
        """Per device, what its link counted (CRC errors, drops, ...); devices
        without a link (the in-process simulation) are left out."""
        devices = {"table": self.table, **self.imus}
        return {name: d.link_statistics() for name, d in devices.items() if isinstance(d, ReportsLinkStatistics)}


def clock_for(config: StationConfig) -> Clock:
    """Virtual time for an all-simulated bench, real time otherwise."""
    return VirtualClock() if config.simulated else RealClock()


def build_station(config: StationConfig, seed: int, clock: Clock | None = None, noise: bool = True) -> Station:
    """Connect the station's devices. ``seed`` makes simulated IMUs reproducible:
    IMU i draws from ``SeedSequence(seed).spawn(n)[i]``. A device that cannot
    be reached raises :class:`~common.errors.DeviceError`, after closing the
    ones already connected."""
    clock = clock or clock_for(config)
    world = None
    if config.table.backend == "simulated":
        servo = Servo(2 * math.pi * config.table.servo.frequency_hz, config.table.servo.damping)
        world = World(clock, config.site, config.chain, tuple(a.continuous for a in config.table.axes), servo)
        table: RateTable = SimulatedTable(world, config.table)
    else:
        table = ModbusTable(config.table.link, config.table.axes, config.table.state_rate_hz, clock)
    seeds = np.random.SeedSequence(seed).spawn(len(config.imus))
    imus: dict[str, Imu] = {}
    chamber: Chamber | None = None
    try:
        if config.chamber is not None:
            chamber = _chamber(config, clock)
        for imu, imu_seed in zip(config.imus, seeds):
            if imu.backend == "simulated":
                imus[imu.name] = SimulatedImu(
                    world, imu.name, imu.serial, imu.sample_rate_hz, imu.truth, imu.mount, imu.lever_arm, imu_seed,
                    temperature=imu.temperature, temperature_noise=imu.temperature_noise, noise=noise,
                    thermal=chamber.dut_temperature if isinstance(chamber, SimulatedChamber) else None,
                )
            else:
                imus[imu.name] = Stim300(imu.name, imu.serial, imu.sample_rate_hz, imu.link, clock)
    except Exception:
        for device in (*imus.values(), *([chamber] if chamber else [])):
            device.close()
        table.close()
        raise
    return Station(config, clock, table, imus, world, chamber)


def _chamber(config: StationConfig, clock: Clock) -> Chamber:
    if config.chamber.backend == "simulated":
        return SimulatedChamber(config.chamber, clock)
    from drivers.chamber.f4t import F4TChamber

    return F4TChamber(config.chamber, clock)
