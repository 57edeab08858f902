"""`armtrack import xsens-dot` / `import csv`: DOT CSV exports and generic CSVs -> Opal v5.

The real trials (shared/real-arm-dot, beside the repository) must give exactly the arrays of
the converted files; synthetic exports check the parsing rules (sep line, trailing comma, zero
first row, deg/s, SampleTimeFine wraps, the clock origin) and every error path.
"""

from __future__ import annotations

import gzip
import math
import re
from pathlib import Path

import numpy as np
import pytest
from _helpers import ENV, one_error_line, real_arm_dot
from click.testing import CliRunner

from armtrack.cli import main
from armtrack.errors import InputError, UsageError
from armtrack.io.opal import read_raw_sensors
from armtrack.io.xsens import (
    WRAP_US,
    dot_to_raw_sensors,
    import_xsens_dot,
    parse_dot_name,
    parse_dot_text,
    read_dot_file,
)

DATA = real_arm_dot()
TRIALS = {1: ("01_N_cali", "154846"), 11: ("11_elbowFlexion", "155835"),
          13: ("13_shoulderFlexion", "160121")}

# The real recordings sit beside the repository as ../shared/real-arm-dot (CI copies shared/
# there too; see _helpers.real_arm_dot). They are required, not optional: a missing copy
# fails these tests loudly.
needs_data = pytest.mark.usefixtures("real_data_present")


@pytest.fixture
def real_data_present():
    assert (DATA / "raw" / "IMU").is_dir(), f"real-arm-dot data not found at {DATA}"


def run(*args):
    return CliRunner(env=ENV).invoke(main, [str(a) for a in args], catch_exceptions=False)




def raw_files(trial: int) -> list[Path]:
    return sorted((DATA / "raw" / "IMU").glob(f"*_{TRIALS[trial][1]}.csv.gz"))


# --------------------------------------------------------------------------- real data


@needs_data
@pytest.mark.parametrize("trial", [1, 11, 13])
def test_raw_trial_gives_the_converted_arrays(tmp_path, trial):
    out = tmp_path / "rec.h5"
    import_xsens_dot(raw_files(trial), out)
    mine = {s.sensor_id: s for s in read_raw_sensors(out)}
    ref = {s.sensor_id: s for s in read_raw_sensors(DATA / "converted" / f"{TRIALS[trial][0]}.h5")}
    assert sorted(mine) == sorted(ref)  # ids: the MACs of the file names
    for sid, r in ref.items():
        m = mine[sid]
        assert m.label == r.label and m.fs == r.fs == 120.0
        np.testing.assert_array_equal(m.time_us, r.time_us)  # integers: exactly equal
        # 1e-9 as the issue asks; the values are the same doubles (0.0 measured), the gyro
        # is deg -> rad in both (round-off 1e-16 rad/s at most)
        for name in ("acc", "gyro", "mag"):
            np.testing.assert_allclose(getattr(m, name), getattr(r, name), rtol=0, atol=1e-9)


@needs_data
def test_cli_imports_a_real_trial_and_reports_the_clock_origin(tmp_path):
    out = tmp_path / "t11.h5"
    res = run("import", "xsens-dot", *raw_files(11), "-o", out, "--label", "4RLA=Forearm")
    assert res.exit_code == 0, res.output
    assert "SampleTimeFine 3433.330552 s (sensor 7DC614D56042)" in res.stdout
    assert "2023-01-10T15:58:35.000000Z" in res.stdout
    labels = {s.sensor_id: s.label for s in read_raw_sensors(out)}
    assert labels == {"80710194DFC4": "Sternum", "0A8BB2DFBE36": "Right Upper Arm",
                      "7DC614D56042": "Forearm"}


@needs_data
def test_a_file_cut_short_is_imported_with_a_warning(tmp_path):
    # the upper-arm export of trial 11 cut after 400 data lines (a download that stopped at a
    # line's end: every line whole, so nothing to refuse; 399 samples at 120 Hz, 3.3 s): the
    # import says the sensors end 9.4 s apart, instead of silently giving a 3.3 s recording
    files = raw_files(11)
    ua = next(f for f in files if "RUA" in f.name)
    lines = gzip.decompress(ua.read_bytes()).decode().splitlines(keepends=True)
    cut = tmp_path / ua.name
    cut.write_bytes(gzip.compress("".join(lines[:400]).encode()))
    res = run("import", "xsens-dot", *[cut if f == ua else f for f in files], "-o",
              tmp_path / "t.h5")
    assert res.exit_code == 0, res.output
    warning = [ln for ln in res.stderr.splitlines() if "warning" in ln]
    assert len(warning) == 1
    assert "the sensors end 9.4 s apart" in warning[0] and "a file cut short" in warning[0]
    # the whole files: no warning
    res = run("import", "xsens-dot", *files, "-o", tmp_path / "u.h5")
    assert res.exit_code == 0 and "warning" not in res.stderr


