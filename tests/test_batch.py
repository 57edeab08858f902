"""``armtrack batch``: summary and exit codes, skip logic, lock, kill and resume, Dask."""

from __future__ import annotations

import csv
import errno
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, fields
from pathlib import Path

import h5py
import numpy as np
import pandas as pd
import pytest
from _recordings import make_recording
from click.testing import CliRunner

from armtrack import batch
from armtrack.cli import main
from armtrack.config import ANGLE_COLUMNS
from armtrack.errors import ConfigError
from armtrack.io.configfile import load_config_layers
from armtrack.io.csvfiles import TRACK_OUTPUT_FORMAT

ENV = {"NO_COLOR": "1", "COLUMNS": "120"}
STAMP = r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d[+-]\d\d:\d\d"  # the log lines' time stamps


def run(*args: str):
    return CliRunner().invoke(main, ["batch", *map(str, args)], env=ENV)


def summary(out: Path) -> dict:
    return json.loads((out / batch.SUMMARY_JSON).read_text())


def statuses(out: Path) -> dict[str, str]:
    return {r["recording"]: r["status"] for r in summary(out)["recordings"]}


def nan_gyro(path: Path, start: int, stop: int) -> None:
    """NaN in the upper-arm gyroscope's samples [start, stop): a file track refuses."""
    with h5py.File(path, "r+") as f:
        g = f["Sensors/XI-000101/Gyroscope"][()]
        g[start:stop] = np.nan
        del f["Sensors/XI-000101/Gyroscope"]
        f["Sensors/XI-000101/Gyroscope"] = g


def mtimes(out: Path, pattern: str = "*.angles.csv") -> dict[str, int]:
    return {p.relative_to(out).as_posix(): p.stat().st_mtime_ns for p in out.rglob(pattern)}


@pytest.fixture
def study(tmp_path) -> Path:
    """s01/a.h5 (with an optical CSV), s01/b.h5 (with its own b.toml: longer arm),
    s02/c.h5, and s02/broken.h5 (NaN in a gyroscope)."""
    src = tmp_path / "study"
    (src / "s01").mkdir(parents=True)
    (src / "s02").mkdir()
    make_recording(src / "s01" / "a.h5", 20.0, seed=1, optical=True)
    make_recording(src / "s01" / "b.h5", 15.0, seed=2)
    (src / "s01" / "b.toml").write_text("[arm]\nupper_arm_length = 0.32\n")
    make_recording(src / "s02" / "c.h5", 10.0, seed=3)
    nan_gyro(make_recording(src / "s02" / "broken.h5", 10.0, seed=4), 200, 230)
    (src / ".hidden.h5").write_text("skipped: hidden")
    return src


def test_batch_summary_rerun_and_changed_inputs(tmp_path, study):
    out = tmp_path / "out"
    r = run(study, "-o", out, "--jobs", "2", "--no-figures")
    assert r.exit_code == 1, r.output + r.stderr  # one recording failed
    s = summary(out)
    assert s["counts"] == {"ok": 3, "skipped": 0, "failed": 1, "total": 4}
    rows = {x["recording"]: x for x in s["recordings"]}
    assert list(rows) == ["s01/a.h5", "s01/b.h5", "s02/broken.h5", "s02/c.h5"]
    assert rows["s02/broken.h5"]["error"].startswith(
        f"{study / 's02' / 'broken.h5'}: sensor 'Right Upper Arm' (XI-000101): "
        "/Sensors/XI-000101/Gyroscope has 30 NaN/inf sample(s), first at sample 200")
    assert [rows[k]["duration_s"] for k in ("s01/a.h5", "s01/b.h5", "s02/c.h5")] == \
        pytest.approx([20.0, 15.0, 10.0], abs=1e-6)  # n * dt, dt from the µs stamps
    assert rows["s01/a.h5"]["n_samples"] == 2560 and rows["s01/a.h5"]["run_time_s"] > 0
    # the compared recording: RMSE per angle against the true angles (60 Hz "optical")
    rmse = rows["s01/a.h5"]["rmse_deg"]
    assert list(rmse) == [*ANGLE_COLUMNS, "humeral_elevation_deg"]  # the five, then compare's
    assert all(0.03 < v < 1.0 for v in rmse.values()), rmse  # deg; measured 0.11-0.17
    assert rows["s01/b.h5"]["rmse_deg"] is None
    # these files have no magnetometers (tests/test_magnetometer_field.py has the others)
    assert [rows[k]["magnetometers"] for k in rows] == ["not used", "not used", None,
                                                        "not used"]
    # their only rest is the still period: no accelerometer bias can be told
    assert [rows[k]["accel_bias"] for k in rows] == ["none", "none", None, "none"]
    report = json.loads((out / "s01" / "a.report" / "report.json").read_text())
    assert report["angles"]["elbow_flexion_deg"]["rmse"] == pytest.approx(
        rmse["elbow_flexion_deg"], rel=1e-12)
    # outputs mirrored; b.toml was merged for b only
    for stem in ("s01/a", "s01/b", "s02/c"):
        for suffix in (".angles.csv", ".angles.json", ".manifest.json"):
            assert (out / f"{stem}{suffix}").is_file()
    assert not list(out.rglob("broken.*"))
    b_side = json.loads((out / "s01" / "b.angles.json").read_text())
    assert b_side["config"]["arm"]["upper_arm_length"] == 0.32
    assert b_side["config_source"] == str(study / "s01" / "b.toml")
    assert json.loads((out / "s02" / "c.angles.json").read_text())["config"]["arm"][
        "upper_arm_length"] == 0.30
    # the CSV summary: one row per recording, RMSE columns filled where compared
    with open(out / batch.SUMMARY_CSV, newline="") as fh:
        table = list(csv.DictReader(fh))
    assert [t["status"] for t in table] == ["ok", "ok", "failed", "ok"]
    assert float(table[0]["rmse_elbow_flexion_deg"]) == pytest.approx(
        rmse["elbow_flexion_deg"], rel=1e-5)  # written with 6 significant digits
    assert float(table[0]["rmse_humeral_elevation_deg"]) == pytest.approx(
        report["derived"]["humeral_elevation_deg"]["rmse"], rel=1e-5)
    assert table[1]["rmse_elbow_flexion_deg"] == "" and table[2]["error"]
    assert [t["magnetometers"] for t in table] == ["not used", "not used", "", "not used"]
    assert [t["accel_bias"] for t in table] == ["none", "none", "", "none"]
    # cron log: a start line, one time-stamped line per recording, a final line with counts
    lines = r.output.splitlines()
    per = [x for x in lines if re.match(STAMP + r" \[\d/4\] ", x)]
    assert len(per) == 4 and sum(" FAILED  s02/broken.h5: " in x for x in per) == 1
    assert re.match(STAMP + r" batch finished: 3 ok, 0 skipped \(up to date\), 1 failed, of 4 "
                    r"recording\(s\), in [\d.]+ s; summary ", lines[-1])

    before = mtimes(out, "*.*.json") | mtimes(out)
    r = run(study, "-o", out, "--jobs", "2", "--no-figures")  # again: nothing recomputed
    assert r.exit_code == 1
    assert statuses(out) == {"s01/a.h5": "skipped", "s01/b.h5": "skipped",
                             "s02/broken.h5": "failed", "s02/c.h5": "skipped"}
    assert mtimes(out, "*.*.json") | mtimes(out) == before  # not one output rewritten
    assert summary(out)["recordings"][0]["rmse_deg"] == rmse  # kept from the manifest
    assert summary(out)["recordings"][0]["magnetometers"] == "not used"  # and this too

    os.utime(study / "s02" / "c.h5")  # a new mtime, the same content: still up to date
    r = run(study, "-o", out, "--jobs", "2", "--no-figures", "--progress")  # the bar's form
    assert statuses(out)["s02/c.h5"] == "skipped"
    assert not re.search(r"\[\d/4\] skipped", r.output)  # no per-recording log lines
    assert re.search(r"\[\d/4\] FAILED  s02/broken\.h5: ", r.stderr)  # shown above the bar
    assert "4/4" in r.stderr  # the bar, on stderr
    assert "batch finished: 0 ok, 3 skipped (up to date), 1 failed" in r.output

    make_recording(study / "s02" / "c.h5", 10.0, seed=33)  # new content
    (study / "s01" / "b.toml").write_text("[arm]\nupper_arm_length = 0.33\n")  # new config
    r = run(study, "-o", out, "--jobs", "2", "--no-figures")
    assert statuses(out) == {"s01/a.h5": "skipped", "s01/b.h5": "ok",
                             "s02/broken.h5": "failed", "s02/c.h5": "ok"}
    after = mtimes(out)
    assert after["s01/a.angles.csv"] == before["s01/a.angles.csv"]
    assert after["s02/c.angles.csv"] != before["s02/c.angles.csv"]
    assert after["s01/b.angles.csv"] != before["s01/b.angles.csv"]

    (study / "s02" / "broken.h5").unlink()
    r = run(study, "-o", out, "--jobs", "1", "--force")  # figures: a changed option, too
    assert r.exit_code == 0, r.output + r.stderr  # all succeeded
    assert set(statuses(out).values()) == {"ok"}
    assert (out / "s01" / "a.report" / "elbow_flexion_deg.png").is_file()


