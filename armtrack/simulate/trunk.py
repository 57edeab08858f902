"""A trunk that leans back as the arm rises: simulated thorax motion and its sensor.

:func:`with_trunk_lean` takes a finished :class:`~armtrack.simulate.Simulation` (arm
readings with a still trunk) and returns the :class:`~armtrack.recording.Recording` the
same arm motion gives when the thorax leans back by ``lean_deg * (1 - cos q1) / 2``
(q1 = shoulder flexion: no lean with the arm down, the full lean with it overhead), about
its z axis (lateral) through a pivot ``pivot_m`` below the shoulder centre, as subjects do
when they raise the arm (25 deg in the bundled real shoulder-flexion trial).

The arm readings are the simulation's (all its sensor errors kept) plus the exact change
that the moving thorax makes to the ideal readings (the compiled kernel with and without
the base motion, see :func:`armtrack.model.chain_measure`); the sternum sensor reads the
thorax's rate and specific force plus the simulation's sternum noise. Magnetometers are
left out (the simulated field would have to turn with the trunk too).
"""

from __future__ import annotations

import numpy as np

from ..config import GRAVITY
from ..model import ArmModel, chain_measure, chain_poses, still_base
from ..recording import Recording, SensorData
from .sensors import STERNUM_MOUNTING

PIVOT_M = 0.45  # m, from the lumbar pivot of the lean up to the shoulder centre


def trunk_lean_motion(q1: np.ndarray, dq1: np.ndarray, ddq1: np.ndarray, lean_deg: float,
                      pivot_m: float = PIVOT_M) -> tuple[np.ndarray, np.ndarray]:
    """Base rows of a thorax leaning back with shoulder flexion.

    q1, dq1, ddq1: (N,) rad, rad/s, rad/s^2, shoulder flexion and its derivatives. Returns
    (base (N, 18) as :func:`armtrack.model.chain_measure` takes them, lean (N,) rad).
    """
    L = np.deg2rad(float(lean_deg))
    lean = 0.5 * L * (1.0 - np.cos(q1))
    w = 0.5 * L * np.sin(q1) * dq1  # rad/s about T's z axis (z is fixed under Rz)
    al = 0.5 * L * (np.cos(q1) * dq1 ** 2 + np.sin(q1) * ddq1)
    n = q1.shape[0]
    base = np.zeros((n, 18))
    base[:, 2] = w
    base[:, 5] = al
    # origin at r = (0, h, 0) from the pivot, in T: a = al x r + w x (w x r)
    h = float(pivot_m)
    base[:, 6] = -al * h
    base[:, 7] = -w ** 2 * h
    # gravity in T: Rz(lean)^T (0, -g, 0)
    base[:, 9] = -GRAVITY * np.sin(lean)
    base[:, 10] = -GRAVITY * np.cos(lean)
    return base, lean


def kernel_readings(model: ArmModel, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray,
                    base: np.ndarray | None = None) -> np.ndarray:
    """(N, 12) ideal IMU readings of ``model`` for (N, 5) q, dq, ddq with base rows
    ``base`` (N, 18) (None: a still, upright trunk)."""
    k = model.constants
    n = q.shape[0]
    if base is None:
        base = np.broadcast_to(still_base(k.gravity, np.zeros((2, 3))), (n, 18))
    Rj, rj, ej = np.empty((5, 3, 3)), np.empty((5, 3)), np.empty((5, 3))
    kin = np.empty((5, 9))
    X = np.ascontiguousarray(np.hstack([q, dq, ddq]), dtype=float)
    out = np.empty((n, 12))
    for i in range(n):
        chain_poses(np.ascontiguousarray(q[i], dtype=float), k.joint_R, k.joint_p, k.axis,
                    Rj, rj, ej)
        chain_measure(X, i, Rj, rj, ej, k.sensor_R, k.sensor_p, k.sensor_joint,
                      np.ascontiguousarray(base[i]), kin, out)
    return out


def with_trunk_lean(sim, lean_deg: float, pivot_m: float = PIVOT_M) -> Recording:
    """The simulation's recording with a thorax that leans back as the arm rises (see the
    module docstring); ``Recording.thorax`` holds the sternum sensor."""
    base, _ = trunk_lean_motion(sim.q[:, 0], sim.dq[:, 0], sim.ddq[:, 0], lean_deg, pivot_m)
    model = ArmModel(sim.config)
    delta = kernel_readings(model, sim.q, sim.dq, sim.ddq, base) \
        - kernel_readings(model, sim.q, sim.dq, sim.ddq)
    imu = sim.imu + delta
    R_TS = np.array(STERNUM_MOUNTING)
    # sternum at T's origin (its lever arm to the shoulder is what the tracker neglects)
    still_acc = R_TS.T @ np.array([0.0, GRAVITY, 0.0])
    gyro = base[:, 0:3] @ R_TS + sim.sternum["gyro"]  # R_TS^T w, row-wise
    acc = (base[:, 6:9] - base[:, 9:12]) @ R_TS + (sim.sternum["acc"] - still_acc)
    rec = sim.recording()
    return Recording(
        time_s=rec.time_s, fs=rec.fs,
        upper_arm=SensorData(rec.upper_arm.label, rec.upper_arm.sensor_id, imu[:, 3:6],
                             imu[:, 0:3], None),
        forearm=SensorData(rec.forearm.label, rec.forearm.sensor_id, imu[:, 9:12],
                           imu[:, 6:9], None),
        dt=rec.dt, source=f"{rec.source} + trunk lean {lean_deg:g} deg",
        annotations=rec.annotations,
        thorax=SensorData("Sternum", "XI-000103", acc, gyro, None),
        noise_free_simulation=rec.noise_free_simulation)
