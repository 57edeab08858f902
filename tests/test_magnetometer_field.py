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
from _helpers import ENV, real_arm_dot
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
