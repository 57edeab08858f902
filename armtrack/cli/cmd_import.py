"""``armtrack import FORMAT FILE... -o REC.h5``: sensor exports to an Opal-style v5 recording.

Formats: ``xsens-dot`` (Xsens/Movella DOT CSV exports, one file per sensor) and ``csv``
(any CSV with a column and unit mapping). See docs/real-data.md.
"""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path

import click

from ..errors import UsageError
from .common import OutputFile, add_options

_FILE = click.Path(path_type=Path)  # existence is checked by the readers (one-line errors)
_CTX = {"help_option_names": ["-h", "--help"]}


class _OneLineCommand(click.Command):
    """Click's own usage errors (missing option, bad number) as armtrack's one-line error."""

    def make_context(self, info_name, args, parent=None, **extra):
        try:
            return super().make_context(info_name, args, parent=parent, **extra)
        except click.UsageError as exc:
            raise UsageError(f"import {info_name}: {exc.format_message()}") from None


class _FormatGroup(click.Group):
    """An unknown format is armtrack's one-line usage error listing the formats."""

    def resolve_command(self, ctx, args):
        if args and args[0] not in self.commands and not args[0].startswith("-"):
            raise UsageError(f"import: unknown format {args[0]!r}; expected one of "
                             f"{', '.join(sorted(self.commands))}")
        return super().resolve_command(ctx, args)


def parse_labels(pairs: tuple[str, ...]) -> dict[str, str]:
    """('FILE=LABEL', ...) -> {FILE: LABEL}; a pair without '=' or with an empty side is a
    UsageError."""
    out: dict[str, str] = {}
    for pair in pairs:
        key, sep, label = pair.partition("=")
        if not sep or not key.strip() or not label.strip():
            raise UsageError(f"--label needs FILE=LABEL (for example 3RUA=\"Right Upper "
                             f"Arm\"), got {pair!r}")
        if key.strip() in out:
            raise UsageError(f"--label gives {key.strip()!r} twice")
        out[key.strip()] = label.strip()
    return out


def parse_utc(text: str | None) -> datetime | None:
    """An ISO 8601 date and time; without a zone it is UTC. None -> None."""
    if text is None:
        return None
    try:
        value = datetime.fromisoformat(text.strip())
    except ValueError:
        raise UsageError(f"--start-utc must be an ISO 8601 date and time such as "
                         f"2023-01-10T15:58:35 (UTC), got {text!r}") from None
    return value.replace(tzinfo=UTC) if value.tzinfo is None else value.astimezone(UTC)


def _rel(t_us: int, origin_us: int) -> str:
    return f"{(t_us - origin_us) / 1e6:.3f}"


@click.group(cls=_FormatGroup, context_settings=_CTX,
             subcommand_metavar="FORMAT FILE... -o REC.h5 [OPTIONS]")
def command() -> None:
    """Convert sensor exports into an Opal-style v5 recording (REC.h5) for armtrack.

    FORMAT is xsens-dot (Xsens/Movella DOT CSV exports) or csv (generic, with a column and
    unit mapping). See docs/real-data.md.
    """


def _common(xsens: bool) -> list:
    """The options both formats take, their help for xsens-dot (``xsens``) or csv."""
    return [
        click.argument("files", nargs=-1, required=True, type=_FILE, metavar="CSV..."),
        click.option("-o", "--output", "output", required=True, type=OutputFile(),
                     metavar="REC.h5", help="The Opal-style v5 recording to write (atomically)."),
        click.option(
            "--label", "labels", multiple=True, metavar="FILE=LABEL",
            help="Body-location label of a sensor (Opal 'Label 0', matched by the config's "
                 "sensor labels); "
                 + ("FILE is a file name or path (with or without .csv[.gz]), a MAC or a "
                    "segment code (RUA or 3RUA). Default: by segment code (TRK Sternum, RUA "
                    "Right Upper Arm, RLA Right Wrist, L... for the left)."
                    if xsens else
                    "FILE is the file's path or name, or the sensor id (the name without "
                    ".csv[.gz]). Default: the id.")
                 + " Repeatable."),
        click.option(
            "--start-utc", default=None, metavar="ISO",
            help=("UTC date and time of the earliest sample (ISO 8601; without a zone, UTC) "
                  "[default: the clock in the file name]." if xsens else
                  "UTC date and time the time column counts from (ISO 8601; without a zone, "
                  "UTC), for times that count from the recording's start [default: the Unix "
                  "epoch].")),
        click.option(
            "--rate", type=click.FloatRange(min=0.0, min_open=True), default=None,
            metavar="HZ",
            help="Sample Rate to write [default: from the time stamps"
                 + (", snapped to a DOT rate, e.g. 120]." if xsens else "].")),
    ]


