"""``track --realign-at-start``: a session calibration's mounting tilts re-aligned on the
trial's first 0.25 s in its start pose (a sensor that slipped between the sessions)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from click.testing import CliRunner

from armtrack.angles import rotation_angle_deg
from armtrack.calibration import calibrate
from armtrack.cli import main
from armtrack.config import default_config
from armtrack.errors import UsageError
from armtrack.io.calibfile import write_calibration
from armtrack.simulate import simulate, write_simulation
from armtrack.simulate.sensors import rotation_xyz
from armtrack.tracker import realign_at_start, track_recording

ENV = {"NO_COLOR": "1", "COLUMNS": "120"}
# the slip, deg about the sensor's x, y, z (R_true = R_nominal Rx Ry Rz): about axes that
# are horizontal in the zero pose (each sensor's x lies along its segment, vertical there),
# so gravity shows all of it
SLIP_DEG = {"upper_arm": (0.0, 0.0, 3.0), "forearm": (0.0, 2.0, 0.0)}


@pytest.fixture(scope="module")
def session():
    """The N-pose: a still recording of the nominal arm, calibrated."""
    cfg = default_config("right")
    return cfg, calibrate(simulate("still", cfg, seed=3).recording(), cfg)


def slipped_config(cfg):
    s = cfg.sensors
    new = {n: dataclasses.replace(getattr(s, n), mounting=tuple(map(tuple, np.array(
        getattr(s, n).mounting) @ rotation_xyz(np.deg2rad(a))))) for n, a in SLIP_DEG.items()}
    return cfg.replace(sensors=dataclasses.replace(s, **new)), new


@pytest.fixture(scope="module")
def trial(session):
    cfg, _ = session
    true_cfg, _ = slipped_config(cfg)
    return simulate("touch-nose", true_cfg, seed=4)


def test_realign_recovers_the_slip(session, trial):
    """The re-aligned mountings are within 0.3 deg of the slipped ones (the accelerometer
    mean over 32 samples: 0.1 m/s^2 noise / sqrt(32) ~ 0.1 deg, plus the session's own
    tilt estimate), each turn within 0.15 deg of the slip's 3 and 2 deg; the field's
    direction in T is kept."""
    cfg, cal = session
    _, true = slipped_config(cfg)
    new, rep = realign_at_start(cfg, cal, trial.recording().slice(0, 200), np.zeros(5))
    assert rep["start_s"] == 0.0 and rep["window_s"] == 0.25
    for name, sc in true.items():
        assert rep[name]["applied"]
        assert rep[name]["turn_deg"] == pytest.approx(np.linalg.norm(SLIP_DEG[name]), abs=0.15)
        assert rotation_angle_deg(new.sensor(name).mounting @ np.array(sc.mounting).T) < 0.3
        # R_TS m: the still period's field in T is the same before and after
        old_T = cal.sensor(name).mounting @ cal.sensor(name).mag_mean
        new_T = new.sensor(name).mounting @ new.sensor(name).mag_mean
        np.testing.assert_allclose(new_T, old_T, atol=1e-9)


def test_realign_undoes_the_slip_in_tracking(session, trial):
    """Tracked with the session calibration, the slip costs 1.2-3.4 deg RMSE per angle;
    re-aligned, every angle is within 0.35 deg (measured 0.11-0.24 deg: the slip-free run
    reads 0.10-0.20 deg)."""
    cfg, cal = session
    rec = trial.recording()
    rmse = {}
    for realign in (False, True):
        res = track_recording(rec, cfg, cal, initial_pose_deg=np.zeros(5), realign=realign)
        e = (res.angles_deg - np.rad2deg(trial.q))[384:]
        rmse[realign] = np.sqrt((e ** 2).mean(axis=0))
    assert rmse[False].max() > 2.5  # the slip shows
    assert rmse[True].max() < 0.35, rmse[True]
    assert res.stats["realign"]["upper_arm"]["applied"]


def test_realign_keeps_the_mountings_of_a_moving_start(session, trial):
    """From 3.5 s on the arm moves: with the pose known only at the start, both mountings
    are kept, and the report says why."""
    cfg, cal = session
    moving = trial.recording().slice(int(3.5 * 128), int(5 * 128))
    new, rep = realign_at_start(cfg, cal, moving, np.rad2deg(trial.q[int(3.5 * 128)]))
    assert rep["start_s"] is None and "the arm does not rest for 0.25 s" in rep["why_not"]
    for name in ("upper_arm", "forearm"):
        assert not rep[name]["applied"]
        np.testing.assert_array_equal(new.sensor(name).mounting, cal.sensor(name).mounting)


def test_realign_on_the_first_rest_with_a_pose_for_every_time(session, trial):
    """With the pose known at every time (pose_at, as an optical reference gives it), a
    recording that starts moving is re-aligned on its first rest: cut at 3.5 s, touch-nose's
    first 0.25 s hold starts 0.6-1.0 s later (the hand at the nose). Gravity there shows
    only the part of each slip that is not about the vertical in that pose (2.3 deg of the
    upper arm's 3, 1.8 of the forearm's 2), so tracking gets better but not slip-free:
    measured shoulder flexion 2.97 -> 0.88 deg, elbow 3.36 -> 1.83 deg; asserted: the worst
    angle at most 0.65x, flexion and elbow each at least 1 deg better."""
    cfg, cal = session
    k0 = int(3.5 * 128)
    moving = trial.recording().slice(k0, len(trial.time_s))
    truth = np.rad2deg(trial.q)

    def pose_at(t):  # the truth's mean over [t, t + 0.25 s), as pose_from_optical takes it
        k = int(round(t * 128))
        return truth[k:k + 32].mean(axis=0)

    _, rep = realign_at_start(cfg, cal, moving, truth[k0], pose_at=pose_at)
    assert 4.1 <= rep["start_s"] <= 4.5, rep
    assert 2.0 < rep["upper_arm"]["turn_deg"] < 3.0 and 1.5 < rep["forearm"]["turn_deg"] < 2.0
    rmse = {}
    for realign in (False, True):
        res = track_recording(moving, cfg, cal, initial_pose_deg=truth[k0], realign=realign,
                              realign_pose_at=pose_at)
        rmse[realign] = np.sqrt(((res.angles_deg - truth[k0:]) ** 2).mean(axis=0))
    assert rmse[True].max() <= 0.65 * rmse[False].max(), rmse
    assert (rmse[False] - rmse[True])[[0, 3]].min() >= 1.0, rmse


def test_realign_needs_a_calibration(trial):
    with pytest.raises(UsageError, match="needs a calibration from another recording"):
        track_recording(trial.recording(), default_config("right"), realign=True)


def test_cli_realign(session, trial, tmp_path):
    cfg, cal = session
    files = write_simulation(trial, tmp_path / "trial", magnetometer=False)
    cal_path = tmp_path / "session.calib.json"
    write_calibration(cal_path, cal)
    out = tmp_path / "a.csv"
    r = CliRunner().invoke(main, ["track", str(files["recording"]), "--calibration",
                                  str(cal_path), "--initial-pose-deg", "0,0,0,0,0", "-o",
                                  str(out), "--realign-at-start", "--no-progress"], env=ENV)
    assert r.exit_code == 0, r.output
    assert "mountings re-aligned on 0.00-0.25 s (at rest): turned upper arm 3.0" in r.output
    assert "forearm 1.9" in r.output or "forearm 2.0" in r.output
    side = json.loads(out.with_suffix(".json").read_text())
    assert side["stats"]["realign"]["forearm"]["applied"]
    r = CliRunner().invoke(main, ["track", str(files["recording"]), "-o", str(tmp_path / "b.csv"),
                                  "--realign-at-start"], env=ENV)
    assert r.exit_code == 2 and "--realign-at-start needs --calibration" in r.output
    assert not (tmp_path / "b.csv").exists()
    for pose in ([], ["--initial-pose-from", "gravity"]):
        r = CliRunner().invoke(main, ["track", str(files["recording"]), "--calibration",
                                      str(cal_path), "-o", str(tmp_path / "b.csv"),
                                      "--realign-at-start", *pose], env=ENV)
        assert r.exit_code == 2 and "needs the start pose measured" in r.output, r.output


def test_batch_realign(session, trial, tmp_path):
    """``batch --calibration --realign-at-start`` re-aligns every recording; the option is
    part of the up-to-date check; without --calibration it is bad usage before anything runs."""
    cfg, cal = session
    src = tmp_path / "in"
    src.mkdir()
    write_simulation(trial, src / "trial", magnetometer=False)
    for suffix in (".truth.csv", ".sim.json"):
        (src / f"trial{suffix}").unlink()
    cal_path = tmp_path / "session.calib.json"
    write_calibration(cal_path, cal)
    out = tmp_path / "out"

    def run(*extra):
        return CliRunner().invoke(main, ["batch", str(src), "-o", str(out), "--jobs", "1",
                                         "--no-progress", "--no-figures", "--calibration",
                                         str(cal_path), "--initial-pose-from-optical", *extra],
                                  env=ENV)

    r = run("--realign-at-start")
    assert r.exit_code == 0, r.output
    side = json.loads((out / "trial.angles.json").read_text())
    assert side["stats"]["realign"]["upper_arm"]["turn_deg"] == pytest.approx(3.0, abs=0.15)
    assert run("--realign-at-start").exit_code == 0
    rows = json.loads((out / "batch-summary.json").read_text())["recordings"]
    assert rows[0]["status"] == "skipped"
    assert run().exit_code == 0  # without the option: redone
    rows = json.loads((out / "batch-summary.json").read_text())["recordings"]
    assert rows[0]["status"] == "ok"
    assert "realign" not in json.loads((out / "trial.angles.json").read_text())["stats"]
    r = CliRunner().invoke(main, ["batch", str(src), "-o", str(tmp_path / "o2"),
                                  "--realign-at-start"], env=ENV)
    assert r.exit_code == 2 and "--realign-at-start needs --calibration" in r.output
    r = CliRunner().invoke(main, ["batch", str(src), "-o", str(tmp_path / "o2"),
                                  "--calibration", str(cal_path), "--realign-at-start"], env=ENV)
    assert r.exit_code == 2 and "needs --initial-pose-from-optical" in r.output
    assert not (tmp_path / "o2").exists()
