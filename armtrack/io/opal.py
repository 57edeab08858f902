"""APDM Opal-style HDF5 recordings: read, align two arm sensors on their time stamps, write.

Layouts (``CONTRACT.md`` section 4):

- format version 5: ``/Sensors/<id>/{Accelerometer,Gyroscope,Magnetometer,Time}`` and the
  attributes ``Label 0`` and ``Sample Rate`` of ``/Sensors/<id>/Configuration``;
- format versions 3 and 4: root attributes ``CaseIdList`` / ``MonitorLabelList``, groups
  ``/<CaseID>/`` with attribute ``SampleRate``, ``Time`` and
  ``Calibrated/{Accelerometers,Gyroscopes,Magnetometers}``.

A missing ``FileFormatVersion`` is detected from the layout. Every problem a user can cause
(missing, truncated or corrupt file, wrong layout, units, shapes, NaN, time stamps, a saturated
gyroscope...) raises :class:`~armtrack.errors.InputError` naming the file, with one line saying
what was found, what was expected and how to fix it; low-level h5py exceptions never escape.

Sensors are aligned by time stamp, never by row index: the common time base covers the overlap
of the two arm sensors, with the sample period measured from the stamps (not ``1/Sample Rate``,
which drifts against a µs clock). Missing samples become :class:`~armtrack.recording.Gap`
entries: short runs are bridged by linear interpolation, longer runs stay NaN.

Streaming: :func:`open_recording` validates the file and returns a :class:`RecordingStream`
that reads the common time base block by block (h5py dataset slicing), so memory does not grow
with the recording's length; :func:`read_recording` is the same stream read in one block, so
both give identical arrays. Every pass over a dataset is made in blocks of ``_SCAN`` samples,
whatever block size a caller asks for, so no result depends on how a file is read.

A sensor other than the two arm sensors (for example a sternum sensor) only contributes its
earliest time stamp to the clock origin of ``time_s``; a content problem in it (NaN samples,
missing ``Sample Rate``...) does not stop :func:`read_recording`, but
:func:`read_raw_sensors`, which returns every sensor, reports it.
"""

from __future__ import annotations

import contextlib
import hashlib
import math
import os
import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import h5py
import numpy as np

from ..errors import ArmtrackError, InputError, OtherArmError, UsageError
from ..recording import Gap, Recording, SensorData
from .atomic import atomic_path

STANDARD_GRAVITY = 9.80665  # m/s^2, the factor of the unit "g"
_DEG = math.pi / 180.0

# Accepted ``Units`` attribute values (casefolded, spaces removed) -> factor to SI.
_UNITS: dict[str, dict[str, float]] = {
    "acc": {"m/s^2": 1.0, "m/s/s": 1.0, "m/s2": 1.0, "m/s²": 1.0, "ms^-2": 1.0,
            "g": STANDARD_GRAVITY},
    "gyro": {"rad/s": 1.0, "rad/sec": 1.0, "deg/s": _DEG, "deg/sec": _DEG, "dps": _DEG,
             "degrees/s": _DEG, "degree/s": _DEG, "°/s": _DEG},
    "mag": {"µt": 1.0, "μt": 1.0, "ut": 1.0, "microtesla": 1.0},
    "time": {"us": 1.0, "µs": 1.0, "μs": 1.0, "microseconds": 1.0, "microsecond": 1.0},
}
_UNITS_SHOWN = {
    "acc": "m/s^2, m/s/s, m/s2 or g",
    "gyro": "rad/s, deg/s, dps or degrees/s",
    "mag": "µT, uT or microtesla",
    "time": "us or µs (µs since the Unix epoch)",
}
_V5_NAMES = {"time": "Time", "acc": "Accelerometer", "gyro": "Gyroscope", "mag": "Magnetometer"}
_V34_NAMES = {"time": "Time", "acc": "Calibrated/Accelerometers",
              "gyro": "Calibrated/Gyroscopes", "mag": "Calibrated/Magnetometers"}

_MAX_TIME_US = 1 << 62  # µs; anything larger is not a time stamp (and would overflow int64 maths)
# Exceptions h5py/numpy raise on a truncated or corrupt file; translated into InputError.
_LOW_LEVEL = (OSError, KeyError, ValueError, TypeError, RuntimeError, IndexError,
              AttributeError, OverflowError, MemoryError, LookupError)
_SCAN = 1 << 18  # samples per block of every validation pass (fixed: see the module doc)
_COARSE = 4096  # every _COARSE-th time stamp is kept in memory to locate blocks in the file

# Gyroscope saturation (see :func:`find_saturation`): a run of at least this many consecutive
# samples holding one and the same |value|, which is the largest |value| of that axis in the
# whole recording, at or above SATURATION_MIN_RAD_S. 15 rad/s (860 deg/s) is above what arm
# movements of daily life and the public Xsens DOT trials reach (< 10 rad/s; a test checks
# them) and below the usual full scales (±1000, ±1500 and ±2000 deg/s = 17.5, 26.2 and
# 34.9 rad/s); an unsaturated signal that fast cannot hold one value for 5 samples (its
# curvature at a peak is ~ omega (2 pi f)^2, thousands of rad/s^3).
SATURATION_MIN_RUN = 5  # samples
SATURATION_MIN_RAD_S = 15.0  # rad/s


@dataclass(frozen=True)
class RawSensor:
    """One sensor as stored in the file, units converted to SI. Time is the first axis.

    sensor_id: the group name (``XI-010284``, ``1234``, a MAC...); label: the body location
    (``Label 0``, NULs and padding removed); fs: the file's nominal ``Sample Rate``, Hz.
    time_us: (N,) uint64 µs since the Unix epoch, strictly increasing
    acc:     (N, 3) m/s^2, specific force in the sensor frame, gravity included
    gyro:    (N, 3) rad/s
    mag:     (N, 3) µT, or None when the file has no magnetometer data
    """

    sensor_id: str
    label: str
    fs: float
    time_us: np.ndarray
    acc: np.ndarray
    gyro: np.ndarray
    mag: np.ndarray | None = None


SPAN_MISMATCH_S = 1.0  # sensors of one recording starting or ending further apart: warned


def span_mismatch_note(sensors: Sequence[RawSensor]) -> str | None:
    """One line when the sensors of one recording start or end more than SPAN_MISMATCH_S
    apart (a file cut short, a sensor stopped or started late), or None. They are tracked
    where all arm sensors have readings, so the rest of the longer ones is not used."""
    if len(sensors) < 2:
        return None
    firsts = [int(s.time_us[0]) for s in sensors]
    lasts = [int(s.time_us[-1]) for s in sensors]
    origin = min(firsts)
    d_first = (max(firsts) - min(firsts)) / 1e6
    d_last = (max(lasts) - min(lasts)) / 1e6
    if max(d_first, d_last) <= SPAN_MISMATCH_S:
        return None
    spans = ", ".join(f"{s.sensor_id} {(a - origin) / 1e6:.2f}-{(b - origin) / 1e6:.2f} s"
                      for s, a, b in zip(sensors, firsts, lasts, strict=True))
    what = "end" if d_last >= d_first else "start"
    return (f"the sensors {what} {max(d_first, d_last):.1f} s apart ({spans}): a file cut "
            "short, or a sensor stopped or started late? Only the time all arm sensors "
            "share is tracked")


class _Problem(Exception):
    """A content problem of one sensor: stored, raised only if that sensor is used."""


@dataclass
class _Lazy:
    """One sensor's datasets, checked but not read (usable while its file is open).

    n: samples; first_us / last_us: its first and last time stamp (µs since the epoch,
    strictly increasing in between); coarse: (ceil(n / _COARSE),) int64 µs, the stamps of
    samples 0, _COARSE, 2 _COARSE, ...; factors: unit factor to SI per kind.
    """

    where: str
    names: dict[str, str]
    time: h5py.Dataset
    data: dict[str, h5py.Dataset | None]
    factors: dict[str, float]
    n: int
    first_us: int
    last_us: int
    coarse: np.ndarray
    fs: float
    # per kind ("acc", "gyro"): (min, max) (3,) SI of each axis over every sample, set by
    # _check_content (which reads them all anyway): a constant axis is a dead channel
    ranges: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)

    def time_block(self, a: int, b: int) -> np.ndarray:
        """(b - a,) int64 µs, the stamps of samples [a, b)."""
        return np.asarray(self.time[a:b]).astype(np.int64)

    def data_block(self, kind: str, a: int, b: int) -> np.ndarray:
        """(b - a, 3) float64 in SI units, samples [a, b) of ``kind`` (acc, gyro or mag)."""
        ds = self.data[kind]
        assert ds is not None
        with np.errstate(invalid="ignore", over="ignore"):  # NaN/inf are reported elsewhere
            return np.asarray(ds[a:b]).astype(np.float64) * self.factors[kind]


