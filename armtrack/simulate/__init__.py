"""Synthetic recordings with known truth: how armtrack validates itself.

    from armtrack.config import default_config
    from armtrack.simulate import SensorErrors, simulate, write_simulation

    sim = simulate("planar", default_config(), joint="elbow", speed_dps=180, seed=1,
                   errors=SensorErrors.realistic())
    write_simulation(sim, "out/elbow")     # out/elbow.h5, .truth.csv, .optical.csv, .toml, ...

A named motion (:mod:`armtrack.simulate.motions`, analytic q, dq, ddq) drives the true arm
(the nominal config perturbed by the geometry errors); perfect sensors on it read
``ArmModel(true_config).measure(q, dq, ddq)`` (plus soft-tissue wobble when enabled) and the
sensor errors of :mod:`armtrack.simulate.sensors` are added. One seed fixes everything:
the same seed gives bit-identical arrays. See ``docs/simulate.md``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..config import ANGLE_COLUMNS, Config, default_config
from ..errors import UsageError
from .motions import MOTION_PARAMS, MOTIONS, Phase, Trajectory, make_motion, resolve_params
from .options import named
from .sensors import SensorErrors, SoftTissue

__all__ = ["MOTIONS", "MOTION_PARAMS", "SensorErrors", "Simulation", "SoftTissue", "simulate",
           "write_simulation", "START_TIME_US", "SENSOR_IDS", "STERNUM_LABEL", "NOISE_ONLY"]

START_TIME_US = 1_600_000_000_000_000
"""µs since the Unix epoch of the first sample (2020-09-13T12:26:40Z)."""
SENSOR_IDS = ("XI-000101", "XI-000102", "XI-000103")  # upper arm, forearm, sternum
STERNUM_LABEL = "Sternum"
OPTICAL_FS = 60.0  # Hz
MAX_OPTICAL_FS = 2000.0  # Hz: beyond any optical system (and a CSV of millions of rows)
OPTICAL_NOISE_DEG = 0.3  # deg, white noise sd of each optical angle

NOISE_ONLY = SensorErrors()
"""The default errors: the paper's white noise (gyro 0.001 (rad/s)^2, acc 0.01 (m/s^2)^2)."""

_DEG = math.pi / 180.0
# Independent random streams, spawned from the seed in this order (never reorder: it would
# change every simulation of a given seed).
_STREAMS = ("motion", "geometry", "bias", "walk", "noise", "optical")


def _streams(seed: int) -> dict[str, np.random.Generator]:
    children = np.random.SeedSequence(seed).spawn(len(_STREAMS))
    return {name: np.random.default_rng(c) for name, c in zip(_STREAMS, children, strict=True)}


