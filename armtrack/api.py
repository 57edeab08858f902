"""The Python API for notebooks and scripts: files or in-memory recordings in, DataFrames out.

    >>> import armtrack
    >>> cfg = armtrack.load_config("configs/default.toml")
    >>> df = armtrack.track("rec.h5", cfg)             # doctest: +SKIP

The CLI is a thin layer over these functions.
"""

from __future__ import annotations

import os
from collections.abc import Callable

import numpy as np

from .calibration import Calibration
from .calibration import calibrate as _calibrate
from .config import Config, default_config
from .recording import Recording
from .tracker import TrackResult, track_recording


def _as_recording(rec: str | os.PathLike | Recording, config: Config) -> Recording:
    if isinstance(rec, Recording):
        return rec
    from .io.opal import read_recording

    return read_recording(rec, config.sensors.upper_arm.label, config.sensors.forearm.label,
                          thorax_label=config.trunk_label)


def _as_config(config: Config | str | os.PathLike | None) -> Config:
    if config is None:
        return default_config()
    if isinstance(config, Config):
        return config
    from .io.configfile import load_config

    return load_config(config)


def _as_calibration(cal: Calibration | str | os.PathLike | None) -> Calibration | None:
    if cal is None or isinstance(cal, Calibration):
        return cal
    from .io.calibfile import read_calibration

    return read_calibration(cal)


def calibrate(recording: str | os.PathLike | Recording,
              config: Config | str | os.PathLike | None = None,
              initial_pose_deg: np.ndarray | None = None) -> Calibration:
    """Gyro biases and mounting tilt from the recording's still period."""
    cfg = _as_config(config)
    return _calibrate(_as_recording(recording, cfg), cfg, initial_pose_deg)


def track_full(recording: str | os.PathLike | Recording,
               config: Config | str | os.PathLike | None = None,
               calibration: Calibration | str | os.PathLike | None = None, *,
               initial_pose_deg: np.ndarray | None = None, engine: str = "compiled",
               smooth: bool = False, still_start_s: float | str | None = None,
               progress: Callable[[int, int], None] | None = None) -> TrackResult:
    """Like :func:`track` but returns the full :class:`TrackResult` (calibration, stats)."""
    from .pipeline import still_start_of

    cfg = _as_config(config)
    rec = _as_recording(recording, cfg)
    i0 = still_start_of(rec, cfg, still_start_s)
    return track_recording(rec, cfg, _as_calibration(calibration),
                           initial_pose_deg=initial_pose_deg, engine=engine, smooth=smooth,
                           progress=progress, still_start=i0)


def track(recording: str | os.PathLike | Recording,
          config: Config | str | os.PathLike | None = None,
          calibration: Calibration | str | os.PathLike | None = None, *,
          initial_pose_deg: np.ndarray | None = None, engine: str = "compiled",
          smooth: bool = False, still_start_s: float | str | None = None):
    """Joint angles of a recording as a pandas DataFrame.

    Columns: time_s (s, the file's clock), the five contract angles (deg) and their
    one-sigma uncertainties ``<angle>_sd_deg``. ``config`` may be a Config, a TOML path or
    None (defaults); ``calibration`` a Calibration, a calibration JSON path or None (the
    recording's own still period); ``smooth``: the Rauch-Tung-Striebel smoother behind the
    filter (``track --smooth``); ``still_start_s``: where the still period starts, seconds on
    the file's clock or "auto" (``track --still-start-s``; default: the first sample).
    """
    return track_full(recording, config, calibration, initial_pose_deg=initial_pose_deg,
                      engine=engine, smooth=smooth, still_start_s=still_start_s).to_dataframe()