@dataclass
class _Entry:
    """A sensor as parsed: ``lazy`` (its checked datasets) or ``error`` is set.

    ``first_us``: its earliest time stamp when known (the clock origin of the file).
    """

    sensor_id: str
    label: str
    lazy: _Lazy | None
    error: InputError | None
    first_us: int | None


# --------------------------------------------------------------------------- small helpers


# root attribute armtrack simulate writes into a recording without white noise: there an
# axis that does not move reads one value exactly, which is not a dead channel
SIMULATION_ATTR = "ArmtrackSimulation"
SIMULATION_NOISE_FREE = "noise-free"


def _text_or_none(value: Any) -> str | None:
    """An attribute's text, or None when it is absent or not text."""
    if value is None:
        return None
    try:
        return _text(value)
    except (TypeError, ValueError, UnicodeDecodeError):
        return None


def _text(value: Any) -> str:
    """A str from an HDF5 attribute value (bytes, str, 1-element array, uint8 array)."""
    if isinstance(value, np.ndarray):
        if value.dtype.kind in "iu" and value.dtype.itemsize == 1:
            value = value.tobytes()
        elif value.size == 1:
            value = value.reshape(()).item()
        else:
            value = " ".join(_text(v) for v in value.ravel())
    if isinstance(value, (bytes, bytearray, np.bytes_)):
        value = bytes(value).decode("utf-8", errors="replace")
    return str(value)


def _clean(text: str) -> str:
    """NULs and padding removed, whitespace runs collapsed to one space."""
    return " ".join(text.replace("\x00", " ").split())


def _norm_label(text: str) -> str:
    """The form labels are compared in: case-, space- and NUL-insensitive (the contract's
    rule: "Right Upper Arm", "right upper arm", "RightUpperArm" and "Right  Upper\\0Arm"
    are one label)."""
    return "".join(text.replace("\x00", " ").split()).casefold()


def _text_list(value: Any) -> list[str]:
    arr = np.asarray(value)
    if arr.ndim == 0:
        return [_clean(_text(arr.item()))]
    return [_clean(_text(v)) for v in arr.ravel()]


def _first_line(exc: BaseException, limit: int = 160) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _describe(sensor_id: str, label: str) -> str:
    return f"sensor '{label}' ({sensor_id})" if label else f"sensor {sensor_id}"


# --------------------------------------------------------------------------- opening files


def _check_readable(path: Path) -> None:
    """File-level checks before h5py sees the file."""
    if not path.exists():
        raise InputError("file not found; expected an Opal .h5 recording: check the path",
                         path)
    if path.is_dir():
        raise InputError("is a directory, expected an Opal .h5 recording file", path)
    try:
        size = path.stat().st_size
        with open(path, "rb") as fh:
            fh.read(8)
    except OSError as exc:
        raise InputError(f"cannot read the file ({_first_line(exc)}); check its permissions",
                         path) from exc
    if size == 0:
        raise InputError("the file is empty (0 bytes); expected an Opal .h5 recording: "
                         "copy or export it again", path)


def _corrupt(path: Path, exc: BaseException) -> InputError:
    return InputError(f"the HDF5 file is truncated or corrupt ({type(exc).__name__}: "
                      f"{_first_line(exc)}); expected a complete Opal .h5 recording: "
                      "copy or export it again", path)


def _open_file(path: Path) -> h5py.File:
    """Open ``path`` read-only, or raise InputError (missing, unreadable, not HDF5, corrupt)."""
    _check_readable(path)
    try:
        return h5py.File(path, "r")
    except _LOW_LEVEL as exc:
        try:
            is_hdf5 = h5py.is_hdf5(path)
        except _LOW_LEVEL:
            is_hdf5 = False
        if not is_hdf5:
            raise InputError("not an HDF5 file (no HDF5 signature); expected an Opal .h5 "
                             "recording: check the file, or convert the data first "
                             "(armtrack import)", path) from exc
        raise _corrupt(path, exc) from exc


@contextlib.contextmanager
def _guard(path: Path) -> Iterator[None]:
    """Every low-level error inside the block becomes the InputError of a corrupt file."""
    try:
        yield
    except ArmtrackError:
        raise
    except _LOW_LEVEL as exc:
        raise _corrupt(path, exc) from exc


@contextlib.contextmanager
def _open_h5(path: Path) -> Iterator[h5py.File]:
    """Open ``path`` read-only; every low-level error inside the block becomes InputError."""
    f = _open_file(path)
    with _guard(path), f:
        yield f


# --------------------------------------------------------------------------- parsing


def _format_version(f: h5py.File, path: Path) -> int | None:
    if "FileFormatVersion" not in f.attrs:
        return None
    raw = f.attrs["FileFormatVersion"]
    arr = np.asarray(raw)
    version: float | None = None
    if arr.size == 1:
        item = arr.reshape(()).item()
        if arr.dtype.kind in "iuf":
            version = float(item)
        elif arr.dtype.kind in "SUO":
            with contextlib.suppress(ValueError):
                version = float(_clean(_text(item)))
    if version is None or not math.isfinite(version) or version != int(version) \
            or int(version) not in (3, 4, 5):
        raise InputError(f"unknown FileFormatVersion {_clean(_text(raw))}; armtrack reads "
                         "Opal format versions 3, 4 and 5: export the recording in one of "
                         "those", path)
    return int(version)


def _rate(attrs: Any, name: str, where: str) -> float:
    if name not in attrs:
        raise _Problem(f"has no '{name}' attribute in {where}; expected the sample rate in Hz: "
                       "add it or export the file again")
    raw = attrs[name]
    arr = np.asarray(raw)
    value: float | None = None
    if arr.size == 1:
        item = arr.reshape(()).item()
        if arr.dtype.kind in "iuf":
            value = float(item)
        elif arr.dtype.kind in "SUO":
            with contextlib.suppress(ValueError):
                value = float(_clean(_text(item)))
    if value is None or not math.isfinite(value) or value <= 0:
        raise _Problem(f"has '{name}' = {_clean(_text(raw))!r} in {where}; expected one "
                       "positive number (Hz): fix the attribute or export the file again")
    return value


def _units_factor(ds: h5py.Dataset, kind: str, ds_path: str) -> float:
    if "Units" not in ds.attrs:
        return 1.0
    unit = _clean(_text(ds.attrs["Units"]))
    factor = _UNITS[kind].get(unit.casefold().replace(" ", ""))
    if factor is None:
        raise _Problem(f"{ds_path} has Units '{unit}'; expected {_UNITS_SHOWN[kind]}: "
                       "convert the data or fix the Units attribute")
    return factor


def _dataset(group: h5py.Group, name: str, ds_path: str, file_size: int,
             required: bool) -> h5py.Dataset | None:
    """The numeric dataset ``name`` of ``group``, checked but not read; None if absent."""
    if name not in group:
        if required:
            raise _Problem(f"has no {ds_path} dataset; expected it in an Opal recording: "
                           "export the file again")
        return None
    ds = group[name]
    if not isinstance(ds, h5py.Dataset):
        raise _Problem(f"{ds_path} is a group, expected a dataset of numbers: "
                       "export the file again")
    if ds.dtype.kind not in "iuf":
        raise _Problem(f"{ds_path} holds {ds.dtype} values, expected numbers: "
                       "export the file again")
    if ds.shape is None:
        raise _Problem(f"{ds_path} holds no data (empty dataspace); expected N samples: "
                       "export the file again")
    nbytes = int(np.prod(ds.shape, dtype=np.float64)) * ds.dtype.itemsize
    if nbytes > max(1 << 28, 1000 * file_size):
        # a corrupt header; translated by _guard like any low-level error
        raise OverflowError(f"{ds_path} claims shape {ds.shape} ({nbytes} bytes) in a "
                            f"{file_size}-byte file")
    return ds


@dataclass
class _TimeScan:
    """What one pass over a Time dataset found (stamps as int64 µs)."""

    n: int
    first: int = 0
    last: int = 0
    minimum: int = 0
    bad_step: tuple[int, int, int] | None = None  # (k, t[k-1], t[k]): the first step <= 0
    coarse: np.ndarray | None = None


