"""`armtrack calibrate` and `armtrack track` through click's CliRunner."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from _recordings import make_recording
from click.testing import CliRunner

from armtrack.angles import HUMEROTHORACIC_COLUMNS
from armtrack.cli import main
from armtrack.config import ANGLE_COLUMNS

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "data-samples" / "elbow_flexion_right"
ENV = {"NO_COLOR": "1", "COLUMNS": "120"}


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args], env=ENV)


def test_help_lists_only_working_commands():
    r = run("--help")
    assert r.exit_code == 0
    for name in ("calibrate", "track", "compare", "summarize", "simulate"):
        assert name in r.output
    assert run("--version").output.strip().endswith("0.1.0")


def test_track_writes_csv_and_sidecar(tmp_path):
    out = tmp_path / "a.angles.csv"
    r = run("track", f"{SAMPLE}.h5", "-c", f"{SAMPLE}.toml", "-o", out)
    assert r.exit_code == 0, r.output
    assert "tracked" in r.output and str(out) in r.output
    df = pd.read_csv(out)
    sd_cols = [c.replace("_deg", "_sd_deg") for c in ANGLE_COLUMNS]
    assert list(df.columns) == ["time_s", *ANGLE_COLUMNS, *sd_cols, *HUMEROTHORACIC_COLUMNS]
    # the ISB columns: the elevation is the humerus's angle from the vertical,
    # arccos(cos(flexion) cos(abduction)), to the %.6f rounding of the three numbers (1e-6
    # deg, 3e-6 allowed); this sample's arm hangs within 15 deg of the vertical throughout, so
    # the plane of elevation and the axial rotation are left empty (the touch-nose sample
    # of tests/test_cli_plot.py checks them where the arm is raised)
    fl, ab = np.deg2rad(df[list(ANGLE_COLUMNS[:2])].to_numpy()).T
    elevation = np.rad2deg(np.arccos(np.cos(fl) * np.cos(ab)))
    np.testing.assert_allclose(df["humeral_elevation_deg"], elevation, rtol=0, atol=3e-6)
    assert df["humeral_elevation_deg"].max() < 15.0
    assert df[["plane_of_elevation_deg", "humeral_axial_rotation_deg"]].isna().all().all()
    truth = pd.read_csv(f"{SAMPLE}.truth.csv")
    assert len(df) == len(truth)
    np.testing.assert_allclose(df["time_s"], truth["time_s"], atol=1e-6)  # same clock
    k = df["time_s"] >= 3.0
    err = df.loc[k, list(ANGLE_COLUMNS)].to_numpy() - truth.loc[k, list(ANGLE_COLUMNS)].to_numpy()
    # noise-only sample without magnetometer: <= 0.8 deg (see test_tracker for why)
    assert np.sqrt((err ** 2).mean(axis=0)).max() < 0.8
    def refuse(name):  # strict JSON: NaN / Infinity are not JSON (JSON.parse, jq refuse them)
        raise ValueError(f"non-standard JSON constant {name}")

    side = json.loads(out.with_suffix(".json").read_text(), parse_constant=refuse)
    # what is not known is null (this sample has one rest: no accelerometer-bias spread)
    assert side["stats"]["accel_bias"]["upper_arm"]["sd_m_s2"] == [None, None, None]
    assert side["armtrack_version"] == "0.1.0"
    assert side["input"]["sha256"] == __import__("hashlib").sha256(
        Path(f"{SAMPLE}.h5").read_bytes()).hexdigest()
    assert side["config"]["filter"]["process_noise_var"] == 1.0
    assert side["calibration"]["format"] == "armtrack-calibration"
    assert side["run_time_s"] > 0


def test_calibrate_then_track_with_it(tmp_path):
    cal = tmp_path / "c.json"
    r = run("calibrate", f"{SAMPLE}.h5", "-c", f"{SAMPLE}.toml", "-o", cal)
    assert r.exit_code == 0, r.output
    assert "gyro bias" in r.output
    d = json.loads(cal.read_text())
    assert d["still_period"]["duration_s"] == 3.0
    assert len(d["sensors"]["upper_arm"]["gyro_bias_rad_s"]) == 3
    out = tmp_path / "b.csv"
    r = run("track", f"{SAMPLE}.h5", "-c", f"{SAMPLE}.toml", "--calibration", cal, "-o", out)
    assert r.exit_code == 0, r.output
    assert len(pd.read_csv(out)) > 900


def test_pinocchio_engine_equals_compiled(tmp_path):
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    assert run("track", f"{SAMPLE}.h5", "-c", f"{SAMPLE}.toml", "-o", a).exit_code == 0
    r = run("track", f"{SAMPLE}.h5", "-c", f"{SAMPLE}.toml", "-o", b, "--engine", "pinocchio")
    assert r.exit_code == 0, r.output
    # the CSV holds 6 decimals; the engines agree to ~1e-10 deg
    np.testing.assert_allclose(pd.read_csv(a).to_numpy(), pd.read_csv(b).to_numpy(), atol=2e-6)


def test_initial_pose_options(tmp_path):
    out = tmp_path / "p.csv"
    r = run("track", f"{SAMPLE}.h5", "-c", f"{SAMPLE}.toml", "-o", out,
            "--initial-pose-from", f"{SAMPLE}.optical.csv")
    assert r.exit_code == 0, r.output
    side = json.loads(out.with_suffix(".json").read_text())
    # the optical still-period mean of a zero-pose trial: 0 within the optical noise
    # (0.3 deg per frame over 180 frames -> ~0.03 deg)
    np.testing.assert_allclose(side["initial_pose_deg"], 0.0, atol=0.15)


def _optical_with_gap(tmp_path, first_valid_s, columns=ANGLE_COLUMNS):
    """The sample's optical CSV, shifted by a known pose (10, 20, 30, 40, 50 deg) and with
    ``columns`` blank before ``first_valid_s`` (markers missing at the start)."""
    df = pd.read_csv(f"{SAMPLE}.optical.csv")
    for i, c in enumerate(ANGLE_COLUMNS):
        df[c] += 10.0 * (i + 1)
    for c in columns:
        df.loc[df["time_s"] < first_valid_s, c] = np.nan
    path = tmp_path / "gap.optical.csv"
    df.to_csv(path, index=False)
    return path, df


def _track_calibrated_from(tmp_path, path):
    """Calibrate on the sample, then track it with that calibration and
    --initial-pose-from PATH (exit 0 asserted); returns (result, angles CSV)."""
    cal = tmp_path / "c.json"
    assert run("calibrate", f"{SAMPLE}.h5", "-c", f"{SAMPLE}.toml", "-o", cal).exit_code == 0
    out = tmp_path / "p.csv"
    r = run("track", f"{SAMPLE}.h5", "-c", f"{SAMPLE}.toml", "-o", out, "--calibration", cal,
            "--initial-pose-from", path)
    assert r.exit_code == 0, r.output
    return r, out


def test_an_optical_start_without_values_takes_the_first_ones_and_says_so(tmp_path):
    """Tracking with a calibration (the pose is the optical mean over the first 0.25 s),
    markers missing over the first 1.5 s of the still period: the pose is the mean over the
    0.25 s from the first value (the sample's optical noise, 0.3 deg per frame over 32
    frames, averages to ~0.05 deg; 0.25 allows five times that), not the config's zero
    pose, and one warning line names the file, the columns and the time."""
    path, df = _optical_with_gap(tmp_path, 1.5)
    r, out = _track_calibrated_from(tmp_path, path)
    pose = json.loads(out.with_suffix(".json").read_text())["initial_pose_deg"]
    np.testing.assert_allclose(pose, [10, 20, 30, 40, 50], atol=0.25)
    t = df["time_s"]
    window = t[t < t.iloc[0] + 0.25]
    warn = [ln for ln in r.stderr.splitlines() if ln.startswith("armtrack: warning:")]
    assert warn == [f"armtrack: warning: {path}: no {', '.join(ANGLE_COLUMNS)} in "
                    f"{window.iloc[0]:.2f}-{window.iloc[-1]:.2f} s; the initial pose takes "
                    f"the first values, from {t[t >= 1.5].iloc[0]:.2f} s (right only if the "
                    "arm did not move before then)"]


def _refused_pose_from(tmp_path, path) -> str:
    """track --initial-pose-from PATH: exit 2, one stderr line naming PATH, no output; the
    line."""
    out = tmp_path / "p.csv"
    r = run("track", f"{SAMPLE}.h5", "-c", f"{SAMPLE}.toml", "-o", out,
            "--initial-pose-from", path)
    assert r.exit_code == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and str(path) in lines[0]
    assert not out.exists()
    return lines[0]


def test_an_optical_column_without_any_value_is_refused(tmp_path):
    """A column empty throughout: exit 2, one line naming the file and the column, no
    output (the config's pose would start the filter tens of degrees off; on real trial 11
    it made the shoulder rotation error 51 deg)."""
    path, _ = _optical_with_gap(tmp_path, 1e9, columns=["elbow_flexion_deg"])
    line = _refused_pose_from(tmp_path, path)
    assert "elbow_flexion_deg has no value" in line and "--initial-pose-deg" in line


@pytest.mark.parametrize("args,needle", [
    (["--initial-pose-deg", "1,2,3"], "five"),
    (["--initial-pose-deg", "a,b,c,d,e"], "five numbers"),
    (["--initial-pose-deg", "0,0,0,0,0", "--initial-pose-from", "x.csv"], "not both"),
])
def test_bad_pose_options_exit_2(tmp_path, args, needle):
    out = tmp_path / "x.csv"
    r = run("track", f"{SAMPLE}.h5", "-o", out, *args)
    assert r.exit_code == 2
    assert needle in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert not out.exists()


def test_bad_config_exit_2_names_file_and_key(tmp_path):
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[filter]\ngyro_noise_vr = 0.1\n")
    out = tmp_path / "x.csv"
    r = run("track", f"{SAMPLE}.h5", "-c", cfg, "-o", out)
    assert r.exit_code == 2
    assert str(cfg) in r.stderr and "filter.gyro_noise_vr" in r.stderr
    assert not out.exists()


def test_missing_recording_exit_2(tmp_path):
    r = run("track", tmp_path / "nope.h5", "-o", tmp_path / "x.csv")
    assert r.exit_code == 2
    assert "nope.h5" in r.stderr and "not found" in r.stderr


def test_debug_shows_traceback(tmp_path):
    r = CliRunner().invoke(main, ["--debug", "track", str(tmp_path / "nope.h5")], env=ENV)
    assert r.exit_code == 2
    assert "Traceback" in r.stderr


def test_smooth_option_equals_the_library_smoother(tmp_path):
    from armtrack.io.configfile import load_config
    from armtrack.io.opal import read_recording
    from armtrack.tracker import track_recording

    out = tmp_path / "s.csv"
    r = run("track", f"{SAMPLE}.h5", "-c", f"{SAMPLE}.toml", "-o", out, "--smooth")
    assert r.exit_code == 0, r.output
    cfg = load_config(f"{SAMPLE}.toml")
    rec = read_recording(f"{SAMPLE}.h5", cfg.sensors.upper_arm.label, cfg.sensors.forearm.label)
    ref = track_recording(rec, cfg, smooth=True)
    got = pd.read_csv(out)[list(ANGLE_COLUMNS)].to_numpy()
    np.testing.assert_allclose(got, ref.angles_deg, atol=1e-6)  # the CSV's 6 decimals
    assert json.loads(out.with_suffix(".json").read_text())["stats"]["smoothed"] is True


@pytest.mark.parametrize("args,needle", [
    (["track"], "Missing argument 'RECORDING'"),
    (["track", "x.h5", "--engine", "foo"], "Invalid value for '--engine'"),
    (["nosuch"], "No such command"),
    ([], "armtrack: error: no command given; expected one of batch, calibrate, compare, "
         "import, info, optical, plot, simulate, summarize, track (see '"),  # not the help page
    (["import"], "armtrack: error: import: no format given; expected one of csv, xsens-dot "
                 "(see '"),
])
def test_click_usage_errors_are_one_line_exit_2(args, needle):
    r = run(*args)
    assert r.exit_code == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("armtrack: error: ") and needle in lines[0]
    assert "--help" in lines[0]


def test_track_reports_the_mounting_self_calibration(tmp_path):
    """The realistic touch-nose sample (mounting errors of ~3 deg, no magnetometers): track
    estimates both long-axis rotations on its own, says so, and records them in the sidecar
    (measured -3.06 and -2.99 deg; its pronation RMSE 2.11 -> 1.12 deg against the truth).
    The elbow-flexion sample (no mounting error, the upper arm still): the forearm only,
    within 0.5 deg of zero (measured +0.21 deg); the upper arm's is not determined."""
    sample = ROOT / "data-samples" / "touch_nose_right"
    out = tmp_path / "t.angles.csv"
    r = run("track", f"{sample}.h5", "-c", f"{sample}.toml", "-o", out)
    assert r.exit_code == 0, r.output
    assert "mounting self-calibration (first 10 s): rotated about the long axis: upper_arm" \
        in r.output
    sc = json.loads(out.with_suffix(".json").read_text())["stats"]["self_calibration"]
    assert sc["applied"]
    for name in ("upper_arm", "forearm"):  # within the +-3 deg x sqrt(3) draw
        assert 1.0 < abs(sc["applied_deg"][name]) < 6.0
    out = tmp_path / "e.angles.csv"
    r = run("track", f"{SAMPLE}.h5", "-c", f"{SAMPLE}.toml", "-o", out)
    assert "rotated about the long axis: forearm" in r.output
    sc = json.loads(out.with_suffix(".json").read_text())["stats"]["self_calibration"]
    assert sc["applied_deg"]["upper_arm"] == 0.0 and abs(sc["applied_deg"]["forearm"]) < 0.5