def test_kill_mid_run_leaves_complete_files_and_rerun_finishes(tmp_path):
    src = tmp_path / "in"
    src.mkdir()
    n_rec, seconds = 5, 90.0
    for i in range(n_rec):
        make_recording(src / f"r{i}.h5", seconds, seed=10 + i)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "armtrack", "batch", str(src), "-o", str(out),
           "--jobs", "1"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    deadline = time.monotonic() + 120
    while not list(out.rglob("*.manifest.json")):
        assert proc.poll() is None, "the batch ended before it could be killed"
        assert time.monotonic() < deadline
        time.sleep(0.01)
    os.kill(proc.pid, signal.SIGKILL)  # the batch process only: its workers must follow
    proc.wait()
    deadline = time.monotonic() + 15
    while True:  # wait until no process of the run's session is left
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            break
        if time.monotonic() > deadline:
            os.killpg(proc.pid, signal.SIGKILL)
            pytest.fail("a worker process outlived the killed batch")
        time.sleep(0.05)
    finished = {p.name.split(".")[0] for p in out.glob("*.manifest.json")}
    assert 1 <= len(finished) < n_rec
    rows = int(seconds * 128) + 1  # header + one row per sample
    for p in out.glob("*.angles.csv"):  # whatever exists is complete
        text = p.read_text()
        assert text.endswith("\n") and text.count("\n") == rows, p
    for p in out.glob("*.json"):
        json.loads(p.read_text())  # parses: complete
    leftovers = [p.name for p in out.iterdir() if p.name.startswith(".")]
    assert all(batch._TMP_NAME.match(n) or n == batch.LOCK_NAME for n in leftovers), leftovers

    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "took over the stale lock of pid " + str(proc.pid) in r.stdout
    st = statuses(out)
    assert {k[:-3] for k, v in st.items() if v == "skipped"} == finished  # not redone
    assert {k[:-3] for k, v in st.items() if v == "ok"} == {f"r{i}" for i in range(n_rec)} \
        - finished
    assert not [p for p in out.rglob(".*")]  # temporaries cleaned, lock released
    for p in out.glob("*.angles.csv"):
        assert p.read_text().count("\n") == rows


def test_a_timeout_signalling_twice_still_gets_the_summary(tmp_path):
    """GNU `timeout` (cron's usual guard) sends SIGTERM to the batch and then to its whole
    process group, so the batch gets a second signal while it writes its summary; before,
    that one ended it with no summary (exit 143). Now: the first signal stops the run, the
    rest are ignored until the summary is written and the lock freed; exit 130."""
    src = tmp_path / "in"
    src.mkdir()
    for i in range(4):
        make_recording(src / f"r{i}.h5", 60.0, seed=20 + i)
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "armtrack", "batch", str(src), "-o",
                             str(out), "--jobs", "1", "--no-figures"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    deadline = time.monotonic() + 120
    while not list(out.rglob("*.manifest.json")):
        assert proc.poll() is None, "the batch ended before it could be signalled"
        assert time.monotonic() < deadline
        time.sleep(0.01)
    # as timeout does: the process, then its group; 20 ms apart, so that the second one
    # arrives while the first is being handled (at once, Python would see one signal)
    os.kill(proc.pid, signal.SIGTERM)
    time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stdout + stderr
    doc = summary(out)
    assert doc["interrupted"] is True and doc["counts"]["total"] == 4
    # (the first recording's result may or may not have reached the batch process before
    # the signal: its row is "ok" or "not run"; the others were not finished)
    assert doc["counts"]["ok"] + doc["counts"]["failed"] == 4
    assert "batch interrupted: " in stdout.splitlines()[-1]
    assert (out / batch.SUMMARY_CSV).is_file() and not (out / batch.LOCK_NAME).exists()


def test_lock_refuses_a_second_run_and_stale_lock_is_taken_over(tmp_path):
    src = tmp_path / "in"
    src.mkdir()
    make_recording(src / "r.h5", 6.0, seed=1)
    out = tmp_path / "out"
    out.mkdir()
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time\nfrom armtrack.batch import BatchLock\n"
         "BatchLock(sys.argv[1]).acquire()\nprint('locked', flush=True)\ntime.sleep(120)\n",
         str(out)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        r = run(src, "-o", out)
        assert r.exit_code == 1
        assert r.stderr.splitlines() == [
            f"armtrack: error: {out}: another armtrack batch is running on this output folder "
            f"(pid {holder.pid} on {socket.gethostname()}, started "
            + json.loads((out / batch.LOCK_NAME).read_text())["started"]
            + f"); it holds {out / batch.LOCK_NAME}: run again when it has finished"]
        assert not (out / batch.SUMMARY_JSON).exists()  # the second run did nothing
    finally:
        holder.kill()  # like a crash: the lock file stays, its flock goes
        holder.wait()
    stale = out / ".r.angles.csv.abcd1234.tmp"  # a temporary a killed run left behind
    stale.write_text("partial")
    keep = out / ".notes"  # not a temporary of ours: left alone
    keep.write_text("mine")
    r = run(src, "-o", out)
    assert r.exit_code == 0, r.output + r.stderr
    assert f"took over the stale lock of pid {holder.pid} on {socket.gethostname()}" in r.output
    assert "removed 1 temporary file(s) left by an interrupted run" in r.output
    assert not stale.exists() and keep.exists() and not (out / batch.LOCK_NAME).exists()


