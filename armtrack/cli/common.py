"""Options and helpers shared by several commands."""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from contextlib import contextmanager
from pathlib import Path

import click
import numpy as np

from ..config import Config
from ..errors import UsageError
from ..io.optical_pose import FIRST_POSE_S, pose_from_optical

config_option = click.option(
    "-c", "--config", "config_path", type=click.Path(dir_okay=False, path_type=Path),
    default=None, metavar="CONFIG.toml",
    help="TOML config (keys not given come from the defaults).")


def pose_options_for(command: str) -> list:
    """--initial-pose-deg and --initial-pose-from, their help for ``command`` ("track" or
    "calibrate": only track takes --calibration, which changes where the pose comes from)."""
    track = command == "track"
    return [
        click.option("--initial-pose-deg", "initial_pose", default=None, metavar="A,B,C,D,E",
                     help="Pose held in the still period: five angles in contract order, deg "
                          "(default: [calibration] initial_pose_deg)."),
        click.option(
            "--initial-pose-from", "initial_pose_from", default=None,
            type=click.Path(dir_okay=False, path_type=Path), metavar="OPTICAL.csv|gravity",
            help="Take the pose from an optical CSV (mean of each angle over the still "
                 "period" + (f", or over its first {FIRST_POSE_S:g} s with --calibration"
                             if track else "")
                 + "; angles it lacks come from the config), or 'gravity': what the "
                 f"accelerometers tell of the first {FIRST_POSE_S:g} s (the heading about the "
                 "vertical stays at the config's pose"
                 + (", or at the calibration's with --calibration" if track else "") + ")."),
    ]


def still_start_option_for(command: str):
    """--still-start-s, its help for ``command`` ("track" or "calibrate")."""
    then = ("The samples before it are tracked backwards in time from it." if command == "track"
            else "The calibration is estimated on that period.")
    return click.option(
        "--still-start-s", "still_start", default=None, metavar="S|auto",
        help="Where the still period starts: seconds on the file's clock, or 'auto' (the first "
             "[calibration] duration_s seconds anywhere in the recording in which the sensors "
             f"are still). Default: the recording's first sample. {then}")


def parse_still_start(text: str | None) -> float | str | None:
    """--still-start-s: None, "auto" or a finite number of seconds (UsageError otherwise)."""
    if text is None:
        return None
    t = text.strip().lower()
    if t == "auto":
        return "auto"
    try:
        v = float(t)
    except ValueError:
        v = float("nan")
    if not np.isfinite(v):
        raise UsageError(f"--still-start-s takes seconds on the file's clock or 'auto', got "
                         f"{text!r}")
    return v


def still_hint(exc: Exception, stream, cfg) -> Exception:
    """A still period that does not hold still: the same error, with where the recording's
    first still period is (or that it has none), for --still-start-s."""
    from ..pipeline import with_still_hint

    return with_still_hint(exc, stream, cfg, "--still-start-s auto")


def add_options(options):
    def deco(f):
        for o in reversed(options):
            f = o(f)
        return f
    return deco


def parse_pose(text: str) -> np.ndarray:
    """'a,b,c,d,e' -> (5,) deg; anything else is a UsageError."""
    parts = [p for p in text.replace(" ", "").split(",") if p != ""]
    try:
        vals = np.array([float(p) for p in parts])
    except ValueError:
        raise UsageError(f"--initial-pose-deg must be five numbers separated by commas, got "
                         f"{text!r}") from None
    if vals.size != 5 or not np.all(np.isfinite(vals)):
        raise UsageError(f"--initial-pose-deg must be five finite numbers (flexion, abduction, "
                         f"rotation, elbow, pronation), got {text!r}")
    return vals


