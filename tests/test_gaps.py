"""A sensor that drops out for a while (Bluetooth sensors do): the filter holds through the
gap and restarts after it, instead of letting one sensor's readings drive the five angles
away and never finding its way back (before: a 2 s upper-arm gap on real trial 11 left the
elbow 90 deg and pronation 190 deg off for the rest of the trial)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import armtrack.tracker as tracker
from armtrack.config import default_config
from armtrack.recording import SensorData
from armtrack.simulate import simulate
from armtrack.simulate.sensors import SensorErrors
from armtrack.tracker import track_recording

GAP_S = (8.0, 10.0)  # s: the sensor's readings are missing here (mid-movement)


@pytest.fixture(scope="module")
def doorknob():
    sim = simulate("doorknob", default_config("right"), seed=3,
                   errors=SensorErrors.realistic())
    cfg = sim.nominal_config
    return sim, cfg.replace(calibration=dataclasses.replace(cfg.calibration,
                                                            self_calibration="off"))


def _with_gap(rec, name, fs):
    a, b = (int(t * fs) for t in GAP_S)
    s = getattr(rec, name)
    cut = [None if x is None else x.copy() for x in (s.acc, s.gyro, s.mag)]
    for x in cut:
        if x is not None:
            x[a:b] = np.nan
    return dataclasses.replace(rec, **{name: SensorData(s.label, s.sensor_id, *cut)})


def _rmse_after(sim, angles):
    """RMSE per angle from 2 s after the gap to the end (deg)."""
    k = int((GAP_S[1] + 2.0) * sim.fs)
    return np.sqrt(((angles[k:] - np.rad2deg(sim.q[k:])) ** 2).mean(axis=0))


@pytest.mark.parametrize("name", ["upper_arm", "forearm"])
def test_after_a_gap_the_filter_tracks_as_without_it(doorknob, name, monkeypatch):
    """2 s of one sensor missing mid-reach: from 2 s after the gap on, every angle's RMSE
    within 0.15 deg of the run without the gap (measured: 0.04 deg at most, shoulder
    rotation; the restart's state is not the uninterrupted run's, so the two settle a
    little apart), and the restart counted. Without the restart (its threshold set beyond
    the gap) the hold's rate noise (ukf.hold_noise) alone brings the filter back: within
    0.6 deg of the run without the gap (measured 0.31 deg). With neither, the elbow ends up
    tens of degrees off (measured 58 deg): that is what the two are for. (A gap in either
    sensor gives the same numbers: the tracker drops the samples where one is missing.)"""
    import armtrack.ukf as ukf

    sim, cfg = doorknob
    gap = _with_gap(sim.recording(), name, sim.fs)
    ref = _rmse_after(sim, track_recording(sim.recording(), cfg).angles_deg)
    res = track_recording(gap, cfg)
    assert res.stats["gap_restarts"] == 1
    assert np.abs(_rmse_after(sim, res.angles_deg) - ref).max() < 0.15
    monkeypatch.setattr(tracker, "GAP_RESET_S", 1e9)
    assert np.abs(_rmse_after(sim, track_recording(gap, cfg).angles_deg) - ref).max() < 0.6
    monkeypatch.setattr(ukf, "HOLD_RATE_SD_DEG_S", 0.0)
    assert _rmse_after(sim, track_recording(gap, cfg).angles_deg)[3] > 20.0


def test_the_one_sigma_grows_through_a_gap(doorknob):
    """0.3 s of the forearm missing mid-turn (doorknob, 8.0-8.3 s): the angles are
    predicted, not measured, so their one-sigma must grow with what the arm could have done
    (a rate one-sigma of ukf.HOLD_RATE_SD_DEG_S = 30 deg/s, relaxing over 0.25 s: about
    5 deg after 0.3 s; measured 5.08 deg), and the error at the gap's end stay within 3
    sigma (measured 2.4 sigma at most, elbow). Before, the one-sigma stayed at its value
    before the gap (0.2 deg; measured 0.09-0.17 deg) while the elbow was 12 deg off."""
    sim, cfg = doorknob
    rec = sim.recording()
    a, b = int(8.0 * sim.fs), int(8.3 * sim.fs)
    s = rec.forearm
    cut = [None if x is None else x.copy() for x in (s.acc, s.gyro, s.mag)]
    for x in cut:
        if x is not None:
            x[a:b] = np.nan
    res = track_recording(dataclasses.replace(rec, forearm=SensorData(s.label, s.sensor_id,
                                                                      *cut)), cfg)
    sd_end = res.sd_deg[b - 1]
    err_end = np.abs(res.angles_deg[b - 1] - np.rad2deg(sim.q[b - 1]))
    assert (res.sd_deg[a - 1] < 1.0).all()  # measured before the gap
    assert ((sd_end > 3.0) & (sd_end < 8.0)).all(), sd_end
    assert (err_end < 3.0 * sd_end).all(), (err_end, sd_end)


def test_a_gap_across_block_edges_gives_the_whole_run_result(doorknob):
    """The missing run is counted across blocks: blocks of 1100 samples put an edge inside
    the gap (samples 1024-1279), and the angles equal the one-block run exactly."""
    sim, cfg = doorknob
    gap = _with_gap(sim.recording(), "upper_arm", sim.fs)
    whole = track_recording(gap, cfg, chunk_size=1 << 20)
    blocks = track_recording(gap, cfg, chunk_size=1100)
    np.testing.assert_array_equal(blocks.angles_deg, whole.angles_deg)
    assert blocks.stats["gap_restarts"] == whole.stats["gap_restarts"] == 1


def test_the_smoother_does_not_carry_information_back_across_a_restart(doorknob):
    """Smoothed: after the gap within 0.1 deg of the smoothed run without it (measured
    0.024), and up to 2 s before the gap within 0.3 deg, sample by sample (measured 0.12:
    the backward pass stops at the restart, so the restarted state, and what the held gap
    looks like, reach back only through the held samples' own smoothing)."""
    sim, cfg = doorknob
    gap = _with_gap(sim.recording(), "forearm", sim.fs)
    ref = track_recording(sim.recording(), cfg, smooth=True).angles_deg
    res = track_recording(gap, cfg, smooth=True).angles_deg
    assert np.abs(_rmse_after(sim, res) - _rmse_after(sim, ref)).max() < 0.1
    before = slice(int(3 * sim.fs), int((GAP_S[0] - 2.0) * sim.fs))
    assert np.abs(res[before] - ref[before]).max() < 0.3


def test_track_warns_with_the_gap_times(tmp_path):
    """From a file whose upper-arm sensor skips 2 s of samples: exit 0, one warning line with
    the sensor and the gap's times, and the sidecar's stats count one restart."""
    import json

    from _helpers import track_raw_sensors

    from armtrack.io.opal import RawSensor

    sim = simulate("doorknob", default_config("right"), seed=3,
                   errors=SensorErrors.realistic())
    raw = sim.raw_sensors(sternum=False)
    ua = raw[0]
    t = (ua.time_us - ua.time_us[0]) / 1e6
    keep = (t < GAP_S[0]) | (t >= GAP_S[1])
    raw[0] = RawSensor(ua.sensor_id, ua.label, ua.fs, ua.time_us[keep], acc=ua.acc[keep],
                       gyro=ua.gyro[keep], mag=None if ua.mag is None else ua.mag[keep])
    r, h5, out = track_raw_sensors(tmp_path, raw)
    assert r.exit_code == 0, r.output
    side = json.loads(out.with_suffix(".json").read_text())
    (g,) = side["gaps"]
    assert g["sensor"] == "upper_arm" and not g["bridged"]
    assert side["stats"]["gap_restarts"] == 1
    warn = [ln for ln in r.stderr.splitlines() if "gap(s)" in ln]
    assert warn == [f"armtrack: warning: {h5}: 1 gap(s) in the readings (upper_arm "
                    f"{g['start_s']:.2f}-{g['end_s']:.2f} s; all in the sidecar's gaps): the "
                    "angles there are predicted, not measured (their _sd_deg columns grow "
                    "through a gap), and the filter restarted after 1 of them"]


def test_a_gap_that_ends_at_a_block_edge_restarts_once(doorknob):
    """Blocks of 1280 samples: the gap (samples 1024-1279) ends exactly at the second
    block's first sample. One restart, and the angles equal the one-block run."""
    sim, cfg = doorknob
    gap = _with_gap(sim.recording(), "upper_arm", sim.fs)
    whole = track_recording(gap, cfg, chunk_size=1 << 20)
    edge = track_recording(gap, cfg, chunk_size=int(GAP_S[1] * sim.fs))
    assert edge.stats["gap_restarts"] == 1
    np.testing.assert_array_equal(edge.angles_deg, whole.angles_deg)


def test_a_restart_resets_pronation_with_the_carrying_joint():
    """With [arm] carrying_joint the joints are six (pronation is the sixth): the restart
    must reset all five angles' joints from gravity and leave the carrying joint's
    estimate. At rest with the elbow flexed 90 deg the forearm lies horizontal, so gravity
    shows pronation; a state held at 40 deg of pronation must come back to the true 0
    (0.5 deg: noise-free readings, what is left is the pose solver's tolerance), and the
    carrying joint keep its 3 deg."""
    cfg = default_config("right")
    cfg = cfg.replace(arm=dataclasses.replace(cfg.arm, carrying_joint=True))
    model = tracker.ArmModel(cfg)
    pose = np.deg2rad([10.0, 20.0, 0.0, 90.0, 0.0])
    q = tracker.joint_coordinates_for(model, pose)  # (6,), the carrying joint at 0
    z = model.measure(q[None], np.zeros((1, 6)), np.zeros((1, 6)))  # (1, 12) at rest
    still = simulate("still", default_config("right"), seed=0, errors=SensorErrors())
    cal = tracker.calibrate(still.recording(), still.nominal_config)
    trk = tracker.StreamingTracker(cfg, cal, still.recording().dt,
                                   initial_pose_deg=np.rad2deg(pose))
    idx = list(cfg.arm.angle_joints)
    trk.x[5] = np.deg2rad(40.0)  # pronation held off by a gap
    trk.x[4] = np.deg2rad(3.0)  # the carrying joint's estimate
    trk._restart(np.repeat(z, 10, axis=0))
    assert idx == [0, 1, 2, 3, 5]
    assert abs(np.rad2deg(trk.x[5])) < 0.5
    assert abs(np.rad2deg(trk.x[4]) - 3.0) < 1e-12
    np.testing.assert_allclose(np.rad2deg(trk.x[idx]), np.rad2deg(q[idx]), atol=0.5)


def test_smoothed_a_gap_that_ends_at_a_block_edge_gives_the_whole_run_result(doorknob):
    """Smoothed, blocks of 1280 samples: the restart falls on a block's first sample. The
    smoother must stop there as it does inside a block (the cut code of rts_backward), so
    the angles equal the one-block smoothed run (to 1e-9 deg: the same arithmetic)."""
    sim, cfg = doorknob
    gap = _with_gap(sim.recording(), "upper_arm", sim.fs)
    whole = track_recording(gap, cfg, chunk_size=1 << 20, smooth=True)
    edge = track_recording(gap, cfg, chunk_size=int(GAP_S[1] * sim.fs), smooth=True)
    np.testing.assert_allclose(edge.angles_deg, whole.angles_deg, rtol=0, atol=1e-9)


def test_a_gap_that_ends_just_before_a_block_edge_gives_the_whole_run_result(doorknob):
    """Blocks of 1283 samples: the upper-arm sensor is back at sample 1280, three samples
    before the block ends. The restart's pose from gravity reads the GAP_GRAVITY_S after
    the gap, whatever the block size, so the angles equal the one-block run (to 1e-9 deg)."""
    sim, cfg = doorknob
    gap = _with_gap(sim.recording(), "upper_arm", sim.fs)
    whole = track_recording(gap, cfg, chunk_size=1 << 20)
    edge = track_recording(gap, cfg, chunk_size=int(GAP_S[1] * sim.fs) + 3)
    assert edge.stats["gap_restarts"] == whole.stats["gap_restarts"] == 1
    np.testing.assert_allclose(edge.angles_deg, whole.angles_deg, rtol=0, atol=1e-9)
