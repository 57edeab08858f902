"""Joint-angle, optical-reference, flag and segment CSV files (``CONTRACT.md`` section 4).

Writers are atomic (:func:`armtrack.io.atomic.atomic_write`): a failed or interrupted
write leaves no partial file. Readers check the header and every cell a caller relies on
and raise :class:`armtrack.errors.InputError` with one line naming the file, what was
expected and what was found.

Angle CSV (output of ``track``, input of ``compare``)::

    time_s,shoulder_flexion_deg,shoulder_abduction_deg,shoulder_rotation_deg,
    elbow_flexion_deg,forearm_pronation_deg[,<angle>_sd_deg ...][,extra ...]

``<angle>`` is the angle column without ``_deg`` (``shoulder_flexion_deg`` ->
``shoulder_flexion_sd_deg``). Time in s, angles in degrees, written with ``%.6f``. ``track``
writes the uncertainties and then the ISB humerothoracic angles
(:data:`armtrack.angles.HUMEROTHORACIC_COLUMNS`) as extra columns
(:func:`write_track_csv`); an extra column's NaN (the plane of elevation and the axial
rotation within 15 deg of the vertical) is an empty cell, as in the optical CSVs.
"""

from __future__ import annotations

import contextlib
import os
import re
from collections.abc import Iterable, Iterator, Mapping, Sequence
from typing import IO

import numpy as np
import pandas as pd

from ..angles import humerothoracic_columns
from ..config import ANGLE_COLUMNS, N_ANGLES
from ..errors import InputError
from .atomic import atomic_write

# what ``track`` writes, for "is this output up to date" (``batch``): 1 = time, the five
# angles and their sd; 2 = also the ISB humerothoracic angles (and compare's derived
# elevation). Raise it whenever the outputs' columns change.
TRACK_OUTPUT_FORMAT = 2
TIME_COLUMN = "time_s"
ANGLES_HEADER = (TIME_COLUMN, *ANGLE_COLUMNS)
SD_COLUMNS = tuple(c[: -len("_deg")] + "_sd_deg" for c in ANGLE_COLUMNS)
SEGMENT_COLUMNS = ("start_s", "end_s", "name")

_FLOAT_FMT = "%.6f"
_MISSING_TEXT = frozenset({"", "nan"})


# ---------------------------------------------------------------------------------------
# writers


def write_angles_csv(
    path: str | os.PathLike,
    time_s: np.ndarray,
    angles_deg: np.ndarray,
    sd_deg: np.ndarray | None = None,
    extra: Mapping[str, np.ndarray] | None = None,
) -> None:
    """Write a joint-angle CSV atomically.

    time_s:     (N,) s, finite and strictly increasing
    angles_deg: (N, 5) deg, contract column order (:data:`armtrack.config.ANGLE_COLUMNS`)
    sd_deg:     (N, 5) deg, one-sigma uncertainties, written as ``<angle>_sd_deg``, or None
    extra:      name -> (N,) array, written after the other columns in the given order;
                integer and boolean arrays as integers, everything else with ``%.6f``
                (NaN as an empty cell)

    A wrong shape, a non-finite or unsorted time, or an extra name that repeats a column
    raises ``ValueError`` (a programming error, not a user's one).
    """
    t = np.asarray(time_s, dtype=float)
    if t.ndim != 1 or t.size == 0:
        raise ValueError(f"time_s must be a non-empty (N,) array, got shape {t.shape}")
    n = t.shape[0]
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise ValueError("time_s must be finite and strictly increasing")
    columns: list[str] = list(ANGLES_HEADER)
    blocks: list[np.ndarray] = [t[:, None], _matrix(angles_deg, n, "angles_deg")]
    fmts: list[str] = [_FLOAT_FMT] * (1 + N_ANGLES)
    if sd_deg is not None:
        columns += SD_COLUMNS
        blocks.append(_matrix(sd_deg, n, "sd_deg"))
        fmts += [_FLOAT_FMT] * N_ANGLES
    for name, values in (extra or {}).items():
        if name in columns:
            raise ValueError(f"extra column {name!r} repeats a column of the file")
        v = np.asarray(values)
        if v.shape != (n,):
            raise ValueError(f"extra column {name!r} must have shape ({n},), got {v.shape}")
        integral = v.dtype.kind in "biu"
        columns.append(name)
        blocks.append(v.astype(float)[:, None])
        fmts.append("%d" if integral else _FLOAT_FMT)
    data = np.hstack(blocks)
    with atomic_write(path, "w", encoding="utf-8", newline="") as fh:
        fh.write(",".join(columns) + "\n")
        write_rows(fh, data, fmts, blank_nan=range(len(columns) - len(extra or {}),
                                                   len(columns)))