def test_self_calibration_option_overrides_the_config(tmp_path):
    """--self-calibration off: no estimate, the sidecar says so; on with --calibration: the
    given calibration's mountings are estimated too."""
    sample = ROOT / "data-samples" / "touch_nose_right"
    out = tmp_path / "t.angles.csv"
    r = run("track", f"{sample}.h5", "-c", f"{sample}.toml", "-o", out,
            "--self-calibration", "off")
    assert r.exit_code == 0, r.output
    assert "mounting self-calibration" not in r.output
    assert json.loads(out.with_suffix(".json").read_text())["stats"]["self_calibration"] is None
    cal = tmp_path / "c.json"
    assert run("calibrate", f"{sample}.h5", "-c", f"{sample}.toml", "-o", cal).exit_code == 0
    r = run("track", f"{sample}.h5", "-c", f"{sample}.toml", "--calibration", cal, "-o", out,
            "--self-calibration", "on")
    assert r.exit_code == 0, r.output
    assert "mounting self-calibration (first 10 s)" in r.output
    r = run("track", f"{sample}.h5", "--self-calibration", "sometimes")
    assert r.exit_code == 2 and "sometimes" in r.output


@pytest.mark.parametrize("dataset,scale,needle", [
    ("Accelerometer", 1 / 9.80665, "seems to be in g; convert it to m/s^2"),
    ("Gyroscope", 180 / np.pi, "seems to be in deg/s; convert it to rad/s"),
])
def test_tracking_with_a_calibration_checks_the_units(tmp_path, dataset, scale, needle):
    """With --calibration no still period of the recording's own is checked; before, a file
    in g or deg/s tracked with exit 0 and errors of 10-120 deg. The sample's arm sensors
    move at up to 2-3 rad/s and read ~9.8 m/s^2: far from both limits (3 m/s^2, 35 rad/s)."""
    import shutil

    import h5py

    cal = tmp_path / "c.json"
    assert run("calibrate", f"{SAMPLE}.h5", "-c", f"{SAMPLE}.toml", "-o", cal).exit_code == 0
    rec = tmp_path / "bad.h5"
    shutil.copy(f"{SAMPLE}.h5", rec)
    with h5py.File(rec, "r+") as f:
        for g in f["Sensors"].values():
            g[dataset][...] = g[dataset][...] * scale
    out = tmp_path / "x.csv"
    r = run("track", rec, "-c", f"{SAMPLE}.toml", "--calibration", cal, "-o", out)
    assert r.exit_code == 2, r.output
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"armtrack: error: {rec}: the ")
    assert needle in lines[0]
    assert not out.exists()


