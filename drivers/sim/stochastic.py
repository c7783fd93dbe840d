"""Random error processes of a simulated IMU, generated block by block.

Each process draws from its own generator (the Gauss-Markov bias in frames
counted from the first sample), so the output is the same however
the stream is cut into blocks (a replayed or resumed run sees the same noise).
"""

from __future__ import annotations

import numpy as np

from analysis.error_model import Stochastic
from analysis.recursion import FirstOrder

FRAME = 8192  # Gauss-Markov samples generated at once, counted from the first: how reads are cut never shows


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
        # the value before the first sample, drawn from the stationary distribution
        self._frame_end = params.bias_instability * np.random.Generator(np.random.PCG64(start_seed)).standard_normal(3)
        self._frames: list[np.ndarray] = []  # generated bias samples not yet all delivered, (3, FRAME) each
        self._used = 0  # samples of the first frame delivered
        self._filter = FirstOrder(self.phi)
        self.quantisation = params.quantisation

    def bias_block(self, n: int) -> np.ndarray:
        """The next ``n`` samples of the Gauss-Markov bias, (n, 3). Generated
        in frames of :data:`FRAME` samples from the first, so the values do
        not depend on how the stream is cut into blocks."""
        while FRAME * len(self._frames) - self._used < n:
            w = self._drive.standard_normal((3, FRAME)) * self.drive_sigma[:, None]
            frame = self._filter(w, self._frame_end)
            self._frame_end = frame[:, -1].copy()
            self._frames.append(frame)
        out = np.empty((n, 3))
        done = 0
        while done < n:  # from the frames in turn: no copy of what is not delivered
            take = min(n - done, FRAME - self._used)
            out[done : done + take] = self._frames[0][:, self._used : self._used + take].T
            done += take
            self._used += take
            if self._used == FRAME:
                del self._frames[0]
                self._used = 0
        return out

    def white_block(self, n: int) -> np.ndarray:
        return self._white.standard_normal((n, 3)) * self.white_sigma

    def quantise(self, values: np.ndarray) -> np.ndarray:
        q = self.quantisation
        if not q.any():
            return values
        step = np.where(q > 0, q, 1.0)
        return np.where(q > 0, np.round(values / step) * step, values)