@needs_data
def test_other_session_trials_import(tmp_path):
    """Trials 3 and 6 have no converted file; they must import and keep 120 Hz stamps."""
    for stamp in ("155153", "155427"):
        files = sorted((DATA / "raw" / "IMU").glob(f"*_{stamp}.csv.gz"))
        res = import_xsens_dot(files, tmp_path / f"{stamp}.h5")
        for s in res.sensors:
            steps = np.diff(s.time_us.astype(np.int64))
            assert steps.min() > 0 and abs(np.median(steps) - 8333) <= 1


# --------------------------------------------------------------------------- synthetic exports


HEADER = ("PacketCounter,SampleTimeFine,Quat_W,Quat_X,Quat_Y,Quat_Z,Acc_X,Acc_Y,Acc_Z,"
          "Gyr_X,Gyr_Y,Gyr_Z,Mag_X,Mag_Y,Mag_Z,")


def dot_text(stf, seed=0, zero_row=True, sep_line=True, header=HEADER):
    """A DOT export's text: stf (N,) ints; the first row all-zero Acc/Gyr if zero_row."""
    rng = np.random.default_rng(seed)
    lines = (["sep=,"] if sep_line else []) + [header]
    for k, t in enumerate(stf):
        acc = rng.normal(size=3) if not (zero_row and k == 0) else np.zeros(3)
        gyr = rng.normal(scale=50, size=3) if not (zero_row and k == 0) else np.zeros(3)
        floats = [1.0, 0.0, 0.0, 0.0, *acc, *gyr, *rng.normal(size=3)]
        lines.append(", ".join([str(k), str(int(t))] + [repr(float(v)) for v in floats])
                     + ", ")
    return "\n".join(lines) + "\n"


def write_dot(folder: Path, name: str, text: str, gz: bool = True) -> Path:
    p = folder / name
    p.write_bytes(gzip.compress(text.encode()) if gz else text.encode())
    return p


def test_name_gives_segment_mac_and_clock():
    code, mac, clock = parse_dot_name("3RUA_0a8bb2dfbe36_20230110_155835.csv.gz")
    assert (code, mac) == ("RUA", "0A8BB2DFBE36")
    assert clock is not None and clock.isoformat() == "2023-01-10T15:58:35+00:00"
    assert parse_dot_name("mydata.csv") == ("", "", None)


def test_parse_drops_zero_row_converts_deg_and_keeps_plain_text_equal(tmp_path):
    stf = 1000 + 8333 * np.arange(6)
    text = dot_text(stf, seed=3)
    gz = read_dot_file(write_dot(tmp_path, "1TRK_AAAAAAAAAAAA_20230110_120000.csv.gz", text))
    plain = read_dot_file(write_dot(tmp_path, "1TRK_AAAAAAAAAAAA_20230110_120000.csv", text,
                                    gz=False))
    assert gz.dropped_zero_row and gz.stf_us.tolist() == stf[1:].tolist()
    rows = [line.split(",") for line in text.splitlines()[3:]]
    deg = np.array([[float(c) for c in r[9:12]] for r in rows])
    np.testing.assert_allclose(gz.gyro, np.deg2rad(deg), rtol=0, atol=1e-15)  # same doubles
    for name in ("stf_us", "acc", "gyro", "mag"):
        np.testing.assert_array_equal(getattr(gz, name), getattr(plain, name))
    # without the sep= line and without a zero row nothing is dropped
    f = parse_dot_text(dot_text(stf, zero_row=False, sep_line=False), "x.csv")
    assert not f.dropped_zero_row and f.stf_us.size == 6