def test_an_optical_file_that_starts_late_is_used_with_a_warning(tmp_path):
    """Rows from 1.5 s on only (as real trial 13's optical recording starts 1.83 s after the
    IMUs): its first 0.25 s give the pose, and a warning says from when."""
    df = pd.read_csv(f"{SAMPLE}.optical.csv")
    late = df[df["time_s"] >= 1.5]
    path = tmp_path / "late.optical.csv"
    late.to_csv(path, index=False)
    r, out = _track_calibrated_from(tmp_path, path)
    t0 = float(pd.read_csv(out)["time_s"].iloc[0])
    assert (f"armtrack: warning: {path}: no optical rows in {t0:.2f}-{t0 + 0.25:.2f} s (the "
            f"file starts at {late['time_s'].iloc[0]:.2f} s); the initial pose takes its first "
            "0.25 s (right only if the arm did not move before then)") in r.stderr


@pytest.mark.parametrize("shift_s", [-100.0, 100.0])
def test_an_optical_file_on_another_clock_is_refused(tmp_path, shift_s):
    """Entirely before the recording (it used to be taken silently) or long after it."""
    df = pd.read_csv(f"{SAMPLE}.optical.csv")
    df["time_s"] += shift_s
    path = tmp_path / "shifted.optical.csv"
    df.to_csv(path, index=False)
    line = _refused_pose_from(tmp_path, path)
    assert "is it on the recording's clock?" in line and "its rows span" in line


