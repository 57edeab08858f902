"""Configuration: frozen dataclasses, defaults, validation.

The contract (``CONTRACT.md`` section 3) fixes the schema. A user's file may
give only some keys; the rest come from :func:`default_dict` for the arm side
the user chose (labels, sensor positions and mountings differ between the right
and the left arm). Reading TOML files is :mod:`armtrack.io.configfile`'s job;
this module only turns nested dicts into validated objects.

Keys beyond the contract (all optional, documented in the README):
``[arm]``: ``elbow_axis``, ``pronation_axis``, ``carrying_angle_deg``, ``carrying_joint``,
``anatomical_humerus``, ``anatomical_forearm``;
``[filter]``: ``initial_angle_sd_deg``, ``initial_rate_sd_deg_s``,
``initial_accel_sd_deg_s2``, ``gate_sigma``, ``gyro_bias_states``, ``bias_walk_var``,
``initial_bias_sd_deg_s``, ``mounting_states``, ``mounting_sd_deg``, ``rom_limits``,
``rom_min_deg``, ``rom_max_deg``, ``rest_detection``,
``rest_window_s``,
``use_magnetometer``,
``mag_noise_var``, ``mag_gate_sigma``, ``mag_norm_tolerance``,
``mag_disturbed_max_fraction``, ``mag_dip_tolerance_deg``, ``carrying_process_noise_var``,
``carrying_sd_deg``, ``carrying_limit_deg``, ``trunk_sensor``;
``[sensors.thorax]``: ``label``, ``mounting``, ``upright``;
``[calibration]``: ``gyro_still_std``, ``accel_still_std``, ``gravity_tolerance``,
``self_calibration``, ``self_calibration_s``, ``accel_bias``.
"""

from __future__ import annotations

import copy
import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from .errors import ConfigError

ANGLE_COLUMNS = (
    "shoulder_flexion_deg",
    "shoulder_abduction_deg",
    "shoulder_rotation_deg",
    "elbow_flexion_deg",
    "forearm_pronation_deg",
)
N_ANGLES = 5
GRAVITY = 9.81  # m/s^2, magnitude; gravity points along -y of the thorax frame
MAX_CARRYING_DEG = 30.0  # |[arm] carrying_angle_deg| allowed (adults show about 10-15)
CARRYING_JOINT = 4  # index of the carrying joint in a six-joint chain (before pronation)

