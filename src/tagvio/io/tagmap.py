"""Tag maps (``tags.yaml``): tag poses T_m_t (tag frame into map frame) and sizes, read and write.

File format (docs/formats.md)::

    tags:
      - {family: tag36h11, id: 0, size: 0.088, position: [x, y, z], quat_xyzw: [qx, qy, qz, qw]}

``position`` and ``quat_xyzw`` give T_m_t in metres; ``size`` is the black square's edge in metres.
Optional per tag: ``position_sigma_m`` and ``rotation_sigma_rad``, each a number or ``[x, y, z]``
(per axis of the map frame for the position, of the tag frame's rotation vector for the rotation):
the pose is then a prior of that standard deviation and is estimated (TagSLAM's
``position_noise`` / ``rotation_noise``). Both or neither: a tag without them is fixed.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from tagvio.errors import CalibrationError, TagMapError
from tagvio.geometry.lie import se3_from_pos_quat_xyzw, se3_to_pos_quat_xyzw
from tagvio.io.aprilgrid import AprilGrid, aprilgrid_of_mapping, is_kalibr_target, load_target_mapping
from tagvio.io.yamlio import (
    check_rigid,
    field_float,
    field_float_list,
    field_int,
    format_float,
    load_yaml_mapping,
    write_text_atomic,
)

__all__ = [
    "TAG_FAMILIES",
    "TAG_FAMILY_CODES",
    "TagMap",
    "TagSpec",
    "read_tag_map",
    "read_target",
    "tag_corners",
    "tag_map_of_grid",
    "write_tag_map",
]

#: Tag families as the AprilTag 3 library spells them.
TAG_FAMILIES = ("tag36h11", "tag25h9", "tag16h5", "tagCircle21h7", "tagCircle49h12", "tagStandard41h12",
                "tagStandard52h13", "tagCustom48h12")
#: Number of codes (valid ids 0 .. n - 1) of each family, as the AprilTag 3 library's
#: ``apriltag_family_t.ncodes`` (tests/io/test_tagmap.py reads them from the library).
TAG_FAMILY_CODES: dict[str, int] = {"tag36h11": 587, "tag25h9": 35, "tag16h5": 30, "tagCircle21h7": 38,
                                    "tagCircle49h12": 65535, "tagStandard41h12": 2115,
                                    "tagStandard52h13": 48714, "tagCustom48h12": 42211}
_TAG_KEYS = ("family", "id", "size", "position", "quat_xyzw")
_PRIOR_KEYS = ("position_sigma_m", "rotation_sigma_rad")
#: Largest allowed deviation of a quaternion's norm from 1 (values are normalized within it).
QUAT_TOLERANCE = 1e-3


def tag_corners(size: float) -> NDArray[np.float64]:
    """The four corners (4, 3) of a tag of edge ``size`` in its own frame, in the conventions' order:
    bottom-left, bottom-right, top-right, top-left."""
    h = 0.5 * size
    return np.array([[-h, -h, 0.0], [h, -h, 0.0], [h, h, 0.0], [-h, h, 0.0]])


@dataclass(frozen=True)
class TagSpec:
    """One tag of a map: family, id, black-square edge length (m), pose T_m_t (4, 4).

    ``position_sigma_m`` / ``rotation_sigma_rad`` (3,) each, or None: the pose is a prior of these
    standard deviations (position per map axis, rotation per axis of the tag frame, right
    perturbation ``T_m_t Exp([omega, 0])``) and is estimated; None (both): the tag is fixed.
    """

    family: str
    tag_id: int
    size: float
    T_m_t: NDArray[np.float64]
    position_sigma_m: tuple[float, float, float] | None = None
    rotation_sigma_rad: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        if (self.position_sigma_m is None) != (self.rotation_sigma_rad is None):
            raise TagMapError(f"tag {self.family} id {self.tag_id}: give both position_sigma_m and "
                                   "rotation_sigma_rad (a prior) or neither (a fixed tag)")

    @property
    def key(self) -> tuple[str, int]:
        return (self.family, self.tag_id)

    @property
    def has_prior(self) -> bool:
        """True when the pose is a prior to be estimated, False when it is fixed."""
        return self.position_sigma_m is not None

    def corners_m(self) -> NDArray[np.float64]:
        """The corners (4, 3) in the map frame."""
        c = tag_corners(self.size)
        return c @ self.T_m_t[:3, :3].T + self.T_m_t[:3, 3]


@dataclass(frozen=True)
class TagMap:
    """A set of tags with known poses in the map frame m."""

    tags: tuple[TagSpec, ...]

    def __len__(self) -> int:
        return len(self.tags)

    def __contains__(self, key: object) -> bool:
        return any(t.key == key for t in self.tags)

    def get(self, family: str, tag_id: int) -> TagSpec | None:
        for t in self.tags:
            if t.family == family and t.tag_id == tag_id:
                return t
        return None

    @property
    def families(self) -> tuple[str, ...]:
        return tuple(sorted({t.family for t in self.tags}))


def _tag_from_entry(e: Any, i: int, path: Path) -> TagSpec:
    where = f"{path}: tags[{i}]"
    if not isinstance(e, dict):
        raise TagMapError(f"{where} must be a mapping {{family, id, size, position, quat_xyzw}}, "
                               f"got {e!r}")
    missing = [k for k in _TAG_KEYS if e.get(k) is None]
    if missing:
        raise TagMapError(f"{where}: missing {', '.join(missing)}; "
                               f"each tag needs {', '.join(_TAG_KEYS)}")
    unknown = [k for k in e if k not in _TAG_KEYS + _PRIOR_KEYS]
    if unknown:
        allowed = ", ".join(_TAG_KEYS + _PRIOR_KEYS)
        raise TagMapError(f"{where}: unknown keys {unknown}; allowed: {allowed}")
    family = e["family"]
    if family not in TAG_FAMILIES:
        hint = f" (did you mean 'tag{family}'?)" if f"tag{family}" in TAG_FAMILIES else ""
        raise TagMapError(f"{where}: unknown family {family!r}{hint}; "
                               f"use one of {', '.join(TAG_FAMILIES)}")
    tag_id = field_int(e["id"], path, f"tags[{i}].id")
    if tag_id < 0:
        raise TagMapError(f"{where}: id must be >= 0, got {tag_id}")
    if tag_id >= TAG_FAMILY_CODES[family]:
        raise TagMapError(f"{where}: id {tag_id} does not exist in {family}, whose ids are 0 to "
                               f"{TAG_FAMILY_CODES[family] - 1}")
    size = field_float(e["size"], path, f"tags[{i}].size", positive=True)
    pos = np.array(field_float_list(e["position"], path, f"tags[{i}].position", (3,)))
    q = np.array(field_float_list(e["quat_xyzw"], path, f"tags[{i}].quat_xyzw", (4,)))
    with np.errstate(over="ignore"):  # a huge entry: norm inf, an error below (no warning printed)
        norm = float(np.linalg.norm(q))
    if not abs(norm - 1.0) <= QUAT_TOLERANCE:
        raise TagMapError(f"{where} (family {family}, id {tag_id}): quat_xyzw {q.tolist()} has norm "
                               f"{norm:.6g}; it must be a unit quaternion [qx, qy, qz, qw]")
    T = se3_from_pos_quat_xyzw(pos, q, tol=QUAT_TOLERANCE)
    check_rigid(T, path, f"tags[{i}] pose")
    given = [k for k in _PRIOR_KEYS if e.get(k) is not None]
    if len(given) == 1:
        other = _PRIOR_KEYS[1 - _PRIOR_KEYS.index(given[0])]
        raise TagMapError(f"{where} (family {family}, id {tag_id}): {given[0]} without {other}; "
                               "give both (the pose is a prior and is estimated) or neither (fixed)")
    sigmas = [_sigma3(e[k], path, f"tags[{i}].{k}") for k in _PRIOR_KEYS] if given else [None, None]
    return TagSpec(str(family), tag_id, size, T, sigmas[0], sigmas[1])


def _sigma3(v: Any, path: Path, key: str) -> tuple[float, float, float]:
    """A standard deviation given as a number or as ``[x, y, z]``; each must be > 0."""
    vals = [field_float(v, path, key, positive=True)] * 3 if not isinstance(v, list) else \
        field_float_list(v, path, key, (3,))
    if any(not (x > 0.0) for x in vals):
        raise TagMapError(f"{path}: {key} must be > 0 (a standard deviation), got {v!r}")
    return (float(vals[0]), float(vals[1]), float(vals[2]))


def _format_sigma(s: tuple[float, float, float]) -> str:
    if s[0] == s[1] == s[2]:
        return format_float(s[0])
    return "[" + ", ".join(format_float(v) for v in s) + "]"


def tag_map_of_grid(grid: AprilGrid) -> TagMap:
    """The tags of an AprilGrid in its target frame (the map frame m), fixed."""
    out = []
    for i in grid.tag_ids:
        T = np.eye(4)
        T[:3, 3] = grid.tag_center(i)
        out.append(TagSpec(grid.family, i, grid.tag_size, T))
    return TagMap(tuple(out))


def read_target(path: str | os.PathLike[str]) -> tuple[TagMap, AprilGrid | None]:
    """A tag map from a ``tags.yaml`` or a Kalibr ``aprilgrid.yaml`` (``target_type: aprilgrid``,
    :mod:`tagvio.io.aprilgrid`), and the grid when it is one."""
    p, d = load_target_mapping(path)
    if is_kalibr_target(d):
        grid = aprilgrid_of_mapping(d, p)
        return tag_map_of_grid(grid), grid
    return read_tag_map(p), None


def read_tag_map(path: str | os.PathLike[str]) -> TagMap:
    """A :class:`TagMap` from a ``tags.yaml``; errors name the file and the tag's index. A Kalibr
    AprilGrid target file (``target_type: aprilgrid``) is read as its grid's tags in the target
    frame (:func:`tag_map_of_grid`).

    Quaternions must have unit norm within :data:`QUAT_TOLERANCE` (they are normalized); a
    (family, id) may appear only once; unknown keys are rejected (typos would otherwise pass).
    Every error is a :class:`~tagvio.errors.TagMapError` (the YAML and field checks' too).
    """
    try:
        return _read_tag_map(Path(path))
    except TagMapError:
        raise
    except CalibrationError as exc:  # from the shared YAML and field readers
        raise TagMapError(str(exc)) from exc


def _read_tag_map(p: Path) -> TagMap:
    d = load_yaml_mapping(p)
    if is_kalibr_target(d):
        return tag_map_of_grid(aprilgrid_of_mapping(d, p))
    unknown = [k for k in d if k != "tags"]
    if unknown:
        raise TagMapError(f"{p}: unknown top-level keys {unknown}; a tag map holds only 'tags:'")
    entries = d.get("tags")
    if not isinstance(entries, list):
        raise TagMapError(f"{p}: 'tags' must be a list of tags, got {entries!r}")
    tags: list[TagSpec] = []
    seen: dict[tuple[str, int], int] = {}
    for i, e in enumerate(entries):
        t = _tag_from_entry(e, i, p)
        if t.key in seen:
            raise TagMapError(f"{p}: tags[{i}] ({t.family} id {t.tag_id}) duplicates "
                                   f"tags[{seen[t.key]}]; each tag may appear once")
        seen[t.key] = i
        tags.append(t)
    return TagMap(tuple(tags))


def write_tag_map(path: str | os.PathLike[str], tag_map: TagMap, comment: str | None = None) -> None:
    """Write a ``tags.yaml`` (one flow mapping per tag, floats exact); ``comment`` goes in a header."""
    out: list[str] = []
    if comment:
        out.extend(f"# {line}\n" for line in comment.splitlines())
    out.append("tags:\n" if len(tag_map) else "tags: []\n")
    seen: set[tuple[str, int]] = set()
    for t in tag_map.tags:
        if t.key in seen:
            raise TagMapError(f"{path}: tag {t.family} id {t.tag_id} appears twice in the map")
        seen.add(t.key)
        T = np.asarray(t.T_m_t, dtype=np.float64)
        check_rigid(T, path, f"tag {t.family} id {t.tag_id} T_m_t")
        p, q = se3_to_pos_quat_xyzw(T)
        pos = ", ".join(format_float(v) for v in p)
        quat = ", ".join(format_float(v) for v in q)
        prior = ""
        if t.position_sigma_m is not None and t.rotation_sigma_rad is not None:
            prior = (f", position_sigma_m: {_format_sigma(t.position_sigma_m)}, "
                     f"rotation_sigma_rad: {_format_sigma(t.rotation_sigma_rad)}")
        out.append(f"  - {{family: {t.family}, id: {int(t.tag_id)}, size: {format_float(t.size)}, "
                   f"position: [{pos}], quat_xyzw: [{quat}]{prior}}}\n")
    write_text_atomic(path, "".join(out))
