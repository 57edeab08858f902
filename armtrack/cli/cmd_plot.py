"""``armtrack plot``: a figure of tracked joint angles (ANGLES.csv from ``track``)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import click
import numpy as np

from ..angles import HUMEROTHORACIC_COLUMNS
from ..config import ANGLE_COLUMNS
from ..errors import ArmtrackError, InputError, UsageError
from .common import OutputFile, check_output_file

_FILE = click.Path(dir_okay=True, path_type=Path)  # existence is checked by the reader

# the contract's five and the humeral elevation, in this order (the plane of elevation and
# axial rotation are left out: not defined while the arm hangs)
ELEVATION = HUMEROTHORACIC_COLUMNS[1]
PLOTTED = (*ANGLE_COLUMNS, ELEVATION)


@click.command(context_settings={"help_option_names": ["-h", "--help"]})
@click.argument("angles_csvs", nargs=-1, required=True, type=_FILE, metavar="ANGLES.csv...")
@click.option("-o", "--output", type=OutputFile(), default=None,
              metavar="FIG.png",
              help="Where to write the figure of a single ANGLES.csv [default: ANGLES.png "
                   "beside each ANGLES.csv].")
@click.option("--from", "start_s", type=float, default=None, metavar="S",
              help="Plot from this time, s on the CSV's clock (time_s) [default: the start].")
@click.option("--to", "end_s", type=float, default=None, metavar="S",
              help="Plot up to this time, s on the CSV's clock [default: the end].")
def command(angles_csvs: tuple[Path, ...], output: Path | None, start_s: float | None,
            end_s: float | None) -> None:
    """Draw the joint angles of each ANGLES.csv (from `armtrack track`) against time.

    One panel per angle: the five, then the humeral elevation (computed from the shoulder
    angles where the CSV has no such column), with the +-2 sd band of the filter's
    uncertainty where it has the _sd_deg columns. Read from the sidecar ANGLES.json where it
    is beside the CSV: the calibration still period (shaded grey) and the stretches without
    a sensor reading, which the filter predicted (shaded red). A long recording is drawn as
    each time bin's range, read in chunks (memory does not grow with its length). Written
    atomically, as PNG. A folder stands for every *.angles.csv below it (a batch's
    OUTPUT_DIR); several CSVs: each figure beside its CSV, one that cannot be drawn gets its
    error line, the others are drawn, exit 2.
    """
    files: list[Path] = []
    for p in angles_csvs:
        files += _below(p) if p.is_dir() else [p]
    if output is not None and len(files) > 1:
        raise UsageError(f"-o names one figure, but {len(files)} CSVs were given; drop -o to "
                         "write each figure beside its CSV")
    failed = 0
    for csv in files:
        out = output if output is not None else csv.with_suffix(".png")
        if len(files) == 1:
            draw(csv, out, start_s, end_s, named=output is not None)  # its error: one line
        else:
            try:
                draw(csv, out, start_s, end_s, named=output is not None)
            except ArmtrackError as exc:
                failed += 1
                click.echo(f"armtrack: error: {exc}", err=True)
                continue
            except OSError as exc:  # the figure could not be written there
                failed += 1
                click.echo(f"armtrack: error: {out}: cannot write it: {exc.strerror or exc}",
                           err=True)
                continue
        click.echo(f"wrote {out}")
    if failed:
        raise InputError(f"{failed} of {len(files)} angle CSVs not drawn (above)")


def _below(folder: Path) -> list[Path]:
    """Every *.angles.csv below a folder, sorted; hidden files and folders left out (a
    running batch's staged outputs)."""
    found = sorted(p for p in folder.rglob("*.angles.csv")
                   if not any(part.startswith(".") for part in p.relative_to(folder).parts))
    if not found:
        raise InputError("no *.angles.csv in this folder or below it", str(folder))
    return found


def draw(angles_csv: Path, out: Path, start_s: float | None = None,
         end_s: float | None = None, *, named: bool = True) -> None:
    """The figure of ANGLES.csv (and its sidecar, if any) between start_s and end_s (s on
    its clock, None = its ends), written atomically to ``out`` (``plot``, ``track --plot``;
    named: ``out`` came from -o, for the messages). The CSV is read twice, in chunks: its
    time to count the rows, then the plotted columns into per-bin extremes."""
    from ..angles import humerothoracic_deg
    from ..io.csvfiles import angles_csv_columns, iter_angles_csv
    from ..io.sidecar import read_sidecar, sidecar_of
    from ..reporting.figures import Envelopes, plot_track

    what = f"-o {out}" if named else f"the figure {out}"
    if out.suffix.lower() != ".png":
        raise UsageError(f"{what}: figures are written as PNG; give a name ending in .png")
    for other, name in ((angles_csv, "ANGLES.csv itself"),
                        (sidecar_of(angles_csv), "its sidecar ANGLES.json")):
        if out.resolve() == other.resolve():
            raise UsageError(f"{what} is {name}; choose another file")
    check_output_file(out)
    for name, v in (("--from", start_s), ("--to", end_s)):
        if v is not None and not math.isfinite(v):
            raise UsageError(f"{name} must be a finite number of seconds, got {v}")
    lo = -math.inf if start_s is None else start_s
    hi = math.inf if end_s is None else end_s
    if lo >= hi:
        raise UsageError(f"--from {start_s:g} s is not before --to {end_s:g} s")
    header = angles_csv_columns(angles_csv)
    side = read_sidecar(angles_csv)
    # pass 1: the rows inside the window (time only)
    n, first, last = 0, math.nan, math.nan
    for chunk in iter_angles_csv(angles_csv, ()):
        t = chunk["time_s"].to_numpy()
        if math.isnan(first):
            first = float(t[0])
        last = float(t[-1])
        n += int(((t >= lo) & (t <= hi)).sum())
    if n < 2:
        where = ("" if start_s is None and end_s is None else
                 f" between {'the start' if start_s is None else f'{start_s:g} s'} and "
                 f"{'the end' if end_s is None else f'{end_s:g} s'}")
        fix = ("choose --from/--to inside it" if where else
               "a figure needs at least 2 rows")
        raise InputError(f"{n} row(s){where} (its time_s runs {first:.3f}-{last:.3f} s); "
                         f"{fix}", str(angles_csv))
    cols = [c for c in PLOTTED if c in header]
    derive = ELEVATION not in header  # an older CSV: the elevation from the shoulder angles
    if derive:
        cols.append(ELEVATION)
    band = [c for c in cols if c[:-4] + "_sd_deg" in header]
    read = [c for c in cols if c != ELEVATION or not derive] + [c[:-4] + "_sd_deg"
                                                               for c in band]
    if derive:
        read += [c for c in PLOTTED[:3] if c not in read]
    # pass 2: the plotted columns, bin by bin
    env = Envelopes(n)
    for chunk in iter_angles_csv(angles_csv, read):
        t = chunk["time_s"].to_numpy()
        keep = (t >= lo) & (t <= hi)
        if not keep.any():
            continue
        values: dict[str, np.ndarray] = {c: chunk[c].to_numpy()[keep] for c in cols
                                         if c != ELEVATION or not derive}
        if derive:
            values[ELEVATION] = humerothoracic_deg(
                chunk[list(PLOTTED[:3])].to_numpy()[keep])[:, 1]
        for c in band:
            sd = chunk[c[:-4] + "_sd_deg"].to_numpy()[keep]
            values[c + "-"] = values[c] - 2 * sd
            values[c + "+"] = values[c] + 2 * sd
        env.add(t[keep], values)
    still, predicted, title = _context(side, angles_csv)
    plot_track(env, cols, out, band=band, still_s=still, predicted_s=predicted, title=title)


def _context(side: Any, csv: Path
             ) -> tuple[tuple[float, float] | None, list[tuple[float, float]], str]:
    """(still period, predicted stretches, title) from the sidecar dict (None: none). What
    is not there in the expected shape is left out of the figure, not an error."""
    if not isinstance(side, dict):
        return None, [], str(csv.name)

    def part(d: Any, key: str, kind: type) -> Any:
        v = d.get(key) if isinstance(d, dict) else None
        return v if isinstance(v, kind) else kind()

    still = None
    period = part(part(side, "calibration", dict), "still_period", dict)
    if side.get("calibration_source") == "own still period":
        a, d = period.get("start_s"), period.get("duration_s")
        if _number(a) and _number(d):
            still = (float(a), float(a) + float(d))
    predicted = [(float(g["start_s"]), float(g["end_s"]))
                 for g in part(side, "gaps", list)
                 if isinstance(g, dict) and g.get("bridged") is False
                 and _number(g.get("start_s")) and _number(g.get("end_s"))]
    name = part(side, "input", dict).get("name")
    arm = part(part(side, "config", dict), "arm", dict).get("side")
    bits = [str(name) if isinstance(name, str) and name else csv.name]
    if arm in ("right", "left"):
        bits.append(f"{arm} arm")
    if part(side, "stats", dict).get("smoothed") is True:
        bits.append("smoothed")
    return still, predicted, ", ".join(bits)


def _number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


