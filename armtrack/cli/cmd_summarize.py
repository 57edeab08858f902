"""``armtrack summarize``: agreement across recordings (means and spreads per angle)."""

from __future__ import annotations

import json
import shlex
from pathlib import Path
from typing import Any

import click

from ..compare import METRIC_KEYS
from ..errors import InputError

_REQUIRED = ("angles", "clock_offset_s", "offsets_deg", "excluded_fraction")


@click.command(context_settings={"help_option_names": ["-h", "--help"]})
@click.argument("report_dirs", nargs=-1, required=True,
                type=click.Path(path_type=Path), metavar="REPORT_DIR...")
@click.option("-o", "--output", "out_dir", type=click.Path(file_okay=False, path_type=Path),
              default=None, metavar="OUT_DIR",
              help="Write summary.md, summary.csv and summary.png here (without it, only "
                   "print the table).")
@click.option("--no-figures", is_flag=True,
              help="With -o: write the tables only, not summary.png.")
def command(report_dirs: tuple[Path, ...], out_dir: Path | None, no_figures: bool) -> None:
    """Mean ± SD across recordings of each angle's RMSE, r, peak error, bias and MAE.

    Each REPORT_DIR is the output of `armtrack compare -o` (its report.json is read; a
    report.json path is accepted too), or a folder holding reports below it: a `batch`
    OUTPUT_DIR (the reports of the recordings its batch-summary.json lists) or any other
    folder (every report.json below it). Like the seed paper's Tables
    II and III: one row per angle, and one per task and angle where the reports have
    tasks. With -o, summary.png shows each recording's RMSE, peak error and r per angle.

    A report named directly that cannot be used is an error (exit 2); one found in a
    folder is left out with a warning naming it and why, unless none of the folder's is
    usable (exit 2).
    """
    from ..io.atomic import atomic_write
    from ..reporting.tables import summarize_reports, summary_csv, summary_markdown

    # each report once (a glob and a name, dir and dir/report.json): its label and its
    # contents, None where it was left out
    read: dict[Path, tuple[str, dict[str, Any] | None]] = {}
    left_out: list[tuple[str, str]] = []  # (label, why)
    for arg in report_dirs:
        found = reports_below(arg)
        if found is None:  # a report named directly: a bad one is an error, as it was
            key = _report_file(arg).resolve()
            if key in read and read[key][1] is None:
                read_report(arg)  # left out of a folder given before, but named: an error
            if key in read:
                _warn(f"{arg}: the same report as {read[key][0]}; counted once")
                continue
            read[key] = (str(arg), read_report(arg))
            continue
        paths, note = found
        if not paths:
            raise InputError("no report.json in this directory or below it (expected the "
                             "output folder of `armtrack compare -o`, or a folder with such "
                             "folders below it)", arg)
        click.echo(f"{arg}: {len(paths)} report(s): {note}", err=True)
        usable = 0
        for p in paths:
            key = _report_file(p).resolve()
            if key in read:
                if read[key][1] is not None:  # a bad one was warned about already
                    _warn(f"{p}: the same report as {read[key][0]}; counted once")
                    usable += 1
                continue
            try:
                report = read_report(p)
            except InputError as exc:
                # one bad report of a study must not cost the summary of the others
                why = exc.message if exc.path is not None else str(exc)
                where = exc.path or str(p)
                _warn(f"{where}: left out of the summary: {why}")
                left_out.append((where, why))
                read[key] = (str(p), None)
                continue
            read[key] = (str(p), report)
            usable += 1
        if not usable:
            raise InputError(f"none of the {len(paths)} report(s) found is usable (the "
                             "warnings above say why); make them again with `armtrack "
                             "compare -o` or `armtrack batch`", arg)
    labels = [label for label, rep in read.values() if rep is not None]
    reports = [rep for _, rep in read.values() if rep is not None]
    for line in mixed_settings(reports, labels):
        _warn(line)
    summary = summarize_reports(reports)
    md = summary_markdown(summary, labels, reports, left_out)
    click.echo(md, nl=False)
    if out_dir is not None:
        with atomic_write(out_dir / "summary.csv", "w", encoding="utf-8", newline="") as fh:
            fh.write(summary_csv(summary))
        with atomic_write(out_dir / "summary.md", "w", encoding="utf-8") as fh:
            fh.write(md)
        if no_figures:
            click.echo(f"wrote summary.md and summary.csv to {out_dir}")
        else:
            from ..reporting.figures import plot_summary

            plot_summary(reports, labels, out_dir / "summary.png")
            click.echo(f"wrote summary.md, summary.csv and summary.png to {out_dir}")


