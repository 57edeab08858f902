"""Joint angles from optical markers, in the contract's convention (``CONTRACT.md`` section 1).

Arrays in, angles out; no file IO (``armtrack.io.c3d`` reads C3D files). Marker trajectories
are given per landmark *role* (the keys of :data:`LANDMARKS`), each (N, 3) in mm in any
laboratory frame, NaN where the marker is missing.

Segment frames (columns = the segment's x, y, z axes in lab coordinates), as the converted
real-arm data (``shared/real-arm-dot``) defines them, for the right arm:

- thorax T (ISB, Wu et al. 2005): origin IJ; y from mid(PX, T8) to mid(IJ, C7) (up);
  z normal to the plane (IJ, C7, mid(PX, T8)), pointing right; x = y × z (anterior);
- humerus H: y = GHJC - mid(EL, EM) (along the humerus, up); x normal to the plane of y and
  EM -> EL, pointing anterior (x = y × (EL - EM)); z = x × y (lateral, right);
- forearm F: y = mid(EL, EM) - US (along the ulna, up); x normal to the plane (US, RS, elbow
  centre), anterior in the ISB forearm position (palm facing forward):
  x = (E - US) × (RS - US); z = x × y.

Exception to the contract's zero pose, kept because the reference data use it: the forearm's
zero is ISB's (palm facing forward, forearm supinated), not the contract's thumbs-forward
neutral, so a thumbs-forward pose reads a positive pronation (about 55 deg in the real
N-pose, 90 in theory). Subtract the N-pose value for the contract's pronation.

Angles: R_TH = T^T H and R_HF = H^T F are decomposed as Z-X-Y sequences,
R = Rz(z) Rx(x) Ry(y); for the right arm flexion = z, abduction = -x, rotation = y of R_TH;
elbow flexion = z and pronation = y of R_HF, whose x is the carrying angle
(``elbow_carrying_deg``: the contract's R_HF = Rz Ry has no room for it, the optical one is
reported separately). The left arm is the mirror image: its markers are reflected through a
sagittal plane, which turns it into a right arm with the same clinical angles (the contract's
left-arm formulas R_TH = Rz(θ1) Rx(+θ2) Ry(-θ3), R_HF = Rz(θ4) Ry(-θ5)); its segment frames
are returned in the lab with z toward the subject's right, as the contract wants.

Branches: a Z-X-Y sequence has two solutions, (z, x, y) and (z + π, π - x, y + π). A single
pose takes the one with |x| <= 90 deg and angles in (-180, 180]. A time series
(``continuous=True``) starts there and then, frame by frame, takes whichever solution (each
angle moved by whole turns) is nearer to the previous valid frame, so the angles stay
continuous through ±180 deg and through the gimbal lock at |x| = 90 deg (arm abducted 90 deg
in the rotated plane): abduction may then exceed 90 deg instead of flexion and rotation jumping
by 180. Frames where a landmark is missing or the geometry degenerates are NaN (gaps).

Landmark repair (:func:`repair_landmarks`, optional): the landmarks here are virtual points the
optical software computes from the marker clusters, and they slip against the clusters in
some frames. Each landmark is checked against a rigid fit of its segment's cluster (3+
markers) and landmarks to their positions in a static trial; a landmark more than
``threshold_mm`` from its fitted position is replaced by it (see the function).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

# Landmark roles and what they are.
LANDMARKS: dict[str, str] = {
    "IJ": "incisura jugularis (suprasternal notch)",
    "C7": "spinous process of the 7th cervical vertebra",
    "PX": "processus xiphoideus",
    "T8": "spinous process of the 8th thoracic vertebra",
    "GHJC": "glenohumeral joint centre",
    "EL": "lateral humeral epicondyle",
    "EM": "medial humeral epicondyle",
    "US": "ulnar styloid",
    "RS": "radial styloid",
}
# Which landmarks each segment frame needs.
SEGMENT_LANDMARKS: dict[str, tuple[str, ...]] = {
    "thorax": ("IJ", "C7", "PX", "T8"),
    "humerus": ("GHJC", "EL", "EM"),
    "forearm": ("EL", "EM", "US", "RS"),
}
# Cluster segments for landmark repair: the landmarks a segment's cluster carries.
CLUSTER_LANDMARKS: dict[str, tuple[str, ...]] = {
    "thorax": ("IJ", "C7", "PX", "T8"),
    "upper_arm": ("EL", "EM"),
    "forearm": ("US", "RS"),
}
REPAIR_THRESHOLD_MM = 1.5  # the converted real-arm data's threshold (see repair_landmarks)
STATIC_MAX_RMS_MM = 10.0  # a "static" reference trial whose markers move more is refused

_M = np.diag([1.0, 1.0, -1.0])  # reflection through a sagittal plane (z -> -z)
# cos(x) below this is the gimbal lock of a Z-X-Y sequence (|x| within 6e-5 deg of 90)
GIMBAL_LOCK_COS = 1e-6
_DEGENERATE = 1e-6  # |a × b| / (|a| |b|) below this: the landmarks are (nearly) collinear


@dataclass(frozen=True)
class SegmentFrames:
    """Segment orientations in the lab, (N, 3, 3) each: columns = the segment's x, y, z axes.

    Rows (frames) where a needed landmark is missing or the geometry degenerates are NaN.
    """

    thorax: np.ndarray
    humerus: np.ndarray
    forearm: np.ndarray


@dataclass(frozen=True)
class OpticalAngles:
    """angles_deg: (N, 5) deg, contract order; carrying_deg: (N,) deg, the x angle of R_HF
    (mirrored for the left arm); valid: (N,) bool, False on gap frames (NaN angles);
    repaired: (N,) int, landmarks replaced per frame by :func:`repair_landmarks` (0 without)."""

    angles_deg: np.ndarray
    carrying_deg: np.ndarray
    valid: np.ndarray
    repaired: np.ndarray


# --------------------------------------------------------------------------- frames


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, v / n, np.nan)


def _normal(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """unit(a × b), NaN where a and b are (nearly) parallel or zero. a, b: (N, 3)."""
    c = np.cross(a, b)
    scale = np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        ok = np.linalg.norm(c, axis=-1) > _DEGENERATE * scale
    out = _unit(c)
    out[~ok] = np.nan
    return out


def _frame(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(N, 3, 3) with columns x, y, z = x × y; x ⟂ y unit vectors (N, 3)."""
    return np.stack([x, y, np.cross(x, y)], axis=-1)


