"""C3D marker trajectories, read with ezc3d (an optional dependency: ``pip install armtrack[c3d]``).

ezc3d is imported only when a C3D file is read, so ``import armtrack`` works without it.
A marker sample is missing where its residual is negative (the C3D convention for an invalid
point) or a coordinate is not finite; missing samples are NaN. Coordinates are converted to mm
from the file's ``POINT:UNITS`` (mm, cm or m; empty means mm).

ezc3d does not return on some truncated files (it loops in its parameter parser), so the
header and the file size are checked here first: the parameter blocks and the data the header
announces must fit in the file. Every problem raises :class:`~armtrack.errors.InputError`
naming the file; a missing ezc3d raises :class:`~armtrack.errors.UsageError` saying how to
install it.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigError, InputError, UsageError

_UNITS_TO_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0, "": 1.0}
_PROCESSORS = {84: "<", 85: "<", 86: ">"}  # Intel, DEC (little-endian words), MIPS


@dataclass(frozen=True)
class C3DMarkers:
    """The 3-D points of a C3D file. Frames are the first axis.

    labels: (M,) point labels as stored (whitespace stripped); points: (N, M, 3) float64 mm,
    NaN where a point is missing; rate: point rate, Hz; first_frame: the number of the first
    stored frame as ezc3d reports it (0-based).
    """

    path: Path
    labels: tuple[str, ...]
    points: np.ndarray
    rate: float
    first_frame: int

    @property
    def n_frames(self) -> int:
        return int(self.points.shape[0])

    def marker(self, label: str) -> np.ndarray:
        """(N, 3) mm of the point ``label``; raises InputError listing the labels present."""
        hits = [i for i, name in enumerate(self.labels) if name == label]
        if not hits:
            hits = [i for i, name in enumerate(self.labels)
                    if name.casefold() == label.casefold()]
        if len(hits) != 1:
            what = "no point" if not hits else f"{len(hits)} points"
            raise InputError(f"{what} labelled {label!r}; the file has: "
                             f"{', '.join(self.labels)} (map the landmark roles to these "
                             "labels with --markers)", self.path)
        return self.points[:, hits[0], :]


def _ezc3d() -> Any:
    try:
        import ezc3d
    except ImportError:
        raise UsageError("reading C3D files needs the ezc3d package: pip install "
                         "'armtrack[c3d]' (or pip install ezc3d)") from None
    return ezc3d


def _check_structure(p: Path, size: int) -> None:
    """Header and size checks that keep ezc3d away from files it cannot parse."""
    with open(p, "rb") as fh:
        head = fh.read(512)
        if len(head) < 512 or head[1] != 0x50:
            raise InputError("not a C3D file (no C3D header signature); expected motion "
                             "capture data in C3D format", p)
        param_block = head[0]
        if param_block < 2 or (param_block - 1) * 512 + 4 > size:
            raise InputError(f"the C3D header points to parameter block {param_block} beyond "
                             f"the end of the file ({size} bytes): the file is truncated or "
                             "corrupt; copy or export it again", p)
        fh.seek((param_block - 1) * 512)
        pstart = fh.read(4)
    n_blocks, processor = pstart[2], pstart[3]
    if processor not in _PROCESSORS:
        raise InputError(f"unknown C3D processor type {processor}; expected 84 (Intel), "
                         "85 (DEC) or 86 (MIPS): the file is corrupt", p)
    if (param_block - 1 + n_blocks) * 512 > size:
        raise InputError(f"the C3D parameter section ({n_blocks} blocks) runs past the end of "
                         f"the file ({size} bytes): the file is truncated; copy or export it "
                         "again", p)
    e = _PROCESSORS[processor]
    words = struct.unpack(e + "12H", head[:24])
    n_points, n_analog, first, last, data_block = words[1], words[2], words[3], words[4], \
        words[8]
    sign_byte = {84: 15, 85: 13, 86: 12}[processor]  # the byte holding the scale's sign bit
    bytes_per_value = 4 if head[sign_byte] & 0x80 else 2
    if data_block < 2 or (data_block - 1) * 512 > size:
        raise InputError(f"the C3D data section (block {data_block}) starts beyond the end of "
                         f"the file ({size} bytes): the file is truncated; copy or export it "
                         "again", p)
    if 0 < first <= last < 0xFFFF:
        frames = last - first + 1
        need = (data_block - 1) * 512 + frames * (4 * n_points + n_analog) * bytes_per_value
        if need > size:
            raise InputError(f"the C3D header announces {frames} frames of {n_points} points "
                             f"({need} bytes) but the file has {size} bytes: it is truncated; "
                             "copy or export it again", p)


def _param(params: Any, group: str, name: str) -> Any:
    try:
        return params[group][name]["value"]
    except (KeyError, TypeError):
        return None


def read_c3d_markers(path: str | os.PathLike) -> C3DMarkers:
    """The 3-D points of a C3D file, in mm, NaN where missing (see the module doc)."""
    p = Path(path)
    if not p.exists():
        raise InputError("file not found; expected a C3D motion capture file: check the path", p)
    if p.is_dir():
        raise InputError("is a directory, expected a C3D motion capture file", p)
    try:
        size = p.stat().st_size
        _check_structure(p, size)
    except OSError as exc:
        raise InputError(f"cannot read the file ({' '.join(str(exc).split())}); check its "
                         "permissions", p) from exc
    ezc3d = _ezc3d()
    try:
        c = ezc3d.c3d(str(p), extract_forceplat_data=False)
    except TypeError:  # older ezc3d without the keyword
        c = _read_plain(ezc3d, p)
    except (OSError, RuntimeError, ValueError, IndexError, MemoryError) as exc:
        raise InputError(f"not a readable C3D file ({' '.join(str(exc).split())[:160]}); "
                         "export it again from the motion capture software", p) from exc
    try:
        pts = np.asarray(c["data"]["points"], dtype=np.float64)
        residuals = np.asarray(c["data"]["meta_points"]["residuals"], dtype=np.float64)
        params = c["parameters"]
        header = c["header"]["points"]
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"the C3D file has no 3-D point data ({exc}); expected marker "
                         "trajectories", p) from exc
    if pts.ndim != 3 or pts.shape[0] < 3 or pts.shape[1] == 0 or pts.shape[2] == 0:
        raise InputError(f"the C3D file holds no marker samples (points array {pts.shape}); "
                         "expected marker trajectories", p)
    labels = _labels(params, pts.shape[1])
    units = _param(params, "POINT", "UNITS")
    unit = str(units[0]).strip().lower() if units is not None and len(units) else ""
    if unit not in _UNITS_TO_MM:
        raise InputError(f"POINT:UNITS is {unit!r}; expected mm, cm or m", p)
    rate_v = _param(params, "POINT", "RATE")
    rate = float(np.asarray(rate_v).ravel()[0]) if rate_v is not None and np.size(rate_v) \
        else float(header.get("frame_rate", 0.0))
    if not np.isfinite(rate) or rate <= 0:
        raise InputError(f"the point rate is {rate!r} Hz; expected a positive POINT:RATE", p)
    xyz = pts[:3].transpose(2, 1, 0) * _UNITS_TO_MM[unit]  # (N, M, 3)
    if residuals.shape == (1, pts.shape[1], pts.shape[2]):
        xyz[(residuals[0].T < 0)] = np.nan
    xyz[~np.all(np.isfinite(xyz), axis=2)] = np.nan
    return C3DMarkers(p, tuple(labels), np.ascontiguousarray(xyz), rate,
                      int(header.get("first_frame", 0)))


def _read_plain(ezc3d: Any, p: Path) -> Any:
    try:
        return ezc3d.c3d(str(p))
    except (OSError, RuntimeError, ValueError, IndexError, MemoryError) as exc:
        raise InputError(f"not a readable C3D file ({' '.join(str(exc).split())[:160]}); "
                         "export it again from the motion capture software", p) from exc


def _labels(params: Any, n: int) -> list[str]:
    """POINT:LABELS, LABELS2, ... (files with more than 255 points split them), n of them."""
    out: list[str] = []
    for key in ["LABELS"] + [f"LABELS{k}" for k in range(2, 10)]:
        v = _param(params, "POINT", key)
        if v is None:
            if key != "LABELS":
                break
            continue
        out += [str(x).strip() for x in v]
    out = out[:n]
    out += [f"point{i + 1}" for i in range(len(out), n)]  # unnamed points
    return out


def marker_arrays(c3d: C3DMarkers, labels: Sequence[str]) -> list[np.ndarray]:
    """[(N, 3) mm per label], in the order given; a missing label raises InputError."""
    return [c3d.marker(label) for label in labels]


# --------------------------------------------------------------------------- marker config

# Default marker labels per landmark role: the names in the real-arm-dot C3D files.
DEFAULT_MARKER_NAMES: dict[str, str] = {role: role for role in (
    "IJ", "C7", "PX", "T8", "GHJC", "EL", "EM", "US", "RS")}
# Default cluster markers per segment (landmark repair, the elbow centre, --sync-to).
DEFAULT_CLUSTERS: dict[str, tuple[str, ...]] = {
    "thorax": ("ST1", "ST2", "ST3"),
    "upper_arm": ("UA1", "UA2", "UA3"),
    "forearm": ("LA1", "LA2", "LA3"),
}


@dataclass(frozen=True)
class MarkerConfig:
    """names: landmark role -> C3D point label; clusters: segment -> cluster point labels."""

    names: dict[str, str]
    clusters: dict[str, tuple[str, ...]]


def default_marker_config() -> MarkerConfig:
    return MarkerConfig(dict(DEFAULT_MARKER_NAMES), dict(DEFAULT_CLUSTERS))


def marker_config_from_dict(table: Mapping[str, Any], source: str | None = None) -> MarkerConfig:
    """A :class:`MarkerConfig` from a TOML table (keys not given keep their defaults).

    ``[markers]`` maps landmark roles (IJ, C7, PX, T8, GHJC, EL, EM, US, RS) to point labels;
    ``[clusters]`` maps thorax, upper_arm and forearm to lists of >= 3 point labels. An unknown
    key or a wrong value raises :class:`ConfigError` naming the key path and ``source``.
    """
    cfg = default_marker_config()
    unknown = [k for k in table if k not in ("markers", "clusters")]
    if unknown:
        raise ConfigError(f"unknown key '{unknown[0]}'; expected the tables [markers] and "
                          "[clusters]", source)
    markers = table.get("markers", {})
    if not isinstance(markers, Mapping):
        raise ConfigError("'markers' must be a table of landmark role = \"label\"", source)
    for role, label in markers.items():
        if role not in DEFAULT_MARKER_NAMES:
            raise ConfigError(f"unknown key 'markers.{role}'; expected one of "
                              f"{', '.join(DEFAULT_MARKER_NAMES)}", source)
        if not isinstance(label, str) or not label.strip():
            raise ConfigError(f"'markers.{role}' must be a non-empty string (a C3D point "
                              f"label), got {label!r}", source)
        cfg.names[role] = label.strip()
    by_label: dict[str, str] = {}
    for role, label in cfg.names.items():
        if label in by_label:
            raise ConfigError(f"'markers.{by_label[label]}' and 'markers.{role}' both name the "
                              f"point {label!r}; each landmark needs its own marker", source)
        by_label[label] = role
    clusters = table.get("clusters", {})
    if not isinstance(clusters, Mapping):
        raise ConfigError("'clusters' must be a table of segment = [\"label\", ...]", source)
    for seg, labels in clusters.items():
        if seg not in DEFAULT_CLUSTERS:
            raise ConfigError(f"unknown key 'clusters.{seg}'; expected one of "
                              f"{', '.join(DEFAULT_CLUSTERS)}", source)
        if not isinstance(labels, list) or len(labels) < 3 \
                or not all(isinstance(x, str) and x.strip() for x in labels) \
                or len({x.strip() for x in labels}) != len(labels):
            raise ConfigError(f"'clusters.{seg}' must be a list of at least 3 different point "
                              f"labels, got {labels!r}", source)
        cfg.clusters[seg] = tuple(x.strip() for x in labels)
    return cfg


def load_marker_config(path: str | os.PathLike | None) -> MarkerConfig:
    """The marker config in the TOML file ``path`` over the defaults; None: the defaults."""
    if path is None:
        return default_marker_config()
    from .configfile import read_config_table

    return marker_config_from_dict(read_config_table(path, "configs/markers.toml"),
                                   source=str(Path(path)))


# --------------------------------------------------------------------------- C3D -> angles


@dataclass(frozen=True)
class OpticalResult:
    """time_s: (N,) s, frame i at i / rate + start_s; frames: (N,) int, 0-based frame index;
    angles: the :class:`armtrack.optical.OpticalAngles` of every frame; rate: Hz."""

    time_s: np.ndarray
    frames: np.ndarray
    angles: Any
    rate: float


def optical_from_c3d(path: str | os.PathLike, *, side: str = "right",
                     config: MarkerConfig | None = None, start_s: float = 0.0,
                     repair_from: str | os.PathLike | None = None,
                     threshold_mm: float | None = None, continuous: bool = True
                     ) -> OpticalResult:
    """Contract joint angles for every frame of a C3D file (see :mod:`armtrack.optical`).

    config: landmark and cluster labels (default :func:`default_marker_config`); start_s: s
    added to the frame times (frame i is at i / rate + start_s); repair_from: a static C3D
    trial (the N-pose) whose mean marker positions are the reference of
    :func:`armtrack.optical.repair_landmarks` (threshold_mm, default 1.5); without it the
    landmarks are used as stored. Raises :class:`InputError` naming the file for a missing
    point label (listing the labels present) or a static trial that is not static.
    """
    from ..optical import REPAIR_THRESHOLD_MM, optical_angles, repair_landmarks, static_reference

    cfg = config or default_marker_config()
    c3d = read_c3d_markers(path)
    markers = {role: c3d.marker(label) for role, label in cfg.names.items()}
    repaired = None
    if repair_from is not None:
        static = read_c3d_markers(repair_from)
        labels = sorted({x for seg in cfg.clusters.values() for x in seg})
        points = dict(markers)
        points.update({x: c3d.marker(x) for x in labels})
        static_points = {role: static.marker(label) for role, label in cfg.names.items()}
        static_points.update({x: static.marker(x) for x in labels})
        try:
            ref = static_reference(static_points)
        except ValueError as exc:
            raise InputError(f"{exc}; give the static (N-pose) trial to --repair-from",
                             static.path) from None
        fixed, repaired = repair_landmarks(
            points, ref, cfg.clusters,
            REPAIR_THRESHOLD_MM if threshold_mm is None else threshold_mm)
        markers = {role: fixed[role] for role in cfg.names}
    angles = optical_angles(markers, side, continuous=continuous, repaired=repaired)
    if c3d.n_frames and not angles.valid.any():
        gone = [f"{role} ({cfg.names[role]})" for role, xyz in markers.items()
                if not np.isfinite(xyz).all(axis=1).any()]
        raise InputError("no frame has all the landmarks, so no angle can be computed"
                         + (f": {', '.join(gone)} missing in every frame" if gone else "")
                         + "; check the marker labels (--markers) or the C3D's gaps",
                         c3d.path)
    frames = np.arange(c3d.n_frames, dtype=np.int64)
    return OpticalResult(frames / c3d.rate + float(start_s), frames, angles, c3d.rate)


def arm_cluster_speed(path: str | os.PathLike, config: MarkerConfig | None = None
                      ) -> tuple[np.ndarray, float]:
    """(N,) rad/s the upper-arm and forearm clusters' angular speeds summed, and the frame
    rate: what ``armtrack optical --sync-to`` lines up with the gyroscopes."""
    from ..sync import cluster_angular_speed

    cfg = config or default_marker_config()
    c3d = read_c3d_markers(path)
    speed = sum(cluster_angular_speed(np.stack(marker_arrays(c3d, cfg.clusters[seg]), axis=1),
                                      c3d.rate) for seg in ("upper_arm", "forearm"))
    return speed, c3d.rate


def elbow_centre_from_c3d(static_path: str | os.PathLike,
                          moves: Sequence[str | os.PathLike],
                          config: MarkerConfig | None = None
                          ) -> tuple[dict[str, np.ndarray], np.ndarray, float, float]:
    """A static trial's landmarks and the elbow centre that movement trials' clusters show.

    Returns (landmark role -> (3,) mm mean position in the static trial, the centre (3,) mm
    in the static trial's coordinates, its RMS residual mm, the smallest singular value of
    the fit; see :func:`armtrack.optical.elbow_centre`). InputError naming the file for a
    static trial that moves, movement trials without a complete frame of both clusters, or
    a movement that does not determine the centre.
    """
    from ..optical import ELBOW_CENTRE_MIN_SV, elbow_centre, static_reference

    cfg = config or default_marker_config()
    static = read_c3d_markers(static_path)
    up, fo = cfg.clusters["upper_arm"], cfg.clusters["forearm"]
    # landmark roles -> their labels, and the two arm clusters' markers
    labels = {**cfg.names, **{m: m for m in (*up, *fo)}}
    try:
        ref = static_reference({k: static.marker(lab) for k, lab in labels.items()})
    except ValueError as exc:
        raise InputError(f"{exc}; give the static trial (the N-pose) to --landmarks-from",
                         static_path) from None
    trials = []
    for p in moves:
        c3d = read_c3d_markers(p)
        trials.append((np.stack(marker_arrays(c3d, up), axis=1),
                       np.stack(marker_arrays(c3d, fo), axis=1)))
    names = ", ".join(Path(p).name for p in moves)
    try:
        centre, rms, sv = elbow_centre(trials, np.stack([ref[m] for m in up]),
                                       np.stack([ref[m] for m in fo]))
    except ValueError as exc:
        raise InputError(f"{exc} in the --elbow-centre-from trials", moves[0]) from None
    if not sv >= ELBOW_CENTRE_MIN_SV:
        raise InputError(
            f"the movement does not determine the elbow's centre (smallest singular value "
            f"{sv:.3f}, below {ELBOW_CENTRE_MIN_SV}): record elbow flexion and pronation "
            "movements, or add another trial", names)
    return {k: ref[k] for k in cfg.names}, centre, rms, sv
