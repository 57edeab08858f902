"""The field survey: `[filter] mag_disturbed_max_fraction`.

In a field that is the same everywhere the magnetometers read the still period's magnitude
however the arm moves. Where more than the limit of either sensor's readings do not (a lab
near steel, electronics), the magnetometers are left out of the whole recording: the
direction they would pull the heading towards changes from place to place as well
(docs/real-data.md, "The magnetometers in the lab").
"""

from __future__ import annotations

import dataclasses
import json
import tomllib

import numpy as np
import pandas as pd
import pytest
from _helpers import ENV, real_arm_dot, track_raw_sensors
from click.testing import CliRunner

from armtrack.calibration import calibrate
from armtrack.cli import main
from armtrack.config import ANGLE_COLUMNS, config_from_dict, default_config
from armtrack.errors import ConfigError
from armtrack.io.opal import RawSensor, open_recording, read_recording, write_opal
from armtrack.pipeline import track_to_files
from armtrack.recording import SensorData
from armtrack.simulate import simulate
from armtrack.simulate.sensors import SensorErrors
from armtrack.tracker import mag_scales, survey_field, track_recording

GAIN = 1.3  # the disturbed readings' field magnitude, in still-period units (tolerance 0.15)


def _sim(side="right", seed=1):
    sim = simulate("touch-nose", default_config(side), seed=seed,
                   errors=SensorErrors.realistic(), repetitions=1)
    cfg = sim.nominal_config
    # without the mounting scan: faster, and nothing here depends on it
    return sim, cfg.replace(calibration=dataclasses.replace(cfg.calibration,
                                                            self_calibration="off"))


def _disturbed_forearm(mag: np.ndarray, fraction: float) -> tuple[np.ndarray, np.ndarray]:
    """The forearm's field scaled by GAIN on the last ``fraction`` of the samples (a field
    stronger where the arm goes late in the recording), and that mask."""
    n = mag.shape[0]
    mask = np.arange(n) >= n - int(round(fraction * n))
    out = mag.copy()
    out[mask] *= GAIN
    return out, mask


def _with_forearm_mag(rec, mag):
    fa = rec.forearm
    return dataclasses.replace(rec, forearm=SensorData(fa.label, fa.sensor_id, fa.acc,
                                                       fa.gyro, mag))


@pytest.mark.parametrize("side", ["right", "left"])
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_homogeneous_field_keeps_the_magnetometers(side, seed):
    """Simulated field, the same everywhere, with 0.5 uT of noise per axis: a reading off
    the still magnitude by 15 % would be a 15-sigma event, so the survey finds none."""
    sim, cfg = _sim(side, seed)
    res = track_recording(sim.recording(), cfg)
    assert res.stats["magnetometer_disturbed_fraction"] == [0.0, 0.0]
    assert res.stats["magnetometer_used"] is True
    assert res.stats["magnetometer_field_inhomogeneous"] is False


def test_the_survey_counts_what_the_norm_test_rejects():
    """The fraction is the disturbed samples over the finite ones, counted independently
    here; NaN readings (gaps) count as neither."""
    sim, cfg = _sim()
    rec = sim.recording()
    cal = calibrate(rec, cfg)
    mag, mask = _disturbed_forearm(rec.forearm.mag, 0.3)
    mag[:10] = np.nan
    survey = survey_field(cfg, cal, [np.hstack([rec.upper_arm.mag, mag])])
    finite = np.isfinite(mag).all(axis=1)
    assert survey.fractions[0] == 0.0
    assert survey.fractions[1] == (mask & finite).sum() / finite.sum()
    np.testing.assert_array_equal(survey.scale, mag_scales(cal))


@pytest.mark.parametrize("fraction,used", [(0.15, True), (0.3, False)])
def test_beyond_the_limit_the_magnetometers_are_left_out(fraction, used):
    """Limit 0.2: 15 % of disturbed forearm readings keep the magnetometers, 30 % leave them
    out, and then the result equals a run with use_magnetometer = false bit for bit."""
    sim, cfg = _sim()
    rec0 = sim.recording()
    rec = _with_forearm_mag(rec0, _disturbed_forearm(rec0.forearm.mag, fraction)[0])
    res = track_recording(rec, cfg)
    assert res.stats["magnetometer_disturbed_fraction"][1] == pytest.approx(fraction,
                                                                           abs=1e-3)
    assert res.stats["magnetometer_used"] is used
    assert res.stats["magnetometer_field_inhomogeneous"] is not used
    if not used:
        off = cfg.replace(filter=dataclasses.replace(cfg.filter, use_magnetometer=False))
        np.testing.assert_array_equal(res.angles_deg, track_recording(rec, off).angles_deg)


