"""Mounting self-calibration: the long-axis rotations a still pose cannot see."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from armtrack.calibration import calibrate
from armtrack.config import default_config
from armtrack.errors import CalibrationError
from armtrack.selfcal import MAX_SD_DEG, estimate_long_axis_mounting
from armtrack.simulate import simulate
from armtrack.simulate.sensors import SensorErrors
from armtrack.tracker import track_recording


def long_axis_truth(sim, cal):
    """Rotation about the segment's long axis (y) that takes the calibrated mounting to the
    true one: D = R_true R_cal^T should be Ry(d) once the tilt is calibrated."""
    out = {}
    for name in ("upper_arm", "forearm"):
        D = getattr(sim.config.sensors, name).R @ cal.sensor(name).mounting.T
        # what is left is (almost) a pure y rotation: 1 - D_yy = 1 - cos(residual tilt),
        # measured <= 1.9e-5 (0.35 deg: the accelerometer bias the still period cannot
        # tell from tilt) on every simulation of this file; 1e-4 allows 0.8 deg
        assert abs(D[1, 1] - 1.0) < 1e-4
        out[name] = float(np.degrees(np.arctan2(D[0, 2], D[0, 0])))
    return out


def test_recovers_both_long_axis_rotations_from_30_s_of_movement():
    """Issue 6: within 1.5 deg of the truth after 30 s of movement, on realistic sensors
    (+-3 deg mounting about every axis, +-5 % lengths, +-1 cm positions, soft tissue, bias
    drift). Measured error: 0.46 deg (upper arm), 0.05 deg (forearm)."""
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
        assert angle < 1.5  # measured 0.58 / 0.35 deg (long axis and residual tilt)


def test_without_magnetometers_the_forearm_is_held_by_the_initial_pronation(monkeypatch):
    """The same 30 s without magnetometers (a disturbed field, or a file without them): a
    forearm sensor turned about the long axis reads like a pronated forearm, so only the
    initial pose's pronation tells them apart, and the scan pins it (selfcal._pin_initial_
    pronation). Measured: error 0.31 / -0.43 deg, sd 0.10 / 0.24 deg (upper arm / forearm);
    within 1.5 deg as above. Without the pin the forearm's likelihood is nearly flat (sd
    1.91 deg, measured; asserted above MAX_SD_DEG: not determined, not applied)."""
    import armtrack.selfcal as selfcal

    sim = simulate("daily", default_config(), seed=0, errors=SensorErrors.realistic(),
                   duration_s=33.0)
    cfg = sim.nominal_config.replace(filter=dataclasses.replace(sim.nominal_config.filter,
                                                                use_magnetometer=False))
    rec = sim.recording()
    cal = calibrate(rec, cfg)
    truth = long_axis_truth(sim, cal)
    est = estimate_long_axis_mounting(rec, cfg, cal)
    for name in ("upper_arm", "forearm"):
        assert est.determined(name)
        assert abs(est.long_axis_deg[name] - truth[name]) < 1.5
    monkeypatch.setattr(selfcal, "_pin_initial_pronation", lambda trk: None)
    loose = estimate_long_axis_mounting(rec, cfg, cal)
    assert loose.sd_deg["forearm"] > MAX_SD_DEG and loose.applied_deg["forearm"] == 0.0


def test_the_scan_leaves_the_magnetometers_out_where_the_survey_does():
    """A recording whose forearm field is 30 % stronger over its last 30 % (the survey's
    limit is 20 %): tracking leaves the magnetometers out, and so must the scan, which then
    holds the initial pronation. With the survey the estimate is exactly the one without
    magnetometers (the same filter runs); without it the scan used the first 70 % of the
    disturbed field and found something else."""
    from armtrack.recording import SensorData
    from armtrack.tracker import survey_field

    sim = simulate("daily", default_config(), seed=0, errors=SensorErrors.realistic(),
                   duration_s=33.0)
    cfg = sim.nominal_config
    rec = sim.recording()
    fa = rec.forearm
    mag = fa.mag.copy()
    mag[int(0.7 * len(mag)):] *= 1.3
    disturbed = dataclasses.replace(rec, forearm=SensorData(fa.label, fa.sensor_id, fa.acc,
                                                            fa.gyro, mag))
    plain = dataclasses.replace(rec, upper_arm=SensorData(
        rec.upper_arm.label, rec.upper_arm.sensor_id, rec.upper_arm.acc, rec.upper_arm.gyro,
        None), forearm=SensorData(fa.label, fa.sensor_id, fa.acc, fa.gyro, None))
    cal = calibrate(disturbed, cfg)
    survey = survey_field(cfg, cal, [disturbed.mag_matrix()])
    assert survey.fractions[1] > cfg.filter.mag_disturbed_max_fraction
    with_survey = estimate_long_axis_mounting(disturbed, cfg, cal, field_survey=survey)
    no_mag = estimate_long_axis_mounting(plain, cfg, calibrate(plain, cfg))
    assert with_survey.long_axis_deg == no_mag.long_axis_deg
    unsurveyed = estimate_long_axis_mounting(disturbed, cfg, cal)
    assert unsurveyed.long_axis_deg["forearm"] != with_survey.long_axis_deg["forearm"]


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


def _with(cfg, **calibration):
    return cfg.replace(calibration=dataclasses.replace(cfg.calibration, **calibration))


def _rmse(sim, res):
    k = int(3 * sim.fs)
    e = res.angles_deg[k:] - np.rad2deg(sim.q[k:])
    return np.sqrt((e ** 2).mean(axis=0))


def test_track_self_calibrates_on_its_own_still_period():
    """[calibration] self_calibration = "auto": track estimates the long-axis mountings on
    the recording's first self_calibration_s before filtering. Touch-nose, realistic sensors
    (+-3 deg mounting about every axis), seed 11. The long-axis errors show as abduction,
    rotation and pronation offsets: measured RMSE 0.85, 0.54, 1.40 deg without, 0.12, 0.24,
    0.25 deg with it; elbow flexion, which they do not touch, stays at 0.48/0.47 deg. Bounds:
    the three affected angles below 0.4 deg (half their smallest value without), the worst
    angle below 0.6 deg (the elbow's 0.47 plus a margin)."""
    sim = simulate("touch-nose", default_config(), seed=11, errors=SensorErrors.realistic())
    rec = sim.recording()
    off = track_recording(rec, _with(sim.nominal_config, self_calibration="off"))
    auto = track_recording(rec, sim.nominal_config)
    assert off.stats["self_calibration"] is None
    sc = auto.stats["self_calibration"]
    assert sc["applied"] and sc["seconds_used"] == pytest.approx(len(rec) * rec.dt)
    assert _rmse(sim, off).max() > 1.0
    assert np.all(_rmse(sim, auto)[[1, 2, 4]] < 0.4)
    assert _rmse(sim, auto).max() < 0.6
    # the calibration the filter used carries the estimate (it is in the sidecar JSON)
    assert auto.calibration.self_calibration["applied_deg"] == sc["applied_deg"]
    truth = long_axis_truth(sim, calibrate(rec, sim.nominal_config))
    for name in ("upper_arm", "forearm"):
        assert abs(sc["applied_deg"][name] - truth[name]) < 1.5  # issue 6's bound


def test_a_given_calibration_is_kept_unless_asked():
    """auto: a calibration file from a static trial keeps its mountings; "on" estimates them
    (with no still period in the tracked recording); a calibration that already holds an
    estimate (calibrate --self-calibrate) is not estimated twice."""
    sim = simulate("touch-nose", default_config(), seed=11, errors=SensorErrors.realistic(),
                   repetitions=3)
    rec = sim.recording()
    cal = calibrate(rec, sim.nominal_config)
    assert track_recording(rec, sim.nominal_config, cal).stats["self_calibration"] is None
    on = track_recording(rec, _with(sim.nominal_config, self_calibration="on"), cal)
    assert on.stats["self_calibration"]["applied"]
    done = on.calibration
    again = track_recording(rec, _with(sim.nominal_config, self_calibration="on"), done)
    assert again.stats["self_calibration"] is None
    np.testing.assert_array_equal(again.angles_deg, on.angles_deg)


def test_too_little_or_too_fast_movement_is_tracked_as_configured():
    """A still recording: nothing to estimate, tracked with the mountings as configured
    (identical to "off"). 420 deg/s: the constant-acceleration model lags the movement
    (normalised innovation squared 50-100 per row, against ~1 for a consistent filter) and
    the scan's optimum was off by up to 8 deg: refused, with the reason in the report."""
    sim = simulate("still", default_config(), seed=0, errors=SensorErrors(), duration_s=8.0)
    rec = sim.recording()
    res = track_recording(rec, sim.nominal_config)
    assert not res.stats["self_calibration"]["applied"]
    assert "moves too little" in res.stats["self_calibration"]["why_not"]
    off = track_recording(rec, _with(sim.nominal_config, self_calibration="off"))
    np.testing.assert_array_equal(res.angles_deg, off.angles_deg)
    fast = simulate("planar", default_config(), seed=1, errors=SensorErrors.realistic(),
                    speed_dps=420.0, repetitions=2)
    cal = calibrate(fast.recording(), fast.nominal_config)
    with pytest.raises(CalibrationError, match="does not follow this movement"):
        estimate_long_axis_mounting(fast.recording(), fast.nominal_config, cal)
    res = track_recording(fast.recording(), fast.nominal_config)
    assert "does not follow" in res.stats["self_calibration"]["why_not"]