def test_a_calibration_for_the_other_arm_or_other_sensors_is_refused(tmp_path):
    """The calibration stores the arm and the sensor ids it was made for. Before, a left-arm
    config or another session's sensors tracked with exit 0 (on real trial 11: 20-130 deg
    errors). A file without these keys (written before they were stored) is accepted."""
    cal = tmp_path / "c.json"
    assert run("calibrate", f"{SAMPLE}.h5", "-c", f"{SAMPLE}.toml", "-o", cal).exit_code == 0
    d = json.loads(cal.read_text())
    assert d["arm_side"] == "right" and set(d["sensor_ids"]) == {"upper_arm", "forearm"}
    out = tmp_path / "x.csv"
    left = tmp_path / "left.toml"
    # the left arm's defaults, with the sample's labels so that its sensors are found
    left.write_text('[arm]\nside = "left"\n[sensors.upper_arm]\nlabel = "Right Upper Arm"\n'
                    '[sensors.forearm]\nlabel = "Right Wrist"\n')
    r = run("track", f"{SAMPLE}.h5", "-c", left, "--calibration", cal, "-o", out)
    assert r.exit_code == 2 and not out.exists()
    assert "is for the right arm, the config for the left arm" in r.stderr
    other = dict(d, sensor_ids={**d["sensor_ids"], "forearm": "XI-999999"})
    (tmp_path / "other.json").write_text(json.dumps(other))
    r = run("track", f"{SAMPLE}.h5", "-c", f"{SAMPLE}.toml", "--calibration",
            tmp_path / "other.json", "-o", out)
    assert r.exit_code == 2 and not out.exists()
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "is for sensor XI-999999" in lines[0]
    old = {k: v for k, v in d.items() if k not in ("arm_side", "sensor_ids")}
    (tmp_path / "old.json").write_text(json.dumps(old))
    r = run("track", f"{SAMPLE}.h5", "-c", f"{SAMPLE}.toml", "--calibration",
            tmp_path / "old.json", "-o", out)
    assert r.exit_code == 0, r.output


