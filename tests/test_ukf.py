"""The unscented Kalman filter: against a plain Kalman filter, across chunks, across engines."""

from __future__ import annotations

import numpy as np
import pytest

from armtrack.config import default_config
from armtrack.model import ArmModel
from armtrack.ukf import (
    _predict,
    make_params,
    process_matrices,
    run_filter,
    sigma_points,
    sigma_weights,
    unscented_update,
)


def kalman_step(x, P, z, H, R):
    """Textbook KF update (Joseph form), written independently of armtrack.ukf."""
    S = H @ P @ H.T + np.diag(R)
    K = P @ H.T @ np.linalg.inv(S)
    x = x + K @ (z - H @ x)
    IKH = np.eye(len(x)) - K @ H
    return x, IKH @ P @ IKH.T + K @ np.diag(R) @ K.T


@pytest.mark.parametrize("n", [15, 21])
def test_ukf_equals_kalman_filter_on_a_linear_model(n):
    """With a linear measurement the unscented transform is exact: UKF == KF. The UKF side
    uses the filter's own prediction (ukf._predict, as run_filter does) and update; the KF
    side plain matrix algebra. Compared after every sample, not only at the end."""
    rng = np.random.default_rng(0)
    F, Q = process_matrices(1 / 128, 0.9, 1.0, n_bias=n - 15, bias_walk_var=1e-6)
    H = rng.normal(size=(12, n))
    R = rng.uniform(0.001, 0.05, size=12)
    Wm, Wc, c = sigma_weights(n)
    x_u = x_k = rng.normal(size=n)
    A = rng.normal(size=(n, n))
    P_u = P_k = A @ A.T / n + 0.1 * np.eye(n)
    for k in range(200):
        z = rng.normal(size=12)
        if k % 7 == 3:
            z[[1, 5, 9]] = np.nan  # partly missing: the update uses the other rows only
        x_u, P_u = _predict(x_u, P_u, F, Q)
        x_k, P_k = F @ x_k, F @ P_k @ F.T + Q
        X = sigma_points(x_u, P_u, c)
        Zs = X @ H.T
        x_u, P_u, used, _, _, _ = unscented_update(x_u, P_u, X, Zs, z, R, Wm, Wc, np.zeros(12))
        ok = np.isfinite(z)
        assert used == ok.sum()
        x_k, P_k = kalman_step(x_k, P_k, z[ok], H[ok], R[ok])
        # Both are exact; they differ by the rounding of two different algebraic routes.
        # Measured over the 200 samples: |dx| <= 3.7e-12 (|x| ~ 1.5), |dP| <= 3.7e-14
        # (|P| ~ 0.07), n = 21 the larger; 1e-10 and 1e-12 leave ~30x for other BLAS/libm.
        # An error in a weight or a gain term is of the order of x and P themselves.
        np.testing.assert_allclose(x_u, x_k, rtol=0, atol=1e-10)
        np.testing.assert_allclose(P_u, P_k, rtol=0, atol=1e-12)


def test_all_nan_sample_is_predict_only():
    rng = np.random.default_rng(1)
    n = 15
    Wm, Wc, c = sigma_weights(n)
    x = rng.normal(size=n)
    P = np.eye(n)
    X = sigma_points(x, P, c)
    x2, P2, used, _, _, _ = unscented_update(x, P, X, X[:, :12], np.full(12, np.nan),
                                       np.ones(12), Wm, Wc, np.zeros(12))
    assert used == 0
    assert np.array_equal(x2, x) and np.array_equal(P2, P)


def test_gate_bounds_the_normalised_innovation():
    """An outlier of 100 sigma moves the state as an innovation of exactly `gate` sigma."""
    n = 15
    Wm, Wc, c = sigma_weights(n)
    H = np.zeros((12, n))
    H[0, 0] = 1.0
    for i in range(1, 12):
        H[i, i] = 1.0
    x = np.zeros(n)
    P = np.eye(n)
    R = np.full(12, 1.0)
    X = sigma_points(x, P, c)
    z = np.zeros(12)
    z[0] = 100.0 * np.sqrt(2.0)  # S_00 = P_00 + R_0 = 2 -> 100 sigma
    x_g, _, _, n_g, _, _ = unscented_update(x, P, X, X @ H.T, z, R, Wm, Wc, np.full(12, 3.0))
    assert n_g == 1
    # inflated R makes S = (nu / 3)^2; the gain P/S moves x by P nu / S = 3 sqrt(S) ... exactly:
    S = (z[0] / 3.0) ** 2
    np.testing.assert_allclose(x_g[0], z[0] / S, rtol=1e-12)


