"""Small synthetic Opal recordings for the streaming, track and batch tests (seeded).

The arm holds the zero pose (the default calibration pose) for ``still_s`` seconds, then
each joint moves smoothly: q_j = A_j (1 - cos(w_j tau)) / 2, tau = t - still_s. The perfect
readings come from ``ArmModel(config).measure``; white noise of the config's variances is
added (gyro sd 0.032 rad/s, accelerometer sd 0.1 m/s^2 with the defaults).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from armtrack.config import ANGLE_COLUMNS, Config, default_config
from armtrack.io.opal import RawSensor, write_opal
from armtrack.model import ArmModel

T0_US = 1_600_000_000_000_000  # µs since the epoch of the first sample
AMPLITUDE_DEG = np.array([60.0, 30.0, 20.0, 80.0, 40.0])  # contract order
FREQ_HZ = np.array([0.23, 0.31, 0.17, 0.41, 0.37])


def motion(time_s: np.ndarray, still_s: float = 3.0):
    """q (N, 5) rad, dq (N, 5) rad/s, ddq (N, 5) rad/s^2 at time_s (N,) s."""
    tau = np.maximum(np.asarray(time_s, float) - still_s, 0.0)[:, None]
    moving = (np.asarray(time_s) > still_s)[:, None]
    a = np.deg2rad(AMPLITUDE_DEG) / 2.0
    w = 2.0 * np.pi * FREQ_HZ
    q = a * (1.0 - np.cos(w * tau))
    dq = a * w * np.sin(w * tau) * moving
    ddq = a * w * w * np.cos(w * tau) * moving
    return q, dq, ddq


def make_sensors(seconds: float = 60.0, fs: float = 128.0, seed: int = 0,
                 config: Config | None = None, still_s: float = 3.0,
                 start_us: int = T0_US) -> tuple[list[RawSensor], np.ndarray, np.ndarray]:
    """(upper-arm and forearm RawSensors, time_s (N,) s, true angles (N, 5) deg)."""
    cfg = config or default_config()
    n = int(round(seconds * fs))
    t = np.arange(n) / fs
    q, dq, ddq = motion(t, still_s)
    z = ArmModel(cfg).measure(q, dq, ddq)
    rng = np.random.default_rng(seed)
    sd = np.sqrt(np.tile(np.r_[[cfg.filter.gyro_noise_var] * 3,
                               [cfg.filter.accel_noise_var] * 3], 2))
    z = z + rng.normal(size=z.shape) * sd
    stamps = (start_us + np.round(np.arange(n) * 1e6 / fs)).astype(np.uint64)
    s = cfg.sensors
    sensors = [RawSensor("XI-000101", s.upper_arm.label, fs, stamps, z[:, 3:6], z[:, 0:3]),
               RawSensor("XI-000102", s.forearm.label, fs, stamps, z[:, 9:12], z[:, 6:9])]
    return sensors, t, np.rad2deg(q)


def make_recording(path: str | Path, seconds: float = 60.0, fs: float = 128.0, seed: int = 0,
                   config: Config | None = None, optical: bool = False,
                   still_s: float = 3.0) -> Path:
    """Write a recording (and, with ``optical``, ``NAME.optical.csv`` at 60 Hz beside it)."""
    path = Path(path)
    sensors, t, q_deg = make_sensors(seconds, fs, seed, config, still_s)
    write_opal(path, sensors)
    if optical:
        write_optical(path.with_name(path.name[: -len(".h5")] + ".optical.csv"), t, q_deg)
    return path


def write_optical(path: str | Path, time_s: np.ndarray, q_deg: np.ndarray,
                  fs: float = 60.0) -> None:
    """The true angles resampled at ``fs`` Hz, as an optical reference CSV."""
    t_opt = np.arange(time_s[0], time_s[-1], 1.0 / fs)
    cols = [np.interp(t_opt, time_s, q_deg[:, i]) for i in range(5)]
    lines = ["time_s," + ",".join(ANGLE_COLUMNS)]
    lines += [",".join(f"{v:.6f}" for v in row) for row in zip(t_opt, *cols, strict=True)]
    Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")
