"""``armtrack optical MARKERS.c3d -o OPTICAL.csv``: joint angles from optical markers."""

from __future__ import annotations

from pathlib import Path

import click
import numpy as np

from ..errors import UsageError
from .common import OutputFile, refuse_overwriting_inputs

_FILE = click.Path(path_type=Path)  # existence is checked by the readers (one-line errors)


@click.command(context_settings={"help_option_names": ["-h", "--help"]})
@click.argument("c3d_path", type=_FILE, metavar="MARKERS.c3d")
@click.option("-o", "--output", "output", required=True, type=OutputFile(),
              metavar="OPTICAL.csv",
              help="The optical reference CSV to write (atomically).")
@click.option("--markers", "markers_path", type=_FILE, default=None, metavar="CONFIG.toml",
              help="Marker labels: [markers] role = \"label\" (IJ, C7, PX, T8, GHJC, EL, EM, "
                   "US, RS) and [clusters] thorax/upper_arm/forearm = [3+ labels] (default: "
                   "the labels of the real-arm-dot files).")
@click.option("--side", type=click.Choice(["right", "left"]), default=None,
              help="The arm the landmarks belong to [default: --sync-config's arm.side, "
                   "else right].")
@click.option("--start-s", type=float, default=None, metavar="S",
              help="Seconds added to the frame times (frame i at i/rate + S): the optical "
                   "start on the recording's clock (time_s of REC.h5) [default: 0].")
@click.option("--sync-to", "sync_to", type=_FILE, default=None, metavar="REC.h5",
              help="Estimate --start-s: the start that best lines up the upper-arm and "
                   "forearm clusters' angular speed with the two arm gyroscopes' in REC.h5.")
@click.option("--sync-config", "sync_config", type=_FILE, default=None, metavar="CONFIG.toml",
              help="armtrack config whose [sensors] labels name REC.h5's arm sensors "
                   "(default: the built-in labels for --side).")
@click.option("--repair-from", "repair_from", type=_FILE, default=None, metavar="STATIC.c3d",
              help="Repair landmarks that slipped against their marker cluster, using this "
                   "static trial (the N-pose) as the rigid reference.")
@click.option("--repair-threshold-mm", type=click.FloatRange(min=0.0, min_open=True),
              default=None, metavar="MM",
              help="A landmark farther than this from its cluster fit is repaired "
                   "[default: 1.5; needs --repair-from].")
def command(c3d_path: Path, output: Path, markers_path: Path | None, side: str,
            start_s: float | None, sync_to: Path | None, sync_config: Path | None,
            repair_from: Path | None, repair_threshold_mm: float | None) -> None:
    """Contract joint angles from a C3D file's landmarks (MARKERS.c3d) to OPTICAL.csv.

    Thorax from IJ, C7, PX, T8 (ISB); humerus from GHJC and the epicondyles; forearm from
    the epicondyles and the styloids, with ISB's forearm zero (palm forward). One row per C3D
    frame: time_s, the five angles (empty where a landmark is missing), elbow_carrying_deg,
    the ISB humerothoracic angles (plane_of_elevation_deg, humeral_elevation_deg,
    humeral_axial_rotation_deg), omc_frame and, with --repair-from, landmarks_repaired. See
    docs/real-data.md.
    """
    from ..angles import humerothoracic_columns
    from ..io.c3d import load_marker_config, optical_from_c3d
    from ..io.csvfiles import write_optical_csv

    if start_s is not None and sync_to is not None:
        raise UsageError("give either --start-s or --sync-to, not both")
    if sync_config is not None and sync_to is None:
        raise UsageError("--sync-config needs --sync-to REC.h5")
    if start_s is not None and not np.isfinite(start_s):
        raise UsageError(f"--start-s must be a finite number of seconds, got {start_s!r}")
    if repair_threshold_mm is not None and repair_from is None:
        raise UsageError("--repair-threshold-mm needs --repair-from STATIC.c3d")
    refuse_overwriting_inputs([output],
                              [c3d_path, markers_path, repair_from, sync_to, sync_config])
    cfg = load_marker_config(markers_path)
    if sync_config is not None:  # the recording's config names the arm
        from ..io.configfile import load_config

        conf_side = load_config(sync_config).arm.side
        if side is not None and side != conf_side:
            raise UsageError(f"--side {side} contradicts --sync-config {sync_config} "
                             f"(arm.side = {conf_side}); drop one of them")
        side = conf_side
    side = side or "right"
    if sync_to is not None:
        start_s = _synced_start(c3d_path, cfg, sync_to, sync_config, side)
    res = optical_from_c3d(c3d_path, side=side, config=cfg, start_s=start_s or 0.0,
                           repair_from=repair_from, threshold_mm=repair_threshold_mm)
    a = res.angles
    extra: dict[str, np.ndarray] = {"elbow_carrying_deg": a.carrying_deg,
                                    **humerothoracic_columns(a.angles_deg),
                                    "omc_frame": res.frames}
    if repair_from is not None:
        extra["landmarks_repaired"] = a.repaired
    write_optical_csv(output, res.time_s, a.angles_deg, extra)
    n = res.frames.size
    gaps = int(n - a.valid.sum())
    click.echo(f"{n} frames at {res.rate:g} Hz, time_s {res.time_s[0]:.6f}-{res.time_s[-1]:.6f}"
               f"; {gaps} gap frame(s) ({100.0 * gaps / n:.1f} %) left empty")
    if repair_from is not None:
        click.echo(f"landmarks repaired in {int((a.repaired > 0).sum())} frame(s) "
                   f"({int(a.repaired.sum())} landmark samples)")
    click.echo(f"wrote {output}")


def _synced_start(c3d_path: Path, markers, rec_path: Path, config_path: Path | None,
                  side: str) -> float:
    """--start-s from the clusters' and the gyroscopes' angular speed (armtrack.sync)."""
    from ..config import default_config
    from ..errors import InputError
    from ..io.c3d import arm_cluster_speed
    from ..io.configfile import load_config
    from ..io.opal import read_recording
    from ..sync import MIN_SYNC_R, estimate_start_s

    conf = load_config(config_path) if config_path is not None else default_config(side)
    rec = read_recording(rec_path, conf.sensors.upper_arm.label, conf.sensors.forearm.label)
    opt, rate = arm_cluster_speed(c3d_path, markers)
    imu = np.linalg.norm(rec.upper_arm.gyro, axis=1) + np.linalg.norm(rec.forearm.gyro, axis=1)
    try:
        est = estimate_start_s(opt, rate, rec.time_s, imu)
    except ValueError as exc:
        raise InputError(f"cannot line it up with {rec_path}: {exc}; is it the same trial?",
                         c3d_path) from None
    if not est.r >= MIN_SYNC_R:
        raise InputError(
            f"the upper-arm and forearm clusters' angular speed agrees with the gyroscopes "
            f"of {rec_path} at best with r = {est.r:.2f} (at --start-s {est.start_s:.4f}), "
            f"below {MIN_SYNC_R}: too little movement, another trial, or other clusters "
            "(--markers [clusters]); give --start-s instead", c3d_path)
    click.echo(f"optical start on {rec_path.name}'s clock: --start-s {est.start_s:.6f} "
               f"(angular speed of the clusters against the gyroscopes: r = {est.r:.3f} over "
               f"{est.overlap_s:.1f} s)")
    return est.start_s
