"""``armtrack batch``: track every recording of a study, safely, night after night.

The pieces (the command itself is :mod:`armtrack.cli.cmd_batch`; ``docs/batch.md`` is the
user's guide):

* :func:`discover` finds every ``*.h5`` below the input folder; :func:`plan_jobs` makes one
  :class:`Job` per recording: its configuration (the ``-c`` file, then a ``NAME.toml``
  beside the recording, merged key by key), its optical reference (``NAME.optical.csv``,
  see :func:`find_optical`) and its outputs, mirrored under the output folder:
  ``<rel dir>/NAME.angles.csv``, ``NAME.angles.json`` (sidecar), ``NAME.report/`` (compare
  report, where an optical CSV exists) and ``NAME.manifest.json``.
* :func:`run_job` processes one recording and never raises: it returns a summary row. The
  manifest, written last, records what the outputs were made from (input SHA-256, the
  effective configuration's hash, the optical CSV's hash, armtrack's version, options); a
  recording whose manifest matches is skipped. Every output is written to a hidden
  temporary file and renamed, and the manifest is removed before a recording is redone, so
  a run killed at any moment leaves complete files only and the next run redoes exactly
  what is not complete.
* :func:`run_local` runs jobs in worker processes (``spawn``: numba and fork do not mix;
  workers die with the batch), isolating a recording that kills its worker;
  :func:`run_dask` runs the same :func:`run_job` on a Dask distributed cluster.
* :class:`BatchLock` keeps two runs off one output folder (``flock`` on
  ``.armtrack-batch.lock``, which holds PID, host and start time; a killed run's lock is
  free and is taken over); :func:`clean_stale_temporaries` removes a killed run's
  temporary files; :func:`write_summary` writes ``batch-summary.json`` and ``.csv``.

Only the standard library is imported at module level, so worker processes start cheaply.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import errno
import hashlib
import io
import json
import math
import os
import re
import shutil
import socket
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np

from . import __version__
from .errors import ArmtrackError, CalibrationError, InputError, UsageError

MANIFEST_FORMAT = "armtrack-batch-manifest"
SUMMARY_FORMAT = "armtrack-batch-summary"
LOCK_NAME = ".armtrack-batch.lock"
SUMMARY_JSON = "batch-summary.json"
SUMMARY_CSV = "batch-summary.csv"
ANGLES_SUFFIX = ".angles.csv"
SIDECAR_SUFFIX = ".angles.json"
REPORT_SUFFIX = ".report"
MANIFEST_SUFFIX = ".manifest.json"
OPTICAL_SUFFIX = ".optical.csv"
OPTICAL_VALID_SUFFIX = ".optical_extra.csv"  # with a 0/1 ``ref_ok`` column: rows to score
OPTICAL_VALID_COLUMN = "ref_ok"
STATUSES = ("ok", "skipped", "failed")
# the temporary files of armtrack.io.atomic: ".<name>.<8 random chars>.tmp[.<suffix>]"
_TMP_NAME = re.compile(r"^\..+\.[A-Za-z0-9_]{8}\.tmp(\.[A-Za-z0-9]+)?$")
_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS",
                "NUMBA_NUM_THREADS")
_ANGLES = ("shoulder_flexion_deg", "shoulder_abduction_deg", "shoulder_rotation_deg",
           "elbow_flexion_deg", "forearm_pronation_deg")  # = config.ANGLE_COLUMNS (no numpy)
_ELEVATION = "humeral_elevation_deg"  # = compare.ELEVATION, summarised after the five


def default_jobs() -> int:
    """The number of cores this process may use (its CPU affinity), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


# --------------------------------------------------------------------------- planning


@dataclass(frozen=True)
class Job:
    """One recording to process (picklable: it travels to worker processes and Dask workers).

    key: the recording's path relative to INPUT_DIR, with "/" ("s01/walk.h5");
    recording: its absolute path; out_stem: OUTPUT_DIR/<relative dir>/<NAME> (outputs are
    ``out_stem + ".angles.csv"`` etc.); config_files: TOML files merged in order over the
    defaults; optical / optical_valid: the optical CSV and its ref_ok file, or None;
    size_bytes: of the recording (the largest go first); calibration: a calibration JSON
    (e.g. a session's N-pose and functional trials) used instead of each recording's own
    still period; pose_from_optical: take each recording's start pose from its optical CSV
    (the mean over the still period, or over the first 0.25 s with a calibration);
    find_still: each recording's still period is the first one anywhere in it
    (``track --still-start-s auto``), not necessarily at its start; realign: with a
    calibration, each recording's mounting tilts re-aligned on its first 0.25 s at rest, in
    the optical pose there (``track --realign-at-start``); smooth: ``track --smooth``;
    align, skip_s: the report's ``compare --align`` and ``--skip-s`` (default: the still
    period's length, 0 s with a calibration).
    """

    key: str
    recording: str
    out_stem: str
    config_files: tuple[str, ...] = ()
    optical: str | None = None
    optical_valid: str | None = None
    force: bool = False
    figures: bool = True
    size_bytes: int = 0
    argv: tuple[str, ...] = ()
    calibration: str | None = None  # a session calibration JSON for every recording
    pose_from_optical: bool = False  # start pose: the optical CSV's first samples
    find_still: bool = False  # the still period: the first one anywhere (--still-start-s auto)
    realign: bool = False  # with a calibration: re-align the tilts at the start (track's)
    smooth: bool = False  # the Rauch-Tung-Striebel smoother behind the filter (track --smooth)
    align: bool = False  # the report: estimate the clock offset (compare --align)
    skip_s: float | None = None  # the report: s not scored (None: the still period, or 0
    # with a calibration: such recordings have no still period of their own)
    refused: str | None = None  # found wrong when planning: the job fails with this message

    @property
    def report_skip_s(self) -> float | None:
        """compare's --skip-s for this job (None: the config's still-period length)."""
        if self.skip_s is not None:
            return self.skip_s
        return 0.0 if self.calibration else None

    @property
    def angles_csv(self) -> Path:
        return Path(self.out_stem + ANGLES_SUFFIX)

    @property
    def sidecar(self) -> Path:
        return Path(self.out_stem + SIDECAR_SUFFIX)

    @property
    def report_dir(self) -> Path:
        return Path(self.out_stem + REPORT_SUFFIX)

    @property
    def manifest(self) -> Path:
        return Path(self.out_stem + MANIFEST_SUFFIX)

    def outputs(self) -> list[Path]:
        """The files a complete result consists of (the manifest aside)."""
        out = [self.angles_csv, self.sidecar]
        if self.optical is not None:
            out += [self.report_dir / "report.md", self.report_dir / "report.json"]
            if self.figures:
                out.append(self.report_dir / "overview.png")
        return out


