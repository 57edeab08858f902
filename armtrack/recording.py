"""In-memory recordings: the arrays the numerical core works on.

A :class:`Recording` holds the two arm sensors resampled onto one common time
base (the reader in :mod:`armtrack.io.opal` builds it; the simulator and tests
may build one directly). Time is the first axis of every array.
"""

from __future__ import annotations

import math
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
    # a simulation without white noise (armtrack simulate --no-noise): an axis that does not
    # move reads exactly one value there, which is no dead channel (see
    # armtrack.calibration.constant_axes_note)
    noise_free_simulation: bool = False

    def __post_init__(self) -> None:
        if self.dt is None:
            try:
                dt = 1.0 / float(self.fs)
            except (TypeError, ValueError, ZeroDivisionError):
                dt = math.nan  # no usable fs: checked_recording() says so
            object.__setattr__(self, "dt", dt)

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
                         None if self.thorax is None else cut(self.thorax),
                         self.noise_free_simulation)

    def trunk_matrix(self) -> np.ndarray | None:
        """(N, 6) the trunk sensor's gyro (rad/s) and acc (m/s^2), its own frame; or None."""
        if self.thorax is None:
            return None
        return np.hstack([self.thorax.gyro, self.thorax.acc]).astype(float)


DT_TOLERANCE = 0.01  # relative: dt against the median spacing of time_s
_PART_NAMES = ("upper_arm", "forearm", "thorax")


def checked_recording(rec: Recording) -> Recording:
    """A Recording built in Python (a notebook, a live reader), checked as a file's would
    be and with float arrays; raises :class:`~armtrack.errors.InputError` naming what is
    wrong. The file reader's recordings pass unchanged.

    time_s: (N,) s, finite and increasing, N >= 2; fs, dt: finite and > 0, dt within 1 % of
    the median step of time_s (so time in ms, or an fs that is not the data's, is refused);
    each sensor's acc and gyro (N, 3), mag (N, 3) or None, NaN marking missing samples, no
    inf.
    """
    from .errors import InputError

    src = rec.source

    def fail(what: str) -> None:
        raise InputError(what, src)

    if not isinstance(rec, Recording):
        fail(f"expected an armtrack Recording, got {type(rec).__name__}")
    try:
        t = np.asarray(rec.time_s, dtype=float)
    except (TypeError, ValueError):
        fail(f"time_s must be an array of seconds, got {type(rec.time_s).__name__}")
    if t.ndim != 1 or t.size < 2:
        fail(f"time_s must be (N,) seconds with N >= 2, got shape {t.shape}")
    if not np.isfinite(t).all() or not (np.diff(t) > 0).all():
        fail("time_s must be finite and strictly increasing (seconds)")
    for name, v in (("fs", rec.fs), ("dt", rec.dt)):
        ok = isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)
        if not ok or not math.isfinite(float(v)) or float(v) <= 0:
            fail(f"{name} must be a positive finite number (fs in Hz, dt in s), got {v!r}")
    step = float(np.median(np.diff(t)))
    if abs(step - float(rec.dt)) > DT_TOLERANCE * float(rec.dt):
        fail(f"the sample period dt = {float(rec.dt):.6g} s (fs {float(rec.fs):g} Hz) does not "
             f"match the spacing of time_s ({step:.6g}, median): give time_s in seconds, and "
             "fs (or dt) of the data")
    n = t.size
    parts = {}
    for name in _PART_NAMES:
        s = getattr(rec, name)
        if s is None:
            if name != "thorax":
                fail(f"no {name} sensor")
            parts[name] = None
            continue
        arrays = {}
        for key in ("acc", "gyro", "mag"):
            a = getattr(s, key)
            if a is None:
                if key != "mag":
                    fail(f"the {name} sensor has no {key}")
                arrays[key] = None
                continue
            try:
                a = np.asarray(a, dtype=float)
            except (TypeError, ValueError):
                fail(f"the {name} {key} must be an (N, 3) array of numbers")
            if a.shape != (n, 3):
                fail(f"the {name} {key} has shape {a.shape}, expected ({n}, 3): one row per "
                     "time_s sample, time first")
            if np.isinf(a).any():
                fail(f"the {name} {key} holds inf at sample {int(np.isinf(a).any(axis=1).argmax())}"
                     ": mark missing samples with NaN")
            arrays[key] = a
        parts[name] = SensorData(s.label, s.sensor_id, arrays["acc"], arrays["gyro"],
                                 arrays["mag"])
    return Recording(t, float(rec.fs), parts["upper_arm"], parts["forearm"], float(rec.dt),
                     rec.source, rec.identity, rec.gaps, rec.annotations, parts["thorax"],
                     rec.noise_free_simulation)
