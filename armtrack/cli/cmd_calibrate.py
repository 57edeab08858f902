"""armtrack calibrate REC.h5 [-c CONFIG.toml] [-o CALIB.json]"""

from __future__ import annotations

from pathlib import Path

import click
import numpy as np

from .. import __version__
from ..errors import CalibrationError, UsageError
from .common import (
    OutputFile,
    add_options,
    config_option,
    default_output,
    load_config_option,
    parse_still_start,
    pose_options_for,
    refuse_overwriting_inputs,
    resolve_pose,
    still_hint,
    still_start_option_for,
)


@click.command()
@click.argument("recording", type=click.Path(dir_okay=False, path_type=Path))
@config_option
@click.option("-o", "--output", type=OutputFile(), default=None, metavar="CALIB.json",
              help="Calibration JSON to write (default: ./REC.calib.json).")
@add_options(pose_options_for("calibrate"))
@still_start_option_for("calibrate")
@click.option("--self-calibrate", is_flag=True,
              help="Also estimate each sensor's rotation about its segment's long axis from "
                   "the movement that follows the still period (30 s of ordinary movement; "
                   "the upper-arm sensor needs upper-arm movement, the forearm sensor elbow "
                   "flexion). Reports each estimate and its one-sigma; applies those "
                   "determined to 0.5 deg.")
@click.option("--functional", "functional", multiple=True,
              type=click.Path(dir_okay=False, path_type=Path), metavar="MOVE.h5",
              help="Functional recording(s): elbow flexion/extension and/or "
                   "pronation/supination (elbow still). Estimates the elbow axis (in H) and "
                   "the pronation axis (in F) by hinge fitting of the two gyroscopes and "
                   "stores them in the calibration, which 'track --calibration' then uses. "
                   "Repeat for several recordings.")
@click.option("--anatomical-from", "anatomical_from",
              type=click.Path(dir_okay=False, path_type=Path), default=None,
              metavar="OPTICAL.csv",
              help="Reference angles (landmark frames) of this static trial: stores the fixed "
                   "rotations from the model's segment frames to the reference's, so that "
                   "'track --calibration' reports angles in the reference's frames (the "
                   "optical mean over the still period against the model's pose there).")
@click.option("--carrying-from", "carrying_from",
              type=click.Path(dir_okay=False, path_type=Path), default=None,
              metavar="OPTICAL.csv",
              help="Reference of this static trial with an elbow_carrying_deg column (as "
                   "'armtrack optical' writes): sets [arm] carrying_angle_deg to the carrying "
                   "angle it shows over the still period, and stores it in the calibration.")
@click.option("--landmarks-from", "landmarks_from",
              type=click.Path(dir_okay=False, path_type=Path), default=None,
              metavar="STATIC.c3d",
              help="The static trial's markers (the same trial as RECORDING), with "
                   "--elbow-centre-from: report the forearm frame as the optical reference "
                   "builds it, from the humerus-borne epicondyles and the styloids.")
@click.option("--elbow-centre-from", "elbow_centre_from", multiple=True,
              type=click.Path(dir_okay=False, path_type=Path), metavar="MOVE.c3d",
              help="Optical trials of elbow flexion and pronation movements: the elbow's "
                   "rotation centre from the upper-arm and forearm marker clusters (SCoRE). "
                   "Repeat for several trials; needs --landmarks-from.")
@click.option("--markers", "markers_path", type=click.Path(dir_okay=False, path_type=Path),
              default=None, metavar="CONFIG.toml",
              help="Marker labels for --landmarks-from and --elbow-centre-from (as for "
                   "'armtrack optical').")
