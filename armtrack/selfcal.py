"""Mounting self-calibration: what a still pose cannot tell, estimated from movement.

A still pose fixes each sensor's tilt (gravity), not its rotation about the vertical,
which for a hanging arm is the rotation about the segment's long axis (PHYSICS-NOTES 3).
Movement makes it observable: the elbow's hinge axis is fixed in both segments, so with a
wrong long-axis mounting the two gyroscopes and the forearm accelerometer disagree with
any pose of the model. armtrack measures that disagreement with the filter itself: the
summed negative log-likelihood (NLL) of the UKF innovations over a movement recording. The
long-axis rotations (upper arm, forearm) that minimise it are the estimate; the NLL's
curvature at the minimum gives an approximate one-sigma (the innovations of a filter that
tracks fast motion are not white, so read it as "how sharply determined", not as a strict
confidence interval).

Arrays in, arrays out: the recording is a :class:`Recording`, nothing is read from disk.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from .calibration import SENSOR_NAMES, Calibration
from .config import Config
from .errors import CalibrationError
from .recording import Recording

if TYPE_CHECKING:  # for annotations only: the tracker is imported inside functions here
    from .tracker import FieldSurvey


def _ry(deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rotate_long_axis(calibration: Calibration, deg: dict[str, float]) -> Calibration:
    """The calibration with each sensor's mounting turned about its segment's long axis (y).

    deg: {"upper_arm": a, "forearm": b} in degrees; R_segment_sensor' = Ry(a) R_segment_sensor.
    """
    new = {}
    for name in SENSOR_NAMES:
        s = calibration.sensor(name)
        new[name] = replace(s, mounting=_ry(deg.get(name, 0.0)) @ s.mounting)
    return replace(calibration, **new)


@dataclass(frozen=True)
class MountingEstimate:
    """Result of :func:`estimate_long_axis_mounting`.

    long_axis_deg / sd_deg: per sensor, deg, the estimated rotation about the segment's long
    axis and its approximate one-sigma (inf: the movement could not tell); applied_deg: deg,
    what was applied to the calibration's mounting (0 where not determined to MAX_SD_DEG);
    nll_nominal / nll_best: the innovation NLL (nats) without and with it; n_samples: samples
    of the recording scanned; movement_rad: rad, the joint excursion seen (sum over joints
    of the angle range), a measure of how much the recording could tell; calibration: the
    calibration with applied_deg applied.
    """

    long_axis_deg: dict[str, float]
    sd_deg: dict[str, float]
    nll_nominal: float
    nll_best: float
    n_samples: int
    movement_rad: float
    applied_deg: dict[str, float]
    calibration: Calibration

    def determined(self, name: str) -> bool:
        """Whether sensor ``name``'s estimate is sharp enough to apply (sd <= MAX_SD_DEG)."""
        return bool(self.sd_deg[name] <= MAX_SD_DEG)

    def to_dict(self) -> dict[str, Any]:
        return {"long_axis_rotation_deg": self.long_axis_deg,
                "long_axis_sd_deg": {k: (v if np.isfinite(v) else None)
                                     for k, v in self.sd_deg.items()},
                "applied_deg": self.applied_deg,
                "nll_nominal": self.nll_nominal, "nll_best": self.nll_best,
                "n_samples": self.n_samples, "movement_rad": self.movement_rad}


ACCEL_WEIGHT = 1.0e3  # accelerometer variance factor during the search (see _nll)
FLAT_NLL = 2.0  # a scan whose NLL varies less than this (nats) cannot tell the rotation
MAX_SD_DEG = 0.5  # an estimate less sharp than this is reported but not applied
# The scan trusts the likelihood only where the filter is consistent: mean normalised
# innovation squared per row about 1. Measured on the simulated scenarios (first 60 s,
# realistic sensors): 0.4-1.7 at up to 180 deg/s, 50-95 at 420 deg/s, where the
# constant-acceleration model lags the movement and the scan's optimum is off by up to 8 deg;
# 6-7 on the real lab trials 11 and 13 (docs/real-data.md), where the estimate absorbed
# model error.
MAX_NIS_PER_ROW = 5.0


