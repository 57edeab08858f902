"""Figures of a comparison, in the seed paper's style (Figs. 4-7), and of a summary.

Optical angle dashed, inertial angle solid, their difference (inertial - optical) in grey,
against time in s on the inertial clock; the unscored start (the calibration still
period) is shaded and task starts are marked. One PNG per angle and one overview with all
angles stacked, 150 dpi. Across recordings (``summarize``): :func:`plot_summary`.

matplotlib is imported inside the functions and each figure is drawn on its own
``Figure`` with the Agg canvas: no global backend is selected, nothing happens at import,
and a notebook's pyplot backend is left alone.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..io.atomic import atomic_path
from .tables import angle_label, report_angles

if TYPE_CHECKING:  # pragma: no cover
    from ..compare import CompareResult

DPI = 150
OPTICAL_STYLE = {"color": "black", "linestyle": "--", "linewidth": 1.3, "label": "optical"}
INERTIAL_STYLE = {"color": "tab:blue", "linestyle": "-", "linewidth": 1.3, "label": "inertial"}
ERROR_STYLE = {"color": "0.55", "linestyle": "-", "linewidth": 1.1, "label": "error"}


def _new_figure(width_in: float, height_in: float) -> Any:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_in, height_in), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _title(result: CompareResult, column: str) -> str:
    m = result.angles[column]
    if math.isfinite(m.rmse):
        r = f"{m.r:.3f}" if math.isfinite(m.r) else "–"
        return f"{angle_label(column)}: RMSE {m.rmse:.2f}°, r {r}, peak error {m.peak:.2f}°"
    return f"{angle_label(column)}: too few samples ({m.n})"


def _draw(ax: Any, result: CompareResult, column: str) -> None:
    t = result.time_s
    t_first = float(t[0]) if t.size else 0.0
    w0 = result.window_s[0]
    if w0 > t_first:
        ax.axvspan(t_first, w0, color="0.93", zorder=0, label="not scored")
    ax.axhline(0.0, color="0.8", linewidth=0.6, zorder=1)
    ax.plot(t, result.optical_deg[column], zorder=3, **OPTICAL_STYLE)
    ax.plot(t, result.inertial_deg[column], zorder=2, **INERTIAL_STYLE)
    ax.plot(t, result.error_deg[column], zorder=4, **ERROR_STYLE)
    for task in result.tasks:
        if t.size and not float(t[0]) <= task.start_s <= float(t[-1]):
            continue  # outside the plot (compare warned): its label would break the layout
        ax.axvline(task.start_s, color="tab:orange", linestyle=":", linewidth=1.0, zorder=1)
        ax.annotate(task.name, (task.start_s, 1.0), xycoords=("data", "axes fraction"),
                    xytext=(2, -2), textcoords="offset points", va="top", fontsize=7,
                    color="tab:orange")
    if t.size:
        ax.set_xlim(t_first, float(t[-1]))
    ax.set_ylabel("angle (deg)")
    ax.grid(True, alpha=0.3)
    ax.set_title(_title(result, column), fontsize=10)


def _save(fig: Any, path: str | os.PathLike) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=DPI)


def plot_angle(result: CompareResult, column: str, path: str | os.PathLike) -> None:
    """One angle's figure (optical dashed, inertial solid, error grey), written atomically."""
    fig = _new_figure(10.0, 4.0)
    ax = fig.add_subplot()
    _draw(ax, result, column)
    ax.set_xlabel("time (s)")
    ax.legend(loc="upper right", fontsize=8, ncol=4, framealpha=0.9)
    _save(fig, path)


def plot_overview(result: CompareResult, path: str | os.PathLike) -> None:
    """All compared angles in stacked panels sharing the time axis, written atomically."""
    cols = result.columns
    fig = _new_figure(10.0, 2.3 * len(cols) + 0.9)
    axes = fig.subplots(len(cols), 1, sharex=True, squeeze=False)[:, 0]
    for ax, c in zip(axes, cols, strict=True):
        _draw(ax, result, c)
    axes[-1].set_xlabel("time (s)")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=4, fontsize=9)
    fig.suptitle("Inertial vs optical joint angles", fontsize=11)
    _save(fig, path)


