"""The streaming reader (open_recording), the streaming CSV writer and the saturation check."""

from __future__ import annotations

import tracemalloc
from pathlib import Path

import numpy as np
import pytest
from _helpers import real_arm_dot
from test_io_opal import sensor

from armtrack.errors import InputError
from armtrack.io import opal
from armtrack.io.csvfiles import write_angles_csv
from armtrack.io.opal import (
    SATURATION_MIN_RAD_S,
    RawSensor,
    SaturationScan,
    find_saturation,
    open_recording,
    read_raw_sensors,
    read_recording,
    write_opal,
)
from armtrack.io.stream import AnglesCsvWriter

T0 = 1_673_366_315_000_000  # µs since the epoch
UA, FA = "Right Upper Arm", "Right Wrist"
REAL = sorted((real_arm_dot() / "converted").glob("*.h5"))



def drop(s: RawSensor, keep: np.ndarray) -> RawSensor:
    return RawSensor(s.sensor_id, s.label, s.fs, s.time_us[keep], s.acc[keep], s.gyro[keep],
                     None if s.mag is None else s.mag[keep])


def gappy_exact(path: Path, n: int = 400) -> Path:
    """Both sensors on one 120 Hz clock; the forearm misses short and long runs."""
    t = T0 + 8333 * np.arange(n, dtype=np.int64)
    keep = np.ones(n, bool)
    keep[[1, 62, 63]] = False  # 1 missing near the start, 2 straddling sample 64
    keep[126:131] = False  # 5 missing: bridged (the limit)
    keep[200:206] = False  # 6 missing: left NaN
    keep[n - 2] = False  # next to the end: bridged
    write_opal(path, [sensor("1", UA, t, seed=2), drop(sensor("2", FA, t, seed=3), keep)])
    return path


def gappy_interp(path: Path, n: int = 400) -> Path:
    """The forearm's stamps sit half a sample off the grid (interpolated), with holes."""
    t = T0 + 8000 * np.arange(n, dtype=np.int64)
    keep = np.ones(n, bool)
    keep[[63, 64]] = False  # a hole straddling sample 64
    keep[150:160] = False
    write_opal(path, [sensor("1", UA, t, fs=125.0, seed=2),
                      drop(sensor("2", FA, t + 4000, fs=125.0, seed=3, mag=False), keep)])
    return path


def same(a: np.ndarray | None, b: np.ndarray | None) -> bool:
    if a is None or b is None:
        return a is b
    return a.shape == b.shape and np.array_equal(a, b, equal_nan=True)


def assert_blocks_equal_whole(path: Path, sizes=(1, 3, 7, 64, 65, 1000)) -> None:
    whole = read_recording(path, UA, FA)
    with open_recording(path, UA, FA) as stream:
        assert stream.n == len(whole) and stream.dt == whole.dt and stream.fs == whole.fs
        assert stream.gaps == whole.gaps
        np.testing.assert_array_equal(stream.time_s_block(0, stream.n), whole.time_s)
        for size in sizes:
            blocks = list(stream.blocks(size))
            assert [len(b) for b in blocks[:-1]] == [size] * (len(blocks) - 1)
            for name in ("upper_arm", "forearm"):
                for kind in ("acc", "gyro", "mag"):
                    parts = [getattr(getattr(b, name), kind) for b in blocks]
                    ref = getattr(getattr(whole, name), kind)
                    got = None if parts[0] is None else np.concatenate(parts)
                    assert same(got, ref), (size, name, kind)  # bit for bit, NaN included
            assert same(np.concatenate([b.time_s for b in blocks]), whole.time_s)


def test_blocks_equal_whole_file_exact_placement_with_gaps(tmp_path):
    path = gappy_exact(tmp_path / "exact.h5")
    whole = read_recording(path, UA, FA)
    # the gaps are what the bridging rule says: <= 5 samples bridged, the 6-run left NaN
    assert [(g.n_samples, g.bridged) for g in whole.gaps] == [(1, True), (2, True), (5, True),
                                                              (6, False), (1, True)]
    assert np.isnan(whole.forearm.acc[200:206]).all() and np.isfinite(whole.forearm.acc[:200]).all()
    assert_blocks_equal_whole(path)


def test_blocks_equal_whole_file_interpolated_with_gaps(tmp_path):
    path = gappy_interp(tmp_path / "interp.h5")
    whole = read_recording(path, UA, FA)
    assert len(whole) == 399  # half a sample shorter overlap: 400 - 1
    assert_blocks_equal_whole(path)


