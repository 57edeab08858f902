"""Calibration JSON files (written by ``armtrack calibrate``, read by ``track --calibration``)."""

from __future__ import annotations

import json
import math
import os
from typing import Any

import numpy as np

from ..calibration import Calibration
from ..errors import InputError
from .atomic import write_json

FORMAT_VERSION = 1  # what this release writes (Calibration.to_dict) and reads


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
    problem = _check(d)
    if problem is not None:
        raise InputError(f"{problem}; recreate it with 'armtrack calibrate'", path)
    try:
        return Calibration.from_dict(d)
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"the calibration file is incomplete or malformed ({exc!r}); "
                         "recreate it with 'armtrack calibrate'", path) from None


def _numbers(v: Any, shape: tuple[int, ...]) -> np.ndarray | None:
    """``v`` as a float array of ``shape``, or None when it is not one (or not finite)."""
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        return None
    return a if a.shape == shape and np.isfinite(a).all() else None


def _check(d: dict[str, Any]) -> str | None:
    """What is impossible in a calibration dict (the first problem, naming its key), or
    None. Hand-edited or damaged files must not be tracked with silently wrong angles."""
    v = d.get("format_version")
    if not isinstance(v, int) or isinstance(v, bool) or not 1 <= v <= FORMAT_VERSION:
        return (f"'format_version' is {v!r}; this armtrack reads calibration format "
                f"1..{FORMAT_VERSION}")
    if _numbers(d.get("initial_pose_deg"), (5,)) is None:
        return (f"'initial_pose_deg' is {d.get('initial_pose_deg')!r}; expected five finite "
                "angles in degrees (contract order)")
    sp = d.get("still_period")
    if not isinstance(sp, dict):
        return "'still_period' is missing"
    for key, positive in (("duration_s", True), ("start_s", False)):
        x = sp.get(key)
        if not isinstance(x, (int, float)) or isinstance(x, bool) or not math.isfinite(x) \
                or (positive and x <= 0):
            return (f"'still_period.{key}' is {x!r}; expected a finite number of seconds"
                    + (" above 0" if positive else ""))
    sensors = d.get("sensors")
    if not isinstance(sensors, dict):
        return "'sensors' is missing"
    for name in ("upper_arm", "forearm", "thorax"):
        sc = sensors.get(name)
        if sc is None and name == "thorax":
            continue
        if not isinstance(sc, dict):
            return f"'sensors.{name}' is missing"
        where = f"sensors.{name}"
        for key, shape in (("gyro_bias_rad_s", (3,)), ("gyro_std_rad_s", (3,)),
                           ("acc_std_m_s2", (3,)), ("mounting", (3, 3))):
            if _numbers(sc.get(key), shape) is None:
                return (f"'{where}.{key}' is {sc.get(key)!r}; expected "
                        + ("a 3x3 rotation matrix" if key == "mounting"
                           else "three finite numbers"))
        for key in ("mag_mean_ut", "acc_mean_m_s2", "acc_bias_m_s2"):
            if sc.get(key) is not None and _numbers(sc[key], (3,)) is None:
                return f"'{where}.{key}' is {sc[key]!r}; expected three finite numbers or null"
        R = np.asarray(sc["mounting"], dtype=float)
        if np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
            return (f"'{where}.mounting' is not a rotation matrix (orthonormal, determinant "
                    "+1, within 1e-6)")
    return None