# ---------------------------------------------------------------------------------------
# across recordings

# summary.png names the recording with the largest RMSE of an angle where it is more than
# this many times the angle's median RMSE over the recordings (an outlier, not just the top)
OUTLIER_RATIO = 1.5
SUMMARY_FIGURE_METRICS = (("rmse", "RMSE (deg)"), ("peak", "peak error (deg)"),
                          ("r", "Pearson r"))


def plot_summary(reports: Sequence[Mapping[str, Any]], labels: Sequence[str],
                 path: str | os.PathLike) -> None:
    """:func:`summary_figure` written atomically to ``path`` (``summary.png``)."""
    _save(summary_figure(reports, labels), path)


def summary_figure(reports: Sequence[Mapping[str, Any]], labels: Sequence[str]) -> Any:
    """``summary.png``: each recording's RMSE, peak error and r per angle, one dot each
    (spread sideways by a fixed pattern, not at random), the mean as a bar and ± SD as a
    line; the worst recording of each angle (largest RMSE) is named beside its dot when there
    are three or more and it is an outlier (over OUTLIER_RATIO times the angle's median).
    reports: report.json dicts; labels: (len(reports),) names. Returns the matplotlib
    Figure."""
    from ..config import ANGLE_COLUMNS

    rank = {c: i for i, c in enumerate(ANGLE_COLUMNS)}
    scored = [report_angles(rep) for rep in reports]
    cols = sorted(dict.fromkeys(c for angles in scored for c in angles),
                  key=lambda c: (rank.get(c, len(rank)), c))
    fig = _new_figure(max(6.0, 1.6 * len(cols) + 1.5), 8.0)
    axes = fig.subplots(len(SUMMARY_FIGURE_METRICS), 1, sharex=True, squeeze=False)[:, 0]
    for ax, (key, name) in zip(axes, SUMMARY_FIGURE_METRICS, strict=True):
        for i, c in enumerate(cols):
            vals = [(lab, float(v)) for lab, angles in zip(labels, scored, strict=True)
                    if (v := (angles.get(c) or {}).get(key)) is not None
                    and math.isfinite(float(v))]
            if not vals:
                continue
            y = np.array([v for _, v in vals])
            # a deterministic sideways spread: golden-ratio offsets in (-0.25, 0.25)
            x = i + 0.5 * (((np.arange(y.size) * 0.6180339887) % 1.0) - 0.5)
            ax.scatter(x, y, s=14, color="tab:blue", alpha=0.7, zorder=3, linewidths=0)
            mean = float(y.mean())
            ax.hlines(mean, i - 0.32, i + 0.32, color="black", linewidth=2.0, zorder=4)
            if y.size > 1:
                sd = float(y.std(ddof=1))
                ax.vlines(i + 0.36, mean - sd, mean + sd, color="black", linewidth=1.2,
                          zorder=4)
            k = int(np.argmax(y))
            if key == "rmse" and y.size > 2 and y[k] > OUTLIER_RATIO * np.median(y):
                ax.annotate(Path(vals[k][0]).name, (x[k], y[k]), xytext=(3, 3),
                            textcoords="offset points", fontsize=7, color="tab:red")
        ax.set_ylabel(name)
        ax.grid(True, axis="y", alpha=0.3)
    axes[-1].set_xticks(range(len(cols)), [angle_label(c) for c in cols], fontsize=9)
    fig.suptitle(f"Agreement across {len(reports)} recording(s): each dot one recording, "
                 "bar the mean, line ± SD", fontsize=10)
    return fig