def test_gap_straddling_block_edge_is_bridged_as_in_whole_file(tmp_path):
    path = gappy_exact(tmp_path / "exact.h5")
    whole = read_recording(path, UA, FA)
    with open_recording(path, UA, FA) as stream:
        left, right = stream.block(0, 63), stream.block(63, 120)  # the gap is rows 62, 63
    # the bridged values (straight line from row 61 to row 64) are split over both blocks
    w = (np.arange(1, 3) / 3.0)[:, None]
    line = whole.forearm.gyro[61] + (whole.forearm.gyro[64] - whole.forearm.gyro[61]) * w
    np.testing.assert_array_equal(left.forearm.gyro[62], line[0])
    np.testing.assert_array_equal(right.forearm.gyro[0], line[1])
    # a block lists the recording's gaps that overlap it, whole
    assert [g.n_samples for g in left.gaps] == [1, 2] and [g.n_samples for g in right.gaps] == [2]


def test_scan_blocks_do_not_change_the_result(tmp_path, monkeypatch):
    """Tiny scan and index blocks exercise every carry across block edges (time checks,
    span median, slot duplicates, gap runs): the same recording comes out."""
    exact = gappy_exact(tmp_path / "exact.h5")
    interp = gappy_interp(tmp_path / "interp.h5")
    ref = {p: read_recording(p, UA, FA) for p in (exact, interp)}
    monkeypatch.setattr(opal, "_SCAN", 64)
    monkeypatch.setattr(opal, "_COARSE", 16)
    for p, r in ref.items():
        got = read_recording(p, UA, FA)
        assert got.gaps == r.gaps and len(got) == len(r)
        # dt is a sum over scan blocks: equal to float rounding (relative 1e-14)
        assert got.dt == pytest.approx(r.dt, rel=1e-14)
        for name in ("upper_arm", "forearm"):
            np.testing.assert_allclose(getattr(got, name).acc, getattr(r, name).acc,
                                       rtol=0, atol=1e-9)  # rounding of dt only
        assert_blocks_equal_whole(p, sizes=(5, 64))


def test_time_errors_found_across_scan_blocks(tmp_path, monkeypatch):
    monkeypatch.setattr(opal, "_SCAN", 64)
    t = T0 + 8333 * np.arange(200, dtype=np.int64)
    bad = t.copy()
    bad[64] = bad[63]  # the repeat is the first sample of the second scan block
    write_opal(tmp_path / "rep.h5", [sensor("1", UA, t), sensor("2", FA, bad)])
    with pytest.raises(InputError, match=r"repeats at sample 64"):
        open_recording(tmp_path / "rep.h5", UA, FA)
    # an extra stamp 0.2 sample after sample 63: samples 63 and 64 (the last of the first
    # scan block and the first of the second) share slot 63
    dup = np.sort(np.r_[t, t[63] + 1600])
    write_opal(tmp_path / "dup.h5", [sensor("1", UA, t), sensor("2", FA, dup)])
    with pytest.raises(InputError, match=r"fall on one sample slot at time_s 0\.5249\d\d "):
        open_recording(tmp_path / "dup.h5", UA, FA)  # 63 * 8333 µs = 0.524979 s


def test_stream_memory_does_not_grow_with_the_file(tmp_path, monkeypatch):
    """A 30-minute file read in 4096-sample blocks (validation passes of 8192 samples): the
    peak of the Python heap is set by the blocks, not by the 35 MB of the whole arrays."""
    n = 128 * 60 * 30
    t = T0 + (np.arange(n, dtype=np.int64) * 15625) // 2  # 128 Hz, 7812/7813 µs steps
    path = tmp_path / "long.h5"
    write_opal(path, [sensor("1", UA, t, fs=128.0, seed=2), sensor("2", FA, t, fs=128.0,
                                                                     seed=3)])
    whole_bytes = n * 3 * 8 * 3 * 2 + n * 8  # acc, gyro, mag of two sensors + time
    monkeypatch.setattr(opal, "_SCAN", 8192)
    tracemalloc.start()
    try:
        with open_recording(path, UA, FA) as stream:
            total = 0.0
            for block in stream.blocks(4096):
                total += float(block.upper_arm.acc[:, 0].sum())
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert stream.n == n
    # measured 2.8 MB: the file hash reads 1 MiB at a time, a 8192 x 3 float64 block is
    # 0.2 MB and a few are alive at once; 5 MB is 1/7 of the whole arrays (a reader holding
    # the recording peaks above 35 MB)
    assert peak < 5e6, (peak, whole_bytes)


@pytest.mark.parametrize("path", REAL, ids=[Path(p).stem for p in REAL])
def test_real_files_blocks_equal_whole_and_never_saturate(path):
    assert_blocks_equal_whole(Path(path), sizes=(100, 1000))
    for s in read_raw_sensors(path):  # the public Xsens DOT trials: the rule never trips
        assert find_saturation(s.gyro) is None
        assert np.abs(s.gyro).max() < 10.0  # rad/s: below SATURATION_MIN_RAD_S = 15


# --------------------------------------------------------------------------- saturation


def clipped_gyro(n: int = 2000, peak: float = 40.0, limit: float = 34.9, seed: int = 0):
    """(n, 3) rad/s: noise plus a fast burst on z clipped at +-limit (Opal: 2000 deg/s)."""
    rng = np.random.default_rng(seed)
    g = rng.normal(0.0, 0.03, (n, 3))
    k = np.arange(300, 420)
    g[k, 2] += peak * np.sin(np.pi * (k - 300) / 120.0)
    return np.clip(g, -limit, limit)