def test_wrapping_sample_time_fine_is_unwrapped_across_sensors(tmp_path):
    """One sensor's counter passes 2^32 before the other's first sample: Time stays on one
    clock, the origin is the earliest sample (after the zero rows) and its file name gives
    the clock (sensor B's name says 12:00:01 and is not used)."""
    start_a = WRAP_US - 3 * 8333  # sensor A wraps after its 3rd sample
    a = (start_a + 8333 * np.arange(8)) % WRAP_US
    b = (start_a + 8333 * 4 + 8333 * np.arange(6)) % WRAP_US  # starts after the wrap
    fa = read_dot_file(write_dot(tmp_path, "3RUA_AAAAAAAAAAAA_20230110_120000.csv.gz",
                                 dot_text(a, seed=1)))
    fb = read_dot_file(write_dot(tmp_path, "4RLA_BBBBBBBBBBBB_20230110_120001.csv.gz",
                                 dot_text(b, seed=2)))
    assert np.all(np.diff(fa.stf_us) == 8333)
    res = dot_to_raw_sensors([fb, fa])  # order given is kept
    t0 = 1673352000 * 10**6  # 2023-01-10 12:00:00 UTC, sensor A's file clock
    ua, fo = res.sensors[1], res.sensors[0]
    assert res.origin_id == "AAAAAAAAAAAA" and res.start_us == t0 and res.fs == 120.0
    assert ua.time_us.tolist() == (t0 + 8333 * np.arange(7)).tolist()
    assert fo.time_us.tolist() == (t0 + 8333 * (4 + np.arange(5))).tolist()
    assert (ua.label, fo.label) == ("Right Upper Arm", "Right Wrist")


def test_labels_by_file_mac_or_code_and_start_utc_override(tmp_path):
    from datetime import UTC, datetime

    p = write_dot(tmp_path, "1TRK_AAAAAAAAAAAA_20230110_120000.csv.gz", dot_text([5, 8338, 16671]))
    f = read_dot_file(p)
    for key in (p.name, "1TRK_AAAAAAAAAAAA_20230110_120000", "AAAAAAAAAAAA", "TRK", "1TRK",
                str(p)):
        assert dot_to_raw_sensors([f], {key: "Chest"}).sensors[0].label == "Chest"
    when = datetime(2024, 5, 6, 7, 8, 9, tzinfo=UTC)
    res = dot_to_raw_sensors([f], start_utc=when)
    assert int(res.sensors[0].time_us[0]) == int(when.timestamp()) * 10**6
    with pytest.raises(UsageError, match="no input file matches 'RUA'"):
        dot_to_raw_sensors([f], {"RUA": "x"})


# --------------------------------------------------------------------------- errors

GOOD = dot_text(1000 + 8333 * np.arange(5))


def mangle(text: str, line: int, column: int, value: str) -> str:
    """text with cell ``column`` (0-based) of 0-based line ``line`` replaced by ``value``."""
    lines = text.splitlines()
    cells = lines[line].split(",")
    cells[column] = value
    lines[line] = ",".join(cells)
    return "\n".join(lines) + "\n"


BAD_CASES = {  # name: (text, gzip it, what the error says)
    "missing_columns": (GOOD.replace("Gyr_X,Gyr_Y,Gyr_Z,", "Gx,Gy,Gz,"), True,
                        "missing column(s) Gyr_X, Gyr_Y, Gyr_Z"),
    "non_numeric": (mangle(GOOD, 4, 7, " abc"), True, "line 5, column Acc_Y: 'abc' is not"),
    "empty_cell": (mangle(GOOD, 5, 1, " "), True, "line 6, column SampleTimeFine: an empty"),
    "no_rows": ("sep=,\n" + HEADER + "\n", True, "no data rows"),
    "only_zero_row": ("\n".join(GOOD.splitlines()[:3]) + "\n", True, "only the all-zero"),
    "unsorted": (dot_text([1000, 9333, 17666, 9400, 30000]), True, "is not increasing"),
    "repeated_stamp": (dot_text([1000, 9333, 17666, 17666]), True, "is not increasing"),
    "short_line": (GOOD + "9, 123, 1.0\n", True, "fields but the header"),
    "not_gzip": (GOOD, False, "not gzip data"),
    "empty_file": ("", True, "the file is empty"),
}


