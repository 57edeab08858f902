"""`armtrack compare` and `armtrack summarize` through click: exit codes, text, files."""

from __future__ import annotations

import json
import math
import re
import sys
import types

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from armtrack import __version__
from armtrack.cli import main
from armtrack.compare import ELEVATION
from armtrack.config import ANGLE_COLUMNS
from armtrack.io.csvfiles import write_angles_csv

FS = 60.0  # Hz, optical
A = 30.0  # deg
W = 2 * np.pi * 0.5  # rad/s: 0.5 Hz, 120 optical samples per period
ENV = {"NO_COLOR": "1", "COLUMNS": "120"}


def run(*args: str):
    return CliRunner(env=ENV).invoke(main, [str(a) for a in args], catch_exceptions=False)


def write_pair(tmp_path, phi=0.5, offset=0.0, shift_s=0.0, n=780, name="rec"):
    """angles.csv (128 Hz, A sin(w(t - shift) + phi) + offset) and optical.csv (60 Hz,
    A sin(wt)) with all five angles; returns their paths. The inertial record runs from 0
    to 13.0 s (1664 samples), past the last optical sample at 779/60 s."""
    t_opt = np.arange(n) / FS
    t_in = np.arange(1664) / 128.0
    ang = A * np.sin(W * (t_in - shift_s) + phi) + offset
    a_path = tmp_path / f"{name}.angles.csv"
    write_angles_csv(a_path, t_in, np.repeat(ang[:, None], 5, 1))
    o_path = tmp_path / f"{name}.optical.csv"
    opt = pd.DataFrame({"time_s": t_opt, **{c: A * np.sin(W * t_opt) for c in ANGLE_COLUMNS}})
    opt.to_csv(o_path, index=False, float_format="%.6f")
    return a_path, o_path


def one_error_line(result) -> str:
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("armtrack: error: "), result.stderr
    assert "Traceback" not in result.output
    return lines[0]


# --------------------------------------------------------------------------- success


def test_compare_writes_report_tables_and_readable_figures(tmp_path):
    from matplotlib.image import imread

    a, o = write_pair(tmp_path, phi=0.5)
    out = tmp_path / "report"
    res = run("compare", a, o, "-o", out)
    assert res.exit_code == 0, res.output
    # the terminal table (plain text: not a terminal) and the summary lines
    assert "Shoulder flexion" in res.stdout and "RMSE (deg)" in res.stdout
    assert "clock offset: 0 s" in res.stdout and "excluded: 0.00 %" in res.stdout
    names = {p.name for p in out.iterdir()}
    assert names == {"report.json", "report.md", "overview.png",
                     *(f"{c}.png" for c in ANGLE_COLUMNS)}
    rep = json.loads((out / "report.json").read_text())
    expected = A * math.sqrt(1 - math.cos(0.5))
    # 128 Hz -> 60 Hz linear interpolation errs by <= h^2 A w^2 / 8 ~ 2.3e-3 deg, and the CSVs'
    # %.6f rounding adds <= 5e-7 deg
    assert rep["angles"][ANGLE_COLUMNS[0]]["rmse"] == pytest.approx(expected, abs=3e-3)
    assert rep["angles"][ANGLE_COLUMNS[0]]["n"] == 600
    md = (out / "report.md").read_text()
    assert "| Angle | r | RMSE (°) | Peak error (°) | Bias (°) | MAE (°) | n |" in md
    assert f"| Shoulder flexion | 0.878 | {expected:.2f} |" in md  # r = cos(0.5)
    for png in [out / "overview.png", *(out / f"{c}.png" for c in ANGLE_COLUMNS)]:
        data = png.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n"
        assert len(data) > 10_000
        img = imread(png)
        assert img.ndim == 3 and img[..., :3].std() > 0.01  # not blank
    h, w = imread(out / f"{ANGLE_COLUMNS[0]}.png").shape[:2]
    assert (w, h) == (1500, 600)  # 10 x 4 in at 150 dpi


