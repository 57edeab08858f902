"""Tests of armtrack.io.opal: Opal HDF5 layouts, units, time-stamp alignment, gaps, bad input."""

from __future__ import annotations

import hashlib
import math
import os
from pathlib import Path

import h5py
import numpy as np
import pytest
from _helpers import corrupt, corruption, real_arm_dot
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from armtrack.errors import ArmtrackError, InputError
from armtrack.io.opal import (
    RawSensor,
    file_identity,
    find_sensor,
    read_annotations,
    read_raw_sensors,
    read_recording,
    write_opal,
)

T0 = 1_673_366_315_000_000  # µs since the epoch (2023-01-10), the real file's first stamp
REAL = real_arm_dot() / "converted" / "11_elbowFlexion.h5"
UA, FA = "Right Upper Arm", "Right Wrist"


def sensor(sid: str, label: str, times: np.ndarray, *, fs: float = 120.0, seed: int = 0,
           mag: bool = True) -> RawSensor:
    """A sensor with random (seeded) data on the given (N,) µs time stamps."""
    rng = np.random.default_rng(seed)
    n = len(times)
    return RawSensor(sid, label, fs, np.asarray(times, dtype=np.uint64),
                     rng.normal(0.0, 3.0, (n, 3)), rng.normal(0.0, 1.0, (n, 3)),
                     rng.normal(0.0, 40.0, (n, 3)) if mag else None)


def stamps(n: int, step_us: int = 8333, start_us: int = T0) -> np.ndarray:
    return start_us + step_us * np.arange(n, dtype=np.int64)


def three(n: int = 200, step_us: int = 8333, fs: float = 120.0) -> list[RawSensor]:
    """Sternum, upper arm, forearm on one clock, all starting at T0."""
    t = stamps(n, step_us)
    return [sensor("XI-000001", "Sternum", t, fs=fs, seed=1),
            sensor("XI-010284", UA, t, fs=fs, seed=2),
            sensor("XI-010285", FA, t, fs=fs, seed=3)]


def message(exc: pytest.ExceptionInfo) -> str:
    text = str(exc.value)
    assert "\n" not in text  # the contract: one line
    return text


# --------------------------------------------------------------------------- layouts


@pytest.mark.parametrize("id_style, ids", [("xi", ["XI-000001", "XI-010284", "XI-010285"]),
                                           ("numeric", ["1", "10284", "10285"])])
def test_v5_ids_round_trip(tmp_path, id_style, ids):
    sensors = three(150)
    path = tmp_path / "rec.h5"
    write_opal(path, sensors, version=5, id_style=id_style)
    with h5py.File(path, "r") as f:
        assert sorted(f["Sensors"]) == sorted(ids)  # the group names the style asked for
        assert int(f.attrs["FileFormatVersion"]) == 5
    raw = read_raw_sensors(path)
    assert sorted(s.sensor_id for s in raw) == sorted(ids)
    for s in raw:  # values are stored and read back bit for bit (float64, uint64)
        src = next(x for x in sensors if x.label == s.label)
        assert s.fs == 120.0
        np.testing.assert_array_equal(s.time_us, src.time_us)
        np.testing.assert_array_equal(s.acc, src.acc)
        np.testing.assert_array_equal(s.gyro, src.gyro)
        np.testing.assert_array_equal(s.mag, src.mag)
    # selecting by id works as well as by label
    assert find_sensor(raw, ids[1]).label == UA
    rec = read_recording(path, UA, ids[2])
    assert len(rec) == 150 and rec.gaps == ()  # same clock, same length: every sample, no gap
    np.testing.assert_array_equal(rec.forearm.gyro, sensors[2].gyro)


@pytest.mark.parametrize("rate", [np.float64(128.0), np.float32(128.0), np.int32(128),
                                  np.uint16(128), np.array([128.0]), np.array([128], np.int64)],
                         ids=["float64", "float32", "int32", "uint16", "array1-f8", "array1-i8"])
