"""The left arm: what the mirrored right arm gives, and messages that name the left arm."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from _helpers import ENV, one_error_line
from click.testing import CliRunner

from armtrack.cli import main

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "data-samples"


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args], env=ENV)


@pytest.mark.parametrize("command", ["track", "calibrate"])
@pytest.mark.parametrize("recording,config,found,side,example", [
    ("planar_left", None, "Left Upper Arm", "left", "configs/left.toml"),
    ("elbow_flexion_right", ROOT / "configs" / "left.toml", "Right Upper Arm", "right",
     "configs/default.toml"),
])
def test_a_recording_of_the_other_arm_is_refused_with_the_config_to_use(
        tmp_path, command, recording, config, found, side, example):
    """A left-arm recording tracked without a config (the built-in right arm) used to be told
    to rename [sensors.upper_arm] label, which would track it with the right arm's mountings,
    positions and axes. The message now names the arm and the config that fits it."""
    out = tmp_path / ("a.csv" if command == "track" else "a.json")
    args = [command, SAMPLES / f"{recording}.h5", "-o", out]
    if config is not None:
        args += ["-c", config]
    line = one_error_line(run(*args))
    assert f"but there is '{found}'" in line
    assert f'if the sensors are on the {side} arm, use a {side}-arm config' in line
    assert f'[arm] side = "{side}", as in {example}' in line
    assert "changing only the label" in line
    assert not out.exists()


def test_a_label_of_no_arm_keeps_the_plain_message(tmp_path):
    """A file whose labels are nobody's default (here: the right arm's, with a config naming
    other labels) is told to set the label, as before."""
    cfg = tmp_path / "c.toml"
    cfg.write_text('[sensors.upper_arm]\nlabel = "UA"\n')
    line = one_error_line(run("track", SAMPLES / "elbow_flexion_right.h5", "-c", cfg,
                              "-o", tmp_path / "a.csv"))
    assert "no sensor labelled 'UA'; labels found:" in line
    assert "arm config" not in line
    rec = tmp_path / "rec.h5"  # info: away from the sample's own NAME.toml
    rec.write_bytes((SAMPLES / "elbow_flexion_right.h5").read_bytes())
    r = run("info", rec, "-c", cfg)
    assert r.exit_code == 2
    assert ("no sensor for the upper arm: set [sensors.upper_arm] label in the config to one "
            "of the labels or ids above") in r.stdout


def test_a_subject_file_that_turns_the_study_config_to_the_left_arm_gets_its_defaults(tmp_path):
    """batch and info merge a recording's NAME.toml over the study's -c config. A study config
    that spells out the right arm's defaults (a copy of configs/default.toml) and a subject
    file with only [arm] side = "left" (and its lengths) used to give the left arm the right
    arm's mountings, positions and pronation axis: batch reported "ok" with 81 deg flexion
    and 117 deg elbow RMSE on a simulated left touch-nose. The spelled-out defaults now give
    way to the left arm's, so the result is exactly the built-in left arm."""
    from armtrack.config import default_config
    from armtrack.io.configfile import load_config_layers

    subject = tmp_path / "subject.toml"
    subject.write_text('[arm]\nside = "left"\nupper_arm_length = 0.31\n')
    cfg = load_config_layers([ROOT / "configs" / "default.toml", subject])
    left = default_config("left")
    assert cfg.sensors == left.sensors
    assert cfg.arm.pronation_axis == (0.0, -1.0, 0.0)
    assert cfg.arm.side == "left" and cfg.arm.upper_arm_length == 0.31
    # and back: a left study config, a right subject
    subject.write_text('[arm]\nside = "right"\n')
    cfg = load_config_layers([ROOT / "configs" / "left.toml", subject])
    assert cfg.sensors == default_config("right").sensors
    assert cfg.arm.pronation_axis == (0.0, 1.0, 0.0)


def test_a_study_mounting_meant_for_the_other_arm_is_an_error_naming_both_files(tmp_path):
    """A side-dependent value that is not the default (a measured position) cannot be
    mirrored by guesswork: the subject file that changes the side must give it again."""
    from armtrack.errors import ConfigError
    from armtrack.io.configfile import load_config_layers

    study = tmp_path / "study.toml"
    study.write_text("[sensors.upper_arm]\nposition = [0.01, -0.15, 0.045]\n"
                     "mounting = [[0, 1, 0], [-1, 0, 0], [0, 0, 1]]\n")
    subject = tmp_path / "subject.toml"
    subject.write_text('[arm]\nside = "left"\n')
    with pytest.raises(ConfigError) as e:
        load_config_layers([study, subject])
    msg = str(e.value)
    assert "subject.toml" in msg and "'sensors.upper_arm.position' in " in msg
    assert "study.toml is for the right arm" in msg
    subject.write_text('[arm]\nside = "left"\n[sensors.upper_arm]\n'
                       'position = [0.01, -0.15, -0.045]\n')
    cfg = load_config_layers([study, subject])  # given again: fine; the default mounting
    assert cfg.sensors.upper_arm.position == (0.01, -0.15, -0.045)  # spelled out in the study
    assert cfg.sensors.upper_arm.mounting == ((0.0, -1.0, 0.0), (-1.0, 0.0, 0.0),
                                              (0.0, 0.0, -1.0))  # gave way to the left's


