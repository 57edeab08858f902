"""armtrack simulate MOTION -o STEM: a synthetic recording with known truth.

Writes STEM.h5 (Opal v5), STEM.truth.csv, STEM.optical.csv, STEM.toml (the nominal config to
give ``armtrack track``) and STEM.sim.json (parameters, seed, perturbations drawn).
"""

from __future__ import annotations

from pathlib import Path

import click

from ..errors import UsageError
from .common import config_option, load_config_option, parse_pose, refuse_overwriting_inputs

_MOTIONS = ("planar", "touch-nose", "doorknob", "daily", "still")  # = simulate.MOTIONS
# CLI option -> motion parameter name
_MOTION_OPTIONS = {"--duration-s": "duration_s", "--amplitude-deg": "amplitude_deg",
                   "--speed-dps": "speed_dps", "--repetitions": "repetitions",
                   "--joint": "joint"}


@click.command(context_settings={"help_option_names": ["-h", "--help"]})
@click.argument("motion", metavar="MOTION")
@click.option("-o", "--output", "out_stem", required=True, metavar="STEM",
              help="Output stem: writes STEM.h5, STEM.truth.csv, STEM.optical.csv, STEM.toml "
                   "and STEM.sim.json (a trailing .h5 is dropped).")
@config_option
@click.option("--side", type=click.Choice(["right", "left"]), default=None,
              help="Arm side of the built-in config (without -c; default right).")
@click.option("--fs", type=float, default=128.0, show_default=True, help="IMU sample rate, Hz.")
@click.option("--seed", type=int, default=0, show_default=True,
              help="Random seed: the same seed gives bit-identical files.")
@click.option("--duration-s", type=float, default=None,
              help="daily, still: total length, s (default 60 and 10).")
@click.option("--amplitude-deg", type=float, default=None,
              help="planar: excursion of the moving angle, deg (default per joint: flexion 90, "
                   "abduction 80, rotation 80, elbow 120, pronation 120; rotation and "
                   "pronation swing +-A/2 about neutral).")
@click.option("--speed-dps", type=float, default=None,
              help="planar, touch-nose, doorknob: average speed of the moving (fastest) "
                   "angle over each movement, deg/s (default 180 planar, 120 tasks).")
@click.option("--repetitions", type=int, default=None,
              help="planar, touch-nose, doorknob: repetitions (default 3 planar, 5 tasks).")
@click.option("--joint", default=None, metavar="NAME",
              help="planar: only this angle (shoulder_flexion, shoulder_abduction, "
                   "shoulder_rotation, elbow_flexion, forearm_pronation or flexion, abduction, "
                   "rotation, elbow, pronation); default: all five in turn.")
@click.option("--still-s", type=float, default=None,
              help="Still period at the start, s (default: the config's calibration "
                   "duration_s, 3 s).")
@click.option("--initial-pose-deg", "initial_pose", default=None, metavar="A,B,C,D,E",
              help="Pose of the still period, five angles in contract order, deg (default: "
                   "the config's initial_pose_deg, zero pose).")
@click.option("--realistic", is_flag=True,
              help="Realistic sensors: 0.5 deg/s gyro bias + 0.01 deg/s/sqrt(s) walk, 0.05 "
                   "m/s^2 accelerometer bias, +-3 deg mounting, +-5 % lengths, +-1 cm "
                   "positions, soft tissue. The options below override single values.")
@click.option("--gyro-noise-var", type=float, default=None,
              help="Gyro white noise variance, (rad/s)^2 (default 0.001, the paper's).")
@click.option("--accel-noise-var", type=float, default=None,
              help="Accelerometer white noise variance, (m/s^2)^2 (default 0.01).")
@click.option("--gyro-bias-dps", type=float, default=None,
              help="Constant gyro bias, uniform in +-this per axis, deg/s (default 0).")
@click.option("--bias-walk", type=float, default=None,
              help="Gyro bias random walk, deg/s/sqrt(s) (default 0).")
@click.option("--accel-bias", type=float, default=None,
              help="Constant accelerometer bias, uniform in +-this per axis, m/s^2 (default 0).")
@click.option("--mounting-error-deg", type=float, default=None,
              help="Sensor mounting error, uniform in +-this about each sensor axis, deg; the "
                   "written config keeps the nominal mounting (default 0).")
@click.option("--length-error", type=float, default=None,
              help="Segment length error, uniform in +-this fraction (default 0).")
@click.option("--position-error-m", type=float, default=None,
              help="Sensor position error, uniform in +-this per coordinate, m (default 0).")
@click.option("--shoulder-shift-cm", type=float, default=None,
              help="The shoulder centre rises (and moves a little forward) with arm "
                   "elevation by up to this much at 180 deg, cm (default 0: fixed).")
@click.option("--soft-tissue/--no-soft-tissue", default=None,
              help="Soft-tissue wobble of the sensors on their segments (default off; on "
                   "with --realistic).")
@click.option("--no-noise", is_flag=True, help="No white noise (gyro, accelerometer, "
                                               "magnetometer).")
@click.option("--optical-fs", type=float, default=60.0, show_default=True,
              help="Optical reference rate, Hz.")
@click.option("--optical-noise-deg", type=float, default=0.3, show_default=True,
              help="Optical angle white noise sd, deg.")
