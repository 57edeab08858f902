"""The tracking pipeline: calibration + UKF over a recording, in chunks.

Arrays in, arrays out: :func:`track_recording` takes a :class:`Recording`, a
:class:`Config` and optionally a :class:`Calibration`, and returns the joint
angles with their one-sigma uncertainties. The filter runs chunk by chunk,
handing its state (x, P) from one chunk to the next, so the result does not
depend on the chunk size (a test proves it) and a caller can report progress.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from .accbias import (
    AccelBias,
    RestCollector,
    corrected_calibration,
    estimate_accel_bias,
    still_acc_sd,
    tilt_change_deg,
)
from .angles import (
    ElbowLandmarks,
    anatomical_of,
    contract_angles,
    humerothoracic_columns,
    joint_coordinates_for,
    landmark_forearm,
    landmark_model_pose_deg,
    model_pose_deg,
    rotation_angle_deg,
    to_anatomical,
)
from .calibration import (
    Calibration,
    SensorCalibration,
    calibrate,
    check_units,
    large_tilt_note,
    realigned_away,
)
from .config import ANGLE_COLUMNS, CARRYING_JOINT, GRAVITY, Config
from .errors import CalibrationError, UsageError
from .model import ArmModel
from .recording import Recording
from .selfcal import calibration_for_tracking
from .trunk import TrunkMotion
from .ukf import FilterResult, make_params, rts_backward, run_filter
from .windows import trailing_window_stats

PAPER_FS = 128.0  # Hz, the rate at which the paper's process noise variance was set
STILL_RATE_SD = 0.005  # rad/s, zero-rate pseudo-measurement during the calibration period
SMOOTH_SEGMENT = 8192  # samples smoothed per backward pass (fixed: results do not depend on
SMOOTH_LAG = 2560  # the read block size); samples of look-ahead beyond each segment (20 s)
TRUNK_LEVEL_S = 0.5  # s: the trunk sensor's first samples define T's up axis
GAP_RESET_S = 0.25  # s: a sensor missing this long restarts the filter when it is back
GAP_ANGLE_SD_DEG = 10.0  # deg: one sigma the angles are widened by at such a restart
GAP_GRAVITY_MIN_S = 0.4  # s: after a gap this long the angles restart from gravity (a
# shorter one leaves the held state near the pose: on real trial 11, re-seeding after 0.25 s
# of fast movement cost 12 deg of shoulder rotation, keeping the held state after 0.5 s 55)
GAP_GRAVITY_S = 0.1  # s: the samples after the gap whose specific force gives that pose
MOUNT_WALK_VAR = 1e-10  # rad^2/s: mountings are constant; a trace of noise keeps P regular
STILL_GUARD_S = 0.25  # s: a still period found by "auto" starts this long after the movement
MAX_DT_S = 1.0  # s: the longest sample period a StreamingTracker accepts (1 Hz; dt in ms is 1000x)


@dataclass
class TrackResult:
    """Joint angles of a recording.

    time_s: (N,) s on the file's clock; angles_deg: (N, 5) deg, contract order; sd_deg:
    (N, 5) deg, one-sigma from the filter covariance; calibration used; stats: counts and
    timings.
    """

    time_s: np.ndarray
    angles_deg: np.ndarray
    sd_deg: np.ndarray
    calibration: Calibration
    stats: dict[str, Any] = field(default_factory=dict)

    def to_dataframe(self):
        """A pandas DataFrame with the columns of ``track``'s CSV: ``time_s``, the five angle
        columns, their ``*_sd_deg``, then the ISB humerothoracic angles
        (:data:`armtrack.angles.HUMEROTHORACIC_COLUMNS`)."""
        import pandas as pd

        df = pd.DataFrame({"time_s": self.time_s})
        for i, c in enumerate(ANGLE_COLUMNS):
            df[c] = self.angles_deg[:, i]
        for i, c in enumerate(ANGLE_COLUMNS):
            df[c.replace("_deg", "_sd_deg")] = self.sd_deg[:, i]
        for c, v in humerothoracic_columns(self.angles_deg).items():
            df[c] = v
        return df


def filter_params(config: Config, dt: float):
    """UKF constants (:class:`armtrack.ukf.UKFParams`) for a sample period ``dt`` s.

    The process noise variance is the paper's per-sample variance at 128 Hz; at other
    rates it is scaled by dt * 128 so that the motion model means the same in time.
    """
    f = config.filter
    accel_var = f.process_noise_var * dt * PAPER_FS
    params = make_params(dt, f.alpha, accel_var, f.gyro_noise_var, f.accel_noise_var,
                       gate=f.gate_sigma, n_bias=6 if f.gyro_bias_states else 0,
                       bias_walk_var=f.bias_walk_var,
                       n_mount=6 if f.mounting_states else 0, mount_walk_var=MOUNT_WALK_VAR,
                       mag_var=f.mag_noise_var, mag_gate=f.mag_gate_sigma,
                       n_joints=config.arm.n_joints,
                       carrying_accel_var=f.carrying_process_noise_var * dt * PAPER_FS)
    if f.rom_limits:
        lo, hi = params.rom_lo.copy(), params.rom_hi.copy()  # (J,)
        idx = list(config.arm.angle_joints)
        lo[idx] = np.deg2rad(np.asarray(f.rom_min_deg, dtype=float))
        hi[idx] = np.deg2rad(np.asarray(f.rom_max_deg, dtype=float))
        if config.arm.carrying_joint:  # +-carrying_limit_deg about the carrying angle
            lo[CARRYING_JOINT] = -np.deg2rad(f.carrying_limit_deg)
            hi[CARRYING_JOINT] = np.deg2rad(f.carrying_limit_deg)
        params = replace(params, rom_lo=lo, rom_hi=hi)
    return params


def initial_state(config: Config, pose_deg: np.ndarray, n_still: int = 0,
                  model: ArmModel | None = None) -> tuple[np.ndarray, np.ndarray]:
    """x0 (n,) and P0 (n, n) at rest in ``pose_deg`` (J,) deg, the joint coordinates (the
    contract angles with the contract's axes; J = 6 with the carrying joint).

    With bias states the residual biases start at 0 (the calibration's estimate is already
    subtracted) with one sigma ``initial_bias_sd_deg_s``, or when that is 0 the calibration's
    own standard error: gyro noise sd / sqrt(n_still), at least 0.02 deg/s. model: the
    config's :class:`ArmModel` when the caller has one (else it is built here).
    """
    f = config.filter
    J = config.arm.n_joints
    angle_sd = [np.deg2rad(f.initial_angle_sd_deg)] * J
    if config.arm.carrying_joint:
        angle_sd[CARRYING_JOINT] = np.deg2rad(f.carrying_sd_deg)
    sd = angle_sd + [np.deg2rad(f.initial_rate_sd_deg_s)] * J \
        + [np.deg2rad(f.initial_accel_sd_deg_s2)] * J
    if f.gyro_bias_states:
        if f.initial_bias_sd_deg_s > 0:
            b = np.deg2rad(f.initial_bias_sd_deg_s)
        else:
            b = max(np.sqrt(f.gyro_noise_var / max(n_still, 1)), np.deg2rad(0.02))
        sd += [b] * 6
    if f.mounting_states:
        sd += [np.deg2rad(f.mounting_sd_deg)] * 6
    sd = np.asarray(sd)
    x0 = np.zeros(sd.size)
    x0[0:J] = np.deg2rad(pose_deg)
    P0 = np.diag(sd ** 2)
    # Heading (a rotation of the whole arm about the thorax vertical) is unobservable; the
    # thorax-relative heading is *defined* by the initial pose. Leaving it the same prior
    # variance as the tilts gives the filter a free direction in which it parks every
    # transient error for good (see PHYSICS-NOTES.md item 1), so its variance is set apart.
    n = heading_direction(config, x0[0:J], model)
    A = np.eye(J) - np.outer(n, n)
    P0[0:J, 0:J] = A @ P0[0:J, 0:J] @ A.T + np.deg2rad(HEADING_SD_DEG) ** 2 * np.outer(n, n)
    return x0, P0


HEADING_SD_DEG = 0.1  # one sigma of the initial heading (defined by the initial pose)


def heading_direction(config: Config, q: np.ndarray,
                      model: ArmModel | None = None) -> np.ndarray:
    """(J,) unit joint-space direction that turns the whole arm about the thorax vertical.

    Solves J_s dq_s = y_T for the three shoulder rates (J_s: shoulder joint axes in T at
    q (J,) rad); the elbow joints do not change. Near gimbal lock J_s is singular and a
    least-squares solution is used.
    """
    from .model import chain_poses

    k = (model if model is not None else ArmModel(config)).constants
    nj = k.joint_R.shape[0]
    Rj, rj, ej = np.empty((nj, 3, 3)), np.empty((nj, 3)), np.empty((nj, 3))
    chain_poses(np.ascontiguousarray(q, dtype=float), k.joint_R, k.joint_p, k.axis, Rj, rj, ej)
    J = ej[0:3].T  # columns: shoulder joint axes in T
    dq = np.linalg.lstsq(J, np.array([0.0, 1.0, 0.0]), rcond=1e-6)[0]
    n = np.r_[dq, np.zeros(nj - 3)]
    return n / np.linalg.norm(n)


def mag_scales(calibration: Calibration) -> np.ndarray:
    """(2,) the still-period field magnitude of the upper-arm and forearm sensors, file units
    (the calibration must hold both sensors' ``mag_mean``)."""
    return np.array([np.linalg.norm(calibration.sensor(name).mag_mean)
                     for name in ("upper_arm", "forearm")])


class FieldSurvey:
    """How much of a recording each arm magnetometer sees the still period's field.

    In a field that is the same everywhere the magnitude stays that of the still period
    however the arm moves, and so does the dip: the angle between the field and gravity,
    which a sensor at rest measures in its own frame whatever its orientation. In a lab
    near steel or electronics both change from place to place, and so, unseen, does the
    direction the magnetometer update would pull the heading towards; the samples that fail
    the norm test are then only the visible part of the disturbance (docs/real-data.md, "The
    magnetometers in the lab"). A field that turns without changing its magnitude shows in
    the dip alone. Fed block by block (:meth:`add`) in a pass before tracking.

    scale: (2,) still-period magnitudes (:func:`mag_scales`); tolerance: the norm test's
    fraction (``[filter] mag_norm_tolerance``); dip0_deg: (2,) the still period's dip of
    the upper-arm and forearm sensors, deg (NaN: no dip test for that sensor);
    acc_norm: (2,) m/s^2, the still period's |mean specific force|.
    """

    QS_GYRO = 0.3  # rad/s: a sample is quasi-static when |gyro| is below this ...
    QS_ACC = 0.3  # m/s^2: ... and | |acc| - still |acc| | below this (then acc ~ gravity)
    MIN_QS = 50  # quasi-static samples a sensor needs for its dip test
    BIN_DEG = 0.05  # histogram bin of the dip change (constant memory on long recordings)

    def __init__(self, scale: np.ndarray, tolerance: float,
                 dip0_deg: np.ndarray | None = None, acc_norm: np.ndarray | None = None):
        self.scale = np.asarray(scale, dtype=float)
        self.tolerance = float(tolerance)
        self.n = np.zeros(2, dtype=np.int64)  # finite readings per sensor
        self.n_off = np.zeros(2, dtype=np.int64)  # of which off the still magnitude
        self.dip0 = np.full(2, np.nan) if dip0_deg is None else np.asarray(dip0_deg, float)
        self.acc_norm = np.full(2, np.nan) if acc_norm is None else np.asarray(acc_norm, float)
        nb = int(round(360.0 / self.BIN_DEG))
        self._dip_hist = np.zeros((2, nb), dtype=np.int64)  # dip - dip0 over [-180, 180)

    def add(self, mag: np.ndarray | None, imu: np.ndarray | None = None) -> None:
        """mag: (n, 6) upper-arm then forearm magnetometer, file units (NaN = missing);
        imu: (n, 12) the same samples' gyro rad/s and acc m/s^2 (``Recording.imu_matrix``
        columns), for the dip test; None = the norm test only."""
        if mag is None:
            return
        for k in range(2):
            m = mag[:, 3 * k:3 * k + 3]
            m_norm = np.linalg.norm(m, axis=1)
            norm = m_norm / self.scale[k]
            ok = np.isfinite(norm)
            self.n[k] += int(ok.sum())
            self.n_off[k] += int((np.abs(norm[ok] - 1.0) > self.tolerance).sum())
            if imu is None or not np.isfinite(self.dip0[k]):
                continue
            gyro, acc = imu[:, 6 * k:6 * k + 3], imu[:, 6 * k + 3:6 * k + 6]
            a_norm = np.linalg.norm(acc, axis=1)
            with np.errstate(invalid="ignore"):
                qs = ok & (m_norm > 0) & (np.linalg.norm(gyro, axis=1) < self.QS_GYRO) \
                    & (np.abs(a_norm - self.acc_norm[k]) < self.QS_ACC)
            if not qs.any():
                continue
            cos = np.einsum("ij,ij->i", acc[qs], m[qs]) / (a_norm[qs] * m_norm[qs])
            change = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))) - self.dip0[k]
            b = np.floor((change + 180.0) / self.BIN_DEG).astype(np.int64)
            np.add.at(self._dip_hist[k], np.clip(b, 0, self._dip_hist.shape[1] - 1), 1)

    @property
    def fractions(self) -> np.ndarray:
        """(2,) fraction of each sensor's finite readings that fail the norm test."""
        return self.n_off / np.maximum(self.n, 1)

    @property
    def dip_change_deg(self) -> np.ndarray:
        """(2,) deg, each sensor's median dip over its quasi-static samples minus the still
        period's (to the bin, 0.05 deg); NaN where the test was not made (no reference, no
        IMU readings given, or fewer than MIN_QS quasi-static samples)."""
        out = np.full(2, np.nan)
        for k in range(2):
            h = self._dip_hist[k]
            total = int(h.sum())
            if total >= self.MIN_QS:
                i = int(np.searchsorted(np.cumsum(h), 0.5 * total))
                out[k] = -180.0 + (i + 0.5) * self.BIN_DEG
        return out

    def verdict(self, max_fraction: float, dip_tolerance_deg: float) -> str | None:
        """Why the field is not the same everywhere ("magnitude" or "dip"), or None."""
        if self.fractions.max() > max_fraction:
            return "magnitude"
        dip = np.abs(self.dip_change_deg)
        if dip_tolerance_deg > 0 and np.isfinite(dip).any() and np.nanmax(dip) > dip_tolerance_deg:
            return "dip"
        return None


