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


# --------------------------------------------------------------------------- built in Python


def _recording():
    from armtrack.io.opal import read_recording

    cfg = armtrack.load_config(f"{SAMPLE}.toml")
    return cfg, read_recording(f"{SAMPLE}.h5", cfg.sensors.upper_arm.label,
                               cfg.sensors.forearm.label)


def test_a_config_changed_in_python_is_checked_as_a_file_is():
    """Config.replace and a Config handed to track() get the checks a TOML file gets: the
    other arm's built-in geometry with a changed side (before: 67 deg of abduction error,
    no word), bad values, unknown keys; a dict changes only the keys it names."""
    import dataclasses

    from armtrack.config import default_config
    from armtrack.errors import ConfigError

    right = default_config("right")
    s = right.sensors
    with pytest.raises(ConfigError, match=r"arm.side changed from \"right\" to \"left\", but "
                       r"'arm.pronation_axis' is still the right arm's built-in value: start "
                       r"from default_config\(\"left\"\)"):
        right.replace(arm=dataclasses.replace(right.arm, side="left"),
                      sensors=dataclasses.replace(
                          s, upper_arm=dataclasses.replace(s.upper_arm, label="Left Upper Arm"),
                          forearm=dataclasses.replace(s.forearm, label="Left Wrist")))
    with pytest.raises(ConfigError, match=r"'arm.upper_arm_length' must be a number, got '0.3'"):
        right.replace(arm=dataclasses.replace(right.arm, upper_arm_length="0.3"))
    with pytest.raises(ConfigError, match=r"'filter.process_noise_var' must be > 0"):
        right.replace(filter={"process_noise_var": -1})
    with pytest.raises(ConfigError, match=r"'calibration.self_calibration' must be one of"):
        right.replace(calibration={"self_calibration": "maybe"})
    with pytest.raises(ConfigError, match=r"unknown key 'arm.sde'"):
        right.replace(arm={"sde": "left"})
    with pytest.raises(ConfigError, match=r"unknown section\(s\) 'filters'"):
        right.replace(filters={})
    longer = right.replace(arm={"upper_arm_length": 0.32})
    assert longer.arm.upper_arm_length == 0.32
    assert dataclasses.replace(longer.arm, upper_arm_length=0.30) == right.arm  # nothing else
    # dataclasses.replace on the Config itself skips Config.replace: track() checks it
    bad = dataclasses.replace(right, arm=dataclasses.replace(right.arm, upper_arm_length=-0.3))
    with pytest.raises(ConfigError, match=r"'arm.upper_arm_length' must be > 0, got -0.3"):
        armtrack.track(f"{SAMPLE}.h5", bad)
    # every shipped config survives the round trip unchanged (the check changes no value)
    from armtrack.config import checked_config

    root = SAMPLE.parents[1]
    for f in [*root.glob("configs/*.toml"), *root.glob("data-samples/*.toml")]:
        if f.name == "markers.toml":  # an optical marker config, not an armtrack one
            continue
        cfg = armtrack.load_config(f)
        assert checked_config(cfg.to_dict(), cfg.source) == cfg, f


def test_a_recording_built_from_arrays_is_checked():
    """What a notebook builds by hand is checked as the file reader's data are: shapes,
    time in seconds, a sample rate that is the data's, inf; one InputError line each
    (before: numpy errors from deep inside, or silently wrong angles)."""
    import dataclasses

    from armtrack.errors import InputError
    from armtrack.recording import SensorData

    cfg, rec = _recording()
    s = rec.forearm

    def with_forearm(**kw):
        return dataclasses.replace(rec, forearm=SensorData(
            s.label, s.sensor_id, kw.get("acc", s.acc), kw.get("gyro", s.gyro), s.mag))

    n = len(rec)
    cases = [
        (with_forearm(acc=s.acc.T), rf"the forearm acc has shape \(3, {n}\), expected "
                                    rf"\({n}, 3\): one row per time_s sample, time first"),
        (with_forearm(acc=s.acc[:-5]), rf"the forearm acc has shape \({n - 5}, 3\)"),
        (with_forearm(acc=s.acc.tolist()), None),  # a list of rows is fine
        (dataclasses.replace(rec, time_s=rec.time_s * 1000), r"does not match the spacing of "
                                                             r"time_s .*give time_s in seconds"),
        (dataclasses.replace(rec, fs=0.0, dt=None), r"fs must be a positive finite number"),
        (dataclasses.replace(rec, dt=float("nan")), r"dt must be a positive finite number"),
        (dataclasses.replace(rec, fs=100.0, dt=None), r"the sample period dt = 0.01 s \(fs 100 "
                                                      r"Hz\) does not match"),
    ]
    gyro = s.gyro.copy()
    gyro[700, 1] = np.inf
    cases.append((with_forearm(gyro=gyro), r"the forearm gyro holds inf at sample 700: mark "
                                           r"missing samples with NaN"))
    for bad, message in cases:
        if message is None:
            from armtrack.recording import checked_recording

            assert isinstance(checked_recording(bad).forearm.acc, np.ndarray)
            continue
        with pytest.raises(InputError, match=message):
            armtrack.track(bad, cfg)
    with pytest.raises(UsageError, match=r"recording must be a path \(str or pathlib.Path\) "
                                         r"or an armtrack Recording"):
        armtrack.track(pd.DataFrame({"a": [1]}), cfg)
    with pytest.raises(UsageError, match=r"recording must be an armtrack Recording"):
        track_recording(f"{SAMPLE}.h5", cfg)


