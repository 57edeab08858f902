"""The project's exception types.

Every error a user can cause (bad file, bad config, bad option) is an
:class:`ArmtrackError`. Its message is one line: what was found, what was
expected, how to fix it. The CLI turns it into that line on stderr and exit
code 2 (see ``armtrack.cli.abort``); library users catch it like any exception.
"""

from __future__ import annotations


class ArmtrackWarning(UserWarning):
    """What the Python API says where the CLI prints ``armtrack: warning: ...`` (a still
    period far from the assumed pose, angles predicted through missing readings)."""


class ArmtrackError(Exception):
    """Base class of all errors caused by input (exit code 2 in the CLI)."""

    exit_code = 2

    def __init__(self, message: str, path: str | None = None):
        self.path = str(path) if path is not None else None
        self.message = message
        super().__init__(f"{self.path}: {message}" if self.path else message)


class ConfigError(ArmtrackError):
    """A configuration file or value is wrong (unknown key, wrong type, impossible value)."""


class InputError(ArmtrackError):
    """A recording or CSV cannot be used (missing, truncated, NaN, wrong units...)."""


class OtherArmError(InputError):
    """The recording's sensors carry the other arm's built-in labels: the config is for
    the wrong arm (the message names the config to use)."""


class CalibrationError(ArmtrackError):
    """The still period is not still, too short, or otherwise unusable for calibration."""


class UsageError(ArmtrackError):
    """Options that do not fit together."""


class OutputError(ArmtrackError):
    """An output cannot be written (its folder is a file, no permission, disk full)."""


def signal_cause(exc: BaseException) -> BaseException | None:
    """The KeyboardInterrupt or SystemExit at the root of a chain of wrapped exceptions, or
    None. A signal's exception raised while a compiled (numba) function ran comes out as
    ``SystemError(... returned a result with an exception set)``, several deep."""
    seen = 0
    e: BaseException | None = exc
    while e is not None and seen < 50:
        if isinstance(e, (SystemExit, KeyboardInterrupt)):
            return e
        e = e.__cause__ or e.__context__
        seen += 1
    return None
