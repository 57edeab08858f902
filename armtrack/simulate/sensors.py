"""Sensor error models of the simulator, applied to the readings of the true arm.

Pipeline (:func:`armtrack.simulate.simulate`):

1. :func:`perturb_geometry` draws the true geometry: the nominal config (what the user gives
   to ``armtrack track``) with segment lengths, sensor positions and sensor mountings perturbed.
2. :func:`ideal_readings` computes what perfect sensors on the true arm read: the true
   config's :meth:`ArmModel.measure <armtrack.model.ArmModel.measure>` of (q, dq, ddq), or,
   with soft tissue, the same kinematics with the sensor moving on its segment
   (:func:`soft_tissue_motion`). Also the magnetometers (Earth's field, no disturbance).
3. :func:`add_errors` adds constant and random-walk gyroscope bias, accelerometer bias,
   white noise, and clips at the sensor's range.

Frames: T thorax, S segment (H humerus or F forearm), sensor frame of each IMU (``CONTRACT.md``
section 2). Column order of the (N, 12) IMU matrix: upper-arm gyro (rad/s), upper-arm acc
(m/s^2), forearm gyro, forearm acc, each in its own sensor frame. Time is the first axis.

Random numbers are drawn in a fixed order with fixed shapes whatever the error magnitudes
(a zero magnitude scales its draw to zero), so one seed gives the same mounting errors,
biases and noise sequences whichever other errors are switched on.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

from ..config import GRAVITY, Config, config_from_dict
from ..errors import UsageError
from .options import named

_DEG = math.pi / 180.0
STANDARD_GRAVITY = 9.80665  # m/s^2, the unit "g" of sensor ranges

GYRO_RANGE_DPS = 2000.0
"""deg/s, gyroscope full scale (Opal v2)."""
ACCEL_RANGE = 16.0 * STANDARD_GRAVITY
"""m/s^2, accelerometer full scale (Opal v2, +-16 g)."""

EARTH_FIELD_UT = 50.0  # µT, magnitude of the geomagnetic field
EARTH_DIP_DEG = 60.0  # deg, inclination below the horizontal
NORTH_HEADING_DEG = 30.0  # deg, magnetic north from the thorax x axis toward +z (right)

STERNUM_MOUNTING = ((0.0, 0.0, 1.0), (-1.0, 0.0, 0.0), (0.0, -1.0, 0.0))
"""R_T_sensor of the still sternum sensor: x down, y to the left, z anterior (out of the skin)."""

SENSOR_NAMES = ("upper_arm", "forearm")


def earth_field_T() -> np.ndarray:
    """(3,) µT, the geomagnetic field in the thorax frame T (x anterior, y up, z right)."""
    dip = EARTH_DIP_DEG * _DEG
    head = NORTH_HEADING_DEG * _DEG
    horiz = np.array([math.cos(head), 0.0, math.sin(head)])
    return EARTH_FIELD_UT * (math.cos(dip) * horiz + math.sin(dip) * np.array([0.0, -1.0, 0.0]))


# ---------------------------------------------------------------------------------------
# parameters


@dataclass(frozen=True)
class SoftTissue:
    """Soft-tissue wobble: the sensor moves on its segment as a damped spring-mass.

    Translation d (3,) m in the segment frame and rotation vector theta (3,) rad in the
    sensor frame obey, per axis,
        d''     + 2 zeta w_t d'     + w_t^2 d     = -translation_gain * a_P
        theta'' + 2 zeta w_r theta' + w_r^2 theta = -rotation_gain * alpha - (z x a_P) / L
    with a_P the inertial acceleration (gravity excluded) of the sensor's point on the
    segment (segment axes for d, sensor axes for theta), alpha the segment's angular
    acceleration (sensor axes), z = (0, 0, 1) the sensor's skin normal and
    L = rocking_length_m (the sensor rocks on the tissue under tangential acceleration;
    0 switches it off); w = 2 pi f. A gain of 1 is the seismic-mass model; the quasi-static
    response is -drive/w^2: 0.8 mm at 10 m/s^2 for 18 Hz; 0.65 deg at 100 rad/s^2 of angular
    acceleration, or at 15 m/s^2 of tangential acceleration, for 15 Hz and L = 0.15 m. Typical
    maxima (forearm): 0.3-0.7 deg and 0.7 mm in daily life and tasks at 120-180 deg/s, a few
    deg and ~1 cm in 420 deg/s planar swings (their onsets excite the resonance).
    """

    translation_hz: float = 18.0
    rotation_hz: float = 15.0
    damping: float = 0.5  # zeta, fraction of critical damping
    translation_gain: float = 1.0
    rotation_gain: float = 1.0
    rocking_length_m: float = 0.15


@dataclass(frozen=True)
class SensorErrors:
    """Sensor and geometry errors of a simulation (defaults: white noise only).

    gyro_noise_var:     (rad/s)^2, white noise variance per gyroscope axis (the paper's 0.001)
    accel_noise_var:    (m/s^2)^2, white noise variance per accelerometer axis (the paper's 0.01)
    mag_noise_ut:       µT, white noise sd per magnetometer axis
    gyro_bias_dps:      deg/s; each gyro axis gets a constant bias uniform in +-this
    gyro_bias_walk:     deg/s/sqrt(s); the gyro bias then random-walks with this intensity
    accel_bias:         m/s^2; each accelerometer axis gets a constant bias uniform in +-this
    mounting_error_deg: deg; the true mounting is R_nominal Rx(a) Ry(b) Rz(c), a, b, c uniform
                        in +-this (rotations about the sensor's own axes)
    length_error:       fraction; each true segment length is nominal (1 + e), e in +-this
    position_error_m:   m; each coordinate of each true sensor position is off by +-this
    soft_tissue:        :class:`SoftTissue` or None (rigidly attached sensors)
    shoulder_shift_m:   m; the glenohumeral centre moves with humeral elevation e (the
                        scapula rotates): d(t) = shift (1 - cos e) / 2 u, u = (0.3, 1, 0)
                        normalised (up, a little forward) in T; 0: fixed centre
    gyro_range_dps, accel_range: full scales (deg/s, m/s^2) the readings are clipped to;
                        None: no clipping
    """

    gyro_noise_var: float = 0.001
    accel_noise_var: float = 0.01
    mag_noise_ut: float = 0.5
    gyro_bias_dps: float = 0.0
    gyro_bias_walk: float = 0.0
    accel_bias: float = 0.0
    mounting_error_deg: float = 0.0
    length_error: float = 0.0
    position_error_m: float = 0.0
    soft_tissue: SoftTissue | None = None
    shoulder_shift_m: float = 0.0
    gyro_range_dps: float | None = GYRO_RANGE_DPS
    accel_range: float | None = ACCEL_RANGE

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name == "soft_tissue":
                if v is not None and not isinstance(v, SoftTissue):
                    raise UsageError(f"soft_tissue must be a SoftTissue or None, got {v!r}")
                continue
            if v is None and f.name in ("gyro_range_dps", "accel_range"):
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                    or v < 0:
                raise UsageError(f"sensor error {named(f.name)} must be a finite number "
                                 f">= 0, got {v!r}")
        if self.length_error >= 0.5:
            raise UsageError(f"{named('length_error')} must be < 0.5 (a fraction), got "
                             f"{self.length_error}")
        if self.mounting_error_deg > 45.0:
            raise UsageError(f"{named('mounting_error_deg')} must be <= 45 deg, got "
                             f"{self.mounting_error_deg}")
        if self.shoulder_shift_m > 0.1:
            raise UsageError(f"shoulder_shift_m must be <= 0.1 m, got {self.shoulder_shift_m}")
        if self.position_error_m > 0.1:
            raise UsageError(f"{named('position_error_m')} must be <= 0.1 m, got "
                             f"{self.position_error_m}")

    @classmethod
    def none(cls) -> SensorErrors:
        """Perfect sensors on the nominal arm: no noise, no bias, no clipping."""
        return cls(gyro_noise_var=0.0, accel_noise_var=0.0, mag_noise_ut=0.0,
                   gyro_range_dps=None, accel_range=None)

    @classmethod
    def realistic(cls, **overrides: Any) -> SensorErrors:
        """The ``--realistic`` preset: the paper's noise, 0.5 deg/s gyro bias plus a
        0.01 deg/s/sqrt(s) random walk, 0.05 m/s^2 accelerometer bias, +-3 deg mounting,
        +-5 % segment lengths, +-1 cm sensor positions and soft-tissue wobble."""
        base = cls(gyro_bias_dps=0.5, gyro_bias_walk=0.01, accel_bias=0.05,
                   mounting_error_deg=3.0, length_error=0.05, position_error_m=0.01,
                   soft_tissue=SoftTissue())
        return dataclasses.replace(base, **overrides)

    def replace(self, **changes: Any) -> SensorErrors:
        return dataclasses.replace(self, **changes)

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @property
    def geometry_is_nominal(self) -> bool:
        return self.mounting_error_deg == 0 and self.length_error == 0 \
            and self.position_error_m == 0


# ---------------------------------------------------------------------------------------
# geometry


def rotation_xyz(angles_rad: np.ndarray) -> np.ndarray:
    """(3,) rad (a, b, c) -> (3, 3) Rx(a) Ry(b) Rz(c)."""
    a, b, c = (float(x) for x in angles_rad)
    ca, sa, cb, sb, cc, sc = math.cos(a), math.sin(a), math.cos(b), math.sin(b), \
        math.cos(c), math.sin(c)
    rx = np.array([[1, 0, 0], [0, ca, -sa], [0, sa, ca]])
    ry = np.array([[cb, 0, sb], [0, 1, 0], [-sb, 0, cb]])
    rz = np.array([[cc, -sc, 0], [sc, cc, 0], [0, 0, 1]])
    return rx @ ry @ rz


def perturb_geometry(nominal: Config, errors: SensorErrors, rng: np.random.Generator
                     ) -> tuple[Config, dict[str, Any]]:
    """The true config (nominal with lengths, positions and mountings perturbed) and a
    JSON-able record of every perturbation drawn.

    Draws, in this order and always: mounting (2, 3), lengths (2,), positions (2, 3), each
    uniform in [-1, 1] and scaled by the error magnitude.
    """
    u_mount = rng.uniform(-1.0, 1.0, size=(2, 3))
    u_len = rng.uniform(-1.0, 1.0, size=2)
    u_pos = rng.uniform(-1.0, 1.0, size=(2, 3))
    d = nominal.to_dict()
    record: dict[str, Any] = {"segments": {}, "sensors": {}}
    for i, key in enumerate(("upper_arm_length", "forearm_length")):
        e = float(u_len[i] * errors.length_error)
        nom = float(d["arm"][key])
        d["arm"][key] = nom * (1.0 + e)
        record["segments"][key] = {"nominal_m": nom, "true_m": d["arm"][key],
                                   "error_fraction": e}
    for i, name in enumerate(SENSOR_NAMES):
        s = d["sensors"][name]
        ang = u_mount[i] * errors.mounting_error_deg * _DEG
        r_err = rotation_xyz(ang)
        r_nom = np.array(s["mounting"], dtype=float)
        r_true = r_nom @ r_err
        # re-orthonormalise against rounding (polar factor), keeps det +1
        uu, _, vt = np.linalg.svd(r_true)
        r_true = uu @ vt
        dp = u_pos[i] * errors.position_error_m
        p_nom = np.array(s["position"], dtype=float)
        s["mounting"] = r_true.tolist()
        s["position"] = (p_nom + dp).tolist()
        total = math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(r_err) - 1.0) / 2.0))))
        record["sensors"][name] = {
            "mounting_error_xyz_deg": (ang / _DEG).tolist(),
            "mounting_error_angle_deg": total,
            "mounting_nominal": r_nom.tolist(),
            "mounting_true": r_true.tolist(),
            "position_nominal_m": p_nom.tolist(),
            "position_true_m": (p_nom + dp).tolist(),
            "position_error_m": dp.tolist(),
        }
    true_cfg = config_from_dict(d, source=f"{nominal.source} (perturbed by the simulator)")
    return true_cfg, record


# ---------------------------------------------------------------------------------------
# exact kinematics of the segments, from the compiled model kernel


def _kernel(model, q, dq, ddq, sensor_p: np.ndarray, gravity: np.ndarray) -> np.ndarray:
    """(N, 12) kernel readings with both sensor frames replaced by identity-oriented frames
    at ``sensor_p`` (2, 3) m in their segments and gravity ``gravity`` (3,) in T."""
    from ..model import measure_kernel_batch

    c = model.constants
    out = np.empty((q.shape[0], 12))
    measure_kernel_batch(q, dq, ddq, c.joint_R, c.joint_p, c.axis,
                         np.ascontiguousarray(np.stack([np.eye(3), np.eye(3)])),
                         np.ascontiguousarray(sensor_p, dtype=float), c.sensor_joint,
                         np.ascontiguousarray(gravity, dtype=float), out)
    return out


def segment_kinematics(model, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray,
                       field_T: np.ndarray | None = None) -> dict[str, dict[str, np.ndarray]]:
    """Exact kinematics of the humerus H and forearm F, in their own frames.

    model: an :class:`~armtrack.model.ArmModel`; q, dq, ddq: (N, 5) rad, rad/s, rad/s^2;
    field_T: (3,) µT in T or None. Returns, for "upper_arm" (H) and "forearm" (F), (N, 3)
    arrays in segment coordinates: ``omega`` rad/s, ``alpha`` rad/s^2 (angular acceleration),
    ``acc_origin`` m/s^2 (inertial acceleration of the segment origin, gravity excluded),
    ``gravity`` m/s^2 (the gravity vector g), ``field`` µT (when field_T is given).

    Obtained from the kernel with identity sensor frames at the origin and at the unit points
    e_x, e_y: f(p) = a_o + alpha x p + omega x (omega x p) - g, so alpha x e_x = (0, az, -ay)
    and alpha x e_y = (-az, 0, ax) follow from f(e_x) - f(0) and f(e_y) - f(0).
    """
    q = np.ascontiguousarray(q, dtype=float)
    dq = np.ascontiguousarray(dq, dtype=float)
    ddq = np.ascontiguousarray(ddq, dtype=float)
    zero = np.zeros_like(q)
    g_T = np.array(model.constants.gravity)
    o = np.zeros((2, 3))
    f0 = _kernel(model, q, dq, ddq, o, g_T)
    static = _kernel(model, q, zero, zero, o, g_T)
    ex = np.array([[1.0, 0, 0], [1.0, 0, 0]])
    ey = np.array([[0, 1.0, 0], [0, 1.0, 0]])
    fx = _kernel(model, q, dq, ddq, ex, g_T)
    fy = _kernel(model, q, dq, ddq, ey, g_T)
    fld = _kernel(model, q, zero, zero, o, -np.asarray(field_T)) if field_T is not None else None
    out: dict[str, dict[str, np.ndarray]] = {}
    for k, name in enumerate(SENSOR_NAMES):
        g, a = slice(6 * k, 6 * k + 3), slice(6 * k + 3, 6 * k + 6)
        w = f0[:, g]
        grav = -static[:, a]
        acc_o = f0[:, a] + grav
        cx = fx[:, a] - f0[:, a] - np.cross(w, np.cross(w, ex[0]))
        cy = fy[:, a] - f0[:, a] - np.cross(w, np.cross(w, ey[0]))
        alpha = np.stack([cy[:, 2], -cx[:, 2], cx[:, 1]], axis=1)
        out[name] = {"omega": w, "alpha": alpha, "acc_origin": acc_o, "gravity": grav}
        if fld is not None:
            out[name]["field"] = fld[:, a]
    return out


# ---------------------------------------------------------------------------------------
# soft tissue


@njit(cache=True)
def _foh_run(u, idx, h, phi, g0, g1, x, v):  # pragma: no cover - compiled
    """Exact first-order-hold recursion of x'' + 2 z w x' + w^2 x = u per channel.

    u: (N, C) drive; idx: (N-1,) index into the coefficient tables of each step; h: (N-1,) s;
    phi: (U, 2, 2), g0, g1: (U, 2); x, v: (N, C) outputs (row 0 holds the initial state).
    """
    n, c = u.shape
    for k in range(n - 1):
        j = idx[k]
        for ch in range(c):
            ud = (u[k + 1, ch] - u[k, ch]) / h[k]
            xk = x[k, ch]
            vk = v[k, ch]
            uk = u[k, ch]
            x[k + 1, ch] = phi[j, 0, 0] * xk + phi[j, 0, 1] * vk + g0[j, 0] * uk + g1[j, 0] * ud
            v[k + 1, ch] = phi[j, 1, 0] * xk + phi[j, 1, 1] * vk + g0[j, 1] * uk + g1[j, 1] * ud


def damped_response(u: np.ndarray, time_s: np.ndarray, freq_hz: float, damping: float
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Response of x'' + 2 zeta w x' + w^2 x = u(t), w = 2 pi freq_hz, from rest at time_s[0].

    u: (N, C) drive sampled at time_s (N,) s, taken as linear between samples (first-order
    hold), for which the recursion is exact (matrix exponential of the augmented system
    [x, x', u, u']). Returns x, x', x'' (N, C); x'' = u - 2 zeta w x' - w^2 x exactly.
    """
    from scipy.linalg import expm

    u = np.ascontiguousarray(u, dtype=float)
    n = u.shape[0]
    wn = 2.0 * math.pi * freq_hz
    a_mat = np.array([[0.0, 1.0], [-wn * wn, -2.0 * damping * wn]])
    steps = np.diff(np.asarray(time_s, dtype=float))
    keys = np.round(steps * 1e9).astype(np.int64)  # ns: the µs clock gives a few distinct steps
    uniq, idx = np.unique(keys, return_inverse=True)
    phi = np.empty((uniq.size, 2, 2))
    g0 = np.empty((uniq.size, 2))
    g1 = np.empty((uniq.size, 2))
    for i, key in enumerate(uniq):
        hh = key * 1e-9
        m = np.zeros((4, 4))
        m[:2, :2] = a_mat
        m[1, 2] = 1.0
        m[2, 3] = 1.0
        e = expm(m * hh)
        phi[i] = e[:2, :2]
        g0[i] = e[:2, 2]
        g1[i] = e[:2, 3]
    x = np.zeros_like(u)
    v = np.zeros_like(u)
    if n > 1:
        _foh_run(u, idx.astype(np.int64), uniq[idx] * 1e-9, phi, g0, g1, x, v)
    acc = u - 2.0 * damping * wn * v - wn * wn * x
    return x, v, acc


def so3_exp(theta: np.ndarray) -> np.ndarray:
    """(N, 3) rotation vectors (rad) -> (N, 3, 3) rotation matrices (Rodrigues)."""
    phi = np.linalg.norm(theta, axis=1)
    small = phi < 1e-4
    p = np.where(small, 1.0, phi)
    a = np.where(small, 1.0 - phi**2 / 6.0, np.sin(p) / p)
    b = np.where(small, 0.5 - phi**2 / 24.0, (1.0 - np.cos(p)) / p**2)
    k = np.zeros((theta.shape[0], 3, 3))
    k[:, 0, 1], k[:, 0, 2] = -theta[:, 2], theta[:, 1]
    k[:, 1, 0], k[:, 1, 2] = theta[:, 2], -theta[:, 0]
    k[:, 2, 0], k[:, 2, 1] = -theta[:, 1], theta[:, 0]
    return np.eye(3)[None] + a[:, None, None] * k + b[:, None, None] * (k @ k)


def so3_right_jacobian_apply(theta: np.ndarray, dtheta: np.ndarray) -> np.ndarray:
    """Body angular velocity of Exp(theta(t)): J_r(theta) theta', both (N, 3) -> (N, 3) rad/s.

    J_r = I - (1 - cos p)/p^2 [theta]x + (p - sin p)/p^3 [theta]x^2, p = |theta|.
    """
    phi = np.linalg.norm(theta, axis=1)
    small = phi < 1e-4
    p = np.where(small, 1.0, phi)
    b = np.where(small, 0.5 - phi**2 / 24.0, (1.0 - np.cos(p)) / p**2)
    c = np.where(small, 1.0 / 6.0 - phi**2 / 120.0, (p - np.sin(p)) / p**3)
    t1 = np.cross(theta, dtheta)  # [theta]x theta'
    t2 = np.cross(theta, t1)  # [theta]x^2 theta'
    return dtheta - b[:, None] * t1 + c[:, None] * t2


def soft_tissue_motion(kin: dict[str, dict[str, np.ndarray]], config: Config,
                       time_s: np.ndarray, soft: SoftTissue) -> dict[str, dict[str, np.ndarray]]:
    """The wobble of each sensor on its segment (see :class:`SoftTissue`).

    kin: :func:`segment_kinematics` output; config: the TRUE config (mounting, positions);
    time_s: (N,) s. Returns per sensor (N, 3) arrays: ``d``, ``dd``, ``ddd`` (m, m/s, m/s^2,
    segment frame) and ``theta``, ``dtheta`` (rad, rad/s, sensor frame).
    """
    drive_d, drive_t = [], []
    for name in SENSOR_NAMES:
        k = kin[name]
        s = getattr(config.sensors, name)
        p = s.p
        w = k["omega"]
        a_p = k["acc_origin"] + np.cross(k["alpha"], p) + np.cross(w, np.cross(w, p))
        drive_d.append(-soft.translation_gain * a_p)
        drive = -soft.rotation_gain * k["alpha"] @ s.R  # R^T alpha, row-wise (sensor axes)
        if soft.rocking_length_m > 0:
            a_s = a_p @ s.R  # sensor axes
            drive += -np.stack([-a_s[:, 1], a_s[:, 0], np.zeros(len(a_s))], axis=1) \
                / soft.rocking_length_m  # -(z x a_P) / L
        drive_t.append(drive)
    d, dd, ddd = damped_response(np.hstack(drive_d), time_s, soft.translation_hz, soft.damping)
    th, dth, _ = damped_response(np.hstack(drive_t), time_s, soft.rotation_hz, soft.damping)
    out = {}
    for i, name in enumerate(SENSOR_NAMES):
        c = slice(3 * i, 3 * i + 3)
        out[name] = {"d": d[:, c], "dd": dd[:, c], "ddd": ddd[:, c], "theta": th[:, c],
                     "dtheta": dth[:, c]}
    return out


# ---------------------------------------------------------------------------------------
# readings of perfect sensors on the true arm


def ideal_readings(true_config: Config, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray,
                   time_s: np.ndarray, soft: SoftTissue | None = None,
                   field_T: np.ndarray | None = None):
    """Perfect readings of the two arm sensors.

    q, dq, ddq: (N, 5) rad, rad/s, rad/s^2; time_s: (N,) s. Returns (imu (N, 12) as in the
    module doc, mag (N, 6) µT (upper arm, forearm, sensor frames), wobble or None).

    Without soft tissue imu is exactly ``ArmModel(true_config).measure(q, dq, ddq)``. With it,
    for a sensor at r = p + d(t) (segment frame) oriented R_S_sensor = R_mount Exp(theta(t)):
        f_seg = a_o + alpha x r + omega x (omega x r) + 2 omega x d' + d'' - g
        acc   = Exp(theta)^T R_mount^T f_seg
        gyro  = Exp(theta)^T R_mount^T omega + J_r(theta) theta'
        mag   = Exp(theta)^T R_mount^T B_seg
    """
    from ..model import ArmModel

    model = ArmModel(true_config)
    field_T = earth_field_T() if field_T is None else np.asarray(field_T, dtype=float)
    kin = segment_kinematics(model, q, dq, ddq, field_T)
    mag = np.hstack([kin[n]["field"] @ getattr(true_config.sensors, n).R for n in SENSOR_NAMES])
    if soft is None:
        return model.measure(q, dq, ddq), mag, None
    wob = soft_tissue_motion(kin, true_config, time_s, soft)
    imu = np.empty((q.shape[0], 12))
    mag = np.empty((q.shape[0], 6))
    for k, name in enumerate(SENSOR_NAMES):
        s = getattr(true_config.sensors, name)
        kk, ww = kin[name], wob[name]
        w = kk["omega"]
        r = s.p + ww["d"]
        f_seg = (kk["acc_origin"] + np.cross(kk["alpha"], r) + np.cross(w, np.cross(w, r))
                 + 2.0 * np.cross(w, ww["dd"]) + ww["ddd"] - kk["gravity"])
        rw = so3_exp(ww["theta"])  # (N, 3, 3) R_mount-frame <- sensor frame
        rt = s.R.T
        imu[:, 6 * k: 6 * k + 3] = np.einsum("nji,nj->ni", rw, w @ rt.T) \
            + so3_right_jacobian_apply(ww["theta"], ww["dtheta"])
        imu[:, 6 * k + 3: 6 * k + 6] = np.einsum("nji,nj->ni", rw, f_seg @ rt.T)
        mag[:, 3 * k: 3 * k + 3] = np.einsum("nji,nj->ni", rw, kk["field"] @ rt.T)
    return imu, mag, wob


SHOULDER_SHIFT_DIR = np.array([0.3, 1.0, 0.0]) / np.hypot(0.3, 1.0)  # in T


def shoulder_shift(model, q: np.ndarray, shift_m: float) -> np.ndarray:
    """(N, 3) m, displacement of the glenohumeral centre in T for q (N, 5) rad."""
    R_TH, _ = model.segment_rotations_batch(q)
    cos_e = R_TH[:, 1, 1]  # humerus long axis against the vertical
    return shift_m * 0.5 * (1.0 - cos_e)[:, None] * SHOULDER_SHIFT_DIR[None]


def shoulder_shift_specific_force(true_config: Config, traj, time_s: np.ndarray,
                                  shift_m: float, h: float = 1e-3) -> np.ndarray:
    """(N, 6) m/s^2: what a moving shoulder centre adds to the two accelerometers.

    The whole arm translates by d(t) (:func:`shoulder_shift`); its acceleration (central
    second difference of the analytic trajectory, step h s: error ~ h^2/12 times the fourth
    derivative, ~1e-6 m/s^2) is seen by both sensors, rotated into their frames; the
    gyroscopes see nothing.
    """
    from ..model import ArmModel

    model = ArmModel(true_config)
    d = [shoulder_shift(model, traj.evaluate(time_s + dt)[0], shift_m) for dt in (-h, 0, h)]
    dd = (d[0] - 2 * d[1] + d[2]) / h ** 2  # (N, 3) in T
    q = traj.evaluate(time_s)[0]
    R_TH, R_HF = model.segment_rotations_batch(q)
    out = np.empty((q.shape[0], 6))
    for k, (name, R_seg) in enumerate((("upper_arm", R_TH), ("forearm", R_TH @ R_HF))):
        R_TS = R_seg @ getattr(true_config.sensors, name).R
        out[:, 3 * k: 3 * k + 3] = np.einsum("nji,nj->ni", R_TS, dd)
    return out


def sternum_ideal(n: int, field_T: np.ndarray | None = None
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Perfect readings of the still sternum sensor: gyro (N, 3) = 0 rad/s, acc (N, 3) m/s^2
    (+9.81 along the sensor's upward axis), mag (N, 3) µT."""
    r = np.array(STERNUM_MOUNTING)
    field_T = earth_field_T() if field_T is None else np.asarray(field_T, dtype=float)
    acc = r.T @ np.array([0.0, GRAVITY, 0.0])
    return np.zeros((n, 3)), np.tile(acc, (n, 1)), np.tile(r.T @ field_T, (n, 1))


# ---------------------------------------------------------------------------------------
# additive errors


def add_errors(gyro: list[np.ndarray], acc: list[np.ndarray], mag: list[np.ndarray],
               time_s: np.ndarray, errors: SensorErrors, rng_bias: np.random.Generator,
               rng_walk: np.random.Generator, rng_noise: np.random.Generator
               ) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray], dict[str, Any]]:
    """Add biases, bias random walk, white noise and range clipping to M sensors' readings.

    gyro, acc, mag: M arrays (N, 3) rad/s, m/s^2, µT (not modified); time_s: (N,) s.
    Per sensor m and axis:
        gyro = clip(omega + b0 + b_walk(t) + n_g),   b0 ~ U(+-gyro_bias_dps)
        b_walk(t_k) = sum_{i<k} sigma_w sqrt(t_{i+1} - t_i) xi_i,  xi ~ N(0, 1)
        acc  = clip(f + c0 + n_a),                    c0 ~ U(+-accel_bias)
        n_g ~ N(0, gyro_noise_var), n_a ~ N(0, accel_noise_var), mag noise N(0, mag_noise_ut^2)
    Returns the new lists and a JSON-able record of the biases and clipped sample counts.
    """
    m = len(gyro)
    n = time_s.shape[0]
    u_gb = rng_bias.uniform(-1.0, 1.0, size=(m, 3))
    u_ab = rng_bias.uniform(-1.0, 1.0, size=(m, 3))
    xi = rng_walk.standard_normal(size=(m, max(n - 1, 0), 3))
    b0 = u_gb * errors.gyro_bias_dps * _DEG  # rad/s
    c0 = u_ab * errors.accel_bias  # m/s^2
    sig_w = errors.gyro_bias_walk * _DEG  # rad/s/sqrt(s)
    steps = np.sqrt(np.diff(time_s))[:, None]
    g_sd = math.sqrt(errors.gyro_noise_var)
    a_sd = math.sqrt(errors.accel_noise_var)
    out_g, out_a, out_m = [], [], []
    rec: dict[str, Any] = {"gyro_bias_dps": [], "gyro_bias_final_dps": [], "accel_bias_ms2": [],
                           "gyro_clipped_samples": [], "accel_clipped_samples": []}
    for i in range(m):
        ng = rng_noise.standard_normal(size=(n, 3))
        na = rng_noise.standard_normal(size=(n, 3))
        nm = rng_noise.standard_normal(size=(n, 3))
        walk = np.zeros((n, 3))
        if sig_w > 0 and n > 1:
            walk[1:] = np.cumsum(sig_w * steps * xi[i], axis=0)
        g = gyro[i] + b0[i] + walk
        a = acc[i] + c0[i]
        if g_sd > 0:
            g = g + g_sd * ng
        if a_sd > 0:
            a = a + a_sd * na
        mm = mag[i] + errors.mag_noise_ut * nm if errors.mag_noise_ut > 0 else mag[i].copy()
        gc = ac = 0
        if errors.gyro_range_dps is not None:
            lim = errors.gyro_range_dps * _DEG
            gc = int(np.count_nonzero(np.any(np.abs(g) > lim, axis=1)))
            g = np.clip(g, -lim, lim)
        if errors.accel_range is not None:
            ac = int(np.count_nonzero(np.any(np.abs(a) > errors.accel_range, axis=1)))
            a = np.clip(a, -errors.accel_range, errors.accel_range)
        out_g.append(g)
        out_a.append(a)
        out_m.append(mm)
        rec["gyro_bias_dps"].append((b0[i] / _DEG).tolist())
        rec["gyro_bias_final_dps"].append(((b0[i] + walk[-1]) / _DEG).tolist())
        rec["accel_bias_ms2"].append(c0[i].tolist())
        rec["gyro_clipped_samples"].append(gc)
        rec["accel_clipped_samples"].append(ac)
    return out_g, out_a, out_m, rec