class _Staging:
    """A job's new outputs, written under temporary names beside the final ones and moved
    into place together only when the whole job succeeded (:meth:`commit`); on failure
    (:meth:`discard`) they are removed and the previous outputs stay as they were.

    The names have :mod:`armtrack.io.atomic`'s temporary form
    (``.<NAME>.<8 chars>.tmp.csv`` / ``.json`` / ``.report``), so what a killed worker left
    is removed by :func:`clean_stale_temporaries` at the next run.
    """

    def __init__(self, job: Job):
        import secrets
        import string

        self.job = job
        final = Path(job.out_stem)
        tag = "".join(secrets.choice(string.ascii_lowercase + string.digits) for _ in range(8))
        base = final.parent / f".{final.name}.{tag}.tmp"
        self.angles_csv = Path(str(base) + ".csv")
        self.sidecar = Path(str(base) + ".json")  # pipeline.sidecar_path_for(angles_csv)
        self.report_dir = Path(str(base) + ".report")

    def commit(self) -> None:
        """Move the new outputs into place: the report first, the angles last (the manifest,
        written after this, marks the result complete). A report left from an earlier run
        with an optical CSV that is gone now is removed."""
        job = self.job
        if self.report_dir.is_dir():
            _replace_dir(self.report_dir, job.report_dir)
        elif (job.report_dir / "report.json").is_file():
            shutil.rmtree(job.report_dir, ignore_errors=True)
        os.replace(self.sidecar, job.sidecar)
        os.replace(self.angles_csv, job.angles_csv)

    def discard(self) -> None:
        for f in (self.angles_csv, self.sidecar):
            with contextlib.suppress(FileNotFoundError):
                f.unlink()
        shutil.rmtree(self.report_dir, ignore_errors=True)
        # the folders made for this job's outputs, now empty (a failed recording in a sub
        # folder of its own): rmdir refuses a folder that is not empty, and OUTPUT_DIR
        # itself holds the lock
        folder = Path(self.job.out_stem).parent
        while True:
            try:
                folder.rmdir()
            except OSError:
                break
            folder = folder.parent


def _replace_dir(new: Path, final: Path) -> None:
    """Put folder ``new`` at ``final``, replacing a folder there (renamed aside first, so a
    crash leaves the old or the new one, plus at most a hidden temporary to clean)."""
    if final.is_dir():
        aside = final.with_name(f".{final.name}.{os.getpid() % 10**8:08d}.tmp")
        shutil.rmtree(aside, ignore_errors=True)
        os.replace(final, aside)
        os.replace(new, final)
        shutil.rmtree(aside, ignore_errors=True)
    else:
        os.replace(new, final)


def discover(input_dir: str | os.PathLike, exclude: str | os.PathLike | None = None
             ) -> list[Path]:
    """Every ``*.h5`` file below ``input_dir``, sorted by relative path.

    Hidden files and folders (names starting with ".", such as temporary files) are skipped,
    and so is the folder ``exclude`` (the output folder, when it lies inside the input).
    Symbolic links are followed, to files and to folders (a study whose subject folders are
    links to where the data live), but a link to a folder that is searched anyway (an alias
    such as ``latest -> s02``, a link loop) adds nothing: the real folders below
    ``input_dir`` keep their own paths, and a folder reached only through links is searched
    once, under the first link met.
    """
    root = Path(input_dir)
    skip = Path(exclude).resolve() if exclude is not None else None

    def wanted(here: Path, d: str) -> bool:
        return not d.startswith(".") and (skip is None or (here / d).resolve() != skip)

    # the real tree first: its folders are searched under their own paths
    seen = {root.resolve()}
    for folder, dirs, _ in os.walk(root):
        dirs[:] = [d for d in dirs if wanted(Path(folder), d)]
        seen.update((Path(folder) / d).resolve() for d in dirs
                    if not (Path(folder) / d).is_symlink())
    found = []
    via_link: set[Path] = set()  # the folders (as walked) reached through a link
    for folder, dirs, files in os.walk(root, followlinks=True):
        here = Path(folder)
        keep = []
        for d in sorted(dirs):
            if not wanted(here, d):
                continue
            if (here / d).is_symlink() or here in via_link:
                real = (here / d).resolve()
                if real in seen:  # an alias of a folder searched anyway, or a loop
                    continue
                seen.add(real)
                via_link.add(here / d)
            keep.append(d)
        dirs[:] = keep
        found += [here / f for f in files if f.endswith(".h5") and not f.startswith(".")]
    return sorted(found, key=lambda p: p.relative_to(root).as_posix())


