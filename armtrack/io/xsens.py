"""Xsens (Movella) DOT CSV exports -> Opal-style recordings.

A DOT export is one CSV file per sensor, optionally gzip-compressed, named
``<n><SEG>_<MAC>_<YYYYMMDD>_<hhmmss>.csv[.gz]`` (for example
``3RUA_0A8BB2DFBE36_20230110_155835.csv.gz``)::

    sep=,
    PacketCounter,SampleTimeFine,Quat_W,...,Acc_X,Acc_Y,Acc_Z,Gyr_X,Gyr_Y,Gyr_Z,Mag_X,Mag_Y,Mag_Z,
    0, 2844195785, 0.88, ..., 0, 0, 0, 0, 0, 0, -0.908, 0.132, -0.226,
    1, 2844204118, ...

Line 1 (``sep=,``, optional) names the delimiter, the next line is the header; every line ends
with a delimiter (an empty last field). Columns used: ``SampleTimeFine`` (µs, a 32-bit counter
on one clock shared by all the sensors of a recording session), ``Acc_X..Z`` (m/s^2, gravity
included), ``Gyr_X..Z`` (**deg/s**) and, when present, ``Mag_X..Z`` (the DOT's normalised
magnetometer units, about 1 for the local field, written as they are). Other columns
(``PacketCounter``, ``Quat_*``, ``Euler_*``...) are read only to check them where needed.
The first data row of a DOT export holds zeros in every Acc and Gyr cell (the fusion filter's
start); it is dropped.

Time base of the written file (:func:`dot_to_raw_sensors`):

- ``SampleTimeFine`` is unwrapped where the 32-bit counter passes 2^32 µs (4294.97 s);
  a step back that is not such a wrap is an error (rows out of order);
- the sensors are aligned on ``SampleTimeFine`` (never on row numbers); the clock origin is the
  earliest ``SampleTimeFine`` of any sensor after its zero row is dropped;
- ``Time`` (µs since the Unix epoch) = the clock in the file name of the sensor holding that
  origin, read as UTC, + (``SampleTimeFine`` - origin). So the earliest sample of the file is at
  exactly the file name's second, and every sensor keeps its own samples and stamps.

Every problem a user can cause (missing file, wrong gzip, not text, missing columns, a
non-numeric cell, no rows, unsorted time stamps) raises :class:`~armtrack.errors.InputError`
naming the file, with one line saying what was found and what was expected.
"""

from __future__ import annotations

import calendar
import gzip
import math
import os
import re
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from ..errors import InputError, UsageError
from .opal import RawSensor, write_opal

WRAP_US = 1 << 32  # SampleTimeFine is a 32-bit µs counter
_MAX_WRAP_STEP_US = 10_000_000  # a step back of 2^32 - at most 10 s is a counter wrap
_MAX_SPREAD_US = 3_600_000_000  # sensors of one recording start well within an hour
_DEG = math.pi / 180.0
# Sample rates a DOT records at, Hz; a measured rate within 1 % of one of them is snapped to it
DOT_RATES_HZ = (1.0, 4.0, 10.0, 12.0, 15.0, 20.0, 30.0, 60.0, 120.0)

ACC_COLUMNS = ("Acc_X", "Acc_Y", "Acc_Z")
GYRO_COLUMNS = ("Gyr_X", "Gyr_Y", "Gyr_Z")
MAG_COLUMNS = ("Mag_X", "Mag_Y", "Mag_Z")
TIME_COLUMN = "SampleTimeFine"

# Default body-location labels by the segment code of the file name (the letters after the
# leading digit: "3RUA" -> "RUA"); --label overrides them.
DEFAULT_LABELS: dict[str, str] = {
    "TRK": "Sternum",
    "STR": "Sternum",
    "RUA": "Right Upper Arm",
    "RLA": "Right Wrist",
    "RFA": "Right Wrist",
    "LUA": "Left Upper Arm",
    "LLA": "Left Wrist",
    "LFA": "Left Wrist",
}