def _warn(text: str) -> None:
    click.echo(f"armtrack: warning: {text}", err=True)


def _report_file(path: Path) -> Path:
    return path / "report.json" if path.is_dir() else path


def _visible_reports_below(path: Path) -> list[Path]:
    """The folders of every report.json below ``path``, sorted; hidden folders (a running
    or killed batch's staged ``.NAME.*.tmp.report``) are left out."""
    return sorted(p.parent for p in path.rglob("report.json") if p.is_file()
                  and not any(part.startswith(".") for part in p.relative_to(path).parts))


def reports_below(path: Path) -> tuple[list[Path], str] | None:
    """The report folders below ``path`` and where they came from (the text after "N
    report(s): " on stderr), or None when ``path`` is a report itself (a file, or a folder
    with a report.json of its own, or not there at all). [] for a folder with none below.

    A batch OUTPUT_DIR (it holds ``batch-summary.json``): the reports of the recordings its
    last run lists with a report (``NAME.report`` beside each one's angles), so that the
    old outputs of a recording since removed from INPUT_DIR, or one that failed this time,
    are not counted; the note says how many recordings it lists, failed and had no optical
    reference. One that lists no report is an error that says so and how many report.json
    lie below it (the batch does not vouch for those: they are not read). Any other folder:
    :func:`_visible_reports_below`.
    """
    if not path.is_dir() or (path / "report.json").exists():
        return None
    from ..batch import SUMMARY_JSON

    summary = path / SUMMARY_JSON
    if not summary.is_file():
        return _visible_reports_below(path), "below it"
    try:
        doc = json.loads(summary.read_text(encoding="utf-8"))
        rows = doc["recordings"]
        rel = [Path(r["recording"]) for r in rows if r.get("report")]
        failed = sum(r.get("status") not in ("ok", "skipped") for r in rows)
        # done without a report: no optical reference, or one that could not be compared
        # (the row names its optical file then, and warns why)
        ok = [r for r in rows if r.get("status") in ("ok", "skipped") and not r.get("report")]
        not_compared = sum(bool(r.get("optical")) for r in ok)
        no_optical = len(ok) - not_compared
        interrupted = doc.get("interrupted") is True
    except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError,
            AttributeError) as exc:
        raise InputError(f"cannot read the batch's recordings ({exc}); run the batch "
                         "again, or give the report folders themselves", summary) from None
    listed = (f"of the {len(rows)} recording(s) it lists, {failed} failed and {no_optical} "
              "had no optical reference (no report)"
              + (f", {not_compared} an optical file that could not be compared (its row's "
                 "warnings say why)" if not_compared else "")
              + ("; that run was interrupted: run the batch again to finish it"
                 if interrupted else ""))
    if not rel:
        old = _visible_reports_below(path)
        tail = ("nothing to summarize" if not old else
                f"{len(old)} report.json file(s) lie below the folder from earlier runs, "
                "not read as the batch does not vouch for them: run the batch again, or "
                "name them (armtrack summarize $(find "
                f"{shlex.quote(str(path))} -name report.json -not -path '*/.*'))")
        raise InputError(f"lists no report ({listed}); {tail}", summary)
    return ([path / r.parent / f"{r.stem}.report" for r in rel],
            f"the reports of its last batch run ({SUMMARY_JSON}); {listed}")


# what a report's metrics depend on: reports that differ in one are not alike
_SETTINGS = ("skip_s", "align", "remove_offset", "max_gap_frames", "valid_mask")