def test_compare_without_output_writes_nothing(tmp_path):
    a, o = write_pair(tmp_path)
    before = set(tmp_path.iterdir())
    res = run("compare", a, o)
    assert res.exit_code == 0 and "Elbow flexion" in res.stdout
    assert set(tmp_path.iterdir()) == before


def test_align_and_remove_offset_are_reported(tmp_path):
    a, o = write_pair(tmp_path, phi=0.0, offset=6.0, shift_s=0.25)
    out = tmp_path / "r"
    res = run("compare", a, o, "-o", out, "--align", "--remove-offset", "--no-figures")
    assert res.exit_code == 0, res.output
    rep = json.loads((out / "report.json").read_text())
    # a sine is periodic, but +-2 s covers one period only at the edges: the true lag wins
    assert rep["clock_offset_s"] == pytest.approx(0.25, abs=0.1 / FS)
    assert rep["offsets_deg"] == pytest.approx(dict.fromkeys(ANGLE_COLUMNS, 6.0), abs=1e-2)
    assert rep["angles"][ANGLE_COLUMNS[0]]["rmse"] < 1e-2  # only interpolation error left
    assert "clock offset: +0.25" in res.stdout and "offsets removed" in res.stdout
    assert sorted(p.name for p in out.iterdir()) == ["report.json", "report.md"]


def test_ref_ok_excludes_flagged_rows(tmp_path):
    a, o = write_pair(tmp_path)
    t = pd.read_csv(o)["time_s"]
    ok = np.ones(len(t), int)
    ok[300:330] = 0  # 30 rows inside the scored window (rows 180-779)
    extra = tmp_path / "rec.optical_extra.csv"
    pd.DataFrame({"time_s": t, "ref_ok": ok}).to_csv(extra, index=False, float_format="%.6f")
    out = tmp_path / "r"
    res = run("compare", a, o, "--ref-ok", extra, "-o", out, "--no-figures")
    assert res.exit_code == 0, res.output
    rep = json.loads((out / "report.json").read_text())
    assert rep["excluded_invalid_fraction"] == 30 / 600  # same rows in every angle
    assert rep["excluded_fraction"] == 30 / 600
    assert rep["angles"][ANGLE_COLUMNS[0]]["n"] == 570


def test_segments_give_per_task_metrics(tmp_path):
    a, o = write_pair(tmp_path)
    seg = tmp_path / "segments.csv"
    seg.write_text("start_s,end_s,name\n3,8,reach\n8,13,touch nose\n")
    out = tmp_path / "r"
    res = run("compare", a, o, "--segments", seg, "-o", out, "--no-figures")
    assert res.exit_code == 0, res.output
    tasks = json.loads((out / "report.json").read_text())["tasks"]
    assert [t["name"] for t in tasks] == ["reach", "touch nose"]
    assert tasks[0]["angles"][ANGLE_COLUMNS[0]]["n"] == 300  # 5 s at 60 Hz
    assert "### reach (3.00–8.00 s)" in (out / "report.md").read_text()
    assert "RMSE (deg) per task" in res.stdout and "touch nose" in res.stdout
    # the per-task table ends with the humeral elevation, as the angles' table does
    per_task = res.stdout.split("RMSE (deg) per task", 1)[1]
    header = next(x for x in per_task.splitlines() if "task" in x and "from-to" in x)
    assert header.rstrip(" |").endswith("elevation")  # "Humeral" on the line above
    row = next(x for x in per_task.splitlines() if "reach" in x)
    elev = tasks[0]["derived"]["humeral_elevation_deg"]["rmse"]
    assert row.rstrip(" |").split()[-1] == f"{elev:.2f}"