def find_optical(recording: Path, relative: Path, optical_dir: Path | None
                 ) -> tuple[Path | None, Path | None]:
    """The optical CSV of a recording and its ref_ok file, or (None, None).

    Candidates, first existing wins (NAME = the recording's name without ``.h5``):
    with ``optical_dir``: ``<optical_dir>/<relative dir>/NAME.optical.csv``, then
    ``.../NAME.csv``, then the same two directly in ``optical_dir``; always last:
    ``NAME.optical.csv`` beside the recording. The ref_ok file is ``NAME.optical_extra.csv``
    beside the optical CSV, used when its header has a ``ref_ok`` column.
    """
    name = recording.name[: -len(".h5")]
    cands = []
    if optical_dir is not None:
        sub = optical_dir / relative.parent
        cands += [sub / f"{name}{OPTICAL_SUFFIX}", sub / f"{name}.csv",
                  optical_dir / f"{name}{OPTICAL_SUFFIX}", optical_dir / f"{name}.csv"]
    cands.append(recording.with_name(f"{name}{OPTICAL_SUFFIX}"))
    optical = next((c for c in cands if c.is_file()), None)
    if optical is None:
        return None, None
    valid = optical.with_name(f"{name}{OPTICAL_VALID_SUFFIX}")
    if valid.is_file() and valid != optical and _csv_has_column(valid, OPTICAL_VALID_COLUMN):
        return optical, valid
    return optical, None


def _csv_has_column(path: Path, column: str) -> bool:
    try:
        with open(path, encoding="utf-8-sig", newline="") as fh:
            header = next(csv.reader(fh), [])
    except (OSError, UnicodeDecodeError, csv.Error):
        return False
    return column in [h.strip() for h in header]


def plan_jobs(input_dir: str | os.PathLike, output_dir: str | os.PathLike, *,
              config: str | os.PathLike | None = None,
              optical_dir: str | os.PathLike | None = None, force: bool = False,
              figures: bool = True, argv: Sequence[str] = (),
              calibration: str | os.PathLike | None = None,
              pose_from_optical: bool = False, find_still: bool = False,
              realign: bool = False, smooth: bool = False, align: bool = False,
              skip_s: float | None = None) -> list[Job]:
    """One :class:`Job` per recording below ``input_dir`` (see :func:`discover`).

    config: the study's TOML; a ``NAME.toml`` beside a recording is merged over it for that
    recording (keys it gives win). Outputs go to ``output_dir``/<relative dir>/NAME.*.
    """
    root = Path(input_dir).absolute()
    out_root = Path(output_dir).absolute()
    opt = Path(optical_dir).absolute() if optical_dir is not None else None
    exclude = out_root if out_root.resolve() != root.resolve() else None
    jobs = []
    for rec in discover(root, exclude):
        rel = rec.relative_to(root)
        name = rec.name[: -len(".h5")]
        layers = [str(Path(config).absolute())] if config is not None else []
        own = rec.with_name(f"{name}.toml")
        if own.is_file() and not (layers and Path(layers[0]).resolve() == own.resolve()):
            layers.append(str(own))  # (a -c that is this NAME.toml itself is read once)
        optical, valid = find_optical(rec, rel, opt)
        try:
            size = rec.stat().st_size
        except OSError:
            size = 0
        jobs.append(Job(key=rel.as_posix(), recording=str(rec),
                        out_stem=str(out_root / rel.parent / name), config_files=tuple(layers),
                        optical=str(optical) if optical else None,
                        optical_valid=str(valid) if valid else None, force=force,
                        figures=figures, size_bytes=size, argv=tuple(argv),
                        calibration=(str(Path(calibration).absolute()) if calibration
                                     else None),
                        pose_from_optical=pose_from_optical, find_still=find_still,
                        realign=realign, smooth=smooth, align=align, skip_s=skip_s))
    return _refuse_shared_optical(jobs)


def _refuse_shared_optical(jobs: list[Job]) -> list[Job]:
    """Recordings of one NAME in several sub folders all find the same NAME.optical.csv
    directly in --optical-dir (the flat fallback of :func:`find_optical`): each would be
    scored against one subject's reference, with nothing to show for it. Those jobs fail,
    naming the file and the recordings."""
    users: dict[str, list[Job]] = {}
    for j in jobs:
        if j.optical is not None:
            users.setdefault(j.optical, []).append(j)
    out = []
    for j in jobs:
        shared = users.get(j.optical, []) if j.optical is not None else []
        if len(shared) > 1:
            names = ", ".join(x.key for x in shared[:4]) + (" ..." if len(shared) > 4 else "")
            j = dataclasses.replace(j, refused=(
                f"{j.optical}: the optical reference of {len(shared)} recordings ({names}), "
                "found by name directly in --optical-dir: give each its own in "
                "--optical-dir's sub folders (DIR/<sub folder>/NAME.optical.csv), or remove "
                "it and put each one's NAME.optical.csv beside its recording"))
        out.append(j)
    return out


# --------------------------------------------------------------------------- one recording