@dataclass
class Simulation:
    """A simulated recording and its truth. Time is the first axis of every array.

    time_us:  (N,) uint64 µs since the Unix epoch, sample k at START_TIME_US + round(k 1e6/fs)
    time_s:   (N,) s, k/fs: the instant of sample k on the file's clock (0 = the first time
              stamp; all sensors share it); the stamps are these instants rounded to the µs
    q, dq, ddq: (N, 5) rad, rad/s, rad/s^2, the true angles (contract order) at time_s
    imu:      (N, 12) readings with errors (upper-arm gyro rad/s, acc m/s^2, forearm gyro,
              acc; sensor frames)
    imu_ideal: (N, 12) the readings of perfect sensors on the true arm (before additive errors)
    mag:      (N, 6) µT, upper-arm and forearm magnetometers (sensor frames)
    sternum:  {"gyro", "acc", "mag"}: (N, 3) each, the still sternum sensor
    config:   the TRUE config (perturbed geometry); nominal_config: what a user would give
              ``armtrack track`` (the input config with the simulation's still period and
              initial pose as its calibration section)
    perturbations: JSON-able record of everything drawn (geometry, biases, clipping, wobble)
    wobble:   per sensor soft-tissue motion (see sensors.soft_tissue_motion) or None
    """

    motion: str
    motion_params: dict[str, Any]
    trajectory: Trajectory
    fs: float
    seed: int
    errors: SensorErrors
    time_us: np.ndarray
    time_s: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    imu: np.ndarray
    imu_ideal: np.ndarray
    mag: np.ndarray
    sternum: dict[str, np.ndarray]
    config: Config
    nominal_config: Config
    perturbations: dict[str, Any]
    wobble: dict[str, dict[str, np.ndarray]] | None = None
    still_s: float = 3.0
    initial_pose_deg: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    extra: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.time_us.shape[0])

    @property
    def duration_s(self) -> float:
        """s, time of the last sample."""
        return float(self.time_s[-1])

    @property
    def phases(self) -> tuple[Phase, ...]:
        return self.trajectory.phases

    @property
    def angles_deg(self) -> np.ndarray:
        """(N, 5) deg, the true angles."""
        return self.q / _DEG

    def truth_frame(self):
        """DataFrame: time_s and the five angle columns (deg) at the sensor rate."""
        import pandas as pd

        df = pd.DataFrame(self.angles_deg, columns=list(ANGLE_COLUMNS))
        df.insert(0, "time_s", self.time_s)
        return df

    def optical(self, fs: float = OPTICAL_FS, noise_deg: float = OPTICAL_NOISE_DEG,
                gaps: str | None | Sequence[tuple[float, int, Sequence[str]]] = "auto"):
        """An optical reference: DataFrame with time_s (M,) s and the five angles (M,) deg.

        Frames at j/fs (same clock as the IMU, j = 0.. up to the last IMU sample), the true
        trajectory evaluated exactly there plus white noise N(0, noise_deg^2). gaps: "auto"
        (occlusions drawn from the seed, see :func:`optical_gaps`), None (no gaps) or a list of
        (start_s, n_frames, columns) set to NaN. Deterministic for the simulation's seed.
        """
        import pandas as pd

        if not (isinstance(fs, (int, float)) and math.isfinite(fs) and 0 < fs <= MAX_OPTICAL_FS):
            raise UsageError(f"--optical-fs (optical fs) must be a rate in Hz above 0 and at most "
                             f"{MAX_OPTICAL_FS:g} (optical systems record up to a few hundred "
                             f"Hz), got {fs!r}")
        if not (isinstance(noise_deg, (int, float)) and math.isfinite(noise_deg)
                and noise_deg >= 0):
            raise UsageError(f"--optical-noise-deg (optical noise_deg) must be a number >= 0, "
                             f"got {noise_deg!r}")
        rng = _streams(self.seed)["optical"]
        n = int(math.floor(self.duration_s * fs + 1e-9)) + 1
        t = np.arange(n) / fs
        q, _, _ = self.trajectory.evaluate(t)
        noise = rng.standard_normal(size=(n, 5))
        angles = q / _DEG + noise_deg * noise
        if gaps == "auto":
            gap_list = optical_gaps(self.duration_s, self.still_s, fs, rng)
        elif gaps is None:
            gap_list = []
        else:
            gap_list = list(gaps)
        for start_s, n_frames, cols in gap_list:
            i0 = int(round(start_s * fs))
            idx = [ANGLE_COLUMNS.index(c) for c in cols]
            angles[i0: i0 + int(n_frames), idx] = np.nan
        df = pd.DataFrame(angles, columns=list(ANGLE_COLUMNS))
        df.insert(0, "time_s", t)
        df.attrs["gaps"] = [(float(s), int(k), list(c)) for s, k, c in gap_list]
        return df

    def raw_sensors(self, *, sternum: bool = True, magnetometer: bool = True):
        """The sensors as :class:`armtrack.io.opal.RawSensor`: upper arm, forearm and (with
        ``sternum``) the still sternum sensor; labels from the nominal config; mag None
        without ``magnetometer``."""
        from ..io.opal import RawSensor

        cfg = self.nominal_config.sensors
        out = []
        for k, (sid, label) in enumerate(zip(SENSOR_IDS[:2], (cfg.upper_arm.label,
                                                             cfg.forearm.label), strict=True)):
            out.append(RawSensor(sid, label, float(self.fs), self.time_us,
                                 acc=self.imu[:, 6 * k + 3: 6 * k + 6].copy(),
                                 gyro=self.imu[:, 6 * k: 6 * k + 3].copy(),
                                 mag=self.mag[:, 3 * k: 3 * k + 3].copy() if magnetometer
                                 else None))
        if sternum:
            out.append(RawSensor(SENSOR_IDS[2], STERNUM_LABEL, float(self.fs), self.time_us,
                                 acc=self.sternum["acc"], gyro=self.sternum["gyro"],
                                 mag=self.sternum["mag"] if magnetometer else None))
        return out

    @property
    def noise_free(self) -> bool:
        """No white noise on the gyroscopes or the accelerometers (``--no-noise``): an axis
        that does not move then reads one value exactly (no dead channel)."""
        return self.errors.gyro_noise_var == 0 or self.errors.accel_noise_var == 0

    def recording(self):
        """The arm sensors as an in-memory :class:`armtrack.recording.Recording`."""
        from ..recording import Recording, SensorData

        ua, fa = self.raw_sensors(sternum=False)
        return Recording(
            time_s=self.time_s.copy(), fs=float(self.fs),
            upper_arm=SensorData(ua.label, ua.sensor_id, ua.acc, ua.gyro, ua.mag),
            forearm=SensorData(fa.label, fa.sensor_id, fa.acc, fa.gyro, fa.mag),
            dt=float(np.mean(np.diff(self.time_s))) if len(self) > 1 else 1.0 / self.fs,
            source=f"<simulate {self.motion} seed {self.seed}>",
            annotations=tuple((p.start_s, p.end_s, f"{p.kind}: {p.label}".rstrip(": "))
                              for p in self.phases),
            noise_free_simulation=self.noise_free)

    def metadata(self) -> dict[str, Any]:
        """JSON-able description: parameters, seed, errors and every perturbation drawn."""
        from .. import __version__

        return {
            "generator": f"armtrack {__version__} simulate",
            "motion": self.motion,
            "motion_params": _jsonable(self.motion_params),
            "still_s": self.still_s,
            "initial_pose_deg": list(self.initial_pose_deg),
            "fs": self.fs,
            "seed": self.seed,
            "n_samples": len(self),
            "duration_s": self.duration_s,
            "start_time_us": int(self.time_us[0]),
            "sensor_ids": {"upper_arm": SENSOR_IDS[0], "forearm": SENSOR_IDS[1],
                           "sternum": SENSOR_IDS[2]},
            "errors": _jsonable(self.errors.as_dict()),
            "perturbations": _jsonable(self.perturbations),
            "true_config": self.config.to_dict(),
            "nominal_config": self.nominal_config.to_dict(),
            "phases": [p.as_dict() for p in self.phases],
            **({"extra": _jsonable(self.extra)} if self.extra else {}),
        }