def _nll(recording: Recording, config: Config, calibration: Calibration, still: int,
         deg: tuple[float, float], pose: np.ndarray | None, field_survey: FieldSurvey | None = None
         ) -> tuple[float, np.ndarray, float]:
    """Innovation NLL, angles (N, 5) deg and NIS per row of one filter run with the
    mountings turned by ``deg``.

    The accelerometers are down-weighted by ACCEL_WEIGHT: what they say about a rotation is
    biased by anything the chain gets wrong about linear acceleration (measured: 2 deg with
    +-5 % lengths and +-1 cm positions at a factor 1; 0.8 deg on both sensors with a 6 cm
    moving shoulder centre and no mounting error at a factor 100, 0.1 deg at 1e3), while
    the gyroscopes' hinge constraint is purely kinematic. At 1e3 (one sigma 3 m/s^2) they
    still hold the tilt; at 1e4 they no longer do where the gyro readings are missing for
    a while (2.3 s gap: a wrong 14 deg estimate, tests/test_tracker.py).
    """
    from .tracker import StreamingTracker

    cal = rotate_long_axis(calibration, {"upper_arm": deg[0], "forearm": deg[1]})
    f = config.filter
    # the scan runs on the rigid chain: a carrying joint ([arm] carrying_joint) would take up
    # part of a forearm or upper-arm rotation and flatten the likelihood (measured: one-sigma
    # 0.7-0.8 deg instead of 0.1, so nothing was applied)
    config = config.replace(filter=replace(f, accel_noise_var=f.accel_noise_var * ACCEL_WEIGHT),
                            arm=replace(config.arm, carrying_joint=False))
    trk = StreamingTracker(config, cal, recording.dt, initial_pose_deg=pose,
                           still_samples=still, field_survey=field_survey)
    if trk.mag_ref is None:  # no magnetometer to hold the forearm's heading at the start
        _pin_initial_pronation(trk)
    angles, _ = trk.process(recording.imu_matrix(), recording.mag_matrix(),
                            recording.trunk_matrix())
    angles = np.concatenate([angles, trk.flush()[0]])  # rows held back after a late gap
    return trk.nll, angles, trk.nis_per_row


PRONATION_PIN_SD_DEG = 0.1  # one sigma of the initial pronation during the scan (see below)


def _pin_initial_pronation(trk) -> None:
    """Hold the scan's initial pronation at the initial pose (one sigma PRONATION_PIN_SD_DEG).

    A forearm sensor turned by d about the forearm's long axis reads exactly what the
    forearm pronated by d reads: R_HF M_F = Rz(e) Ry(p) Ry(d) M_0 (gyroscopes, accelerometers
    and the elbow hinge alike). Only the pronation at the still pose, where the mounting is
    *defined* (the initial pose), tells them apart. With the filter's usual 2 deg prior the
    scan's hypothesis d is absorbed by a 2 deg initial pronation offset at little cost, and
    without a magnetometer (which pins the forearm's heading in the still pose) the
    likelihood is nearly flat (measured: sd 1.97 deg on a 140 deg elbow flexion, 0.17 deg
    with the pin). So the scan pins it where no magnetometer holds the forearm's heading in
    the still pose. Where one does, it separates the two by itself (sd 0.25 deg on that
    flexion), and the pin cost accuracy on `make accuracy`'s scenarios (worst angle 0.46 ->
    0.52 deg on planar 180 deg/s, 0.84 -> 0.95 deg on doorknob), so it is not used there.
    The shoulder rotation needs no pin: the hinge axis reads the upper-arm mounting directly,
    and the heading is held at HEADING_SD_DEG anyway.
    """
    i = trk.model.n_joints - 1  # the pronation joint is the chain's last
    trk.P[i, :] = 0.0
    trk.P[:, i] = 0.0
    trk.P[i, i] = np.deg2rad(PRONATION_PIN_SD_DEG) ** 2


