"""The notebook API: armtrack.load_config / armtrack.calibrate / armtrack.track."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import armtrack
from armtrack.angles import HUMEROTHORACIC_COLUMNS, humerothoracic_columns
from armtrack.config import ANGLE_COLUMNS
from armtrack.errors import UsageError
from armtrack.tracker import track_recording

SAMPLE = Path(__file__).resolve().parents[1] / "data-samples" / "elbow_flexion_right"


def test_track_from_paths_returns_the_contract_dataframe():
    cfg = armtrack.load_config(f"{SAMPLE}.toml")
    df = armtrack.track(f"{SAMPLE}.h5", cfg)
    assert isinstance(df, pd.DataFrame)
    sd = [c.replace("_deg", "_sd_deg") for c in ANGLE_COLUMNS]
    assert list(df.columns) == ["time_s", *ANGLE_COLUMNS, *sd, *HUMEROTHORACIC_COLUMNS]
    # the ISB angles are those of the frame's own shoulder angles, as the CSV writes them
    # (full precision here; empty plane and axial rotation near the vertical)
    want = humerothoracic_columns(df[list(ANGLE_COLUMNS)].to_numpy())
    for c in HUMEROTHORACIC_COLUMNS:
        np.testing.assert_array_equal(df[c].to_numpy(), want[c])
    truth = pd.read_csv(f"{SAMPLE}.truth.csv")
    k = df["time_s"] >= 3.0
    err = df.loc[k, list(ANGLE_COLUMNS)].to_numpy() - truth.loc[k, list(ANGLE_COLUMNS)].to_numpy()
    # the noise-only sample: well under a degree (no magnetometer in the sample: 0.8 bound,
    # see tests/test_tracker.py)
    assert np.sqrt((err ** 2).mean(axis=0)).max() < 0.8


def test_calibrate_then_track_with_objects_and_a_config_path():
    cal = armtrack.calibrate(f"{SAMPLE}.h5", f"{SAMPLE}.toml")
    assert cal.n_samples == 384  # 3 s at 128 Hz
    a = armtrack.track(f"{SAMPLE}.h5", f"{SAMPLE}.toml", cal)
    # the same as the in-memory pipeline with that calibration (no still-period updates,
    # since the calibration is given): equal to the last bit
    from armtrack.io.configfile import load_config
    from armtrack.io.opal import read_recording

    cfg = load_config(f"{SAMPLE}.toml")
    rec = read_recording(f"{SAMPLE}.h5", cfg.sensors.upper_arm.label, cfg.sensors.forearm.label)
    b = track_recording(rec, cfg, cal)
    assert np.array_equal(a[list(ANGLE_COLUMNS)].to_numpy(), b.angles_deg)


# a notebook user's mistakes: armtrack's own UsageError with one clear message, before any
# work (before: numpy's "cannot reshape", LAPACK's "SVD did not converge", a calibration
# read from stdin for calibration=0, a NaN pose calibrated into NaN mountings)
BAD_CALLS = {
    "three pose angles": (dict(initial_pose_deg=[1, 2, 3]), "initial_pose_deg must be five"),
    "a pose string": (dict(initial_pose_deg="0,0,0,0,0"), "got the string '0,0,0,0,0'"),
    "a NaN pose": (dict(initial_pose_deg=[np.nan, 0, 0, 0, 0]), "five finite numbers"),
    "an unknown engine": (dict(engine="fast"), "engine must be one of compiled, pinocchio"),
    "a still start in words": (dict(still_start_s="soon"), "still_start_s must be seconds"),
    "a still start as text": (dict(still_start_s="0.5"), "still_start_s must be seconds"),
    "a file descriptor": (dict(calibration=0), "calibration .* must be a path .* got int 0"),
}


@pytest.mark.parametrize("name", list(BAD_CALLS))
def test_api_mistakes_are_usage_errors(name):
    kw, pattern = BAD_CALLS[name]
    with pytest.raises(UsageError, match=pattern):
        armtrack.track(f"{SAMPLE}.h5", f"{SAMPLE}.toml", **kw)


def test_api_calibrate_refuses_a_nan_pose_and_takes_a_still_start():
    with pytest.raises(UsageError, match="five finite numbers"):
        armtrack.calibrate(f"{SAMPLE}.h5", f"{SAMPLE}.toml", [np.nan, 0, 0, 0, 0])
    with pytest.raises(UsageError, match="recording must be a path"):
        armtrack.calibrate(123, f"{SAMPLE}.toml")
    # still_start_s 0.0 is the file's first sample: the same calibration as without it
    a = armtrack.calibrate(f"{SAMPLE}.h5", f"{SAMPLE}.toml")
    b = armtrack.calibrate(f"{SAMPLE}.h5", f"{SAMPLE}.toml", still_start_s=0.0)
    assert a.to_dict()["sensors"] == b.to_dict()["sensors"]


def _interrupted_in_numba(*args, **kwargs):
    """What Ctrl-C inside the compiled filter raises: the KeyboardInterrupt wrapped in
    SystemErrors ('... returned a result with an exception set'), several deep."""
    try:
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as ki:
            raise SystemError("CPUDispatcher(<function _run_compiled>) returned a result "
                              "with an exception set") from ki
    except SystemError as inner:
        raise SystemError("returned a result with an exception set") from inner


def test_ctrl_c_during_track_is_a_keyboard_interrupt(monkeypatch):
    """Before: a notebook's Ctrl-C during armtrack.track came out as a SystemError (so a
    script's `except KeyboardInterrupt` did not catch it). A real bug stays a SystemError."""
    from armtrack import ukf

    monkeypatch.setattr(ukf, "_run_compiled", _interrupted_in_numba)
    with pytest.raises(KeyboardInterrupt) as info:
        armtrack.track(Path(f"{SAMPLE}.h5"), f"{SAMPLE}.toml")
    assert info.value.__cause__ is None and info.value.__suppress_context__
    with pytest.raises(KeyboardInterrupt):
        armtrack.track(f"{SAMPLE}.h5", f"{SAMPLE}.toml", smooth=True)

    def bug(*args, **kwargs):
        raise SystemError("a real one")

    monkeypatch.setattr(ukf, "_run_compiled", bug)
    with pytest.raises(SystemError, match="a real one"):
        armtrack.track(f"{SAMPLE}.h5", f"{SAMPLE}.toml")