@click.option("--no-optical-gaps", is_flag=True, help="No occlusion gaps in the optical CSV.")
@click.option("--no-sternum", is_flag=True, help="Leave out the still sternum sensor.")
@click.option("--no-mag", is_flag=True, help="Leave out the magnetometer data (smaller file).")
def command(motion: str, out_stem: str, config_path: Path | None, side: str | None, fs: float,
            seed: int, duration_s: float | None, amplitude_deg: float | None,
            speed_dps: float | None, repetitions: int | None, joint: str | None,
            still_s: float | None, initial_pose: str | None, realistic: bool,
            gyro_noise_var: float | None, accel_noise_var: float | None,
            gyro_bias_dps: float | None, bias_walk: float | None, accel_bias: float | None,
            mounting_error_deg: float | None, length_error: float | None,
            position_error_m: float | None, shoulder_shift_cm: float | None,
            soft_tissue: bool | None, no_noise: bool,
            optical_fs: float, optical_noise_deg: float, no_optical_gaps: bool,
            no_sternum: bool, no_mag: bool) -> None:
    """Simulate a recording of MOTION with known truth.

    MOTION: planar (each angle in turn, or --joint), touch-nose, doorknob (reach, turn the
    knob, pull), daily (band-limited random motion with rests, --duration-s) or still.
    Every motion starts with a still period in the initial pose. Writes STEM.h5 (Opal v5),
    STEM.truth.csv, STEM.optical.csv (60 Hz, with occlusion gaps), STEM.toml (the nominal
    config for 'armtrack track') and STEM.sim.json (parameters, seed, perturbations).
    """
    from ..config import default_config
    from ..simulate import MOTION_PARAMS, SensorErrors, SoftTissue, simulate, write_simulation

    if motion not in _MOTIONS:
        raise UsageError(f"unknown motion {motion!r}; expected one of {', '.join(_MOTIONS)}")
    given = {"--duration-s": duration_s, "--amplitude-deg": amplitude_deg,
             "--speed-dps": speed_dps, "--repetitions": repetitions, "--joint": joint}
    accepted = MOTION_PARAMS[motion]
    params = {}
    for opt, value in given.items():
        if value is None:
            continue
        if _MOTION_OPTIONS[opt] not in accepted:
            takes = [o for o, p in _MOTION_OPTIONS.items() if p in accepted]
            raise UsageError(f"{opt} does not apply to motion '{motion}' (it takes "
                             f"{', '.join(takes) or 'no motion options'})")
        params[_MOTION_OPTIONS[opt]] = value

    if config_path is not None:
        from ..simulate import output_paths

        refuse_overwriting_inputs(output_paths(out_stem).values(), [config_path])
        cfg = load_config_option(config_path)
        if side is not None and side != cfg.arm.side:
            raise UsageError(f"--side {side} contradicts the config {config_path} "
                             f"(arm.side = {cfg.arm.side}); drop one of them")
    else:
        cfg = default_config(side or "right")

    if no_noise and (gyro_noise_var is not None or accel_noise_var is not None):
        raise UsageError("--no-noise contradicts --gyro-noise-var/--accel-noise-var; drop one")
    errors = SensorErrors.realistic() if realistic else SensorErrors()
    changes = {"gyro_noise_var": gyro_noise_var, "accel_noise_var": accel_noise_var,
               "gyro_bias_dps": gyro_bias_dps, "gyro_bias_walk": bias_walk,
               "accel_bias": accel_bias, "mounting_error_deg": mounting_error_deg,
               "length_error": length_error, "position_error_m": position_error_m,
               "shoulder_shift_m": (None if shoulder_shift_cm is None
                                    else shoulder_shift_cm / 100.0)}
    if shoulder_shift_cm is not None and not 0.0 <= shoulder_shift_cm <= 10.0:
        raise UsageError(f"--shoulder-shift-cm must be between 0 and 10 cm, got "
                         f"{shoulder_shift_cm:g}")
    changes = {k: v for k, v in changes.items() if v is not None}
    if no_noise:
        changes.update(gyro_noise_var=0.0, accel_noise_var=0.0, mag_noise_ut=0.0)
    if soft_tissue is not None:
        changes["soft_tissue"] = SoftTissue() if soft_tissue else None
    errors = errors.replace(**changes)  # validates (UsageError naming the value)

    pose = parse_pose(initial_pose) if initial_pose is not None else None
    if pose is None and config_path is not None:  # the config's pose: name the file
        from ..errors import ConfigError
        from ..errors import UsageError as _Usage
        from ..simulate.motions import check_pose_deg

        try:
            check_pose_deg(cfg.calibration.initial_pose_deg)
        except _Usage as exc:
            raise ConfigError(f"[calibration] initial_pose_deg: {exc.message}; give a pose "
                              "inside the range, or --initial-pose-deg", config_path) from None
    sim = simulate(motion, cfg, fs=fs, seed=seed, errors=errors, still_s=still_s,
                   initial_pose_deg=pose, **params)
    paths = write_simulation(sim, out_stem, optical_fs=optical_fs,
                             optical_noise_deg=optical_noise_deg,
                             optical_gaps=None if no_optical_gaps else "auto",
                             sternum=not no_sternum, magnetometer=not no_mag)
    stem = str(paths["recording"])[: -len(".h5")]
    click.echo(f"wrote {stem}.{{h5,truth.csv,optical.csv,toml,sim.json}}: {motion}, "
               f"{cfg.arm.side} arm, {sim.duration_s:.1f} s at {sim.fs:g} Hz ({len(sim)} "
               f"samples), seed {seed}, {_describe(errors)}")


def _describe(errors) -> str:
    parts = []
    if errors.gyro_noise_var or errors.accel_noise_var:
        parts.append("noise")
    if errors.gyro_bias_dps or errors.gyro_bias_walk:
        parts.append("gyro bias")
    if errors.accel_bias:
        parts.append("accel bias")
    if not errors.geometry_is_nominal:
        parts.append("geometry errors")
    if errors.soft_tissue is not None:
        parts.append("soft tissue")
    return "errors: " + (", ".join(parts) if parts else "none")
