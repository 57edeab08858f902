"""The sidecar JSON that ``track`` writes beside its angle CSV (``ANGLES.json``).

Written by :func:`armtrack.pipeline.track_to_files` (armtrack version, config, calibration,
input identity, gaps, stats); read back here for what a figure of the angles shows (the
still period, the stretches without a sensor reading).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from ..errors import InputError


def sidecar_of(csv_path: str | os.PathLike) -> Path:
    """ANGLES.csv -> ANGLES.json (the suffix replaced), as ``track`` names it."""
    return Path(csv_path).with_suffix(".json")


def read_sidecar(csv_path: str | os.PathLike) -> dict[str, Any] | None:
    """The sidecar of an angle CSV as a dict, or None where there is none (a CSV from
    elsewhere). An unreadable one, or one that is not a JSON object, raises
    :class:`InputError` naming it."""
    path = sidecar_of(csv_path)
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read the angles' sidecar: {exc}", str(path)) from None
    except json.JSONDecodeError as exc:
        raise InputError(f"the angles' sidecar is not valid JSON ({exc}); track the "
                         "recording again, or move the file away", str(path)) from None
    if not isinstance(data, dict):
        raise InputError("the angles' sidecar is not a JSON object; track the recording "
                         "again, or move the file away", str(path))
    return data