def _right_frames(mk: Mapping[str, np.ndarray]) -> SegmentFrames:
    ij, c7, px, t8 = (mk[k] for k in ("IJ", "C7", "PX", "T8"))
    low = 0.5 * (px + t8)
    y_t = _unit(0.5 * (ij + c7) - low)
    z_t = _normal(c7 - ij, low - ij)  # pointing right for IJ anterior, C7 posterior
    x_t = _normal(y_t, z_t)
    elbow = 0.5 * (mk["EL"] + mk["EM"])
    y_h = _unit(mk["GHJC"] - elbow)
    x_h = _normal(y_h, mk["EL"] - mk["EM"])
    y_f = _unit(elbow - mk["US"])
    x_f = _normal(elbow - mk["US"], mk["RS"] - mk["US"])
    return SegmentFrames(_frame(x_t, y_t), _frame(x_h, y_h), _frame(x_f, y_f))


def _checked(markers: Mapping[str, np.ndarray]) -> tuple[dict[str, np.ndarray], int]:
    missing = [k for k in LANDMARKS if k not in markers]
    if missing:
        raise ValueError(f"markers lacks the landmark role(s) {missing}")
    out = {k: np.asarray(markers[k], dtype=np.float64) for k in LANDMARKS}
    n = out["IJ"].shape[0] if out["IJ"].ndim == 2 else -1
    for k, v in out.items():
        if v.ndim != 2 or v.shape != (n, 3):
            raise ValueError(f"marker {k} must be (N, 3) like IJ {out['IJ'].shape}, got "
                             f"{v.shape}")
    return out, n


