"""The optical recording's start on an inertial recording's clock, from how fast things turn.

Optical and inertial systems rarely share a clock. Marker clusters fixed on (or near) the
sensors turn with them, so the clusters' angular speed and the gyroscopes' angular speed
are the same signal on two clocks (speed is frame-free: no mounting or alignment needed).
:func:`estimate_start_s` finds the optical start S (frame i at i / rate + S on the inertial
clock) that maximises their Pearson correlation: first over whole optical frames (every lag
with enough overlap, by FFT), then to a fraction of a frame (bounded scalar search). The real
data README estimated its trials' starts this way; :func:`estimate_start_s` reproduces them
within a few milliseconds (tests/test_sync.py).

Arrays in, numbers out: no file is opened here (``armtrack optical --sync-to`` reads them).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar
from scipy.signal import correlate

MIN_SYNC_R = 0.8  # a weaker best correlation is not trusted (wrong trial or clusters)
MIN_OVERLAP_FRACTION = 0.5  # lags where less of the optical recording overlaps are not tried


@dataclass(frozen=True)
class SyncEstimate:
    """start_s: s, the optical recording's first frame on the inertial clock; r: Pearson
    correlation of the two angular speeds there; overlap_s: s of optical frames compared."""

    start_s: float
    r: float
    overlap_s: float


def cluster_angular_speed(points: np.ndarray, rate: float) -> np.ndarray:
    """(N,) rad/s angular speed of a marker cluster, by central differences.

    points: (N, K, 3) positions (any length unit) of K >= 3 markers of one rigid cluster,
    NaN where missing; rate: frames per second. Frame k gets the angle of the rotation from
    frame k-1 to frame k+1 (Kabsch fits to the first complete frame), times rate / 2; the
    first and last frames, and the frames either side of a missing one, are NaN.
    """
    from .optical import cluster_motion

    P = np.asarray(points, dtype=np.float64)
    ok = np.all(np.isfinite(P), axis=(1, 2))
    out = np.full(P.shape[0], np.nan)
    if ok.sum() < 3:
        return out
    R, _ = cluster_motion(P[np.flatnonzero(ok)[0]], P)
    rel = np.einsum("nji,njk->nik", R[:-2], R[2:])  # R_{k-1}^T R_{k+1}
    cos = (np.trace(rel, axis1=1, axis2=2) - 1.0) / 2.0
    out[1:-1] = np.arccos(np.clip(cos, -1.0, 1.0)) * rate / 2.0
    return out


def _pearson_at(start_s: float, t_opt: np.ndarray, opt: np.ndarray, t_imu: np.ndarray,
                imu: np.ndarray) -> tuple[float, int]:
    x = np.interp(t_opt + start_s, t_imu, imu, left=np.nan, right=np.nan)
    m = np.isfinite(x) & np.isfinite(opt)
    if m.sum() < 3:
        return -1.0, 0
    a, b = x[m] - x[m].mean(), opt[m] - opt[m].mean()
    den = math.sqrt(float(a @ a) * float(b @ b))
    return (float(a @ b) / den if den > 0 else -1.0), int(m.sum())


def estimate_start_s(opt_speed: np.ndarray, opt_rate: float, imu_time_s: np.ndarray,
                     imu_speed: np.ndarray,
                     min_overlap_fraction: float = MIN_OVERLAP_FRACTION) -> SyncEstimate:
    """The optical start S on the inertial clock that best lines up the two angular speeds.

    opt_speed: (M,) rad/s, optical frame i at i / opt_rate + S (e.g. the sum of the clusters'
    :func:`cluster_angular_speed`); imu_time_s: (N,) s, increasing; imu_speed: (N,) rad/s at
    those times (the sum of the same segments' gyroscope norms). NaN samples are left out.
    Every whole-frame lag at which at least ``min_overlap_fraction`` of the optical frames
    fall inside the inertial recording is tried (exact Pearson r per lag, by FFT), then the
    best one is refined within one frame either side. Raises ValueError when no lag has
    that overlap.
    """
    y = np.asarray(opt_speed, dtype=np.float64)
    t_imu = np.asarray(imu_time_s, dtype=np.float64)
    v = np.asarray(imu_speed, dtype=np.float64)
    dt = 1.0 / float(opt_rate)
    m_opt = y.shape[0]
    t_opt = np.arange(m_opt) * dt
    # the inertial speed on the optical frame spacing, from its first sample
    grid = t_imu[0] + np.arange(int(np.floor((t_imu[-1] - t_imu[0]) / dt)) + 1) * dt
    x = np.interp(grid, t_imu, np.where(np.isfinite(v), v, np.nan))
    # lag L: optical frame i against grid sample i + L, i.e. S = t_imu[0] + L dt
    mx, my = np.isfinite(x), np.isfinite(y)
    x0, y0 = np.where(mx, x, 0.0), np.where(my, y, 0.0)
    fx, fy = mx.astype(float), my.astype(float)

    def corr(a: np.ndarray, b: np.ndarray) -> np.ndarray:  # sum_i a[i + L] b[i], every L
        return correlate(a, b, mode="full", method="fft")

    n = np.rint(corr(fx, fy))
    sx, sy = corr(x0, fy), corr(fx, y0)
    sxx, syy, sxy = corr(x0 * x0, fy), corr(fx, y0 * y0), corr(x0, y0)
    lags = np.arange(-(m_opt - 1), x.shape[0])
    with np.errstate(invalid="ignore", divide="ignore"):
        cov = sxy - sx * sy / n
        var = (sxx - sx * sx / n) * (syy - sy * sy / n)
        r = np.where((n >= max(3, min_overlap_fraction * my.sum())) & (var > 0),
                     cov / np.sqrt(np.abs(var)), -np.inf)
    if not np.isfinite(r).any():
        raise ValueError("the two recordings never overlap by "
                         f"{100 * min_overlap_fraction:.0f} % of the optical frames")
    s0 = t_imu[0] + lags[int(np.argmax(r))] * dt
    res = minimize_scalar(lambda s: -_pearson_at(s, t_opt, y, t_imu, v)[0],
                          bounds=(s0 - dt, s0 + dt), method="bounded",
                          options={"xatol": 1e-6})
    start = float(res.x)
    r_best, used = _pearson_at(start, t_opt, y, t_imu, v)
    r0, used0 = _pearson_at(s0, t_opt, y, t_imu, v)
    if r0 > r_best:  # the bounded search never returns worse than its starting point
        start, r_best, used = float(s0), r0, used0
    return SyncEstimate(start_s=start, r=r_best, overlap_s=used * dt)