@pytest.mark.parametrize("case", sorted(BAD_CASES))
def test_mangled_csv_is_one_clear_error_and_no_output(tmp_path, case):
    text, gz, expected = BAD_CASES[case]
    good = write_dot(tmp_path, "1TRK_AAAAAAAAAAAA_20230110_120000.csv.gz", GOOD)
    bad = tmp_path / "3RUA_BBBBBBBBBBBB_20230110_120000.csv.gz"
    bad.write_bytes(gzip.compress(text.encode()) if gz else text.encode())
    with pytest.raises(InputError, match=re.escape(expected)):
        read_dot_file(bad)
    out = tmp_path / "out" / "rec.h5"
    line = one_error_line(run("import", "xsens-dot", good, bad, "-o", out))
    assert bad.name in line and expected in line
    assert not out.exists()
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def test_truncated_gzip_and_binary_and_missing_file(tmp_path):
    data = gzip.compress(GOOD.encode())
    trunc = tmp_path / "a_truncated.csv.gz"
    trunc.write_bytes(data[: len(data) // 2])
    binary = tmp_path / "b_binary.csv"
    binary.write_bytes(b"\xff\xfe\x00\x01" * 10)
    for path, expected in ((trunc, "truncated or corrupt"), (binary, "not UTF-8"),
                           (tmp_path / "none.csv.gz", "file not found")):
        out = tmp_path / "rec.h5"
        line = one_error_line(run("import", "xsens-dot", path, "-o", out))
        assert path.name in line and expected in line
        assert not out.exists()


def test_usage_errors_are_one_line(tmp_path):
    a = write_dot(tmp_path, "1TRK_AAAAAAAAAAAA_20230110_120000.csv.gz", GOOD)
    a2 = write_dot(tmp_path, "1TRK_AAAAAAAAAAAA_20230110_130000.csv.gz", GOOD)
    out = tmp_path / "rec.h5"
    assert "FILE=LABEL" in one_error_line(run("import", "xsens-dot", a, "-o", out,
                                              "--label", "nolabel"))
    assert "no input file matches" in one_error_line(
        run("import", "xsens-dot", a, "-o", out, "--label", "9XYZ=foo"))
    assert "more than one input file" in one_error_line(
        run("import", "xsens-dot", a, a2, "-o", out))
    assert "unknown format 'opal'" in one_error_line(run("import", "opal", a, "-o", out))
    assert "Missing option" in one_error_line(run("import", "xsens-dot", a))
    assert "--start-utc" in one_error_line(run("import", "xsens-dot", a, "-o", out,
                                               "--start-utc", "yesterday"))
    nameless = write_dot(tmp_path, "sensor.csv.gz", GOOD)
    assert "--start-utc" in one_error_line(run("import", "xsens-dot", nameless, "-o", out))
    assert not out.exists()


# --------------------------------------------------------------------------- generic CSV


def test_generic_csv_with_column_and_unit_mapping(tmp_path):
    rng = np.random.default_rng(11)
    n = 50
    files = []
    truth = {}
    for k, name in enumerate(("upper", "fore")):
        t_ms = 5.0 * k + 10.0 * np.arange(n)  # 100 Hz, the second starts 5 ms later
        acc_g = rng.normal(size=(n, 3))
        gyr_dps = rng.normal(scale=90, size=(n, 3))
        p = tmp_path / f"{name}.csv"
        lines = ["t;ax;ay;az;gx;gy;gz;extra;"]
        lines = ["sep=;"] + lines
        for i in range(n):
            lines.append(";".join(f"{v:.9f}" for v in (t_ms[i], *acc_g[i], *gyr_dps[i], 0.0))
                         + ";")
        p.write_text("\n".join(lines) + "\n")
        files.append(p)
        truth[name] = (t_ms, acc_g, gyr_dps)
    out = tmp_path / "rec.h5"
    res = run("import", "csv", *files, "-o", out, "--time", "t", "--time-unit", "ms",
              "--acc", "ax,ay,az", "--acc-unit", "g", "--gyro", "gx,gy,gz", "--gyro-unit",
              "deg/s", "--label", "upper=Right Upper Arm", "--start-utc",
              "2023-01-10T15:58:35")
    assert res.exit_code == 0, res.output
    got = {s.sensor_id: s for s in read_raw_sensors(out)}
    t0 = 1673366315 * 10**6
    for name, (t_ms, acc_g, gyr_dps) in truth.items():
        s = got[name]
        assert s.fs == 100.0 and s.mag is None
        assert s.time_us.tolist() == (t0 + np.rint(t_ms * 1000)).astype(np.int64).tolist()
        # values written with 9 decimals: 5e-10 g / deg/s of rounding, times the unit factor
        np.testing.assert_allclose(s.acc, acc_g * 9.80665, rtol=0, atol=1e-8)
        np.testing.assert_allclose(s.gyro, gyr_dps * math.pi / 180, rtol=0, atol=1e-10)
    assert got["upper"].label == "Right Upper Arm" and got["fore"].label == "fore"
    line = one_error_line(run("import", "csv", *files, "-o", tmp_path / "x.h5", "--time", "t",
                              "--acc", "ax,ay,az", "--gyro", "gx,gy,nope"))
    assert "missing column(s) nope" in line and "upper.csv" in line
    assert not (tmp_path / "x.h5").exists()


@needs_data
def test_sensors_of_two_recordings_are_refused(tmp_path):
    """The upper arm of trial 11 with the forearm of trial 13: their samples never overlap
    (0-12.7 s against 165.6-183.0 s on one clock). Before, the file was written and `track`
    failed later; now one line names both files and their spans, exit 2, no output."""
    files = [next((DATA / "raw" / "IMU").glob("3RUA_*_155835.csv.gz")),
             next((DATA / "raw" / "IMU").glob("4RLA_*_160121.csv.gz"))]
    out = tmp_path / "mix.h5"
    r = CliRunner(env=ENV).invoke(main, ["import", "xsens-dot", *map(str, files), "-o",
                                         str(out)])
    assert r.exit_code == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "do not overlap in time" in lines[0]
    assert f"{files[0].name} 0.0-12.7 s, {files[1].name} 165.6-183.0 s" in lines[0]
    assert not out.exists()


@needs_data
def test_sensors_at_different_rates_and_label_clashes_are_refused(tmp_path):
    """Before, each was written and only `info`/`track` found out: a 60 Hz upper arm with a
    120 Hz forearm both got Sample Rate 120 (the reader then took every other sample for a
    gap); two sensors with one label; one file named by two --label keys (the first won)."""
    files = raw_files(11)  # 1TRK, 3RUA, 4RLA at 120 Hz
    rua = next(f for f in files if f.name.startswith("3RUA"))
    rla = next(f for f in files if f.name.startswith("4RLA"))
    lines = gzip.decompress(rua.read_bytes()).decode().splitlines()
    data = [ln for ln in lines if ln[:1].isdigit()]
    head = [ln for ln in lines[: lines.index(data[0])]]
    half = tmp_path / rua.name.replace(".gz", "")
    half.write_text("\n".join(head + data[::2]) + "\n")  # every other sample: 60 Hz
    out = tmp_path / "rec.h5"
    line = one_error_line(run("import", "xsens-dot", half, rla, "-o", out))
    assert line == (f"armtrack: error: {half}: its samples come at 60 Hz, those of {rla.name} "
                    "at 120 Hz; armtrack tracks sensors sampled together: record (or export) "
                    "every sensor at one rate")
    line = one_error_line(run("import", "xsens-dot", rua, rla, "-o", out, "--label",
                              "RUA=Same", "--label", "RLA=Same"))
    assert f"{rua.name} and {rla.name} would both be labelled 'Same'" in line
    line = one_error_line(run("import", "xsens-dot", rua, rla, "-o", out, "--label", "RUA=A",
                              "--label", "3RUA=B"))
    assert f"--label RUA=A, --label 3RUA=B all name {rua.name}, with different labels" in line
    for rate in ("nan", "inf", "1e300"):
        line = one_error_line(run("import", "xsens-dot", rua, rla, "-o", out, "--rate", rate))
        assert "--rate must be a sample rate in Hz, above 0 and at most 10000" in line
    assert not out.exists()


def test_generic_csv_refuses_a_rate_that_is_not_a_number(tmp_path):
    p = tmp_path / "s.csv"
    p.write_text("t,ax,ay,az,gx,gy,gz\n0,0,0,9.81,0,0,0\n0.01,0,0,9.81,0,0,0\n")
    for rate in ("nan", "inf"):
        line = one_error_line(run("import", "csv", p, "-o", tmp_path / "x.h5", "--time", "t",
                                  "--acc", "ax,ay,az", "--gyro", "gx,gy,gz", "--rate", rate))
        assert "--rate must be a sample rate in Hz" in line
    assert not (tmp_path / "x.h5").exists()
