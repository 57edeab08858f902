"""armtrack batch INPUT_DIR -o OUTPUT_DIR [-c CONFIG.toml] [--jobs N] [--optical-dir DIR] [--force]

See ``docs/batch.md``; the machinery is :mod:`armtrack.batch`.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import time
from datetime import datetime
from pathlib import Path
from typing import Any

import click

from .. import __version__
from ..errors import UsageError
from .common import (
    config_option,
    dangling_link_message,
    dangling_link_on_the_way,
)

_SHORT = {"shoulder_flexion_deg": "flex", "shoulder_abduction_deg": "abd",
          "shoulder_rotation_deg": "rot", "elbow_flexion_deg": "elbow",
          "forearm_pronation_deg": "pron", "humeral_elevation_deg": "elev"}


def _now() -> str:
    return datetime.now().astimezone().isoformat(timespec="seconds")


def _describe(row: dict[str, Any]) -> str:
    """The rest of a recording's log line, after its status and name."""
    if row["status"] == "failed":
        return f": {row.get('error') or 'failed'}"
    parts = []
    if row.get("duration_s") is not None:
        parts.append(f"{row['duration_s']:.1f} s recording")
    if row["status"] == "skipped":
        parts.append("up to date")
    else:
        parts.append(f"done in {row['run_time_s']:.1f} s")
    rmse = row.get("rmse_deg")
    if rmse:
        shown = ", ".join(f"{_SHORT.get(k, k)} {v:.1f}" for k, v in rmse.items()
                          if v is not None)
        parts.append(f"RMSE deg: {shown}")
    text = "  (" + "; ".join(parts) + ")"
    for w in row.get("warnings") or []:
        text += f"; warning: {w}"
    return text


def _say(text: str, err: bool = False) -> None:
    """One log line on stdout (stderr with ``err``). A reader that went away (``batch ... |
    tee log`` with tee killed) does not stop the study: that stream is sent to the null
    device from then on and the run goes on to write its summary files."""
    try:
        click.echo(text, err=err)
    except BrokenPipeError:
        stream = sys.stderr if err else sys.stdout
        with contextlib.suppress(OSError, ValueError):
            os.dup2(os.open(os.devnull, os.O_WRONLY), stream.fileno())


class _Reporter:
    """Progress: a rich bar on a terminal; otherwise (cron) one time-stamped line per event."""

    def __init__(self, total: int, terminal: bool, debug: bool = False, quiet: bool = False):
        self.total = total
        self.done = 0
        self.terminal = terminal
        self.quiet = quiet  # --quiet: only the lines of failed or warned recordings
        self.debug = debug  # --debug: an internal error's traceback after its line
        self._progress = None
        self._task = None
        if terminal:
            from rich.console import Console
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self._progress = Progress(TextColumn("{task.description}"), BarColumn(),
                                      MofNCompleteColumn(), TimeElapsedColumn(),
                                      TimeRemainingColumn(), console=Console(stderr=True))
            self._progress.start()
            self._task = self._progress.add_task("recordings", total=total)

    def line(self, text: str) -> None:
        if self._progress is not None:
            self._progress.console.print(text, highlight=False, markup=False)
        else:
            _say(f"{_now()} {text}")

    def result(self, row: dict[str, Any]) -> None:
        self.done += 1
        width = len(str(self.total))
        status = {"ok": "ok", "skipped": "skipped", "failed": "FAILED"}.get(row["status"],
                                                                           row["status"])
        text = f"[{self.done:>{width}}/{self.total}] {status:<7} {row['recording']}" \
               f"{_describe(row)}"
        if self._progress is not None:
            if row["status"] == "failed":
                self._progress.console.print(text, highlight=False, markup=False)
            self._progress.update(self._task, advance=1, description=row["recording"][-40:])
        elif not (self.quiet and row["status"] != "failed" and not row.get("warnings")):
            _say(f"{_now()} {text}")
        if row.get("traceback") and self.debug:  # an internal error, with --debug
            _say(row["traceback"].rstrip(), err=True)

    def close(self) -> None:
        if self._progress is not None:
            self._progress.stop()
            self._progress = None