def _sha256(path: str | os.PathLike) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def config_hash(config_dict: dict[str, Any]) -> str:
    """SHA-256 of the effective configuration (every key, canonical JSON)."""
    text = json.dumps(config_dict, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _fingerprint(job: Job, input_sha256: str, config_sha256: str) -> dict[str, Any]:
    """What the outputs depend on; a manifest with the same values means 'up to date'."""
    from .errors import InputError

    def sha(path: str | None) -> str | None:
        if path is None:
            return None
        try:
            return _sha256(path)
        except OSError as exc:
            raise InputError(f"cannot read the file ({exc.strerror or exc})", path) from None

    from .io.csvfiles import TRACK_OUTPUT_FORMAT

    # the output format too: an output of an armtrack whose CSV had other columns is redone
    return {"armtrack_version": __version__, "output_format": TRACK_OUTPUT_FORMAT,
            "input_sha256": input_sha256,
            "config_sha256": config_sha256, "optical_sha256": sha(job.optical),
            "optical_valid_sha256": sha(job.optical_valid),
            "calibration_sha256": sha(job.calibration),
            "options": {"figures": job.figures if job.optical else None,
                        "pose_from_optical": job.pose_from_optical,
                        **({"find_still": True} if job.find_still else {}),
                        **({"realign": True} if job.realign else {}),
                        **({"smooth": True} if job.smooth else {}),
                        **({"align": True} if job.align and job.optical else {}),
                        **({"skip_s": job.report_skip_s}
                           if job.report_skip_s is not None and job.optical else {})}}


def read_manifest(path: str | os.PathLike) -> dict[str, Any] | None:
    """The manifest JSON, or None if it is missing, unreadable or not a manifest."""
    try:
        with open(path, encoding="utf-8") as fh:
            m = json.load(fh)
    except (OSError, UnicodeDecodeError, ValueError):
        return None
    return m if isinstance(m, dict) and m.get("format") == MANIFEST_FORMAT else None


def is_up_to_date(job: Job, manifest: dict[str, Any] | None, fingerprint: dict[str, Any]
                  ) -> bool:
    """True when ``manifest`` matches ``fingerprint`` and every output it lists exists
    (:meth:`Job.outputs` for a manifest without the list: the report is left out of it
    where the optical file could not be compared)."""
    if manifest is None:
        return False
    if any(manifest.get(k) != v for k, v in fingerprint.items()):
        return False
    listed = manifest.get("outputs")
    if isinstance(listed, list) and listed and all(isinstance(x, str) for x in listed):
        return all((job.manifest.parent / x).is_file() for x in listed)
    return all(p.is_file() for p in job.outputs())


def _row(job: Job, **values: Any) -> dict[str, Any]:
    row = {"recording": job.key, "status": "failed", "error": "", "duration_s": None,
           "n_samples": None, "run_time_s": None, "magnetometers": None, "accel_bias": None,
           "rmse_deg": None, "optical": job.optical, "angles_csv": str(job.angles_csv),
           "report": None}
    row.update(values)
    return row


def run_job(job: Job) -> dict[str, Any]:
    """Process one recording; never raises (a bad recording must not stop the batch).

    Returns its summary row: recording, status ("ok", "skipped" = up to date, "failed"),
    error (one line), duration_s (of the recording), n_samples, run_time_s (s spent in this
    run), magnetometers (:func:`magnetometer_status`), accel_bias
    (:func:`accel_bias_status`), rmse_deg ({angle: deg} where compared: the five, then the
    humeral elevation compare derives), angles_csv, report.
    """
    t0 = time.perf_counter()
    try:
        row = _process(job)
    except ArmtrackError as exc:
        row = _row(job, error=" ".join(str(exc).split()), angles_csv=None)
    except Exception as exc:  # a bug: report it in the row, go on with the others
        problem = _output_problem(job, exc) if isinstance(exc, OSError) else None
        if problem is not None:  # a full or read-only output disk is not a bug
            row = _row(job, error=problem, angles_csv=None)
        else:
            row = _row(job, angles_csv=None, error=f"internal error ({type(exc).__name__}: "
                                  f"{' '.join(str(exc).split())[:300]}); please report it",
                       traceback=traceback.format_exc())
    row["run_time_s"] = time.perf_counter() - t0
    return row


def _output_problem(job: Job, exc: OSError) -> str | None:
    """The row's one-line error when ``exc`` is the output folder's (a full disk, a
    read-only or forbidden folder), or None (then it is not the user's: an internal error)."""
    folder = Path(job.out_stem).parent
    name = exc.filename
    inside = name is not None and (Path(name) == folder or folder in Path(name).parents)
    if not (exc.errno in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS)
            or (inside and exc.errno in (errno.EACCES, errno.EPERM))):
        return None
    return (f"{folder}: cannot write the outputs there ({exc.strerror or exc}); free space on "
            "its disk or make it writable, and run again")


def _process(job: Job) -> dict[str, Any]:
    from .io.configfile import load_config_layers
    from .io.opal import file_identity

    if job.refused is not None:
        raise InputError(job.refused)

    cfg = load_config_layers(job.config_files)
    identity = file_identity(job.recording)
    fingerprint = _fingerprint(job, identity["sha256"], config_hash(cfg.to_dict()))
    manifest = read_manifest(job.manifest)
    if not job.force and is_up_to_date(job, manifest, fingerprint):
        assert manifest is not None
        # where the report is now (the output folder may have been moved since)
        report = str(job.report_dir / "report.json") if manifest.get("report") else None
        return _row(job, status="skipped", duration_s=manifest.get("duration_s"),
                    n_samples=manifest.get("n_samples"),
                    magnetometers=manifest.get("magnetometers"),
                    accel_bias=manifest.get("accel_bias"),
                    rmse_deg=_with_elevation(manifest.get("rmse_deg"), report),
                    report=report, **({"warnings": manifest["warnings"]}
                                      if manifest.get("warnings") else {}))
    # from here on the old outputs no longer describe a finished result
    with contextlib.suppress(FileNotFoundError):
        job.manifest.unlink()
    t_start = time.perf_counter()
    cal = None
    if job.calibration is not None:
        from .io.calibfile import read_calibration

        cal = read_calibration(job.calibration)
    stage = _Staging(job)
    try:
        row = _track_and_compare(job, cfg, cal, identity, fingerprint, stage, t_start)
    except BaseException:
        stage.discard()
        raise
    return row


