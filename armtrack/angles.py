"""The contract's angle decomposition, for models whose joint axes are not the contract's.

With the contract's axes the filter's joint coordinates *are* the five angles. With oblique
elbow and pronation axes (a carrying angle, a radius-ulna pronation axis) they are not: the
angles reported are then those of the segment orientations, decomposed exactly as the
contract (and an optical reference) defines them:

    right arm: R_TH = Rz(a) Rx(-b) Ry(c),  R_HF = Rz(d) Rx(g) Ry(e)
    left arm:  R_TH = Rz(a) Rx(+b) Ry(-c), R_HF = Rz(d) Rx(-g) Ry(-e)

g, the elbow's rotation about the humerus x axis (the carrying angle's change), has no column
in the contract; :func:`contract_angles` returns it separately. All angles in radians.

Landmark forearm (:class:`ElbowLandmarks`): the ISB forearm frame is built from the
epicondyles' midpoint E, which sits on the humerus, and the styloids, which sit on the
forearm (y from the ulnar styloid to E, x normal to the plane of E and both styloids). The
elbow does not turn about E but about a centre o a centimetre or two away (the capitulum and
trochlea), so that frame is not rigid with the forearm: it tilts against it as the elbow
flexes and the forearm pronates. With the landmarks' positions about o (from a static trial
and a functional centre, :func:`armtrack.optical.elbow_landmarks`), :func:`landmark_forearm`
rebuilds the reference's forearm frame from the model's humerus and forearm orientations.

Anatomical reporting: where the reference's segment frames are anatomical (landmark) frames
that differ from the model's by fixed rotations C_H, C_F (R_H,anat = R_H C_H, R_F,anat =
R_F C_F, e.g. from a static trial with both systems, :func:`anatomical_offsets`), the
orientations are turned by them (:func:`to_anatomical`) before the decomposition.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import least_squares


def _zxy(R: np.ndarray, ref: np.ndarray | None = None
         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """R (N, 3, 3) = Rz(a) Rx(m) Ry(c) -> a, m, c (N,) rad: m in [-pi/2, pi/2] (the
    decomposition the optical angles use, :func:`armtrack.optical.zxy_angles`), or, with
    ref (N, 3) rad, the solution nearest to it (:func:`armtrack.optical.zxy_near`)."""
    from .optical import zxy_angles, zxy_near

    R = np.asarray(R).reshape(-1, 3, 3)
    out = zxy_angles(R) if ref is None else zxy_near(R, ref)
    return out[:, 0], out[:, 1], out[:, 2]


def contract_angles(R_TH: np.ndarray, R_HF: np.ndarray, side: str,
                    near: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Five contract angles (N, 5) rad and the carrying-angle change g (N,) rad.

    R_TH, R_HF: (N, 3, 3) segment orientations (humerus in thorax, forearm in humerus).
    near: (N, 3) rad shoulder angles (flexion, abduction, rotation) close to the answer,
    e.g. the filter's own shoulder coordinates: the shoulder's Z-X-Y solution nearest to
    them is taken, so that abduction beyond 90 deg reads as such (an optical reference
    decomposed with continuity, ``armtrack optical``, does the same). None: the branch
    |abduction| <= 90 deg.
    """
    s = 1.0 if side == "right" else -1.0
    ref = None
    if near is not None:
        near = np.asarray(near, dtype=float).reshape(-1, 3)
        ref = np.stack([near[:, 0], -s * near[:, 1], s * near[:, 2]], axis=1)
    a, m, c = _zxy(R_TH, ref)
    d, g, e = _zxy(R_HF)
    q = np.stack([a, -s * m, s * c, d, s * e], axis=1)
    return q, s * g


def joint_coordinates_for(model, angles_rad: np.ndarray) -> np.ndarray:
    """(J,) joint coordinates q whose contract angles are ``angles_rad`` (5,) rad.

    The shoulder axes are the contract's, so q1..q3 are the angles themselves; the elbow
    pair (q4, q5) is solved numerically (the carrying angle is left to the model's axes;
    a carrying joint, with ``[arm] carrying_joint``, stays at its zero).
    """
    target = np.asarray(angles_rad, dtype=float)
    if model.config.arm.contract_axes:
        return target.copy()
    extra = np.zeros(model.n_joints - 5)  # the carrying joint, if any, at its zero

    def joints(x: np.ndarray) -> np.ndarray:
        return np.r_[target[0:3], x[0], extra, x[1]]

    def resid(x: np.ndarray) -> np.ndarray:
        R_TH, R_HF = model.segment_rotations_batch(joints(x)[None])
        ang, _ = contract_angles(R_TH, R_HF, model.side)
        d = ang[0, 3:5] - target[3:5]
        return (d + np.pi) % (2 * np.pi) - np.pi

    sol = least_squares(resid, target[3:5], xtol=1e-12, ftol=1e-12, gtol=1e-12)
    return joints(sol.x)


