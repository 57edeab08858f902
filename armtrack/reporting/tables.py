"""Markdown and CSV tables of agreement metrics, in the style of the seed paper's Tables II/III.

Everything here works on the ``report.json`` dict (:meth:`armtrack.compare.CompareResult.
to_json_dict`), so a report can be re-tabulated from its JSON alone. Functions return
text; the caller writes it (atomically).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd

from ..config import ANGLE_COLUMNS

ALL_TASKS = "(all)"  # the ``task`` value of whole-recording rows in summary tables
SUMMARY_METRICS = ("rmse", "r", "peak", "bias", "mae")
_DIGITS = {"rmse": 2, "r": 3, "peak": 2, "bias": 2, "mae": 2}
_HEADINGS = {"rmse": "RMSE (°)", "r": "r", "peak": "Peak error (°)", "bias": "Bias (°)",
             "mae": "MAE (°)"}
_ORDER = ("r", "rmse", "peak", "bias", "mae")  # the paper's column order: r, RMSE, peak


def angle_label(column: str) -> str:
    """Human name of an angle column: ``shoulder_flexion_deg`` -> ``Shoulder flexion``."""
    base = column[:-4] if column.endswith("_deg") else column
    return base.replace("_", " ").capitalize()


def fmt(x: Any, digits: int = 2, missing: str = "–") -> str:
    """A number with ``digits`` decimals; None/NaN as ``missing`` (an en dash)."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return missing
    text = f"{float(x):.{digits}f}"
    return text[1:] if text.startswith("-") and float(text) == 0.0 else text  # no "-0.00"


def _markdown(header: Sequence[str], rows: Sequence[Sequence[str]],
              align: Sequence[str] | None = None) -> str:
    align = align or ["l"] + ["r"] * (len(header) - 1)
    rule = ["---:" if a == "r" else "---" for a in align]
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join(rule) + " |"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def metrics_rows(angles: Mapping[str, Mapping[str, Any]]) -> list[list[str]]:
    """Rows [angle, r, RMSE, peak, bias, MAE, n] as text, for one ``angles`` mapping."""
    return [
        [angle_label(c)] + [fmt(m.get(k), _DIGITS[k]) for k in _ORDER] + [str(m.get("n", 0))]
        for c, m in angles.items()
    ]


def metrics_markdown(angles: Mapping[str, Mapping[str, Any]]) -> str:
    """A Markdown table like the paper's Table II: one row per angle."""
    header = ["Angle"] + [_HEADINGS[k] for k in _ORDER] + ["n"]
    return _markdown(header, metrics_rows(angles))