def test_v5_sample_rate_types(tmp_path, rate):
    path = tmp_path / "rec.h5"
    write_opal(path, three(64, step_us=7812, fs=128.0))
    with h5py.File(path, "r+") as f:
        for sid in f["Sensors"]:
            f[f"Sensors/{sid}/Configuration"].attrs["Sample Rate"] = rate
    rec = read_recording(path, UA, FA)
    assert rec.fs == 128.0 and isinstance(rec.fs, float)  # 128 is exact in every type used


@pytest.mark.parametrize("version", [3, 4])
def test_v3_v4_layouts_with_padded_lists(tmp_path, version):
    sensors = three(120)
    path = tmp_path / "rec.h5"
    write_opal(path, sensors, version=version, id_style="xi")
    with h5py.File(path, "r+") as f:
        assert "Calibrated" in f["XI-010284"] and f["XI-010284"].attrs["SampleRate"] == 120.0
        # real files pad the fixed-length strings: NULs, then spaces, after the text
        f.attrs["CaseIdList"] = np.array([b"XI-000001\x00 ", b"XI-010284  ", b"XI-010285"],
                                         dtype="S16")
        f.attrs["MonitorLabelList"] = np.array([b"Sternum\x00\x00 ", b"Right Upper Arm \x00 ",
                                                b"Right  Wrist"], dtype="S24")
    raw = read_raw_sensors(path)
    assert [s.sensor_id for s in raw] == ["XI-000001", "XI-010284", "XI-010285"]
    assert [s.label for s in raw] == ["Sternum", "Right Upper Arm", "Right Wrist"]
    rec = read_recording(path, "right upper arm", "RIGHT WRIST")
    assert len(rec) == 120  # shared clock and length
    np.testing.assert_array_equal(rec.upper_arm.acc, sensors[1].acc)  # exact placement


@pytest.mark.parametrize("version", [5, 4])
def test_missing_format_version_detected_by_layout(tmp_path, version):
    path = tmp_path / "rec.h5"
    write_opal(path, three(50), version=version)
    with h5py.File(path, "r+") as f:
        del f.attrs["FileFormatVersion"]
    assert [s.label for s in read_raw_sensors(path)] == ["Sternum", UA, FA]


def test_label_normalisation_nul_case_space(tmp_path):
    path = tmp_path / "rec.h5"
    write_opal(path, three(40))
    with h5py.File(path, "r+") as f:
        f["Sensors/XI-010284/Configuration"].attrs["Label 0"] = np.bytes_(
            b"  right\x00 upper   ARM\x00\x00")
    rec = read_recording(path, "Right Upper Arm", FA)
    assert rec.upper_arm.label == "right upper ARM"  # NULs and runs of space collapsed
    assert rec.upper_arm.sensor_id == "XI-010284"
    # the contract: labels match case-, space- and NUL-insensitively, so a config's
    # "RightUpperArm" (or " RIGHT upper arm ") names the same sensor
    for key in ("RightUpperArm", " RIGHT upper arm ", "right\x00upper arm"):
        assert read_recording(path, key, FA).upper_arm.sensor_id == "XI-010284"


# --------------------------------------------------------------------------- units


@pytest.mark.parametrize("gyro_unit", ["deg/s", "dps", "degrees/s", "rad/s"])
@pytest.mark.parametrize("acc_unit", ["g", "m/s^2", "m/s/s", "m/s2"])
def test_units_converted_with_exact_factors(tmp_path, gyro_unit, acc_unit):
    sensors = three(30)
    path = tmp_path / "rec.h5"
    write_opal(path, sensors, units={"gyro": gyro_unit, "acc": acc_unit, "mag": "µT",
                                     "time": "us"})
    raw = {s.label: s for s in read_raw_sensors(path)}
    g_factor = math.pi / 180.0 if gyro_unit != "rad/s" else 1.0
    a_factor = 9.80665 if acc_unit == "g" else 1.0
    for src in sensors:
        got = raw[src.label]
        # the reader multiplies by one constant, so the result matches to the last bit
        np.testing.assert_allclose(got.gyro, src.gyro * g_factor, rtol=1e-15, atol=0)
        np.testing.assert_allclose(got.acc, src.acc * a_factor, rtol=1e-15, atol=0)
        np.testing.assert_array_equal(got.mag, src.mag)


