"""armtrack benchmarks (`make bench`): prints figures, asserts nothing.

1. Reading: a generated 10-minute, 128 Hz two-sensor Opal file -> Recording.
2. Measurement model: one evaluation of the 12 IMU readings, Pinocchio vs compiled kernel.
3. Tracking: the whole 10-minute recording with the UKF (compiled engine), one core;
   microseconds per sample and the real-time factor (target >= 200x, <= 39 us/sample).
4. The Pinocchio engine on the first 20 s, for comparison.

Run pinned to one core (taskset) with single-threaded BLAS, as the target asks. Every
tracking figure is the best of REPEATS runs (as `timeit` reports): on a shared or virtual
machine single runs of the same code vary by up to 40 %, and the fastest run is the one
least disturbed by other load.
"""

from __future__ import annotations

import dataclasses
import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from armtrack.accbias import RestCollector, estimate_accel_bias, still_acc_sd  # noqa: E402
from armtrack.angles import ElbowLandmarks  # noqa: E402
from armtrack.calibration import calibrate  # noqa: E402
from armtrack.config import default_config  # noqa: E402
from armtrack.io.opal import RawSensor, open_recording, read_recording, write_opal  # noqa: E402
from armtrack.model import ArmModel  # noqa: E402
from armtrack.pipeline import DEFAULT_BLOCK  # noqa: E402
from armtrack.tracker import survey_field, track_recording  # noqa: E402

FS = 128.0
MINUTES = 10.0


START_POSE_DEG = (40.0, 25.0, 10.0, 60.0, 10.0)  # the pose of the first 3 s (still)
REPEATS = 3  # runs per tracking figure; the fastest is reported