def test_a_task_with_too_few_samples_is_named_in_a_warning(tmp_path):
    """A segment past the data (50-60 s) and one of 0.05 s (3 samples at 60 Hz): null
    metrics and, as docs/compare.md says, a warning naming each task (before: none)."""
    a, o = write_pair(tmp_path)
    seg = tmp_path / "segments.csv"
    seg.write_text("start_s,end_s,name\n3,8,reach\n4,4.05,blink\n50,60,later\n")
    res = run("compare", a, o, "--segments", seg, "-o", tmp_path / "r", "--no-figures")
    assert res.exit_code == 0, res.output
    tasks = json.loads((tmp_path / "r" / "report.json").read_text())["tasks"]
    assert [t["angles"][ANGLE_COLUMNS[0]]["rmse"] is None for t in tasks] == [False, True, True]
    warn = [ln for ln in res.stderr.splitlines() if "task " in ln]
    assert len(warn) == 2
    assert warn[0].startswith("armtrack: warning: task 'blink' (4-4.05 s): fewer than 10 "
                              "scored samples (shoulder_flexion_deg 3,")
    # the compared time: the optical samples inside the inertial record, 0 to 12.98 s
    assert re.fullmatch(r"armtrack: warning: task 'later' \(50-60 s\) lies outside the "
                        r"compared time \(0\.00-12\.9\d s\): check its times \(s on the "
                        r"inertial clock\); no metrics", warn[1]), warn[1]


def test_a_task_outside_the_recording_leaves_the_figures_whole(tmp_path):
    """With figures: a task past the data used to leak matplotlib's "constrained_layout not
    applied" warning to stderr and break the overview's layout; now it is left out of the
    plots, and compare's own warning is the only line."""
    a, o = write_pair(tmp_path)
    seg = tmp_path / "segments.csv"
    seg.write_text("start_s,end_s,name\n3,8,reach\n100,200,later\n")
    res = run("compare", a, o, "--segments", seg, "-o", tmp_path / "r")
    assert res.exit_code == 0, res.output
    lines = res.stderr.splitlines()
    assert len(lines) == 1 and "task 'later' (100-200 s) lies outside" in lines[0], lines
    assert (tmp_path / "r" / "overview.png").stat().st_size > 10_000


def test_a_recording_without_annotations_is_said(tmp_path, monkeypatch):
    fake = types.ModuleType("armtrack.io.opal")
    fake.read_annotations = lambda path: []
    monkeypatch.setitem(sys.modules, "armtrack.io.opal", fake)
    a, o = write_pair(tmp_path)
    res = run("compare", a, o, "--recording", tmp_path / "rec.h5", "--no-figures", "-o",
              tmp_path / "r")
    assert res.exit_code == 0, res.output
    assert res.stderr.strip() == (f"armtrack: warning: {tmp_path / 'rec.h5'}: the recording has "
                                  "no annotations (/Annotations), so there are no task "
                                  "segments; give them with --segments SEGMENTS.csv")


def test_recording_annotations_are_tasks(tmp_path, monkeypatch):
    fake = types.ModuleType("armtrack.io.opal")
    fake.read_annotations = lambda path: [(3.0, "reach"), (8.0, "touch nose")]
    monkeypatch.setitem(sys.modules, "armtrack.io.opal", fake)
    a, o = write_pair(tmp_path)
    out = tmp_path / "r"
    res = run("compare", a, o, "--recording", tmp_path / "rec.h5", "-o", out, "--no-figures")
    assert res.exit_code == 0, res.output
    tasks = json.loads((out / "report.json").read_text())["tasks"]
    assert [(t["name"], t["start_s"]) for t in tasks] == [("reach", 3.0), ("touch nose", 8.0)]
    assert tasks[1]["end_s"] == pytest.approx(13.0)  # to the end of the last inertial sample


def test_recording_without_the_opal_reader_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "armtrack.io.opal", None)  # makes the import fail
    a, o = write_pair(tmp_path)
    line = one_error_line(run("compare", a, o, "--recording", tmp_path / "rec.h5"))
    assert "--segments" in line


# --------------------------------------------------------------------------- errors


def test_wrong_header_names_the_expected_columns_and_leaves_nothing(tmp_path):
    a, o = write_pair(tmp_path)
    bad = tmp_path / "bad.csv"
    bad.write_text("t,flex\n0,1\n")
    out = tmp_path / "r"
    line = one_error_line(run("compare", bad, o, "-o", out))
    assert str(bad) in line
    assert "expected the first columns to be time_s," + ",".join(ANGLE_COLUMNS) in line
    assert "found t,flex" in line
    assert not out.exists()


