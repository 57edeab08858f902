"""Agreement between inertial joint angles and an optical reference (the numerical core).

Takes arrays and DataFrames, never opens a file (reading is :mod:`armtrack.io.csvfiles`,
tables and figures are :mod:`armtrack.reporting`, the command is ``armtrack compare``).
The steps, in order (``docs/compare.md`` has the full policy):

1. **Common angles**: the contract's angle columns present in both inputs.
2. **Optical gaps**: per angle, a run of missing optical samples (NaN) of at most
   ``max_gap_frames`` frames with a valid sample on both sides is bridged by linear
   interpolation in time, as the seed paper did (six frames or less); longer runs, and runs
   at the start or end of the file, are excluded from every metric. Rows flagged invalid
   (``optical_valid`` False, e.g. ``ref_ok == 0``) are excluded and never used to bridge.
3. **Clock offset** (``align=True``): the lag that maximises the mean, over the common
   angles, of the Pearson correlation of the mean-removed signals, searched over
   ``[-max_lag_s, +max_lag_s]`` on a grid of one optical sample period and refined to a
   fraction of a sample by bounded scalar optimisation. Sign convention:
   **t_inertial = t_optical + clock_offset_s**, i.e. a positive offset means an event
   appears ``clock_offset_s`` seconds later in the inertial CSV than in the optical CSV.
   Without ``align`` the clocks are taken as synchronised (offset 0).
4. **Resampling**: the inertial angles are linearly interpolated onto the optical time
   stamps (shifted by the clock offset), as the paper resampled to the optical rate.
   All times reported (windows, tasks, figures) are on the inertial (angles') clock.
5. **Still-period offsets** (``remove_offset=True``): each angle's mean of
   inertial - optical over the still period ``[t0, t0 + still_s)`` (t0 = first inertial
   time stamp) is subtracted from the inertial angle.
6. **Metrics** per angle over the scored samples: optical rows whose time is in the
   overlap of both recordings and not before ``t0 + skip_s``, and that are not excluded.
   With e = inertial - optical (deg): RMSE = sqrt(mean e^2), Pearson r, peak = max |e|,
   bias = mean e, MAE = mean |e|, n. Per task segment the same metrics over the scored
   samples inside [start_s, end_s) (the derived angle of step 7 too).
7. **Derived angle** (``derived``, report.json's ``"derived"``): where both inputs have
   shoulder flexion and abduction, the ISB humeral elevation
   (:func:`armtrack.angles.humerothoracic_deg`: the angle of the humerus from the thorax's
   downward vertical, arccos(cos(flexion) cos(abduction)); the rotation does not enter) of
   each, from the shoulder angles as step 6 scores them, on the rows where both are
   scored. It depends on no Euler sequence, so it tells how well the arm's direction is
   tracked apart from how it is split into flexion and abduction. Not used by the clock
   offset.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from .angles import HUMEROTHORACIC_COLUMNS, humerothoracic_deg
from .config import ANGLE_COLUMNS
from .errors import InputError, UsageError

DEFAULT_SKIP_S = 3.0  # s, the calibration still period at the start (seed paper: 3 s)
DEFAULT_STILL_S = 3.0  # s, still period for offsets when skip_s is 0
DEFAULT_MAX_LAG_S = 2.0  # s, clock-offset search range (+-)
MAX_GAP_FRAMES = 6  # optical frames bridged by interpolation (seed paper: "six frames or less")
MIN_SAMPLES = 10  # fewest scored samples for which an angle's metrics are computed
RADIANS_SPAN_DEG = 30.0  # deg: inertial angles spanning more, optical ones all within +-pi
# -> the reference is probably in radians (a warning)
R_SPREAD_RATIO = 1.5  # warn about a low r (< R_LOW) where the optical SD is below this many
R_LOW = 0.9  # RMSEs: such an r follows from the error's size alone (see compare())
TIME_EPS_S = 1e-6  # s, tolerance of time comparisons: the CSVs hold time with %.6f
METRIC_KEYS = ("rmse", "r", "peak", "bias", "mae", "n")
ELEVATION = HUMEROTHORACIC_COLUMNS[1]  # the derived angle scored beside the five
_COARSE_SAMPLES = 4000  # samples per angle in the clock-offset grid search
_LOCAL_STEPS = 4  # grid steps either side of the coarse peak searched with every sample

if TYPE_CHECKING:  # pragma: no cover
    import pandas as pd


# ---------------------------------------------------------------------------------------
# results


@dataclass(frozen=True)
class AngleMetrics:
    """Agreement of one angle over a set of samples; e = inertial - optical, deg.

    rmse, peak, bias, mae in deg; r dimensionless; NaN when fewer than the minimum number
    of samples (or, for r, when either signal is constant). n: samples used.
    """

    rmse: float
    r: float
    peak: float
    bias: float
    mae: float
    n: int

    def to_json_dict(self) -> dict[str, Any]:
        """The six metrics; NaN becomes null (JSON has no NaN)."""
        return {
            "rmse": _json_float(self.rmse),
            "r": _json_float(self.r),
            "peak": _json_float(self.peak),
            "bias": _json_float(self.bias),
            "mae": _json_float(self.mae),
            "n": int(self.n),
        }


@dataclass(frozen=True)
class TaskMetrics:
    """Metrics of one task segment [start_s, end_s) (s, inertial clock)."""

    name: str
    start_s: float
    end_s: float
    angles: dict[str, AngleMetrics]
    # the humeral elevation inside the task, as CompareResult.derived (empty without it)
    derived: dict[str, AngleMetrics] = field(default_factory=dict)

    def to_json_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "start_s": float(self.start_s),
            "end_s": float(self.end_s),
            "angles": {c: m.to_json_dict() for c, m in self.angles.items()},
            "derived": {c: m.to_json_dict() for c, m in self.derived.items()},
        }


@dataclass(frozen=True)
class ClockOffset:
    """Result of :func:`estimate_clock_offset`.

    offset_s: s, t_inertial = t_optical + offset_s
    score:    mean Pearson r over the angles used, at offset_s
    max_lag_s: s, the half-width of the searched range
    at_edge:  True when the best lag is at the end of the searched range (likely wrong)
    n_angles: angles that took part (constant angles cannot)
    """

    offset_s: float
    score: float
    max_lag_s: float
    at_edge: bool
    n_angles: int


@dataclass
class CompareResult:
    """Everything :func:`compare` found; :meth:`to_json_dict` is ``report.json``.

    Series (for figures), over the M optical rows inside the overlap of both recordings:
    time_s (M,) s on the inertial clock; optical_deg / inertial_deg / error_deg: column ->
    (M,) deg (optical after gap bridging, NaN where missing or excluded; inertial resampled,
    offset removed; error = inertial - optical, NaN where not scored); scored: column ->
    (M,) bool.
    """

    angles: dict[str, AngleMetrics]
    clock_offset_s: float
    offsets_deg: dict[str, float]
    excluded_fraction: float
    excluded_gap_fraction: float
    excluded_invalid_fraction: float
    excluded_inertial_fraction: float
    bridged_fraction: float
    n_total: int
    n_excluded: dict[str, int]
    n_bridged: dict[str, int]
    window_s: tuple[float, float]
    still_period_s: tuple[float, float] | None
    tasks: list[TaskMetrics]
    alignment: ClockOffset | None
    settings: dict[str, Any]
    sources: dict[str, str]
    time_s: np.ndarray
    optical_deg: dict[str, np.ndarray]
    inertial_deg: dict[str, np.ndarray]
    error_deg: dict[str, np.ndarray]
    scored: dict[str, np.ndarray]
    warnings: list[str] = field(default_factory=list)
    # angles derived from the compared ones: the ISB humeral elevation from shoulder flexion
    # and abduction (both inputs), scored where both are (empty without them)
    derived: dict[str, AngleMetrics] = field(default_factory=dict)

    @property
    def columns(self) -> list[str]:
        """The common angle columns, contract order."""
        return list(self.angles)

    def to_json_dict(self) -> dict[str, Any]:
        """The ``report.json`` object (required keys first; NaN as null)."""
        from . import __version__

        out: dict[str, Any] = {
            "angles": {},
            "clock_offset_s": float(self.clock_offset_s),
            "offsets_deg": {c: float(v) for c, v in self.offsets_deg.items()},
            "excluded_fraction": float(self.excluded_fraction),
        }
        for c, m in self.angles.items():
            d = m.to_json_dict()
            d["n_excluded"] = int(self.n_excluded[c])
            d["n_bridged"] = int(self.n_bridged[c])
            out["angles"][c] = d
        out["derived"] = {c: m.to_json_dict() for c, m in self.derived.items()}
        out.update(
            {
                "excluded_gap_fraction": float(self.excluded_gap_fraction),
                "excluded_invalid_fraction": float(self.excluded_invalid_fraction),
                "excluded_inertial_fraction": float(self.excluded_inertial_fraction),
                "bridged_fraction": float(self.bridged_fraction),
                "n_total": int(self.n_total),
                "window_s": [float(self.window_s[0]), float(self.window_s[1])],
                "still_period_s": (
                    None if self.still_period_s is None else [float(x) for x in self.still_period_s]
                ),
                "alignment": None
                if self.alignment is None
                else {
                    "offset_s": float(self.alignment.offset_s),
                    "score": _json_float(self.alignment.score),
                    "max_lag_s": float(self.alignment.max_lag_s),
                    "at_edge": bool(self.alignment.at_edge),
                    "n_angles": int(self.alignment.n_angles),
                },
                "tasks": [t.to_json_dict() for t in self.tasks],
                "settings": dict(self.settings),
                "sources": dict(self.sources),
                "warnings": list(self.warnings),
                "armtrack_version": __version__,
            }
        )
        return out


# ---------------------------------------------------------------------------------------
# building blocks


def angle_metrics(error_deg: np.ndarray, inertial_deg: np.ndarray, optical_deg: np.ndarray,
                  min_samples: int = MIN_SAMPLES) -> AngleMetrics:
    """Metrics of one angle over the given samples.

    error_deg, inertial_deg, optical_deg: (n,) deg, finite, error = inertial - optical.
    With fewer than ``min_samples`` samples every metric is NaN (n is still given).
    """
    e = np.asarray(error_deg, dtype=float)
    n = int(e.shape[0])
    if n < max(int(min_samples), 2):
        nan = math.nan
        return AngleMetrics(nan, nan, nan, nan, nan, n)
    return AngleMetrics(
        rmse=float(np.sqrt(np.mean(e * e))),
        r=pearson_r(inertial_deg, optical_deg),
        peak=float(np.max(np.abs(e))),
        bias=float(np.mean(e)),
        mae=float(np.mean(np.abs(e))),
        n=n,
    )


def pearson_r(x: np.ndarray, y: np.ndarray) -> float:
    """Pearson correlation of two (n,) arrays; NaN if either is constant or n < 2."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if x.shape[0] < 2:
        return math.nan
    dx = x - x.mean()
    dy = y - y.mean()
    sxx = float(np.dot(dx, dx))
    syy = float(np.dot(dy, dy))
    scale = max(float(np.max(np.abs(x))), float(np.max(np.abs(y))), 1.0)
    # a signal whose spread is at rounding level is constant: r would be noise
    tiny = (1e-12 * scale) ** 2 * x.shape[0]
    if sxx <= tiny or syy <= tiny:
        return math.nan
    return float(np.clip(np.dot(dx, dy) / math.sqrt(sxx * syy), -1.0, 1.0))