def test_a_limit_of_one_switches_the_survey_off():
    sim, cfg = _sim()
    cfg = cfg.replace(filter=dataclasses.replace(cfg.filter, mag_disturbed_max_fraction=1.0))
    rec0 = sim.recording()
    rec = _with_forearm_mag(rec0, _disturbed_forearm(rec0.forearm.mag, 0.9)[0])
    res = track_recording(rec, cfg)
    assert res.stats["magnetometer_used"] is True
    assert res.stats["magnetometer_disturbed_fraction"] is None


@pytest.mark.parametrize("bad", [-0.1, 1.5])
def test_a_limit_outside_zero_to_one_is_refused_naming_the_key(bad):
    with pytest.raises(ConfigError, match=r"filter\.mag_disturbed_max_fraction.*between"):
        config_from_dict({"filter": {"mag_disturbed_max_fraction": bad}})


def _disturbed_file(tmp_path, sim):
    raw = sim.raw_sensors(sternum=False)
    fa = raw[1]
    mag = _disturbed_forearm(fa.mag, 0.3)[0]
    raw[1] = RawSensor(fa.sensor_id, fa.label, fa.fs, fa.time_us, acc=fa.acc, gyro=fa.gyro,
                       mag=mag)
    h5 = tmp_path / "rec.h5"
    write_opal(h5, raw)
    return h5


def test_track_says_why_the_magnetometers_were_left_out(tmp_path):
    """From a file: the same fractions as in memory, one line that gives them, exit 0."""
    sim, cfg = _sim()
    h5 = _disturbed_file(tmp_path, sim)
    rec = read_recording(h5, "Right Upper Arm", "Right Wrist")
    survey = survey_field(cfg, calibrate(rec, cfg), [rec.mag_matrix()])
    out = tmp_path / "a.csv"
    r = CliRunner().invoke(main, ["track", str(h5), "-o", str(out), "--no-progress",
                                  "--self-calibration", "off"], env=ENV)
    assert r.exit_code == 0, r.output
    up, fore = survey.fractions
    assert (f"magnetometers not used: {100 * up:.0f} % of the upper arm's and "
            f"{100 * fore:.0f} % of the forearm's readings differ from the still period's "
            "field magnitude by more than 15 % (limit [filter] mag_disturbed_max_fraction = "
            "0.2): the field is not the same everywhere") in r.output
    stats = json.loads(out.with_suffix(".json").read_text())["stats"]
    assert stats["magnetometer_disturbed_fraction"] == survey.fractions.tolist()


def test_batch_names_the_recordings_whose_magnetometers_were_left_out(tmp_path):
    """The study summary says per recording what became of its magnetometers: a
    homogeneous simulated field is used, a disturbed one is left out."""
    sim, _ = _sim()
    src = tmp_path / "study"
    src.mkdir()
    _disturbed_file(src, sim).rename(src / "disturbed.h5")
    write_opal(src / "clean.h5", sim.raw_sensors(sternum=False))
    cfg = tmp_path / "c.toml"
    cfg.write_text('[calibration]\nself_calibration = "off"\n')
    r = CliRunner().invoke(main, ["batch", str(src), "-o", str(tmp_path / "out"), "-c",
                                  str(cfg), "--jobs", "1", "--no-figures"], env=ENV)
    assert r.exit_code == 0, r.output
    rows = json.loads((tmp_path / "out" / "batch-summary.json").read_text())["recordings"]
    assert {x["recording"]: x["magnetometers"] for x in rows} == {
        "clean.h5": "used", "disturbed.h5": "disturbed field"}


