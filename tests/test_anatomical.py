"""Anatomical reporting (issue 8): fixed model -> landmark frame rotations per segment."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from _rotations import Rx, Ry, Rz
from click.testing import CliRunner

from armtrack.angles import (
    anatomical_offsets,
    contract_angles,
    contract_rotations,
    from_anatomical,
    to_anatomical,
)
from armtrack.calibration import Calibration, calibrate, with_anatomical_offsets
from armtrack.cli import main
from armtrack.config import config_from_dict, default_config
from armtrack.errors import ConfigError
from armtrack.simulate import simulate
from armtrack.simulate.sensors import SensorErrors
from armtrack.tracker import track_recording

ROOT = Path(__file__).resolve().parents[1]
ENV = {"NO_COLOR": "1", "COLUMNS": "120"}


# a landmark humerus frame 6 deg about x and -8 deg about y from the model's; the forearm's
# frame follows it and turns by another 5 deg about z and 7 deg about y (typical
# ISB-vs-functional differences). In the zero pose the landmark forearm then has no
# carrying angle: five angles of a static pose cannot tell that rotation (it has no
# column), so with_anatomical_offsets takes it as zero, and a reference that had one would
# leave it unrecovered (with 5 deg of it: about 1 deg of elbow-flexion error when flexed)
C_H = Rx(np.deg2rad(6.0)) @ Ry(np.deg2rad(-8.0))
C_F = C_H @ Rz(np.deg2rad(5.0)) @ Ry(np.deg2rad(7.0))


@pytest.mark.parametrize("side", ["right", "left"])
def test_rotations_and_offsets_are_exact(side):
    """contract_rotations inverts contract_angles; the offsets of a static pose make it read
    as the reference exactly; from_anatomical inverts to_anatomical (rounding: 1e-12)."""
    rng = np.random.default_rng(4)
    q = rng.uniform([-1, -1, -1, 0.1, -1], [1, 1, 1, 2.0, 1], size=(200, 5))
    R_TH, R_HF = contract_rotations(q, side)
    back, g = contract_angles(R_TH, R_HF, side)
    np.testing.assert_allclose(back, q, atol=1e-12)
    np.testing.assert_allclose(g, 0.0, atol=1e-12)
    ref = q[1]
    H, F = anatomical_offsets(R_TH[0], R_HF[0], ref, side)
    A_TH, A_HF = to_anatomical(R_TH[:1], R_HF[:1], H, F)
    np.testing.assert_allclose(contract_angles(A_TH, A_HF, side)[0][0], ref, atol=1e-12)
    np.testing.assert_allclose(from_anatomical(ref[None], H, F, side)[0], q[0], atol=1e-12)


def _anatomical_truth(sim):
    R_TH, R_HF = contract_rotations(sim.q, sim.config.arm.side)
    return np.rad2deg(contract_angles(*to_anatomical(R_TH, R_HF, C_H, C_F),
                                      sim.config.arm.side)[0])


@pytest.mark.parametrize("side", ["right", "left"])
def test_tracked_angles_in_landmark_frames_are_as_accurate_as_in_the_model_frames(side):
    """A reference in landmark frames (C_H, C_F above) and a static trial with both systems:
    with the offsets from that trial, armtrack's angles match the landmark-frame truth as
    closely as its plain angles match the model-frame truth (measured: the worst angle's
    RMSE differs by < 0.02 deg; bound 0.1 deg, well below the 2-8 deg the offsets shift the
    angles by, which the bound without offsets checks)."""
    sim = simulate("touch-nose", default_config(side), seed=3, errors=SensorErrors())
    rec, cfg = sim.recording(), sim.nominal_config
    cal = calibrate(rec, cfg)
    truth_anat = _anatomical_truth(sim)
    k = int(3 * sim.fs)
    ref = truth_anat[:k].mean(axis=0)  # the reference's mean over the still period
    cal_anat = with_anatomical_offsets(cal, cfg, ref, "static.csv")
    plain = track_recording(rec, cfg, cal)
    anat = track_recording(rec, cfg, cal_anat)

    def rmse(a, b):
        return np.sqrt(((a[k:] - b[k:]) ** 2).mean(axis=0))

    r_plain = rmse(plain.angles_deg, np.rad2deg(sim.q))
    r_anat = rmse(anat.angles_deg, truth_anat)
    assert abs(r_anat.max() - r_plain.max()) < 0.1
    assert rmse(plain.angles_deg, truth_anat).max() > 2.0  # the frames do differ
    # the offsets recovered are the ones the reference was built with (still pose: exact up
    # to the filter's calibration; tolerance 0.5 deg)
    for name, C in (("humerus", C_H), ("forearm", C_F)):
        D = np.array(cal_anat.anatomical[name]).T @ C
        assert np.degrees(np.arccos(np.clip((np.trace(D) - 1) / 2, -1, 1))) < 0.5
    # a pose given in the landmark frames is read in them: the same start as the
    # calibration's own (model-frame) pose
    given = track_recording(rec, cfg, cal_anat, initial_pose_deg=ref)
    np.testing.assert_allclose(given.angles_deg, anat.angles_deg, atol=1e-6)
    # the calibration JSON keeps them
    again = Calibration.from_dict(json.loads(json.dumps(cal_anat.to_dict())))
    np.testing.assert_array_equal(track_recording(rec, cfg, again).angles_deg,
                                  anat.angles_deg)


def test_identity_offsets_change_nothing_and_config_offsets_are_used():
    sim = simulate("touch-nose", default_config(), seed=3, errors=SensorErrors(),
                   repetitions=2)
    rec, cfg = sim.recording(), sim.nominal_config
    cal = calibrate(rec, cfg)
    d = cfg.to_dict()
    explicit = config_from_dict(d)  # identity written out
    np.testing.assert_array_equal(track_recording(rec, explicit, cal).angles_deg,
                                  track_recording(rec, cfg, cal).angles_deg)
    ref = np.array([10.0, 5.0, -8.0, 4.0, 6.0])  # a static reference pose, deg
    cal_anat = with_anatomical_offsets(cal, cfg, ref)
    via_cal = track_recording(rec, cfg, cal_anat)
    # the same rotations given in [arm] instead: the same angles (1e-9: the same arithmetic
    # on rotations read back from JSON-able lists)
    d["arm"]["anatomical_humerus"] = cal_anat.anatomical["humerus"]
    d["arm"]["anatomical_forearm"] = cal_anat.anatomical["forearm"]
    via_config = track_recording(rec, config_from_dict(d), cal)
    np.testing.assert_allclose(via_config.angles_deg, via_cal.angles_deg, atol=1e-9)
    # the filter is the same, only the reporting changes: every sample is the plain
    # estimate turned into the landmark frames (rounding of the decomposition: 1e-9 deg)
    plain = track_recording(rec, cfg, cal)
    C = (np.array(cal_anat.anatomical["humerus"]), np.array(cal_anat.anatomical["forearm"]))
    R_TH, R_HF = contract_rotations(np.deg2rad(plain.angles_deg), "right")
    expect = np.rad2deg(contract_angles(*to_anatomical(R_TH, R_HF, *C), "right")[0])
    np.testing.assert_allclose(via_cal.angles_deg, expect, atol=1e-9)


def test_bad_offset_matrix_names_the_key():
    with pytest.raises(ConfigError, match=r"'arm\.anatomical_forearm' is not a proper rotation"):
        config_from_dict({"arm": {"anatomical_forearm": [[1, 0, 0], [0, 1, 0], [0, 0, -1]]}})


def test_calibrate_anatomical_from_cli(tmp_path):
    """The touch-nose sample's optical CSV is in the contract's (= model's) frames, with 0.3
    deg of optical noise and the sample's +-3 deg mounting errors: the offsets found are small
    (measured 0.055 deg humerus, 0.071 deg forearm; asserted < 0.5 deg, 7x: the frames
    agree, and a frame mix-up or a sign error shows as degrees) and track uses them."""
    s = ROOT / "data-samples" / "touch_nose_right"
    cal = tmp_path / "c.json"
    r = CliRunner().invoke(main, ["calibrate", f"{s}.h5", "-c", f"{s}.toml", "-o", str(cal),
                                  "--anatomical-from", f"{s}.optical.csv"], env=ENV)
    assert r.exit_code == 0, r.output
    assert "anatomical frames from touch_nose_right.optical.csv: humerus turned" in r.output
    a = json.loads(cal.read_text())["anatomical_offsets"]
    assert a["humerus_angle_deg"] < 0.5 and a["forearm_angle_deg"] < 0.5
    out = tmp_path / "t.angles.csv"
    r = CliRunner().invoke(main, ["track", f"{s}.h5", "-c", f"{s}.toml", "--calibration",
                                  str(cal), "-o", str(out)], env=ENV)
    assert r.exit_code == 0, r.output
    side = json.loads(out.with_suffix(".json").read_text())
    assert side["calibration"]["anatomical_offsets"]["humerus"] == a["humerus"]


def test_calibrate_anatomical_from_a_bad_file_is_one_line_and_no_output(tmp_path):
    s = ROOT / "data-samples" / "touch_nose_right"
    bad = tmp_path / "bad.csv"
    bad.write_text("time_s,foo\n1,2\n")
    for ref, why in ((tmp_path / "missing.csv", "file not found"),
                     (bad, "wrong header for an optical reference CSV")):
        out = tmp_path / "c.json"
        r = CliRunner().invoke(main, ["calibrate", f"{s}.h5", "-c", f"{s}.toml", "-o", str(out),
                                      "--anatomical-from", str(ref)], env=ENV)
        assert r.exit_code == 2
        assert why in r.output and str(ref) in r.output
        assert not out.exists()


def test_a_gravity_pose_is_not_turned_into_the_anatomical_frames_twice(tmp_path):
    """`--initial-pose-from gravity` with [arm] anatomical_*: the gravity pose is the
    model's; it is handed on as a reported pose (as every given pose is read) and turned
    back, so the calibration holds the model pose gravity gave. The offset here, 10 deg
    about the humerus's long axis, reads as +10 deg of shoulder rotation and -10 of
    pronation at the sample's straight elbow, exactly (no carrying angle arises); before,
    the calibration's pose was off by that (rotation -10, pronation +10)."""
    sample = ROOT / "data-samples" / "elbow_flexion_right"
    base = tmp_path / "base.toml"
    base.write_text((sample.with_suffix(".toml")).read_text())
    turned = tmp_path / "turned.toml"
    c, s = np.cos(np.deg2rad(10.0)), np.sin(np.deg2rad(10.0))
    # the sample's own (identity) anatomical_humerus gives way to the turned one
    text = "".join(ln for ln in base.read_text().splitlines(keepends=True)
                   if not ln.startswith("anatomical_humerus"))
    turned.write_text(text.replace(
        "[arm]\n", f"[arm]\nanatomical_humerus = [[{c}, 0, {s}], [0, 1, 0], [{-s}, 0, {c}]]\n"))
    poses, printed = [], []
    for cfg in (base, turned):
        out = tmp_path / f"{cfg.stem}.json"
        r = CliRunner().invoke(main, ["calibrate", str(sample.with_suffix(".h5")), "-c", str(cfg),
                                      "--initial-pose-from", "gravity", "-o", str(out)], env=ENV)
        assert r.exit_code == 0, r.output
        poses.append(np.array(json.loads(out.read_text())["initial_pose_deg"]))
        line = next(ln for ln in r.stderr.splitlines() if ln.startswith("initial pose from"))
        printed.append(np.array([float(v) for v in line.split(": ")[1].split(" deg")[0]
                                 .split(", ")]))
    # the same model pose: the gravity pose's elbow is -0.1 deg, not exactly straight, so the
    # round trip through the five angles drops a carrying angle of ~0.1 x sin 10 deg:
    # measured 0.003 deg on the elbow, 0.01 allows for it
    np.testing.assert_allclose(poses[1], poses[0], atol=0.01)
    # printed in the reported frames: rotation +10, pronation -10 (to the print's 0.1 deg)
    np.testing.assert_allclose(printed[1] - printed[0], [0, 0, 10, 0, -10], atol=0.11)