def report_markdown(report: Mapping[str, Any], figures: Sequence[str] = ()) -> str:
    """The text of ``report.md`` for one comparison (``report`` is the report.json dict).

    figures: file names (relative to the report) to link at the end.
    """
    src = report.get("sources", {})
    settings = report.get("settings", {})
    lines = ["# Inertial vs optical joint angles", ""]
    lines.append(f"- inertial angles: `{src.get('angles', '?')}`")
    lines.append(f"- optical reference: `{src.get('optical', '?')}`")
    w0, w1 = report.get("window_s", [math.nan, math.nan])
    lines.append(
        f"- scored window: {fmt(w0, 3)}–{fmt(w1, 3)} s on the inertial clock "
        f"(the first {fmt(settings.get('skip_s'), 1)} s are not scored)"
    )
    align = report.get("alignment")
    if align:
        edge = " — at the end of the searched range, check it" if align.get("at_edge") else ""
        lines.append(
            f"- clock offset: {report['clock_offset_s']:+.4f} s, estimated by cross-correlation "
            f"within ±{fmt(align.get('max_lag_s'), 1)} s (mean r {fmt(align.get('score'), 3)})"
            f"{edge}; t_inertial = t_optical + offset"
        )
    else:
        lines.append("- clock offset: 0 s (clocks taken as synchronised; `--align` estimates it)")
    still = report.get("still_period_s")
    if still:
        offs = ", ".join(f"{angle_label(c)} {v:+.2f}°" for c, v in report["offsets_deg"].items())
        lines.append(f"- offsets removed (mean inertial − optical over the still period "
                     f"{fmt(still[0], 2)}–{fmt(still[1], 2)} s): {offs}")
    else:
        lines.append("- offsets removed: none (`--remove-offset` subtracts the still-period "
                     "difference)")
    pct = 100.0
    lines.append(
        f"- excluded: {report['excluded_fraction'] * pct:.2f} % of {report.get('n_total', '?')} "
        f"samples (optical gaps > {settings.get('max_gap_frames', '?')} frames "
        f"{report.get('excluded_gap_fraction', 0) * pct:.2f} %, rows flagged invalid "
        f"{report.get('excluded_invalid_fraction', 0) * pct:.2f} %, no inertial sample "
        f"{report.get('excluded_inertial_fraction', 0) * pct:.2f} %); bridged by interpolation: "
        f"{report.get('bridged_fraction', 0) * pct:.2f} %"
    )
    lines += ["", "Error e = inertial − optical; bias = mean e, peak = max |e|.", ""]
    lines.append(metrics_markdown(report["angles"]))
    derived = report.get("derived") or {}
    if derived:
        lines += ["", "Derived from the shoulder flexion and abduction of each input: the "
                  "humeral elevation (ISB, the humerus's angle from the downward vertical; no "
                  "Euler sequence, no gimbal lock), on the rows where both are scored.", "",
                  metrics_markdown(derived)]
    tasks = report.get("tasks") or []
    if tasks:
        lines += ["", "## Tasks", ""]
        for t in tasks:
            lines += [f"### {t['name']} ({fmt(t['start_s'], 2)}–{fmt(t['end_s'], 2)} s)", ""]
            lines += [metrics_markdown(report_angles(t)), ""]
    for w in report.get("warnings") or []:
        lines += ["", f"> warning: {w}"]
    if figures:
        lines += ["", "## Figures", ""]
        lines += [f"![{f}]({f})" for f in figures]
    return "\n".join(lines).rstrip() + "\n"


# ---------------------------------------------------------------------------------------
# across recordings


def report_angles(report: Mapping[str, Any]) -> dict[str, Mapping[str, Any]]:
    """The angles a report (or one of its tasks) scored: its ``angles`` (the five
    compared), then its ``derived`` ones (the humeral elevation; absent from reports of
    armtrack before it)."""
    return {**report["angles"], **(report.get("derived") or {})}


def summarize_reports(reports: Sequence[Mapping[str, Any]]) -> pd.DataFrame:
    """Mean and spread of the metrics across recordings, per angle (and per task).

    reports: report.json dicts. Returns a long table, one row per (task, angle): columns
    ``task`` (:data:`ALL_TASKS` for whole recordings, else the task name), ``angle``,
    ``n_recordings`` (reports with an RMSE for it) and ``<metric>_mean``, ``<metric>_sd``
    for rmse, r, peak, bias, mae (sample SD, ddof = 1; NaN with one recording). Missing
    (null) metrics are left out of the means; the humeral elevation a report derives
    (:func:`report_angles`) is summarised after the five. A task that occurs several times in one
    report (a repeated annotation) counts once for that recording, with the mean of its
    occurrences. Angles come in the contract's order, the tasks in order of appearance.
    """
    values: dict[tuple[str, str], dict[str, list[float]]] = {}
    order: list[tuple[str, str]] = []

    def add(task: str, angle_tables: Sequence[Mapping[str, Mapping[str, Any]]]) -> None:
        """One recording's metrics of ``task``: the mean over its occurrences."""
        cols = dict.fromkeys(c for angles in angle_tables for c in angles)
        for col in cols:
            key = (task, col)
            if key not in values:
                values[key] = {k: [] for k in SUMMARY_METRICS}
                order.append(key)
            for k in SUMMARY_METRICS:
                vs = [float(a[col][k]) for a in angle_tables
                      if col in a and a[col].get(k) is not None and math.isfinite(float(a[col][k]))]
                if vs:
                    values[key][k].append(float(np.mean(vs)))

    for rep in reports:
        add(ALL_TASKS, [report_angles(rep)])
    for rep in reports:
        by_name: dict[str, list[Mapping[str, Mapping[str, Any]]]] = {}
        for t in rep.get("tasks") or []:
            by_name.setdefault(str(t["name"]), []).append(report_angles(t))
        for name, tables in by_name.items():
            add(name, tables)

    rank = {c: i for i, c in enumerate(ANGLE_COLUMNS)}
    tasks = list(dict.fromkeys(t for t, _ in order))
    order.sort(key=lambda key: (tasks.index(key[0]), rank.get(key[1], len(rank)), key[1]))
    rows = []
    for task, col in order:
        v = values[(task, col)]
        row: dict[str, Any] = {"task": task, "angle": col, "n_recordings": len(v["rmse"])}
        for k in SUMMARY_METRICS:
            a = np.asarray(v[k])
            row[f"{k}_mean"] = float(a.mean()) if a.size else math.nan
            row[f"{k}_sd"] = float(a.std(ddof=1)) if a.size > 1 else math.nan
        rows.append(row)
    columns = ["task", "angle", "n_recordings"] + [
        f"{k}_{s}" for k in SUMMARY_METRICS for s in ("mean", "sd")]
    return pd.DataFrame(rows, columns=columns)