def test_units_as_str_attribute_and_microtesla_spellings(tmp_path):
    path = tmp_path / "rec.h5"
    sensors = three(20)
    write_opal(path, sensors)
    with h5py.File(path, "r+") as f:  # str (not bytes) attributes, other spellings
        f["Sensors/XI-010284/Gyroscope"].attrs["Units"] = "deg/s"
        f["Sensors/XI-010284/Magnetometer"].attrs["Units"] = "uT"
        f["Sensors/XI-010285/Magnetometer"].attrs["Units"] = "microtesla"
    raw = {s.label: s for s in read_raw_sensors(path)}
    np.testing.assert_allclose(raw[UA].gyro, sensors[1].gyro * math.pi / 180, rtol=1e-15)
    np.testing.assert_array_equal(raw[FA].mag, sensors[2].mag)  # µT is already SI here


@pytest.mark.parametrize("kind, dataset, unit", [("gyro", "Gyroscope", "rpm"),
                                                 ("acc", "Accelerometer", "ft/s^2"),
                                                 ("mag", "Magnetometer", "gauss"),
                                                 ("time", "Time", "ms")])
def test_unknown_unit_rejected(tmp_path, kind, dataset, unit):
    path = tmp_path / "rec.h5"
    write_opal(path, three(20), units={kind: unit})
    with pytest.raises(InputError) as exc:
        read_recording(path, UA, FA)
    text = message(exc)
    # names the file, the dataset, the unit found and what is accepted
    assert str(path) in text and dataset in text and f"'{unit}'" in text and "expected" in text


# --------------------------------------------------------------------------- alignment


def test_gaps_bridged_and_left_nan(tmp_path):
    n = 300
    t = stamps(n)
    keep = np.ones(n, bool)
    keep[40:43] = False  # 3 missing samples: bridged (<= 5)
    keep[100:120] = False  # 20 missing samples: left NaN
    ua = sensor("XI-010284", UA, t, seed=2)
    full = sensor("XI-010285", FA, t, seed=3)
    fa = RawSensor(full.sensor_id, FA, 120.0, full.time_us[keep], full.acc[keep],
                   full.gyro[keep], full.mag[keep])
    path = tmp_path / "rec.h5"
    write_opal(path, [ua, fa])
    rec = read_recording(path, UA, FA)
    assert len(rec) == n  # both sensors span the same first..last stamps
    w = (np.arange(1, 4) / 4.0)[:, None]
    for got, src in ((rec.forearm.acc, full.acc), (rec.forearm.gyro, full.gyro),
                     (rec.forearm.mag, full.mag)):
        # bridged values are the straight line between samples 39 and 43 (rounding only)
        expected = src[39] + (src[43] - src[39]) * w
        np.testing.assert_allclose(got[40:43], expected, rtol=0, atol=1e-12)
        assert np.isnan(got[100:120]).all()  # the long gap stays missing
        np.testing.assert_array_equal(got[keep], src[keep])  # real samples untouched
    np.testing.assert_array_equal(rec.upper_arm.acc, ua.acc)
    assert len(rec.gaps) == 2
    short, long_ = rec.gaps
    assert (short.sensor, short.n_samples, short.bridged) == ("forearm", 3, True)
    assert (long_.sensor, long_.n_samples, long_.bridged) == ("forearm", 20, False)
    # gap times are the time_s of the first and last missing slot (8333 µs steps, exact µs)
    assert short.start_s == pytest.approx(40 * 8333e-6, abs=1e-9)
    assert short.end_s == pytest.approx(42 * 8333e-6, abs=1e-9)
    assert long_.start_s == pytest.approx(100 * 8333e-6, abs=1e-9)
    assert long_.end_s == pytest.approx(119 * 8333e-6, abs=1e-9)
    # with a smaller bridge limit the 3-sample gap is not filled either
    rec2 = read_recording(path, UA, FA, max_bridge_samples=2)
    assert np.isnan(rec2.forearm.acc[40:43]).all()
    assert [g.bridged for g in rec2.gaps] == [False, False]


