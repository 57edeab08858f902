"""``armtrack track`` streams the recording: same bytes as the in-memory path, atomic output."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from _recordings import make_sensors
from click.testing import CliRunner

from armtrack.calibration import calibrate
from armtrack.cli import main
from armtrack.config import default_config
from armtrack.io.calibfile import write_calibration
from armtrack.io.csvfiles import write_track_csv
from armtrack.io.opal import RawSensor, open_recording, read_recording, write_opal
from armtrack.pipeline import DEFAULT_BLOCK, track_to_files
from armtrack.tracker import StreamingTracker, track_recording

ENV = {"NO_COLOR": "1", "COLUMNS": "120"}
SIDECAR_KEYS = {"armtrack_version", "command", "input", "config_source", "config", "calibration",
                "calibration_source", "initial_pose_deg", "gaps", "stats", "run_time_s",
                "python", "argv"}


@pytest.fixture(scope="module")
def long_recording(tmp_path_factory):
    """150 s at 128 Hz (19200 samples: two 16384-sample blocks); the forearm misses 4
    samples straddling the block edge (bridged) and 30 later (left NaN)."""
    path = tmp_path_factory.mktemp("track") / "rec.h5"
    (ua, fa), _, _ = make_sensors(150.0, seed=5)
    keep = np.ones(len(fa.time_us), bool)
    keep[DEFAULT_BLOCK - 2: DEFAULT_BLOCK + 2] = False
    keep[18000:18030] = False
    fa = RawSensor(fa.sensor_id, fa.label, fa.fs, fa.time_us[keep], fa.acc[keep], fa.gyro[keep])
    write_opal(path, [ua, fa])
    return path


def in_memory(path, out, calibration=None):
    cfg = default_config()
    rec = read_recording(path, cfg.sensors.upper_arm.label, cfg.sensors.forearm.label)
    res = track_recording(rec, cfg, calibration)
    write_track_csv(out, res.time_s, res.angles_deg, res.sd_deg)
    return rec, res


def test_track_output_equals_whole_file_run(tmp_path, long_recording):
    out = tmp_path / "out" / "rec.angles.csv"
    result = CliRunner().invoke(main, ["track", str(long_recording), "-o", str(out)], env=ENV)
    assert result.exit_code == 0, result.output + result.stderr
    rec, res = in_memory(long_recording, tmp_path / "ref.csv")
    assert len(rec) == 19200 and [g.n_samples for g in rec.gaps] == [4, 30]
    assert out.read_bytes() == (tmp_path / "ref.csv").read_bytes()  # byte for byte
    side = json.loads(out.with_suffix(".json").read_text())
    assert set(side) == SIDECAR_KEYS  # the sidecar keeps its keys
    assert side["command"] == "track" and side["calibration_source"] == "own still period"
    assert side["input"]["sha256"] == rec.identity["sha256"]
    assert side["stats"]["n_samples"] == 19200
    assert [g["n_samples"] for g in side["gaps"]] == [4, 30]
    assert side["calibration"] == json.loads(json.dumps(res.calibration.to_dict()))
    assert "tracked 19200 samples (150.0 s)" in result.output


def test_track_with_calibration_file_equals_whole_file_run(tmp_path, long_recording):
    cfg = default_config()
    rec = read_recording(long_recording, cfg.sensors.upper_arm.label, cfg.sensors.forearm.label)
    cal = calibrate(rec, cfg)
    write_calibration(tmp_path / "cal.json", cal)
    out = tmp_path / "rec.angles.csv"
    result = CliRunner().invoke(main, ["track", str(long_recording), "-o", str(out),
                                       "--calibration", str(tmp_path / "cal.json")], env=ENV)
    assert result.exit_code == 0, result.stderr
    in_memory(long_recording, tmp_path / "ref.csv", calibration=cal)
    assert out.read_bytes() == (tmp_path / "ref.csv").read_bytes()
    side = json.loads(out.with_suffix(".json").read_text())
    assert side["calibration_source"] == str(tmp_path / "cal.json")


def test_smoothed_stream_equals_whole_file_run(tmp_path, long_recording):
    cfg = default_config()
    rec = read_recording(long_recording, cfg.sensors.upper_arm.label, cfg.sensors.forearm.label)
    res = track_recording(rec, cfg, smooth=True)
    write_track_csv(tmp_path / "ref.csv", res.time_s, res.angles_deg, res.sd_deg)
    with open_recording(long_recording, cfg.sensors.upper_arm.label,
                        cfg.sensors.forearm.label) as stream:
        out = track_to_files(stream, cfg, tmp_path / "rec.angles.csv", smooth=True)
    assert out.sidecar["stats"]["smoothed"] is True
    assert out.csv_path.read_bytes() == (tmp_path / "ref.csv").read_bytes()


def test_failure_while_tracking_leaves_no_file(tmp_path, long_recording, monkeypatch):
    calls = []
    real = StreamingTracker.process

    def fail_on_second_block(self, imu, mag=None, trunk_imu=None):
        calls.append(len(imu))
        if len(calls) == 2:
            raise RuntimeError("simulated crash in the middle of the recording")
        return real(self, imu, mag, trunk_imu)

    monkeypatch.setattr(StreamingTracker, "process", fail_on_second_block)
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    old = out_dir / "rec.angles.csv"
    old.write_text("the previous complete result\n")
    with open_recording(long_recording, "Right Upper Arm", "Right Wrist") as stream, \
            pytest.raises(RuntimeError, match="simulated crash"):
        # self-calibration off: its own filter runs would be counted too
        cfg = default_config()
        cfg = cfg.replace(calibration=dataclasses.replace(cfg.calibration,
                                                          self_calibration="off"))
        track_to_files(stream, cfg, old)
    assert calls == [DEFAULT_BLOCK, 19200 - DEFAULT_BLOCK]
    assert old.read_text() == "the previous complete result\n"  # untouched
    assert sorted(p.name for p in out_dir.iterdir()) == ["rec.angles.csv"]  # no temp, no json