def test_the_survey_block_by_block_equals_the_survey_in_memory(tmp_path):
    """track_to_files surveys the file in a first pass over blocks (here of 500 samples):
    the fractions equal the in-memory run's exactly, the angles to the CSV's precision."""
    sim, cfg = _sim()
    h5 = _disturbed_file(tmp_path, sim)
    whole = track_recording(read_recording(h5, "Right Upper Arm", "Right Wrist"), cfg)
    with open_recording(h5, "Right Upper Arm", "Right Wrist") as stream:
        files = track_to_files(stream, cfg, tmp_path / "b.angles.csv", block_size=500)
    stats = files.sidecar["stats"]
    assert stats["magnetometer_disturbed_fraction"] == \
        whole.stats["magnetometer_disturbed_fraction"]
    assert stats["magnetometer_used"] is False
    df = pd.read_csv(tmp_path / "b.angles.csv")
    # the CSV holds 6 decimals: half of its last digit is the whole difference allowed
    np.testing.assert_allclose(df[list(ANGLE_COLUMNS)].to_numpy(), whole.angles_deg,
                               rtol=0, atol=5e-7 + 1e-12)


def test_the_real_lab_field_is_found_disturbed_where_the_arm_goes_overhead():
    """The real session (Xsens DOT in a motion-capture lab), N-pose calibration: on trial 13
    (shoulder flexion overhead) 53 % of the upper-arm readings are over 15 % off the
    N-pose's magnitude; on trial 11 (elbow flexion, arm low) none. With the magnetometers,
    trial 13's shoulder rotation error was 28-32 deg (docs/real-data.md)."""
    conv = real_arm_dot() / "converted"
    cfg = config_from_dict(tomllib.loads((conv / "01_N_cali.toml").read_text()))
    cal = calibrate(read_recording(conv / "01_N_cali.h5", "Right Upper Arm", "Right Wrist"),
                    cfg)
    frac = {}
    for name in ("11_elbowFlexion", "13_shoulderFlexion"):
        rec = read_recording(conv / f"{name}.h5", "Right Upper Arm", "Right Wrist")
        frac[name] = survey_field(cfg, cal, [rec.mag_matrix()]).fractions
    assert frac["11_elbowFlexion"].max() < 0.05
    assert frac["13_shoulderFlexion"][0] > 0.4


# --------------------------------------------------------------------------- the dip test

TURN_DEG = 8.0  # the turned field's dip change (its magnitude is unchanged)


def _turned_field_sim(monkeypatch):
    """Doorknob, realistic sensors: the same motion and sensor errors twice (one seed),
    once in the simulator's field (dip 60 deg) and once in a field turned TURN_DEG towards
    the horizontal; returns both simulations."""
    import armtrack.simulate.sensors as sensors

    def run(dip):
        monkeypatch.setattr(sensors, "EARTH_DIP_DEG", dip)
        return simulate("doorknob", default_config("right"), seed=1,
                        errors=SensorErrors.realistic())

    return run(sensors.EARTH_DIP_DEG), run(sensors.EARTH_DIP_DEG - TURN_DEG)


def _spliced(sim, turned):
    """sim's recording with the turned field's magnetometers after the still period: a
    field that turns where the arm goes without changing its magnitude."""
    rec, other = sim.recording(), turned.recording()
    k = int(round(sim.still_s * sim.fs))
    ua, fa = rec.upper_arm, rec.forearm
    mag = [np.vstack([s.mag[:k], o.mag[k:]]) for s, o in
           ((ua, other.upper_arm), (fa, other.forearm))]
    return dataclasses.replace(
        rec, upper_arm=SensorData(ua.label, ua.sensor_id, ua.acc, ua.gyro, mag[0]),
        forearm=SensorData(fa.label, fa.sensor_id, fa.acc, fa.gyro, mag[1]))


@pytest.mark.parametrize("side", ["right", "left"])
@pytest.mark.parametrize("seed", [1, 2])
def test_a_homogeneous_field_keeps_its_dip(side, seed):
    """Simulated field, the same everywhere: each sensor's median dip on its quasi-static
    samples is the still period's within 0.3 deg (measured: 0.2 at most over six
    simulations; the accelerometer's dynamic part and noise on quasi-static samples, a
    fraction of the 0.3 m/s^2 that admits them, is what moves it), far inside the 5 deg
    limit."""
    sim, cfg = _sim(side, seed)
    res = track_recording(sim.recording(), cfg)
    dip = np.array(res.stats["magnetometer_dip_change_deg"], dtype=float)
    assert np.abs(dip).max() < 0.3, dip
    assert res.stats["magnetometer_field_verdict"] is None
    assert res.stats["magnetometer_used"] is True


