"""The tracking pipeline: calibration + UKF over a recording, in chunks.

Arrays in, arrays out: :func:`track_recording` takes a :class:`Recording`, a
:class:`Config` and optionally a :class:`Calibration`, and returns the joint
angles with their one-sigma uncertainties. The filter runs chunk by chunk,
handing its state (x, P) from one chunk to the next, so the result does not
depend on the chunk size (a test proves it) and a caller can report progress.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .calibration import Calibration, calibrate
from .config import ANGLE_COLUMNS, Config
from .errors import CalibrationError
from .model import ArmModel
from .recording import Recording
from .ukf import FilterResult, make_params, run_filter

PAPER_FS = 128.0  # Hz, the rate at which the paper's process noise variance was set
STILL_RATE_SD = 0.005  # rad/s, zero-rate pseudo-measurement during the calibration period


@dataclass
class TrackResult:
    """Joint angles of a recording.

    time_s: (N,) s on the file's clock; angles_deg: (N, 5) contract order; sd_deg: (N, 5)
    one-sigma from the filter covariance; calibration used; stats: counts and timings.
    """

    time_s: np.ndarray
    angles_deg: np.ndarray
    sd_deg: np.ndarray
    calibration: Calibration
    stats: dict[str, Any] = field(default_factory=dict)

    def to_dataframe(self):
        import pandas as pd

        df = pd.DataFrame({"time_s": self.time_s})
        for i, c in enumerate(ANGLE_COLUMNS):
            df[c] = self.angles_deg[:, i]
        for i, c in enumerate(ANGLE_COLUMNS):
            df[c.replace("_deg", "_sd_deg")] = self.sd_deg[:, i]
        return df


def filter_params(config: Config, dt: float):
    """UKF constants for a sample period ``dt`` s.

    The process noise variance is the paper's per-sample variance at 128 Hz; at other
    rates it is scaled by dt * 128 so that the motion model means the same in time.
    """
    f = config.filter
    accel_var = f.process_noise_var * dt * PAPER_FS
    return make_params(dt, f.alpha, accel_var, f.gyro_noise_var, f.accel_noise_var,
                       gate=f.gate_sigma, n_bias=6 if f.gyro_bias_states else 0,
                       bias_walk_var=f.bias_walk_var)


def initial_state(config: Config, pose_deg: np.ndarray,
                  n_still: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """x0 (n,) and P0 (n, n) at rest in ``pose_deg`` (5,) deg.

    With bias states the residual biases start at 0 (the calibration's estimate is already
    subtracted) with one sigma ``initial_bias_sd_deg_s``, or when that is 0 the calibration's
    own standard error: gyro noise sd / sqrt(n_still), at least 0.02 deg/s.
    """
    f = config.filter
    sd = [np.deg2rad(f.initial_angle_sd_deg)] * 5 + [np.deg2rad(f.initial_rate_sd_deg_s)] * 5 \
        + [np.deg2rad(f.initial_accel_sd_deg_s2)] * 5
    if f.gyro_bias_states:
        if f.initial_bias_sd_deg_s > 0:
            b = np.deg2rad(f.initial_bias_sd_deg_s)
        else:
            b = max(np.sqrt(f.gyro_noise_var / max(n_still, 1)), np.deg2rad(0.02))
        sd += [b] * 6
    sd = np.asarray(sd)
    x0 = np.zeros(sd.size)
    x0[0:5] = np.deg2rad(pose_deg)
    return x0, np.diag(sd ** 2)


def track_recording(recording: Recording, config: Config,
                    calibration: Calibration | None = None, *,
                    initial_pose_deg: np.ndarray | None = None, engine: str = "compiled",
                    chunk_size: int = 16384,
                    progress: Callable[[int, int], None] | None = None) -> TrackResult:
    """Track the joint angles of ``recording``.

    calibration: from :func:`armtrack.calibration.calibrate` (on another recording, e.g. a
    static trial); None calibrates on this recording's own still period.
    initial_pose_deg: (5,) deg, the pose at the first sample (default: the calibration's).
    engine: "compiled" or "pinocchio" (see :func:`armtrack.ukf.run_filter`).
    progress: called as progress(samples_done, samples_total) after each chunk.
    """
    if len(recording) < 2:
        raise CalibrationError("the recording has fewer than 2 samples on the common time base",
                               recording.source)
    own_calibration = calibration is None
    if own_calibration:
        calibration = calibrate(recording, config, initial_pose_deg)
    pose = np.asarray(calibration.initial_pose_deg if initial_pose_deg is None
                      else initial_pose_deg, dtype=float)
    cfg = calibration.apply_to_config(config)
    model = ArmModel(cfg)
    Z = recording.imu_matrix()
    Z[:, 0:3] -= calibration.upper_arm.gyro_bias
    Z[:, 6:9] -= calibration.forearm.gyro_bias
    still = np.zeros(len(recording), dtype=bool)
    if own_calibration:
        still[: calibration.n_samples] = True
    params = filter_params(cfg, recording.dt)
    x, P = initial_state(cfg, pose, calibration.n_samples)
    N = len(recording)
    angles = np.empty((N, 5))
    sd = np.empty((N, 5))
    n_gated = n_skipped = 0
    last_used = 1
    for start in range(0, N, chunk_size):
        stop = min(N, start + chunk_size)
        res: FilterResult = run_filter(Z[start:stop], x, P, params, model, engine=engine,
                                       still=still[start:stop],
                                       still_var=STILL_RATE_SD ** 2,
                                       first_is_prior=start == 0, last_used=last_used)
        angles[start:stop] = np.rad2deg(res.x[:, 0:5])
        sd[start:stop] = np.rad2deg(res.sd[:, 0:5])
        x, P, last_used = res.x_end, res.P_end, res.last_used
        n_gated += res.n_gated
        n_skipped += res.n_skipped
        if progress is not None:
            progress(stop, N)
    stats = {"n_samples": N, "n_gated_measurements": n_gated,
             "n_predict_only_samples": n_skipped, "engine": engine,
             "sample_period_s": recording.dt}
    return TrackResult(time_s=recording.time_s.copy(), angles_deg=angles, sd_deg=sd,
                       calibration=calibration, stats=stats)