def contract_rotations(angles_rad: np.ndarray, side: str) -> tuple[np.ndarray, np.ndarray]:
    """(R_TH, R_HF), each (N, 3, 3), of contract angles (N, 5) rad (carrying angle 0)."""
    q = np.atleast_2d(np.asarray(angles_rad, dtype=float))
    from .model import _rodrigues

    x, y, z = np.eye(3)
    s = 1.0 if side == "right" else -1.0
    R_TH = _rodrigues(z, q[:, 0]) @ _rodrigues(x, -s * q[:, 1]) @ _rodrigues(y, s * q[:, 2])
    R_HF = _rodrigues(z, q[:, 3]) @ _rodrigues(y, s * q[:, 4])
    return R_TH, R_HF


def to_anatomical(R_TH: np.ndarray, R_HF: np.ndarray, C_H: np.ndarray, C_F: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Model segment orientations (N, 3, 3) -> anatomical ones: R_TH C_H, C_H^T R_HF C_F."""
    return R_TH @ C_H, C_H.T @ R_HF @ C_F


def anatomical_offsets(R_TH: np.ndarray, R_HF: np.ndarray, anatomical_rad: np.ndarray,
                       side: str) -> tuple[np.ndarray, np.ndarray]:
    """C_H, C_F (3, 3) that make a static pose's model orientations read as the reference.

    R_TH, R_HF: (3, 3) the model's segment orientations at the static pose; anatomical_rad:
    (5,) rad the reference's contract angles at that pose (e.g. the optical mean over the
    still period). The thorax frames are taken as common (T is defined by both systems the
    same way: ISB axes, y up).
    """
    A_TH, A_HF = contract_rotations(anatomical_rad, side)
    C_H = R_TH.T @ A_TH[0]
    C_F = R_HF.T @ C_H @ A_HF[0]
    return C_H, C_F


_MIRROR = np.diag([1.0, 1.0, -1.0])  # sagittal reflection (the optical module's left arm)


@dataclass(frozen=True)
class ElbowLandmarks:
    """The ISB forearm frame's landmarks about the elbow's rotation centre o.

    elbow_centre_H: (3,) m, the epicondyles' midpoint E in the model's humerus frame H;
    ulnar_styloid_F, radial_styloid_F: (3,) m, the styloids in the model's forearm frame F;
    all three relative to o, the point the humerus and the forearm turn about together.
    """

    elbow_centre_H: tuple[float, float, float]
    ulnar_styloid_F: tuple[float, float, float]
    radial_styloid_F: tuple[float, float, float]

    def to_dict(self) -> dict[str, Any]:
        return {"elbow_centre_H": list(self.elbow_centre_H),
                "ulnar_styloid_F": list(self.ulnar_styloid_F),
                "radial_styloid_F": list(self.radial_styloid_F)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ElbowLandmarks:
        vec = {k: tuple(float(v) for v in d[k]) for k in
               ("elbow_centre_H", "ulnar_styloid_F", "radial_styloid_F")}
        if any(len(v) != 3 or not np.all(np.isfinite(v)) for v in vec.values()):
            raise ValueError("elbow landmarks must be three finite 3-vectors (m)")
        return cls(**vec)


def landmark_forearm(R_HF: np.ndarray, lm: ElbowLandmarks, side: str) -> np.ndarray:
    """(N, 3, 3) the reference's forearm frame in H, from the model's R_HF (N, 3, 3).

    E stays where it is in H; the styloids turn with the model's forearm about o. The frame
    is built from them exactly as :mod:`armtrack.optical` builds it from markers (the left
    arm on the mirrored points, mirrored back).
    """
    R = np.asarray(R_HF, dtype=float).reshape(-1, 3, 3)
    e = np.asarray(lm.elbow_centre_H, dtype=float)
    us = R @ np.asarray(lm.ulnar_styloid_F, dtype=float)  # (N, 3) in H, from o
    rs = R @ np.asarray(lm.radial_styloid_F, dtype=float)
    if side == "left":
        e, us, rs = _MIRROR @ e, us @ _MIRROR, rs @ _MIRROR
    y = e - us
    x = np.cross(y, rs - us)
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    F = np.stack([x, y, np.cross(x, y)], axis=2)
    return _MIRROR @ F @ _MIRROR if side == "left" else F


def landmark_model_pose_deg(lm: ElbowLandmarks, pose_deg: np.ndarray, side: str) -> np.ndarray:
    """(5,) deg: the model's contract angles whose landmark forearm reads ``pose_deg``.

    The inverse of :func:`landmark_forearm` for a pose given in the reference's frames (e.g.
    an optical initial pose): the shoulder angles are the same; the model's elbow flexion and
    pronation are solved for, with the model's carrying angle taken as zero (where a
    carrying joint starts; a configured fixed carrying angle is not accounted for here).
    """
    target = np.deg2rad(np.asarray(pose_deg, dtype=float))

    def resid(x: np.ndarray) -> np.ndarray:
        q = np.r_[target[0:3], x]
        R_TH, R_HF = contract_rotations(q, side)
        ang, _ = contract_angles(R_TH, landmark_forearm(R_HF, lm, side), side)
        d = ang[0, 3:5] - target[3:5]
        return (d + np.pi) % (2 * np.pi) - np.pi

    sol = least_squares(resid, target[3:5], xtol=1e-12, ftol=1e-12, gtol=1e-12)
    return np.rad2deg(np.r_[target[0:3], sol.x])


def rotation_angle_deg(R: np.ndarray) -> float:
    """The angle (deg) of a rotation matrix (3, 3)."""
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))))


def from_anatomical(angles_rad: np.ndarray, C_H: np.ndarray, C_F: np.ndarray, side: str
                    ) -> np.ndarray:
    """Contract angles (N, 5) rad read in the anatomical frames -> the same pose's contract
    angles in the model's frames (the inverse of :func:`to_anatomical`; the model's carrying
    angle change, which has no column, is dropped)."""
    angles_rad = np.atleast_2d(np.asarray(angles_rad, dtype=float))
    A_TH, A_HF = contract_rotations(angles_rad, side)
    q, _ = contract_angles(A_TH @ C_H.T, C_H @ A_HF @ C_F.T, side, near=angles_rad[:, 0:3])
    return q


def anatomical_of(arm) -> tuple[np.ndarray, np.ndarray] | None:
    """(C_H, C_F) of an :class:`ArmConfig`'s ``anatomical_*``, None when both are identity."""
    C_H, C_F = np.array(arm.anatomical_humerus), np.array(arm.anatomical_forearm)
    if np.array_equal(C_H, np.eye(3)) and np.array_equal(C_F, np.eye(3)):
        return None
    return C_H, C_F


