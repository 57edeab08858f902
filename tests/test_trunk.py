"""The moving thorax: kernel with base motion, the trunk-sensor filter, and end to end.

Independent checks: the kernel's readings with a rotating, accelerating thorax against
finite differences of sensor poses built from first principles (the contract's rotations
composed with the thorax's own rotation); the trunk filter block by block against one run;
a simulated subject who leans back 20 deg as the arm rises, tracked with and without the
sternum sensor.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from _rotations import Rx, Rz
from test_model import odd_config, sensor_poses, trajectory, vee

from armtrack.calibration import Calibration, calibrate
from armtrack.config import GRAVITY, config_from_dict
from armtrack.errors import CalibrationError, ConfigError
from armtrack.io.opal import read_recording, write_opal
from armtrack.model import ArmModel
from armtrack.simulate import simulate
from armtrack.simulate.sensors import STERNUM_MOUNTING
from armtrack.simulate.trunk import kernel_readings, trunk_lean_motion, with_trunk_lean
from armtrack.tracker import track_recording
from armtrack.trunk import TrunkMotion, mounting_from_gravity


def thorax_pose(t):
    """R_W_T (3, 3) and the origin's position p_W (3,) m of a swaying thorax at t s."""
    a, b = 0.3 * np.sin(1.7 * t), 0.2 * np.sin(2.3 * t + 0.5)
    return Rz(a) @ Rx(b), np.array([0.05 * np.sin(1.1 * t), 0.02 * np.cos(0.9 * t), 0.0])


def base_by_finite_differences(t, h=1e-4):
    """(18,) base row at t from finite differences of :func:`thorax_pose` (in T)."""
    R0, p0 = thorax_pose(t)
    Rp, pp = thorax_pose(t + h)
    Rm, pm = thorax_pose(t - h)
    w = vee(R0.T @ (Rp - Rm) / (2 * h))
    wp = vee(Rp.T @ (thorax_pose(t + 2 * h)[0] - R0) / (2 * h))
    wm = vee(Rm.T @ (R0 - thorax_pose(t - 2 * h)[0]) / (2 * h))
    base = np.zeros(18)
    base[0:3] = w
    base[3:6] = (wp - wm) / (2 * h)  # body-frame derivative = derivative in T of omega_T
    base[6:9] = R0.T @ ((pp - 2 * p0 + pm) / h ** 2)
    base[9:12] = R0.T @ np.array([0.0, -GRAVITY, 0.0])
    return base


@pytest.mark.parametrize("side", ["right", "left"])
@pytest.mark.parametrize("t", [0.0, 0.8, 2.9])
def test_kernel_with_moving_thorax_matches_finite_differences(side, t):
    cfg = odd_config(side)
    g = np.array([0.0, -GRAVITY, 0.0])
    h_w, h_a = 1e-5, 1e-3
    ref = []
    for k in range(2):
        def pose(s, k=k):
            R_WT, p_WT = thorax_pose(s)
            R_TS, p_TS = sensor_poses(trajectory(s)[0], cfg)[k]
            return R_WT @ R_TS, p_WT + R_WT @ p_TS
        R0, p0 = pose(t)
        omega = vee(R0.T @ (pose(t + h_w)[0] - pose(t - h_w)[0]) / (2 * h_w))
        acc = (pose(t + h_a)[1] - 2 * p0 + pose(t - h_a)[1]) / h_a ** 2
        ref += [omega, R0.T @ (acc - g)]
    ref = np.concatenate(ref)
    q, dq, ddq = trajectory(t)
    base = base_by_finite_differences(t)
    got = kernel_readings(ArmModel(cfg), q[None], dq[None], ddq[None], base[None])[0]
    # the finite differences of the base (h = 1e-4, nested for alpha) are good to ~1e-6
    # rad/s^2 and ~1e-7 m/s^2; the readings' to ~1e-6 m/s^2 (h_a^2 truncation, see
    # test_model). Measured over the 6 cases: gyro 4.4e-9 rad/s, accelerometer 2.7e-6
    # m/s^2; asserted per row to 1e-7 rad/s (23x) and 1e-5 m/s^2 (3.7x; truncation is a
    # fixed property of the trajectory, not noise)
    atol = np.r_[[1e-7] * 3, [1e-5] * 3, [1e-7] * 3, [1e-5] * 3]
    assert (np.abs(got - ref) <= atol).all(), np.abs(got - ref)


def test_still_base_gives_the_plain_kernel():
    cfg = odd_config("right")
    q, dq, ddq = (x[None] for x in trajectory(1.3))
    m = ArmModel(cfg)
    np.testing.assert_array_equal(kernel_readings(m, q, dq, ddq), m.measure(q, dq, ddq))