def test_argument_mistakes_are_found_before_any_file_is_read():
    """A wrong argument is named first, even with a recording that does not exist; flags
    must be booleans (the string "no" would switch an option on)."""
    missing = "/nonexistent/rec.h5"
    with pytest.raises(UsageError, match="either initial_pose_deg or initial_pose_from"):
        armtrack.track(missing, initial_pose_deg=[0] * 5, initial_pose_from="x.csv")
    with pytest.raises(UsageError, match=r"initial_pose_from \(an optical CSV path or "
                                         r"'gravity'\) must be a path"):
        armtrack.track(missing, initial_pose_from=5)
    with pytest.raises(UsageError, match="realign_at_start needs a calibration"):
        armtrack.track(missing, realign_at_start=True)
    with pytest.raises(UsageError, match=r"smooth must be True or False, got 'no'"):
        armtrack.track(missing, smooth="no")
    with pytest.raises(UsageError, match=r"realign_at_start must be True or False"):
        armtrack.track(missing, realign_at_start="false")
    with pytest.raises(UsageError, match=r"progress must be a function"):
        armtrack.track_full(missing, progress=5)
    with pytest.raises(UsageError, match="either initial_pose_deg or initial_pose_from"):
        armtrack.calibrate(missing, initial_pose_deg=[0] * 5, initial_pose_from="gravity")


def test_the_api_gives_the_clis_warnings_and_hints(tmp_path):
    """A start pose outside the range of motion, a magnetometer that reads zeros and a
    moving start come out as in the CLI; warnings name the caller's line (this file), not
    armtrack's."""
    import dataclasses
    import warnings

    from armtrack.errors import ArmtrackWarning, CalibrationError
    from armtrack.recording import SensorData

    cfg, rec = _recording()
    def rom_warnings(**kw):
        """The range-of-motion warnings of one run (the pose also turns the forearm's tilt:
        that warning is test_the_api_warns_where_the_cli_does's)."""
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            armtrack.track(rec, **kw)
        return [x for x in w if "range of motion" in str(x.message)]

    w = rom_warnings(config=cfg, initial_pose_deg=[0, 0, 0, 200, 0])
    assert [str(x.message) for x in w] == [
        "initial_pose_deg: elbow_flexion_deg 200 is outside the range of motion [-10, 160] "
        "deg ([filter] rom_min_deg / rom_max_deg); the filter holds it at the limit"]
    assert w[0].category is ArmtrackWarning and w[0].filename == __file__
    # the config's own pose, where no pose is given
    w = rom_warnings(config=cfg.replace(calibration={"initial_pose_deg": [0, 0, 0, 170, 0]}))
    assert len(w) == 1 and str(w[0].message).startswith(
        f"{cfg.source}: [calibration] initial_pose_deg: elbow_flexion_deg 170 is outside")
    # an upper-arm magnetometer that reads all zeros (the sample has none: give it one)
    n = len(rec)
    zeros = SensorData(rec.upper_arm.label, rec.upper_arm.sensor_id, rec.upper_arm.acc,
                       rec.upper_arm.gyro, np.zeros((n, 3)))
    dead = dataclasses.replace(rec, upper_arm=zeros)
    with pytest.warns(ArmtrackWarning, match=r"magnetometers not used: the upper arm "
                                             r"magnetometer gives no field") as w:
        armtrack.track(dead, cfg)
    assert all(x.filename == __file__ for x in w)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # switched off: no warning
        armtrack.track(dead, cfg.replace(filter={"use_magnetometer": False}))
    # a start that moves: where the first still period is, and the API's way to use it
    from test_still_start import mid_still_sim

    from armtrack.config import default_config

    with pytest.raises(CalibrationError, match=r"; the first still period starts at [\d.]+ s "
                                               r"\(still_start_s=\"auto\" uses it\)"):
        armtrack.track(mid_still_sim().recording(), default_config())
    with pytest.raises(CalibrationError, match=r"holds no still period of 3 s anywhere"):
        armtrack.track(rec.slice(450, n), cfg)  # the sample moves from 3.5 s to its end


