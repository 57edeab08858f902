"""The simulator: analytic trajectories, sensor error models, files and the CLI.

Every random draw is seeded (the simulator's ``seed``; numpy generators in the tests are
created with explicit seeds). Each numerical tolerance says where it comes from.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from armtrack.cli import main
from armtrack.config import ANGLE_COLUMNS, GRAVITY, default_config
from armtrack.errors import UsageError
from armtrack.model import ArmModel
from armtrack.simulate import SensorErrors, SoftTissue, simulate, write_simulation
from armtrack.simulate.motions import (
    RANGES_DEG,
    PoseSequence,
    make_motion,
    min_jerk,
)

DEG = math.pi / 180.0
EPS = np.finfo(float).eps
ENV = {"NO_COLOR": "1", "COLUMNS": "120"}
IDEAL = SensorErrors.none()


def run(*args):
    return CliRunner(env=ENV).invoke(main, [str(a) for a in args], catch_exceptions=False)


# --------------------------------------------------------------------------- trajectories

MOTION_CASES = [
    ("planar", {}),
    ("planar", {"joint": "shoulder_flexion", "speed_dps": 420.0, "repetitions": 1}),
    ("touch-nose", {"repetitions": 2}),
    ("doorknob", {"repetitions": 2}),
    ("daily", {"duration_s": 45.0}),
    ("daily", {"duration_s": 63.0, "routine_s": 20.0}),
    ("still", {"duration_s": 5.0}),
]


def _jerk_bound(traj, t_grid: np.ndarray) -> float:
    """rad/s^3, an upper bound M3 of |d3q/dt3|.

    PoseSequence: exact, max 60 |D| / T^3 over its minimum-jerk segments. DailyMotion: twice
    the largest finite-difference slope of the analytic ddq on a 0.1 ms grid (the jerk of its
    smooth pieces varies on the >= 10 ms scale of its 1.5 Hz band and 0.5 s ramps, so the grid
    sees its peak within a few per cent; the factor 2 covers that).
    """
    if isinstance(traj, PoseSequence):
        return max(traj.max_jerk_bound, 1e-9)
    _, _, ddq = traj.evaluate(t_grid)
    return 2.0 * float(np.abs(np.diff(ddq, axis=0)).max() / np.diff(t_grid).min())


@pytest.mark.parametrize("motion,params", MOTION_CASES,
                         ids=[f"{m}-{i}" for i, (m, _) in enumerate(MOTION_CASES)])
def test_analytic_derivatives_match_finite_differences(motion, params):
    traj = make_motion(motion, still_s=3.0, rng=np.random.default_rng(7), **params)
    rng = np.random.default_rng(11)
    t = np.concatenate([rng.uniform(0.0, traj.duration_s, 3000),
                        getattr(traj, "knots_s", np.array([]))])
    t = np.clip(t, 1e-3, traj.duration_s - 1e-3)
    h = 1e-5  # s
    q, dq, ddq = traj.evaluate(t)
    qp, dqp, _ = traj.evaluate(t + h)
    qm, dqm, _ = traj.evaluate(t - h)
    m3 = _jerk_bound(traj, np.arange(0.0, traj.duration_s, 1e-4))
    # Central differences of a C^2 function with |q'''| <= M3 (minimum-jerk joins and the
    # soft limit are C^2): |FD(q) - q'| <= h^2 M3 / 6; of a C^1 function whose derivative has
    # slope <= M3: |FD(q') - q''| <= h M3 / 2. Plus rounding: 2 eps max|f| / (2h) each.
    tol_dq = h * h * m3 / 6.0 + 2.0 * EPS * (np.abs(q).max() + 1.0) / h
    tol_ddq = h * m3 / 2.0 + 2.0 * EPS * (np.abs(dq).max() + 1.0) / h
    err_dq = np.abs((qp - qm) / (2 * h) - dq).max()
    err_ddq = np.abs((dqp - dqm) / (2 * h) - ddq).max()
    assert err_dq <= tol_dq, (err_dq, tol_dq)
    assert err_ddq <= tol_ddq, (err_ddq, tol_ddq)
    # the tolerances are far below the signals they check (the test has teeth)
    if motion != "still":
        assert tol_ddq < 1e-3 * np.abs(ddq).max()


def test_min_jerk_profile_and_violent_onsets():
    s, ds, dds = min_jerk(np.array([0.0, 0.5, 1.0]))
    assert s.tolist() == [0.0, 0.5, 1.0] and ds[[0, 2]].tolist() == [0, 0]
    assert dds[[0, 2]].tolist() == [0, 0] and ds[1] == 1.875  # peak speed 1.875 x average
    # PHYSICS-NOTES 4: onsets reach hundreds of rad/s^3. A 90 deg flexion at 180 deg/s:
    # jerk 60 |D| / T^3 = 60 (pi/2) / 0.5^3 = 754 rad/s^3 (exact formula).
    traj = make_motion("planar", joint="flexion", speed_dps=180.0, repetitions=1)
    assert traj.max_jerk_bound == pytest.approx(60 * (math.pi / 2) / 0.5**3, rel=1e-12)


def test_every_motion_starts_still_in_the_initial_pose_and_stays_in_range():
    pose = (20.0, 10.0, 5.0, 30.0, 10.0)
    for motion, params in MOTION_CASES:
        traj = make_motion(motion, still_s=2.5, initial_pose_deg=pose,
                           rng=np.random.default_rng(3), **params)
        t = np.linspace(0.0, 2.5, 200)
        q, dq, ddq = traj.evaluate(t)
        assert np.array_equal(q, np.tile(np.array(pose) * DEG, (200, 1)))  # exactly the pose
        assert not dq.any() and not ddq.any()
        assert traj.phases[0].kind == "still" and traj.phases[0].end_s == 2.5
        q_all, _, _ = traj.evaluate(np.linspace(0, traj.duration_s, 20000))
        assert np.all(q_all / DEG >= RANGES_DEG[:, 0] - 1e-9)
        assert np.all(q_all / DEG <= RANGES_DEG[:, 1] + 1e-9)


@pytest.mark.parametrize("speed", [180.0, 420.0])
def test_planar_average_speed_equals_the_requested_speed(speed):
    sim = simulate("planar", default_config(), errors=IDEAL, speed_dps=speed, repetitions=2)
    names = [c[:-4] for c in ANGLE_COLUMNS]
    for j, name in enumerate(names):
        moves = [p for p in sim.phases if p.kind == "move" and p.label.startswith(name)]
        assert len(moves) >= 4  # 2 repetitions, at least 2 strokes each
        sel = np.zeros(len(sim), dtype=bool)
        for p in moves:
            sel |= (sim.time_s >= p.start_s) & (sim.time_s < p.end_s)
        mean_speed = np.abs(sim.dq[sel, j]).mean() / DEG
        # the brief's 2 %: sampled mean of |dq| over the movement strokes (the profile's ends
        # are flat, so the 128 Hz sampling error is far smaller)
        assert mean_speed == pytest.approx(speed, rel=0.02), name
        others = np.delete(np.arange(5), j)
        assert not sim.dq[sel][:, others].any()  # planar: only one angle moves


def test_planar_holds_a_sensible_pose_for_each_joint():
    for joint, elbow in (("shoulder_rotation", 90.0), ("forearm_pronation", 90.0),
                         ("shoulder_flexion", 0.0)):
        sim = simulate("planar", default_config(), errors=IDEAL, joint=joint, repetitions=1)
        moving = [p for p in sim.phases if p.kind == "move"]
        k = np.searchsorted(sim.time_s, moving[0].end_s) - 1
        assert sim.angles_deg[k, 3] == pytest.approx(elbow, abs=1e-9)


def test_daily_motion_has_rests_and_mostly_avoids_gimbal_lock():
    sim = simulate("daily", default_config(), errors=IDEAL, duration_s=180.0, seed=5)
    rests = [p for p in sim.phases if p.kind == "rest"]
    bouts = [p for p in sim.phases if p.kind == "bout"]
    assert len(rests) >= 5 and len(bouts) >= 5
    for p in rests:
        sel = (sim.time_s >= p.start_s) & (sim.time_s <= p.end_s)
        assert not sim.dq[sel].any()  # exactly still during rests
        assert 1.99 < p.end_s - p.start_s
    assert np.mean(sim.angles_deg[:, 1] > 80.0) < 0.01  # abduction mostly below 80 deg
    speed = np.abs(sim.dq).max(axis=0) / DEG
    assert np.all(speed > 20.0)  # every angle really moves


def test_daily_without_a_routine_is_unchanged():
    # routine_s 0 (the default) must keep the draw order, so existing seeds keep their motion
    t = np.linspace(0.0, 90.0, 9001)
    plain = make_motion("daily", rng=np.random.default_rng(7), duration_s=90.0)
    off = make_motion("daily", rng=np.random.default_rng(7), duration_s=90.0, routine_s=0.0)
    for a, b in zip(plain.evaluate(t), off.evaluate(t), strict=True):
        assert np.array_equal(a, b)
    assert plain.phases == off.phases
    # pinned values of seed 7 from before routine_s existed; 1e-12 rad (q <= 2.5 rad) only
    # allows last-bit differences of sin/exp between platforms, not another draw
    q, _, _ = plain.evaluate(np.array([5.0, 17.25, 42.5, 71.125]))
    expected = [[7.3227337244836141e-02, 1.0475589333502899e-03],
                [1.9009353008499397e-01, 1.0556055155275390e+00],
                [5.2724832779987407e-02, 1.2425760504218946e+00],
                [-9.7945284886746531e-02, 9.2106928797843868e-01]]
    assert np.abs(q[:, [0, 3]] - expected).max() < 1e-12


def _routine(duration_s=183.0, routine_s=60.0, seed=3):
    return make_motion("daily", still_s=3.0, rng=np.random.default_rng(seed),
                       duration_s=duration_s, routine_s=routine_s)


def test_daily_routine_repeats_exactly():
    traj = _routine()
    assert traj.routine_s == 60.0
    t = np.concatenate([np.arange(3.0, 123.0, 1e-3), [123.0]])  # s, 1 ms grid over 2 routines
    # 1e-9: q(t) and q(t + T) differ only by the rounding of the sines' arguments, 2 pi f t
    # <= 2 pi 1.5 183 ~ 1.7e3 rad, i.e. ~4e-13 rad each; times w^2 <= 90 s^-2 and ten sines
    # for ddq that is < 1e-9 rad/s^2 (measured: 3e-11)
    for a, b in zip(traj.evaluate(t), traj.evaluate(t + 60.0), strict=True):
        assert np.abs(a - b).max() < 1e-9
    q, _, _ = traj.evaluate(t)
    assert np.ptp(q, axis=0).min() > 10 * DEG  # and it is not trivially periodic (it moves)
    bouts = [p for p in traj.phases if p.kind == "bout"]
    per = len(bouts) // 3
    assert len(bouts) == 3 * per and per >= 2  # 180 s = three whole routines
    # the phases list the tiled bouts
    for p, p2 in zip(bouts[:per], bouts[per:2 * per], strict=True):
        assert p2.start_s == pytest.approx(p.start_s + 60.0, abs=1e-9)
        assert p2.end_s == pytest.approx(p.end_s + 60.0, abs=1e-9)
    assert traj.phases[-1].kind == "rest" and traj.phases[-1].end_s == 183.0
    assert traj.phases[-1].end_s - traj.phases[-1].start_s >= 2.0  # rest_range_s low
    kinds = [p.kind for p in traj.phases]
    # bouts and rests alternate, without gaps
    assert all(a != b for a, b in zip(kinds[1:-1], kinds[2:], strict=True))
    assert all(a.end_s == b.start_s
               for a, b in zip(traj.phases[:-1], traj.phases[1:], strict=True))
    # frequencies: whole numbers of cycles per routine
    assert np.abs(traj.freqs_hz * 60.0 - np.round(traj.freqs_hz * 60.0)).max() < 1e-9
    assert traj.freqs_hz.min() >= 1.0 / 60.0


def test_daily_routine_restarts_continuously():
    traj = _routine()
    pose0 = traj.initial_pose
    h = 1e-5  # s
    for tb in (63.0, 123.0):  # still_s + k T, where a routine restarts
        # the routine ends at rest in the initial pose: exactly the state of t = still_s
        q, dq, ddq = traj.evaluate(np.array([tb - 1e-6, tb]))
        assert np.array_equal(q, np.tile(pose0, (2, 1))) and not dq.any() and not ddq.any()
        # and across the restart (the last rest and the first bout's ramp) q, dq, ddq are
        # continuous: central differences over +-h agree with the analytic derivatives
        t = np.arange(tb - 3.0, tb + 3.0, 1e-3)
        q, dq, ddq = traj.evaluate(t)
        qp, dqp, _ = traj.evaluate(t + h)
        qm, dqm, _ = traj.evaluate(t - h)
        m3 = _jerk_bound(traj, np.arange(tb - 3.0, tb + 3.0, 1e-4))
        # as in test_analytic_derivatives_match_finite_differences: truncation h^2 M3 / 6
        # and h M3 / 2 of a C^2 function, plus rounding 2 eps max|f| / (2h)
        tol_dq = h * h * m3 / 6.0 + 2.0 * EPS * (np.abs(q).max() + 1.0) / h
        tol_ddq = h * m3 / 2.0 + 2.0 * EPS * (np.abs(dq).max() + 1.0) / h
        assert np.abs((qp - qm) / (2 * h) - dq).max() <= tol_dq
        assert np.abs((dqp - dqm) / (2 * h) - ddq).max() <= tol_ddq
        assert np.abs(ddq).max() > 1e3 * tol_ddq  # the window does hold motion
        # no jump: successive 1 ms samples differ by at most max|dq| 1 ms (+ rounding)
        assert np.all(np.abs(np.diff(q, axis=0)) <= np.abs(dq).max() * 1e-3 + 1e-12)
        assert np.all(np.abs(np.diff(dq, axis=0)) <= np.abs(ddq).max() * 1e-3 + 1e-12)


def test_daily_routine_cut_at_the_end():
    # 150 s after the still period: two and a half routines; the third is cut at 153 s
    traj = _routine(duration_s=153.0)
    full = _routine()
    t = np.arange(0.0, 153.0, 1e-2)
    for a, b in zip(traj.evaluate(t), full.evaluate(t), strict=True):
        assert np.array_equal(a, b)  # the same motion, only shorter
    assert traj.phases[-1].end_s == 153.0 and traj.duration_s == 153.0
    assert all(p.end_s <= 153.0 for p in traj.phases)


@pytest.mark.parametrize("value,message", [
    (-1.0, "routine_s must be a finite number >= 0"),
    ("60", "routine_s must be a finite number >= 0"),
    (7.0, r"routine_s \(7 s\) must be at least one bout \+ one rest \(.* = 8 s\)"),
    (181.0, r"routine_s \(181 s\) must be at most duration_s - still_s \(180 s\)"),
])
def test_bad_routine_is_a_usage_error(value, message):
    with pytest.raises(UsageError, match=message):
        simulate("daily", default_config(), errors=IDEAL, duration_s=183.0, routine_s=value)


# --------------------------------------------------------------------------- determinism


def _short_realistic(seed):
    return simulate("touch-nose", default_config(), seed=seed, repetitions=1,
                    errors=SensorErrors.realistic())


def test_same_seed_gives_bit_identical_arrays_and_different_seeds_differ():
    a, b, c = _short_realistic(4), _short_realistic(4), _short_realistic(5)
    for name in ("time_us", "q", "dq", "ddq", "imu", "imu_ideal", "mag"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert a.perturbations == b.perturbations
    pd.testing.assert_frame_equal(a.optical(), b.optical())
    assert not np.array_equal(a.imu, c.imu)
    assert a.perturbations["geometry"] != c.perturbations["geometry"]
    assert a.perturbations["gyro_bias_dps"] != c.perturbations["gyro_bias_dps"]
    assert not a.optical().equals(c.optical())
    d1 = simulate("daily", default_config(), errors=IDEAL, duration_s=20.0, seed=1)
    d2 = simulate("daily", default_config(), errors=IDEAL, duration_s=20.0, seed=2)
    assert not np.array_equal(d1.q, d2.q)  # the random motion itself depends on the seed


def test_time_stamps_follow_the_contract():
    sim = simulate("still", default_config(), errors=IDEAL, duration_s=4.0)
    k = np.arange(len(sim))
    assert sim.time_us.dtype == np.uint64
    assert np.array_equal(sim.time_us, 1_600_000_000_000_000 + np.round(k * 1e6 / 128.0)
                          .astype(np.uint64))
    assert len(sim) == 4 * 128 + 1 and sim.time_s[0] == 0.0


# --------------------------------------------------------------------------- readings


def test_ideal_readings_equal_the_model_of_the_truth_exactly():
    sim = simulate("doorknob", default_config(), errors=IDEAL, repetitions=1)
    expected = ArmModel(sim.config).measure(sim.q, sim.dq, sim.ddq)
    assert np.array_equal(sim.imu, expected)
    assert sim.config.sensors == sim.nominal_config.sensors
    assert sim.config.arm == sim.nominal_config.arm


def test_geometry_errors_change_the_true_arm_but_not_the_nominal_config():
    errors = IDEAL.replace(mounting_error_deg=3.0, length_error=0.05, position_error_m=0.01)
    sim = simulate("planar", default_config(), errors=errors, joint="elbow", repetitions=1,
                   seed=9)
    assert np.array_equal(sim.imu, ArmModel(sim.config).measure(sim.q, sim.dq, sim.ddq))
    nom, true = sim.nominal_config, sim.config
    assert nom.sensors == default_config().sensors and nom.arm == default_config().arm
    for name in ("upper_arm", "forearm"):
        rn, rt = getattr(nom.sensors, name).R, getattr(true.sensors, name).R
        # R_true = R_nom Rx(a) Ry(b) Rz(c), |a|, |b|, |c| <= 3 deg: total angle <= 3 sqrt(3)
        angle = math.degrees(math.acos((np.trace(rn.T @ rt) - 1) / 2))
        assert 0.1 < angle <= 3.0 * math.sqrt(3) + 1e-9
        drawn = sim.perturbations["geometry"]["sensors"][name]
        assert np.all(np.abs(drawn["mounting_error_xyz_deg"]) <= 3.0)
        assert np.all(np.abs(np.subtract(getattr(true.sensors, name).p,
                                          getattr(nom.sensors, name).p)) <= 0.01)
    for key in ("upper_arm_length", "forearm_length"):
        ratio = getattr(true.arm, key) / getattr(nom.arm, key)
        assert 0.95 <= ratio <= 1.05 and ratio != 1.0


def test_soft_tissue_path_without_wobble_equals_the_model():
    # Zero gains: the wobble path's own kinematics (segment rates, accelerations, gravity
    # from the kernel) must reproduce the model to rounding (1e-12 of readings up to ~20).
    still_tissue = SoftTissue(translation_gain=0.0, rotation_gain=0.0, rocking_length_m=0.0)
    errors = IDEAL.replace(mounting_error_deg=3.0, soft_tissue=still_tissue)
    sim = simulate("touch-nose", default_config(), errors=errors, repetitions=1, seed=2)
    ref = ArmModel(sim.config).measure(sim.q, sim.dq, sim.ddq)
    assert np.abs(sim.imu - ref).max() < 1e-12 * max(1.0, np.abs(ref).max())


def test_soft_tissue_readings_are_the_derivatives_of_the_sensor_pose():
    """Finite differences of the moving sensor's pose at 2 kHz against its readings."""
    from scipy.spatial.transform import Rotation

    from armtrack.simulate.sensors import so3_exp

    fs = 2000.0
    sim = simulate("planar", default_config(), fs=fs, errors=IDEAL.replace(
        soft_tissue=SoftTissue()), joint="flexion", speed_dps=420.0, repetitions=1,
        still_s=0.3)
    model = ArmModel(sim.config)
    ref = model.measure(sim.q, sim.dq, sim.ddq)
    h = 1.0 / fs
    g = np.array([0.0, -GRAVITY, 0.0])
    ks = np.arange(1, len(sim) - 1, 9)
    for j, name in enumerate(("upper_arm", "forearm")):
        s = getattr(sim.config.sensors, name)
        w = sim.wobble[name]

        def pose(k, s=s, w=w, upper=(name == "upper_arm")):
            r_h, r_f = model.segment_rotations(sim.q[k])
            r_seg = r_h if upper else r_f
            origin = np.zeros(3) if upper else model.frame_pose(sim.q[k], "elbow").translation
            return (r_seg @ s.R @ so3_exp(w["theta"][k:k + 1])[0],
                    origin + r_seg @ (s.p + w["d"][k]))

        err_g = err_a = 0.0
        for k in ks:
            (rm, pm), (r0, p0), (rp, pp) = pose(k - 1), pose(k), pose(k + 1)
            gyro = r0.T @ rm @ Rotation.from_matrix(rm.T @ rp).as_rotvec() / (2 * h)
            acc = r0.T @ ((pp - 2 * p0 + pm) / h**2 - g)
            err_g = max(err_g, np.abs(gyro - sim.imu[k, 6 * j: 6 * j + 3]).max())
            err_a = max(err_a, np.abs(acc - sim.imu[k, 6 * j + 3: 6 * j + 6]).max())
        wob_g = np.abs(sim.imu[:, 6 * j: 6 * j + 3] - ref[:, 6 * j: 6 * j + 3]).max()
        wob_a = np.abs(sim.imu[:, 6 * j + 3: 6 * j + 6] - ref[:, 6 * j + 3: 6 * j + 6]).max()
        assert wob_g > 0.5 and wob_a > 5.0  # the wobble is large in this violent swing
        # FD truncation: O(h^2) for the gyro; O(h) for the accelerometer (the wobble is C^2
        # only, its jerk jumps at the first-order-hold knots). Measured at 2 kHz: 0.05 % and
        # 0.4 % of the wobble's contribution; 2 % still catches a missing Coriolis term
        # 2 w x d' (14 % of it here) or a missing wobble rate J_r theta' (~95 %).
        assert err_g < 0.02 * wob_g, (name, err_g, wob_g)
        assert err_a < 0.02 * wob_a, (name, err_a, wob_a)


