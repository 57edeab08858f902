"""``armtrack plot``: a figure of tracked joint angles (ANGLES.csv from ``track``)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import click

from ..errors import ArmtrackError, InputError, UsageError
from .common import check_output_file

_FILE = click.Path(dir_okay=True, path_type=Path)  # existence is checked by the reader


@click.command(context_settings={"help_option_names": ["-h", "--help"]})
@click.argument("angles_csvs", nargs=-1, required=True, type=_FILE, metavar="ANGLES.csv...")
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), default=None,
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

    One panel per angle: the five, then the humeral elevation where the CSV has it, with
    the +-2 sd band of the filter's uncertainty where it has the _sd_deg columns. Read from
    the sidecar ANGLES.json where it is beside the CSV: the calibration still period (shaded
    grey) and the stretches without a sensor reading, which the filter predicted (shaded
    red). A long recording is drawn as each time bin's range. Written atomically. Several
    CSVs (a study's: find OUT -name '*.angles.csv' -exec armtrack plot {} +): each beside
    itself; one that cannot be drawn gets its error line, the others are drawn, exit 2.
    """
    if output is not None and len(angles_csvs) > 1:
        raise UsageError(f"-o names one figure, but {len(angles_csvs)} CSVs were given; drop "
                         "-o to write each figure beside its CSV")
    failed = 0
    for csv in angles_csvs:
        out = output if output is not None else csv.with_suffix(".png")
        if len(angles_csvs) == 1:
            draw(csv, out, start_s, end_s)  # its error is the command's (one line, exit 2)
        else:
            try:
                draw(csv, out, start_s, end_s)
            except ArmtrackError as exc:
                failed += 1
                click.echo(f"armtrack: error: {exc}", err=True)
                continue
        click.echo(f"wrote {out}")
    if failed:
        raise InputError(f"{failed} of {len(angles_csvs)} angle CSVs not drawn (above)")


def draw(angles_csv: Path, out: Path, start_s: float | None = None,
         end_s: float | None = None) -> None:
    """The figure of ANGLES.csv (and its sidecar, if any) between start_s and end_s (s on
    its clock, None = its ends), written atomically to ``out`` (``plot``, ``track --plot``)."""
    from ..io.csvfiles import read_angles_csv
    from ..io.sidecar import read_sidecar
    from ..reporting.figures import plot_track

    if out.resolve() == angles_csv.resolve():
        raise UsageError(f"-o {out} is ANGLES.csv itself; choose another file")
    check_output_file(out)
    df = read_angles_csv(angles_csv)
    side = read_sidecar(angles_csv)
    t = df["time_s"].to_numpy()
    for name, v in (("--from", start_s), ("--to", end_s)):
        if v is not None and not math.isfinite(v):
            raise UsageError(f"{name} must be a finite number of seconds, got {v}")
    lo = -math.inf if start_s is None else start_s
    hi = math.inf if end_s is None else end_s
    if lo >= hi:
        raise UsageError(f"--from {start_s:g} s is not before --to {end_s:g} s")
    keep = (t >= lo) & (t <= hi)
    if keep.sum() < 2:
        raise UsageError(f"{angles_csv} has {int(keep.sum())} row(s) between "
                         f"{_s(start_s)} and {_s(end_s)} (its time_s runs "
                         f"{t[0]:.3f}-{t[-1]:.3f} s); choose --from/--to inside it")
    df = df[keep]
    cols = [c for c in PLOTTED if c in df.columns]
    series = {c: df[c].to_numpy(dtype=float) for c in cols}
    sd = {c: df[c[:-4] + "_sd_deg"].to_numpy(dtype=float) for c in cols
          if c[:-4] + "_sd_deg" in df.columns}
    still, predicted, title = _context(side, angles_csv)
    plot_track(df["time_s"].to_numpy(), series, out, sd_deg=sd or None, still_s=still,
               predicted_s=predicted, title=title)


# the contract's five and the humeral elevation, in this order (the plane of elevation and
# axial rotation are left out: ill-conditioned at rest, where the arm hangs)
PLOTTED = ("shoulder_flexion_deg", "shoulder_abduction_deg", "shoulder_rotation_deg",
           "elbow_flexion_deg", "forearm_pronation_deg", "humeral_elevation_deg")


def _s(v: float | None) -> str:
    return "the start" if v is None else f"{v:g} s"


def _context(side: dict[str, Any] | None, csv: Path
             ) -> tuple[tuple[float, float] | None, list[tuple[float, float]], str]:
    """(still period, predicted stretches, title) from the sidecar (None: no shading)."""
    if side is None:
        return None, [], str(csv.name)
    still = None
    cal = side.get("calibration") or {}
    period = cal.get("still_period") if isinstance(cal, dict) else None
    if side.get("calibration_source") == "own still period" and isinstance(period, dict):
        with _ignored():
            a = float(period["start_s"])
            still = (a, a + float(period["duration_s"]))
    predicted = []
    for g in side.get("gaps") or []:
        with _ignored():
            if not g["bridged"]:
                predicted.append((float(g["start_s"]), float(g["end_s"])))
    name = (side.get("input") or {}).get("name") or csv.name
    stats = side.get("stats") or {}
    arm = ((side.get("config") or {}).get("arm") or {}).get("side")
    bits = [str(name)] + ([f"{arm} arm"] if arm else []) + (
        ["smoothed"] if stats.get("smoothed") else [])
    return still, predicted, ", ".join(bits)


class _ignored:
    """A sidecar entry of the wrong shape is left out of the figure (not an error)."""

    def __enter__(self) -> None:
        return None

    def __exit__(self, exc_type, exc, tb) -> bool:
        return exc_type is not None and issubclass(exc_type, (KeyError, TypeError, ValueError))