def _still_dip_deg(cal: SensorCalibration) -> float:
    """deg, the angle between a sensor calibration's still-period field and specific force
    (NaN where it has no acc_mean, e.g. a calibration file from before it was stored)."""
    if cal.acc_mean is None or cal.mag_mean is None:
        return float("nan")
    a, m = np.asarray(cal.acc_mean, float), np.asarray(cal.mag_mean, float)
    c = float(a @ m / (np.linalg.norm(a) * np.linalg.norm(m)))
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def _new_survey(config: Config, calibration: Calibration) -> FieldSurvey | None:
    """An empty survey, or None where the magnetometers would not be used anyway (off,
    missing from the calibration, or ``[filter] mag_disturbed_max_fraction`` = 1)."""
    f = config.filter
    if not f.use_magnetometer or f.mag_disturbed_max_fraction >= 1.0 \
            or calibration.upper_arm.mag_mean is None or calibration.forearm.mag_mean is None:
        return None
    sensors = (calibration.upper_arm, calibration.forearm)
    return FieldSurvey(mag_scales(calibration), f.mag_norm_tolerance,
                       dip0_deg=np.array([_still_dip_deg(c) for c in sensors]),
                       acc_norm=np.array([c.acc_norm for c in sensors]))


def survey_field(config: Config, calibration: Calibration,
                 blocks: Iterable[np.ndarray | tuple[np.ndarray | None, np.ndarray] | None]
                 ) -> FieldSurvey | None:
    """Survey ``blocks`` (the whole recording in time order), or None where the
    magnetometers would not be used anyway (off, missing from the calibration, or
    ``[filter] mag_disturbed_max_fraction`` = 1: no check); the blocks are then not read.

    Each block is ``(mag, imu)``: (n, 6) magnetometers and (n, 12) ``imu_matrix`` rows of
    the same samples (norm and dip tests), or a bare (n, 6) ``mag`` (the norm test only).
    """
    survey = _new_survey(config, calibration)
    if survey is None:
        return None
    for b in blocks:
        if isinstance(b, tuple):
            survey.add(b[0], b[1])
        else:
            survey.add(b)
    return survey


