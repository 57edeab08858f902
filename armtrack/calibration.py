"""Still-period calibration: gyro biases and mounting tilt.

During the still period at the start of a recording (``[calibration] duration_s``,
the arm held in ``initial_pose_deg``) each gyroscope reads only its bias plus
noise, and each accelerometer reads gravity (+9.81 m/s^2 along the world's up
axis, expressed in the sensor frame).

What a still pose can tell, and what it cannot:

* the **gyro bias** of each sensor: the mean gyro reading (to about
  sigma / sqrt(N): ~0.1 deg/s for 3 s at 128 Hz with the paper's noise);
* the **tilt** of each sensor: the direction of gravity in the sensor frame. The
  mounting R_segment_sensor is rotated by the smallest rotation that makes the
  predicted gravity direction (model at the initial pose) agree with the
  measured one;
* **not** the rotation of a sensor about the vertical: with the arm hanging that
  is its rotation about the segment's long axis, which acts as a constant
  shoulder-rotation (upper arm) or pronation (forearm) offset. It stays as given
  in the config (see PHYSICS-NOTES.md, item 3).

The period must really be still: each sensor's gyro and accelerometer spread
per axis and its mean |acc| are checked against ``gyro_still_std``,
``accel_still_std`` and ``gravity_tolerance``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from .angles import rotation_angle_deg
from .config import GRAVITY, MAX_CARRYING_DEG, Config, SensorConfig
from .errors import CalibrationError, InputError, UsageError
from .model import ArmModel
from .recording import Recording

SENSOR_NAMES = ("upper_arm", "forearm")


def _frozen_array(a: Any) -> Any:
    """A read-only float copy of an array field (None stays None), so that a frozen
    calibration's arrays cannot be changed in place either."""
    if a is None:
        return None
    out = np.array(a, dtype=float)
    out.setflags(write=False)
    return out


@dataclass(frozen=True, eq=False)
class SensorCalibration:
    """Calibration of one IMU.

    gyro_bias: (3,) rad/s in the sensor frame; mounting: (3, 3) refined R_segment_sensor
    (the trunk sensor's: R_T_sensor); tilt_correction_deg: deg, angle of the refinement;
    gyro_std: (3,) rad/s, acc_std: (3,) m/s^2 spread over the still period; acc_norm:
    m/s^2, |mean acc|; mag_mean: (3,) in the file's units (µT for an Opal file; stored as
    ``mag_mean_ut`` whatever they are: the filter uses only its direction and compares
    magnitudes with the same file's) and acc_mean: (3,) m/s^2, the still period's mean
    field and specific force, sensor frame (the field survey's reference dip,
    :class:`armtrack.tracker.FieldSurvey`; None where the file had no magnetometer, or in
    calibration files written before acc_mean was stored); acc_bias: (3,) m/s^2, sensor
    frame, the accelerometer bias that tracking subtracts (None: none; set by
    :func:`armtrack.accbias.corrected_calibration`, which also re-aligns the mounting on
    acc_mean - acc_bias).
    """

    gyro_bias: np.ndarray
    mounting: np.ndarray
    tilt_correction_deg: float
    gyro_std: np.ndarray
    acc_std: np.ndarray
    acc_norm: float
    mag_mean: np.ndarray | None = None  # (3,) mean magnetometer reading, sensor frame, file units
    acc_mean: np.ndarray | None = None  # (3,) m/s^2, mean specific force, sensor frame
    acc_bias: np.ndarray | None = None  # (3,) m/s^2, subtracted from the readings, sensor frame

    def __post_init__(self) -> None:
        for name in ("gyro_bias", "mounting", "gyro_std", "acc_std", "mag_mean", "acc_mean",
                     "acc_bias"):
            object.__setattr__(self, name, _frozen_array(getattr(self, name)))

    def __eq__(self, other: object) -> bool:
        """Equal values (the arrays element by element), as their JSON says."""
        if not isinstance(other, SensorCalibration):
            return NotImplemented
        return self.to_dict() == other.to_dict()

    __hash__ = None  # type: ignore[assignment]  # mutable-looking values: not hashable

    def to_dict(self) -> dict[str, Any]:
        d = {
            "gyro_bias_rad_s": [float(v) for v in self.gyro_bias],
            "mounting": [[float(v) for v in row] for row in self.mounting],
            "tilt_correction_deg": float(self.tilt_correction_deg),
            "gyro_std_rad_s": [float(v) for v in self.gyro_std],
            "acc_std_m_s2": [float(v) for v in self.acc_std],
            "acc_norm_m_s2": float(self.acc_norm),
            "mag_mean_ut": (None if self.mag_mean is None
                            else [float(v) for v in self.mag_mean]),
            "acc_mean_m_s2": (None if self.acc_mean is None
                              else [float(v) for v in self.acc_mean]),
        }
        if self.acc_bias is not None:  # only where estimated: older readers never see it
            d["acc_bias_m_s2"] = [float(v) for v in self.acc_bias]
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SensorCalibration:
        return cls(
            gyro_bias=np.asarray(d["gyro_bias_rad_s"], dtype=float).reshape(3),
            mounting=np.asarray(d["mounting"], dtype=float).reshape(3, 3),
            tilt_correction_deg=float(d["tilt_correction_deg"]),
            gyro_std=np.asarray(d["gyro_std_rad_s"], dtype=float).reshape(3),
            acc_std=np.asarray(d["acc_std_m_s2"], dtype=float).reshape(3),
            acc_norm=float(d["acc_norm_m_s2"]),
            mag_mean=(None if d.get("mag_mean_ut") is None
                      else np.asarray(d["mag_mean_ut"], dtype=float).reshape(3)),
            acc_mean=(None if d.get("acc_mean_m_s2") is None
                      else np.asarray(d["acc_mean_m_s2"], dtype=float).reshape(3)),
            acc_bias=(None if d.get("acc_bias_m_s2") is None
                      else np.asarray(d["acc_bias_m_s2"], dtype=float).reshape(3)),
        )