def _jsonable(o: Any) -> Any:
    if isinstance(o, dict):
        return {str(k): _jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_jsonable(v) for v in o]
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    return o


def optical_gaps(duration_s: float, still_s: float, fs: float, rng: np.random.Generator
                 ) -> list[tuple[float, int, list[str]]]:
    """Occlusion gaps of an optical recording: (start_s, n_frames, columns) each.

    max(3, duration/20 s) short gaps of 1..6 frames and max(2, duration/60 s) long gaps of
    0.3..1.5 s (at most a tenth of the moving part), placed after the still period without
    overlapping. A gap hides either the upper-arm marker cluster (all five angles) or the
    forearm cluster (elbow flexion and pronation), with equal probability.
    """
    moving = max(duration_s - still_s, 0.0)
    n_short = max(3, int(round(duration_s / 20.0)))
    n_long = max(2, int(round(duration_s / 60.0)))
    total_frames = int(math.floor(duration_s * fs + 1e-9)) + 1
    first = int(math.ceil(still_s * fs)) + 1
    lengths = [int(rng.integers(1, 7)) for _ in range(n_short)]
    long_max = max(0.3, min(1.5, 0.1 * moving))
    lengths += [max(7, int(round(rng.uniform(0.3, long_max) * fs))) for _ in range(n_long)]
    groups = [list(ANGLE_COLUMNS), [ANGLE_COLUMNS[3], ANGLE_COLUMNS[4]]]
    taken = np.zeros(total_frames, dtype=bool)
    out = []
    for length in lengths:
        cols = groups[int(rng.integers(0, 2))]
        for _ in range(50):  # rejection sampling of a free spot, 2 frames apart from others
            hi = total_frames - 1 - length
            if hi <= first:
                break
            i0 = int(rng.integers(first, hi))
            if not taken[max(i0 - 2, 0): i0 + length + 2].any():
                taken[i0: i0 + length] = True
                out.append((i0 / fs, length, cols))
                break
    out.sort(key=lambda g: g[0])
    return out


