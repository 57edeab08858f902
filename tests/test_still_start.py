"""A still period that does not open the recording (``--still-start-s``): the samples before
it are tracked backwards in time from it."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from armtrack.calibration import StillFinder, find_still_start
from armtrack.cli import main
from armtrack.config import default_config
from armtrack.errors import CalibrationError
from armtrack.io.opal import read_recording
from armtrack.model import ArmModel
from armtrack.simulate import simulate, write_simulation
from armtrack.simulate.motions import PoseSequence
from armtrack.simulate.sensors import SensorErrors
from armtrack.tracker import (
    reversed_readings,
    still_blocks,
    still_start_index,
    track_recording,
)

ENV = {"NO_COLOR": "1", "COLUMNS": "120"}

# the arm moves through four poses, reaches the zero pose at 6 s, holds it until 10 s (the
# still period), then moves through three more: deg, contract order
POSES_DEG = [[30, 20, 10, 60, 20], [60, 10, -20, 90, 40], [10, 30, 30, 30, -20],
             [40, 15, 0, 100, 60], [0] * 5, [0] * 5, [50, 20, 20, 80, 30],
             [20, 40, -10, 40, -10], [70, 10, 10, 110, 50], [0] * 5]
KNOTS_S = [0, 1.5, 3.0, 4.5, 6.0, 10.0, 11.5, 13.0, 14.5, 16.0]


def mid_still_sim(side: str = "right", seed: int = 1, errors: SensorErrors | None = None):
    traj = PoseSequence(np.array(KNOTS_S, float), np.deg2rad(np.array(POSES_DEG, float)))
    return simulate(traj, default_config(side), seed=seed,
                    errors=SensorErrors() if errors is None else errors)


@pytest.fixture(scope="module")
def sim():
    return mid_still_sim()


@pytest.fixture(scope="module")
def files(sim, tmp_path_factory):
    return write_simulation(sim, tmp_path_factory.mktemp("still") / "mid", magnetometer=False)


def test_reversed_readings_fit_the_model_played_backwards():
    """Pinocchio's readings of the state (q, -dq, ddq) are the reversed readings of
    (q, dq, ddq): a segment played backwards turns the other way, its angular acceleration
    and every specific force stay. 1e-9: rounding of a handful of products."""
    model = ArmModel(default_config("right"))
    rng = np.random.default_rng(7)
    q = rng.uniform(-1.0, 1.0, (20, 5))
    dq = rng.uniform(-3.0, 3.0, (20, 5))
    ddq = rng.uniform(-20.0, 20.0, (20, 5))
    forward = np.array([model.measure_pinocchio(*s) for s in zip(q, dq, ddq, strict=True)])
    backward = np.array([model.measure_pinocchio(*s) for s in zip(q, -dq, ddq, strict=True)])
    rev, _, _ = reversed_readings(forward, None, None)
    np.testing.assert_allclose(rev, backward[::-1], atol=1e-9)
    assert np.abs(forward[:, 0:3] - backward[:, 0:3]).max() > 1.0  # the gyros did change


def test_still_finder_finds_the_hold_after_the_guard(sim):
    """The hold starts at 6.0 s (the minimum-jerk approach ends there, barely moving for its
    last tenth of a second); with a 0.25 s guard the window found starts 6.0-6.3 s. Any
    block size gives the same index as one block."""
    z = next(still_blocks([sim.recording()]))
    n_need, guard = 384, 32
    i0 = find_still_start([z], n_need, default_config("right"), guard)
    assert 6.0 <= sim.time_s[i0] <= 6.3
    for size in (1, 7, 383, 384, 5000):
        blocks = [z[a:a + size] for a in range(0, len(z), size)]
        assert find_still_start(blocks, n_need, default_config("right"), guard) == i0
    # without the guard the window may take in the approach's slow end, never later
    assert find_still_start([z], n_need, default_config("right")) <= i0
    # a recording that opens still needs no guard: index 0
    assert find_still_start([z[int(6.2 * 128):]], n_need, default_config("right"), guard) == 0
    # nothing still for 3 s: None, whatever is fed
    f = StillFinder(n_need, default_config("right"), guard)
    assert f.add(z[:700]) is None and f.add(z[1400:1800]) is None


def test_backward_part_as_accurate_as_the_forward_part(sim):
    """Paper noise, no geometry error: the 6 s before the still period, tracked backwards,
    within 0.4 deg RMSE per angle (measured 0.14-0.25 deg), as the 6 s after it (0.06-0.17
    deg; the same bound). The part from the still period on is exactly the run of the
    recording cut there."""
    rec = sim.recording()
    cfg = sim.nominal_config
    i0 = still_start_index("auto", float(rec.time_s[0]), len(rec), rec.dt, cfg,
                           still_blocks([rec]))
    res = track_recording(rec, cfg, still_start=i0)
    assert res.angles_deg.shape == (len(rec), 5)
    e = res.angles_deg - np.rad2deg(sim.q)
    before = np.sqrt((e[:i0] ** 2).mean(axis=0))
    after = np.sqrt((e[i0 + 384:] ** 2).mean(axis=0))
    assert before.max() < 0.4 and after.max() < 0.4, (before, after)
    cut = track_recording(rec.slice(i0, len(rec)), cfg)
    np.testing.assert_array_equal(res.angles_deg[i0:], cut.angles_deg)
    assert res.stats["before_still_period"]["samples"] == i0


def test_backward_part_smoothed_and_realistic():
    """Realistic sensor errors (bias, +-3 deg mountings, lengths, soft tissue), smoothed: the
    part before the still period within 0.8 deg per angle (measured 0.10-0.42 deg on the left
    arm, seed 2: twice that leaves room for the sensor errors' draw), and its worst angle no
    worse than 1.5x + 0.1 deg the part after it (0.39 deg)."""
    sim = mid_still_sim("left", 2, SensorErrors.realistic())
    rec = sim.recording()
    cfg = sim.nominal_config
    i0 = still_start_index("auto", float(rec.time_s[0]), len(rec), rec.dt, cfg,
                           still_blocks([rec]))
    res = track_recording(rec, cfg, still_start=i0, smooth=True)
    e = res.angles_deg - np.rad2deg(sim.q)
    before = np.sqrt((e[:i0] ** 2).mean(axis=0))
    after = np.sqrt((e[i0 + 384:] ** 2).mean(axis=0))
    assert before.max() < 0.8, before
    assert before.max() < 1.5 * after.max() + 0.1, (before, after)


def test_still_start_index_seconds_and_errors(sim):
    rec = sim.recording()
    cfg = sim.nominal_config
    t0 = float(rec.time_s[0])
    assert still_start_index(None, t0, len(rec), rec.dt, cfg) == 0
    assert still_start_index(0.0, t0, len(rec), rec.dt, cfg) == 0
    assert still_start_index(6.5, t0, len(rec), rec.dt, cfg) == 832  # 6.5 s * 128 Hz
    assert still_start_index(6.501, t0, len(rec), rec.dt, cfg) == 833  # the next sample
    with pytest.raises(CalibrationError, match="cannot start at 99 s"):
        still_start_index(99.0, t0, len(rec), rec.dt, cfg)
    moving = rec.slice(0, int(5.5 * 128))
    with pytest.raises(CalibrationError, match="no still period of 3 s anywhere"):
        still_start_index("auto", t0, len(moving), moving.dt, cfg, still_blocks([moving]))


def test_cli_track_still_start_auto(files, sim):
    """The file path gives the in-memory result (1e-6 deg: the CSV's printed digits) and
    says where the still period is."""
    out = files["recording"].with_name("mid.angles.csv")
    r = CliRunner().invoke(main, ["track", str(files["recording"]), "-c", str(files["config"]),
                                  "-o", str(out), "--still-start-s", "auto", "--no-progress"],
                           env=ENV)
    assert r.exit_code == 0, r.output
    assert "still period from 6.0" in r.output and "tracked backwards in time" in r.output
    import pandas as pd

    df = pd.read_csv(out)
    assert len(df) == len(sim.time_s)
    rec = sim.recording()
    cfg = sim.nominal_config
    i0 = still_start_index("auto", 0.0, len(rec), rec.dt, cfg, still_blocks([rec]))
    mem = track_recording(read_recording(files["recording"], cfg.sensors.upper_arm.label,
                                         cfg.sensors.forearm.label, thorax_label=cfg.trunk_label),
                          cfg, still_start=i0)
    np.testing.assert_allclose(df.iloc[:, 1:6].to_numpy(), mem.angles_deg, atol=1e-6)
    side = json.loads(out.with_suffix(".json").read_text())
    assert side["stats"]["before_still_period"]["samples"] == i0
    assert side["calibration"]["still_period"]["start_s"] == pytest.approx(sim.time_s[i0])


def test_cli_moving_start_names_the_first_still_period(files):
    """Without the option the recording's start is the still period: it moves, exit 2, one
    line that says where the first still period is."""
    r = CliRunner().invoke(main, ["track", str(files["recording"]), "-c", str(files["config"]),
                                  "-o", str(files["recording"].with_name("x.csv"))], env=ENV)
    assert r.exit_code == 2
    assert "moved in the still period (0.00-3.00 s)" in r.output
    assert "the first still period starts at 6.0" in r.output
    assert "--still-start-s auto" in r.output
    assert not files["recording"].with_name("x.csv").exists()


def test_cli_bad_still_start(files):
    for arg, text in (("abc", "--still-start-s takes seconds"),
                      ("99", "cannot start at 99 s")):
        r = CliRunner().invoke(main, ["track", str(files["recording"]), "-c",
                                      str(files["config"]), "--still-start-s", arg,
                                      "-o", str(files["recording"].with_name("y.csv"))], env=ENV)
        assert r.exit_code == 2 and text in r.output, r.output


def test_cli_calibrate_still_start(files, sim):
    out = files["recording"].with_name("mid.calib.json")
    r = CliRunner().invoke(main, ["calibrate", str(files["recording"]), "-c",
                                  str(files["config"]), "--still-start-s", "7", "-o", str(out)],
                           env=ENV)
    assert r.exit_code == 0, r.output
    assert "still period from 7.00 s" in r.output
    cal = json.loads(out.read_text())
    assert cal["still_period"]["start_s"] == pytest.approx(7.0)


def test_batch_find_still_period(files, tmp_path):
    """``batch --find-still-period`` tracks the recording from its mid still period (the
    in-memory result, to the CSV's digits); without it the row fails with the hint. The
    option is part of the up-to-date check."""
    import shutil

    src = tmp_path / "in"
    src.mkdir()
    for k in ("recording", "config"):
        shutil.copy(files[k], src / files[k].name)
    out = tmp_path / "out"

    def run(*extra):
        r = CliRunner().invoke(main, ["batch", str(src), "-o", str(out), "--jobs", "1",
                                      "--no-progress", *extra], env=ENV)
        rows = json.loads((out / "batch-summary.json").read_text())["recordings"]
        return r, rows[0]

    r, row = run()
    assert r.exit_code == 1 and row["status"] == "failed"
    assert "moved in the still period (0.00-3.00 s)" in row["error"]
    assert "the first still period starts at 6.0" in row["error"]
    assert "(--find-still-period uses it)" in row["error"]
    r, row = run("--find-still-period")
    assert r.exit_code == 0 and row["status"] == "ok", (r.output, row)
    side = json.loads((out / "mid.angles.json").read_text())
    assert side["stats"]["before_still_period"]["samples"] > 700  # 6 s at 128 Hz: ~773
    r, row = run("--find-still-period")
    assert row["status"] == "skipped"
    r, row = run()  # the option changed: redone (and failing again)
    assert row["status"] == "failed"


def test_api_still_start_and_smooth(sim):
    """``armtrack.track`` takes track's --smooth and --still-start-s: the same rows as the
    tracker called directly."""
    import armtrack

    rec = sim.recording()
    cfg = sim.nominal_config
    df = armtrack.track(rec, cfg, smooth=True, still_start_s="auto")
    i0 = still_start_index("auto", 0.0, len(rec), rec.dt, cfg, still_blocks([rec]))
    ref = track_recording(rec, cfg, smooth=True, still_start=i0)
    np.testing.assert_array_equal(df.iloc[:, 1:6].to_numpy(), ref.angles_deg)
    with pytest.raises(CalibrationError, match="moved in the still period"):
        armtrack.track(rec, cfg)


def test_progress_covers_the_backward_part(files, sim, tmp_path):
    """Progress counts the samples before the still period too: it never goes back and
    ends at the recording's length (small blocks, so that there are several of each)."""
    from armtrack.io.opal import open_recording
    from armtrack.pipeline import track_to_files

    cfg = sim.nominal_config
    seen = []
    with open_recording(files["recording"], cfg.sensors.upper_arm.label,
                        cfg.sensors.forearm.label) as stream:
        i0 = still_start_index("auto", 0.0, stream.n, stream.dt, cfg,
                               still_blocks(stream.blocks(500)))
        track_to_files(stream, cfg, tmp_path / "p.csv", block_size=300, still_start=i0,
                       progress=lambda done, total: seen.append((done, total)))
    done = [d for d, _ in seen]
    assert done == sorted(done) and done[-1] == len(sim.time_s)
    assert sum(d <= i0 for d in done) >= 3  # the backward part reported as it went


def test_the_field_survey_covers_the_samples_before_the_still_period(sim):
    """The magnetometers are used before the still period too (the backward run), so the
    survey that decides whether the field is the same everywhere must read those samples.
    Both magnetometers read 40 % stronger for the 6 s before the still period (every
    reading there fails the 15 % norm test): 6 of the 16 s, 37 %, beyond the 20 % of
    [filter] mag_disturbed_max_fraction, so the whole recording is tracked without them,
    as the same recording is when the disturbance comes after the still period."""
    import dataclasses

    from armtrack.recording import SensorData

    rec = sim.recording()
    cfg = sim.nominal_config
    assert rec.upper_arm.mag is not None and rec.forearm.mag is not None
    i0 = still_start_index("auto", float(rec.time_s[0]), len(rec), rec.dt, cfg,
                           still_blocks([rec]))
    n_need = int(round(cfg.calibration.duration_s / rec.dt))

    def disturbed(rows):
        new = {}
        for name in ("upper_arm", "forearm"):
            s = getattr(rec, name)
            mag = s.mag.copy()
            mag[rows] *= 1.4
            new[name] = SensorData(s.label, s.sensor_id, s.acc, s.gyro, mag)
        return dataclasses.replace(rec, **new)

    after = track_recording(disturbed(slice(i0 + n_need, i0 + n_need + i0)), cfg,
                            still_start=i0)
    before = track_recording(disturbed(slice(0, i0)), cfg, still_start=i0)
    assert after.stats["magnetometer_field_verdict"] == "magnitude"
    assert before.stats["magnetometer_field_verdict"] == "magnitude"
    assert not before.stats["magnetometer_used"]