def _mean_sd(row: Mapping[str, Any], k: str) -> str:
    mean, sd = row[f"{k}_mean"], row[f"{k}_sd"]
    if not math.isfinite(mean):
        return "–"
    d = _DIGITS[k]
    return f"{fmt(mean, d)} ± {fmt(sd, d)}" if math.isfinite(sd) else fmt(mean, d)


def summary_markdown(summary: pd.DataFrame, labels: Sequence[str] = (),
                     reports: Sequence[Mapping[str, Any]] = (),
                     left_out: Sequence[tuple[str, str]] = ()) -> str:
    """``summary.md``: mean ± SD across recordings per angle (Table II style), per task
    and angle (Table III style) and, given ``labels`` and ``reports``, each recording's RMSE.

    left_out: (report, why) of the reports found that could not be used: counted in the
    first sentence and listed at the end, so the summary says what it does not include.
    """
    metric_head = [_HEADINGS[k] for k in _ORDER]
    lines = ["# Agreement across recordings", ""]
    n_rec = len(reports) if reports else int(summary["n_recordings"].max() or 0)
    more = (f" {len(left_out)} report(s) found were left out as unusable (listed at the "
            "end)." if left_out else "")
    lines.append(f"Mean ± SD across {n_rec} recording(s); e = inertial − optical.{more}")
    lines.append("")
    whole = summary[summary["task"] == ALL_TASKS]
    rows = [[angle_label(r["angle"]), str(r["n_recordings"])] + [_mean_sd(r, k) for k in _ORDER]
            for _, r in whole.iterrows()]
    lines.append(_markdown(["Angle", "Recordings", *metric_head], rows))
    tasks = summary[summary["task"] != ALL_TASKS]
    if len(tasks):
        lines += ["", "## Per task", ""]
        rows = [[str(r["task"]), angle_label(r["angle"]), str(r["n_recordings"])]
                + [_mean_sd(r, k) for k in _ORDER] for _, r in tasks.iterrows()]
        lines.append(_markdown(["Task", "Angle", "Recordings", *metric_head], rows,
                               align=["l", "l"] + ["r"] * (1 + len(metric_head))))
    if labels and reports:
        rank = {c: i for i, c in enumerate(ANGLE_COLUMNS)}
        cols = sorted(dict.fromkeys(c for rep in reports for c in report_angles(rep)),
                      key=lambda c: (rank.get(c, len(rank)), c))
        lines += ["", "## RMSE (°) per recording", ""]
        rows = [[f"`{lab}`"] + [fmt((report_angles(rep).get(c) or {}).get("rmse"))
                                for c in cols]
                for lab, rep in zip(labels, reports, strict=True)]
        lines.append(_markdown(["Recording", *[angle_label(c) for c in cols]], rows))
    if left_out:
        lines += ["", "## Left out", ""]
        lines += [f"- `{lab}`: {why}" for lab, why in left_out]
    return "\n".join(lines).rstrip() + "\n"


def summary_csv(summary: pd.DataFrame) -> str:
    """``summary.csv`` text: the :func:`summarize_reports` table, empty cells for NaN."""
    return summary.to_csv(index=False, float_format="%.6f", na_rep="", lineterminator="\n")
