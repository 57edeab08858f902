"""The ``armtrack simulate`` option of each Python parameter that has one, so that a range
error reads right from the command line and from Python: "--fs (fs) must be ..."."""

from __future__ import annotations

CLI_OPTIONS = {
    "fs": "--fs", "seed": "--seed", "still_s": "--still-s", "duration_s": "--duration-s",
    "amplitude_deg": "--amplitude-deg", "speed_dps": "--speed-dps",
    "repetitions": "--repetitions",
    "gyro_noise_var": "--gyro-noise-var", "accel_noise_var": "--accel-noise-var",
    "gyro_bias_dps": "--gyro-bias-dps", "gyro_bias_walk": "--bias-walk",
    "accel_bias": "--accel-bias", "mounting_error_deg": "--mounting-error-deg",
    "length_error": "--length-error", "position_error_m": "--position-error-m",
}


def named(param: str) -> str:
    """``"--fs (fs)"`` for a parameter with a command-line option, else ``param``."""
    option = CLI_OPTIONS.get(param)
    return f"{option} ({param})" if option else param