def _arm_measurements(m, n=600, seed=5):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 128
    w = np.array([1.1, 0.9, 1.7, 2.1, 1.3])
    q = 0.5 * np.sin(np.outer(t, w))
    dq = 0.5 * w * np.cos(np.outer(t, w))
    ddq = -0.5 * w * w * np.sin(np.outer(t, w))
    Z = m.measure(q, dq, ddq)
    Z += rng.normal(size=Z.shape) * np.sqrt(np.tile([0.001] * 3 + [0.01] * 3, 2))
    return q, Z


@pytest.mark.parametrize("n_bias", [0, 6])
def test_split_run_equals_one_run(n_bias):
    m = ArmModel(default_config())
    _, Z = _arm_measurements(m)
    p = make_params(1 / 128, 1.0, 1.0, 0.001, 0.01, gate=4.0, n_bias=n_bias,
                    bias_walk_var=1e-8)
    x0 = np.zeros(15 + n_bias)
    P0 = np.eye(15 + n_bias) * 0.01
    whole = run_filter(Z, x0, P0, p, m)
    a = run_filter(Z[:257], x0, P0, p, m)
    b = run_filter(Z[257:], a.x_end, a.P_end, p, m, first_is_prior=False,
                   last_used=a.last_used)
    # the same floating-point operations in the same order: bit-identical
    assert np.array_equal(np.vstack([a.x, b.x]), whole.x)
    assert np.array_equal(b.P_end, whole.P_end)


def test_compiled_engine_equals_pinocchio_engine():
    m = ArmModel(default_config())
    _, Z = _arm_measurements(m, n=150)
    p = make_params(1 / 128, 1.0, 1.0, 0.001, 0.01, n_bias=6, bias_walk_var=1e-8)
    x0 = np.zeros(21)
    P0 = np.eye(21) * 0.01
    a = run_filter(Z, x0, P0, p, m, engine="compiled")
    b = run_filter(Z, x0, P0, p, m, engine="pinocchio")
    # same filter, measurement model equal to ~1e-13 (test_model): states measured to agree
    # to 4.1e-14 over the 150 samples; 1e-11 leaves 250x for rounding on other platforms
    np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-11)


def test_covariance_stays_symmetric_positive_definite_over_a_long_run():
    """20 minutes at 128 Hz with missing stretches: P stays SPD and finite, states finite."""
    m = ArmModel(default_config())
    n = 20 * 60 * 128
    rng = np.random.default_rng(9)
    t = np.arange(n) / 128
    q = 0.4 * np.sin(np.outer(t, [0.31, 0.22, 0.17, 0.5, 0.43]))
    dq = 0.4 * np.array([0.31, 0.22, 0.17, 0.5, 0.43]) * np.cos(
        np.outer(t, [0.31, 0.22, 0.17, 0.5, 0.43]))
    Z = m.measure(q, dq, np.zeros_like(q))  # slightly wrong model (ddq = 0): a stress case
    Z += rng.normal(size=Z.shape) * 0.05
    Z[50_000:50_500] = np.nan  # 4 s with no data
    p = make_params(1 / 128, 1.0, 1.0, 0.001, 0.01, gate=4.0, n_bias=6, bias_walk_var=1e-8)
    r = run_filter(Z, np.zeros(21), np.eye(21) * 0.01, p, m)
    assert np.isfinite(r.x).all()
    assert r.n_skipped == 500
    np.testing.assert_allclose(r.P_end, r.P_end.T, rtol=0, atol=0)  # symmetric by design
    assert np.linalg.eigvalsh(r.P_end).min() > 0
    # the elbow and pronation still follow the truth at the end (a sanity bound, not an
    # accuracy target): measured 0.12 deg mean over the last 1000 samples; 0.5 deg is 4x
    # that. (The shoulder angles are not checked: without magnetometers their heading
    # combination is unobservable and has drifted by tens of degrees after 20 min.)
    err = np.rad2deg(np.abs(r.x[-1000:, 3:5] - q[-1000:, 3:5])).mean()
    assert err < 0.5