def test_optical_takes_the_arm_from_sync_config_and_refuses_a_contradiction(tmp_path):
    """`optical --sync-to REC.h5 --sync-config CONFIG` used to compute the right arm's angles
    (the --side default) whatever arm CONFIG was for. The side now comes from the config;
    a --side that contradicts it is an error. Real trial 13 (a right arm) with its config
    turned to the left: the angles are exactly those of `--side left` (the landmarks are
    the same; only the side decides the formulas)."""
    from _helpers import real_arm_dot

    from armtrack.io.c3d import optical_from_c3d

    data = real_arm_dot()
    c3d = data / "raw" / "OPTO" / "13.shoulderFlexion.c3d"
    rec = data / "converted" / "13_shoulderFlexion.h5"
    text = (data / "converted" / "13_shoulderFlexion.toml").read_text()
    cfg = tmp_path / "left.toml"
    cfg.write_text(text.replace('side = "right"', 'side = "left"'))
    out = tmp_path / "o.csv"
    line = one_error_line(run("optical", c3d, "-o", out, "--sync-to", rec,
                              "--sync-config", cfg, "--side", "right"))
    assert f"--side right contradicts --sync-config {cfg} (arm.side = left)" in line
    assert not out.exists()
    r = run("optical", c3d, "-o", out, "--sync-to", rec, "--sync-config", cfg)
    assert r.exit_code == 0, r.output
    start = float(r.output.split("--start-s ")[1].split()[0])
    import pandas as pd

    df = pd.read_csv(out)
    ref = optical_from_c3d(c3d, side="left", start_s=start).angles.angles_deg
    np.testing.assert_allclose(df.iloc[:, 1:6].to_numpy(), ref, rtol=0, atol=1e-6,
                               equal_nan=True)  # the CSV's 6 decimals


@pytest.mark.parametrize("side,template", [("left", "default.toml"), ("right", "left.toml")])
def test_a_config_copied_from_the_other_arm_with_only_its_side_changed_is_refused(
        tmp_path, side, template):
    """configs/default.toml with side = "left" (or left.toml with side = "right") spells out
    the other arm's pronation axis, positions and mountings: with the labels renamed too
    nothing else would stop it and every angle would be wrong, so it is an error naming the
    first such key and the value this arm needs. The arm's own file, and one that gives only
    the side, load."""
    from armtrack.errors import ConfigError
    from armtrack.io.configfile import load_config

    other = "right" if side == "left" else "left"
    text = (ROOT / "configs" / template).read_text()
    assert f'side = "{other}"' in text
    bad = tmp_path / "copied.toml"
    bad.write_text(text.replace(f'side = "{other}"', f'side = "{side}"', 1))
    with pytest.raises(ConfigError) as exc:
        load_config(bad)
    mine = [0.0, -1.0, 0.0] if side == "left" else [0.0, 1.0, 0.0]
    assert (f"sets [arm] side = \"{side}\", but 'arm.pronation_axis' = "
            f"{'[0, 1, 0]' if side == 'left' else '[0, -1, 0]'} is the {other} arm's built-in "
            f"value; the {side} arm's is "
            f"{mine}") in str(exc.value)
    only = tmp_path / "only.toml"
    only.write_text(f'[arm]\nside = "{side}"\n')
    assert load_config(only).arm.side == side
    own = ROOT / "configs" / ("left.toml" if side == "left" else "default.toml")
    assert load_config(own).arm.side == side
    line = one_error_line(CliRunner().invoke(
        main, ["info", str(ROOT / "data-samples" / "planar_left.h5"), "-c", str(bad)], env=ENV))
    assert str(bad) in line and "'arm.pronation_axis'" in line


def test_info_on_the_other_arms_labels_does_not_suggest_relabelling(tmp_path):
    """info of a left-arm file under the built-in (right) config: the per-sensor lines point
    at the problem line (use a left-arm config), not at renaming the labels, which would
    keep the right arm's geometry."""
    rec = tmp_path / "rec.h5"  # away from the sample's own NAME.toml
    rec.write_bytes((SAMPLES / "planar_left.h5").read_bytes())
    r = run("info", rec)
    assert r.exit_code == 2
    assert r.stdout.count("the file's labels are the other arm's (below)") == 2
    assert "set [sensors." not in r.stdout
    assert 'use a left-arm config ([arm] side = "left"' in r.stdout