def write_rows(fh: IO[str], data: np.ndarray, fmts: Sequence[str],
               blank_nan: Iterable[int] = ()) -> None:
    """Write the rows of ``data`` (n, k) as CSV lines, column j with ``fmts[j]`` (the bytes
    of ``np.savetxt``); a NaN in a column whose index is in ``blank_nan`` is an empty cell."""
    cols = list(blank_nan)
    nan = np.isnan(data[:, cols]) if cols else None
    if nan is None or not nan.any():
        np.savetxt(fh, data, fmt=list(fmts), delimiter=",")
        return
    pattern = nan @ (1 << np.arange(len(cols)))  # which of those cells are NaN, per row

    def line(p: int) -> str:
        cells = list(fmts)
        for k, j in enumerate(cols):
            if p >> k & 1:
                cells[j] = "%.0s"  # the value formatted as nothing
        return ",".join(cells) + "\n"

    lines = {p: line(p) for p in np.unique(pattern).tolist()}
    fh.write("".join([lines[p] % tuple(row)
                      for p, row in zip(pattern.tolist(), data.tolist(), strict=True)]))


def write_track_csv(
    path: str | os.PathLike,
    time_s: np.ndarray,
    angles_deg: np.ndarray,
    sd_deg: np.ndarray,
) -> None:
    """Write tracked angles as ``track`` does: the angles, their ``<angle>_sd_deg`` and the
    ISB humerothoracic angles of the shoulder columns (the same bytes as ``track``'s block-by-
    block writer). Shapes and units as :func:`write_angles_csv`."""
    write_angles_csv(path, time_s, angles_deg, sd_deg, extra=humerothoracic_columns(angles_deg))


def write_truth_csv(
    path: str | os.PathLike,
    time_s: np.ndarray,
    angles_deg: np.ndarray,
    extra: Mapping[str, np.ndarray] | None = None,
) -> None:
    """Write true angles (simulations) in the angle-CSV format, without uncertainties.

    Shapes and units as :func:`write_angles_csv`.
    """
    write_angles_csv(path, time_s, angles_deg, sd_deg=None, extra=extra)


def _matrix(a: np.ndarray, n: int, name: str) -> np.ndarray:
    m = np.asarray(a, dtype=float)
    if m.shape != (n, N_ANGLES):
        raise ValueError(f"{name} must have shape ({n}, {N_ANGLES}), got {m.shape}")
    return m


# ---------------------------------------------------------------------------------------
# readers


def read_angles_csv(path: str | os.PathLike) -> pd.DataFrame:
    """Read a joint-angle CSV.

    The header must start with ``time_s`` and the five angle columns, in that order; later
    columns (``<angle>_sd_deg``, anything else) are kept as read. Returns a DataFrame with
    ``time_s`` (N,) s and the angle columns (N,) deg as float64; an empty or ``nan`` angle
    cell is a missing sample (NaN). Raises :class:`InputError` for a missing or empty
    file, a wrong header (saying which columns were expected and which were found), a
    non-numeric cell, or a ``time_s`` that is empty, NaN or not strictly increasing.
    """
    df = _read_table(path)
    found = list(df.columns)
    if tuple(found[: len(ANGLES_HEADER)]) != ANGLES_HEADER:
        raise InputError(
            f"wrong header for a joint-angle CSV: expected the first columns to be "
            f"{','.join(ANGLES_HEADER)}; found {_show_columns(found)}",
            path,
        )
    for col in ANGLES_HEADER:
        df[col] = _numeric_column(df[col], col, path)
    _check_time(df[TIME_COLUMN].to_numpy(), path)
    for col in found[len(ANGLES_HEADER):]:
        df[col] = _maybe_numeric(df[col])
    return df