def _scan_time(ds: h5py.Dataset, ds_path: str) -> _TimeScan:
    """Check every stamp (integer, plausible µs), find the first non-increasing step, block-wise.

    Raises _Problem for a wrong shape or implausible values.
    """
    if ds.ndim != 1:
        raise _Problem(f"{ds_path} has shape {ds.shape}; expected (N,) time stamps")
    n = int(ds.shape[0])
    scan = _TimeScan(n)
    if n == 0:
        return scan
    lo = hi = None
    prev: int | None = None
    coarse = []
    for a in range(0, n, _SCAN):
        raw = np.asarray(ds[a:a + _SCAN])
        if raw.dtype.kind == "f" and (not np.all(np.isfinite(raw))
                                      or np.any(raw != np.round(raw))):
            raise _Problem(f"{ds_path} holds non-integer or NaN time stamps; expected integer "
                           "µs since the Unix epoch (uint64)")
        bmin, bmax = raw.min(), raw.max()
        lo = bmin if lo is None or bmin < lo else lo
        hi = bmax if hi is None or bmax > hi else hi
        with np.errstate(invalid="ignore", over="ignore"):  # out-of-range values raise below
            t = raw.astype(np.int64)
        if scan.bad_step is None:
            steps = np.diff(t)
            if prev is not None and t[0] - prev <= 0:
                scan.bad_step = (a, prev, int(t[0]))
            elif np.any(steps <= 0):
                k = int(np.argmax(steps <= 0)) + 1
                scan.bad_step = (a + k, int(t[k - 1]), int(t[k]))
        if a == 0:
            scan.first = int(t[0])
        prev = scan.last = int(t[-1])
        coarse.append(t[::_COARSE])
    if lo < 0 or hi >= _MAX_TIME_US:
        bad = lo if lo < 0 else hi
        raise _Problem(f"{ds_path} holds the time stamp {bad}, not a plausible µs-since-epoch "
                       "value; expected uint64 µs since the Unix epoch")
    scan.minimum = int(lo)
    scan.coarse = np.concatenate(coarse)
    return scan


def _parse_sensor(path: Path, sensor_id: str, label: str, group: h5py.Group,
                  rate_attrs: Any, rate_name: str, rate_where: str, names: dict[str, str],
                  where: str, file_size: int) -> _Entry:
    """Check one sensor's layout and time stamps (one pass over Time, the data is not read).

    Content problems are stored in the entry, not raised.
    """
    who = _describe(sensor_id, label)
    first_us: int | None = None
    try:
        t_path = f"{where}/{names['time']}"
        t_ds = cast(h5py.Dataset, _dataset(group, names["time"], t_path, file_size, True))
        scan = _scan_time(t_ds, t_path)
        _units_factor(t_ds, "time", t_path)
        n = scan.n
        if n == 0:
            raise _Problem(f"{t_path} is empty (0 samples); expected a recording: check that "
                           "the sensor recorded")
        first_us = scan.minimum
        data: dict[str, h5py.Dataset | None] = {}
        factors: dict[str, float] = {}
        for kind in ("acc", "gyro", "mag"):
            ds_path = f"{where}/{names[kind]}"
            ds = _dataset(group, names[kind], ds_path, file_size, kind != "mag")
            data[kind] = ds
            if ds is None:
                continue
            if ds.ndim != 2 or ds.shape[1] != 3:
                raise _Problem(f"{ds_path} has shape {ds.shape}; expected (N, 3) with N = "
                               f"{n} samples (one row per time stamp, columns x, y, z)")
            if ds.shape[0] != n:
                raise _Problem(f"{ds_path} has {ds.shape[0]} samples but {t_path} has {n}; "
                               "expected the same length: the file is inconsistent, export it "
                               "again")
            factors[kind] = _units_factor(ds, kind, ds_path)
        if scan.bad_step is not None:
            k, before, after = scan.bad_step
            how = "repeats" if after == before else "goes backwards"
            raise _Problem(f"the time stamp {how} at sample {k} ({before} -> {after} µs) in "
                           f"{t_path}; expected strictly increasing time stamps: repair or "
                           "export the file again")
        fs = _rate(rate_attrs, rate_name, rate_where)
        lazy = _Lazy(where, names, t_ds, data, factors, n, scan.first, scan.last,
                     cast(np.ndarray, scan.coarse), fs)
        return _Entry(sensor_id, label, lazy, None, first_us)
    except _Problem as problem:
        return _Entry(sensor_id, label, None, InputError(f"{who}: {problem}", path), first_us)


def _check_content(path: Path, entry: _Entry, origin: int | None = None) -> None:
    """Read every sample of a parsed sensor, block-wise: NaN/inf raise InputError.

    With ``origin`` (µs, the file's clock origin) the gyroscope is also checked for
    saturation (:class:`SaturationScan`).
    """
    lz = cast(_Lazy, entry.lazy)
    who = _describe(entry.sensor_id, entry.label)
    sat = SaturationScan() if origin is not None else None
    for kind in ("acc", "gyro", "mag"):
        if lz.data[kind] is None:
            continue
        count = 0
        first_bad = 0
        lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
        for a in range(0, lz.n, _SCAN):
            arr = lz.data_block(kind, a, min(lz.n, a + _SCAN))
            nonfinite = ~np.all(np.isfinite(arr), axis=1)
            c = int(nonfinite.sum())
            if c and not count:
                first_bad = a + int(np.argmax(nonfinite))
            count += c
            if kind == "gyro" and sat is not None and not count:
                sat.update(arr)
            if kind != "mag" and not count and len(arr):
                lo, hi = np.minimum(lo, arr.min(axis=0)), np.maximum(hi, arr.max(axis=0))
        if count:
            t_bad = int(lz.time_block(first_bad, first_bad + 1)[0])
            raise InputError(f"{who}: {lz.where}/{lz.names[kind]} has {count} NaN/inf "
                             f"sample(s), first at sample {first_bad} "
                             f"({(t_bad - lz.first_us) / 1e6:.3f} s after the sensor's first "
                             f"time stamp, {t_bad} µs); expected finite values: repair or drop "
                             "those samples", path)
        if kind != "mag":
            lz.ranges[kind] = (lo, hi)
    run = sat.result() if sat is not None else None
    if run is not None:
        t_run = (int(lz.time_block(run.start, run.start + 1)[0]) - cast(int, origin)) / 1e6
        more = (f"; {run.n_runs} runs, {run.n_samples} samples in all, at that value"
                if run.n_runs > 1 else "")
        raise InputError(
            f"gyroscope of {who} saturated at ±{run.value:.4g} rad/s "
            f"(±{math.degrees(run.value):.0f} deg/s, its {'xyz'[run.axis]} axis) for "
            f"{run.length} samples from t = {t_run:.3f} s{more}; the arm turned faster than "
            "the gyroscope's range, so the angles would be wrong from there on: record with a "
            "larger gyroscope range (e.g. ±2000 deg/s), or cut the recording before that time",
            path)


def _parse_v5(f: h5py.File, path: Path, file_size: int) -> list[_Entry]:
    grp = f.get("Sensors")
    if not isinstance(grp, h5py.Group):
        return []
    entries = []
    for sid in grp.keys():
        obj = grp[sid]
        where = f"/Sensors/{sid}"
        if not isinstance(obj, h5py.Group):
            raise InputError(f"{where} is a dataset; expected a sensor group with Accelerometer, "
                             "Gyroscope, Magnetometer, Time and Configuration", path)
        cfg = obj.get("Configuration")
        attrs: Any = cfg.attrs if isinstance(cfg, (h5py.Group, h5py.Dataset)) else {}
        label = _clean(_text(attrs["Label 0"])) if "Label 0" in attrs else ""
        entries.append(_parse_sensor(path, sid, label, obj, attrs, "Sample Rate",
                                     f"{where}/Configuration", _V5_NAMES, where, file_size))
    return entries


def _parse_v34(f: h5py.File, path: Path, file_size: int) -> list[_Entry]:
    if "CaseIdList" not in f.attrs:
        return []
    ids = _text_list(f.attrs["CaseIdList"])
    labels = _text_list(f.attrs["MonitorLabelList"]) if "MonitorLabelList" in f.attrs else []
    if labels and len(labels) != len(ids):
        raise InputError(f"CaseIdList has {len(ids)} entries but MonitorLabelList has "
                         f"{len(labels)}; expected one label per sensor: export the file again",
                         path)
    entries = []
    for i, sid in enumerate(ids):
        grp = f.get(sid) if sid else None
        if not isinstance(grp, h5py.Group):
            raise InputError(f"CaseIdList names sensor {sid!r} but the file has no group "
                             f"/{sid}; expected one group per sensor: export the file again",
                             path)
        label = labels[i] if labels else ""
        entries.append(_parse_sensor(path, sid, label, grp, grp.attrs, "SampleRate", f"/{sid}",
                                     _V34_NAMES, f"/{sid}", file_size))
    return entries


