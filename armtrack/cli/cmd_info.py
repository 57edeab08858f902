"""armtrack info REC.h5... [-c CONFIG.toml] [--json]"""

from __future__ import annotations

import json
from pathlib import Path

import click

from ..errors import ConfigError, InputError
from .common import config_option, load_config_option


def _yes(v: bool) -> str:
    return "yes" if v else "no"


def _num(v: float | int | None, fmt: str) -> str:
    return "-" if v is None else format(v, fmt)


def _verdict(info) -> str:
    """Why ``track`` would refuse the file as it is (one line), for a not-ok info."""
    if info.problem is not None:
        return info.problem
    fix = ("--still-start-s auto (the first still period starts at "
           f"{info.first_still_s:.2f} s) or with " if info.first_still_s is not None else "")
    return (f"the start is not still: {info.still_problem}; track it with {fix}"
            "--calibration CALIB.json from the session's still trial")


def _text(info, duration_s: float, layers: list[str]) -> list[str]:
    """The human-readable report of one :class:`~armtrack.info.RecordingInfo`."""
    d = info.to_dict()
    if not info.sensors:
        if (info.problem or "").startswith("its config: "):  # not read: its NAME.toml is bad
            return [f"{info.path}: not read, {info.problem}"]
        return [f"{info.path}: cannot be read: {info.problem}"]
    version = f"Opal format {info.format_version}" if info.format_version else "Opal file"
    lines = [f"{info.path}: {version}, {len(info.sensors)} sensor"
             + "s" * (len(info.sensors) != 1) + "; config: "
             + (" + ".join(layers) if layers else "the defaults")]
    rows = [("id", "label", "role", "samples", "rate Hz", "from-to s", "mag")]
    for s in d["sensors"]:
        span = (f"{s['first_s']:.2f}-{s['last_s']:.2f}" if s["first_s"] is not None else "-")
        rows.append((s["id"], s["label"] or "(no label)",
                     (s["role"] or "-").replace("_", " "), _num(s["samples"], "d"),
                     _num(s["sample_rate_hz"], "g"), span,
                     _yes(s["magnetometer"]) if s["problem"] is None else s["problem"]))
    widths = [max(len(r[i]) for r in rows) for i in range(6)]
    lines += ["  " + "  ".join(c.ljust(w) for c, w in zip(r, widths, strict=False)) + "  " + r[6]
              for r in rows]
    # the other arm's labels (the problem line says which config to use): no relabelling hint
    for role in ("upper_arm", "forearm"):
        if info.roles.get(role) is None:
            lines.append(f"  no sensor for the {role.replace('_', ' ')}: " + (
                "the file's labels are the other arm's (below)" if info.other_arm else
                f"set [sensors.{role}] label in the config to one of the labels or ids above"))
    if info.n is not None:
        gaps = info.gaps
        missing = sum(g[3] for g in gaps)
        lines.append(f"  arm sensors: {info.duration_s:.2f} s from {info.start_s:.2f} s, "
                     f"{info.n} samples at {info.fs:g} Hz; "
                     + (f"{len(gaps)} gap{'s' * (len(gaps) != 1)}, {missing} samples "
                        f"missing ({sum(g[3] for g in gaps if not g[4])} of them left to the "
                        "filter's prediction, the rest bridged)" if gaps else "no gaps"))
        lines.append("  magnetometers: " + ", ".join(
            f"{r.replace('_', ' ')} {_yes(v)}" for r, v in info.magnetometer.items()))
        lines.append("  trunk sensor: " + ("yes" if info.roles.get("thorax") is not None
                                           else "no"))
        if info.constant_axes_warning:
            lines.append(f"  warning: {info.constant_axes_warning}")
    if info.calibrated and info.problem is None:
        lines.append("  still period: not needed (tracked with --calibration); units and "
                     "sensors fit the calibration")
    elif info.still is True:
        lines.append(f"  still period (first {duration_s:g} s): still")
        if info.still_warning:
            lines.append(f"  warning: {info.still_warning}")
    elif info.still is False:
        where = ("no still period of that length anywhere" if info.first_still_s is None
                 else f"the first still period starts at {info.first_still_s:.2f} s "
                 "(track --still-start-s auto uses it)")
        lines.append(f"  still period (first {duration_s:g} s): not still: "
                     f"{info.still_problem}; {where}")
    lines.append("  ready to track" if info.ok else
                 "  not ready to track: " + (info.problem or "the start is not still (see "
                                             "above)"))
    return lines


