"""The optical start on the inertial clock from angular speeds (armtrack.sync, --sync-to)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from _helpers import ENV, one_error_line, real_arm_dot
from click.testing import CliRunner

from armtrack.cli import main
from armtrack.io.c3d import marker_arrays, read_c3d_markers
from armtrack.io.opal import read_recording
from armtrack.sync import MIN_SYNC_R, cluster_angular_speed, estimate_start_s

DATA = real_arm_dot()
OPTO = DATA / "raw" / "OPTO"
CONV = DATA / "converted"
# trial -> (C3D file, converted name, the optical start on the IMU clock in the converted
# files: their time_s minus omc_frame / 120, the README's cross-correlation estimates)
TRIALS = {11: ("11._elbowFlexion.c3d", "11_elbowFlexion", -0.434833),
          13: ("13.shoulderFlexion.c3d", "13_shoulderFlexion", 1.830998)}


def run(*args):
    return CliRunner(env=ENV).invoke(main, [str(a) for a in args], catch_exceptions=False)


def rodrigues(axis, angle):
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def smooth_speed(t, seed):
    """(N,) rad/s: a positive smooth signal, sums of sines of 0.1-2 Hz (seeded)."""
    rng = np.random.default_rng(seed)
    f, ph, a = rng.uniform(0.1, 2.0, 8), rng.uniform(0, 2 * np.pi, 8), rng.uniform(0.2, 1, 8)
    return 3.0 + (a * np.sin(2 * np.pi * f * t[:, None] + ph)).sum(axis=1)


def test_cluster_angular_speed_of_a_steady_rotation():
    # three markers turning at 2 rad/s about a tilted axis while the cluster translates
    rate, n, w = 100.0, 50, 2.0
    local = np.array([[30.0, 0, 0], [0, 40.0, 5], [-10, 5, 30.0]])
    t = np.arange(n) / rate
    pts = np.stack([local @ rodrigues([1, 2, 3], w * ti).T + [100 * ti, 5, -3] for ti in t])
    pts[20, 1] = np.nan  # a missing marker: the frames either side have no speed (frame 20
    s = cluster_angular_speed(pts, rate)  # itself has, from frames 19 and 21)
    nan = np.zeros(n, bool)
    nan[[0, 19, 21, n - 1]] = True
    assert np.isnan(s[nan]).all()
    # 1e-9 rad/s: the central difference of a steady rotation is exact; arccos near
    # 2 w / rate = 0.04 rad loses ~1e-14 rad, x rate / 2
    np.testing.assert_allclose(s[~nan], w, rtol=0, atol=1e-9)


def test_a_known_start_is_recovered_across_different_rates():
    # the inertial speed at 128 Hz over 60 s; the optical one at 100 Hz, 20 s from S
    S = 13.37421
    t_imu = np.arange(0, 60, 1 / 128.0)
    v = smooth_speed(t_imu, 3)
    t_opt = np.arange(2000) / 100.0
    rng = np.random.default_rng(4)
    y = smooth_speed(t_opt + S, 3) + rng.normal(scale=0.02, size=t_opt.size)
    y[500:520] = np.nan  # an optical gap
    est = estimate_start_s(y, 100.0, t_imu, v)
    # 0.1 ms (a hundredth of an optical frame): linear interpolation of a signal whose
    # highest frequency is 2 Hz, sampled at 128 Hz, and 0.02 rad/s of noise against a
    # signal that moves by ~3 rad/s per s
    assert est.start_s == pytest.approx(S, abs=1e-4)
    assert est.r > 0.999
    assert est.overlap_s == pytest.approx(19.8, abs=0.02)  # the gap is not counted
    with pytest.raises(ValueError, match="never overlap"):
        estimate_start_s(y, 100.0, t_imu[:500], v[:500])  # 3.9 s against 20 s of frames


@pytest.mark.parametrize("trial", [11, 13])
def test_the_real_trials_starts(trial):
    c3d_name, conv, known = TRIALS[trial]
    rec = read_recording(CONV / f"{conv}.h5", "Right Upper Arm", "Right Wrist")
    c3d = read_c3d_markers(OPTO / c3d_name)
    opt = sum(cluster_angular_speed(np.stack(marker_arrays(c3d, names), 1), c3d.rate)
              for names in (["UA1", "UA2", "UA3"], ["LA1", "LA2", "LA3"]))
    imu = np.linalg.norm(rec.upper_arm.gyro, axis=1) + np.linalg.norm(rec.forearm.gyro, axis=1)
    est = estimate_start_s(opt, c3d.rate, rec.time_s, imu)
    # within half an optical frame (4.2 ms) of the README's estimate, which it gives as
    # "within one sample" (measured: 3.2 ms on trial 11, 0.2 ms on trial 13)
    assert est.start_s == pytest.approx(known, abs=1 / 240)
    assert est.r > 0.9  # measured 0.993 (trial 11), 0.947 (trial 13)


def test_cli_sync_to_writes_the_frames_on_the_recordings_clock(tmp_path):
    c3d_name, conv, known = TRIALS[13]
    out = tmp_path / "13.optical.csv"
    res = run("optical", OPTO / c3d_name, "-o", out, "--sync-to", CONV / f"{conv}.h5")
    assert res.exit_code == 0, res.output
    line = next(x for x in res.stdout.splitlines() if x.startswith("optical start"))
    start = float(line.split("--start-s ")[1].split()[0])
    assert start == pytest.approx(known, abs=1 / 240)  # as in test_the_real_trials_starts
    assert "r = 0.9" in line
    df = pd.read_csv(out)
    # frame i at i / 120 + start; the CSV and the printed start both have 6 decimals
    np.testing.assert_allclose(df["time_s"], df["omc_frame"] / 120.0 + start, rtol=0, atol=1e-6)


def test_cli_sync_errors(tmp_path):
    out = tmp_path / "o.csv"
    c3d = OPTO / TRIALS[13][0]
    rec = CONV / f"{TRIALS[13][1]}.h5"
    assert "either --start-s or --sync-to" in one_error_line(
        run("optical", c3d, "-o", out, "--sync-to", rec, "--start-s", "1"))
    assert "--sync-config needs --sync-to" in one_error_line(
        run("optical", c3d, "-o", out, "--sync-config", tmp_path / "x.toml"))
    # the static N-pose: too little movement to line anything up (r 0.40)
    line = one_error_line(run("optical", OPTO / "1.N_cali.c3d", "-o", out,
                              "--sync-to", CONV / "01_N_cali.h5"))
    assert f"below {MIN_SYNC_R}" in line and "too little movement" in line
    assert "1.N_cali.c3d" in line
    # another trial's recording (trial 11's) does not line up with trial 13's markers
    assert "too little movement, another trial" in one_error_line(
        run("optical", c3d, "-o", out, "--sync-to", CONV / f"{TRIALS[11][1]}.h5"))
    # a config whose labels the file does not have
    cfg = tmp_path / "c.toml"
    cfg.write_text('[sensors.upper_arm]\nlabel = "Left Upper Arm"\n')
    assert "Left Upper Arm" in one_error_line(
        run("optical", c3d, "-o", out, "--sync-to", rec, "--sync-config", cfg))
    assert not out.exists()