_NAME_CLOCK = re.compile(r"(?:^|_)(\d{8})_(\d{6})(?=$|[_.])")
_NAME_MAC = re.compile(r"(?:^|_)([0-9A-Fa-f]{12})(?=$|[_.])")
_NAME_CODE = re.compile(r"^(\d*)([A-Za-z]{2,5})(?=_)")


@dataclass(frozen=True)
class DotFile:
    """One DOT CSV export, parsed; the zero first row already dropped. Time is the first axis.

    sensor_id: the MAC address in the file name (upper case), else the file's stem;
    segment: the segment code of the name ("RUA" of "3RUA_..."), or "" when there is none;
    clock_utc: the recording clock of the name (YYYYMMDD_hhmmss, read as UTC), or None.
    stf_us:  (N,) int64 µs, SampleTimeFine with 2^32 wraps removed, strictly increasing
    acc:     (N, 3) m/s^2
    gyro:    (N, 3) rad/s (converted from the file's deg/s)
    mag:     (N, 3) the file's magnetometer units (normalised, ~1), or None without Mag_*
    dropped_zero_row: whether an all-zero first row was dropped
    """

    path: Path
    sensor_id: str
    segment: str
    clock_utc: datetime | None
    stf_us: np.ndarray
    acc: np.ndarray
    gyro: np.ndarray
    mag: np.ndarray | None
    dropped_zero_row: bool


@dataclass(frozen=True)
class DotImport:
    """The result of :func:`dot_to_raw_sensors`.

    sensors: one :class:`RawSensor` per file, in the order given; origin_stf_us: the clock
    origin (earliest SampleTimeFine after the zero rows, µs, unwrapped); origin_id: the sensor
    holding it; start_us: its Time (µs since the Unix epoch); fs: the Sample Rate written, Hz.
    """

    sensors: list[RawSensor]
    origin_stf_us: int
    origin_id: str
    start_us: int
    fs: float


# --------------------------------------------------------------------------- file names


def parse_dot_name(name: str) -> tuple[str, str, datetime | None]:
    """(segment code, MAC, clock) from a DOT export's file name; "" / None where absent.

    ``"3RUA_0A8BB2DFBE36_20230110_155835.csv.gz"`` -> ``("RUA", "0A8BB2DFBE36",
    datetime(2023, 1, 10, 15, 58, 35, tzinfo=UTC))``. A clock that is not a valid date and
    time is treated as absent.
    """
    stem = _stem(name)
    code_m = _NAME_CODE.match(stem)
    mac_m = _NAME_MAC.search(stem)
    clock = None
    for m in _NAME_CLOCK.finditer(stem):
        try:
            clock = datetime.strptime(m.group(1) + m.group(2), "%Y%m%d%H%M%S").replace(
                tzinfo=UTC)
        except ValueError:
            continue
    code = code_m.group(2).upper() if code_m else ""
    return code, (mac_m.group(1).upper() if mac_m else ""), clock


def _stem(name: str) -> str:
    base = os.path.basename(str(name))
    for suffix in (".gz", ".csv", ".txt"):
        if base.lower().endswith(suffix):
            base = base[: -len(suffix)]
    return base


def epoch_us(clock: datetime) -> int:
    """µs since the Unix epoch of an aware datetime (naive ones are taken as UTC)."""
    if clock.tzinfo is None:
        clock = clock.replace(tzinfo=UTC)
    seconds = calendar.timegm(clock.astimezone(UTC).timetuple())
    return seconds * 1_000_000 + clock.microsecond


# --------------------------------------------------------------------------- reading


def read_text(path: str | os.PathLike) -> str:
    """The text of a CSV file, gzip-compressed (detected by its signature) or plain.

    Raises :class:`InputError` for a missing or unreadable file, a ``.gz`` name without gzip
    data, truncated or corrupt gzip data, and text that is not UTF-8.
    """
    p = Path(path)
    if not p.exists():
        raise InputError("file not found; expected a CSV export (.csv or .csv.gz): check the "
                         "path", p)
    if p.is_dir():
        raise InputError("is a directory, expected a CSV export file", p)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise InputError(f"cannot read the file ({' '.join(str(exc).split())}); check its "
                         "permissions", p) from exc
    if raw[:2] == b"\x1f\x8b":
        try:
            raw = gzip.decompress(raw)
        except (OSError, EOFError, zlib.error) as exc:
            raise InputError(f"the gzip data is truncated or corrupt ({type(exc).__name__}: "
                             f"{' '.join(str(exc).split())}); copy or export the file again",
                             p) from exc
    elif p.name.lower().endswith(".gz"):
        raise InputError("the name ends in .gz but the file is not gzip data (no gzip "
                         "signature); expected a gzip-compressed CSV: rename it to .csv if it "
                         "is plain text, or copy it again", p)
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputError(f"not UTF-8 text (bad byte at offset {exc.start}); expected a CSV "
                         "export", p) from exc