def test_an_initial_pose_outside_the_range_of_motion_is_warned_about(tmp_path):
    """Elbow 200 deg (beyond the 160 deg limit): tracked (exit 0) with one warning naming
    the angle, the value and the limits."""
    out = tmp_path / "p.csv"
    r = run("track", f"{SAMPLE}.h5", "-c", f"{SAMPLE}.toml", "-o", out,
            "--initial-pose-deg", "0,0,0,200,0")
    assert r.exit_code == 0, r.output
    warn = [ln for ln in r.stderr.splitlines() if "range of motion" in ln]
    assert warn == ["armtrack: warning: --initial-pose-deg: elbow_flexion_deg 200 is outside "
                    "the range of motion [-10, 160] deg ([filter] rom_min_deg / rom_max_deg); "
                    "the filter holds it at the limit"]


def test_a_config_pose_outside_the_range_of_motion_is_warned_about_too(tmp_path):
    """The same pose as [calibration] initial_pose_deg (before: no word); with a session
    calibration the pose is the calibration's, and nothing is said."""
    cfg = tmp_path / "c.toml"
    text = Path(f"{SAMPLE}.toml").read_text()
    zeros = "initial_pose_deg = [0.0, 0.0, 0.0, 0.0, 0.0]"
    assert text.count(zeros) == 1  # the sample's pose: zeros
    cfg.write_text(text.replace(zeros, "initial_pose_deg = [0, 0, 0, 200, 0]"))
    r = run("track", f"{SAMPLE}.h5", "-c", cfg, "-o", tmp_path / "p.csv")
    assert r.exit_code == 0, r.output
    warn = [ln for ln in r.stderr.splitlines() if "range of motion" in ln]
    assert warn == [f"armtrack: warning: {cfg}: [calibration] initial_pose_deg: "
                    "elbow_flexion_deg 200 is outside the range of motion [-10, 160] deg "
                    "([filter] rom_min_deg / rom_max_deg); the filter holds it at the limit"]


