"""Tracking accuracy on short simulations, calibration, streaming invariance.

The accuracy pins are short versions of the issue's scenarios (the full table is
`make accuracy`). Each tolerance is the issue's target; measured values on these seeds
are quoted next to each assertion so that a regression shows how far it moved.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from armtrack.calibration import calibrate, rotation_between
from armtrack.config import config_from_dict, default_config
from armtrack.errors import CalibrationError, InputError
from armtrack.recording import Recording, SensorData
from armtrack.simulate import simulate
from armtrack.simulate.sensors import SensorErrors
from armtrack.tracker import detect_rest, heading_direction, track_recording


def rmse_after_still(sim, res):
    k = int(round(sim.still_s * sim.fs))
    e = res.angles_deg[k:] - np.rad2deg(sim.q[k:])
    return np.sqrt((e ** 2).mean(axis=0))


def without_mag(rec: Recording) -> Recording:
    strip = lambda s: SensorData(s.label, s.sensor_id, s.acc, s.gyro, None)  # noqa: E731
    return dataclasses.replace(rec, upper_arm=strip(rec.upper_arm), forearm=strip(rec.forearm))


@pytest.mark.parametrize("mag", [False, True])
@pytest.mark.parametrize("motion,kw", [
    ("planar", dict(joint="elbow", speed_dps=180.0, repetitions=3)),
    ("planar", dict(joint="flexion", speed_dps=180.0, repetitions=3)),
    ("touch-nose", dict(repetitions=3)),
])
def test_paper_noise_exact_geometry_within_half_a_degree(motion, kw, mag):
    """Issue 3: seed-paper noise only, exact geometry: <= 0.5 deg RMSE per angle.

    With the magnetometers (Opal files carry them) the target holds: worst angle measured
    0.18-0.38 deg over the three motions (0.38: shoulder rotation, elbow motion).
    Without them the heading (shoulder rotation with the arm down) integrates the still
    period's bias error, sigma / sqrt(N) = 0.09 deg/s per gyro for 3 s at 128 Hz, which is
    0.3-0.6 deg after 5-10 s of motion: no filter can do better (PHYSICS-NOTES items 1, 5).
    That case is pinned at 0.8 deg (measured 0.15-0.59 deg on seeds 0-3; on seed 0 here the
    worst angles are 0.59, 0.16, 0.46 deg).
    """
    sim = simulate(motion, default_config(), seed=0, errors=SensorErrors(), **kw)
    rec = sim.recording() if mag else without_mag(sim.recording())
    res = track_recording(rec, sim.nominal_config)
    assert res.stats["magnetometer_used"] is mag
    assert rmse_after_still(sim, res).max() <= (0.5 if mag else 0.8)


@pytest.mark.parametrize("speed,limit", [(180.0, 4.0), (420.0, 5.0)])
def test_realistic_sensors_planar(speed, limit):
    """Issue 3: realistic sensors (bias drift, +-3 deg mounting, +-5 % lengths, +-1 cm
    positions, soft tissue): <= 4 deg at 180 deg/s, <= 5 deg at 420 deg/s, every angle.
    Without magnetometer (the harder case). Measured (seed 1): worst angle 0.57 / 1.87 deg
    (pronation both). Besides the issue's targets, a regression pin: 1.0 / 2.8 deg (75 % /
    50 % above the measured values; more than a change of seed moves them)."""
    sim = simulate("planar", default_config(), seed=1, errors=SensorErrors.realistic(),
                   speed_dps=speed, repetitions=2)
    res = track_recording(without_mag(sim.recording()), sim.nominal_config)
    assert rmse_after_still(sim, res).max() <= limit
    assert rmse_after_still(sim, res).max() <= {180.0: 1.0, 420.0: 2.8}[speed]


def test_left_arm_as_accurate_as_right():
    """The same motion on the mirrored arm: the same RMSE. The simulation draws the same
    noise for both arms and the model mirrors the axes exactly, so the two runs are mirror
    images: measured RMSE difference 1.8e-13 deg (worst angle 0.28 deg on both). 1e-6 deg
    leaves room for rounding amplified through the filter on other platforms; a sign error in
    one side's axes would show as tenths of a degree or more."""
    out = {}
    for side in ("right", "left"):
        sim = simulate("planar", default_config(side), seed=4, errors=SensorErrors(),
                       joint="abduction", speed_dps=180.0, repetitions=3, amplitude_deg=70.0)
        res = track_recording(without_mag(sim.recording()), sim.nominal_config)
        out[side] = rmse_after_still(sim, res)
    assert out["left"].max() <= 0.5
    np.testing.assert_allclose(out["left"], out["right"], rtol=0, atol=1e-6)