def reported_pose_deg(arm, pose_deg: np.ndarray) -> np.ndarray:
    """The model's contract angles (5,) deg -> the same pose read in the reported
    (anatomical) frames, the inverse of :func:`model_pose_deg` (exact where the anatomical
    offsets add no carrying angle, which has no column); unchanged without offsets."""
    offsets = anatomical_of(arm)
    if offsets is None:
        return np.asarray(pose_deg, dtype=float)
    q = np.deg2rad(np.asarray(pose_deg, dtype=float)).reshape(1, 5)
    A_TH, A_HF = to_anatomical(*contract_rotations(q, arm.side), *offsets)
    return np.rad2deg(contract_angles(A_TH, A_HF, arm.side, near=q[:, 0:3])[0][0])


def model_pose_deg(arm, pose_deg: np.ndarray) -> np.ndarray:
    """A pose given by the user (read in the reported, anatomical frames) -> the model's
    contract angles (5,) deg; unchanged without anatomical offsets."""
    offsets = anatomical_of(arm)
    if offsets is None:
        return np.asarray(pose_deg, dtype=float)
    return np.rad2deg(from_anatomical(np.deg2rad(pose_deg)[None], *offsets, arm.side)[0])


# The humerothoracic angles of the ISB recommendation (Wu et al. 2005, the Y-X-Y sequence),
# written beside the contract's five: where the arm points (plane of elevation, elevation)
# and how the humerus is turned about its own axis. They need no choice between flexion and
# abduction first, and the elevation has no gimbal lock at all.
HUMEROTHORACIC_COLUMNS = (
    "plane_of_elevation_deg",
    "humeral_elevation_deg",
    "humeral_axial_rotation_deg",
)