def test_dir_lists_the_lazily_loaded_api():
    # tab completion in a notebook uses dir(); the API functions load on first use
    import armtrack

    assert {"track", "calibrate", "load_config", "__version__"} <= set(dir(armtrack))
    assert callable(armtrack.track) and callable(armtrack.load_config)


def test_the_api_warns_where_the_cli_does():
    """A still period far from the given pose (elbow said 90 deg, held straight) and a
    stretch without forearm readings come out as ArmtrackWarning (the CLI prints them);
    the plain run warns of nothing."""
    import dataclasses
    import warnings

    from armtrack.errors import ArmtrackWarning
    from armtrack.io.opal import read_recording
    from armtrack.recording import SensorData

    cfg = armtrack.load_config(f"{SAMPLE}.toml")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any warning fails the plain run
        armtrack.track(f"{SAMPLE}.h5", cfg)
    with pytest.warns(ArmtrackWarning, match=r"the forearm sensor's by \d+ deg"):
        armtrack.calibrate(f"{SAMPLE}.h5", cfg, [0, 0, 0, 90, 0])
    with pytest.warns(ArmtrackWarning, match=r"the forearm sensor's by \d+ deg"):
        armtrack.track(f"{SAMPLE}.h5", cfg, initial_pose_deg=[0, 0, 0, 90, 0])
    rec = read_recording(f"{SAMPLE}.h5", cfg.sensors.upper_arm.label,
                         cfg.sensors.forearm.label)
    s = rec.forearm
    acc, gyro = s.acc.copy(), s.gyro.copy()
    acc[640:704] = np.nan  # 64 samples = 0.50 s at 128 Hz, mid-recording
    gyro[640:704] = np.nan
    gappy = dataclasses.replace(rec, forearm=SensorData(s.label, s.sensor_id, acc, gyro, s.mag))
    with pytest.warns(ArmtrackWarning, match=r"64 sample\(s\) \(0\.50 s\) without a reading"):
        armtrack.track(gappy, cfg)


@pytest.mark.parametrize("extra", [[], ["--realign-at-start"]])
def test_the_api_takes_the_start_pose_from_an_optical_csv_as_the_cli_does(tmp_path, extra):
    # the README's recommended settings for a lab trial, from a notebook: the same angles as
    # `track --calibration ... --initial-pose-from OPTICAL.csv --smooth [--realign-at-start]`
    # (the CSV's %.6f rounding: 5e-7 deg; 1e-6 allowed)
    from click.testing import CliRunner

    from armtrack.cli import main

    stem = SAMPLE.parent / "real_elbow_flexion"
    cal = SAMPLE.parent / "real_session_landmarks.calib.json"
    df = armtrack.track(f"{stem}.h5", f"{stem}.toml", cal,
                        initial_pose_from=f"{stem}.optical.csv", smooth=True,
                        realign_at_start=bool(extra))
    out = tmp_path / "a.csv"
    r = CliRunner().invoke(main, ["track", f"{stem}.h5", "-c", f"{stem}.toml", "--calibration",
                                  str(cal), "--initial-pose-from", f"{stem}.optical.csv",
                                  "--smooth", "-o", str(out), "--no-progress", *extra],
                           env={"NO_COLOR": "1", "COLUMNS": "120"})
    assert r.exit_code == 0, r.output
    cli = pd.read_csv(out)
    np.testing.assert_allclose(df[list(ANGLE_COLUMNS)].to_numpy(),
                               cli[list(ANGLE_COLUMNS)].to_numpy(), rtol=0, atol=1e-6)


def test_the_api_start_pose_options_are_checked():
    stem = SAMPLE.parent / "real_elbow_flexion"
    with pytest.raises(UsageError, match="either initial_pose_deg or initial_pose_from"):
        armtrack.track(f"{stem}.h5", f"{stem}.toml", initial_pose_deg=[0, 0, 0, 0, 0],
                       initial_pose_from=f"{stem}.optical.csv")
    with pytest.raises(UsageError, match="realign_at_start needs a calibration"):
        armtrack.track(f"{stem}.h5", f"{stem}.toml", realign_at_start=True)
    with pytest.raises(UsageError, match="realign_at_start needs the start pose measured"):
        armtrack.track(f"{stem}.h5", f"{stem}.toml",
                       SAMPLE.parent / "real_session_landmarks.calib.json",
                       initial_pose_from="gravity", realign_at_start=True)
    # calibrate on a pose from gravity, as `calibrate --initial-pose-from gravity`: the elbow
    # sample holds its arm straight down (elbow within 5 deg of 0)
    cal = armtrack.calibrate(f"{SAMPLE}.h5", f"{SAMPLE}.toml", initial_pose_from="gravity")
    assert abs(cal.initial_pose_deg[3]) < 5.0  # the elbow sample starts straight
