"""Start poses from an optical reference CSV (for trials that start in a pose other than
the zero pose; the seed paper aligned the two systems this way)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..config import ANGLE_COLUMNS, MAX_CARRYING_DEG
from ..errors import InputError

FIRST_POSE_S = 0.25  # s of optical data that give the start pose of a trial that moves at once


def pose_from_optical(path: Path, t0: float, duration_s: float,
                      default_deg: np.ndarray, notes: list[str] | None = None) -> np.ndarray:
    """(5,) deg: mean optical angle over [t0, t0 + duration_s) per column.

    When the optical file has no row in that window (it starts later, by up to 5 s), its
    first FIRST_POSE_S (0.25 s) are used; a file that ends before t0 or starts more than
    5 s after the window raises :class:`InputError`. A column with rows there but no value
    (markers missing at the start) takes the mean over FIRST_POSE_S (or ``duration_s`` if
    shorter) from its first value after them; one with no value from there on raises
    :class:`InputError` (falling back to the config's pose would start the filter tens of
    degrees off without a word). Each fallback appends a line to ``notes`` for the caller
    to print: the pose is right only if the arm did not move before then. default_deg: the
    pose of a column the file does not have.
    """
    from .csvfiles import read_optical_csv

    df = read_optical_csv(path)
    t = df["time_s"].to_numpy()
    sel = (t >= t0) & (t < t0 + duration_s)
    if t.size == 0 or t[0] > t0 + duration_s + 5.0 or t[-1] < t0:
        span = f" (its rows span {t[0]:.2f}-{t[-1]:.2f} s)" if t.size else ""
        raise InputError(f"no optical rows in the still period {t0:.2f}-{t0 + duration_s:.2f} s"
                         f"{span}: is it on the recording's clock?", path)
    if not sel.any():  # the optical recording starts later than the window
        sel = (t >= t[0]) & (t < t[0] + FIRST_POSE_S)
        if notes is not None:
            notes.append(f"no optical rows in {t0:.2f}-{t0 + duration_s:.2f} s (the file starts "
                         f"at {t[0]:.2f} s); the initial pose takes its first {FIRST_POSE_S:g} s "
                         "(right only if the arm did not move before then)")
    start, stop = float(t[sel][0]), float(t[sel][-1])
    pose = np.asarray(default_deg, dtype=float).copy()
    late: dict[float, list[str]] = {}  # first value's time -> the columns that start there
    for i, c in enumerate(ANGLE_COLUMNS):
        if c not in df.columns:
            continue
        v = df[c].to_numpy()
        ok = np.isfinite(v)
        if (sel & ok).any():
            pose[i] = float(v[sel & ok].mean())
            continue
        later = ok & (t >= start)
        if not later.any():
            raise InputError(f"{c} has no value from {start:.2f} s on (markers missing?), so "
                             "the initial pose cannot be read from this file; give "
                             "--initial-pose-deg instead", path)
        tf = float(t[later][0])
        pose[i] = float(v[later & (t < tf + min(duration_s, FIRST_POSE_S))].mean())
        late.setdefault(tf, []).append(c)
    if notes is not None:
        for tf, cols in late.items():
            notes.append(f"no {', '.join(cols)} in {start:.2f}-{stop:.2f} s; the initial "
                         f"pose takes the first values, from {tf:.2f} s (right only if the "
                         "arm did not move before then)")
    return pose


CARRYING_COLUMN = "elbow_carrying_deg"  # written by 'armtrack optical' (docs/real-data.md)


def optical_pose_at(path: Path, default_deg: np.ndarray):
    """pose_at(t) -> (5,) deg: the optical CSV's mean pose over [t, t + FIRST_POSE_S), its
    missing angles from ``default_deg`` (the start re-alignment's pose at its window;
    :func:`armtrack.tracker.realign_at_start`)."""
    default = np.asarray(default_deg, dtype=float)
    return lambda t: pose_from_optical(path, t, FIRST_POSE_S, default, [])


def carrying_from_optical(path: Path, t0: float, duration_s: float) -> float:
    """deg: the ``[arm] carrying_angle_deg`` a static trial's optical reference shows.

    The reference's ``elbow_carrying_deg`` column (the x rotation of R_HF, contract sign) is
    averaged over [t0, t0 + duration_s); the model's carrying angle is its negative (valgus
    positive, :class:`armtrack.config.ArmConfig`). Raises :class:`InputError` when the file
    has no such column, no finite value in that window, or shows more than the config allows.
    """
    from .csvfiles import read_optical_csv

    df = read_optical_csv(path, extra=(CARRYING_COLUMN,))
    if CARRYING_COLUMN not in df.columns:
        raise InputError(f"no {CARRYING_COLUMN} column (found {', '.join(df.columns)}); "
                         "write the reference with 'armtrack optical', which adds it, or give "
                         "[arm] carrying_angle_deg in the config", path)
    t = df["time_s"].to_numpy()
    v = df[CARRYING_COLUMN].to_numpy()[(t >= t0) & (t < t0 + duration_s)]
    v = v[np.isfinite(v)]
    if v.size == 0:
        raise InputError(f"no finite {CARRYING_COLUMN} value in the still period "
                         f"{t0:.2f}-{t0 + duration_s:.2f} s (is it on the recording's clock?)",
                         path)
    c = -float(v.mean())
    if abs(c) > MAX_CARRYING_DEG:
        raise InputError(f"the reference shows a carrying angle of {abs(c):.1f} deg over the "
                         f"still period, beyond the {MAX_CARRYING_DEG:g} deg [arm] "
                         "carrying_angle_deg allows; check its elbow_carrying_deg column", path)
    return c