def command(recording: Path, config_path: Path | None, output: Path | None,
            initial_pose: str | None, initial_pose_from: Path | None,
            still_start: str | None, self_calibrate: bool, functional: tuple[Path, ...],
            anatomical_from: Path | None, carrying_from: Path | None,
            landmarks_from: Path | None, elbow_centre_from: tuple[Path, ...],
            markers_path: Path | None) -> None:
    """Estimate gyro biases and mounting tilt from the still period at the start of RECORDING.

    The still period is [calibration] duration_s seconds (default 3) in the initial pose,
    at the start (or where --still-start-s says; --self-calibrate then uses the movement
    after it).
    A still pose cannot tell a sensor's rotation about the vertical (with the arm hanging,
    its rotation about the segment's long axis): that part of the mounting stays as
    configured. Exit 2 if the period is not still.
    """
    from ..calibration import axis_ranges, calibrate, constant_axes_note
    from ..io.calibfile import write_calibration
    from ..io.opal import read_recording
    from ..pipeline import still_start_of

    if (landmarks_from is None) != (not elbow_centre_from):
        raise UsageError("--landmarks-from STATIC.c3d and --elbow-centre-from MOVE.c3d go "
                         "together (the landmarks are placed about the elbow's centre)")
    if markers_path is not None and landmarks_from is None:
        raise UsageError("--markers needs --landmarks-from and --elbow-centre-from")
    refuse_overwriting_inputs(
        [output or default_output(recording, ".calib.json")],
        [recording, config_path, carrying_from, anatomical_from, landmarks_from, markers_path,
         None if str(initial_pose_from) == "gravity" else initial_pose_from,
         *functional, *elbow_centre_from])
    still_spec = parse_still_start(still_start)
    cfg = load_config_option(config_path)
    rec = read_recording(recording, cfg.sensors.upper_arm.label, cfg.sensors.forearm.label,
                         thorax_label=cfg.trunk_label)
    # a dead channel: refused where the arm moves; a still trial calibrates, with a warning
    constant = constant_axes_note(axis_ranges(rec), rec.duration_s, cfg, str(recording),
                                  rec.noise_free_simulation)
    if constant:
        click.echo(f"armtrack: warning: {recording}: {constant}", err=True)
    i0 = still_start_of(rec, cfg, still_spec)
    if i0:  # everything below reads the recording from its still period on
        rec = rec.slice(i0, len(rec))
        click.echo(f"still period from {rec.time_s[0]:.2f} s")
    pose = resolve_pose(cfg, initial_pose, initial_pose_from, float(rec.time_s[0]),
                        first=lambda: rec)
    if carrying_from is not None:
        from dataclasses import replace

        from ..io.optical_pose import carrying_from_optical

        c = carrying_from_optical(carrying_from, float(rec.time_s[0]),
                                  cfg.calibration.duration_s)
        cfg = cfg.replace(arm=replace(cfg.arm, carrying_angle_deg=c))
        click.echo(f"carrying angle from {carrying_from.name}: {c:.1f} deg")
    try:
        cal = calibrate(rec, cfg, pose)
    except CalibrationError as exc:
        if still_spec is not None:
            raise
        raise still_hint(exc, rec, cfg) from exc
    if functional:
        from dataclasses import replace

        from ..functional import functional_axes

        moves = [read_recording(p, cfg.sensors.upper_arm.label, cfg.sensors.forearm.label)
                 for p in functional]
        try:
            axes = functional_axes(moves, cal, cfg)
        except CalibrationError as exc:
            if exc.path is not None:
                raise
            raise CalibrationError(exc.message, ", ".join(str(p) for p in functional)) from exc
        cfg = cfg.replace(arm=replace(cfg.arm, elbow_axis=tuple(axes["elbow_axis"]),
                                      pronation_axis=tuple(axes["pronation_axis"])))
        cal = replace(calibrate(rec, cfg, pose), joint_axes=axes)  # tilt with the new axes
        for d in axes["details"]:
            state = "used" if d["used"] else f"not used ({d['why_not']})"
            click.echo(f"{Path(d['recording']).name}: {d['joint']} axis in "
                       f"{d['segment_frame']} {np.round(d['axis_in_segment'], 3).tolist()}, "
                       f"{d['angle_from_configured_deg']:.1f} deg from the configured one, "
                       f"one-sigma {d['sd_deg']:.2f} deg: {state}")
    if self_calibrate:
        from dataclasses import replace

        from ..selfcal import estimate_long_axis_mounting
        from ..tracker import survey_field

        # the magnetometers where tracking this recording would use them
        est = estimate_long_axis_mounting(rec, cfg, cal, initial_pose_deg=pose,
                                          field_survey=survey_field(
                                              cfg, cal, [(rec.mag_matrix(), rec.imu_matrix())]))
        cal = replace(est.calibration, self_calibration=est.to_dict())
        for name in ("upper_arm", "forearm"):
            sd = est.sd_deg[name]
            what = (f"{est.long_axis_deg[name]:+.2f} deg (sd {sd:.2f}), applied"
                    if est.determined(name) else
                    "not determined by this movement (left as configured)"
                    if not np.isfinite(sd) else
                    f"{est.long_axis_deg[name]:+.2f} deg (sd {sd:.2f}): too uncertain, "
                    "not applied")
            click.echo(f"{name:9s} rotation about the long axis: {what}")
    if anatomical_from is not None:
        from ..calibration import with_anatomical_offsets
        from ..io.optical_pose import pose_from_optical

        notes: list[str] = []
        ref = pose_from_optical(anatomical_from, float(rec.time_s[0]), cfg.calibration.duration_s,
                                np.asarray(cal.initial_pose_deg), notes)
        for n in notes:
            click.echo(f"armtrack: warning: {anatomical_from}: {n}", err=True)
        cal = with_anatomical_offsets(cal, cfg, ref, str(anatomical_from))
        a = cal.anatomical
        click.echo(f"anatomical frames from {anatomical_from.name}: humerus turned "
                   f"{a['humerus_angle_deg']:.1f} deg, forearm {a['forearm_angle_deg']:.1f} deg "
                   f"(reference pose {', '.join(f'{v:.1f}' for v in ref)} deg)")
    if landmarks_from is not None:
        cal = _with_landmarks(cal, cfg, landmarks_from, elbow_centre_from, markers_path)
    from ..calibration import large_tilt_note

    note = large_tilt_note(cal)
    if note:
        click.echo(f"armtrack: warning: {recording}: {note}", err=True)
    out = output or default_output(recording, ".calib.json")
    write_calibration(out, cal, extra={"armtrack_version": __version__,
                                       "config_source": cfg.source})
    for name in ("upper_arm", "forearm"):
        s = cal.sensor(name)
        click.echo(f"{name:9s} gyro bias {', '.join(f'{v:+.3f}' for v in s.gyro_bias * 57.29578)}"
                   f" deg/s, tilt corrected {s.tilt_correction_deg:.2f} deg, "
                   f"|acc| {s.acc_norm:.3f} m/s^2")
    click.echo(f"wrote {out}")


def _with_landmarks(cal, cfg, static_path: Path, moves: tuple[Path, ...],
                    markers_path: Path | None):
    """The calibration with the static trial's forearm landmarks about the elbow centre."""
    from ..calibration import with_elbow_landmarks
    from ..io.c3d import elbow_centre_from_c3d, load_marker_config

    static, centre, rms, sv = elbow_centre_from_c3d(static_path, moves,
                                                    load_marker_config(markers_path))
    info = {"static": str(static_path), "centre_from": [str(p) for p in moves],
            "centre_residual_mm": rms, "centre_singular_value": sv}
    cal = with_elbow_landmarks(cal, static, centre, cfg.arm.side, info)
    d = cal.elbow_landmarks["centre_from_epicondyles_H_mm"]
    names = ", ".join(p.name for p in moves)
    click.echo(f"elbow centre from {names}: {np.linalg.norm(d):.1f} mm from the epicondyles' "
               f"midpoint ({', '.join(f'{v:+.1f}' for v in d)} mm in H; residual {rms:.1f} mm"
               f", singular value {sv:.2f}); the forearm is reported in the landmark frame")
    return cal