def test_sigterm_mid_run_leaves_no_partial_output(tmp_path):
    """kill (or a cron job's timeout) while the angles are being written: exit 143, one
    line ("armtrack: terminated"), and neither the CSV nor its temporary file left (the
    signal ends the run as an exception, so the atomic writer removes its temporary; the
    run is stopped once that temporary exists, i.e. mid-write, however fast the host)."""
    import signal
    import subprocess
    import sys
    import time

    rec = make_recording(tmp_path / "rec.h5", seconds=900.0, seed=5)
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "armtrack", "track", str(rec), "-o",
                             str(out / "rec.angles.csv"), "--smooth", "--no-progress"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, **ENV})
    deadline = time.monotonic() + 120.0
    while not list(out.glob(".rec.angles.csv.*.tmp")) and time.monotonic() < deadline:
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    assert list(out.glob(".rec.angles.csv.*.tmp")), "the run never started writing"
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert err.strip() == "armtrack: terminated"
    assert list(out.iterdir()) == []


def test_a_still_period_far_from_the_given_pose_is_warned_about(tmp_path):
    # the sample's still period has the arm hanging with the elbow straight; told that the
    # elbow was at 90 deg, the calibration must turn the forearm sensor's mounting by about
    # 90 deg to explain its gravity (the upper arm's is unchanged, within the sample's
    # few-degree mounting error), far beyond LARGE_TILT_DEG (30): a warning names it
    cal = tmp_path / "c.json"
    r = run("calibrate", f"{SAMPLE}.h5", "-c", f"{SAMPLE}.toml", "-o", cal,
            "--initial-pose-deg", "0,0,0,90,0")
    assert r.exit_code == 0, r.output
    lines = [ln for ln in r.stderr.splitlines() if "still period's gravity" in ln]
    assert len(lines) == 1, r.stderr
    tilt = json.loads(cal.read_text())["sensors"]["forearm"]["tilt_correction_deg"]
    assert 80.0 < tilt < 100.0
    assert f"the forearm sensor's by {tilt:.0f} deg" in lines[0]
    assert "upper arm" not in lines[0]
    assert "--initial-pose-deg" in lines[0] and "[0, 0, 0, 90, 0]" in lines[0]
    # track calibrating on its own still period says the same; with the right pose, nothing
    r = run("track", f"{SAMPLE}.h5", "-c", f"{SAMPLE}.toml", "-o", tmp_path / "a.csv",
            "--initial-pose-deg", "0,0,0,90,0")
    assert r.exit_code == 0 and "still period's gravity" in r.stderr
    # tracking with that calibration file (--calibration) repeats it, naming the file: the
    # angles would be ~90 deg off where the forearm turns (a user who missed calibrate's
    # warning, or made the calibration without the recording's -c)
    r = run("track", f"{SAMPLE}.h5", "-c", f"{SAMPLE}.toml", "--calibration", cal,
            "-o", tmp_path / "b.csv")
    assert r.exit_code == 0, r.output
    lines = [ln for ln in r.stderr.splitlines() if "turned" in ln]
    assert len(lines) == 1, r.stderr
    assert f"the calibration {cal} turned the forearm sensor's by {tilt:.0f} deg" in lines[0]
    assert "made with another config (its -c) than this one, or in another pose?" in lines[0]
    # re-aligned at the trial's start, the tilts tracked with are new ones: no warning
    r = run("track", f"{SAMPLE}.h5", "-c", f"{SAMPLE}.toml", "--calibration", cal,
            "--initial-pose-deg", "0,0,0,0,0", "--realign-at-start", "-o", tmp_path / "e.csv")
    assert r.exit_code == 0, r.output
    assert "mountings re-aligned" in r.output and "turned the forearm" not in r.stderr
    r = run("calibrate", f"{SAMPLE}.h5", "-c", f"{SAMPLE}.toml", "-o", cal)
    assert r.exit_code == 0 and "still period's gravity" not in r.stderr
    r = run("track", f"{SAMPLE}.h5", "-c", f"{SAMPLE}.toml", "--calibration", cal,
            "-o", tmp_path / "d.csv")  # (c.csv's sidecar would be c.json, the calibration)
    assert r.exit_code == 0 and "turned" not in r.stderr