def test_still_period_gyro_std_equals_the_noise_sd():
    sim = simulate("planar", default_config(), joint="elbow", repetitions=1, seed=3)
    n = int(sim.still_s * sim.fs)  # samples strictly inside the still period
    still = sim.imu[:n]
    ideal = sim.imu_ideal[:n]
    assert np.array_equal(ideal, np.tile(ideal[0], (n, 1)))  # the truth is exactly still
    assert not ideal[:, [0, 1, 2, 6, 7, 8]].any()
    # The sample sd of n Gaussian samples has relative sd 1/sqrt(2(n-1)) (3.6 % for n = 384);
    # 4 of those bound each of the 6 axes; the mean is within 4 sd/sqrt(n).
    rel = 4.0 / math.sqrt(2 * (n - 1))
    for cols, var in (([0, 1, 2, 6, 7, 8], 0.001), ([3, 4, 5, 9, 10, 11], 0.01)):
        sd = math.sqrt(var)
        std = still[:, cols].std(axis=0, ddof=1)
        assert np.all(np.abs(std / sd - 1.0) < rel), std
        mean_err = (still[:, cols] - ideal[:, cols]).mean(axis=0)
        assert np.all(np.abs(mean_err) < 4.0 * sd / math.sqrt(n))


def test_realistic_still_period_is_still_up_to_constant_biases():
    sim = _short_realistic(6)
    n = int(sim.still_s * sim.fs)
    assert np.ptp(sim.imu_ideal[:n], axis=0).max() == 0.0  # no wobble without motion
    bias = np.array(sim.perturbations["gyro_bias_dps"]["upper_arm"])
    assert np.all(np.abs(bias) <= 0.5) and np.abs(bias).max() > 0.05
    # gyro mean over the still period = bias (+ a walk of 0.01 deg/s/sqrt(s) over 3 s,
    # < 0.04 deg/s at 2 sigma) within 4 noise sd / sqrt(n)
    mean = sim.imu[:n, 0:3].mean(axis=0) / DEG
    tol = 0.04 + 4.0 * math.sqrt(0.001) / math.sqrt(n) / DEG
    assert np.all(np.abs(mean - bias) < tol)