def test_start_offset_grid_and_clock(tmp_path):
    step = 8333
    ster = sensor("1", "Sternum", stamps(300, step, T0), seed=1)  # the earliest sensor
    ua = sensor("2", UA, stamps(300, step, T0 + 3 * step), seed=2)
    fa = sensor("3", FA, stamps(300, step, T0 + 8 * step), seed=3)  # 5 samples after ua
    path = tmp_path / "rec.h5"
    write_opal(path, [ster, ua, fa])
    rec = read_recording(path, UA, FA)
    # overlap: fa's first stamp to ua's last stamp = 300 - 5 samples
    assert len(rec) == 295
    # time_s counts from the sternum's first stamp: 8 steps of 8333 µs, exact to float rounding
    assert rec.time_s[0] == pytest.approx(8 * step / 1e6, abs=1e-12)
    assert rec.time_s[-1] == pytest.approx((3 + 299) * step / 1e6, abs=1e-9)
    np.testing.assert_array_equal(rec.upper_arm.acc, ua.acc[5:])  # row 0 = ua sample 5
    np.testing.assert_array_equal(rec.forearm.acc, fa.acc[:295])
    assert rec.dt == pytest.approx(8333e-6, abs=1e-12) and rec.gaps == ()


def test_opal_128hz_alternating_stamps_10_minutes(tmp_path):
    n = 128 * 600  # 10 min
    t = T0 + (np.arange(n, dtype=np.int64) * 15625) // 2  # steps alternate 7812, 7813 µs
    assert set(np.unique(np.diff(t))) == {7812, 7813}
    ua = sensor("XI-1", UA, t, fs=128.0, seed=2)
    fa = sensor("XI-2", FA, t[3:-2], fs=128.0, seed=3)
    path = tmp_path / "rec.h5"
    write_opal(path, [ua, fa])
    rec = read_recording(path, UA, FA)
    assert len(rec) == n - 5 and rec.gaps == ()  # every sample placed, none missing
    assert rec.dt == pytest.approx(7812.5e-6, abs=1e-11)  # the mean of the alternating steps
    np.testing.assert_array_equal(rec.forearm.gyro, fa.gyro)  # direct placement, no blending
    np.testing.assert_array_equal(rec.upper_arm.gyro, ua.gyro[3:-2])
    # each grid time is within 0.5 µs (the stamps' rounding) of the sample placed there
    err_us = np.abs(rec.time_s * 1e6 - (fa.time_us.astype(np.int64) - T0))
    assert err_us.max() <= 0.5 + 1e-3


def test_xsens_120hz_8333us_clock_10_minutes(tmp_path):
    n = 120 * 600
    t = stamps(n, 8333)
    ua = sensor("0A8BB2DFBE36", UA, t, seed=2)
    fa = sensor("7DC614D56042", FA, t, seed=3)
    path = tmp_path / "rec.h5"
    write_opal(path, [ua, fa])
    rec = read_recording(path, UA, FA)
    assert len(rec) == n and rec.gaps == ()
    np.testing.assert_array_equal(rec.upper_arm.acc, ua.acc)
    np.testing.assert_array_equal(rec.forearm.acc, fa.acc)
    # the grid follows the stamps: the last row sits on the last stamp to 1 ns, where the
    # nominal 1/120 s period would put it 0.333 µs * 71999 = 24 ms (2.9 samples) later
    assert rec.time_s[-1] == pytest.approx((n - 1) * 8333e-6, abs=1e-9)
    assert rec.dt == pytest.approx(8333e-6, abs=1e-12) and rec.fs == 120.0