def test_dask_cluster_gives_the_same_outputs(tmp_path, study):
    import distributed  # a dev dependency (pyproject [dev]): required, not skipped
    (study / "s02" / "broken.h5").unlink()
    local = tmp_path / "local"
    assert run(study, "-o", local, "--jobs", "1", "--no-figures").exit_code == 0
    out = tmp_path / "dask"
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster:
        r = run(study, "-o", out, "--scheduler", cluster.scheduler_address, "--no-figures")
        assert r.exit_code == 0, r.output + r.stderr
        assert f"Dask scheduler {cluster.scheduler_address}" in r.output
        assert set(statuses(out).values()) == {"ok"}
        for p in local.rglob("*.angles.csv"):  # the same computation, the same bytes
            assert (out / p.relative_to(local)).read_bytes() == p.read_bytes()
        rmse_local = summary(local)["recordings"][0]["rmse_deg"]
        assert summary(out)["recordings"][0]["rmse_deg"] == rmse_local
        assert summary(out)["scheduler"] == cluster.scheduler_address
        r = run(study, "-o", out, "--scheduler", cluster.scheduler_address, "--no-figures")
        assert set(statuses(out).values()) == {"skipped"}  # the same skip logic
    import dask

    with dask.config.set({"distributed.comm.timeouts.connect": "1s"}):
        r = run(study, "-o", out, "--scheduler", "tcp://127.0.0.1:1")  # nobody listens there
    assert r.exit_code == 2 and r.stderr.startswith("armtrack: error: cannot connect to the "
                                                    "Dask scheduler at 'tcp://127.0.0.1:1'")


@pytest.mark.parametrize("args, message", [
    (["{src}"], "give the output folder with -o OUTPUT_DIR"),
    (["{src}/nope", "-o", "{out}"], "input folder {src}/nope not found"),
    (["{src}", "-o", "{out}", "--jobs", "0"], "--jobs must be at least 1, got 0"),
    (["{src}", "-o", "{out}", "-c", "{src}/bad.toml"], "{src}/bad.toml: unknown key 'arm.size'"),
    (["{src}", "-o", "{src}/r.h5"], "{src}/r.h5 is a file; expected an output folder"),
    # refused before anything is tracked (before, every recording was tracked and then
    # failed in its compare step)
    (["{src}", "-o", "{out}", "--skip-s", "nan"], "--skip-s must be a finite number of "
                                                  "seconds, got nan"),
])
def test_bad_usage_exits_2_with_one_line(tmp_path, args, message):
    src = tmp_path / "in"
    src.mkdir()
    make_recording(src / "r.h5", 4.0, seed=1)
    (src / "bad.toml").write_text("[arm]\nsize = 3\n")
    fill = {"src": str(src), "out": str(tmp_path / "out")}
    r = run(*(a.format(**fill) for a in args))
    assert r.exit_code == 2
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"armtrack: error: {message.format(**fill)}")
    assert not (tmp_path / "out").exists()


def test_discovery_optical_lookup_and_config_layers(tmp_path):
    src = tmp_path / "in"
    (src / "s1").mkdir(parents=True)
    (src / ".snap").mkdir()
    for rel in ("s1/x.h5", "s1/y.h5", "z.h5", ".snap/old.h5", "s1/.x.h5.abcd1234.tmp.h5"):
        (src / rel).write_bytes(b"")
    out = src / "out"  # the output folder inside the input: never searched
    out.mkdir()
    (out / "w.h5").write_bytes(b"")
    assert [p.relative_to(src).as_posix() for p in batch.discover(src, out)] == \
        ["s1/x.h5", "s1/y.h5", "z.h5"]
    opt = tmp_path / "optical"
    (opt / "s1").mkdir(parents=True)
    (opt / "s1" / "x.csv").write_text("time_s,elbow_flexion_deg\n")
    (opt / "y.optical.csv").write_text("time_s,elbow_flexion_deg\n")
    (opt / "y.optical_extra.csv").write_text("time_s,ref_ok\n")
    (src / "z.optical.csv").write_text("time_s,elbow_flexion_deg\n")
    (src / "z.optical_extra.csv").write_text("time_s,other\n")  # no ref_ok: not used
    (src / "s1" / "y.toml").write_text("[arm]\nforearm_length = 0.25\n")
    study = tmp_path / "study.toml"
    study.write_text("[arm]\nforearm_length = 0.27\nupper_arm_length = 0.31\n")
    jobs = {j.key: j for j in batch.plan_jobs(src, out, config=study, optical_dir=opt)}
    assert set(jobs) == {"s1/x.h5", "s1/y.h5", "z.h5"}
    assert jobs["s1/x.h5"].optical == str(opt / "s1" / "x.csv")  # mirrored folder, NAME.csv
    assert (jobs["s1/y.h5"].optical, jobs["s1/y.h5"].optical_valid) == (
        str(opt / "y.optical.csv"), str(opt / "y.optical_extra.csv"))  # flat, with ref_ok
    assert (jobs["z.h5"].optical, jobs["z.h5"].optical_valid) == (str(src / "z.optical.csv"),
                                                                  None)  # beside it
    assert jobs["s1/y.h5"].config_files == (str(study), str(src / "s1" / "y.toml"))
    assert jobs["s1/x.h5"].out_stem == str(out / "s1" / "x")
    cfg = load_config_layers(jobs["s1/y.h5"].config_files)
    assert (cfg.arm.forearm_length, cfg.arm.upper_arm_length) == (0.25, 0.31)  # y.toml wins
    assert cfg.source == f"{study} + {src / 's1' / 'y.toml'}"
    (src / "s1" / "y.toml").write_text("[filter]\nalpha = 2.0\n")
    with pytest.raises(ConfigError, match=re.escape(str(src / "s1" / "y.toml")) + r": "
                       r"'filter\.alpha' must be between 0\.0 and 1\.0"):
        load_config_layers(jobs["s1/y.h5"].config_files)  # the error names the file


@dataclass(frozen=True)
class CrashingJob(batch.Job):
    """A job that kills its worker process (as a segfault or the OOM killer would)."""

    @property
    def manifest(self) -> Path:  # run_job reads it early on
        os._exit(9)


def test_a_recording_that_kills_its_worker_fails_alone(tmp_path):
    src = tmp_path / "in"
    src.mkdir()
    for name in ("a", "b", "c"):
        make_recording(src / f"{name}.h5", 5.0, seed=ord(name))
    jobs = batch.plan_jobs(src, tmp_path / "out")
    jobs[1] = CrashingJob(**{f.name: getattr(jobs[1], f.name) for f in fields(batch.Job)})
    rows = batch.run_local(jobs, 2, lambda row: None)
    by = {r["recording"]: r for r in rows}
    assert sorted(by) == ["a.h5", "b.h5", "c.h5"]
    assert by["b.h5"]["status"] == "failed"
    assert by["b.h5"]["error"] == ("the worker process exited with code 9 while processing "
                                   "this recording")
    assert by["a.h5"]["status"] == by["c.h5"]["status"] == "ok"  # the others are not harmed
    assert (tmp_path / "out" / "c.manifest.json").is_file()


def test_summary_angle_names_match_the_contract():
    assert batch._ANGLES == ANGLE_COLUMNS  # armtrack.batch avoids importing numpy


SAMPLES = Path(__file__).resolve().parents[1] / "data-samples"


def copy_sample(sample: str, folder: Path, name: str, suffixes: tuple[str, ...]) -> None:
    """The bundled ``sample``'s files with ``suffixes`` as ``folder/name<suffix>`` (the
    folder made if needed)."""
    import shutil

    folder.mkdir(parents=True, exist_ok=True)
    for suffix in suffixes:
        shutil.copy(SAMPLES / f"{sample}{suffix}", folder / f"{name}{suffix}")


