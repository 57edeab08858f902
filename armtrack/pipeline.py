"""File to files: track an open recording block by block into the angles CSV and its sidecar.

This is what ``armtrack track`` and ``armtrack batch`` run. Memory does not grow with the
recording: a block of ``block_size`` samples is read from the HDF5 file
(:class:`armtrack.io.opal.RecordingStream`), filtered (:class:`armtrack.tracker.
StreamingTracker`, which carries only the state from block to block) and appended to a
temporary CSV (:class:`armtrack.io.stream.AnglesCsvWriter`), which is renamed to the output
at the end; the sidecar JSON is written after it. Without a calibration the filter is
calibrated on the first ``[calibration] duration_s`` seconds, read as one block.

The numbers equal those of the in-memory path (:func:`armtrack.io.opal.read_recording` then
:func:`armtrack.tracker.track_recording`) exactly, because the blocks are the same:
``DEFAULT_BLOCK`` is ``track_recording``'s chunk size (a test checks the files are
byte-identical).
"""

from __future__ import annotations

import contextlib
import platform
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from . import __version__
from .angles import HUMEROTHORACIC_COLUMNS, humerothoracic_columns
from .calibration import (
    Calibration,
    calibrate,
    check_units,
    constant_axes_note,
    large_tilt_note,
    realigned_away,
)
from .config import Config
from .errors import CalibrationError, UsageError
from .io.opal import RecordingStream
from .io.sidecar import sidecar_of
from .selfcal import calibration_for_tracking

DEFAULT_BLOCK = 16384  # samples per block (= track_recording's chunk_size; 2 min at 128 Hz)


@dataclass
class TrackFiles:
    """What :func:`track_to_files` wrote.

    csv_path / sidecar_path: the files; n_samples and duration_s (s) of the common time
    base; run_time_s: s of wall time (from ``started``); calibration: the one tracked with
    (after the accelerometer-bias, re-alignment and self-calibration steps); sidecar: the
    JSON written.
    """

    csv_path: Path
    sidecar_path: Path
    n_samples: int
    duration_s: float
    run_time_s: float
    calibration: Calibration
    sidecar: dict[str, Any]


sidecar_path_for = sidecar_of  # ANGLES.csv -> ANGLES.json (x.angles.csv -> x.angles.json)


