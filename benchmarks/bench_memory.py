"""armtrack memory and batch benchmark (`make bench-memory`, about 10 minutes): prints figures.

1. Bounded memory: a 24-hour two-sensor recording at 128 Hz (11 059 200 samples, 1.1 GB of
   HDF5) is generated block by block, then tracked by ``armtrack track`` in a child process;
   that child's peak resident memory (its own ``ru_maxrss``, from ``os.wait4``) and wall time
   are reported. Target: peak RSS < 1 GB. (The whole recording as float64 arrays would be
   1.0 GB before the filter allocates anything.) This process imports only the standard
   library and generates files in child processes: Linux carries the peak RSS of the parent
   over into a child it starts, so a heavy parent would inflate the child's figure.
2. Batch speed-up: ``armtrack batch --jobs 1`` and ``--jobs 2`` over the same recordings
   (8 x 10 min), each run 3 times, interleaved; the best times are compared (other load
   on a shared machine only ever slows a run down); target >= 1.7x on two cores.

Options: --hours H (default 24), --recordings N, --minutes M, --repeat R, --skip-memory,
--skip-batch, --keep DIR (keep the generated files there instead of a temporary folder).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

FS = 128.0  # Hz
T0_US = 1_600_000_000_000_000  # µs since the epoch of the first sample
BLOCK = 1 << 18  # samples generated and written per block
STILL_S = 3.0  # s at the zero pose (the default calibration pose) at the start
AMP_DEG = ((40.0, 20.0, 15.0, 50.0, 30.0), (15.0, 10.0, 10.0, 20.0, 25.0))  # contract order
FREQ_HZ = ((0.13, 0.21, 0.17, 0.29, 0.23), (0.71, 0.53, 0.61, 0.97, 0.83))


def motion(t):
    """Smooth bounded joint motion (two sines per joint, from rest at the zero pose after
    STILL_S): q (n, 5) rad, dq rad/s, ddq rad/s^2 at t (n,) s."""
    import numpy as np

    tau = np.maximum(t - STILL_S, 0.0)[:, None]
    moving = (t > STILL_S)[:, None]
    q = np.zeros((t.size, 5))
    dq = np.zeros_like(q)
    ddq = np.zeros_like(q)
    for amp, f in zip(AMP_DEG, FREQ_HZ, strict=True):
        a = np.deg2rad(np.array(amp)) / 2.0
        w = 2.0 * np.pi * np.array(f)
        q += a * (1.0 - np.cos(w * tau))
        dq += a * w * np.sin(w * tau) * moving
        ddq += a * w * w * np.cos(w * tau) * moving
    return q, dq, ddq


def write_recording(path: Path, seconds: float, seed: int = 0) -> int:
    """An Opal v5 file (layout of armtrack.io.opal.write_opal) written block by block, so the
    generator's memory does not grow either. Stamps alternate 7812/7813 µs like an Opal's."""
    import h5py
    import numpy as np

    from armtrack.config import default_config
    from armtrack.model import ArmModel

    cfg = default_config()
    n = int(round(seconds * FS))
    model = ArmModel(cfg)
    rng = np.random.default_rng(seed)
    sd = np.sqrt(np.tile(np.r_[[cfg.filter.gyro_noise_var] * 3, [cfg.filter.accel_noise_var] * 3],
                         2))
    ids = ("XI-000101", "XI-000102")
    labels = (cfg.sensors.upper_arm.label, cfg.sensors.forearm.label)
    tmp = path.with_name(f".{path.name}.partial")
    with h5py.File(tmp, "w") as f:
        f.attrs["FileFormatVersion"] = np.int32(5)
        f.attrs["CaseIdList"] = np.array([i.encode() for i in ids])
        f.attrs["MonitorLabelList"] = np.array([lab.encode() for lab in labels])
        ds = {}
        for sid, label in zip(ids, labels, strict=True):
            g = f.create_group(f"Sensors/{sid}")
            c = g.create_group("Configuration")
            c.attrs["Label 0"] = np.bytes_(label.encode())
            c.attrs["Sample Rate"] = np.float64(FS)
            ds[sid] = (g.create_dataset("Time", (n,), dtype="<u8"),
                       g.create_dataset("Accelerometer", (n, 3), dtype="<f8"),
                       g.create_dataset("Gyroscope", (n, 3), dtype="<f8"))
        for a in range(0, n, BLOCK):
            b = min(n, a + BLOCK)
            k = np.arange(a, b, dtype=np.int64)
            z = model.measure(*motion(k / FS))
            z += rng.normal(size=z.shape) * sd
            stamps = (T0_US + (k * 15625) // 2).astype(np.uint64)
            for j, sid in enumerate(ids):
                t_ds, acc_ds, gyro_ds = ds[sid]
                t_ds[a:b] = stamps
                gyro_ds[a:b] = z[:, 6 * j: 6 * j + 3]
                acc_ds[a:b] = z[:, 6 * j + 3: 6 * j + 6]
    os.replace(tmp, path)
    return n


def armtrack(*args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, NO_COLOR="1")
    return subprocess.run([sys.executable, "-m", "armtrack", *args], capture_output=True,
                          text=True, env=env, check=False)


def generate(path: Path, seconds: float, seed: int) -> None:
    """write_recording in a child process (keeps this process light, see the module doc)."""
    subprocess.run([sys.executable, __file__, "--generate", str(path), str(seconds), str(seed)],
                   check=True)


def track_measured(path: Path, out: Path) -> tuple[float, float, str]:
    """Run ``armtrack track`` in a child: (wall time s, the child's peak RSS MB, stdout)."""
    env = dict(os.environ, NO_COLOR="1")
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "armtrack", "track", str(path), "-o",
                             str(out), "--no-progress"], stdout=subprocess.PIPE, text=True,
                            env=env)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    text = proc.stdout.read() if proc.stdout else ""
    code = os.waitstatus_to_exitcode(status)
    proc.returncode = code  # reaped by wait4 already
    if code != 0:
        raise SystemExit(f"armtrack track failed with exit code {code}: {text}")
    return wall, usage.ru_maxrss / 1024.0, text  # ru_maxrss is in kB on Linux