def test_half_sample_offset_is_interpolated(tmp_path):
    step = 8000
    t_ua = stamps(200, step, T0)
    t_fa = stamps(200, step, T0 + step // 2)  # half a sample later: no direct placement
    k_ua = np.arange(200.0)
    ua = RawSensor("1", UA, 125.0, t_ua.astype(np.uint64), np.column_stack([k_ua] * 3),
                   np.column_stack([k_ua] * 3), None)
    k_fa = np.arange(200.0) + 0.5  # a signal linear in time: value = time in samples
    fa = RawSensor("2", FA, 125.0, t_fa.astype(np.uint64), np.column_stack([k_fa] * 3),
                   np.column_stack([2 * k_fa] * 3), None)
    path = tmp_path / "rec.h5"
    write_opal(path, [ua, fa])
    rec = read_recording(path, UA, FA)
    # grid from fa's first stamp (ua sample 0.5) to ua's last (ua sample 199)
    assert len(rec) == 199 and rec.gaps == ()
    grid_k = 0.5 + np.arange(199)
    # linear interpolation of a linear signal is exact (float rounding only)
    np.testing.assert_allclose(rec.upper_arm.acc[:, 0], grid_k, atol=1e-9)
    np.testing.assert_allclose(rec.forearm.gyro[:, 1], 2 * grid_k, atol=1e-9)
    assert rec.upper_arm.mag is None  # no magnetometer in the file


def test_real_xsens_dot_file():
    assert REAL.exists(), f"the real example file is missing: {REAL} (../shared/real-arm-dot)"
    rec = read_recording(REAL, "Right Upper Arm", "Right Wrist")
    with h5py.File(REAL, "r") as f:
        t = {f[f"Sensors/{sid}/Configuration"].attrs["Label 0"].decode():
             f[f"Sensors/{sid}/Time"][()].astype(np.int64) for sid in f["Sensors"]}
    first = max(t[UA][0], t[FA][0])
    last = min(t[UA][-1], t[FA][-1])
    earliest = min(v[0] for v in t.values())
    # 8333-µs steps without gaps: the overlap holds (last - first) / 8333 + 1 samples
    assert len(rec) == (last - first) // 8333 + 1 == 1528
    assert rec.time_s[0] == pytest.approx((first - earliest) / 1e6, abs=1e-9)
    assert rec.time_s[0] == pytest.approx(0.024999, abs=1e-9)  # the wrist starts 3 samples first
    assert rec.fs == 120.0 and rec.dt == pytest.approx(8333e-6, abs=1e-12)
    assert rec.gaps == () and np.isfinite(rec.imu_matrix()).all()
    # a still-ish sensor reads about 1 g of specific force
    assert 8.0 < float(np.median(np.linalg.norm(rec.upper_arm.acc, axis=1))) < 11.5
    assert rec.identity["name"] == REAL.name and len(rec.identity["sha256"]) == 64


# --------------------------------------------------------------------------- annotations, id


def test_annotations_round_trip(tmp_path):
    path = tmp_path / "rec.h5"
    sensors = three(100)
    sensors[0] = sensor("XI-000001", "Sternum", stamps(100, 8333, T0 - 250_000), seed=1)
    write_opal(path, sensors, annotations=[(T0 + 1_000_000, "start flexion"),
                                           (T0 + 2_500_000, "stop")])
    # the clock origin is the sternum's first stamp, 0.25 s before T0
    got = read_annotations(path)
    assert [a[1] for a in got] == ["start flexion", "stop"]
    np.testing.assert_allclose([a[0] for a in got], [1.25, 2.75], atol=1e-12)
    path2 = tmp_path / "plain.h5"
    write_opal(path2, three(20))
    assert read_annotations(path2) == []


def test_file_identity(tmp_path):
    path = tmp_path / "rec.h5"
    write_opal(path, three(20))
    ident = file_identity(path)
    data = path.read_bytes()
    assert ident == {"path": os.path.abspath(path), "name": "rec.h5", "size_bytes": len(data),
                     "sha256": hashlib.sha256(data).hexdigest()}
    assert read_recording(path, UA, FA).identity == ident
    assert read_recording(path, UA, FA).source == str(path)


def test_write_is_atomic(tmp_path):
    path = tmp_path / "rec.h5"
    write_opal(path, three(20))
    before = path.read_bytes()
    bad = three(20)
    bad[1] = RawSensor("XI-000001", "dup id", 120.0, bad[1].time_us, bad[1].acc, bad[1].gyro)
    with pytest.raises(ArmtrackError):  # duplicate group names: refused before writing
        write_opal(path, bad)
    assert path.read_bytes() == before  # the old file is intact
    assert sorted(os.listdir(tmp_path)) == ["rec.h5"]  # no temporary file left behind


# --------------------------------------------------------------------------- bad input


def _edit(path: Path, fn) -> None:
    with h5py.File(path, "r+") as f:
        fn(f)


def _replace(f: h5py.File, name: str, data) -> None:
    del f[name]
    f[name] = data


UA_G = "Sensors/XI-010284"


def _case_nan(f):
    acc = f[f"{UA_G}/Accelerometer"][()]
    acc[[50, 60, 61], 1] = np.nan
    acc[70, 2] = np.inf
    _replace(f, f"{UA_G}/Accelerometer", acc)


def _case_backwards(f):
    t = f[f"{UA_G}/Time"][()]
    t[30] = t[28]
    _replace(f, f"{UA_G}/Time", t)


def _case_repeated(f):
    t = f[f"{UA_G}/Time"][()]
    t[30] = t[29]
    _replace(f, f"{UA_G}/Time", t)


BAD_EDITS = {
    "unknown version": (lambda f: f.attrs.__setitem__("FileFormatVersion", np.int32(7)),
                        r"FileFormatVersion 7.*3, 4 and 5"),
    "no sensors": (lambda f: [f["Sensors"].__delitem__(k) for k in list(f["Sensors"])],
                   r"no sensors found"),
    "no layout": (lambda f: (f.__delitem__("Sensors"),
                             f.attrs.__delitem__("FileFormatVersion"),
                             f.attrs.__delitem__("CaseIdList")), r"no sensors found"),
    "empty sensor": (lambda f: [_replace(f, f"{UA_G}/{d}", np.zeros((0, 3)))
                                for d in ("Accelerometer", "Gyroscope", "Magnetometer")]
                     + [_replace(f, f"{UA_G}/Time", np.zeros(0, np.uint64))],
                     r"Time is empty \(0 samples\)"),
    "mismatched length": (lambda f: _replace(f, f"{UA_G}/Gyroscope",
                                             f[f"{UA_G}/Gyroscope"][:-1]),
                          r"Gyroscope has 99 samples but .*Time has 100"),
    "wrong shape": (lambda f: _replace(f, f"{UA_G}/Accelerometer", np.zeros((100, 4))),
                    r"Accelerometer has shape \(100, 4\); expected \(N, 3\)"),
    "1-D data": (lambda f: _replace(f, f"{UA_G}/Gyroscope", np.zeros(100)),
                 r"Gyroscope has shape \(100,\); expected \(N, 3\)"),
    "missing gyro": (lambda f: f.__delitem__(f"{UA_G}/Gyroscope"), r"has no .*Gyroscope"),
    "backwards time": (_case_backwards, r"goes backwards at sample 30"),
    "repeated time": (_case_repeated, r"repeats at sample 30"),
    "nan samples": (_case_nan, r"Right Upper Arm.*Accelerometer has 4 NaN/inf sample\(s\), "
                               r"first at sample 50 \(0\.417 s"),
    "no rate": (lambda f: f[f"{UA_G}/Configuration"].attrs.__delitem__("Sample Rate"),
                r"no 'Sample Rate' attribute"),
    "zero rate": (lambda f: f[f"{UA_G}/Configuration"].attrs.__setitem__("Sample Rate", 0.0),
                  r"'Sample Rate' = '0.0'.*positive"),
    "negative rate": (lambda f: f[f"{UA_G}/Configuration"].attrs.__setitem__(
        "Sample Rate", np.int32(-120)), r"'Sample Rate' = '-120'.*positive"),
    "text data": (lambda f: _replace(f, f"{UA_G}/Gyroscope", np.array([b"x"] * 100)),
                  r"Gyroscope holds \|S1 values, expected numbers"),
    "float time": (lambda f: _replace(f, f"{UA_G}/Time", f[f"{UA_G}/Time"][()] + 0.5),
                   r"non-integer"),
    "different rates": (lambda f: f[f"{UA_G}/Configuration"].attrs.__setitem__(
        "Sample Rate", 100.0), r"100 Hz but the forearm sensor 'Right Wrist' at 120 Hz"),
    "forearm label absent": (lambda f: f["Sensors/XI-010285/Configuration"].attrs.__setitem__(
        "Label 0", np.bytes_(b"Other")), r"no sensor labelled 'Right Wrist'"),
}


@pytest.mark.parametrize("case", list(BAD_EDITS))
def test_bad_content_raises_input_error(tmp_path, case):
    edit, pattern = BAD_EDITS[case]
    path = tmp_path / f"{case.replace(' ', '_')}.h5"
    write_opal(path, three(100))
    _edit(path, edit)
    with pytest.raises(InputError) as exc:
        read_recording(path, UA, FA)
    text = message(exc)
    assert text.startswith(str(path) + ": ")  # names the file first
    assert exc.match(pattern)


def test_broken_other_sensor_does_not_block_the_arm(tmp_path):
    path = tmp_path / "rec.h5"
    write_opal(path, three(100))
    _edit(path, lambda f: f["Sensors/XI-000001/Configuration"].attrs.__delitem__("Sample Rate"))
    assert len(read_recording(path, UA, FA)) == 100  # the sternum is not used
    with pytest.raises(InputError, match=r"Sternum.*Sample Rate"):
        read_raw_sensors(path)  # but the raw reader reports every sensor's problem


def test_missing_and_non_hdf5_files(tmp_path):
    with pytest.raises(InputError, match="file not found") as exc:
        read_recording(tmp_path / "nope.h5", UA, FA)
    assert str(tmp_path / "nope.h5") in message(exc)
    with pytest.raises(InputError, match="is a directory"):
        read_recording(tmp_path, UA, FA)
    empty = tmp_path / "empty.h5"
    empty.write_bytes(b"")
    with pytest.raises(InputError, match=r"empty \(0 bytes\)"):
        read_recording(empty, UA, FA)
    text = tmp_path / "notes.h5"
    text.write_text("time,acc\n1,2\n")
    with pytest.raises(InputError, match="not an HDF5 file") as exc:
        read_recording(text, UA, FA)
    assert str(text) in message(exc)


def test_unreadable_file(tmp_path, monkeypatch):
    """A file the process may not read. Permission bits do not stop root (CI runs as root),
    so the refusal of the operating system is simulated at open()."""
    import builtins

    path = tmp_path / "rec.h5"
    write_opal(path, three(20))
    real_open = builtins.open

    def refusing_open(file, *args, **kwargs):
        if str(file) == str(path):
            raise PermissionError(13, "Permission denied", str(file))
        return real_open(file, *args, **kwargs)

    monkeypatch.setattr(builtins, "open", refusing_open)
    with pytest.raises(InputError, match="cannot read") as exc:
        read_recording(path, UA, FA)
    assert str(path) in message(exc) and "permission" in message(exc).lower()


@pytest.mark.parametrize("keep", [0.5, 0.9])
def test_truncated_file(tmp_path, keep):
    path = tmp_path / "rec.h5"
    write_opal(path, three(400))
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])
    with pytest.raises(InputError, match="truncated or corrupt") as exc:
        read_recording(path, UA, FA)
    assert str(path) in message(exc)


