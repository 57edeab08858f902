"""The real sample (the first 8 s of trial 11 of ../shared/real-arm-dot, Xsens DOT + optical):
track it as a user would and score it against the optical reference.

Session calibration (data-samples/real_session.calib.json, made by
scripts/make_real_sample.sh): gyro biases and tilt from the N-pose trial, the pronation axis
from the pronation trial (hinge fit). The sample's config sets `[arm] carrying_joint = true`
(a real elbow's carrying angle changes with the movement). Start pose from the optical
angles' first 0.25 s, clock offset estimated by `compare --align`, scored on ref_ok rows
only.

Tolerances: the measured values plus a margin for the platform's floating point (the run is
deterministic; 0.3 deg covers BLAS and libm differences between machines). The issue's
targets are elbow <= 5 deg (r >= 0.97), pronation <= 7, shoulder flexion <= 7: all are met
on this 8 s sample (elbow 4.1, r 0.999, pronation 5.4, flexion 2.9; on the whole trials see
the README's real-data section).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from armtrack.compare import compare
from armtrack.io.calibfile import read_calibration
from armtrack.io.configfile import load_config
from armtrack.io.csvfiles import read_flag_csv, read_optical_csv
from armtrack.io.opal import read_recording
from armtrack.tracker import track_recording

D = Path(__file__).resolve().parents[1] / "data-samples"
STEM = D / "real_elbow_flexion"


def test_real_trial_agrees_with_optical_capture():
    cfg = load_config(f"{STEM}.toml")
    cal = read_calibration(D / "real_session.calib.json")
    assert cal.joint_axes is not None  # the functional pronation axis is in the calibration
    rec = read_recording(f"{STEM}.h5", cfg.sensors.upper_arm.label, cfg.sensors.forearm.label)
    optical = read_optical_csv(f"{STEM}.optical.csv")
    t = optical["time_s"].to_numpy()
    first = t < t[0] + 0.25
    pose = np.array([optical[c].to_numpy()[first].mean() for c in optical.columns[1:6]])
    res = track_recording(rec, cfg, cal, initial_pose_deg=pose)
    ok = read_flag_csv(f"{STEM}.optical_extra.csv", "ref_ok", optical["time_s"].to_numpy())
    out = compare(res.to_dataframe(), optical, skip_s=0.0, align=True, optical_valid=ok)
    m = out.to_json_dict()["angles"]
    rmse = {k: v["rmse"] for k, v in m.items()}
    r = {k: v["r"] for k, v in m.items()}
    # measured: flexion 2.92, abduction 3.86, rotation 3.10, elbow 4.08 (r 0.999), pronation 5.35
    assert rmse["shoulder_flexion_deg"] <= 3.25
    assert rmse["shoulder_abduction_deg"] <= 4.15
    assert rmse["shoulder_rotation_deg"] <= 3.4
    assert rmse["elbow_flexion_deg"] <= 4.4  # the target: 5
    assert r["elbow_flexion_deg"] >= 0.995  # measured 0.9991 (target 0.97): 1 - r 5x over
    assert rmse["forearm_pronation_deg"] <= 5.65  # the target: 7
    # the clock offset between the systems is small (no hardware sync; README: within a
    # sample): measured 0.0115 s, asserted within one 60 Hz optical frame (0.0167 s)
    assert abs(out.to_json_dict()["clock_offset_s"]) < 1 / 60


def test_functional_axis_and_carrying_joint_are_what_help():
    """Pronation RMSE with the five-joint chain: 19.3 deg with the contract's axes, 7.5 with
    the functional pronation axis; with the carrying joint too, 5.4 (measured). Asserted as
    ratios below 0.6 and 0.8 (measured 0.39 and 0.72): each step is a clear gain, not a
    figure tuned to the last decimal."""
    from dataclasses import replace

    base = load_config(f"{STEM}.toml")
    five = base.replace(arm=replace(base.arm, carrying_joint=False))
    cal = read_calibration(D / "real_session.calib.json")
    plain = replace(cal, joint_axes=None)
    rec = read_recording(f"{STEM}.h5", base.sensors.upper_arm.label, base.sensors.forearm.label)
    optical = read_optical_csv(f"{STEM}.optical.csv")
    t = optical["time_s"].to_numpy()
    pose = np.array([optical[c].to_numpy()[t < t[0] + 0.25].mean()
                     for c in optical.columns[1:6]])
    ok = read_flag_csv(f"{STEM}.optical_extra.csv", "ref_ok", t)
    scores = {}
    for name, cfg, c in (("functional", five, cal), ("plain", five, plain),
                         ("carrying joint", base, cal)):
        res = track_recording(rec, cfg, c, initial_pose_deg=pose)
        out = compare(res.to_dataframe(), optical, skip_s=0.0, align=True, optical_valid=ok)
        scores[name] = out.to_json_dict()["angles"]["forearm_pronation_deg"]["rmse"]
    assert scores["functional"] < 0.6 * scores["plain"]
    assert scores["carrying joint"] < 0.8 * scores["functional"]


def test_the_landmark_forearm_on_the_real_sample():
    """The same sample with data-samples/real_session_landmarks.calib.json: the session
    calibration plus the N-pose's forearm landmarks about the elbow centre that the marker
    clusters of the calibration trials 3 and 6 show (scripts/make_real_sample.sh). The
    forearm is then reported as the optical reference builds it (the epicondyles on the
    humerus), which takes the elbow error from 4.1 to 2.4 deg and costs pronation 0.5 deg.
    Tolerances as above: the measured value plus 0.3 deg."""
    cfg = load_config(f"{STEM}.toml")
    optical = read_optical_csv(f"{STEM}.optical.csv")
    t = optical["time_s"].to_numpy()
    first = t < t[0] + 0.25
    pose = np.array([optical[c].to_numpy()[first].mean() for c in optical.columns[1:6]])
    ok = read_flag_csv(f"{STEM}.optical_extra.csv", "ref_ok", t)
    rec = read_recording(f"{STEM}.h5", cfg.sensors.upper_arm.label, cfg.sensors.forearm.label)
    rmse = {}
    for name in ("real_session", "real_session_landmarks"):
        cal = read_calibration(D / f"{name}.calib.json")
        res = track_recording(rec, cfg, cal, initial_pose_deg=pose)
        m = compare(res.to_dataframe(), optical, skip_s=0.0, align=True,
                    optical_valid=ok).to_json_dict()["angles"]
        rmse[name] = {k: v["rmse"] for k, v in m.items()}
    lm, plain = rmse["real_session_landmarks"], rmse["real_session"]
    assert read_calibration(D / "real_session_landmarks.calib.json").elbow_landmarks
    # measured: elbow 2.38 (4.08 without: a gain of 1.70), pronation 5.85 (5.35); the
    # shoulder is untouched
    assert lm["elbow_flexion_deg"] <= 2.7
    assert plain["elbow_flexion_deg"] - lm["elbow_flexion_deg"] >= 1.4
    assert lm["forearm_pronation_deg"] <= 6.15
    for c in ("shoulder_flexion_deg", "shoulder_abduction_deg", "shoulder_rotation_deg"):
        # 0.1 deg: the shoulder angles are reported as before; only the filter's start
        # (the initial pose read through the landmarks) differs (measured differences
        # 0.015, 0.003, 0.041 deg)
        assert abs(lm[c] - plain[c]) <= 0.1


def test_gravity_pose_with_a_session_calibration_keeps_its_heading(tmp_path):
    # tracked with a session calibration, the start pose from gravity leaves what gravity
    # cannot tell (here the heading of the arm about the vertical, mostly shoulder rotation)
    # at the calibration's pose (the N-pose: rotation 43.7 deg), not at the config's zero
    # pose: the optical start shows 33.0 deg; the config's zero put it at 0.0, 33 deg off
    # (shoulder rotation RMSE 29 deg over trial 11), the calibration's gives 41.5 (2.4 deg
    # over trial 11, smoothed)
    import json

    from click.testing import CliRunner

    from armtrack.cli import main

    out = tmp_path / "g.angles.csv"
    r = CliRunner().invoke(main, [
        "track", f"{STEM}.h5", "-c", f"{STEM}.toml",
        "--calibration", str(D / "real_session_landmarks.calib.json"), "--initial-pose-from",
        "gravity", "-o", str(out),
        "--no-progress"], env={"NO_COLOR": "1", "COLUMNS": "120"})
    assert r.exit_code == 0, r.output
    assert "left at the default pose (the calibration's pose)" in r.stderr
    pose = json.loads(out.with_suffix(".json").read_text())["initial_pose_deg"]
    optical_start_rotation = 33.0  # deg, the optical mean over the trial's first 0.25 s
    assert abs(pose[2] - optical_start_rotation) < 10.0  # measured 8.5
