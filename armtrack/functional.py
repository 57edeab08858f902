"""Functional calibration: the elbow and pronation axes from movement (hinge estimation).

For a hinge, the two segments' angular velocities differ only along the hinge axis j, so
the parts perpendicular to j have the same length in both segments:

    |w1 x j1| = |w2 x j2|        (w1, w2: gyros in their sensor frames; j1, j2: the axis)

(Seel, Schauer & Raisch 2012). Minimising the squared difference over j1, j2 (two unit
vectors, four angles) estimates the axis in both sensor frames from the gyroscopes alone,
with no knowledge of how the sensors sit on the segments. An elbow flexion/extension
recording gives the elbow axis; a pronation/supination recording (elbow still) gives the
pronation axis. Through the configured mountings the axes become the model's joint axes
(elbow axis in H, pronation axis in F).

What it needs: both segments must turn with components perpendicular to the axis. If the
upper arm is perfectly still, |w1 x j1| = 0 for every j1 and the axis in the upper-arm frame
is not determined; the reported one-sigma says so, and an axis less certain than
``max_sd_deg`` is refused.

Arrays in, arrays out (no files).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from .errors import CalibrationError


def _unit(theta: float, phi: float) -> np.ndarray:
    return np.array([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)])


def _angles_of(v: np.ndarray) -> tuple[float, float]:
    v = v / np.linalg.norm(v)
    return float(np.arccos(np.clip(v[2], -1, 1))), float(np.arctan2(v[1], v[0]))


@dataclass(frozen=True)
class HingeFit:
    """j1 (3,) in sensor 1, j2 (3,) in sensor 2 (unit); sd1_deg, sd2_deg their approximate
    angular one-sigma, deg; rms: residual rms, rad/s; n: samples used; motion: rms of
    sensor 2's angular rate |gyro2| over those samples, rad/s (stored as
    ``relative_rate_rms_rad_s``)."""

    j1: np.ndarray
    j2: np.ndarray
    sd1_deg: float
    sd2_deg: float
    rms: float
    n: int
    motion: float

    def to_dict(self) -> dict:
        return {"j1": self.j1.tolist(), "j2": self.j2.tolist(), "sd1_deg": self.sd1_deg,
                "sd2_deg": self.sd2_deg, "residual_rms_rad_s": self.rms, "n_samples": self.n,
                "relative_rate_rms_rad_s": self.motion}


def fit_hinge(gyro1: np.ndarray, gyro2: np.ndarray, guess1: np.ndarray, guess2: np.ndarray,
              *, min_rate: float = 0.2, max_samples: int = 6000) -> HingeFit:
    """Hinge axis in both sensor frames from two gyroscopes.

    gyro1, gyro2: (N, 3) rad/s, bias-corrected, sensor frames, same time base (NaN rows
    skipped); guess1, guess2: (3,) starting axes (and the sign convention: the result points
    the same way as the guess); min_rate: rad/s, samples where neither sensor turns faster
    are left out; max_samples: more are thinned evenly to this many. Raises
    :class:`CalibrationError` with fewer than 50 moving samples.
    """
    g1 = np.asarray(gyro1, float)
    g2 = np.asarray(gyro2, float)
    ok = np.isfinite(g1).all(axis=1) & np.isfinite(g2).all(axis=1)
    ok &= (np.linalg.norm(g1, axis=1) > min_rate) | (np.linalg.norm(g2, axis=1) > min_rate)
    g1, g2 = g1[ok], g2[ok]
    if g1.shape[0] < 50:
        raise CalibrationError(f"only {g1.shape[0]} samples with movement faster than "
                               f"{min_rate} rad/s; the functional recording must move the joint")
    if g1.shape[0] > max_samples:
        idx = np.linspace(0, g1.shape[0] - 1, max_samples).astype(int)
        g1, g2 = g1[idx], g2[idx]

    def resid(p: np.ndarray) -> np.ndarray:
        j1 = _unit(p[0], p[1])
        j2 = _unit(p[2], p[3])
        return np.linalg.norm(np.cross(g1, j1), axis=1) - np.linalg.norm(np.cross(g2, j2),
                                                                           axis=1)

    starts = [np.r_[_angles_of(guess1), _angles_of(guess2)]]
    rng = np.random.default_rng(0)  # fixed: the fit is deterministic
    for _ in range(6):
        starts.append(np.r_[_angles_of(rng.normal(size=3)), _angles_of(rng.normal(size=3))])
    best = None
    for p0 in starts:
        sol = least_squares(resid, p0, loss="soft_l1", f_scale=0.1, xtol=1e-10, ftol=1e-10)
        if best is None or sol.cost < best.cost:
            best = sol
    p = best.x
    j1, j2 = _unit(p[0], p[1]), _unit(p[2], p[3])
    if j1 @ guess1 < 0:
        j1 = -j1
    if j2 @ guess2 < 0:
        j2 = -j2
    r = resid(p)
    dof = max(r.size - 4, 1)
    s2 = float(r @ r) / dof
    J = best.jac
    try:
        cov = s2 * np.linalg.inv(J.T @ J)
        sd1 = np.sqrt(max(cov[0, 0], 0) + np.sin(p[0]) ** 2 * max(cov[1, 1], 0))
        sd2 = np.sqrt(max(cov[2, 2], 0) + np.sin(p[2]) ** 2 * max(cov[3, 3], 0))
    except np.linalg.LinAlgError:
        sd1 = sd2 = np.inf
    rel = np.linalg.norm(g2, axis=1)
    return HingeFit(j1=j1, j2=j2, sd1_deg=float(np.degrees(sd1)), sd2_deg=float(np.degrees(sd2)),
                    rms=float(np.sqrt(np.mean(r ** 2))), n=int(g1.shape[0]),
                    motion=float(np.sqrt(np.mean(rel ** 2))))


def angle_between_deg(a: np.ndarray, b: np.ndarray) -> float:
    """deg, the angle between two (3,) directions (any lengths)."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    return float(np.degrees(np.arccos(np.clip(a @ b, -1.0, 1.0))))