def read_optical_csv(path: str | os.PathLike, extra: Sequence[str] = ()) -> pd.DataFrame:
    """Read an optical reference CSV.

    Needs ``time_s`` and at least one of the five angle columns (in any order); unknown
    columns are ignored, except those named in ``extra`` (e.g. ``elbow_carrying_deg``),
    which are read too where present. Returns a DataFrame with ``time_s`` (M,) s followed
    by the angle columns found, in contract order, then the ``extra`` columns found, (M,)
    deg as float64; an empty or ``nan`` cell is a missing sample (NaN). Errors as
    :func:`read_angles_csv`.
    """
    df = _read_table(path)
    found = list(df.columns)
    present = [c for c in ANGLE_COLUMNS if c in found]
    present_extra = [c for c in extra if c in found and c not in present]
    if TIME_COLUMN not in found or not present:
        raise InputError(
            f"wrong header for an optical reference CSV: expected {TIME_COLUMN} and at least "
            f"one of {','.join(ANGLE_COLUMNS)}; found {_show_columns(found)}",
            path,
        )
    out = pd.DataFrame({c: _numeric_column(df[c], c, path)
                        for c in (TIME_COLUMN, *present, *present_extra)})
    _check_time(out[TIME_COLUMN].to_numpy(), path)
    return out


def read_flag_csv(
    path: str | os.PathLike, column: str = "ref_ok", time_s: np.ndarray | None = None
) -> np.ndarray:
    """Read a 0/1 quality column (e.g. ``ref_ok`` of ``<trial>.optical_extra.csv``).

    The file's rows must be the optical CSV's rows: with ``time_s`` (M,) s given, the file
    must have M rows and, if it has a ``time_s`` column, the same time stamps (to the
    CSV's 1 µs resolution). Returns (M,) bool, True where the cell is 1.
    """
    df = _read_table(path)
    if column not in df.columns:
        raise InputError(
            f"no column {column!r}; found {_show_columns(list(df.columns))}", path
        )
    flags = _numeric_column(df[column], column, path).to_numpy()
    bad = ~np.isin(flags, (0.0, 1.0))
    if bad.any():
        i = int(np.argmax(bad))
        raise InputError(
            f"column {column!r} must hold 0 or 1, data row {i + 1} has "
            f"{'an empty cell' if np.isnan(flags[i]) else format(float(flags[i]), 'g')}", path
        )
    if time_s is not None:
        t_ref = np.asarray(time_s, dtype=float)
        if len(df) != t_ref.shape[0]:
            raise InputError(
                f"has {len(df)} data rows but the optical CSV has {t_ref.shape[0]}; "
                "the flag file must have the optical CSV's rows",
                path,
            )
        if TIME_COLUMN in df.columns:
            t = _numeric_column(df[TIME_COLUMN], TIME_COLUMN, path).to_numpy()
            off = np.abs(t - t_ref)
            if not np.all(off <= 1.5e-6):  # the CSVs' time resolution is 1 µs (%.6f)
                i = int(np.argmax(~(off <= 1.5e-6)))
                raise InputError(
                    f"time_s of data row {i + 1} is {t[i]:.6f} s but the optical CSV's is "
                    f"{t_ref[i]:.6f} s; the flag file must have the optical CSV's rows",
                    path,
                )
    return flags == 1.0


def read_segments_csv(path: str | os.PathLike) -> list[tuple[float, float, str]]:
    """Read task segments: a CSV with columns ``start_s,end_s,name`` (s, on the angles' clock).

    Returns a list of (start_s, end_s, name) in file order. Each segment is the half-open
    interval [start_s, end_s); end_s must be greater than start_s and name non-empty.
    """
    df = _read_table(path)
    missing = [c for c in SEGMENT_COLUMNS if c not in df.columns]
    if missing:
        raise InputError(
            f"wrong header for a segments CSV: expected {','.join(SEGMENT_COLUMNS)}; "
            f"found {_show_columns(list(df.columns))}",
            path,
        )
    start = _numeric_column(df["start_s"], "start_s", path).to_numpy()
    end = _numeric_column(df["end_s"], "end_s", path).to_numpy()
    out = []
    for i, (a, b, name) in enumerate(zip(start, end, df["name"], strict=True)):
        label = "" if pd.isna(name) else str(name).strip()
        if not (np.isfinite(a) and np.isfinite(b)) or b <= a:
            raise InputError(
                f"segment in data row {i + 1} needs finite start_s < end_s, got "
                f"{float(a):g}, {float(b):g}",
                path,
            )
        if not label:
            raise InputError(f"segment in data row {i + 1} has an empty name", path)
        out.append((float(a), float(b), label))
    return out


