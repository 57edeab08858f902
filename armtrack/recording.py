"""In-memory recordings: the arrays the numerical core works on.

A :class:`Recording` holds the two arm sensors resampled onto one common time
base (the reader in :mod:`armtrack.io.opal` builds it; the simulator and tests
may build one directly). Time is the first axis of every array.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Gap:
    """Samples of one sensor missing on the common time base."""

    sensor: str  # "upper_arm" | "forearm"
    start_s: float  # time_s of the first missing sample
    end_s: float  # time_s of the last missing sample
    n_samples: int
    bridged: bool  # True: filled by linear interpolation; False: left NaN (filter predicts only)


@dataclass(frozen=True)
class SensorData:
    """One IMU on the common time base.

    acc:  (N, 3) m/s^2, specific force in the sensor frame, gravity included; NaN = missing
    gyro: (N, 3) rad/s, angular velocity in the sensor frame; NaN = missing
    mag:  (N, 3) in the sensor frame, the file's units (µT for an Opal file; an imported
          Xsens DOT file's normalised units, ~1: the filter uses only directions and
          magnitudes relative to the still period), or None when the file has none
    """

    label: str
    sensor_id: str
    acc: np.ndarray
    gyro: np.ndarray
    mag: np.ndarray | None = None


@dataclass(frozen=True)
class Recording:
    """Two arm sensors (and optionally the trunk sensor) on one time base.

    time_s: (N,) s since the earliest time stamp of any sensor in the file
    fs:     nominal sample rate, Hz (the file's ``Sample Rate``)
    dt:     s, the actual sample period of the common time base (from the time stamps;
            None: 1 / fs)
    """

    time_s: np.ndarray
    fs: float
    upper_arm: SensorData
    forearm: SensorData
    dt: float | None = None
    source: str = "<memory>"
    identity: dict[str, Any] = field(default_factory=dict)
    gaps: tuple[Gap, ...] = ()
    annotations: tuple[tuple[float, float, str], ...] = ()  # (start_s, end_s, name)
    thorax: SensorData | None = None  # the trunk (sternum) sensor, when read (mag not kept)

    def __post_init__(self) -> None:
        if self.dt is None:
            object.__setattr__(self, "dt", 1.0 / float(self.fs))

    def __len__(self) -> int:
        return int(self.time_s.shape[0])

    @property
    def duration_s(self) -> float:
        return float(len(self) * self.dt)

    def imu_matrix(self) -> np.ndarray:
        """(N, 12) the filter's measurement vector per sample.

        Columns: upper-arm gyro (rad/s, 3), upper-arm acc (m/s^2, 3),
        forearm gyro (3), forearm acc (3), each in its own sensor frame.
        """
        return np.hstack([self.upper_arm.gyro, self.upper_arm.acc,
                          self.forearm.gyro, self.forearm.acc]).astype(float)

    def mag_matrix(self) -> np.ndarray | None:
        """(N, 6) upper-arm then forearm magnetometer, file units (see :class:`SensorData`),
        sensor frames; None if absent."""
        if self.upper_arm.mag is None or self.forearm.mag is None:
            return None
        return np.hstack([self.upper_arm.mag, self.forearm.mag]).astype(float)

    def slice(self, start: int, stop: int) -> Recording:
        """Samples [start, stop) as a new Recording (views, no copy)."""
        def cut(s: SensorData) -> SensorData:
            return SensorData(s.label, s.sensor_id, s.acc[start:stop], s.gyro[start:stop],
                              None if s.mag is None else s.mag[start:stop])
        return Recording(self.time_s[start:stop], self.fs, cut(self.upper_arm),
                         cut(self.forearm), self.dt, self.source, self.identity, self.gaps,
                         self.annotations,
                         None if self.thorax is None else cut(self.thorax))

    def trunk_matrix(self) -> np.ndarray | None:
        """(N, 6) the trunk sensor's gyro (rad/s) and acc (m/s^2), its own frame; or None."""
        if self.thorax is None:
            return None
        return np.hstack([self.thorax.gyro, self.thorax.acc]).astype(float)
