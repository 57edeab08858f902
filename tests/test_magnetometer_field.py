"""The homogeneous-field check: `[filter] mag_field_agreement_deg`.

In a homogeneous field both arm sensors see the same field once their still-period readings
are written in the thorax frame T. Where they do not (a lab near steel, electronics), the
magnetometers are left out of the whole recording, because an update would pull the arm
towards a wrong heading (docs/real-data.md, "The magnetometers in the lab").
"""

from __future__ import annotations

import dataclasses
import tomllib

import numpy as np
import pytest
from _helpers import ENV, real_arm_dot
from _rotations import Rz
from click.testing import CliRunner

from armtrack.calibration import calibrate
from armtrack.cli import main
from armtrack.config import config_from_dict, default_config
from armtrack.errors import ConfigError
from armtrack.io.opal import RawSensor, read_recording, write_opal
from armtrack.recording import SensorData
from armtrack.simulate import simulate
from armtrack.simulate.sensors import SensorErrors
from armtrack.tracker import StreamingTracker, track_recording

TURN_DEG = 25.0  # the forearm magnetometer's local distortion in the tests below


def _turned_forearm_mag(rec, deg: float):
    """The recording with the forearm's field turned by ``deg`` about its sensor z axis: a
    field distorted near that sensor only."""
    fa = rec.forearm
    mag = fa.mag @ Rz(np.deg2rad(deg)).T
    return dataclasses.replace(rec, forearm=SensorData(fa.label, fa.sensor_id, fa.acc,
                                                       fa.gyro, mag))


def _no_self_calibration(cfg):
    """The config without the mounting scan (faster; the check then sees the still-period
    mountings that `_disagreement` sees)."""
    return cfg.replace(calibration=dataclasses.replace(cfg.calibration,
                                                       self_calibration="off"))


def _disagreement(rec, cfg) -> float:
    return StreamingTracker(cfg, calibrate(rec, cfg), rec.dt).mag_field_disagreement_deg


@pytest.mark.parametrize("side", ["right", "left"])
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_homogeneous_field_passes_the_check(side, seed):
    """Simulated field (homogeneous), realistic sensors: the two fields in T differ only by
    what the +-3 deg mounting errors about the vertical leave after the tilt calibration.
    Measured over 40 simulations (four motions, both sides, five seeds): 0.2-2.6 deg, so
    the default limit, 5 deg, keeps every one."""
    sim = simulate("touch-nose", default_config(side), seed=seed,
                   errors=SensorErrors.realistic(), repetitions=1)
    rec = sim.recording()
    cfg = _no_self_calibration(sim.nominal_config)
    d = _disagreement(rec, cfg)
    assert 0.0 <= d < 3.0
    res = track_recording(rec, cfg)
    assert res.stats["magnetometer_used"] is True
    assert res.stats["magnetometer_field_inhomogeneous"] is False
    assert res.stats["magnetometer_field_disagreement_deg"] == pytest.approx(d, abs=1e-12)


def test_an_inhomogeneous_field_leaves_the_magnetometers_out():
    """The forearm's field turned by 25 deg: the disagreement grows by the angle that turns
    the still-period field (triangle inequality with the undistorted disagreement d0), the
    magnetometers are not used, and the result equals a run with use_magnetometer = false
    bit for bit."""
    sim = simulate("touch-nose", default_config(), seed=1, errors=SensorErrors.realistic(),
                   repetitions=1)
    rec0 = sim.recording()
    cfg = _no_self_calibration(sim.nominal_config)
    d0 = _disagreement(rec0, cfg)
    rec = _turned_forearm_mag(rec0, TURN_DEG)
    m = calibrate(rec0, cfg).forearm.mag_mean
    turn = np.rad2deg(np.arccos(m @ Rz(np.deg2rad(TURN_DEG)) @ m / (m @ m)))
    d = _disagreement(rec, cfg)
    assert turn - d0 - 1e-9 <= d <= turn + d0 + 1e-9
    assert d > cfg.filter.mag_field_agreement_deg
    res = track_recording(rec, cfg)
    assert res.stats["magnetometer_used"] is False
    assert res.stats["magnetometer_field_inhomogeneous"] is True
    off = cfg.replace(filter=dataclasses.replace(cfg.filter, use_magnetometer=False))
    np.testing.assert_array_equal(res.angles_deg, track_recording(rec, off).angles_deg)


def test_a_zero_limit_switches_the_check_off():
    sim = simulate("touch-nose", default_config(), seed=1, errors=SensorErrors.realistic(),
                   repetitions=1)
    cfg = _no_self_calibration(sim.nominal_config)
    cfg = cfg.replace(filter=dataclasses.replace(cfg.filter, mag_field_agreement_deg=0.0))
    res = track_recording(_turned_forearm_mag(sim.recording(), TURN_DEG), cfg)
    assert res.stats["magnetometer_used"] is True
    assert res.stats["magnetometer_field_disagreement_deg"] > 5.0


def test_a_negative_limit_is_refused_naming_the_key():
    with pytest.raises(ConfigError, match=r"filter\.mag_field_agreement_deg.*>= 0"):
        config_from_dict({"filter": {"mag_field_agreement_deg": -1.0}})


def test_track_says_why_the_magnetometers_were_left_out(tmp_path):
    sim = simulate("touch-nose", default_config(), seed=1, errors=SensorErrors.realistic(),
                   repetitions=1)
    raw = sim.raw_sensors(sternum=False)
    fa = raw[1]
    raw[1] = RawSensor(fa.sensor_id, fa.label, fa.fs, fa.time_us, acc=fa.acc, gyro=fa.gyro,
                       mag=fa.mag @ Rz(np.deg2rad(TURN_DEG)).T)
    h5 = tmp_path / "rec.h5"
    write_opal(h5, raw)
    cfg = config_from_dict({"calibration": {"self_calibration": "off"}})
    d = _disagreement(read_recording(h5, "Right Upper Arm", "Right Wrist"), cfg)
    r = CliRunner().invoke(main, ["track", str(h5), "-o", str(tmp_path / "a.csv"),
                                  "--no-progress", "--self-calibration", "off"], env=ENV)
    assert r.exit_code == 0, r.output
    assert (f"magnetometers not used: the two arm sensors' fields differ by {d:.1f} deg in "
            "the still pose (limit [filter] mag_field_agreement_deg = 5): the field is not "
            "homogeneous") in r.output


def test_the_real_lab_field_is_found_inhomogeneous():
    """The real session's N-pose (Xsens DOT, a motion-capture lab): the arm sensors' fields
    in T differ by 9.3 deg (their headings by 28 deg: the field is steep there, 70 deg of
    inclination). With the magnetometers, trial 13's shoulder rotation error was 27-32 deg
    (docs/real-data.md); the check leaves them out. The band allows for the optical
    mountings (a few degrees) but not for a homogeneous field (< 3 deg above)."""
    conv = real_arm_dot() / "converted"
    cfg = config_from_dict(tomllib.loads((conv / "01_N_cali.toml").read_text()))
    rec = read_recording(conv / "01_N_cali.h5", "Right Upper Arm", "Right Wrist")
    d = _disagreement(rec, cfg)
    assert 8.0 < d < 11.0