def test_streaming_blocks_are_checked_and_an_empty_block_is_nothing():
    """A live reader's empty read returns no rows (before: IndexError); blocks of another
    shape, a DataFrame of other columns and a dt in ms are UsageErrors."""
    from armtrack.tracker import StreamingTracker

    cfg, rec = _recording()
    cal = armtrack.calibrate(rec, cfg)
    Z = rec.imu_matrix()
    st = StreamingTracker(cfg, cal, rec.dt)
    a, s = st.process(Z[:0])
    assert a.shape == (0, 5) and s.shape == (0, 5)
    a, _ = st.process(Z[:100])
    assert a.shape == (100, 5)
    whole = track_recording(rec, cfg, cal).angles_deg
    st2 = StreamingTracker(cfg, cal, rec.dt)
    parts = [st2.process(Z[i:i + 300])[0] for i in range(0, len(Z), 300)] + \
        [st2.process(Z[:0])[0], st2.flush()[0]]
    # the same as one run (the self-calibration is the whole-recording path's only extra:
    # off in this comparison's calibration, which track_recording was given)
    np.testing.assert_allclose(np.vstack(parts), whole, rtol=0, atol=1e-9)
    with pytest.raises(UsageError, match=r"imu must be \(n, 12\).*got shape \(10, 6\)"):
        st.process(Z[:10, :6])
    with pytest.raises(UsageError, match=r"imu must be \(n, 12\).*got shape \(12,\)"):
        st.process(Z[0])
    with pytest.raises(UsageError, match=r"mag has 5 rows, imu 10"):
        st.process(Z[:10], mag=np.zeros((5, 6)))
    with pytest.raises(UsageError, match=r"dt must be the sample period in seconds"):
        StreamingTracker(cfg, cal, 1000 * rec.dt)
    with pytest.raises(UsageError, match=r"dt must be the sample period in seconds"):
        StreamingTracker(cfg, cal, 0.0)


def test_calibrations_compare_by_value_and_are_read_only():
    _, rec = _recording()
    cfg = armtrack.load_config(f"{SAMPLE}.toml")
    a, b = armtrack.calibrate(rec, cfg), armtrack.calibrate(rec, cfg)
    assert a == b and a is not b  # before: "truth value of an array is ambiguous"
    assert a != armtrack.calibrate(rec, cfg, [0, 5, 0, 0, 0])
    with pytest.raises(ValueError, match="read-only"):
        a.upper_arm.gyro_bias[0] = 1.0


def test_other_wrong_types_are_the_projects_errors():
    """load_config with a number or a dict, compare with an array or a text option, and
    simulate with a config path (which track accepts)."""
    import warnings

    from armtrack.compare import compare
    from armtrack.config import default_config
    from armtrack.errors import ConfigError
    from armtrack.simulate import simulate

    for bad in (5, {"arm": {"side": "left"}}):
        with pytest.raises(ConfigError, match="load_config takes the path of a TOML file"):
            armtrack.load_config(bad)
    t = np.arange(200) / 60.0
    df = pd.DataFrame({"time_s": t, **{c: np.sin(t + k) for k, c in enumerate(ANGLE_COLUMNS)}})
    with pytest.raises(UsageError, match=r"optical must be a pandas DataFrame"):
        compare(df, df.to_numpy())
    with pytest.raises(UsageError, match=r"skip_s \(--skip-s\) must be a number, got '3'"):
        compare(df, df, skip_s="3")
    # a reference angle without a single number: no numpy "All-NaN slice" warning leaks
    gone = df.assign(**{ANGLE_COLUMNS[4]: np.nan})
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        res = compare(gone, df, skip_s=0.0)
    assert res.angles[ANGLE_COLUMNS[4]].n == 0 and res.angles[ANGLE_COLUMNS[0]].n == 200
    root = SAMPLE.parents[1]
    a = simulate("still", str(root / "configs" / "left.toml"), duration_s=4.0, seed=1)
    b = simulate("still", default_config("left"), duration_s=4.0, seed=1)
    np.testing.assert_array_equal(a.recording().imu_matrix(), b.recording().imu_matrix())
    with pytest.raises(UsageError, match="config must be a Config, a TOML path or None"):
        simulate("still", 5, duration_s=4.0)