def angles_csv_columns(path: str | os.PathLike) -> list[str]:
    """The header of a joint-angle CSV (names stripped), checked as :func:`read_angles_csv`
    checks it; only the first line is read."""
    with _csv_errors(path):
        head = pd.read_csv(path, dtype=str, keep_default_na=False, encoding="utf-8-sig",
                           nrows=0)
    found = [str(c).strip() for c in head.columns]
    if tuple(found[: len(ANGLES_HEADER)]) != ANGLES_HEADER:
        raise InputError(
            f"wrong header for a joint-angle CSV: expected the first columns to be "
            f"{','.join(ANGLES_HEADER)}; found {_show_columns(found)}",
            path,
        )
    return found


def iter_angles_csv(path: str | os.PathLike, columns: Sequence[str],
                    chunk_rows: int = 50_000) -> Iterator[pd.DataFrame]:
    """A joint-angle CSV read ``chunk_rows`` rows at a time, keeping only ``time_s`` and
    the named ``columns`` (they must be in its header, :func:`angles_csv_columns`), so that
    memory holds one chunk whatever the file's length. Each chunk: a DataFrame of float64
    columns, cells parsed as :func:`read_angles_csv` parses the angles (empty or ``nan`` =
    NaN, anything else not a number = :class:`InputError` naming the column and the data
    row); ``time_s`` finite and strictly increasing across chunks. A file without data rows
    is an InputError."""
    found = angles_csv_columns(path)
    missing = [c for c in columns if c not in found]
    if missing:
        raise InputError(f"has no column {', '.join(missing)}", path)
    keep = [TIME_COLUMN, *[c for c in columns if c != TIME_COLUMN]]
    row0 = 0
    last_t = None
    with _csv_errors(path):
        reader = pd.read_csv(path, dtype=str, keep_default_na=False, encoding="utf-8-sig",
                             usecols=lambda c: str(c).strip() in keep, chunksize=chunk_rows)
        for chunk in reader:
            if chunk.empty:  # a header without rows
                continue
            chunk.columns = [str(c).strip() for c in chunk.columns]
            out = pd.DataFrame(index=chunk.index)
            for c in keep:
                try:
                    out[c] = _numeric_column(chunk[c], c, path)
                except InputError as exc:  # the row number counts from the file's start
                    raise InputError(_renumber(exc.message, row0), path) from None
            t = out[TIME_COLUMN].to_numpy()
            try:
                _check_time(t if last_t is None else np.r_[last_t, t], path)
            except InputError as exc:
                raise InputError(_renumber(exc.message, row0 - (last_t is not None)),
                                 path) from None
            last_t = float(t[-1])
            row0 += len(out)
            yield out[keep]
    if row0 == 0:
        raise InputError(f"no data rows (header: {_show_columns(found)})", path)


def _renumber(message: str, offset: int) -> str:
    """A reader's "data row N" message with N counted from the file's first data row."""
    return re.sub(r"data row (\d+)", lambda m: f"data row {int(m.group(1)) + offset}",
                  message)


@contextlib.contextmanager
def _csv_errors(path: str | os.PathLike) -> Iterator[None]:
    """pandas' reading errors as one-line :class:`InputError` naming ``path``."""
    try:
        yield
    except FileNotFoundError:
        raise InputError("file not found", path) from None
    except IsADirectoryError:
        raise InputError("is a directory, expected a CSV file", path) from None
    except PermissionError:
        raise InputError("permission denied", path) from None
    except pd.errors.EmptyDataError:
        raise InputError("empty file, expected a header row and data rows", path) from None
    except UnicodeDecodeError:
        raise InputError("not a text CSV file (cannot decode as UTF-8)", path) from None
    except pd.errors.ParserError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else "parse error"
        raise InputError(f"not a valid CSV: {first}", path) from None