def split_csv(text: str, path: Path) -> tuple[list[str], list[list[str]], list[int], str]:
    """(header, rows, line numbers, delimiter) of CSV text with an optional ``sep=`` line.

    A trailing delimiter on a line (an empty last field) is removed; blank lines are skipped.
    Every row must have the header's number of fields. Cells are not stripped.
    """
    lines = text.splitlines()
    i = 0
    while i < len(lines) and not lines[i].strip():
        i += 1
    if i == len(lines):
        raise InputError("the file is empty; expected a CSV export with a header line and data "
                         "rows", path)
    sep = ","
    first = lines[i].strip()
    if first.lower().startswith("sep="):
        sep = first[4:5] or ","
        i += 1
        while i < len(lines) and not lines[i].strip():
            i += 1
        if i == len(lines):
            raise InputError("has only the 'sep=' line; expected a header line and data rows",
                             path)

    def fields(line: str) -> list[str]:
        parts = line.rstrip("\r\n").split(sep)
        if len(parts) > 1 and not parts[-1].strip():
            parts.pop()
        return parts

    header = [h.strip() for h in fields(lines[i])]
    rows: list[list[str]] = []
    numbers: list[int] = []
    for k in range(i + 1, len(lines)):
        if not lines[k].strip():
            continue
        parts = fields(lines[k])
        if len(parts) != len(header):
            raise InputError(f"line {k + 1} has {len(parts)} fields but the header (line "
                             f"{i + 1}) has {len(header)}; expected one value per column: the "
                             "file is truncated or was edited", path)
        rows.append(parts)
        numbers.append(k + 1)
    return header, rows, numbers, sep


def numeric_columns(header: Sequence[str], rows: Sequence[Sequence[str]],
                    numbers: Sequence[int], names: Sequence[str], path: Path) -> np.ndarray:
    """(N, len(names)) float64 of the named columns; a non-numeric, empty or non-finite cell
    raises :class:`InputError` with its line and column."""
    idx = [header.index(n) for n in names]
    cells = [[r[j] for j in idx] for r in rows]
    try:
        out = np.array(cells, dtype=np.float64).reshape(len(rows), len(names))
    except ValueError:
        out = None
    if out is not None and np.all(np.isfinite(out)):
        return out
    for r, line in zip(cells, numbers, strict=True):
        for value, name in zip(r, names, strict=True):
            try:
                v = float(value)
            except ValueError:
                shown = value.strip()
                what = "an empty cell" if not shown else f"{shown[:40]!r}"
                raise InputError(f"line {line}, column {name}: {what} is not a number; "
                                 "expected numbers in every cell", path) from None
            if not math.isfinite(v):
                raise InputError(f"line {line}, column {name}: {value.strip()!r} is not a "
                                 "finite number; expected measured values", path)
    raise AssertionError("unreachable")  # pragma: no cover