def _dead_forearm_gyro(path: Path, seconds: float, still_s: float = 3.0) -> Path:
    """make_sensors' recording (seed 7) with every forearm gyroscope sample exactly 0."""
    from dataclasses import replace

    from _recordings import make_sensors

    from armtrack.io.opal import write_opal

    (ua, fa), _, _ = make_sensors(seconds, seed=7, still_s=still_s)
    write_opal(path, [ua, replace(fa, gyro=np.zeros_like(fa.gyro))])
    return path


DEAD = ("the forearm gyroscope ('Right Wrist', XI-000102) is constant on its x, y and z axes "
        "(x = 0, y = 0, z = 0 rad/s, peak-to-peak 0)")


def test_a_dead_gyroscope_of_a_moving_arm_is_refused(tmp_path):
    """The forearm gyroscope all zeros while the arm moves for 5 s after the 3 s still
    period: before, tracked "ok" with elbow errors of tens of degrees and no warning. Now
    track, info and the API refuse it with one line naming the file, sensor and axes; the
    movement it cites is the largest span of a live channel (the forearm accelerometer's x
    axis: gravity turning with the elbow's 80 deg and the forearm's rotation)."""
    import armtrack
    from armtrack.errors import InputError

    rec = _dead_forearm_gyro(tmp_path / "dead.h5", 8.0)
    message = (f"{DEAD} over all 8.0 s, while the arm moves (the forearm accelerometer's x "
               "axis spans 14.79 m/s^2): a dead or broken channel (a live axis is never "
               "constant over seconds: its noise alone changes it by a count or more), and "
               "the angles would be wrong: check the sensor and its export (export the file "
               "again; if the sensor's axis is dead, record with another sensor)")
    r = run("track", rec, "-o", tmp_path / "out" / "a.csv")
    assert r.exit_code == 2
    assert r.stderr.splitlines() == [f"armtrack: error: {rec}: {message}"]
    assert not (tmp_path / "out").exists()
    info = run("info", rec)
    assert info.exit_code == 2 and f"  not ready to track: {message}" in info.output
    with pytest.raises(InputError) as exc:
        armtrack.track(rec)
    assert str(exc.value) == f"{rec}: {message}"


def test_a_noise_free_simulation_is_no_dead_channel(tmp_path):
    """`simulate --no-noise` of an elbow movement: the upper arm does not move and the
    forearm turns about one axis, so several axes read one value exactly, and the file
    looked dead (exit 2). The simulator marks such files (the root attribute
    ArmtrackSimulation = "noise-free") and their in-memory recordings: tracked, no warning;
    the same readings without the mark are still refused."""
    import warnings

    import h5py

    import armtrack
    from armtrack.errors import InputError
    from armtrack.io.opal import SIMULATION_ATTR

    stem = tmp_path / "nn"
    assert run("simulate", "planar", "--joint", "elbow", "--no-noise", "-o", stem).exit_code == 0
    r = run("track", f"{stem}.h5", "-c", f"{stem}.toml", "-o", tmp_path / "a.csv")
    assert r.exit_code == 0 and "constant" not in r.output, r.output
    from armtrack.simulate import simulate
    from armtrack.simulate.sensors import SensorErrors

    sim = simulate("planar", joint="elbow_flexion", errors=SensorErrors(0.0, 0.0, 0.0), seed=1)
    assert sim.noise_free and sim.recording().noise_free_simulation
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        armtrack.track(sim.recording(), sim.nominal_config)
    with h5py.File(f"{stem}.h5", "r+") as f:  # without the mark: as a real file
        del f.attrs[SIMULATION_ATTR]
    with pytest.raises(InputError, match=r"is constant on its .* a dead or broken channel"):
        armtrack.track(f"{stem}.h5", f"{stem}.toml")


