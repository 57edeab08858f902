"""A corpus of bad recordings and configs: each is refused cleanly.

``armtrack track`` answers every case with exit code 2, exactly one line on stderr that
starts with "armtrack: error:" and names the file at fault, and no output file at all;
``armtrack batch`` turns each into a failed row and carries on. A hypothesis test feeds
random corruptions of a valid file to the streaming reader: only project exceptions come out.
"""

from __future__ import annotations

import builtins
import json
import re
import shutil
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
import pytest
from _helpers import corrupt, corruption, one_error_line
from _recordings import make_recording, make_sensors
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from armtrack.cli import main
from armtrack.errors import ArmtrackError
from armtrack.io.opal import RawSensor, open_recording, read_recording, write_opal

ENV = {"NO_COLOR": "1", "COLUMNS": "120"}
UA_G, FA_G = "Sensors/XI-000101", "Sensors/XI-000102"  # the groups _recordings writes
SECONDS = 8.0  # s per corpus recording: 1024 samples at 128 Hz, 3 s still period


@dataclass
class Case:
    recording: Path
    named: Path  # the file the message must name
    config: Path | None = None  # -c (in batch: copied beside the recording as NAME.toml)
    calibration: Path | None = None  # --calibration (track only)
    unreadable: bool = False  # simulate a refused open() (track only: in-process)
    pattern: str = ""  # what the message must say


def good(d: Path, name: str = "rec.h5", seconds: float = SECONDS, **kw) -> Path:
    return make_recording(d / name, seconds, seed=7, **kw)


def edit(path: Path, fn) -> Path:
    with h5py.File(path, "r+") as f:
        fn(f)
    return path


def replace(f: h5py.File, name: str, data) -> None:
    attrs = dict(f[name].attrs)
    del f[name]
    f[name] = data
    f[name].attrs.update(attrs)


def edited(d: Path, name: str, dataset: str, fn) -> Path:
    """A good recording with one dataset changed by fn(array) -> array."""
    p = good(d, name)
    return edit(p, lambda f: replace(f, dataset, fn(f[dataset][()])))


def b_truncated(d):
    p = good(d, "truncated.h5")
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
    return Case(p, p, pattern="truncated or corrupt")


def b_not_hdf5(d):
    p = d / "notes.h5"
    p.write_text("time,acc_x\n0,9.81\n")
    return Case(p, p, pattern="not an HDF5 file")


def b_empty_file(d):
    p = d / "empty.h5"
    p.write_bytes(b"")
    return Case(p, p, pattern=r"empty \(0 bytes\)")


def b_empty_sensor(d):
    p = good(d, "empty_sensor.h5")

    def fn(f):
        for ds in ("Accelerometer", "Gyroscope"):
            replace(f, f"{UA_G}/{ds}", np.zeros((0, 3)))
        replace(f, f"{UA_G}/Time", np.zeros(0, np.uint64))
    return Case(edit(p, fn), p, pattern=r"Time is empty \(0 samples\)")


def b_missing_label(d):
    p = edit(good(d, "missing_label.h5"), lambda f: f[f"{FA_G}/Configuration"].attrs.__setitem__(
        "Label 0", np.bytes_(b"Left Ankle")))
    return Case(p, p, pattern=r"no sensor labelled 'Right Wrist'; labels found")


def b_duplicate_labels(d):
    (ua, fa), _, _ = make_sensors(SECONDS, seed=7)
    third = RawSensor("XI-000103", "right wrist", fa.fs, fa.time_us, fa.acc, fa.gyro)
    p = d / "duplicate_labels.h5"
    write_opal(p, [ua, fa, third])  # two sensors carry the forearm's label
    return Case(p, p, pattern=r"duplicate label 'Right Wrist': sensors 'XI-000102', "
                              r"'XI-000103' all carry it")


def b_nan_run(d):
    def fn(a):
        a[400:420, 1] = np.nan  # a 20-sample run of NaN
        return a
    p = edited(d, "nan_run.h5", f"{UA_G}/Accelerometer", fn)
    return Case(p, p, pattern=r"Accelerometer has 20 NaN/inf sample\(s\), first at sample 400")


def b_inf_run(d):
    def fn(a):
        a[700:705, 2] = np.inf
        return a
    p = edited(d, "inf_run.h5", f"{FA_G}/Gyroscope", fn)
    return Case(p, p, pattern=r"Gyroscope has 5 NaN/inf sample\(s\), first at sample 700")


def b_time_backwards(d):
    def fn(t):
        t[500] = t[498]
        return t
    p = edited(d, "backwards.h5", f"{FA_G}/Time", fn)
    return Case(p, p, pattern="time stamp goes backwards at sample 500")