def _track_and_compare(job: Job, cfg, cal, identity: dict[str, Any],
                       fingerprint: dict[str, Any], stage: _Staging, t_start: float
                       ) -> dict[str, Any]:
    """The work of :func:`_process` once the job is known not to be up to date: track into
    ``stage``, compare, move the outputs into place, write the manifest."""
    from .io.atomic import write_json
    from .io.opal import open_recording
    from .io.optical_pose import FIRST_POSE_S, optical_pose_at, pose_from_optical
    from .pipeline import still_start_of, track_to_files, with_still_hint

    with open_recording(job.recording, cfg.sensors.upper_arm.label, cfg.sensors.forearm.label,
                        identity=identity, thorax_label=cfg.trunk_label) as stream:
        pose = None
        notes: list[str] = []  # what the run had to fall back on (the row's "warnings")
        i0 = 0
        if job.find_still:
            i0 = still_start_of(stream, cfg, "auto")
        if job.pose_from_optical and job.optical is not None:
            pose = pose_from_optical(Path(job.optical), float(stream.time_s_block(i0, i0 + 1)[0]),
                                     cfg.calibration.duration_s if cal is None
                                     else FIRST_POSE_S,
                                     np.asarray(cfg.calibration.initial_pose_deg), notes)
        from .config import pose_rom_notes

        # the optical start pose, else the config's
        rom = pose_rom_notes(cfg, pose, f"{job.optical}: the start pose", cal is not None)
        realign = job.realign and pose is not None
        if job.realign and not realign:
            notes.append("no optical start pose (no optical CSV), so the mountings were not "
                         "re-aligned at the start")
        try:
            res = track_to_files(stream, cfg, stage.angles_csv, command="batch",
                                 started=t_start, argv=job.argv, calibration=cal,
                                 calibration_source=job.calibration, initial_pose_deg=pose,
                                 still_start=i0, realign=realign, smooth=job.smooth,
                                 realign_pose_at=optical_pose_at(
                                     Path(job.optical), cfg.calibration.initial_pose_deg)
                                 if realign else None)
        except CalibrationError as exc:
            if job.find_still or cal is not None:
                raise
            raise with_still_hint(exc, stream, cfg, "--find-still-period") from exc
    warnings = [f"{job.optical}: {n}" if job.optical else n for n in notes] + rom
    constant = res.sidecar["stats"].get("constant_axes_warning")
    if constant:  # a still recording with a constant axis (a moving one fails)
        warnings.append(f"{job.recording}: {constant}")
    tilt = res.sidecar["stats"].get("still_period_warning")
    if tilt:  # calibrated on its own still period, the arm far from the assumed pose
        warnings.append(f"{job.recording}: {tilt}")
    mags = magnetometer_status(res.sidecar["stats"])
    acc_bias = accel_bias_status(res.sidecar["stats"])
    rmse = report = None
    outputs = job.outputs()
    if job.optical is not None:
        try:
            rmse = _compare(job, cfg, stage)
            report = str(job.report_dir / "report.json")
        except InputError as exc:
            # the optical reference is unusable (markers lost throughout, another clock,
            # too short): the angles, the primary data, are kept; no report, and a warning
            # that says why and that the report is made once the optical file is fixed
            # (its hash is in the fingerprint: a changed file redoes the recording)
            shutil.rmtree(stage.report_dir, ignore_errors=True)
            why = " ".join(str(exc).split())
            if job.optical not in why:
                why = f"{job.optical}: {why}"
            warnings.append(f"not compared (the angles are written): {why}; fix the optical "
                            "file and run again for the report")
            outputs = [p for p in outputs if job.report_dir not in p.parents]
    stage.commit()
    manifest = {"format": MANIFEST_FORMAT, "format_version": 1, **fingerprint,
                "recording": job.key, "input": identity, "config_sources": list(job.config_files),
                "optical": job.optical, "optical_valid": job.optical_valid,
                "outputs": [os.path.relpath(p, job.manifest.parent) for p in outputs],
                "duration_s": res.duration_s, "n_samples": res.n_samples,
                "magnetometers": mags, "accel_bias": acc_bias, "rmse_deg": rmse,
                "report": report, "warnings": warnings,
                "run_time_s": time.perf_counter() - t_start,
                "finished": datetime.now().astimezone().isoformat(timespec="seconds")}
    write_json(job.manifest, manifest)  # last: its presence marks a complete result
    return _row(job, status="ok", duration_s=res.duration_s, n_samples=res.n_samples,
                magnetometers=mags, accel_bias=acc_bias, rmse_deg=rmse, report=report,
                **({"warnings": warnings} if warnings else {}))


def magnetometer_status(stats: dict[str, Any]) -> str:
    """What the tracking did with the magnetometers, from a sidecar's stats: "used",
    "disturbed field" (left out: the field survey found it not the same where the arm
    went) or "not used" (none in the file, or ``use_magnetometer = false``)."""
    if stats.get("magnetometer_used"):
        return "used"
    return "disturbed field" if stats.get("magnetometer_field_inhomogeneous") else "not used"


def accel_bias_status(stats: dict[str, Any]) -> str:
    """Which accelerometers' biases the tracking estimated and used (:mod:`armtrack.accbias`),
    from a sidecar's stats: "upper arm, forearm", "upper arm", "forearm", "none" (fitted,
    not determined: rests in too few orientations), "off" (``[calibration] accel_bias``) or
    "given" (the calibration held them)."""
    ab = stats.get("accel_bias") or {}
    if not ab.get("estimated"):
        return "off" if ab.get("mode") == "off" or not ab else "given"
    used = [what for name, what in (("upper_arm", "upper arm"), ("forearm", "forearm"))
            if ab.get(name, {}).get("applied")]
    return ", ".join(used) if used else "none"