@dataclass(frozen=True, eq=False)
class Calibration:
    """Result of :func:`calibrate`: both sensors, the pose used, where it came from.

    initial_pose_deg: (5,) deg, contract order, the still pose in the model's frames (a pose
    given in the reported, anatomical frames is converted by :func:`calibrate`); start_s: s,
    duration_s: s, n_samples: the still period. The other fields are described where they
    are declared.
    """

    upper_arm: SensorCalibration
    forearm: SensorCalibration
    initial_pose_deg: tuple[float, ...]
    start_s: float  # s, time_s of the still period's first sample (the file's clock)
    duration_s: float
    n_samples: int
    source: dict[str, Any] = field(default_factory=dict)  # input file identity
    self_calibration: dict[str, Any] | None = None  # mounting estimate from movement, if any
    joint_axes: dict[str, Any] | None = None  # functional axes: elbow_axis (H), pronation_axis
    # (F), with their one-sigma; they replace the config's [arm] axes when tracking
    thorax: SensorCalibration | None = None  # the trunk sensor (bias; mounting = R_T_sensor)
    # fixed rotations model -> anatomical frames ("humerus", "forearm": 3x3 lists, from a
    # static trial with a reference, see with_anatomical_offsets); they replace the config's
    # [arm] anatomical_* when tracking
    anatomical: dict[str, Any] | None = None
    # deg, the [arm] carrying_angle_deg the still pose was fitted with (None in files written
    # before it existed); it replaces the config's when tracking, so that model and
    # mountings agree
    carrying_angle_deg: float | None = None
    # the ISB forearm frame's landmarks about the elbow's rotation centre ("landmarks":
    # armtrack.angles.ElbowLandmarks.to_dict(), plus how they were found; see
    # with_elbow_landmarks): track then reports the forearm as the reference builds it
    elbow_landmarks: dict[str, Any] | None = None
    # the arm ("right" | "left") and the arm sensors' ids ({"upper_arm": id, "forearm": id})
    # the calibration was made for (None in files written before they were stored)
    side: str | None = None
    sensor_ids: dict[str, str] | None = None

    def __eq__(self, other: object) -> bool:
        """Equal values, as their JSON (:meth:`to_dict`) says."""
        if not isinstance(other, Calibration):
            return NotImplemented
        return self.to_dict() == other.to_dict()

    __hash__ = None  # type: ignore[assignment]

    def sensor(self, name: str) -> SensorCalibration:
        """The calibration of sensor ``name`` ("upper_arm", "forearm" or "thorax")."""
        return getattr(self, name)

    def check_fits(self, config: Config, sensor_ids: dict[str, str],
                   source: str | None = None) -> None:
        """Refuse to track a recording (``sensor_ids``: its arm sensors' ids; ``source``:
        its file, for the message) with a calibration made for the other arm or for other
        sensors: its biases and mountings would be another sensor's (on a real trial,
        errors of 20-130 deg without a word). Raises :class:`CalibrationError`."""
        where = f"made on {self.source['path']}" if self.source.get("path") else "given"
        if self.side is not None and self.side != config.arm.side:
            raise CalibrationError(f"the calibration ({where}) is for the {self.side} arm, the "
                                   f"config for the {config.arm.side} arm; calibrate with this "
                                   "config, or use the config the calibration was made with",
                                   source)
        if self.sensor_ids:
            for name in SENSOR_NAMES:
                mine, theirs = self.sensor_ids.get(name), sensor_ids.get(name)
                if mine and theirs and mine != theirs:
                    raise CalibrationError(
                        f"the {name} sensor is {theirs}, the calibration ({where}) is for "
                        f"sensor {mine}: its gyro bias and mounting are another sensor's; "
                        "calibrate on a static trial recorded with these sensors", source)

    def apply_to_config(self, config: Config) -> Config:
        """The config with the refined mountings (used to build the tracking model)."""
        sensors = config.sensors
        new = {}
        for name in SENSOR_NAMES:
            s: SensorConfig = getattr(sensors, name)
            R = self.sensor(name).mounting
            new[name] = replace(s, mounting=tuple(tuple(float(v) for v in row) for row in R))
        out = replace(config, sensors=replace(sensors, **new))
        if self.joint_axes:
            arm = replace(config.arm,
                          elbow_axis=tuple(float(v) for v in self.joint_axes["elbow_axis"]),
                          pronation_axis=tuple(float(v)
                                               for v in self.joint_axes["pronation_axis"]))
            out = replace(out, arm=arm)
        if self.carrying_angle_deg is not None:
            out = replace(out, arm=replace(out.arm,
                                           carrying_angle_deg=float(self.carrying_angle_deg)))
        if self.anatomical:
            out = replace(out, arm=replace(
                out.arm,
                anatomical_humerus=tuple(tuple(float(v) for v in r)
                                         for r in self.anatomical["humerus"]),
                anatomical_forearm=tuple(tuple(float(v) for v in r)
                                         for r in self.anatomical["forearm"])))
        return out

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": "armtrack-calibration",
            "format_version": 1,
            "initial_pose_deg": [float(v) for v in self.initial_pose_deg],
            "still_period": {"start_s": self.start_s, "duration_s": self.duration_s,
                             "n_samples": self.n_samples},
            "sensors": {n: self.sensor(n).to_dict() for n in SENSOR_NAMES}
            | ({"thorax": self.thorax.to_dict()} if self.thorax is not None else {}),
            "input": self.source,
            "mounting_self_calibration": self.self_calibration,
            "joint_axes": self.joint_axes,
            "anatomical_offsets": self.anatomical,
            "carrying_angle_deg": self.carrying_angle_deg,
            "elbow_landmarks": self.elbow_landmarks,
            "arm_side": self.side,
            "sensor_ids": self.sensor_ids,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Calibration:
        sp = d["still_period"]
        return cls(
            upper_arm=SensorCalibration.from_dict(d["sensors"]["upper_arm"]),
            forearm=SensorCalibration.from_dict(d["sensors"]["forearm"]),
            initial_pose_deg=tuple(float(v) for v in d["initial_pose_deg"]),
            start_s=float(sp["start_s"]), duration_s=float(sp["duration_s"]),
            n_samples=int(sp["n_samples"]), source=dict(d.get("input", {})),
            self_calibration=d.get("mounting_self_calibration"),
            joint_axes=d.get("joint_axes"), anatomical=d.get("anatomical_offsets"),
            carrying_angle_deg=_carrying(d.get("carrying_angle_deg")),
            elbow_landmarks=_elbow_landmarks(d.get("elbow_landmarks")),
            thorax=(SensorCalibration.from_dict(d["sensors"]["thorax"])
                    if d["sensors"].get("thorax") else None),
            side=d.get("arm_side"),
            sensor_ids=d.get("sensor_ids"),
        )