def test_label_missing_lists_labels(tmp_path):
    path = tmp_path / "rec.h5"
    write_opal(path, three(20))
    with pytest.raises(InputError) as exc:
        read_recording(path, "Left Upper Arm", FA)
    text = message(exc)
    assert str(path) in text and "'Left Upper Arm'" in text
    for label, sid in (("Sternum", "XI-000001"), (UA, "XI-010284"), (FA, "XI-010285")):
        assert f"'{label}' (id {sid})" in text  # every label found, with its id


def test_duplicate_labels(tmp_path):
    path = tmp_path / "rec.h5"
    sensors = three(30)
    sensors[0] = sensor("XI-000001", "right WRIST ", stamps(30), seed=1)
    write_opal(path, sensors)
    with pytest.raises(InputError, match=r"duplicate label 'Right Wrist'.*use the sensor id"):
        read_recording(path, UA, FA)
    rec = read_recording(path, UA, "XI-010285")  # the id resolves the ambiguity
    np.testing.assert_array_equal(rec.forearm.acc, sensors[2].acc)
    with pytest.raises(InputError, match="both select"):
        read_recording(path, UA, "xi-010284")


def test_no_overlap_and_short_overlap(tmp_path):
    step = 8333
    ua = sensor("1", UA, stamps(50, step, T0), seed=2)
    fa = sensor("2", FA, stamps(50, step, T0 + 60 * step), seed=3)
    path = tmp_path / "rec.h5"
    write_opal(path, [ua, fa])
    with pytest.raises(InputError, match=r"never overlap") as exc:
        read_recording(path, UA, FA)
    # both ranges, in s since the earliest stamp: 0-0.408 s and 0.500-0.908 s
    assert "0.000-0.408 s" in message(exc) and "0.500-0.908 s" in message(exc)
    fa = sensor("2", FA, stamps(50, step, T0 + 49 * step), seed=3)  # one shared sample
    write_opal(path, [ua, fa])
    with pytest.raises(InputError, match=r"overlap for only 1 sample"):
        read_recording(path, UA, FA)