def survey_recording(config: Config, calibration: Calibration, dt: float,
                     blocks: Iterable[tuple[np.ndarray | None, np.ndarray]]
                     ) -> tuple[FieldSurvey | None, AccelBias | None]:
    """One pass over ``blocks`` (the whole recording in time order) before tracking.

    dt: s, the sample period. Each block is ``(mag, imu)``: (n, 6) magnetometers (or None)
    and (n, 12) ``imu_matrix`` rows of the same samples. Returns the magnetometer survey
    (None as in :func:`survey_field`) and the accelerometer-bias sphere fit
    (:mod:`armtrack.accbias`; None where ``[calibration] accel_bias = "off"``, or where the
    calibration already holds biases, e.g. a sidecar's calibration given back to ``track
    --calibration``). The blocks are not read when neither is wanted.
    """
    survey = _new_survey(config, calibration)
    rests = None
    if config.calibration.accel_bias != "off" and calibration.upper_arm.acc_bias is None \
            and calibration.forearm.acc_bias is None:
        rests = RestCollector(dt, np.array([calibration.upper_arm.gyro_bias,
                                            calibration.forearm.gyro_bias]),
                              still_acc_sd(calibration))
    if survey is None and rests is None:
        return None, None
    for mag, imu in blocks:
        if survey is not None:
            survey.add(mag, imu)
        if rests is not None:
            rests.add(imu)
    return survey, None if rests is None else estimate_accel_bias(rests, calibration)


def with_accel_bias(calibration: Calibration, estimate: AccelBias | None) -> Calibration:
    """``calibration`` corrected by the sphere fit where it was applied (unchanged for
    None); see :func:`armtrack.accbias.corrected_calibration`."""
    return calibration if estimate is None else corrected_calibration(calibration, estimate)


def accel_bias_stats(config: Config, calibration: Calibration,
                     estimate: AccelBias | None) -> dict[str, Any]:
    """The sidecar's ``stats.accel_bias``: the mode, each sensor's fit (rests, bias and
    one-sigma m/s^2, whether applied and why not) and how far its mounting was turned
    (``calibration``: the corrected one)."""
    if estimate is None:
        given = (calibration.upper_arm.acc_bias is not None
                 or calibration.forearm.acc_bias is not None)
        return {"mode": config.calibration.accel_bias,
                "estimated": False,
                "why_not": ("the calibration holds biases already" if given
                            else "[calibration] accel_bias = \"off\"")}
    d: dict[str, Any] = {"mode": config.calibration.accel_bias, "estimated": True,
                         "applied": estimate.applied}
    d.update(estimate.as_dict())
    for name, tilt in zip(("upper_arm", "forearm"), tilt_change_deg(calibration, estimate),
                          strict=True):
        d[name]["mounting_turned_deg"] = round(float(tilt), 4)
    return d


