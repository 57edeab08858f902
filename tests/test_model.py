"""The arm model, checked independently of Pinocchio.

The reference here builds the contract's rotations directly (R_TH, R_HF) and takes
finite differences of the sensor poses along a smooth trajectory; Pinocchio's and the
compiled kernel's readings must match it. Nothing in this file calls armtrack's own
kinematics to produce an expected value.
"""

from __future__ import annotations

import numpy as np
import pytest
from _rotations import Rx, Ry, Rz

from armtrack.config import GRAVITY, config_from_dict, default_config
from armtrack.model import ArmModel


def contract_rotations(q, side):
    """R_TH and R_TF exactly as CONTRACT.md section 1 writes them."""
    if side == "right":
        R_TH = Rz(q[0]) @ Rx(-q[1]) @ Ry(q[2])
        R_HF = Rz(q[3]) @ Ry(q[4])
    else:
        R_TH = Rz(q[0]) @ Rx(q[1]) @ Ry(-q[2])
        R_HF = Rz(q[3]) @ Ry(-q[4])
    return R_TH, R_TH @ R_HF


def sensor_poses(q, cfg):
    """Orientation (R_T_sensor) and position (m, in T) of both sensors, from first principles."""
    R_TH, R_TF = contract_rotations(q, cfg.arm.side)
    ua, fa = cfg.sensors.upper_arm, cfg.sensors.forearm
    elbow = R_TH @ np.array([0.0, -cfg.arm.upper_arm_length, 0.0])
    return [(R_TH @ ua.R, R_TH @ ua.p), (R_TF @ fa.R, elbow + R_TF @ fa.p)]


def trajectory(t):
    """A smooth test trajectory q(t) (5,) rad with all joints moving."""
    w = np.array([1.3, 0.7, 1.9, 1.1, 2.3])
    return np.array([0.6, 0.4, -0.3, 0.9, 0.5]) + 0.8 * np.sin(w * t + np.arange(5)), \
        0.8 * w * np.cos(w * t + np.arange(5)), -0.8 * w * w * np.sin(w * t + np.arange(5))


def vee(S):
    return np.array([S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1]]) / 2


def finite_difference_imu(t, cfg, h_w=1e-5, h_a=1e-3):
    """12 IMU readings from finite differences of the poses built in this file.

    gyro: body angular velocity vee(R^T dR/dt), central difference, step h_w (truncation
    ~h_w^2 |R'''| ~ 1e-10, round-off ~1e-16/h_w ~ 1e-11).
    acc: R^T (p'' - g), central second difference, step h_a (truncation h_a^2/12 |p''''|:
    measured 1.4e-6 m/s^2 at worst over the 8 cases of the test below, 3.6e-7 with h_a / 2,
    so it is truncation (~h_a^2); round-off ~1e-16 * 0.5 m / h_a^2 ~ 5e-11 m/s^2).
    """
    g = np.array([0.0, -GRAVITY, 0.0])
    out = []
    for k in range(2):
        R0, p0 = sensor_poses(trajectory(t)[0], cfg)[k]
        Rp, _ = sensor_poses(trajectory(t + h_w)[0], cfg)[k]
        Rm, _ = sensor_poses(trajectory(t - h_w)[0], cfg)[k]
        omega = vee(R0.T @ (Rp - Rm) / (2 * h_w))
        _, pp = sensor_poses(trajectory(t + h_a)[0], cfg)[k]
        _, pm = sensor_poses(trajectory(t - h_a)[0], cfg)[k]
        acc = (pp - 2 * p0 + pm) / h_a**2
        out += [omega, R0.T @ (acc - g)]
    return np.concatenate(out)


def odd_config(side):
    """A config with oblique mountings and off-axis positions, to exercise every term."""
    ang = np.deg2rad([20, -35, 50])
    R = Rz(ang[0]) @ Rx(ang[1]) @ Ry(ang[2])
    return config_from_dict({
        "arm": {"side": side, "upper_arm_length": 0.31, "forearm_length": 0.27},
        "sensors": {"upper_arm": {"position": [0.02, -0.14, 0.05], "mounting": R.tolist()},
                    "forearm": {"position": [-0.01, -0.22, 0.03],
                                "mounting": (R @ Rx(0.3)).tolist()}},
    })


@pytest.mark.parametrize("side", ["right", "left"])
@pytest.mark.parametrize("t", [0.0, 0.37, 1.9, 4.2])
def test_readings_match_finite_differences(side, t):
    cfg = odd_config(side)
    m = ArmModel(cfg)
    q, dq, ddq = trajectory(t)
    ref = finite_difference_imu(t, cfg)
    pin_z = m.measure_pinocchio(q, dq, ddq)
    ker_z = m.measure(q, dq, ddq)[0]
    # per row, from the reference's own error (see the docstring), measured over the 8 cases
    # and both engines: gyro 3.3e-10 rad/s -> 1e-8 (30x, the round-off of a 1e-5 step);
    # accelerometer 1.4e-6 m/s^2 (the h_a^2 truncation) -> 5e-6 (3.5x; the truncation is a
    # fixed property of this trajectory, not noise). A model error is far larger: a sensor
    # 1 mm off reads ~|w|^2 1 mm + |dw/dt| 1 mm ~ 5e-3 m/s^2 more on this trajectory.
    atol = np.r_[[1e-8] * 3, [5e-6] * 3, [1e-8] * 3, [5e-6] * 3]
    assert (np.abs(pin_z - ref) <= atol).all(), np.abs(pin_z - ref)
    assert (np.abs(ker_z - ref) <= atol).all(), np.abs(ker_z - ref)


