"""Joint-angle trajectories with analytic derivatives, for the simulator.

Every trajectory maps time t (s since the first sample) to the five contract angles
(``CONTRACT.md`` section 1, order of :data:`armtrack.config.ANGLE_COLUMNS`) and their exact
first and second time derivatives: ``evaluate(t)`` with t (N,) s returns q (N, 5) rad,
dq (N, 5) rad/s and ddq (N, 5) rad/s^2. Nothing is differentiated numerically.

Building blocks:

- minimum-jerk segments between poses (Flash & Hogan 1985): for a move from P to P + D in T s,
  q = P + D s(tau), tau = (t - t0)/T, s = 10 tau^3 - 15 tau^4 + 6 tau^5. Velocity and
  acceleration are zero at both ends, so q, dq and ddq are continuous everywhere and the jerk
  jumps at onsets to 60 |D| / T^3, the violent onsets of real movement (a 90 deg move at an
  average 180 deg/s starts with a jerk of ~750 rad/s^3). A hold is a segment with D = 0.
- sums of sinusoids (band-limited random motion) kept inside physiological ranges by a smooth
  (C^2) soft limit, blended in and out of rests with minimum-jerk windows (:class:`DailyMotion`).

Motions (:func:`make_motion`): ``planar``, ``touch-nose``, ``doorknob``, ``daily`` and
``still``. Every motion starts with a still period (``still_s``) in the initial pose, which is
the calibration period of the tracker. The planar, task and still motions end back in the
initial pose after a rest. Angles are the same numbers for both arms (the model mirrors the
left arm), so the motions need no side.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..config import ANGLE_COLUMNS
from ..errors import UsageError
from .options import named

JOINT_NAMES = tuple(c[: -len("_deg")] for c in ANGLE_COLUMNS)
"""shoulder_flexion, shoulder_abduction, shoulder_rotation, elbow_flexion, forearm_pronation"""

# Short names accepted for --joint (besides the full names, with or without "_deg").
JOINT_ALIASES = {
    "flexion": 0, "shoulder-flexion": 0,
    "abduction": 1, "shoulder-abduction": 1,
    "rotation": 2, "shoulder-rotation": 2, "internal-rotation": 2,
    "elbow": 3, "elbow-flexion": 3,
    "pronation": 4, "forearm-pronation": 4, "supination": 4,
}

RANGES_DEG = np.array([
    [-30.0, 150.0],  # shoulder flexion (negative: extension)
    [0.0, 120.0],  # shoulder abduction
    [-60.0, 80.0],  # shoulder internal (+) / external (-) rotation
    [0.0, 140.0],  # elbow flexion
    [-70.0, 80.0],  # forearm pronation (+) / supination (-)
])
"""(5, 2) deg, the physiological range of each angle that motions stay inside."""

TRANSITION_SPEED_DPS = 90.0  # deg/s, average speed of the fastest joint in pose changes
MIN_TRANSITION_S = 0.6  # s, shortest pose change

_DEG = math.pi / 180.0


# ---------------------------------------------------------------------------------------
# scalar profiles


def min_jerk(tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Minimum-jerk step s(tau) and its derivatives d/dtau, d2/dtau2; tau clipped to [0, 1].

    tau: (N,) dimensionless -> three (N,) arrays. s(0) = 0, s(1) = 1, s' = s'' = 0 at both ends.
    """
    x = np.clip(np.asarray(tau, dtype=float), 0.0, 1.0)
    x2 = x * x
    s = x2 * x * (10.0 - 15.0 * x + 6.0 * x2)
    ds = 30.0 * x2 * (1.0 - 2.0 * x + x2)
    dds = 60.0 * x * (1.0 - 3.0 * x + 2.0 * x2)
    return s, ds, dds