def resolve_pose(config: Config, initial_pose: str | None, initial_pose_from: Path | None,
                 t0: float, still: bool = True, first=None,
                 calibration=None) -> np.ndarray | None:
    """:func:`_resolve_pose`, with a warning for each angle of the pose tracking starts
    from (the one asked for; else the config's, without a calibration) that lies outside
    the range of motion."""
    from ..config import pose_rom_notes

    pose = _resolve_pose(config, initial_pose, initial_pose_from, t0, still, first,
                         calibration)
    what = "--initial-pose-deg" if initial_pose else f"--initial-pose-from {initial_pose_from}"
    for n in pose_rom_notes(config, pose, what, calibration is not None):
        click.echo(f"armtrack: warning: {n}", err=True)
    return pose


def _resolve_pose(config: Config, initial_pose: str | None, initial_pose_from: Path | None,
                  t0: float, still: bool = True, first=None,
                  calibration=None) -> np.ndarray | None:
    """The pose the user asked for, or None (= the config's / the calibration's).

    still: the recording starts with its still period (the optical mean is taken over it);
    False (tracking with another recording's calibration: the trial may move at once): the
    optical mean over its first FIRST_POSE_S seconds. first: a callable returning a
    Recording of the first seconds (for 'gravity'). calibration: the session calibration
    the recording is tracked with, if any: 'gravity' leaves what gravity cannot tell at its
    pose (the session's static trial, as a plain --calibration run starts from), not at the
    config's zero pose.
    """
    if initial_pose and initial_pose_from:
        raise UsageError("give either --initial-pose-deg or --initial-pose-from, not both")
    if initial_pose:
        return parse_pose(initial_pose)
    if initial_pose_from is not None and str(initial_pose_from) == "gravity":
        if first is None:
            raise UsageError("--initial-pose-from gravity is not available here")
        from ..angles import reported_pose_deg
        from ..calibration import estimate_pose_from_gravity

        default = None if calibration is None else np.asarray(calibration.initial_pose_deg)
        pose, note = estimate_pose_from_gravity(first(), config, default)
        if calibration is not None:
            note += " (the calibration's pose)"
        # the model's frames -> the reported ones, as every given pose is read (calibrate and
        # track turn it back; before, [arm] anatomical_* was applied to it a second time)
        pose = reported_pose_deg(config.arm, pose)
        click.echo(f"initial pose from gravity: {', '.join(f'{v:.1f}' for v in pose)} deg "
                   f"({note})", err=True)
        return pose
    if initial_pose_from:
        window = config.calibration.duration_s if still else FIRST_POSE_S
        notes: list[str] = []
        pose = pose_from_optical(initial_pose_from, t0, window,
                                 np.asarray(config.calibration.initial_pose_deg), notes)
        for n in notes:
            click.echo(f"armtrack: warning: {initial_pose_from}: {n}", err=True)
        return pose
    return None


def load_config_option(path: Path | None) -> Config:
    from ..io.configfile import load_config

    return load_config(path)


@contextmanager
def progress_bar(description: str, enabled: bool | None = None):
    """Yield a callback progress(done, total); a rich bar only when stderr is a terminal."""
    if enabled is None:
        enabled = sys.stderr.isatty()
    if not enabled:
        yield None
        return
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    with Progress(TextColumn("{task.description}"), BarColumn(),
                  TextColumn("{task.percentage:>3.0f}%"), TimeRemainingColumn(),
                  console=Console(stderr=True), transient=True) as prog:
        task = prog.add_task(description, total=None)

        def update(done: int, total: int) -> None:
            prog.update(task, completed=done, total=total)

        yield update


def refuse_overwriting_inputs(outputs, inputs) -> None:
    """UsageError when an output path names an input file (an -o that would overwrite the
    recording, the config, the calibration or a reference the command reads).

    outputs, inputs: paths (None entries are skipped). Compared as files when both exist,
    else as resolved paths.
    """
    ins = [Path(i) for i in inputs if i is not None]
    for o in outputs:
        if o is None:
            continue
        o = Path(o)
        for i in ins:
            same = (os.path.samefile(o, i) if o.exists() and i.exists()
                    else o.resolve() == i.resolve())
            if same:
                raise UsageError(f"the output {o} is also an input ({i}); choose another -o")


