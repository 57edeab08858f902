"""The Python API for notebooks and scripts: files or in-memory recordings in, DataFrames out.

    >>> import armtrack
    >>> cfg = armtrack.load_config("configs/default.toml")
    >>> df = armtrack.track("rec.h5", cfg)             # doctest: +SKIP

The CLI is a thin layer over these functions.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from .calibration import Calibration
from .calibration import calibrate as _calibrate
from .config import Config, default_config
from .errors import UsageError, signal_cause
from .recording import Recording
from .tracker import TrackResult, track_recording

ENGINES = ("compiled", "pinocchio")


@contextlib.contextmanager
def _plain_interrupts() -> Iterator[None]:
    """Ctrl-C (or a SIGTERM handler's SystemExit) while the compiled filter runs comes out
    of numba as nested SystemErrors; re-raise the KeyboardInterrupt itself, so that a
    notebook shows an interrupt and a script's ``except KeyboardInterrupt`` catches it."""
    try:
        yield
    except SystemError as exc:
        cause = signal_cause(exc)
        if cause is None:
            raise
        # a new exception: re-raising ``cause`` would chain it to the SystemErrors around it
        if isinstance(cause, SystemExit):
            raise SystemExit(cause.code) from None
        raise KeyboardInterrupt from None


def _path_like(value, what: str) -> None:
    """UsageError unless ``value`` is a path (str or os.PathLike): an int would be taken
    for a file descriptor by open()."""
    if not isinstance(value, (str, os.PathLike)):
        raise UsageError(f"{what} must be a path (str or pathlib.Path), got "
                         f"{type(value).__name__} {value!r}")


def _as_pose(pose) -> np.ndarray | None:
    """``initial_pose_deg``: None, or five finite angles in degrees (contract order)."""
    if pose is None:
        return None
    if isinstance(pose, (str, bytes)):
        raise UsageError(f"initial_pose_deg must be five numbers (deg, contract order), got "
                         f"the string {pose!r}")
    try:
        a = np.asarray(pose, dtype=float)
    except (TypeError, ValueError):
        a = np.array([])
    if a.shape != (5,) or not np.isfinite(a).all():
        raise UsageError(f"initial_pose_deg must be five finite numbers (deg, contract order: "
                         f"flexion, abduction, rotation, elbow, pronation), got {pose!r}")
    return a


def _as_still_start(value) -> float | str | None:
    """``still_start_s``: None, "auto" or finite seconds on the file's clock."""
    if value is None or (isinstance(value, str) and value.strip().lower() == "auto"):
        return None if value is None else "auto"
    if isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool) \
            and np.isfinite(value):
        return float(value)
    raise UsageError(f"still_start_s must be seconds on the file's clock (a number) or "
                     f"'auto', got {value!r}")


def _pose_from(source, rec: Recording, config: Config, i0: int, calibration,
               pose_deg) -> np.ndarray | None:
    """``initial_pose_from`` (as the CLI's --initial-pose-from): an optical CSV's mean pose
    over the still period (its first 0.25 s with a calibration from elsewhere), or "gravity"
    (what the accelerometers tell; the rest at the calibration's pose, else the config's),
    in the reported frames; None when not given. Notes become ArmtrackWarnings."""
    if source is None:
        return None
    if pose_deg is not None:
        raise UsageError("give either initial_pose_deg or initial_pose_from, not both")
    import warnings

    from .errors import ArmtrackWarning

    if isinstance(source, str) and source == "gravity":
        from .angles import reported_pose_deg
        from .calibration import estimate_pose_from_gravity

        default = None if calibration is None else np.asarray(calibration.initial_pose_deg)
        pose, _ = estimate_pose_from_gravity(rec.slice(i0, min(len(rec), i0 + 512)), config,
                                             default)
        return reported_pose_deg(config.arm, pose)
    _path_like(source, "initial_pose_from (an optical CSV path or 'gravity')")
    from .io.optical_pose import FIRST_POSE_S, pose_from_optical

    notes: list[str] = []
    window = config.calibration.duration_s if calibration is None else FIRST_POSE_S
    pose = pose_from_optical(Path(source), float(rec.time_s[i0]), window,
                             np.asarray(config.calibration.initial_pose_deg), notes)
    for n in notes:
        warnings.warn(f"{source}: {n}", ArmtrackWarning, stacklevel=4)
    return pose


