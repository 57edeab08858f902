"""`armtrack info`: what a recording holds and whether it can be tracked as it is."""

from __future__ import annotations

import json

import numpy as np
from _helpers import ENV, one_error_line
from _recordings import make_recording, make_sensors
from click.testing import CliRunner
from test_still_start import mid_still_sim

from armtrack.calibration import find_still_start
from armtrack.cli import main
from armtrack.config import default_config
from armtrack.info import describe_recording
from armtrack.io.opal import RawSensor, read_recording, write_opal
from armtrack.simulate import write_simulation
from armtrack.tracker import still_blocks


def _info(*args: str):
    return CliRunner(env=ENV).invoke(main, ["info", *args])


def _json(*args: str) -> list[dict]:
    res = CliRunner(env=ENV).invoke(main, ["info", "--json", *args])
    return res, json.loads(res.stdout)


def test_a_recording_ready_to_track(tmp_path):
    """Every figure is the file's own: 20 s at 128 Hz written as 2560 samples from the
    epoch stamp T0_US, so the span is 0 to 2559/128 s on the file's clock, duration
    2560 samples x (1/128 s); no magnetometer, no trunk sensor in this file."""
    rec = make_recording(tmp_path / "rec.h5", seconds=20.0)
    res = _info(str(rec))
    assert res.exit_code == 0, res.output
    out = res.stdout
    assert "Opal format 5, 2 sensors; config: the defaults" in out
    assert f"0.00-{2559 / 128:.2f}" in out
    assert "arm sensors: 20.00 s from 0.00 s, 2560 samples at 128 Hz; no gaps" in out
    assert "magnetometers: upper arm no, forearm no" in out
    assert "still period (first 3 s): still" in out
    assert out.rstrip().endswith("ready to track")
    res, (d,) = _json(str(rec))
    assert res.exit_code == 0
    assert d["ok"] is True and d["problem"] is None and d["still_period"]["still"] is True
    assert [s["role"] for s in d["sensors"]] == ["upper_arm", "forearm"]
    assert [s["samples"] for s in d["sensors"]] == [2560, 2560]
    assert d["arm_sensors"]["samples"] == 2560
    # 2560 x the sample period measured from stamps rounded to whole µs, printed to the µs
    assert d["arm_sensors"]["duration_s"] == 20.0


def test_a_moving_start_names_the_first_still_period(tmp_path):
    """The simulation moves for 6 s and holds still from 6 s to 10 s: info must say the
    start is not still, give the index find_still_start finds (the same function track
    --still-start-s auto uses, so the two agree to the sample), and exit 2 with one line."""
    files = write_simulation(mid_still_sim(), tmp_path / "mid", magnetometer=False)
    h5 = tmp_path / "mid.h5"
    assert h5 in files.values()
    cfg = default_config("right")
    rec = read_recording(h5, cfg.sensors.upper_arm.label, cfg.sensors.forearm.label)
    n_need = int(round(cfg.calibration.duration_s / rec.dt))
    i0 = find_still_start(still_blocks([rec]), n_need, cfg, guard=int(round(0.25 / rec.dt)))
    expected = float(rec.time_s[i0])
    assert 6.0 <= expected <= 6.5  # the hold, after the 0.25 s guard
    res = _info(str(h5))
    line = one_error_line(res)
    assert str(h5) in line and "the start is not still" in line
    assert f"--still-start-s auto (the first still period starts at {expected:.2f} s)" in line
    assert "not still: the upper_arm sensor moved" in res.stdout \
        or "not still: the forearm sensor moved" in res.stdout
    info = describe_recording(h5, cfg)
    assert info.still is False and info.problem is None
    assert abs(info.first_still_s - expected) < 1e-9