def unwrap_counter(raw: np.ndarray, numbers: Sequence[int], name: str, path: Path,
                   wrap: int = WRAP_US, max_step: int = _MAX_WRAP_STEP_US) -> np.ndarray:
    """(N,) int64: a counter of period ``wrap`` made monotonic; raises on a real step back.

    raw: (N,) int64 counter values in [0, wrap). A step back of ``wrap - d`` with
    0 < d <= max_step is a wrap; any other step <= 0 raises :class:`InputError` naming the
    line (rows out of order, or a repeated time stamp).
    """
    steps = np.diff(raw)
    bad = steps <= 0
    wraps = bad & (steps + wrap > 0) & (steps + wrap <= max_step)
    real = bad & ~wraps
    if real.any():
        k = int(np.argmax(real)) + 1
        raise InputError(f"{name} is not increasing: line {numbers[k]} has {int(raw[k])} µs "
                         f"after {int(raw[k - 1])} µs (line {numbers[k - 1]}); expected rows in "
                         "recording order with strictly increasing time stamps", path)
    out = raw.astype(np.int64)
    if wraps.any():
        out = out + np.concatenate([[0], np.cumsum(wraps)]).astype(np.int64) * wrap
    return out


def parse_dot_text(text: str, path: str | os.PathLike) -> DotFile:
    """A DOT export's text (``path`` names it in errors and gives the MAC and clock)."""
    p = Path(path)
    header, rows, numbers, _ = split_csv(text, p)
    if len(set(header)) != len(header):
        dup = sorted({h for h in header if header.count(h) > 1})
        raise InputError(f"the header repeats the column(s) {', '.join(dup)}; expected each "
                         "column once", p)
    need = (TIME_COLUMN, *ACC_COLUMNS, *GYRO_COLUMNS)
    missing = [c for c in need if c not in header]
    if missing:
        shown = ",".join(header[:16]) + (",..." if len(header) > 16 else "")
        raise InputError(f"missing column(s) {', '.join(missing)} (header: {shown}); expected "
                         "a Xsens DOT CSV export with SampleTimeFine, Acc_X..Z and Gyr_X..Z "
                         "(export the calibrated inertial data, not only orientations)", p)
    has_mag = all(c in header for c in MAG_COLUMNS)
    if not rows:
        raise InputError("no data rows after the header; expected one row per sample: "
                         "export the recording again", p)
    names = [TIME_COLUMN, *ACC_COLUMNS, *GYRO_COLUMNS] + (list(MAG_COLUMNS) if has_mag else [])
    data = numeric_columns(header, rows, numbers, names, p)
    stf = data[:, 0]
    not_count = (stf < 0) | (stf >= WRAP_US) | (stf != np.floor(stf))
    if not_count.any():
        k = int(np.argmax(not_count))
        cell = rows[k][header.index(TIME_COLUMN)].strip()
        raise InputError(f"line {numbers[k]}, column {TIME_COLUMN}: {cell!r} is not a 32-bit "
                         "µs count; expected whole numbers in [0, 2^32)", p)
    dropped = bool(np.all(data[0, 1:7] == 0.0))
    first = 1 if dropped else 0
    if len(rows) - first < 1:
        raise InputError("has only the all-zero first row; expected samples after it: export "
                         "the recording again", p)
    stf_us = unwrap_counter(stf[first:].astype(np.int64), numbers[first:], TIME_COLUMN, p)
    acc = data[first:, 1:4]
    gyro = data[first:, 4:7] * _DEG
    mag = data[first:, 7:10] if has_mag else None
    code, mac, clock = parse_dot_name(p.name)
    return DotFile(p, mac or _stem(p.name), code, clock, stf_us, acc, gyro, mag, dropped)


def read_dot_file(path: str | os.PathLike) -> DotFile:
    """Read one DOT CSV export (gzip or plain); see :func:`parse_dot_text`."""
    return parse_dot_text(read_text(path), path)


# --------------------------------------------------------------------------- assembling


def _snap_rate(step_us: float) -> float:
    rate = 1e6 / step_us
    for nominal in DOT_RATES_HZ:
        if abs(rate / nominal - 1.0) <= 0.01:
            return nominal
    return round(rate, 3)


MAX_RATE_HZ = 10000.0  # Hz: above any IMU's rate (and simulate's limit)