def test_a_turned_field_is_found_by_its_dip_alone(monkeypatch):
    """The field turned by 8 deg after the still period, same magnitude: the norm test sees
    nothing (fractions 0), the dip test measures the turn (within 0.5 deg: the still
    period's own quasi-static samples, a quarter of the recording's, sit at 0 and pull the
    median's bin a little), and the recording is then tracked exactly as without
    magnetometers. With the test off (tolerance 0) they are used."""
    sim, turned = _turned_field_sim(monkeypatch)
    cfg = sim.nominal_config.replace(calibration=dataclasses.replace(
        sim.nominal_config.calibration, self_calibration="off"))
    rec = _spliced(sim, turned)
    res = track_recording(rec, cfg)
    s = res.stats
    assert s["magnetometer_disturbed_fraction"] == [0.0, 0.0]
    np.testing.assert_allclose(s["magnetometer_dip_change_deg"], [-TURN_DEG] * 2, atol=0.5)
    assert s["magnetometer_field_verdict"] == "dip"
    assert s["magnetometer_used"] is False and s["magnetometer_field_inhomogeneous"] is True
    off = cfg.replace(filter=dataclasses.replace(cfg.filter, use_magnetometer=False))
    np.testing.assert_array_equal(res.angles_deg, track_recording(rec, off).angles_deg)
    no_test = cfg.replace(filter=dataclasses.replace(cfg.filter, mag_dip_tolerance_deg=0.0))
    kept = track_recording(rec, no_test).stats
    assert kept["magnetometer_used"] is True and kept["magnetometer_field_verdict"] is None


def test_the_dip_median_counts_quasi_static_samples_only():
    """The survey's median against one computed here from the same rule (|gyro| < 0.3
    rad/s, | |acc| - still |acc| | < 0.3 m/s^2): equal to the 0.05 deg histogram bin."""
    sim, cfg = _sim()
    rec = sim.recording()
    cal = calibrate(rec, cfg)
    survey = survey_field(cfg, cal, [(rec.mag_matrix(), rec.imu_matrix())])
    for k, (s, c) in enumerate(((rec.upper_arm, cal.upper_arm), (rec.forearm, cal.forearm))):
        qs = (np.linalg.norm(s.gyro, axis=1) < 0.3) & \
            (np.abs(np.linalg.norm(s.acc, axis=1) - c.acc_norm) < 0.3)
        def angle(a, m):
            return np.degrees(np.arccos(np.sum(a * m, axis=-1) / np.linalg.norm(a, axis=-1)
                                        / np.linalg.norm(m, axis=-1)))
        median = np.median(angle(s.acc[qs], s.mag[qs])) - angle(c.acc_mean, c.mag_mean)
        assert abs(survey.dip_change_deg[k] - median) <= 0.05


def test_a_calibration_file_without_acc_mean_skips_the_dip_test(tmp_path):
    """Calibration files written before acc_mean was stored: the norm test only (dip
    NaN, reported as null), and the calibration round-trips acc_mean when it has one."""
    from armtrack.calibration import Calibration

    sim, cfg = _sim()
    rec = sim.recording()
    cal = calibrate(rec, cfg)
    back = Calibration.from_dict(json.loads(json.dumps(cal.to_dict())))
    np.testing.assert_array_equal(back.upper_arm.acc_mean, cal.upper_arm.acc_mean)
    d = cal.to_dict()
    for name in ("upper_arm", "forearm"):
        del d["sensors"][name]["acc_mean_m_s2"]
    old = Calibration.from_dict(d)
    res = track_recording(rec, cfg, old)
    assert res.stats["magnetometer_dip_change_deg"] == [None, None]
    assert res.stats["magnetometer_used"] is True


def test_a_negative_dip_tolerance_is_refused_naming_the_key():
    with pytest.raises(ConfigError, match=r"filter\.mag_dip_tolerance_deg"):
        config_from_dict({"filter": {"mag_dip_tolerance_deg": -1.0}})


