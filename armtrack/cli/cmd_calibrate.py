"""armtrack calibrate REC.h5 [-c CONFIG] [-o CALIB.json]"""

from __future__ import annotations

from pathlib import Path

import click
import numpy as np

from .. import __version__
from .common import (
    add_options,
    config_option,
    default_output,
    load_config_option,
    pose_options,
    resolve_pose,
)


@click.command()
@click.argument("recording", type=click.Path(dir_okay=False, path_type=Path))
@config_option
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Calibration JSON to write (default: ./REC.calib.json).")
@add_options(pose_options)
@click.option("--self-calibrate", is_flag=True,
              help="Also estimate each sensor's rotation about its segment's long axis from "
                   "the movement that follows the still period (30 s of ordinary movement; "
                   "the upper-arm sensor needs upper-arm movement, the forearm sensor elbow "
                   "flexion). Reports each estimate and its one-sigma; applies those "
                   "determined to 0.5 deg.")
def command(recording: Path, config_path: Path | None, output: Path | None,
            initial_pose: str | None, initial_pose_from: Path | None,
            self_calibrate: bool) -> None:
    """Estimate gyro biases and mounting tilt from the still period at the start of RECORDING.

    The still period is [calibration] duration_s seconds (default 3) in the initial pose.
    A still pose cannot tell a sensor's rotation about the vertical (with the arm hanging,
    its rotation about the segment's long axis): that part of the mounting stays as
    configured. Exit 2 if the period is not still.
    """
    from ..calibration import calibrate
    from ..io.calibfile import write_calibration
    from ..io.opal import read_recording

    cfg = load_config_option(config_path)
    rec = read_recording(recording, cfg.sensors.upper_arm.label, cfg.sensors.forearm.label)
    pose = resolve_pose(cfg, initial_pose, initial_pose_from, float(rec.time_s[0]))
    cal = calibrate(rec, cfg, pose)
    if self_calibrate:
        from dataclasses import replace

        from ..selfcal import estimate_long_axis_mounting

        est = estimate_long_axis_mounting(rec, cfg, cal, initial_pose_deg=pose)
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
    out = output or default_output(recording, ".calib.json")
    write_calibration(out, cal, extra={"armtrack_version": __version__,
                                       "config_source": cfg.source})
    for name in ("upper_arm", "forearm"):
        s = cal.sensor(name)
        click.echo(f"{name:9s} gyro bias {', '.join(f'{v:+.3f}' for v in s.gyro_bias * 57.29578)}"
                   f" deg/s, tilt corrected {s.tilt_correction_deg:.2f} deg, "
                   f"|acc| {s.acc_norm:.3f} m/s^2")
    click.echo(f"wrote {out}")