def _as_recording(rec: str | os.PathLike | Recording, config: Config) -> Recording:
    if isinstance(rec, Recording):
        return rec
    _path_like(rec, "recording")
    from .io.opal import read_recording

    return read_recording(rec, config.sensors.upper_arm.label, config.sensors.forearm.label,
                          thorax_label=config.trunk_label)


def _as_config(config: Config | str | os.PathLike | None) -> Config:
    if config is None:
        return default_config()
    if isinstance(config, Config):
        return config
    _path_like(config, "config (a Config, a TOML path or None)")
    from .io.configfile import load_config

    return load_config(config)


def _as_calibration(cal: Calibration | str | os.PathLike | None) -> Calibration | None:
    if cal is None or isinstance(cal, Calibration):
        return cal
    _path_like(cal, "calibration (a Calibration, a calibration JSON path or None)")
    from .io.calibfile import read_calibration

    return read_calibration(cal)


def calibrate(recording: str | os.PathLike | Recording,
              config: Config | str | os.PathLike | None = None,
              initial_pose_deg: np.ndarray | None = None, *,
              still_start_s: float | str | None = None,
              initial_pose_from: str | os.PathLike | None = None) -> Calibration:
    """Gyro biases and mounting tilt from the recording's still period (``[calibration]
    duration_s`` seconds from its first sample, or from ``still_start_s``: seconds on the
    file's clock or "auto", as ``calibrate --still-start-s``), held in ``initial_pose_deg``
    (five angles, deg, contract order; default: the config's) or the pose
    ``initial_pose_from`` gives (an optical CSV's mean over the still period, or "gravity",
    as ``calibrate --initial-pose-from``). Raises armtrack's own errors
    (:class:`~armtrack.errors.ArmtrackError`) for bad input."""
    from .pipeline import still_start_of

    cfg = _as_config(config)
    pose = _as_pose(initial_pose_deg)
    rec = _as_recording(recording, cfg)
    with _plain_interrupts():
        i0 = still_start_of(rec, cfg, _as_still_start(still_start_s))
        pose = _pose_from(initial_pose_from, rec, cfg, i0, None, pose) \
            if initial_pose_from is not None else pose
        cal = _calibrate(rec.slice(i0, len(rec)) if i0 else rec, cfg, pose)
    from .calibration import large_tilt_note

    note = large_tilt_note(cal)
    if note:
        import warnings

        from .errors import ArmtrackWarning

        warnings.warn(f"{getattr(rec, 'source', None) or 'the recording'}: {note}",
                      ArmtrackWarning, stacklevel=2)
    return cal


