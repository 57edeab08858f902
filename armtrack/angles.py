"""The contract's angle decomposition, for models whose joint axes are not the contract's.

With the contract's axes the filter's joint coordinates *are* the five angles. With oblique
elbow and pronation axes (a carrying angle, a radius-ulna pronation axis) they are not: the
angles reported are then those of the segment orientations, decomposed exactly as the
contract (and an optical reference) defines them:

    right arm: R_TH = Rz(a) Rx(-b) Ry(c),  R_HF = Rz(d) Rx(g) Ry(e)
    left arm:  R_TH = Rz(a) Rx(+b) Ry(-c), R_HF = Rz(d) Rx(-g) Ry(-e)

g, the elbow's rotation about the humerus x axis (the carrying angle's change), has no column
in the contract; :func:`contract_angles` returns it separately. All angles in radians.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares


def _zxy(R: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """R (N, 3, 3) = Rz(a) Rx(m) Ry(c) -> a, m, c (N,) rad (m in [-pi/2, pi/2]); the same
    decomposition the optical angles use (:func:`armtrack.optical.zxy_angles`)."""
    from .optical import zxy_angles

    out = zxy_angles(np.asarray(R).reshape(-1, 3, 3))
    return out[:, 0], out[:, 1], out[:, 2]


def contract_angles(R_TH: np.ndarray, R_HF: np.ndarray, side: str
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Five contract angles (N, 5) rad and the carrying-angle change g (N,) rad.

    R_TH, R_HF: (N, 3, 3) segment orientations (humerus in thorax, forearm in humerus).
    """
    s = 1.0 if side == "right" else -1.0
    a, m, c = _zxy(R_TH)
    d, g, e = _zxy(R_HF)
    q = np.stack([a, -s * m, s * c, d, s * e], axis=1)
    return q, s * g


def joint_coordinates_for(model, angles_rad: np.ndarray) -> np.ndarray:
    """(5,) joint coordinates q whose contract angles are ``angles_rad`` (5,) rad.

    The shoulder axes are the contract's, so q1..q3 are the angles themselves; the elbow
    pair (q4, q5) is solved numerically (the carrying angle is left to the model's axes).
    """
    target = np.asarray(angles_rad, dtype=float)
    if model.config.arm.contract_axes:
        return target.copy()

    def resid(x: np.ndarray) -> np.ndarray:
        q = np.r_[target[0:3], x]
        R_TH, R_HF = model.segment_rotations_batch(q[None])
        ang, _ = contract_angles(R_TH, R_HF, model.side)
        d = ang[0, 3:5] - target[3:5]
        return (d + np.pi) % (2 * np.pi) - np.pi

    sol = least_squares(resid, target[3:5], xtol=1e-12, ftol=1e-12, gtol=1e-12)
    return np.r_[target[0:3], sol.x]