def _elbow_landmarks(v: Any) -> dict[str, Any] | None:
    """The calibration file's elbow landmarks, checked (KeyError/ValueError when malformed,
    which read_calibration turns into an InputError naming the file)."""
    if v is None:
        return None
    from .angles import ElbowLandmarks

    if not isinstance(v, dict):
        raise ValueError("elbow_landmarks must be an object")
    ElbowLandmarks.from_dict(v["landmarks"])
    return v


def _carrying(v: Any) -> float | None:
    """The calibration file's carrying angle (deg), checked as the config checks it."""
    if v is None:
        return None
    c = float(v)
    if not (-MAX_CARRYING_DEG <= c <= MAX_CARRYING_DEG):  # also rejects NaN
        raise ValueError(f"carrying_angle_deg {v!r} is not between -{MAX_CARRYING_DEG:g} and "
                         f"{MAX_CARRYING_DEG:g} deg")
    return c


def rotation_between(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(3, 3) the smallest rotation R with R @ u_hat = v_hat (u, v: (3,), any length)."""
    a = np.asarray(u, float) / np.linalg.norm(u)
    b = np.asarray(v, float) / np.linalg.norm(v)
    axis = np.cross(a, b)
    s = np.linalg.norm(axis)
    c = float(np.dot(a, b))
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        # opposite: rotate by pi about any axis perpendicular to a
        perp = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(perp) < 1e-6:
            perp = np.cross(a, [0.0, 1.0, 0.0])
        k = perp / np.linalg.norm(perp)
        return 2.0 * np.outer(k, k) - np.eye(3)
    k = axis / s
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    angle = np.arctan2(s, c)
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * (K @ K)


MIN_STILL_SAMPLES = 10  # the fewest samples a still period's mean and spread are taken over
# deg: a still period whose gravity is this far from what the pose predicts for a sensor is
# more likely held in another pose than strapped that far off the configured mounting
# (strap errors are a few degrees: 4-8 deg on the real DOT session, +-3 in the simulations)
LARGE_TILT_DEG = 30.0


def realigned_away(note: str | None, realigned: dict | None) -> str | None:
    """``note`` (a given calibration's :func:`large_tilt_note`), or None when the trial's
    start re-alignment (``--realign-at-start``; its stats dict) turned both arm sensors'
    tilts anew: then the calibration's tilts are no longer the ones tracked with."""
    if note is None or not realigned or realigned.get("start_s") is None:
        return note
    if all((realigned.get(n) or {}).get("applied") for n in SENSOR_NAMES):
        return None
    return note


def large_tilt_note(cal: Calibration, given: str | None = None) -> str | None:
    """A warning (one line) when the still period's tilt correction of an arm sensor exceeds
    LARGE_TILT_DEG, or None. The calibration takes any difference between the measured
    and the predicted gravity for mounting tilt; that is right for a sensor strapped off its
    configured mounting, wrong when the arm was not in the pose the calibration assumed.
    given: the name of the calibration file when the recording is tracked with one made
    elsewhere (``--calibration``): the warning ``calibrate`` gave then is repeated, since
    tracking with it gives angles tens of degrees off."""
    big = [(n.replace("_", " "), cal.sensor(n).tilt_correction_deg) for n in SENSOR_NAMES
           if cal.sensor(n).tilt_correction_deg > LARGE_TILT_DEG]
    if not big:
        return None
    what = " and ".join(f"the {n} sensor's by {t:.0f} deg" for n, t in big)
    pose = ", ".join(f"{v:g}" for v in np.round(cal.initial_pose_deg, 1))
    if given is not None:
        return (f"the calibration {given} turned {what} (more than {LARGE_TILT_DEG:g} deg) "
                f"to fit its still period in the pose [{pose}] deg: made with another config "
                "(its -c) than this one, or in another pose? Then the angles will be off by "
                "as much; make it again with this recording's config and the pose held "
                "(calibrate -c CONFIG --initial-pose-...). Right only if the sensors really "
                "were strapped that far off their configured mountings")
    return (f"the still period's gravity differs from what the pose [{pose}] deg predicts: "
            f"{what}; the calibration takes this for mounting tilt, right only if the sensor "
            "is strapped that far off its configured mounting. If the arm was held in another "
            "pose, give it (--initial-pose-deg, --initial-pose-from gravity or OPTICAL.csv)")


def still_window(recording: Recording, duration_s: float) -> slice:
    """Sample indices of the still period: the first ``duration_s`` seconds of the overlap."""
    n = int(round(duration_s / recording.dt))
    return slice(0, n)


def calibrate(recording: Recording, config: Config,
              initial_pose_deg: np.ndarray | None = None,
              start_s: float | None = None) -> Calibration:
    """Estimate gyro biases and refine mounting tilt on the still period.

    recording: the two arm sensors on a common time base; config: nominal geometry and
    thresholds; initial_pose_deg: (5,) deg, contract order, the pose held, read in the
    reported (anatomical) frames (default: the config's ``[calibration] initial_pose_deg``,
    taken as the model's); start_s: s on the file's clock, where the still period starts
    (default: the first sample). With a trunk sensor (``[filter] trunk_sensor``) its bias
    and R_T_sensor (from gravity) are calibrated too. Raises :class:`CalibrationError` if
    the period is too short or not still.
    """
    if not isinstance(recording, Recording):
        raise UsageError(f"recording must be an armtrack Recording (armtrack.io.opal."
                         f"read_recording reads a file; armtrack.calibrate takes a path), got "
                         f"{type(recording).__name__}")
    cal = config.calibration
    pose = np.asarray(cal.initial_pose_deg if initial_pose_deg is None else initial_pose_deg,
                      dtype=float).reshape(5)
    if initial_pose_deg is not None:  # given in the reported (anatomical) frames
        from .angles import model_pose_deg

        pose = model_pose_deg(config.arm, pose)
    n_need = int(round(cal.duration_s / recording.dt))
    if n_need < MIN_STILL_SAMPLES:
        raise CalibrationError(
            f"[calibration] duration_s = {cal.duration_s:g} s is {n_need} sample(s) at "
            f"{1.0 / recording.dt:.4g} Hz; the still period needs at least "
            f"{MIN_STILL_SAMPLES} (the paper's is 3 s): raise duration_s", config.source)
    i0 = 0 if start_s is None else int(np.searchsorted(recording.time_s, start_s - 1e-9))
    if len(recording) - i0 < n_need:
        raise CalibrationError(
            f"the recording holds {(len(recording) - i0) * recording.dt:.2f} s from the still "
            f"period's start, shorter than the {cal.duration_s:g} s still period "
            "([calibration] duration_s); record a longer still period or lower duration_s",
            recording.source)
    win = slice(i0, i0 + n_need)
    # a file in g or deg/s: say so, rather than that its still period is not still
    check_units(recording.slice(i0, i0 + n_need))
    from .angles import joint_coordinates_for

    model = ArmModel(config)
    q0 = joint_coordinates_for(model, np.deg2rad(pose))
    zero = np.zeros(model.n_joints)
    predicted = model.measure(q0[None], zero[None], zero[None])[0]  # (12,) at rest
    sensors = {}
    for k, name in enumerate(SENSOR_NAMES):
        s = getattr(recording, name)
        gyro, acc, g_std, a_std, a_mean, a_norm = _still_readings(name, s, win, n_need,
                                                                  recording, cal)
        bias = gyro.mean(axis=0)
        sc: SensorConfig = getattr(config.sensors, name)
        up_pred = predicted[6 * k + 3: 6 * k + 6]  # specific force at rest, sensor frame
        R_corr = rotation_between(a_mean, up_pred)  # R_corr @ measured = predicted
        mounting = sc.R @ R_corr
        tilt = rotation_angle_deg(R_corr)
        mag_mean = None
        if s.mag is not None:
            m = s.mag[win]
            m = m[np.isfinite(m).all(axis=1)]
            if m.shape[0] >= max(10, 0.8 * n_need) and np.linalg.norm(m.mean(axis=0)) > 0.0:
                mag_mean = m.mean(axis=0)
        sensors[name] = SensorCalibration(gyro_bias=bias, mounting=mounting,
                                          tilt_correction_deg=tilt, gyro_std=g_std,
                                          acc_std=a_std, acc_norm=a_norm, mag_mean=mag_mean,
                                          acc_mean=a_mean)
    thorax = None
    if recording.thorax is not None and config.filter.trunk_sensor:
        from .trunk import mounting_from_gravity

        gyro, acc, g_std, a_std, a_mean, a_norm = _still_readings(
            "trunk", recording.thorax, win, n_need, recording, cal)
        given = config.sensors.thorax.R
        anterior = np.array([0.0, 0.0, 1.0]) if given is None else given.T @ [1.0, 0.0, 0.0]
        mounting = mounting_from_gravity(a_mean, anterior)
        tilt = 0.0 if given is None else rotation_angle_deg(mounting @ given.T)
        thorax = SensorCalibration(gyro_bias=gyro.mean(axis=0), mounting=mounting,
                                   tilt_correction_deg=tilt, gyro_std=g_std, acc_std=a_std,
                                   acc_norm=a_norm)
    return Calibration(side=config.arm.side,
                       sensor_ids={n: getattr(recording, n).sensor_id for n in SENSOR_NAMES},
                       upper_arm=sensors["upper_arm"], forearm=sensors["forearm"],
                       initial_pose_deg=tuple(float(v) for v in pose),
                       start_s=float(recording.time_s[win.start]), duration_s=cal.duration_s,
                       n_samples=n_need, source=dict(recording.identity), thorax=thorax,
                       carrying_angle_deg=config.arm.carrying_angle_deg)


def _still_readings(name: str, s, win: slice, n_need: int, recording: Recording, cal):
    """One sensor's still-period readings, checked: (gyro (n, 3) rad/s, acc (n, 3) m/s^2,
    gyro sd (3,), acc sd (3,), mean acc (3,), |mean acc|). Raises CalibrationError."""
    gyro = s.gyro[win]
    acc = s.acc[win]
    valid = np.isfinite(gyro).all(axis=1) & np.isfinite(acc).all(axis=1)
    if valid.sum() < max(10, 0.8 * n_need):
        raise CalibrationError(
            f"{name} sensor has only {int(valid.sum())} of {n_need} samples in the still "
            "period; the calibration needs at least 80 % of them", recording.source)
    gyro = gyro[valid]
    acc = acc[valid]
    g_std = gyro.std(axis=0)
    a_std = acc.std(axis=0)
    a_mean = acc.mean(axis=0)
    a_norm = float(np.linalg.norm(a_mean))
    t_start = float(recording.time_s[win.start])
    where = f"in the still period ({t_start:.2f}-{t_start + cal.duration_s:.2f} s)"
    if g_std.max() > cal.gyro_still_std:
        # deg/s read as rad/s: a large gyro spread while the accelerometers say the sensor
        # was still (a real movement that fast shakes the accelerometers too)
        units = (" (a spread that large while the accelerometer was still suggests a "
                 "gyroscope in deg/s, not rad/s: convert it, x pi/180)"
                 if g_std.max() > 1.0 and a_std.max() <= cal.accel_still_std else "")
        raise CalibrationError(
            f"the {name} sensor moved {where}: gyro spread {np.rad2deg(g_std.max()):.1f} "
            f"deg/s (limit {np.rad2deg(cal.gyro_still_std):.1f} deg/s, "
            "[calibration] gyro_still_std); record a still period, calibrate on another "
            f"recording (--calibration), or raise the limit{units}", recording.source)
    if a_std.max() > cal.accel_still_std:
        raise CalibrationError(
            f"the {name} sensor moved {where}: accelerometer spread {a_std.max():.2f} "
            f"m/s^2 (limit {cal.accel_still_std:g}, [calibration] accel_still_std); "
            "record a still period or calibrate on another recording", recording.source)
    if abs(a_norm - GRAVITY) > cal.gravity_tolerance:
        raise CalibrationError(
            f"the {name} accelerometer reads |acc| = {a_norm:.2f} m/s^2 {where}, expected "
            f"{GRAVITY} +- {cal.gravity_tolerance:g}; check the units (m/s^2, not g) and "
            "that the sensor was still", recording.source)
    return gyro, acc, g_std, a_std, a_mean, a_norm


UNITS_G_MAX = 3.0  # m/s^2: a moving arm's median |acc| is ~g; below this the file is in g
UNITS_GYRO_MAX = 35.0  # rad/s (2000 deg/s, the range of common IMUs): beyond, deg/s


def check_units(recording: Recording) -> None:
    """Refuse a recording whose accelerometers read in g or gyroscopes in deg/s.

    For recordings tracked with another recording's calibration, whose still period (where
    |acc| is checked) is not this one's. The median |acc| of each arm sensor must be above
    UNITS_G_MAX (in g it is ~1), and the 99th percentile of |gyro| below UNITS_GYRO_MAX (in
    deg/s any real movement exceeds it). Raises :class:`InputError` naming the sensor.
    """
    for name in SENSOR_NAMES:
        s = getattr(recording, name)
        ok = np.isfinite(s.acc).all(axis=1) & np.isfinite(s.gyro).all(axis=1)
        if not ok.any():
            continue
        a = float(np.median(np.linalg.norm(s.acc[ok], axis=1)))
        if a < UNITS_G_MAX:
            raise InputError(f"the {name} accelerometer reads a median |acc| of {a:.2f}, "
                             f"expected about {GRAVITY} m/s^2: the file seems to be in g; "
                             "convert it to m/s^2 (x 9.80665)", recording.source)
        w = float(np.percentile(np.linalg.norm(s.gyro[ok], axis=1), 99))
        if w > UNITS_GYRO_MAX:
            raise InputError(f"the {name} gyroscope reads |gyro| up to {w:.0f} (99th "
                             f"percentile), beyond the {UNITS_GYRO_MAX:g} rad/s (2000 deg/s) "
                             "of a real sensor: the file seems to be in deg/s; convert it to "
                             "rad/s (x pi/180)", recording.source)


# --------------------------------------------------------------------------- dead channels

# A dead or broken axis (a gyroscope that reads all zeros, an accelerometer axis stuck at one
# value) gives angles tens of degrees wrong and no other sign. A live axis never holds one
# value over seconds: its noise alone changes it by several counts. The finest counts of
# common IMUs: gyroscope +-125 deg/s at 16 bit, 0.0038 deg/s = 6.7e-5 rad/s (+-2000 deg/s,
# an Opal's range: 1.1e-3 rad/s); accelerometer +-2 g at 16 bit, 6.0e-4 m/s^2 (+-16 g:
# 4.8e-3 m/s^2). An axis whose peak-to-peak over the whole recording stays below a sixth of
# those never changed by one count of any of them: constant. (An export whose cross-axis
# calibration mixes the other axes into a dead one is not caught: it is no longer constant.)
CONSTANT_SPAN = {"gyro": 1e-5, "acc": 1e-4}  # rad/s, m/s^2
# movement on the other channels: a peak-to-peak no still sensor's noise reaches (the paper's
# gyroscope noise, sd 0.032 rad/s, spans ~0.35 rad/s over a day of samples, +-5.5 sd; its
# accelerometer's, sd 0.1 m/s^2, ~1.1 m/s^2), which an arm's movement exceeds
MOVING_SPAN = {"gyro": 1.0, "acc": 2.0}  # rad/s, m/s^2
_CHANNELS = (("gyro", "gyroscope", "rad/s"), ("acc", "accelerometer", "m/s^2"))


def axis_ranges(recording: Recording) -> dict[str, dict[str, Any]]:
    """Per arm sensor: its "label", "sensor_id", and per channel ("acc", "gyro") the (min,
    max) of each axis over its finite samples ((3,) each; +inf, -inf for an axis without
    one), the input of :func:`constant_axes_note`. :meth:`armtrack.io.opal.RecordingStream.
    axis_ranges` gives the same for a file, from the check that reads every sample."""
    out: dict[str, dict[str, Any]] = {}
    for name in SENSOR_NAMES:
        s = getattr(recording, name)
        out[name] = {"label": s.label, "sensor_id": s.sensor_id}
        for kind in ("acc", "gyro"):
            x = np.asarray(getattr(s, kind), dtype=float).reshape(-1, 3)
            ok = np.isfinite(x)
            out[name][kind] = (np.where(ok, x, np.inf).min(axis=0, initial=np.inf),
                               np.where(ok, x, -np.inf).max(axis=0, initial=-np.inf))
    return out


def _axes_text(axes: list[int]) -> str:
    names = ["xyz"[i] for i in axes]
    return (names[0] + " axis" if len(names) == 1
            else ", ".join(names[:-1]) + f" and {names[-1]} axes")


def constant_axes_note(ranges: dict[str, dict[str, Any]], duration_s: float, config: Config,
                       source: str | None = None, noise_free_simulation: bool = False
                       ) -> str | None:
    """Refuse, or warn of, an arm sensor's gyroscope or accelerometer axis that is constant
    over the whole recording (peak-to-peak below :data:`CONSTANT_SPAN`).

    ranges: :func:`axis_ranges`; duration_s: s, the recording's length. Raises
    :class:`InputError` (naming the sensor, channel and axes) when the recording is longer
    than the still period (``[calibration] duration_s``) and another channel moves (a
    peak-to-peak of :data:`MOVING_SPAN`): over seconds of movement a constant axis is never
    real data, and tracking would give wrong angles without a sign. Otherwise (a recording
    all still, such as a static trial for ``calibrate``, or no longer than its still period)
    returns a one-line warning (no file name) instead: a still recording cannot tell a dead
    axis from an idealised one (a noise-free simulation), and its calibration is still
    usable. None when no axis is constant, or for a ``noise_free_simulation`` (``armtrack
    simulate --no-noise``, marked in the file): without noise an axis that does not move
    reads one value exactly there (a planar elbow movement's other gyroscope axes, a
    segment held still), and that is no dead channel.
    """
    if noise_free_simulation:
        return None
    dead: list[str] = []
    constant: set[tuple[str, str, int]] = set()
    for name in SENSOR_NAMES:
        r = ranges[name]
        for kind, what, unit in _CHANNELS:
            lo, hi = (np.asarray(v, dtype=float) for v in r[kind])
            axes = [i for i in range(3) if lo[i] <= hi[i] and hi[i] - lo[i] < CONSTANT_SPAN[kind]]
            if not axes:
                continue
            constant |= {(name, kind, i) for i in axes}
            values = ", ".join(f"{'xyz'[i]} = {lo[i]:.6g}" for i in axes)
            spread = max(float(hi[i] - lo[i]) for i in axes)
            dead.append(f"the {name.replace('_', '-')} {what} ('{r['label']}', "
                        f"{r['sensor_id']}) is constant on its {_axes_text(axes)} ({values} "
                        f"{unit}, peak-to-peak {spread:.2g})")
    if not dead:
        return None
    moving = []
    for name in SENSOR_NAMES:
        for kind, what, unit in _CHANNELS:
            lo, hi = (np.asarray(v, dtype=float) for v in ranges[name][kind])
            for i in range(3):
                span = float(hi[i] - lo[i]) if lo[i] <= hi[i] else 0.0
                if (name, kind, i) not in constant and span >= MOVING_SPAN[kind]:
                    moving.append((span / MOVING_SPAN[kind], f"the {name.replace('_', '-')} "
                                   f"{what}'s {'xyz'[i]} axis spans {span:.2f} {unit}"))
    text = "; ".join(dead)
    still_s = config.calibration.duration_s
    # The choice: an error where the arm moves, because over seconds of movement a constant
    # axis is never real data and tracking would give wrong angles with exit 0 (a cron job
    # would never know). A warning where nothing moves, because a static trial for
    # `calibrate` must still calibrate, and a still recording cannot tell a dead axis from
    # an idealised, noise-free one; the warning names it before anyone tracks movement with it.
    if moving and duration_s > still_s:
        most = max(moving)[1]
        raise InputError(f"{text} over all {duration_s:.1f} s, while the arm moves ({most}): "
                         "a dead or broken channel (a live axis is never constant over "
                         "seconds: its noise alone changes it by a count or more), and the "
                         "angles would be wrong: check the sensor and its export (export the "
                         "file again; if the sensor's axis is dead, record with another "
                         "sensor)", source)
    why = ("the recording shows no movement" if not moving else
           f"the recording is no longer than its {still_s:g} s still period")
    return (f"{text}: a dead or broken channel? {why}, so it is not refused (a still trial "
            "calibrates as it is); check the sensor and its export before tracking movement "
            "with it")


def estimate_pose_from_gravity(recording: Recording, config: Config,
                               default_deg: np.ndarray | None = None,
                               window_s: float = 0.25) -> tuple[np.ndarray, str]:
    """The still pose that gravity can tell, from the first ``window_s`` seconds.

    Each accelerometer gives its sensor's tilt (two angles each); the heading of the whole
    arm about the vertical is invisible to gravity, so the solution is the pose nearest the
    default_deg (5,) deg (the config's initial pose) along that direction; window_s: s.
    Returns (pose_deg, note): pose_deg (5,) deg, contract order, the model's frames (no
    ``[arm] anatomical_*`` applied); the note says what was left to the defaults.
    """
    n = max(2, int(round(window_s / recording.dt)))
    meas = []
    for name in SENSOR_NAMES:
        acc = getattr(recording, name).acc[:n]
        acc = acc[np.isfinite(acc).all(axis=1)]
        if acc.shape[0] < 2:
            raise CalibrationError(f"no {name} accelerometer samples in the first {window_s:g} s "
                                   "to estimate the pose from gravity", recording.source)
        meas.append(acc.mean(axis=0))
    return gravity_pose(config, np.array(meas), default_deg)


# A direction of the five angles is taken as determined by gravity when a 10 deg turn along
# it moves the two gravity directions by at least 2 deg (0.035 rad, what the mounting
# tolerance and the accelerometers' bias leave); the others stay at the default pose.
GRAVITY_SV_MIN = 0.035 / np.deg2rad(10.0)
_ANGLE_NAMES = ("flexion", "abduction", "rotation", "elbow", "pronation")


def gravity_pose(config: Config, acc: np.ndarray,
                 default_deg: np.ndarray | None = None) -> tuple[np.ndarray, str]:
    """The pose whose gravity directions match ``acc`` (2, 3) (upper-arm and forearm mean
    specific force, m/s^2, sensor frames), nearest ``default_deg`` (5,) deg (default: the
    config's initial pose) in what gravity does not see. Returns (pose_deg (5,) deg, note),
    as :func:`estimate_pose_from_gravity`.

    Gravity never sees the heading of the whole arm about the vertical; it sees less where
    two joint axes are near vertical: with the arm hanging and the elbow straight, shoulder
    rotation and pronation are both turns about the vertical. Directions of the angles that
    gravity determines too weakly (:data:`GRAVITY_SV_MIN`, from the Jacobian's singular
    values at the first solution) are held at the default and the pose is solved again, so
    noise or a mounting error of a degree cannot turn them by tens of degrees.
    """
    from scipy.optimize import least_squares

    from .angles import contract_angles, joint_coordinates_for

    # a carrying joint at its zero is the chain without it: solve for the five angles
    config = config.replace(arm=replace(config.arm, carrying_joint=False))
    default = np.asarray(config.calibration.initial_pose_deg if default_deg is None
                         else default_deg, dtype=float)
    meas = [a / np.linalg.norm(a) for a in np.asarray(acc, dtype=float)]
    model = ArmModel(config)
    zero = np.zeros((1, model.n_joints))
    prior_w = 0.05  # weak: it only fixes what gravity leaves free
    q_default = joint_coordinates_for(model, np.deg2rad(default))

    def solve(held: np.ndarray):
        """Least squares with the directions ``held`` (k, 5) tied to the default."""
        def resid(q: np.ndarray) -> np.ndarray:
            z = model.measure(q[None], zero, zero)[0]
            r = []
            for k in range(2):
                f = z[6 * k + 3: 6 * k + 6]
                r.append(f / np.linalg.norm(f) - meas[k])
            r.append(prior_w * (q - q_default))
            r.append(10.0 * (held @ (q - q_default)))
            return np.concatenate(r)

        f = config.filter
        lo = np.deg2rad(np.asarray(f.rom_min_deg, dtype=float)) - 1e-6
        hi = np.deg2rad(np.asarray(f.rom_max_deg, dtype=float)) + 1e-6
        q0 = np.clip(q_default, lo + 1e-6, hi - 1e-6)
        best = None
        for start in (q0, np.clip(q0 + np.deg2rad([0, 0, 0, 60, 0]), lo + 1e-6, hi - 1e-6)):
            sol = least_squares(resid, start, bounds=(lo, hi), xtol=1e-12, ftol=1e-12)
            if best is None or sol.cost < best.cost:
                best = sol
        return best

    sol = solve(np.zeros((0, 5)))
    _, sv, vt = np.linalg.svd(sol.jac[:6])  # (6, 5): the two gravity directions
    held = vt[sv < GRAVITY_SV_MIN]  # orthonormal rows: what gravity leaves undetermined
    if held.shape[0] > 1:  # more than the heading: solve again with those held
        sol = solve(held)
        _, sv, vt = np.linalg.svd(sol.jac[:6])
        held = vt[sv < GRAVITY_SV_MIN]
    ang, _ = contract_angles(*model.segment_rotations_batch(sol.x[None]), model.side,
                             near=sol.x[None, 0:3])
    # an angle is left to the default when most of it lies in the held directions
    share = np.linalg.norm(held, axis=0) if held.size else np.zeros(5)
    left = [_ANGLE_NAMES[i] for i in range(5) if share[i] > 0.5]
    k = 5 - held.shape[0]
    if held.shape[0] <= 1:
        what = "the heading of the arm about the vertical"
        if left:
            what += f" (mostly {' and '.join(left)})"
        note = f"gravity fixes {k} of the 5 angles; {what} is left at the default pose"
    else:
        names = (", ".join(left[:-1]) + " and " + left[-1]) if len(left) > 1 else \
            (left[0] if left else "a mix of the angles")
        note = (f"gravity fixes {k} of the 5 angles at this pose; {names} (turns about the "
                f"vertical here) {'are' if len(left) > 1 else 'is'} left at the default pose")
    return np.degrees(ang[0]), note


def with_anatomical_offsets(calibration: Calibration, config: Config,
                            reference_pose_deg: np.ndarray, source: str | None = None
                            ) -> Calibration:
    """The calibration with the model -> anatomical frame rotations of a static trial.

    reference_pose_deg: (5,) deg, the reference's (e.g. optical, landmark frames) angles over
    the calibration's still period, in which the model holds ``calibration.initial_pose_deg``.
    C_H, C_F are then the rotations that make the model's segment orientations at that pose
    read as the reference (:func:`armtrack.angles.anatomical_offsets`); ``track`` reports
    every later sample through them.
    """
    from .angles import anatomical_offsets, joint_coordinates_for

    cfg = replace(calibration, anatomical=None).apply_to_config(config)
    model = ArmModel(cfg)
    q0 = joint_coordinates_for(model, np.deg2rad(np.asarray(calibration.initial_pose_deg)))
    R_TH, R_HF = model.segment_rotations_batch(q0[None])
    C_H, C_F = anatomical_offsets(R_TH[0], R_HF[0], np.deg2rad(reference_pose_deg), model.side)
    return replace(calibration, anatomical={
        "humerus": C_H.tolist(), "forearm": C_F.tolist(),
        "humerus_angle_deg": rotation_angle_deg(C_H),
        "forearm_angle_deg": rotation_angle_deg(C_F),
        "reference_pose_deg": [float(v) for v in reference_pose_deg],
        "model_pose_deg": [float(v) for v in calibration.initial_pose_deg],
        "source": source})


def with_elbow_landmarks(calibration: Calibration, static_mm: dict[str, np.ndarray],
                         centre_mm: np.ndarray, side: str, info: dict[str, Any]
                         ) -> Calibration:
    """The calibration with the forearm landmarks of its static trial.

    static_mm: landmark role -> (3,) mm, the static trial's landmarks (the trial whose still
    period the calibration holds); centre_mm: (3,) mm, the elbow's rotation centre there
    (:func:`armtrack.optical.elbow_centre`); info: what to record with them (sources, fit
    quality). The landmarks are expressed in the static trial's own ISB humerus and forearm
    frames, the frames the config's mountings are given in (the model's H and F there).
    """
    from .optical import elbow_landmarks, segment_frames

    fr = segment_frames({k: np.asarray(v, float)[None] for k, v in static_mm.items()}, side)
    H0, F0 = fr.humerus[0], fr.forearm[0]
    if not (np.all(np.isfinite(H0)) and np.all(np.isfinite(F0))):
        raise CalibrationError("the static trial's landmarks (GHJC, EL, EM, US, RS) do not "
                               "give a humerus and a forearm frame; check the markers "
                               "(--markers)")
    lm = elbow_landmarks(static_mm, centre_mm, H0, F0)
    e = 0.5 * (np.asarray(static_mm["EL"], float) + np.asarray(static_mm["EM"], float))
    return replace(calibration, elbow_landmarks={
        "landmarks": lm.to_dict(),
        "centre_from_epicondyles_H_mm": (H0.T @ (np.asarray(centre_mm, float) - e)).tolist(),
        **info})


class StillFinder:
    """The first still period in a stream of blocks: where ``calibrate`` could calibrate.

    Feed blocks in time order with :meth:`add`; it returns the index of the first sample of
    the first window of ``n_need`` samples in which every sensor passes the still tests of
    :func:`calibrate` (each gyro axis' sd under ``gyro_still_std``, each accelerometer axis'
    under ``accel_still_std``, the mean |acc| within ``gravity_tolerance`` of 9.81 m/s^2, no
    missing sample), or None while there is none yet. A window that does not open the
    recording must also have been preceded by ``guard`` samples of the same stillness (the
    window ``guard`` samples earlier passes too), so that the last slow moments of a
    movement, which the thresholds tolerate, stay out of it.

    blocks: (n, 6 k) readings, k sensors of 6 columns each (gyro rad/s, then acc m/s^2,
    sensor frames): the arm sensors' (n, 12), with the trunk sensor's appended when it
    must be still too.
    """

    def __init__(self, n_need: int, config: Config, guard: int = 0):
        self.n_need = max(2, int(n_need))
        self.guard = max(0, int(guard))
        self.cal = config.calibration
        self.history: np.ndarray | None = None  # the last n_need - 1 rows seen
        self.passed = np.zeros(0, dtype=bool)  # the last ``guard`` windows' verdicts
        self.seen = 0  # rows fed so far
        self.found: int | None = None

    def add(self, block: np.ndarray) -> int | None:
        """Feed the next block (n, 6 k); the still period's first sample (index counted
        from the first block's first row) once found, else None."""
        from .windows import trailing_window_stats

        if self.found is not None:
            return self.found
        block = np.asarray(block, dtype=float)
        buf = block if self.history is None else np.vstack([self.history, block])
        first = self.seen - (buf.shape[0] - block.shape[0])  # absolute index of buf's row 0
        mean, sd, complete = trailing_window_stats(buf, self.n_need)  # window k: rows k..
        ok = complete.copy()
        for s in range(buf.shape[1] // 6):
            g, a = slice(6 * s, 6 * s + 3), slice(6 * s + 3, 6 * s + 6)
            ok &= (sd[:, g] < self.cal.gyro_still_std).all(axis=1)
            ok &= (sd[:, a] < self.cal.accel_still_std).all(axis=1)
            ok &= np.abs(np.linalg.norm(mean[:, a], axis=1) - GRAVITY) <= self.cal.gravity_tolerance
        if ok.size:
            flags = np.r_[self.passed, ok]  # flags[j]: the window starting at first - P + j
            P = self.passed.size
            start = first + np.arange(ok.size)  # absolute starts of this block's windows
            earlier = np.arange(ok.size) + P - self.guard  # index in flags of start - guard
            settled = np.where(earlier >= 0, flags[np.maximum(earlier, 0)], False)
            good = ok & ((start == 0) | settled) if self.guard else ok
            hit = np.flatnonzero(good)
            if hit.size:
                self.found = int(start[hit[0]])
            self.passed = flags[max(0, flags.size - self.guard):] if self.guard else self.passed
        self.seen += block.shape[0]
        self.history = buf[max(0, buf.shape[0] - (self.n_need - 1)):]
        return self.found


def find_still_start(blocks, n_need: int, config: Config, guard: int = 0) -> int | None:
    """Index of the first sample of the first still period in ``blocks`` (an iterable of
    (n, 6 k) arrays in time order, see :class:`StillFinder`), or None if there is none."""
    finder = StillFinder(n_need, config, guard)
    for b in blocks:
        if finder.add(b) is not None:
            return finder.found
    return None