def test_gaps_trunk_and_magnetometers_are_reported(tmp_path):
    """A forearm sensor that misses 40 samples (more than the 5 bridged) and a trunk
    sensor: the gap is counted as 40 samples left to the prediction, and the trunk and
    magnetometer lines say what the file has."""
    sensors, _, _ = make_sensors(seconds=12.0)
    ua, fa = sensors
    keep = np.ones(len(fa.time_us), bool)
    keep[800:840] = False
    rng = np.random.default_rng(3)
    mag = rng.normal(size=(len(ua.time_us), 3)) * 0.1 + [20.0, -40.0, 5.0]
    ua = RawSensor(ua.sensor_id, ua.label, ua.fs, ua.time_us, ua.acc, ua.gyro, mag)
    fa = RawSensor(fa.sensor_id, fa.label, fa.fs, fa.time_us[keep], fa.acc[keep],
                   fa.gyro[keep], mag[keep])
    thorax = RawSensor("XI-000103", "Sternum", ua.fs, ua.time_us, ua.acc * 0 + [0, 9.81, 0],
                       ua.gyro * 0, mag)
    h5 = tmp_path / "gap.h5"
    write_opal(h5, [ua, fa, thorax])
    res = _info(str(h5))
    assert res.exit_code == 0, res.output
    assert ("1 gap, 40 samples missing (40 of them left to the filter's prediction, the rest "
            "bridged)") in res.stdout
    assert "magnetometers: upper arm yes, forearm yes" in res.stdout
    assert "trunk sensor: yes" in res.stdout
    _, (d,) = _json(str(h5))
    assert d["arm_sensors"]["gaps"][0]["sensor"] == "forearm"
    assert d["arm_sensors"]["gaps"][0]["samples"] == 40
    assert d["arm_sensors"]["gaps"][0]["bridged"] is False
    assert [s["role"] for s in d["sensors"]] == ["upper_arm", "forearm", "thorax"]


def test_bad_files_are_described_not_raised(tmp_path):
    """Unreadable, truncated and mislabelled files each get their problem; the command
    goes on to the next file and exits 2 naming those that are not ready."""
    good = make_recording(tmp_path / "good.h5", seconds=8.0)
    text = tmp_path / "text.h5"
    text.write_text("not hdf5")
    trunc = tmp_path / "trunc.h5"
    trunc.write_bytes(good.read_bytes()[:5000])
    sensors, _, _ = make_sensors(seconds=8.0)
    other = [RawSensor(s.sensor_id, "Left " + s.label.split(" ", 1)[1], s.fs, s.time_us,
                       s.acc, s.gyro) for s in sensors]
    left = tmp_path / "left.h5"
    write_opal(left, other)
    res = _info(str(good), str(text), str(trunc), str(left))
    line = one_error_line(res)
    assert line == ("armtrack: error: 3 of 4 recordings are not ready to track as they are: "
                    "text.h5, trunc.h5, left.h5 (see above)")
    out = res.stdout
    assert f"{text}: cannot be read: not an HDF5 file" in out
    assert f"{trunc}: cannot be read: the HDF5 file is truncated or corrupt" in out
    # left.h5 has the left arm's labels: its lines point at the config to use, not a relabel
    assert "no sensor for the upper arm: the file's labels are the other arm's (below)" in out
    # good.h5 is ready, left.h5 is not; the two unreadable files say "cannot be read"
    assert out.count("ready to track") == 2 and out.count("not ready to track") == 1
    # a NAME.toml beside the recording is merged over -c, as batch reads it
    (tmp_path / "left.toml").write_text('[arm]\nside = "left"\n')
    res = _info(str(left))
    assert res.exit_code == 0, res.output
    assert f"config: {tmp_path / 'left.toml'}" in res.stdout
    assert list(tmp_path.iterdir()) and not list(tmp_path.glob("*.tmp*"))  # nothing written


def test_one_unreadable_file_is_said_once(tmp_path):
    """With one recording that cannot be read, the error line is the whole output: the
    report on stdout would only repeat it."""
    text = tmp_path / "text.h5"
    text.write_text("not hdf5")
    res = _info(str(text))
    assert one_error_line(res) == (f"armtrack: error: {text}: not an HDF5 file (no HDF5 "
                                   "signature); expected an Opal .h5 recording: check the "
                                   "file, or convert the data first (armtrack import)")
    assert res.stdout == ""
    res, doc = _json(str(text))  # --json still describes it, for scripts
    assert res.exit_code == 2 and doc[0]["problem"].startswith("not an HDF5 file")