def test_no_overlap_error(tmp_path):
    a, o = write_pair(tmp_path)
    df = pd.read_csv(o)
    df["time_s"] += 1000.0
    df.to_csv(o, index=False, float_format="%.6f")
    out = tmp_path / "r"
    line = one_error_line(run("compare", a, o, "-o", out))
    assert "no overlapping time range" in line and str(a) in line and str(o) in line
    assert not out.exists()


def test_no_common_angle_error(tmp_path):
    """An angles CSV always has all five angles, so from the command line "no common angle"
    means an optical CSV without any angle column; the reader says what it expected."""
    a, _ = write_pair(tmp_path)
    o = tmp_path / "other.csv"
    o.write_text("time_s,knee_deg\n0,1\n")
    line = one_error_line(run("compare", a, o))
    assert str(o) in line
    assert "expected time_s and at least one of " + ",".join(ANGLE_COLUMNS) in line
    assert "found time_s,knee_deg" in line
    assert "file not found" in one_error_line(run("compare", a, tmp_path / "missing.csv"))


def test_too_few_samples_error(tmp_path):
    a, o = write_pair(tmp_path)
    out = tmp_path / "r"
    line = one_error_line(run("compare", a, o, "--skip-s", "100", "-o", out))
    assert "too few samples" in line and "--skip-s 100" in line
    assert not out.exists()