def track_to_files(stream: RecordingStream, config: Config, output: str | Path, *,
                   calibration: Calibration | None = None,
                   calibration_source: str | None = None,
                   initial_pose_deg: np.ndarray | None = None, engine: str = "compiled",
                   smooth: bool = False, block_size: int = DEFAULT_BLOCK,
                   progress: Callable[[int, int], None] | None = None,
                   command: str = "track", started: float | None = None,
                   argv: Sequence[str] | None = None, still_start: int = 0,
                   realign: bool = False,
                   realign_pose_at: Callable[[float], np.ndarray] | None = None) -> TrackFiles:
    """Track ``stream`` into ``output`` (angles CSV) and its sidecar JSON, atomically.

    calibration: a :class:`Calibration` (e.g. from a static trial; ``calibration_source``
    names it in the sidecar) or None to calibrate on the recording's own still period;
    initial_pose_deg: (5,) deg, contract order, the pose held, read in the reported frames
    (default: the config's / the calibration's); engine: "compiled" or "pinocchio";
    smooth: Rauch-Tung-Striebel smoothing behind the filter (bounded memory too, see
    :class:`armtrack.tracker.StreamingTracker`); block_size: samples per block;
    progress(done, total) after each block; started: ``time.perf_counter()`` at the start of
    the command (for ``run_time_s``); still_start: index of the sample where the still
    period starts (:func:`armtrack.tracker.still_start_index`): tracking starts there, and
    the samples before it are tracked backwards in time from it
    (:func:`armtrack.tracker.track_before_still`, which holds their rows in memory);
    realign: with a ``calibration``, re-align the mounting tilts on the first samples at
    rest (:func:`armtrack.tracker.realign_at_start`, which takes ``realign_pose_at``).
    Raises :class:`CalibrationError` for an unusable still period before anything is written;
    on any error no output file is left. An older complete CSV of the same name stays as it
    was, unless the error comes after the new one took its place (the sidecar cannot be
    written): then the new CSV is removed too, since angles without their sidecar are not
    an output.
    """
    from .io.atomic import write_json
    from .io.stream import AnglesCsvWriter
    from .tracker import (
        REALIGN_HEAD_S,
        StreamingTracker,
        accel_bias_stats,
        realign_at_start,
        survey_recording,
        track_before_still,
        with_accel_bias,
    )

    t_start = time.perf_counter() if started is None else started
    out = Path(output)
    side = sidecar_path_for(out)
    if side == out:
        raise UsageError(f"the angles CSV {out} must not end in .json: its sidecar JSON is "
                         "written beside it with that suffix")
    n = stream.n
    if n < 2:
        raise CalibrationError("the recording has fewer than 2 samples on the common time base",
                               stream.source)
    # a dead channel (an axis constant over the whole file, from the check that read every
    # sample when it was opened): refused where the arm moves, else a warning (a still trial)
    constant_note = constant_axes_note(stream.axis_ranges(), stream.duration_s, config,
                                       stream.source, stream.noise_free_simulation)
    i0 = int(still_start)
    own = calibration is None
    if not own:  # no still period of its own checks |acc|: at least the units (first block)
        first = stream.block(i0, min(n, i0 + block_size))
        check_units(first)
        calibration.check_fits(config, {k: getattr(first, k).sensor_id
                                        for k in ("upper_arm", "forearm")}, stream.source)
    if calibration is None:
        n_need = int(round(config.calibration.duration_s / stream.dt))
        # calibrate() looks only at the first n_need samples, so this block gives the result
        # (and the message, if the recording is shorter) a whole-file call gives
        calibration = calibrate(stream.block(i0, min(n, i0 + max(n_need, 1))), config,
                                initial_pose_deg)
    # the arm held far from the assumed pose? (calibrate's warning; for a session
    # calibration, the one calibrate gave when it was made, repeated)
    still_warning = large_tilt_note(calibration, None if own else
                                    (calibration_source or "given"))
    # a first pass over the magnetometers: is the field the same wherever the arm goes?
    # (before the self-calibration, whose scan then uses them exactly where tracking does;
    # the survey reads only the still-period magnitudes, which that does not change)
    survey, acc_bias = survey_recording(
        config, calibration, stream.dt,
        ((b.mag_matrix(), b.imu_matrix()) for b in stream.blocks(block_size, start=i0)))
    # the accelerometer biases from the rests (armtrack.accbias), and the mountings
    # re-aligned on them, before the self-calibration scans with them
    if survey is not None:  # the backward run uses the magnetometers before i0 too
        for a in range(0, i0, block_size):
            b = stream.block(a, min(i0, a + block_size))
            survey.add(b.mag_matrix(), b.imu_matrix())
    calibration = with_accel_bias(calibration, acc_bias)
    realigned = None
    if realign:
        if own:
            raise UsageError("re-aligning at the start needs a calibration from another "
                             "recording (--calibration): the recording's own still period "
                             "aligns the tilts")
        calibration, realigned = realign_at_start(
            config, calibration, stream.block(i0, min(n, i0 + int(REALIGN_HEAD_S / stream.dt))),
            initial_pose_deg, realign_pose_at)
    calibration, self_cal = calibration_for_tracking(
        config, calibration, own, n - i0, stream.dt, lambda k: stream.block(i0, i0 + k),
        initial_pose_deg, field_survey=survey)
    tracker = StreamingTracker(config, calibration, stream.dt, initial_pose_deg=initial_pose_deg,
                               still_samples=calibration.n_samples if own else 0, engine=engine,
                               smooth=smooth, field_survey=survey)
    with AnglesCsvWriter(out, sd=True, extra=HUMEROTHORACIC_COLUMNS) as writer:

        def emit(angles: np.ndarray, sd: np.ndarray) -> None:
            # the tracker returns the next rows in order (fewer than given while smoothing)
            done = writer.n_rows
            if len(angles):
                writer.write(stream.time_s_block(done, done + len(angles)), angles, sd,
                             humerothoracic_columns(angles))

        back = None
        if i0:
            def read(a: int, b: int):
                r = stream.block(a, b)
                return r.imu_matrix(), r.mag_matrix(), r.trunk_matrix()

            ang, sd, back = track_before_still(
                config, calibration, stream.dt, read, i0,
                calibration.n_samples if own else 0, initial_pose_deg=initial_pose_deg,
                engine=engine, smooth=smooth, field_survey=survey, block_size=block_size,
                progress=None if progress is None else (lambda k: progress(k, n)))
            emit(ang, sd)
            del ang, sd
        fed = i0
        for block in stream.blocks(block_size, start=i0):
            emit(*tracker.process(block.imu_matrix(), block.mag_matrix(), block.trunk_matrix()))
            fed += len(block)
            if progress is not None:
                progress(fed, n)
        emit(*tracker.flush())
        if writer.n_rows != n:  # every sample comes out exactly once
            raise RuntimeError(f"the tracker returned {writer.n_rows} rows for {n} samples")
    stats = tracker.stats()
    stats["sample_period_s"] = stream.dt
    stats["self_calibration"] = self_cal
    stats["accel_bias"] = accel_bias_stats(config, calibration, acc_bias)
    # a re-alignment at the start replaced the given calibration's tilts: no warning about them
    stats["still_period_warning"] = still_warning if own else realigned_away(still_warning,
                                                                             realigned)
    if constant_note is not None:
        stats["constant_axes_warning"] = constant_note
    if back is not None:
        stats["before_still_period"] = back
    if realigned is not None:
        stats["realign"] = realigned
    pose = initial_pose_deg if initial_pose_deg is not None else calibration.initial_pose_deg
    elapsed = time.perf_counter() - t_start
    sidecar = {
        "armtrack_version": __version__,
        "command": command,
        "input": stream.identity,
        "config_source": config.source,
        "config": config.to_dict(),
        "calibration": calibration.to_dict(),
        "calibration_source": calibration_source or ("own still period" if own else "given"),
        "initial_pose_deg": [float(v) for v in pose],
        "gaps": [g.__dict__ for g in stream.gaps],
        "stats": stats,
        "run_time_s": elapsed,
        "python": platform.python_version(),
        "argv": list(sys.argv if argv is None else argv),
    }
    try:
        write_json(side, sidecar)
    except BaseException:
        with contextlib.suppress(OSError):  # no angles without their sidecar
            out.unlink()
        raise
    return TrackFiles(out, side, n, stream.duration_s, elapsed, calibration, sidecar)