def _check_fs(fs: Any) -> float:
    if isinstance(fs, bool) or not isinstance(fs, (int, float)) or not math.isfinite(fs) \
            or not 10.0 <= fs <= 10000.0:
        raise UsageError(f"{named('fs')} must be a sample rate between 10 and 10000 Hz, got "
                         f"{fs!r}")
    return float(fs)


def _check_seed(seed: Any) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise UsageError(f"{named('seed')} must be an integer >= 0, got {seed!r}")
    return int(seed)


def simulate(motion: str | Trajectory, config: Config | None = None, *, fs: float = 128.0,
             seed: int = 0, errors: SensorErrors = NOISE_ONLY,
             still_s: float | None = None, initial_pose_deg: Sequence[float] | None = None,
             **motion_params: Any) -> Simulation:
    """Simulate a recording of a named motion (or a ready :class:`Trajectory`).

    motion: one of ``planar``, ``touch-nose``, ``doorknob``, ``daily``, ``still``
    (parameters: :data:`~armtrack.simulate.motions.MOTION_PARAMS`, e.g. ``joint``,
    ``amplitude_deg``, ``speed_dps``, ``repetitions``, ``duration_s``); config: the NOMINAL
    config (default: the built-in right arm); fs: Hz; seed: fixes every random draw;
    errors: :class:`SensorErrors` (default: the paper's white noise only); still_s and
    initial_pose_deg: the still period at the start (default: the config's calibration
    section, 3 s in the zero pose). Raises :class:`~armtrack.errors.UsageError`.
    """
    from .sensors import add_errors, ideal_readings, perturb_geometry, sternum_ideal

    if config is not None and not isinstance(config, Config):
        import os

        if not isinstance(config, (str, os.PathLike)):
            raise UsageError(f"config must be a Config, a TOML path or None, got "
                             f"{type(config).__name__}")
        from ..io.configfile import load_config

        config = load_config(config)  # a path, as armtrack.track takes it
    config = default_config("right") if config is None else config
    fs = _check_fs(fs)
    seed = _check_seed(seed)
    if not isinstance(errors, SensorErrors):
        raise UsageError(f"errors must be a SensorErrors, got {type(errors).__name__}")
    cal = config.calibration
    still_s = float(cal.duration_s if still_s is None else still_s)
    pose = tuple(float(x) for x in (cal.initial_pose_deg if initial_pose_deg is None
                                    else initial_pose_deg))
    rngs = _streams(seed)
    if isinstance(motion, Trajectory):
        if motion_params:
            raise UsageError("motion parameters are given by the Trajectory itself")
        traj, name, params = motion, type(motion).__name__, {}
    else:
        name = str(motion)
        params = resolve_params(name, motion_params)
        traj = make_motion(name, still_s=still_s, initial_pose_deg=pose, rng=rngs["motion"],
                           **motion_params)
    n = int(math.floor(traj.duration_s * fs + 1e-9)) + 1
    # Sample k is taken at exactly k/fs; its time stamp is that instant rounded to the µs.
    time_s = np.arange(n, dtype=np.float64) / fs
    offsets = np.round(np.arange(n, dtype=np.float64) * (1e6 / fs)).astype(np.uint64)
    time_us = np.uint64(START_TIME_US) + offsets
    q, dq, ddq = traj.evaluate(time_s)

    if errors.geometry_is_nominal:
        true_cfg, geom = config, perturb_geometry(config, errors, rngs["geometry"])[1]
    else:
        true_cfg, geom = perturb_geometry(config, errors, rngs["geometry"])
    # the simulated arm has the five joints of the trajectory (a fixed carrying angle where
    # the config gives one); [arm] carrying_joint only changes how the filter tracks it
    true_cfg = true_cfg.replace(arm=dataclasses.replace(true_cfg.arm, carrying_joint=False))
    imu_ideal, mag_ideal, wobble = ideal_readings(true_cfg, q, dq, ddq, time_s,
                                                  errors.soft_tissue)
    if errors.shoulder_shift_m > 0:
        from .sensors import shoulder_shift_specific_force

        extra = shoulder_shift_specific_force(true_cfg, traj, time_s, errors.shoulder_shift_m)
        imu_ideal = imu_ideal.copy()
        imu_ideal[:, 3:6] += extra[:, 0:3]
        imu_ideal[:, 9:12] += extra[:, 3:6]
    st_g, st_a, st_m = sternum_ideal(n)
    gyro = [imu_ideal[:, 0:3], imu_ideal[:, 6:9], st_g]
    acc = [imu_ideal[:, 3:6], imu_ideal[:, 9:12], st_a]
    mags = [mag_ideal[:, 0:3], mag_ideal[:, 3:6], st_m]
    g_out, a_out, m_out, rec = add_errors(gyro, acc, mags, time_s, errors, rngs["bias"],
                                          rngs["walk"], rngs["noise"])
    imu = np.hstack([g_out[0], a_out[0], g_out[1], a_out[1]])
    names = ("upper_arm", "forearm", "sternum")
    perturb: dict[str, Any] = {"geometry": geom}
    for key, values in rec.items():
        perturb[key] = dict(zip(names, values, strict=True))
    if wobble is not None:
        perturb["soft_tissue"] = {
            s: {"max_rotation_deg": float(np.linalg.norm(w["theta"], axis=1).max() / _DEG),
                "max_translation_mm": float(np.linalg.norm(w["d"], axis=1).max() * 1e3),
                "rms_rotation_deg": float(np.sqrt(np.mean(np.sum(w["theta"]**2, 1))) / _DEG),
                "rms_translation_mm": float(np.sqrt(np.mean(np.sum(w["d"]**2, 1))) * 1e3)}
            for s, w in wobble.items()}
    nominal = config.replace(calibration=dataclasses.replace(
        cal, duration_s=still_s, initial_pose_deg=pose))
    if true_cfg is config:
        true_cfg = nominal
    else:
        true_cfg = true_cfg.replace(calibration=nominal.calibration)
    return Simulation(
        motion=name, motion_params=params, trajectory=traj, fs=fs, seed=seed, errors=errors,
        time_us=time_us, time_s=time_s, q=q, dq=dq, ddq=ddq, imu=imu, imu_ideal=imu_ideal,
        mag=np.hstack([m_out[0], m_out[1]]),
        sternum={"gyro": g_out[2], "acc": a_out[2], "mag": m_out[2]},
        config=true_cfg, nominal_config=nominal, perturbations=perturb, wobble=wobble,
        still_s=still_s, initial_pose_deg=pose)