def _stop_on_first_signal() -> dict[int, Any] | None:
    """SIGTERM (a cron timeout, kill) and SIGINT (Ctrl-C) end the run once, as an
    interrupt: the first one raises KeyboardInterrupt and from then on both are ignored,
    so that the summary is written and the lock freed even when a second one follows (GNU
    ``timeout`` signals the process and then its whole process group; a second Ctrl-C).
    Returns the handlers to put back with :func:`_restore_signals` when the run ends
    without a signal (None outside the main thread, where nothing is changed)."""
    import signal

    def handler(signum, frame):
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        raise KeyboardInterrupt

    try:
        return {s: signal.signal(s, handler) for s in (signal.SIGTERM, signal.SIGINT)}
    except ValueError:  # not the main thread (an embedding application)
        return None


def _ignore_signals(old: dict[int, Any] | None) -> None:
    """SIGTERM and SIGINT ignored (where :func:`_stop_on_first_signal` set handlers)."""
    import signal

    for s in (old or {}):
        signal.signal(s, signal.SIG_IGN)


def _restore_signals(old: dict[int, Any] | None) -> None:
    import signal

    for s, h in (old or {}).items():
        signal.signal(s, h)


@click.command()
@click.argument("input_dir", type=click.Path(path_type=Path), metavar="INPUT_DIR")
@click.option("-o", "--output", "output_dir", type=click.Path(path_type=Path), default=None,
              metavar="OUTPUT_DIR",
              help="Folder for the outputs, mirroring INPUT_DIR's folders (required).")
@config_option
@click.option("-j", "--jobs", type=int, default=None, metavar="N",
              help="Recordings processed in parallel, each in its own worker process "
                   "[default: the number of cores].")
@click.option("--optical-dir", type=click.Path(path_type=Path), default=None, metavar="DIR",
              help="Where optical reference CSVs are (DIR/<sub folder>/NAME.optical.csv or "
                   "NAME.csv, or directly in DIR); NAME.optical.csv beside a recording is "
                   "always used.")
@click.option("--force", is_flag=True, help="Redo every recording, even if up to date.")
@click.option("--scheduler", default=None, metavar="ADDRESS",
              help="Run on this Dask distributed scheduler (tcp://host:8786) instead of local "
                   "worker processes; needs armtrack[dask] (--jobs is then ignored).")
@click.option("--calibration", "calibration_path", default=None,
              type=click.Path(dir_okay=False, path_type=Path), metavar="CALIB.json",
              help="A session calibration (from 'armtrack calibrate', e.g. on an N-pose with "
                   "--functional trials) for every recording, instead of each one's own "
                   "still period (for trials that move at once).")
@click.option("--initial-pose-from-optical", is_flag=True,
              help="Start each recording from its optical CSV's pose (mean over the still "
                   "period; over the first 0.25 s with --calibration).")
@click.option("--find-still-period", "find_still", is_flag=True,
              help="Each recording's still period is the first one anywhere in it ('track "
                   "--still-start-s auto'; the samples before it are tracked backwards), not "
                   "necessarily at its start.")
@click.option("--realign-at-start", "realign", is_flag=True,
              help="With --calibration and --initial-pose-from-optical: re-align each "
                   "recording's mounting tilts on its first 0.25 s at rest, in the optical pose "
                   "there ('track --realign-at-start').")
@click.option("--smooth", is_flag=True,
              help="Track each recording with the smoother behind the filter ('track "
                   "--smooth'; offline, more accurate, ~2x the time).")
@click.option("--align", is_flag=True,
              help="Reports: estimate each recording's clock offset to its optical CSV "
                   "('compare --align').")
@click.option("--skip-s", "skip_s", type=click.FloatRange(min=0.0), default=None,
              help="Reports: seconds from each recording's start not scored ('compare "
                   "--skip-s') [default: [calibration] duration_s, the still period; 0 with "
                   "--calibration].")
@click.option("--no-figures", is_flag=True,
              help="Compare reports without the PNG figures (faster).")
@click.option("--progress/--no-progress", default=None,
              help="Progress bar [default: when stderr is a terminal; else log lines].")