def segment_frames(markers: Mapping[str, np.ndarray], side: str = "right") -> SegmentFrames:
    """Thorax, humerus and forearm frames from landmarks (see the module doc).

    markers: role -> (N, 3) mm (any length unit works), NaN where missing, for every role of
    :data:`LANDMARKS`. side: "right" or "left" (left: built on the mirrored markers and
    mirrored back, so z points to the subject's right in every segment). Returns
    :class:`SegmentFrames`, NaN on frames a segment cannot be built.
    """
    _side(side)
    mk, _ = _checked(markers)
    if side == "right":
        return _right_frames(mk)
    fr = _right_frames({k: v @ _M for k, v in mk.items()})
    return SegmentFrames(*(_M @ f @ _M for f in (fr.thorax, fr.humerus, fr.forearm)))


def _side(side: str) -> None:
    if side not in ("right", "left"):
        raise ValueError(f"side must be 'right' or 'left', got {side!r}")


# --------------------------------------------------------------------------- decomposition


def zxy_angles(R: np.ndarray) -> np.ndarray:
    """(N, 3) rad (z, x, y) with R = Rz(z) Rx(x) Ry(y), the branch |x| <= π/2.

    R: (N, 3, 3) rotation matrices (or (3, 3) -> (3,)). z and y in (-π, π]; at the gimbal
    lock (|x| = π/2) only z + y (or z - y) is defined and the split is arbitrary.
    """
    R = np.asarray(R, dtype=np.float64)
    single = R.ndim == 2
    R = R.reshape(-1, 3, 3)
    z = np.arctan2(-R[:, 0, 1], R[:, 1, 1])
    x = np.arcsin(np.clip(R[:, 2, 1], -1.0, 1.0))
    y = np.arctan2(-R[:, 2, 0], R[:, 2, 2])
    out = np.stack([z, x, y], axis=-1)
    return out[0] if single else out


def _near(a: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """a moved by whole turns to the nearest of ref (elementwise)."""
    return a - 2 * np.pi * np.round((a - ref) / (2 * np.pi))


def _y_given_z(R: np.ndarray, z: float, x: float) -> float:
    """y of R = Rz(z) Rx(x) Ry(y) when z is known (used at the gimbal lock)."""
    M = _rx_t(x) @ _rz_t(z) @ R  # = Ry(y)
    return float(np.arctan2(M[0, 2], M[0, 0]))


def _rz_t(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])


def _rx_t(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, s], [0.0, -s, c]])


def zxy_near(R: np.ndarray, ref: np.ndarray, lock_cos: float = GIMBAL_LOCK_COS) -> np.ndarray:
    """(N, 3) rad Z-X-Y angles of R (N, 3, 3), each frame on the solution nearest to ``ref``.

    ref: (N, 3) rad, angles known to be close (e.g. a filter's own joint coordinates of the
    same rotations). Of (z, x, y) and (z + π, π - x, y + π), each moved by whole turns, the
    one nearer to ref is taken, so that |x| may exceed π/2 (an arm abducted beyond 90 deg
    keeps reading so, where the |x| <= π/2 branch would turn it into flexion and rotation of
    180 deg). At the gimbal lock (cos x < ``lock_cos``) z is ref's and y takes the rest.
    """
    R = np.asarray(R, dtype=np.float64).reshape(-1, 3, 3)
    ref = np.asarray(ref, dtype=np.float64).reshape(-1, 3)
    p = zxy_angles(R)
    q = np.stack([p[:, 0] + np.pi, np.pi - p[:, 1], p[:, 2] + np.pi], axis=-1)
    a, b = _near(p, ref), _near(q, ref)
    out = np.where((np.sum((b - ref) ** 2, axis=1) < np.sum((a - ref) ** 2, axis=1))[:, None],
                   b, a)
    for k in np.flatnonzero(np.cos(p[:, 1]) < lock_cos):
        z, x = float(ref[k, 0]), float(out[k, 1])
        out[k] = _near(np.array([z, x, _y_given_z(R[k], z, x)]), ref[k])
    return out


