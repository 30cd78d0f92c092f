"""The run configuration's rules on tag detections and the odometry frame (``source`` keys), parsed.

Keys (all optional; docs/config.md):

- ``ignore_tags: [3, {ids: [7, 8], camera: cam1, start_ns: ..., end_ns: ...}]``: detections dropped;
- ``tag_id_remap: [{id: 5, to: 105, camera: cam0, start_ns: ..., end_ns: ...}]``: an id that stands
  for another tag during the given times (``camera``, ``start_ns``, ``end_ns`` optional);
- ``tag_ids: [0, 1, 2]``: only these ids are used;
- ``odometry_frame: {position: [x, y, z], quat_xyzw: [qx, qy, qz, qw]}``: T_body_odom of the
  odometry topic (``source.topics.odometry``), TagSLAM's ``T_body_odom``.

Errors name the file and the dotted key (``source.ignore_tags[1].camera``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

from tagvio.errors import ConfigError
from tagvio.pipeline.tag_filter import IgnoreRule, RemapRule
from tagvio.schema import Context

__all__ = ["RULE_KEYS", "parse_source_rules", "rule_dumper", "rule_parser", "source_rules_dict"]

RULE_KEYS = ("ignore_tags", "tag_id_remap", "tag_ids", "odometry_frame")
_NO_END = 2**63 - 1


def _list(value: Any, source: str, key: str) -> list[Any]:
    if value is None:
        return []
    if not isinstance(value, list):
        raise ConfigError(f"{source}: {key!r} must be a list, got {type(value).__name__} {value!r}")
    return value


def _map(value: Any, source: str, key: str, known: tuple[str, ...]) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise ConfigError(f"{source}: {key!r} must be a mapping, got {type(value).__name__} {value!r}")
    unknown = [k for k in value if k not in known]
    if unknown:
        raise ConfigError(
            f"{source}: unknown key '{key}.{unknown[0]}' (known keys under {key}: {', '.join(known)})"
        )
    return value


def _int(value: Any, source: str, key: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ConfigError(f"{source}: {key!r} must be an integer >= 0, got {value!r}")
    return int(value)


def _window(d: Mapping[str, Any], source: str, key: str) -> dict[str, Any]:
    cam = d.get("camera")
    if cam is not None and (not isinstance(cam, str) or not cam):
        raise ConfigError(f"{source}: '{key}.camera' must be a camera name such as cam0, got {cam!r}")
    out: dict[str, Any] = {"camera": cam}
    for k in ("start_ns", "end_ns"):
        if d.get(k) is not None:
            out[k] = _int(d[k], source, f"{key}.{k}")
    if out.get("start_ns", 0) > out.get("end_ns", _NO_END):
        raise ConfigError(f"{source}: {key!r}: start_ns {out['start_ns']} is after end_ns {out['end_ns']}")
    return out


def _ignore(e: Any, source: str, key: str) -> IgnoreRule:
    if isinstance(e, int) and not isinstance(e, bool):
        return IgnoreRule(frozenset({_int(e, source, key)}))
    d = _map(e, source, key, ("ids", "camera", "start_ns", "end_ns"))
    ids = [
        _int(v, source, f"{key}.ids[{i}]") for i, v in enumerate(_list(d.get("ids"), source, f"{key}.ids"))
    ]
    if not ids:
        raise ConfigError(f"{source}: {key!r} needs ids: a list of the tag ids to drop")
    return IgnoreRule(frozenset(ids), **_window(d, source, key))


def _remap(e: Any, source: str, key: str) -> RemapRule:
    d = _map(e, source, key, ("id", "to", "camera", "start_ns", "end_ns"))
    if d.get("id") is None or d.get("to") is None:
        raise ConfigError(f"{source}: {key!r} needs id (as detected) and to (the tag it stands for)")
    return RemapRule(
        _int(d["id"], source, f"{key}.id"), _int(d["to"], source, f"{key}.to"), **_window(d, source, key)
    )


def parse_pose7(value: Any, source: str, key: str) -> tuple[float, ...] | None:
    if value is None:
        return None
    d = _map(value, source, key, ("position", "quat_xyzw"))
    p, q = d.get("position"), d.get("quat_xyzw")
    ok = isinstance(p, list) and len(p) == 3 and isinstance(q, list) and len(q) == 4
    vals = list(p) + list(q) if ok else []  # type: ignore[arg-type]
    if not ok or any(
        isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) for v in vals
    ):
        raise ConfigError(
            f"{source}: {key!r} needs position [x, y, z] and quat_xyzw [qx, qy, qz, qw] (numbers)"
        )
    n = math.sqrt(sum(float(v) ** 2 for v in vals[3:]))
    if abs(n - 1.0) > 1e-3:
        raise ConfigError(f"{source}: '{key}.quat_xyzw' has norm {n:.6g}; it must be a unit quaternion")
    return tuple([float(v) for v in vals[:3]] + [float(v) / n for v in vals[3:]])


def parse_source_rules(d: Mapping[str, Any], source: str) -> dict[str, Any]:
    """The :class:`~tagvio.pipeline.config.SourceConfig` fields of :data:`RULE_KEYS` in ``d``."""
    ids = d.get("tag_ids")
    return {
        "ignore_tags": tuple(
            _ignore(e, source, f"source.ignore_tags[{i}]")
            for i, e in enumerate(_list(d.get("ignore_tags"), source, "source.ignore_tags"))
        ),
        "tag_id_remap": tuple(
            _remap(e, source, f"source.tag_id_remap[{i}]")
            for i, e in enumerate(_list(d.get("tag_id_remap"), source, "source.tag_id_remap"))
        ),
        "tag_ids": (
            tuple(
                _int(v, source, f"source.tag_ids[{i}]")
                for i, v in enumerate(_list(ids, source, "source.tag_ids"))
            )
            if ids is not None
            else None
        ),
        "odometry_frame": parse_pose7(d.get("odometry_frame"), source, "source.odometry_frame"),
    }


def _rule_dict(r: IgnoreRule | RemapRule) -> dict[str, Any]:
    out: dict[str, Any] = (
        {"ids": sorted(r.ids)} if isinstance(r, IgnoreRule) else {"id": r.tag_id, "to": r.to}
    )
    if r.camera is not None:
        out["camera"] = r.camera
    if r.start_ns != 0:
        out["start_ns"] = r.start_ns
    if r.end_ns != _NO_END:
        out["end_ns"] = r.end_ns
    return out


def source_rules_dict(src: Any) -> dict[str, Any]:
    """The :data:`RULE_KEYS` of a ``SourceConfig`` as a plain mapping that parses back to them."""
    pose = src.odometry_frame
    return {
        "ignore_tags": [_rule_dict(r) for r in src.ignore_tags],
        "tag_id_remap": [_rule_dict(r) for r in src.tag_id_remap],
        "tag_ids": list(src.tag_ids) if src.tag_ids is not None else None,
        "odometry_frame": (
            {"position": list(pose[:3]), "quat_xyzw": list(pose[3:])} if pose is not None else None
        ),
    }


def rule_parser(name: str) -> Callable[[Any, Context, str], Any]:
    """The schema's ``parse`` hook of the rule key ``name`` (one of :data:`RULE_KEYS`)."""
    return lambda value, ctx, key: parse_source_rules({name: value}, ctx.source)[name]


def rule_dumper(name: str) -> Callable[[Any], Any]:
    """The schema's ``dump`` hook of the rule key ``name``: a value that parses back to it."""

    def dump(value: Any) -> Any:
        if name in ("ignore_tags", "tag_id_remap"):
            return [_rule_dict(r) for r in value]
        if value is None:
            return None
        if name == "tag_ids":
            return list(value)
        return {"position": list(value[:3]), "quat_xyzw": list(value[3:])}

    return dump