def copy_real_sample(inp: Path) -> Path:
    """The bundled real trial with its config, optical CSV and ref_ok flags, in ``inp``."""
    inp.mkdir()
    copy_sample("real_elbow_flexion", inp, "real_elbow_flexion",
                (".h5", ".toml", ".optical.csv", ".optical_extra.csv"))
    return inp


def test_session_calibration_and_optical_start_pose(tmp_path):
    """A real trial that moves at once fails on its own still period; with the session
    calibration and the optical start pose it is tracked (elbow RMSE against the optical
    reference 3.8 deg here, without --align, scored from its start: --skip-s 0 is the
    default with a calibration); a changed calibration file redoes it."""
    import json
    import shutil

    samples = Path(__file__).resolve().parents[1] / "data-samples"
    inp = copy_real_sample(tmp_path / "in")
    cal = tmp_path / "session.json"
    shutil.copy(samples / "real_session.calib.json", cal)
    out = tmp_path / "out"
    r = run(inp, "-o", out, "--jobs", "1", "--no-figures", "--no-progress")
    assert r.exit_code == 1  # the trial's first 3 s are not still
    r = run(inp, "-o", out, "--jobs", "1", "--no-figures", "--no-progress",
            "--calibration", cal, "--initial-pose-from-optical")
    assert r.exit_code == 0, r.output + r.stderr
    rows = json.loads((out / "batch-summary.json").read_text())["recordings"]
    assert rows[0]["status"] == "ok"
    assert rows[0]["rmse_deg"]["elbow_flexion_deg"] < 4.5  # measured 3.8
    r = run(inp, "-o", out, "--jobs", "1", "--no-figures", "--no-progress",
            "--calibration", cal, "--initial-pose-from-optical")
    assert json.loads((out / "batch-summary.json").read_text())["recordings"][0]["status"] \
        == "skipped"
    d = json.loads(cal.read_text())
    d["sensors"]["upper_arm"]["gyro_bias_rad_s"][0] += 1e-4
    cal.write_text(json.dumps(d))
    r = run(inp, "-o", out, "--jobs", "1", "--no-figures", "--no-progress",
            "--calibration", cal, "--initial-pose-from-optical")
    assert json.loads((out / "batch-summary.json").read_text())["recordings"][0]["status"] \
        == "ok"


def test_batch_runs_the_recommended_real_data_settings_as_track_and_compare_do(tmp_path):
    """--smooth, --align and the report's --skip-s (0 by default with --calibration: such
    trials have no still period of their own): the batch's angles and report are those of
    `track --smooth` and `compare --align --skip-s 0 --ref-ok` run by hand (the README's
    recommended settings), to the last digit."""
    from click.testing import CliRunner

    samples = Path(__file__).resolve().parents[1] / "data-samples"
    inp = copy_real_sample(tmp_path / "in")
    cal = samples / "real_session_landmarks.calib.json"
    out = tmp_path / "out"
    r = run(inp, "-o", out, "--jobs", "1", "--no-figures", "--no-progress", "--calibration",
            cal, "--initial-pose-from-optical", "--smooth", "--align")
    assert r.exit_code == 0, r.output + r.stderr
    stem = inp / "real_elbow_flexion"
    by_hand = tmp_path / "hand.angles.csv"
    cli = CliRunner()
    r = cli.invoke(main, ["track", f"{stem}.h5", "-c", f"{stem}.toml", "--calibration",
                          str(cal), "--initial-pose-from", f"{stem}.optical.csv", "--smooth",
                          "-o", str(by_hand), "--no-progress"], env=ENV)
    assert r.exit_code == 0, r.output
    assert (out / "real_elbow_flexion.angles.csv").read_bytes() == by_hand.read_bytes()
    r = cli.invoke(main, ["compare", str(by_hand), f"{stem}.optical.csv", "--align",
                          "--skip-s", "0", "--ref-ok", f"{stem}.optical_extra.csv", "-o",
                          str(tmp_path / "hand.report"), "--no-figures"], env=ENV)
    assert r.exit_code == 0, r.output
    mine = json.loads((out / "real_elbow_flexion.report" / "report.json").read_text())
    hand = json.loads((tmp_path / "hand.report" / "report.json").read_text())
    assert mine["settings"] == hand["settings"]
    assert mine["settings"]["skip_s"] == 0.0 and mine["settings"]["align"] is True
    assert mine["angles"] == hand["angles"] and mine["derived"] == hand["derived"]
    side = json.loads((out / "real_elbow_flexion.angles.json").read_text())
    assert side["stats"]["smoothed"] is True
    # the options are part of what the outputs depend on: without --smooth, redone
    r = run(inp, "-o", out, "--jobs", "1", "--no-figures", "--no-progress", "--calibration",
            cal, "--initial-pose-from-optical", "--align")
    assert statuses(out) == {"real_elbow_flexion.h5": "ok"}


def test_an_optical_start_pose_fallback_is_a_warning_of_the_row(tmp_path):
    """The real sample's optical CSV with its first 0.5 s blank: the pose comes from the
    first values after them, and the recording's log line and summary row say so."""
    import json
    import shutil

    import pandas as pd

    samples = Path(__file__).resolve().parents[1] / "data-samples"
    inp = tmp_path / "in"
    inp.mkdir()
    for suffix in (".h5", ".toml", ".optical_extra.csv"):
        shutil.copy(samples / f"real_elbow_flexion{suffix}", inp / f"real_elbow_flexion{suffix}")
    opt = pd.read_csv(samples / "real_elbow_flexion.optical.csv")
    cols = [c for c in opt.columns if c.endswith("_deg")]
    opt.loc[opt["time_s"] < opt["time_s"].iloc[0] + 0.5, cols] = float("nan")
    opt.to_csv(inp / "real_elbow_flexion.optical.csv", index=False)
    out = tmp_path / "out"
    r = run(inp, "-o", out, "--jobs", "1", "--no-figures", "--no-progress", "--calibration",
            samples / "real_session.calib.json", "--initial-pose-from-optical")
    assert r.exit_code == 0, r.output + r.stderr
    (row,) = json.loads((out / "batch-summary.json").read_text())["recordings"]
    (warning,) = row["warnings"]
    assert "the initial pose takes the first values" in warning
    assert f"; warning: {warning}" in r.output


def test_bad_session_calibration_is_bad_usage(tmp_path):
    bad = tmp_path / "c.json"
    bad.write_text("{}")
    r = run(tmp_path, "-o", tmp_path / "out", "--calibration", bad)
    assert r.exit_code == 2
    assert "calibration" in r.stderr and str(bad) in r.stderr