class StreamingTracker:
    """The filter as a stream: feed IMU blocks in time order, get angles back.

    Memory does not grow with the recording: only the state (x, P) is carried from one
    block to the next, so tracking block by block gives exactly the whole-run result.

    config: nominal geometry (the calibration's refined mountings are applied here);
    calibration: biases and mountings; dt: s, sample period; initial_pose_deg: (5,) deg,
    contract order, read in the reported (anatomical) frames (default: the calibration's,
    the model's own); still_samples: how many first samples are known to be at
    rest (zero-rate pseudo-measurements; the recording's own still period), 0 = none;
    smooth: run a Rauch-Tung-Striebel smoother behind the filter. It works on fixed segments
    of SMOOTH_SEGMENT samples with SMOOTH_LAG samples of look-ahead, so memory stays bounded
    and :meth:`process` returns fewer rows than it was given (the rest come later, and from
    :meth:`flush` at the end). engine: "compiled" or "pinocchio" (see
    :func:`armtrack.ukf.run_filter`; the trunk sensor needs "compiled").
    field_survey: the magnetometer survey of the whole recording (:func:`survey_field`), or
    None (a live stream, which cannot look ahead: the magnetometers are used).
    """

    def __init__(self, config: Config, calibration: Calibration, dt: float, *,
                 initial_pose_deg: np.ndarray | None = None, still_samples: int = 0,
                 engine: str = "compiled", smooth: bool = False,
                 field_survey: FieldSurvey | None = None):
        ok = isinstance(dt, (int, float, np.integer, np.floating)) and not isinstance(dt, bool)
        if not ok or not np.isfinite(dt) or not 0.0 < float(dt) <= MAX_DT_S:
            raise UsageError(f"dt must be the sample period in seconds (0 < dt <= {MAX_DT_S:g}),"
                             f" got {dt!r}")
        self.calibration = calibration
        self.config = calibration.apply_to_config(config)
        self.model = ArmModel(self.config)
        self.dt = float(dt)
        self.params = filter_params(self.config, dt)
        pose = np.asarray(calibration.initial_pose_deg if initial_pose_deg is None
                          else initial_pose_deg, dtype=float)
        self.initial_pose_deg = pose
        self.contract_axes = self.config.arm.contract_axes
        # model -> anatomical frame rotations, None when the angles are the model's own
        self.anatomical = anatomical_of(self.config.arm)
        # the reference's forearm landmarks (None: the forearm is reported rigid with F)
        self.landmarks = (ElbowLandmarks.from_dict(calibration.elbow_landmarks["landmarks"])
                          if calibration.elbow_landmarks else None)
        if initial_pose_deg is not None:
            # a pose given for tracking is read in the reported (anatomical) frames; the
            # calibration's own pose is the model's
            pose = model_pose_deg(self.config.arm, pose)
            if self.landmarks is not None:
                pose = landmark_model_pose_deg(self.landmarks, pose, self.config.arm.side)
        q0 = joint_coordinates_for(self.model, np.deg2rad(pose))  # the filter's coordinates
        self.x, self.P = initial_state(self.config, np.rad2deg(q0), calibration.n_samples,
                                       self.model)
        self.bias = np.r_[calibration.upper_arm.gyro_bias, calibration.forearm.gyro_bias]
        ab = [calibration.upper_arm.acc_bias, calibration.forearm.acc_bias]
        self.acc_bias = (None if ab[0] is None and ab[1] is None else np.concatenate(
            [np.zeros(3) if b is None else np.asarray(b, float).reshape(3) for b in ab]))
        self.still_samples = int(still_samples)
        f = self.config.filter
        self.rest_window = max(2, int(round(f.rest_window_s / dt))) if f.rest_detection else 0
        self.history = np.full((max(self.rest_window - 1, 0), 12), np.nan)
        self.n_rest = 0
        # what the survey of the whole recording found (FieldSurvey; None: not surveyed), and
        # whether it ruled the magnetometers out (_mag_reference)
        self.field_survey = field_survey
        self.mag_field_inhomogeneous = False
        self.mag_field_verdict: str | None = None  # "magnitude" | "dip" | None (see _mag_reference)
        self.mag_ref = self._mag_reference()
        # the moving thorax (armtrack.trunk): built at the first block that brings trunk
        # readings, when the calibration has the trunk sensor (compiled engine only)
        self.trunk: TrunkMotion | None = None
        self.trunk_cal = (calibration.thorax if config.filter.trunk_sensor
                          and engine == "compiled" else None)
        self.engine = engine
        self.n_done = 0
        self.n_missing = [0, 0]  # each arm sensor's missing samples at the end of the last block
        self.n_restarts = 0  # filter restarts after a sensor's gap (_gap_restarts)
        self.last_used = 1
        self.n_gated = 0
        self.n_skipped = 0
        self.n_mag_rejected = 0
        self.nll = 0.0  # summed innovation negative log-likelihood (model fit)
        self.nis = 0.0  # summed normalised innovation squared (filter consistency)
        self.n_rows = 0  # measurement rows used
        self.smooth = bool(smooth)
        self._buf: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self._pending: tuple | None = None  # rows held back for the next block (process)

    def _mag_reference(self) -> np.ndarray | None:
        """(2, 3): each sensor's still-period field as a unit vector in T, or None.

        The field is measured in the calibration's still pose; its horizontal direction in
        T is *defined* by that pose, like the heading, and the magnetometers then hold the
        heading there. Readings are divided by the still-period magnitude, so the file's
        units (uT, Gauss, Xsens' normalised a.u.) do not matter. None as well where the
        survey of the recording (``field_survey``) found more than ``[filter]
        mag_disturbed_max_fraction`` of either sensor's readings off the still period's
        magnitude, or a dip changed by more than ``mag_dip_tolerance_deg``: an
        inhomogeneous field, left out of the whole recording.
        """
        cal = self.calibration
        if not self.config.filter.use_magnetometer or cal.upper_arm.mag_mean is None \
                or cal.forearm.mag_mean is None:
            return None
        s = self.field_survey
        f = self.config.filter
        self.mag_field_verdict = (None if s is None else
                                  s.verdict(f.mag_disturbed_max_fraction,
                                            f.mag_dip_tolerance_deg))
        if self.mag_field_verdict is not None:
            self.mag_field_inhomogeneous = True
            return None
        q0 = joint_coordinates_for(self.model,
                                   np.deg2rad(np.asarray(cal.initial_pose_deg, dtype=float)))
        ref = np.empty((2, 3))
        self.mag_scale = mag_scales(cal)
        for k, name in enumerate(("upper_arm", "forearm")):
            m = cal.sensor(name).mag_mean
            ref[k] = self.model.frame_pose(q0, name).rotation @ (m / self.mag_scale[k])
        return ref

    def _start_trunk(self, trunk_imu: np.ndarray) -> TrunkMotion:
        """The thorax tracker, started from this recording's first 0.5 s.

        ``[sensors.thorax] upright = "calibration"``: T is upright in the calibration's still
        period (where the arm sensors were calibrated too), so the thorax starts with the lean
        the sternum's first specific force shows against the calibrated R_T_sensor: gravity
        and the arm magnetometer references are written in that leaning T (heading kept).
        "recording": T at this recording's first sample is upright by definition, and the
        calibrated R_T_sensor is turned by the smallest rotation that makes it so.
        """
        from .calibration import rotation_between

        R = self.trunk_cal.mounting
        first = trunk_imu[: max(1, int(round(TRUNK_LEVEL_S / self.dt))), 3:6]
        first = first[np.isfinite(first).all(axis=1)]
        gravity, mag_ref = None, self.mag_ref
        if first.shape[0]:
            up = R @ first.mean(axis=0)  # world up in T at the start (at rest: f = -g)
            level = rotation_between(up, np.array([0.0, 1.0, 0.0]))  # T0 -> upright T
            if self.config.sensors.thorax.upright == "recording":
                R = level @ R
            else:
                gravity = -GRAVITY * up / np.linalg.norm(up)
                if mag_ref is not None:
                    mag_ref = mag_ref @ level  # rows: level^T m, the references in T0
        return TrunkMotion(R, self.trunk_cal.gyro_bias, self.dt, mag_ref=mag_ref,
                           gravity=gravity, gyro_noise_var=self.config.filter.gyro_noise_var)

    @property
    def uses_magnetometer(self) -> bool:
        """True when the magnetometer rows are filtered (a still-period reference exists)."""
        return self.mag_ref is not None

    def process(self, imu: np.ndarray, mag: np.ndarray | None = None,
                trunk_imu: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Filter the next block.

        imu: (n, 12) raw readings (model column order: gyro rad/s and acc m/s^2 of the upper
        arm, then of the forearm; NaN = missing); mag: (n, 6) upper-arm then forearm
        magnetometer (any unit), or None; trunk_imu: (n, 6) the trunk sensor's gyro rad/s and
        acc m/s^2 (its own frame), used when the calibration has the trunk sensor,
        ``[filter] trunk_sensor`` is on and the engine is compiled. Returns
        angles_deg (m, 5) and sd_deg (m, 5) of the next m samples: m = n without smoothing,
        except where a sensor comes back from a gap within GAP_GRAVITY_S of the block's end
        (the restart reads that long after the gap: those rows are held back for the next
        block, or :meth:`flush`); with it, whatever the smoother has finished.
        """
        imu, mag, trunk_imu = self._checked_block(imu, mag, trunk_imu)
        if imu.shape[0] == 0:  # nothing new (a live reader's empty read)
            return np.empty((0, 5)), np.empty((0, 5))
        if self._pending is not None:
            imu, mag, trunk_imu = _joined(self._pending, (imu, mag, trunk_imu))
            self._pending = None
        cut = self._lookahead_cut(imu, trunk_imu)
        if cut < imu.shape[0]:
            self._pending = tuple(None if v is None else v[cut:] for v in (imu, mag, trunk_imu))
            if cut == 0:
                return np.empty((0, 5)), np.empty((0, 5))
            imu, mag, trunk_imu = (None if v is None else v[:cut] for v in (imu, mag, trunk_imu))
        return self._process(imu, mag, trunk_imu)

    @staticmethod
    def _checked_block(imu, mag, trunk_imu) -> tuple[np.ndarray, np.ndarray | None,
                                                     np.ndarray | None]:
        """The block as float arrays of (n, 12), (n, 6) or None, (n, 6) or None; a
        :class:`UsageError` for anything else (a DataFrame's values are taken in column
        order: pass ``df.to_numpy()`` of the right columns)."""
        out = []
        for name, v, cols in (("imu", imu, 12), ("mag", mag, 6), ("trunk_imu", trunk_imu, 6)):
            if v is None and name != "imu":
                out.append(None)
                continue
            try:
                a = np.asarray(v, dtype=float)
            except (TypeError, ValueError):
                raise UsageError(f"{name} must be an (n, {cols}) array of numbers, got "
                                 f"{type(v).__name__}") from None
            if a.ndim != 2 or a.shape[1] != cols:
                raise UsageError(f"{name} must be (n, {cols}): one row per sample, time "
                                 f"first, got shape {a.shape}")
            out.append(a)
        n = out[0].shape[0]
        for name, a in (("mag", out[1]), ("trunk_imu", out[2])):
            if a is not None and a.shape[0] != n:
                raise UsageError(f"{name} has {a.shape[0]} rows, imu {n}: one row per sample")
        return out[0], out[1], out[2]

    def _process(self, imu: np.ndarray, mag: np.ndarray | None,
                 trunk_imu: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        res = self._forward(imu, mag, trunk_imu)
        if not self.smooth:
            return self._angles(res.x, res.sd)
        self._buf.append((res.x, res.P, res.hold))
        return self._drain(final=False)

    def _lookahead_cut(self, imu: np.ndarray, trunk_imu: np.ndarray | None) -> int:
        """The first row of ``imu`` (n, 12) (``trunk_imu``: (n, 6) or None, the same rows'
        trunk readings) where a sensor comes back from a gap long enough
        for a restart from gravity (GAP_GRAVITY_MIN_S) with fewer than GAP_GRAVITY_S of rows
        after it in the block, or n; 0 while the thorax tracker waits for the TRUNK_LEVEL_S
        of readings that level it (:meth:`_start_trunk`)."""
        n = imu.shape[0]
        m = max(1, int(round(GAP_GRAVITY_S / self.dt)))
        present = [np.isfinite(imu[:, 6 * j:6 * j + 6]).any(axis=1) for j in range(2)]
        restarts, _ = _restart_runs(present, self.n_missing, self._n_gap)
        late = [k for k, r in restarts.items()
                if k + m > n and r * self.dt >= GAP_GRAVITY_MIN_S]
        cut = min(late) if late else n
        if self.trunk_cal is not None and self.trunk is None and trunk_imu is not None \
                and cut < max(1, int(round(TRUNK_LEVEL_S / self.dt))):
            return 0
        return cut

    def flush(self) -> tuple[np.ndarray, np.ndarray]:
        """angles_deg (m, 5), sd_deg (m, 5) of the samples still held back (rows after a
        gap's end, see :meth:`process`) or by the smoother."""
        a, s = np.empty((0, 5)), np.empty((0, 5))
        if self._pending is not None:
            pending, self._pending = self._pending, None
            a, s = self._process(*pending)
        if not self.smooth:
            return a, s
        a2, s2 = self._drain(final=True)
        return np.concatenate([a, a2]), np.concatenate([s, s2])

    def _angles(self, x: np.ndarray, sd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Contract angles (deg) of filter states x (m, n); one-sigma from sd (m, n).

        With oblique joint axes, or with the calibration's forearm landmarks (the forearm
        frame then rebuilt as the reference builds it, :func:`landmark_forearm`), the
        segment orientations are decomposed as the contract
        defines the angles (see :mod:`armtrack.angles`), after turning them into the
        anatomical frames where ``[arm] anatomical_*`` (or the calibration) give them; the
        one-sigma columns are then those of the joint coordinates (the map is close to the
        identity).
        """
        if (self.contract_axes and self.anatomical is None and self.landmarks is None) \
                or x.shape[0] == 0:
            return np.rad2deg(x[:, 0:5]), np.rad2deg(sd[:, 0:5])
        R_TH, R_HF = self.model.segment_rotations_batch(x[:, 0:self.model.n_joints])
        if self.landmarks is not None:
            R_HF = landmark_forearm(R_HF, self.landmarks, self.model.side)
        if self.anatomical is not None:
            R_TH, R_HF = to_anatomical(R_TH, R_HF, *self.anatomical)
        # the shoulder joints are the contract's axes: the model's own shoulder coordinates
        # choose the Z-X-Y solution (abduction beyond 90 deg stays so)
        ang, _ = contract_angles(R_TH, R_HF, self.model.side, near=x[:, 0:3])
        return np.rad2deg(ang), np.rad2deg(sd[:, list(self.config.arm.angle_joints)])

    def _drain(self, final: bool) -> tuple[np.ndarray, np.ndarray]:
        if not self._buf:
            return np.empty((0, 5)), np.empty((0, 5))
        X = np.concatenate([b[0] for b in self._buf])
        P = np.concatenate([b[1] for b in self._buf])
        H = np.concatenate([b[2] for b in self._buf])
        p = self.params
        out_a, out_s = [], []
        while X.shape[0]:
            if X.shape[0] >= SMOOTH_SEGMENT + SMOOTH_LAG:
                horizon, emit = SMOOTH_SEGMENT + SMOOTH_LAG, SMOOTH_SEGMENT
            elif final:
                horizon = emit = X.shape[0]
            else:
                break
            xs, sds = rts_backward(X[:horizon], P[:horizon], H[:horizon], p.F, p.F_hold, p.Q,
                                   X[horizon - 1], P[horizon - 1], self.model.n_joints,
                                   p.Qh)
            a, s = self._angles(xs[:emit], sds[:emit])
            out_a.append(a)
            out_s.append(s)
            X, P, H = X[emit:], P[emit:], H[emit:]
        self._buf = [(X, P, H)] if X.shape[0] else []
        if not out_a:
            return np.empty((0, 5)), np.empty((0, 5))
        return np.concatenate(out_a), np.concatenate(out_s)

    def _forward(self, imu: np.ndarray, mag: np.ndarray | None,
                 trunk_imu: np.ndarray | None = None) -> FilterResult:
        Z = np.array(imu, dtype=float, copy=True)
        Z[:, 0:3] -= self.bias[0:3]
        Z[:, 6:9] -= self.bias[3:6]
        if self.acc_bias is not None:  # the sphere fit's (armtrack.accbias), sensor frames
            Z[:, 3:6] -= self.acc_bias[0:3]
            Z[:, 9:12] -= self.acc_bias[3:6]
        if self.mag_ref is not None and mag is not None:
            M = np.array(mag, dtype=float, copy=True)
            tol = self.config.filter.mag_norm_tolerance
            for k in range(2):
                M[:, 3 * k:3 * k + 3] /= self.mag_scale[k]  # in units of the still field
                norm = np.linalg.norm(M[:, 3 * k:3 * k + 3], axis=1)
                disturbed = ~(np.abs(norm - 1.0) <= tol)  # NaN counts as disturbed
                M[disturbed, 3 * k:3 * k + 3] = np.nan
                self.n_mag_rejected += int(disturbed.sum())
            Z = np.hstack([Z, M])
        n = Z.shape[0]
        idx = np.arange(self.n_done, self.n_done + n)
        still = idx < self.still_samples
        if self.rest_window:
            f = self.config.filter
            buf = np.vstack([self.history, Z[:, 0:12]])
            rest = detect_rest(buf, self.rest_window, f.gyro_noise_var, f.accel_noise_var)
            self.n_rest += int((rest & ~still).sum())
            still = still | rest
            self.history = buf[buf.shape[0] - (self.rest_window - 1):]
        base = None
        if self.trunk_cal is not None and trunk_imu is not None and n:
            if self.trunk is None:
                self.trunk = self._start_trunk(trunk_imu)
            base = self.trunk.process(trunk_imu[:, 0:3], trunk_imu[:, 3:6])
        # a sensor back after a gap of GAP_RESET_S or more: the filter is restarted there
        # (the angles from gravity, the covariance widened: _restart), and the smoother
        # does not carry information back across it
        present = [np.isfinite(Z[:, 6 * j:6 * j + 6]).any(axis=1) for j in range(2)]
        restarts = self._gap_restarts(present)
        # while either arm sensor is missing (no reading at all) the other's rows are left
        # out as well: one sensor cannot hold the five angles, and its updates alone drove
        # them tens of degrees off within 2 s on a real trial; the filter comes to rest
        Z[~(present[0] & present[1])] = np.nan
        edges = sorted({0, *restarts.keys(), n})  # a restart at 0 starts the first part
        parts: list[FilterResult] = []
        for a, b in zip(edges[:-1], edges[1:], strict=True):
            if a in restarts:
                after = Z[a:min(b, a + max(1, int(round(GAP_GRAVITY_S / self.dt))))]
                self._restart(after if restarts[a] * self.dt >= GAP_GRAVITY_MIN_S else None)
            res = run_filter(Z[a:b], self.x, self.P, self.params, self.model,
                             engine=self.engine, still=still[a:b],
                             still_var=STILL_RATE_SD ** 2,
                             first_is_prior=self.n_done + a == 0,
                             last_used=self.last_used, mag_ref=self.mag_ref,
                             store_covariance=self.smooth,
                             base=None if base is None else base[a:b])
            if b > a:
                self.x, self.P, self.last_used = res.x_end, res.P_end, res.last_used
            self.n_gated += res.n_gated
            self.n_skipped += res.n_skipped
            self.nll += res.nll
            self.nis += res.nis
            self.n_rows += res.n_rows
            parts.append(res)
        self.n_done += n
        if len(parts) == 1 and not (self.smooth and restarts):  # (a restart at 0: one part)
            return parts[0]
        hold = None
        if self.smooth:  # int codes for rts_backward: 2 = a cut at the restart
            hold = np.concatenate([r.hold for r in parts]).astype(np.int8)
            hold[list(restarts)] = 2
        last = parts[-1]
        return FilterResult(np.concatenate([r.x for r in parts]),
                            np.concatenate([r.sd for r in parts]), last.x_end, last.P_end,
                            sum(r.n_gated for r in parts), sum(r.n_skipped for r in parts),
                            last.last_used,
                            np.concatenate([r.P for r in parts]) if self.smooth else None,
                            hold, sum(r.nll for r in parts), sum(r.nis for r in parts),
                            sum(r.n_rows for r in parts))

    def _gap_restarts(self, present: list[np.ndarray]) -> dict[int, int]:
        """{index in this block: gap length in samples} where an arm sensor's readings come
        back after at least GAP_RESET_S without any. present: (2,) of (n,) bool, whether
        the upper-arm / forearm sensor has any reading at each sample of the block; the
        count of missing samples runs across blocks."""
        out, self.n_missing = _restart_runs(present, self.n_missing, self._n_gap)
        self.n_restarts += len(out)
        return out

    @property
    def _n_gap(self) -> int:
        return max(1, int(round(GAP_RESET_S / self.dt)))

    def _restart(self, Z: np.ndarray | None) -> None:
        """Restart the filter after a gap, from the samples that follow it (Z: (m, 12+)
        bias-corrected rows, m >= 1), or None after a short gap (the state held through it
        is still near the pose).

        The angles are set to the pose that gravity shows in those samples' mean specific
        force (:func:`armtrack.calibration.gravity_pose`), nearest the state's own heading,
        which gravity cannot see; their covariance is widened by GAP_ANGLE_SD_DEG in every
        direction but the heading (unobservable without magnetometers: widened, it would
        wander for good, see initial_state); the rates and accelerations start from zero
        with their initial one-sigma. Where Z is None or holds no finite specific force of
        both sensors the angles are kept (only widened). A carrying joint ([arm]
        carrying_joint) keeps its estimate; the five angles' joints are reset.
        """
        from .calibration import gravity_pose

        f = self.config.filter
        J = self.model.n_joints
        acc = None
        if Z is not None and np.isfinite(Z[:, 3:6]).any() and np.isfinite(Z[:, 9:12]).any():
            acc = np.array([np.nanmean(Z[:, 3:6], axis=0), np.nanmean(Z[:, 9:12], axis=0)])
        if acc is not None and np.isfinite(acc).all():
            here = self._angles(self.x[None], np.zeros((1, self.x.size)))[0][0]
            pose, _ = gravity_pose(self.config, acc, here)
            q = joint_coordinates_for(self.model, np.deg2rad(pose))  # (J,)
            # the five angles' joints; a carrying joint keeps its own estimate
            idx = list(self.config.arm.angle_joints)
            self.x[idx] = q[idx]
        nvec = heading_direction(self.config, self.x[0:J], self.model)
        A = np.eye(J) - np.outer(nvec, nvec)
        P = self.P.copy()
        P[0:J, 0:J] += np.deg2rad(GAP_ANGLE_SD_DEG) ** 2 * A
        for blk, sd in ((1, f.initial_rate_sd_deg_s), (2, f.initial_accel_sd_deg_s2)):
            sl = slice(blk * J, (blk + 1) * J)
            P[sl, :] = 0.0
            P[:, sl] = 0.0
            P[sl, sl] = np.eye(J) * np.deg2rad(sd) ** 2
            self.x[sl] = 0.0
        self.P = 0.5 * (P + P.T)

    @property
    def nis_per_row(self) -> float:
        """Mean normalised innovation squared per measurement row: about 1 when the model
        and the noise variances fit the readings, far above when they do not (too fast a
        movement for the constant-acceleration model, wrong geometry)."""
        return self.nis / self.n_rows if self.n_rows else float("nan")

    def stats(self) -> dict[str, Any]:
        """Counts of the run so far (samples, gated, rest, restarts, magnetometer, trunk)."""
        return {"n_samples": self.n_done, "n_gated_measurements": self.n_gated,
                "n_predict_only_samples": self.n_skipped, "engine": self.engine,
                "smoothed": self.smooth,
                "gyro_bias_states": self.config.filter.gyro_bias_states,
                "rest_samples": self.n_rest,
                "gap_restarts": self.n_restarts,
                # model fit: summed innovation negative log-likelihood (lower = the model
                # explains the readings better; compare configurations on one recording)
                "innovation_nll": self.nll, "innovation_nis_per_row": self.nis_per_row,
                "magnetometer_used": self.uses_magnetometer,
                "magnetometer_samples_rejected": self.n_mag_rejected,
                "magnetometer_disturbed_fraction": (
                    None if self.field_survey is None else self.field_survey.fractions.tolist()),
                "magnetometer_field_inhomogeneous": self.mag_field_inhomogeneous,
                "magnetometer_dip_change_deg": (
                    None if self.field_survey is None
                    else [None if not np.isfinite(v) else round(float(v), 3)
                          for v in self.field_survey.dip_change_deg]),
                "magnetometer_field_verdict": self.mag_field_verdict,
                "trunk_sensor_used": self.trunk is not None,
                "trunk_max_tilt_deg": (self.trunk.max_tilt_deg if self.trunk is not None
                                       else None),
                "residual_gyro_bias_deg_s": (
                    np.rad2deg(self.x[self.params.bias_off:self.params.bias_off + 6]).tolist()
                    if self.params.bias_off >= 0 else None)}


def _restart_runs(present: list[np.ndarray], n_missing: list[int], n_gap: int
                  ) -> tuple[dict[int, int], list[int]]:
    """({index in the block: gap length in samples} where an arm sensor's readings come
    back after at least n_gap samples without any, each sensor's missing samples at the
    block's end). present: (2,) of (n,) bool per sample; n_missing: (2,) the missing
    samples before the block (the run continues across blocks)."""
    out: dict[int, int] = {}
    n_end = list(n_missing)
    for j in range(2):
        n = present[j].shape[0]
        valid = np.flatnonzero(present[j])
        if valid.size == 0:
            n_end[j] += n
            continue
        # the run of missing samples before each valid one (the first continues the
        # previous block's run)
        runs = np.diff(np.r_[-1 - n_missing[j], valid]) - 1
        for k, r in zip(valid[runs >= n_gap], runs[runs >= n_gap], strict=True):
            out[int(k)] = max(out.get(int(k), 0), int(r))
        n_end[j] = n - 1 - int(valid[-1])
    return dict(sorted(out.items())), n_end


def _joined(first: tuple, second: tuple) -> tuple:
    """Rows of ``first`` then ``second``, each (imu, mag or None, trunk or None); a part
    one of them lacks is NaN there (None when both lack it)."""
    out = []
    for a, b, width in zip(first, second, (12, 6, 6), strict=True):
        if a is None and b is None:
            out.append(None)
            continue
        na, nb = first[0].shape[0], second[0].shape[0]
        a = np.full((na, width), np.nan) if a is None else np.asarray(a, float)
        b = np.full((nb, width), np.nan) if b is None else np.asarray(b, float)
        out.append(np.vstack([a, b]))
    return tuple(out)


def detect_rest(imu: np.ndarray, window: int, gyro_var: float, acc_var: float) -> np.ndarray:
    """(n,) bool: samples at which both sensors have been at rest for ``window`` samples.

    imu: (n + window - 1, 12) bias-corrected readings (model column order: rad/s, m/s^2), the
    first window - 1 rows being the history before the block (NaN rows count as not at
    rest); gyro_var: (rad/s)^2, acc_var: (m/s^2)^2, the noise variances (sd_noise below).
    A sample is at rest when, over the trailing window, every gyro axis has
    |mean| < 4 sd_noise / sqrt(window) + 0.005 rad/s (about 1 deg/s at 128 Hz and 0.4 s) and
    sd < 1.5 sd_noise, and every accelerometer axis has sd < 2 sd_noise (+0.02 m/s^2): slow
    motion of a few deg/s is not taken for rest.
    """
    mean, sd, complete = trailing_window_stats(imu, window)
    g_sd, a_sd = np.sqrt(gyro_var), np.sqrt(acc_var)
    gyro = np.r_[0:3, 6:9]
    acc = np.r_[3:6, 9:12]
    ok = (np.abs(mean[:, gyro]) < 4.0 * g_sd / np.sqrt(window) + 0.005).all(axis=1)
    ok &= (sd[:, gyro] < 1.5 * g_sd).all(axis=1)
    ok &= (sd[:, acc] < 2.0 * a_sd + 0.02).all(axis=1)
    ok &= complete  # a window that holds a gap is never rest
    return ok


REALIGN_S = 0.25  # s: the window the re-alignment reads
REALIGN_SEARCH_S = 5.0  # s: how far into the recording it looks for a window at rest
REALIGN_HEAD_S = REALIGN_SEARCH_S + 1.0  # s: what the callers read for it
REALIGN_GYRO = 0.2  # rad/s: largest mean |gyro| in the window for a sensor to count as still
REALIGN_ACC_SD = 0.25  # m/s^2: largest accelerometer sd per axis there


def _realign_window(calibration: Calibration, head: Recording, n: int,
                    search: int) -> tuple[int | None, str]:
    """The first sample of the first window of n samples, starting within the first
    ``search``, in which both arm sensors are still (REALIGN_GYRO, REALIGN_ACC_SD, no missing
    reading), or None and why not."""
    from .windows import trailing_window_stats

    m = min(len(head), search + n - 1)
    if m < n:
        return None, f"the recording is shorter than the {n * head.dt:.2f} s window"
    ok = np.ones(m - n + 1, dtype=bool)
    worst = np.zeros(m - n + 1)
    for name in ("upper_arm", "forearm"):
        sc = calibration.sensor(name)
        s = getattr(head, name)
        acc = s.acc[:m] - (0.0 if sc.acc_bias is None else np.asarray(sc.acc_bias, float))
        rate = np.linalg.norm(s.gyro[:m] - sc.gyro_bias, axis=1, keepdims=True)
        mean, _, complete = trailing_window_stats(rate, n)
        _, sd, complete_a = trailing_window_stats(acc, n)
        ok &= complete & complete_a & (mean[:, 0] <= REALIGN_GYRO) \
            & (sd.max(axis=1) <= REALIGN_ACC_SD)
        worst = np.maximum(worst, np.where(complete, mean[:, 0], np.inf))
    hit = np.flatnonzero(ok)
    if hit.size:
        return int(hit[0]), ""
    best = float(np.min(worst))
    return None, (f"the arm does not rest for {n * head.dt:.2f} s in the first "
                  f"{m * head.dt:.1f} s (slowest: mean |gyro| {np.rad2deg(best):.1f} deg/s; "
                  f"still: under {np.rad2deg(REALIGN_GYRO):.1f} deg/s and accelerometer sd "
                  f"under {REALIGN_ACC_SD:g} m/s^2)")


def realign_at_start(config: Config, calibration: Calibration, head: Recording,
                     initial_pose_deg: np.ndarray | None = None,
                     pose_at: Callable[[float], np.ndarray] | None = None
                     ) -> tuple[Calibration, dict[str, Any]]:
    """Each arm sensor's mounting tilt re-aligned on the first REALIGN_S s at rest.

    For a recording tracked with another recording's calibration (a session's N-pose) from
    a measured start pose: in the first window of REALIGN_S s in which both arm sensors are
    still (mean |gyro| at most REALIGN_GYRO, each accelerometer axis' sd at most
    REALIGN_ACC_SD), each sensor's mean accelerometer reading (bias-corrected where the
    calibration holds a bias) is taken for gravity, and its mounting is turned by the
    smallest rotation that makes the model at the pose there predict it (as
    :func:`armtrack.calibration.calibrate` does on a still period; with a trunk sensor the
    thorax's lean there, from the sternum's readings in the same window, is taken into
    account). What a still pose cannot tell (the rotation about the vertical) stays as
    calibrated, and so does the magnetic field's direction in the thorax frame (the still
    period's readings are turned with the sensor frame).

    head: the recording's first samples (REALIGN_SEARCH_S + REALIGN_S are read); the pose:
    pose_at(t) gives it, (5,) deg in the reported frames, for the window starting at t s on
    the file's clock (an optical reference's mean over [t, t + 0.25 s)), and the window may
    start anywhere in the first REALIGN_SEARCH_S; without pose_at, ``initial_pose_deg`` (or
    the calibration's pose) is the pose at the first sample, and only a window there is
    used. Returns the calibration (unchanged where no window is at rest) and a report
    {"window_s", "start_s" (None: none found), "why_not", sensor: {"applied", "turn_deg"}}.
    """
    from .calibration import rotation_between

    n = max(2, int(round(REALIGN_S / head.dt)))
    search = max(1, int(round(REALIGN_SEARCH_S / head.dt))) if pose_at is not None else 1
    k, why = _realign_window(calibration, head, n, search)
    report: dict[str, Any] = {"window_s": n * head.dt, "start_s": None, "why_not": why}
    if k is None:
        for name in ("upper_arm", "forearm"):
            report[name] = {"applied": False, "turn_deg": 0.0}
        return calibration, report
    t = float(head.time_s[k])
    report["start_s"] = t
    pose = pose_at(t) if pose_at is not None else initial_pose_deg
    tracker = StreamingTracker(config, calibration, head.dt, initial_pose_deg=pose)
    q = tracker.x[:tracker.config.arm.n_joints]  # the pose there, the filter's coordinates
    window = slice(k, k + n)
    up = np.array([0.0, 1.0, 0.0])  # world up in T
    if tracker.trunk_cal is not None and head.thorax is not None:
        a = head.thorax.acc[window]
        a = a[np.isfinite(a).all(axis=1)]
        if a.shape[0]:
            up = tracker.trunk_cal.mounting @ a.mean(axis=0)  # in T, at rest f = -g
            up = up / np.linalg.norm(up)
    new = {}
    for name in ("upper_arm", "forearm"):
        sc = calibration.sensor(name)
        acc = getattr(head, name).acc[window]
        if sc.acc_bias is not None:
            acc = acc - np.asarray(sc.acc_bias, float)
        R_TS = tracker.model.frame_pose(q, name).rotation  # sensor frame -> T
        predicted = R_TS.T @ (GRAVITY * up)  # specific force at rest, sensor frame
        measured = acc.mean(axis=0)
        if not (np.isfinite(predicted).all() and np.isfinite(measured).all()):
            report[name] = {"applied": False, "turn_deg": 0.0}  # no pose or no reading
            report["why_not"] = f"no pose or no {name} reading at {t:.2f} s"
            continue
        R_corr = rotation_between(measured, predicted)

        # the still period's field and gravity readings turn with the sensor frame, so that
        # the field's direction in T (StreamingTracker._mag_reference) and the dip stay
        def turn(v, R=R_corr):
            return None if v is None else R.T @ np.asarray(v, float)

        new[name] = replace(sc, mounting=sc.mounting @ R_corr, mag_mean=turn(sc.mag_mean),
                            acc_mean=turn(sc.acc_mean))
        report[name] = {"applied": True, "turn_deg": rotation_angle_deg(R_corr)}
    return replace(calibration, **new), report


def reversed_calibration(calibration: Calibration) -> Calibration:
    """The calibration of the time-reversed recording (:func:`reversed_readings`): every
    gyro bias negated, the rest as it is."""
    def neg(s: SensorCalibration | None) -> SensorCalibration | None:
        return None if s is None else replace(s, gyro_bias=-np.asarray(s.gyro_bias, float))

    return replace(calibration, upper_arm=neg(calibration.upper_arm),
                   forearm=neg(calibration.forearm), thorax=neg(calibration.thorax))


def reversed_readings(imu: np.ndarray, mag: np.ndarray | None, trunk: np.ndarray | None
                      ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """The same samples backwards in time: rows reversed, gyroscopes negated.

    imu: (n, 12) arm readings, mag: (n, 6) or None, trunk: (n, 6) or None (columns as
    :meth:`StreamingTracker.process` takes them). Played backwards, a segment turns the
    other way (omega -> -omega) while its angular acceleration and every specific force stay
    as they are (the centripetal term is even in omega, d(-omega)/d(-t) = d omega/dt), so
    the filter's model fits the reversed readings exactly as it fits the forward ones.
    """
    imu = np.array(imu[::-1], dtype=float)
    imu[:, 0:3] *= -1.0
    imu[:, 6:9] *= -1.0
    if trunk is not None:
        trunk = np.array(trunk[::-1], dtype=float)
        trunk[:, 0:3] *= -1.0
    return imu, None if mag is None else np.array(mag[::-1], dtype=float), trunk


def track_before_still(config: Config, calibration: Calibration, dt: float,
                       read: Callable[[int, int], tuple[np.ndarray, np.ndarray | None,
                                                        np.ndarray | None]],
                       start: int, n_still: int, *, initial_pose_deg: np.ndarray | None = None,
                       engine: str = "compiled", smooth: bool = False,
                       field_survey: FieldSurvey | None = None, block_size: int = 16384,
                       progress: Callable[[int], None] | None = None
                       ) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """The samples before a still period that does not open the recording, tracked
    backwards in time from it.

    The filter starts in the still pose at the period's last sample and runs over the
    reversed readings (:func:`reversed_readings`, :func:`reversed_calibration`) down to
    the recording's first sample; the still period itself is fed first, as forward
    tracking feeds it. read(a, b): the readings of samples a..b-1 in time order, as
    (imu (b-a, 12), mag (b-a, 6) or None, trunk (b-a, 6) or None); start: index of the still
    period's first sample (> 0); n_still: its length in samples (0 with a calibration from
    another recording: the run then starts at sample ``start``); progress(samples) after
    each block, the samples of the run done so far. Returns angles_deg
    (start, 5), sd_deg (start, 5) of samples 0..start-1 in time order, and the run's stats.
    Memory holds those rows (the backward run cannot write the file in its order).
    """
    end = start + max(n_still, 1)
    tracker = StreamingTracker(config, reversed_calibration(calibration), dt,
                               initial_pose_deg=initial_pose_deg, still_samples=n_still,
                               engine=engine, smooth=smooth, field_survey=field_survey)
    angles, sds = [], []
    for b in range(end, 0, -block_size):
        a = max(0, b - block_size)
        imu, mag, trunk = reversed_readings(*read(a, b))
        out = tracker.process(imu, mag, trunk)
        angles.append(out[0])
        sds.append(out[1])
        if progress is not None:
            progress(min(start, end - a))
    out = tracker.flush()
    angles.append(out[0])
    sds.append(out[1])
    ang = np.concatenate(angles)[::-1]  # row k: sample k, for k < end
    sd = np.concatenate(sds)[::-1]
    if ang.shape[0] != end:
        raise RuntimeError(f"the backward run returned {ang.shape[0]} rows for {end} samples")
    st = tracker.stats()
    stats = {"samples": int(start), "rest_samples": st.get("rest_samples"),
             "gap_restarts": st.get("gap_restarts")}
    return ang[:start].copy(), sd[:start].copy(), stats


def still_start_index(spec: float | str | None, t0: float, n: int, dt: float,
                      config: Config, blocks=None, source: str = "") -> int:
    """The sample where the still period starts: ``spec`` None or 0 = the first sample;
    seconds on the file's clock (the first sample at or after it; t0: s, the first sample's
    time, dt: s, the sample period, n: samples); or "auto": the first window of
    ``[calibration] duration_s`` in which the sensors are still
    (:class:`armtrack.calibration.StillFinder` over ``blocks``, an iterable of (m, 6 k)
    readings in time order), begun STILL_GUARD_S after the movement before it. Raises
    :class:`CalibrationError` where there is no such period (source: the file, for the
    message)."""
    from .calibration import find_still_start

    if spec is None or (not isinstance(spec, str) and float(spec) == 0.0):
        return 0
    n_need = int(round(config.calibration.duration_s / dt))
    if isinstance(spec, str):
        if spec != "auto":
            raise ValueError(f"still start must be seconds or 'auto', got {spec!r}")
        i0 = find_still_start(blocks, n_need, config, int(round(STILL_GUARD_S / dt)))
        if i0 is None:
            raise CalibrationError(
                f"no still period of {config.calibration.duration_s:g} s anywhere in the "
                "recording (every window moves beyond [calibration] gyro_still_std / "
                "accel_still_std, or |acc| is off gravity by more than gravity_tolerance); "
                "record one, or calibrate on another recording (--calibration)", source)
        return i0
    t = float(spec)
    i0 = int(np.ceil((t - t0) / dt - 1e-6)) if np.isfinite(t) else -1
    if not 0 <= i0 < n - 1:
        raise CalibrationError(
            f"the still period cannot start at {t:g} s: the recording's samples run from "
            f"{t0:.2f} to {t0 + (n - 1) * dt:.2f} s; give a time inside them, or 'auto'",
            source)
    return i0


def still_blocks(recordings) -> Any:
    """(m, 12) or (m, 18) readings of each block for :class:`StillFinder`: the arm sensors',
    with the trunk sensor's appended when the recording has one."""
    for r in recordings:
        z = r.imu_matrix()
        t = r.trunk_matrix()
        yield z if t is None else np.hstack([z, t])