def test_twenty_minutes_daily_life_does_not_drift_with_magnetometer():
    """Issue 3: 20-minute daily life with rests: last two minutes within 1.5x of the first
    two, per angle (realistic sensors, magnetometers in the file). Measured (seed 0):
    whole-recording RMSE 0.13-0.22 deg per angle, asserted <= 0.4 deg (80 % margin; the
    issue's realistic-sensor target is 4 deg); last/first ratio 0.88-1.08."""
    sim = simulate("daily", default_config(), seed=0, errors=SensorErrors.realistic(),
                   duration_s=1200.0)
    res = track_recording(sim.recording(), sim.nominal_config)
    k = int(3 * sim.fs)
    w = int(120 * sim.fs)
    e = res.angles_deg - np.rad2deg(sim.q)
    first = np.sqrt((e[k:k + w] ** 2).mean(axis=0))
    last = np.sqrt((e[-w:] ** 2).mean(axis=0))
    whole = np.sqrt((e[k:] ** 2).mean(axis=0))
    assert whole.max() <= 0.4
    # 1.5x, or within 0.3 deg where both are tiny (the ratio of two small numbers is noise)
    assert np.all((last <= 1.5 * first) | (last - first <= 0.3))


def test_chunked_run_equals_whole_run_exactly():
    sim = simulate("touch-nose", default_config(), seed=3, errors=SensorErrors.realistic(),
                   repetitions=2)
    rec = sim.recording()
    a = track_recording(rec, sim.nominal_config, chunk_size=1 << 20)
    b = track_recording(rec, sim.nominal_config, chunk_size=333)
    assert np.array_equal(a.angles_deg, b.angles_deg)
    assert np.array_equal(a.sd_deg, b.sd_deg)


def test_a_long_gap_predicts_without_nan_and_recovers():
    sim = simulate("planar", default_config(), seed=2, errors=SensorErrors(), joint="elbow",
                   repetitions=3)
    rec = without_mag(sim.recording())
    gyro = rec.upper_arm.gyro.copy()
    gyro[600:900] = np.nan  # 2.3 s of upper-arm data lost
    rec = dataclasses.replace(rec, upper_arm=dataclasses.replace(rec.upper_arm, gyro=gyro))
    res = track_recording(rec, sim.nominal_config)
    assert np.isfinite(res.angles_deg).all() and np.isfinite(res.sd_deg).all()
    e = np.abs(res.angles_deg - np.rad2deg(sim.q))
    # a transient where the data come back (measured 0.78 deg; 2.8 deg before the hold's
    # rate noise, ukf.hold_noise), then re-converged: < 1 deg over the last 0.5 s (measured
    # 0.46 deg). Bounds about twice the measured values.
    assert e[900:1000].max() < 1.5
    assert e[-64:].max() < 1.0


def test_uncertainty_is_consistent_with_the_error():
    """Noise-only elbow: the filter's one-sigma is the right size: measured RMS one-sigma
    0.127 deg against an RMSE of 0.183 deg (ratio 0.69; a consistent filter gives ~1).
    Asserted 0.5x to 1.5x: a one-sigma off by a factor of two either way fails."""
    sim = simulate("planar", default_config(), seed=5, errors=SensorErrors(), joint="elbow")
    res = track_recording(without_mag(sim.recording()), sim.nominal_config)
    k = int(3 * sim.fs)
    rms = rmse_after_still(sim, res)[3]
    sd = np.sqrt((res.sd_deg[k:, 3] ** 2).mean())
    assert 0.5 * rms <= sd <= 1.5 * rms


# --- calibration ------------------------------------------------------------------------


def test_calibration_recovers_gyro_bias_and_tilt():
    errors = SensorErrors(gyro_bias_dps=0.5, mounting_error_deg=4.0)
    sim = simulate("still", default_config(), seed=8, errors=errors, duration_s=5.0)
    cal = calibrate(sim.recording(), sim.nominal_config)
    n = cal.n_samples
    # bias: the still-period mean, good to ~4 sigma / sqrt(N) (noise sd 0.0316 rad/s)
    tol = 4 * np.sqrt(0.001 / n)
    true_bias = sim.perturbations["gyro_bias_dps"]
    np.testing.assert_allclose(cal.upper_arm.gyro_bias, np.deg2rad(true_bias["upper_arm"]),
                               atol=tol)
    np.testing.assert_allclose(cal.forearm.gyro_bias, np.deg2rad(true_bias["forearm"]),
                               atol=tol)
    # tilt: the refined mounting predicts the measured gravity direction exactly, and the
    # true mounting's gravity direction to the accelerometer noise (0.1/sqrt(N)/9.81 rad)
    for name in ("upper_arm", "forearm"):
        R_true = getattr(sim.config.sensors, name).R
        R_cal = cal.sensor(name).mounting
        up_true = R_true.T @ np.array([0.0, 1.0, 0.0])  # zero pose: segment y is up
        up_cal = R_cal.T @ np.array([0.0, 1.0, 0.0])
        angle = np.degrees(np.arccos(np.clip(up_true @ up_cal, -1, 1)))
        # measured 0.030 / 0.033 deg; the noise one-sigma is 0.1/sqrt(384)/9.81 = 0.03 deg
        # per axis: 0.1 deg is 3.3 sigma
        assert angle < 0.1
        # there was a tilt to correct (measured 0.94 / 4.85 deg for this seed's errors)
        assert cal.sensor(name).tilt_correction_deg > 0.5


