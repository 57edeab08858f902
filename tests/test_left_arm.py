"""The left arm: what the mirrored right arm gives, and messages that name the left arm."""

from __future__ import annotations

from pathlib import Path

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