@command.command("xsens-dot", cls=_OneLineCommand, context_settings=_CTX)
@add_options(_common(xsens=True))
def xsens_dot(files: tuple[Path, ...], output: Path, labels: tuple[str, ...],
              start_utc: str | None, rate: float | None) -> None:
    """Xsens/Movella DOT CSV exports (one .csv or .csv.gz per sensor) to REC.h5.

    Sensors are aligned on SampleTimeFine; Time = the file name's clock (UTC) of the sensor
    holding the earliest sample + SampleTimeFine offsets. Gyroscope deg/s -> rad/s; the
    all-zero first row is dropped. Sensor ids are the MACs in the file names; default labels
    by segment code: TRK Sternum, RUA Right Upper Arm, RLA Right Wrist (L... for the left).
    """
    from ..io.xsens import import_xsens_dot

    res = import_xsens_dot(files, output, parse_labels(labels), start_utc=parse_utc(start_utc),
                           fs=rate)
    for s in res.sensors:
        click.echo(f"  {s.sensor_id}  {s.label!r}: {s.time_us.size} samples, "
                   f"{_rel(int(s.time_us[0]), res.start_us)}-"
                   f"{_rel(int(s.time_us[-1]), res.start_us)} s")
    when = datetime.fromtimestamp(res.start_us / 1e6, UTC).strftime("%Y-%m-%dT%H:%M:%S.%fZ")
    click.echo(f"clock origin: SampleTimeFine {res.origin_stf_us / 1e6:.6f} s (sensor "
               f"{res.origin_id}) = {when}, time_s 0; Sample Rate {res.fs:g} Hz")
    _span_warning(res.sensors, output)
    click.echo(f"wrote {output}")


def _span_warning(sensors, output: Path) -> None:
    from ..io.opal import span_mismatch_note

    note = span_mismatch_note(sensors)
    if note:
        click.echo(f"armtrack: warning: {output}: {note}", err=True)


@command.command("csv", cls=_OneLineCommand, context_settings=_CTX)
@add_options(_common(xsens=False))
@click.option("--time", "time_col", required=True, metavar="COL", help="The time column.")
@click.option("--time-unit", type=click.Choice(["us", "ms", "s"]), default="s",
              show_default=True, help="Unit of the time column.")
@click.option("--acc", required=True, metavar="X,Y,Z", help="Accelerometer columns.")
@click.option("--acc-unit", type=click.Choice(["m/s^2", "g"]), default="m/s^2",
              show_default=True)
@click.option("--gyro", required=True, metavar="X,Y,Z", help="Gyroscope columns.")
@click.option("--gyro-unit", type=click.Choice(["rad/s", "deg/s"]), default="rad/s",
              show_default=True)
@click.option("--mag", default=None, metavar="X,Y,Z",
              help="Magnetometer columns (µT), optional.")
def csv(files: tuple[Path, ...], output: Path, labels: tuple[str, ...], start_utc: str | None,
        rate: float | None, time_col: str, time_unit: str, acc: str, acc_unit: str, gyro: str,
        gyro_unit: str, mag: str | None) -> None:
    """Generic CSV files (one per sensor) to REC.h5, with a column and unit mapping.

    Sensor ids are the file names without .csv[.gz]; labels default to the ids.
    Time stamps = --start-utc (default the Unix epoch) + time column x --time-unit.
    """
    from ..io.sensorcsv import ColumnMap, import_sensor_csv

    def three(text: str) -> tuple[str, str, str]:
        parts = tuple(x.strip() for x in text.split(","))
        if len(parts) != 3 or not all(parts):
            raise UsageError(f"expected three column names separated by commas, got {text!r}")
        return parts  # type: ignore[return-value]

    cols = ColumnMap(time_col, three(acc), three(gyro), three(mag) if mag else None,
                     time_unit, acc_unit, gyro_unit)
    sensors = import_sensor_csv(files, output, cols, parse_labels(labels),
                                start_utc=parse_utc(start_utc), fs=rate)
    origin = min(int(s.time_us[0]) for s in sensors)
    for s in sensors:
        click.echo(f"  {s.sensor_id}  {s.label!r}: {s.time_us.size} samples, "
                   f"{_rel(int(s.time_us[0]), origin)}-{_rel(int(s.time_us[-1]), origin)} s, "
                   f"{s.fs:g} Hz")
    _span_warning(sensors, output)
    click.echo(f"wrote {output}")
