"""Random error processes of a simulated IMU, generated block by block.

Each process draws from its own generator, so the output is the same however
the stream is cut into blocks (a replayed or resumed run sees the same noise).
"""

from __future__ import annotations

import numpy as np
from scipy.signal import lfilter

from analysis.error_model import Stochastic


class TriadNoise:
    """White noise plus first-order Gauss-Markov bias for one sensor triad.

    Gauss-Markov (paper eq. 3-5): ``x_k = phi x_{k-1} + w_k`` with
    ``phi = exp(-dt/Tc)`` and ``var(w) = sigma^2 (1 - phi^2)``, started in its
    stationary distribution so that the bias has variance ``sigma^2`` from the
    first sample on.
    """

    def __init__(self, params: Stochastic, rate_hz: float, seed: np.random.SeedSequence):
        white_seed, drive_seed, start_seed = seed.spawn(3)
        self._white = np.random.Generator(np.random.PCG64(white_seed))
        self._drive = np.random.Generator(np.random.PCG64(drive_seed))
        self.white_sigma = params.white_sigma(rate_hz)
        self.phi = np.exp(-1.0 / (rate_hz * params.correlation_time))
        self.drive_sigma = params.bias_instability * np.sqrt(1.0 - self.phi**2)
        self.bias = params.bias_instability * np.random.Generator(np.random.PCG64(start_seed)).standard_normal(3)
        self.quantisation = params.quantisation

    def bias_block(self, n: int) -> np.ndarray:
        """The next ``n`` samples of the Gauss-Markov bias, (n, 3)."""
        w = self._drive.standard_normal((n, 3)) * self.drive_sigma
        out = np.empty((n, 3))
        for i in range(3):
            out[:, i], _ = lfilter([1.0], [1.0, -self.phi[i]], w[:, i], zi=[self.phi[i] * self.bias[i]])
        if n:
            self.bias = out[-1].copy()
        return out

    def white_block(self, n: int) -> np.ndarray:
        return self._white.standard_normal((n, 3)) * self.white_sigma

    def quantise(self, values: np.ndarray) -> np.ndarray:
        q = self.quantisation
        if not q.any():
            return values
        step = np.where(q > 0, q, 1.0)
        return np.where(q > 0, np.round(values / step) * step, values)
