"""Accelerometer bias from rests in different orientations (a sphere fit).

At rest an accelerometer measures gravity alone, f = -g in the sensor frame plus its bias
b, so every rest's mean reading lies on a sphere of radius |g| about b, whatever the
sensor's orientation. Rests in orientations that differ enough pin b down; rests all in
one orientation (the still period, and the touch-nose or doorknob tasks that return to it)
show only |f - b| along one direction, which a bias and a scale error cannot tell apart.

The still-period alignment (:func:`armtrack.calibration.calibrate`) takes the mean reading
for the direction of gravity, so a bias b turns each mounting by about |b_perp| / g
(0.05 m/s^2: 0.3 deg), and later, in other orientations, the filter meets a reading that
the model cannot explain (PHYSICS-NOTES: the accelerometer is what holds the tilts). With
the bias known, the reading is corrected and the mounting re-aligned on the corrected
still-period mean (:func:`corrected_calibration`).

The numerical core: arrays in, arrays out; the tracker feeds :class:`RestCollector` in the
pass over the recording it already makes for the magnetometer survey.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from .calibration import Calibration, rotation_between
from .windows import trailing_window_stats

SENSORS = ("upper_arm", "forearm")

REST_WINDOW_S = 0.5  # s, trailing window over which a sample's sensor must be quiet
REST_GYRO = 0.05  # rad/s (2.9 deg/s): largest |mean bias-corrected gyro| over the window
REST_ACC_SD = 0.02  # m/s^2, added to twice the still period's sd: largest acc sd per axis
MIN_REST_S = 0.5  # s of quiet windows a rest needs to count
MIN_RESTS = 5  # rests a sensor needs before its bias is estimated
MAX_SD = 0.02  # m/s^2: largest one-sigma of any bias component that is still applied
MAX_BIAS = 0.5  # m/s^2: a larger estimate is not believed (the rests are not rests)
PRIOR_SD = 0.2  # m/s^2: prior one-sigma of each bias component (keeps unseen ones at 0)
RESID_FLOOR = 0.003  # m/s^2: smallest scatter of a rest's mean assumed for the fit
ROBUST_SCALE = 0.02  # m/s^2: residuals beyond this count less in the first fit (soft L1)
OUTLIER_SIGMA = 5.0  # rests further than this many scatters off the sphere are dropped ...
OUTLIER_MIN = 0.03  # m/s^2: ... and further than this


class RestCollector:
    """Each arm sensor's rests, found block by block in one pass over a recording.

    A sample is quiet when, over the trailing ``REST_WINDOW_S``, the sensor's mean
    bias-corrected gyro reading is below ``REST_GYRO`` in norm and its accelerometer's sd
    on every axis below twice the still period's plus ``REST_ACC_SD``: no rotation and no
    linear acceleration to speak of, so the reading is gravity and bias. A run of quiet
    samples of at least ``MIN_REST_S`` is one rest, less its last half window (a movement's
    first samples still end quiet windows); its mean reading is kept (a few bytes per rest,
    whatever the length of the recording).

    dt: s, sample period; gyro_bias: (2, 3) rad/s, the upper-arm and forearm gyro biases
    (sensor frames); acc_sd: (2, 3) m/s^2, the still period's accelerometer sd per axis.
    """

    def __init__(self, dt: float, gyro_bias: np.ndarray, acc_sd: np.ndarray):
        self.window = max(2, int(round(REST_WINDOW_S / dt)))
        self.min_count = max(1, int(round(MIN_REST_S / dt)))
        self.gyro_bias = np.asarray(gyro_bias, dtype=float).reshape(2, 3)
        self.acc_limit = 2.0 * np.asarray(acc_sd, dtype=float).reshape(2, 3) + REST_ACC_SD
        self.history = np.full((self.window - 1, 12), np.nan)
        self.tail = max(1, self.window // 2)  # samples dropped at each rest's end
        # the current run of each sensor: (sum, count, its last `tail` readings)
        self._open = [(np.zeros(3), 0, np.zeros((0, 3))) for _ in SENSORS]
        self._rests: list[list[tuple[np.ndarray, int]]] = [[] for _ in SENSORS]

    def add(self, imu: np.ndarray) -> None:
        """imu: (n, 12) ``Recording.imu_matrix`` rows in time order (gyro rad/s, acc m/s^2,
        sensor frames; NaN = missing, which ends a rest)."""
        imu = np.asarray(imu, dtype=float)
        if imu.shape[0] == 0:
            return
        buf = np.vstack([self.history, imu])
        w = self.window
        for k in range(2):
            gyro = buf[:, 6 * k:6 * k + 3] - self.gyro_bias[k]
            acc = buf[:, 6 * k + 3:6 * k + 6]
            quiet = self._quiet(gyro, acc, w, self.acc_limit[k])  # (n,) for imu's rows
            self._runs(k, quiet, imu[:, 6 * k + 3:6 * k + 6])
        self.history = buf[buf.shape[0] - (w - 1):]

    @staticmethod
    def _quiet(gyro: np.ndarray, acc: np.ndarray, w: int, acc_limit: np.ndarray) -> np.ndarray:
        """(len - w + 1,) bool: the trailing window of w samples ending at each of the last
        len - w + 1 rows is quiet (a window holding a NaN never is)."""
        mean, sd, complete = trailing_window_stats(np.hstack([gyro, acc]), w)
        return (complete & (np.linalg.norm(mean[:, 0:3], axis=1) < REST_GYRO)
                & (sd[:, 3:6] < acc_limit).all(axis=1))

    def _runs(self, k: int, quiet: np.ndarray, acc: np.ndarray) -> None:
        """Add the quiet runs of one block (acc: (n, 3) its readings) to sensor k's rests;
        a run still going at the block's end stays open for the next block."""
        n = len(quiet)
        if n and not quiet[0]:  # the open run ended before this block
            self._close(k)
        edges = np.flatnonzero(np.diff(np.r_[False, quiet, False].astype(np.int8)))
        for a, b in zip(edges[0::2], edges[1::2], strict=True):
            # a run from row a continues the open run only when a == 0
            total, count, tail = self._open[k]
            self._open[k] = (total + acc[a:b].sum(axis=0), count + int(b - a),
                             np.vstack([tail, acc[a:b]])[-self.tail:])
            if b < n:  # it ends inside this block
                self._close(k)

    def _as_rest(self, k: int) -> tuple[np.ndarray, int] | None:
        """Sensor k's open run as a rest: (mean reading, samples) without its last ``tail``
        samples (the trailing window is still quiet for a few samples after a movement has
        begun), or None if that leaves fewer than ``min_count``."""
        total, count, tail = self._open[k]
        total, count = total - tail.sum(axis=0), count - tail.shape[0]
        return (total / count, count) if count >= self.min_count else None

    def _close(self, k: int) -> None:
        """End sensor k's open run, keeping it if it is a rest."""
        rest = self._as_rest(k)
        if rest is not None:
            self._rests[k].append(rest)
        self._open[k] = (np.zeros(3), 0, np.zeros((0, 3)))

    def rests(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Sensor k's rests so far (an open one included if long enough): (R, 3) mean
        readings, m/s^2, sensor frame; (R,) samples in each."""
        found = list(self._rests[k])
        rest = self._as_rest(k)
        if rest is not None:
            found.append(rest)
        if not found:
            return np.zeros((0, 3)), np.zeros(0, dtype=np.int64)
        return (np.array([m for m, _ in found]), np.array([c for _, c in found]))


@dataclass(frozen=True)
class BiasFit:
    """One sensor's sphere fit. n_rests: rests fitted; bias, sd: (3,) m/s^2, sensor frame
    (the estimate, zeros where it is not applied, and its one-sigma, NaN where no fit was
    made); radius: m/s^2, the fitted |gravity| (absorbs a scale error); resid_rms: m/s^2,
    the rests' scatter about the sphere; spread: unitless, the smallest eigenvalue of the
    rests' mean direction scatter (0: all in one orientation, 1/3: all around);
    applied: whether the estimate is used; reason: why not (None when applied)."""

    n_rests: int
    bias: np.ndarray
    sd: np.ndarray
    radius: float
    resid_rms: float
    spread: float
    applied: bool
    reason: str | None

    def as_dict(self) -> dict[str, Any]:
        return {"rests": self.n_rests,
                "bias_m_s2": [round(float(v), 5) for v in self.bias],
                "sd_m_s2": [round(float(v), 5) for v in self.sd],
                "radius_m_s2": round(float(self.radius), 5),
                "resid_rms_m_s2": round(float(self.resid_rms), 5),
                "spread": round(float(self.spread), 4), "applied": self.applied,
                "reason": self.reason}


def fit_sphere(means: np.ndarray) -> BiasFit:
    """Bias and radius of the sphere through rest readings (a robust, regularised fit).

    means: (R, 3) m/s^2, each rest's mean accelerometer reading (sensor frame). Minimises
    sum_i ((|m_i - b| - r) / s)^2 + |b|^2 / PRIOR_SD^2 over b and r: the prior holds the
    components the rests do not show at 0 (and is negligible for those they do), r absorbs
    a scale error or the local gravity. First a soft-L1 fit gives the rests' scatter s
    about the sphere (a robust estimate, at least RESID_FLOOR); rests more than OUTLIER_SIGMA
    s (and OUTLIER_MIN) off it are dropped (a "rest" in a moving vehicle), and the rest are
    fitted again; sd comes from the Gauss-Newton covariance at that solution.
    """
    m = np.asarray(means, dtype=float).reshape(-1, 3)
    n = m.shape[0]
    nan3 = np.full(3, np.nan)
    if n < MIN_RESTS:
        return BiasFit(n, np.zeros(3), nan3, float("nan"), float("nan"), 0.0, False,
                       f"{n} rests, {MIN_RESTS} needed")

    def solve(pts: np.ndarray, scale: float, loss: str):
        def resid(p: np.ndarray) -> np.ndarray:
            b, r = p[:3], p[3]
            return np.r_[(np.linalg.norm(pts - b, axis=1) - r) / scale, b / PRIOR_SD]
        p0 = np.r_[np.zeros(3), np.linalg.norm(pts, axis=1).mean()]
        return least_squares(resid, p0, loss=loss, f_scale=ROBUST_SCALE / scale,
                             x_scale=np.full(4, 0.01), method="trf")

    def off_sphere(pts: np.ndarray, p: np.ndarray) -> np.ndarray:
        return np.linalg.norm(pts - p[:3], axis=1) - p[3]

    rows = off_sphere(m, solve(m, ROBUST_SCALE, "soft_l1").x)
    scatter = max(RESID_FLOOR, 1.4826 * float(np.median(np.abs(rows))))
    keep = np.abs(rows) <= max(OUTLIER_SIGMA * scatter, OUTLIER_MIN)
    m = m[keep]
    n = m.shape[0]
    if n < MIN_RESTS:
        return BiasFit(n, np.zeros(3), nan3, float("nan"), float("nan"), 0.0, False,
                       f"{n} rests on the sphere, {MIN_RESTS} needed")
    u = m / np.linalg.norm(m, axis=1)[:, None]
    spread = float(np.linalg.eigvalsh(u.T @ u / n)[0])
    sol = solve(m, scatter, "linear")
    rows = off_sphere(m, sol.x)
    # the scatter the kept rests really have (dof-corrected) sets the one-sigma
    scatter = max(RESID_FLOOR, float(np.sqrt((rows ** 2).sum() / max(n - 4, 1))))
    sol = solve(m, scatter, "linear")
    J = sol.jac
    try:
        sd = np.sqrt(np.clip(np.diag(np.linalg.inv(J.T @ J))[:3], 0.0, None))
    except np.linalg.LinAlgError:
        sd = nan3
    b = sol.x[:3]
    rms = float(np.sqrt(np.mean(off_sphere(m, sol.x) ** 2)))
    reason = None
    if not np.isfinite(sd).all() or sd.max() > MAX_SD:
        reason = (f"{n} rests in too few orientations: one-sigma {np.nanmax(sd):.3f} m/s^2, "
                  f"{MAX_SD:g} needed")
    elif np.linalg.norm(b) > MAX_BIAS:
        reason = f"|bias| {np.linalg.norm(b):.2f} m/s^2 is implausible (above {MAX_BIAS:g})"
    return BiasFit(n, b if reason is None else np.zeros(3), sd, float(sol.x[3]), rms, spread,
                   reason is None, reason)


@dataclass(frozen=True)
class AccelBias:
    """Both arm sensors' sphere fits (upper arm, forearm)."""

    fits: tuple[BiasFit, BiasFit]

    @property
    def applied(self) -> bool:
        """Whether either sensor's bias is applied."""
        return any(f.applied for f in self.fits)

    def as_dict(self) -> dict[str, Any]:
        return {name: f.as_dict() for name, f in zip(SENSORS, self.fits, strict=True)}

    def refused(self, k: int, reason: str) -> AccelBias:
        """The same fits with sensor k's not applied, for ``reason``."""
        fits = list(self.fits)
        fits[k] = dataclasses.replace(fits[k], bias=np.zeros(3), applied=False, reason=reason)
        return AccelBias((fits[0], fits[1]))


def estimate_accel_bias(collector: RestCollector,
                        calibration: Calibration | None = None) -> AccelBias:
    """The sphere fit of each arm sensor's rests (see :func:`fit_sphere`). With the
    ``calibration`` it is to correct, a sensor whose still-period mean reading the
    calibration does not hold (files written before it was kept) is not applied: its
    mounting could not be re-aligned."""
    est = AccelBias((fit_sphere(collector.rests(0)[0]), fit_sphere(collector.rests(1)[0])))
    for k, name in enumerate(SENSORS):
        if calibration is not None and calibration.sensor(name).acc_mean is None \
                and est.fits[k].applied:
            est = est.refused(k, "the calibration file does not hold the still period's mean "
                                 "reading (acc_mean_m_s2); calibrate again to use it")
    return est


def corrected_calibration(calibration: Calibration, estimate: AccelBias) -> Calibration:
    """``calibration`` with each applied bias (``acc_bias``, subtracted from the readings
    by the tracker) and its mounting re-aligned on the corrected still-period mean.

    The still-period alignment turned the mounting so that the mean reading a points along
    the model's gravity; with the bias b known it should have used a - b. So the mounting
    R_segment_sensor becomes R_segment_sensor D, D the smallest rotation taking a - b to a
    (both in the sensor frame); whatever else was estimated (self-calibration about the long
    axis, functional axes) stays. A sensor without a stored still-period mean (calibration
    files from before it was kept) must not be applied (:func:`estimate_accel_bias` with the
    calibration sees to it).
    """
    out = {}
    for name, fit in zip(SENSORS, estimate.fits, strict=True):
        sc = calibration.sensor(name)
        if not fit.applied:
            continue
        if sc.acc_mean is None:
            raise ValueError(f"{name}: a bias to apply but no acc_mean to re-align on "
                             "(estimate_accel_bias(collector, calibration) refuses it)")
        a = np.asarray(sc.acc_mean, dtype=float)
        D = rotation_between(a - fit.bias, a)  # D @ (a - b) is along a (sensor frame)
        out[name] = dataclasses.replace(sc, mounting=sc.mounting @ D,
                                        acc_bias=np.array(fit.bias, dtype=float))
    return dataclasses.replace(calibration, **out) if out else calibration


def tilt_change_deg(calibration: Calibration, estimate: AccelBias) -> np.ndarray:
    """(2,) deg, how far :func:`corrected_calibration` turns each mounting (0: not)."""
    out = np.zeros(2)
    for k, (name, fit) in enumerate(zip(SENSORS, estimate.fits, strict=True)):
        a = calibration.sensor(name).acc_mean
        if fit.applied and a is not None:
            a = np.asarray(a, dtype=float)
            c = (a - fit.bias) @ a / (np.linalg.norm(a - fit.bias) * np.linalg.norm(a))
            out[k] = float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))
    return out


def still_acc_sd(calibration: Calibration) -> np.ndarray:
    """(2, 3) m/s^2, the still period's accelerometer sd of the two arm sensors."""
    return np.array([np.asarray(calibration.sensor(n).acc_std, dtype=float) for n in SENSORS])


__all__ = ["AccelBias", "BiasFit", "RestCollector", "corrected_calibration",
           "estimate_accel_bias", "fit_sphere", "still_acc_sd", "tilt_change_deg"]
