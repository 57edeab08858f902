"""armtrack: shoulder and elbow joint angles from two wearable inertial sensors.

Notebook use::

    import armtrack
    cfg = armtrack.load_config("configs/default.toml")
    angles = armtrack.track("recording.h5", cfg)      # pandas.DataFrame
    res = armtrack.track_full("recording.h5", cfg)    # TrackResult: + calibration, stats

Heavy modules (Pinocchio, numba) load on first use, not at import.
"""

from __future__ import annotations

__version__ = "0.1.0"

__all__ = ["__version__", "load_config", "track", "track_full", "calibrate", "Recording",
           "SensorData"]


def __getattr__(name: str):
    if name == "load_config":
        from .io.configfile import load_config

        return load_config
    if name in ("track", "track_full", "calibrate"):
        from . import api

        return getattr(api, name)
    if name in ("Recording", "SensorData"):  # in-memory recordings (numpy only)
        from . import recording

        return getattr(recording, name)
    raise AttributeError(f"module 'armtrack' has no attribute {name!r}")


def __dir__() -> list[str]:
    """The lazily loaded names too, so that a notebook's tab completion offers them."""
    return sorted(set(globals()) | set(__all__))