def continuous_zxy(R: np.ndarray, lock_cos: float = GIMBAL_LOCK_COS) -> np.ndarray:
    """(N, 3) rad Z-X-Y angles of a rotation series, continuous across frames.

    R: (N, 3, 3); NaN frames give NaN rows and do not reset the continuity. The first valid
    frame takes the branch of :func:`zxy_angles`; each later one the solution ((z, x, y) or
    (z + π, π - x, y + π), each moved by whole turns) nearest to the previous valid frame.
    At the gimbal lock (cos x < ``lock_cos``), where only z ± y is defined, z keeps the
    previous frame's value and y takes the rest.
    """
    R = np.asarray(R, dtype=np.float64).reshape(-1, 3, 3)
    p = zxy_angles(R)
    q = np.stack([p[:, 0] + np.pi, np.pi - p[:, 1], p[:, 2] + np.pi], axis=-1)
    out = np.full_like(p, np.nan)
    prev = None
    for k in np.flatnonzero(np.all(np.isfinite(p), axis=1)):
        if math.cos(p[k, 1]) < lock_cos:
            z = 0.0 if prev is None else float(prev[0])
            x = float(p[k, 1])
            cand = np.array([z, x, _y_given_z(R[k], z, x)])
            out[k] = cand if prev is None else _near(cand, prev)
        elif prev is None:
            out[k] = p[k]
        else:
            a, b = _near(p[k], prev), _near(q[k], prev)
            out[k] = b if np.sum((b - prev) ** 2) < np.sum((a - prev) ** 2) else a
        prev = out[k]
    return out


def joint_angles(R_TH: np.ndarray, R_HF: np.ndarray, side: str = "right",
                 continuous: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Contract angles from the joint rotations.

    R_TH: (N, 3, 3) humerus in thorax; R_HF: (N, 3, 3) forearm in humerus (contract frames:
    x anterior, y superior, z toward the subject's right). continuous: see
    :func:`continuous_zxy` (else every frame independently, :func:`zxy_angles`).
    Returns (angles (N, 5) deg in contract order, carrying (N,) deg: the x angle of R_HF,
    mirrored for the left arm). NaN rotations give NaN rows.
    """
    _side(side)
    R_TH = np.asarray(R_TH, dtype=np.float64).reshape(-1, 3, 3)
    R_HF = np.asarray(R_HF, dtype=np.float64).reshape(-1, 3, 3)
    if side == "left":  # mirror: the left arm's rotations become a right arm's
        R_TH, R_HF = _M @ R_TH @ _M, _M @ R_HF @ _M
    decompose = continuous_zxy if continuous else zxy_angles
    sh = decompose(R_TH)
    el = decompose(R_HF)
    angles = np.stack([sh[:, 0], -sh[:, 1], sh[:, 2], el[:, 0], el[:, 2]], axis=-1)
    return np.degrees(angles), np.degrees(el[:, 1])


def optical_angles(markers: Mapping[str, np.ndarray], side: str = "right", *,
                   continuous: bool = True, repaired: np.ndarray | None = None) -> OpticalAngles:
    """Contract joint angles from landmark trajectories.

    markers: role -> (N, 3) mm, NaN where missing (see :func:`segment_frames`).
    repaired: (N,) int landmark repairs per frame, passed through (from
    :func:`repair_landmarks`). Frames where any segment frame is missing are gaps: NaN angles
    and ``valid`` False. Returns :class:`OpticalAngles`.
    """
    fr = segment_frames(markers, side)
    R_TH = np.swapaxes(fr.thorax, -1, -2) @ fr.humerus
    R_HF = np.swapaxes(fr.humerus, -1, -2) @ fr.forearm
    angles, carrying = joint_angles(R_TH, R_HF, side, continuous=continuous)
    valid = np.all(np.isfinite(angles), axis=1) & np.isfinite(carrying)
    angles[~valid] = np.nan
    carrying[~valid] = np.nan
    n = angles.shape[0]
    rep = np.zeros(n, dtype=np.int64) if repaired is None else np.asarray(repaired, np.int64)
    return OpticalAngles(angles, carrying, valid, rep)


# --------------------------------------------------------------------------- repair


def rigid_fit(ref: np.ndarray, pts: np.ndarray,
              weights: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rigid transforms (Kabsch) taking ``ref`` points onto ``pts``, per frame.

    ref: (K, 3) reference positions; pts: (N, K, 3) measured; weights: (N, K) >= 0 (0 leaves
    a point out), default 1. Returns (R (N, 3, 3), t (N, 3)) minimising
    sum_k w_k |R ref_k + t - pts_k|^2 (a proper rotation, det +1).
    """
    ref = np.asarray(ref, dtype=np.float64)
    pts = np.asarray(pts, dtype=np.float64)
    w = np.ones(pts.shape[:2]) if weights is None else np.asarray(weights, dtype=np.float64)
    sw = w.sum(axis=1, keepdims=True)
    ca = (w @ ref) / sw  # (N, 3)
    cb = np.einsum("nk,nkj->nj", w, pts) / sw
    H = np.einsum("nk,nki,nkj->nij", w, ref[None] - ca[:, None], pts - cb[:, None])
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.swapaxes(Vt, 1, 2) @ np.swapaxes(U, 1, 2)))
    D = np.zeros_like(H)
    D[:, 0, 0] = 1.0
    D[:, 1, 1] = 1.0
    D[:, 2, 2] = np.where(d == 0, 1.0, d)
    R = np.swapaxes(Vt, 1, 2) @ D @ np.swapaxes(U, 1, 2)
    t = cb - np.einsum("nij,nj->ni", R, ca)
    return R, t


