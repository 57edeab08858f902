"""The Rauch-Tung-Striebel smoother: exact on a linear model, better than the filter, and
independent of how the recording is cut into blocks."""

from __future__ import annotations

import dataclasses

import numpy as np

from armtrack.config import default_config
from armtrack.simulate import simulate
from armtrack.simulate.sensors import SensorErrors
from armtrack.tracker import SMOOTH_LAG, SMOOTH_SEGMENT, track_recording
from armtrack.ukf import (
    process_matrices,
    rts_backward,
    sigma_points,
    sigma_weights,
    unscented_update,
)


def test_smoother_equals_the_batch_least_squares_solution():
    """Linear Gaussian model: the smoothed means are the MAP trajectory, which we get here
    by solving the whole problem's normal equations at once (no recursion at all)."""
    rng = np.random.default_rng(0)
    n, m, N = 15, 12, 40
    F, Q = process_matrices(1 / 128, 0.95, 1.0)
    Q = Q + 1e-4 * np.eye(n)  # full rank, so the batch problem has Q^-1
    H = rng.normal(size=(m, n))
    R = rng.uniform(0.01, 0.1, size=m)
    x0 = rng.normal(size=n)
    P0 = np.eye(n) * 0.5
    Z = rng.normal(size=(N, m))
    Wm, Wc, c = sigma_weights(n)
    xf = np.empty((N, n))
    Pf = np.empty((N, n, n))
    x, P = x0, P0
    for k in range(N):
        if k:
            x, P = F @ x, F @ P @ F.T + Q
        X = sigma_points(x, P, c)
        x, P, _, _, _, _ = unscented_update(x, P, X, X @ H.T, Z[k], R, Wm, Wc, np.zeros(m))
        xf[k], Pf[k] = x, P
    xs, _ = rts_backward(xf, Pf, np.zeros(N, dtype=bool), F, F, Q, xf[-1], Pf[-1])
    # batch: minimise |x_0 - x0|^2_P0^-1 + sum |x_k+1 - F x_k|^2_Q^-1 + sum |z_k - H x_k|^2_R^-1
    A = np.zeros((N * n, N * n))
    b = np.zeros(N * n)
    P0i, Qi, Ri = np.linalg.inv(P0), np.linalg.inv(Q), np.diag(1 / R)
    A[:n, :n] += P0i
    b[:n] += P0i @ x0
    for k in range(N):
        s = slice(k * n, (k + 1) * n)
        A[s, s] += H.T @ Ri @ H
        b[s] += H.T @ Ri @ Z[k]
        if k + 1 < N:
            t = slice((k + 1) * n, (k + 2) * n)
            A[s, s] += F.T @ Qi @ F
            A[t, t] += Qi
            A[s, t] -= F.T @ Qi
            A[t, s] -= Qi @ F
    batch = np.linalg.solve(A, b).reshape(N, n)
    # two exact solutions of the same problem: agreement to rounding. cond(A) = 3.2e5 and
    # |x| <= 2.2, so rounding is ~cond * eps * |x| ~ 1.5e-10; measured 2.4e-12 (rates,
    # accelerations) and 1.6e-12 (angles). 1e-9 is 7x the rounding bound; an error in the
    # smoother gain is of the order of x itself.
    np.testing.assert_allclose(xs[:, 5:], batch[:, 5:], rtol=0, atol=1e-9)
    np.testing.assert_allclose(xs[:, :5], batch[:, :5], rtol=0, atol=1e-9)


def _rmse_pair(errors, **kw):
    sim = simulate("touch-nose", default_config(), seed=0, errors=errors, **kw)
    rec = sim.recording()
    k = int(3 * sim.fs)
    # the smoother alone: the long-axis self-calibration (tested in test_selfcal.py) off
    cfg = sim.nominal_config
    cfg = cfg.replace(calibration=dataclasses.replace(cfg.calibration, self_calibration="off"))
    out = {}
    for smooth in (False, True):
        res = track_recording(rec, cfg, smooth=smooth)
        e = res.angles_deg[k:] - np.rad2deg(sim.q[k:])
        out[smooth] = np.sqrt((e ** 2).mean(axis=0))
    return out[False], out[True]


def test_smoother_is_more_accurate_than_the_filter():
    """Paper noise: every angle improves (noise is what smoothing removes). Realistic
    sensors: the sum over angles improves; constant errors (mounting, lengths) stay, so a
    single angle may not. Measured sums: noise 0.82 -> 0.48 deg (ratio 0.59, every angle
    by 21-53 %; asserted below 0.7), realistic 1.96 -> 1.94 deg (asserted only as an
    improvement: the constant errors dominate there)."""
    f, s = _rmse_pair(SensorErrors(), repetitions=3)
    assert np.all(s < f)
    assert s.sum() < 0.7 * f.sum()
    f, s = _rmse_pair(SensorErrors.realistic(), repetitions=3)
    assert s.sum() < f.sum()


def test_smoothing_does_not_depend_on_the_block_size():
    sim = simulate("daily", default_config(), seed=1, errors=SensorErrors(), duration_s=100.0)
    rec = sim.recording()
    assert len(rec) > SMOOTH_SEGMENT + SMOOTH_LAG  # crosses a segment boundary
    cfg = sim.nominal_config  # the smoother alone (the self-calibration has its own tests)
    cfg = cfg.replace(calibration=dataclasses.replace(cfg.calibration, self_calibration="off"))
    a = track_recording(rec, cfg, smooth=True, chunk_size=1 << 20)
    b = track_recording(rec, cfg, smooth=True, chunk_size=777)
    assert np.array_equal(a.angles_deg, b.angles_deg)
    assert np.array_equal(a.sd_deg, b.sd_deg)
    f = track_recording(rec, cfg)
    # the smoother's uncertainty is never larger than the filter's (it uses more data)
    assert np.all(a.sd_deg <= f.sd_deg + 1e-9)