def b_time_repeated(d):
    def fn(t):
        t[300] = t[299]
        return t
    p = edited(d, "repeated.h5", f"{UA_G}/Time", fn)
    return Case(p, p, pattern="time stamp repeats at sample 300")


def b_never_overlap(d):
    (ua, fa), _, _ = make_sensors(SECONDS, seed=7)
    late = (fa.time_us + np.uint64(20_000_000)).astype(np.uint64)  # 20 s later
    p = d / "no_overlap.h5"
    write_opal(p, [ua, RawSensor(fa.sensor_id, fa.label, fa.fs, late, fa.acc, fa.gyro)])
    return Case(p, p, pattern=r"never overlap in time: upper arm 'Right Upper Arm' covers "
                              r"0\.000-7\.992 s, forearm 'Right Wrist' covers 20\.000-27\.992 s")


def b_shorter_than_still(d):
    p = good(d, "short.h5", seconds=2.0)
    return Case(p, p, pattern=r"holds 2\.00 s from the still period's start, shorter than the "
                              r"3 s still period")


def b_moving_still(d):
    p = good(d, "moving.h5", still_s=0.0)  # the arm moves from the first sample
    return Case(p, p, pattern=r"moved in the still period \(0\.00-3\.00 s\)")


def b_saturated_gyro(d):
    def fn(g):
        k = np.arange(500, 620)  # a fast burst: 40 rad/s peak, clipped at 2000 deg/s
        g[k, 2] += 40.0 * np.sin(np.pi * (k - 500) / 120.0)
        return np.clip(g, -34.9, 34.9)
    p = edited(d, "saturated.h5", f"{FA_G}/Gyroscope", fn)
    return Case(p, p, pattern=r"gyroscope of sensor 'Right Wrist' \(XI-000102\) saturated at "
                              r"±34\.9 rad/s .* for 39 samples from t = 4\.219 s")


def b_wrong_units(d):
    p = edit(good(d, "units.h5"), lambda f: f[f"{UA_G}/Gyroscope"].attrs.__setitem__(
        "Units", np.bytes_(b"rpm")))
    return Case(p, p, pattern=r"Gyroscope has Units 'rpm'; expected rad/s, deg/s")