def test_a_bad_config_is_one_line_before_any_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[filter]\nprocess_noise = 2\n")
    line = one_error_line(_info("-c", str(bad), str(tmp_path / "missing.h5")))
    assert "filter.process_noise" in line and str(bad) in line


def test_a_bad_toml_beside_one_recording_does_not_stop_the_others(tmp_path):
    """`armtrack info study/*.h5` with one broken NAME.toml: before, exit 2 with that
    TOML's error and no report of any recording. Now that recording's entry names it (as
    batch's failed row does) and the others are described; one file alone: its error."""
    a = make_recording(tmp_path / "a.h5", seconds=8.0)
    b = make_recording(tmp_path / "b.h5", seconds=8.0, seed=1)
    (tmp_path / "b.toml").write_text("[arm\n")
    res = _info(str(a), str(b))
    line = one_error_line(res)
    assert line == (f"armtrack: error: {b}: its config: {tmp_path / 'b.toml'}: TOML syntax "
                    "error: Expected ']' at the end of a table declaration (at line 1, column "
                    "5); fix the file (see configs/default.toml for the format)")
    assert f"{a}: Opal format 5, 2 sensors; config: the defaults" in res.stdout
    assert res.stdout.rstrip().endswith(
        f"{b}: not read, its config: {tmp_path / 'b.toml'}: TOML syntax error: Expected ']' at "
        "the end of a table declaration (at line 1, column 5); fix the file (see "
        "configs/default.toml for the format)")
    res, doc = _json(str(a), str(b))
    assert [d["ok"] for d in doc] == [True, False]
    assert doc[1]["problem"].startswith(f"its config: {tmp_path / 'b.toml'}: TOML syntax")
    assert doc[1]["config_files"] == [str(tmp_path / "b.toml")]
    line = one_error_line(_info(str(b)))  # one file: the config's own error, as before
    assert line.startswith(f"armtrack: error: {tmp_path / 'b.toml'}: TOML syntax error")


def test_time_origin_is_the_earliest_stamp(tmp_path):
    """A forearm sensor that starts 0.5 s after the upper arm: its span starts at 0.50 s
    on the file's clock, and the arm sensors' overlap starts there too (stamps are
    whole microseconds: 0.5 s = 64 samples at 128 Hz exactly)."""
    ua, fa = make_sensors(seconds=10.0)[0]
    fa = RawSensor(fa.sensor_id, fa.label, fa.fs, fa.time_us[64:], fa.acc[64:], fa.gyro[64:])
    h5 = tmp_path / "late.h5"
    write_opal(h5, [ua, fa])
    _, (d,) = _json(str(h5))
    assert d["sensors"][0]["first_s"] == 0.0
    assert abs(d["sensors"][1]["first_s"] - 0.5) < 1e-6
    assert abs(d["arm_sensors"]["start_s"] - 0.5) < 1e-6


def test_ctrl_c_exits_130(monkeypatch, tmp_path):
    """Ctrl-C in any command (here: info, while it reads a file) is exit 130, the shell's
    code for SIGINT, as batch's; not 1, which the contract keeps for a batch with failures."""
    import armtrack.info

    def interrupted(*_a, **_k):
        raise KeyboardInterrupt

    monkeypatch.setattr(armtrack.info, "describe_recording", interrupted)
    res = _info(str(make_recording(tmp_path / "rec.h5", seconds=5.0)))
    assert res.exit_code == 130
    assert res.stderr.strip() == "armtrack: interrupted"