def test_a_still_trial_with_a_dead_gyroscope_still_calibrates_with_a_warning(tmp_path):
    """A static trial (6 s, all still) cannot tell a dead axis from an idealised one, and
    its calibration is usable: calibrate writes it (the dead gyroscope's bias 0) with one
    warning; the same trial with its gyroscope alive gets none."""
    import armtrack
    from armtrack.errors import ArmtrackWarning

    rec = _dead_forearm_gyro(tmp_path / "static.h5", 6.0, still_s=6.0)
    r = run("calibrate", rec, "-o", tmp_path / "static.calib.json")
    assert r.exit_code == 0, r.output + r.stderr
    assert r.stderr.splitlines() == [
        f"armtrack: warning: {rec}: {DEAD}: a dead or broken channel? the recording shows no "
        "movement, so it is not refused (a still trial calibrates as it is); check the sensor "
        "and its export before tracking movement with it"]
    cal = json.loads((tmp_path / "static.calib.json").read_text())
    assert cal["sensors"]["forearm"]["gyro_bias_rad_s"] == [0.0, 0.0, 0.0]
    with pytest.warns(ArmtrackWarning, match="is constant on its x, y and z axes"):
        armtrack.calibrate(rec)
    alive = make_recording(tmp_path / "alive.h5", 6.0, seed=7, still_s=6.0)
    r = run("calibrate", alive, "-o", tmp_path / "alive.calib.json")
    assert r.exit_code == 0 and r.stderr == ""


def test_constant_means_below_one_count_of_the_finest_sensor():
    """The threshold: an axis that changed by one count of the finest common gyroscope
    (+-125 deg/s at 16 bit: 6.7e-5 rad/s) or accelerometer (+-2 g at 16 bit: 6.0e-4 m/s^2)
    is alive; below 1e-5 rad/s / 1e-4 m/s^2 it is constant. And the rule: refused only
    when the recording is longer than the 3 s still period and another channel moves."""
    from armtrack.calibration import constant_axes_note
    from armtrack.config import default_config
    from armtrack.errors import InputError

    cfg = default_config()

    def ranges(gyro_span, acc_span, moving=True):
        lo = np.zeros(3)
        w, a = (3.0, 5.0) if moving else (0.3, 1.0)  # rad/s, m/s^2: an arm's, a still one's
        return {name: {"label": name, "sensor_id": "X",
                       "gyro": (lo, np.array([gyro_span, w, w])),
                       "acc": (lo, np.array([acc_span, a, a]))}
                for name in ("upper_arm", "forearm")}

    assert constant_axes_note(ranges(6.7e-5, 6.0e-4), 60.0, cfg) is None
    with pytest.raises(InputError, match=r"upper-arm gyroscope \('upper_arm', X\) is constant "
                                         r"on its x axis \(x = 0 rad/s, peak-to-peak 5e-06\)"):
        constant_axes_note(ranges(5e-6, 6.0e-4), 60.0, cfg)
    with pytest.raises(InputError, match=r"forearm accelerometer .* on its x axis"):
        constant_axes_note(ranges(6.7e-5, 5e-5), 60.0, cfg)
    # no movement elsewhere (every span below a still sensor's), or no longer than the
    # still period: a warning, not an error
    assert "the recording shows no movement" in constant_axes_note(
        ranges(0.0, 6.0e-4, moving=False), 60.0, cfg)
    assert "no longer than its 3 s still period" in constant_axes_note(
        ranges(0.0, 6.0e-4), 3.0, cfg)