@click.command()
@click.argument("recordings", nargs=-1, required=True,
                type=click.Path(dir_okay=False, path_type=Path))
@config_option
@click.option("--calibration", "calibration_path", default=None,
              type=click.Path(dir_okay=False, path_type=Path), metavar="CALIB.json",
              help="The session calibration the recordings are to be tracked with (track "
                   "--calibration): no still period of their own is needed; the units and "
                   "the calibration's fit to their sensors are checked instead.")
@click.option("--json", "as_json", is_flag=True,
              help="Print a JSON list, one object per recording, instead of the text report.")
def command(recordings: tuple[Path, ...], config_path: Path | None,
            calibration_path: Path | None, as_json: bool) -> None:
    """What each recording holds, and whether 'armtrack track' can run on it.

    Lists every sensor (id, label, the role the config's labels give it, samples, rate,
    time span on the file's clock, magnetometer), the arm sensors' overlap and gaps, and
    whether the still period at the start passes calibrate's tests (if not, where the first
    still period is). The config is read as batch reads it: -c, with a NAME.toml beside
    REC.h5 merged over it. Nothing is written. Exit 2 if any recording is not ready to track
    as it is (unreadable, an arm sensor missing, or a start that is not still), else 0.
    """
    from ..info import RecordingInfo, describe_recording
    from ..io.configfile import load_config_layers

    load_config_option(config_path)  # a bad -c is an error before any file is read
    cal = None
    if calibration_path is not None:
        from ..io.calibfile import read_calibration

        cal = read_calibration(calibration_path)
    infos, used = [], []
    for p in recordings:
        # as batch reads it: -c, then a NAME.toml beside the recording merged over it
        own = p.with_name(p.name[:-3] + ".toml") if p.name.endswith(".h5") else None
        layers = [x for x in (config_path, own if own and own.is_file() else None) if x]
        if len(layers) == 2 and layers[0].resolve() == layers[1].resolve():
            layers = layers[:1]  # -c names the NAME.toml itself: one file, read once
        try:
            cfg = load_config_layers(layers)
        except ConfigError as exc:
            if len(recordings) == 1:
                raise
            # one bad NAME.toml is that recording's problem; the others are still described
            infos.append(RecordingInfo(str(p), problem=f"its config: {exc}"))
            used.append((load_config_option(config_path), [str(x) for x in layers]))
            continue
        infos.append(describe_recording(p, cfg, cal))
        used.append((cfg, [str(x) for x in layers]))
    if as_json:
        from ..io.atomic import strict_json

        click.echo(json.dumps(strict_json([dict(i.to_dict(), config_files=u[1])
                                           for i, u in zip(infos, used, strict=True)]),
                              indent=2, allow_nan=False))
    elif not (len(infos) == 1 and not infos[0].sensors):
        # (one recording that could not be read: the error line below says all there is)
        for k, (info, (cfg, layers)) in enumerate(zip(infos, used, strict=True)):
            if k:
                click.echo("")
            click.echo("\n".join(_text(info, cfg.calibration.duration_s, layers)))
    bad = [i for i in infos if not i.ok]
    if len(bad) == 1:
        raise InputError(_verdict(bad[0]), bad[0].path)
    if bad:
        raise InputError(f"{len(bad)} of {len(infos)} recordings are not ready to track as "
                         f"they are: {', '.join(Path(i.path).name for i in bad)} (see above)")
