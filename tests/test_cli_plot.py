"""`armtrack plot` and `track --plot`: a figure of tracked angles (CliRunner, fixed
NO_COLOR / COLUMNS), and the figure's content (its matplotlib objects)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from _helpers import one_error_line
from click.testing import CliRunner

from armtrack.angles import HUMEROTHORACIC_COLUMNS
from armtrack.cli import main
from armtrack.cli.cmd_plot import PLOTTED, _context
from armtrack.config import ANGLE_COLUMNS
from armtrack.reporting.figures import PLOT_BINS, Envelopes, _envelope, track_figure

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "data-samples" / "touch_nose_right"
ENV = {"NO_COLOR": "1", "COLUMNS": "120"}


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args], env=ENV)


def png_size(path: Path) -> tuple[int, int]:
    b = path.read_bytes()
    assert b[:8] == b"\x89PNG\r\n\x1a\n"
    return int.from_bytes(b[16:20], "big"), int.from_bytes(b[20:24], "big")


@pytest.fixture(scope="module")
def tracked(tmp_path_factory):
    d = tmp_path_factory.mktemp("plot")
    for suffix in (".h5", ".toml"):
        shutil.copy(f"{SAMPLE}{suffix}", d / f"rec{suffix}")
    r = run("track", d / "rec.h5", "-c", d / "rec.toml", "-o", d / "rec.angles.csv", "--plot",
            "--no-progress")
    assert r.exit_code == 0, r.output
    return d, r


def test_track_plot_writes_the_figure_beside_the_csv(tracked):
    d, r = tracked
    assert f"wrote {d / 'rec.angles.png'}" in r.output
    # the ISB columns of the CSV: where the arm is raised 15 deg or more (the hand at the
    # nose), Ry(pe) Rx(-e) Ry(ar) is Rz(flexion) Rx(-abduction) Ry(rotation) to the %.6f
    # rounding of the six numbers (1e-6 deg each, under 1e-7 in a matrix entry; scipy's
    # intrinsic sequences, independent of armtrack's kinematics); below it the plane of
    # elevation and the axial rotation are empty
    import pandas as pd
    from scipy.spatial.transform import Rotation

    df = pd.read_csv(d / "rec.angles.csv")
    pe, e, ar = df[list(HUMEROTHORACIC_COLUMNS)].to_numpy().T
    up = e >= 15.0
    assert 300 < up.sum() < len(df)
    assert np.isnan(pe[~up]).all() and np.isnan(ar[~up]).all() and not np.isnan(pe[up]).any()
    R_isb = Rotation.from_euler("YXY", np.c_[pe, -e, ar][up], degrees=True).as_matrix()
    fl, ab, ro = df[list(ANGLE_COLUMNS[:3])].to_numpy()[up].T
    R_TH = Rotation.from_euler("ZXY", np.c_[fl, -ab, ro], degrees=True).as_matrix()
    assert np.abs(R_isb - R_TH).max() < 1e-7
    # 10 in wide; 1.7 in for each of the six panels (five angles, humeral elevation) + 1 in;
    # 150 dpi
    assert png_size(d / "rec.angles.png") == (1500, 1680)


def test_plot_command_default_output_and_window(tracked, tmp_path):
    d, _ = tracked
    csv = tmp_path / "a.angles.csv"
    shutil.copy(d / "rec.angles.csv", csv)
    r = run("plot", csv)
    assert r.exit_code == 0, r.output
    assert r.output.strip() == f"wrote {tmp_path / 'a.angles.png'}"
    assert png_size(tmp_path / "a.angles.png") == (1500, 1680)
    r = run("plot", csv, "--from", "3", "--to", "6", "-o", tmp_path / "w" / "part.png")
    assert r.exit_code == 0, r.output
    assert (tmp_path / "w" / "part.png").is_file()


def test_the_empty_isb_cells_are_empty_text_and_plot_and_compare_read_them(tracked, tmp_path):
    # below 15 deg of elevation the plane of elevation and the axial rotation are empty
    # cells in the CSV's text (as in the optical CSVs; README), never the text "nan", and
    # the five contract angles are numbers in every row
    d, _ = tracked
    csv = d / "rec.angles.csv"
    lines = csv.read_text(encoding="utf-8").splitlines()
    assert lines[0].split(",")[-3:] == list(HUMEROTHORACIC_COLUMNS)
    assert "nan" not in "\n".join(lines[1:]).lower()
    rows = [line.split(",") for line in lines[1:]]
    empty = [r[-3] == "" for r in rows]
    assert 0 < sum(empty) < len(rows)
    assert all((r[-1] == "") == e and r[-2] != "" for r, e in zip(rows, empty, strict=True))
    assert all(all(c != "" for c in r[:6]) for r in rows)
    r = run("plot", csv, "-o", tmp_path / "p.png")
    assert r.exit_code == 0, r.output
    r = run("compare", csv, f"{SAMPLE}.optical.csv", "-o", tmp_path / "rep", "--no-figures")
    assert r.exit_code == 0, r.output
    rmse = json.loads((tmp_path / "rep" / "report.json").read_text())["derived"][
        "humeral_elevation_deg"]["rmse"]
    assert np.isfinite(rmse)


@pytest.mark.parametrize("args, expected", [
    (["--from", "6", "--to", "3"], "--from 6 s is not before --to 3 s"),
    (["--from", "100", "--to", "200"], "0 row(s) between 100 s and 200 s (its time_s runs "
                                       "0.000-9.727 s); choose --from/--to inside it"),
    (["--from", "100"], "0 row(s) between 100 s and the end"),
    (["--from", "nan"], "--from must be a finite number of seconds"),
])
def test_plot_refuses_a_bad_window(tracked, tmp_path, args, expected):
    d, _ = tracked
    r = run("plot", d / "rec.angles.csv", "-o", tmp_path / "x.png", *args)
    assert r.exit_code == 2
    assert expected in one_error_line(r)
    assert not (tmp_path / "x.png").exists()


def test_plot_refuses_bad_inputs_and_outputs(tracked, tmp_path):
    d, _ = tracked
    # not an angle CSV: the reader's one line names the file
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b\n1,2\n")
    r = run("plot", bad, "-o", tmp_path / "b.png")
    assert r.exit_code == 2 and str(bad) in one_error_line(r)
    # a broken sidecar beside a good CSV
    csv = tmp_path / "s.angles.csv"
    shutil.copy(d / "rec.angles.csv", csv)
    (tmp_path / "s.angles.json").write_text("{not json")
    r = run("plot", csv, "-o", tmp_path / "s.png")
    assert r.exit_code == 2
    assert "s.angles.json" in one_error_line(r) and "not valid JSON" in one_error_line(r)
    # the output is a folder; the output is the CSV
    (tmp_path / "folder.png").mkdir()
    r = run("plot", d / "rec.angles.csv", "-o", tmp_path / "folder.png")
    assert r.exit_code == 2 and "folder.png' is a directory" in one_error_line(r)
    r = run("plot", csv, "-o", csv)
    assert r.exit_code == 2 and "figures are written as PNG" in one_error_line(r)
    for name, why in (("s.angles.json", "figures are written as PNG"),
                      ("fig.pdf", "figures are written as PNG; give a name ending in .png")):
        r = run("plot", csv, "-o", tmp_path / name)
        assert r.exit_code == 2 and why in one_error_line(r)
    png_csv = tmp_path / "data.png"  # a CSV named .png: its figure would be itself
    shutil.copy(d / "rec.angles.csv", png_csv)
    r = run("plot", png_csv)
    assert r.exit_code == 2
    assert one_error_line(r).endswith(f"the figure {png_csv} is ANGLES.csv itself; choose "
                                      "another file")
    # a text cell in a plotted extra column: the column and the data row named
    lines = (d / "rec.angles.csv").read_text().splitlines()
    cols = lines[0].split(",")
    cells = lines[6].split(",")
    cells[cols.index("humeral_elevation_deg")] = "x"
    lines[6] = ",".join(cells)
    (tmp_path / "text.angles.csv").write_text("\n".join(lines) + "\n")
    r = run("plot", tmp_path / "text.angles.csv", "-o", tmp_path / "t.png")
    assert r.exit_code == 2
    assert "column 'humeral_elevation_deg', data row 6: 'x' is not a number" in one_error_line(r)
    # one row only
    (tmp_path / "one.angles.csv").write_text("\n".join(lines[:2]) + "\n")
    r = run("plot", tmp_path / "one.angles.csv", "-o", tmp_path / "one.png")
    assert r.exit_code == 2
    assert one_error_line(r).endswith("1 row(s) (its time_s runs 0.000-0.000 s); a figure "
                                      "needs at least 2 rows")
    assert sorted(p.name for p in tmp_path.glob("*.png")) == ["data.png", "folder.png"]


def test_track_plot_into_a_folder_fails_before_tracking(tmp_path):
    (tmp_path / "rec.angles.png").mkdir()
    r = run("track", f"{SAMPLE}.h5", "-c", f"{SAMPLE}.toml", "-o", tmp_path / "rec.angles.csv",
            "--plot", "--no-progress")
    assert r.exit_code == 2 and "is a folder" in one_error_line(r)
    assert not (tmp_path / "rec.angles.csv").exists()


def test_the_sidecar_gives_the_still_period_and_the_predicted_stretches(tracked):
    d, _ = tracked
    side = json.loads((d / "rec.angles.json").read_text())
    still, predicted, title = _context(side, d / "rec.angles.csv")
    assert still == (0.0, 3.0) and predicted == [] and title == "rec.h5, right arm"
    side["gaps"] = [{"sensor": "forearm", "start_s": 5.0, "end_s": 5.5, "n_samples": 65,
                     "bridged": False},
                    {"sensor": "forearm", "start_s": 7.0, "end_s": 7.01, "n_samples": 2,
                     "bridged": True}]
    side["calibration_source"] = "session.calib.json"  # another recording's still period
    side["stats"]["smoothed"] = True
    still, predicted, title = _context(side, d / "rec.angles.csv")
    assert still is None and predicted == [(5.0, 5.5)] and title.endswith("smoothed")
    assert _context(None, d / "rec.angles.csv") == (None, [], "rec.angles.csv")


def test_envelope_keeps_every_bins_extremes():
    # a long series is drawn as min-max per bin: a one-sample spike keeps its height
    rng = np.random.default_rng(4)
    n = 10 * PLOT_BINS + 7
    t = np.arange(n) / 128.0
    y = rng.normal(size=n)
    y[12345] = 50.0
    x, lo, hi = _envelope(t, y, PLOT_BINS)
    assert x.size == PLOT_BINS and hi.max() == 50.0
    edges = np.linspace(0, n, PLOT_BINS + 1).astype(int)
    for k in (0, 777, PLOT_BINS - 1):  # brute force on a few bins
        assert lo[k] == y[edges[k]:edges[k + 1]].min()
        assert hi[k] == y[edges[k]:edges[k + 1]].max()
    y[9000] = np.nan  # a gap stays a gap
    assert np.isnan(_envelope(t, y, PLOT_BINS)[2]).sum() == 1


def test_envelopes_read_in_pieces_equal_one_read():
    # the chunked reading of `plot` (memory bounded) gives the bins one whole read gives,
    # whatever the pieces (sizes that straddle bin edges, a piece of one row)
    rng = np.random.default_rng(6)
    n = 7 * PLOT_BINS + 3
    t = np.arange(n) / 100.0
    y = rng.normal(size=n)
    y[500] = np.nan
    whole = Envelopes(n)
    whole.add(t, {"y": y})
    pieces = Envelopes(n)
    cuts = [0, 1, 2, 999, 1000, 4321, 8000, n]
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        pieces.add(t[a:b], {"y": y[a:b]})
    assert whole.binned and pieces.rows == n
    np.testing.assert_array_equal(pieces.lo["y"], whole.lo["y"])
    np.testing.assert_array_equal(pieces.hi["y"], whole.hi["y"])
    np.testing.assert_array_equal(pieces.x(), whole.x())
    # few rows: every row is its own bin, the samples themselves
    few = Envelopes(10)
    few.add(t[:4], {"y": y[:4]})
    few.add(t[4:10], {"y": y[4:10]})
    assert not few.binned
    np.testing.assert_array_equal(few.x(), t[:10])
    np.testing.assert_array_equal(few.lo["y"], y[:10])
    with pytest.raises(ValueError, match="more rows"):
        few.add(t[:1], {"y": y[:1]})


def _env(t, series, sd=None):
    env = Envelopes(t.size)
    values = dict(series)
    for c, s in (sd or {}).items():
        values[c + "-"] = series[c] - 2 * s
        values[c + "+"] = series[c] + 2 * s
    env.add(t, values)
    return env


def test_figure_content():
    n = 5 * PLOT_BINS  # long enough to be drawn as envelopes, time axis in s
    t = np.arange(n) / 128.0
    series = {c: np.sin(t + k) * 30 for k, c in enumerate((*ANGLE_COLUMNS,
                                                            HUMEROTHORACIC_COLUMNS[1]))}
    assert tuple(series) == PLOTTED
    sd = {c: np.full(n, 0.5) for c in ANGLE_COLUMNS}
    fig = track_figure(_env(t, series, sd), list(series), band=list(ANGLE_COLUMNS),
                       still_s=(0.0, 3.0), predicted_s=[(20.0, 22.0), (40.0, 41.0),
                                                        (900.0, 901.0)], title="x")
    axes = fig.axes
    assert [a.get_title(loc="left") for a in axes] == [
        "Shoulder flexion (+ arm raised forward)", "Shoulder abduction (+ arm raised sideways)",
        "Shoulder rotation (+ internal)", "Elbow flexion (0 straight, + flexed)",
        "Forearm pronation (+ palm turning down)",
        "Humeral elevation (0 hanging, 90 horizontal; no sd band)"]
    assert axes[-1].get_xlabel() == "time (s)"
    # the still period and the two predicted stretches inside the plotted time are shaded on
    # every panel (the one at 900 s lies beyond its 58.6 s)
    spans = [p.get_x() for p in axes[0].patches]
    assert sorted(round(x, 6) for x in spans) == [0.0, 20.0, 40.0]
    # the +-2 sd band reaches 1 deg beyond the angle's extremes (0.5 deg sd)
    lo, hi = axes[0].get_ylim()
    assert lo <= -31.0 and hi >= 31.0
    # a 2-hour recording is labelled in minutes
    t2 = np.linspace(0, 7200.0, 4000)
    fig2 = track_figure(_env(t2, {PLOTTED[0]: np.zeros(t2.size)}), [PLOTTED[0]])
    assert fig2.axes[-1].get_xlabel() == "time (min)"


def test_a_sidecar_of_another_shape_is_left_out_not_an_error(tracked, tmp_path):
    d, _ = tracked
    csv = tmp_path / "s.angles.csv"
    shutil.copy(d / "rec.angles.csv", csv)
    for side in ({"input": "r.h5", "config": "x", "gaps": 5},
                 {"config": {"arm": [1, 2]}, "calibration": [], "stats": None},
                 {"gaps": [{"bridged": False, "start_s": "a"}, 3], "calibration_source": 1}):
        (tmp_path / "s.angles.json").write_text(json.dumps(side))
        r = run("plot", csv, "-o", tmp_path / "s.png")
        assert r.exit_code == 0, r.output
        assert _context(side, csv) == (None, [], "s.angles.csv")
    # not a JSON object at all: not a sidecar of armtrack's, one line naming it
    (tmp_path / "s.angles.json").write_text("[1, 2, 3]")
    r = run("plot", csv, "-o", tmp_path / "s2.png")
    assert r.exit_code == 2 and "s.angles.json: the angles' sidecar is not a JSON object" \
        in one_error_line(r)


def test_an_older_csv_gets_its_elevation_from_the_shoulder_angles(tracked, tmp_path):
    # a CSV of an armtrack before the ISB columns (the five and their sd only): the
    # elevation panel is computed, so the figure is the same size
    d, _ = tracked
    import pandas as pd

    df = pd.read_csv(d / "rec.angles.csv")
    old = tmp_path / "old.angles.csv"
    df.drop(columns=list(HUMEROTHORACIC_COLUMNS)).to_csv(old, index=False)
    r = run("plot", old)
    assert r.exit_code == 0, r.output
    assert png_size(tmp_path / "old.angles.png") == (1500, 1680)


def test_plot_a_folder_draws_every_angles_csv_below_it(tracked, tmp_path):
    d, _ = tracked
    (tmp_path / "s01").mkdir()
    (tmp_path / ".staged").mkdir()
    for rel in ("a.angles.csv", "s01/b.angles.csv", ".staged/c.angles.csv"):
        shutil.copy(d / "rec.angles.csv", tmp_path / rel)
    r = run("plot", tmp_path)
    assert r.exit_code == 0, r.output
    assert r.stdout.splitlines() == [f"wrote {tmp_path / 'a.angles.png'}",
                                     f"wrote {tmp_path / 's01' / 'b.angles.png'}"]
    assert not (tmp_path / ".staged" / "c.angles.png").exists()
    empty = tmp_path / "empty"
    empty.mkdir()
    r = run("plot", empty)
    assert r.exit_code == 2 and "no *.angles.csv in this folder or below it" in one_error_line(r)


def test_track_plot_refuses_an_output_named_png_before_tracking(tmp_path):
    r = run("track", f"{SAMPLE}.h5", "-c", f"{SAMPLE}.toml", "-o", tmp_path / "x.png",
            "--plot", "--no-progress")
    assert r.exit_code == 2
    assert "with --plot the figure goes to the same name with .png" in one_error_line(r)
    assert list(tmp_path.iterdir()) == []
