"""A hand-written unscented Kalman filter for the arm (no filter library).

State x (n = 15, 21 or 27 with gyro-bias and mounting states), in this order:

    x[0:5]   q     joint angles, rad (contract order)
    x[5:10]  dq    joint angular velocities, rad/s
    x[10:15] ddq   joint angular accelerations, rad/s^2
    x[15:21] b     gyro biases, rad/s: upper-arm sensor (3), forearm sensor (3)  [optional]
    next 6   m     mounting errors, rad: rotation vector per sensor, sensor frame, with
                   R_segment_sensor(true) = R_model Exp(m)  [optional]

With the carrying joint (``[arm] carrying_joint``) the chain has J = 6 joints (flexion,
abduction, rotation, elbow flexion, carrying, pronation) and the three joint blocks are
x[0:6], x[6:12], x[12:18]; everything after them moves up by 3. Below, "5" and "15" read
J and 3J.

Textbook names, used once and for all: x the state mean, P its covariance,
F the (linear) process matrix, Q the process noise covariance, R the
measurement noise covariance (diagonal here), z the measurement (12 IMU
readings, :mod:`armtrack.model` column order), K the Kalman gain, S the
innovation covariance.

Process model (seed paper eqs. 3-5, constant acceleration with an AR(1)
acceleration): q+ = q + T dq + T^2/2 ddq, dq+ = dq + T ddq, ddq+ = alpha ddq + u,
b+ = b + w. It is linear, so the prediction is the exact x = F x, P = F P F^T + Q
(no sigma points needed). The measurement model is nonlinear; the update uses
2n+1 sigma points x +- c L[:, i] with L the lower Cholesky factor of P and
c = sqrt(n + lambda). Because of the state order and L's triangular shape, the
sigma points of columns 5..n-1 keep the mean q: the kernel computes the
q-dependent poses only 11 (2J+1) times per sample instead of 2n+1 (see ``_measure_sigma``).
With magnetometers the measurement has 18 rows (12:18 the two field directions).

Robustness: P is symmetrised after each update; if its Cholesky factor fails
(never seen in tests, kept for hours-long runs) a small diagonal load is added.
Measurements that are NaN are left out of the update (a whole NaN row = predict
only). A row whose gate g > 0 (accelerometers: ``[filter] gate_sigma``; magnetometers:
``mag_gate_sigma``; gyroscopes: never) has its R entry inflated when its innovation lies
beyond g standard deviations, so that it counts as exactly g sigma (Huber-type robust
update): it absorbs violent movement onsets, soft-tissue spikes and magnetic disturbance.
After each update the angles are wrapped to (-pi, pi] and, with range-of-motion limits,
projected back inside them. The summed innovation negative log-likelihood is returned
(model fit: the mounting self-calibration minimises it). The Rauch-Tung-Striebel smoother
(:func:`rts_backward`) runs over stored filtered covariances.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numba import njit

from .config import CARRYING_JOINT
from .model import chain_mag, chain_measure, chain_poses, rodrigues, still_base

ROM_SD_RAD = 0.0  # range-of-motion limits are hard (estimate projection, see _rom_update)


@dataclass(frozen=True)
class UKFParams:
    """Derived constants of one filter run (built by :func:`make_params`).

    F: (n, n) process matrix; Q: (n, n) process noise covariance; F_hold: (n, n) the
    process matrix used after a sample without any measurement (see :func:`hold_matrix`);
    R: (18,) measurement noise variances (IMU rows 0:12, (rad/s)^2 gyro and (m/s^2)^2 acc,
    model column order; magnetometer rows 12:18, unitless);
    Wm, Wc: (2n+1,) sigma-point weights; c: sigma-point spread;
    gate: (18,) robust-update threshold in sigma per measurement (0 = off); the config's
    ``gate_sigma`` applies to the accelerometer rows only: a gyro innovation at a movement
    onset is information about the onset, an accelerometer one mostly model error.
    bias_off, mount_off: state index of the first gyro-bias / mounting-error state (-1: none);
    rom_lo, rom_hi: (J,) rad range-of-motion limits (-inf, inf: none); Q_hold: (n, n) the
    process noise used with F_hold (None: Q; :attr:`Qh` gives the one in use).
    """

    F: np.ndarray
    Q: np.ndarray
    F_hold: np.ndarray
    R: np.ndarray
    Wm: np.ndarray
    Wc: np.ndarray
    c: float
    gate: np.ndarray
    bias_off: int = -1  # index of the first gyro-bias state, -1 = none
    mount_off: int = -1  # index of the first mounting-error state, -1 = none
    rom_lo: np.ndarray = field(default_factory=lambda: np.full(5, -np.inf))  # (J,) rad
    rom_hi: np.ndarray = field(default_factory=lambda: np.full(5, np.inf))  # (J,) rad
    rom_var: float = ROM_SD_RAD ** 2  # unused by the projection (kept for a soft variant)
    # (n, n) the process noise of a prediction with F_hold (None: Q): Q plus the rates'
    # uncertainty while no sensor says where the arm went (see hold_noise)
    Q_hold: np.ndarray | None = None

    @property
    def Qh(self) -> np.ndarray:
        """(n, n) the process noise of a prediction with F_hold: Q_hold, or Q when None."""
        return self.Q if self.Q_hold is None else self.Q_hold

    @property
    def n(self) -> int:
        return int(self.F.shape[0])


def process_matrices(dt: float, alpha: float, accel_var: float, n_bias: int = 0,
                     bias_walk_var: float = 0.0, n_mount: int = 0,
                     mount_walk_var: float = 0.0, n_joints: int = 5,
                     carrying_accel_var: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """F (n, n) and Q (n, n) for sample period ``dt`` s, n = 3 n_joints + n_bias + n_mount.

    alpha: AR(1) coefficient of the accelerations (unitless); accel_var: (rad/s^2)^2
    variance of u per sample; bias_walk_var: (rad/s)^2 per second of the bias random walk
    (per sample: bias_walk_var * dt); mount_walk_var: rad^2 per second of the
    mounting-error random walk; n_joints: 5, or 6 with the carrying joint (joint 4), whose
    u has variance carrying_accel_var ((rad/s^2)^2) per sample.
    """
    J = n_joints
    b0 = 3 * J
    n = b0 + n_bias + n_mount
    F = np.eye(n)
    eye = np.eye(J)
    F[0:J, J:2 * J] = dt * eye
    F[0:J, 2 * J:3 * J] = 0.5 * dt * dt * eye
    F[J:2 * J, 2 * J:3 * J] = dt * eye
    F[2 * J:3 * J, 2 * J:3 * J] = alpha * eye
    Q = np.zeros((n, n))
    Q[2 * J:3 * J, 2 * J:3 * J] = accel_var * eye
    if J == 6:
        Q[2 * J + CARRYING_JOINT, 2 * J + CARRYING_JOINT] = carrying_accel_var
    if n_bias:
        Q[b0:b0 + n_bias, b0:b0 + n_bias] = bias_walk_var * dt * np.eye(n_bias)
    if n_mount:
        Q[b0 + n_bias:, b0 + n_bias:] = mount_walk_var * dt * np.eye(n_mount)
    return F, Q


HOLD_TIME_CONSTANT_S = 0.25
# deg/s: one sigma of a joint rate in a data gap, about which nothing is measured (arm
# movement in daily life: tens of deg/s); see hold_noise
HOLD_RATE_SD_DEG_S = 30.0


def hold_noise(dt: float, Q: np.ndarray, n_joints: int = 5) -> np.ndarray:
    """(n, n) process noise of a prediction through a data gap (with :func:`hold_matrix`).

    dt: s, sample period; Q: (n, n) the normal process noise (:func:`process_matrices`),
    to which the rates' variance below is added (the copy is returned).

    The rates decay to rest with HOLD_TIME_CONSTANT_S, but the arm may just as well have
    kept moving: each rate is an Ornstein-Uhlenbeck process of stationary one-sigma
    HOLD_RATE_SD_DEG_S (variance added per sample: sd^2 (1 - decay^2)), so the angles'
    one-sigma grows through the gap as far as the arm could have gone (about 5 deg after
    0.3 s, 27 deg after 2 s), instead of staying at its value before it.
    """
    J = n_joints
    decay = np.exp(-dt / HOLD_TIME_CONSTANT_S)
    Qh = Q.copy()
    Qh[J:2 * J, J:2 * J] += (np.deg2rad(HOLD_RATE_SD_DEG_S) ** 2 * (1.0 - decay * decay)
                             * np.eye(J))
    return Qh


def hold_matrix(dt: float, n_extra: int = 0, n_joints: int = 5) -> np.ndarray:
    """(n, n) process matrix for data gaps: the arm is assumed to come to rest.

    Extrapolating a constant acceleration through a gap of seconds throws the angles
    around by whole turns; instead the acceleration is dropped and the velocity decays
    with a time constant of HOLD_TIME_CONSTANT_S, while P still grows by the process noise
    each sample (:func:`hold_noise`). dt: s; n = 3 n_joints + n_extra (bias and mounting
    states, held constant).
    """
    J = n_joints
    n = 3 * J + n_extra
    F = np.eye(n)
    decay = np.exp(-dt / HOLD_TIME_CONSTANT_S)
    eye = np.eye(J)
    F[0:J, J:2 * J] = dt * eye
    F[J:2 * J, J:2 * J] = decay * eye
    F[2 * J:3 * J, 2 * J:3 * J] = 0.0 * eye
    return F


def sigma_weights(n: int, alpha: float = 1.0, beta: float = 2.0,
                  kappa: float = 0.0) -> tuple[np.ndarray, np.ndarray, float]:
    """Scaled unscented transform weights (Wan & van der Merwe): Wm, Wc (2n+1,), spread c.

    The defaults (alpha 1, kappa 0) give lambda = 0: the central point has zero mean
    weight, every other point 1/(2n), and spread c = sqrt(n).
    """
    lam = alpha * alpha * (n + kappa) - n
    Wm = np.full(2 * n + 1, 0.5 / (n + lam))
    Wc = Wm.copy()
    Wm[0] = lam / (n + lam)
    Wc[0] = lam / (n + lam) + (1.0 - alpha * alpha + beta)
    return Wm, Wc, float(np.sqrt(n + lam))


def make_params(dt: float, alpha: float, accel_var: float, gyro_var: float, acc_var: float,
                gate: float = 0.0, n_bias: int = 0, bias_walk_var: float = 0.0,
                n_mount: int = 0, mount_walk_var: float = 0.0, mag_var: float = 1.0,
                mag_gate: float = 3.0, n_joints: int = 5,
                carrying_accel_var: float = 0.0) -> UKFParams:
    """All derived constants of a filter run from the physical parameters (units as above).

    dt: s; gyro_var: (rad/s)^2 and acc_var: (m/s^2)^2, measurement noise variances; gate:
    sigma, robust threshold of the accelerometer rows (0 = off); n_bias: 0 or 6 gyro-bias
    states; n_mount: 0 or 6 mounting-error states (a small rotation vector per sensor, rad,
    sensor frame: R_true = R_model Exp(m)); mag_var: unitless
    (the rows are the field over the still period's magnitude) and mag_gate: sigma, of the
    magnetometer rows 12:18 (used when Z has 18 columns);
    n_joints: 5, or 6 with the carrying joint (its u variance carrying_accel_var per sample).
    """
    if n_bias not in (0, 6) or n_mount not in (0, 6):
        raise ValueError("n_bias and n_mount must be 0 or 6")
    if n_joints not in (5, 6):
        raise ValueError("n_joints must be 5 or 6")
    F, Q = process_matrices(dt, alpha, accel_var, n_bias, bias_walk_var, n_mount,
                            mount_walk_var, n_joints, carrying_accel_var)
    b0 = 3 * n_joints
    n = b0 + n_bias + n_mount
    R = np.array([gyro_var] * 3 + [acc_var] * 3 + [gyro_var] * 3 + [acc_var] * 3
                 + [mag_var] * 6)
    Wm, Wc, c = sigma_weights(n)
    gates = np.array(([0.0] * 3 + [float(gate)] * 3) * 2 + [float(mag_gate)] * 6)
    return UKFParams(F=F, Q=Q, F_hold=hold_matrix(dt, n_bias + n_mount, n_joints), R=R,
                     Q_hold=hold_noise(dt, Q, n_joints),
                     Wm=Wm, Wc=Wc, c=c, gate=gates, bias_off=b0 if n_bias else -1,
                     mount_off=b0 + n_bias if n_mount else -1,
                     rom_lo=np.full(n_joints, -np.inf), rom_hi=np.full(n_joints, np.inf))


# ---------------------------------------------------------------------------------------
# Compiled pieces, shared by both engines.
# ---------------------------------------------------------------------------------------


@njit(cache=True)
def _predict(x, P, F, Q):
    """Exact linear prediction of x (n,), P (n, n): returns F x, F P F^T + Q (symmetrised)."""
    x2 = F @ x
    P2 = F @ P @ F.T + Q
    return x2, 0.5 * (P2 + P2.T)


@njit(cache=True)
def _safe_cholesky(P):
    """Lower Cholesky factor of P; adds a growing diagonal load if P lost definiteness."""
    n = P.shape[0]
    load = 0.0
    scale = 0.0
    for i in range(n):
        scale = max(scale, abs(P[i, i]))
    for _ in range(12):
        A = P.copy()
        if load > 0.0:
            for i in range(n):
                A[i, i] += load
        ok = True
        L = np.zeros_like(A)
        for j in range(n):
            s = A[j, j]
            for k in range(j):
                s -= L[j, k] * L[j, k]
            if not (s > 0.0):
                ok = False
                break
            L[j, j] = np.sqrt(s)
            inv = 1.0 / L[j, j]
            for i in range(j + 1, n):
                t = A[i, j]
                for k in range(j):
                    t -= L[i, k] * L[j, k]
                L[i, j] = t * inv
        if ok:
            return L
        load = max(load * 10.0, 1e-12 * max(scale, 1e-300))
    return L


@njit(cache=True)
def sigma_points(x, P, c):
    """(2n+1, n) sigma points x, x + c L_i, x - c L_i of x (n,), P (n, n) (L lower Cholesky
    factor of P, :func:`_safe_cholesky`)."""
    n = x.shape[0]
    L = _safe_cholesky(P)
    X = np.empty((2 * n + 1, n))
    X[0] = x
    for i in range(n):
        for r in range(n):
            X[1 + i, r] = x[r] + c * L[r, i]
            X[1 + n + i, r] = x[r] - c * L[r, i]
    return X


@njit(cache=True)
def _chol_inplace(A, m):
    """Lower Cholesky factor of A[:m, :m] in place (upper part left as is). False if not PD."""
    for j in range(m):
        s = A[j, j]
        for k in range(j):
            s -= A[j, k] * A[j, k]
        if not (s > 0.0):
            return False
        d = np.sqrt(s)
        A[j, j] = d
        inv = 1.0 / d
        for i in range(j + 1, m):
            t = A[i, j]
            for k in range(j):
                t -= A[i, k] * A[j, k]
            A[i, j] = t * inv
    return True


NLL_HUBER = 3.0  # sigma: innovations beyond it count linearly in the NLL (model-fit measure)


@njit(cache=True)
def unscented_update(x, P, X, Zs, z, R, Wm, Wc, gate):
    """Measurement update from sigma points X (2n+1, n) and their predictions Zs (2n+1, m),
    m = 12 (IMU) or 18 (with the magnetometer rows).

    x: (n,), P: (n, n) the predicted state; z: (m,) the measurement (model column order,
    units of :func:`run_filter`'s Z), rows that are not finite are left out; R: (m,) noise
    variances; Wm, Wc: (2n+1,) weights; gate: (m,) per-row robust threshold in sigma
    (0 = off). Returns (x, P, n_used, n_gated, nll, nis) with nll the innovation's
    negative log-likelihood 0.5 (nu^T S^-1 nu + log det S), robust (Huber beyond NLL_HUBER
    sigma), 0 without measurements, and nis the normalised innovation squared nu^T S^-1 nu
    (a consistent filter averages 1 per row used). Plain loops:
    S is at most 18 x 18 and Pxz n x 18, too small for BLAS calls to pay.
    """
    n = x.shape[0]
    m_all = z.shape[0]
    idx = np.empty(m_all, dtype=np.int64)
    m = 0
    # gyro rows first, then the others: a fixed order, since the robust NLL below whitens
    # the innovation in it (the update itself does not depend on the order)
    for i in (0, 1, 2, 6, 7, 8):
        if i < m_all and np.isfinite(z[i]):
            idx[m] = i
            m += 1
    for i in range(m_all):
        if (3 <= i < 6 or i >= 9) and np.isfinite(z[i]):
            idx[m] = i
            m += 1
    if m == 0:
        return x, P, 0, 0, 0.0, 0.0
    ns = X.shape[0]
    zbar = np.zeros(m)
    for s in range(ns):
        w = Wm[s]
        for i in range(m):
            zbar[i] += w * Zs[s, idx[i]]
    dZ = np.empty((ns, m))  # weighted deviations Wc * (Z - zbar)
    dZw = np.empty((ns, m))
    dX = np.empty((ns, n))
    for s in range(ns):
        for i in range(m):
            d = Zs[s, idx[i]] - zbar[i]
            dZ[s, i] = d
            dZw[s, i] = Wc[s] * d
        for r in range(n):
            dX[s, r] = X[s, r] - x[r]
    S = np.zeros((m, m))  # innovation covariance Pzz + R
    Pxz = np.zeros((n, m))
    for s in range(ns):
        for i in range(m):
            wd = dZw[s, i]
            for j in range(i + 1):
                S[i, j] += wd * dZ[s, j]
            for r in range(n):
                Pxz[r, i] += dX[s, r] * wd
    for i in range(m):
        for j in range(i):
            S[j, i] = S[i, j]
    nu = np.empty(m)
    for i in range(m):
        nu[i] = z[idx[i]] - zbar[i]
    n_gated = 0
    for i in range(m):
        Ri = R[idx[i]]
        g = gate[idx[i]]
        if g > 0.0:
            a = abs(nu[i])
            lim = g * np.sqrt(S[i, i] + Ri)
            if a > lim:
                # inflate R so that this innovation sits exactly at `g` sigma
                Ri = (a / g) ** 2 - S[i, i]
                n_gated += 1
        S[i, i] += Ri
    # K = Pxz S^-1 by Cholesky: S = L L^T; solve L Y = Pxz^T, L^T K^T = Y
    L = S.copy()
    if not _chol_inplace(L, m):
        return x, P, 0, n_gated, 0.0, 0.0
    Kt = np.empty((m, n))
    for r in range(n):
        for i in range(m):  # forward substitution
            t = Pxz[r, i]
            for k in range(i):
                t -= L[i, k] * Kt[k, r]
            Kt[i, r] = t / L[i, i]
        for i in range(m - 1, -1, -1):  # back substitution
            t = Kt[i, r]
            for k in range(i + 1, m):
                t -= L[k, i] * Kt[k, r]
            Kt[i, r] = t / L[i, i]
    x2 = x.copy()
    for r in range(n):
        t = 0.0
        for i in range(m):
            t += Kt[i, r] * nu[i]
        x2[r] += t
    # negative log-likelihood of the innovation, 0.5 (nu^T S^-1 nu + log det S) (no 2 pi)
    nll = 0.0
    nis = 0.0
    w = np.empty(m)
    for i in range(m):
        t = nu[i]
        for k in range(i):
            t -= L[i, k] * w[k]
        w[i] = t / L[i, i]
        a = abs(w[i])  # Huber: quadratic to NLL_HUBER sigma, linear beyond (robust fit)
        nll += (0.5 * a * a if a <= NLL_HUBER else NLL_HUBER * (a - 0.5 * NLL_HUBER)) \
            + np.log(L[i, i])
        nis += a * a
    # P - K S K^T = P - K Pxz^T (K S = Pxz); symmetric by construction, kept exactly so
    P2 = P.copy()
    for r in range(n):
        for c in range(r + 1):
            t = 0.0
            for i in range(m):
                t += Kt[i, r] * Pxz[c, i]
            v = P2[r, c] - t
            P2[r, c] = v
            P2[c, r] = v
    return x2, P2, m, n_gated, nll, nis


@njit(cache=True)
def apply_sensor_states(Zs, X, s, bias_off, mount_off):
    """Turn model readings (nominal sensor frames) of sigma point s into the true frames.

    Zs: (2n+1, 12 or 18) readings, row s changed in place; X: (2n+1, n) sigma points;
    bias_off, mount_off: as in :class:`UKFParams`. With mounting states m (rotation vector,
    rad): v_true = Exp(m)^T v_nominal for each sensor's gyro, accelerometer and (with 18
    columns) magnetometer; with bias states b (rad/s): gyro += b.
    """
    if mount_off >= 0:
        for k in range(2):
            a0 = X[s, mount_off + 3 * k]
            a1 = X[s, mount_off + 3 * k + 1]
            a2 = X[s, mount_off + 3 * k + 2]
            th = np.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
            if th > 1e-12:
                # R = Exp(m); reading_true = R^T reading_nominal
                r00, r01, r02, r10, r11, r12, r20, r21, r22 = rodrigues(a0 / th, a1 / th,
                                                                        a2 / th, th)
                nb = 3 if Zs.shape[1] >= 18 else 2
                for b in range(nb):
                    o = 6 * k + 3 * b if b < 2 else 12 + 3 * k
                    v0, v1, v2 = Zs[s, o], Zs[s, o + 1], Zs[s, o + 2]
                    Zs[s, o] = r00 * v0 + r10 * v1 + r20 * v2
                    Zs[s, o + 1] = r01 * v0 + r11 * v1 + r21 * v2
                    Zs[s, o + 2] = r02 * v0 + r12 * v1 + r22 * v2
    if bias_off >= 0:
        for k in range(3):
            Zs[s, k] += X[s, bias_off + k]
            Zs[s, 6 + k] += X[s, bias_off + 3 + k]


@njit(cache=True)
def _measure_sigma(X, joint_R, joint_p, axis, sensor_R, sensor_p, sensor_joint, base,
                   bias_off, mount_off, Zs, Zk0, Rj, rj, ej, Rj0, rj0, ej0, kin, qv):
    """IMU predictions Zs (2n+1, 12 or 18) of all sigma points X with the compiled kernel.

    base: (18,) the thorax's motion, gravity and magnetometer references in T at this
    sample (see :func:`armtrack.model.chain_measure`).

    Sigma points 1+i and 1+n+i for i >= J share the mean q (triangular L): their
    q-dependent poses are computed once; for i >= 3J (bias and mounting states) they share
    the mean's whole kinematics, which is computed once too (Zk0). The other arguments are
    scratch space. J = joint_R.shape[0] joints (5, or 6 with the carrying joint).
    """
    ns, n = X.shape
    nj = joint_R.shape[0]
    for j in range(nj):
        qv[j] = X[0, j]
    chain_poses(qv, joint_R, joint_p, axis, Rj0, rj0, ej0)
    chain_measure(X, 0, Rj0, rj0, ej0, sensor_R, sensor_p, sensor_joint, base, kin, Zk0)
    width = Zs.shape[1]
    if width >= 18:
        chain_mag(0, Rj0, sensor_R, sensor_joint, base, Zk0)
    for s in range(ns):
        i = (s - 1) % n if s > 0 else -1
        if s == 0 or i >= 3 * nj:
            for r in range(width):
                Zs[s, r] = Zk0[0, r]
        elif i >= nj:
            chain_measure(X, s, Rj0, rj0, ej0, sensor_R, sensor_p, sensor_joint, base, kin,
                          Zs)
            for r in range(12, width):
                Zs[s, r] = Zk0[0, r]
        else:
            for j in range(nj):
                qv[j] = X[s, j]
            chain_poses(qv, joint_R, joint_p, axis, Rj, rj, ej)
            chain_measure(X, s, Rj, rj, ej, sensor_R, sensor_p, sensor_joint, base, kin, Zs)
            if width >= 18:
                chain_mag(s, Rj, sensor_R, sensor_joint, base, Zs)
        apply_sensor_states(Zs, X, s, bias_off, mount_off)


@njit(cache=True)
def _run_compiled(Z, x0, P0, F, Q, F_hold, Q_hold, R, Wm, Wc, c, gate, still, still_var, used0,
                  B, bias_off, mount_off, Pf_out, hold_out, rom_lo, rom_hi, rom_var,
                  joint_R, joint_p, axis, sensor_R, sensor_p, sensor_joint, gravity):
    N = Z.shape[0]
    store = Pf_out.shape[0] == N
    n = x0.shape[0]
    ns = 2 * n + 1
    xs = np.empty((N, n))
    sds = np.empty((N, n))
    x = x0.copy()
    P = P0.copy()
    n_gated = 0
    n_skipped = 0
    nll_total = 0.0
    nis_total = 0.0
    rows_total = 0
    width = Z.shape[1]
    Zs = np.empty((ns, width))
    Zk0 = np.empty((1, width))
    nj = joint_R.shape[0]
    Rj = np.empty((nj, 3, 3))
    rj = np.empty((nj, 3))
    ej = np.empty((nj, 3))
    Rj0 = np.empty((nj, 3, 3))
    rj0 = np.empty((nj, 3))
    ej0 = np.empty((nj, 3))
    kin = np.empty((nj, 9))
    qv = np.empty(nj)
    used = used0
    for k in range(N):
        if k > 0:
            if store:
                hold_out[k] = used == 0
            if used > 0:
                x, P = _predict(x, P, F, Q)
            else:
                x, P = _predict(x, P, F_hold, Q_hold)
        X = sigma_points(x, P, c)
        _measure_sigma(X, joint_R, joint_p, axis, sensor_R, sensor_p, sensor_joint, B[k],
                       bias_off, mount_off, Zs, Zk0, Rj, rj, ej, Rj0, rj0, ej0, kin, qv)
        x, P, used, g, nl, ni = unscented_update(x, P, X, Zs, Z[k], R, Wm, Wc, gate)
        nll_total += nl
        nis_total += ni
        rows_total += used
        _wrap_angles(x, nj)
        n_gated += g
        if used == 0:
            n_skipped += 1
        if still[k] and still_var > 0.0:
            x, P = _zero_rate_update(x, P, still_var, nj)
        x, P = _rom_update(x, P, rom_lo, rom_hi, rom_var)
        xs[k] = x
        if store:
            Pf_out[k] = P
        for i in range(n):
            sds[k, i] = np.sqrt(max(P[i, i], 0.0))
    return xs, sds, x, P, n_gated, n_skipped, used, nll_total, nis_total, rows_total


@njit(cache=True)
def rts_backward(xf, Pf, hold, F, F_hold, Q, xs_end, Ps_end, nj=5, Q_hold=None):
    """Rauch-Tung-Striebel backward pass over filtered states.

    xf: (M, n) filtered means, Pf: (M, n, n) filtered covariances, hold: (M,) bool, True
    where the prediction into sample k used F_hold (or int: 0 F, 1 F_hold, 2 a cut: the
    filter was restarted at sample k after a sensor's gap, so no information flows back
    across it and sample k - 1 keeps its filtered state); xs_end (n,), Ps_end (n, n): the smoothed
    state at sample M-1 (the filtered one at the end of the data); nj: joints (angles are
    x[0:nj]); F, F_hold, Q, Q_hold: (n, n) as in :class:`UKFParams` (Q_hold None: Q). The
    process model is linear, so the unscented RTS smoother is exactly this one:
    C = Pf F^T Pp^-1, xs = xf + C (xs+ - F xf), Ps = Pf + C (Ps+ - Pp) C^T.
    Returns xs (M, n) and their one-sigma sds (M, n).
    """
    M, n = xf.shape
    Qh = Q if Q_hold is None else Q_hold  # the process noise of a hold step
    xs = np.empty((M, n))
    sds = np.empty((M, n))
    xs[M - 1] = xs_end
    Ps = Ps_end.copy()
    for i in range(n):
        sds[M - 1, i] = np.sqrt(max(Ps[i, i], 0.0))
    for k in range(M - 2, -1, -1):
        if hold[k + 1] == 2:  # a cut (filter restarted after a gap)
            xs[k] = xf[k]
            Ps = Pf[k].copy()
            for i in range(n):
                sds[k, i] = np.sqrt(max(Ps[i, i], 0.0))
            continue
        Fk = F_hold if hold[k + 1] else F
        FP = Fk @ Pf[k]
        Pp = FP @ Fk.T + (Qh if hold[k + 1] else Q)
        Pp = 0.5 * (Pp + Pp.T)
        xp = Fk @ xf[k]
        Ct = np.linalg.solve(Pp, FP)  # C^T = Pp^-1 F Pf (Pp, Pf symmetric)
        d = xs[k + 1] - xp
        for i in range(nj):  # angles: the shortest way round
            d[i] = d[i] - 2.0 * np.pi * np.round(d[i] / (2.0 * np.pi))
        xs[k] = xf[k] + Ct.T @ d
        _wrap_angles(xs[k], nj)
        Ps = Pf[k] + Ct.T @ (Ps - Pp) @ Ct
        Ps = 0.5 * (Ps + Ps.T)
        for i in range(n):
            sds[k, i] = np.sqrt(max(Ps[i, i], 0.0))
    return xs, sds


@njit(cache=True)
def _wrap_angles(x, nj):
    """Keep the nj joint angles in (-pi, pi]: q and q + 2 pi are the same pose."""
    for i in range(nj):
        if x[i] > np.pi or x[i] <= -np.pi:
            x[i] = x[i] - 2.0 * np.pi * np.floor((x[i] + np.pi) / (2.0 * np.pi))
            if x[i] <= -np.pi:
                x[i] += 2.0 * np.pi


@njit(cache=True)
def _rom_update(x, P, lo, hi, var):
    """Range-of-motion limits by estimate projection (Simon & Chia 2002): an angle past its
    limit is moved onto it, and the states correlated with it move with it (x - P e_i
    (x_i - limit) / P_ii); P is left as it is, so the filter keeps listening to the data.
    ``var`` is unused (kept for a soft variant). x: (n,), P: (n, n); lo, hi: (J,) rad, one
    per joint. Returns (x, P)."""
    for i in range(lo.shape[0]):
        if x[i] < lo[i]:
            target = lo[i]
        elif x[i] > hi[i]:
            target = hi[i]
        else:
            continue
        if P[i, i] <= 0.0:
            x[i] = target
            continue
        x = x - P[:, i] * ((x[i] - target) / P[i, i])
    return x, P


@njit(cache=True)
def _zero_rate_update(x, P, var, nj):
    """Linear pseudo-measurement dq = 0, ddq = 0 (the arm is at rest): variance ``var`` on
    the rates x[nj:2nj] ((rad/s)^2), 100 ``var`` on the accelerations x[2nj:3nj]; nj joints;
    x: (n,), P: (n, n). Returns (x, P), P by the Joseph form."""
    n = x.shape[0]
    m = 2 * nj
    H = np.zeros((m, n))
    for i in range(m):
        H[i, nj + i] = 1.0
    S = H @ P @ H.T
    for i in range(m):
        S[i, i] += var if i < nj else var * 100.0
    K = np.linalg.solve(S, H @ P).T
    nu = -(H @ x)
    x2 = x + K @ nu
    IKH = np.eye(n) - K @ H
    Rm = np.zeros((m, m))
    for i in range(m):
        Rm[i, i] = var if i < nj else var * 100.0
    P2 = IKH @ P @ IKH.T + K @ Rm @ K.T  # Joseph form
    return x2, 0.5 * (P2 + P2.T)


@dataclass
class FilterResult:
    """Output of one filter run.

    x: (N, n) state means; sd: (N, n) one-sigma of each state; x_end (n,), P_end (n, n)
    the state after the last sample (hand it to the next chunk); n_gated: measurements
    whose R was inflated by the robust gate; n_skipped: samples with no usable measurement;
    last_used: measurements used at the last sample (hand it to the next chunk too);
    P, hold: per-sample covariances and hold flags for the smoother (``store_covariance``).
    """

    x: np.ndarray
    sd: np.ndarray
    x_end: np.ndarray
    P_end: np.ndarray
    n_gated: int
    n_skipped: int
    last_used: int = 1
    P: np.ndarray | None = None  # (N, n, n) filtered covariances, with store_covariance
    # (N,) bool: prediction into sample k used F_hold (the tracker turns it into the int8
    # codes of rts_backward: 0 F, 1 F_hold, 2 a restart after a gap)
    hold: np.ndarray | None = None
    nll: float = 0.0  # summed robust innovation negative log-likelihood (model fit; lower = better)
    nis: float = 0.0  # summed normalised innovation squared (consistency: ~n_rows)
    n_rows: int = 0  # measurement rows used


def run_filter(Z: np.ndarray, x0: np.ndarray, P0: np.ndarray, params: UKFParams, model,
               engine: str = "compiled", still: np.ndarray | None = None,
               still_var: float = 0.0, first_is_prior: bool = True,
               last_used: int = 1, mag_ref: np.ndarray | None = None,
               store_covariance: bool = False, base: np.ndarray | None = None) -> FilterResult:
    """Filter a block of measurements.

    Z: (N, 12) IMU readings (gyro rad/s, acc m/s^2, sensor frames), or (N, 18) with the two
    magnetometers (field over its still-period magnitude, unitless, sensor frames) (NaN =
    missing), model column order, bias-corrected or not;
    x0: (n,) and P0: (n, n) the state before the first sample's update (the first sample is
    updated without a prediction when ``first_is_prior``; a chunk that continues a run passes
    the previous ``x_end, P_end`` with ``first_is_prior=False`` so that it is predicted first,
    and ``last_used`` = the previous result's ``last_used``).
    model: an :class:`armtrack.model.ArmModel`; engine: "compiled" (numba kernel) or
    "pinocchio" (Pinocchio forward kinematics per sigma point, slow, reference).
    still: (N,) bool, samples known to be at rest (zero-rate pseudo-measurement, variance
    ``still_var`` (rad/s)^2; 0 = off); mag_ref: (2, 3) the still-period field of each sensor
    written in T (unit vectors), for the magnetometer rows; store_covariance: keep every
    filtered P (for the smoother); base: (N, 18) the thorax's motion per sample, in T
    (angular velocity rad/s, angular acceleration rad/s^2, origin acceleration m/s^2,
    gravity m/s^2, the two magnetometer references; see
    :func:`armtrack.model.chain_measure`), from a trunk sensor; None = a still, upright
    trunk (the model's gravity and ``mag_ref`` on every row). Compiled engine only.
    """
    Z = np.ascontiguousarray(Z, dtype=float)
    N = Z.shape[0]
    x0 = np.asarray(x0, dtype=float).copy()
    P0 = np.asarray(P0, dtype=float).copy()
    if still is None:
        still = np.zeros(N, dtype=np.bool_)
    still = np.ascontiguousarray(still, dtype=np.bool_)
    if N == 0:
        return FilterResult(np.empty((0, x0.size)), np.empty((0, x0.size)), x0, P0, 0, 0,
                            last_used)
    hold = np.zeros(N if store_covariance else 0, dtype=np.bool_)
    Pf = np.empty((N if store_covariance else 0, x0.size, x0.size))
    if not first_is_prior:
        if store_covariance:
            hold[0] = last_used == 0
        x0, P0 = (_predict(x0, P0, params.F, params.Q) if last_used > 0
                  else _predict(x0, P0, params.F_hold, params.Qh))
    kc = model.constants.as_tuple()
    width = Z.shape[1]
    if width not in (12, 18):
        raise ValueError("Z must have 12 columns (IMU) or 18 (IMU + magnetometers)")
    mag_ref = np.zeros((2, 3)) if mag_ref is None else np.ascontiguousarray(mag_ref, float)
    R_all = params.R[:width]
    if base is not None and engine != "compiled":
        raise ValueError("a moving trunk (base) needs the compiled engine")
    if engine == "compiled":
        if base is None:
            base = np.broadcast_to(still_base(model.constants.gravity, mag_ref), (N, 18))
        elif base.shape != (N, 18):
            raise ValueError(f"base must be ({N}, 18), got {base.shape}")
        base = np.ascontiguousarray(base, dtype=float)
        xs, sds, x, P, ng, nsk, used, nll, nis, rows = _run_compiled(
            Z, x0, P0, params.F, params.Q, params.F_hold, params.Qh, R_all, params.Wm, params.Wc,
            params.c, params.gate[:width], still, still_var, 1, base, params.bias_off,
            params.mount_off, Pf, hold, params.rom_lo, params.rom_hi, params.rom_var, *kc)
        return FilterResult(xs, sds, x, P, int(ng), int(nsk), int(used),
                            Pf if store_covariance else None, hold if store_covariance else None,
                            float(nll), float(nis), int(rows))
    if engine != "pinocchio":
        raise ValueError(f"unknown engine {engine!r}")
    n = x0.size
    nj = model.n_joints
    xs = np.empty((N, n))
    sds = np.empty((N, n))
    x, P = x0, P0
    ng = nsk = 0
    nll = nis = 0.0
    rows = 0
    used = 1
    for k in range(N):
        if k > 0:
            if store_covariance:
                hold[k] = used == 0
            x, P = (_predict(x, P, params.F, params.Q) if used > 0
                    else _predict(x, P, params.F_hold, params.Qh))
        X = sigma_points(x, P, params.c)
        Zs = np.empty((X.shape[0], width))
        for s in range(X.shape[0]):
            Zs[s, 0:12] = model.measure_pinocchio(X[s, 0:nj], X[s, nj:2 * nj],
                                                   X[s, 2 * nj:3 * nj])
            if width == 18:
                for k2, name in enumerate(("upper_arm", "forearm")):
                    oRf = model.data.oMf[model.frame_ids[name]].rotation
                    Zs[s, 12 + 3 * k2: 15 + 3 * k2] = oRf.T @ mag_ref[k2]
            apply_sensor_states(Zs, X, s, params.bias_off, params.mount_off)
        x, P, used, g, nl, ni = unscented_update(x, P, X, Zs, Z[k], R_all, params.Wm,
                                                 params.Wc, params.gate[:width])
        nll += nl
        nis += ni
        rows += used
        _wrap_angles(x, nj)
        ng += g
        nsk += used == 0
        if still[k] and still_var > 0.0:
            x, P = _zero_rate_update(x, P, still_var, nj)
        x, P = _rom_update(x, P, params.rom_lo, params.rom_hi, params.rom_var)
        xs[k] = x
        sds[k] = np.sqrt(np.maximum(np.diag(P), 0.0))
        if store_covariance:
            Pf[k] = P
    return FilterResult(xs, sds, x, P, int(ng), int(nsk), int(used),
                        Pf if store_covariance else None, hold if store_covariance else None,
                        float(nll), float(nis), int(rows))
