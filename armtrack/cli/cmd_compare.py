"""``armtrack compare``: agreement of inertial joint angles with an optical reference."""

from __future__ import annotations

import functools
import os
from pathlib import Path

import click

from ..compare import (
    DEFAULT_MAX_LAG_S,
    DEFAULT_SKIP_S,
    MAX_GAP_FRAMES,
    MIN_SAMPLES,
    CompareResult,
    compare,
    segments_from_annotations,
)
from ..errors import InputError, UsageError
from .common import check_output_folder

_FILE = click.Path(dir_okay=True, path_type=Path)  # existence is checked by the readers


@click.command(context_settings={"help_option_names": ["-h", "--help"]})
@click.argument("angles_csv", type=_FILE, metavar="ANGLES.csv")
@click.argument("optical_csv", type=_FILE, metavar="OPTICAL.csv")
@click.option("-o", "--output", "out_dir", type=click.Path(file_okay=False, path_type=Path),
              default=None, metavar="REPORT_DIR",
              help="Write report.json, report.md and the figures here (without it, only the "
                   "table is printed).")
@click.option("--skip-s", type=click.FloatRange(min=0.0), default=DEFAULT_SKIP_S,
              show_default=True,
              help="Seconds from the start of ANGLES.csv not scored (the calibration still "
                   "period).")
@click.option("--still-s", type=click.FloatRange(min=0.0, min_open=True), default=None,
              help="Length of the still period used by --remove-offset, from the start of "
                   "ANGLES.csv [default: --skip-s, or 3 s when --skip-s is 0].")
@click.option("--align", is_flag=True,
              help="Estimate the clock offset by cross-correlation and apply it "
                   "(t_inertial = t_optical + offset).")
@click.option("--max-lag-s", type=click.FloatRange(min=0.0, min_open=True),
              default=DEFAULT_MAX_LAG_S, show_default=True,
              help="Clock-offset search range for --align, +- seconds.")
@click.option("--remove-offset", is_flag=True,
              help="Subtract each angle's mean inertial - optical difference over the still "
                   "period.")
@click.option("--max-gap-frames", type=click.IntRange(min=0), default=MAX_GAP_FRAMES,
              show_default=True,
              help="Bridge optical gaps of up to this many frames by interpolation; longer "
                   "gaps are excluded.")
@click.option("--ref-ok", "ref_ok_csv", type=_FILE, default=None, metavar="EXTRA.csv",
              help="Score only optical rows whose ref_ok column is 1 (a CSV with the optical "
                   "CSV's rows, e.g. <trial>.optical_extra.csv).")
@click.option("--ref-ok-column", default="ref_ok", show_default=True, metavar="NAME",
              help="The 0/1 column of --ref-ok to use.")
@click.option("--segments", "segments_csv", type=_FILE, default=None, metavar="SEGMENTS.csv",
              help="Task segments (columns start_s,end_s,name, s on the angles' clock): "
                   "metrics per task.")
@click.option("--recording", "recording", type=_FILE, default=None, metavar="REC.h5",
              help="Take task segments from this Opal recording's annotations (a task runs "
                   "from one annotation to the next).")
@click.option("--min-samples", type=click.IntRange(min=2), default=MIN_SAMPLES,
              show_default=True, help="Fewest scored samples for an angle's metrics.")
@click.option("--no-figures", is_flag=True, help="Write the report without the PNG figures.")
def command(angles_csv: Path, optical_csv: Path, out_dir: Path | None, skip_s: float,
            still_s: float | None, align: bool, max_lag_s: float, remove_offset: bool,
            max_gap_frames: int, ref_ok_csv: Path | None, ref_ok_column: str,
            segments_csv: Path | None, recording: Path | None, min_samples: int,
            no_figures: bool) -> None:
    """Compare joint angles (ANGLES.csv, from `armtrack track`) with optical capture.

    The inertial angles are resampled onto the optical time stamps; short optical gaps
    are bridged, longer ones excluded. Per angle: RMSE, Pearson r, peak |error|,
    bias (mean of inertial - optical), MAE and the sample count, for the whole recording
    and per task. See docs/compare.md.
    """
    from ..io.csvfiles import read_angles_csv, read_flag_csv, read_optical_csv, read_segments_csv

    if out_dir is not None:
        check_output_folder(out_dir)  # before the table is printed: refused up front
    inertial = read_angles_csv(angles_csv)
    optical = read_optical_csv(optical_csv)
    valid = None
    if ref_ok_csv is not None:
        valid = read_flag_csv(ref_ok_csv, ref_ok_column, optical["time_s"].to_numpy())
    segments: list[tuple[float, float, str]] = []
    if segments_csv is not None:
        segments += read_segments_csv(segments_csv)
    if recording is not None:
        t = inertial["time_s"].to_numpy()
        end_s = float(t[-1] + (t[-1] - t[0]) / max(len(t) - 1, 1))  # end of the last sample
        notes = _read_annotations(recording)
        if not notes:
            click.echo(f"armtrack: warning: {recording}: the recording has no annotations "
                       "(/Annotations), so there are no task segments; give them with "
                       "--segments SEGMENTS.csv", err=True)
        segments += segments_from_annotations(notes, end_s)

    try:
        result = compare(
            inertial, optical, skip_s=skip_s, still_s=still_s, align=align,
            max_lag_s=max_lag_s, remove_offset=remove_offset, max_gap_frames=max_gap_frames,
            optical_valid=valid, segments=segments, min_samples=min_samples,
            sources={"angles": str(angles_csv), "optical": str(optical_csv)},
        )
    except InputError as exc:
        if exc.path is not None:
            raise
        # a problem of the pair (no common time, nothing to align on): name both files
        raise InputError(exc.message, f"{angles_csv} with {optical_csv}") from exc
    for w in result.warnings:
        click.echo(f"armtrack: warning: {w}", err=True)
    _print_summary(result)
    if out_dir is not None:
        from ..reporting.report import write_report

        written = write_report(result, out_dir, figures=not no_figures)
        click.echo(f"wrote {len(written)} files to {out_dir}: {', '.join(written)}")


