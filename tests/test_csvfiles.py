"""Joint-angle, optical, flag and segment CSVs: formats, round trips and one-line errors."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from armtrack.config import ANGLE_COLUMNS
from armtrack.errors import InputError
from armtrack.io.csvfiles import (
    SD_COLUMNS,
    iter_angles_csv,
    read_angles_csv,
    read_flag_csv,
    read_optical_csv,
    read_segments_csv,
    write_angles_csv,
    write_truth_csv,
)

HEADER = "time_s," + ",".join(ANGLE_COLUMNS)


def _data(n: int = 20, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 128.0
    return t, rng.normal(0.0, 40.0, (n, 5))


def _write(path, text: str):
    path.write_text(text, encoding="utf-8")
    return path


def _error(func, path) -> str:
    with pytest.raises(InputError) as info:
        func(path)
    msg = str(info.value)
    assert "\n" not in msg  # one line for the CLI
    assert str(path) in msg  # names the file
    return msg


# --------------------------------------------------------------------------- writers


def test_angles_round_trip_with_sd_and_extra(tmp_path):
    t, a = _data()
    sd = np.abs(a) / 10.0
    flags = (np.arange(t.size) % 2).astype(int)
    p = tmp_path / "angles.csv"
    write_angles_csv(p, t, a, sd, extra={"gated": flags, "nis": a[:, 0] / 3.0})
    lines = p.read_text().splitlines()
    assert lines[0] == HEADER + "," + ",".join(SD_COLUMNS) + ",gated,nis"
    assert SD_COLUMNS[0] == "shoulder_flexion_sd_deg"
    first = lines[1].split(",")
    assert first[0] == "0.000000" and first[1] == f"{a[0, 0]:.6f}"  # %.6f for time and angles
    assert first[-2] == "0"  # integer extras as integers
    df = read_angles_csv(p)
    assert list(df.columns[:6]) == ["time_s", *ANGLE_COLUMNS]
    # %.6f keeps 6 decimals: the round trip is exact to half a unit in the last place
    np.testing.assert_allclose(df["time_s"], t, atol=5e-7)
    np.testing.assert_allclose(df[list(ANGLE_COLUMNS)], a, atol=5e-7)
    np.testing.assert_allclose(df[list(SD_COLUMNS)], sd, atol=5e-7)
    np.testing.assert_array_equal(df["gated"], flags)


def test_truth_csv_has_no_sd_columns(tmp_path):
    t, a = _data()
    p = tmp_path / "truth.csv"
    write_truth_csv(p, t, a)
    assert p.read_text().splitlines()[0] == HEADER
    assert read_angles_csv(p).shape == (t.size, 6)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"angles_deg": np.zeros((20, 4))},
        {"sd_deg": np.zeros((19, 5))},
        {"extra": {"x": np.zeros(3)}},
        {"extra": {"elbow_flexion_deg": np.zeros(20)}},
        {"time_s": np.zeros(20)},  # not increasing
    ],
)
def test_writer_rejects_bad_arrays_and_leaves_no_file(tmp_path, kwargs):
    t, a = _data()
    args = {"time_s": t, "angles_deg": a, **kwargs}
    with pytest.raises(ValueError):
        write_angles_csv(tmp_path / "bad.csv", **args)
    assert list(tmp_path.iterdir()) == []  # atomic: neither the file nor a temporary


# --------------------------------------------------------------------------- angle reader


def test_wrong_header_says_what_was_expected(tmp_path):
    p = _write(tmp_path / "a.csv", "time,flexion\n0,1\n")
    msg = _error(read_angles_csv, p)
    assert "expected the first columns to be " + HEADER in msg
    assert "found time,flexion" in msg


def test_angle_columns_out_of_order_are_rejected(tmp_path):
    cols = ["time_s", *reversed(ANGLE_COLUMNS)]
    p = _write(tmp_path / "a.csv", ",".join(cols) + "\n" + ",".join(["0"] * 6) + "\n")
    assert "wrong header" in _error(read_angles_csv, p)


def test_missing_angle_cell_is_nan_but_text_is_an_error(tmp_path):
    p = _write(tmp_path / "a.csv", HEADER + "\n0,1,2,3,4,5\n0.1,1,,3,nan,5\n")
    df = read_angles_csv(p)
    assert np.isnan(df.loc[1, ANGLE_COLUMNS[1]]) and np.isnan(df.loc[1, ANGLE_COLUMNS[3]])
    p = _write(tmp_path / "b.csv", HEADER + "\n0,1,2,3,4,5\n0.1,1,2,abc,4,5\n")
    msg = _error(read_angles_csv, p)
    assert "'shoulder_rotation_deg'" in msg and "data row 2" in msg and "'abc'" in msg


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("", "empty file"),
        (HEADER + "\n", "no data rows"),
        (HEADER + "\n0,1,2,3,4,5\n0.2,1,2,3,4,5\n0.1,1,2,3,4,5\n", "not strictly increasing"),
        (HEADER + "\n0,1,2,3,4,5\n0,1,2,3,4,5\n", "not strictly increasing"),
        (HEADER + "\n0,1,2,3,4,5\n,1,2,3,4,5\n", "time_s is empty or NaN"),
        (HEADER + "\n0,1,2,3,4,5\n0.1,1,2,3,4,5,6,7\n", "not a valid CSV"),
    ],
)
def test_angle_reader_errors(tmp_path, text, words):
    p = _write(tmp_path / "a.csv", text)
    assert words in _error(read_angles_csv, p)


def test_missing_file_and_directory(tmp_path):
    assert "file not found" in _error(read_angles_csv, tmp_path / "nope.csv")
    assert "is a directory" in _error(read_optical_csv, tmp_path)


# --------------------------------------------------------------------------- optical reader


def test_optical_subset_any_order_extra_columns_ignored(tmp_path):
    text = ("elbow_flexion_deg,marker_count,time_s,shoulder_flexion_deg\n"
            "10,4,0.0,1\n,3,0.5,2\n12,4,1.0,nan\n")
    df = read_optical_csv(_write(tmp_path / "o.csv", text))
    assert list(df.columns) == ["time_s", "shoulder_flexion_deg", "elbow_flexion_deg"]
    assert np.isnan(df.loc[1, "elbow_flexion_deg"]) and np.isnan(df.loc[2, "shoulder_flexion_deg"])
    assert df["time_s"].dtype == np.float64


@pytest.mark.parametrize("header", ["time_s,marker_count", "t,elbow_flexion_deg"])
def test_optical_needs_time_and_an_angle(tmp_path, header):
    msg = _error(read_optical_csv, _write(tmp_path / "o.csv", header + "\n0,1\n"))
    assert "expected time_s and at least one of shoulder_flexion_deg" in msg
    assert "found " + header in msg


# --------------------------------------------------------------------------- flags, segments


def test_flag_csv_matches_optical_rows(tmp_path):
    text = "time_s,ref_ok,other\n0.000000,1,5\n0.016667,0,5\n0.033333,1,5\n"
    p = _write(tmp_path / "x.csv", text)
    t = np.array([0.0, 1 / 60, 2 / 60])
    np.testing.assert_array_equal(read_flag_csv(p, "ref_ok", t), [True, False, True])
    assert "has 3 data rows but the optical CSV has 2" in str(
        pytest.raises(InputError, read_flag_csv, p, "ref_ok", t[:2]).value)
    assert "the optical CSV's is" in str(
        pytest.raises(InputError, read_flag_csv, p, "ref_ok", t + 0.5).value)
    assert "no column 'ok'" in str(pytest.raises(InputError, read_flag_csv, p, "ok").value)
    bad = _write(tmp_path / "y.csv", "ref_ok\n1\n2\n")
    assert "must hold 0 or 1" in str(pytest.raises(InputError, read_flag_csv, bad).value)


def test_segments_csv(tmp_path):
    p = _write(tmp_path / "s.csv", "start_s,end_s,name\n3,8.5,reach\n8.5,12, touch nose \n")
    assert read_segments_csv(p) == [(3.0, 8.5, "reach"), (8.5, 12.0, "touch nose")]
    p = _write(tmp_path / "t.csv", "start,end,task\n1,2,a\n")
    assert "expected start_s,end_s,name" in _error(read_segments_csv, p)
    p = _write(tmp_path / "u.csv", "start_s,end_s,name\n5,4,a\n")
    assert "start_s < end_s" in _error(read_segments_csv, p)
    p = _write(tmp_path / "v.csv", "start_s,end_s,name\n1,4,\n")
    assert "empty name" in _error(read_segments_csv, p)


def test_reader_returns_plain_float_frame(tmp_path):
    t, a = _data()
    p = tmp_path / "a.csv"
    write_angles_csv(p, t, a)
    df = read_angles_csv(p)
    assert isinstance(df, pd.DataFrame)
    assert all(df[c].dtype == np.float64 for c in df.columns)


# --------------------------------------------------------------------------- chunked reading


def test_iter_angles_csv_equals_one_read_and_keeps_only_the_columns_asked(tmp_path):
    t, a = _data(50, seed=3)
    p = tmp_path / "a.csv"
    write_angles_csv(p, t, a, np.abs(a) / 10)
    whole = read_angles_csv(p)
    want = [ANGLE_COLUMNS[1], SD_COLUMNS[3]]
    chunks = list(iter_angles_csv(p, want, chunk_rows=7))
    assert [len(c) for c in chunks] == [7] * 7 + [1]
    joined = pd.concat(chunks)
    assert list(joined.columns) == ["time_s", *want]
    for c in ["time_s", *want]:  # the same floats as the whole-file reader
        np.testing.assert_array_equal(joined[c].to_numpy(), whole[c].to_numpy())


def test_iter_angles_csv_names_the_files_row_across_chunks(tmp_path):
    t, a = _data(30, seed=4)
    p = tmp_path / "a.csv"
    write_angles_csv(p, t, a)
    lines = p.read_text().splitlines()
    bad = lines.copy()
    cells = bad[23].split(",")  # data row 23, in the fourth chunk of 7
    cells[2] = "oops"
    bad[23] = ",".join(cells)
    _write(p, "\n".join(bad) + "\n")
    msg = _error(lambda q: list(iter_angles_csv(q, ANGLE_COLUMNS, chunk_rows=7)), p)
    assert "column 'shoulder_abduction_deg', data row 23: 'oops' is not a number" in msg
    # time going back at a chunk's first row (data row 15 = row 1 of the third chunk)
    back = lines.copy()
    cells = back[15].split(",")
    cells[0] = "0.0"
    back[15] = ",".join(cells)
    _write(p, "\n".join(back) + "\n")
    msg = _error(lambda q: list(iter_angles_csv(q, (), chunk_rows=7)), p)
    assert "time_s is not strictly increasing: data row 15 has 0.000000 s after" in msg
    # a column that is not there, a header only
    msg = _error(lambda q: list(iter_angles_csv(q, ["nosuch_deg"])), p)
    assert "has no column nosuch_deg" in msg
    _write(p, lines[0] + "\n")
    assert "no data rows" in _error(lambda q: list(iter_angles_csv(q, ())), p)