def test_saturation_found_in_a_clipped_burst():
    g = clipped_gyro()
    run = find_saturation(g)
    assert run is not None and run.axis == 2 and run.value == 34.9
    # 40 sin(x) >= 34.9 for x in [1.06, 2.08] rad: samples 341..379 of the burst
    assert run.start == 341 and run.length == 39 and run.n_runs == 1


def test_saturation_rule_limits():
    g = clipped_gyro(peak=30.0, limit=34.9)  # never reaches the range: no plateau
    assert find_saturation(g) is None
    slow = clipped_gyro(peak=14.0, limit=12.0)  # clipped, but below 15 rad/s
    assert find_saturation(slow) is None and SATURATION_MIN_RAD_S == 15.0
    short = np.zeros((50, 3))
    short[10:14, 0] = 20.0  # 4 equal samples: not a run of 5
    assert find_saturation(short) is None
    short[30:35, 0] = -20.0  # 5 at |20| -> saturated (the sign does not matter)
    run = find_saturation(short)
    assert (run.axis, run.start, run.length, run.n_runs) == (0, 30, 5, 1)
    short[40:45, 0] = 21.0  # a run above it: 20 is no longer the axis maximum
    assert find_saturation(short).value == 21.0


@pytest.mark.parametrize("size", [1, 7, 40, 341, 379, 5000])
def test_saturation_scan_does_not_depend_on_blocks(size):
    g = clipped_gyro()
    scan = SaturationScan()
    for a in range(0, g.shape[0], size):
        scan.update(g[a:a + size])
    assert scan.result() == find_saturation(g)


def test_saturated_recording_rejected_by_reader(tmp_path):
    t = T0 + 7812 * np.arange(2000, dtype=np.int64)
    ua = sensor("1", UA, t, fs=128.0, seed=2)
    fa = sensor("2", FA, t, fs=128.0, seed=3)
    fa = RawSensor(fa.sensor_id, FA, 128.0, fa.time_us, fa.acc, clipped_gyro(), fa.mag)
    path = tmp_path / "sat.h5"
    write_opal(path, [ua, fa])
    with pytest.raises(InputError) as exc:
        read_recording(path, UA, FA)
    text = str(exc.value)
    assert text.startswith(f"{path}: gyroscope of sensor 'Right Wrist' (2) saturated at "
                           "±34.9 rad/s (±2000 deg/s, its z axis) for 39 samples from "
                           f"t = {341 * 7812e-6:.3f} s")
    assert len(read_raw_sensors(path)) == 2  # the raw reader returns the data as stored


# --------------------------------------------------------------------------- CSV writer


def angle_rows(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 128.0
    return t, rng.normal(0, 40, (n, 5)), np.abs(rng.normal(0, 2, (n, 5)))


@pytest.mark.parametrize("size", [1, 10, 999, 1000])
def test_streaming_csv_is_byte_identical(tmp_path, size):
    t, a, s = angle_rows(1000)
    flag = (np.arange(1000) % 3 == 0)
    score = np.linspace(-1, 1, 1000)
    write_angles_csv(tmp_path / "whole.csv", t, a, s, extra={"flag": flag, "score": score})
    with AnglesCsvWriter(tmp_path / "stream.csv", extra=("flag", "score")) as w:
        for i in range(0, 1000, size):
            sl = slice(i, i + size)
            w.write(t[sl], a[sl], s[sl], extra={"flag": flag[sl], "score": score[sl]})
    assert w.n_rows == 1000
    assert (tmp_path / "stream.csv").read_bytes() == (tmp_path / "whole.csv").read_bytes()
    write_angles_csv(tmp_path / "nosd.csv", t, a)
    with AnglesCsvWriter(tmp_path / "nosd2.csv", sd=False) as w:
        w.write(t[:500], a[:500])
        w.write(t[500:], a[500:])
    assert (tmp_path / "nosd2.csv").read_bytes() == (tmp_path / "nosd.csv").read_bytes()


def test_streaming_csv_leaves_nothing_on_failure(tmp_path):
    t, a, s = angle_rows(100)
    out = tmp_path / "out.csv"
    out.write_text("old complete file\n")
    with pytest.raises(RuntimeError), AnglesCsvWriter(out) as w:
        w.write(t[:50], a[:50], s[:50])
        raise RuntimeError("killed mid-way")
    assert out.read_text() == "old complete file\n"  # the old file is untouched
    with pytest.raises(ValueError, match="strictly increasing"), AnglesCsvWriter(out) as w:
        w.write(t[:50], a[:50], s[:50])
        w.write(t[40:60], a[40:60], s[40:60])  # goes back in time across blocks
    with pytest.raises(ValueError, match="no rows"), AnglesCsvWriter(tmp_path / "empty.csv"):
        pass
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.csv"]  # no temporary left