def check_import(sensors: Sequence[RawSensor], paths: Sequence[Path], given_fs: float | None
                 ) -> None:
    """What an import must not write (shared by ``import xsens-dot`` and ``import csv``):

    a Sample Rate that is not a finite number in (0, MAX_RATE_HZ] Hz; two sensors with one
    label (track would refuse the file); sensors sampled at different rates (their median
    time step more than 1 % apart: the reader puts every sensor on one grid and would take
    the slower one's missing samples for gaps). UsageError / InputError naming the file.
    """
    if given_fs is not None and not (math.isfinite(given_fs) and 0 < given_fs <= MAX_RATE_HZ):
        raise UsageError(f"--rate must be a sample rate in Hz, above 0 and at most "
                         f"{MAX_RATE_HZ:g}, got {given_fs!r}")
    seen: dict[str, Path] = {}
    for s, p in zip(sensors, paths, strict=True):
        key = " ".join(s.label.split()).casefold()
        if key in seen:
            raise UsageError(f"{seen[key].name} and {p.name} would both be labelled "
                             f"{s.label!r}; each sensor needs its own label (--label "
                             "FILE=LABEL)")
        seen[key] = p
    rates = []
    for s, p in zip(sensors, paths, strict=True):
        steps = np.diff(s.time_us.astype(np.int64))
        if steps.size:
            rates.append((1e6 / float(np.median(steps)), p))
    if len(rates) > 1:
        lo = min(rates, key=lambda r: r[0])
        hi = max(rates, key=lambda r: r[0])
        if hi[0] > 1.01 * lo[0]:
            raise InputError(f"its samples come at {lo[0]:.4g} Hz, those of {hi[1].name} at "
                             f"{hi[0]:.4g} Hz; armtrack tracks sensors sampled together: "
                             "record (or export) every sensor at one rate", lo[1])


def _label_for(f: DotFile, labels: Mapping[str, str]) -> str:
    keys = [str(f.path), f.path.name, _stem(f.path.name), f.sensor_id]
    if f.segment:
        m = _NAME_CODE.match(_stem(f.path.name))
        keys += [f.segment] + ([m.group(0)] if m else [])
    hits = {given: label for given, label in labels.items()
            if any(given == k or given.casefold() == k.casefold() for k in keys)}
    if len(set(hits.values())) > 1:
        given = ", ".join(f"--label {g}={lab}" for g, lab in hits.items())
        raise UsageError(f"{given} all name {f.path.name}, with different labels; give it one")
    for k in keys:
        for given, label in labels.items():
            if given == k or given.casefold() == k.casefold():
                return label
    if f.segment in DEFAULT_LABELS:
        return DEFAULT_LABELS[f.segment]
    return f.segment or f.sensor_id


def _unknown_label_keys(files: Sequence[DotFile], labels: Mapping[str, str]) -> list[str]:
    known: set[str] = set()
    for f in files:
        known |= {str(f.path), f.path.name, _stem(f.path.name), f.sensor_id}
        m = _NAME_CODE.match(_stem(f.path.name))
        if f.segment:
            known |= {f.segment} | ({m.group(0)} if m else set())
    known_cf = {k.casefold() for k in known}
    return [k for k in labels if k.casefold() not in known_cf]


