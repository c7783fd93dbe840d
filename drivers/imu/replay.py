"""Replay IMU backend: a recorded run's samples served through the Imu protocol.

The replay station (:mod:`bench.replay`) loads each recorded step's samples
when the sequencer begins that step; :meth:`ReplayImu.read` then hands out
the samples the (virtual) clock has reached, exactly as recorded, and all of
the step's remaining ones once the clock passes the step's recorded end of
measurement, so that every replayed step holds what its recorded step held.
"""

from __future__ import annotations

import numpy as np

from common.errors import DeviceError
from drivers.imu.protocol import ImuSamples

GRACE = 0.5  # s past the recording's end before asking for more is an error


class ReplayImu:
    """Serves recorded samples on ``clock``'s time (s, the recording's time base)."""

    def __init__(self, name: str, serial: str, sample_rate_hz: float, clock):
        self.name = name
        self.serial = serial
        self.sample_rate_hz = sample_rate_hz
        self.clock = clock
        self._samples = ImuSamples.empty()
        self._next = 0
        self._release_at = np.inf
        self._step = -1

    def load(self, step: int, samples: ImuSamples, release_at: float) -> None:
        """The samples of recorded step ``step``; all of them are released once
        the clock reaches ``release_at`` (the step's record end)."""
        self._step, self._samples, self._next = step, samples, 0
        self._release_at = release_at if np.isfinite(release_at) else np.inf

    def start(self) -> None:
        pass

    def read(self) -> ImuSamples:
        now = self.clock.now()
        s = self._samples
        hi = len(s) if now >= self._release_at - 1e-12 else int(np.searchsorted(s.time, now, side="right"))
        if hi <= self._next:
            if self._next == len(s) and now > (s.time[-1] if len(s) else -np.inf) + GRACE:
                raise DeviceError(f"replay: the recording of step {self._step} ends at t = "
                                  f"{s.time[-1] if len(s) else float('nan'):.3f} s and holds no more samples of IMU {self.name}")
            return ImuSamples.empty()
        lo, self._next = self._next, hi
        return ImuSamples(*(getattr(s, f)[lo:hi] for f in ImuSamples.__dataclass_fields__))

    def stop(self) -> None:
        pass

    def close(self) -> None:
        pass