# ---------------------------------------------------------------------------------------
# one recording's tracked angles (``armtrack plot``, ``track --plot``)

PLOT_BINS = 1500  # time bins of a long recording: each drawn as its min-max envelope
ANGLE_STYLE = {"color": "tab:blue", "linewidth": 1.0}
BAND_STYLE = {"color": "tab:blue", "alpha": 0.3, "linewidth": 0.0}
# what a positive value means (CONTRACT.md section 1, either arm), in each panel's title
POSITIVE = {"shoulder_flexion_deg": "+ arm raised forward",
            "shoulder_abduction_deg": "+ arm raised sideways",
            "shoulder_rotation_deg": "+ internal",
            "elbow_flexion_deg": "0 straight, + flexed",
            "forearm_pronation_deg": "+ palm turning down",
            "humeral_elevation_deg": "0 hanging, 90 horizontal"}


def _time_axis(t0: float, t1: float) -> tuple[float, str]:
    """Scale and label of the time axis: seconds up to 10 min, minutes up to 3 h, then hours."""
    span = t1 - t0
    if span <= 600.0:
        return 1.0, "time (s)"
    if span <= 3 * 3600.0:
        return 60.0, "time (min)"
    return 3600.0, "time (h)"


class Envelopes:
    """Per-bin extremes of a series read in pieces, for a figure whose memory does not grow
    with the recording (``armtrack plot`` reads a day-long CSV chunk by chunk).

    n_rows: rows in all (known beforehand); bins: how many equal runs of rows. Each
    :meth:`add` gives the next rows: time (n,) s and column -> (n,) values; the bins keep
    their first and last time and each column's min and max (NaN if a NaN fell in the bin,
    so gaps stay visible). With n_rows <= 2 x bins every row is its own bin (the samples).
    """

    def __init__(self, n_rows: int, bins: int = PLOT_BINS):
        self.n = int(n_rows)
        nb = self.n if self.n <= 2 * bins else bins
        self.edges = np.unique(np.linspace(0, self.n, nb + 1).astype(np.int64))
        m = self.edges.size - 1
        self.t_first = np.full(m, np.nan)
        self.t_last = np.full(m, np.nan)
        self.lo: dict[str, np.ndarray] = {}
        self.hi: dict[str, np.ndarray] = {}
        self.rows = 0

    @property
    def binned(self) -> bool:
        return self.edges.size - 1 < self.n

    def add(self, time_s: np.ndarray, values: Mapping[str, np.ndarray]) -> None:
        t = np.asarray(time_s, dtype=float)
        k = t.size
        if k == 0:
            return
        r0, r1 = self.rows, self.rows + k
        if r1 > self.n:
            raise ValueError(f"more rows than the {self.n} announced")
        # the bins these rows fall in, and where each bin's run starts within them
        b0 = int(np.searchsorted(self.edges, r0, side="right")) - 1
        inner = self.edges[(self.edges > r0) & (self.edges < r1)] - r0
        starts = np.r_[0, inner].astype(np.int64)
        ids = np.arange(b0, b0 + starts.size)
        ends = np.r_[starts[1:], k] - 1
        first = np.isnan(self.t_first[ids])
        self.t_first[ids] = np.where(first, t[starts], self.t_first[ids])
        self.t_last[ids] = t[ends]
        for c, v in values.items():
            v = np.asarray(v, dtype=float)
            lo = self.lo.setdefault(c, np.full(self.t_first.size, np.inf))
            hi = self.hi.setdefault(c, np.full(self.t_first.size, -np.inf))
            # NaN propagates through reduceat and np.minimum: a gap stays NaN
            lo[ids] = np.minimum(lo[ids], np.minimum.reduceat(v, starts))
            hi[ids] = np.maximum(hi[ids], np.maximum.reduceat(v, starts))
        self.rows = r1

    def x(self) -> np.ndarray:
        """(M,) s, each bin's centre (a row's own time when every row is a bin)."""
        return 0.5 * (self.t_first + self.t_last)


