"""The Gauss-Markov Kalman filter against filterpy and against simulated truth."""

import math

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from analysis.error_model import Stochastic
from analysis.gauss_markov import Tracker, track
from drivers.sim.stochastic import TriadNoise

D, G0 = math.pi / 180, 9.80665
FS = 1000.0
SIGMA = np.array([0.005 * D] * 3 + [0.5e-3 * G0] * 3)  # paper Table III
TAU = np.array([15.0] * 3 + [1.0] * 3)
DENSITY = np.array([0.0015 * D] * 3 + [0.00027 * G0] * 3)


def simulate(seconds: float, seed: int):
    """True Gauss-Markov biases and measurements (bias + white noise), from the simulator's own generator."""
    n = int(seconds * FS)
    seeds = np.random.SeedSequence(seed).spawn(2)
    gyro = TriadNoise(Stochastic(SIGMA[:3], TAU[:3], DENSITY[:3]), FS, seeds[0])
    accel = TriadNoise(Stochastic(SIGMA[3:], TAU[3:], DENSITY[3:]), FS, seeds[1])
    truth = np.hstack([gyro.bias_block(n), accel.bias_block(n)])
    z = truth + np.hstack([gyro.white_block(n), accel.white_block(n)])
    return truth, z


def filterpy_reference(z):
    dt = 1.0 / FS
    kf = KalmanFilter(dim_x=6, dim_z=6)
    phi = np.exp(-dt / TAU)
    kf.F = np.diag(phi)
    kf.Q = np.diag(SIGMA**2 * (1 - np.exp(-2 * dt / TAU)))
    kf.H = np.eye(6)
    kf.R = np.diag(DENSITY**2 * FS / 2)
    kf.P = np.diag((3 * SIGMA) ** 2)
    kf.x = np.zeros(6)
    xs, ps = np.empty_like(z), np.empty_like(z)
    for i, zi in enumerate(z):
        kf.predict()
        kf.update(zi)
        xs[i], ps[i] = kf.x, np.diag(kf.P)
    return xs, ps


def test_batch_filter_equals_filterpy():
    truth, z = simulate(15.0, 1)
    ours = track(z, FS, SIGMA, TAU, DENSITY)
    xs, ps = filterpy_reference(z)
    assert ours.transient < len(z)  # the steady-state path is exercised
    assert np.max(np.abs(ours.estimate - xs) / SIGMA) < 1e-9
    assert np.max(np.abs(ours.variance / ps - 1)) < 1e-9


def test_streaming_tracker_equals_the_batch_filter():
    _, z = simulate(3.0, 2)
    batch = track(z, FS, SIGMA, TAU, DENSITY)
    tracker = Tracker(FS, SIGMA, TAU, DENSITY)
    out = np.array([tracker.update(zi)[0] for zi in z])
    assert np.max(np.abs(out - batch.estimate) / SIGMA) < 1e-9
    assert np.allclose(tracker.p, batch.variance[-1], rtol=1e-9)


def test_tracks_the_true_bias_within_its_three_sigma_band():
    truth, z = simulate(120.0, 3)
    r = track(z, FS, SIGMA, TAU, DENSITY)
    settled = int(np.max(r.convergence_s) * FS)
    err = r.estimate[settled:] - truth[settled:]
    inside = np.abs(err) <= 3 * np.sqrt(r.variance[settled:])
    assert np.mean(inside) >= 0.99
    # the filter's error estimate is honest: RMS error close to its posterior deviation
    rms = np.sqrt(np.mean(err**2, axis=0))
    assert np.allclose(rms / np.sqrt(r.steady_variance), 1.0, atol=0.25)
    # removing the estimated bias leaves (nearly) white noise: residual below the raw error
    before = np.sqrt(np.mean(z**2, axis=0))
    after = np.sqrt(np.mean((z - r.estimate) ** 2, axis=0))
    assert np.all(after < before)
    # convergence within the paper's times (gyroscopes 60 s, accelerometers 1 s) or better
    assert np.all(r.convergence_s[:3] <= 60.0) and np.all(r.convergence_s[3:] <= 1.0)


def test_parameters_must_be_positive():
    with pytest.raises(ValueError, match="positive"):
        track(np.zeros((10, 1)), FS, 0.0, 1.0, 1e-3)
    with pytest.raises(ValueError, match="positive"):
        track(np.zeros((10, 1)), FS, 1.0, 1.0, 0.0)


def test_time_varying_stretch_is_solved_exactly_even_with_tiny_coefficients():
    from analysis.gauss_markov import _transient_states

    rng = np.random.default_rng(4)
    a = np.exp(-rng.uniform(0, 7, (3000, 2)))  # down to 1e-3: the running product spans 1e-9000
    u = rng.normal(0, 1, (3000, 2))
    x, want = np.zeros(2), np.empty_like(u)
    for i in range(len(a)):
        x = a[i] * x + u[i]
        want[i] = x
    assert np.allclose(_transient_states(a, u), want, rtol=1e-10, atol=1e-12)
