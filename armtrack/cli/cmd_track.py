"""armtrack track REC.h5 [-c CONFIG.toml] [--calibration CALIB.json] [-o ANGLES.csv]"""

from __future__ import annotations

import time
from pathlib import Path

import click

from ..config import ACCEL_BIAS_MODES, SELF_CALIBRATION_MODES
from ..errors import CalibrationError, UsageError
from .common import (
    OutputFile,
    add_options,
    check_output_file,
    config_option,
    default_output,
    load_config_option,
    parse_still_start,
    pose_options_for,
    progress_bar,
    refuse_overwriting_inputs,
    resolve_pose,
    still_hint,
    still_start_option_for,
)


@click.command()
@click.argument("recording", type=click.Path(dir_okay=False, path_type=Path))
@config_option
@click.option("--calibration", "calibration_path", type=click.Path(dir_okay=False,
              path_type=Path), default=None, metavar="CALIB.json",
              help="Calibration JSON from 'armtrack calibrate' (default: calibrate on this "
                   "recording's own still period).")
@click.option("-o", "--output", type=OutputFile(), default=None, metavar="ANGLES.csv",
              help="Angles CSV to write (default: ./REC.angles.csv); a sidecar JSON is "
                   "written beside it with the .json suffix.")
@add_options(pose_options_for("track"))
@still_start_option_for("track")
@click.option("--engine", type=click.Choice(["compiled", "pinocchio"]), default="compiled",
              show_default=True,
              help="Measurement model: compiled kernel (fast) or Pinocchio per sigma point "
                   "(reference, ~30x slower).")
@click.option("--smooth", is_flag=True,
              help="Offline: a Rauch-Tung-Striebel smoother behind the filter (more "
                   "accurate, ~2x the time, memory still bounded).")
@click.option("--self-calibration", "self_calibration",
              type=click.Choice(SELF_CALIBRATION_MODES), default=None,
              help="Estimate the sensors' rotation about the segments' long axes from the "
                   "recording's first [calibration] self_calibration_s seconds before "
                   "tracking: auto (when calibrating on its own still period), on (also with "
                   "--calibration), off. Default: the config's [calibration] "
                   "self_calibration (auto).")
@click.option("--accel-bias", "accel_bias", type=click.Choice(ACCEL_BIAS_MODES), default=None,
              help="Estimate each arm accelerometer's bias from the recording's rests in "
                   "different orientations (a sphere fit) and use it where they determine "
                   "it: auto, or off. Default: the config's [calibration] accel_bias (auto).")
@click.option("--realign-at-start", "realign", is_flag=True,
              help="With --calibration: turn each arm sensor's mounting tilt so that its "
                   "gravity reading agrees with the measured pose, on the first 0.25 s at rest "
                   "(within the first 5 s with --initial-pose-from OPTICAL.csv, the optical "
                   "pose there; at the first sample with --initial-pose-deg), as orientation "
                   "pipelines align to the optical pose; no rest: the mountings are kept.")
@click.option("--plot", is_flag=True,
              help="Also draw the angles against time into ANGLES.png beside the CSV (as "
                   "'armtrack plot ANGLES.csv' does).")
@click.option("--progress/--no-progress", default=None,
              help="Progress bar (default: only when stderr is a terminal).")