# ---------------------------------------------------------------------------------------
# files


def output_paths(out_stem: str | Path) -> dict[str, Path]:
    """The files :func:`write_simulation` writes for a stem (a trailing ``.h5`` is dropped)."""
    stem = Path(out_stem)
    if stem.suffix.lower() == ".h5":
        stem = stem.with_suffix("")
    if not stem.name or stem.name in (".", ".."):
        raise UsageError(f"output stem {str(out_stem)!r} has no file name")
    base = str(stem)
    return {"recording": Path(base + ".h5"), "truth": Path(base + ".truth.csv"),
            "optical": Path(base + ".optical.csv"), "config": Path(base + ".toml"),
            "metadata": Path(base + ".sim.json")}


def config_toml(config: Config) -> str:
    """TOML text of the nominal config as a user would write it for ``armtrack track``.

    Always the arm, both sensors and the still period (``calibration.duration_s`` and
    ``initial_pose_deg``); any other key only where it differs from the built-in defaults of
    that side (so the file stays valid while the defaults grow). ``load_config`` reads it
    back to ``config``.
    """
    d = config.to_dict()
    base = default_config(config.arm.side).to_dict()
    out: dict[str, dict[str, Any]] = {"arm": d["arm"]}
    for name in ("upper_arm", "forearm"):
        out[f"sensors.{name}"] = d["sensors"][name]
    for section, values in d.items():
        if section in ("arm", "sensors"):
            continue
        always = ("duration_s", "initial_pose_deg") if section == "calibration" else ()
        kept = {k: v for k, v in values.items()
                if k in always or v != base.get(section, {}).get(k)}
        if kept:
            out[section] = kept
    from ..io.configfile import toml_value

    lines = []
    for table, values in out.items():
        lines.append(f"[{table}]")
        lines += [f"{k} = {toml_value(v)}" for k, v in values.items()]
        lines.append("")
    return "\n".join(lines)


