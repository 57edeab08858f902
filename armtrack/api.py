"""The Python API for notebooks and scripts: files or in-memory recordings in, DataFrames out.

    >>> import armtrack
    >>> cfg = armtrack.load_config("configs/default.toml")
    >>> df = armtrack.track("rec.h5", cfg)             # doctest: +SKIP

They take what the CLI takes and give the same angles (the CLI streams files through
:mod:`armtrack.pipeline` in bounded memory; these hold the recording in memory). What is
built in Python (a Config, a Recording from arrays) is checked as a file would be.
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
_PACKAGE_DIR = os.path.dirname(os.path.abspath(__file__)) + os.sep


def _warn_user(message: str) -> None:
    """An :class:`~armtrack.errors.ArmtrackWarning` attributed to the first frame outside
    the armtrack package (the user's call), whichever API function it came through, so that
    a notebook names its own cell and ``warnings`` filters by module work."""
    import sys
    import warnings

    from .errors import ArmtrackWarning

    level, frame = 1, sys._getframe(0)
    while frame is not None and os.path.abspath(frame.f_code.co_filename).startswith(
            _PACKAGE_DIR):
        frame, level = frame.f_back, level + 1
    warnings.warn(message, ArmtrackWarning, stacklevel=level)


@contextlib.contextmanager
def _still_hint(rec: Recording, config: Config) -> Iterator[None]:
    """A still period that moves: the error says where the recording's first still period
    is (or that it has none), as the CLI's does, pointing at still_start_s="auto"."""
    from .errors import CalibrationError

    try:
        yield
    except CalibrationError as exc:
        from .pipeline import with_still_hint

        raise with_still_hint(exc, rec, config, 'still_start_s="auto"') from None


def _pose_notes(config: Config, pose, what: str, calibration) -> None:
    """Warn about the angles of the start pose outside the range of motion (see
    :func:`armtrack.config.pose_rom_notes`)."""
    from .config import pose_rom_notes

    for n in pose_rom_notes(config, pose, what, calibration is not None):
        _warn_user(n)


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


def _as_flag(value, name: str) -> bool:
    """A True/False option (a string such as "no" would be truthy)."""
    if not isinstance(value, (bool, np.bool_)):
        raise UsageError(f"{name} must be True or False, got {value!r}")
    return bool(value)


def _check_pose_source(source, pose_deg) -> None:
    """``initial_pose_from`` before any file is read: None, "gravity" or a path; not with
    ``initial_pose_deg``."""
    if source is None:
        return
    if pose_deg is not None:
        raise UsageError("give either initial_pose_deg or initial_pose_from, not both")
    if not (isinstance(source, str) and source == "gravity"):
        _path_like(source, "initial_pose_from (an optical CSV path or 'gravity')")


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
        _warn_user(f"{source}: {n}")
    return pose


def _as_recording(rec: str | os.PathLike | Recording, config: Config) -> Recording:
    if isinstance(rec, Recording):
        from .recording import checked_recording

        return checked_recording(rec)  # built in Python: checked as a file's would be
    if not isinstance(rec, (str, os.PathLike)):
        raise UsageError(f"recording must be a path (str or pathlib.Path) or an armtrack "
                         f"Recording (armtrack.Recording, built from arrays), got "
                         f"{type(rec).__name__} {rec!r}"[:300])
    from .io.opal import read_recording

    return read_recording(rec, config.sensors.upper_arm.label, config.sensors.forearm.label,
                          thorax_label=config.trunk_label)


def _check_constant_axes(rec: Recording, config: Config) -> None:
    """A dead channel (an axis constant over the whole recording): InputError where the arm
    moves, else an ArmtrackWarning (as the CLI: :func:`armtrack.calibration.
    constant_axes_note`)."""
    from .calibration import axis_ranges, constant_axes_note

    note = constant_axes_note(axis_ranges(rec), rec.duration_s, config, rec.source,
                              rec.noise_free_simulation)
    if note:
        _warn_user(f"{getattr(rec, 'source', None) or 'the recording'}: {note}")


def _as_config(config: Config | str | os.PathLike | None) -> Config:
    if config is None:
        return default_config()
    if isinstance(config, Config):
        # made in Python (dataclasses.replace on a section skips every check): the values
        # are checked as a TOML file's would be
        from .config import checked_config

        return checked_config(config.to_dict(), config.source)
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
    """Gyro biases and mounting tilt from the recording's still period.

    ``recording``: an Opal .h5 path or a :class:`~armtrack.recording.Recording`;
    ``config``: a Config, a TOML path or None (the defaults). The still period is
    ``[calibration] duration_s`` seconds from the first sample, or from ``still_start_s``
    (seconds on the file's clock or "auto", as ``calibrate --still-start-s``), held in
    ``initial_pose_deg`` (five angles, deg, contract order; default: the config's) or the
    pose ``initial_pose_from`` gives (an optical CSV's mean over the still period, or
    "gravity", as ``calibrate --initial-pose-from``). Returns the
    :class:`~armtrack.calibration.Calibration` (``to_dict()``: the JSON ``calibrate``
    writes). Raises armtrack's own errors (:class:`~armtrack.errors.ArmtrackError`) for bad
    input."""
    from .pipeline import still_start_of

    pose = _as_pose(initial_pose_deg)
    still = _as_still_start(still_start_s)
    _check_pose_source(initial_pose_from, pose)
    cfg = _as_config(config)
    rec = _as_recording(recording, cfg)
    _check_constant_axes(rec, cfg)
    with _plain_interrupts(), _still_hint(rec, cfg):
        i0 = still_start_of(rec, cfg, still)
        given = "initial_pose_deg" if pose is not None else f"initial_pose_from {initial_pose_from}"
        pose = _pose_from(initial_pose_from, rec, cfg, i0, None, pose) \
            if initial_pose_from is not None else pose
        _pose_notes(cfg, pose, given, None)
        cal = _calibrate(rec.slice(i0, len(rec)) if i0 else rec, cfg, pose)
    from .calibration import large_tilt_note

    note = large_tilt_note(cal)
    if note:
        _warn_user(f"{getattr(rec, 'source', None) or 'the recording'}: {note}")
    return cal


def track_full(recording: str | os.PathLike | Recording,
               config: Config | str | os.PathLike | None = None,
               calibration: Calibration | str | os.PathLike | None = None, *,
               initial_pose_deg: np.ndarray | None = None, engine: str = "compiled",
               smooth: bool = False, still_start_s: float | str | None = None,
               progress: Callable[[int, int], None] | None = None,
               initial_pose_from: str | os.PathLike | None = None,
               realign_at_start: bool = False) -> TrackResult:
    """Like :func:`track` but returns the full :class:`~armtrack.tracker.TrackResult`:
    ``angles_deg``, ``sd_deg``, ``time_s``, the ``calibration`` used and ``stats`` (what the
    sidecar's ``stats`` holds: the self-calibration, the re-alignment, the accelerometer
    biases, the magnetometer verdict...; ``to_dataframe()`` gives :func:`track`'s
    DataFrame). ``progress``: called as progress(samples_done, samples_total)."""
    from .pipeline import still_start_of

    if engine not in ENGINES:
        raise UsageError(f"engine must be one of {', '.join(ENGINES)}, got {engine!r}")
    initial_pose_deg = _as_pose(initial_pose_deg)
    still_start_s = _as_still_start(still_start_s)
    smooth = _as_flag(smooth, "smooth")
    realign_at_start = _as_flag(realign_at_start, "realign_at_start")
    _check_pose_source(initial_pose_from, initial_pose_deg)
    if progress is not None and not callable(progress):
        raise UsageError(f"progress must be a function progress(done, total) or None, got "
                         f"{progress!r}")
    if realign_at_start and calibration is None:
        raise UsageError("realign_at_start needs a calibration from another recording: the "
                         "recording's own still period aligns the tilts")
    optical = (initial_pose_from is not None
               and not (isinstance(initial_pose_from, str) and initial_pose_from == "gravity"))
    if realign_at_start and not (optical or initial_pose_deg is not None):
        raise UsageError("realign_at_start needs the start pose measured: initial_pose_from="
                         "OPTICAL.csv (or initial_pose_deg)")
    # every argument checked: now the files
    cfg = _as_config(config)
    cal = _as_calibration(calibration)
    rec = _as_recording(recording, cfg)
    _check_constant_axes(rec, cfg)
    with _plain_interrupts(), _still_hint(rec, cfg):
        i0 = still_start_of(rec, cfg, still_start_s)
        given = ("initial_pose_deg" if initial_pose_deg is not None
                 else f"initial_pose_from {initial_pose_from}")
        if initial_pose_from is not None:
            initial_pose_deg = _pose_from(initial_pose_from, rec, cfg, i0, cal,
                                          initial_pose_deg)
        _pose_notes(cfg, initial_pose_deg, given, cal)
        pose_at = None
        if realign_at_start and optical:
            from .io.optical_pose import optical_pose_at

            pose_at = optical_pose_at(Path(initial_pose_from), cfg.calibration.initial_pose_deg)
        res = track_recording(rec, cfg, cal, initial_pose_deg=initial_pose_deg,
                              engine=engine, smooth=smooth, progress=progress, still_start=i0,
                              realign=realign_at_start, realign_pose_at=pose_at)
    _warn(rec, cfg, res)
    return res


def _warn(rec: Recording, config: Config, res: TrackResult) -> None:
    """The CLI's warnings as :class:`~armtrack.errors.ArmtrackWarning`: a still period
    far from the assumed pose (stats' ``still_period_warning``), a magnetometer that gave
    no field over the still period, and samples whose angles are predicted because an arm
    sensor had no reading."""
    from .pipeline import dead_magnetometer_note

    where = getattr(rec, "source", None) or "the recording"
    note = res.stats.get("still_period_warning")
    if note:
        _warn_user(f"{where}: {note}")
    dead = dead_magnetometer_note(config, [rec.upper_arm.mag is not None,
                                           rec.forearm.mag is not None], res.calibration)
    if dead:
        _warn_user(f"{where}: {dead}")
    n = int(res.stats.get("n_predict_only_samples", 0) or 0)
    if n:
        _warn_user(f"{where}: {n} sample(s) ({n * rec.dt:.2f} s) without a reading of both "
                   "arm sensors: the angles there are predicted, not measured (their _sd_deg "
                   "columns grow)")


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