def command(recording: Path, config_path: Path | None, calibration_path: Path | None,
            output: Path | None, initial_pose: str | None, initial_pose_from: Path | None,
            still_start: str | None, engine: str, smooth: bool, self_calibration: str | None,
            accel_bias: str | None, realign: bool, plot: bool, progress: bool | None) -> None:
    """Track shoulder and elbow angles of RECORDING with the unscented Kalman filter.

    Writes the contract's CSV (time_s, five angles in degrees, one-sigma columns
    <angle>_sd_deg, then the ISB humerothoracic angles) and a sidecar JSON (config,
    calibration, version, input identity, run time); with --plot also a figure. The
    recording is read, filtered and written block by block, so memory does not grow with
    its length; the CSV appears (renamed from a temporary file) only when complete.
    """
    from ..io.calibfile import read_calibration
    from ..io.opal import open_recording
    from ..pipeline import dead_magnetometer_note, still_start_of, track_to_files

    t_start = time.perf_counter()
    still_spec = parse_still_start(still_start)
    cfg = load_config_option(config_path)
    from dataclasses import replace

    if self_calibration is not None:
        cfg = cfg.replace(calibration=replace(cfg.calibration, self_calibration=self_calibration))
    if accel_bias is not None:
        cfg = cfg.replace(calibration=replace(cfg.calibration, accel_bias=accel_bias))
    if realign and calibration_path is None:
        raise UsageError("--realign-at-start needs --calibration (a session calibration): "
                         "without it the recording's own still period aligns the tilts")
    if realign and (initial_pose is None and initial_pose_from is None
                    or str(initial_pose_from) == "gravity"):
        raise UsageError("--realign-at-start needs the start pose measured: "
                         "--initial-pose-from OPTICAL.csv (or --initial-pose-deg); the "
                         "sensors' tilts are aligned to it")
    cal = read_calibration(calibration_path) if calibration_path else None
    out = output or default_output(recording, ".angles.csv")
    from ..pipeline import sidecar_path_for

    figure = out.with_suffix(".png") if plot else None
    if figure is not None and figure.resolve() == Path(out).resolve():
        raise UsageError(f"-o {out}: with --plot the figure goes to the same name with .png; "
                         "give the angles a name ending in .csv")
    refuse_overwriting_inputs([out, sidecar_path_for(out), figure],
                              [recording, config_path, calibration_path,
                               None if str(initial_pose_from) == "gravity" else initial_pose_from])
    if figure is not None:
        check_output_file(figure)  # before the work: a figure that cannot be written
    with open_recording(recording, cfg.sensors.upper_arm.label, cfg.sensors.forearm.label,
                        thorax_label=cfg.trunk_label) as stream:
        i0 = still_start_of(stream, cfg, still_spec)
        t_still = float(stream.time_s_block(i0, i0 + 1)[0])
        pose = resolve_pose(cfg, initial_pose, initial_pose_from, t_still, still=cal is None,
                            calibration=cal,
                            first=lambda: stream.block(i0, min(stream.n, i0 + 512)))
        head = stream.block(0, min(stream.n, 16))  # which sensors the file gives a field
        has_mag = [getattr(head, n).mag is not None for n in ("upper_arm", "forearm")]
        try:
            with progress_bar(f"tracking {recording.name}", progress) as cb:
                res = track_to_files(stream, cfg, out, calibration=cal,
                                     calibration_source=str(calibration_path)
                                     if calibration_path else None, initial_pose_deg=pose,
                                     engine=engine, smooth=smooth, progress=cb,
                                     started=t_start, still_start=i0, realign=realign,
                                     realign_pose_at=_optical_pose_at(cfg, initial_pose_from))
        except CalibrationError as exc:
            if still_spec is not None or cal is not None:
                raise
            raise still_hint(exc, stream, cfg) from exc
    if i0:
        back = res.sidecar["stats"]["before_still_period"]
        click.echo(f"still period from {t_still:.2f} s: the {back['samples']} samples before "
                   "it were tracked backwards in time from it")
    for key in ("constant_axes_warning", "still_period_warning"):
        note = res.sidecar["stats"].get(key)
        if note:
            click.echo(f"armtrack: warning: {recording}: {note}", err=True)
    sc = res.sidecar["stats"].get("self_calibration")
    if sc is not None:
        if sc["applied"]:
            rot = ", ".join(f"{k} {v:+.2f} deg" for k, v in sc["applied_deg"].items() if v)
            click.echo(f"mounting self-calibration (first {sc['seconds_used']:.0f} s): "
                       f"rotated about the long axis: {rot}")
        else:
            why = sc.get("why_not") or "no rotation determined to 0.5 deg"
            click.echo(f"mounting self-calibration: not applied ({why})")
    stats = res.sidecar["stats"]
    dead = dead_magnetometer_note(cfg, has_mag, res.calibration)
    if dead:
        click.echo(f"armtrack: warning: {recording}: {dead}", err=True)
    if stats.get("realign"):
        click.echo(realign_line(stats["realign"]))
    line = accel_bias_line(stats.get("accel_bias"))
    if line:
        click.echo(line)
    long_gaps = [g for g in res.sidecar.get("gaps", []) if not g["bridged"]]
    if long_gaps:
        shown = "; ".join(f"{g['sensor']} {g['start_s']:.2f}-{g['end_s']:.2f} s"
                          for g in long_gaps[:3]) + ("; ..." if len(long_gaps) > 3 else "")
        click.echo(f"armtrack: warning: {recording}: {len(long_gaps)} gap(s) in the readings "
                   f"({shown}; all in the sidecar's gaps): the angles there are predicted, "
                   "not measured (their _sd_deg columns grow through a gap), and the filter "
                   f"restarted after {stats.get('gap_restarts', 0)} of them", err=True)
    if stats.get("magnetometer_field_inhomogeneous"):
        f = cfg.filter
        if stats.get("magnetometer_field_verdict") == "dip":
            up, fore = (float("nan") if v is None else v
                        for v in stats["magnetometer_dip_change_deg"])
            click.echo(f"magnetometers not used: the angle between the field and gravity "
                       f"differs from the still period's by {up:+.1f} deg (upper arm) and "
                       f"{fore:+.1f} deg (forearm) when the arm is at rest (limit [filter] "
                       f"mag_dip_tolerance_deg = {f.mag_dip_tolerance_deg:g}): the field "
                       "turns from place to place")
        else:
            up, fore = stats["magnetometer_disturbed_fraction"]
            click.echo(f"magnetometers not used: {100 * up:.0f} % of the upper arm's and "
                       f"{100 * fore:.0f} % of the forearm's readings differ from the still "
                       f"period's field magnitude by more than {100 * f.mag_norm_tolerance:g} % "
                       f"(limit [filter] mag_disturbed_max_fraction = "
                       f"{f.mag_disturbed_max_fraction:g}): the field is not the same everywhere")
    elapsed = time.perf_counter() - t_start
    dur = res.duration_s
    click.echo(f"tracked {res.n_samples} samples ({dur:.1f} s) in {elapsed:.2f} s "
               f"({_speed(dur / max(elapsed, 1e-9))} real time); wrote {out}")
    if figure is not None:
        from .cmd_plot import draw

        draw(out, figure, named=False)
        click.echo(f"wrote {figure}")


