"""armtrack track REC.h5 [-c CONFIG] [--calibration CALIB.json] [-o ANGLES.csv]"""

from __future__ import annotations

import platform
import sys
import time
from pathlib import Path

import click

from .. import __version__
from .common import (
    add_options,
    config_option,
    default_output,
    load_config_option,
    pose_options,
    progress_bar,
    resolve_pose,
)


@click.command()
@click.argument("recording", type=click.Path(dir_okay=False, path_type=Path))
@config_option
@click.option("--calibration", "calibration_path", type=click.Path(dir_okay=False,
              path_type=Path), default=None,
              help="Calibration JSON from 'armtrack calibrate' (default: calibrate on this "
                   "recording's own still period).")
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Angles CSV to write (default: ./REC.angles.csv); a sidecar JSON is "
                   "written beside it with the .json suffix.")
@add_options(pose_options)
@click.option("--engine", type=click.Choice(["compiled", "pinocchio"]), default="compiled",
              show_default=True,
              help="Measurement model: compiled kernel (fast) or Pinocchio per sigma point "
                   "(reference, ~30x slower).")
@click.option("--progress/--no-progress", default=None,
              help="Progress bar (default: only when stderr is a terminal).")
def command(recording: Path, config_path: Path | None, calibration_path: Path | None,
            output: Path | None, initial_pose: str | None, initial_pose_from: Path | None,
            engine: str, progress: bool | None) -> None:
    """Track shoulder and elbow angles of RECORDING with the unscented Kalman filter.

    Writes the contract's CSV (time_s, five angles in degrees, one-sigma columns
    <angle>_sd_deg) and a sidecar JSON (config, calibration, version, input identity,
    run time).
    """
    from ..io.atomic import write_json
    from ..io.calibfile import read_calibration
    from ..io.csvfiles import write_angles_csv
    from ..io.opal import read_recording
    from ..tracker import track_recording

    t_start = time.perf_counter()
    cfg = load_config_option(config_path)
    cal = read_calibration(calibration_path) if calibration_path else None
    rec = read_recording(recording, cfg.sensors.upper_arm.label, cfg.sensors.forearm.label)
    pose = resolve_pose(cfg, initial_pose, initial_pose_from, float(rec.time_s[0]))
    with progress_bar(f"tracking {recording.name}", progress) as cb:
        res = track_recording(rec, cfg, cal, initial_pose_deg=pose, engine=engine,
                              progress=cb)
    out = output or default_output(recording, ".angles.csv")
    elapsed = time.perf_counter() - t_start
    sidecar = {
        "armtrack_version": __version__,
        "command": "track",
        "input": rec.identity,
        "config_source": cfg.source,
        "config": cfg.to_dict(),
        "calibration": res.calibration.to_dict(),
        "calibration_source": str(calibration_path) if calibration_path else "own still period",
        "initial_pose_deg": [float(v) for v in (pose if pose is not None
                                                else res.calibration.initial_pose_deg)],
        "gaps": [g.__dict__ for g in rec.gaps],
        "stats": res.stats,
        "run_time_s": elapsed,
        "python": platform.python_version(),
        "argv": sys.argv,
    }
    write_angles_csv(out, res.time_s, res.angles_deg, res.sd_deg)
    write_json(out.with_suffix(".json"), sidecar)
    dur = len(rec) * rec.dt
    click.echo(f"tracked {len(rec)} samples ({dur:.1f} s) in {elapsed:.2f} s "
               f"({dur / max(elapsed, 1e-9):.0f}x real time); wrote {out}")