def _with_elevation(rmse: dict[str, Any] | None, report: str | None) -> dict[str, Any] | None:
    """A skipped recording's RMSEs; where its manifest has the five only (written before
    the batch summary had the humeral elevation), the elevation its report.json derived,
    if that report has it."""
    if not rmse or _ELEVATION in rmse or not report:
        return rmse
    try:
        with open(report, encoding="utf-8") as f:
            m = json.load(f)["derived"][_ELEVATION]["rmse"]
    except (OSError, ValueError, KeyError, TypeError):
        return rmse  # no elevation in it (an older report) or unreadable: the five only
    return {**rmse, _ELEVATION: float(m) if isinstance(m, (int, float)) else None}


def _compare(job: Job, cfg, stage: _Staging) -> dict[str, float | None]:
    """The compare report of the staged angles with the optical CSV, written to the staged
    report folder (sources named as they will be: the final angles CSV); {angle: RMSE deg
    or None}: the five, then the humeral elevation."""
    from .compare import compare
    from .io.csvfiles import read_angles_csv, read_flag_csv, read_optical_csv
    from .reporting.report import write_report

    assert job.optical is not None
    inertial = read_angles_csv(stage.angles_csv)
    optical = read_optical_csv(job.optical)
    valid = None
    if job.optical_valid is not None:
        valid = read_flag_csv(job.optical_valid, OPTICAL_VALID_COLUMN,
                              optical["time_s"].to_numpy())
    skip = job.report_skip_s
    result = compare(inertial, optical,
                     skip_s=cfg.calibration.duration_s if skip is None else skip,
                     align=job.align, optical_valid=valid,
                     sources={"angles": str(job.angles_csv), "optical": job.optical})
    write_report(result, stage.report_dir, figures=job.figures)
    return {c: (None if not math.isfinite(m.rmse) else float(m.rmse))
            for c, m in {**result.angles, **result.derived}.items()}


# --------------------------------------------------------------------------- running


ResultFn = Callable[[dict[str, Any]], None]


def _die_with_parent(parent_pid: int) -> None:
    """Worker initializer: single-threaded maths, and exit when the batch process dies.

    Linux delivers SIGKILL to the worker when its parent dies (prctl PR_SET_PDEATHSIG); a
    watcher thread does the same anywhere, so a killed batch leaves no worker writing on.
    """
    for var in _THREAD_VARS:
        os.environ.setdefault(var, "1")
    with contextlib.suppress(Exception):
        import ctypes
        import signal

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGKILL))  # 1 = PR_SET_PDEATHSIG
    if os.getppid() != parent_pid:  # the parent died before the prctl
        os._exit(1)

    def watch() -> None:
        while True:
            time.sleep(1.0)
            if os.getppid() != parent_pid:
                os._exit(1)

    threading.Thread(target=watch, name="armtrack-parent-watch", daemon=True).start()


def _child_main(conn, job: Job, parent_pid: int) -> None:  # pragma: no cover - in a child
    _die_with_parent(parent_pid)
    conn.send(run_job(job))
    conn.close()


@contextlib.contextmanager
def _single_threaded_children() -> Iterator[None]:
    """Spawned workers inherit the environment: one BLAS/numba thread each (restored after)."""
    saved = {v: os.environ.get(v) for v in _THREAD_VARS}
    for v in _THREAD_VARS:
        os.environ.setdefault(v, "1")
    try:
        yield
    finally:
        for v, old in saved.items():
            if old is None:
                os.environ.pop(v, None)
            else:
                os.environ[v] = old


def _describe_exit(code: int | None) -> str:
    if code is None:
        return "did not exit"
    if code < 0:
        import signal

        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = f"signal {-code}"
        hint = " (out of memory?)" if -code == signal.SIGKILL else ""
        return f"was killed by {name}{hint}"
    return f"exited with code {code}"


def _run_isolated(job: Job, ctx) -> dict[str, Any]:
    """Run one job in its own process; a crash of that process becomes a failed row."""
    t0 = time.perf_counter()
    recv, send = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_child_main, args=(send, job, os.getpid()), daemon=True)
    proc.start()
    send.close()
    row = None
    try:
        row = recv.recv()
    except EOFError:
        pass
    finally:
        proc.join()
        recv.close()
    if row is None:
        row = _row(job, angles_csv=None,
                   error=f"the worker process {_describe_exit(proc.exitcode)} while "
                              "processing this recording", run_time_s=time.perf_counter() - t0)
    return row


def run_local(jobs: Sequence[Job], n_jobs: int, on_result: ResultFn) -> list[dict[str, Any]]:
    """Run ``jobs`` in ``n_jobs`` worker processes; call ``on_result(row)`` as each ends.

    The largest recordings go first (better balance). If a worker process dies (a crash,
    the out-of-memory killer), the recordings not finished yet are run again one at a time,
    each in its own process, so only the one that kills its process fails.
    """
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    ctx = multiprocessing.get_context("spawn")
    order = sorted(jobs, key=lambda j: (-j.size_bytes, j.key))
    rows: list[dict[str, Any]] = []
    unfinished: list[Job] = []
    if not order:
        return rows
    with _single_threaded_children():
        pool = ProcessPoolExecutor(max_workers=max(1, min(n_jobs, len(order))), mp_context=ctx,
                                   initializer=_die_with_parent, initargs=(os.getpid(),))
        try:
            futures = {pool.submit(run_job, j): j for j in order}
            for fut in as_completed(futures):
                try:
                    row = fut.result()
                except BrokenProcessPool:
                    unfinished.append(futures[fut])
                    continue
                rows.append(row)
                on_result(row)
        except BaseException:
            _stop_pool(pool)
            raise
        pool.shutdown(wait=True)
        for job in sorted(unfinished, key=lambda j: j.key):
            row = _run_isolated(job, ctx)
            rows.append(row)
            on_result(row)
    return rows