def track_recording(recording: Recording, config: Config,
                    calibration: Calibration | None = None, *,
                    initial_pose_deg: np.ndarray | None = None, engine: str = "compiled",
                    chunk_size: int = 16384, smooth: bool = False,
                    progress: Callable[[int, int], None] | None = None,
                    still_start: int = 0, realign: bool = False,
                    realign_pose_at: Callable[[float], np.ndarray] | None = None
                    ) -> TrackResult:
    """Track the joint angles of ``recording``.

    calibration: from :func:`armtrack.calibration.calibrate` (on another recording, e.g. a
    static trial); None calibrates on this recording's own still period.
    initial_pose_deg: (5,) deg, contract order, read in the reported (anatomical) frames: the
    pose in the still period, at the first sample, or at ``still_start`` (default: the
    calibration's).
    engine: "compiled" or "pinocchio" (see :func:`armtrack.ukf.run_filter`).
    smooth: Rauch-Tung-Striebel smoothing after the filter (offline, more accurate).
    chunk_size: samples per filter block (the result does not depend on it).
    progress: called as progress(samples_done, samples_total) after each chunk.
    still_start: index of the sample where the still period starts (where tracking starts,
    in the pose ``initial_pose_deg``); the samples before it are tracked backwards in time
    from there (:func:`track_before_still`). See :func:`still_start_index`.
    realign: with a ``calibration`` from another recording, re-align the mounting tilts on
    the first samples at rest (:func:`realign_at_start`, which takes ``realign_pose_at``;
    stats ``realign``).
    """
    if not isinstance(recording, Recording):
        raise UsageError(f"recording must be an armtrack Recording (armtrack.io.opal."
                         f"read_recording reads a file; armtrack.track takes a path), got "
                         f"{type(recording).__name__}")
    if len(recording) < 2:
        raise CalibrationError("the recording has fewer than 2 samples on the common time base",
                               recording.source)
    i0 = int(still_start)
    if i0:
        before = recording
        recording = recording.slice(i0, len(recording))
    own_calibration = calibration is None
    still_warning = None
    if own_calibration:
        calibration = calibrate(recording, config, initial_pose_deg)
        still_warning = large_tilt_note(calibration)  # the arm far from the assumed pose?
    else:  # no still period of its own checks |acc|: at least the units
        check_units(recording)
        calibration.check_fits(config, {n: getattr(recording, n).sensor_id
                                        for n in ("upper_arm", "forearm")}, recording.source)
        still_warning = large_tilt_note(calibration, "given")  # calibrate's, repeated
    M = recording.mag_matrix()
    # the survey reads only the still-period field magnitudes, which the long-axis
    # self-calibration does not change: it is taken first so that the scan uses the
    # magnetometers exactly where tracking does
    Z = recording.imu_matrix()
    survey, acc_bias = survey_recording(config, calibration, recording.dt, [(M, Z)])
    if survey is not None and i0:  # the backward run uses the magnetometers there too
        head = before.slice(0, i0)
        survey.add(head.mag_matrix(), head.imu_matrix())
    calibration = with_accel_bias(calibration, acc_bias)
    realigned = None
    if realign:
        if own_calibration:
            raise UsageError("re-aligning at the start needs a calibration from another "
                             "recording: the recording's own still period aligns the tilts")
        head = recording.slice(0, min(len(recording), int(REALIGN_HEAD_S / recording.dt)))
        calibration, realigned = realign_at_start(config, calibration, head, initial_pose_deg,
                                                  realign_pose_at)
    calibration, self_cal = calibration_for_tracking(
        config, calibration, own_calibration, len(recording), recording.dt,
        lambda n: recording.slice(0, n), initial_pose_deg, field_survey=survey)
    tracker = StreamingTracker(config, calibration, recording.dt,
                               initial_pose_deg=initial_pose_deg,
                               still_samples=calibration.n_samples if own_calibration else 0,
                               engine=engine, smooth=smooth, field_survey=survey)
    T = recording.trunk_matrix()
    N = len(recording)
    angles = np.empty((N, 5))
    sd = np.empty((N, 5))
    done = 0
    for start in range(0, N, chunk_size):
        stop = min(N, start + chunk_size)
        a, s = tracker.process(Z[start:stop], None if M is None else M[start:stop],
                               None if T is None else T[start:stop])
        angles[done:done + len(a)], sd[done:done + len(a)] = a, s
        done += len(a)
        if progress is not None:
            progress(stop, N)
    a, s = tracker.flush()
    angles[done:done + len(a)], sd[done:done + len(a)] = a, s
    assert done + len(a) == N  # every sample comes out exactly once
    stats = tracker.stats()
    stats["sample_period_s"] = recording.dt
    stats["self_calibration"] = self_cal
    stats["accel_bias"] = accel_bias_stats(config, calibration, acc_bias)
    # a re-alignment at the start replaced a given calibration's tilts: no warning about them
    stats["still_period_warning"] = (still_warning if own_calibration
                                     else realigned_away(still_warning, realigned))
    if realigned is not None:
        stats["realign"] = realigned
    if i0:
        Zb, Mb, Tb = before.imu_matrix(), before.mag_matrix(), before.trunk_matrix()
        a, s, back = track_before_still(
            config, calibration, recording.dt,
            lambda a, b: (Zb[a:b], None if Mb is None else Mb[a:b],
                          None if Tb is None else Tb[a:b]),
            i0, calibration.n_samples if own_calibration else 0,
            initial_pose_deg=initial_pose_deg, engine=engine, smooth=smooth,
            field_survey=survey, block_size=chunk_size)
        angles, sd = np.vstack([a, angles]), np.vstack([s, sd])
        stats["before_still_period"] = back
        recording = before
    return TrackResult(time_s=recording.time_s.copy(), angles_deg=angles, sd_deg=sd,
                       calibration=calibration, stats=stats)