_RIGHT_MOUNT = [[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
_LEFT_MOUNT = [[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]


_IDENTITY = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


def default_dict(side: str = "right") -> dict[str, Any]:
    """The built-in defaults for one arm side, as the nested dict a TOML file would give.

    ``configs/default.toml`` and ``configs/left.toml`` spell out the same values
    (a test checks that they agree).
    """
    s = 1.0 if side == "right" else -1.0
    name = "Right" if side == "right" else "Left"
    mount = _RIGHT_MOUNT if side == "right" else _LEFT_MOUNT
    return {
        "arm": {"side": side, "upper_arm_length": 0.30, "forearm_length": 0.26,
                "elbow_axis": [0.0, 0.0, 1.0], "pronation_axis": [0.0, s, 0.0],
                "carrying_angle_deg": 0.0, "carrying_joint": False,
                "anatomical_humerus": [list(r) for r in _IDENTITY],
                "anatomical_forearm": [list(r) for r in _IDENTITY]},
        "sensors": {
            "upper_arm": {
                "label": f"{name} Upper Arm",
                "position": [0.0, -0.15, s * 0.045],
                "mounting": copy.deepcopy(mount),
            },
            "forearm": {
                "label": f"{name} Wrist",
                "position": [0.0, -0.234, s * 0.03],
                "mounting": copy.deepcopy(mount),
            },
            "thorax": {
                "label": "Sternum",
                "mounting": "gravity",
                "upright": "calibration",
            },
        },
        "filter": {
            "process_noise_var": 1.0,
            "gyro_noise_var": 0.001,
            "accel_noise_var": 0.01,
            "alpha": 1.0,
            "initial_angle_sd_deg": 2.0,
            "initial_rate_sd_deg_s": 5.0,
            "initial_accel_sd_deg_s2": 50.0,
            "gate_sigma": 2.0,
            "gyro_bias_states": True,
            "bias_walk_var": 1e-8,
            "initial_bias_sd_deg_s": 0.0,
            "mounting_states": False,
            "mounting_sd_deg": 3.0,
            "carrying_process_noise_var": 0.03,
            "carrying_sd_deg": 3.0,
            "carrying_limit_deg": 8.0,
            "rom_limits": True,
            "rom_min_deg": [-60.0, -40.0, -90.0, -10.0, -180.0],
            "rom_max_deg": [180.0, 180.0, 100.0, 160.0, 180.0],
            "rest_detection": True,
            "rest_window_s": 0.4,
            "use_magnetometer": True,
            "mag_noise_var": 0.002,
            "mag_gate_sigma": 3.0,
            "mag_norm_tolerance": 0.15,
            "mag_disturbed_max_fraction": 0.2,
            "mag_dip_tolerance_deg": 5.0,
            "trunk_sensor": True,
        },
        "calibration": {
            "duration_s": 3.0,
            "initial_pose_deg": [0.0, 0.0, 0.0, 0.0, 0.0],
            "gyro_still_std": 0.1,
            "accel_still_std": 0.5,
            "gravity_tolerance": 0.6,
            "self_calibration": "auto",
            "self_calibration_s": 30.0,
            "accel_bias": "auto",
        },
    }


@dataclass(frozen=True)
class ArmConfig:
    side: str  # "right" | "left"
    upper_arm_length: float  # m, shoulder centre -> elbow centre
    forearm_length: float  # m, elbow centre -> wrist centre
    elbow_axis: tuple[float, float, float] = (0.0, 0.0, 1.0)  # unit, in H: flexion is +
    # unit, in F: pronation is +; this default is the right arm's (the left's is (0, -1, 0),
    # which config_from_dict sets from the side)
    pronation_axis: tuple[float, float, float] = (0.0, 1.0, 0.0)
    # deg, fixed valgus of the forearm between the elbow and the pronation joint: the forearm
    # frame is turned by Rx(-sign * carrying) about the elbow joint frame's x (H's x at zero
    # elbow flexion; an optical reference's
    # elbow_carrying_deg column reads -carrying_angle_deg)
    carrying_angle_deg: float = 0.0
    # a third elbow degree of freedom: the carrying angle becomes a filter joint (varus-valgus
    # about the same axis, zero at carrying_angle_deg), joint order flexion, abduction,
    # rotation, elbow flexion, carrying, pronation
    carrying_joint: bool = False
    # fixed rotations from the model's segment frames to the anatomical (landmark) frames the
    # angles are reported in: R_H_anatomical = R_H C_H, R_F_anatomical = R_F C_F (identity:
    # report in the model's frames)
    anatomical_humerus: tuple[tuple[float, float, float], ...] = _IDENTITY
    anatomical_forearm: tuple[tuple[float, float, float], ...] = _IDENTITY

    @property
    def sign(self) -> float:
        """+1 for the right arm, -1 for the left (the mirror of the contract)."""
        return 1.0 if self.side == "right" else -1.0

    @property
    def n_joints(self) -> int:
        """5, or 6 with the carrying joint."""
        return 6 if self.carrying_joint else 5

    @property
    def angle_joints(self) -> tuple[int, ...]:
        """Index of the joint coordinate of each contract angle (contract order)."""
        if not self.carrying_joint:
            return (0, 1, 2, 3, 4)
        return tuple(i for i in range(6) if i != CARRYING_JOINT)

    @property
    def contract_axes(self) -> bool:
        """True when the elbow and pronation axes are the contract's (H z, F +-y) and the
        carrying angle is 0: the joint coordinates are then the contract's angles."""
        return (self.carrying_angle_deg == 0.0 and not self.carrying_joint
                and np.allclose(self.elbow_axis, (0.0, 0.0, 1.0), atol=0, rtol=0)
                and np.allclose(self.pronation_axis, (0.0, self.sign, 0.0), atol=0, rtol=0))


@dataclass(frozen=True)
class SensorConfig:
    label: str
    position: tuple[float, float, float]  # m, in the segment frame (H or F)
    mounting: tuple[tuple[float, float, float], ...]  # R_segment_sensor, row by row

    @property
    def R(self) -> np.ndarray:
        """(3, 3) R_segment_sensor: v_segment = R @ v_sensor."""
        return np.array(self.mounting, dtype=float)

    @property
    def p(self) -> np.ndarray:
        """(3,) m, sensor position in its segment frame."""
        return np.array(self.position, dtype=float)


@dataclass(frozen=True)
class TrunkSensorConfig:
    """The optional trunk (sternum) sensor: when the file has a sensor with this label and
    ``[filter] trunk_sensor`` is on, the thorax is tracked as a moving frame."""

    label: str
    mounting: tuple[tuple[float, float, float], ...] | None  # R_T_sensor, or None = from
    # the still period's gravity, sensor z (out of the skin) taken as anterior
    # where the thorax is upright: "calibration" (its still period: a recording tracked with
    # another one's calibration starts with the lean it has then) or "recording" (each
    # recording's first 0.5 s, for a sensor strapped on again since the calibration)
    upright: str = "calibration"

    @property
    def R(self) -> np.ndarray | None:
        """(3, 3) R_T_sensor: v_T = R @ v_sensor; None: taken from the still period's gravity."""
        return None if self.mounting is None else np.array(self.mounting, dtype=float)


@dataclass(frozen=True)
class SensorsConfig:
    upper_arm: SensorConfig
    forearm: SensorConfig
    thorax: TrunkSensorConfig = TrunkSensorConfig("Sternum", None)


@dataclass(frozen=True)
class FilterConfig:
    process_noise_var: float  # (rad/s^2)^2, drives the joint angular accelerations
    gyro_noise_var: float  # (rad/s)^2
    accel_noise_var: float  # (m/s^2)^2
    alpha: float  # AR(1) coefficient of the angular accelerations, 0..1
    initial_angle_sd_deg: float  # one sigma of the initial angles
    initial_rate_sd_deg_s: float  # one sigma of the initial angular rates
    initial_accel_sd_deg_s2: float  # one sigma of the initial angular accelerations
    gate_sigma: float  # robust update: inflate R for residuals beyond this many sigma (0 = off)
    gyro_bias_states: bool  # estimate both gyros' residual biases as random-walk states
    bias_walk_var: float  # (rad/s)^2 per s, random walk of the gyro biases
    initial_bias_sd_deg_s: float  # one sigma of the residual bias after calibration (0 = from
    # the calibration's own statistics: gyro noise sd / sqrt(still samples))
    mounting_states: bool  # estimate each sensor's residual mounting rotation from movement
    mounting_sd_deg: float  # one sigma of the residual mounting rotation about each axis
    rom_limits: bool  # hold the angles inside the physiological range of motion (hard: the
    # estimate is projected back inside, armtrack.ukf._rom_update)
    rom_min_deg: tuple[float, float, float, float, float]  # contract order, deg
    rom_max_deg: tuple[float, float, float, float, float]
    rest_detection: bool  # zero-rate updates wherever both sensors are detected at rest
    rest_window_s: float  # s, trailing window of the rest detector
    use_magnetometer: bool  # bound heading drift with the magnetometers where the file has them
    mag_noise_var: float  # variance of the field direction, in units of the still-period
    # field (unitless: 0.002 = a sd of ~2.6 deg), noise plus indoor disturbance
    mag_gate_sigma: float  # robust update of the magnetometer rows (0 = off)
    mag_norm_tolerance: float  # fraction: samples whose |m| differs more from the still
    # period's are taken as disturbed and left out
    # the magnetometers are left out of a recording in which more than this fraction of
    # either sensor's readings fail the norm test (an inhomogeneous field; 1 = no check)
    mag_disturbed_max_fraction: float = 0.2
    # deg: ... or in which either sensor's dip (the angle between the field and gravity,
    # the median over its quasi-static samples) differs from the still period's by more than
    # this (a field that turned without changing its magnitude; 0 = no check)
    mag_dip_tolerance_deg: float = 5.0
    trunk_sensor: bool = True  # track the thorax as a moving frame with [sensors.thorax]
    # when the recording has that sensor (see armtrack.trunk)
    # with [arm] carrying_joint: (rad/s^2)^2 driving the carrying joint's acceleration (the
    # other joints get process_noise_var), and the one sigma of its initial angle, deg
    carrying_process_noise_var: float = 0.03
    carrying_sd_deg: float = 3.0
    carrying_limit_deg: float = 8.0  # deg, its range either side of zero (with rom_limits)


@dataclass(frozen=True)
class CalibrationConfig:
    duration_s: float  # still period at the start, s
    initial_pose_deg: tuple[float, float, float, float, float]  # contract order
    gyro_still_std: float  # rad/s, largest gyro std per axis accepted as still
    accel_still_std: float  # m/s^2, largest accelerometer std per axis accepted as still
    gravity_tolerance: float  # m/s^2, largest | |acc| - 9.81 | accepted
    # long-axis mounting estimated from the recording's movement before tracking:
    # "auto" (when the calibration is the recording's own still period), "on", "off"
    self_calibration: str = "auto"
    self_calibration_s: float = 30.0  # s of the recording's start the estimate looks at
    # accelerometer biases from the recording's rests in different orientations (a sphere
    # fit, armtrack.accbias) before tracking: "auto" (where the rests determine them), "off"
    accel_bias: str = "auto"


@dataclass(frozen=True)
class Config:
    arm: ArmConfig
    sensors: SensorsConfig
    filter: FilterConfig
    calibration: CalibrationConfig
    source: str = "<defaults>"  # where the values came from, for messages

    def to_dict(self) -> dict[str, Any]:
        """Nested plain dict (TOML/JSON-able) of every value, without ``source``."""
        d = asdict(self)
        d.pop("source")
        for k in ("anatomical_humerus", "anatomical_forearm"):
            d["arm"][k] = [list(r) for r in d["arm"][k]]
        for s in ("upper_arm", "forearm"):
            d["sensors"][s]["position"] = list(d["sensors"][s]["position"])
            d["sensors"][s]["mounting"] = [list(r) for r in d["sensors"][s]["mounting"]]
        tm = d["sensors"]["thorax"]["mounting"]
        d["sensors"]["thorax"]["mounting"] = "gravity" if tm is None else [list(r) for r in tm]
        d["calibration"]["initial_pose_deg"] = list(d["calibration"]["initial_pose_deg"])
        return d

    @property
    def trunk_label(self) -> str | None:
        """The trunk sensor's label to read, or None when ``[filter] trunk_sensor`` is off."""
        return self.sensors.thorax.label if self.filter.trunk_sensor else None

    def replace(self, **sections: Any) -> Config:
        """A copy with sections replaced, checked as a TOML file's values are.

        Each of ``arm``, ``sensors``, ``filter``, ``calibration`` may be a whole section
        (e.g. ``dataclasses.replace(cfg.filter, smooth=...)``) or a dict of the keys to
        change, as in the TOML file (``cfg.replace(filter={"process_noise_var": 10})``,
        ``sensors={"forearm": {"position": [0, -0.2, 0.03]}}``). Raises
        :class:`ConfigError` naming the key, as :func:`config_from_dict` does, also for a
        changed ``arm.side`` that keeps the other arm's built-in geometry (start from
        ``default_config(side)`` instead)."""
        from dataclasses import fields, replace

        names = [f.name for f in fields(self)]
        unknown = [k for k in sections if k not in names]
        if unknown:
            raise ConfigError(f"unknown section(s) {', '.join(map(repr, unknown))} (known: "
                              f"{', '.join(names)})", self.source)
        whole = {k: v for k, v in sections.items() if not isinstance(v, dict)}
        try:
            d = replace(self, **whole).to_dict()
        except (TypeError, ValueError) as exc:  # not a section of the right kind
            raise ConfigError(f"Config.replace: {exc}", self.source) from None
        for k, v in sections.items():
            if isinstance(v, dict) and k != "source":
                d[k] = _merge(d[k], v, k, self.source)
        return checked_config(d, sections.get("source", self.source), self.arm.side)


def _merge(base: dict, user: dict, path: str, source: str) -> dict:
    """Recursively merge ``user`` over ``base``; unknown keys are errors naming the key path."""
    out = copy.deepcopy(base)
    for key, value in user.items():
        key_path = f"{path}.{key}" if path else key
        if key not in base:
            known = ", ".join(sorted(base))
            raise ConfigError(
                f"unknown key '{key_path}' (known keys here: {known}); remove or rename it",
                source,
            )
        if isinstance(base[key], dict):
            if not isinstance(value, dict):
                raise ConfigError(
                    f"'{key_path}' must be a table ([{key_path}]), got {type(value).__name__}",
                    source,
                )
            out[key] = _merge(base[key], value, key_path, source)
        else:
            out[key] = value
    return out


def _number(d: dict, key: str, path: str, source: str, *, positive: bool = False,
            lo: float | None = None, hi: float | None = None, nonneg: bool = False) -> float:
    v = d[key]
    key_path = f"{path}.{key}"
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ConfigError(f"'{key_path}' must be a number, got {v!r}", source)
    v = float(v)
    if not math.isfinite(v):
        raise ConfigError(f"'{key_path}' must be finite, got {v!r}", source)
    if positive and v <= 0:
        raise ConfigError(f"'{key_path}' must be > 0, got {v!r}", source)
    if nonneg and v < 0:
        raise ConfigError(f"'{key_path}' must be >= 0, got {v!r}", source)
    if lo is not None and v < lo or hi is not None and v > hi:
        raise ConfigError(f"'{key_path}' must be between {lo} and {hi}, got {v!r}", source)
    return v


# plausible segment lengths and sensor offsets, m: a value outside is most often one in cm
# (30 for 0.30) or mm, which would track without an error and give angles tens of degrees off
LENGTH_RANGE_M = (0.05, 1.0)
MAX_POSITION_M = 0.5


def _length(d: dict, key: str, path: str, source: str) -> float:
    v = _number(d, key, path, source, positive=True)
    lo, hi = LENGTH_RANGE_M
    if not lo <= v <= hi:
        hint = (f" ({v / 100:g} m if it is in cm?)" if 5 <= v <= 100 else
                f" ({v / 1000:g} m if it is in mm?)" if 100 < v <= 1000 else "")
        raise ConfigError(f"'{path}.{key}' = {v:g} is not a plausible segment length: "
                          f"lengths are in metres, {lo:g}-{hi:g}{hint}", source)
    return v


def _position(value: Any, key_path: str, source: str) -> tuple[float, float, float]:
    p = _vector(value, 3, key_path, source)
    big = max(abs(c) for c in p)
    if big > MAX_POSITION_M:
        raise ConfigError(f"'{key_path}' = {list(p)} is not a plausible sensor position: "
                          f"positions are in metres from the joint centre, each coordinate "
                          f"within +-{MAX_POSITION_M:g} (cm or mm given?)", source)
    return p


def _boolean(d: dict, key: str, path: str, source: str) -> bool:
    v = d[key]
    if not isinstance(v, bool):
        raise ConfigError(f"'{path}.{key}' must be true or false, got {v!r}", source)
    return v


def _vector(v: Any, n: int, key_path: str, source: str) -> tuple[float, ...]:
    if not isinstance(v, (list, tuple)) or len(v) != n:
        raise ConfigError(f"'{key_path}' must be a list of {n} numbers, got {v!r}", source)
    out = []
    for x in v:
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
            raise ConfigError(f"'{key_path}' must hold {n} finite numbers, got {v!r}", source)
        out.append(float(x))
    return tuple(out)


def _unit(v: Any, key_path: str, source: str) -> tuple[float, float, float]:
    x = np.array(_vector(v, 3, key_path, source))
    norm = float(np.linalg.norm(x))
    if norm < 1e-9:
        raise ConfigError(f"'{key_path}' must be a non-zero direction, got {v!r}", source)
    if abs(norm - 1.0) < 1e-12:
        return tuple(float(c) for c in x)
    return tuple(float(c) for c in x / norm)


def _rotation(v: Any, key_path: str, source: str) -> tuple[tuple[float, float, float], ...]:
    if not isinstance(v, (list, tuple)) or len(v) != 3:
        raise ConfigError(f"'{key_path}' must be a 3x3 matrix written row by row, got {v!r}",
                          source)
    rows = tuple(_vector(r, 3, key_path, source) for r in v)
    R = np.array(rows)
    ortho = np.abs(R @ R.T - np.eye(3)).max()
    det = np.linalg.det(R)
    if ortho > 1e-6 or abs(det - 1.0) > 1e-6:
        raise ConfigError(
            f"'{key_path}' is not a proper rotation (|R R^T - I| = {ortho:.2g}, det = {det:.4g}); "
            "give orthonormal rows with determinant +1 (columns = sensor axes in segment "
            "coordinates)",
            source,
        )
    return rows


def config_from_dict(user: dict[str, Any] | None = None, source: str = "<defaults>") -> Config:
    """Merge ``user`` over the defaults for its arm side and validate everything.

    Raises :class:`ConfigError` naming ``source`` and the key path.
    """
    user = user or {}
    side = "right"
    arm = user.get("arm")
    if isinstance(arm, dict) and "side" in arm:
        side = arm["side"]
        if side not in ("right", "left"):
            raise ConfigError(f"'arm.side' must be \"right\" or \"left\", got {side!r}", source)
    d = _merge(default_dict(side), user, "", source)

    a = d["arm"]
    arm_cfg = ArmConfig(
        side=side,
        upper_arm_length=_length(a, "upper_arm_length", "arm", source),
        forearm_length=_length(a, "forearm_length", "arm", source),
        elbow_axis=_unit(a["elbow_axis"], "arm.elbow_axis", source),
        pronation_axis=_unit(a["pronation_axis"], "arm.pronation_axis", source),
        carrying_angle_deg=_number(a, "carrying_angle_deg", "arm", source,
                                   lo=-MAX_CARRYING_DEG, hi=MAX_CARRYING_DEG),
        carrying_joint=_boolean(a, "carrying_joint", "arm", source),
        anatomical_humerus=_rotation(a["anatomical_humerus"], "arm.anatomical_humerus", source),
        anatomical_forearm=_rotation(a["anatomical_forearm"], "arm.anatomical_forearm", source),
    )
    sensors = {}
    for name in ("upper_arm", "forearm"):
        s = d["sensors"][name]
        path = f"sensors.{name}"
        if not isinstance(s["label"], str) or not s["label"].strip():
            raise ConfigError(f"'{path}.label' must be a non-empty string, got {s['label']!r}",
                              source)
        sensors[name] = SensorConfig(
            label=s["label"],
            position=_position(s["position"], f"{path}.position", source),
            mounting=_rotation(s["mounting"], f"{path}.mounting", source),
        )
    t = d["sensors"]["thorax"]
    if not isinstance(t["label"], str) or not t["label"].strip():
        raise ConfigError(f"'sensors.thorax.label' must be a non-empty string, got "
                          f"{t['label']!r}", source)
    if isinstance(t["mounting"], str):
        if t["mounting"] != "gravity":
            raise ConfigError(f"'sensors.thorax.mounting' must be \"gravity\" or a 3x3 "
                              f"rotation matrix, got {t['mounting']!r}", source)
        t_mount = None
    else:
        t_mount = _rotation(t["mounting"], "sensors.thorax.mounting", source)
    sensors["thorax"] = TrunkSensorConfig(
        label=t["label"], mounting=t_mount,
        upright=_choice(t, "upright", "sensors.thorax", source, TRUNK_UPRIGHT_MODES))
    f = d["filter"]
    filt = FilterConfig(
        process_noise_var=_number(f, "process_noise_var", "filter", source, positive=True),
        gyro_noise_var=_number(f, "gyro_noise_var", "filter", source, positive=True),
        accel_noise_var=_number(f, "accel_noise_var", "filter", source, positive=True),
        alpha=_number(f, "alpha", "filter", source, lo=0.0, hi=1.0),
        initial_angle_sd_deg=_number(f, "initial_angle_sd_deg", "filter", source, positive=True),
        initial_rate_sd_deg_s=_number(f, "initial_rate_sd_deg_s", "filter", source,
                                      positive=True),
        initial_accel_sd_deg_s2=_number(f, "initial_accel_sd_deg_s2", "filter", source,
                                        positive=True),
        gate_sigma=_number(f, "gate_sigma", "filter", source, nonneg=True),
        gyro_bias_states=_boolean(f, "gyro_bias_states", "filter", source),
        bias_walk_var=_number(f, "bias_walk_var", "filter", source, nonneg=True),
        initial_bias_sd_deg_s=_number(f, "initial_bias_sd_deg_s", "filter", source,
                                      nonneg=True),
        mounting_states=_boolean(f, "mounting_states", "filter", source),
        mounting_sd_deg=_number(f, "mounting_sd_deg", "filter", source, positive=True),
        rom_limits=_boolean(f, "rom_limits", "filter", source),
        rom_min_deg=_vector(f["rom_min_deg"], 5, "filter.rom_min_deg", source),
        rom_max_deg=_vector(f["rom_max_deg"], 5, "filter.rom_max_deg", source),
        rest_detection=_boolean(f, "rest_detection", "filter", source),
        rest_window_s=_number(f, "rest_window_s", "filter", source, positive=True),
        use_magnetometer=_boolean(f, "use_magnetometer", "filter", source),
        mag_noise_var=_number(f, "mag_noise_var", "filter", source, positive=True),
        mag_gate_sigma=_number(f, "mag_gate_sigma", "filter", source, nonneg=True),
        mag_norm_tolerance=_number(f, "mag_norm_tolerance", "filter", source, positive=True),
        mag_disturbed_max_fraction=_number(f, "mag_disturbed_max_fraction", "filter", source,
                                           lo=0.0, hi=1.0),
        mag_dip_tolerance_deg=_number(f, "mag_dip_tolerance_deg", "filter", source,
                                      nonneg=True),
        trunk_sensor=_boolean(f, "trunk_sensor", "filter", source),
        carrying_process_noise_var=_number(f, "carrying_process_noise_var", "filter", source,
                                           nonneg=True),
        carrying_sd_deg=_number(f, "carrying_sd_deg", "filter", source, positive=True),
        carrying_limit_deg=_number(f, "carrying_limit_deg", "filter", source, positive=True),
    )
    if any(a >= b for a, b in zip(filt.rom_min_deg, filt.rom_max_deg, strict=True)):
        raise ConfigError(f"'filter.rom_min_deg' must be below 'filter.rom_max_deg' for every "
                          f"angle, got {list(filt.rom_min_deg)} and {list(filt.rom_max_deg)}",
                          source)
    c = d["calibration"]
    cal = CalibrationConfig(
        duration_s=_number(c, "duration_s", "calibration", source, positive=True),
        initial_pose_deg=_vector(c["initial_pose_deg"], 5, "calibration.initial_pose_deg",
                                 source),
        gyro_still_std=_number(c, "gyro_still_std", "calibration", source, positive=True),
        accel_still_std=_number(c, "accel_still_std", "calibration", source, positive=True),
        gravity_tolerance=_number(c, "gravity_tolerance", "calibration", source, positive=True),
        self_calibration=_choice(c, "self_calibration", "calibration", source,
                                 SELF_CALIBRATION_MODES),
        self_calibration_s=_number(c, "self_calibration_s", "calibration", source,
                                   positive=True),
        accel_bias=_choice(c, "accel_bias", "calibration", source, ACCEL_BIAS_MODES),
    )
    return Config(arm=arm_cfg, sensors=SensorsConfig(**sensors), filter=filt, calibration=cal,
                  source=str(source))


SELF_CALIBRATION_MODES = ("auto", "on", "off")
ACCEL_BIAS_MODES = ("auto", "off")
TRUNK_UPRIGHT_MODES = ("calibration", "recording")


def _choice(d: dict, key: str, section: str, source: str, choices: tuple[str, ...]) -> str:
    v = d[key]
    if v not in choices:
        raise ConfigError(f"'{section}.{key}' must be one of "
                          f"{', '.join(repr(c) for c in choices)}, got {v!r}", source)
    return v


def pose_rom_notes(config: Config, pose_deg: Any, what: str,
                   calibration_given: bool = False) -> list[str]:
    """One line per angle of the start pose outside the config's range of motion (where
    ``[filter] rom_limits`` is on); empty when all are inside. The filter holds such an
    angle at the limit, so the tracked start is not the pose given.

    pose_deg: (5,) deg, contract order, the pose given (``what`` names how: an option, a
    file), or None: then the config's ``[calibration] initial_pose_deg`` (named by the
    config's source), unless ``calibration_given`` (the pose is then the calibration's,
    checked where it was made)."""
    f = config.filter
    if pose_deg is None:
        if calibration_given:
            return []
        pose_deg, what = (config.calibration.initial_pose_deg,
                          f"{config.source}: [calibration] initial_pose_deg")
    if not f.rom_limits:
        return []
    return [f"{what}: {c} {v:g} is outside the range of motion [{lo:g}, {hi:g}] deg "
            "([filter] rom_min_deg / rom_max_deg); the filter holds it at the limit"
            for c, v, lo, hi in zip(ANGLE_COLUMNS, np.asarray(pose_deg, dtype=float),
                                    f.rom_min_deg, f.rom_max_deg, strict=True)
            if not lo <= v <= hi]


# keys whose values belong to one arm (the left arm's are the right's mirrored)
SIDED_KEYS: tuple[tuple[str, ...], ...] = (
    ("arm", "elbow_axis"), ("arm", "pronation_axis"), ("arm", "anatomical_humerus"),
    ("arm", "anatomical_forearm"),
    *(("sensors", s, k) for s in ("upper_arm", "forearm") for k in ("label", "position",
                                                                     "mounting")))


def _get_key(table: Any, key: tuple[str, ...]) -> Any:
    for k in key:
        if not isinstance(table, dict) or k not in table:
            return None
        table = table[k]
    return table


def _as_floats(value: Any) -> Any:
    """Nested sequences of numbers as lists of floats (1 and 1.0, tuples and lists compare
    equal); other values as they are."""
    if isinstance(value, (list, tuple)):
        return [_as_floats(v) for v in value]
    return float(value) if isinstance(value, int | float) and not isinstance(value, bool) \
        else value


def checked_config(d: dict[str, Any], source: str, from_side: str | None = None) -> Config:
    """``config_from_dict(d, source)``; with ``from_side`` (the side of the config ``d`` was
    made from), also a ConfigError when ``d`` changes the side but keeps one of that arm's
    built-in geometry values (its mountings, positions, axes: the mirror of what the new arm
    needs, which the labels alone would not reveal). For configs built in Python (the API's
    :meth:`Config.replace`, a Config handed to :func:`armtrack.track`)."""
    cfg = config_from_dict(d, source)
    side = cfg.arm.side
    if from_side is not None and side != from_side:
        mine, theirs = default_dict(side), default_dict(from_side)
        for key in SIDED_KEYS:
            if key[-1] == "label" or key[1].startswith("anatomical"):
                continue
            value, own = _as_floats(_get_key(d, key)), _as_floats(_get_key(mine, key))
            if value != own and value == _as_floats(_get_key(theirs, key)):
                raise ConfigError(
                    f"arm.side changed from \"{from_side}\" to \"{side}\", but "
                    f"'{'.'.join(key)}' is still the {from_side} arm's built-in value: start "
                    f"from default_config(\"{side}\") (or configs/"
                    f"{'left' if side == 'left' else 'default'}.toml) and change what you need",
                    source)
    return cfg


def default_config(side: str = "right") -> Config:
    """The built-in configuration for one side."""
    return config_from_dict({"arm": {"side": side}})
