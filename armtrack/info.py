"""What a recording holds, and whether armtrack can track it (``armtrack info``).

For triage before a study's run: which sensors the file has, which of them the config
takes for the upper arm, the forearm and the thorax, how long the arm sensors overlap and
at what rate, their gaps, the magnetometers, and whether the still period at the start is
still (if not, where the first still period is). Reads the time stamps of every sensor and
the readings of the arm sensors once, block by block (memory independent of the length).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .calibration import Calibration
from .config import Config
from .errors import ArmtrackError, CalibrationError, OtherArmError
from .io.opal import SensorSummary, open_recording, sensor_summaries

ROLES = ("upper_arm", "forearm", "thorax")


@dataclass(frozen=True)
class RecordingInfo:
    """The answer of :func:`describe_recording` (``to_dict`` is what ``info --json`` prints).

    sensors: every sensor of the file (:class:`~armtrack.io.opal.SensorSummary`), with
    ``roles``: role -> index into ``sensors`` (None: no sensor matches the config's label);
    start_s / duration_s / n / fs: the arm sensors' overlap on the file's clock (s since the
    earliest time stamp), its samples and nominal rate, Hz (None when they cannot be read);
    gaps: the arm sensors' gaps as (sensor, start_s, end_s, samples, bridged);
    magnetometer: per arm sensor, whether it has one; constant_axes_warning: an arm sensor's
    axis constant over a recording without movement (where the arm moves, that is the
    ``problem``); still: True when the still period at
    the start ([calibration] duration_s) passes calibrate's tests, False when not (then
    still_problem says why and first_still_s where the first still period starts, None if
    nowhere; still_warning: still, but its gravity far from what the config's initial pose
    predicts, :func:`~armtrack.calibration.large_tilt_note`), None when the file cannot be
    tracked at all or when it is tracked with a
    session calibration (``calibrated``: then no still period of its own is needed, and the
    units and the calibration's fit to the sensors are checked instead); problem: the
    one-line error that keeps ``track`` from running on the file (None: it can be tracked).
    """

    path: str
    format_version: int | None = None
    sensors: tuple[SensorSummary, ...] = ()
    roles: dict[str, int | None] = field(default_factory=dict)
    start_s: float | None = None
    duration_s: float | None = None
    n: int | None = None
    fs: float | None = None
    gaps: tuple[tuple[str, float, float, int, bool], ...] = ()
    magnetometer: dict[str, bool] = field(default_factory=dict)
    still: bool | None = None
    still_problem: str | None = None
    first_still_s: float | None = None
    still_warning: str | None = None  # still, but far from the assumed pose (large_tilt_note)
    problem: str | None = None
    # an arm sensor's axis constant over the whole (still) recording, a dead channel?
    # (:func:`~armtrack.calibration.constant_axes_note`; where the arm moves it is a problem)
    constant_axes_warning: str | None = None
    calibrated: bool = False
    other_arm: bool = False  # the sensors carry the other arm's labels (problem says so)

    @property
    def ok(self) -> bool:
        """Whether ``track`` can run on the file as it is: readable, and still at the start
        unless it is tracked with a session calibration."""
        return self.problem is None and (self.still is True or self.calibrated)

    def to_dict(self) -> dict[str, Any]:
        origin = min((s.first_us for s in self.sensors if s.first_us is not None),
                     default=None)

        def clock(us: int | None) -> float | None:
            return None if us is None or origin is None else round((us - origin) / 1e6, 6)

        def s6(v: float | None) -> float | None:  # seconds, to the µs of the time stamps
            return None if v is None else round(float(v), 6)

        return {
            "path": self.path, "format_version": self.format_version,
            "sensors": [{"id": s.sensor_id, "label": s.label,
                         "role": next((r for r, i in self.roles.items() if i == k), None),
                         "samples": s.n, "sample_rate_hz": s.fs,
                         "first_s": clock(s.first_us), "last_s": clock(s.last_us),
                         "magnetometer": s.has_mag, "problem": s.problem}
                        for k, s in enumerate(self.sensors)],
            "arm_sensors": {"start_s": s6(self.start_s), "duration_s": s6(self.duration_s),
                            "samples": self.n, "sample_rate_hz": self.fs,
                            "magnetometer": self.magnetometer,
                            "constant_axes_warning": self.constant_axes_warning,
                            "gaps": [{"sensor": g[0], "start_s": s6(g[1]), "end_s": s6(g[2]),
                                      "samples": g[3], "bridged": g[4]} for g in self.gaps]},
            "still_period": {"still": self.still, "problem": self.still_problem,
                             "first_still_s": s6(self.first_still_s),
                             "warning": self.still_warning,
                             "needed": not self.calibrated},
            "problem": self.problem, "ok": self.ok,
        }


def describe_recording(path: str | Path, config: Config,
                       calibration: Calibration | None = None) -> RecordingInfo:
    """What ``path`` holds, read with ``config``'s sensor labels and still-period tests.

    calibration: a session calibration the file is to be tracked with (``track
    --calibration``): its still period is then not tested; the units (g, deg/s) and whether
    the calibration fits the file's sensors are.

    Never raises for a problem of the file: a file that cannot be read at all comes back with
    only ``problem`` set; one whose arm sensors cannot be matched or read, with its sensors
    and ``problem``.
    """
    from .calibration import calibrate, check_units, constant_axes_note, large_tilt_note
    from .pipeline import still_start_of

    p = str(path)
    try:
        version, sensors = sensor_summaries(path)
    except ArmtrackError as exc:
        return RecordingInfo(p, problem=exc.message)
    keys = {"upper_arm": config.sensors.upper_arm.label,
            "forearm": config.sensors.forearm.label, "thorax": config.trunk_label}
    roles: dict[str, int | None] = {}
    for role in ROLES:
        hits = [k for k, s in enumerate(sensors)
                if keys[role] is not None and s.matches(keys[role])]
        roles[role] = hits[0] if len(hits) == 1 else None
    base = dict(path=p, format_version=version, sensors=tuple(sensors), roles=roles)
    try:
        stream = open_recording(path, keys["upper_arm"], keys["forearm"],
                                thorax_label=keys["thorax"])
    except ArmtrackError as exc:
        return RecordingInfo(**base, problem=exc.message,
                             other_arm=isinstance(exc, OtherArmError))
    with stream:
        head = stream.block(0, min(stream.n, 16))
        info = dict(base, start_s=float(stream.time_s_block(0, 1)[0]),
                    duration_s=stream.duration_s, n=stream.n, fs=stream.fs,
                    gaps=tuple((g.sensor, g.start_s, g.end_s, g.n_samples, g.bridged)
                               for g in stream.gaps),
                    magnetometer={r: getattr(head, r).mag is not None
                                  for r in ("upper_arm", "forearm")})
        try:  # from the ranges the opening check took: no sample read again
            info["constant_axes_warning"] = constant_axes_note(
                stream.axis_ranges(), stream.duration_s, config, stream.source,
                stream.noise_free_simulation)
        except ArmtrackError as exc:
            return RecordingInfo(**info, problem=exc.message)
        if calibration is not None:
            first = stream.block(0, min(stream.n, 4096))
            try:
                check_units(first)
                calibration.check_fits(config, {k: getattr(first, k).sensor_id
                                                for k in ("upper_arm", "forearm")},
                                       stream.source)
            except ArmtrackError as exc:
                return RecordingInfo(**info, calibrated=True, problem=exc.message)
            return RecordingInfo(**info, calibrated=True)
        n_need = int(round(config.calibration.duration_s / stream.dt))
        try:
            cal = calibrate(stream.block(0, min(stream.n, n_need + 1)), config)
        except CalibrationError as exc:
            if "still period (" not in exc.message:  # too short, units...
                return RecordingInfo(**info, problem=exc.message)
            try:
                i0 = still_start_of(stream, config, "auto")
                first = float(stream.time_s_block(i0, i0 + 1)[0])
            except CalibrationError:
                first = None
            return RecordingInfo(**info, still=False, still_problem=exc.message,
                                 first_still_s=first)
        except ArmtrackError as exc:  # units, NaN in the still period...
            return RecordingInfo(**info, problem=exc.message)
    return RecordingInfo(**info, still=True, still_warning=large_tilt_note(cal))
