"""Oblique elbow and pronation axes (issue 8): model, decomposition, tracking, functional
calibration."""

from __future__ import annotations

import numpy as np
import pytest
from _rotations import Rx, Ry, Rz

from armtrack.angles import contract_angles, joint_coordinates_for
from armtrack.calibration import calibrate
from armtrack.config import config_from_dict, default_config
from armtrack.functional import angle_between_deg, functional_axes
from armtrack.model import ArmModel
from armtrack.simulate import simulate
from armtrack.simulate.sensors import SensorErrors
from armtrack.tracker import track_recording

# a carrying angle of ~12 deg (elbow axis tilted in the frontal plane) and a pronation axis
# from the radial head to the ulnar styloid, ~10 deg off the forearm's long axis
ELBOW = [np.sin(np.radians(12.0)), 0.0, np.cos(np.radians(12.0))]
PRON = [0.0, np.cos(np.radians(10.0)), -np.sin(np.radians(10.0))]


def oblique(side="right"):
    s = 1.0 if side == "right" else -1.0
    return config_from_dict({"arm": {"side": side, "elbow_axis": ELBOW,
                                     "pronation_axis": [0.0, s * PRON[1], PRON[2]]}})




@pytest.mark.parametrize("side", ["right", "left"])
def test_decomposition_inverts_the_contract_rotations(side):
    rng = np.random.default_rng(0)
    q = rng.uniform(-1.2, 1.2, size=(200, 5))
    s = 1.0 if side == "right" else -1.0
    R_TH = np.array([Rz(a) @ Rx(-s * b) @ Ry(s * c) for a, b, c, _, _ in q])
    R_HF = np.array([Rz(d) @ Ry(s * e) for *_, d, e in q])
    ang, g = contract_angles(R_TH, R_HF, side)
    np.testing.assert_allclose(ang, q, atol=1e-12)  # exact up to rounding
    np.testing.assert_allclose(g, 0.0, atol=1e-12)  # no carrying-angle change


def test_default_axes_given_explicitly_equal_the_defaults_exactly():
    sim = simulate("touch-nose", default_config(), seed=0, errors=SensorErrors(),
                   repetitions=2)
    explicit = config_from_dict({"arm": {"elbow_axis": [0, 0, 1], "pronation_axis": [0, 1, 0]}})
    assert explicit.arm.contract_axes
    a = track_recording(sim.recording(), default_config())
    b = track_recording(sim.recording(), explicit)
    assert np.array_equal(a.angles_deg, b.angles_deg)


@pytest.mark.parametrize("side", ["right", "left"])
def test_kernel_equals_pinocchio_with_oblique_axes(side):
    m = ArmModel(oblique(side))
    rng = np.random.default_rng(2)
    q, dq, ddq = rng.normal(size=(3, 100, 5)) * np.array([[1.0], [3.0], [30.0]])[:, :, None]
    np.testing.assert_allclose(m.measure(q, dq, ddq), m.measure_pinocchio_batch(q, dq, ddq),
                               atol=1e-9)  # same recursion, double precision


def test_elbow_rotates_about_the_configured_axis():
    m = ArmModel(oblique())
    q0 = np.zeros(5)
    q1 = np.array([0, 0, 0, 0.3, 0])
    R0 = m.segment_rotations(q0)[1]
    R1 = m.segment_rotations(q1)[1]
    W = R1 @ R0.T
    axis = np.array([W[2, 1] - W[1, 2], W[0, 2] - W[2, 0], W[1, 0] - W[0, 1]])
    np.testing.assert_allclose(axis / np.linalg.norm(axis), ELBOW, atol=1e-12)
    # and the contract pose maps back: joint coordinates for given angles
    target = np.radians([10, 20, 30, 40, 50])
    qj = joint_coordinates_for(m, target)
    ang, _ = contract_angles(*m.segment_rotations_batch(qj[None]), "right")
    np.testing.assert_allclose(ang[0], target, atol=1e-9)  # measured 6e-15 rad


def test_tracking_with_the_right_oblique_axes_is_as_accurate_as_orthogonal():
    """Simulated arm with oblique axes, tracked with those axes configured: RMSE of the
    contract angles (decomposed truth) within 0.5 deg (paper noise, magnetometers), as on
    the orthogonal arm (measured 0.1-0.3 deg)."""
    cfg = oblique()
    sim = simulate("touch-nose", cfg, seed=1, errors=SensorErrors(), repetitions=3)
    res = track_recording(sim.recording(), sim.nominal_config)
    m = ArmModel(cfg)
    truth, _ = contract_angles(*m.segment_rotations_batch(sim.q), "right")
    k = int(3 * sim.fs)
    e = res.angles_deg[k:] - np.degrees(truth[k:])
    assert np.sqrt((e ** 2).mean(axis=0)).max() <= 0.5


def test_functional_calibration_recovers_the_pronation_axis():
    """Issue 8: functional calibration recovers the axes within 2 deg from 20 s of movement.
    Pronation/supination with the elbow flexed on an arm with an oblique pronation axis: the
    hinge fit in the forearm frame. Measured: 0.03 deg. The elbow axis in H needs the upper
    arm to turn too (see armtrack.functional); with an elbow axis the config gets wrong, the
    still-pose tilt refinement turns the forearm mounting and the pronation axis is then
    found in that turned frame (consistent with tracking, not with the anatomical F)."""
    cfg = config_from_dict({"arm": {"pronation_axis": PRON}})  # elbow axis: the contract's
    sim = simulate("planar", cfg, seed=3, errors=SensorErrors(), joint="pronation",
                   repetitions=10, initial_pose_deg=[10, 10, 0, 80, 0])
    assert sim.time_s[-1] >= 20.0
    rec = sim.recording()
    nominal = default_config()  # the user does not know the axes
    # the pose a user (or an optical system) reports: the contract angles of the true pose
    q0 = np.radians([10.0, 10.0, 0.0, 80.0, 0.0])
    pose = np.degrees(contract_angles(*ArmModel(cfg).segment_rotations_batch(q0[None]),
                                      "right")[0][0])
    cal = calibrate(rec, nominal, pose)
    axes = functional_axes([rec], cal, nominal)
    assert angle_between_deg(np.array(axes["pronation_axis"]), np.array(PRON)) < 2.0
    assert axes["pronation_axis_sd_deg"] < 2.0  # the same target; measured 0.023 deg