def _read_table(path: str | os.PathLike) -> pd.DataFrame:
    """The CSV as strings (no NaN inference), header names stripped. One-line errors."""
    with _csv_errors(path):
        df = pd.read_csv(path, dtype=str, keep_default_na=False, encoding="utf-8-sig")
    df.columns = [str(c).strip() for c in df.columns]
    if df.empty:
        raise InputError(
            f"no data rows (header: {_show_columns(list(df.columns))})", path
        )
    return df


def _numeric_column(s: pd.Series, name: str, path: str | os.PathLike) -> pd.Series:
    """Parse a column of strings as float64; empty or 'nan' -> NaN; anything else -> error."""
    text = s.astype(str).str.strip()
    values = pd.to_numeric(text, errors="coerce").astype(float)
    bad = values.isna() & ~text.str.lower().isin(_MISSING_TEXT)
    if bad.any():
        i = int(np.argmax(bad.to_numpy()))
        raise InputError(
            f"column {name!r}, data row {i + 1}: {text.iloc[i]!r} is not a number", path
        )
    return values


def _maybe_numeric(s: pd.Series) -> pd.Series:
    text = s.astype(str).str.strip()
    values = pd.to_numeric(text, errors="coerce").astype(float)
    bad = values.isna() & ~text.str.lower().isin(_MISSING_TEXT)
    return s if bad.any() else values


def _check_time(t: np.ndarray, path: str | os.PathLike) -> None:
    t = np.asarray(t, dtype=float)
    if not np.all(np.isfinite(t)):
        i = int(np.argmax(~np.isfinite(t)))
        raise InputError(f"time_s is empty or NaN in data row {i + 1}", path)
    steps = np.diff(t)
    if np.any(steps <= 0):
        i = int(np.argmax(steps <= 0)) + 1
        raise InputError(
            f"time_s is not strictly increasing: data row {i + 1} has {t[i]:.6f} s after "
            f"{t[i - 1]:.6f} s",
            path,
        )


def _show_columns(cols: Sequence[str], limit: int = 12) -> str:
    shown = ",".join(cols[:limit])
    return shown + (f",... ({len(cols)} columns)" if len(cols) > limit else "")


def write_optical_csv(
    path: str | os.PathLike,
    time_s: np.ndarray,
    angles_deg: np.ndarray,
    extra: Mapping[str, np.ndarray] | None = None,
) -> None:
    """Write an optical reference CSV atomically, missing samples as empty cells.

    time_s:     (N,) s, finite and strictly increasing
    angles_deg: (N, 5) deg, contract column order, NaN where missing (written empty)
    extra:      name -> (N,) array written after the angles: integer and boolean arrays as
                integers, others with ``%.6f`` (NaN empty)

    Readable by :func:`read_optical_csv` (empty cell = missing). Shape errors raise
    ``ValueError``.
    """
    t = np.asarray(time_s, dtype=float)
    if t.ndim != 1 or t.size == 0:
        raise ValueError(f"time_s must be a non-empty (N,) array, got shape {t.shape}")
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise ValueError("time_s must be finite and strictly increasing")
    n = t.shape[0]
    columns: list[str] = list(ANGLES_HEADER)
    blocks: list[tuple[np.ndarray, bool]] = [(t, False)]
    blocks += [(c, False) for c in _matrix(angles_deg, n, "angles_deg").T]
    for name, values in (extra or {}).items():
        if name in columns:
            raise ValueError(f"extra column {name!r} repeats a column of the file")
        v = np.asarray(values)
        if v.shape != (n,):
            raise ValueError(f"extra column {name!r} must have shape ({n},), got {v.shape}")
        columns.append(name)
        blocks.append((v, v.dtype.kind in "biu"))
    texts = []
    for v, integral in blocks:
        if integral:
            texts.append(np.char.mod("%d", v.astype(np.int64)))
        else:
            f = v.astype(float)
            s = np.char.mod(_FLOAT_FMT, np.where(np.isfinite(f), f, 0.0))
            texts.append(np.where(np.isfinite(f), s, ""))
    with atomic_write(path, "w", encoding="utf-8", newline="") as fh:
        fh.write(",".join(columns) + "\n")
        for row in zip(*texts, strict=True):
            fh.write(",".join(row) + "\n")
