"""Outputs that would overwrite an input, or cannot be written: one line, exit 2, inputs
untouched and no output left behind (CliRunner, fixed NO_COLOR / COLUMNS)."""

from __future__ import annotations

import errno
import hashlib
import json
import os
import shutil
from pathlib import Path

import pytest
from _helpers import one_error_line
from click.testing import CliRunner

from armtrack.cli import main
from armtrack.config import ANGLE_COLUMNS

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "data-samples" / "elbow_flexion_right"
ENV = {"NO_COLOR": "1", "COLUMNS": "120"}


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args], env=ENV)


@pytest.fixture
def work(tmp_path):
    for suffix in (".h5", ".toml", ".optical.csv"):
        shutil.copy(f"{SAMPLE}{suffix}", tmp_path / f"rec{suffix}")
    r = run("calibrate", tmp_path / "rec.h5", "-c", tmp_path / "rec.toml",
            "-o", tmp_path / "s.json")
    assert r.exit_code == 0, r.output
    return tmp_path


def _digests(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.iterdir()) if p.is_file()}


@pytest.mark.parametrize("args,clash", [
    (["track", "rec.h5", "-o", "rec.h5"], "rec.h5"),
    (["track", "rec.h5", "-c", "rec.toml", "-o", "rec.toml"], "rec.toml"),
    # the sidecar of s.csv is s.json, the calibration the command reads
    (["track", "rec.h5", "--calibration", "s.json", "-o", "s.csv"], "s.json"),
    (["track", "rec.h5", "--initial-pose-from", "rec.optical.csv", "-o", "rec.optical.csv"],
     "rec.optical.csv"),
    (["calibrate", "rec.h5", "-o", "rec.h5"], "rec.h5"),
    (["calibrate", "rec.h5", "-c", "rec.toml", "-o", "rec.toml"], "rec.toml"),
    (["calibrate", "rec.h5", "--initial-pose-from", "rec.optical.csv", "-o",
      "rec.optical.csv"], "rec.optical.csv"),
    (["simulate", "still", "-c", "rec.toml", "-o", "rec"], "rec.toml"),
])
def test_an_output_that_is_an_input_is_refused(work, args, clash):
    """Before: exit 0, the recording, config, calibration or reference overwritten."""
    before = _digests(work)
    r = run(*[work / a if a.endswith((".h5", ".toml", ".json", ".csv")) or a == "rec" else a
              for a in args])
    line = one_error_line(r)
    assert f"is also an input ({work / clash})" in line and "choose another -o" in line
    assert _digests(work) == before  # nothing written, nothing overwritten


@pytest.mark.parametrize("cmd", [
    ["track", "rec.h5"], ["calibrate", "rec.h5"], ["simulate", "still"]])
def test_an_output_whose_folder_is_a_file_is_refused(work, cmd):
    """-o below an existing file: before, a FileExistsError traceback with exit 1."""
    (work / "afile").write_text("x")
    before = _digests(work)
    r = run(*[work / a if a.endswith(".h5") else a for a in cmd], "-o", work / "afile" / "x")
    line = one_error_line(r)
    # the message says what is wrong: not "File exists", which mkdir says
    assert line.startswith(f"armtrack: error: {work / 'afile'}")
    assert line.endswith(f"{work / 'afile'} is a file, not a folder; choose another -o")
    assert _digests(work) == before


def test_compare_refuses_an_output_below_a_file_before_printing(work, tmp_path):
    """compare -o afile/sub: refused up front (before, the whole table was printed and the
    command then failed on the first figure)."""
    (work / "afile").write_text("x")
    ang = tmp_path / "a.csv"
    ang.write_text("time_s," + ",".join(ANGLE_COLUMNS) + "\n0,0,0,0,0,0\n1,1,1,1,1,1\n")
    r = run("compare", ang, ang, "-o", work / "afile" / "sub")
    line = one_error_line(r)
    assert line == (f"armtrack: error: {work / 'afile' / 'sub'}: {work / 'afile'} is a file, "
                    "not a folder; choose another -o")
    assert r.stdout == ""