def _stop_pool(pool) -> None:
    """Cancel what has not started and stop the workers now (interrupt)."""
    procs = list(getattr(pool, "_processes", {}).values())  # no public API for this
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        with contextlib.suppress(Exception):
            p.terminate()


def run_dask(jobs: Sequence[Job], scheduler: str, on_result: ResultFn
             ) -> list[dict[str, Any]]:
    """Run ``jobs`` on the Dask distributed cluster at ``scheduler`` (same rows as locally).

    The workers must have armtrack installed and see the input and output folders at the
    same paths. A task lost with its worker (Dask's KilledWorker) becomes a failed row.
    """
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise UsageError("--scheduler needs Dask distributed, an optional extra: "
                         "pip install 'armtrack[dask]'") from None
    try:
        client = Client(scheduler)  # timeout: Dask's distributed.comm.timeouts.connect
    except (OSError, TimeoutError, ValueError) as exc:
        raise UsageError(f"cannot connect to the Dask scheduler at {scheduler!r} "
                         f"({' '.join(str(exc).split())[:200]}); check --scheduler") from None
    rows: list[dict[str, Any]] = []
    order = sorted(jobs, key=lambda j: (-j.size_bytes, j.key))
    token = f"{os.getpid()}-{time.time_ns()}"
    try:
        futures = {client.submit(run_job, j, key=f"armtrack-batch-{token}-{i}", pure=False): j
                   for i, j in enumerate(order)}
        for fut in as_completed(list(futures)):
            job = futures[fut]
            try:
                row = fut.result()
            except Exception as exc:  # KilledWorker, CancelledError, a worker-side crash
                why = " ".join(str(exc).split())[:200]
                row = _row(job, angles_csv=None,
                           error=f"the Dask task failed ({type(exc).__name__}: {why})")
            rows.append(row)
            on_result(row)
    finally:
        client.close()
    return rows


# --------------------------------------------------------------------------- lock


class BatchLocked(ArmtrackError):
    """Another batch run holds the output folder (exit code 1)."""

    exit_code = 1


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    except (OverflowError, ValueError):
        return False
    return True


def _held_by_a_live_run(path: Path) -> dict[str, Any] | None:
    """The record of the live batch holding the lock file ``path`` ({} if unreadable), or
    None when there is no such file or nobody holds it (a stale one is left alone: it is
    not this run's)."""
    import fcntl

    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:  # held
            data = os.read(fd, 65536)
            with contextlib.suppress(ValueError):
                info = json.loads(data.decode("utf-8"))
                return info if isinstance(info, dict) else {}
            return {}
        except OSError:  # no flock here: the PID decides, as in BatchLock.acquire (a lock of
            # another host counts as held: its process cannot be asked)
            with contextlib.suppress(OSError, ValueError):
                info = json.loads(os.read(fd, 65536).decode("utf-8"))
                if isinstance(info, dict) and (
                        info.get("host") != socket.gethostname()
                        or (int(info.get("pid", -1)) != os.getpid()
                            and _pid_alive(int(info.get("pid", -1))))):
                    return info
            return None
        fcntl.flock(fd, fcntl.LOCK_UN)
        return None
    finally:
        os.close(fd)