def cluster_motion(ref: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rigid motion of a marker cluster from its reference positions, per frame.

    ref: (K, 3) the markers' reference positions (e.g. a static trial's); points: (N, K, 3)
    measured, NaN where missing. Returns (R (N, 3, 3), t (N, 3)) with R ref_k + t ~ points_k
    (:func:`rigid_fit`), NaN on frames where any marker of the cluster is missing.
    """
    P = np.asarray(points, dtype=np.float64)
    ok = np.all(np.isfinite(P), axis=(1, 2))
    R = np.full((P.shape[0], 3, 3), np.nan)
    t = np.full((P.shape[0], 3), np.nan)
    if ok.any():
        R[ok], t[ok] = rigid_fit(np.asarray(ref, dtype=np.float64), P[ok])
    return R, t


def repair_landmarks(markers: Mapping[str, np.ndarray], reference: Mapping[str, np.ndarray],
                     clusters: Mapping[str, Sequence[str]],
                     threshold_mm: float = REPAIR_THRESHOLD_MM,
                     landmarks: Mapping[str, Sequence[str]] = CLUSTER_LANDMARKS,
                     ) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Replace landmarks that slipped against their segment's marker cluster.

    markers: name -> (N, 3) mm, holding the landmark roles and the cluster marker names;
    reference: name -> (3,) mm, the same points in a static trial (their mean position);
    clusters: segment -> cluster marker names (>= 3, e.g. ``{"upper_arm": ["UA1", "UA2",
    "UA3"]}``); landmarks: segment -> the landmark roles its cluster carries
    (:data:`CLUSTER_LANDMARKS`); a segment not in ``clusters`` is left as it is.

    Per segment and frame: fit the static positions of the cluster and of the segment's
    landmarks to the measured ones (:func:`rigid_fit`); if the landmark farthest from its
    fitted position is more than ``threshold_mm`` away, leave it out and fit again, until
    every remaining landmark fits. The landmarks left out are replaced by their static
    position carried by the last fit (cluster + good landmarks). Frames with a cluster marker
    missing are left as they are, and a missing landmark stays missing (no gap filling).
    With the real-arm-dot N-pose as the reference and 1.5 mm this reproduces the converted
    optical files' repairs on every row they score (``ref_ok``).

    Returns (markers with the repaired landmarks, as new arrays; (N,) int repairs per frame).
    """
    if not (math.isfinite(threshold_mm) and threshold_mm > 0):
        raise ValueError(f"threshold_mm must be a positive number, got {threshold_mm!r}")
    out = {k: np.array(v, dtype=np.float64, copy=True) for k, v in markers.items()}
    n = next(iter(out.values())).shape[0] if out else 0
    count = np.zeros(n, dtype=np.int64)
    for seg, cluster in clusters.items():
        lms = [lm for lm in landmarks.get(seg, ()) if lm in out]
        cluster = list(cluster)
        if not lms or len(cluster) < 3:
            continue
        names = cluster + lms
        ref = np.stack([np.asarray(reference[k], dtype=np.float64) for k in names])
        pts = np.stack([np.asarray(markers[k], dtype=np.float64) for k in names], axis=1)
        present = np.all(np.isfinite(pts), axis=2)  # (N, K)
        usable = present[:, : len(cluster)].all(axis=1)
        if not usable.any():
            continue
        P = np.where(present[..., None], pts, 0.0)[usable]
        w = present[usable].astype(np.float64)
        bad = np.zeros_like(w, dtype=bool)
        nc = len(cluster)
        for _ in range(len(lms)):
            R, t = rigid_fit(ref, P, w)
            fitted = np.einsum("nij,kj->nki", R, ref) + t[:, None]
            err = np.linalg.norm(fitted - P, axis=2)
            err[:, :nc] = -1.0  # cluster markers are never left out
            err[w == 0] = -1.0
            worst = np.argmax(err, axis=1)
            over = err[np.arange(len(worst)), worst] > threshold_mm
            if not over.any():
                break
            rows = np.flatnonzero(over)
            w[rows, worst[rows]] = 0.0
            bad[rows, worst[rows]] = True
        if bad.any():
            R, t = rigid_fit(ref, P, w)
            fitted = np.einsum("nij,kj->nki", R, ref) + t[:, None]
            idx = np.flatnonzero(usable)
            for j, lm in enumerate(lms, start=nc):
                rows = bad[:, j]
                out[lm][idx[rows]] = fitted[rows, j]
            count[idx] += bad.sum(axis=1)
    return out, count