def soft_limit(u: np.ndarray, lo: float, hi: float, margin: float
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A C^2 soft clip into (lo, hi): identity on [lo + margin, hi - margin], tanh beyond.

    Above the band: g(u) = b + m tanh((u - b)/m) with b = hi - margin, m = margin (value,
    slope 1 and curvature 0 match at b), mirrored below. Returns g, g' = dg/du and
    g'' = d2g/du2, each shaped like u (any units, the same as lo, hi and margin).
    """
    u = np.asarray(u, dtype=float)
    g = u.copy()
    g1 = np.ones_like(u)
    g2 = np.zeros_like(u)
    top = hi - margin
    bot = lo + margin
    for mask, b in ((u > top, top), (u < bot, bot)):
        if np.any(mask):
            x = (u[mask] - b) / margin
            th = np.tanh(x)
            sech2 = 1.0 - th * th
            g[mask] = b + margin * th
            g1[mask] = sech2
            g2[mask] = -2.0 * th * sech2 / margin
    return g, g1, g2


# ---------------------------------------------------------------------------------------
# trajectories


@dataclass(frozen=True)
class Phase:
    """A labelled time interval of a trajectory.

    kind: "still" (the initial calibration period), "move" (a scored movement: planar
    repetitions, task reaches), "transition" (a pose change between blocks), "hold",
    "rest" (still, later in the recording) or "bout" (daily-life random motion).
    """

    start_s: float
    end_s: float
    kind: str
    label: str

    def as_dict(self) -> dict[str, Any]:
        return {"start_s": self.start_s, "end_s": self.end_s, "kind": self.kind,
                "label": self.label}


class Trajectory:
    """Base class: ``duration_s`` (s), ``phases`` and the analytic ``evaluate``."""

    duration_s: float
    phases: tuple[Phase, ...]
    initial_pose: np.ndarray  # (5,) rad

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """t: (N,) s -> q (N, 5) rad, dq (N, 5) rad/s, ddq (N, 5) rad/s^2."""
        raise NotImplementedError


class PoseSequence(Trajectory):
    """Minimum-jerk segments through a sequence of poses.

    knots_s: (M+1,) s, strictly increasing, knots_s[0] = 0; poses: (M+1, 5) rad. Segment i
    moves from poses[i] at knots_s[i] to poses[i+1] at knots_s[i+1] (a hold when equal).
    Before 0 and after the last knot the pose is held.
    """

    def __init__(self, knots_s: np.ndarray, poses: np.ndarray, phases: Sequence[Phase] = ()):
        self.knots_s = np.asarray(knots_s, dtype=float)
        self.poses = np.asarray(poses, dtype=float)
        if self.knots_s.ndim != 1 or self.knots_s.size < 2 or np.any(np.diff(self.knots_s) <= 0):
            raise ValueError("knots_s must be strictly increasing with at least 2 knots")
        if self.poses.shape != (self.knots_s.size, 5):
            raise ValueError(f"poses must be ({self.knots_s.size}, 5), got {self.poses.shape}")
        self.duration_s = float(self.knots_s[-1])
        self.phases = tuple(phases)
        self.initial_pose = self.poses[0].copy()

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        k = self.knots_s
        i = np.clip(np.searchsorted(k, t, side="right") - 1, 0, k.size - 2)
        h = k[i + 1] - k[i]  # (N,) s, segment durations
        s, ds, dds = min_jerk((t - k[i]) / h)
        p0 = self.poses[i]
        d = self.poses[i + 1] - p0  # (N, 5) rad
        q = p0 + d * s[:, None]
        dq = d * (ds / h)[:, None]
        ddq = d * (dds / (h * h))[:, None]
        return q, dq, ddq

    @property
    def max_jerk_bound(self) -> float:
        """rad/s^3, an upper bound of |d3q/dt3| over all joints: max 60 |D| / T^3."""
        d = np.abs(np.diff(self.poses, axis=0)).max(axis=1)
        h = np.diff(self.knots_s)
        return float(np.max(60.0 * d / h**3))


class _Builder:
    """Appends holds and minimum-jerk moves to a pose sequence, keeping the phase list."""

    def __init__(self, pose: np.ndarray):
        self.t = 0.0
        self.pose = np.asarray(pose, dtype=float).copy()
        self.knots = [0.0]
        self.poses = [self.pose.copy()]
        self.phases: list[Phase] = []

    def _append(self, pose: np.ndarray, duration: float, kind: str, label: str) -> None:
        if duration <= 0:
            return
        self.t += float(duration)
        self.knots.append(self.t)
        self.pose = np.asarray(pose, dtype=float).copy()
        self.poses.append(self.pose.copy())
        self.phases.append(Phase(self.t - duration, self.t, kind, label))

    def hold(self, duration: float, kind: str = "hold", label: str = "") -> None:
        self._append(self.pose, duration, kind, label)

    def move(self, pose: np.ndarray, duration: float, kind: str = "move", label: str = "") -> None:
        self._append(pose, duration, kind, label)

    def move_at(self, pose: np.ndarray, speed_dps: float, kind: str = "move", label: str = "",
                min_duration: float = 0.0) -> None:
        """Move so that the joint with the largest change averages ``speed_dps`` deg/s."""
        delta = float(np.abs(np.asarray(pose) - self.pose).max()) / _DEG
        if delta == 0.0:
            return
        self.move(pose, max(delta / speed_dps, min_duration), kind, label)

    def transition(self, pose: np.ndarray, label: str = "") -> None:
        self.move_at(pose, TRANSITION_SPEED_DPS, "transition", label, MIN_TRANSITION_S)

    def build(self) -> PoseSequence:
        return PoseSequence(np.array(self.knots), np.array(self.poses), self.phases)


class DailyMotion(Trajectory):
    """Band-limited random motion in bouts separated by rests.

    q(t) = (1 - w) r + w v,  v = g(r + s),  per joint, where

    - r(t): the rest-pose path, constant during rests, a minimum-jerk change from one rest
      pose to the next over each bout;
    - s(t) = sum_k a_k sin(2 pi f_k t + phi_k): a sum of sinusoids with frequencies in the band;
    - g: :func:`soft_limit` into the physiological range (C^2, identity inside the band
      [lo + margin, hi - margin]);
    - w(t): 0 during rests, 1 inside bouts, minimum-jerk ramps of ``ramp_s`` at each bout's
      start and end.

    Derivatives by the product and chain rules: with v' = g'(u) u', v'' = g''(u) u'^2 + g'(u) u'',
    q' = (1-w) r' + w' (v - r) + w v',
    q'' = (1-w) r'' + w'' (v - r) + 2 w' (v' - r') + w v''.
    During rests w = w' = w'' = 0 and r is constant, so the arm is exactly still.

    A repeated routine (``routine_s`` T > 0, built by :func:`_daily`): every frequency f_k is
    a multiple of 1/T, the bouts and rest poses of [still_s, still_s + T] are repeated at
    shifts of k T, and the routine's last rest pose is the initial pose, so
    q(t + T) = q(t) (and dq, ddq) for t >= still_s, within floating point, and the motion
    is C^2 where a routine restarts. ``routine_s`` 0 (the default) means no repetition.
    A bout may run past ``duration_s`` (a cut routine); its phase is cut at ``duration_s``.
    """

    def __init__(self, initial_pose: np.ndarray, still_s: float, bouts: np.ndarray,
                 rest_poses: np.ndarray, freqs_hz: np.ndarray, amps: np.ndarray,
                 phases_rad: np.ndarray, duration_s: float, ramp_s: float,
                 limits: np.ndarray, margin: float, routine_s: float = 0.0):
        self.initial_pose = np.asarray(initial_pose, dtype=float)
        self.still_s = float(still_s)
        self.bouts = np.asarray(bouts, dtype=float)  # (B, 2) s, start and end of each bout
        self.rest_poses = np.asarray(rest_poses, dtype=float)  # (B+1, 5) rad
        self.freqs_hz = np.asarray(freqs_hz, dtype=float)  # (5, K) Hz
        self.amps = np.asarray(amps, dtype=float)  # (5, K) rad
        self.phases_rad = np.asarray(phases_rad, dtype=float)  # (5, K) rad
        self.duration_s = float(duration_s)
        self.ramp_s = float(ramp_s)
        self.limits = np.asarray(limits, dtype=float)  # (5, 2) rad
        self.margin = float(margin)  # rad
        self.routine_s = float(routine_s)  # s, 0 = no repeated routine
        ph = [Phase(0.0, self.still_s, "still", "initial pose")]
        prev = self.still_s
        for b, (a, e) in enumerate(self.bouts):
            if a > prev:
                ph.append(Phase(prev, float(a), "rest", f"rest {b}"))
            e = min(float(e), self.duration_s)  # a routine cut mid-bout at the end
            ph.append(Phase(float(a), e, "bout", f"bout {b + 1}"))
            prev = e
        if self.duration_s > prev:
            ph.append(Phase(prev, self.duration_s, "rest", f"rest {len(self.bouts)}"))
        self.phases = tuple(ph)

    def _sines(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        w = 2.0 * np.pi * self.freqs_hz  # (5, K) rad/s
        arg = t[:, None, None] * w[None] + self.phases_rad[None]  # (N, 5, K)
        sn, cs = np.sin(arg), np.cos(arg)
        a = self.amps[None]
        return ((a * sn).sum(-1), (a * w * cs).sum(-1), -(a * w * w * sn).sum(-1))

    def _rest_path_and_window(self, t: np.ndarray):
        n = t.size
        r = np.broadcast_to(self.rest_poses[0], (n, 5)).copy()
        r1 = np.zeros((n, 5))
        r2 = np.zeros((n, 5))
        w = np.zeros(n)
        w1 = np.zeros(n)
        w2 = np.zeros(n)
        for b, (a, e) in enumerate(self.bouts):
            after = t >= e
            r[after] = self.rest_poses[b + 1]
            inside = (t > a) & (t < e)
            if not np.any(inside):
                continue
            tt = t[inside]
            h = e - a
            s, ds, dds = min_jerk((tt - a) / h)
            d = self.rest_poses[b + 1] - self.rest_poses[b]
            r[inside] = self.rest_poses[b] + d * s[:, None]
            r1[inside] = d * (ds / h)[:, None]
            r2[inside] = d * (dds / h**2)[:, None]
            # window: up-ramp at a, down-ramp ending at e (bouts are longer than 2 ramps)
            su, dsu, ddsu = min_jerk((tt - a) / self.ramp_s)
            sd, dsd, ddsd = min_jerk((e - tt) / self.ramp_s)
            w[inside] = su * sd
            w1[inside] = dsu * sd / self.ramp_s - su * dsd / self.ramp_s
            w2[inside] = (ddsu * sd - 2.0 * dsu * dsd + su * ddsd) / self.ramp_s**2
        return r, r1, r2, w, w1, w2

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        r, r1, r2, w, w1, w2 = self._rest_path_and_window(t)
        s, s1, s2 = self._sines(t)
        u, u1, u2 = r + s, r1 + s1, r2 + s2
        v = np.empty_like(u)
        g1 = np.empty_like(u)
        g2 = np.empty_like(u)
        for j in range(5):
            v[:, j], g1[:, j], g2[:, j] = soft_limit(u[:, j], self.limits[j, 0],
                                                     self.limits[j, 1], self.margin)
        v1 = g1 * u1
        v2 = g2 * u1 * u1 + g1 * u2
        W, W1, W2 = w[:, None], w1[:, None], w2[:, None]
        q = (1.0 - W) * r + W * v
        dq = (1.0 - W) * r1 + W1 * (v - r) + W * v1
        ddq = (1.0 - W) * r2 + W2 * (v - r) + 2.0 * W1 * (v1 - r1) + W * v2
        return q, dq, ddq


# ---------------------------------------------------------------------------------------
# named motions

PLANAR_DEFAULT_AMPLITUDE_DEG = (90.0, 80.0, 80.0, 120.0, 120.0)
# Centred joints swing base - A/2 .. base + A/2 (internal/external rotation,
# pronation/supination); the others go base -> base + A -> base.
_CENTRED = (False, False, True, False, True)
# The pose the other angles hold while one joint moves (deg): the arm hangs with the elbow
# extended for the shoulder flexion/abduction and the elbow; the elbow is flexed 90 deg for
# shoulder rotation (so the forearm swings and rotation is visible) and for pronation (the
# clinical forearm rotation test: forearm horizontal, pointing forward).
_PLANAR_BASE_DEG = (
    (0.0, 0.0, 0.0, 0.0, 0.0),
    (0.0, 0.0, 0.0, 0.0, 0.0),
    (0.0, 0.0, 0.0, 90.0, 0.0),
    (0.0, 0.0, 0.0, 0.0, 0.0),
    (0.0, 0.0, 0.0, 90.0, 0.0),
)

TOUCH_NOSE_POSE_DEG = (70.0, 15.0, 35.0, 140.0, 10.0)
"""Index finger on the nose (hand 0.17 m beyond the wrist; model defaults)."""
DOORKNOB_REACH_DEG = (45.0, 10.0, 10.0, 40.0, 0.0)
"""Hand on a knob in front at waist height, thumb up."""
DOORKNOB_TURN_DEG = -45.0  # deg of forearm rotation (supination) that turns the knob
DOORKNOB_PULL_DEG = (35.0, 10.0, 10.0, 65.0, DOORKNOB_TURN_DEG)
"""The knob held turned while the door is pulled open."""

# Daily-life motion: random part RMS per joint (deg), rest-pose ranges (deg), limits.
DAILY_RMS_DEG = (20.0, 12.0, 20.0, 25.0, 25.0)
DAILY_REST_RANGES_DEG = ((0.0, 60.0), (0.0, 35.0), (-10.0, 45.0), (10.0, 110.0), (-30.0, 60.0))
DAILY_MARGIN_DEG = 15.0  # width of the soft-limit zone inside each range
DAILY_N_SINES = 10  # sinusoids per joint

MOTION_PARAMS: dict[str, dict[str, Any]] = {
    "planar": {"joint": None, "amplitude_deg": None, "speed_dps": 180.0, "repetitions": 3,
               "hold_s": 0.0, "rest_s": 1.0},
    "touch-nose": {"speed_dps": 120.0, "repetitions": 5, "hold_s": 0.5, "rest_s": 1.0},
    "doorknob": {"speed_dps": 120.0, "repetitions": 5, "hold_s": 0.3, "rest_s": 1.0},
    "daily": {"duration_s": 60.0, "band_hz": (0.1, 1.5), "bout_s": (6.0, 25.0),
              "rest_range_s": (2.0, 6.0), "ramp_s": 0.5, "amplitude_scale": 1.0,
              "routine_s": 0.0},
    "still": {"duration_s": 10.0},
}
"""Accepted parameters of each motion and their defaults (``still_s`` and
``initial_pose_deg`` are accepted by all)."""

MOTIONS = tuple(MOTION_PARAMS)


def joint_index(name: str) -> int:
    """0-based contract index of a joint name (full name, ``*_deg`` column or alias)."""
    key = str(name).strip().lower().replace(" ", "_")
    if key.endswith("_deg"):
        key = key[:-4]
    if key in JOINT_NAMES:
        return JOINT_NAMES.index(key)
    alias = key.replace("_", "-")
    if alias in JOINT_ALIASES:
        return JOINT_ALIASES[alias]
    raise UsageError(f"unknown joint {name!r}; expected one of {', '.join(JOINT_NAMES)} "
                     "(or flexion, abduction, rotation, elbow, pronation)")


def _positive(name: str, v: Any, *, allow_zero: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) \
            or not math.isfinite(float(v)) or float(v) < 0 or (float(v) == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise UsageError(f"{named(name)} must be a finite number {bound}, got {v!r}")
    return float(v)


def _count(name: str, v: Any) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or int(v) < 1:
        raise UsageError(f"{named(name)} must be an integer >= 1, got {v!r}")
    return int(v)


def _interval(name: str, v: Any) -> tuple[float, float]:
    try:
        a, b = (float(x) for x in v)
    except (TypeError, ValueError):
        raise UsageError(f"{name} must be two numbers (low, high), got {v!r}") from None
    if not (math.isfinite(a) and math.isfinite(b) and 0 < a <= b):
        raise UsageError(f"{name} must be two finite numbers 0 < low <= high, got {v!r}")
    return a, b


def check_pose_deg(pose_deg: Any, what: str = "initial pose") -> np.ndarray:
    """(5,) deg, validated against :data:`RANGES_DEG`; raises UsageError naming the angle."""
    try:
        p = np.asarray(pose_deg, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise UsageError(f"the {what} must be five numbers in degrees, got {pose_deg!r}") \
            from None
    if p.size != 5 or not np.all(np.isfinite(p)):
        raise UsageError(f"the {what} must be five finite numbers in degrees (contract order "
                         f"{', '.join(JOINT_NAMES)}), got {pose_deg!r}")
    for j in range(5):
        lo, hi = RANGES_DEG[j]
        if not lo <= p[j] <= hi:
            raise UsageError(f"the {what}'s {JOINT_NAMES[j]} is {p[j]:g} deg, outside the "
                             f"simulator's range {lo:g}..{hi:g} deg")
    return p


def resolve_params(motion: str, params: dict[str, Any]) -> dict[str, Any]:
    """Defaults merged with ``params``; unknown parameters raise UsageError."""
    if motion not in MOTION_PARAMS:
        raise UsageError(f"unknown motion {motion!r}; expected one of {', '.join(MOTIONS)}")
    spec = MOTION_PARAMS[motion]
    out = dict(spec)
    for key, value in params.items():
        if key not in spec:
            accepted = ", ".join(["still_s", "initial_pose_deg", *spec])
            raise UsageError(f"motion '{motion}' does not take {key!r} (it takes {accepted})")
        if value is not None:
            out[key] = value
    return out


def make_motion(motion: str, *, still_s: float = 3.0,
                initial_pose_deg: Sequence[float] = (0.0, 0.0, 0.0, 0.0, 0.0),
                rng: np.random.Generator | None = None, **params: Any) -> Trajectory:
    """Build a named motion.

    motion: one of :data:`MOTIONS`; still_s: s of stillness in the initial pose at the start;
    initial_pose_deg: (5,) deg; rng: the random generator of the ``daily`` motion (default:
    seed 0); params: the motion's parameters (:data:`MOTION_PARAMS`), None = default.
    Raises :class:`~armtrack.errors.UsageError` for a bad parameter.
    """
    p = resolve_params(motion, params)
    still_s = _positive("still_s", still_s)
    pose0 = check_pose_deg(initial_pose_deg) * _DEG
    if motion == "planar":
        return _planar(pose0, still_s, p)
    if motion in ("touch-nose", "doorknob"):
        return _task(motion, pose0, still_s, p)
    if motion == "daily":
        return _daily(pose0, still_s, p, rng if rng is not None else np.random.default_rng(0))
    duration = _positive("duration_s", p["duration_s"])
    if duration <= still_s:
        raise UsageError(f"duration_s ({duration:g} s) must exceed still_s ({still_s:g} s)")
    b = _Builder(pose0)
    b.hold(still_s, "still", "initial pose")
    b.hold(duration - still_s, "rest", "still")
    return b.build()


def planar_waypoints(joint: int, amplitude_deg: float) -> tuple[np.ndarray, list[float]]:
    """Base pose (5,) deg and the joint's successive targets (deg) for one repetition."""
    base = np.array(_PLANAR_BASE_DEG[joint])
    a = float(amplitude_deg)
    b = base[joint]
    targets = [b + a / 2, b - a / 2, b] if _CENTRED[joint] else [b + a, b]
    lo, hi = RANGES_DEG[joint]
    extreme = (b - a / 2, b + a / 2) if _CENTRED[joint] else (b, b + a)
    if extreme[0] < lo - 1e-9 or extreme[1] > hi + 1e-9:
        raise UsageError(f"amplitude {a:g} deg takes {JOINT_NAMES[joint]} to "
                         f"{extreme[0]:g}..{extreme[1]:g} deg, outside its range "
                         f"{lo:g}..{hi:g} deg; use a smaller --amplitude-deg")
    return base, targets


def _planar(pose0: np.ndarray, still_s: float, p: dict[str, Any]) -> PoseSequence:
    joints = range(5) if p["joint"] is None else [joint_index(p["joint"])]
    speed = _positive("speed_dps", p["speed_dps"])
    reps = _count("repetitions", p["repetitions"])
    hold = _positive("hold_s", p["hold_s"], allow_zero=True)
    rest = _positive("rest_s", p["rest_s"], allow_zero=True)
    amp_opt = p["amplitude_deg"]
    if amp_opt is not None:
        _positive("amplitude_deg", amp_opt)
    b = _Builder(pose0)
    b.hold(still_s, "still", "initial pose")
    for n, j in enumerate(joints):
        amp = PLANAR_DEFAULT_AMPLITUDE_DEG[j] if amp_opt is None else float(amp_opt)
        base_deg, targets = planar_waypoints(j, amp)
        base = base_deg * _DEG
        if np.any(base != b.pose):
            if n > 0:
                b.hold(rest, "rest", "")
            b.transition(base, f"to {JOINT_NAMES[j]} start pose")
            b.hold(rest, "rest", "")
        for r in range(reps):
            for target in targets:
                pose = base.copy()
                pose[j] = target * _DEG
                b.move_at(pose, speed, "move", f"{JOINT_NAMES[j]} rep {r + 1}")
                b.hold(hold, "hold", "")
    b.hold(rest, "rest", "")
    if np.any(b.pose != pose0):
        b.transition(pose0, "back to the initial pose")
        b.hold(rest, "rest", "")
    return b.build()


def _task(motion: str, pose0: np.ndarray, still_s: float, p: dict[str, Any]) -> PoseSequence:
    speed = _positive("speed_dps", p["speed_dps"])
    reps = _count("repetitions", p["repetitions"])
    hold = _positive("hold_s", p["hold_s"], allow_zero=True)
    rest = _positive("rest_s", p["rest_s"], allow_zero=True)
    b = _Builder(pose0)
    b.hold(still_s, "still", "initial pose")
    for r in range(reps):
        label = f"{motion} rep {r + 1}"
        if motion == "touch-nose":
            b.move_at(np.array(TOUCH_NOSE_POSE_DEG) * _DEG, speed, "move", f"{label} reach",
                      0.4)
            b.hold(hold, "hold", f"{label} on the nose")
        else:
            reach = np.array(DOORKNOB_REACH_DEG) * _DEG
            turned = reach.copy()
            turned[4] = DOORKNOB_TURN_DEG * _DEG
            b.move_at(reach, speed, "move", f"{label} reach", 0.4)
            b.hold(hold, "hold", f"{label} grasp")
            b.move_at(turned, speed, "move", f"{label} turn", 0.3)
            b.move_at(np.array(DOORKNOB_PULL_DEG) * _DEG, speed, "move", f"{label} pull", 0.4)
            b.hold(hold, "hold", f"{label} door open")
            released = np.array(DOORKNOB_PULL_DEG) * _DEG
            released[4] = 0.0
            b.move_at(released, speed, "move", f"{label} release", 0.3)
        b.move_at(pose0, speed, "move", f"{label} return", 0.4)
        b.hold(rest, "rest", "")
    if b.phases[-1].kind != "rest":
        b.hold(max(rest, 0.5), "rest", "")
    return b.build()


def _daily(pose0: np.ndarray, still_s: float, p: dict[str, Any],
           rng: np.random.Generator) -> DailyMotion:
    """The ``daily`` motion: random bouts of band-limited motion separated by random rests.

    Parameters (``p``, :data:`MOTION_PARAMS`): ``duration_s`` (s, total length);
    ``band_hz`` (low, high) of the sinusoid frequencies (log-uniform); ``bout_s`` (low, high)
    s of each bout; ``rest_range_s`` (low, high) s of each rest; ``ramp_s`` s of the bout
    onset/offset windows; ``amplitude_scale`` of the random part (1 = :data:`DAILY_RMS_DEG`);
    ``routine_s`` (s, default 0 = off): a daily routine of this length repeated over the whole
    recording. With ``routine_s`` T > 0 the bouts and rests are drawn (in the same order as
    without it) to fill one routine [still_s, still_s + T], the last bout shortened so the
    routine ends with a rest of at least ``rest_range_s`` low, that last rest in the initial
    pose; the frequencies are rounded to the nearest multiple m/T Hz (m >= 1) so the sum of
    sines has period T; and the routine is repeated at still_s + k T up to ``duration_s``,
    so q(t + T) = q(t) for still_s <= t <= duration_s - T. ``duration_s - still_s`` should be
    a multiple of T (else the last routine is cut at ``duration_s``, possibly mid-bout).
    T must be at least one bout and one rest (``bout_s`` low + ``rest_range_s`` low) and at
    most ``duration_s - still_s``. Raises UsageError for a bad parameter.
    """
    duration = _positive("duration_s", p["duration_s"])
    f_lo, f_hi = _interval("band_hz", p["band_hz"])
    bout_lo, bout_hi = _interval("bout_s", p["bout_s"])
    rest_lo, rest_hi = _interval("rest_range_s", p["rest_range_s"])
    ramp = _positive("ramp_s", p["ramp_s"])
    scale = _positive("amplitude_scale", p["amplitude_scale"], allow_zero=True)
    routine = _positive("routine_s", p["routine_s"], allow_zero=True)
    if bout_lo < 2.5 * ramp:
        raise UsageError(f"bout_s low ({bout_lo:g} s) must be at least 2.5 ramp_s ({ramp:g} s)")
    if duration < still_s + bout_lo + rest_lo:
        raise UsageError(f"duration_s ({duration:g} s) must be at least still_s + one bout + "
                         f"one rest ({still_s + bout_lo + rest_lo:g} s)")
    if routine > 0:
        if routine < bout_lo + rest_lo:
            raise UsageError(f"routine_s ({routine:g} s) must be at least one bout + one rest "
                             f"(bout_s low + rest_range_s low = {bout_lo + rest_lo:g} s)")
        if routine > duration - still_s + 1e-9:  # 1e-9 s: rounding of duration - still_s
            raise UsageError(f"routine_s ({routine:g} s) must be at most duration_s - still_s "
                             f"({duration - still_s:g} s)")
    end = still_s + routine if routine > 0 else duration  # where the drawn bouts must end
    # Draw everything from the generator in a fixed order so that a seed fixes the motion.
    bouts = []
    t = still_s
    while True:
        length = rng.uniform(bout_lo, bout_hi)
        rest_after = rng.uniform(rest_lo, rest_hi)
        if t + length + rest_lo > end:  # last bout: shorten it to end with a rest
            length = end - rest_lo - t
            if length >= bout_lo:
                bouts.append((t, t + length))
            break
        bouts.append((t, t + length))
        t += length + rest_after
    if not bouts:  # cannot happen given the duration check; keep the motion well defined
        bouts.append((still_s, still_s + bout_lo))
    lo = np.array([r[0] for r in DAILY_REST_RANGES_DEG])
    hi = np.array([r[1] for r in DAILY_REST_RANGES_DEG])
    rest_poses = [pose0]
    for _ in bouts:
        rest_poses.append(rng.uniform(lo, hi) * _DEG)
    k = DAILY_N_SINES
    freqs = np.exp(rng.uniform(np.log(f_lo), np.log(f_hi), size=(5, k)))  # log-uniform, Hz
    if routine > 0:
        # periodic with period T: whole numbers of cycles per routine, at least one
        freqs = np.maximum(np.round(freqs * routine), 1.0) / routine
    phases = rng.uniform(0.0, 2.0 * np.pi, size=(5, k))
    raw = freqs ** -0.5 * rng.uniform(0.5, 1.0, size=(5, k))  # falling spectrum
    rms = np.sqrt(0.5 * np.sum(raw**2, axis=1, keepdims=True))
    amps = raw / rms * (np.array(DAILY_RMS_DEG)[:, None] * _DEG * scale)
    bouts_arr, poses_arr = np.array(bouts), np.array(rest_poses)
    if routine > 0:
        # the routine ends in the initial pose, so the next one starts where it ended (C^2:
        # rests are exactly still); then repeat it at shifts of k T, dropping the bouts that
        # start at or after the end (1e-9 s: still_s + k T rounded)
        poses_arr[-1] = pose0
        n_rep = int(math.ceil((duration - still_s) / routine - 1e-9))
        tiled = [bouts_arr + r * routine for r in range(n_rep)]
        keep = [b[:, 0] < duration - 1e-9 for b in tiled]
        bouts_arr = np.concatenate([b[m] for b, m in zip(tiled, keep, strict=True)])
        poses_arr = np.concatenate([poses_arr[:1]] + [poses_arr[1:][m] for m in keep])
    return DailyMotion(pose0, still_s, bouts_arr, poses_arr, freqs, amps,
                       phases, duration, ramp, RANGES_DEG * _DEG, DAILY_MARGIN_DEG * _DEG,
                       routine)