def lean_sternum(n=1500, fs=128.0, lean_deg=20.0, seed=4):
    """Sternum readings of a thorax leaning back and forth, and the base rows that made them."""
    t = np.arange(n) / fs
    q1 = 1.2 * (1 - np.cos(2 * np.pi * t / 6.0))
    dq1 = 1.2 * 2 * np.pi / 6.0 * np.sin(2 * np.pi * t / 6.0)
    ddq1 = 1.2 * (2 * np.pi / 6.0) ** 2 * np.cos(2 * np.pi * t / 6.0)
    base, lean = trunk_lean_motion(q1, dq1, ddq1, lean_deg)
    R_TS = np.array(STERNUM_MOUNTING)
    rng = np.random.default_rng(seed)
    gyro = base[:, 0:3] @ R_TS + rng.normal(0, 0.005, (n, 3))
    acc = (base[:, 6:9] - base[:, 9:12]) @ R_TS + rng.normal(0, 0.02, (n, 3))
    return gyro, acc, base, lean, R_TS


def test_trunk_motion_follows_a_lean():
    gyro, acc, base, lean, R_TS = lean_sternum()
    tm = TrunkMotion(R_TS, np.zeros(3), 1 / 128.0, gyro_noise_var=0.005 ** 2)
    out = tm.process(gyro, acc)
    g_err = np.rad2deg(np.arccos(np.clip(np.sum(out[:, 9:12] * base[:, 9:12], 1)
                                         / GRAVITY ** 2, -1, 1)))
    # gravity direction in T within 0.5 deg over a 20 deg lean: the rate is integrated
    # exactly up to the 8 Hz low-pass lag (~20 ms x 0.4 rad/s ~ 0.5 deg at the fastest);
    # measured 0.32 deg
    assert g_err.max() < 0.5
    # the largest lean, measured 0.10 deg off; 0.25 deg is half the lag bound above
    assert tm.max_tilt_deg == pytest.approx(np.rad2deg(lean.max()), abs=0.25)
    # the thorax rate itself, to the noise and the low-pass lag: measured 0.0105 rad/s
    # (peak rate 0.21 rad/s; the gyro noise is 0.005 rad/s, ~0.018 at its largest of 1500)
    assert np.abs(out[:, 2] - base[:, 2]).max() < 0.03


def test_trunk_motion_blocks_equal_one_run():
    gyro, acc, _, _, R_TS = lean_sternum()
    gyro[700:720] = np.nan  # a gap is held still
    one = TrunkMotion(R_TS, np.zeros(3), 1 / 128.0).process(gyro, acc)
    tm = TrunkMotion(R_TS, np.zeros(3), 1 / 128.0)
    parts = [tm.process(gyro[a:b], acc[a:b]) for a, b in ((0, 1), (1, 333), (333, 1500))]
    np.testing.assert_array_equal(np.vstack(parts), one)


def test_mounting_from_gravity():
    R_TS = np.array(STERNUM_MOUNTING)
    acc = R_TS.T @ np.array([0.0, GRAVITY, 0.0])
    np.testing.assert_allclose(mounting_from_gravity(acc), R_TS, atol=1e-12)
    with pytest.raises(CalibrationError, match="within 15 deg of the vertical"):
        mounting_from_gravity(np.array([0.0, 0.0, GRAVITY]))


@pytest.fixture(scope="module")
def flexion_sim():
    return simulate("planar", joint="shoulder_flexion", amplitude_deg=150, speed_dps=90,
                    repetitions=3, seed=3)


def rmse(result, sim):
    k = int(3.0 * sim.fs)  # after the still period
    return np.sqrt(np.mean((result.angles_deg[k:] - np.rad2deg(sim.q[k:])) ** 2, axis=0))


def config_with(sim, trunk):
    cfg = sim.nominal_config
    return cfg.replace(filter=replace(cfg.filter, use_magnetometer=False, trunk_sensor=trunk))


def test_a_leaning_trunk_is_tracked_with_the_sternum_sensor(flexion_sim):
    sim = flexion_sim
    lean = with_trunk_lean(sim, 20.0)
    on = rmse(track_recording(lean, config_with(sim, True)), sim)
    off = rmse(track_recording(lean, config_with(sim, False)), sim)
    still_on = rmse(track_recording(with_trunk_lean(sim, 0.0), config_with(sim, True)), sim)
    still_off = rmse(track_recording(with_trunk_lean(sim, 0.0), config_with(sim, False)), sim)
    # measured (seed 3, paper noise): flexion 11.3 deg without the sternum sensor, 0.23 with
    # it; the other angles 0.2-0.5. Bounds: the paper's 0.5 deg for the noise-only case;
    # without the trunk sensor the lean goes into the flexion almost whole (> 8 deg)
    assert on.max() < 0.5
    assert off[0] > 8.0
    # a still trunk: the sternum's noise costs at most 0.1 deg on any angle (measured 0.06)
    assert (still_on - still_off).max() < 0.1