# the marker cluster that carries each segment frame in rigid_cluster_angles
SEGMENT_CLUSTER: dict[str, str] = {"thorax": "thorax", "humerus": "upper_arm",
                                   "forearm": "forearm"}


def rigid_cluster_angles(markers: Mapping[str, np.ndarray], reference: Mapping[str, np.ndarray],
                         clusters: Mapping[str, Sequence[str]], side: str = "right"
                         ) -> OpticalAngles:
    """Contract angles as perfectly tracked sensors would give them: every segment frame
    built from the static landmarks carried rigidly by that segment's marker cluster.

    Where each cluster sits on a sensor (as on the real-arm-dot DOTs), this is what a
    method that knew each sensor's orientation exactly, aligned on the static trial, would
    report; its difference from :func:`optical_angles` is how far the landmark frames move
    against the sensors. markers: name -> (N, 3) mm with the cluster marker names;
    reference: name -> (3,) mm, the landmarks and cluster markers in a static trial
    (:func:`static_reference`); clusters: "thorax", "upper_arm" and "forearm" -> their
    marker names (>= 3 each). The humerus frame uses GHJC, EL and EM carried by the
    upper-arm cluster; the forearm frame EL, EM, US and RS carried by the forearm cluster.
    Frames with a cluster marker missing are gaps (NaN angles, ``valid`` False).
    """
    frames = {}
    for seg, cl in SEGMENT_CLUSTER.items():
        names = list(clusters[cl])
        if len(set(names)) < 3:
            raise ValueError(f"cluster {cl!r} needs 3 or more different markers, got {names}")
        R, t = cluster_motion(np.stack([np.asarray(reference[k], np.float64) for k in names]),
                              np.stack([np.asarray(markers[k], np.float64) for k in names], 1))
        carried = {lm: np.einsum("nij,j->ni", R, np.asarray(reference[lm], np.float64)) + t
                   for lm in LANDMARKS}  # (N, 3) each; NaN where the cluster is missing
        frames[seg] = getattr(segment_frames(carried, side), seg)
    R_TH = np.swapaxes(frames["thorax"], -1, -2) @ frames["humerus"]
    R_HF = np.swapaxes(frames["humerus"], -1, -2) @ frames["forearm"]
    angles, carrying = joint_angles(R_TH, R_HF, side)
    valid = np.all(np.isfinite(angles), axis=1) & np.isfinite(carrying)
    angles[~valid] = np.nan
    carrying[~valid] = np.nan
    return OpticalAngles(angles, carrying, valid, np.zeros(angles.shape[0], dtype=np.int64))


ELBOW_CENTRE_MIN_SV = 0.05  # smallest singular value of the SCoRE system per frame (mm/mm):
# below it the movement does not determine the centre in every direction (e.g. one hinge)