def estimate_long_axis_mounting(recording: Recording, config: Config,
                                calibration: Calibration, *, own_still_period: bool = True,
                                initial_pose_deg: np.ndarray | None = None,
                                search_deg: float = 20.0,
                                min_movement_rad: float = 1.0,
                                field_survey: FieldSurvey | None = None) -> MountingEstimate:
    """Estimate both sensors' rotation about their segment's long axis from movement.

    recording: a recording with ordinary arm movement (30 s of elbow flexion/extension tells
    the forearm sensor; the upper-arm sensor needs the upper arm to move too: a static upper
    arm reads gravity only, whatever its rotation about the vertical); calibration: its
    still-period calibration (biases, tilt); own_still_period: the recording starts with that
    still period (zero-rate updates there); initial_pose_deg: (5,) deg, contract order, read
    in the reported frames (default: the calibration's); search_deg: half-width of the
    search, deg; min_movement_rad: rad, see below; field_survey: the whole recording's
    magnetometer survey (:func:`armtrack.tracker.survey_field`), so that the scan uses the
    magnetometers exactly where tracking will (None: they are used where the config and the
    file have them).

    A rotation the movement cannot tell (flat likelihood) is reported with sd = inf and left
    at 0; one less sharp than MAX_SD_DEG is reported but not applied. Raises
    :class:`CalibrationError` when the recording hardly moves (joint excursions summed below
    ``min_movement_rad``) or when the filter does not fit it (mean normalised innovation
    squared per row above MAX_NIS_PER_ROW: movement too fast for the motion model).
    """
    still = calibration.n_samples if own_still_period else 0
    pose = initial_pose_deg
    nll0, angles, nis0 = _nll(recording, config, calibration, still, (0.0, 0.0), pose,
                              field_survey)
    movement = float(np.deg2rad(np.ptp(angles, axis=0)).sum())
    if movement < min_movement_rad:
        raise CalibrationError(
            f"the recording moves too little to estimate the mountings (joint excursions "
            f"sum to {np.rad2deg(movement):.0f} deg, need {np.rad2deg(min_movement_rad):.0f}); "
            "record elbow flexion/extension and pronation/supination", recording.source)
    if not nis0 <= MAX_NIS_PER_ROW:
        raise CalibrationError(
            f"the filter does not follow this movement closely enough to estimate the "
            f"mountings (innovations {nis0:.0f} times their predicted variance, need at most "
            f"{MAX_NIS_PER_ROW:g}): use a recording of slower movement (up to about "
            "180 deg/s), and check [filter] gyro_noise_var and the initial pose",
            recording.source)
    cache: dict[tuple[float, float], float] = {(0.0, 0.0): nll0}

    def f(v: np.ndarray) -> float:
        key = (round(float(v[0]), 6), round(float(v[1]), 6))
        if key not in cache:
            cache[key] = _nll(recording, config, calibration, still, key, pose,
                              field_survey)[0]
        return cache[key]

    # 1. coarse scan of each rotation alone (they barely interact)
    step = search_deg / 4
    best = np.zeros(2)
    free = []
    for i in range(2):
        pts = np.arange(-4, 5) * step
        vals = []
        for p in pts:
            v = np.zeros(2)
            v[i] = p
            vals.append(f(v))
        if np.ptp(vals) >= FLAT_NLL:
            free.append(i)
            best[i] = pts[int(np.argmin(vals))]
    # 2. coordinate refinement of the free ones on finer steps
    for step in (search_deg / 8, search_deg / 24, search_deg / 64):
        for _ in range(3):
            moved = False
            for i in free:
                for d in (-step, step):
                    v = best.copy()
                    v[i] += d
                    if f(v) < f(best):
                        best, moved = v, True
            if not moved:
                break
    # 3. parabola through three points per free rotation: optimum and curvature
    h = search_deg / 64
    est = best.copy()
    sd = np.full(2, np.inf)
    for i in free:
        lo, hi = best.copy(), best.copy()
        lo[i] -= h
        hi[i] += h
        f0, fl, fh = f(best), f(lo), f(hi)
        curv = (fl - 2 * f0 + fh) / h ** 2
        if curv > 0:
            vertex = best[i] - (fh - fl) / (2 * h * curv)
            if abs(vertex) <= search_deg:  # a vertex outside the search: not determined
                est[i] = vertex
                sd[i] = 1.0 / np.sqrt(curv)
    applied = np.where(sd <= MAX_SD_DEG, est, 0.0)
    names = ("upper_arm", "forearm")
    applied_d = {n: float(applied[k]) for k, n in enumerate(names)}
    return MountingEstimate(long_axis_deg={n: float(est[k]) if np.isfinite(sd[k]) else 0.0
                                           for k, n in enumerate(names)},
                            sd_deg={n: float(sd[k]) for k, n in enumerate(names)},
                            nll_nominal=float(nll0), nll_best=float(min(cache.values())),
                            n_samples=len(recording), movement_rad=movement,
                            applied_deg=applied_d,
                            calibration=rotate_long_axis(calibration, applied_d))