def test_with_a_session_calibration_the_start_need_not_be_still(tmp_path):
    """info --calibration, as track --calibration: the mid-still simulation (it moves from
    the first sample) is ready to track with a calibration made on a still trial of the
    same sensors; a calibration of other sensors is named as the problem (the message
    track itself would give)."""
    files = write_simulation(mid_still_sim(), tmp_path / "mid", magnetometer=False)
    h5 = tmp_path / "mid.h5"
    assert h5 in files.values()
    still = make_recording(tmp_path / "still.h5", seconds=6.0)  # same ids XI-000101/102
    cal = tmp_path / "cal.json"
    r = CliRunner(env=ENV).invoke(main, ["calibrate", str(still), "-o", str(cal)])
    assert r.exit_code == 0, r.output
    res = _info(str(h5), "--calibration", str(cal))
    assert res.exit_code == 0, res.output
    assert "still period: not needed (tracked with --calibration)" in res.stdout
    _, (d,) = _json(str(h5), "--calibration", str(cal))
    assert d["ok"] is True and d["still_period"]["needed"] is False
    d2 = json.loads(cal.read_text())
    d2["sensor_ids"] = {"upper_arm": "OTHER-1", "forearm": "OTHER-2"}
    other = tmp_path / "other.json"
    other.write_text(json.dumps(d2))
    line = one_error_line(_info(str(h5), "--calibration", str(other)))
    assert f"{h5}: the upper_arm sensor is XI-000101" in line and "OTHER-1" in line


def test_a_closed_stdout_ends_quietly_as_sigpipe(tmp_path):
    """`armtrack info ... | head -1` (or batch under a log reader that died): before, 'armtrack:
    error: cannot write it: Broken pipe (check the -o path ...)', exit 2, blaming -o. Now
    exit 141, as a shell reports SIGPIPE, and nothing on stderr."""
    import os
    import subprocess
    import sys

    rec = make_recording(tmp_path / "a.h5", seconds=5.0)
    read_end, write_end = os.pipe()
    os.close(read_end)  # nobody reads: the first write fails with EPIPE
    try:
        proc = subprocess.run([sys.executable, "-m", "armtrack", "info", str(rec)],
                              stdout=write_end, stderr=subprocess.PIPE, text=True,
                              env={**os.environ, **ENV}, timeout=120)
    finally:
        os.close(write_end)
    assert (proc.returncode, proc.stderr) == (141, "")


def test_a_still_start_far_from_the_configured_pose_is_a_warning(tmp_path):
    """The bundled elbow sample starts still with the elbow straight; a config saying the
    still pose has the elbow at 90 deg makes calibrate turn the forearm's mounting by
    ~90 deg, which info reports as calibrate would (a warning line, "warning" in JSON);
    the file stays ready to track (exit 0), as calibrate still writes its calibration."""
    from pathlib import Path

    sample = Path(__file__).resolve().parents[1] / "data-samples" / "elbow_flexion_right"
    cfg = tmp_path / "bent.toml"
    straight = "initial_pose_deg = [0.0, 0.0, 0.0, 0.0, 0.0]"
    assert straight in sample.with_suffix(".toml").read_text()
    cfg.write_text(sample.with_suffix(".toml").read_text().replace(
        straight, "initial_pose_deg = [0, 0, 0, 90, 0]"))
    rec = tmp_path / "rec.h5"  # away from the sample's own NAME.toml, which info would layer
    rec.write_bytes(sample.with_suffix(".h5").read_bytes())
    res = _info(str(rec), "-c", str(cfg))
    assert res.exit_code == 0, res.output
    warn = [ln for ln in res.stdout.splitlines() if ln.startswith("  warning: ")]
    assert len(warn) == 1 and "the forearm sensor's by" in warn[0], res.stdout
    res, (d,) = _json(str(rec), "-c", str(cfg))
    assert d["ok"] is True and "the forearm sensor's by" in d["still_period"]["warning"]
    res, (d,) = _json(str(rec), "-c", str(sample.with_suffix(".toml")))
    assert d["still_period"]["warning"] is None


def test_a_config_that_is_the_recordings_own_toml_is_read_once(tmp_path):
    """-c naming the NAME.toml beside the recording: one layer, not "X + X"."""
    from pathlib import Path

    sample = Path(__file__).resolve().parents[1] / "data-samples" / "planar_left"
    res = _info(f"{sample}.h5", "-c", f"{sample}.toml")
    assert res.exit_code == 0, res.output
    assert res.stdout.splitlines()[0].endswith(f"config: {sample}.toml")
    res, (d,) = _json(f"{sample}.h5", "-c", f"{sample}.toml")
    assert d["config_files"] == [f"{sample}.toml"]
