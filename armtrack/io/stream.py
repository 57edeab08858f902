"""Streaming output: write a joint-angle CSV block by block, atomically.

:class:`AnglesCsvWriter` produces the same bytes as
:func:`armtrack.io.csvfiles.write_angles_csv` given the whole arrays (same header, ``%.6f``,
an extra column's NaN as an empty cell, ``\\n`` line ends), so a recording tracked block by
block gives the file a whole-file run gives. Rows go to a hidden temporary file beside the
target (``.<name>.<random>.tmp``); it is fsynced and renamed to the target when the ``with``
block ends normally, and removed when it ends with an exception, so a reader never sees a
partial file. A run killed with SIGKILL can leave the hidden temporary file behind (never the
target): ``armtrack batch`` removes such files at its start.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import IO

import numpy as np

from ..config import N_ANGLES
from .atomic import atomic_write
from .csvfiles import _FLOAT_FMT, ANGLES_HEADER, SD_COLUMNS, write_rows


class AnglesCsvWriter:
    """Append blocks of rows to a joint-angle CSV; commit it atomically at the end.

        with AnglesCsvWriter("rec.angles.csv") as w:
            for block in blocks:
                w.write(block_time_s, block_angles_deg, block_sd_deg)

    sd: write the one-sigma columns ``<angle>_sd_deg`` (then every block must give
    ``sd_deg``); extra: names of further columns, in order (every block must give each as an
    (n,) array; integer and boolean columns are written as integers, decided by the first
    block, everything else with ``%.6f`` and NaN as an empty cell, as :func:`write_angles_csv`
    does).
    A wrong shape, a non-finite time, time not increasing (also across blocks), an extra name
    that repeats a column, or no rows at all raise ``ValueError`` (programming errors) and
    leave no file.
    """

    def __init__(self, path: str | os.PathLike, *, sd: bool = True, extra: Sequence[str] = ()):
        self.path = Path(path)
        self.sd = bool(sd)
        self.extra = tuple(extra)
        self.columns: list[str] = list(ANGLES_HEADER) + (list(SD_COLUMNS) if self.sd else [])
        for name in self.extra:
            if name in self.columns:
                raise ValueError(f"extra column {name!r} repeats a column of the file")
            self.columns.append(name)
        self.n_rows = 0
        self._last_t: float | None = None
        self._fmts: list[str] | None = None
        self._stack: contextlib.ExitStack | None = None
        self._fh: IO | None = None

    def __enter__(self) -> AnglesCsvWriter:
        stack = contextlib.ExitStack()
        self._fh = stack.enter_context(atomic_write(self.path, "w", encoding="utf-8",
                                                    newline=""))
        self._stack = stack
        self._fh.write(",".join(self.columns) + "\n")
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        stack, self._stack, self._fh = self._stack, None, None
        assert stack is not None
        if exc_type is None and self.n_rows == 0:
            err = ValueError("no rows were written; a joint-angle CSV needs at least one")
            stack.__exit__(ValueError, err, None)  # removes the temporary file
            raise err
        return bool(stack.__exit__(exc_type, exc, tb))

    def write(self, time_s: np.ndarray, angles_deg: np.ndarray,
              sd_deg: np.ndarray | None = None,
              extra: Mapping[str, np.ndarray] | None = None) -> None:
        """Append one block of n rows.

        time_s: (n,) s, finite, strictly increasing and after the previous block's last time;
        angles_deg: (n, 5) deg, contract order; sd_deg: (n, 5) deg (required when ``sd``);
        extra: name -> (n,) for every name given to the constructor.
        """
        if self._fh is None:
            raise ValueError("AnglesCsvWriter.write outside its 'with' block")
        t = np.asarray(time_s, dtype=float)
        if t.ndim != 1:
            raise ValueError(f"time_s must be an (n,) array, got shape {t.shape}")
        n = t.shape[0]
        if n == 0:
            return
        if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0) or (
                self._last_t is not None and not t[0] > self._last_t):
            raise ValueError("time_s must be finite and strictly increasing (also across "
                             "blocks)")
        blocks = [t[:, None], _matrix(angles_deg, n, "angles_deg")]
        if self.sd:
            if sd_deg is None:
                raise ValueError("sd_deg is required: the writer was made with sd=True")
            blocks.append(_matrix(sd_deg, n, "sd_deg"))
        extra = dict(extra or {})
        if set(extra) != set(self.extra):
            raise ValueError(f"extra columns must be exactly {list(self.extra)}, got "
                             f"{sorted(extra)}")
        kinds = []
        for name in self.extra:
            v = np.asarray(extra[name])
            if v.shape != (n,):
                raise ValueError(f"extra column {name!r} must have shape ({n},), got {v.shape}")
            kinds.append(v.dtype.kind in "biu")
            blocks.append(v.astype(float)[:, None])
        fmts = [_FLOAT_FMT] * (1 + N_ANGLES + (N_ANGLES if self.sd else 0)) \
            + ["%d" if k else _FLOAT_FMT for k in kinds]
        if self._fmts is None:
            self._fmts = fmts
        elif fmts != self._fmts:
            raise ValueError("an extra column changed between integer and float values")
        write_rows(self._fh, np.hstack(blocks), self._fmts,
                   blank_nan=range(len(self.columns) - len(self.extra), len(self.columns)))
        self.n_rows += n
        self._last_t = float(t[-1])


def _matrix(a: np.ndarray, n: int, name: str) -> np.ndarray:
    m = np.asarray(a, dtype=float)
    if m.shape != (n, N_ANGLES):
        raise ValueError(f"{name} must have shape ({n}, {N_ANGLES}), got {m.shape}")
    return m