def still_start_of(source, config: Config, spec: float | str | None) -> int:
    """The sample index a still-period start names in ``source`` (a
    :class:`~armtrack.io.opal.RecordingStream`, read block by block and only for "auto", or
    a :class:`~armtrack.recording.Recording`): spec None (the first sample), seconds on the
    file's clock or "auto" (:func:`armtrack.tracker.still_start_index`)."""
    from .tracker import still_blocks, still_start_index

    if spec is None:
        return 0
    if isinstance(source, RecordingStream):
        n, t0 = source.n, float(source.time_s_block(0, 1)[0])
        blocks = source.blocks(DEFAULT_BLOCK) if spec == "auto" else None
    else:
        n, t0 = len(source), float(source.time_s[0])
        blocks = [source] if spec == "auto" else None
    return still_start_index(spec, t0, n, source.dt, config,
                             None if blocks is None else still_blocks(blocks), str(source.source))


def dead_magnetometer_note(cfg: Config, has_mag: Sequence[bool], calibration) -> str | None:
    """A warning (one line, no file name) when ``[filter] use_magnetometer`` is on and an arm
    sensor's file has a magnetometer that gave no field over the still period (the
    calibration has no mean field for it: readings all zero, or missing), else None.
    has_mag: (upper arm, forearm) whether the file holds a magnetometer for it."""
    dead = [what for what, name, there in (("upper arm", "upper_arm", has_mag[0]),
                                           ("forearm", "forearm", has_mag[1]))
            if there and calibration.sensor(name).mag_mean is None]
    if not (cfg.filter.use_magnetometer and dead):
        return None
    return (f"magnetometers not used: the {' and the '.join(dead)} magnetometer gives no field "
            "over the still period (readings all zero, or missing); the heading rests on the "
            "gyroscopes alone ([filter] use_magnetometer = false says so and silences this)")


def with_still_hint(exc: Exception, source, cfg: Config, option: str) -> Exception:
    """``exc`` if it is not a moving still period; else the same error with where the
    recording's first still period is (or that it has none), and the ``option`` that uses it.

    source: the :class:`~armtrack.io.opal.RecordingStream` or
    :class:`~armtrack.recording.Recording` the error came from (read again, block by block,
    only here, on the way out)."""
    if not isinstance(exc, CalibrationError) or "still period (" not in exc.message:
        return exc
    try:
        i0 = still_start_of(source, cfg, "auto")
    except CalibrationError:
        return CalibrationError(exc.message + "; the recording holds no still period of "
                                f"{cfg.calibration.duration_s:g} s anywhere", exc.path)
    t0 = float(source.time_s_block(0, 1)[0]) if isinstance(source, RecordingStream) \
        else float(source.time_s[0])
    return CalibrationError(exc.message + f"; the first still period starts at "
                            f"{t0 + i0 * source.dt:.2f} s ({option} uses it)", exc.path)