def b_time_in_ms(d):
    p = edited(d, "time_ms.h5", f"{UA_G}/Time", lambda t: t // 1000)
    edit(p, lambda f: replace(f, f"{FA_G}/Time", f[f"{FA_G}/Time"][()] // 1000))
    return Case(p, p, pattern=r"Sample Rate is 128 Hz; expected Time in µs")


def b_missing_gyroscope(d):
    p = edit(good(d, "no_gyro.h5"), lambda f: f.__delitem__(f"{FA_G}/Gyroscope"))
    return Case(p, p, pattern=r"has no /Sensors/XI-000102/Gyroscope dataset")


def b_dead_gyroscope(d):
    # every forearm gyroscope sample exactly 0 (a dead channel) while the arm moves: before,
    # tracked "ok" with elbow errors of tens of degrees and no warning
    p = edited(d, "dead_gyro.h5", f"{FA_G}/Gyroscope", np.zeros_like)
    return Case(p, p, pattern=r"the forearm gyroscope \('Right Wrist', XI-000102\) is "
                              r"constant on its x, y and z axes \(x = 0, y = 0, z = 0 rad/s")


def b_stuck_accelerometer_axis(d):
    def fn(a):
        a[:, 1] = 4.2  # a broken axis: one value throughout
        return a
    p = edited(d, "stuck_axis.h5", f"{UA_G}/Accelerometer", fn)
    return Case(p, p, pattern=r"the upper-arm accelerometer \('Right Upper Arm', XI-000101\) "
                              r"is constant on its y axis \(y = 4\.2 m/s\^2, peak-to-peak 0\)")


def b_rates_differ(d):
    p = edit(good(d, "rates.h5"), lambda f: f[f"{FA_G}/Configuration"].attrs.__setitem__(
        "Sample Rate", np.float64(100.0)))
    return Case(p, p, pattern=r"records at 128 Hz but the forearm sensor 'Right Wrist' at 100")


def b_unreadable(d):
    p = good(d, "unreadable.h5")
    return Case(p, p, unreadable=True, pattern=r"cannot read the file \(.*Permission denied")


def b_config_unknown_key(d):
    c = d / "unknown_key.toml"
    c.write_text("[arm]\nside = \"right\"\nupper_arm_lenght = 0.31\n")
    return Case(good(d, "unknown_key.h5"), c, config=c,
                pattern=r"unknown key 'arm.upper_arm_lenght'")


def b_config_not_rotation(d):
    c = d / "mounting.toml"
    c.write_text("[sensors.forearm]\nmounting = [[0, 1, 0], [-1, 0, 0], [0, 0, 2]]\n")
    return Case(good(d, "mounting.h5"), c, config=c,
                pattern=r"'sensors\.forearm\.mounting' is not a proper rotation")


def b_config_syntax(d):
    c = d / "syntax.toml"
    c.write_text("[arm\nside = right\n")
    return Case(good(d, "syntax.h5"), c, config=c, pattern="TOML syntax error")


def b_config_bad_length(d):
    c = d / "length.toml"
    c.write_text("[arm]\nforearm_length = -0.26\n")
    return Case(good(d, "length.h5"), c, config=c, pattern=r"'arm\.forearm_length' must be > 0")


def b_calibration_not_json(d):
    c = d / "calib.json"
    c.write_text("{ not json")
    return Case(good(d, "calib.h5"), c, calibration=c, pattern="cannot read the calibration")


BUILDERS = {name[2:]: fn for name, fn in sorted(globals().items()) if name.startswith("b_")}


def test_the_corpus_is_large_enough():
    assert len(BUILDERS) >= 15  # the issue asks for at least 15 kinds
    assert len(BUILDERS) == 26


@pytest.mark.parametrize("kind", list(BUILDERS))
def test_track_refuses_cleanly(tmp_path, kind, monkeypatch):
    src = tmp_path / "in"
    src.mkdir()
    case = BUILDERS[kind](src)
    out_dir = tmp_path / "out"
    args = ["track", str(case.recording), "-o", str(out_dir / "rec.angles.csv")]
    if case.config:
        args += ["-c", str(case.config)]
    if case.calibration:
        args += ["--calibration", str(case.calibration)]
    if case.unreadable:  # root reads any file: simulate the refusal of open()
        real_open = builtins.open

        def refusing_open(file, *a, **kw):
            if str(file) == str(case.recording):
                raise PermissionError(13, "Permission denied", str(file))
            return real_open(file, *a, **kw)
        monkeypatch.setattr(builtins, "open", refusing_open)
    result = CliRunner().invoke(main, args, env=ENV)
    assert result.exit_code == 2, (result.output, result.stderr, result.exception)
    lines = result.stderr.splitlines()
    assert len(lines) == 1, lines  # exactly one line, no traceback
    assert lines[0].startswith(f"armtrack: error: {case.named}: "), lines[0]
    assert re.search(case.pattern, lines[0]), lines[0]
    assert not out_dir.exists()  # nothing written, not even the folder


def test_batch_turns_every_bad_input_into_a_failed_row(tmp_path):
    src = tmp_path / "study"
    src.mkdir()
    expected = {}
    for build in BUILDERS.values():
        case = build(src)
        if case.unreadable or case.calibration:
            # track-only cases (no --calibration in batch; the refusal is in-process): their
            # recordings are good ones
            case.recording.unlink()
            continue
        if case.config:  # the bad config becomes the recording's own NAME.toml
            shutil.move(case.config, case.recording.with_suffix(".toml"))
        expected[case.recording.name] = case.pattern.replace(
            str(case.config) if case.config else "\0", "")
    good(src, "fine.h5")
    out = tmp_path / "out"
    result = CliRunner().invoke(main, ["batch", str(src), "-o", str(out), "--jobs", "2"],
                                env=ENV)
    assert result.exit_code == 1, result.output + result.stderr  # some failed
    summary = json.loads((out / "batch-summary.json").read_text())
    rows = {r["recording"]: r for r in summary["recordings"]}
    assert summary["counts"] == {"ok": 1, "skipped": 0, "failed": len(expected),
                                 "total": len(expected) + 1}
    assert rows["fine.h5"]["status"] == "ok" and rows["fine.h5"]["n_samples"] == 1024
    for name, pattern in expected.items():
        row = rows[name]
        assert row["status"] == "failed" and "\n" not in row["error"]
        assert re.search(pattern, row["error"]), (name, row["error"])
        assert not (out / name.replace(".h5", ".angles.csv")).exists()
    assert len(expected) >= 20
    # the log has one line per recording, FAILED ones with their message
    assert sum(" FAILED  " in line for line in result.output.splitlines()) == len(expected)


# --------------------------------------------------------------------------- fuzzing


@pytest.fixture(scope="module")
def valid_bytes(tmp_path_factory) -> bytes:
    return good(tmp_path_factory.mktemp("fuzz"), seconds=4.0).read_bytes()


@settings(max_examples=60, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(ops=st.lists(corruption, min_size=1, max_size=4))
def test_random_corruptions_raise_only_project_errors(tmp_path, valid_bytes, ops):
    data = corrupt(valid_bytes, ops)
    path = tmp_path / "fuzz.h5"
    path.write_bytes(data)
    try:
        with open_recording(path, "Right Upper Arm", "Right Wrist") as stream:
            blocks = list(stream.blocks(100))
        whole = read_recording(path, "Right Upper Arm", "Right Wrist")
    except ArmtrackError as exc:
        assert "\n" not in str(exc) and str(path) in str(exc)
    else:  # readable despite the damage: the blocks still make up the whole recording
        got = np.concatenate([b.upper_arm.gyro for b in blocks])
        assert np.array_equal(got, whole.upper_arm.gyro, equal_nan=True)


# a calibration JSON edited by hand or damaged: each edit must be refused with one line
# naming the key, before anything is tracked (before, the first crashed with a traceback
# and the others were tracked into silently wrong angles: a NaN bias gave 44 deg peaks)
CALIBRATION_EDITS = {
    "three pose angles": (lambda d: d.update(initial_pose_deg=[0, 0, 0]),
                          r"'initial_pose_deg' is \[0, 0, 0\]; expected five finite angles"),
    "NaN gyro bias": (lambda d: d["sensors"]["upper_arm"].update(
        gyro_bias_rad_s=[float("nan"), 0.0, 0.0]),
        r"'sensors\.upper_arm\.gyro_bias_rad_s' is \[nan, 0\.0, 0\.0\]; expected three"),
    "not a rotation": (lambda d: d["sensors"]["forearm"]["mounting"][0].__setitem__(0, 5.0),
                       r"'sensors\.forearm\.mounting' is not a rotation matrix"),
    "a mirror": (lambda d: d["sensors"]["forearm"].update(
        mounting=[[-1, 0, 0], [0, 1, 0], [0, 0, 1]]),
        r"'sensors\.forearm\.mounting' is not a rotation matrix"),
    "future format": (lambda d: d.update(format_version=99),
                      r"'format_version' is 99; this armtrack reads calibration format 1\.\.1"),
    "negative duration": (lambda d: d["still_period"].update(duration_s=-1),
                          r"'still_period\.duration_s' is -1; expected a finite number"),
    "a string for the mean field": (lambda d: d["sensors"]["upper_arm"].update(
        mag_mean_ut="north"), r"'sensors\.upper_arm\.mag_mean_ut' is 'north'"),
}


@pytest.mark.parametrize("edit_name", list(CALIBRATION_EDITS))
def test_a_damaged_calibration_is_refused(tmp_path, edit_name):
    rec = good(tmp_path)
    cal = tmp_path / "cal.json"
    r = CliRunner().invoke(main, ["calibrate", str(rec), "-o", str(cal)], env=ENV)
    assert r.exit_code == 0, r.output
    d = json.loads(cal.read_text())
    fn, pattern = CALIBRATION_EDITS[edit_name]
    fn(d)
    cal.write_text(json.dumps(d))
    out = tmp_path / "out" / "rec.angles.csv"
    result = CliRunner().invoke(main, ["track", str(rec), "--calibration", str(cal), "-o",
                                       str(out)], env=ENV)
    assert result.exit_code == 2, (result.output, result.stderr)
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"armtrack: error: {cal}: "), lines
    assert re.search(pattern, lines[0]), lines[0]
    assert lines[0].endswith("recreate it with 'armtrack calibrate'")
    assert not out.parent.exists()


def test_the_deg_per_s_hint_only_where_the_accelerometer_was_still(tmp_path):
    """A moving still period: the deg/s hint is for a gyroscope whose readings are 57x too
    large while the sensor sat still (the accelerometers say so), not for a real movement
    (following it would corrupt correct data)."""
    rec = good(tmp_path, "degs.h5")
    with h5py.File(rec, "r+") as f:  # the upper-arm gyro written in deg/s
        replace(f, f"{UA_G}/Gyroscope", np.rad2deg(f[f"{UA_G}/Gyroscope"][()]))
    line = one_error_line(CliRunner().invoke(main, ["calibrate", str(rec), "-o",
                                                    str(tmp_path / "c.json")], env=ENV))
    assert "suggests a gyroscope in deg/s" in line
    sensors, _, _ = make_sensors(seconds=SECONDS, still_s=0.0)  # moves from the first sample
    moving = tmp_path / "moving.h5"
    write_opal(moving, sensors)
    line = one_error_line(CliRunner().invoke(main, ["calibrate", str(moving), "-o",
                                                    str(tmp_path / "m.json")], env=ENV))
    assert "moved in the still period" in line and "deg/s, not rad/s" not in line