def test_a_failed_recording_leaves_its_previous_outputs_as_they_were(tmp_path, monkeypatch):
    """docs/batch.md: a failed recording's previous outputs stay as they were until a run
    succeeds. The failure here comes after tracking (a bug in the comparison, injected;
    an unusable optical file keeps the new angles instead, see
    test_an_unusable_optical_file_keeps_the_angles): before, the new angles CSV and sidecar
    had already replaced the old ones while the old report stayed, so the set no longer
    matched. Nothing staged may be left either."""
    src = tmp_path / "study"
    src.mkdir()
    make_recording(src / "a.h5", 10.0, seed=1, optical=True)
    out = tmp_path / "out"
    assert run(src, "-o", out, "--no-figures").exit_code == 0
    before = {p.relative_to(out).as_posix(): p.read_bytes()
              for p in out.rglob("*") if p.is_file() and p.name.startswith("a.")
              and "manifest" not in p.name or p.parent.name == "a.report"}
    assert {"a.angles.csv", "a.angles.json", "a.report/report.json"} <= set(before)
    with open(src / "a.optical.csv", "a") as fh:  # a changed reference: the recording is redone
        fh.write("\n")

    def bug(*_a, **_k):
        raise RuntimeError("a bug after tracking")

    monkeypatch.setattr(batch, "_compare", bug)  # in this process: run_job below
    (job,) = batch.plan_jobs(src, out, figures=False)
    row = batch.run_job(job)
    assert row["status"] == "failed" and "a bug after tracking" in row["error"]
    after = {k: (out / k).read_bytes() for k in before}
    assert after == before  # byte for byte: the angles, the sidecar, the report
    assert not (out / "a.manifest.json").exists()  # so the next run redoes it
    assert not [p for p in out.rglob(".*") if p.name != ".armtrack-batch.lock"]
    # the optical file itself unusable (no angle column): not a failure, the new angles
    # are kept and the old report, of the old angles, removed
    monkeypatch.undo()
    (src / "a.optical.csv").write_text("time_s,foo\n0.0,1.0\n1.0,2.0\n")
    (job,) = batch.plan_jobs(src, out, figures=False)
    row = batch.run_job(job)
    assert row["status"] == "ok" and row["warnings"][-1].startswith("not compared")
    assert not (out / "a.report").exists() and (out / "a.manifest.json").is_file()


def test_a_missing_report_file_or_a_gone_optical_csv_redoes_the_recording(tmp_path):
    """Up to date means every output still exists, the report's markdown included; and a
    recording whose optical CSV is gone is redone without a report, its old report removed
    (it would describe angles that are no longer there)."""
    src = tmp_path / "study"
    src.mkdir()
    make_recording(src / "a.h5", 10.0, seed=1, optical=True)
    out = tmp_path / "out"
    assert run(src, "-o", out, "--no-figures").exit_code == 0
    (out / "a.report" / "report.md").unlink()
    assert run(src, "-o", out, "--no-figures").exit_code == 0
    assert statuses(out) == {"a.h5": "ok"} and (out / "a.report" / "report.md").is_file()
    assert run(src, "-o", out, "--no-figures").exit_code == 0
    assert statuses(out) == {"a.h5": "skipped"}
    (src / "a.optical.csv").unlink()
    assert run(src, "-o", out, "--no-figures").exit_code == 0
    assert statuses(out) == {"a.h5": "ok"}
    assert not (out / "a.report").exists()
    assert summary(out)["recordings"][0]["report"] in (None, "")


def _disk_full(fd):
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))  # as a full disk's fsync does


def test_outputs_of_an_earlier_output_format_are_redone(tmp_path):
    """A manifest of an armtrack whose CSV had other columns (no ISB humerothoracic angles,
    no "derived" elevation in the report) is not up to date, though the version string is
    the same: the recording is tracked again and gets the columns."""
    src = tmp_path / "study"
    src.mkdir()
    make_recording(src / "a.h5", 10.0, seed=1, optical=True)
    out = tmp_path / "out"
    assert run(src, "-o", out, "--no-figures").exit_code == 0
    manifest = out / "a.manifest.json"
    m = json.loads(manifest.read_text())
    assert m["output_format"] == TRACK_OUTPUT_FORMAT == 2
    del m["output_format"]  # as an earlier armtrack wrote it
    manifest.write_text(json.dumps(m))
    assert run(src, "-o", out, "--no-figures").exit_code == 0
    assert statuses(out) == {"a.h5": "ok"}
    assert json.loads(manifest.read_text())["output_format"] == 2
    assert "humeral_elevation_deg" in (out / "a.angles.csv").read_text().splitlines()[0]
    assert run(src, "-o", out, "--no-figures").exit_code == 0
    assert statuses(out) == {"a.h5": "skipped"}


def test_a_full_output_disk_is_a_one_line_error_not_an_internal_one(tmp_path, monkeypatch):
    """A full (or read-only) output disk fails the recording with a message that names the
    output folder and says what to do; before: 'internal error (OSError: [Errno 28] No space
    left on device); please report it', with no path. Nothing staged is left behind."""
    src = tmp_path / "study"
    (src / "s1").mkdir(parents=True)
    make_recording(src / "s1" / "a.h5", 5.0, seed=1)
    (src / "s1" / "a.toml").write_text('[calibration]\nself_calibration = "off"\n')
    out = tmp_path / "out"
    [job] = batch.plan_jobs(src, out)
    monkeypatch.setattr(os, "fsync", _disk_full)
    row = batch.run_job(job)
    assert row["status"] == "failed" and "traceback" not in row
    assert row["error"] == (f"{out / 's1'}: cannot write the outputs there (No space left on "
                            "device); free space on its disk or make it writable, and run "
                            "again")
    assert not (out / "s1").exists()  # nothing staged left, not even the folder made for it


def test_summarize_of_a_batch_output_reads_the_last_runs_reports(tmp_path):
    """`summarize OUTPUT_DIR` reads the reports batch-summary.json lists: a recording
    removed from INPUT_DIR since an earlier run leaves its old report in OUTPUT_DIR, but
    it is not one of the study's recordings any more and is not counted."""
    src = tmp_path / "study"
    src.mkdir()
    for i, name in enumerate(("a", "b", "c")):
        make_recording(src / f"{name}.h5", 8.0, seed=10 + i, optical=True)
    out = tmp_path / "out"
    assert run(src, "-o", out, "--no-figures").exit_code == 0
    (src / "c.h5").unlink()
    assert run(src, "-o", out, "--no-figures").exit_code == 0
    assert (out / "c.report" / "report.json").exists()  # the old output stays (not ours to delete)
    res = CliRunner().invoke(main, ["summarize", str(out), "-o", str(tmp_path / "s"),
                                    "--no-figures"], env=ENV)
    assert res.exit_code == 0, res.output
    assert f"{out}: 2 report(s): the reports of its last batch run (batch-summary.json)" \
        in res.stderr
    assert "| `" + str(out / "a.report") + "` |" in res.stdout
    assert "c.report" not in res.stdout
    rows = summary(out)["recordings"]
    expected = np.mean([r["rmse_deg"][ANGLE_COLUMNS[3]] for r in rows])
    s = __import__("pandas").read_csv(tmp_path / "s" / "summary.csv")
    got = s[(s["task"] == "(all)") & (s["angle"] == ANGLE_COLUMNS[3])]["rmse_mean"].item()
    assert got == pytest.approx(expected, abs=1e-6)  # %.6f in the CSV


