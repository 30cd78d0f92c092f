"""TagSLAM's configuration files read as they are: ``tagslam.yaml``, ``cameras.yaml``, ``camera_poses.yaml``.

What each key means was checked against TagSLAM's sources (berndpfrommer/tagslam: ``body.cpp``,
``board.cpp``, ``staggered_board.cpp``, ``tag.cpp``, ``yaml.cpp``, ``geometry.cpp``, ``pose_noise.cpp``,
``odometry_processor.cpp``, ``tagslam.cpp``):

- A pose is ``{position: {x, y, z}, rotation: {x, y, z}}``; ``rotation`` is a rotation vector (axis
  times angle, rad). Its noise is ``position_noise`` / ``rotation_noise`` (standard deviations per
  axis, m and rad, in the pose's own frame: GTSAM's ``Pose3`` tangent ``[rotation, position]``) or
  ``R``: the 6x6 upper-triangular square root of the information matrix in that order, written
  row by row (covariance ``inv(R^T R)``).
- A body's ``pose`` is T_map_body (static bodies only); a tag's ``pose`` is T_body_tag; a camera's
  pose in ``camera_poses.yaml`` is T_rigbody_camera (TagSLAM publishes it as the tf ``rig ->
  camera`` and writes ``T_cam_body`` as its inverse).
- ``board``: tag ``tag_start_id + row * tag_columns + col`` has its centre at ``(col, row, 0) *
  tag_size * (1 + tag_spacing)`` in the board frame, no rotation; ``staggered_board``: only the
  columns ``col = row % 2, row % 2 + 2, ...`` hold a tag, ids counted in that order, centre at
  ``(col, -row, 0) * tag_size * (1 + tag_spacing)``. The optional ``board.pose`` is T_board_body,
  so T_body_tag = inv(board.pose) * T_board_tag. Board tags' noise: ``tag_position_noise`` /
  ``tag_rotation_noise`` (relative to the body).
- A tag without ``size`` takes its body's ``default_tag_size``; tags seen but listed nowhere join
  the ``default_body`` (unless in its ``ignore_tags``) with its ``default_tag_size``, and are
  ignored when there is no default body.
- Times (``tag_id_remap``, ``squash``) are ROS times ``"sec.nsec"`` with 9 digits of nanoseconds.

This module only reads and checks; :mod:`tagvio.interop.tagslam` turns the result into tagvio's files.
Errors name the file and the key.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from tagvio.errors import CalibrationError, ConfigError
from tagvio.interop.tagslam_bodies import read_bodies
from tagvio.interop.tagslam_yaml import (
    TagslamBody,
    TagslamCamera,
    TagslamFiles,
    TagslamPose,
    TagslamRemap,
    TagslamSquash,
    TagslamTag,
    _bool,
    _ids,
    _int,
    _load,
    _map,
    _num,
    _pose,
    ros_time_ns,
)
from tagvio.io.calibration import make_camera

__all__ = [
    "TagslamBody",
    "TagslamCamera",
    "TagslamFiles",
    "TagslamPose",
    "TagslamRemap",
    "TagslamSquash",
    "TagslamTag",
    "read_tagslam",
]


# ------------------------------------------------------------------------------------ cameras

_CAMERA_KEYS = {
    "camera_model",
    "intrinsics",
    "distortion_model",
    "distortion_coeffs",
    "resolution",
    "rostopic",
    "tagtopic",
    "rig_body",
    "wiggle_rotation",
    "wiggle_translation",
}


def _cameras(path: Path, poses_path: Path) -> tuple[TagslamCamera, ...]:
    cfg = _load(path)
    assert cfg is not None
    poses = _load(poses_path, required=False) or {}
    cams: list[TagslamCamera] = []
    for name, c in cfg.items():
        if not isinstance(c, dict):
            raise ConfigError(f"{path}: {name} must be a mapping of camera fields, got {c!r}")
        for k in ("tagtopic", "rig_body"):
            if not c.get(k):
                raise ConfigError(f"{path}: {name}.{k} is missing; TagSLAM needs it for every camera")
        try:
            cam = make_camera(
                path,
                f"{name}.",
                c.get("camera_model", "pinhole"),
                c.get("distortion_model", "none"),
                c.get("distortion_coeffs", []),
                c.get("intrinsics"),
                c.get("resolution"),
            )
        except CalibrationError as exc:
            raise ConfigError(str(exc)) from None
        pose = None
        entry = poses.get(name)
        if isinstance(entry, dict) and entry.get("pose") is not None:
            pose = _pose(entry["pose"], poses_path, f"{name}.pose", None)
        wiggle = None
        if c.get("wiggle_rotation") is not None or c.get("wiggle_translation") is not None:
            wiggle = (
                _num(c.get("wiggle_rotation", 0.0), path, f"{name}.wiggle_rotation", lo=0.0),
                _num(c.get("wiggle_translation", 0.0), path, f"{name}.wiggle_translation", lo=0.0),
            )
        cams.append(
            TagslamCamera(
                str(name),
                cam,
                str(c["tagtopic"]).strip(),
                str(c.get("rostopic") or ""),
                str(c["rig_body"]),
                pose,
                wiggle,
                tuple(f"{name}.{k}" for k in sorted(set(c) - _CAMERA_KEYS)),
            )
        )
    if not cams:
        raise ConfigError(f"{path}: no cameras")
    return tuple(cams)


# ------------------------------------------------------------------------------------ the rest


def _remaps(cfg: dict[str, Any], path: Path) -> tuple[TagslamRemap, ...]:
    v = cfg.get("tag_id_remap")
    if v is None:
        return ()
    if not isinstance(v, list):
        raise ConfigError(f"{path}: tag_id_remap must be a list of {{id, remaps: [...]}}, got {v!r}")
    out: list[TagslamRemap] = []
    for i, e in enumerate(v):
        if not isinstance(e, dict):
            continue
        key = f"tag_id_remap[{i}]"
        if "id" not in e:
            raise ConfigError(f"{path}: {key}.id is missing (the id as detected)")
        tid = _int(e["id"], path, f"{key}.id")
        for j, r in enumerate(e.get("remaps") or []):
            if not isinstance(r, dict):
                continue
            rk = f"{key}.remaps[{j}]"
            if "remap_id" not in r:
                raise ConfigError(f"{path}: {rk}.remap_id is missing (the id the detection stands for)")
            start = ros_time_ns(r["start_time"], path, f"{rk}.start_time") if "start_time" in r else 0
            end = ros_time_ns(r["end_time"], path, f"{rk}.end_time") if "end_time" in r else 0
            cam = r.get("camera")
            out.append(
                TagslamRemap(
                    tid, _int(r["remap_id"], path, f"{rk}.remap_id"), str(cam) if cam else None, start, end
                )
            )
    return tuple(out)


def _squashes(cfg: dict[str, Any], path: Path) -> tuple[TagslamSquash, ...]:
    v = cfg.get("squash")
    if v is None:
        return ()
    if not isinstance(v, list):
        raise ConfigError(f"{path}: squash must be a list of {{tags, camera, time}}, got {v!r}")
    out: list[TagslamSquash] = []
    for i, e in enumerate(v):
        d = _map(e, path, f"squash[{i}]")
        t = ros_time_ns(d["time"], path, f"squash[{i}].time") if d.get("time") is not None else None
        cam = d.get("camera")
        if t is None and not cam:
            raise ConfigError(f"{path}: squash[{i}] has neither time nor camera; TagSLAM needs one of them")
        out.append(
            TagslamSquash(_ids(d.get("tags"), path, f"squash[{i}].tags"), str(cam) if cam else None, t)
        )
    return tuple(out)


_TOP_KEYS = {
    "tagslam_parameters",
    "body_defaults",
    "default_body",
    "bodies",
    "amnesia",
    "tag_id_remap",
    "squash",
    "max_hamming_distance",
    "warn_ignore_tags",
}


def read_tagslam(folder: str | Path) -> TagslamFiles:
    """Read and check a TagSLAM configuration folder (``tagslam.yaml``, ``cameras.yaml``,
    ``camera_poses.yaml``; the last may be absent: every camera pose unknown)."""
    root = Path(folder)
    if not root.is_dir():
        raise ConfigError(
            f"{root}: not a folder; give the folder holding tagslam.yaml, cameras.yaml and camera_poses.yaml"
        )
    path = root / "tagslam.yaml"
    cfg = _load(path)
    assert cfg is not None
    if isinstance(cfg.get("tag_poses"), dict):  # some setups nest the bodies under tag_poses
        cfg = {**cfg, **cfg["tag_poses"]}
    bodies = read_bodies(cfg, path)
    default = cfg.get("default_body")
    if default is not None:
        default = str(default)
        body = next((b for b in bodies if b.name == default), None)
        if body is None:
            raise ConfigError(
                f"{path}: default_body {default!r} is not among the bodies "
                f"({', '.join(b.name for b in bodies)})"
            )
        if body.default_tag_size <= 0.0:
            raise ConfigError(
                f"{path}: bodies.{default}.default_tag_size is missing; the default body needs "
                "one (the size of tags seen but listed nowhere)"
            )
    params = cfg.get("tagslam_parameters") or {}
    params = dict(_map(params, path, "tagslam_parameters"))
    cameras = _cameras(root / "cameras.yaml", root / "camera_poses.yaml")
    names = {b.name for b in bodies}
    for c in cameras:
        if c.rig_body not in names:
            raise ConfigError(
                f"{root / 'cameras.yaml'}: {c.name}.rig_body {c.rig_body!r} is not a body of "
                f"{path} ({', '.join(sorted(names))})"
            )
    hamming = cfg.get("max_hamming_distance")
    return TagslamFiles(
        folder=root,
        bodies=bodies,
        default_body=default,
        cameras=cameras,
        parameters=params,
        amnesia=_bool(cfg.get("amnesia", False), path, "amnesia"),
        max_hamming_distance=_int(hamming, path, "max_hamming_distance") if hamming is not None else None,
        remaps=_remaps(cfg, path),
        squashes=_squashes(cfg, path),
        other_keys=tuple(sorted(str(k) for k in set(cfg) - _TOP_KEYS - {"tag_poses"})),
    )
