"""Simulated table-less sessions with known truth, written from analysis.error_model's
conventions (not by the bench's simulator): six static orientations, then one turn
by hand about each axis in its + orientation (a smooth rate profile, not a constant
rate), white noise and a Gauss-Markov bias per axis, the Earth rate at an unknown
heading. For tests/test_tableless.py."""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from analysis.earth import EARTH_RATE
from analysis.tableless import RotationSection, StaticSection
from analysis.uncertainty_budget import AxisNoise

G = 9.81
FS = 100.0
D = math.pi / 180
ACCEL_NOISE = (0.002, 0.003, 1.0)  # density m/s^2/sqrt(Hz), Gauss-Markov sigma m/s^2, its time constant s
GYRO_NOISE = (0.01 * D, 0.02 * D, 2.0)
UP = {"x_p": (1, 0, 0), "x_a": (-1, 0, 0), "y_p": (0, 1, 0), "y_a": (0, -1, 0), "z_p": (0, 0, 1), "z_a": (0, 0, -1)}


def noise_models() -> tuple[tuple[AxisNoise, ...], tuple[AxisNoise, ...]]:
    return tuple(AxisNoise(*ACCEL_NOISE) for _ in range(3)), tuple(AxisNoise(*GYRO_NOISE) for _ in range(3))


def random_truth(rng) -> dict[str, np.ndarray]:
    return {"k_a": np.eye(3) + rng.normal(0, 5e-3, (3, 3)), "b_a": rng.normal(0, 0.1, 3),
            "k_g": np.eye(3) + rng.normal(0, 5e-3, (3, 3)), "b_g": rng.normal(0, 0.5 * D, 3),
            "g": np.diag(rng.normal(0, 0.01 * D, 3))}


class _Noise:
    """White plus Gauss-Markov noise of three axes, its state carried from section to section."""

    def __init__(self, rng, density: float, sigma: float, tau: float):
        self.rng, self.white, self.sigma, self.phi = rng, density * math.sqrt(FS / 2), sigma, math.exp(-1 / (FS * tau))
        self.state = rng.normal(0, sigma, 3)

    def draw(self, n: int) -> np.ndarray:
        drive = self.rng.normal(0, self.sigma * math.sqrt(1 - self.phi ** 2), (n, 3))
        out = np.empty((n, 3))
        for k in range(n):
            self.state = self.phi * self.state + drive[k]
            out[k] = self.state
        return out + self.rng.normal(0, self.white, (n, 3))


def session(rng, truth: dict, static_s: float = 6.0, turn_s: float = 6.0, gap_s: float = 4.0,
            turns: dict[str, float] | None = None) -> tuple[list[StaticSection], list[RotationSection]]:
    """The sections of one session; ``turns`` {axis letter: the angle turned, rad} (default one turn,
    -2 pi, about each axis; the sections declare -2 pi whatever was turned)."""
    world = Rotation.random(random_state=rng)  # the session's heading and place: the Earth rate it sees is unknown
    earth = world.inv().apply(EARTH_RATE * np.array([0.0, math.cos(0.7), math.sin(0.7)]))
    accel_noise, gyro_noise = _Noise(rng, *ACCEL_NOISE), _Noise(rng, *GYRO_NOISE)
    t = 0.0

    def record(force, rate, attitude):
        nonlocal t
        n = len(force)
        w = rate + attitude.inv().apply(earth)
        accel = force @ truth["k_a"].T + truth["b_a"] + accel_noise.draw(n)
        gyro = w @ truth["k_g"].T + truth["b_g"] + force @ truth["g"].T + gyro_noise.draw(n)
        start, t = t, t + n / FS
        return start, accel, gyro

    static, rotations = [], []
    for name, up in UP.items():
        d = np.array(up, dtype=float)
        attitude = Rotation.align_vectors([d], [[0.0, 0.0, 1.0]])[0]  # body from a level frame: d up
        n = int(static_s * FS)
        start, accel, gyro = record(np.tile(G * d, (n, 1)), np.zeros((n, 3)), attitude)
        static.append(StaticSection(name, d, accel.mean(axis=0), gyro.mean(axis=0), start, start + n / FS))
        t += gap_s
    turns = turns or {}
    for j, letter in enumerate("xyz"):
        axis = np.eye(3)[j]
        angle = turns.get(letter, -2 * math.pi)
        n = int(turn_s * FS)
        tt = np.arange(n) / FS
        rate = angle / turn_s * (1 - np.cos(2 * math.pi * tt / turn_s))  # a hand's: from rest, to rest
        attitude = Rotation.align_vectors([axis], [[0.0, 0.0, 1.0]])[0]
        start, accel, gyro = record(np.tile(G * axis, (n, 1)), np.outer(rate, axis), attitude)
        edge = int(0.3 * FS)
        first, last = accel[:edge].mean(axis=0), accel[-edge:].mean(axis=0)
        rotations.append(RotationSection(f"{letter}_rot", axis, -2 * math.pi, gyro.sum(axis=0) / FS, accel.sum(axis=0) / FS,
                                         start, start + n / FS, first / np.linalg.norm(first), last / np.linalg.norm(last)))
        t += gap_s
    return static, rotations