def bench_memory(work: Path, hours: float) -> None:
    path = work / f"day_{hours:g}h.h5"
    t0 = time.perf_counter()
    generate(path, hours * 3600.0, seed=1)
    n = int(round(hours * 3600.0 * FS))
    t_gen = time.perf_counter() - t0
    size = path.stat().st_size
    print(f"  generate + write      {t_gen:8.1f} s   {n} samples ({hours:g} h at {FS:g} Hz), "
          f"{size / 1e9:.2f} GB HDF5")
    out = work / "day.angles.csv"
    wall, peak_mb, _ = track_measured(path, out)
    rows = sum(1 for _ in open(out, "rb")) - 1
    print(f"  armtrack track        {wall:8.1f} s   {wall / n * 1e6:.1f} us/sample, "
          f"{n / FS / wall:.0f}x real time; {rows} rows, {out.stat().st_size / 1e9:.2f} GB CSV")
    print(f"  peak RSS (child)      {peak_mb:8.0f} MB   (target < 1024 MB; the whole "
          f"recording as float64 arrays would be {n * 12 * 8 / 2**20:.0f} MB)")
    assert rows == n, (rows, n)
    out.unlink()
    path.unlink()


def bench_batch(work: Path, recordings: int, minutes: float, repeat: int) -> None:
    src = work / "study"
    src.mkdir(exist_ok=True)
    t0 = time.perf_counter()
    for i in range(recordings):
        generate(src / f"rec{i:02d}.h5", minutes * 60.0, seed=10 + i)
    print(f"  generate              {time.perf_counter() - t0:8.1f} s   {recordings} x "
          f"{minutes:g} min recordings")
    warm = armtrack("batch", str(src), "-o", str(work / "warm"), "--jobs", "2")  # numba cache
    if warm.returncode != 0:
        print(warm.stdout, warm.stderr)
        raise SystemExit("armtrack batch failed")
    times: dict[int, list[float]] = {1: [], 2: []}
    samples = recordings * minutes * 60 * FS
    for rep in range(repeat):  # interleaved, so a burst of other load hits both alike
        for jobs in (1, 2):
            t0 = time.perf_counter()
            r = armtrack("batch", str(src), "-o", str(work / f"out{jobs}_{rep}"), "--jobs",
                         str(jobs))
            times[jobs].append(time.perf_counter() - t0)
            if r.returncode != 0:
                print(r.stdout, r.stderr)
                raise SystemExit("armtrack batch failed")
    for jobs in (1, 2):
        best = min(times[jobs])
        shown = ", ".join(f"{t:.1f}" for t in times[jobs])
        print(f"  batch --jobs {jobs}        {best:8.1f} s   best of {repeat} ({shown} s), "
              f"{samples / best / 1e3:.0f} k samples/s")
    print(f"  speed-up jobs 2 / 1   {min(times[1]) / min(times[2]):8.2f} x   (best times; "
          f"target >= 1.7x; {len(os.sched_getaffinity(0))} cores available)")


def main() -> int:
    if len(sys.argv) == 5 and sys.argv[1] == "--generate":  # the generator child
        write_recording(Path(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4]))
        return 0
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=24.0)
    ap.add_argument("--recordings", type=int, default=8)
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--skip-memory", action="store_true")
    ap.add_argument("--skip-batch", action="store_true")
    ap.add_argument("--keep", type=Path, default=None)
    args = ap.parse_args()
    print(f"armtrack memory/batch benchmark, python {sys.version.split()[0]}, "
          f"{len(os.sched_getaffinity(0))} core(s)")
    with tempfile.TemporaryDirectory(prefix="armtrack-bench-") as tmp:
        work = args.keep or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        if not args.skip_memory:
            bench_memory(work, args.hours)
        if not args.skip_batch:
            bench_batch(work, args.recordings, args.minutes, args.repeat)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