def test_track_says_the_field_turned(tmp_path, monkeypatch):
    """From a file: one line with both sensors' dip changes and the limit, exit 0."""
    sim, turned = _turned_field_sim(monkeypatch)
    raw = sim.raw_sensors(sternum=False)
    spliced = _spliced(sim, turned)
    for i, s in enumerate((spliced.upper_arm, spliced.forearm)):
        r0 = raw[i]
        raw[i] = RawSensor(r0.sensor_id, r0.label, r0.fs, r0.time_us, acc=r0.acc,
                           gyro=r0.gyro, mag=s.mag)
    r, h5, out = track_raw_sensors(tmp_path, raw)
    assert r.exit_code == 0, r.output
    up, fore = json.loads(out.with_suffix(".json").read_text())["stats"][
        "magnetometer_dip_change_deg"]
    assert (f"magnetometers not used: the angle between the field and gravity differs from "
            f"the still period's by {up:+.1f} deg (upper arm) and {fore:+.1f} deg (forearm) "
            "when the arm is at rest (limit [filter] mag_dip_tolerance_deg = 5): the field "
            "turns from place to place") in r.output
    assert up == pytest.approx(-TURN_DEG, abs=0.5)


def test_the_real_lab_field_turns_on_the_pronation_trial(tmp_path):
    """The real session, N-pose calibration. Trial 3 (forearm pronation) passes the norm
    test (none of its readings 15 % off), but its upper-arm field is turned: its dip is
    7.4 deg from the N-pose's, the forearm's 3.6 deg. Trial 11 (elbow flexion), whose
    magnetometers help (docs/real-data.md), stays within 2.3 and 0.8 deg. Tolerance
    0.1 deg: two bins of the median's histogram."""
    from armtrack.io.xsens import import_xsens_dot

    data = real_arm_dot()
    conv = data / "converted"
    cfg = config_from_dict(tomllib.loads((conv / "01_N_cali.toml").read_text()))
    cal = calibrate(read_recording(conv / "01_N_cali.h5", "Right Upper Arm", "Right Wrist"),
                    cfg)
    h5 = tmp_path / "03.h5"
    import_xsens_dot(sorted((data / "raw" / "IMU").glob("*_155153.csv.gz")), h5)
    dip, frac = {}, {}
    for name, path in (("3", h5), ("11", conv / "11_elbowFlexion.h5")):
        rec = read_recording(path, "Right Upper Arm", "Right Wrist")
        s = survey_field(cfg, cal, [(rec.mag_matrix(), rec.imu_matrix())])
        dip[name], frac[name] = s.dip_change_deg, s.fractions
        verdict = s.verdict(cfg.filter.mag_disturbed_max_fraction,
                            cfg.filter.mag_dip_tolerance_deg)
        assert verdict == ("dip" if name == "3" else None)
    assert frac["3"].max() == 0.0
    np.testing.assert_allclose(dip["3"], [7.4, 3.6], atol=0.1)
    np.testing.assert_allclose(dip["11"], [2.3, 0.8], atol=0.1)


def test_an_all_zero_magnetometer_is_named_not_dropped_silently(tmp_path):
    """A forearm magnetometer that reads zero throughout (switched off in the sensor's
    settings, which some exports write as zeros): the magnetometers cannot be used, and
    track says which one and why on one warning line, exit 0; with use_magnetometer =
    false it says nothing."""
    sim, _ = _sim()
    ua, fa = sim.raw_sensors(sternum=False)
    h5 = tmp_path / "dead.h5"
    write_opal(h5, [ua, dataclasses.replace(fa, mag=np.zeros_like(fa.mag))])
    cfg = tmp_path / "c.toml"
    cfg.write_text('[calibration]\nself_calibration = "off"\n')
    out = tmp_path / "a.csv"
    r = CliRunner().invoke(main, ["track", str(h5), "-c", str(cfg), "-o", str(out),
                                  "--no-progress"], env=ENV)
    assert r.exit_code == 0, r.output
    assert (f"armtrack: warning: {h5}: magnetometers not used: the forearm magnetometer "
            "gives no field over the still period (readings all zero, or missing)") in r.output
    assert json.loads(out.with_suffix(".json").read_text())["stats"]["magnetometer_used"] \
        is False
    cfg.write_text('[calibration]\nself_calibration = "off"\n[filter]\n'
                   'use_magnetometer = false\n')
    r = CliRunner().invoke(main, ["track", str(h5), "-c", str(cfg), "-o", str(out),
                                  "--no-progress"], env=ENV)
    assert r.exit_code == 0, r.output
    assert "magnetometers not used" not in r.output
