"""TagSLAM's ``bodies``: simple bodies, boards and staggered boards with their tags (rules:
:mod:`tagvio.interop.tagslam_files`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from tagvio.errors import ConfigError
from tagvio.geometry.lie import se3_from_rt, se3_inv
from tagvio.interop.tagslam_yaml import (
    BODY_TYPES,
    FAMILY_OF_BITS,
    TagslamBody,
    TagslamPose,
    TagslamTag,
    _bool,
    _ids,
    _int,
    _map,
    _num,
    _pose,
    _transform,
)

__all__ = ["read_bodies"]

_BODY_KEYS = {
    "type",
    "is_static",
    "default_tag_size",
    "pose",
    "tags",
    "ignore_tags",
    "odom_topic",
    "odom_frame_id",
    "T_body_odom",
    "odom_translation_noise",
    "odom_rotation_noise",
    "odom_acceleration",
    "odom_acceleration_noise_min",
    "odom_angular_acceleration",
    "odom_angular_acceleration_noise_min",
    "odom_acceleration_noise_max",
    "odom_angular_acceleration_noise_max",
    "fake_odom_translation_noise",
    "fake_odom_rotation_noise",
    "override_tag_position_noise",
    "override_tag_rotation_noise",
    "max_hamming_distance",
    "board",
    "staggered_board",
}


def _board_tags(body: dict[str, Any], kind: str, path: Path, key: str) -> tuple[list[TagslamTag], list[str]]:
    b = _map(body.get(kind), path, f"{key}.{kind}")
    k = f"{key}.{kind}"
    for name in ("tag_start_id", "tag_size", "tag_rows", "tag_columns"):
        if b.get(name) is None:
            raise ConfigError(
                f"{path}: {k}.{name} is missing; a {kind} needs tag_start_id, tag_size, "
                "tag_rows and tag_columns"
            )
    start = _int(b["tag_start_id"], path, f"{k}.tag_start_id")
    size = _num(b["tag_size"], path, f"{k}.tag_size", lo=1e-9)
    spacing = _num(b.get("tag_spacing", 0.25 if kind == "board" else None), path, f"{k}.tag_spacing")
    rows = _int(b["tag_rows"], path, f"{k}.tag_rows")
    cols = _int(b["tag_columns"], path, f"{k}.tag_columns")
    bits = _int(b.get("tag_bits", 6), path, f"{k}.tag_bits")
    family = _family(bits, path, f"{k}.tag_bits")
    rot_n = _num(b.get("tag_rotation_noise", 0.0), path, f"{k}.tag_rotation_noise", lo=0.0)
    pos_n = _num(b.get("tag_position_noise", 0.0), path, f"{k}.tag_position_noise", lo=0.0)
    T_board_body = (
        _transform(_map(b["pose"], path, f"{k}.pose"), path, f"{k}.pose") if b.get("pose") else np.eye(4)
    )
    T_body_board = se3_inv(T_board_body)
    step = size * (1.0 + spacing)
    cov = np.diag([rot_n**2] * 3 + [pos_n**2] * 3)
    tags: list[TagslamTag] = []
    tid = start
    for row in range(rows):
        for col in range(cols) if kind == "board" else range(row % 2, cols, 2):
            centre = np.array([col * step, (row if kind == "board" else -row) * step, 0.0])
            T = T_body_board @ se3_from_rt(np.eye(3), centre)
            tags.append(TagslamTag(tid, family, size, TagslamPose(T, cov)))
            tid += 1
    unused = sorted(
        set(b)
        - {
            "tag_start_id",
            "tag_size",
            "tag_spacing",
            "tag_rows",
            "tag_columns",
            "tag_bits",
            "tag_rotation_noise",
            "tag_position_noise",
            "pose",
        }
    )
    return tags, [f"{k}.{u}" for u in unused]


def _family(bits: int, path: Path, key: str) -> str:
    if bits not in FAMILY_OF_BITS:
        raise ConfigError(
            f"{path}: {key} = {bits} is not a tag family tagvio knows; TagSLAM's bits "
            f"{sorted(FAMILY_OF_BITS)} are {', '.join(FAMILY_OF_BITS.values())}"
        )
    return FAMILY_OF_BITS[bits]


def _body(name: str, d: dict[str, Any], path: Path, defaults: tuple[float, float] | None) -> TagslamBody:
    key = f"bodies.{name}"
    btype = d.get("type")
    if btype not in BODY_TYPES:
        raise ConfigError(f"{path}: {key}.type = {btype!r} is not one of {', '.join(BODY_TYPES)}")
    if "is_static" not in d:
        raise ConfigError(f"{path}: {key}.is_static is missing; say true (fixed in the map) or false")
    is_static = _bool(d["is_static"], path, f"{key}.is_static")
    default_size = _num(d.get("default_tag_size", 0.0), path, f"{key}.default_tag_size", lo=0.0)
    pose = _pose(d["pose"], path, f"{key}.pose", defaults) if d.get("pose") is not None else None
    if pose is not None and not is_static:
        raise ConfigError(
            f"{path}: {key} is dynamic (is_static: false) but has a pose; TagSLAM refuses this "
            "too: remove the pose or make the body static"
        )
    ov_pos = _num(d.get("override_tag_position_noise", -1.0), path, f"{key}.override_tag_position_noise")
    ov_rot = _num(d.get("override_tag_rotation_noise", -1.0), path, f"{key}.override_tag_rotation_noise")
    unused: list[str] = [f"{key}.{k}" for k in sorted(set(d) - _BODY_KEYS)]
    tags: list[TagslamTag] = []
    if btype in ("board", "staggered_board"):
        board_tags, extra = _board_tags(d, btype, path, key)
        tags.extend(board_tags)
        unused.extend(extra)
    entries = d.get("tags") or []
    if not isinstance(entries, list):
        raise ConfigError(f"{path}: {key}.tags must be a list of {{id, size, pose}}, got {entries!r}")
    for i, e in enumerate(entries):
        if not isinstance(e, dict):
            continue  # TagSLAM skips entries that are not mappings
        tk = f"{key}.tags[{i}]"
        if "id" not in e:
            raise ConfigError(f"{path}: {tk}.id is missing")
        size = _num(e.get("size", default_size), path, f"{tk}.size", lo=0.0)
        if size <= 0.0:
            raise ConfigError(
                f"{path}: {tk} (id {e['id']}) has no size and {key}.default_tag_size is not "
                "set; give the tag a size"
            )
        family = _family(_int(e.get("bits", 6), path, f"{tk}.bits"), path, f"{tk}.bits")
        tpose = _pose(e["pose"], path, f"{tk}.pose", defaults) if e.get("pose") is not None else None
        tags.append(TagslamTag(_int(e["id"], path, f"{tk}.id"), family, size, tpose))
    if ov_pos >= 0.0 and ov_rot >= 0.0:  # TagSLAM: the override replaces the noise of tags with a pose
        cov = np.diag([ov_rot**2] * 3 + [ov_pos**2] * 3)
        tags = [
            TagslamTag(t.tag_id, t.family, t.size, TagslamPose(t.pose.T, cov) if t.pose else None)
            for t in tags
        ]
    seen: set[int] = set()
    for t in tags:
        if t.tag_id in seen:
            raise ConfigError(f"{path}: {key} lists tag id {t.tag_id} twice")
        seen.add(t.tag_id)
    T_bo = d.get("T_body_odom")
    hamming = d.get("max_hamming_distance")
    acc = _num(d.get("odom_acceleration_noise_min", d.get("odom_acceleration", 5.0)), path,
               f"{key}.odom_acceleration", lo=0.0)
    ang = _num(d.get("odom_angular_acceleration_noise_min", d.get("odom_angular_acceleration", 5.0)), path,
               f"{key}.odom_angular_acceleration", lo=0.0)
    return TagslamBody(
        name=name,
        type=str(btype),
        is_static=is_static,
        default_tag_size=default_size,
        pose=pose,
        tags=tuple(tags),
        ignore_tags=frozenset(_ids(d.get("ignore_tags"), path, f"{key}.ignore_tags")),
        odom_topic=str(d.get("odom_topic") or ""),
        odom_frame_id=str(d.get("odom_frame_id") or ""),
        T_body_odom=(
            _transform(_map(T_bo, path, f"{key}.T_body_odom"), path, f"{key}.T_body_odom")
            if T_bo is not None
            else np.eye(4)
        ),
        odom_translation_noise=_num(
            d.get("odom_translation_noise", -1.0), path, f"{key}.odom_translation_noise"
        ),
        odom_rotation_noise=_num(d.get("odom_rotation_noise", -1.0), path, f"{key}.odom_rotation_noise"),
        odom_acceleration=acc,
        odom_angular_acceleration=ang,
        odom_acceleration_max=_num(
            d.get("odom_acceleration_noise_max", 10 * acc), path, f"{key}.odom_acceleration_noise_max", lo=acc
        ),
        odom_angular_acceleration_max=_num(
            d.get("odom_angular_acceleration_noise_max", 10 * ang),
            path,
            f"{key}.odom_angular_acceleration_noise_max",
            lo=ang,
        ),
        fake_odom_translation_noise=_num(
            d.get("fake_odom_translation_noise", -1.0), path, f"{key}.fake_odom_translation_noise"
        ),
        fake_odom_rotation_noise=_num(
            d.get("fake_odom_rotation_noise", -1.0), path, f"{key}.fake_odom_rotation_noise"
        ),
        max_hamming_distance=_int(hamming, path, f"{key}.max_hamming_distance")
        if hamming is not None
        else None,
        unused_keys=tuple(unused),
    )


def read_bodies(cfg: dict[str, Any], path: Path) -> tuple[TagslamBody, ...]:
    defaults = None
    if cfg.get("body_defaults") is not None:
        bd = _map(cfg["body_defaults"], path, "body_defaults")
        if "position_noise" in bd and "rotation_noise" in bd:
            defaults = (
                _num(bd["position_noise"], path, "body_defaults.position_noise", lo=0.0),
                _num(bd["rotation_noise"], path, "body_defaults.rotation_noise", lo=0.0),
            )
    entries = cfg.get("bodies")
    if not isinstance(entries, list) or not entries:
        raise ConfigError(f"{path}: bodies is missing or empty; TagSLAM needs at least the rig body")
    bodies: list[TagslamBody] = []
    for item in entries:
        if not isinstance(item, dict):
            continue
        for name, d in item.items():
            if not isinstance(d, dict):
                continue  # TagSLAM skips entries that are not mappings
            bodies.append(_body(str(name), d, path, defaults))
    names = [b.name for b in bodies]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ConfigError(f"{path}: bodies lists {dup[0]!r} twice")
    return tuple(bodies)
