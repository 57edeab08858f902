"""The 5-DOF arm (6 with the carrying joint) as a Pinocchio model, and the IMU measurement
function.

Frames (CONTRACT.md section 1): thorax T (x anterior, y superior, z to the
subject's right) is Pinocchio's world frame; the shoulder centre is its origin.
Joints, in the contract's order, for the right arm:

    1 shoulder flexion    Rz(+q1)      joint frame = H after joint 3
    2 shoulder abduction  Rx(-q2)
    3 shoulder rotation   Ry(+q3)
    4 elbow flexion       Rz(+q4)      placed at (0, -upper_arm_length, 0) in H
    5 forearm pronation   Ry(+q5)      joint frame = F, placed with Rx(-carrying) in
                                       joint 4's frame (identity at the default 0)

The left arm mirrors joints 2, 3 and 5 (Rx(+q2), Ry(-q3), Ry(-q5); carrying: Rx(+carrying))
so that every positive direction keeps its clinical meaning. ``[arm] elbow_axis`` and
``pronation_axis`` replace the axes of joints 4 and 5. With ``[arm] carrying_joint`` a
varus-valgus joint about joint 4's frame x (Rx(-q) right, Rx(+q) left) sits between
joints 4 and 5 (J = 6 joints; ``CARRYING_JOINT`` its index). Each sensor is an operational
frame on its segment with placement ``jMf = (R_segment_sensor, position)``.

The measurement of a state (q, dq, ddq) is 12 numbers (column order used
everywhere in armtrack):

    0:3  upper-arm gyroscope, rad/s, upper-arm sensor frame
    3:6  upper-arm accelerometer (specific force, gravity included), m/s^2, same frame
    6:9  forearm gyroscope, rad/s, forearm sensor frame
    9:12 forearm accelerometer, m/s^2, same frame

Two engines compute it: :meth:`ArmModel.measure_pinocchio` (Pinocchio's forward
kinematics: frame velocity and classical acceleration) and a compiled kernel
(:func:`measure_kernel`, numba) whose constants are read off the Pinocchio model
(joint placements ``jointPlacements``, joint axes, frame placements ``jMf``).
Tests prove the two equal to 1e-9, and both equal to finite differences of
poses built directly from the contract's rotations.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from numba import njit

from .config import CARRYING_JOINT, GRAVITY, Config

SENSORS = ("upper_arm", "forearm")


def joint_axes(side: str) -> np.ndarray:
    """(5, 3) unit rotation axis of each joint in its own joint frame, contract order, for
    ``side`` "right" | "left" (the contract's axes; no carrying joint)."""
    s = 1.0 if side == "right" else -1.0
    return np.array(
        [[0.0, 0.0, 1.0], [-s, 0.0, 0.0], [0.0, s, 0.0], [0.0, 0.0, 1.0], [0.0, s, 0.0]]
    )


@dataclass(frozen=True)
class KernelConstants:
    """Everything the compiled kernel needs, read off a Pinocchio model.

    joint_R:  (J, 3, 3) rotation of each joint's placement in its parent joint frame
    joint_p:  (J, 3) m, translation of each joint's placement in its parent joint frame
    axis:     (J, 3) unit joint axis in the joint frame (J = 5, or 6 with the carrying joint)
    sensor_R: (2, 3, 3) jMf rotation (R_segment_sensor) of each sensor frame
    sensor_p: (2, 3) m, jMf translation of each sensor frame
    sensor_joint: (2,) int, 0-based index (into the J joints) of the joint carrying each sensor
    gravity:  (3,) m/s^2 in T, (0, -9.81, 0)
    """

    joint_R: np.ndarray
    joint_p: np.ndarray
    axis: np.ndarray
    sensor_R: np.ndarray
    sensor_p: np.ndarray
    sensor_joint: np.ndarray
    gravity: np.ndarray

    def as_tuple(self) -> tuple:
        return (self.joint_R, self.joint_p, self.axis, self.sensor_R, self.sensor_p,
                self.sensor_joint, self.gravity)


class ArmModel:
    """The Pinocchio model of one arm, built once from a :class:`Config`.

    ``model`` is the Pinocchio ``Model`` (shared, read-only); ``data`` a ``Data``
    for this object's own use (make one ``ArmModel`` or one ``Data`` per worker).
    """

    def __init__(self, config: Config):
        self.config = config
        arm = config.arm
        self.side = arm.side
        model = pin.Model()
        model.name = f"arm_{arm.side}"
        model.gravity = pin.Motion(np.array([0.0, -GRAVITY, 0.0]), np.zeros(3))
        axes = list(joint_axes(arm.side))
        axes[3] = np.asarray(arm.elbow_axis, dtype=float)  # in H
        axes[4] = np.asarray(arm.pronation_axis, dtype=float)  # in F
        names = ["shoulder_flexion", "shoulder_abduction", "shoulder_rotation",
                 "elbow_flexion", "forearm_pronation"]
        placements = [pin.SE3.Identity() for _ in range(5)]
        placements[3] = pin.SE3(np.eye(3), np.array([0.0, -arm.upper_arm_length, 0.0]))
        # the carrying angle: a fixed valgus rotation about the elbow joint frame's x axis
        # between elbow flexion and pronation (identity at 0, the contract's chain)
        placements[4] = pin.SE3(
            pin.AngleAxis(-arm.sign * np.deg2rad(arm.carrying_angle_deg),
                          np.array([1.0, 0.0, 0.0])).matrix(), np.zeros(3))
        if arm.carrying_joint:
            # a varus-valgus joint about that same axis (positive = more valgus, like the
            # carrying angle) between elbow flexion and pronation
            axes.insert(CARRYING_JOINT, np.array([-arm.sign, 0.0, 0.0]))
            names.insert(CARRYING_JOINT, "elbow_carrying")
            placements.insert(CARRYING_JOINT + 1, pin.SE3.Identity())  # pronation's
        self.n_joints = len(axes)
        self.sensor_joint = (3, self.n_joints)  # Pinocchio joint of each sensor (0: universe)
        parent = 0
        for i in range(self.n_joints):
            joint = pin.JointModelRevoluteUnaligned(axes[i].copy())
            parent = model.addJoint(parent, joint, placements[i], names[i])
            # Tiny inertias keep Pinocchio's dynamics algorithms well defined; the
            # kinematics used here do not depend on them.
            model.appendBodyToJoint(parent, pin.Inertia.FromSphere(0.1, 0.01), pin.SE3.Identity())
        self.frame_ids: dict[str, int] = {}
        for name, j in zip(SENSORS, self.sensor_joint, strict=True):
            s = getattr(config.sensors, name)
            jMf = pin.SE3(s.R, s.p)
            fid = model.addFrame(pin.Frame(f"{name}_imu", j, jMf, pin.FrameType.OP_FRAME))
            self.frame_ids[name] = fid
        wrist = pin.SE3(np.eye(3), np.array([0.0, -arm.forearm_length, 0.0]))
        self.frame_ids["wrist"] = model.addFrame(
            pin.Frame("wrist", self.n_joints, wrist, pin.FrameType.OP_FRAME))
        self.frame_ids["elbow"] = model.addFrame(
            pin.Frame("elbow", 4, pin.SE3.Identity(), pin.FrameType.OP_FRAME))
        self.model = model
        self.data = model.createData()
        self.constants = self._read_constants()

    # -- constants for the compiled kernel -------------------------------------------
    def _read_constants(self) -> KernelConstants:
        m = self.model
        joints = range(1, self.n_joints + 1)
        joint_R = np.array([m.jointPlacements[j].rotation for j in joints])
        joint_p = np.array([m.jointPlacements[j].translation for j in joints])
        axis = np.array([m.joints[j].extract().axis for j in joints])
        sensor_R, sensor_p, sensor_joint = [], [], []
        for name in SENSORS:
            f = m.frames[self.frame_ids[name]]
            sensor_R.append(f.placement.rotation)
            sensor_p.append(f.placement.translation)
            sensor_joint.append(f.parentJoint - 1)
        return KernelConstants(
            joint_R=np.ascontiguousarray(joint_R), joint_p=np.ascontiguousarray(joint_p),
            axis=np.ascontiguousarray(axis), sensor_R=np.ascontiguousarray(sensor_R),
            sensor_p=np.ascontiguousarray(sensor_p),
            sensor_joint=np.array(sensor_joint, dtype=np.int64),
            gravity=np.array(m.gravity.linear, dtype=float),
        )

    # -- Pinocchio engine -------------------------------------------------------------
    def measure_pinocchio(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
        """The 12 IMU readings of one state, by Pinocchio's forward kinematics.

        q: (J,) rad, dq: (J,) rad/s, ddq: (J,) rad/s^2 -> (12,) (column order in the module
        doc; J = 5 joints, 6 with the carrying joint).
        """
        model, data = self.model, self.data
        pin.forwardKinematics(model, data, q, dq, ddq)
        pin.updateFramePlacements(model, data)
        out = np.empty(12)
        g = model.gravity.linear  # in T
        for k, name in enumerate(SENSORS):
            fid = self.frame_ids[name]
            omega = pin.getFrameVelocity(model, data, fid, pin.LOCAL).angular  # sensor frame
            acc = pin.getFrameClassicalAcceleration(model, data, fid, pin.LOCAL).linear
            oRf = data.oMf[fid].rotation
            out[6 * k: 6 * k + 3] = omega
            out[6 * k + 3: 6 * k + 6] = acc - oRf.T @ g  # specific force, sensor frame
        return out

    def measure_pinocchio_batch(self, q: np.ndarray, dq: np.ndarray,
                                ddq: np.ndarray) -> np.ndarray:
        """q, dq, ddq: (N, J) rad, rad/s, rad/s^2 -> (N, 12) (module column order), one
        Pinocchio evaluation per row (slow, reference)."""
        return np.array([self.measure_pinocchio(a, b, c) for a, b, c in zip(q, dq, ddq,
                                                                           strict=True)])

    # -- compiled engine ---------------------------------------------------------------
    def measure(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
        """IMU readings for many states with the compiled kernel.

        q: (N, J) rad, dq: (N, J) rad/s, ddq: (N, J) rad/s^2 (a single (J,) row is taken
        as N = 1) -> (N, 12), column order in the module doc.
        """
        q = np.ascontiguousarray(np.atleast_2d(q), dtype=float)
        dq = np.ascontiguousarray(np.atleast_2d(dq), dtype=float)
        ddq = np.ascontiguousarray(np.atleast_2d(ddq), dtype=float)
        out = np.empty((q.shape[0], 12))
        measure_kernel_batch(q, dq, ddq, *self.constants.as_tuple(), out)
        return out

    # -- poses ---------------------------------------------------------------------------
    def frame_pose(self, q: np.ndarray, name: str) -> pin.SE3:
        """oMf of a named frame (upper_arm, forearm, elbow, wrist) at configuration q (J,) rad:
        rotation R_T_frame (3, 3), translation (3,) m in T (a copy)."""
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        return self.data.oMf[self.frame_ids[name]].copy()

    def segment_rotations_batch(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(R_TH, R_HF), each (N, 3, 3), for q (N, J) rad, vectorised (same chain as the kernel).
        """
        q = np.atleast_2d(np.asarray(q, dtype=float))
        k = self.constants
        R = np.broadcast_to(np.eye(3), (q.shape[0], 3, 3)).copy()
        out = []
        for j in range(self.n_joints):
            R = R @ k.joint_R[j] @ _rodrigues(k.axis[j], q[:, j])
            if j == 2:
                out.append(R.copy())
                R = np.broadcast_to(np.eye(3), R.shape).copy()  # restart: R_HF
        out.append(R)
        return out[0], out[1]

    def segment_rotations(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(R_TH, R_TF), each (3, 3), at configuration q (J,) rad."""
        pin.forwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        return (self.data.oMi[3].rotation.copy(), self.data.oMi[self.n_joints].rotation.copy())


def _rodrigues(u: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations by angle (N,) rad about the unit axis u (3,)."""
    c, s = np.cos(angle), np.sin(angle)
    K = np.array([[0.0, -u[2], u[1]], [u[2], 0.0, -u[0]], [-u[1], u[0], 0.0]])
    return (np.eye(3)[None] + s[:, None, None] * K[None]
            + (1.0 - c)[:, None, None] * (K @ K)[None])


# ---------------------------------------------------------------------------------------
# Compiled kernel. Serial chain recursion in the thorax frame T:
#   R_j = R_{j-1} jR_j Rot(u_j, q_j),  r_j = R_{j-1} jp_j (offset of joint j's origin, in T)
#   a_j = a_{j-1} + alpha_{j-1} x r_j + w_{j-1} x (w_{j-1} x r_j)   (classical acceleration)
#   w_j = w_{j-1} + e_j dq_j,  alpha_j = alpha_{j-1} + e_j ddq_j + w_{j-1} x e_j dq_j
# with e_j = R_{j-1} jR_j u_j the joint axis in T. A sensor on joint j at (R_s, p_s):
#   gyro = (R_j R_s)^T w_j,  f = (R_j R_s)^T (a_j + alpha_j x r + w_j x (w_j x r) - g),
#   r = R_j p_s.
# ---------------------------------------------------------------------------------------


@njit(cache=True, inline="always")
def rodrigues(x, y, z, angle):
    """The 9 entries (row-major) of the rotation by ``angle`` rad about the unit axis
    (x, y, z): scalars, so the compiled loops need no temporary arrays."""
    c = np.cos(angle)
    s = np.sin(angle)
    C = 1.0 - c
    return (c + x * x * C, x * y * C - z * s, x * z * C + y * s,
            y * x * C + z * s, c + y * y * C, y * z * C - x * s,
            z * x * C - y * s, z * y * C + x * s, c + z * z * C)


@njit(cache=True, inline="always")
def sensor_axis_in_T(Rj, j, sensor_R, k, i):
    """Column i of R_T_sensor = Rj[j] @ sensor_R[k][:, i]: sensor k's axis i in T."""
    g0 = Rj[j, 0, 0] * sensor_R[k, 0, i] + Rj[j, 0, 1] * sensor_R[k, 1, i] \
        + Rj[j, 0, 2] * sensor_R[k, 2, i]
    g1 = Rj[j, 1, 0] * sensor_R[k, 0, i] + Rj[j, 1, 1] * sensor_R[k, 1, i] \
        + Rj[j, 1, 2] * sensor_R[k, 2, i]
    g2 = Rj[j, 2, 0] * sensor_R[k, 0, i] + Rj[j, 2, 1] * sensor_R[k, 1, i] \
        + Rj[j, 2, 2] * sensor_R[k, 2, i]
    return g0, g1, g2


@njit(cache=True)
def chain_poses(q, joint_R, joint_p, axis, Rj, rj, ej):
    """Orientation-dependent part of the kernel (depends on q only).

    q: (J,) rad (J = joint_R.shape[0], 5 or 6). Writes Rj (J, 3, 3) joint frame orientations
    in T, rj (J, 3) m offset of each joint origin from its parent's origin in T, ej (J, 3)
    joint axes in T.
    Scalar code on purpose: no temporaries, no views (this runs 11 times per sample).
    """
    # P = orientation of the parent joint frame in T (identity for the first joint)
    p00, p01, p02 = 1.0, 0.0, 0.0
    p10, p11, p12 = 0.0, 1.0, 0.0
    p20, p21, p22 = 0.0, 0.0, 1.0
    for j in range(joint_R.shape[0]):
        # A = P @ joint_R[j]
        b00, b01, b02 = joint_R[j, 0, 0], joint_R[j, 0, 1], joint_R[j, 0, 2]
        b10, b11, b12 = joint_R[j, 1, 0], joint_R[j, 1, 1], joint_R[j, 1, 2]
        b20, b21, b22 = joint_R[j, 2, 0], joint_R[j, 2, 1], joint_R[j, 2, 2]
        a00 = p00 * b00 + p01 * b10 + p02 * b20
        a01 = p00 * b01 + p01 * b11 + p02 * b21
        a02 = p00 * b02 + p01 * b12 + p02 * b22
        a10 = p10 * b00 + p11 * b10 + p12 * b20
        a11 = p10 * b01 + p11 * b11 + p12 * b21
        a12 = p10 * b02 + p11 * b12 + p12 * b22
        a20 = p20 * b00 + p21 * b10 + p22 * b20
        a21 = p20 * b01 + p21 * b11 + p22 * b21
        a22 = p20 * b02 + p21 * b12 + p22 * b22
        t0, t1, t2 = joint_p[j, 0], joint_p[j, 1], joint_p[j, 2]
        rj[j, 0] = p00 * t0 + p01 * t1 + p02 * t2
        rj[j, 1] = p10 * t0 + p11 * t1 + p12 * t2
        rj[j, 2] = p20 * t0 + p21 * t1 + p22 * t2
        x, y, z = axis[j, 0], axis[j, 1], axis[j, 2]
        ej[j, 0] = a00 * x + a01 * y + a02 * z
        ej[j, 1] = a10 * x + a11 * y + a12 * z
        ej[j, 2] = a20 * x + a21 * y + a22 * z
        # Rodrigues rotation about the unit axis u = (x, y, z) by q[j]
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = rodrigues(x, y, z, q[j])
        p00 = a00 * r00 + a01 * r10 + a02 * r20
        p01 = a00 * r01 + a01 * r11 + a02 * r21
        p02 = a00 * r02 + a01 * r12 + a02 * r22
        p10 = a10 * r00 + a11 * r10 + a12 * r20
        p11 = a10 * r01 + a11 * r11 + a12 * r21
        p12 = a10 * r02 + a11 * r12 + a12 * r22
        p20 = a20 * r00 + a21 * r10 + a22 * r20
        p21 = a20 * r01 + a21 * r11 + a22 * r21
        p22 = a20 * r02 + a21 * r12 + a22 * r22
        Rj[j, 0, 0], Rj[j, 0, 1], Rj[j, 0, 2] = p00, p01, p02
        Rj[j, 1, 0], Rj[j, 1, 1], Rj[j, 1, 2] = p10, p11, p12
        Rj[j, 2, 0], Rj[j, 2, 1], Rj[j, 2, 2] = p20, p21, p22


@njit(cache=True)
def chain_measure(X, s, Rj, rj, ej, sensor_R, sensor_p, sensor_joint, base, kin, out):
    """Rate-dependent part: IMU readings of state row ``s`` into ``out[s, 0:12]``.

    X: (M, >=3J) states (q, dq, ddq first, J each, SI units; J = rj.shape[0]); Rj, rj, ej
    from chain_poses for X[s, 0:J]; base: (>=12,) the thorax's motion, all in T: 0:3
    angular velocity rad/s, 3:6 angular acceleration rad/s^2, 6:9 linear acceleration of
    T's origin m/s^2 (gravity excluded), 9:12 gravity m/s^2 (zeros and (0, -9.81, 0) for a
    still, upright trunk; see :func:`still_base`); kin: (J, 9) scratch. Everything is in T
    until the final rotation into each sensor frame. Scalar code on purpose: no
    temporaries, no views.
    """
    # angular velocity w, angular acceleration l, origin acceleration a, all in T; the
    # recursion starts from the thorax's own motion (T is a moving frame)
    w0, w1, w2 = base[0], base[1], base[2]
    l0, l1, l2 = base[3], base[4], base[5]
    a0, a1, a2 = base[6], base[7], base[8]
    nj = rj.shape[0]
    for j in range(nj):
        r0, r1, r2 = rj[j, 0], rj[j, 1], rj[j, 2]
        # a_j = a + l x r + w x (w x r), with the parent's w and l
        c0 = w1 * r2 - w2 * r1
        c1 = w2 * r0 - w0 * r2
        c2 = w0 * r1 - w1 * r0
        a0 += l1 * r2 - l2 * r1 + w1 * c2 - w2 * c1
        a1 += l2 * r0 - l0 * r2 + w2 * c0 - w0 * c2
        a2 += l0 * r1 - l1 * r0 + w0 * c1 - w1 * c0
        e0, e1, e2 = ej[j, 0], ej[j, 1], ej[j, 2]
        d = X[s, nj + j]
        dd = X[s, 2 * nj + j]
        # l_j = l + e ddq + w x e dq ; w_j = w + e dq
        l0 += e0 * dd + (w1 * e2 - w2 * e1) * d
        l1 += e1 * dd + (w2 * e0 - w0 * e2) * d
        l2 += e2 * dd + (w0 * e1 - w1 * e0) * d
        w0 += e0 * d
        w1 += e1 * d
        w2 += e2 * d
        kin[j, 0], kin[j, 1], kin[j, 2] = w0, w1, w2
        kin[j, 3], kin[j, 4], kin[j, 5] = l0, l1, l2
        kin[j, 6], kin[j, 7], kin[j, 8] = a0, a1, a2
    for k in range(2):
        j = sensor_joint[k]
        p0, p1, p2 = sensor_p[k, 0], sensor_p[k, 1], sensor_p[k, 2]
        r0 = Rj[j, 0, 0] * p0 + Rj[j, 0, 1] * p1 + Rj[j, 0, 2] * p2
        r1 = Rj[j, 1, 0] * p0 + Rj[j, 1, 1] * p1 + Rj[j, 1, 2] * p2
        r2 = Rj[j, 2, 0] * p0 + Rj[j, 2, 1] * p1 + Rj[j, 2, 2] * p2
        v0, v1, v2 = kin[j, 0], kin[j, 1], kin[j, 2]
        m0, m1, m2 = kin[j, 3], kin[j, 4], kin[j, 5]
        c0 = v1 * r2 - v2 * r1
        c1 = v2 * r0 - v0 * r2
        c2 = v0 * r1 - v1 * r0
        # specific force in T: classical acceleration of the sensor point minus gravity
        f0 = kin[j, 6] + m1 * r2 - m2 * r1 + v1 * c2 - v2 * c1 - base[9]
        f1 = kin[j, 7] + m2 * r0 - m0 * r2 + v2 * c0 - v0 * c2 - base[10]
        f2 = kin[j, 8] + m0 * r1 - m1 * r0 + v0 * c1 - v1 * c0 - base[11]
        for i in range(3):
            # reading i = (sensor axis i in T) . (vector in T)
            g0, g1, g2 = sensor_axis_in_T(Rj, j, sensor_R, k, i)
            out[s, 6 * k + i] = g0 * v0 + g1 * v1 + g2 * v2
            out[s, 6 * k + 3 + i] = g0 * f0 + g1 * f1 + g2 * f2


@njit(cache=True)
def chain_mag(s, Rj, sensor_R, sensor_joint, base, out):
    """Magnetometer readings of state row ``s`` into ``out[s, 12:18]`` (given chain_poses).

    base: (18,) as in :func:`chain_measure`, with 12:15 and 15:18 the field each sensor
    sees (upper arm, forearm), written in T (constant while the trunk is still, rotated
    with it otherwise); reading = R_T_sensor^T field.
    """
    for k in range(2):
        j = sensor_joint[k]
        m0, m1, m2 = base[12 + 3 * k], base[13 + 3 * k], base[14 + 3 * k]
        for i in range(3):
            g0, g1, g2 = sensor_axis_in_T(Rj, j, sensor_R, k, i)
            out[s, 12 + 3 * k + i] = g0 * m0 + g1 * m1 + g2 * m2


@njit(cache=True)
def still_base(gravity, mag_ref):
    """(18,) base row of a still trunk: no motion, ``gravity`` (3,) m/s^2 in T and the
    magnetometer references ``mag_ref`` (2, 3) in T (see :func:`chain_measure`)."""
    base = np.zeros(18)
    for i in range(3):
        base[9 + i] = gravity[i]
        base[12 + i] = mag_ref[0, i]
        base[15 + i] = mag_ref[1, i]
    return base


@njit(cache=True)
def measure_kernel_batch(q, dq, ddq, joint_R, joint_p, axis, sensor_R, sensor_p, sensor_joint,
                         gravity, out):
    """(N, J) rad, rad/s, rad/s^2 -> out (N, 12), one full kernel evaluation per row."""
    N = q.shape[0]
    nj = joint_R.shape[0]
    Rj = np.empty((nj, 3, 3))
    rj = np.empty((nj, 3))
    ej = np.empty((nj, 3))
    kin = np.empty((nj, 9))
    X = np.empty((1, 3 * nj))
    qv = np.empty(nj)
    tmp = np.empty((1, 12))
    base = still_base(gravity, np.zeros((2, 3)))
    for n in range(N):
        for j in range(nj):
            qv[j] = q[n, j]
            X[0, j] = q[n, j]
            X[0, nj + j] = dq[n, j]
            X[0, 2 * nj + j] = ddq[n, j]
        chain_poses(qv, joint_R, joint_p, axis, Rj, rj, ej)
        chain_measure(X, 0, Rj, rj, ej, sensor_R, sensor_p, sensor_joint, base, kin, tmp)
        for i in range(12):
            out[n, i] = tmp[0, i]