def _parse_entries(f: h5py.File, path: Path) -> list[_Entry]:
    """Every sensor of the open file ``f``; file-level problems raise InputError."""
    file_size = path.stat().st_size
    version = _format_version(f, path)
    if version is None:
        if "Sensors" in f:
            version = 5
        elif "CaseIdList" in f.attrs:
            version = 4
    if version == 5:
        entries = _parse_v5(f, path, file_size)
    elif version in (3, 4):
        entries = _parse_v34(f, path, file_size)
    else:
        entries = []
    if not entries:
        raise InputError("no sensors found (neither /Sensors/<id> groups of format 5 nor a "
                         "CaseIdList of formats 3/4); expected an Opal recording with at "
                         "least the two arm sensors", path)
    return entries


# --------------------------------------------------------------------------- saturation


@dataclass(frozen=True)
class SaturatedRun:
    """The first run of a saturated gyroscope axis (see :class:`SaturationScan`).

    axis: 0, 1, 2 (the sensor's x, y, z); start: sample index of the run's first sample;
    length: samples in that run; value: rad/s, the |value| held (the axis' largest);
    n_runs, n_samples: runs at that value on that axis, and their samples in all.
    """

    axis: int
    start: int
    length: int
    value: float
    n_runs: int
    n_samples: int


