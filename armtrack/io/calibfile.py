"""Calibration JSON files (written by ``armtrack calibrate``, read by ``track --calibration``)."""

from __future__ import annotations

import json
import os

from ..calibration import Calibration
from ..errors import InputError
from .atomic import write_json


def write_calibration(path: str | os.PathLike, calibration: Calibration, extra=None) -> None:
    """Write the calibration (plus ``extra`` top-level keys) as JSON, atomically."""
    d = calibration.to_dict()
    if extra:
        d.update(extra)
    write_json(path, d)


def read_calibration(path: str | os.PathLike) -> Calibration:
    """Read a calibration JSON; a missing, malformed or foreign file is an InputError."""
    try:
        with open(path, encoding="utf-8") as fh:
            d = json.load(fh)
    except FileNotFoundError:
        raise InputError("calibration file not found; give the JSON written by "
                         "'armtrack calibrate'", path) from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"cannot read the calibration JSON ({exc}); give the file written "
                         "by 'armtrack calibrate'", path) from None
    if not isinstance(d, dict) or d.get("format") != "armtrack-calibration":
        raise InputError("not an armtrack calibration file (no \"format\": "
                         "\"armtrack-calibration\"); give the file written by "
                         "'armtrack calibrate'", path)
    try:
        return Calibration.from_dict(d)
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"the calibration file is incomplete or malformed ({exc!r}); "
                         "recreate it with 'armtrack calibrate'", path) from None
