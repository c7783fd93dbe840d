"""What the sequencer sees of an IMU.

An IMU streams samples from :meth:`Imu.start` to :meth:`Imu.stop`; the
sequencer drains everything received since the last call with
:meth:`Imu.read`, so no sample is lost between steps. Samples are in the IMU
body frame, SI: angular rate rad/s, specific force m/s^2, time s on the bench
clock, temperature degC.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True, eq=False)
class ImuSamples:
    """A block of IMU samples.

    ``time`` (n,) s; ``counter`` (n,) int64, the device's sample counter
    unwrapped so that a gap means lost samples; ``gyro`` and ``accel`` (n, 3);
    ``temperature`` (n,) degC; ``status`` (n,) uint16, 0 when the device
    reports every sensor healthy.
    """

    time: np.ndarray
    counter: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray
    temperature: np.ndarray
    status: np.ndarray

    def __len__(self) -> int:
        return len(self.time)

    @staticmethod
    def empty() -> "ImuSamples":
        return ImuSamples(
            np.empty(0), np.empty(0, np.int64), np.empty((0, 3)), np.empty((0, 3)), np.empty(0), np.empty(0, np.uint16)
        )


@runtime_checkable
class Imu(Protocol):
    """A six-axis IMU delivering samples at ``sample_rate_hz``."""

    name: str
    serial: str
    sample_rate_hz: float

    def start(self) -> None: ...

    def read(self) -> ImuSamples: ...

    def stop(self) -> None: ...

    def close(self) -> None: ...