def _envelope(t: np.ndarray, y: np.ndarray, bins: int
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x, lo, hi) of y (N,) over ``bins`` equal runs of samples (:class:`Envelopes`)."""
    env = Envelopes(t.size, bins)
    env.add(t, {"y": y})
    return env.x(), env.lo["y"], env.hi["y"]


def plot_track(env: Envelopes, columns: Sequence[str], path: str | os.PathLike,
               **kwargs: Any) -> None:
    """:func:`track_figure` written atomically to ``path`` (PNG)."""
    _save(track_figure(env, columns, **kwargs), path)


def track_figure(env: Envelopes, columns: Sequence[str], *, band: Sequence[str] = (),
                 still_s: tuple[float, float] | None = None,
                 predicted_s: Sequence[tuple[float, float]] = (), title: str = "") -> Any:
    """The matplotlib Figure of one recording's tracked angles, one panel per column.

    env: the rows' :class:`Envelopes` with, for each name in ``columns`` (deg, drawn top to
    bottom: the five contract angles, then e.g. the humeral elevation), its values under
    that name and, for those in ``band``, the angle -/+ 2 sd under ``<name>-`` and
    ``<name>+`` (drawn as a shaded band); still_s: (start, end) s of the calibration still
    period, shaded grey; predicted_s: (start, end) s of stretches without a sensor reading
    (the filter predicted them), shaded red. A binned env (more than 2 x its bins rows)
    shows the min-max envelope of every bin instead of the samples (an hour at 128 Hz would
    be 460 800 points a line), so a peak shorter than a bin is still drawn at its height;
    the time axis is in s up to 10 min, in min up to 3 h, then in h. 10 in wide, 1.7 in per
    panel + 1 in, 150 dpi. Shadings outside the plotted time are left out (and from the
    legend).
    """
    x = env.x()
    t0, t1 = (float(x[0]), float(x[-1])) if x.size else (0.0, 1.0)
    if env.binned and x.size:
        t0, t1 = float(env.t_first[0]), float(env.t_last[-1])
    scale, xlabel = _time_axis(t0, t1)
    fig = _new_figure(10.0, 1.7 * len(columns) + 1.0)
    axes = fig.subplots(len(columns), 1, sharex=True, squeeze=False)[:, 0]
    spans = [(a, b) for a, b in predicted_s if b >= t0 and a <= t1]
    still = still_s if still_s is not None and still_s[1] >= t0 and still_s[0] <= t1 else None
    for ax, c in zip(axes, columns, strict=True):
        if still is not None:
            ax.axvspan(still[0] / scale, still[1] / scale, color="0.9", zorder=0,
                       label="still period")
        for k, (a, b) in enumerate(spans):
            ax.axvspan(a / scale, b / scale, color="tab:red", alpha=0.15, zorder=0,
                       label="no reading (predicted)" if k == 0 else None)
        if c in band:
            ax.fill_between(x / scale, env.lo[c + "-"], env.hi[c + "+"], zorder=1,
                            label="±2 sd", **BAND_STYLE)
        if env.binned:
            ax.fill_between(x / scale, env.lo[c], env.hi[c], zorder=2,
                            color=ANGLE_STYLE["color"], linewidth=0.6,
                            edgecolor=ANGLE_STYLE["color"], label="angle")
        else:
            ax.plot(x / scale, env.lo[c], zorder=2, label="angle", **ANGLE_STYLE)
        ax.set_ylabel("deg")
        what = [POSITIVE[c]] if c in POSITIVE else []
        what += [] if c in band or not band else ["no sd band"]
        ax.set_title(angle_label(c) + (f" ({'; '.join(what)})" if what else ""),
                     fontsize=9, loc="left")
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlim(t0 / scale, t1 / scale)
    axes[-1].set_xlabel(xlabel)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=4, fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    return fig