def match_reference_branch(t_in: np.ndarray, X: np.ndarray, t_opt: np.ndarray,
                           Y: np.ndarray, cols: Sequence[str]) -> tuple[np.ndarray, int]:
    """The inertial angles written the way the reference writes the same pose.

    t_in: (N,) s and X: (N, C) deg the inertial angles; t_opt: (M,) s and Y: (M, C) deg the
    reference; cols: the C column names. Angles are periodic, so each inertial value is moved
    by whole turns to the reference value at the same time stamp (linear interpolation, no
    clock offset: whole turns and branches are 180-360 deg apart, a lag does not change the
    choice). And the shoulder's Z-X-Y angles have two solutions for every pose, (flexion,
    abduction, rotation) and (flexion + 180, 180 - abduction, rotation + 180), both arms:
    beyond 90 deg of abduction a per-frame decomposition takes the second where the arm's
    continuous angles are the first. Where all three shoulder columns are present, each row
    takes the solution nearer to the reference. Returns the rewritten X (N, C) deg and the
    number of rows moved to the other shoulder solution (0 where both use the same).
    """
    X = np.array(X, dtype=float, copy=True)
    Yi = np.column_stack([np.interp(t_in, t_opt, Y[:, k], left=np.nan, right=np.nan)
                          for k in range(len(cols))]) if len(t_opt) else np.full_like(X, np.nan)

    def near(a: np.ndarray, ref: np.ndarray) -> np.ndarray:
        d = np.where(np.isfinite(ref), np.round((a - ref) / 360.0), 0.0)
        return a - 360.0 * np.nan_to_num(d)

    X = near(X, Yi)
    n_switched = 0
    idx = [cols.index(c) for c in ANGLE_COLUMNS[0:3] if c in cols]
    if len(idx) == 3:
        A, ref = X[:, idx], Yi[:, idx]
        B = near(np.column_stack([A[:, 0] + 180.0, 180.0 - A[:, 1], A[:, 2] + 180.0]), ref)
        ok = np.all(np.isfinite(A) & np.isfinite(ref), axis=1)
        with np.errstate(invalid="ignore"):
            switch = ok & (np.sum((B - ref) ** 2, axis=1) < np.sum((A - ref) ** 2, axis=1))
        n_switched = int(switch.sum())
        if n_switched:
            for j, k in enumerate(idx):
                X[switch, k] = B[switch, j]
    return X, n_switched