def test_summarize_of_a_batch_output_counts_failures_and_leaves_out_bad_reports(tmp_path):
    """A batch of four: a and b compared, c without an optical CSV, broken failed (NaN in a
    gyroscope). summarize OUTPUT_DIR says on one line how many recordings the batch lists,
    failed and had no optical reference (before: only "2 report(s)"); a listed report
    deleted since is left out with a warning naming it, not an abort of the summary (exit
    0 with one report). A summary of an interrupted run that lists no report (what
    cmd_batch writes when Ctrl-C comes before any recording finished: every row failed,
    "not run") says so (before: "no report.json in this directory or below it", false with
    the two report.json below it) and how to summarise the reports it does not vouch for."""
    src = tmp_path / "study"
    src.mkdir()
    make_recording(src / "a.h5", 8.0, seed=10, optical=True)
    make_recording(src / "b.h5", 8.0, seed=11, optical=True)
    make_recording(src / "c.h5", 8.0, seed=12)
    bad = make_recording(src / "broken.h5", 8.0, seed=13)
    with h5py.File(bad, "r+") as f:
        f["Sensors/XI-000101/Gyroscope"][200:230] = np.nan
    out = tmp_path / "out"
    assert run(src, "-o", out, "--no-figures").exit_code == 1  # broken failed

    def summarize(*extra):
        return CliRunner().invoke(main, ["summarize", str(out), *extra], env=ENV)

    counted = (f"{out}: 2 report(s): the reports of its last batch run (batch-summary.json); "
               "of the 4 recording(s) it lists, 1 failed and 1 had no optical reference (no "
               "report)")
    res = summarize()
    assert res.exit_code == 0, res.output
    assert res.stderr.splitlines() == [counted]
    shutil.rmtree(out / "b.report")
    res = summarize()
    assert res.exit_code == 0, res.output
    assert res.stderr.splitlines() == [
        counted,
        f"armtrack: warning: {out / 'b.report'}: left out of the summary: not found (expected "
        "the output folder of `armtrack compare -o`)"]
    assert "Mean ± SD across 1 recording(s)" in res.stdout and "1 report(s) found were " \
        "left out" in res.stdout
    shutil.copytree(out / "a.report", out / "b.report")  # as it was, for the next case
    doc = summary(out)
    for row in doc["recordings"]:
        row.update(status="failed", error="not run: the batch was interrupted", report=None,
                   rmse_deg=None)
    doc["interrupted"] = True
    (out / batch.SUMMARY_JSON).write_text(json.dumps(doc))
    res = summarize()
    assert res.exit_code == 2
    assert res.stderr.splitlines() == [
        f"armtrack: error: {out / batch.SUMMARY_JSON}: lists no report (of the 4 "
        "recording(s) it lists, 4 failed and 0 had no optical reference (no report); that run "
        "was interrupted: run the batch again to finish it); 2 report.json file(s) lie below "
        "the folder from earlier runs, not read as the batch does not vouch for them: run the "
        f"batch again, or name them (armtrack summarize $(find {out} -name report.json -not "
        "-path '*/.*'))"]


def test_a_still_period_far_from_the_configured_pose_is_a_warning_of_the_row(tmp_path):
    """The elbow sample (still with the elbow straight) under a config whose initial pose
    has the elbow at 90 deg: the row is ok, with calibrate's warning (the forearm's tilt
    of ~90 deg) in the summary and on its log line; with the right pose, no warning."""
    import shutil

    samples = Path(__file__).resolve().parents[1] / "data-samples"
    inp = tmp_path / "in"
    inp.mkdir()
    shutil.copy(samples / "elbow_flexion_right.h5", inp / "rec.h5")
    straight = "initial_pose_deg = [0.0, 0.0, 0.0, 0.0, 0.0]"
    text = (samples / "elbow_flexion_right.toml").read_text()
    assert straight in text
    (inp / "rec.toml").write_text(text.replace(straight, "initial_pose_deg = [0, 0, 0, 90, 0]"))
    out = tmp_path / "out"
    r = run(inp, "-o", out, "--no-figures", "--no-progress")
    assert r.exit_code == 0, r.output + r.stderr
    (row,) = summary(out)["recordings"]
    (warning,) = row["warnings"]
    assert warning.startswith(f"{inp / 'rec.h5'}: the still period's gravity differs")
    assert "the forearm sensor's by" in warning and f"; warning: {warning}" in r.output
    (inp / "rec.toml").write_text(text)
    assert run(inp, "-o", out, "--no-figures", "--no-progress").exit_code == 0
    (row,) = summary(out)["recordings"]
    assert row["status"] == "ok" and "warnings" not in row  # redone (config changed), quiet


def test_a_log_reader_that_goes_away_does_not_stop_the_study(tmp_path):
    """`armtrack batch ... | tee log` with tee killed: before, the first log line's EPIPE
    ended the run without a summary. Now the log is dropped and the study finishes: both
    recordings tracked, the summary written, exit 0, nothing on stderr."""
    src = tmp_path / "study"
    src.mkdir()
    for i in range(2):
        make_recording(src / f"r{i}.h5", 6.0, seed=20 + i)
    out = tmp_path / "out"
    read_end, write_end = os.pipe()
    os.close(read_end)  # nobody reads: the first write fails with EPIPE
    try:
        proc = subprocess.run([sys.executable, "-m", "armtrack", "batch", str(src), "-o",
                               str(out), "--jobs", "1", "--no-figures", "--no-progress"],
                              stdout=write_end, stderr=subprocess.PIPE, text=True,
                              env={**os.environ, **ENV}, timeout=300)
    finally:
        os.close(write_end)
    assert (proc.returncode, proc.stderr) == (0, "")
    assert statuses(out) == {"r0.h5": "ok", "r1.h5": "ok"}
    assert (out / "r0.angles.csv").is_file() and (out / "r1.angles.csv").is_file()


def test_a_skipped_recording_of_an_older_manifest_gets_its_elevation_from_its_report(tmp_path):
    """Manifests written before the summary had the humeral elevation hold the five RMSEs
    only; a skipped row then takes the elevation from the report.json compare wrote (which
    has had it since the elevation was scored), and keeps the five where it cannot."""
    five = dict.fromkeys(ANGLE_COLUMNS, 1.5)
    report = tmp_path / "report.json"
    report.write_text(json.dumps({"derived": {"humeral_elevation_deg": {"rmse": 0.75}}}))
    got = batch._with_elevation(five, str(report))
    assert got == {**five, "humeral_elevation_deg": 0.75}
    assert batch._with_elevation(got, "/nonexistent/report.json") == got  # already there
    assert batch._with_elevation(five, None) == five  # never compared
    assert batch._with_elevation(five, str(tmp_path / "gone.json")) == five  # unreadable
    report.write_text(json.dumps({"derived": {}}))  # a report before the elevation
    assert batch._with_elevation(five, str(report)) == five
    report.write_text(json.dumps({"derived": {"humeral_elevation_deg": {"rmse": None}}}))
    assert batch._with_elevation(five, str(report)) == {**five, "humeral_elevation_deg": None}


def test_a_file_name_that_is_not_utf8_is_processed_like_any_other(tmp_path):
    """Names copied from Windows or a USB stick may be Latin-1 bytes ('M\\xfcller.h5'):
    before, the summary CSV failed with a traceback (and the compared recording's report);
    now every output is written, the name as the file system has it."""
    src = tmp_path / "in"
    name = os.fsdecode(b"M\xfcller")  # a surrogate-escaped str, as os.listdir gives it
    copy_sample("elbow_flexion_right", src, name, (".h5", ".optical.csv", ".toml"))
    out = tmp_path / "out"
    r = run(src, "-o", out, "--jobs", "1", "--no-figures")
    assert r.exit_code == 0, r.output
    doc = summary(out)
    assert [x["status"] for x in doc["recordings"]] == ["ok"]
    assert doc["recordings"][0]["recording"] == f"{name}.h5"
    assert doc["recordings"][0]["rmse_deg"]["elbow_flexion_deg"] < 1.0  # deg; the noise sample
    raw = (out / batch.SUMMARY_CSV).read_bytes()
    raw.decode("utf-8")  # the CSV stays UTF-8 (pandas, spreadsheets read it)...
    assert b"\nM\\udcfcller.h5,ok," in raw  # ...the odd byte written as an escape
    assert (out / f"{name}.report" / "report.md").is_file()
    assert run(src, "-o", out, "--jobs", "1", "--no-figures").exit_code == 0  # and again
    assert statuses(out) == {f"{name}.h5": "skipped"}


