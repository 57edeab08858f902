"""Tests of armtrack.io.configfile: TOML loading, validation messages, the shipped configs."""

from __future__ import annotations

import dataclasses
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest

from armtrack.config import Config, default_config, default_dict
from armtrack.errors import ConfigError
from armtrack.io.configfile import dump_config_toml, load_config

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def write(tmp_path: Path, text: str, name: str = "cfg.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def same_values(a: Config, b: Config) -> bool:
    """Equal in every value; ``source`` (where the values came from) may differ."""
    return dataclasses.replace(a, source="-") == dataclasses.replace(b, source="-")


def one_line(exc: pytest.ExceptionInfo) -> str:
    text = str(exc.value)
    assert "\n" not in text  # the contract: one line on stderr
    return text


def keys(d: dict, prefix: str = "") -> set[str]:
    out = set()
    for k, v in d.items():
        out.add(prefix + k)
        if isinstance(v, dict):
            out |= keys(v, prefix + k + ".")
    return out


def test_defaults_without_file():
    cfg = load_config(None)
    assert cfg == default_config("right")  # identical, source "<defaults>" included
    # the contract's section-3 values, exact (they are written as decimal literals)
    assert cfg.arm.upper_arm_length == 0.30 and cfg.arm.forearm_length == 0.26
    assert cfg.filter.gyro_noise_var == 0.001 and cfg.filter.accel_noise_var == 0.01
    assert cfg.sensors.upper_arm.label == "Right Upper Arm"


def test_partial_override_keeps_other_defaults(tmp_path):
    path = write(tmp_path, '[arm]\nupper_arm_length = 0.32\n\n[filter]\nalpha = 0.9\n')
    cfg = load_config(path)
    assert cfg.arm.upper_arm_length == 0.32 and cfg.filter.alpha == 0.9  # taken from the file
    assert cfg.source == str(path)
    expected = default_config("right")
    expected = dataclasses.replace(
        expected, arm=dataclasses.replace(expected.arm, upper_arm_length=0.32),
        filter=dataclasses.replace(expected.filter, alpha=0.9))
    assert same_values(cfg, expected)  # and nothing else changed


def test_side_left_takes_left_defaults(tmp_path):
    cfg = load_config(write(tmp_path, '[arm]\nside = "left"\n'))
    assert same_values(cfg, default_config("left"))
    assert cfg.sensors.forearm.label == "Left Wrist"
    assert cfg.sensors.upper_arm.position == (0.0, -0.15, -0.045)  # z mirrored


def test_unknown_key_names_the_key_path_and_file(tmp_path):
    path = write(tmp_path, "[filter]\ngyro_noise_vr = 0.002\n")
    with pytest.raises(ConfigError) as exc:
        load_config(path)
    text = one_line(exc)
    assert str(path) in text and "'filter.gyro_noise_vr'" in text
    assert "gyro_noise_var" in text  # the known keys are listed, so the typo is obvious
    with pytest.raises(ConfigError, match=r"unknown key 'sensors\.wrist'"):
        load_config(write(tmp_path, '[sensors.wrist]\nlabel = "x"\n'))


@pytest.mark.parametrize("text, key", [
    ('[arm]\nupper_arm_length = "long"\n', "arm.upper_arm_length"),
    ("[filter]\ngyro_noise_var = true\n", "filter.gyro_noise_var"),
    ('[sensors.forearm]\nposition = [0.0, -0.2]\n', "sensors.forearm.position"),
    ("[sensors.forearm]\nlabel = 3\n", "sensors.forearm.label"),
    ("[calibration]\ninitial_pose_deg = [0, 0, 0, 0]\n", "calibration.initial_pose_deg"),
    ("arm = 3\n", "arm"),
    ('[calibration]\nself_calibration = "yes"\n', "calibration.self_calibration"),
    ("[calibration]\nself_calibration_s = -1.0\n", "calibration.self_calibration_s"),
])
def test_wrong_type_names_the_key(tmp_path, text, key):
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as exc:
        load_config(path)
    msg = one_line(exc)
    assert str(path) in msg and f"'{key}'" in msg


@pytest.mark.parametrize("key, value", [("upper_arm_length", 0), ("upper_arm_length", -0.1),
                                        ("forearm_length", 0.0)])
def test_length_not_positive(tmp_path, key, value):
    path = write(tmp_path, f"[arm]\n{key} = {value}\n")
    with pytest.raises(ConfigError, match=rf"'arm\.{key}' must be > 0") as exc:
        load_config(path)
    assert str(path) in one_line(exc)


@pytest.mark.parametrize("text, message", [
    # a length in cm or mm tracks without an error otherwise, tens of degrees off (30 m: flexion
    # 30 deg RMSE on the touch-nose sample); the message says which unit it looks like
    ("[arm]\nupper_arm_length = 30\n",
     "'arm.upper_arm_length' = 30 is not a plausible segment length: lengths are in metres, "
     "0.05-1 (0.3 m if it is in cm?)"),
    ("[arm]\nforearm_length = 260\n", "(0.26 m if it is in mm?)"),
    ("[arm]\nforearm_length = 0.01\n", "'arm.forearm_length' = 0.01 is not a plausible"),
    ("[sensors.forearm]\nposition = [0.0, -15.0, 4.5]\n",
     "'sensors.forearm.position' = [0.0, -15.0, 4.5] is not a plausible sensor position: "
     "positions are in metres from the joint centre, each coordinate within +-0.5 (cm or mm "
     "given?)"),
])
def test_lengths_and_positions_in_other_units_are_refused(tmp_path, text, message):
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as exc:
        load_config(path)
    assert message in one_line(exc) and str(path) in one_line(exc)


@pytest.mark.parametrize("matrix, why", [
    ("[[1, 0, 0], [0, 1, 0], [0, 0, -1]]", r"det = -1"),  # a reflection: orthogonal, det -1
    ("[[1, 0.1, 0], [0, 1, 0], [0, 0, 1]]", r"\|R R\^T - I\| = 0\.1"),  # not orthogonal
])
def test_mounting_must_be_a_rotation(tmp_path, matrix, why):
    path = write(tmp_path, f"[sensors.upper_arm]\nmounting = {matrix}\n")
    with pytest.raises(ConfigError, match=r"'sensors\.upper_arm\.mounting' is not a proper "
                                          r"rotation") as exc:
        load_config(path)
    assert re.search(why, one_line(exc)) and str(path) in one_line(exc)


def test_toml_syntax_error_names_file_and_line(tmp_path):
    path = write(tmp_path, "[arm]\nside = \"right\"\nupper_arm_length = = 0.3\n")
    with pytest.raises(ConfigError) as exc:
        load_config(path)
    text = one_line(exc)
    assert text.startswith(str(path) + ": TOML syntax error") and "line 3" in text


def test_file_problems(tmp_path):
    with pytest.raises(ConfigError, match="config file not found") as exc:
        load_config(tmp_path / "missing.toml")
    assert str(tmp_path / "missing.toml") in one_line(exc)
    with pytest.raises(ConfigError, match="is a directory"):
        load_config(tmp_path)
    bad = tmp_path / "latin1.toml"
    bad.write_bytes('[sensors.forearm]\nlabel = "Poignet droit é"\n'.encode("latin-1"))
    with pytest.raises(ConfigError, match="not UTF-8"):
        load_config(bad)


@pytest.mark.parametrize("side", ["right", "left"])
def test_dump_round_trips(tmp_path, side):
    cfg = default_config(side)
    text = dump_config_toml(cfg)
    assert same_values(load_config(write(tmp_path, text)), cfg)
    # every key is written, so a sidecar documents the run completely
    assert keys(tomllib.loads(text)) == keys(default_dict(side))


def test_dump_round_trips_unusual_values(tmp_path):
    base = load_config(write(tmp_path, "\n".join([
        "[arm]", "upper_arm_length = 0.2761",
        "[sensors.upper_arm]", 'label = "Épaule \\"droite\\" \\\\ 1"',
        "mounting = [[-0.005778, -0.986626, -0.162896], [0.998554, -0.014399, 0.051790], "
        "[-0.053443, -0.162361, 0.985283]]",
        "[filter]", "gyro_noise_var = 1e-07", "gate_sigma = 3",
    ]), "in.toml"))
    again = load_config(write(tmp_path, dump_config_toml(base), "out.toml"))
    # repr() floats round-trip exactly: bit-identical values, including the quoted label
    assert same_values(again, base)
    assert again.sensors.upper_arm.label == 'Épaule "droite" \\ 1'
    assert again.filter.gyro_noise_var == 1e-07
    np.testing.assert_array_equal(again.sensors.upper_arm.R, base.sensors.upper_arm.R)


def test_dump_writes_numpy_scalars_as_numbers(tmp_path):
    """A config built in Python with numpy values (a mounting from a matrix product) is
    written as plain TOML numbers (numpy 2's repr, ``np.float64(0.5)``, is not TOML) and
    reads back bit for bit."""
    import dataclasses

    cfg = default_config("right")
    R = np.array(cfg.sensors.upper_arm.mounting) @ np.array(
        [[np.cos(0.05), -np.sin(0.05), 0.0], [np.sin(0.05), np.cos(0.05), 0.0], [0, 0, 1]])
    ua = dataclasses.replace(cfg.sensors.upper_arm, mounting=tuple(map(tuple, R)))
    cfg = cfg.replace(sensors=dataclasses.replace(cfg.sensors, upper_arm=ua),
                      filter=dataclasses.replace(cfg.filter, gate_sigma=np.float64(2.5)))
    text = dump_config_toml(cfg)
    assert "np." not in text
    again = load_config(write(tmp_path, text))
    np.testing.assert_array_equal(again.sensors.upper_arm.R, R)
    assert again.filter.gate_sigma == 2.5


@pytest.mark.parametrize("name, side", [("default.toml", "right"), ("left.toml", "left")])
def test_shipped_configs_equal_the_builtin_defaults(name, side):
    path = CONFIGS / name
    cfg = load_config(path)
    assert same_values(cfg, default_config(side))  # exactly the built-in values
    text = path.read_text(encoding="utf-8")
    # every key, including the ones beyond the contract, is spelled out
    assert keys(tomllib.loads(text)) == keys(default_dict(side))
    for line in text.splitlines():
        if re.match(r"\s*[A-Za-z_]+\s*=", line):
            assert "#" in line, f"{name}: key without an explaining comment: {line!r}"


def test_left_config_is_the_mirror_of_the_right():
    right = load_config(CONFIGS / "default.toml")
    left = load_config(CONFIGS / "left.toml")
    assert left.arm.side == "left" and left.sensors.upper_arm.label == "Left Upper Arm"
    assert left.sensors.forearm.label == "Left Wrist"
    mount = np.array([[0, -1, 0], [-1, 0, 0], [0, 0, -1]], float)  # contract section 2
    np.testing.assert_array_equal(left.sensors.upper_arm.R, mount)
    np.testing.assert_array_equal(left.sensors.forearm.R, mount)
    for seg in ("upper_arm", "forearm"):  # positions: z negated, x and y unchanged
        np.testing.assert_array_equal(getattr(left.sensors, seg).p * [1, 1, -1],
                                      getattr(right.sensors, seg).p)
