"""Station assembly: live devices built from a station config.

The only place that maps backend names to driver classes. A simulated station
shares one :class:`~drivers.sim.world.World` between its table and IMUs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from bench.clock import Clock, RealClock, VirtualClock
from bench.station import StationConfig
from drivers.imu.protocol import Imu
from drivers.imu.simulated import SimulatedImu
from drivers.sim.motion import Servo
from drivers.sim.world import World
from drivers.table.protocol import RateTable
from drivers.table.simulated import SimulatedTable


@dataclass
class Station:
    """The devices of a bench, connected and ready."""

    config: StationConfig
    clock: Clock
    table: RateTable
    imus: dict[str, Imu]
    world: World | None = None

    def apply_fixture(self, imu: str, mount: Rotation) -> None:
        """A fixture change the operator has made. On the simulated bench the
        simulated operator makes it, instantly; on hardware it already happened."""
        device = self.imus[imu]
        if isinstance(device, SimulatedImu):
            device.mount = mount

    def close(self) -> None:
        for imu in self.imus.values():
            imu.close()
        self.table.close()


def clock_for(config: StationConfig) -> Clock:
    """Virtual time for an all-simulated bench, real time otherwise."""
    return VirtualClock() if config.simulated else RealClock()


def build_station(config: StationConfig, seed: int, clock: Clock | None = None, noise: bool = True) -> Station:
    """Connect the station's devices. ``seed`` makes simulated IMUs reproducible:
    IMU i draws from ``SeedSequence(seed).spawn(n)[i]``."""
    clock = clock or clock_for(config)
    world = None
    if config.table.backend == "simulated":
        servo = Servo(2 * math.pi * config.table.servo.frequency_hz, config.table.servo.damping)
        world = World(clock, config.site, config.chain, tuple(a.continuous for a in config.table.axes), servo)
        table: RateTable = SimulatedTable(world, config.table)
    else:  # pragma: no cover - the station loader admits only known backends
        raise ValueError(config.table.backend)
    seeds = np.random.SeedSequence(seed).spawn(len(config.imus))
    imus: dict[str, Imu] = {}
    for imu, imu_seed in zip(config.imus, seeds):
        if imu.backend == "simulated":
            if world is None:
                raise ValueError("a simulated IMU needs the simulated table")
            imus[imu.name] = SimulatedImu(
                world, imu.name, imu.serial, imu.sample_rate_hz, imu.truth, imu.mount, imu.lever_arm, imu_seed,
                temperature=imu.temperature, noise=noise,
            )
        else:  # pragma: no cover
            raise ValueError(imu.backend)
    return Station(config, clock, table, imus, world)