@dataclass
class BatchLock:
    """An exclusive lock on an output folder: ``<folder>/.armtrack-batch.lock``.

    The operating system's ``flock`` is the lock, so it is released the moment its holder
    dies, even by SIGKILL; the file's content (JSON: pid, host, started, argv) says who
    holds it. :meth:`acquire` raises :class:`BatchLocked` when a live run holds it and
    returns the previous holder's record when it takes over a stale lock (None if there was
    none). On a file system without ``flock`` the PID decides: the lock is stale when its
    host is this one and its process is dead.
    """

    folder: Path
    path: Path = field(init=False)
    _fd: int | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        self.folder = Path(self.folder)
        self.path = self.folder / LOCK_NAME

    def _read(self, fd: int) -> dict[str, Any] | None:
        try:
            os.lseek(fd, 0, os.SEEK_SET)
            data = os.read(fd, 65536)
            info = json.loads(data.decode("utf-8")) if data.strip() else None
        except (OSError, ValueError):
            return None
        return info if isinstance(info, dict) else None

    def _locked(self, info: dict[str, Any] | None) -> BatchLocked:
        if info:
            who = (f"pid {info.get('pid')} on {info.get('host')}, started "
                   f"{info.get('started')}")
            return BatchLocked(f"another armtrack batch is running on this output folder "
                               f"({who}); it holds {self.path}: run again when it has "
                               "finished", self.folder)
        return BatchLocked(f"another armtrack batch holds {self.path}: run again when it has "
                           "finished", self.folder)

    def acquire(self) -> dict[str, Any] | None:
        import fcntl

        for _ in range(20):
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                info = self._read(fd)
                os.close(fd)
                raise self._locked(info) from None
            except OSError:  # no flock here (some network file systems): the PID decides
                info = self._read(fd)
                if info and (info.get("host") != socket.gethostname()
                             or _pid_alive(int(info.get("pid", -1)))):
                    os.close(fd)
                    raise self._locked(info) from None
            try:  # the file may have been removed by its releasing holder meanwhile
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if not same:
                os.close(fd)
                continue
            previous = self._read(fd)
            mine = {"pid": os.getpid(), "host": socket.gethostname(),
                    "started": datetime.now().astimezone().isoformat(timespec="seconds"),
                    "argv": list(sys.argv)}
            os.ftruncate(fd, 0)
            os.lseek(fd, 0, os.SEEK_SET)
            os.write(fd, (json.dumps(mine) + "\n").encode("utf-8"))
            os.fsync(fd)
            self._fd = fd
            try:
                self._refuse_nested()
            except BaseException:
                self.release()
                raise
            return previous
        raise BatchLocked(f"could not take the lock {self.path} (it keeps changing): is another "
                          "batch starting? Run again", self.folder)

    def _refuse_nested(self) -> None:
        """:class:`BatchLocked` when a live batch holds a folder this one lies in or one
        inside it (a subject re-run by hand into ``OUTPUT_DIR/s01`` while the nightly run
        writes ``OUTPUT_DIR``): the two would remove each other's temporary files and write
        the same outputs."""
        there = [p / LOCK_NAME for p in self.folder.absolute().parents]
        for here, dirs, files in os.walk(self.folder):
            # (no run writes into a report folder or a temporary one)
            dirs[:] = [d for d in dirs if not _TMP_NAME.match(d) and not d.endswith(".report")]
            if LOCK_NAME in files and Path(here) != self.folder:
                there.append(Path(here) / LOCK_NAME)
        for path in there:
            info = _held_by_a_live_run(path)
            if info is not None:
                who = (f"pid {info.get('pid')} on {info.get('host')}, started "
                       f"{info.get('started')}") if info else "another run"
                inside = self.folder.absolute() in path.parent.absolute().parents
                where = (f"into {path.parent}, inside this output folder" if inside
                         else f"{path.parent}, which holds this output folder")
                raise BatchLocked(f"another armtrack batch ({who}) is writing {where} (its "
                                  f"lock {path}): run again when it has finished", self.folder)

    def release(self) -> None:
        """Remove the lock file and release the lock (idempotent)."""
        if self._fd is None:
            return
        with contextlib.suppress(OSError):
            os.unlink(self.path)
        with contextlib.suppress(OSError):
            os.close(self._fd)
        self._fd = None

    def __enter__(self) -> BatchLock:
        self.acquire()
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def clean_stale_temporaries(folder: str | os.PathLike) -> list[Path]:
    """Remove the temporary files a killed run left below ``folder``; returns them.

    Only names of :mod:`armtrack.io.atomic`'s form (``.<name>.<8 chars>.tmp[.<suffix>]``) are
    touched. Call it only while holding the :class:`BatchLock` (a live run's temporary files
    are in use).
    """
    removed = []
    for here, dirs, files in os.walk(folder):
        for d in [d for d in dirs if _TMP_NAME.match(d)]:  # a staged report folder
            shutil.rmtree(Path(here) / d, ignore_errors=True)
            removed.append(Path(here) / d)
            dirs.remove(d)
        for f in files:
            if _TMP_NAME.match(f):
                p = Path(here) / f
                with contextlib.suppress(FileNotFoundError):
                    p.unlink()
                    removed.append(p)
    return removed


# --------------------------------------------------------------------------- summary


SUMMARY_COLUMNS = ("recording", "status", "error", "duration_s", "n_samples", "run_time_s",
                   "magnetometers", "accel_bias", *(f"rmse_{a}" for a in (*_ANGLES, _ELEVATION)),
                   "optical", "angles_csv", "report", "warnings")


def counts(rows: Iterable[dict[str, Any]]) -> dict[str, int]:
    """{"ok": .., "skipped": .., "failed": .., "total": ..} (other statuses count as failed)."""
    c = {s: 0 for s in STATUSES}
    total = 0
    for r in rows:
        total += 1
        c[r["status"] if r["status"] in c else "failed"] += 1
    c["total"] = total
    return c


def _cell(v: Any, fmt: str = "{:.6g}") -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return fmt.format(v) if math.isfinite(v) else ""
    return str(v)


def write_summary(output_dir: str | os.PathLike, rows: Sequence[dict[str, Any]],
                  meta: dict[str, Any]) -> tuple[Path, Path]:
    """Write ``batch-summary.json`` (meta, counts and every row) and ``batch-summary.csv``
    (one row per recording: :data:`SUMMARY_COLUMNS`, RMSE in deg), atomically."""
    from .io.atomic import atomic_write, write_json

    out = Path(output_dir)
    ordered = sorted(rows, key=lambda r: r["recording"])
    doc = {"format": SUMMARY_FORMAT, "format_version": 1, "armtrack_version": __version__,
           **meta, "counts": counts(ordered),
           "recordings": list(ordered)}  # an internal error's row keeps its "traceback"
    write_json(out / SUMMARY_JSON, doc)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(SUMMARY_COLUMNS)
    for r in ordered:
        rmse = r.get("rmse_deg") or {}
        w.writerow([r["recording"], r["status"], r.get("error", ""),
                    _cell(r.get("duration_s"), "{:.3f}"), _cell(r.get("n_samples")),
                    _cell(r.get("run_time_s"), "{:.3f}"), _cell(r.get("magnetometers")),
                    _cell(r.get("accel_bias")),
                    *(_cell(rmse.get(a)) for a in (*_ANGLES, _ELEVATION)),
                    _cell(r.get("optical")), _cell(r.get("angles_csv")),
                    _cell(r.get("report")), " | ".join(r.get("warnings") or [])])
    with atomic_write(out / SUMMARY_CSV, "w", encoding="utf-8", newline="") as fh:
        fh.write(buf.getvalue())
    return out / SUMMARY_JSON, out / SUMMARY_CSV