def humerothoracic_deg(shoulder_deg: np.ndarray) -> np.ndarray:
    """ISB humerothoracic angles (N, 3) deg from the contract's shoulder angles.

    shoulder_deg: (N, 3) deg, shoulder flexion, abduction and internal rotation (the first
    three contract columns; NaN rows give NaN rows). Either arm: the contract mirrors the left
    arm so that R_TH of the left arm is the right arm's R_TH of the same three numbers
    reflected through the sagittal plane, and these angles are read from the right arm's.

    With R_TH = Rz(flexion) Rx(-abduction) Ry(rotation) (the right arm's, thorax frame T:
    x anterior, y superior, z right) written as Ry(pe) Rx(-e) Ry(ar):

    - plane of elevation pe, (-180, 180] deg: 0 = the arm raised in the frontal plane
      (abduction), 90 = in the sagittal plane in front (flexion), negative = behind it;
    - humeral elevation e, [0, 180] deg: the angle between the humerus's long axis and the
      downward vertical of the thorax (0 hanging, 90 horizontal, 180 overhead), arccos of
      R_TH[1, 1];
    - axial rotation ar, (-180, 180] deg: internal rotation positive, as the contract's.

    Near e = 0 (and 180) pe and ar are ill-conditioned: only their sum is defined there, and
    an error of 1 deg in where the humerus points moves each by about 1 / sin(e) deg (3 deg
    at e = 20 deg, 6 deg at 10 deg); exactly at 0 pe is written as 0 and ar takes the whole
    turn about the long axis. The elevation is well defined everywhere. The sequence couples
    ar to pe as the ISB notes: a pure flexion of 90 deg from the zero pose reads pe = 90,
    e = 90, ar = -90.
    """
    q = np.deg2rad(np.atleast_2d(np.asarray(shoulder_deg, dtype=float)))
    if q.ndim != 2 or q.shape[1] != 3:
        raise ValueError(f"shoulder_deg must be (N, 3), got {np.shape(shoulder_deg)}")
    R, _ = contract_rotations(np.c_[q, np.zeros((q.shape[0], 2))], "right")
    # R = Ry(pe) Rx(-e) Ry(ar): row 1 = (-sin e sin ar, cos e, sin e cos ar),
    # column 1 = (-sin e sin pe, cos e, -sin e cos pe)
    e = np.arccos(np.clip(R[:, 1, 1], -1.0, 1.0))
    pe = np.arctan2(-R[:, 0, 1], -R[:, 2, 1])
    ar = np.arctan2(-R[:, 1, 0], R[:, 1, 2])
    # the arm straight down (or up): R = Ry(pe + ar) (or Ry(pe) Rx(-180) Ry(ar)), so only the
    # sum is defined; it is written as pe = 0 and ar = the whole turn about y
    flat = np.hypot(R[:, 1, 0], R[:, 1, 2]) < 1e-9
    pe[flat] = 0.0
    ar[flat] = np.arctan2(R[flat, 0, 2], R[flat, 0, 0])  # row 0 of Ry(ar), Rx(180) Ry(ar)
    out = np.rad2deg(np.stack([pe, e, ar], axis=1)) + 0.0  # + 0.0: no -0.0
    out[:, [0, 2]] = np.where(out[:, [0, 2]] <= -180.0, 180.0, out[:, [0, 2]])  # (-180, 180]
    return out


# Below this elevation (and above 180 minus it) the files leave the plane of elevation and
# the axial rotation empty: there they are not defined to better than 1 / sin(15 deg) = 3.9
# times the error in where the arm points, and while the arm hangs they are noise.
HT_MIN_ELEVATION_DEG = 15.0


def humerothoracic_columns(angles_deg: np.ndarray) -> dict[str, np.ndarray]:
    """The :data:`HUMEROTHORACIC_COLUMNS` of contract angles (N, 5) deg: name -> (N,) deg,
    as the angle CSVs write them: :func:`humerothoracic_deg` of the first three columns,
    with the plane of elevation and the axial rotation NaN (an empty cell) where the
    elevation is within :data:`HT_MIN_ELEVATION_DEG` of 0 or 180 deg."""
    h = humerothoracic_deg(np.asarray(angles_deg, dtype=float).reshape(-1, 5)[:, :3])
    e = h[:, 1]
    near_vertical = (e < HT_MIN_ELEVATION_DEG) | (e > 180.0 - HT_MIN_ELEVATION_DEG)
    h[near_vertical, 0] = np.nan
    h[near_vertical, 2] = np.nan
    return {c: h[:, k] for k, c in enumerate(HUMEROTHORACIC_COLUMNS)}