def test_moving_still_period_is_refused_naming_the_sensor():
    sim = simulate("planar", default_config(), seed=1, errors=SensorErrors(), joint="elbow",
                   still_s=0.2)
    with pytest.raises(CalibrationError, match=r"forearm sensor moved .* deg/s"):
        calibrate(sim.recording(), default_config())  # the default 3 s still period


def test_recording_shorter_than_the_still_period():
    sim = simulate("still", default_config(), seed=1, errors=SensorErrors(), duration_s=2.0,
                   still_s=1.0)
    with pytest.raises(CalibrationError, match="shorter than the 3 s still period"):
        calibrate(sim.recording(), default_config())


def test_accelerometer_in_g_is_refused():
    sim = simulate("still", default_config(), seed=1, errors=SensorErrors(), duration_s=4.0)
    rec = sim.recording()
    ua = dataclasses.replace(rec.upper_arm, acc=rec.upper_arm.acc / 9.80665)
    rec = dataclasses.replace(rec, upper_arm=ua)
    # the units check comes first: the file is in g, not "a still period that moved"
    with pytest.raises(InputError, match=r"median \|acc\| of 1\.00, expected about 9\.81 "
                       r"m/s\^2: the file seems to be in g; convert it to m/s\^2"):
        calibrate(rec, default_config())


def test_rotation_between_is_minimal_and_exact():
    rng = np.random.default_rng(0)
    for _ in range(20):
        u, v = rng.normal(size=(2, 3))
        R = rotation_between(u, v)
        np.testing.assert_allclose(R @ (u / np.linalg.norm(u)), v / np.linalg.norm(v),
                                   atol=1e-12)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        axis = np.cross(u, v)
        np.testing.assert_allclose(R @ axis, axis, atol=1e-12)  # rotates about u x v only


# --- building blocks ----------------------------------------------------------------------


def test_rest_detector_matches_a_sliding_window_reference():
    from numpy.lib.stride_tricks import sliding_window_view

    rng = np.random.default_rng(0)
    imu = rng.normal(size=(5000, 12)) * 0.03 + np.r_[0, 0, 0, 9.8, 0, 0, 0, 0, 0, 9.8, 0, 0]
    imu[1000:1500] += np.sin(np.arange(500) / 30)[:, None]
    imu[3000:3010] = np.nan
    got = detect_rest(imu, 51, 0.001, 0.01)
    W = sliding_window_view(imu, 51, axis=0)
    mean, sd = W.mean(axis=2), W.std(axis=2)
    g, a = np.r_[0:3, 6:9], np.r_[3:6, 9:12]
    ref = (np.abs(mean[:, g]) < 4 * np.sqrt(0.001 / 51) + 0.005).all(1) \
        & (sd[:, g] < 1.5 * np.sqrt(0.001)).all(1) & (sd[:, a] < 0.22).all(1)
    assert np.array_equal(got, ref)
    assert not got[1000:1450].any() and not got[2960:3010].any()
    assert got[2000:2900].all()


@pytest.mark.parametrize("side", ["right", "left"])
def test_heading_direction_turns_the_arm_about_the_vertical(side):
    from armtrack.model import ArmModel

    cfg = default_config(side)
    m = ArmModel(cfg)
    q = np.deg2rad([40.0, 30.0, 20.0, 60.0, 10.0])
    n = heading_direction(cfg, q)
    eps = 1e-6
    R0, F0 = m.segment_rotations(q)
    R1, F1 = m.segment_rotations(q + eps * n)
    for A, B in ((R0, R1), (F0, F1)):
        W = (B @ A.T - np.eye(3)) / eps  # skew(omega) in T for the small step
        omega = np.array([W[2, 1], W[0, 2], W[1, 0]])
        omega /= np.linalg.norm(omega)
        np.testing.assert_allclose(omega, [0, 1, 0], atol=1e-5)  # finite-difference size