def track_full(recording: str | os.PathLike | Recording,
               config: Config | str | os.PathLike | None = None,
               calibration: Calibration | str | os.PathLike | None = None, *,
               initial_pose_deg: np.ndarray | None = None, engine: str = "compiled",
               smooth: bool = False, still_start_s: float | str | None = None,
               progress: Callable[[int, int], None] | None = None,
               initial_pose_from: str | os.PathLike | None = None,
               realign_at_start: bool = False) -> TrackResult:
    """Like :func:`track` but returns the full :class:`TrackResult` (calibration, stats)."""
    from .pipeline import still_start_of

    if engine not in ENGINES:
        raise UsageError(f"engine must be one of {', '.join(ENGINES)}, got {engine!r}")
    initial_pose_deg = _as_pose(initial_pose_deg)
    still_start_s = _as_still_start(still_start_s)
    cfg = _as_config(config)
    rec = _as_recording(recording, cfg)
    cal = _as_calibration(calibration)
    if realign_at_start and cal is None:
        raise UsageError("realign_at_start needs a calibration from another recording: the "
                         "recording's own still period aligns the tilts")
    optical = (initial_pose_from is not None
               and not (isinstance(initial_pose_from, str) and initial_pose_from == "gravity"))
    if realign_at_start and not (optical or initial_pose_deg is not None):
        raise UsageError("realign_at_start needs the start pose measured: initial_pose_from="
                         "OPTICAL.csv (or initial_pose_deg)")
    with _plain_interrupts():
        i0 = still_start_of(rec, cfg, still_start_s)
        if initial_pose_from is not None:
            initial_pose_deg = _pose_from(initial_pose_from, rec, cfg, i0, cal,
                                          initial_pose_deg)
        pose_at = None
        if realign_at_start and optical:
            from .io.optical_pose import optical_pose_at

            pose_at = optical_pose_at(Path(initial_pose_from), cfg.calibration.initial_pose_deg)
        res = track_recording(rec, cfg, cal, initial_pose_deg=initial_pose_deg,
                              engine=engine, smooth=smooth, progress=progress, still_start=i0,
                              realign=realign_at_start, realign_pose_at=pose_at)
    _warn(rec, res)
    return res


def _warn(rec: Recording, res: TrackResult) -> None:
    """The CLI's warnings as :class:`~armtrack.errors.ArmtrackWarning`: a still period
    far from the assumed pose (stats' ``still_period_warning``, when calibrated on the
    recording itself), and samples whose
    angles are predicted because an arm sensor had no reading."""
    import warnings

    from .errors import ArmtrackWarning

    where = getattr(rec, "source", None) or "the recording"
    note = res.stats.get("still_period_warning")
    if note:
        warnings.warn(f"{where}: {note}", ArmtrackWarning, stacklevel=3)
    n = int(res.stats.get("n_predict_only_samples", 0) or 0)
    if n:
        warnings.warn(f"{where}: {n} sample(s) ({n * rec.dt:.2f} s) without a reading of "
                      "both arm sensors: the angles there are predicted, not measured (their "
                      "_sd_deg columns grow)", ArmtrackWarning, stacklevel=3)


def track(recording: str | os.PathLike | Recording,
          config: Config | str | os.PathLike | None = None,
          calibration: Calibration | str | os.PathLike | None = None, *,
          initial_pose_deg: np.ndarray | None = None, engine: str = "compiled",
          smooth: bool = False, still_start_s: float | str | None = None,
          initial_pose_from: str | os.PathLike | None = None,
          realign_at_start: bool = False):
    """Joint angles of a recording as a pandas DataFrame.

    Columns: time_s (s, the file's clock), the five contract angles (deg), their
    one-sigma uncertainties ``<angle>_sd_deg`` and the ISB humerothoracic angles (deg,
    :data:`armtrack.angles.HUMEROTHORACIC_COLUMNS`), as ``track`` writes them. ``config``
    may be a Config, a TOML path or None (defaults); ``calibration`` a Calibration, a
    calibration JSON path or None (the recording's own still period); ``initial_pose_deg``:
    five angles, deg, contract order, the still pose (default: the calibration's / the
    config's); ``engine``: "compiled" or "pinocchio" (slow reference); ``smooth``: the
    Rauch-Tung-Striebel smoother behind the filter (``track --smooth``); ``still_start_s``:
    where the still period starts, seconds on the file's clock or "auto" (``track
    --still-start-s``; default: the first sample); ``initial_pose_from``: an optical CSV
    (its mean pose over the still period, or over its first 0.25 s with a calibration from
    elsewhere) or "gravity" (``track --initial-pose-from``); ``realign_at_start``: with a
    calibration and an optical start pose, re-align the mountings' tilts on the first rest
    (``track --realign-at-start``).
    """
    return track_full(recording, config, calibration, initial_pose_deg=initial_pose_deg,
                      engine=engine, smooth=smooth, still_start_s=still_start_s,
                      initial_pose_from=initial_pose_from,
                      realign_at_start=realign_at_start).to_dataframe()