def equal_runs(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Runs of equal consecutive values in ``x`` (n,), n >= 1: (starts, lengths, values)."""
    change = np.flatnonzero(x[1:] != x[:-1]) + 1
    starts = np.concatenate([[0], change])
    lengths = np.diff(np.concatenate([starts, [x.shape[0]]]))
    return starts, lengths, x[starts]


class SaturationScan:
    """Find a saturated gyroscope, block by block (memory does not grow with the recording).

    The rule: on one axis, a run of at least ``min_run`` consecutive samples holding one and
    the same |value| >= ``min_abs`` rad/s, where that value is the largest |value| of the
    axis over everything scanned. A clipped sensor repeats its full-scale value exactly; a
    real, unclipped signal that fast never holds one value for several samples. Feed (n, 3)
    rad/s blocks in time order to :meth:`update`, then call :meth:`result`; the answer does
    not depend on the block sizes.
    """

    def __init__(self, min_run: int = SATURATION_MIN_RUN,
                 min_abs: float = SATURATION_MIN_RAD_S):
        self.min_run = int(min_run)
        self.min_abs = float(min_abs)
        self.offset = 0  # samples scanned so far
        self.max_abs = np.zeros(3)  # rad/s, the largest |value| per axis so far
        self._open: list[tuple[int, int, float] | None] = [None, None, None]
        # per axis: [value, start, length, n_runs, n_samples] of closed runs at the best value
        self._best: list[list | None] = [None, None, None]

    def _close(self, axis: int, starts: np.ndarray, lengths: np.ndarray,
               values: np.ndarray) -> None:
        ok = (lengths >= self.min_run) & (values >= self.min_abs)
        if not ok.any():
            return
        starts, lengths, values = starts[ok], lengths[ok], values[ok]
        top = float(values.max())
        at = values == top
        first = int(np.argmax(at))
        best = self._best[axis]
        if best is None or top > best[0]:
            self._best[axis] = [top, int(starts[first]), int(lengths[first]), int(at.sum()),
                                int(lengths[at].sum())]
        elif top == best[0]:
            best[3] += int(at.sum())
            best[4] += int(lengths[at].sum())

    def update(self, gyro: np.ndarray) -> None:
        """Scan the next block: gyro (n, 3) rad/s, finite."""
        g = np.asarray(gyro, dtype=float)
        if g.shape[0] == 0:
            return
        for axis in range(3):
            x = np.abs(g[:, axis])
            starts, lengths, values = equal_runs(x)
            starts = starts + self.offset
            held = self._open[axis]
            if held is not None:
                if values[0] == held[2]:
                    starts[0] = held[0]
                    lengths[0] += held[1]
                else:
                    self._close(axis, np.array([held[0]]), np.array([held[1]]),
                                np.array([held[2]]))
            self._close(axis, starts[:-1], lengths[:-1], values[:-1])
            self._open[axis] = (int(starts[-1]), int(lengths[-1]), float(values[-1]))
            self.max_abs[axis] = max(self.max_abs[axis], float(x.max()))
        self.offset += g.shape[0]

    def result(self) -> SaturatedRun | None:
        """The earliest saturated run over the three axes, or None (closes open runs)."""
        for axis in range(3):
            held = self._open[axis]
            if held is not None:
                self._close(axis, np.array([held[0]]), np.array([held[1]]),
                            np.array([held[2]]))
                self._open[axis] = None
        found = [SaturatedRun(axis, b[1], b[2], b[0], b[3], b[4])
                 for axis, b in enumerate(self._best)
                 if b is not None and b[0] == self.max_abs[axis]]
        return min(found, key=lambda r: (r.start, r.axis)) if found else None


def find_saturation(gyro: np.ndarray, min_run: int = SATURATION_MIN_RUN,
                    min_abs: float = SATURATION_MIN_RAD_S) -> SaturatedRun | None:
    """The saturated run of ``gyro`` (n, 3) rad/s by the rule of :class:`SaturationScan`."""
    scan = SaturationScan(min_run, min_abs)
    scan.update(gyro)
    return scan.result()


# --------------------------------------------------------------------------- public readers


def read_raw_sensors(path: str | os.PathLike) -> list[RawSensor]:
    """Every sensor in an Opal HDF5 file (formats 3, 4, 5), as stored, in SI units.

    Raises :class:`InputError` (naming ``path``) for any problem in any sensor.
    """
    p = Path(path)
    with _open_h5(p) as f:
        entries = _parse_entries(f, p)
        for e in entries:
            if e.error is not None:
                raise e.error
            _check_content(p, e)
        out = []
        for e in entries:
            lz = cast(_Lazy, e.lazy)
            t = lz.time_block(0, lz.n).astype(np.uint64)
            data = {k: lz.data_block(k, 0, lz.n) if lz.data[k] is not None else None
                    for k in ("acc", "gyro", "mag")}
            out.append(RawSensor(e.sensor_id, e.label, lz.fs, t, cast(np.ndarray, data["acc"]),
                                 cast(np.ndarray, data["gyro"]), data["mag"]))
    return out


@dataclass(frozen=True)
class SensorSummary:
    """What a file says of one sensor, without reading its readings (``armtrack info``).

    sensor_id, label: as in :class:`RawSensor`; n: samples; fs: the nominal ``Sample Rate``,
    Hz; first_us / last_us: its first and last time stamp, µs since the epoch; has_mag:
    whether it has magnetometer data; problem: the one-line error that makes it unusable
    (then n, fs and the stamps may be None).
    """

    sensor_id: str
    label: str
    n: int | None
    fs: float | None
    first_us: int | None
    last_us: int | None
    has_mag: bool
    problem: str | None = None

    def matches(self, key: str) -> bool:
        """Whether ``key`` (a config label or id) names this sensor, as :func:`find_sensor`
        matches (label: case, space and NUL-insensitive; or the id)."""
        return (_norm_label(self.label) == _norm_label(str(key))
                or self.sensor_id.strip().casefold() == str(key).strip().casefold())


def sensor_summaries(path: str | os.PathLike) -> tuple[int | None, list[SensorSummary]]:
    """The file's format version (None when it does not say) and a summary of every sensor.

    Only time stamps and layout are read. A sensor that cannot be used gets its problem in
    ``problem``; a file that cannot be read at all (not HDF5, no sensors) raises
    :class:`InputError` naming ``path``.
    """
    p = Path(path)
    out = []
    with _open_h5(p) as f:
        version = _format_version(f, p)
        for e in _parse_entries(f, p):
            if e.lazy is None:
                msg = e.error.message if e.error is not None else "unreadable"
                out.append(SensorSummary(e.sensor_id, e.label, None, None, None, None, False,
                                         msg))
                continue
            lz = e.lazy
            out.append(SensorSummary(e.sensor_id, e.label, int(lz.n), float(lz.fs),
                                     int(lz.first_us), int(lz.last_us),
                                     lz.data.get("mag") is not None))
    return version, out


def find_sensor(sensors: Sequence[RawSensor], key: str, *,
                path: str | os.PathLike | None = None) -> RawSensor:
    """The sensor whose label (case, space and NUL-insensitive) or id equals ``key``.

    Labels are tried first, then ids. No match, or a label two sensors share, raises
    :class:`InputError` (naming ``path`` when given).
    """
    wanted = _norm_label(str(key))
    by_label = [s for s in sensors if _norm_label(s.label) == wanted]
    if len(by_label) == 1:
        return by_label[0]
    if len(by_label) > 1:
        ids = ", ".join(f"'{s.sensor_id}'" for s in by_label)
        raise InputError(f"duplicate label '{_clean(str(key))}': sensors {ids} all carry it; "
                         "use the sensor id (one of "
                         f"{ids}) as the label in the config instead", path)
    by_id = [s for s in sensors if s.sensor_id.strip().casefold() == str(key).strip().casefold()]
    if len(by_id) == 1:
        return by_id[0]
    found = ", ".join(f"'{s.label or '(no label)'}' (id {s.sensor_id})" for s in sensors)
    other = _OTHER_ARM_LABEL.get(wanted)
    if other is not None and any(_norm_label(s.label) == _norm_label(other[1])
                                 for s in sensors):
        # the file holds the other arm's default label: the config is for the wrong arm, and
        # renaming the label alone would track that arm with this one's mountings and axes
        this = "left" if other[0] == "right" else "right"
        raise OtherArmError(f"no sensor labelled '{_clean(str(key))}', but there is "
                         f"'{other[1]}' (labels found: {found}): if the sensors are on the "
                         f"{other[0]} arm, use a {other[0]}-arm config ([arm] side = "
                         f"\"{other[0]}\", as in {_SIDE_CONFIG[other[0]]}); changing only the "
                         f"label would keep the {this} arm's mountings, positions and axes",
                         path)
    raise InputError(f"no sensor labelled '{_clean(str(key))}'; labels found: {found}; set "
                     "the sensor's label in the config ([sensors.upper_arm] / "
                     "[sensors.forearm] label) to one of these labels or ids", path)


# the built-in label of each arm sensor (config.default_dict) -> (the other arm's side, its
# label for the same sensor)
_OTHER_ARM_LABEL = {
    _norm_label("Right Upper Arm"): ("left", "Left Upper Arm"),
    _norm_label("Right Wrist"): ("left", "Left Wrist"),
    _norm_label("Left Upper Arm"): ("right", "Right Upper Arm"),
    _norm_label("Left Wrist"): ("right", "Right Wrist"),
}
_SIDE_CONFIG = {"right": "configs/default.toml", "left": "configs/left.toml"}


def file_identity(path: str | os.PathLike) -> dict[str, Any]:
    """{"path": absolute path, "name", "size_bytes", "sha256"}; hashed in 1 MiB blocks."""
    p = Path(path)
    digest = hashlib.sha256()
    try:
        size = p.stat().st_size
        with open(p, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                digest.update(block)
    except OSError as exc:
        raise InputError(f"cannot read the file ({_first_line(exc)}); check the path and its "
                         "permissions", p) from exc
    return {"path": os.path.abspath(p), "name": p.name, "size_bytes": int(size),
            "sha256": digest.hexdigest()}


def read_annotations(path: str | os.PathLike) -> list[tuple[float, str]]:
    """(time_s, text) of every entry of the file's ``/Annotations`` dataset; [] if it has none.

    time_s is on the clock of :func:`read_recording`: seconds since the earliest time stamp
    of any sensor in the file.
    """
    p = Path(path)
    with _open_h5(p) as f:
        entries = _parse_entries(f, p)
        firsts = [e.first_us for e in entries if e.first_us is not None]
        if "Annotations" not in f:
            return []
        ds = f["Annotations"]
        names = ds.dtype.names if isinstance(ds, h5py.Dataset) else None
        if not names or "Time" not in names or "Annotation" not in names or ds.ndim != 1:
            raise InputError("/Annotations is not a 1-D table with fields 'Time' (uint64 µs) "
                             "and 'Annotation' (text); fix or remove it", p)
        if ds.size * ds.dtype.itemsize > max(1 << 28, 1000 * p.stat().st_size):
            raise OverflowError(f"/Annotations claims {ds.size} rows")
        rows = ds[()]
        times = np.asarray(rows["Time"])
        if times.dtype.kind not in "iu":
            raise InputError(f"/Annotations 'Time' holds {times.dtype} values; expected integer "
                             "µs since the Unix epoch", p)
        texts = [_text(v).replace("\x00", " ").strip() for v in rows["Annotation"]]
    if not firsts:
        raise InputError("no sensor has a readable time stamp, so annotation times have no "
                         "clock origin; expected at least one sensor with samples", p)
    origin = min(firsts)
    return [((int(t) - origin) / 1e6, s) for t, s in zip(times.tolist(), texts, strict=True)]


# --------------------------------------------------------------------------- alignment


def _sample_period_us(lz: _Lazy) -> float:
    """µs per sample of one sensor's stamps (N >= 2), robust to gaps; read block-wise.

    A first estimate is the median of k-sample spans (k = min(100, N // 4)), found exactly from
    the counts of the span values; it is refined by a least-squares fit of the stamps against
    their sample indices (gaps skip indices), which averages out clocks that alternate
    7812/7813 µs. Sums are taken per block of ``_SCAN`` samples and added exactly
    (``math.fsum``), so the result does not depend on how the caller reads the file.
    """
    n = lz.n
    k = max(1, min(100, n // 4))
    values = np.empty(0, np.int64)
    counts = np.empty(0, np.int64)
    for a in range(0, n - k, _SCAN):
        b = min(n - k, a + _SCAN)
        t = lz.time_block(a, b + k)
        u, c = np.unique(t[k:] - t[:-k], return_counts=True)
        values, inverse = np.unique(np.concatenate([values, u]), return_inverse=True)
        counts = np.bincount(inverse, weights=np.concatenate([counts, c]).astype(np.float64),
                             minlength=values.size).round().astype(np.int64)
    m = n - k
    cum = np.cumsum(counts)

    def nth(i: int) -> float:  # the i-th smallest span (0-based)
        return float(values[int(np.searchsorted(cum, i, side="right"))])

    median = nth(m // 2) if m % 2 else (nth(m // 2 - 1) + nth(m // 2)) / 2.0
    dt0 = median / k
    t0 = lz.first_us
    s_idx = s_rel = 0
    for a in range(0, n, _SCAN):
        rel_us = lz.time_block(a, min(n, a + _SCAN)) - t0
        s_idx += int(np.rint(rel_us.astype(np.float64) / dt0).sum())
        s_rel += int(rel_us.sum())
    mean_idx, mean_rel = s_idx / n, s_rel / n
    var_parts, cov_parts = [], []
    for a in range(0, n, _SCAN):
        rel = (lz.time_block(a, min(n, a + _SCAN)) - t0).astype(np.float64)
        di = np.rint(rel / dt0) - mean_idx
        var_parts.append(float(di @ di))
        cov_parts.append(float(di @ (rel - mean_rel)))
    var = math.fsum(var_parts)
    if var > 0:
        slope = math.fsum(cov_parts) / var
        if math.isfinite(slope) and slope > 0 and abs(slope / dt0 - 1.0) < 0.01:
            return slope
    return dt0


def _first_true(lz: _Lazy, pred) -> int:
    """The smallest sample index i with pred(stamps)[i] True, or n; ``pred`` maps (m,) int64
    µs to (m,) bool and must be monotone (False... then True) along the stamps. Reads at most
    one block of _COARSE stamps, found from the coarse index."""
    m = pred(lz.coarse)
    c = int(np.argmax(m)) if m.any() else lz.coarse.size
    if c == 0:
        return 0
    lo = (c - 1) * _COARSE + 1
    hi = min(c * _COARSE, lz.n)  # pred holds at c * _COARSE (if that sample exists)
    if lo >= hi:
        return hi
    mm = pred(lz.time_block(lo, hi))
    return lo + (int(np.argmax(mm)) if mm.any() else hi - lo)


@dataclass
class _Arm:
    """One arm sensor on the grid: placed sample by sample (``exact``) or interpolated."""

    name: str  # "upper_arm" | "forearm"
    label: str
    sensor_id: str
    lazy: _Lazy
    exact: bool


def _placement_is_exact(path: Path, arm_name: str, label: str, lz: _Lazy, first: int,
                        origin: int, dt: float, n: int) -> bool:
    """True when every sample on the grid t = first + k dt (k < n) lies within 0.25 sample of
    its slot (it is then placed there exactly, else the sensor is linearly interpolated onto
    the grid). Raises InputError when two samples would share a slot."""
    resid_max = -1.0
    dup: int | None = None
    prev: int | None = None
    for a in range(0, lz.n, _SCAN):
        pos = (lz.time_block(a, min(lz.n, a + _SCAN)) - first) / dt
        idx = np.rint(pos)
        keep = (idx >= 0) & (idx < n)
        if not keep.any():
            continue
        resid_max = max(resid_max, float(np.abs(pos - idx)[keep].max()))
        slots = idx[keep].astype(np.int64)
        if dup is None:
            same = np.flatnonzero(np.diff(slots) == 0)
            if prev is not None and int(slots[0]) == prev:
                dup = prev
            elif same.size:
                dup = int(slots[same[0]])
        prev = int(slots[-1])
    exact = 0.0 <= resid_max < 0.25
    if exact and dup is not None:
        at = ((first - origin) + dup * dt) / 1e6
        raise InputError(f"two samples of the {arm_name} sensor '{label}' fall on one sample "
                         f"slot at time_s {at:.6f} (time stamps repeated or irregular); "
                         "expected one sample per period: repair the Time dataset", path)
    return exact


def _fill_gaps(arrays: list[np.ndarray], missing: np.ndarray, time_s: np.ndarray, name: str,
               max_bridge: int) -> list[Gap]:
    """Bridge runs of <= max_bridge missing slots linearly (in place); report every run."""
    n = missing.shape[0]
    edges = np.diff(np.concatenate([[0], missing.astype(np.int8), [0]]))
    starts = np.flatnonzero(edges == 1)
    stops = np.flatnonzero(edges == -1)
    gaps = []
    for a, b in zip(starts.tolist(), stops.tolist(), strict=True):
        length = b - a
        bridged = length <= max_bridge and a > 0 and b < n
        if bridged:
            w = (np.arange(1, length + 1, dtype=np.float64) / (length + 1))[:, None]
            for arr in arrays:
                arr[a:b] = arr[a - 1] + (arr[b] - arr[a - 1]) * w
        gaps.append(Gap(name, float(time_s[a]), float(time_s[b - 1]), length, bridged))
    return gaps


class RecordingStream:
    """An open Opal recording: the two arm sensors on one common time base, read in blocks.

    Made by :func:`open_recording`, which has already checked the whole file (layout, time
    stamps, NaN/inf, gyroscope saturation), so reading a block raises only for a file that
    changes or breaks while open. Block ``[a, b)`` holds exactly the rows ``a:b`` of
    :func:`read_recording` (gaps are bridged the same way, also across block edges); memory
    is proportional to the block, not to the recording (a coarse index of every
    ``_COARSE``-th time stamp locates blocks in the file).

    n: samples on the common time base; fs: nominal sample rate, Hz; dt: s, the measured
    sample period; source: the file name; identity: :func:`file_identity` (computed on first
    use); gaps: every :class:`~armtrack.recording.Gap` of the recording. Use it as a context
    manager (or call :meth:`close`).
    """

    def __init__(self, path: Path, file: h5py.File, arms: tuple[_Arm, _Arm], origin: int,
                 first: int, dt_us: float, n: int, fs: float, max_bridge: int,
                 identity: dict[str, Any] | None = None, trunk: _Arm | None = None):
        self.path = path
        self._file = file
        self._arms = arms
        self._trunk = trunk  # the optional trunk sensor, on the arms' grid
        self._origin = origin
        self._first = first
        self.dt_us = dt_us  # µs, the sample period of the common time base
        self.n = n
        self.fs = fs
        self.dt = dt_us / 1e6
        self.max_bridge = max_bridge
        self.source = str(path)
        self._identity = identity
        # written by armtrack simulate without white noise (see SIMULATION_ATTR)
        self.noise_free_simulation = _text_or_none(file.attrs.get(SIMULATION_ATTR)) \
            == SIMULATION_NOISE_FREE
        self._gaps: list[tuple[int, int, Gap]] = self._scan_gaps()
        self.gaps: tuple[Gap, ...] = tuple(g for _, _, g in self._gaps)

    # -- context manager -----------------------------------------------------------------
    def __enter__(self) -> RecordingStream:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Close the HDF5 file (blocks can no longer be read)."""
        with contextlib.suppress(Exception):
            self._file.close()

    def __len__(self) -> int:
        return self.n

    @property
    def duration_s(self) -> float:
        return float(self.n * self.dt)

    @property
    def identity(self) -> dict[str, Any]:
        """{"path", "name", "size_bytes", "sha256"} of the file (hashed once, on first use)."""
        if self._identity is None:
            self._identity = file_identity(self.path)
        return self._identity

    @property
    def labels(self) -> dict[str, tuple[str, str]]:
        """{"upper_arm": (label, sensor id), "forearm": (label, sensor id)} and "thorax" when
        the file has the trunk sensor that was asked for."""
        arms = self._arms + ((self._trunk,) if self._trunk is not None else ())
        return {a.name: (a.label, a.sensor_id) for a in arms}

    def axis_ranges(self) -> dict[str, dict[str, Any]]:
        """:func:`armtrack.calibration.axis_ranges` of the two arm sensors, from the check
        that read every sample when the file was opened (over each sensor's own samples,
        also any outside the arms' overlap); no sample is read again."""
        return {a.name: {"label": a.label, "sensor_id": a.sensor_id, **a.lazy.ranges}
                for a in self._arms}

    # -- reading -------------------------------------------------------------------------
    def time_s_block(self, a: int, b: int) -> np.ndarray:
        """(b - a,) s since the file's earliest time stamp, of the common samples [a, b)."""
        return ((self._first - self._origin) + np.arange(a, b, dtype=np.float64)
                * self.dt_us) / 1e6

    def block(self, a: int, b: int) -> Recording:
        """Samples [a, b) of the common time base as a :class:`Recording` (0 <= a <= b <= n).

        ``gaps`` lists the recording's gaps that overlap the block (whole, as in
        :func:`read_recording`).
        """
        a, b = int(a), int(b)
        if not 0 <= a <= b <= self.n:
            raise ValueError(f"block [{a}, {b}) is not within [0, {self.n})")
        margin = self.max_bridge + 1  # a bridged gap needs its neighbours on both sides
        wa, wb = max(0, a - margin), min(self.n, b + margin)
        time_w = self.time_s_block(wa, wb)
        cut = slice(a - wa, b - wa)
        sensors = {}
        with _guard(self.path):
            for arm in self._arms:
                arrays, missing = self._placed(arm, wa, wb, values=True)
                _fill_gaps(arrays, missing, time_w, arm.name, self.max_bridge)
                sensors[arm.name] = SensorData(arm.label, arm.sensor_id, arrays[0][cut],
                                               arrays[1][cut],
                                               arrays[2][cut] if len(arrays) > 2 else None)
            if self._trunk is not None:
                # the trunk sensor's short gaps are bridged like the arms'; longer ones stay
                # NaN (the thorax is then held still) and are not listed in ``gaps``
                arrays, missing = self._placed(self._trunk, wa, wb, values=True)
                _fill_gaps(arrays[:2], missing, time_w, "thorax", self.max_bridge)
                sensors["thorax"] = SensorData(self._trunk.label, self._trunk.sensor_id,
                                               arrays[0][cut], arrays[1][cut], None)
        gaps = tuple(g for s, e, g in self._gaps if s < b and e > a)
        return Recording(time_s=time_w[cut], fs=self.fs, upper_arm=sensors["upper_arm"],
                         forearm=sensors["forearm"], dt=self.dt, source=self.source,
                         identity=self.identity, gaps=gaps, thorax=sensors.get("thorax"),
                         noise_free_simulation=self.noise_free_simulation)

    def blocks(self, size: int, start: int = 0) -> Iterator[Recording]:
        """Consecutive blocks of ``size`` samples (the last may be shorter), from ``start``."""
        if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or size < 1:
            raise UsageError(f"block size must be an integer >= 1, got {size!r}")
        for a in range(int(start), self.n, int(size)):
            yield self.block(a, min(self.n, a + int(size)))

    def read(self) -> Recording:
        """The whole recording in one block (what :func:`read_recording` returns)."""
        return self.block(0, self.n)

    # -- internals -----------------------------------------------------------------------
    def _sample_range(self, arm: _Arm, a: int, b: int) -> tuple[int, int]:
        """Indices [i0, i1) of the sensor's samples that make grid slots [a, b), a < b."""
        lz, first, dt = arm.lazy, self._first, self.dt_us
        if arm.exact:
            def slot_at_least(k: int):
                return lambda t: np.rint((t - first) / dt) >= k
            return _first_true(lz, slot_at_least(a)), _first_true(lz, slot_at_least(b))
        # interpolation: from the sample at or before the first grid time to the one after
        # the last (np.interp then sees the same neighbours as over the whole file)
        g_a = float(a) * dt
        g_last = float(b - 1) * dt
        ja = _first_true(lz, lambda t: (t - first).astype(np.float64) > g_a)
        jl = _first_true(lz, lambda t: (t - first).astype(np.float64) > g_last)
        return max(ja - 1, 0), min(jl, lz.n - 1) + 1

    def _placed(self, arm: _Arm, a: int, b: int,
                values: bool) -> tuple[list[np.ndarray], np.ndarray]:
        """acc, gyro (and mag) of ``arm`` on grid slots [a, b), NaN where missing, and the
        (b - a,) missing mask; gaps not bridged yet. ``values=False``: the mask only."""
        m = b - a
        lz = arm.lazy
        kinds = ["acc", "gyro"] + (["mag"] if lz.data["mag"] is not None else [])
        if m == 0:
            return [np.empty((0, 3)) for _ in kinds], np.zeros(0, dtype=bool)
        i0, i1 = self._sample_range(arm, a, b)
        first, dt = self._first, self.dt_us
        if arm.exact:
            slots = np.rint((lz.time_block(i0, i1) - first) / dt).astype(np.int64) - a
            missing = np.ones(m, dtype=bool)
            missing[slots] = False
            out = []
            if values:
                for kind in kinds:
                    arr = np.full((m, 3), np.nan)
                    arr[slots] = lz.data_block(kind, i0, i1)
                    out.append(arr)
            return out, missing
        g = np.arange(a, b) * dt
        tf = (lz.time_block(i0, i1) - first).astype(np.float64)
        last = lz.n - 1
        j = np.searchsorted(tf, g, side="right") + i0
        lo = np.clip(j - 1, 0, last) - i0
        hi = np.clip(j, 0, last) - i0
        on_sample = np.minimum(np.abs(g - tf[lo]), np.abs(tf[hi] - g)) <= 1e-3 * dt
        t_first = float(lz.first_us - first)
        t_last = float(lz.last_us - first)
        missing = ((tf[hi] - tf[lo] > 1.5 * dt) & ~on_sample) | (g < t_first - 0.5 * dt) \
            | (g > t_last + 0.5 * dt)
        out = []
        if values:
            for kind in kinds:
                d = lz.data_block(kind, i0, i1)
                arr = np.column_stack([np.interp(g, tf, d[:, c]) for c in range(3)])
                arr[missing] = np.nan
                out.append(arr)
        return out, missing

    def _scan_gaps(self) -> list[tuple[int, int, Gap]]:
        """Every run of missing slots of both sensors, block-wise: (start, stop, Gap)."""
        found = []
        n = self.n
        with _guard(self.path):
            for arm in self._arms:
                runs: list[tuple[int, int]] = []
                open_start: int | None = None
                for a in range(0, n, _SCAN):
                    b = min(n, a + _SCAN)
                    _, missing = self._placed(arm, a, b, values=False)
                    edges = np.diff(np.concatenate([[0], missing.astype(np.int8), [0]]))
                    starts = (np.flatnonzero(edges == 1) + a).tolist()
                    stops = (np.flatnonzero(edges == -1) + a).tolist()
                    if open_start is not None:
                        if starts and starts[0] == a:
                            starts[0] = open_start
                        else:
                            runs.append((open_start, a))
                        open_start = None
                    if stops and stops[-1] == b and b < n:
                        open_start = starts.pop()
                        stops.pop()
                    runs += zip(starts, stops, strict=True)
                for s, e in runs:
                    length = e - s
                    t = self.time_s_block(s, s + 1)[0], self.time_s_block(e - 1, e)[0]
                    bridged = length <= self.max_bridge and s > 0 and e < n
                    found.append((s, e, Gap(arm.name, float(t[0]), float(t[1]), length,
                                            bridged)))
        found.sort(key=lambda x: (x[2].start_s, x[2].sensor))
        return found


def _check_bridge(max_bridge_samples: Any) -> int:
    if isinstance(max_bridge_samples, bool) or not isinstance(max_bridge_samples,
                                                              (int, np.integer)) \
            or max_bridge_samples < 0:
        raise UsageError(f"max_bridge_samples must be an integer >= 0, got "
                         f"{max_bridge_samples!r}")
    return int(max_bridge_samples)


def open_recording(path: str | os.PathLike, upper_arm_label: str, forearm_label: str, *,
                   max_bridge_samples: int = 5, identity: dict[str, Any] | None = None,
                   thorax_label: str | None = None) -> RecordingStream:
    """Check an Opal file and open its two arm sensors for block-wise reading.

    The whole file is checked first, block by block (layout, units, time stamps, NaN/inf,
    gyroscope saturation: every problem :func:`read_recording` reports), so a caller learns
    of a bad file before it starts work; see :class:`RecordingStream` for the time base and
    :func:`read_recording` for the alignment rules. ``identity``: a precomputed
    :func:`file_identity` of the file (saves hashing it twice). ``thorax_label``: the trunk
    sensor's label or id; when the file has such a sensor it is read too (on the arms' time
    base, ``Recording.thorax``), when it has none that is not an error. Raises
    :class:`InputError` naming the file.
    """
    bridge = _check_bridge(max_bridge_samples)
    p = Path(path)
    f = _open_file(p)
    try:
        with _guard(p):
            return _make_stream(p, f, upper_arm_label, forearm_label, bridge, identity,
                                thorax_label)
    except BaseException:
        f.close()
        raise


def _make_stream(p: Path, f: h5py.File, upper_arm_label: str, forearm_label: str,
                 bridge: int, identity: dict[str, Any] | None,
                 thorax_label: str | None = None) -> RecordingStream:
    entries = _parse_entries(f, p)
    ua_e = find_sensor(entries, upper_arm_label, path=p)  # type: ignore[arg-type]
    fa_e = find_sensor(entries, forearm_label, path=p)  # type: ignore[arg-type]
    if ua_e is fa_e:
        raise InputError(f"the upper-arm label '{upper_arm_label}' and the forearm label "
                         f"'{forearm_label}' both select {_describe(ua_e.sensor_id, ua_e.label)};"
                         " expected two different sensors: fix the labels in the config", p)
    for e in (ua_e, fa_e):
        if e.error is not None:
            raise e.error
        # a sensor without an error has a first stamp, so the clock origin is defined
        origin = min(x.first_us for x in entries if x.first_us is not None)
        _check_content(p, e, origin)
    ua = cast(_Lazy, ua_e.lazy)  # entries without an error carry their datasets
    fa = cast(_Lazy, fa_e.lazy)
    if not math.isclose(ua.fs, fa.fs, rel_tol=1e-9):
        raise InputError(f"the upper-arm sensor '{ua_e.label}' records at {ua.fs:g} Hz but the "
                         f"forearm sensor '{fa_e.label}' at {fa.fs:g} Hz; expected one Sample "
                         "Rate for both: record both sensors at the same rate", p)

    def span(lz: _Lazy) -> str:
        return f"{(lz.first_us - origin) / 1e6:.3f}-{(lz.last_us - origin) / 1e6:.3f} s"

    first = max(ua.first_us, fa.first_us)
    last = min(ua.last_us, fa.last_us)
    spans = (f"upper arm '{ua_e.label}' covers {span(ua)}, forearm '{fa_e.label}' covers "
             f"{span(fa)} (s since the file's earliest time stamp)")
    if last < first:
        raise InputError(f"the arm sensors never overlap in time: {spans}; expected "
                         "simultaneous recordings: check that both sensors belong to this trial",
                         p)
    longer = ua if ua.n >= fa.n else fa
    if longer.n < 2:
        raise InputError(f"the arm sensors hold a single sample ({spans}); expected a recording "
                         "of at least 2 samples", p)
    dt = _sample_period_us(longer)
    stamp_rate = 1e6 / dt
    if abs(stamp_rate / ua.fs - 1.0) > 0.05:
        raise InputError(f"the time stamps advance {dt:.1f} µs per sample ({stamp_rate:.4g} Hz) "
                         f"but the Sample Rate is {ua.fs:g} Hz; expected Time in µs since the "
                         "Unix epoch: check the Time units and the Sample Rate", p)
    n = int(math.floor((last - first) / dt + 0.25)) + 1
    if n < 2:
        raise InputError(f"the arm sensors overlap for only {n} sample: {spans}; expected an "
                         "overlap of at least 2 samples", p)
    if n > 10 * max(ua.n, fa.n) + 1000:
        raise InputError(f"the overlap spans {n} sample periods but the sensors hold only "
                         f"{ua.n} and {fa.n} samples ({spans}); the time "
                         "stamps are corrupt: repair the Time datasets", p)
    arms = []
    for name, e in (("upper_arm", ua_e), ("forearm", fa_e)):
        lz = cast(_Lazy, e.lazy)
        exact = _placement_is_exact(p, name.replace("_", "-"), e.label, lz, first, origin, dt, n)
        arms.append(_Arm(name, e.label, e.sensor_id, lz, exact))
    trunk = None
    tr_e = _find_optional(entries, thorax_label) if thorax_label else None
    if tr_e is not None and tr_e is not ua_e and tr_e is not fa_e:
        if tr_e.error is not None:
            raise tr_e.error
        _check_content(p, tr_e, origin)
        lz = cast(_Lazy, tr_e.lazy)
        if not math.isclose(lz.fs, ua.fs, rel_tol=1e-9):
            raise InputError(f"the trunk sensor '{tr_e.label}' records at {lz.fs:g} Hz but the "
                             f"arm sensors at {ua.fs:g} Hz; expected one Sample Rate: record "
                             "all sensors at the same rate, or set [filter] trunk_sensor = "
                             "false", p)
        exact = _placement_is_exact(p, "trunk", tr_e.label, lz, first, origin, dt, n)
        trunk = _Arm("thorax", tr_e.label, tr_e.sensor_id, lz, exact)
    return RecordingStream(p, f, (arms[0], arms[1]), origin, first, dt, n, float(ua.fs),
                           bridge, identity, trunk)


def _find_optional(entries: Sequence[Any], key: str) -> Any:
    """The entry ``find_sensor`` would select for ``key``, or None when none matches."""
    try:
        return find_sensor(entries, key)
    except InputError:
        return None


def read_recording(path: str | os.PathLike, upper_arm_label: str, forearm_label: str, *,
                   max_bridge_samples: int = 5, thorax_label: str | None = None) -> Recording:
    """The two arm sensors of an Opal file on one common time base.

    The time base covers the overlap of the two sensors (later first stamp to earlier last
    stamp) with the sample period measured from the time stamps; ``time_s`` (N,) counts
    seconds from the earliest time stamp of any sensor in the file. A sensor whose stamps all
    lie within 0.25 sample of the grid is placed on it sample by sample; otherwise it is
    linearly interpolated, and grid points in a hole of its stamps (> 1.5 periods) are
    missing. Missing samples: runs of at most ``max_bridge_samples`` are linearly
    interpolated, longer runs stay NaN; all are listed in ``Recording.gaps``. Arrays are
    (N, 3), SI units (see :class:`RawSensor`). This is :func:`open_recording` read in one
    block; a gyroscope that saturates (see :class:`SaturationScan`) is an InputError.
    """
    with open_recording(path, upper_arm_label, forearm_label,
                        max_bridge_samples=max_bridge_samples,
                        thorax_label=thorax_label) as stream:
        return stream.read()


# --------------------------------------------------------------------------- writer


def _styled_ids(sensors: Sequence[RawSensor], id_style: str) -> list[str]:
    if id_style not in ("as-is", "xi", "numeric"):
        raise UsageError(f"id_style must be 'as-is', 'xi' or 'numeric', got {id_style!r}")
    ids = []
    for i, s in enumerate(sensors):
        sid = str(s.sensor_id)
        if id_style != "as-is":
            m = re.fullmatch(r"(?:XI-)?(\d+)", sid.strip())
            number = int(m.group(1)) if m else 10000 + i
            sid = f"XI-{number:06d}" if id_style == "xi" else str(number)
        if not sid or "/" in sid or sid in (".", ".."):
            raise UsageError(f"sensor id {sid!r} cannot name an HDF5 group")
        ids.append(sid)
    if len(set(ids)) != len(ids):
        raise UsageError(f"sensor ids must be unique, got {ids}")
    return ids


def _bytes_array(texts: Sequence[str]) -> np.ndarray:
    encoded = [t.encode("utf-8") for t in texts]
    width = max([len(b) for b in encoded] + [1])
    return np.array(encoded, dtype=f"S{width}")


def write_opal(path: str | os.PathLike, sensors: Sequence[RawSensor], *, version: int = 5,
               id_style: str = "as-is", units: dict[str, str] | None = None,
               annotations: Sequence[tuple[int, str]] | None = None,
               attrs: dict[str, str] | None = None) -> None:
    """Write ``sensors`` as an Opal-style HDF5 file, atomically.

    version: 5 (``/Sensors/<id>/...``, plus the root attributes CaseIdList/MonitorLabelList
    the real files carry) or 3/4 (``/<CaseID>/...``). id_style: "as-is" (``sensor_id``),
    "xi" (``XI-010284``) or "numeric" (``10284``), built from the digits of the id.
    units: {"acc" | "gyro" | "mag" | "time": text} written verbatim as the ``Units`` attribute
    of that dataset in every sensor; arrays are written as given (no conversion and no
    validation, so tests can build bad files). annotations: [(time_us, text), ...] written as
    the compound ``/Annotations`` dataset (fields ``Time``, ``Sensor ID``, ``Annotation``).
    Time is written as uint64 when integer, arrays of floats as float64. attrs: more root
    attributes, as text (e.g. :data:`SIMULATION_ATTR`).
    """
    if version not in (3, 4, 5):
        raise UsageError(f"version must be 3, 4 or 5, got {version!r}")
    units = dict(units or {})
    unknown = set(units) - {"acc", "gyro", "mag", "time"}
    if unknown:
        raise UsageError(f"units keys must be acc, gyro, mag or time, got {sorted(unknown)}")
    ids = _styled_ids(sensors, id_style)
    names = _V5_NAMES if version == 5 else _V34_NAMES

    def as_written(x: Any, kind: str) -> np.ndarray:
        a = np.asarray(x)
        if kind == "time" and a.dtype.kind in "iu":
            return a.astype(np.uint64)
        if kind != "time" and a.dtype.kind in "iuf":
            return a.astype(np.float64)
        return a

    with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
        f.attrs["FileFormatVersion"] = np.int32(version)
        f.attrs["CaseIdList"] = _bytes_array(ids)
        f.attrs["MonitorLabelList"] = _bytes_array([s.label for s in sensors])
        for k, v in (attrs or {}).items():
            f.attrs[k] = np.bytes_(str(v).encode("utf-8"))
        for sid, s in zip(ids, sensors, strict=True):
            if version == 5:
                grp = f.create_group(f"Sensors/{sid}")
                cfg = grp.create_group("Configuration")
                cfg.attrs["Label 0"] = np.bytes_(s.label.encode("utf-8"))
                cfg.attrs["Sample Rate"] = np.float64(s.fs)
            else:
                grp = f.create_group(sid)
                grp.attrs["SampleRate"] = np.float64(s.fs)
            values = {"time": s.time_us, "acc": s.acc, "gyro": s.gyro, "mag": s.mag}
            for kind, value in values.items():
                if value is None:
                    continue
                ds = grp.create_dataset(names[kind], data=as_written(value, kind))
                if kind in units:
                    ds.attrs["Units"] = np.bytes_(units[kind].encode("utf-8"))
        if annotations:
            texts = [str(text).encode("utf-8") for _, text in annotations]
            width = max([len(b) for b in texts] + [1])
            dtype = np.dtype([("Time", "<u8"), ("Sensor ID", "S32"),
                              ("Annotation", f"S{width}")])
            table = np.zeros(len(texts), dtype=dtype)
            table["Time"] = [int(t) for t, _ in annotations]
            table["Annotation"] = texts
            f.create_dataset("Annotations", data=table)