def test_config_extra_keys_change_the_filter():
    cfg = config_from_dict({"filter": {"gyro_bias_states": False, "rest_detection": False}})
    sim = simulate("planar", cfg, seed=0, errors=SensorErrors(), joint="elbow")
    res = track_recording(without_mag(sim.recording()), cfg)
    assert res.stats["residual_gyro_bias_deg_s"] is None
    assert res.stats["rest_samples"] == 0


def test_range_of_motion_limits_hold_the_estimate_inside():
    """A configured elbow limit of 100 deg against a movement to 120 deg: with the limits on
    the estimate is held at the limit (projection: exactly, up to the wrap-around guard),
    off it follows the data to 120 deg (within 1 deg; measured peak 120.57 deg)."""
    from armtrack.config import config_from_dict

    sim = simulate("planar", default_config(), seed=0, errors=SensorErrors(), joint="elbow",
                   amplitude_deg=120.0, repetitions=2)
    d = sim.nominal_config.to_dict()
    d["filter"]["rom_max_deg"] = [180.0, 180.0, 100.0, 100.0, 180.0]
    on = track_recording(sim.recording(), config_from_dict(d))
    d["filter"]["rom_limits"] = False
    off = track_recording(sim.recording(), config_from_dict(d))
    assert abs(off.angles_deg[:, 3].max() - 120.0) < 1.0
    assert on.angles_deg[:, 3].max() <= 100.0 + 1e-9


def test_range_of_motion_limits_must_be_ordered():
    from armtrack.config import config_from_dict
    from armtrack.errors import ConfigError

    with pytest.raises(ConfigError, match="rom_min_deg"):
        config_from_dict({"filter": {"rom_min_deg": [0, 0, 0, 170, 0]}}, "x.toml")


def test_pose_from_gravity_recovers_what_gravity_can_tell():
    """A still pose with shoulder rotation at the default (0): the pose comes back within
    1 deg. The accelerometer noise alone is ~0.1 deg (0.1 m/s^2 over 32 samples); the rest is
    the weak prior: the invisible heading is a mix of rotation and flexion at this pose, and
    the prior holds the mix, not rotation alone (measured 0.6 deg on rotation). The note
    names the heading as what was left to the default."""
    from armtrack.calibration import estimate_pose_from_gravity

    pose = [30.0, 20.0, 0.0, 60.0, 20.0]
    sim = simulate("still", default_config(), seed=0, errors=SensorErrors(), duration_s=4.0,
                   initial_pose_deg=pose)
    est, note = estimate_pose_from_gravity(sim.recording(), default_config())
    np.testing.assert_allclose(est, pose, atol=1.0)
    assert "heading" in note and "rotation" in note


def test_a_moving_shoulder_centre_does_not_break_the_accelerometer_model():
    """Issue 8: the glenohumeral centre rises by up to 6 cm with elevation (scapulohumeral
    rhythm, simulated); the fixed-centre model absorbs it through the robust accelerometer
    update: RMSE <= 1.5 deg per angle at 150 deg flexion (measured 0.85 deg, against 0.45 deg
    with a fixed centre; 1.08 deg without the gate)."""
    sim = simulate("planar", default_config(), seed=0,
                   errors=SensorErrors(shoulder_shift_m=0.06), joint="flexion",
                   speed_dps=180.0, amplitude_deg=150.0)
    res = track_recording(sim.recording(), sim.nominal_config)
    assert rmse_after_still(sim, res).max() <= 1.5


def test_pose_from_gravity_holds_what_a_hanging_arm_hides():
    """Arm hanging, elbow straight (the zero pose): shoulder rotation and pronation are both
    turns about the vertical, which gravity cannot see. With realistic sensors (+-3 deg
    mountings, accelerometer bias) the solver used to turn pronation by -27 deg to explain
    a degree of mounting error; now those two stay at the default (0): measured 0.001 and
    0.008 deg, asserted within 0.05 deg (the prior holds them; a solver that moves them by
    a tenth of a degree explains mounting error with them again), and the note says gravity
    fixed 3 angles. Flexion, abduction and elbow: within 3 deg (the +-3 deg mounting
    errors, tilted into the pose; measured 1.07 deg at most, elbow)."""
    from armtrack.calibration import estimate_pose_from_gravity

    sim = simulate("still", default_config(), seed=2, errors=SensorErrors.realistic())
    est, note = estimate_pose_from_gravity(sim.recording(), default_config())
    assert abs(est[2]) < 0.05 and abs(est[4]) < 0.05, est
    assert np.abs(est[[0, 1, 3]]).max() < 3.0, est
    assert note.startswith("gravity fixes 3 of the 5 angles at this pose; rotation and "
                           "pronation (turns about the vertical here) are left at the default")
