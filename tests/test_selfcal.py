"""Mounting self-calibration: the long-axis rotations a still pose cannot see."""

from __future__ import annotations

import numpy as np
import pytest

from armtrack.calibration import calibrate
from armtrack.config import default_config
from armtrack.errors import CalibrationError
from armtrack.selfcal import MAX_SD_DEG, estimate_long_axis_mounting
from armtrack.simulate import simulate
from armtrack.simulate.sensors import SensorErrors


def long_axis_truth(sim, cal):
    """Rotation about the segment's long axis (y) that takes the calibrated mounting to the
    true one: D = R_true R_cal^T should be Ry(d) once the tilt is calibrated."""
    out = {}
    for name in ("upper_arm", "forearm"):
        D = getattr(sim.config.sensors, name).R @ cal.sensor(name).mounting.T
        assert abs(D[1, 1] - 1.0) < 1e-3  # what is left is (almost) a pure y rotation
        out[name] = float(np.degrees(np.arctan2(D[0, 2], D[0, 0])))
    return out


def test_recovers_both_long_axis_rotations_from_30_s_of_movement():
    """Issue 6: within 1.5 deg of the truth after 30 s of movement, on realistic sensors
    (+-3 deg mounting about every axis, +-5 % lengths, +-1 cm positions, soft tissue, bias
    drift). Measured error: 0.37 deg (upper arm), 0.16 deg (forearm)."""
    sim = simulate("daily", default_config(), seed=0, errors=SensorErrors.realistic(),
                   duration_s=33.0)
    rec = sim.recording()
    cal = calibrate(rec, sim.nominal_config)
    est = estimate_long_axis_mounting(rec, sim.nominal_config, cal)
    truth = long_axis_truth(sim, cal)
    for name in ("upper_arm", "forearm"):
        assert est.determined(name)
        assert abs(est.long_axis_deg[name] - truth[name]) < 1.5
    # the applied calibration now has the true mounting to within that error
    for name in ("upper_arm", "forearm"):
        R = est.calibration.sensor(name).mounting
        R_true = getattr(sim.config.sensors, name).R
        angle = np.degrees(np.arccos(np.clip((np.trace(R.T @ R_true) - 1) / 2, -1, 1)))
        assert angle < 1.5


def test_elbow_only_movement_tells_the_forearm_not_the_upper_arm():
    """A static upper arm reads gravity whatever its rotation about the vertical: its
    long-axis rotation is reported as not determined and not applied; the forearm's is
    (measured error 0.5 deg)."""
    sim = simulate("planar", default_config(), seed=0, errors=SensorErrors.realistic(),
                   joint="elbow", repetitions=12)
    rec = sim.recording()
    cal = calibrate(rec, sim.nominal_config)
    est = estimate_long_axis_mounting(rec, sim.nominal_config, cal)
    truth = long_axis_truth(sim, cal)
    assert not est.determined("upper_arm")
    assert est.applied_deg["upper_arm"] == 0.0
    assert est.determined("forearm") and est.sd_deg["forearm"] <= MAX_SD_DEG
    assert abs(est.long_axis_deg["forearm"] - truth["forearm"]) < 1.5


def test_refuses_a_recording_without_movement():
    sim = simulate("still", default_config(), seed=0, errors=SensorErrors(), duration_s=8.0)
    rec = sim.recording()
    cal = calibrate(rec, sim.nominal_config)
    with pytest.raises(CalibrationError, match="moves too little"):
        estimate_long_axis_mounting(rec, sim.nominal_config, cal)