def test_left_arm_readings_mirror_the_right_arm():
    # Mirroring T (z -> -z) maps the right arm onto the left one; with the contract's left
    # mountings the readings change sign as gyro (-x, +y, -z), accelerometer (+x, -y, +z).
    kw = {"errors": IDEAL, "repetitions": 1}
    right = simulate("touch-nose", default_config("right"), **kw)
    left = simulate("touch-nose", default_config("left"), **kw)
    assert left.config.arm.side == "left"
    assert np.array_equal(left.imu, ArmModel(left.config).measure(left.q, left.dq, left.ddq))
    sign = np.array([-1, 1, -1, 1, -1, 1] * 2)
    assert np.abs(left.imu - right.imu * sign).max() < 1e-12 * np.abs(right.imu).max()
    assert left.raw_sensors()[0].label == "Left Upper Arm"


def test_magnetometer_reads_the_earth_field():
    sim = simulate("touch-nose", default_config(), repetitions=1, errors=IDEAL)
    assert np.allclose(np.linalg.norm(sim.mag[:, 0:3], axis=1), 50.0, rtol=1e-12)
    assert np.allclose(np.linalg.norm(sim.sternum["mag"], axis=1), 50.0, rtol=1e-12)
    assert np.allclose(sim.sternum["acc"], [-GRAVITY, 0.0, 0.0])  # x points down