def test_thorax_config_and_calibration_round_trip(tmp_path, flexion_sim):
    with pytest.raises(ConfigError, match="sensors.thorax.mounting"):
        config_from_dict({"sensors": {"thorax": {"mounting": "upright"}}})
    cfg = config_from_dict({"sensors": {"thorax": {"mounting": np.eye(3).tolist()}}})
    assert cfg.sensors.thorax.R is not None and cfg.trunk_label == "Sternum"
    assert config_from_dict({"filter": {"trunk_sensor": False}}).trunk_label is None
    # a written file: the sternum sensor is read when asked for, and calibrated
    path = tmp_path / "rec.h5"
    write_opal(path, flexion_sim.raw_sensors())
    c = flexion_sim.nominal_config
    rec = read_recording(path, c.sensors.upper_arm.label, c.sensors.forearm.label,
                         thorax_label="Sternum")
    assert rec.thorax is not None and rec.trunk_matrix().shape == (len(rec), 6)
    assert read_recording(path, c.sensors.upper_arm.label, c.sensors.forearm.label).thorax is None
    from armtrack.calibration import calibrate

    cal = calibrate(rec, c)
    # the simulated sternum (x down, z anterior) is found from gravity alone to 1 deg
    # (the still period's accelerometer noise: 0.1 m/s^2 / sqrt(384) / 9.81 ~ 0.03 deg)
    dR = cal.thorax.mounting @ np.array(STERNUM_MOUNTING).T
    assert np.rad2deg(np.arccos((np.trace(dR) - 1) / 2)) < 1.0
    back = Calibration.from_dict(cal.to_dict())
    np.testing.assert_array_equal(back.thorax.mounting, cal.thorax.mounting)
    np.testing.assert_array_equal(back.thorax.gyro_bias, cal.thorax.gyro_bias)


def _leaning_session(repetitions: int):
    """A session calibration (still, trunk upright) and a trial that starts with the arm at
    60 deg flexion and the trunk leaning (20 deg at full elevation): (cal, trial simulation,
    its recording with the lean, config, start pose (5,) deg)."""
    still = simulate("still", seed=3, duration_s=5.0)
    cal = calibrate(with_trunk_lean(still, 0.0), config_with(still, True))
    trial = simulate("planar", joint="shoulder_flexion", amplitude_deg=60, speed_dps=60,
                     repetitions=repetitions, seed=4, initial_pose_deg=(60.0, 0, 0, 0, 0))
    return (cal, trial, with_trunk_lean(trial, 20.0), config_with(trial, True),
            np.array([60.0, 0, 0, 0, 0]))


def test_a_trial_that_starts_leaning_keeps_its_lean_with_a_session_calibration():
    """A session: the calibration's still period with the trunk upright, then a trial that
    starts with the arm raised 60 deg and the trunk already leaning back 5 deg (20 deg lean at
    full elevation). [sensors.thorax] upright = "calibration" (default) starts the thorax
    from the lean the sternum shows; "recording" takes the trial's start as upright and puts
    the 5 deg into the shoulder flexion. Measured (paper noise): flexion RMSE 0.21 deg vs
    4.87 deg, worst angle 0.41 deg; bounds 0.5 deg (the paper's noise-only figure) and 3 deg."""
    cal, trial, rec, cfg, pose = _leaning_session(repetitions=2)
    kept = rmse(track_recording(rec, cfg, cal, initial_pose_deg=pose), trial)
    relevel = cfg.replace(sensors=replace(cfg.sensors, thorax=replace(cfg.sensors.thorax,
                                                                      upright="recording")))
    lost = rmse(track_recording(rec, relevel, cal, initial_pose_deg=pose), trial)
    assert kept.max() < 0.5
    assert lost[0] > 3.0
    with pytest.raises(ConfigError, match=r"'sensors\.thorax\.upright' must be one of"):
        config_from_dict({"sensors": {"thorax": {"upright": "yes"}}})


def test_a_leaning_trunk_tracked_in_small_blocks_gives_the_one_block_result():
    """The thorax is levelled on its first TRUNK_LEVEL_S (0.5 s, 64 samples) of readings;
    blocks of 20 samples must not level it on the first block's 20 instead (before: up to
    0.16 deg apart on this trial). A session calibration (trunk upright), a trial starting
    with the arm at 60 deg and the trunk leaning: the angles equal the one-block run to
    1e-9 deg (the same arithmetic)."""
    cal, trial, rec, cfg, pose = _leaning_session(repetitions=1)
    one = track_recording(rec, cfg, cal, initial_pose_deg=pose)
    small = track_recording(rec, cfg, cal, initial_pose_deg=pose, chunk_size=20)
    assert small.stats["trunk_sensor_used"]
    np.testing.assert_allclose(small.angles_deg, one.angles_deg, rtol=0, atol=1e-9)