def elbow_centre(trials: Sequence[tuple[np.ndarray, np.ndarray]], upper_static: np.ndarray,
                 fore_static: np.ndarray) -> tuple[np.ndarray, float, float]:
    """The point the upper-arm and forearm clusters turn about together (SCoRE).

    trials: (upper-arm cluster (N, K, 3), forearm cluster (N, L, 3)) marker positions per
    movement trial, mm, NaN where missing; upper_static (K, 3), fore_static (L, 3): the same
    markers in the static trial. With each cluster's rigid motion from the static trial,
    (R_u, t_u) and (R_f, t_f) (:func:`rigid_fit`), the centre o (in the static trial's lab
    coordinates) solves R_u o + t_u = R_f o + t_f over every frame in the least-squares sense
    (Ehrig et al. 2006). Elbow flexion alone fixes only the hinge axis; with pronation too
    (the radius turns about another axis through the same joint) the point is determined.

    Returns (o (3,) mm, RMS residual mm, the smallest singular value of the system per frame,
    mm/mm: how well the movement determines o; below ELBOW_CENTRE_MIN_SV it does not).
    """
    A, b = [], []
    for up, fo in trials:
        Ru, tu = cluster_motion(upper_static, up)
        Rf, tf = cluster_motion(fore_static, fo)
        ok = np.isfinite(tu[:, 0]) & np.isfinite(tf[:, 0])
        if not ok.any():
            continue
        A.append((Ru[ok] - Rf[ok]).reshape(-1, 3))
        b.append((tf[ok] - tu[ok]).reshape(-1))
    if not A:
        raise ValueError("no frame with both clusters complete")
    A, b = np.concatenate(A), np.concatenate(b)
    o, *_ = np.linalg.lstsq(A, b, rcond=None)
    rms = float(np.sqrt(np.mean(((A @ o - b).reshape(-1, 3) ** 2).sum(axis=1))))
    sv = float(np.linalg.svd(A, compute_uv=False).min() / np.sqrt(A.shape[0] / 3))
    return o, rms, sv


def elbow_landmarks(static: Mapping[str, np.ndarray], centre: np.ndarray, R_H: np.ndarray,
                    R_F: np.ndarray):
    """:class:`armtrack.angles.ElbowLandmarks` of a static trial.

    static: landmark role -> (3,) mm in the static trial (EL, EM, US, RS); centre: (3,) mm,
    the elbow's rotation centre there (:func:`elbow_centre`); R_H, R_F: (3, 3) the model's
    humerus and forearm frames in the same lab coordinates at that pose (columns = axes).
    The landmarks are returned in m, relative to the centre (E in H, the styloids in F).
    """
    from .angles import ElbowLandmarks

    o = np.asarray(centre, np.float64)
    e = 0.5 * (np.asarray(static["EL"], np.float64) + np.asarray(static["EM"], np.float64))
    to_m = 1e-3
    return ElbowLandmarks(
        elbow_centre_H=tuple((R_H.T @ (e - o) * to_m).tolist()),
        ulnar_styloid_F=tuple((R_F.T @ (np.asarray(static["US"], np.float64) - o)
                               * to_m).tolist()),
        radial_styloid_F=tuple((R_F.T @ (np.asarray(static["RS"], np.float64) - o)
                                * to_m).tolist()))


def static_reference(markers: Mapping[str, np.ndarray],
                     max_rms_mm: float = STATIC_MAX_RMS_MM) -> dict[str, np.ndarray]:
    """name -> (3,) mm: each marker's mean position over a static trial (NaN frames skipped).

    markers: name -> (N, 3) mm. Raises ValueError naming a marker that is never present or
    that moves (RMS distance from its mean) more than ``max_rms_mm``.
    """
    out = {}
    for k, v in markers.items():
        v = np.asarray(v, dtype=np.float64)
        ok = np.all(np.isfinite(v), axis=1)
        if not ok.any():
            raise ValueError(f"marker {k} is missing in every frame of the static trial")
        mean = v[ok].mean(axis=0)
        rms = float(np.sqrt(np.mean(np.sum((v[ok] - mean) ** 2, axis=1))))
        if rms > max_rms_mm:
            raise ValueError(f"marker {k} moves {rms:.1f} mm RMS in the static trial (more "
                             f"than {max_rms_mm:g} mm): not a static trial")
        out[k] = mean
    return out
