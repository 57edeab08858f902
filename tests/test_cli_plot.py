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
from armtrack.reporting.figures import PLOT_BINS, _envelope, track_figure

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


@pytest.mark.parametrize("args, expected", [
    (["--from", "6", "--to", "3"], "--from 6 s is not before --to 3 s"),
    (["--from", "100", "--to", "200"], "has 0 row(s) between 100 s and 200 s"),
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
    assert r.exit_code == 2 and "is ANGLES.csv itself" in one_error_line(r)
    assert [p.name for p in tmp_path.glob("*.png")] == ["folder.png"]  # no figure written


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


def test_figure_content():
    n = 5 * PLOT_BINS  # long enough to be drawn as envelopes, time axis in s
    t = np.arange(n) / 128.0
    series = {c: np.sin(t + k) * 30 for k, c in enumerate((*ANGLE_COLUMNS,
                                                            HUMEROTHORACIC_COLUMNS[1]))}
    assert tuple(series) == PLOTTED
    sd = {c: np.full(n, 0.5) for c in ANGLE_COLUMNS}
    fig = track_figure(t, series, sd_deg=sd, still_s=(0.0, 3.0),
                       predicted_s=[(20.0, 22.0), (40.0, 41.0)], title="x")
    axes = fig.axes
    assert [a.get_title(loc="left") for a in axes] == [
        "Shoulder flexion", "Shoulder abduction", "Shoulder rotation", "Elbow flexion",
        "Forearm pronation", "Humeral elevation"]
    assert axes[-1].get_xlabel() == "time (s)"
    # the still period and the two predicted stretches are shaded on every panel
    spans = [p.get_x() for p in axes[0].patches]
    assert sorted(round(x, 6) for x in spans) == [0.0, 20.0, 40.0]
    # the +-2 sd band reaches 1 deg beyond the angle's extremes (0.5 deg sd)
    lo, hi = axes[0].get_ylim()
    assert lo <= -31.0 and hi >= 31.0
    # a 2-hour recording is labelled in minutes
    t2 = np.linspace(0, 7200.0, 4000)
    fig2 = track_figure(t2, {PLOTTED[0]: np.zeros(t2.size)})
    assert fig2.axes[-1].get_xlabel() == "time (min)"


def test_plot_several_csvs_draws_each_and_reports_the_bad_one(tracked, tmp_path):
    d, _ = tracked
    for name in ("a", "b"):
        shutil.copy(d / "rec.angles.csv", tmp_path / f"{name}.angles.csv")
    (tmp_path / "c.angles.csv").write_text("time_s\n")  # empty: not an angle CSV
    r = run("plot", *(tmp_path / f"{n}.angles.csv" for n in "abc"))
    assert r.exit_code == 2
    assert r.stdout.splitlines() == [f"wrote {tmp_path / 'a.angles.png'}",
                                     f"wrote {tmp_path / 'b.angles.png'}"]
    err = r.stderr.splitlines()
    assert len(err) == 2 and str(tmp_path / "c.angles.csv") in err[0]
    assert err[1] == "armtrack: error: 1 of 3 angle CSVs not drawn (above)"
    assert not (tmp_path / "c.angles.png").exists()
    r = run("plot", tmp_path / "a.angles.csv", tmp_path / "b.angles.csv", "-o", tmp_path / "x.png")
    assert r.exit_code == 2 and "-o names one figure, but 2 CSVs were given" in one_error_line(r)