def dot_to_raw_sensors(files: Sequence[DotFile], labels: Mapping[str, str] | None = None, *,
                       start_utc: datetime | None = None, fs: float | None = None) -> DotImport:
    """Align parsed DOT files on SampleTimeFine and give them Opal time stamps.

    labels: {key: body-location label}; a key is a file's path or name (with or without
    ``.csv[.gz]``), its MAC or its segment code (``RUA`` or ``3RUA``); files without one get
    :data:`DEFAULT_LABELS` by their segment code, else the code or id itself.
    start_utc: the clock of the origin sample (default: the file name clock of the sensor
    holding the origin, see the module doc). fs: the Sample Rate to write, Hz (default: the
    median SampleTimeFine step, snapped to a DOT rate within 1 %).
    Raises :class:`UsageError` for no files, two files of one sensor, a label key that names
    no file, or no clock; :class:`InputError` (naming the file) for a sensor whose first
    SampleTimeFine is more than an hour away from the first file's (not the same recording).
    """
    if not files:
        raise UsageError("no input files; give one DOT CSV export per sensor")
    labels = dict(labels or {})
    unknown = _unknown_label_keys(files, labels)
    if unknown:
        names = ", ".join(f.path.name for f in files)
        raise UsageError(f"--label {unknown[0]}=...: no input file matches {unknown[0]!r}; "
                         f"expected a file name, MAC or segment code of: {names}")
    ids = [f.sensor_id for f in files]
    dup = sorted({i for i in ids if ids.count(i) > 1})
    if dup:
        raise UsageError(f"sensor {dup[0]} appears in more than one input file; expected one "
                         "file per sensor of one recording")
    # Put every file's first stamp within 2^31 µs of the first file's (counter wraps between
    # sensors), then take the earliest as the origin.
    ref = int(files[0].stf_us[0])
    shifted = []
    for f in files:
        d = int(f.stf_us[0]) - ref
        k = round(d / WRAP_US)
        s = f.stf_us - k * WRAP_US
        if abs(int(s[0]) - ref) > _MAX_SPREAD_US:
            raise InputError(f"its SampleTimeFine starts {(int(s[0]) - ref) / 1e6:.1f} s away "
                             f"from {files[0].path.name}'s; expected the sensors of one "
                             "recording (their stamps a few samples apart)", f.path)
        shifted.append(s)
    firsts = [int(s[0]) for s in shifted]
    j = int(np.argmin(firsts))
    origin = firsts[j]
    lasts = [int(s[-1]) for s in shifted]
    if len(files) > 1 and max(firsts) > min(lasts):
        spans = ", ".join(f"{f.path.name} {(a - origin) / 1e6:.1f}-{(b - origin) / 1e6:.1f} s"
                          for f, a, b in zip(files, firsts, lasts, strict=True))
        raise UsageError(f"the sensors' samples do not overlap in time ({spans}): they are "
                         "from different recordings; give the files of one recording (the "
                         "same clock time in their names)")
    if start_utc is not None:
        start_us = epoch_us(start_utc)
    elif files[j].clock_utc is not None:
        start_us = epoch_us(files[j].clock_utc)
    else:
        dated = [k for k, f in enumerate(files) if f.clock_utc is not None]
        if not dated:
            raise UsageError(f"no recording clock (YYYYMMDD_hhmmss) in the file name "
                             f"{files[j].path.name}; give the start time with --start-utc")
        # another sensor's clock, moved back by that sensor's offset from the origin
        k = dated[0]
        start_us = epoch_us(files[k].clock_utc) - (firsts[k] - origin)  # type: ignore[arg-type]
    if fs is None:
        steps = np.concatenate([np.diff(s) for s in shifted if s.size > 1] or [np.array([])])
        if steps.size == 0:
            raise UsageError("every file holds a single sample; give the sample rate with "
                             "--rate")
        fs = _snap_rate(float(np.median(steps)))
    else:
        check_import([], [], fs)  # the rate given
    sensors = []
    for f, s in zip(files, shifted, strict=True):
        t = (start_us + (s - origin)).astype(np.uint64)
        sensors.append(RawSensor(f.sensor_id, _label_for(f, labels), float(fs), t,
                                 f.acc, f.gyro, f.mag))
    check_import(sensors, [f.path for f in files], None)
    return DotImport(sensors, origin, files[j].sensor_id, int(start_us), float(fs))


def import_xsens_dot(paths: Sequence[str | os.PathLike], out: str | os.PathLike,
                     labels: Mapping[str, str] | None = None, *,
                     start_utc: datetime | None = None, fs: float | None = None) -> DotImport:
    """Read DOT CSV exports (one per sensor) and write them as one Opal v5 file, atomically.

    See :func:`dot_to_raw_sensors` for the time base and the labels. The output may not be
    one of the inputs. Returns the :class:`DotImport` written.
    """
    if isinstance(paths, (str, os.PathLike)):  # one file given as a path, not a list
        paths = [paths]
    out_p = Path(out)
    for p in paths:
        if Path(p).exists() and out_p.exists() and os.path.samefile(p, out_p):
            raise UsageError(f"the output {out_p} is also an input; choose another -o")
    files = [read_dot_file(p) for p in paths]
    result = dot_to_raw_sensors(files, labels, start_utc=start_utc, fs=fs)
    write_opal(out_p, result.sensors, version=5)
    return result