def resample(t_new: np.ndarray, t: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Linear interpolation of x (N,) at t (N,) s onto t_new (P,) s.

    A result that leans on a missing (NaN) sample with non-zero weight is NaN; t_new
    outside [t[0], t[-1]] takes the end value (callers restrict it to the overlap).
    """
    x = np.asarray(x, dtype=float)
    missing = ~np.isfinite(x)
    if not missing.any():
        return np.interp(t_new, t, x)
    out = np.interp(t_new, t, np.where(missing, 0.0, x))
    out[np.interp(t_new, t, missing.astype(float)) > 0] = np.nan
    return out


def bridge_gaps(
    time_s: np.ndarray,
    values: np.ndarray,
    max_gap_frames: int = MAX_GAP_FRAMES,
    invalid: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bridge short runs of missing samples of one optical angle by linear interpolation.

    time_s: (M,) s; values: (M,) deg, NaN = missing; invalid: (M,) bool rows not to be
    used at all (neither scored nor used as interpolation anchors), or None.
    A run of missing (not invalid) samples is bridged when it has at most
    ``max_gap_frames`` samples and a valid sample on each side; otherwise it is a gap.
    Returns (filled (M,) deg, bridged (M,) bool, gap (M,) bool); filled is NaN at gap and
    invalid rows.
    """
    t = np.asarray(time_s, dtype=float)
    v = np.asarray(values, dtype=float)
    bad = np.zeros(v.shape, bool) if invalid is None else np.asarray(invalid, bool)
    anchor = np.isfinite(v) & ~bad
    missing = ~np.isfinite(v) & ~bad
    filled = np.where(anchor, v, np.nan)
    bridged = np.zeros(v.shape, bool)
    gap = missing.copy()
    if not missing.any() or anchor.sum() < 2:
        return filled, bridged, gap
    edges = np.diff(np.concatenate(([0], missing.astype(np.int8), [0])))
    starts = np.flatnonzero(edges == 1)
    stops = np.flatnonzero(edges == -1)  # one past the run's end
    m = v.shape[0]
    for a, b in zip(starts, stops, strict=True):
        if b - a <= max_gap_frames and a > 0 and b < m and anchor[a - 1] and anchor[b]:
            bridged[a:b] = True
    if bridged.any():
        filled[bridged] = np.interp(t[bridged], t[anchor], v[anchor])
        gap &= ~bridged
    return filled, bridged, gap


def estimate_clock_offset(
    t_optical: np.ndarray,
    optical_deg: np.ndarray,
    t_inertial: np.ndarray,
    inertial_deg: np.ndarray,
    max_lag_s: float = DEFAULT_MAX_LAG_S,
    step_s: float | None = None,
) -> ClockOffset:
    """Clock offset between the two systems by normalised cross-correlation.

    t_optical: (M,) s; optical_deg: (M, K) deg, NaN where not to be used;
    t_inertial: (N,) s; inertial_deg: (N, K) deg, same K angles in the same order.
    Score(d) = mean over the K angles of the Pearson r between the optical angle and the
    inertial angle interpolated at t_optical + d (Pearson r is the normalised
    cross-correlation of the mean-removed signals). The same optical samples are used at
    every lag: those whose shifted time stays inside the inertial record for all |d| <=
    max_lag_s. Grid search with a step of ``step_s`` (default: the median optical sample
    period; on long records first on every k-th sample, then on all samples within a few
    steps of that peak), then bounded scalar refinement within one step of the best grid
    lag, to 1/1000 of a step.
    Returns a :class:`ClockOffset`: **t_inertial = t_optical + offset_s**.
    """
    from scipy.optimize import minimize_scalar

    to = np.asarray(t_optical, float)
    Y = np.asarray(optical_deg, float).reshape(to.shape[0], -1)
    ti = np.asarray(t_inertial, float)
    X = np.asarray(inertial_deg, float).reshape(ti.shape[0], -1)
    if not max_lag_s > 0:
        raise UsageError(f"the lag range must be > 0 s, got {max_lag_s}")
    step = float(np.median(np.diff(to))) if step_s is None else float(step_s)
    inside = (to + max_lag_s >= ti[0] - TIME_EPS_S) & (to + max_lag_s <= ti[-1] + TIME_EPS_S)
    inside &= (to - max_lag_s >= ti[0] - TIME_EPS_S) & (to - max_lag_s <= ti[-1] + TIME_EPS_S)
    masks = [inside & np.isfinite(Y[:, k]) for k in range(Y.shape[1])]
    usable = [k for k, m in enumerate(masks) if m.sum() >= MIN_SAMPLES
              and np.nanstd(Y[m, k]) > 1e-9 and np.nanstd(X[:, k]) > 1e-9]
    if not usable:
        n_in = int(inside.sum())
        if n_in < MIN_SAMPLES:
            raise InputError(
                f"too few samples to estimate the clock offset: only {n_in} optical samples "
                f"stay inside the inertial record when shifted by up to +-{max_lag_s:g} s "
                "(use a smaller --max-lag-s, or check that the recordings overlap)"
            )
        raise InputError(
            "cannot estimate the clock offset: no common angle varies in both recordings"
        )

    series = [(to[masks[k]], Y[masks[k], k], X[:, k]) for k in usable]

    def score(d: float, stride: int = 1) -> float:
        rs = []
        for tk, yk, xk in series:
            xi = resample(tk[::stride] + d, ti, xk)
            ok = np.isfinite(xi)
            r = pearson_r(xi[ok], yk[::stride][ok])
            rs.append(0.0 if math.isnan(r) else r)
        return float(np.mean(rs))

    n_steps = int(math.floor(max_lag_s / step + 1e-9))
    lags = np.arange(-n_steps, n_steps + 1) * step
    # coarse: every lag of the grid on at most ~_COARSE_SAMPLES samples per angle (the score
    # of smooth movement hardly changes by thinning); then every sample, near the best lag
    stride = max(1, max(len(tk) for tk, _, _ in series) // _COARSE_SAMPLES)
    i = int(np.argmax([score(d, stride) for d in lags]))
    if stride > 1:
        near = np.arange(max(i - _LOCAL_STEPS, 0), min(i + _LOCAL_STEPS, len(lags) - 1) + 1)
        i = int(near[np.argmax([score(lags[j]) for j in near])])
    grid_score = score(lags[i])
    lo = max(lags[i] - step, -max_lag_s)
    hi = min(lags[i] + step, max_lag_s)
    res = minimize_scalar(lambda d: -score(d), bounds=(lo, hi), method="bounded",
                          options={"xatol": step * 1e-3})
    best, best_score = (float(res.x), -float(res.fun)) if -res.fun >= grid_score else (
        float(lags[i]), grid_score)
    at_edge = i in (0, len(lags) - 1)
    return ClockOffset(offset_s=best, score=best_score, max_lag_s=float(max_lag_s),
                       at_edge=at_edge, n_angles=len(usable))


def segments_from_annotations(
    annotations: Sequence[tuple[float, str]], end_s: float
) -> list[tuple[float, float, str]]:
    """Task segments from time-stamped annotations (e.g. an Opal file's ``Annotations``).

    annotations: (time_s, text) pairs, s on the angles' clock. A task runs from one
    annotation to the next; the last one runs to ``end_s`` (the end of the recording).
    Annotations at or after ``end_s`` are dropped. Returns (start_s, end_s, name) triples
    sorted by time.
    """
    items = sorted((float(t), str(text).strip() or f"annotation {i + 1}")
                   for i, (t, text) in enumerate(annotations))
    items = [(t, name) for t, name in items if t < end_s]
    out = []
    for j, (t, name) in enumerate(items):
        stop = items[j + 1][0] if j + 1 < len(items) else float(end_s)
        if stop > t:
            out.append((t, stop, name))
    return out


# ---------------------------------------------------------------------------------------
# the whole comparison


def compare(
    inertial: pd.DataFrame,
    optical: pd.DataFrame,
    *,
    skip_s: float = DEFAULT_SKIP_S,
    still_s: float | None = None,
    align: bool = False,
    max_lag_s: float = DEFAULT_MAX_LAG_S,
    remove_offset: bool = False,
    max_gap_frames: int = MAX_GAP_FRAMES,
    optical_valid: np.ndarray | None = None,
    segments: Sequence[tuple[float, float, str]] = (),
    min_samples: int = MIN_SAMPLES,
    sources: Mapping[str, str] | None = None,
) -> CompareResult:
    """Compare inertial joint angles with an optical reference.

    inertial: DataFrame with ``time_s`` (N,) s, strictly increasing, and angle columns
        (N,) deg (the contract's names; NaN = missing);
    optical: DataFrame with ``time_s`` (M,) s, strictly increasing, and any of the angle
        columns (M,) deg, NaN = missing sample;
    skip_s: s from the first inertial time stamp t0 not scored (the calibration still
        period);
    still_s: s, the still period [t0, t0 + still_s) used by ``remove_offset``; None means
        ``skip_s``, or :data:`DEFAULT_STILL_S` when ``skip_s`` is 0;
    align / max_lag_s: estimate the clock offset within +-max_lag_s (see
        :func:`estimate_clock_offset`); otherwise the offset is 0;
    remove_offset: subtract each angle's mean inertial - optical difference over the still
        period;
    max_gap_frames: longest run of missing optical samples bridged by interpolation;
    optical_valid: (M,) bool, False rows are excluded (e.g. ``ref_ok == 0``), or None;
    segments: (start_s, end_s, name) task segments, s on the inertial clock, half-open;
    min_samples: fewest scored samples for an angle's metrics (fewer: NaN metrics);
    sources: names of the inputs for messages and the report (keys "angles", "optical").

    Raises :class:`InputError` when the inputs share no angle column, do not overlap in
    time, or leave fewer than ``min_samples`` scored samples for every angle;
    :class:`UsageError` for impossible options.
    """
    src = {"angles": "inertial angles", "optical": "optical reference", **(sources or {})}
    import pandas as pd

    for name, df in (("inertial", inertial), ("optical", optical)):
        if not isinstance(df, pd.DataFrame):
            raise UsageError(f"{name} must be a pandas DataFrame with time_s and angle columns "
                             f"(as armtrack.track returns, or read_angles_csv / "
                             f"read_optical_csv read), got {type(df).__name__}")
    for name, v in (("skip_s", skip_s), ("still_s", still_s), ("max_lag_s", max_lag_s),
                    ("max_gap_frames", max_gap_frames), ("min_samples", min_samples)):
        if v is None and name == "still_s":
            continue
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
            raise UsageError(f"{name} (--{name.replace('_', '-')}) must be a number, got {v!r}")
    if skip_s < 0 or not math.isfinite(skip_s):
        raise UsageError(f"--skip-s must be >= 0 s, got {skip_s}")
    if still_s is None:
        still_s = skip_s if skip_s > 0 else DEFAULT_STILL_S
    if not still_s > 0:
        raise UsageError(f"--still-s must be > 0 s, got {still_s}")
    if max_gap_frames < 0:
        raise UsageError(f"--max-gap-frames must be >= 0, got {max_gap_frames}")
    if min_samples < 2:
        raise UsageError(f"--min-samples must be >= 2, got {min_samples}")

    t_in = _time(inertial, src["angles"])
    t_opt = _time(optical, src["optical"])
    cols = [c for c in ANGLE_COLUMNS if c in inertial.columns and c in optical.columns]
    if not cols:
        in_cols = [c for c in inertial.columns if c != "time_s"]
        opt_cols = [c for c in optical.columns if c != "time_s"]
        raise InputError(
            f"no common angle columns: {src['angles']} has {_list(in_cols)}, {src['optical']} "
            f"has {_list(opt_cols)}; expected any of {', '.join(ANGLE_COLUMNS)}"
        )
    X = np.column_stack([np.asarray(inertial[c], float) for c in cols])
    Y = np.column_stack([np.asarray(optical[c], float) for c in cols])
    # whole turns and the shoulder's second Z-X-Y solution written as the reference writes them
    X, n_branch = match_reference_branch(t_in, X, t_opt, Y, cols)
    m_rows = t_opt.shape[0]
    invalid = np.zeros(m_rows, bool)
    if optical_valid is not None:
        valid = np.asarray(optical_valid, bool)
        if valid.shape != (m_rows,):
            raise InputError(
                f"the validity mask has {valid.shape[0]} rows, {src['optical']} has {m_rows}"
            )
        invalid = ~valid

    # optical gaps, per angle
    Yf = np.empty_like(Y)
    bridged = np.zeros(Y.shape, bool)
    gap = np.zeros(Y.shape, bool)
    for k in range(len(cols)):
        Yf[:, k], bridged[:, k], gap[:, k] = bridge_gaps(t_opt, Y[:, k], max_gap_frames, invalid)

    _check_overlap(t_in, t_opt, 0.0 if not align else max_lag_s, src)
    alignment = None
    offset_s = 0.0
    if align:
        alignment = estimate_clock_offset(t_opt, Yf, t_in, X, max_lag_s)
        offset_s = alignment.offset_s

    tau_all = t_opt + offset_s  # optical time stamps on the inertial clock
    overlap = (tau_all >= t_in[0] - TIME_EPS_S) & (tau_all <= t_in[-1] + TIME_EPS_S)
    if not overlap.any():
        _raise_no_overlap(t_in, t_opt, offset_s, src)
    tau = tau_all[overlap]
    Yf, bridged, gap, invalid = Yf[overlap], bridged[overlap], gap[overlap], invalid[overlap]
    Xr = np.column_stack([resample(tau, t_in, X[:, k]) for k in range(len(cols))])

    t0 = float(t_in[0])
    window_start = t0 + skip_s
    window_end = float(tau[-1])  # tau is inside the inertial record
    in_window = tau >= window_start - TIME_EPS_S
    n_window = int(in_window.sum())
    if n_window < min_samples:
        raise InputError(
            f"too few samples: {n_window} optical samples between {window_start:.3f} s "
            f"(start of {src['angles']} + --skip-s {skip_s:g} s) and {window_end:.3f} s, "
            f"at least {min_samples} needed"
        )

    inertial_missing = ~np.isfinite(Xr)
    invalid2 = np.repeat(invalid[:, None], len(cols), axis=1)
    usable = np.isfinite(Yf) & ~inertial_missing

    warnings: list[str] = []
    opt_abs = np.abs(Yf[np.isfinite(Yf)])
    # deg, each inertial angle's span (0 for a column without a number: no All-NaN warning)
    in_span = np.array([float(np.ptp(Xr[np.isfinite(Xr[:, k]), k])) if np.isfinite(Xr[:, k]).any()
                        else 0.0 for k in range(Xr.shape[1])] or [0.0])
    if opt_abs.size and opt_abs.max() <= math.pi + 1e-9 and np.nanmax(in_span) > RADIANS_SPAN_DEG:
        warnings.append(
            f"every optical angle in {src['optical']} lies within +-3.14 while the inertial "
            f"ones span up to {np.nanmax(in_span):.0f} deg: is the reference in radians? "
            "compare expects degrees")
    if n_branch:
        warnings.append(
            f"shoulder angles: {src['optical']} writes {n_branch} rows' poses with the other "
            "Z-X-Y solution (flexion + 180, 180 - abduction, rotation + 180 deg: the same "
            "pose, as a per-frame decomposition gives it beyond 90 deg of abduction); the "
            "inertial angles were compared in that form there")
    still = (t0, t0 + still_s)
    offsets = np.zeros(len(cols))
    if remove_offset:
        in_still = (tau >= still[0] - TIME_EPS_S) & (tau < still[1] - TIME_EPS_S)
        for k, c in enumerate(cols):
            m = in_still & usable[:, k]
            if not m.any():
                raise InputError(
                    f"cannot remove the offset of {c}: no valid optical sample in the still "
                    f"period {still[0]:.3f}-{still[1]:.3f} s of {src['angles']} "
                    "(set --still-s, or drop --remove-offset)"
                )
            offsets[k] = float(np.mean(Xr[m, k] - Yf[m, k]))
    Xc = Xr - offsets

    scored = in_window[:, None] & usable
    E = np.where(scored, Xc - Yf, np.nan)
    metrics: dict[str, AngleMetrics] = {}
    for k, c in enumerate(cols):
        m = scored[:, k]
        metrics[c] = angle_metrics(E[m, k], Xc[m, k], Yf[m, k], min_samples)
        if metrics[c].n < min_samples:
            warnings.append(f"{c}: only {metrics[c].n} scored samples, metrics not computed")
            continue
        # r of an error as large as the optical angle's own spread says little: an error
        # independent of the angle, with SD = RMSE, gives r = sd / sqrt(sd^2 + rmse^2), below
        # 0.83 whenever sd < R_SPREAD_RATIO * rmse, however the error is distributed in time
        sd_ref = float(np.std(Yf[m, k]))
        if sd_ref < R_SPREAD_RATIO * metrics[c].rmse and metrics[c].r < R_LOW:
            warnings.append(
                f"{c}: the optical angle moves little against the error (SD {sd_ref:.1f} "
                f"deg over the scored samples, RMSE {metrics[c].rmse:.1f} deg), so its r "
                f"({metrics[c].r:.2f}) says little; judge this angle by its RMSE")
    derived: dict[str, AngleMetrics] = {}
    sh = [cols.index(c) for c in ANGLE_COLUMNS[:2] if c in cols]
    el_scored = None
    if len(sh) == 2:
        # the humeral elevation (ISB; no gimbal lock, no choice of sequence) of the shoulder
        # angles as compared (clock offset and any offsets removed), where both scored: it
        # needs flexion and abduction only (cos e = cos(flexion) cos(abduction), either arm)
        el_scored = scored[:, sh].all(axis=1)

        def elevation(A: np.ndarray) -> np.ndarray:
            """(n_rows,) deg, NaN where either shoulder angle is not scored."""
            e = np.full(len(A), np.nan)
            m = el_scored
            e[m] = humerothoracic_deg(np.c_[A[m][:, sh], np.zeros(int(m.sum()))])[:, 1]
            return e

        el_in, el_opt = elevation(Xc), elevation(Yf)
        m = el_scored
        derived[ELEVATION] = angle_metrics(el_in[m] - el_opt[m], el_in[m], el_opt[m],
                                           min_samples)
    if all(mt.n < min_samples for mt in metrics.values()):
        ns = ", ".join(f"{c} {mt.n}" for c, mt in metrics.items())
        raise InputError(
            f"too few samples: no angle has {min_samples} scored samples ({ns}); the optical "
            "reference is missing or excluded almost everywhere"
        )

    n_total = n_window * len(cols)
    w = in_window[:, None]
    ex_invalid = int((w & invalid2).sum())
    ex_gap = int((w & gap).sum())
    ex_inertial = int((w & inertial_missing & ~invalid2 & ~gap).sum())
    n_excluded = {c: int((w[:, 0] & ~scored[:, k]).sum()) for k, c in enumerate(cols)}
    n_bridged = {c: int((w[:, 0] & bridged[:, k]).sum()) for k, c in enumerate(cols)}

    tasks = []
    for start, end, name in segments:
        inside = (tau >= start - TIME_EPS_S) & (tau < end - TIME_EPS_S)
        tm = {}
        for k, c in enumerate(cols):
            m = scored[:, k] & inside
            tm[c] = angle_metrics(E[m, k], Xc[m, k], Yf[m, k], min_samples)
        td = {}
        if el_scored is not None:
            m = el_scored & inside
            td[ELEVATION] = angle_metrics(el_in[m] - el_opt[m], el_in[m], el_opt[m],
                                          min_samples)
        few = [f"{c} {mt.n}" for c, mt in tm.items() if mt.n < min_samples]
        if not inside.any() and tau.size:
            warnings.append(f"task {name!r} ({start:g}-{end:g} s) lies outside the compared "
                            f"time ({tau[0]:.2f}-{tau[-1]:.2f} s): check its times (s on the "
                            "inertial clock); no metrics")
        elif few:
            warnings.append(f"task {name!r} ({start:g}-{end:g} s): fewer than {min_samples} "
                            f"scored samples ({', '.join(few)}), metrics not computed")
        tasks.append(TaskMetrics(name=str(name), start_s=float(start), end_s=float(end),
                                 angles=tm, derived=td))

    if alignment is not None and alignment.at_edge:
        warnings.append(
            f"the clock offset {offset_s:+.4f} s is at the end of the searched range "
            f"+-{max_lag_s:g} s: the true offset may be larger (raise --max-lag-s)"
        )
    steps = np.diff(t_opt)
    if steps.size and steps.max() > 1.5 * np.median(steps):
        warnings.append(
            f"{src['optical']} has rows missing (time stamps jump by up to "
            f"{steps.max():.4f} s); missing rows are neither bridged nor counted as excluded"
        )

    return CompareResult(
        angles=metrics,
        clock_offset_s=float(offset_s),
        offsets_deg={c: float(offsets[k]) for k, c in enumerate(cols)},
        excluded_fraction=(ex_invalid + ex_gap + ex_inertial) / n_total,
        excluded_gap_fraction=ex_gap / n_total,
        excluded_invalid_fraction=ex_invalid / n_total,
        excluded_inertial_fraction=ex_inertial / n_total,
        bridged_fraction=sum(n_bridged.values()) / n_total,
        n_total=n_total,
        n_excluded=n_excluded,
        n_bridged=n_bridged,
        window_s=(float(window_start), window_end),
        still_period_s=still if remove_offset else None,
        tasks=tasks,
        alignment=alignment,
        settings={
            "skip_s": float(skip_s),
            "still_s": float(still_s),
            "align": bool(align),
            "max_lag_s": float(max_lag_s),
            "remove_offset": bool(remove_offset),
            "max_gap_frames": int(max_gap_frames),
            "min_samples": int(min_samples),
            "valid_mask": optical_valid is not None,
        },
        sources={"angles": src["angles"], "optical": src["optical"]},
        time_s=tau,
        optical_deg={c: Yf[:, k] for k, c in enumerate(cols)},
        inertial_deg={c: Xc[:, k] for k, c in enumerate(cols)},
        error_deg={c: E[:, k] for k, c in enumerate(cols)},
        scored={c: scored[:, k] for k, c in enumerate(cols)},
        warnings=warnings,
        derived=derived,
    )


def _time(df: pd.DataFrame, name: str) -> np.ndarray:
    if "time_s" not in df.columns:
        raise InputError(f"{name} has no time_s column")
    t = np.asarray(df["time_s"], dtype=float)
    if t.shape[0] < 2:
        raise InputError(f"too few samples: {name} has {t.shape[0]} row(s)")
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise InputError(f"{name}: time_s must be finite and strictly increasing")
    return t


def _check_overlap(t_in: np.ndarray, t_opt: np.ndarray, slack_s: float,
                   src: Mapping[str, str]) -> None:
    """Raise unless the two time ranges overlap (with ``slack_s`` of possible clock offset)."""
    if t_opt[-1] + slack_s < t_in[0] - TIME_EPS_S or t_opt[0] - slack_s > t_in[-1] + TIME_EPS_S:
        _raise_no_overlap(t_in, t_opt, 0.0, src)


def _raise_no_overlap(t_in: np.ndarray, t_opt: np.ndarray, offset_s: float,
                      src: Mapping[str, str]) -> None:
    shift = f" after the clock offset {offset_s:+.4f} s" if offset_s else ""
    raise InputError(
        f"no overlapping time range{shift}: {src['angles']} covers {t_in[0]:.3f}-{t_in[-1]:.3f}"
        f" s, {src['optical']} covers {t_opt[0]:.3f}-{t_opt[-1]:.3f} s (both must be on the "
        "same clock; --align corrects only small offsets)"
    )


def _list(cols: Sequence[str]) -> str:
    return ", ".join(cols) if cols else "no angle column"


def _json_float(x: float) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)