def mixed_settings(reports: list[dict[str, Any]], labels: list[str]) -> list[str]:
    """One line per compare setting (and the armtrack version) in which the reports differ,
    naming which reports have which value (a report without the key: 'not recorded'); one
    for the angles whose r compare said little about in some reports; one for reports
    without the humeral elevation."""
    def value(rep: dict[str, Any], key: str) -> str:
        where = rep if key == "armtrack_version" else rep.get("settings")
        v = where.get(key) if isinstance(where, dict) else None
        return "not recorded" if v is None else json.dumps(v)

    lines = []
    for key in (*_SETTINGS, "armtrack_version"):
        groups: dict[str, list[str]] = {}
        for rep, label in zip(reports, labels, strict=True):
            groups.setdefault(value(rep, key), []).append(label)
        if len(groups) > 1:
            parts = [f"{v} in {', '.join(names[:3])}"
                     + (f" and {len(names) - 3} more" if len(names) > 3 else "")
                     for v, names in groups.items()]
            lines.append(f"the reports differ in {key} ({'; '.join(parts)}): their metrics "
                         "are averaged as they are; make them with the same settings for a "
                         "fair summary")
    # an r compare said little about (the angle barely moves against the error) averaged in
    from ..config import ANGLE_COLUMNS

    counts = []
    for c in ANGLE_COLUMNS:
        n = sum(any(isinstance(w, str) and w.startswith(f"{c}: the optical angle moves little")
                    for w in rep.get("warnings") or []) for rep in reports)
        if n:
            counts.append(f"{c} in {n} of {len(reports)}")
    if counts:
        lines.append("the mean r includes reports whose r says little, as compare warned (the "
                     f"angle moves little against the error there): {'; '.join(counts)}; "
                     "judge those angles by their RMSE")
    old = [label for rep, label in zip(reports, labels, strict=True) if "derived" not in rep]
    if old and len(old) < len(reports):
        lines.append(f"{len(old)} of {len(reports)} reports have no humeral elevation (made by "
                     f"an armtrack before it: {', '.join(old[:3])}"
                     + (f" and {len(old) - 3} more" if len(old) > 3 else "")
                     + "): its row counts only the others; compare them again to include it")
    return lines


def read_report(path: Path) -> dict[str, Any]:
    """The report.json of a report directory (or the file itself), with its keys checked."""
    file = path / "report.json" if path.is_dir() else path
    try:
        text = file.read_text(encoding="utf-8")
    except FileNotFoundError:
        what = "no report.json in it" if path.is_dir() else "not found"
        raise InputError(f"{what} (expected the output folder of `armtrack compare -o`)",
                         path) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read: {exc}", file) from None
    try:
        report = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"not valid JSON: {exc}", file) from None
    missing = [k for k in _REQUIRED if not isinstance(report, dict) or k not in report]
    if missing:
        raise InputError(f"not an armtrack compare report: missing {', '.join(missing)}", file)
    problem = _malformed(report)
    if problem is not None:
        raise InputError(f"not an armtrack compare report: {problem}; make it again with "
                         "`armtrack compare -o`", file)
    return report


def _malformed(report: dict[str, Any]) -> str | None:
    """The first thing in a report dict that summarize cannot use (naming its key), or None."""
    def angles_problem(angles: Any, where: str) -> str | None:
        if not isinstance(angles, dict):
            return f"'{where}' is {type(angles).__name__}, expected a table of angles"
        for col, m in angles.items():
            if not isinstance(m, dict):
                return f"'{where}.{col}' is {m!r}, expected the angle's metrics"
            # every metric, or the angle would count in one column and not in another
            # (the Recordings column counts the RMSEs, r is averaged over the rs)
            missing = [k for k in METRIC_KEYS if k not in m]
            if missing:
                return (f"'{where}.{col}' has no {', '.join(missing)}, expected all of "
                        f"{', '.join(METRIC_KEYS)} (null where undefined)")
            for k, v in m.items():
                if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float))):
                    return f"'{where}.{col}.{k}' is {v!r}, expected a number or null"
        return None

    p = angles_problem(report["angles"], "angles")
    if p is None and report.get("derived") is not None:  # absent before armtrack had it
        p = angles_problem(report["derived"], "derived")
    if p is not None:
        return p
    tasks = report.get("tasks")
    if tasks is None:
        return None
    if not isinstance(tasks, list):
        return f"'tasks' is {tasks!r}, expected a list"
    for i, t in enumerate(tasks):
        if not isinstance(t, dict) or "name" not in t or "angles" not in t:
            return f"'tasks[{i}]' is {t!r}, expected a task with a name and angles"
        p = angles_problem(t["angles"], f"tasks[{i}].angles")
        if p is None and t.get("derived") is not None:
            p = angles_problem(t["derived"], f"tasks[{i}].derived")
        if p is not None:
            return p
    return None
