"""Thorax motion from a trunk (sternum) sensor: the moving base of the arm chain.

The contract's angles are relative to the thorax frame T. The seed paper assumes the trunk
still, so that T is an inertial frame with gravity along -y. Real subjects lean back when
they raise the arm (up to 25 deg in the bundled shoulder-flexion trial), and then gravity
turns in T and the thorax's own rotation adds to every arm gyro reading. With a sternum IMU
the arm filter can be told how T moves. This module turns that IMU's readings into the
per-sample *base* rows that the measurement kernel takes (see
:func:`armtrack.model.chain_measure`):

    0:3   omega_T   thorax angular velocity, rad/s, in T
    3:6   alpha_T   thorax angular acceleration, rad/s^2, in T (derivative of the
                    low-passed omega_T, low-passed again at 2 Hz)
    6:9   a_0       linear acceleration of T's origin, m/s^2, in T, gravity excluded
                    (the sternum's, low-passed: the lever arm from the sternum to the
                    shoulder centre is neglected)
    9:12  g_T       gravity, m/s^2, in T
    12:18           the two arm magnetometer references, turned with the thorax

T at the first sample is the frame the still period defines (upright, heading fixed by the
initial pose); the thorax orientation relative to it, R_T0_T, is integrated from the sternum
gyroscope and its tilt held by the sternum accelerometer (a complementary filter with gain
``tilt_gain`` rad/s per rad of tilt error: a time constant of 1 / tilt_gain seconds).
The sternum mounting R_T_sensor comes from the config (``[sensors.thorax] mounting``) or,
when it is not given, from the still period: the sensor's mean specific force is T's up
axis and its z axis (out of the skin, the contract's mounting convention) projected on the
horizontal plane is T's anterior axis.

Arrays in, arrays out: :class:`TrunkMotion` carries its state between blocks, so block by
block gives exactly the whole-run result.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .config import GRAVITY
from .errors import CalibrationError

TILT_GAIN = 0.3  # rad/s per rad: the sternum accelerometer corrects the tilt within ~3 s
LOWPASS_HZ = 8.0  # Hz, low-pass of the thorax rate and acceleration (trunk motion is slow)
ALPHA_LOWPASS_HZ = 2.0  # Hz, second low-pass of the angular acceleration (a difference of
# rates: without it sternum gyro noise would reach the arm accelerometer model as ~0.2 m/s^2)
ACC_TRUST = 1.0  # m/s^2: the tilt is corrected only while | |acc| - g | is below this


def mounting_from_gravity(acc_mean: np.ndarray,
                          anterior: np.ndarray | None = None) -> np.ndarray:
    """(3, 3) R_T_sensor of a sternum sensor from its still-period mean specific force.

    acc_mean: (3,) m/s^2 in the sensor frame (points up). T's y axis is that direction; T's
    x axis (anterior) is ``anterior`` (3,), a direction in the sensor frame (default: the
    sensor's z axis, out of the skin), with its vertical part removed; z = x cross y.
    Raises CalibrationError when that direction is within 15 deg of the vertical (then it
    cannot tell the anterior direction: give ``[sensors.thorax] mounting``).
    """
    a = np.asarray(acc_mean, dtype=float)
    up = a / np.linalg.norm(a)
    zs = np.array([0.0, 0.0, 1.0]) if anterior is None else np.asarray(anterior, float)
    zs = zs / np.linalg.norm(zs)
    fwd = zs - up * (zs @ up)
    if np.linalg.norm(fwd) < np.sin(np.deg2rad(15.0)):
        raise CalibrationError(
            "the trunk sensor's anterior axis (its z axis, out of the skin, unless "
            "[sensors.thorax] mounting says otherwise) points within 15 deg of the vertical "
            "in the still period, so the anterior direction cannot be taken from it; "
            "expected the sensor flat on the sternum: give [sensors.thorax] mounting")
    fwd /= np.linalg.norm(fwd)
    lat = np.cross(fwd, up)
    # rows: T axes written in sensor coordinates -> R_T_sensor maps sensor to T
    return np.vstack([fwd, up, lat])


class TrunkMotion:
    """Streaming thorax motion from a sternum IMU (see the module docstring).

    R_T_sensor: (3, 3) sternum mounting; gyro_bias: (3,) rad/s, sensor frame; dt: s;
    mag_ref: (2, 3) the arm magnetometer references in T at the first sample, or None;
    gravity: (3,) m/s^2, gravity in T at the first sample (default upright); tilt_gain:
    rad/s per rad; lowpass_hz: Hz, low-pass of the rate and acceleration; gyro_noise_var:
    (rad/s)^2, the sternum gyro's noise (sets the rate's dead band).
    """

    def __init__(self, R_T_sensor: np.ndarray, gyro_bias: np.ndarray, dt: float, *,
                 mag_ref: np.ndarray | None = None, gravity: np.ndarray | None = None,
                 tilt_gain: float = TILT_GAIN, lowpass_hz: float = LOWPASS_HZ,
                 gyro_noise_var: float = 0.001):
        self.R_TS = np.ascontiguousarray(R_T_sensor, dtype=float)
        self.bias = np.ascontiguousarray(gyro_bias, dtype=float)
        self.dt = float(dt)
        self.mag_ref = (np.zeros((2, 3)) if mag_ref is None
                        else np.ascontiguousarray(mag_ref, dtype=float))
        self.g0 = (np.array([0.0, -GRAVITY, 0.0]) if gravity is None
                   else np.ascontiguousarray(gravity, dtype=float))
        self.tilt_gain = float(tilt_gain)
        self.beta = 1.0 - np.exp(-2.0 * np.pi * lowpass_hz * self.dt)
        self.beta2 = 1.0 - np.exp(-2.0 * np.pi * ALPHA_LOWPASS_HZ * self.dt)
        # dead band: 3 sd of the low-passed rate noise. A still trunk then reads exactly
        # still, so that the sternum's noise does not add to the arm's heading drift
        self.deadband = 3.0 * np.sqrt(gyro_noise_var * self.beta / (2.0 - self.beta))
        # state: R_T0_T (orientation of T now in the first sample's T), low-passed rate
        # and acceleration of the origin, and whether a sample has been seen
        self.R = np.eye(3)
        self.w = np.zeros(3)
        self.a = np.zeros(3)
        self.alpha = np.zeros(3)
        self.started = np.zeros(1)
        self.max_tilt_deg = 0.0

    def process(self, gyro: np.ndarray, acc: np.ndarray) -> np.ndarray:
        """(n, 18) base rows for the next n samples.

        gyro: (n, 3) rad/s, acc: (n, 3) m/s^2, sternum sensor frame, NaN = missing (the
        thorax is then held where it was, at rest).
        """
        gyro = np.ascontiguousarray(gyro, dtype=float)
        acc = np.ascontiguousarray(acc, dtype=float)
        out = np.empty((gyro.shape[0], 18))
        tilt = _trunk_kernel(gyro, acc, self.R_TS, self.bias, self.dt, self.g0, self.mag_ref,
                             self.tilt_gain, self.beta, self.beta2, ACC_TRUST,
                             self.deadband, self.R, self.w, self.a, self.alpha, self.started,
                             out)
        self.max_tilt_deg = max(self.max_tilt_deg, float(np.rad2deg(tilt)))
        return out


@njit(cache=True)
def _trunk_kernel(gyro, acc, R_TS, bias, dt, g0, mag_ref, k_tilt, beta, beta2, acc_trust,
                  deadband, R, w, a, al, started, out):
    """Complementary filter of the thorax orientation; writes base rows (n, 18) into out,
    updates the state R, w, a, al, started in place.

    Returns the largest tilt of T from its first-sample orientation seen, rad.
    """
    n = gyro.shape[0]
    g = np.sqrt(g0[0] ** 2 + g0[1] ** 2 + g0[2] ** 2)
    up0 = -g0 / g  # world up written in T0
    max_tilt = 0.0
    for k in range(n):
        ok_g = np.isfinite(gyro[k, 0]) and np.isfinite(gyro[k, 1]) and np.isfinite(gyro[k, 2])
        ok_a = np.isfinite(acc[k, 0]) and np.isfinite(acc[k, 1]) and np.isfinite(acc[k, 2])
        wk = np.zeros(3)
        if ok_g:
            wk = R_TS @ (gyro[k] - bias)  # thorax rate in T
        up = R.T @ up0  # world up in T now
        fT = np.zeros(3)
        if ok_a:
            fT = R_TS @ acc[k]  # sternum specific force in T
        corr = np.zeros(3)
        fn = np.sqrt(fT[0] ** 2 + fT[1] ** 2 + fT[2] ** 2)
        if ok_a and abs(fn - g) < acc_trust:
            m = fT / fn
            # rotate T so that its estimate of up turns toward the measured one
            corr[0] = m[1] * up[2] - m[2] * up[1]
            corr[1] = m[2] * up[0] - m[0] * up[2]
            corr[2] = m[0] * up[1] - m[1] * up[0]
        w_prev = w.copy()
        if started[0] == 0.0:
            w[:] = wk
            started[0] = 1.0
            w_prev[:] = wk
        else:
            w[:] = w + beta * (wk - w)
        # the rate used: the low-passed one, zero inside the dead band (hard threshold, so
        # that a real lean is not biased)
        wn = np.sqrt(w[0] ** 2 + w[1] ** 2 + w[2] ** 2)
        keep = 1.0 if wn > deadband else 0.0
        wu = w * keep
        wu_prev = w_prev * keep  # (the same factor: no step in alpha from the band)
        # R <- R Exp((w + k corr) dt): the body-frame update of R_T0_T
        th = (wu + k_tilt * corr) * dt
        ang = np.sqrt(th[0] ** 2 + th[1] ** 2 + th[2] ** 2)
        if ang > 1e-15:
            u = th / ang
            c, s = np.cos(ang), np.sin(ang)
            K = np.array([[0.0, -u[2], u[1]], [u[2], 0.0, -u[0]], [-u[1], u[0], 0.0]])
            E = np.eye(3) + s * K + (1.0 - c) * (K @ K)
            R[:, :] = R @ E
        gT = R.T @ g0  # gravity in T now
        if ok_a:
            a[:] = a + beta * ((fT + gT) - a)  # origin acceleration = f + g
        tilt = np.arccos(min(1.0, max(-1.0, (R.T @ up0) @ up0)))
        max_tilt = max(max_tilt, tilt)
        for i in range(3):
            out[k, i] = wu[i]
            al[i] += beta2 * ((wu[i] - wu_prev[i]) / dt - al[i])
            out[k, 3 + i] = al[i]
            out[k, 6 + i] = a[i]
            out[k, 9 + i] = gT[i]
        m0 = R.T @ mag_ref[0]
        m1 = R.T @ mag_ref[1]
        for i in range(3):
            out[k, 12 + i] = m0[i]
            out[k, 15 + i] = m1[i]
    return max_tilt
