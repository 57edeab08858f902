"""Generic sensor CSV files -> Opal-style recordings, with a column and unit mapping.

One CSV file per sensor, a header line (an optional ``sep=X`` line before it names the
delimiter; a trailing delimiter is allowed), one row per sample. The mapping names the time
column and its unit, the three accelerometer, gyroscope and (optionally) magnetometer columns
and their units. Time stamps become µs since the Unix epoch: ``start_utc`` (default the epoch
itself, for files whose time column already counts from it) + time × unit. The sensors keep
their own samples and stamps, as in any Opal file.

Errors (missing columns, non-numeric cells, no rows, time not increasing) raise
:class:`~armtrack.errors.InputError` naming the file, as for DOT exports.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import numpy as np

from ..errors import InputError, UsageError
from .opal import STANDARD_GRAVITY, RawSensor, write_opal
from .xsens import check_import, epoch_us, numeric_columns, read_text, split_csv

TIME_UNITS_US = {"us": 1.0, "ms": 1e3, "s": 1e6}
ACC_UNITS = {"m/s^2": 1.0, "g": STANDARD_GRAVITY}
GYRO_UNITS = {"rad/s": 1.0, "deg/s": math.pi / 180.0}


@dataclass(frozen=True)
class ColumnMap:
    """Which columns hold what, and in which unit.

    time: the time column; time_unit: "us", "ms" or "s"; acc, gyro, mag: three column names
    each (mag may be None); acc_unit: "m/s^2" or "g"; gyro_unit: "rad/s" or "deg/s";
    magnetometer values are written as they are (µT expected by the Opal format).
    """

    time: str
    acc: tuple[str, str, str]
    gyro: tuple[str, str, str]
    mag: tuple[str, str, str] | None = None
    time_unit: str = "s"
    acc_unit: str = "m/s^2"
    gyro_unit: str = "rad/s"

    def check(self) -> None:
        """Raise UsageError for an unknown unit or a column list that is not three names."""
        for name, unit, units in (("time", self.time_unit, TIME_UNITS_US),
                                  ("acc", self.acc_unit, ACC_UNITS),
                                  ("gyro", self.gyro_unit, GYRO_UNITS)):
            if unit not in units:
                raise UsageError(f"unknown {name} unit {unit!r}; expected one of "
                                 f"{', '.join(units)}")
        for name, cols in (("acc", self.acc), ("gyro", self.gyro), ("mag", self.mag)):
            if cols is not None and (len(cols) != 3 or not all(c.strip() for c in cols)):
                raise UsageError(f"--{name} needs three column names separated by commas, "
                                 f"got {','.join(cols)!r}")


def read_sensor_csv(path: str | os.PathLike, columns: ColumnMap, *, sensor_id: str,
                    label: str, start_us: int = 0, fs: float | None = None) -> RawSensor:
    """One sensor from a CSV file (gzip or plain) with the given column mapping.

    Returns a :class:`RawSensor`: time_us (N,) uint64 = start_us + time × unit, rounded to
    the µs; acc (N, 3) m/s^2; gyro (N, 3) rad/s; mag (N, 3) or None. fs: the Sample Rate, Hz
    (default: 1e6 / the median time step, rounded to 3 decimals).
    """
    columns.check()
    p = Path(path)
    header, rows, numbers, _ = split_csv(read_text(p), p)
    want = [columns.time, *columns.acc, *columns.gyro, *(columns.mag or ())]
    missing = [c for c in dict.fromkeys(want) if c not in header]
    if missing:
        shown = ",".join(header[:16]) + (",..." if len(header) > 16 else "")
        raise InputError(f"missing column(s) {', '.join(missing)} (header: {shown}); "
                         "expected the columns given to --time/--acc/--gyro/--mag", p)
    if not rows:
        raise InputError("no data rows after the header; expected one row per sample", p)
    data = numeric_columns(header, rows, numbers, want, p)
    t_us = np.rint(data[:, 0] * TIME_UNITS_US[columns.time_unit]) + start_us
    if np.any(t_us < 0) or np.any(t_us >= 2.0 ** 62):
        raise InputError("time stamps outside 0..2^62 µs since the Unix epoch; check --time-unit "
                         "and --start-utc", p)
    steps = np.diff(t_us)
    if np.any(steps <= 0):
        k = int(np.argmax(steps <= 0)) + 1
        raise InputError(f"{columns.time} is not increasing at the µs resolution: line "
                         f"{numbers[k]} has {float(data[k, 0]):g} after "
                         f"{float(data[k - 1, 0]):g} (in {columns.time_unit}); expected rows in "
                         "recording order with strictly increasing time, and a --time-unit "
                         "that fits the column", p)
    if fs is None:
        if steps.size == 0:
            raise UsageError(f"{p}: a single sample; give the sample rate with --rate")
        fs = round(1e6 / float(np.median(steps)), 3)
    acc = data[:, 1:4] * ACC_UNITS[columns.acc_unit]
    gyro = data[:, 4:7] * GYRO_UNITS[columns.gyro_unit]
    mag = data[:, 7:10] if columns.mag else None
    return RawSensor(sensor_id, label, float(fs), t_us.astype(np.uint64), acc, gyro, mag)


def _stem(p: Path) -> str:
    name = p.name
    for suffix in (".gz", ".csv", ".txt"):
        if name.lower().endswith(suffix):
            name = name[: -len(suffix)]
    return name


def import_sensor_csv(paths: Sequence[str | os.PathLike], out: str | os.PathLike,
                      columns: ColumnMap, labels: Mapping[str, str] | None = None, *,
                      start_utc: datetime | None = None,
                      fs: float | None = None) -> list[RawSensor]:
    """Read one CSV per sensor and write them as one Opal v5 file, atomically.

    Sensor ids are the file names without ``.csv[.gz]``; labels: {file path, name or id:
    label} (default: the id). Returns the sensors written.
    """
    if isinstance(paths, (str, os.PathLike)):  # one file given as a path, not a list
        paths = [paths]
    if not paths:
        raise UsageError("no input files; give one CSV file per sensor")
    check_import([], [], fs)  # the rate given, before any file is read
    labels = dict(labels or {})
    ps = [Path(p) for p in paths]
    ids = [_stem(p) for p in ps]
    dup = sorted({i for i in ids if ids.count(i) > 1})
    if dup:
        raise UsageError(f"two input files are named {dup[0]!r}; sensor ids come from the file "
                         "names and must differ")
    keys = {str(p) for p in ps} | {p.name for p in ps} | set(ids)
    unknown = [k for k in labels if k not in keys]
    if unknown:
        raise UsageError(f"--label {unknown[0]}=...: no input file matches {unknown[0]!r}; "
                         f"expected one of {', '.join(p.name for p in ps)}")
    start_us = epoch_us(start_utc) if start_utc is not None else 0
    out_p = Path(out)
    for p in ps:
        if p.exists() and out_p.exists() and os.path.samefile(p, out_p):
            raise UsageError(f"the output {out_p} is also an input; choose another -o")
    sensors = []
    for p, sid in zip(ps, ids, strict=True):
        label = next((labels[k] for k in (str(p), p.name, sid) if k in labels), sid)
        sensors.append(read_sensor_csv(p, columns, sensor_id=sid, label=label,
                                       start_us=start_us, fs=fs))
    check_import(sensors, ps, None)
    write_opal(out_p, sensors, version=5)
    return sensors