def test_bad_parameters_are_usage_errors():
    cfg = default_config()
    with pytest.raises(UsageError, match="joint"):
        simulate("planar", cfg, joint="knee")
    with pytest.raises(UsageError, match="does not take"):
        simulate("daily", cfg, speed_dps=100.0)
    with pytest.raises(UsageError, match="outside its range"):
        simulate("planar", cfg, joint="elbow", amplitude_deg=170.0)
    with pytest.raises(UsageError, match="gyro_bias_dps"):
        SensorErrors(gyro_bias_dps=-1.0)
    with pytest.raises(UsageError, match="seed"):
        simulate("still", cfg, seed=-1)


# --------------------------------------------------------------------------- files


def test_write_simulation_files_and_optical_reference(tmp_path):
    from armtrack.io.configfile import load_config
    from armtrack.io.csvfiles import read_angles_csv, read_optical_csv
    from armtrack.io.opal import read_recording

    sim = simulate("planar", default_config(), joint="elbow", seed=8,
                   errors=SensorErrors.realistic())
    paths = write_simulation(sim, tmp_path / "sub" / "rec")
    assert sorted(p.name for p in (tmp_path / "sub").iterdir()) == sorted(
        ["rec.h5", "rec.truth.csv", "rec.optical.csv", "rec.toml", "rec.sim.json"])
    cfg = load_config(paths["config"])
    assert cfg.to_dict() == sim.nominal_config.to_dict()
    assert cfg.sensors == default_config().sensors  # the NOMINAL geometry
    assert cfg.calibration.duration_s == 3.0
    rec = read_recording(paths["recording"], cfg.sensors.upper_arm.label,
                         cfg.sensors.forearm.label)
    assert len(rec) == len(sim) and rec.gaps == ()
    assert np.allclose(rec.time_s, sim.time_s, atol=1e-9)
    assert np.array_equal(rec.imu_matrix(), sim.imu)
    truth = read_angles_csv(paths["truth"])
    assert np.allclose(truth["time_s"], sim.time_s, atol=1e-6)  # %.6f in the file
    assert np.allclose(truth[list(ANGLE_COLUMNS)], sim.angles_deg, atol=1e-6)
    meta = json.loads(paths["metadata"].read_text())
    assert meta["seed"] == 8 and meta["motion"] == "planar"
    assert meta["true_config"] == json.loads(json.dumps(sim.config.to_dict()))
    assert meta["perturbations"]["geometry"]["sensors"]["forearm"]["mounting_true"] \
        == sim.config.to_dict()["sensors"]["forearm"]["mounting"]

    # optical: 60 Hz on the same clock, empty cells for occlusions, short and long gaps
    text = paths["optical"].read_text()
    assert "nan" not in text.lower() and ",," in text
    opt = read_optical_csv(paths["optical"])
    dt = np.diff(opt["time_s"].to_numpy())
    assert np.allclose(dt, 1 / 60, atol=1.1e-6)  # %.6f rounding of each stamp
    assert opt["time_s"].iloc[-1] <= sim.duration_s < opt["time_s"].iloc[-1] + 1 / 60
    runs = []
    for c in ANGLE_COLUMNS:
        miss = np.concatenate([[0], opt[c].isna().to_numpy().astype(int), [0]])
        starts, ends = np.flatnonzero(np.diff(miss) == 1), np.flatnonzero(np.diff(miss) == -1)
        runs += [(opt["time_s"].iloc[s], e - s) for s, e in zip(starts, ends, strict=True)]
    lengths = [n for _, n in runs]
    assert any(n <= 6 for n in lengths) and any(n > 6 for n in lengths)
    assert min(t for t, _ in runs) > sim.still_s  # the still period stays complete
    q_opt, _, _ = sim.trajectory.evaluate(opt["time_s"].to_numpy())
    resid = (opt[list(ANGLE_COLUMNS)].to_numpy() - q_opt / DEG)
    resid = resid[np.isfinite(resid)]
    # sd 0.3 deg; sample sd of > 2000 values within 10 % (>= 4 sigma); %.6f adds ~3e-7
    assert resid.std() == pytest.approx(0.3, rel=0.1)


