"""Atomic output: write to a temporary file beside the target, then rename.

A run killed at any moment leaves either the old complete file or none.
"""

from __future__ import annotations

import contextlib
import errno
import json
import math
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any


def _umask_mode() -> int:
    """0o666 minus the process umask: the mode an ordinary open() would give a new file."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def _make_temp(path: Path, suffix: str) -> tuple[int, str]:
    """The temporary file beside ``path`` (its folder made if needed). An OSError names
    ``path`` itself, not the temporary name, so the message points at what the user gave."""
    # the folder is made again if it vanishes between mkdir and mkstemp (a batch worker
    # removing the empty folder of a failed recording beside this one)
    for attempt in range(3):
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            return tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
        except OSError as exc:
            if isinstance(exc, FileNotFoundError) and attempt < 2:
                continue
            raise OSError(exc.errno, exc.strerror, str(path)) from exc
    raise AssertionError("unreachable")


# errors that only writing causes: a write or fsync that fails with one of these names no
# file (the OS reports it on the descriptor), so it is re-raised naming the output
_FULL = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)


def _naming(exc: OSError, path: Path) -> OSError:
    """``exc`` itself, or, for a full disk reported without a file name, the same error
    naming ``path`` (the output the user gave, not its temporary name)."""
    if exc.errno in _FULL and exc.filename is None:
        return OSError(exc.errno, exc.strerror, str(path))
    return exc


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "w", **kwargs: Any) -> Iterator[IO]:
    """Open a temporary file in ``path``'s folder; on success fsync and rename it to ``path``.

    On any exception the temporary file is removed and ``path`` is left untouched. Text is
    written with ``errors="backslashreplace"`` unless told otherwise: a file name that is
    not valid UTF-8 (copied from Windows or a USB stick; Python holds its odd bytes as
    surrogates) goes out with those bytes as escapes (``M\\udcfcller.h5``), so that the file
    stays UTF-8 for every reader, instead of failing the write. (JSON writes every such
    name as a ``\\udcXX`` escape that Python reads back to the name itself.)
    """
    path = Path(path)
    if "b" not in mode:
        kwargs.setdefault("errors", "backslashreplace")
    fd, tmp = _make_temp(path, ".tmp")
    try:
        with os.fdopen(fd, mode, **kwargs) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, _umask_mode())  # mkstemp makes 0600; outputs are ordinary files
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        if isinstance(exc, OSError) and _naming(exc, path) is not exc:
            raise _naming(exc, path) from exc
        raise


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path for writers that want a file name (h5py, matplotlib).

    The caller writes the whole file to the yielded path; it is renamed to ``path``
    on success and removed on failure.
    """
    path = Path(path)
    fd, tmp = _make_temp(path, ".tmp" + path.suffix)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, _umask_mode())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_json(path: str | os.PathLike, obj: Any) -> None:
    """Write ``obj`` as indented, strict JSON, atomically: a NaN or infinite number is
    written as null (JSON has no NaN; ``JSON.parse``, jq and most readers refuse it)."""
    with atomic_write(path, "w", encoding="utf-8") as fh:
        json.dump(strict_json(obj), fh, indent=2, sort_keys=False, allow_nan=False)
        fh.write("\n")


def strict_json(obj: Any) -> Any:
    """``obj`` with numpy values as Python ones, paths as strings and every NaN or infinite
    float as None, recursively (dicts, lists, tuples): what :func:`json.dumps` writes as
    strict JSON with ``allow_nan=False``."""
    if isinstance(obj, dict):
        return {k: strict_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [strict_json(v) for v in obj]
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, (str, int, bool)) or obj is None:
        return obj
    return strict_json(_json_default(obj))


def _json_default(o: Any) -> Any:
    import numpy as np

    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