def test_two_samples_on_one_slot_rejected(tmp_path):
    t = stamps(100, 8000)
    t_fa = np.sort(np.r_[t, t[50] + 1600])  # an extra stamp 0.2 sample after sample 50
    path = tmp_path / "rec.h5"
    write_opal(path, [sensor("1", UA, t, fs=125.0, seed=2),
                      sensor("2", FA, t_fa, fs=125.0, seed=3)])
    # every stamp is within 0.25 sample of a slot, but two share slot 50 (time_s 0.4 s)
    with pytest.raises(InputError, match=r"two samples of the forearm sensor 'Right Wrist' "
                                         r"fall on one sample slot at time_s 0\.400000"):
        read_recording(path, UA, FA)


def test_max_bridge_samples_must_be_a_count(tmp_path):
    path = tmp_path / "rec.h5"
    write_opal(path, three(20))
    with pytest.raises(ArmtrackError, match="max_bridge_samples must be an integer >= 0"):
        read_recording(path, UA, FA, max_bridge_samples=-1)


def test_time_units_mismatch_rejected(tmp_path):
    # stamps in ms instead of µs: 8 "µs" steps at a nominal 120 Hz
    path = tmp_path / "rec.h5"
    write_opal(path, three(100, step_us=8))
    with pytest.raises(InputError, match=r"8\.0 µs per sample.*Sample Rate is 120 Hz"):
        read_recording(path, UA, FA)


# --------------------------------------------------------------------------- fuzzing


@pytest.fixture(scope="module")
def small_file_bytes(tmp_path_factory) -> bytes:
    path = tmp_path_factory.mktemp("fuzz") / "small.h5"
    write_opal(path, three(24), annotations=[(T0 + 10_000, "mark")])
    return path.read_bytes()


@settings(max_examples=40, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(ops=st.lists(corruption, min_size=1, max_size=4))
def test_corrupt_files_raise_only_armtrack_errors(tmp_path, small_file_bytes, ops):
    data = corrupt(small_file_bytes, ops)
    path = tmp_path / "fuzz.h5"  # rewritten for every example
    path.write_bytes(data)
    try:
        rec = read_recording(path, UA, FA)
    except ArmtrackError as exc:
        assert "\n" not in str(exc) and str(path) in str(exc)
    else:  # a corruption that left the file readable still yields a consistent recording
        assert rec.upper_arm.acc.shape == (len(rec), 3) and len(rec) >= 2
    try:
        read_annotations(path)
    except ArmtrackError:
        pass