# --------------------------------------------------------------------------- CLI


def test_cli_writes_all_files(tmp_path):
    res = run("simulate", "planar", "--joint", "elbow", "--repetitions", "1", "-o",
              tmp_path / "el", "--seed", "2", "--realistic", "--side", "left", "--no-sternum")
    assert res.exit_code == 0, res.output
    lines = res.stdout.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("wrote ") and "left arm" in lines[0]
    for suffix in (".h5", ".truth.csv", ".optical.csv", ".toml", ".sim.json"):
        assert (tmp_path / f"el{suffix}").stat().st_size > 0
    meta = json.loads((tmp_path / "el.sim.json").read_text())
    assert meta["seed"] == 2 and meta["errors"]["mounting_error_deg"] == 3.0
    assert meta["nominal_config"]["arm"]["side"] == "left"
    assert meta["errors"]["soft_tissue"] is not None


@pytest.mark.parametrize("args", [
    ("planar", "--speed-dps", "-3"),
    ("planar", "--fs", "abc"),
    ("daily", "--joint", "elbow"),
    ("knee",),
    ("planar", "--initial-pose-deg", "1,2,3"),
    ("planar", "--no-noise", "--gyro-noise-var", "0.01"),
])
def test_cli_bad_option_exits_2_with_one_line(tmp_path, args):
    res = run("simulate", *args, "-o", tmp_path / "x")
    assert res.exit_code == 2, res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("armtrack: error: "), res.stderr
    assert "Traceback" not in res.output
    assert list(tmp_path.iterdir()) == []  # nothing written