def _optical_pose_at(cfg, initial_pose_from: Path | None):
    """pose_at(t) for the re-alignment, or None when the start pose is not an optical CSV."""
    if initial_pose_from is None or str(initial_pose_from) == "gravity":
        return None
    from ..io.optical_pose import optical_pose_at

    return optical_pose_at(initial_pose_from, cfg.calibration.initial_pose_deg)


def realign_line(r: dict) -> str:
    """The line ``track --realign-at-start`` prints: each sensor's tilt turn, or why not."""
    if r["start_s"] is None:
        return f"mountings not re-aligned: {r['why_not']}"
    turns = ", ".join(f"{what} {r[name]['turn_deg']:.2f} deg" if r[name]["applied"]
                      else f"{what} kept ({r['why_not']})" for name, what in
                      (("upper_arm", "upper arm"), ("forearm", "forearm")))
    return (f"mountings re-aligned on {r['start_s']:.2f}-{r['start_s'] + r['window_s']:.2f} s "
            f"(at rest): turned {turns}")


def accel_bias_line(ab: dict | None) -> str | None:
    """The one line ``track`` prints about the accelerometer-bias sphere fit (None: nothing
    to say: off, or given by the calibration)."""
    if not ab or not ab.get("estimated"):
        return None
    parts = []
    for name, what in (("upper_arm", "upper arm"), ("forearm", "forearm")):
        f = ab[name]
        if f["applied"]:
            b = ", ".join(f"{v:+.3f}" for v in f["bias_m_s2"])
            parts.append(f"{what} ({b}) m/s^2 ± {max(f['sd_m_s2']):.3f} from {f['rests']} rests, "
                         f"mounting turned {f['mounting_turned_deg']:.2f} deg")
        else:
            parts.append(f"{what} not estimated ({f['reason']})")
    return "accelerometer bias: " + "; ".join(parts)


def _speed(factor: float) -> str:
    """A real-time factor as people read it: 281x, 3.2x, 0.4x (never "0x")."""
    return f"{factor:.0f}x" if factor >= 10 else f"{factor:.1f}x" if factor >= 0.1 else \
        f"{factor:.2g}x"