@pytest.mark.parametrize("side", ["right", "left"])
def test_kernel_equals_pinocchio_on_random_states(side):
    rng = np.random.default_rng(7)
    m = ArmModel(odd_config(side))
    q = rng.uniform(-np.pi, np.pi, size=(300, 5))
    dq = rng.normal(scale=4.0, size=(300, 5))
    ddq = rng.normal(scale=60.0, size=(300, 5))
    # 1e-9 as the issue asks; both evaluate the same recursion in double precision (~1e-13).
    np.testing.assert_allclose(m.measure(q, dq, ddq), m.measure_pinocchio_batch(q, dq, ddq),
                               rtol=0, atol=1e-9)


@pytest.mark.parametrize("side", ["right", "left"])
def test_segment_rotations_follow_the_contract(side):
    rng = np.random.default_rng(3)
    m = ArmModel(default_config(side))
    for q in rng.uniform(-2, 2, size=(20, 5)):
        R_TH, R_TF = m.segment_rotations(q)
        ref_H, ref_F = contract_rotations(q, side)
        np.testing.assert_allclose(R_TH, ref_H, atol=1e-12)  # exact up to rounding
        np.testing.assert_allclose(R_TF, ref_F, atol=1e-12)


def deg(*a):
    return np.deg2rad(np.array(a, dtype=float))


@pytest.mark.parametrize("side", ["right", "left"])
def test_clinical_directions(side):
    cfg = default_config(side)
    m = ArmModel(cfg)
    Lu, Lf = cfg.arm.upper_arm_length, cfg.arm.forearm_length
    lateral = 1.0 if side == "right" else -1.0  # +z is the subject's right
    elbow = lambda q: m.frame_pose(q, "elbow").translation  # noqa: E731
    wrist = lambda q: m.frame_pose(q, "wrist").translation  # noqa: E731
    # exact geometry: rounding only (1e-12 m)
    np.testing.assert_allclose(elbow(deg(0, 0, 0, 0, 0)), [0, -Lu, 0], atol=1e-12)
    # 90 deg flexion: elbow in front of the shoulder at shoulder height
    np.testing.assert_allclose(elbow(deg(90, 0, 0, 0, 0)), [Lu, 0, 0], atol=1e-12)
    # 90 deg abduction: elbow out to the side, at shoulder height
    np.testing.assert_allclose(elbow(deg(0, 90, 0, 0, 0)), [0, 0, lateral * Lu], atol=1e-12)
    # 90 deg elbow flexion, arm hanging: forearm points forward
    np.testing.assert_allclose(wrist(deg(0, 0, 0, 90, 0)), [Lf, -Lu, 0], atol=1e-12)
    # internal rotation with the elbow flexed: the forearm swings toward the belly (medial)
    np.testing.assert_allclose(wrist(deg(0, 0, 90, 90, 0)), [0, -Lu, -lateral * Lf],
                               atol=1e-12)
    # pronation turns the palm (facing the thigh, i.e. medial, in the zero pose) backwards
    R_TF = m.segment_rotations(deg(0, 0, 0, 0, 90))[1]
    palm_F = np.array([0.0, 0.0, -lateral])
    np.testing.assert_allclose(R_TF @ palm_F, [-1, 0, 0], atol=1e-12)


def test_left_arm_is_the_mirror_of_the_right():
    right, left = ArmModel(default_config("right")), ArmModel(default_config("left"))
    M = np.diag([1.0, 1.0, -1.0])  # mirror through the sagittal plane (z -> -z)
    rng = np.random.default_rng(11)
    for q in rng.uniform(-2, 2, size=(20, 5)):
        for name in ("elbow", "wrist", "upper_arm", "forearm"):
            pr = right.frame_pose(q, name)
            pl = left.frame_pose(q, name)
            np.testing.assert_allclose(pl.translation, M @ pr.translation, atol=1e-12)
        Rr = right.segment_rotations(q)
        Rl = left.segment_rotations(q)
        for a, b in zip(Rr, Rl, strict=True):
            np.testing.assert_allclose(b, M @ a @ M, atol=1e-12)


def test_still_sensor_reads_gravity_up():
    """At rest the accelerometer reads +9.81 along the sensor axis that points up."""
    cfg = default_config("right")
    z = ArmModel(cfg).measure(np.zeros((1, 5)), np.zeros((1, 5)), np.zeros((1, 5)))[0]
    # default mounting: sensor x points distally (down) when the arm hangs -> x reads -g
    np.testing.assert_allclose(z[3:6], [-GRAVITY, 0, 0], atol=1e-12)
    np.testing.assert_allclose(z[9:12], [-GRAVITY, 0, 0], atol=1e-12)
    np.testing.assert_allclose(z[[0, 1, 2, 6, 7, 8]], 0.0, atol=1e-15)