def test_import_into_a_folder_is_refused_and_leaves_no_temporary(tmp_path):
    """An -o that is a folder is refused before anything is read (click's check of the
    option): the message names the -o path, nothing is written, no .tmp remains."""
    from _helpers import real_arm_dot

    (tmp_path / "odir").mkdir()
    files = sorted((real_arm_dot() / "raw" / "IMU").glob("*_155835.csv.gz"))
    r = run("import", "xsens-dot", *files, "-o", tmp_path / "odir")
    line = one_error_line(r)
    # what is wrong, not the OS's "Device or resource busy" of a rename (for -o .)
    assert line == (f"armtrack: error: import xsens-dot: Invalid value for '-o' / '--output': "
                    f"File '{tmp_path / 'odir'}' is a directory.")
    assert list((tmp_path / "odir").iterdir()) == []
    assert [p.name for p in tmp_path.iterdir()] == ["odir"]


def test_a_full_disk_names_the_output_and_leaves_nothing(work, monkeypatch):
    """The disk fills while the angles are written: the line names the -o file (before:
    'cannot write it: No space left on device (check the -o path...)', no file named)."""
    def disk_full(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    before = _digests(work)
    monkeypatch.setattr(os, "fsync", disk_full)
    out = work / "o" / "a.csv"
    r = run("track", work / "rec.h5", "-c", work / "rec.toml", "--self-calibration", "off",
            "-o", out)
    line = one_error_line(r)
    assert line == (f"armtrack: error: {out}: cannot write it: No space left on device (free "
                    "space on its disk, or choose another -o)")
    assert _digests(work) == before and list((work / "o").iterdir()) == []


@pytest.mark.parametrize("cmd,out", [
    (["track", "rec.h5", "--self-calibration", "off"], "link/a.csv"),
    (["batch", "."], "link/out"),
    (["summarize", "rep"], "link"),
])
def test_an_output_below_a_dangling_symlink_says_so(work, cmd, out):
    """-o through a symbolic link whose target is gone (an unmounted share): before,
    'cannot write it: File exists (check the -o path ...)', mkdir's words."""
    (work / "link").symlink_to(work / "gone")
    (work / "rep").mkdir()
    (work / "rep" / "report.json").write_text(json.dumps({
        "angles": {}, "clock_offset_s": 0.0, "offsets_deg": {}, "excluded_fraction": 0.0}))
    r = run(*[work / a if a.endswith(".h5") or a in (".", "rep") else a for a in cmd],
            "-o", work / out)
    line = one_error_line(r)
    assert line.endswith(f"{work / 'link'} is a symbolic link to {work / 'gone'}, which does "
                         "not exist; create that folder or choose another -o")
    assert not (work / "gone").exists()


@pytest.mark.parametrize("command", [
    ["track", f"{SAMPLE}.h5", "-c", f"{SAMPLE}.toml"],
    ["calibrate", f"{SAMPLE}.h5", "-c", f"{SAMPLE}.toml"],
    ["plot", ROOT / "data-samples" / "README.md"],  # refused before the input is read
    ["optical", "markers.c3d"],
    ["import", "xsens-dot", "a.csv"],
])
def test_an_output_with_a_trailing_slash_is_refused_not_written_as_a_file(tmp_path, command):
    # 'newdir/' names a folder, but pathlib drops the slash: before, track wrote a CSV named
    # 'newdir' (and 'newdir.json') in the current folder
    out = f"{tmp_path / 'newdir'}/"
    r = run(*command, "-o", out)
    assert r.exit_code == 2
    assert f"'{out}' ends with '/', which names a folder; -o names the file to write" \
        in one_error_line(r)
    assert list(tmp_path.iterdir()) == []
