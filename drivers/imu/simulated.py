"""Simulated IMU backend: the error model applied to the world's true inputs.

Samples are generated on demand, vectorised, for every sample time between
the previous read and the clock's "now", so a virtual clock makes a long
recording cost only the arithmetic.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from analysis.error_model import ImuErrorModel, hysteresis_states
from drivers.imu.protocol import ImuSamples
from drivers.sim.stochastic import TriadNoise
from drivers.sim.world import World

MAX_BLOCK = 20_000  # samples generated at once: bounds memory on long reads


class SimulatedImu:
    """A six-axis IMU on the simulated table.

    ``mount`` (body to platform) may change during a run, as a fixture change
    by the simulated operator. ``noise=False`` turns every random term off,
    leaving the deterministic model exactly.
    """

    def __init__(
        self,
        world: World,
        name: str,
        serial: str,
        sample_rate_hz: float,
        model: ImuErrorModel,
        mount: Rotation,
        lever_arm: np.ndarray,
        seed: np.random.SeedSequence,
        temperature: float = 25.0,
        noise: bool = True,
        thermal=None,
        temperature_noise: float = 0.0,
    ):
        """``temperature`` degC the unit's internal temperature; ``thermal``, when it sits in a chamber,
        gives it at sample times instead (``SimulatedChamber.dut_temperature``). The errors follow
        the internal temperature; the unit reports it with white noise of ``temperature_noise`` K
        (1-sigma; with ``noise``), as a real unit's sensor does."""
        self.world = world
        self.name = name
        self.serial = serial
        self.sample_rate_hz = sample_rate_hz
        self.model = model
        self.mount = mount
        self.lever_arm = np.asarray(lever_arm, dtype=float)
        self.temperature = temperature
        self.thermal = thermal
        self.noise = noise
        gyro_seed, accel_seed = seed.spawn(2)
        # spawned after the two above, so that they stay what they were without it
        self._temperature_noise = np.random.default_rng(seed.spawn(1)[0]) if noise and temperature_noise > 0 else None
        self.temperature_noise = temperature_noise
        self._gyro_noise = TriadNoise(model.gyro_stochastic, sample_rate_hz, gyro_seed)
        self._accel_noise = TriadNoise(model.accel_stochastic, sample_rate_hz, accel_seed)
        self._t0: float | None = None
        self._next = 0  # index of the next sample to deliver
        self._hysteresis: tuple[float, float] | None = None  # thermal hysteresis: (state, temperature) at the last sample
        self.truth_bias: list[np.ndarray] | None = None  # set to [] to keep the true Gauss-Markov biases (n, 6)

    def apply_fixture(self, mount: Rotation) -> None:
        """The simulated operator's fixture change (:class:`drivers.features.FollowsFixture`)."""
        self.mount = mount

    def start(self) -> None:
        if self._t0 is None:
            self._t0 = self.world.now()

    def stop(self) -> None:
        self._t0 = None

    def close(self) -> None:
        self.stop()

    def read(self) -> ImuSamples:
        """Every sample from the previous read up to now."""
        if self._t0 is None:
            return ImuSamples.empty()
        last = math.floor((self.world.now() - self._t0) * self.sample_rate_hz + 1e-9)
        blocks = []
        while self._next <= last:
            n = min(MAX_BLOCK, last - self._next + 1)
            blocks.append(self._generate(self._next, n))
            self._next += n
        if not blocks:
            return ImuSamples.empty()
        if len(blocks) == 1:
            return blocks[0]
        return ImuSamples(*(np.concatenate([getattr(b, f) for b in blocks]) for f in ImuSamples.__dataclass_fields__))

    def _generate(self, first: int, n: int) -> ImuSamples:
        counter = np.arange(first, first + n, dtype=np.int64)
        t = self._t0 + counter / self.sample_rate_hz
        omega, force = self.world.imu_inputs(t, self.mount, self.lever_arm)
        temperature = self.thermal(t) if self.thermal is not None else np.full(n, self.temperature)
        hysteresis = None
        th = self.model.thermal
        if th is not None and th.has_hysteresis:  # the state carried from block to block (0 at the first sample)
            state, previous = self._hysteresis if self._hysteresis is not None else (0.0, float(temperature[0]))
            hysteresis = hysteresis_states(temperature, state, previous, th.hysteresis_width)
            self._hysteresis = (float(hysteresis[-1]), float(temperature[-1]))
        gyro, accel = self.model.deterministic_outputs(omega, force, temperature, hysteresis)
        if self.noise:
            gyro_bias, accel_bias = self._gyro_noise.bias_block(n), self._accel_noise.bias_block(n)
            if self.truth_bias is not None:
                self.truth_bias.append(np.hstack([gyro_bias, accel_bias]))
            gyro += gyro_bias + self._gyro_noise.white_block(n)
            accel += accel_bias + self._accel_noise.white_block(n)
            gyro = self._gyro_noise.quantise(gyro)
            accel = self._accel_noise.quantise(accel)
        if self._temperature_noise is not None:
            temperature = temperature + self._temperature_noise.normal(0.0, self.temperature_noise, n)
        return ImuSamples(
            time=t,
            counter=counter,
            gyro=gyro,
            accel=accel,
            temperature=temperature,
            status=np.zeros(n, np.uint16),
        )