@pytest.mark.parametrize("args, expected", [
    (("--fs", "5"), "--fs (fs) must be a sample rate between 10 and 10000 Hz, got 5.0"),
    (("--mounting-error-deg", "50"), "--mounting-error-deg (mounting_error_deg) must be <= 45"),
    (("--optical-fs", "0"), "--optical-fs (optical fs) must be a rate in Hz above 0"),
    (("--bias-walk", "-1"), "--bias-walk (gyro_bias_walk) must be a finite number >= 0"),
])
def test_cli_range_errors_name_the_option(tmp_path, args, expected):
    """A value out of range is named by its command-line option (before: by the Python
    parameter alone, "fs must be ..."), the parameter beside it for the Python API."""
    res = run("simulate", "planar", *args, "-o", tmp_path / "x")
    assert res.exit_code == 2, res.output
    assert expected in res.stderr
    assert list(tmp_path.iterdir()) == []


def test_shoulder_shift_adds_the_centre_acceleration_only_to_the_accelerometers():
    """The moving shoulder centre changes the accelerometers by the second derivative of
    d(t) rotated into each sensor (checked here against finite differences of the sensor
    positions built from the model's poses, 2 ms step: measured 4.4e-5 m/s^2 against a
    contribution of up to 0.87 m/s^2), gyros not at all. The samples are taken in the
    flexion stroke (3-4 s; before, samples 600-610 lay in the final rest, where the shift's
    contribution is exactly zero on both sides and the comparison could not fail)."""
    from armtrack.config import default_config as dc
    from armtrack.model import ArmModel
    from armtrack.simulate import simulate as sim_
    from armtrack.simulate.sensors import SensorErrors as SE
    from armtrack.simulate.sensors import shoulder_shift

    a = sim_("planar", dc(), seed=0, errors=SE.none(), joint="flexion", repetitions=1)
    b = sim_("planar", dc(), seed=0, errors=SE.none().replace(shoulder_shift_m=0.05),
             joint="flexion", repetitions=1)
    np.testing.assert_array_equal(a.imu[:, [0, 1, 2, 6, 7, 8]], b.imu[:, [0, 1, 2, 6, 7, 8]])
    m = ArmModel(dc())
    h = 2e-3
    k = slice(430, 440)  # around the largest shift acceleration, mid-stroke
    t = a.time_s[k]
    d = [shoulder_shift(m, a.trajectory.evaluate(t + s)[0], 0.05) for s in (-h, 0.0, h)]
    dd = (d[0] - 2 * d[1] + d[2]) / h ** 2
    R_TH, _ = m.segment_rotations_batch(a.q[k])
    expected = np.einsum("nji,nj->ni", R_TH @ dc().sensors.upper_arm.R, dd)
    shift_acc = b.imu[k, 3:6] - a.imu[k, 3:6]
    assert np.abs(shift_acc).max() > 0.5  # there is a contribution to check (0.87 m/s^2)
    # FD truncation, measured 4.4e-5 m/s^2: 2e-4 is 4.5x that, 0.02 % of the contribution
    np.testing.assert_allclose(shift_acc, expected, rtol=0, atol=2e-4)


def test_an_out_of_range_config_pose_names_the_config_and_the_optical_rate_is_bounded(tmp_path):
    """A config whose still pose the simulator cannot hold: the one line names the config
    file and the key (before: the message named neither). An optical rate of 100 kHz used to
    write a million-row CSV; now at most 2000 Hz."""
    cfg = tmp_path / "pose.toml"
    cfg.write_text("[calibration]\ninitial_pose_deg = [0, 0, 0, 150, 0]\n")
    r = CliRunner(env=ENV).invoke(main, ["simulate", "still", "-c", str(cfg),
                                         "-o", str(tmp_path / "s")])
    assert r.exit_code == 2
    assert r.stderr.strip() == (
        f"armtrack: error: {cfg}: [calibration] initial_pose_deg: the initial pose's "
        "elbow_flexion is 150 deg, outside the simulator's range 0..140 deg; give a pose "
        "inside the range, or --initial-pose-deg")
    r = CliRunner(env=ENV).invoke(main, ["simulate", "still", "--optical-fs",
                                         "100000", "-o", str(tmp_path / "s")])
    assert r.exit_code == 2 and "at most 2000" in r.stderr
    assert not list(tmp_path.glob("s*"))