def test_one_flat_optical_file_for_two_recordings_fails_them_both(tmp_path):
    """Two subjects' reach.h5 would both find DIR/reach.csv in a flat --optical-dir: each
    scored against one subject's reference, silently (the audit's case: 93.6 deg elbow
    RMSE, status ok). Both fail, naming the file and the recordings; with a sub folder per
    subject each finds its own, and the summary's optical column says which."""
    import shutil

    src, opt = tmp_path / "in", tmp_path / "opt"
    for sub, sample in (("s01", "elbow_flexion_right"), ("s02", "touch_nose_right")):
        copy_sample(sample, src / sub, "reach", (".h5", ".toml"))
    opt.mkdir()
    shutil.copy(SAMPLES / "elbow_flexion_right.optical.csv", opt / "reach.csv")
    out = tmp_path / "out"
    r = run(src, "-o", out, "--optical-dir", opt, "--jobs", "1", "--no-figures")
    assert r.exit_code == 1, r.output
    rows = {x["recording"]: x for x in summary(out)["recordings"]}
    for key in ("s01/reach.h5", "s02/reach.h5"):
        assert rows[key]["status"] == "failed"
        assert rows[key]["error"] == (
            f"{opt / 'reach.csv'}: the optical reference of 2 recordings (s01/reach.h5, "
            "s02/reach.h5), found by name directly in --optical-dir: give each its own in "
            "--optical-dir's sub folders (DIR/<sub folder>/NAME.optical.csv), or remove it and "
            "put each one's NAME.optical.csv beside its recording")
    (opt / "s01").mkdir()
    shutil.move(opt / "reach.csv", opt / "s01" / "reach.csv")
    r = run(src, "-o", out, "--optical-dir", opt, "--jobs", "1", "--no-figures")
    assert r.exit_code == 0, r.output
    with open(out / batch.SUMMARY_CSV, newline="") as fh:
        table = {t["recording"]: t for t in csv.DictReader(fh)}
    assert table["s01/reach.h5"]["optical"] == str(opt / "s01" / "reach.csv")
    assert table["s02/reach.h5"]["optical"] == ""  # none: tracked, not compared
    assert float(table["s01/reach.h5"]["rmse_elbow_flexion_deg"]) < 1.0  # deg, its own


def test_linked_subject_folders_are_searched_once(tmp_path):
    """Subject folders that are symbolic links to where the data live are searched (before:
    skipped without a word); a link back up (a loop) or to a folder already searched adds
    nothing."""
    data = tmp_path / "data" / "s01"
    data.mkdir(parents=True)
    make_recording(data / "a.h5", 6.0, seed=1)
    src = tmp_path / "in"
    (src / "s02").mkdir(parents=True)
    make_recording(src / "s02" / "b.h5", 6.0, seed=2)
    (data / "deeper").mkdir()
    make_recording(data / "deeper" / "c.h5", 6.0, seed=3)
    os.symlink(data, src / "s01")
    os.symlink(src, src / "s02" / "loop")  # back to the top
    os.symlink(data, src / "s03")  # s01 again
    os.symlink(src / "s02", src / "a-latest")  # an alias sorting before the real s02
    assert [p.relative_to(src).as_posix() for p in batch.discover(src)] == [
        "s01/a.h5", "s01/deeper/c.h5", "s02/b.h5"]
    # the input folder itself a link: its real sub folders keep their paths
    os.symlink(src, tmp_path / "study")
    assert [p.relative_to(tmp_path / "study").as_posix()
            for p in batch.discover(tmp_path / "study")] == ["s01/a.h5", "s01/deeper/c.h5",
                                                             "s02/b.h5"]


def test_an_empty_input_folder_does_not_wipe_a_studys_summary(tmp_path):
    """An input share not mounted at night looks like an empty folder: with outputs of an
    earlier run in OUTPUT_DIR, exit 1 with one line, and the summary left as it was."""
    src = tmp_path / "in"
    src.mkdir()
    make_recording(src / "a.h5", 6.0, seed=1)
    out = tmp_path / "out"
    assert run(src, "-o", out, "--jobs", "1").exit_code == 0
    before = (out / batch.SUMMARY_JSON).read_bytes()
    empty = tmp_path / "unmounted"
    empty.mkdir()
    r = run(empty, "-o", out, "--jobs", "1")
    assert r.exit_code == 1, r.output
    assert (f"error: no *.h5 recordings found below {empty}, but {out} holds the outputs of 1 "
            "recording(s) from an earlier run: is the input folder mounted") in r.output
    assert (out / batch.SUMMARY_JSON).read_bytes() == before
    assert not (out / batch.LOCK_NAME).exists()
    # a first run on an empty folder has nothing to protect: a warning, exit 0
    r = run(empty, "-o", tmp_path / "new", "--jobs", "1")
    assert r.exit_code == 0 and "warning: no *.h5 recordings found" in r.output


def test_skipped_rows_keep_their_warnings_and_find_a_moved_report(tmp_path, monkeypatch):
    """A row's warnings are in the manifest, so a skipped rerun repeats them (log line, JSON,
    the CSV's warnings column); a skipped row's report is where the outputs are now, after
    the output folder was moved."""
    import shutil

    src = tmp_path / "in"
    copy_sample("elbow_flexion_right", src, "a", (".h5", ".optical.csv"))
    # a config whose start pose is outside the range of motion: a warning for the row
    toml = (SAMPLES / "elbow_flexion_right.toml").read_text().replace(
        "initial_pose_deg = [0.0, 0.0, 0.0, 0.0, 0.0]", "initial_pose_deg = [0, 0, 0, 170, 0]")
    (src / "a.toml").write_text(toml)
    out = tmp_path / "out"
    r = run(src, "-o", out, "--jobs", "1", "--no-figures")
    assert r.exit_code == 0, r.output
    want = (f"{src / 'a.toml'}: [calibration] initial_pose_deg: elbow_flexion_deg 170 is "
            "outside the range of motion")
    (row,) = summary(out)["recordings"]
    assert any(w.startswith(want) for w in row["warnings"])
    moved = tmp_path / "moved"
    shutil.move(out, moved)
    r = run(src, "-o", moved, "--jobs", "1", "--no-figures")
    assert r.exit_code == 0 and want in r.output  # the log line repeats it
    (row,) = summary(moved)["recordings"]
    assert row["status"] == "skipped" and any(w.startswith(want) for w in row["warnings"])
    assert row["report"] == str(moved / "a.report" / "report.json")
    with open(moved / batch.SUMMARY_CSV, newline="") as fh:
        (line,) = list(csv.DictReader(fh))
    assert want in line["warnings"] and line["optical"] == str(src / "a.optical.csv")