def _wants(config: Config, own_calibration: bool, calibration: Calibration) -> bool:
    """Whether tracking should estimate the long-axis mountings first.

    ``[calibration] self_calibration``: "off" never; "on" always, unless the calibration
    already carries an estimate (``calibrate --self``); "auto" (default) only when the
    calibration is the recording's own still period (a home recording strapped on by the
    patient), not with a calibration file from a static trial, whose mountings the user chose.
    """
    mode = config.calibration.self_calibration
    if mode == "off" or calibration.self_calibration is not None:
        return False
    return mode == "on" or own_calibration


def self_calibrate(head: Recording, config: Config, calibration: Calibration, *,
                   own_still_period: bool,
                   initial_pose_deg: np.ndarray | None = None,
                   field_survey: FieldSurvey | None = None
                   ) -> tuple[Calibration, dict[str, Any]]:
    """The calibration with the long-axis mountings estimated from ``head``, for tracking.

    head: the recording's first ``[calibration] self_calibration_s`` seconds (what
    :func:`estimate_long_axis_mounting` looks at); own_still_period: head starts with the
    calibration's still period; initial_pose_deg, field_survey: see
    :func:`estimate_long_axis_mounting`.
    Returns (calibration, report): the calibration carries the
    estimate (``self_calibration``) when one was applied; the report (JSON-able) says what was
    estimated, or why nothing was (too little movement: the calibration is returned as is,
    the recording is still tracked).
    """
    try:
        est = estimate_long_axis_mounting(head, config, calibration,
                                          own_still_period=own_still_period,
                                          initial_pose_deg=initial_pose_deg,
                                          field_survey=field_survey)
    except CalibrationError as exc:
        return calibration, {"applied": False, "why_not": exc.message,
                             "seconds_used": float(len(head) * head.dt)}
    report = est.to_dict() | {"applied": any(v != 0.0 for v in est.applied_deg.values()),
                              "seconds_used": float(len(head) * head.dt)}
    return replace(est.calibration, self_calibration=report), report


def calibration_for_tracking(config: Config, calibration: Calibration, own_calibration: bool,
                             n_samples: int, dt: float, head: Callable[[int], Recording],
                             initial_pose_deg: np.ndarray | None = None,
                             field_survey: FieldSurvey | None = None
                             ) -> tuple[Calibration, dict[str, Any] | None]:
    """What ``track`` runs between calibration and filter (in memory and from a file alike).

    head(n): the recording's first n samples as a :class:`Recording`; n_samples, dt (s): the
    whole recording's length and sample period; field_survey: the whole recording's
    magnetometer survey, which tracking uses too. Returns the calibration to track with and the
    self-calibration report (None when ``[calibration] self_calibration`` did not ask for one,
    see :func:`_wants`).
    """
    if not _wants(config, own_calibration, calibration):
        return calibration, None
    n = min(n_samples, max(2, int(round(config.calibration.self_calibration_s / dt))))
    return self_calibrate(head(n), config, calibration, own_still_period=own_calibration,
                          initial_pose_deg=initial_pose_deg, field_survey=field_survey)