def test_failure_while_writing_leaves_no_partial_report(tmp_path, monkeypatch):
    import armtrack.reporting.figures as figures

    def boom(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(figures, "plot_overview", boom)
    a, o = write_pair(tmp_path)
    out = tmp_path / "r"
    with pytest.raises(RuntimeError):
        run("compare", a, o, "-o", out)
    assert not out.exists()  # the per-angle figures already written were removed again


# --------------------------------------------------------------------------- summarize


def test_summarize_means_and_spreads(tmp_path):
    dirs = []
    for i, phi in enumerate((0.2, 0.4, 0.6)):
        a, o = write_pair(tmp_path, phi=phi, name=f"rec{i}")
        seg = tmp_path / f"seg{i}.csv"
        seg.write_text("start_s,end_s,name\n3,8,reach\n")
        d = tmp_path / f"report{i}"
        assert run("compare", a, o, "-o", d, "--no-figures", "--segments", seg).exit_code == 0
        dirs.append(d)
    out = tmp_path / "summary"
    res = run("summarize", *dirs, "-o", out)
    assert res.exit_code == 0, res.output
    assert "| Angle | Recordings | r | RMSE (°) |" in res.stdout
    csv = pd.read_csv(out / "summary.csv")
    row = csv[(csv["task"] == "(all)") & (csv["angle"] == ANGLE_COLUMNS[0])].iloc[0]
    rmses = [json.loads((d / "report.json").read_text())["angles"][ANGLE_COLUMNS[0]]["rmse"]
             for d in dirs]
    assert row["n_recordings"] == 3
    # summary.csv holds %.6f values
    assert row["rmse_mean"] == pytest.approx(np.mean(rmses), abs=1e-6)
    assert row["rmse_sd"] == pytest.approx(np.std(rmses, ddof=1), abs=1e-6)
    assert row["r_mean"] == pytest.approx(np.mean(np.cos([0.2, 0.4, 0.6])), abs=1e-3)
    assert set(csv["task"]) == {"(all)", "reach"}
    md = (out / "summary.md").read_text()
    assert md == res.stdout.split("wrote summary")[0]
    assert f"{np.mean(rmses):.2f} ± {np.std(rmses, ddof=1):.2f}" in md
    assert "## Per task" in md and "## RMSE (°) per recording" in md
    for block in md.split("\n\n"):  # every Markdown table is rectangular
        rows = [ln for ln in block.splitlines() if ln.startswith("|")]
        assert len({ln.count("|") for ln in rows}) <= 1, block


def test_summarize_counts_a_report_given_twice_once(tmp_path):
    """The same report as a folder and as its report.json: one recording, one warning."""
    a, o = write_pair(tmp_path)
    d = tmp_path / "report"
    assert run("compare", a, o, "-o", d, "--no-figures").exit_code == 0
    out = tmp_path / "summary"
    res = run("summarize", d, d / "report.json", "-o", out)
    assert res.exit_code == 0, res.output
    assert pd.read_csv(out / "summary.csv")["n_recordings"].max() == 1
    assert f"armtrack: warning: {d / 'report.json'}: the same report as {d}; counted once" \
        in res.stderr


def test_summarize_errors(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    line = one_error_line(run("summarize", empty))
    assert "no report.json" in line and str(empty) in line
    (empty / "report.json").write_text("{not json")
    assert "not valid JSON" in one_error_line(run("summarize", empty))
    (empty / "report.json").write_text('{"angles": {}}')
    assert "missing clock_offset_s" in one_error_line(run("summarize", empty))


def test_a_reference_in_radians_is_suspected(tmp_path):
    """The same pair with the optical angles in radians: every value within +-pi while the
    inertial angles span 2 A deg: one warning says so (the metrics are still computed, in
    the units given). The pair in degrees gets no such warning."""
    a, o = write_pair(tmp_path)
    ok = run("compare", a, o, "-o", tmp_path / "deg", "--no-figures")
    assert ok.exit_code == 0 and "radians" not in ok.stderr
    opt = pd.read_csv(o)
    opt[list(ANGLE_COLUMNS)] = np.deg2rad(opt[list(ANGLE_COLUMNS)])
    rad = tmp_path / "rad.optical.csv"
    opt.to_csv(rad, index=False, float_format="%.6f")
    r = run("compare", a, rad, "-o", tmp_path / "rad", "--no-figures")
    assert r.exit_code == 0, r.output
    warn = [ln for ln in r.stderr.splitlines() if "radians" in ln]
    assert warn == [f"armtrack: warning: every optical angle in {rad} lies within +-3.14 while "
                    f"the inertial ones span up to {2 * A:.0f} deg: is the reference in "
                    "radians? compare expects degrees"]


@pytest.mark.parametrize("edit,key", [
    (lambda r: r["angles"].update({ANGLE_COLUMNS[3]: "x"}), f"'angles.{ANGLE_COLUMNS[3]}' is 'x'"),
    (lambda r: r["angles"][ANGLE_COLUMNS[0]].update(rmse="big"),
     f"'angles.{ANGLE_COLUMNS[0]}.rmse' is 'big', expected a number or null"),
    (lambda r: r.update(tasks=5), "'tasks' is 5, expected a list"),
    (lambda r: r.update(tasks=[{"foo": 1}]), "'tasks\\[0\\]' is \\{'foo': 1\\}"),
    (lambda r: r.update(angles="none"), "'angles' is str, expected a table of angles"),
    # a metric missing (before: accepted, counted in one column and not in another)
    (lambda r: r["angles"][ANGLE_COLUMNS[1]].pop("rmse"),
     f"'angles.{ANGLE_COLUMNS[1]}' has no rmse, expected all of rmse, r, peak, bias, mae, n "
     "\\(null where undefined\\)"),
    (lambda r: [r["tasks"][0]["angles"][ANGLE_COLUMNS[0]].pop(k) for k in ("n", "mae")],
     f"'tasks\\[0\\].angles.{ANGLE_COLUMNS[0]}' has no mae, n, expected all of"),
])
def test_summarize_refuses_a_report_that_is_wrong_inside(tmp_path, edit, key):
    """Valid JSON, wrong inside (hand-edited, another tool's): one line naming the key
    (before: AttributeError, ValueError, TypeError or KeyError tracebacks, exit 1)."""
    a, o = write_pair(tmp_path)
    seg = tmp_path / "seg.csv"
    seg.write_text("start_s,end_s,name\n3,8,reach\n")
    d = tmp_path / "report"
    assert run("compare", a, o, "-o", d, "--no-figures", "--segments", seg).exit_code == 0
    rep = json.loads((d / "report.json").read_text())
    edit(rep)
    (d / "report.json").write_text(json.dumps(rep))
    line = one_error_line(run("summarize", d, "-o", tmp_path / "s"))
    assert line.startswith(f"armtrack: error: {d / 'report.json'}: not an armtrack compare "
                           "report: ")
    assert re.search(key, line), line
    assert not (tmp_path / "s").exists()


def test_summarize_counts_a_repeated_task_once_per_recording(tmp_path):
    """One report whose task "rest" occurs twice (a repeated annotation): one recording
    for "rest", its metrics the mean of the two occurrences; angles in contract order even
    when the report lists them otherwise."""
    a, o = write_pair(tmp_path)
    seg = tmp_path / "seg.csv"
    seg.write_text("start_s,end_s,name\n3,6,rest\n6,9,reach\n9,12,rest\n")
    d = tmp_path / "report"
    assert run("compare", a, o, "-o", d, "--no-figures", "--segments", seg).exit_code == 0
    rep = json.loads((d / "report.json").read_text())
    rep["angles"] = dict(reversed(list(rep["angles"].items())))
    (d / "report.json").write_text(json.dumps(rep))
    out = tmp_path / "s"
    assert run("summarize", d, "-o", out).exit_code == 0
    csv = pd.read_csv(out / "summary.csv")
    rest = csv[(csv["task"] == "rest") & (csv["angle"] == ANGLE_COLUMNS[0])].iloc[0]
    assert rest["n_recordings"] == 1
    occ = [t["angles"][ANGLE_COLUMNS[0]]["rmse"] for t in rep["tasks"] if t["name"] == "rest"]
    assert len(occ) == 2
    assert rest["rmse_mean"] == pytest.approx(np.mean(occ), abs=1e-6)  # %.6f in the CSV
    # the five, then the humeral elevation compare derives from the shoulder angles
    assert list(csv[csv["task"] == "(all)"]["angle"]) == [*ANGLE_COLUMNS, ELEVATION]


def test_summarize_warns_when_the_reports_were_made_differently(tmp_path):
    """Reports of one study made with different compare settings (one --remove-offset, one
    with an older armtrack that did not record its version): before, averaged silently.
    The table is the same, with one warning per setting that differs."""
    dirs = []
    for i, extra in enumerate(([], [], ["--remove-offset"])):
        a, o = write_pair(tmp_path, phi=0.2 * (i + 1), name=f"rec{i}")
        d = tmp_path / f"report{i}"
        assert run("compare", a, o, "-o", d, "--no-figures", *extra).exit_code == 0
        dirs.append(d)
    old = json.loads((dirs[1] / "report.json").read_text())
    del old["armtrack_version"]
    del old["derived"]  # and before the humeral elevation
    (dirs[1] / "report.json").write_text(json.dumps(old))
    res = run("summarize", *dirs)
    assert res.exit_code == 0 and "| Angle | Recordings |" in res.stdout
    assert "| Humeral elevation | 2 |" in res.stdout
    tail = "their metrics are averaged as they are; make them with the same settings for a " \
           "fair summary"
    assert res.stderr.splitlines() == [
        f"armtrack: warning: the reports differ in remove_offset (false in {dirs[0]}, "
        f"{dirs[1]}; true in {dirs[2]}): {tail}",
        f"armtrack: warning: the reports differ in armtrack_version (\"{__version__}\" in "
        f"{dirs[0]}, {dirs[2]}; not recorded in {dirs[1]}): {tail}",
        f"armtrack: warning: 1 of 3 reports have no humeral elevation (made by an armtrack "
        f"before it: {dirs[1]}): its row counts only the others; compare them again to "
        "include it"]
    assert run("summarize", *dirs[:1]).stderr == ""  # alike: no warning


def test_summarize_a_folder_of_reports_and_its_figure(tmp_path):
    """A folder without a report.json of its own (a batch's OUTPUT_DIR) is searched below:
    the same table as the reports listed one by one; -o also draws summary.png (five angles:
    9.5 x 8 in at 150 dpi = 1425 x 1200 px), --no-figures leaves it out."""
    study = tmp_path / "study"
    dirs = []
    for i, phi in enumerate((0.2, 0.4, 0.6)):
        a, o = write_pair(tmp_path, phi=phi, name=f"rec{i}")
        d = study / f"sub{i % 2}" / f"rec{i}.report"
        assert run("compare", a, o, "-o", d, "--no-figures").exit_code == 0
        dirs.append(d)
    # a killed batch's staged report (hidden) is not a recording of the study
    staged = study / "sub0" / ".rec9.1a2b3c4d.tmp.report"
    staged.mkdir()
    (staged / "report.json").write_text((dirs[0] / "report.json").read_text())
    by_folder = run("summarize", study, "-o", tmp_path / "s1")
    assert by_folder.exit_code == 0, by_folder.output
    assert f"{study}: 3 report(s): below it" in by_folder.stderr
    one_by_one = run("summarize", *sorted(dirs), "-o", tmp_path / "s2", "--no-figures")
    assert one_by_one.exit_code == 0
    assert (tmp_path / "s1" / "summary.csv").read_text() == \
        (tmp_path / "s2" / "summary.csv").read_text()
    assert by_folder.stdout.split("wrote summary")[0] == one_by_one.stdout.split("wrote")[0]
    png = (tmp_path / "s1" / "summary.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    # 1.6 in per angle column + 1.5 in by 8 in at 150 dpi; six columns (the five and the
    # humeral elevation): 11.1 x 8 in
    assert int.from_bytes(png[16:20], "big") == 1665 and int.from_bytes(png[20:24], "big") == 1200
    assert "summary.png" in by_folder.stdout
    assert not (tmp_path / "s2" / "summary.png").exists()
    empty = tmp_path / "nothing"
    (empty / "sub").mkdir(parents=True)
    assert "no report.json in this directory or below it" in one_error_line(
        run("summarize", empty))


def _study_of_reports(tmp_path, n=4):
    """study/recK.report for K < n (phases 0.2, 0.4, ...): the report folders, sorted."""
    dirs = []
    for i in range(n):
        a, o = write_pair(tmp_path, phi=0.2 * (i + 1), name=f"rec{i}")
        d = tmp_path / "study" / f"rec{i}.report"
        assert run("compare", a, o, "-o", d, "--no-figures").exit_code == 0
        dirs.append(d)
    return dirs


def test_summarize_a_folder_leaves_out_its_bad_reports_and_names_each(tmp_path):
    """A study folder of four reports, one corrupt (not JSON), one whose angle lacks its
    rmse: before, the first bad one aborted the whole summary (exit 2) and the rmse-less
    one was counted (Recordings 3 for elbow flexion, r averaged over 4). Now the two good
    ones are summarised (exit 0), one warning per bad report names it and why, and
    summary.md says what it left out. Named directly, a bad report is still an error."""
    dirs = _study_of_reports(tmp_path)
    study = tmp_path / "study"
    bad_json = dirs[1] / "report.json"
    bad_json.write_text("{not json")
    rep = json.loads((dirs[3] / "report.json").read_text())
    del rep["angles"][ANGLE_COLUMNS[3]]["rmse"]
    (dirs[3] / "report.json").write_text(json.dumps(rep))
    out = tmp_path / "s"
    res = run("summarize", study, "-o", out, "--no-figures")
    assert res.exit_code == 0, res.output
    no_rmse = (f"not an armtrack compare report: 'angles.{ANGLE_COLUMNS[3]}' has no rmse, "
               "expected all of rmse, r, peak, bias, mae, n (null where undefined); make it "
               "again with `armtrack compare -o`")
    lines = res.stderr.splitlines()
    assert lines[0] == f"{study}: 4 report(s): below it"
    assert lines[1].startswith(f"armtrack: warning: {bad_json}: left out of the summary: not "
                               "valid JSON: ")
    assert lines[2:] == [f"armtrack: warning: {dirs[3] / 'report.json'}: left out of the "
                         f"summary: {no_rmse}"]
    csv = pd.read_csv(out / "summary.csv")
    elbow = csv[(csv["task"] == "(all)") & (csv["angle"] == ANGLE_COLUMNS[3])].iloc[0]
    good = [json.loads((d / "report.json").read_text())["angles"][ANGLE_COLUMNS[3]]
            for d in (dirs[0], dirs[2])]
    assert elbow["n_recordings"] == 2
    assert elbow["r_mean"] == pytest.approx(np.mean([m["r"] for m in good]), abs=1e-6)
    md = (out / "summary.md").read_text()
    assert ("Mean ± SD across 2 recording(s); e = inertial − optical. 2 report(s) found "
            "were left out as unusable (listed at the end).") in md
    assert md.endswith(f"## Left out\n\n- `{bad_json}`: not valid JSON: Expecting property "
                       "name enclosed in double quotes: line 1 column 2 (char 1)\n"
                       f"- `{dirs[3] / 'report.json'}`: {no_rmse}\n")
    # named one by one, the documented behaviour stays: the bad one is an error
    line = one_error_line(run("summarize", dirs[0], dirs[1]))
    assert line.startswith(f"armtrack: error: {bad_json}: not valid JSON: ")
    # a folder none of whose reports is usable: exit 2, after a warning for each
    (dirs[0] / "report.json").unlink()
    (dirs[2] / "report.json").write_text("[]")
    res = run("summarize", study)
    assert res.exit_code == 2
    lines = res.stderr.splitlines()
    assert lines[0] == f"{study}: 3 report(s): below it"
    assert [ln.split(": left out")[0] for ln in lines[1:4]] == [
        f"armtrack: warning: {d / 'report.json'}" for d in dirs[1:]]
    assert lines[4:] == [f"armtrack: error: {study}: none of the 3 report(s) found is usable "
                         "(the warnings above say why); make them again with `armtrack "
                         "compare -o` or `armtrack batch`"]


def test_summarize_says_when_the_mean_r_includes_rs_that_say_little(tmp_path):
    # compare warns, per report, where an angle moves too little against the error for its
    # r to mean anything; summarize averages r as it is (the paper's way) and says so
    dirs = []
    for i in range(3):
        a, o = write_pair(tmp_path, phi=0.2 * (i + 1), name=f"rec{i}")
        d = tmp_path / f"report{i}"
        assert run("compare", a, o, "-o", d, "--no-figures").exit_code == 0
        dirs.append(d)
    assert run("summarize", *dirs).stderr == ""
    for d in dirs[:2]:
        rep = json.loads((d / "report.json").read_text())
        rep["warnings"].append(f"{ANGLE_COLUMNS[3]}: the optical angle moves little against "
                               "the error (SD 0.3 deg ...), so its r (0.10) says little; judge "
                               "this angle by its RMSE")
        (d / "report.json").write_text(json.dumps(rep))
    res = run("summarize", *dirs)
    assert res.exit_code == 0
    assert res.stderr.splitlines() == [
        "armtrack: warning: the mean r includes reports whose r says little, as compare "
        "warned (the angle moves little against the error there): elbow_flexion_deg in 2 of "
        "3; judge those angles by their RMSE"]


def test_summary_figure_names_an_outlier_only():
    # the largest RMSE of an angle is named where it is more than 1.5x the median: 3.0 among
    # 1.0 and 1.1 is; 1.2 among them is not (before, the top dot was always named)
    from armtrack.reporting.figures import summary_figure

    def report(rmse):
        m = {"rmse": rmse, "r": 0.99, "peak": 2 * rmse, "bias": 0.0, "mae": rmse, "n": 100}
        return {"angles": {ANGLE_COLUMNS[0]: m}}

    names = ["a/rec1", "b/rec2", "c/rec3"]
    for values, named in (([1.0, 1.1, 3.0], ["rec3"]), ([1.0, 1.1, 1.2], [])):
        fig = summary_figure([report(v) for v in values], names)
        texts = [t.get_text() for t in fig.axes[0].texts]
        assert texts == named
