"""First-order linear recursions, vectorised: the Gauss-Markov processes of
the simulated IMU and the steady-state Kalman filter of
:mod:`analysis.gauss_markov` both run ``y_k = phi y_(k-1) + w_k`` over
millions of samples. Dimensionless: ``y`` is in the units of ``w``."""

from __future__ import annotations

import numpy as np

SEGMENT = 1 << 18  # samples per pass: 2 MB temporaries, and a simulated bias frame (8192) in one


class FirstOrder:
    """``y_k = phi y_{k-1} + w_k`` per channel, ``phi`` (channels,) in [0, 1):
    what ``scipy.signal.lfilter([1], [1, -phi], w, zi=[phi * before])`` gives,
    to a few units in the last place (tested), without importing
    scipy.signal (0.4-0.5 s, which also imports scipy.stats; measured
    2026-12-21 on the 2-core development machine).

    In blocks of ``block`` samples: within a block a product with the lower
    triangular matrix of the powers of phi, across blocks a scan by doubling
    of the blocks' last values (the same recursion with phi^block). No
    factor exceeds 1, so the rounding stays at a few ulp.
    """

    def __init__(self, phi: np.ndarray, block: int = 64):
        self.phi = np.asarray(phi, dtype=float)
        self.block = block
        j = np.arange(block)
        lag = j[:, None] - j[None, :]
        self._within = [np.where(lag >= 0, p ** np.maximum(lag, 0), 0.0).T for p in self.phi]  # (B, B), transposed
        self._from_before = self.phi[:, None] ** (j + 1.0)  # phi^(i+1): what the value before a block adds at i

    def __call__(self, w: np.ndarray, before: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """``w`` (channels, n) from ``y_{-1} = before`` (channels,); returns y
        (channels, n), in ``out`` if given (which may be ``w`` itself). Runs
        in segments of :data:`SEGMENT` samples, so that its temporaries stay a
        few MB however long ``w`` is."""
        channels, n = w.shape
        out = np.empty((channels, n)) if out is None else out
        b = self.block
        for c in range(channels):
            previous = float(before[c])
            for start in range(0, n, SEGMENT):
                stop = min(start + SEGMENT, n)
                blocks = -(-(stop - start) // b)
                padded = np.zeros(blocks * b)  # zeros after the end change nothing before it
                padded[: stop - start] = w[c, start:stop]
                local = padded.reshape(blocks, b) @ self._within[c]
                ends = _scan(local[:, -1], self.phi[c] ** b, previous)
                local += np.concatenate([[previous], ends[:-1]])[:, None] * self._from_before[c]
                out[c, start:stop] = local.ravel()[: stop - start]
                previous = float(out[c, stop - 1])
        return out


def _scan(e: np.ndarray, phi: float, before: float) -> np.ndarray:
    """``y_k = phi y_{k-1} + e_k`` from ``y_{-1} = before``, by doubling: after the
    pass with shift d each y_k holds the sum over its last 2d inputs."""
    y = np.array(e, dtype=float)
    d, factor = 1, phi
    while d < len(y) and factor > 0.0:
        y[d:] += factor * y[:-d]
        d, factor = 2 * d, factor * factor
    return y + before * phi ** np.arange(1.0, len(y) + 1.0)
