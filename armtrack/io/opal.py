"""APDM Opal-style HDF5 recordings: read, align two arm sensors on their time stamps, write.

Layouts (``CONTRACT.md`` section 4):

- format version 5: ``/Sensors/<id>/{Accelerometer,Gyroscope,Magnetometer,Time}`` and the
  attributes ``Label 0`` and ``Sample Rate`` of ``/Sensors/<id>/Configuration``;
- format versions 3 and 4: root attributes ``CaseIdList`` / ``MonitorLabelList``, groups
  ``/<CaseID>/`` with attribute ``SampleRate``, ``Time`` and
  ``Calibrated/{Accelerometers,Gyroscopes,Magnetometers}``.

A missing ``FileFormatVersion`` is detected from the layout. Every problem a user can cause
(missing, truncated or corrupt file, wrong layout, units, shapes, NaN, time stamps...) raises
:class:`~armtrack.errors.InputError` naming the file, with one line saying what was found, what
was expected and how to fix it; low-level h5py exceptions never escape.

Sensors are aligned by time stamp, never by row index: the common time base covers the overlap
of the two arm sensors, with the sample period measured from the stamps (not ``1/Sample Rate``,
which drifts against a µs clock). Missing samples become :class:`~armtrack.recording.Gap`
entries: short runs are bridged by linear interpolation, longer runs stay NaN.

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
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import h5py
import numpy as np

from ..errors import ArmtrackError, InputError, UsageError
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


class _Problem(Exception):
    """A content problem of one sensor: stored, raised only if that sensor is used."""


@dataclass
class _Entry:
    """A sensor as parsed: either ``sensor`` or ``error`` is set; ``first_us`` if known."""

    sensor_id: str
    label: str
    sensor: RawSensor | None
    error: InputError | None
    first_us: int | None


# --------------------------------------------------------------------------- small helpers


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
    """The form labels are compared in: cleaned and case-insensitive."""
    return _clean(text).casefold()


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


@contextlib.contextmanager
def _open_h5(path: Path) -> Iterator[h5py.File]:
    """Open ``path`` read-only; every low-level error inside the block becomes InputError."""
    _check_readable(path)
    try:
        f = h5py.File(path, "r")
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
    try:
        with f:
            yield f
    except ArmtrackError:
        raise
    except _LOW_LEVEL as exc:
        raise _corrupt(path, exc) from exc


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


def _read_array(group: h5py.Group, name: str, ds_path: str, file_size: int,
                required: bool) -> tuple[np.ndarray, h5py.Dataset] | None:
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
        # a corrupt header; translated by _open_h5 like any low-level error
        raise OverflowError(f"{ds_path} claims shape {ds.shape} ({nbytes} bytes) in a "
                            f"{file_size}-byte file")
    return np.asarray(ds[()]), ds


def _time_array(t: np.ndarray, ds_path: str) -> np.ndarray:
    """(N,) int64 µs from a Time dataset, or _Problem."""
    if t.ndim != 1:
        raise _Problem(f"{ds_path} has shape {t.shape}; expected (N,) time stamps")
    if t.size == 0:
        return t.astype(np.int64)
    if t.dtype.kind == "f":
        if not np.all(np.isfinite(t)) or np.any(t != np.round(t)):
            raise _Problem(f"{ds_path} holds non-integer or NaN time stamps; expected integer "
                           "µs since the Unix epoch (uint64)")
    if t.min() < 0 or t.max() >= _MAX_TIME_US:
        bad = t.min() if t.min() < 0 else t.max()
        raise _Problem(f"{ds_path} holds the time stamp {bad}, not a plausible µs-since-epoch "
                       "value; expected uint64 µs since the Unix epoch")
    return t.astype(np.int64)


def _parse_sensor(path: Path, sensor_id: str, label: str, group: h5py.Group,
                  rate_attrs: Any, rate_name: str, rate_where: str, names: dict[str, str],
                  where: str, file_size: int) -> _Entry:
    """Read one sensor; content problems are stored in the entry, not raised."""
    who = _describe(sensor_id, label)
    first_us: int | None = None
    try:
        t_raw, t_ds = cast(tuple[np.ndarray, h5py.Dataset],  # required: never None
                           _read_array(group, names["time"], f"{where}/{names['time']}",
                                       file_size, True))
        t = _time_array(t_raw, f"{where}/{names['time']}")
        _units_factor(t_ds, "time", f"{where}/{names['time']}")
        n = t.shape[0]
        if n == 0:
            raise _Problem(f"{where}/{names['time']} is empty (0 samples); expected a "
                           "recording: check that the sensor recorded")
        first_us = int(t.min())
        data: dict[str, np.ndarray | None] = {}
        for kind in ("acc", "gyro", "mag"):
            ds_path = f"{where}/{names[kind]}"
            read = _read_array(group, names[kind], ds_path, file_size, kind != "mag")
            if read is None:
                data[kind] = None
                continue
            arr, ds = read
            if arr.ndim != 2 or arr.shape[1] != 3:
                raise _Problem(f"{ds_path} has shape {arr.shape}; expected (N, 3) with N = "
                               f"{n} samples (one row per time stamp, columns x, y, z)")
            if arr.shape[0] != n:
                raise _Problem(f"{ds_path} has {arr.shape[0]} samples but "
                               f"{where}/{names['time']} has {n}; expected the same length: "
                               "the file is inconsistent, export it again")
            factor = _units_factor(ds, kind, ds_path)
            with np.errstate(invalid="ignore", over="ignore"):  # NaN/inf are reported below
                data[kind] = arr.astype(np.float64) * factor
        steps = np.diff(t)
        bad = np.flatnonzero(steps <= 0)
        if bad.size:
            k = int(bad[0]) + 1
            how = "repeats" if steps[bad[0]] == 0 else "goes backwards"
            raise _Problem(f"the time stamp {how} at sample {k} ({t[k - 1]} -> {t[k]} µs) in "
                           f"{where}/{names['time']}; expected strictly increasing time "
                           "stamps: repair or export the file again")
        for kind in ("acc", "gyro", "mag"):
            arr = data[kind]
            if arr is None:
                continue
            nonfinite = ~np.all(np.isfinite(arr), axis=1)
            count = int(nonfinite.sum())
            if count:
                i = int(np.argmax(nonfinite))
                raise _Problem(f"{where}/{names[kind]} has {count} NaN/inf sample(s), first at "
                               f"sample {i} ({(t[i] - t[0]) / 1e6:.3f} s after the sensor's "
                               f"first time stamp, {t[i]} µs); expected finite values: "
                               "repair or drop those samples")
        fs = _rate(rate_attrs, rate_name, rate_where)
        acc = cast(np.ndarray, data["acc"])  # required datasets: never None here
        gyro = cast(np.ndarray, data["gyro"])
        sensor = RawSensor(sensor_id, label, fs, t.astype(np.uint64), acc, gyro, data["mag"])
        return _Entry(sensor_id, label, sensor, None, first_us)
    except _Problem as problem:
        return _Entry(sensor_id, label, None, InputError(f"{who}: {problem}", path), first_us)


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


def _read_entries(path: str | os.PathLike) -> list[_Entry]:
    """Every sensor of the file; file-level problems raise InputError."""
    p = Path(path)
    with _open_h5(p) as f:
        file_size = p.stat().st_size
        version = _format_version(f, p)
        if version is None:
            if "Sensors" in f:
                version = 5
            elif "CaseIdList" in f.attrs:
                version = 4
        if version == 5:
            entries = _parse_v5(f, p, file_size)
        elif version in (3, 4):
            entries = _parse_v34(f, p, file_size)
        else:
            entries = []
        if not entries:
            raise InputError("no sensors found (neither /Sensors/<id> groups of format 5 nor a "
                             "CaseIdList of formats 3/4); expected an Opal recording with at "
                             "least the two arm sensors", p)
    return entries


# --------------------------------------------------------------------------- public readers


def read_raw_sensors(path: str | os.PathLike) -> list[RawSensor]:
    """Every sensor in an Opal HDF5 file (formats 3, 4, 5), as stored, in SI units.

    Raises :class:`InputError` (naming ``path``) for any problem in any sensor.
    """
    entries = _read_entries(path)
    for e in entries:
        if e.error is not None:
            raise e.error
    return [e.sensor for e in entries if e.sensor is not None]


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
    raise InputError(f"no sensor labelled '{_clean(str(key))}'; labels found: {found}; set "
                     "the sensor's label in the config ([sensors.upper_arm] / "
                     "[sensors.forearm] label) to one of these labels or ids", path)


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
    entries = _read_entries(p)
    firsts = [e.first_us for e in entries if e.first_us is not None]
    with _open_h5(p) as f:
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


def _sample_period_us(t: np.ndarray) -> float:
    """µs per sample from (N,) int64 time stamps, N >= 2, robust to gaps.

    A first estimate is the median of k-sample spans (k = min(100, N // 4)); it is refined by a
    least-squares fit of the stamps against their sample indices (gaps skip indices), which
    averages out clocks that alternate 7812/7813 µs.
    """
    n = t.shape[0]
    k = max(1, min(100, n // 4))
    dt0 = float(np.median(t[k:] - t[:-k])) / k
    rel = (t - t[0]).astype(np.float64)
    idx = np.rint(rel / dt0)
    di = idx - idx.mean()
    var = float(di @ di)
    if var > 0:
        slope = float(di @ (rel - rel.mean())) / var
        if math.isfinite(slope) and slope > 0 and abs(slope / dt0 - 1.0) < 0.01:
            return slope
    return dt0


def _place(path: Path, s: RawSensor, name: str, first: int, origin: int, dt: float,
           n: int) -> tuple[list[np.ndarray], np.ndarray]:
    """The sensor's acc, gyro (and mag) on the grid t = first + k dt, k < n, and a missing mask.

    Samples within 0.25 sample of a grid point are placed exactly; otherwise the whole sensor
    is linearly interpolated onto the grid, and grid points inside a hole of the sensor's own
    time stamps (spacing > 1.5 samples) are missing.
    """
    arrays = [s.acc, s.gyro] + ([s.mag] if s.mag is not None else [])
    t = s.time_us.astype(np.int64) - first  # µs relative to the grid start, exact
    pos = t / dt
    idx = np.rint(pos)
    keep = (idx >= 0) & (idx < n)
    resid = np.abs(pos - idx)[keep]
    if resid.size and float(resid.max()) < 0.25:
        slots = idx[keep].astype(np.int64)
        dup = np.flatnonzero(np.diff(slots) == 0)
        if dup.size:
            k = int(slots[dup[0]])
            at = ((first - origin) + k * dt) / 1e6
            raise InputError(f"two samples of the {name} sensor '{s.label}' fall on one sample "
                             f"slot at time_s {at:.6f} (time stamps repeated or irregular); "
                             "expected one sample per period: repair the Time dataset", path)
        out = []
        for arr in arrays:
            a = np.full((n, 3), np.nan)
            a[slots] = arr[keep]
            out.append(a)
        missing = np.ones(n, dtype=bool)
        missing[slots] = False
        return out, missing
    g = np.arange(n) * dt
    tf = t.astype(np.float64)
    last = tf.shape[0] - 1
    j = np.searchsorted(tf, g, side="right")
    lo = np.clip(j - 1, 0, last)
    hi = np.clip(j, 0, last)
    on_sample = np.minimum(np.abs(g - tf[lo]), np.abs(tf[hi] - g)) <= 1e-3 * dt
    missing = ((tf[hi] - tf[lo] > 1.5 * dt) & ~on_sample) | (g < tf[0] - 0.5 * dt) \
        | (g > tf[-1] + 0.5 * dt)
    out = []
    for arr in arrays:
        a = np.column_stack([np.interp(g, tf, arr[:, c]) for c in range(3)])
        a[missing] = np.nan
        out.append(a)
    return out, missing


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


def read_recording(path: str | os.PathLike, upper_arm_label: str, forearm_label: str, *,
                   max_bridge_samples: int = 5) -> Recording:
    """The two arm sensors of an Opal file on one common time base.

    The time base covers the overlap of the two sensors (later first stamp to earlier last
    stamp) with the sample period measured from the time stamps; ``time_s`` (N,) counts
    seconds from the earliest time stamp of any sensor in the file. Missing samples: runs of
    at most ``max_bridge_samples`` are linearly interpolated, longer runs stay NaN; all are
    listed in ``Recording.gaps``. Arrays are (N, 3), SI units (see :class:`RawSensor`).
    """
    if isinstance(max_bridge_samples, bool) or not isinstance(max_bridge_samples,
                                                              (int, np.integer)) \
            or max_bridge_samples < 0:
        raise UsageError(f"max_bridge_samples must be an integer >= 0, got "
                         f"{max_bridge_samples!r}")
    p = Path(path)
    entries = _read_entries(p)
    ua_e = find_sensor(entries, upper_arm_label, path=p)  # type: ignore[arg-type]
    fa_e = find_sensor(entries, forearm_label, path=p)  # type: ignore[arg-type]
    if ua_e is fa_e:
        raise InputError(f"the upper-arm label '{upper_arm_label}' and the forearm label "
                         f"'{forearm_label}' both select {_describe(ua_e.sensor_id, ua_e.label)};"
                         " expected two different sensors: fix the labels in the config", p)
    for e in (ua_e, fa_e):
        if e.error is not None:
            raise e.error
    ua = cast(RawSensor, ua_e.sensor)  # entries without an error carry a sensor
    fa = cast(RawSensor, fa_e.sensor)
    if not math.isclose(ua.fs, fa.fs, rel_tol=1e-9):
        raise InputError(f"the upper-arm sensor '{ua.label}' records at {ua.fs:g} Hz but the "
                         f"forearm sensor '{fa.label}' at {fa.fs:g} Hz; expected one Sample "
                         "Rate for both: record both sensors at the same rate", p)
    origin = min(e.first_us for e in entries if e.first_us is not None)
    t_ua = ua.time_us.astype(np.int64)
    t_fa = fa.time_us.astype(np.int64)

    def span(t: np.ndarray) -> str:
        return f"{(t[0] - origin) / 1e6:.3f}-{(t[-1] - origin) / 1e6:.3f} s"

    first = int(max(t_ua[0], t_fa[0]))
    last = int(min(t_ua[-1], t_fa[-1]))
    spans = (f"upper arm '{ua.label}' covers {span(t_ua)}, forearm '{fa.label}' covers "
             f"{span(t_fa)} (s since the file's earliest time stamp)")
    if last < first:
        raise InputError(f"the arm sensors never overlap in time: {spans}; expected "
                         "simultaneous recordings: check that both sensors belong to this trial",
                         p)
    longer = t_ua if t_ua.shape[0] >= t_fa.shape[0] else t_fa
    if longer.shape[0] < 2:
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
    if n > 10 * max(t_ua.shape[0], t_fa.shape[0]) + 1000:
        raise InputError(f"the overlap spans {n} sample periods but the sensors hold only "
                         f"{t_ua.shape[0]} and {t_fa.shape[0]} samples ({spans}); the time "
                         "stamps are corrupt: repair the Time datasets", p)
    time_s = ((first - origin) + np.arange(n, dtype=np.float64) * dt) / 1e6
    gaps: list[Gap] = []
    data = {}
    for name, s in (("upper_arm", ua), ("forearm", fa)):
        arrays, missing = _place(p, s, name.replace("_", "-"), first, origin, dt, n)
        gaps += _fill_gaps(arrays, missing, time_s, name, int(max_bridge_samples))
        data[name] = SensorData(s.label, s.sensor_id, arrays[0], arrays[1],
                                arrays[2] if len(arrays) > 2 else None)
    gaps.sort(key=lambda gap: (gap.start_s, gap.sensor))
    return Recording(time_s=time_s, fs=float(ua.fs), upper_arm=data["upper_arm"],
                     forearm=data["forearm"], dt=dt / 1e6, source=str(path),
                     identity=file_identity(p), gaps=tuple(gaps))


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
               annotations: Sequence[tuple[int, str]] | None = None) -> None:
    """Write ``sensors`` as an Opal-style HDF5 file, atomically.

    version: 5 (``/Sensors/<id>/...``, plus the root attributes CaseIdList/MonitorLabelList
    the real files carry) or 3/4 (``/<CaseID>/...``). id_style: "as-is" (``sensor_id``),
    "xi" (``XI-010284``) or "numeric" (``10284``), built from the digits of the id.
    units: {"acc" | "gyro" | "mag" | "time": text} written verbatim as the ``Units`` attribute
    of that dataset in every sensor; arrays are written as given (no conversion and no
    validation, so tests can build bad files). annotations: [(time_us, text), ...] written as
    the compound ``/Annotations`` dataset (fields ``Time``, ``Sensor ID``, ``Annotation``).
    Time is written as uint64 when integer, arrays of floats as float64.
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