MAX_AXIS_SD_DEG = 3.0  # an axis less certain than this is refused (kept as configured)


def functional_axes(recordings, calibration, config) -> dict:
    """Elbow and pronation axes from functional recordings.

    recordings: a list of :class:`Recording` (elbow flexion/extension; pronation/supination
    with the elbow still), on which the hinge fit runs with the calibration's gyro biases.
    Each recording is classified by the axis it shows in the forearm frame (near the
    configured elbow axis: elbow; near the pronation axis: pronation). The axes found in the
    sensor frames are written in H and F through the calibration's mountings, the ones the
    tracker uses, so that model and data agree (the still-pose tilt refinement may have
    turned a mounting by a few degrees to absorb what the configured axes got wrong at that
    pose; the axes then follow the same frames).

    Returns {"elbow_axis": (3,) in H, "pronation_axis": (3,) in F, "*_sd_deg", "details"}:
    an axis no recording determined to MAX_AXIS_SD_DEG stays as configured ("details" says
    why). Raises :class:`CalibrationError` when no recording determines any axis.
    """
    arm = config.arm
    fits = []
    R_H0, R_F0 = calibration.upper_arm.mounting, calibration.forearm.mounting
    for rec in recordings:
        g1 = rec.upper_arm.gyro - calibration.upper_arm.gyro_bias
        g2 = rec.forearm.gyro - calibration.forearm.gyro_bias
        cand = {}
        for kind in ("elbow", "pronation"):
            nominal = np.asarray(arm.elbow_axis if kind == "elbow" else arm.pronation_axis)
            cand[kind] = fit_hinge(g1, g2, R_H0.T @ nominal, R_F0.T @ nominal)
        # which joint moved: the axis found in the forearm lies near the configured elbow
        # axis (F's z) or pronation axis (F's y); sign does not matter here
        fit = min(cand.values(), key=lambda f: f.rms)

        def near(kind: str, fit: HingeFit = fit) -> float:
            nominal = np.asarray(arm.elbow_axis if kind == "elbow" else arm.pronation_axis)
            a = R_F0 @ fit.j2
            return abs(float(a @ nominal)) / np.linalg.norm(a) / np.linalg.norm(nominal)

        kind = max(("elbow", "pronation"), key=near)
        nominal = np.asarray(arm.elbow_axis if kind == "elbow" else arm.pronation_axis)
        if fit.j2 @ (R_F0.T @ nominal) < 0:  # positive rotation keeps its meaning
            fit = HingeFit(-fit.j1, -fit.j2, fit.sd1_deg, fit.sd2_deg, fit.rms, fit.n,
                           fit.motion)
        fits.append((rec, kind, fit))

    def assemble(R_H: np.ndarray, R_F: np.ndarray) -> dict:
        out = {"elbow_axis": list(arm.elbow_axis), "pronation_axis": list(arm.pronation_axis),
               "elbow_axis_sd_deg": None, "pronation_axis_sd_deg": None, "details": []}
        for rec, kind, fit in fits:
            if kind == "pronation":
                axis, sd, frame, key = R_F @ fit.j2, fit.sd2_deg, "F", "pronation_axis"
            else:
                axis, sd, frame, key = R_H @ fit.j1, fit.sd1_deg, "H", "elbow_axis"
            axis = axis / np.linalg.norm(axis)
            entry = {"recording": rec.source, "joint": kind, **fit.to_dict(),
                     "axis_in_segment": axis.tolist(), "segment_frame": frame, "sd_deg": sd,
                     "angle_from_configured_deg": angle_between_deg(axis,
                                                                    np.asarray(getattr(arm, key)))}
            best = out[f"{key}_sd_deg"]
            if sd <= MAX_AXIS_SD_DEG and (best is None or sd < best):
                out[key] = axis.tolist()
                out[f"{key}_sd_deg"] = sd
                entry["used"] = True
            else:
                entry["used"] = False
                entry["why_not"] = (f"one-sigma {sd:.1f} deg > {MAX_AXIS_SD_DEG} deg"
                                    if sd > MAX_AXIS_SD_DEG else "a better-determined one was used")
            out["details"].append(entry)
        return out

    out = assemble(R_H0, R_F0)
    if not any(d["used"] for d in out["details"]):
        worst = ", ".join(f"{d['joint']} {d['sd_deg']:.1f} deg" for d in out["details"])
        raise CalibrationError(f"the functional recordings do not determine any joint axis to "
                               f"{MAX_AXIS_SD_DEG} deg (one-sigma: {worst}); record larger "
                               "elbow flexion/extension and pronation/supination movements")
    return out