def best_of(fn, repeats: int = REPEATS):
    """(seconds of the fastest of ``repeats`` calls of fn(), the last call's result)."""
    best, out = np.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def synthetic_motion(n: int, fs: float, seed: int = 0):
    """Smooth multi-sine joint motion after a 3 s rest: q (n, 5) rad, dq, ddq (analytic)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / fs
    tm = np.maximum(t - 3.0, 0.0)[:, None]
    ramp = (t > 3.0)[:, None]
    amp = np.deg2rad([40, 20, 25, 50, 40])
    mid = np.deg2rad(START_POSE_DEG)
    freqs = rng.uniform(0.1, 0.8, size=(3, 5))
    phase = rng.uniform(0, 2 * np.pi, size=(3, 5))
    q = np.zeros((n, 5))
    dq = np.zeros((n, 5))
    ddq = np.zeros((n, 5))
    for f, p in zip(freqs, phase, strict=True):
        w = 2 * np.pi * f
        q += amp / 3 * (np.cos(p) - np.cos(w * tm + p))
        dq += amp / 3 * w * np.sin(w * tm + p) * ramp
        ddq += amp / 3 * w * w * np.cos(w * tm + p) * ramp
    return mid + q, dq, ddq


def make_recording(path: Path, cfg) -> int:
    n = int(MINUTES * 60 * FS)
    q, dq, ddq = synthetic_motion(n, FS)
    z = ArmModel(cfg).measure(q, dq, ddq)
    rng = np.random.default_rng(1)
    z += rng.normal(size=z.shape) * np.sqrt(np.tile(np.r_[[0.001] * 3, [0.01] * 3], 2))
    t_us = (1_600_000_000_000_000 + np.round(np.arange(n) * 1e6 / FS)).astype(np.uint64)
    s = cfg.sensors
    write_opal(path, [RawSensor("XI-000101", s.upper_arm.label, FS, t_us, z[:, 3:6], z[:, 0:3],
                                None),
                      RawSensor("XI-000102", s.forearm.label, FS, t_us, z[:, 9:12], z[:, 6:9],
                                None)])
    return n


def main() -> int:
    cfg = default_config()
    print(f"armtrack benchmark: {MINUTES:g} min at {FS:g} Hz, python {sys.version.split()[0]}, "
          f"cpu affinity {len(os.sched_getaffinity(0))} core(s)")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.h5"
        t0 = time.perf_counter()
        n = make_recording(path, cfg)
        print(f"  generate + write     {time.perf_counter() - t0:8.2f} s  ({n} samples)")
        t0 = time.perf_counter()
        rec = read_recording(path, cfg.sensors.upper_arm.label, cfg.sensors.forearm.label)
        t_read = time.perf_counter() - t0
        print(f"  read + align         {t_read:8.3f} s  ({t_read / n * 1e6:.2f} us/sample)")
        # `track`'s first pass over a file: the magnetometer field survey, block by block.
        # This file has no magnetometers, so the calibration is given a field to make the
        # pass run: it times the pass's reading of every block, which is its cost.
        cal = calibrate(rec, cfg)
        cal = dataclasses.replace(
            cal, upper_arm=dataclasses.replace(cal.upper_arm, mag_mean=np.ones(3)),
            forearm=dataclasses.replace(cal.forearm, mag_mean=np.ones(3)))
        t0 = time.perf_counter()
        with open_recording(path, cfg.sensors.upper_arm.label,
                            cfg.sensors.forearm.label) as stream:
            survey_field(cfg, cal, ((b.mag_matrix(), b.imu_matrix())
                                    for b in stream.blocks(DEFAULT_BLOCK)))
        t_sv = time.perf_counter() - t0
        print(f"  field survey (pass)  {t_sv:8.3f} s  ({t_sv / n * 1e6:.2f} us/sample)")
        # the norm and dip tests themselves, in memory, on a stand-in field (the
        # accelerometer's axes permuted: finite, and turning with the sensor)
        Z = rec.imu_matrix()
        M = Z[:, [4, 5, 3, 10, 11, 9]]
        cal = dataclasses.replace(
            cal, upper_arm=dataclasses.replace(cal.upper_arm, mag_mean=M[:10, 0:3].mean(0)),
            forearm=dataclasses.replace(cal.forearm, mag_mean=M[:10, 3:6].mean(0)))
        t0 = time.perf_counter()
        survey_field(cfg, cal, ((M[i:i + DEFAULT_BLOCK], Z[i:i + DEFAULT_BLOCK])
                                for i in range(0, n, DEFAULT_BLOCK)))
        t_dip = time.perf_counter() - t0
        print(f"  survey tests (memory){t_dip:8.3f} s  ({t_dip / n * 1e6:.2f} us/sample)")
        # the accelerometer-bias rest finder and sphere fit (armtrack.accbias), in memory,
        # block by block as in the pass
        t0 = time.perf_counter()
        rests = RestCollector(rec.dt, np.array([cal.upper_arm.gyro_bias,
                                                cal.forearm.gyro_bias]), still_acc_sd(cal))
        for i in range(0, n, DEFAULT_BLOCK):
            rests.add(Z[i:i + DEFAULT_BLOCK])
        estimate_accel_bias(rests)
        t_ab = time.perf_counter() - t0
        print(f"  accel-bias rests     {t_ab:8.3f} s  ({t_ab / n * 1e6:.2f} us/sample)")

    model = ArmModel(cfg)
    rng = np.random.default_rng(2)
    q, dq, ddq = rng.normal(size=(3, 2000, 5))
    model.measure(q[:10], dq[:10], ddq[:10])  # compile / load cache
    t0 = time.perf_counter()
    for a, b, c in zip(q, dq, ddq, strict=True):
        model.measure_pinocchio(a, b, c)
    t_pin = (time.perf_counter() - t0) / len(q)
    t0 = time.perf_counter()
    for _ in range(50):
        model.measure(q, dq, ddq)
    t_k = (time.perf_counter() - t0) / (50 * len(q))
    print(f"  measurement model    pinocchio {t_pin * 1e6:7.2f} us, compiled {t_k * 1e6:6.3f} us "
          f"per evaluation ({t_pin / t_k:.0f}x)")

    # the filter alone first; the long-axis self-calibration (a fixed cost: a scan of
    # filter runs over the first [calibration] self_calibration_s) is timed on its own below
    # (the self-calibration is timed with the still pose configured: with the zero pose the
    # filter does not fit the start and the scan is refused at once)
    auto = cfg.replace(calibration=dataclasses.replace(cfg.calibration,
                                                       initial_pose_deg=START_POSE_DEG))
    cfg = cfg.replace(calibration=dataclasses.replace(cfg.calibration, self_calibration="off"))
    track_recording(rec.slice(0, 1000), cfg)  # warm-up: load the compiled filter
    t_trk, _ = best_of(lambda: track_recording(rec, cfg))
    us = t_trk / n * 1e6
    rt = n / FS / t_trk
    print(f"  track (compiled)     {t_trk:8.2f} s  {us:6.1f} us/sample  {rt:6.0f}x real time  "
          f"(target: <= 39 us/sample, >= 200x)")
    track_recording(rec.slice(0, 1000), cfg, smooth=True)  # warm-up
    t_s, _ = best_of(lambda: track_recording(rec, cfg, smooth=True))
    print(f"  track --smooth       {t_s:8.2f} s  {t_s / n * 1e6:6.1f} us/sample  "
          f"{n / FS / t_s:6.0f}x real time  ({t_s / t_trk:.2f}x the filter; target <= 2.5x)")
    joint = cfg.replace(arm=dataclasses.replace(cfg.arm, carrying_joint=True))
    track_recording(rec.slice(0, 1000), joint)  # warm-up: the six-joint kernels
    t_j, _ = best_of(lambda: track_recording(rec, joint))
    print(f"  track, carrying joint {t_j:6.2f} s  {t_j / n * 1e6:6.1f} us/sample  "
          f"{n / FS / t_j:6.0f}x real time  ({t_j / t_trk:.2f}x the filter)")
    # the landmark forearm: only the reporting changes (a frame built per sample); both runs
    # with the same given calibration
    given = calibrate(rec, cfg)
    lm = dataclasses.replace(given, elbow_landmarks={"landmarks": ElbowLandmarks(
        (-0.007, 0.014, -0.0095), (0.003, -0.241, -0.007), (0.003, -0.238, 0.048)).to_dict()})
    t_g, _ = best_of(lambda: track_recording(rec, cfg, given))
    t_l, _ = best_of(lambda: track_recording(rec, cfg, lm))
    print(f"  track, landmark forearm {t_l:5.2f} s  {t_l / n * 1e6:6.1f} us/sample  "
          f"({t_l / t_g:.2f}x the same run without it)")
    # a still period in the middle (track --still-start-s): the first half is tracked
    # backwards in time from there, the second forwards; same given calibration
    t_h, _ = best_of(lambda: track_recording(rec, cfg, given, still_start=n // 2))
    print(f"  track, from mid-file   {t_h:5.2f} s  {t_h / n * 1e6:6.1f} us/sample  "
          f"({t_h / t_g:.2f}x the same run from the start; the first half backwards)")
    t_a, res = best_of(lambda: track_recording(rec, auto))
    sc = res.stats["self_calibration"]
    print(f"  track, self-calibrating {t_a:5.2f} s  (+{t_a - t_trk:.2f} s for the scan of the "
          f"first {sc['seconds_used']:.0f} s; applied: {sc['applied']})")
    m = int(20 * FS)
    t_p, _ = best_of(lambda: track_recording(rec.slice(0, m), cfg, engine="pinocchio"))
    print(f"  track (pinocchio)    {t_p:8.2f} s  {t_p / m * 1e6:6.1f} us/sample  "
          f"{m / FS / t_p:6.1f}x real time (first 20 s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