def test_an_internal_errors_traceback_is_kept_and_shown_with_debug(tmp_path, monkeypatch):
    """'internal error ... please report it' now leaves something to report: the traceback
    in batch-summary.json, and on stderr with --debug."""
    src = tmp_path / "in"
    src.mkdir()
    make_recording(src / "a.h5", 6.0, seed=1)

    def bug(*_a, **_k):
        raise KeyError("simulated bug")

    monkeypatch.setattr(batch, "_track_and_compare", bug)
    job, = batch.plan_jobs(src, tmp_path / "out")
    row = batch.run_job(job)
    assert row["error"] == "internal error (KeyError: 'simulated bug'); please report it"
    assert "KeyError: 'simulated bug'" in row["traceback"]
    batch.write_summary(tmp_path / "out", [row], {})
    assert "KeyError" in summary(tmp_path / "out")["recordings"][0]["traceback"]
    from armtrack.cli import cmd_batch

    shown = []
    monkeypatch.setattr(cmd_batch, "_say", lambda text, err=False: shown.append((text, err)))
    rep = cmd_batch._Reporter(1, terminal=False, debug=True)
    rep.result({**row, "run_time_s": 0.1})
    assert shown[-1][1] is True and shown[-1][0].startswith("Traceback (most recent call")


def test_a_batch_into_a_folder_inside_another_runs_output_is_refused(tmp_path):
    """A subject re-run by hand into OUTPUT_DIR/s01 while the nightly run writes OUTPUT_DIR
    (before: each removed the other's live temporary files and wrote the same outputs):
    whichever comes second is refused, exit 1, naming the other's lock."""
    out = tmp_path / "out"
    (out / "s01").mkdir(parents=True)
    nightly = batch.BatchLock(out)
    nightly.acquire()
    try:
        with pytest.raises(batch.BatchLocked, match=(
                rf"another armtrack batch \(pid {os.getpid()} on .*\) is writing {out}, which "
                rf"holds this output folder \(its lock {out / batch.LOCK_NAME}\)")):
            batch.BatchLock(out / "s01").acquire()
        src = tmp_path / "in"
        src.mkdir()
        make_recording(src / "a.h5", 6.0, seed=1)
        r = run(src, "-o", out / "s01", "--jobs", "1")
        assert r.exit_code == 1 and "which holds this output folder" in r.stderr
        assert not (out / "s01" / batch.LOCK_NAME).exists()  # its own lock given back
    finally:
        nightly.release()
    by_hand = batch.BatchLock(out / "s01")
    by_hand.acquire()
    try:
        with pytest.raises(batch.BatchLocked, match=rf"is writing into {out / 's01'}, inside "
                                                    "this output folder"):
            batch.BatchLock(out).acquire()
    finally:
        by_hand.release()
    # a lock file below that no live run holds (left by a killed run) refuses nothing
    (out / "s01" / batch.LOCK_NAME).write_text('{"pid": 1, "host": "elsewhere"}\n')
    lock = batch.BatchLock(out)
    assert lock.acquire() is None
    lock.release()


def test_an_unusable_optical_file_keeps_the_angles(tmp_path):
    """Markers lost throughout (every angle empty): before, the recording failed and its
    good angles were thrown away. Now the angles are written, the row is ok with a warning
    naming the optical file, a rerun skips it (warning repeated), and a fixed optical file
    redoes it with the report."""
    src = tmp_path / "in"
    copy_sample("elbow_flexion_right", src, "a", (".h5", ".toml"))
    good = pd.read_csv(SAMPLES / "elbow_flexion_right.optical.csv")
    lost = good.copy()
    lost.loc[:, [c for c in lost.columns if c != "time_s"]] = np.nan
    lost.to_csv(src / "a.optical.csv", index=False)
    out = tmp_path / "out"
    r = run(src, "-o", out, "--jobs", "1", "--no-figures")
    assert r.exit_code == 0, r.output
    (row,) = summary(out)["recordings"]
    assert row["status"] == "ok" and row["report"] is None and row["rmse_deg"] is None
    (w,) = [x for x in row["warnings"] if x.startswith("not compared")]
    assert w.startswith(f"not compared (the angles are written): {src / 'a.optical.csv'}: ")
    assert w.endswith("; fix the optical file and run again for the report")
    assert pd.read_csv(out / "a.angles.csv").shape[0] == 1025  # every sample tracked
    assert not (out / "a.report").exists()
    res = CliRunner().invoke(main, ["summarize", str(out), "-o", str(tmp_path / "s")], env=ENV)
    assert res.exit_code == 2  # nothing to summarize; and it says why, apart from "no optical"
    assert ("of the 1 recording(s) it lists, 0 failed and 0 had no optical reference (no "
            "report), 1 an optical file that could not be compared") in res.stderr
    r = run(src, "-o", out, "--jobs", "1", "--no-figures")
    assert statuses(out) == {"a.h5": "skipped"} and "not compared" in r.output
    good.to_csv(src / "a.optical.csv", index=False)  # the markers found again
    r = run(src, "-o", out, "--jobs", "1", "--no-figures")
    (row,) = summary(out)["recordings"]
    assert row["status"] == "ok" and row["rmse_deg"]["elbow_flexion_deg"] < 1.0
    assert (out / "a.report" / "report.json").is_file() and not row.get("warnings")


def test_quiet_logs_only_what_needs_a_look_and_a_failure_leaves_no_empty_folder(tmp_path):
    """--quiet (cron mail that does not grow with the study): the start line, the failed
    or warned recordings' lines and the final line; a recording that failed in a sub folder
    of its own leaves no empty output folder behind."""
    src = tmp_path / "in"
    (src / "s01").mkdir(parents=True)
    (src / "s02").mkdir()
    make_recording(src / "s01" / "a.h5", 6.0, seed=1)
    nan_gyro(make_recording(src / "s02" / "b.h5", 6.0, seed=2), 100, 110)
    out = tmp_path / "out"
    r = run(src, "-o", out, "--jobs", "1", "--quiet")
    assert r.exit_code == 1
    lines = r.output.splitlines()
    assert len(lines) == 3, lines
    assert "armtrack batch" in lines[0] and " FAILED  s02/b.h5: " in lines[1]
    assert "batch finished: 1 ok, 0 skipped" in lines[2]
    assert not (out / "s02").exists()  # before: an empty folder per failed recording
    r = run(src, "-o", out, "--jobs", "1", "--quiet")  # the good one skipped: not logged
    assert [x for x in r.output.splitlines() if "s01/a.h5" in x] == []


def test_an_interrupted_batch_inside_a_python_session_gives_the_signals_back(tmp_path,
                                                                              monkeypatch):
    """Run in process (a notebook, CliRunner), an interrupted batch writes its summary and
    then puts SIGINT and SIGTERM back (as the command itself it leaves them ignored until
    the process exits, test_a_timeout_signalling_twice_still_gets_the_summary): before,
    the session's Ctrl-C stayed ignored."""
    src = tmp_path / "in"
    src.mkdir()
    make_recording(src / "a.h5", 6.0, seed=1)
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)

    def interrupted_run(*_a, **_k):
        os.kill(os.getpid(), signal.SIGTERM)  # a cron timeout, in the middle of the work
        time.sleep(5)  # the handler raises KeyboardInterrupt here
        raise AssertionError("not interrupted")

    monkeypatch.setattr(batch, "run_local", interrupted_run)
    r = run(src, "-o", tmp_path / "out", "--jobs", "1")
    assert r.exit_code == 130, r.output
    assert summary(tmp_path / "out")["interrupted"] is True
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before