@contextmanager
def on_sigterm(handler):
    """Run the block with ``handler(signum, frame)`` as the SIGTERM handler, the previous
    one restored after; outside the main thread (an embedding application) nothing is
    changed. ``armtrack`` turns SIGTERM into an exit that cleans up; ``batch`` into an
    interrupt that writes its summary first."""
    import signal

    try:
        old = signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        # put the old one back, unless the block set another on purpose (batch, interrupted,
        # ignores further signals until the process has exited)
        if signal.getsignal(signal.SIGTERM) is handler:
            signal.signal(signal.SIGTERM, old)


def file_in_the_way(path: str | os.PathLike) -> Path | None:
    """The nearest folder on ``path``'s way (``path``'s parents, nearest first) that
    exists as a file, so that nothing can be written below it; None if there is none."""
    for p in Path(path).parents:
        if p.exists():
            return p if not p.is_dir() else None
    return None


def dangling_link_on_the_way(path: str | os.PathLike) -> Path | None:
    """``path`` itself or the nearest of its parents that is a symbolic link to nothing
    (mkdir there fails with 'File exists'); None if there is none."""
    for p in (Path(path), *Path(path).parents):
        if p.is_symlink() and not p.exists():
            return p
    return None


def dangling_link_message(link: Path) -> str:
    return (f"{link} is a symbolic link to {os.readlink(link)}, which does not exist; "
            "create that folder or choose another -o")


def check_output_folder(folder: Path) -> None:
    """OutputError, before any work, when the output folder ``folder`` cannot be made or
    written: it is a file, a folder on its way is a file, or the nearest existing folder is
    not writable. Nothing is created here."""
    from ..errors import OutputError

    if folder.exists() and not folder.is_dir():
        raise OutputError("is a file, not a folder; choose another -o", str(folder))
    link = dangling_link_on_the_way(folder)
    if link is not None:
        raise OutputError(dangling_link_message(link), str(folder))
    blocker = file_in_the_way(folder)
    if blocker is not None:
        raise OutputError(f"{blocker} is a file, not a folder; choose another -o", str(folder))
    here = next((p for p in (folder, *folder.parents) if p.exists()), None)
    if here is not None and not os.access(here, os.W_OK | os.X_OK):
        raise OutputError(f"cannot write in {here} (no permission); choose another -o",
                          str(folder))


class OutputFile(click.Path):
    """An -o that names a file (a Path). One written with a trailing '/' names a folder:
    refused as click refuses a bad value (one line, exit 2), since the slash would be
    dropped and a file written under the folder's name."""

    def __init__(self) -> None:
        super().__init__(dir_okay=False, path_type=Path)

    def convert(self, value, param, ctx):
        if isinstance(value, str) and value.endswith(("/", os.sep)):
            self.fail(f"{value!r} ends with '/', which names a folder; -o names the file "
                      f"to write (its folder is created), e.g. {value}NAME", param, ctx)
        return super().convert(value, param, ctx)


def check_output_file(out: Path) -> None:
    """OutputError, before any work, when the output file ``out`` cannot be written there:
    it is a folder, a folder on its way is a file or a symbolic link to nothing."""
    from ..errors import OutputError

    if out.is_dir():
        raise OutputError(f"is a folder; give a file name, e.g. -o {out.name or 'out'}.png",
                          str(out))
    link = dangling_link_on_the_way(out.parent)
    if link is not None:
        raise OutputError(dangling_link_message(link), str(out))
    blocker = file_in_the_way(out)
    if blocker is not None:
        raise OutputError(f"{blocker} is a file, not a folder; choose another -o", str(out))


def default_output(rec: Path, suffix: str) -> Path:
    """REC.h5 -> ./REC<suffix> (in the current directory)."""
    return Path.cwd() / (rec.stem + suffix)


ProgressFn = Callable[[int, int], None]