@click.option("-q", "--quiet", is_flag=True,
              help="Log lines only for the recordings that failed or have warnings (and the "
                   "start and final lines): a cron mail that does not grow with the study.")
def command(input_dir: Path, output_dir: Path | None, config_path: Path | None,
            jobs: int | None, optical_dir: Path | None, force: bool, scheduler: str | None,
            calibration_path: Path | None, initial_pose_from_optical: bool,
            find_still: bool, realign: bool, smooth: bool, align: bool,
            skip_s: float | None, no_figures: bool, progress: bool | None,
            quiet: bool) -> None:
    """Track every *.h5 recording below INPUT_DIR into OUTPUT_DIR, safe to rerun (cron).

    Per recording: NAME.angles.csv, NAME.angles.json and, where an optical CSV of the same
    name exists, the compare report NAME.report/ (plus NAME.manifest.json, which marks a
    finished result). A NAME.toml beside a recording is merged over -c for it. Recordings
    whose outputs are up to date (same input content, effective config, calibration file,
    optical and ref_ok files, options, output format and armtrack version; docs/batch.md,
    "Skip rules") are skipped. Writes batch-summary.json and .csv. Exit code 0: all
    recordings succeeded;
    1: some failed, or another batch runs on OUTPUT_DIR; 2: bad usage.
    """
    from .. import batch

    t0 = time.perf_counter()
    started = _now()
    if output_dir is None:
        raise UsageError("give the output folder with -o OUTPUT_DIR")
    if not input_dir.exists():
        raise UsageError(f"input folder {input_dir} not found; expected a folder of .h5 "
                         "recordings")
    if not input_dir.is_dir():
        raise UsageError(f"{input_dir} is a file; expected a folder of .h5 recordings")
    if output_dir.exists() and not output_dir.is_dir():
        raise UsageError(f"{output_dir} is a file; expected an output folder")
    if optical_dir is not None and not optical_dir.is_dir():
        raise UsageError(f"--optical-dir {optical_dir} is not a folder")
    if jobs is not None and jobs < 1:
        raise UsageError(f"--jobs must be at least 1, got {jobs}")
    if config_path is not None:
        from ..io.configfile import load_config

        load_config(config_path)  # a bad study config is bad usage (exit 2), not N failures
    if calibration_path is not None:
        from ..io.calibfile import read_calibration

        read_calibration(calibration_path)  # likewise a bad session calibration
    if skip_s is not None and not math.isfinite(skip_s):
        raise UsageError(f"--skip-s must be a finite number of seconds, got {skip_s}")
    if realign and calibration_path is None:
        raise UsageError("--realign-at-start needs --calibration (a session calibration): "
                         "without it each recording's own still period aligns the tilts")
    if realign and not initial_pose_from_optical:
        raise UsageError("--realign-at-start needs --initial-pose-from-optical: the sensors' "
                         "tilts are aligned to each recording's optical start pose")
    n_jobs = jobs if jobs is not None else batch.default_jobs()
    link = dangling_link_on_the_way(output_dir)
    if link is not None:
        raise UsageError(f"cannot create the output folder {output_dir}: "
                         f"{dangling_link_message(link)}")
    try:
        output_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"cannot create the output folder {output_dir} "
                         f"({exc.strerror or exc})") from None

    terminal = sys.stderr.isatty() if progress is None else progress
    lock = batch.BatchLock(output_dir)
    try:
        stale = lock.acquire()  # BatchLocked: exit 1
    except OSError as exc:
        raise UsageError(f"cannot create the lock file {lock.path} ({exc.strerror or exc}); "
                         "is the output folder writable?") from None
    rows: list[dict[str, Any]] = []
    reporter: _Reporter | None = None
    interrupted = False
    signals = None
    try:
        def log(text: str) -> None:
            _say(f"{_now()} {text}", err=terminal)

        if stale:
            log(f"warning: took over the stale lock of pid {stale.get('pid')} on "
                f"{stale.get('host')} (started {stale.get('started')}): that run did not "
                "finish; its unfinished recordings are redone")
        removed = batch.clean_stale_temporaries(output_dir)
        if removed:
            log(f"removed {len(removed)} temporary file(s) left by an interrupted run")
        job_list = batch.plan_jobs(input_dir, output_dir, config=config_path,
                                   optical_dir=optical_dir, force=force,
                                   figures=not no_figures, argv=sys.argv,
                                   calibration=calibration_path,
                                   pose_from_optical=initial_pose_from_optical,
                                   find_still=find_still, realign=realign,
                                   smooth=smooth, align=align, skip_s=skip_s)
        where = f"Dask scheduler {scheduler}" if scheduler else f"{n_jobs} worker process(es)"
        log(f"armtrack batch {__version__}: {len(job_list)} recording(s) in {input_dir} -> "
            f"{output_dir}, {where}")
        if not job_list:
            before = sum(1 for _ in output_dir.rglob("*" + batch.MANIFEST_SUFFIX))
            if before:  # an input share not mounted tonight, a wrong path: keep the summary
                log(f"error: no *.h5 recordings found below {input_dir}, but {output_dir} "
                    f"holds the outputs of {before} recording(s) from an earlier run: is the "
                    "input folder mounted, is it the right one? Nothing was done; the "
                    "summary is left as it was")
                sys.exit(1)  # (the lock is released on the way out)
            log(f"warning: no *.h5 recordings found below {input_dir}")
        ctx = click.get_current_context(silent=True)
        reporter = _Reporter(len(job_list), terminal, quiet=quiet,
                             debug=bool(ctx and ctx.find_root().obj
                                        and ctx.find_root().obj.get("debug")))
        signals = _stop_on_first_signal()
        try:
            if scheduler:
                batch.run_dask(job_list, scheduler, _collect(rows, reporter))
            else:
                batch.run_local(job_list, n_jobs, _collect(rows, reporter))
        except KeyboardInterrupt:
            interrupted = True  # (the signals are ignored from here on: the handler's doing)
            done = {r["recording"] for r in rows}
            rows += [{"recording": j.key, "status": "failed", "error": "not run: the batch "
                      "was interrupted", "duration_s": None, "n_samples": None,
                      "run_time_s": None, "rmse_deg": None, "angles_csv": None,
                      "report": None} for j in job_list if j.key not in done]
        finally:
            reporter.close()
        _ignore_signals(signals)  # the work is done: nothing may stop the summary now
        batch.clean_stale_temporaries(output_dir)  # of workers stopped by a crashed one
        meta = {"input_dir": str(input_dir.absolute()), "output_dir": str(output_dir.absolute()),
                "config": str(config_path) if config_path else None,
                "optical_dir": str(optical_dir) if optical_dir else None, "force": force,
                "calibration": str(calibration_path) if calibration_path else None,
                "initial_pose_from_optical": initial_pose_from_optical,
                "find_still_period": find_still, "realign_at_start": realign,
                "smooth": smooth, "align": align, "skip_s": skip_s,
                "jobs": None if scheduler else n_jobs, "scheduler": scheduler,
                "started": started, "finished": _now(),
                "wall_time_s": time.perf_counter() - t0, "interrupted": interrupted}
        _, csv_path = batch.write_summary(output_dir, rows, meta)
        c = batch.counts(rows)
        final = (f"batch {'interrupted' if interrupted else 'finished'}: {c['ok']} ok, "
                 f"{c['skipped']} skipped (up to date), {c['failed']} failed, of {c['total']} "
                 f"recording(s), in {time.perf_counter() - t0:.1f} s; summary {csv_path}")
        _say(f"{_now()} {final}")
    finally:
        lock.release()
        # interrupted, as the command: SIGTERM and SIGINT stay ignored until the process has
        # exited, so that a late second one (timeout's to the process group) cannot turn
        # exit 130 into a death by signal after the summary; embedded (a notebook), the
        # application's handlers come back
        from . import running_as_command

        if not (interrupted and running_as_command()):
            _restore_signals(signals)
    if interrupted:
        sys.exit(130)
    if batch.counts(rows)["failed"]:
        sys.exit(1)


def _collect(rows: list[dict[str, Any]], reporter: _Reporter):
    def on_result(row: dict[str, Any]) -> None:
        rows.append(row)
        reporter.result(row)
    return on_result