def write_simulation(sim: Simulation, out_stem: str | Path, *, optical_fs: float = OPTICAL_FS,
                     optical_noise_deg: float = OPTICAL_NOISE_DEG,
                     optical_gaps: str | None = "auto", sternum: bool = True,
                     magnetometer: bool = True) -> dict[str, Path]:
    """Write ``<stem>.h5`` (Opal v5), ``.truth.csv``, ``.optical.csv``, ``.toml`` (the
    nominal config) and ``.sim.json`` (parameters, seed, perturbations).

    The recording holds the two arm sensors (ids XI-000101, XI-000102, labels from the
    config) and, with ``sternum``, a still sternum sensor (XI-000103, "Sternum"); each with a
    magnetometer unless ``magnetometer`` is False (smaller files). The phases of the motion
    are written as annotations.

    All or nothing: every file is written to a temporary name first and renamed only when all
    five are complete. Returns {"recording" | "truth" | "optical" | "config" | "metadata": path}.
    """
    from ..io.atomic import atomic_path
    from ..io.csvfiles import write_truth_csv
    from ..io.opal import SIMULATION_ATTR, SIMULATION_NOISE_FREE, write_opal

    paths = output_paths(out_stem)
    optical = sim.optical(fs=optical_fs, noise_deg=optical_noise_deg, gaps=optical_gaps)
    meta = sim.metadata()
    meta["optical"] = {"fs": optical_fs, "noise_deg": optical_noise_deg,
                       "gaps": optical.attrs.get("gaps", [])}
    meta["files"] = {k: p.name for k, p in paths.items()}
    meta["recording"] = {"sternum": sternum, "magnetometer": magnetometer}
    toml_text = ("# Nominal configuration of a simulated recording (armtrack simulate): what a "
                 "user would give\n# armtrack track (other keys: the defaults). The true "
                 "geometry is in the .sim.json file.\n\n" + config_toml(sim.nominal_config))
    annotations = [(int(sim.time_us[0]) + int(round(p.start_s * 1e6)),
                    f"{p.kind}: {p.label}" if p.label else p.kind)
                   for p in sim.phases if p.kind != "hold"]
    with contextlib.ExitStack() as stack:
        tmp = {k: stack.enter_context(atomic_path(p)) for k, p in paths.items()}
        write_opal(tmp["recording"], sim.raw_sensors(sternum=sternum, magnetometer=magnetometer),
                   version=5, annotations=annotations,
                   attrs={SIMULATION_ATTR: SIMULATION_NOISE_FREE} if sim.noise_free else None)
        write_truth_csv(tmp["truth"], sim.time_s, sim.angles_deg)
        optical.to_csv(tmp["optical"], index=False, float_format="%.6f", na_rep="",
                       lineterminator="\n")
        tmp["config"].write_text(toml_text, encoding="utf-8")
        tmp["metadata"].write_text(json.dumps(meta, indent=2) + "\n", encoding="utf-8")
    return paths
