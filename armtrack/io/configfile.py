"""TOML configuration files: read them into :class:`armtrack.config.Config`, write them back.

The schema and the validation live in :mod:`armtrack.config`; this module only deals with
the file (missing, unreadable, not UTF-8, TOML syntax) and with writing a config as TOML
text (for sidecar files next to outputs, so a result can be reproduced).
"""

from __future__ import annotations

import json
import math
import os
import re
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..config import SIDED_KEYS as _SIDED_KEYS
from ..config import Config, config_from_dict, default_config
from ..config import _as_floats as _as_float
from ..config import _get_key as _get
from ..errors import ConfigError


def load_config(path: str | os.PathLike | None = None) -> Config:
    """The configuration in the TOML file ``path`` merged over the defaults; None: defaults.

    Raises :class:`ConfigError` naming the file: missing, unreadable, not UTF-8, a TOML
    syntax error (with its line and column), or a bad key or value (with its key path).
    """
    if path is None:
        return default_config("right")
    if not isinstance(path, (str, os.PathLike)):
        raise ConfigError(f"load_config takes the path of a TOML file (str or pathlib.Path) or "
                          f"None, got {type(path).__name__}; for a dict of values use "
                          f"armtrack.config.config_from_dict", "<argument>")
    table = read_config_table(path)
    cfg = config_from_dict(table, source=str(Path(path)))
    _other_sides_defaults(table, Path(path))
    return cfg


def read_config_table(path: str | os.PathLike,
                      example: str = "configs/default.toml") -> dict[str, Any]:
    """The TOML file ``path`` as a nested dict, not validated; file problems (missing,
    unreadable, not UTF-8, TOML syntax) raise :class:`ConfigError` naming the file (and
    ``example``, where the format is shown, for a syntax error)."""
    p = Path(path)
    if not p.exists():
        raise ConfigError("config file not found; expected a TOML file: check the path", p)
    if p.is_dir():
        raise ConfigError("is a directory, expected a TOML config file", p)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        reason = " ".join(str(exc).split())
        raise ConfigError(f"cannot read the config file ({reason}); check its permissions",
                          p) from exc
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"not UTF-8 text (bad byte at offset {exc.start}); expected a TOML "
                          "file saved as UTF-8", p) from exc
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        reason = " ".join(str(exc).split())
        raise ConfigError(f"TOML syntax error: {reason}; fix the file (see {example} for "
                          "the format)", p) from exc


def _deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = value
    return out


def load_config_layers(paths: Sequence[str | os.PathLike]) -> Config:
    """Several TOML files merged in order over the defaults: a key in a later file wins.

    Used by ``armtrack batch``: the study's ``-c`` config, then a recording's own
    ``NAME.toml`` (for example only ``[arm]`` lengths of that subject). Each file is first
    validated on its own, so an error names the file that holds the bad key; the merged
    config's ``source`` is the files joined by " + ". No files: the defaults.
    """
    if not paths:
        return default_config("right")
    merged: dict[str, Any] = {}
    given: dict[tuple[str, ...], Path] = {}  # side-dependent key -> the file that gave it
    for path in paths:
        table = read_config_table(path)
        config_from_dict(table, source=str(Path(path)))
        _other_sides_defaults(table, Path(path))
        _other_side_keys(merged, table, given, Path(path))
        for key in _SIDED_KEYS:
            if _get(table, key) is not None:
                given[key] = Path(path)
        merged = _deep_merge(merged, table)
    return config_from_dict(merged, source=" + ".join(str(Path(p)) for p in paths))


def _side(table: dict[str, Any]) -> str | None:
    arm = table.get("arm")
    return arm.get("side") if isinstance(arm, dict) else None


def _other_side_keys(merged: dict[str, Any], table: dict[str, Any],
                     given: dict[tuple[str, ...], Path], path: Path) -> None:
    """A layer that changes [arm] side: the earlier layers' side-dependent keys that spell out
    the earlier side's defaults (a copy of configs/default.toml) are dropped from ``merged``,
    so that the new side's defaults apply; one with another value, which the layer does not
    give again, is an error (it was meant for the other arm)."""
    from ..config import default_dict

    old, new = _side(merged) or "right", _side(table)
    if not merged or new is None or new == old:
        return
    defaults = default_dict(old)
    for key in _SIDED_KEYS:
        value = _get(merged, key)
        if value is None or _get(table, key) is not None:
            continue
        if value == _get(defaults, key):
            parent = merged
            for k in key[:-1]:
                parent[k] = parent = dict(parent[k])
            del parent[key[-1]]
        elif key[-1] != "label":  # a label (or sensor id) does not depend on the side
            name = ".".join(key)
            raise ConfigError(f"sets [arm] side = \"{new}\", but '{name}' in {given[key]} is "
                              f"for the {old} arm; give '{name}' for the {new} arm here too, "
                              f"or leave it out of {given[key]}", path)


def _other_sides_defaults(table: dict[str, Any], path: Path) -> None:
    """A file that sets [arm] side and spells out one of the OTHER arm's built-in geometry
    values (a copy of configs/default.toml with only the side changed) is an error: those
    values are the mirror of what this arm needs, and the labels alone would not catch it
    once renamed."""
    from ..config import default_dict

    side = _side(table)
    if side not in ("right", "left"):
        return
    other = "left" if side == "right" else "right"
    mine, theirs = default_dict(side), default_dict(other)
    for key in _SIDED_KEYS:
        if key[-1] == "label" or key[1].startswith("anatomical"):
            continue
        value = _get(table, key)
        if value is None or _get(mine, key) == _get(theirs, key):
            continue
        if _as_float(value) == _as_float(_get(theirs, key)):
            name = ".".join(key)
            raise ConfigError(
                f"sets [arm] side = \"{side}\", but '{name}' = {value} is the {other} arm's "
                f"built-in value; the {side} arm's is {_get(mine, key)} (configs/"
                f"{'left' if side == 'left' else 'default'}.toml): leave the key out to take "
                f"it, or give the {side} arm's own value", path)


_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


def _key(name: str) -> str:
    return name if _BARE_KEY.fullmatch(name) else json.dumps(name)


def toml_value(v: Any) -> str:
    """A TOML literal for a str, bool, int, float or (nested) list of them."""
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):  # numpy scalars too (their repr is not TOML)
        v = float(v)
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)  # shortest round-trip form: 0.3, 1e-05, -0.0 are all valid TOML
    if isinstance(v, str):
        # JSON string escapes are TOML escapes; JSON leaves DEL alone, TOML forbids it raw
        return json.dumps(v, ensure_ascii=False).replace("\x7f", "\\u007f")
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def _table(lines: list[str], name: str, d: dict[str, Any]) -> None:
    scalars = {k: v for k, v in d.items() if not isinstance(v, dict)}
    tables = {k: v for k, v in d.items() if isinstance(v, dict)}
    if scalars:
        if name:
            lines.append(f"\n[{name}]")
        lines += [f"{_key(k)} = {toml_value(v)}" for k, v in scalars.items()]
    for k, sub in tables.items():
        _table(lines, f"{name}.{_key(k)}" if name else _key(k), sub)


def dump_config_toml(config: Config) -> str:
    """``config`` as TOML text that :func:`load_config` reads back to an equal Config.

    Every key is written (``config.to_dict()``), so the text documents a run completely.
    """
    source = " ".join(str(config.source).split())
    lines = [f"# armtrack configuration (values from {source})"]
    _table(lines, "", config.to_dict())
    return "\n".join(lines) + "\n"