def _read_annotations(path: Path) -> list[tuple[float, str]]:
    try:
        from ..io.opal import read_annotations
    except ImportError:
        raise UsageError(
            "--recording needs armtrack.io.opal.read_annotations, which this installation "
            "does not have yet; give the tasks with --segments SEGMENTS.csv instead"
        ) from None
    return list(read_annotations(path))


def _print_summary(result: CompareResult) -> None:
    from rich import box
    from rich.console import Console
    from rich.table import Table

    from ..reporting import tables

    angle_label = tables.angle_label
    fmt = functools.partial(tables.fmt, missing="-")  # plain ASCII on stdout

    console = Console(highlight=False, soft_wrap=True)
    plain = not console.is_terminal
    if plain and "COLUMNS" not in os.environ:  # a pipe or a file: no 80-column wrapping of
        console.width = 120                    # the angle names ("Shoulder / flexion")
    table = Table(title="inertial vs optical (e = inertial - optical)",
                  box=box.ASCII2 if plain else box.SIMPLE_HEAD, title_justify="left")
    table.add_column("angle")
    for name in ("r", "RMSE (deg)", "peak (deg)", "bias (deg)", "MAE (deg)", "n"):
        table.add_column(name, justify="right")
    for c, m in result.angles.items():
        table.add_row(angle_label(c), fmt(m.r, 3), fmt(m.rmse), fmt(m.peak), fmt(m.bias),
                      fmt(m.mae), str(m.n))
    if result.derived:
        table.add_section()
    for c, m in result.derived.items():
        table.add_row(angle_label(c), fmt(m.r, 3), fmt(m.rmse), fmt(m.peak),
                      fmt(m.bias), fmt(m.mae), str(m.n))
    console.print(table)
    if result.tasks:
        tt = Table(title="RMSE (deg) per task", box=box.ASCII2 if plain else box.SIMPLE_HEAD,
                   title_justify="left")
        tt.add_column("task")
        tt.add_column("from-to (s)", justify="right")
        for c in (*result.angles, *result.derived):
            tt.add_column(angle_label(c), justify="right")
        for t in result.tasks:
            tt.add_row(t.name, f"{t.start_s:.2f}-{t.end_s:.2f}",
                       *(fmt(m.rmse) for m in t.angles.values()),
                       *(fmt(t.derived[c].rmse) if c in t.derived else "-"
                         for c in result.derived))
        console.print(tt)
    if result.alignment is not None:
        a = result.alignment
        console.print(f"clock offset: {a.offset_s:+.4f} s (t_inertial = t_optical + offset; "
                      f"mean r {fmt(a.score, 3)} within +-{a.max_lag_s:g} s)")
    else:
        console.print("clock offset: 0 s (not estimated; --align estimates it)")
    if result.still_period_s is not None:
        s0, s1 = result.still_period_s
        offs = ", ".join(f"{angle_label(c)} {v:+.2f}" for c, v in result.offsets_deg.items())
        console.print(f"offsets removed (deg, still period {s0:.2f}-{s1:.2f} s): {offs}")
    pct = 100.0
    console.print(
        f"excluded: {result.excluded_fraction * pct:.2f} % of {result.n_total} samples "
        f"(gaps {result.excluded_gap_fraction * pct:.2f} %, invalid "
        f"{result.excluded_invalid_fraction * pct:.2f} %, no inertial "
        f"{result.excluded_inertial_fraction * pct:.2f} %); bridged "
        f"{result.bridged_fraction * pct:.2f} %; scored window "
        f"{result.window_s[0]:.3f}-{result.window_s[1]:.3f} s"
    )
