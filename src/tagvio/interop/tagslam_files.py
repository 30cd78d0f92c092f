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

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from tagvio.errors import CalibrationError, ConfigError
from tagvio.geometry.camera import PinholeCamera
from tagvio.geometry.lie import se3_from_rt, se3_inv, so3_exp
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

FloatArray = NDArray[np.float64]

#: TagSLAM's ``tag_bits`` (bits per side of the code) to the AprilTag 3 family.
FAMILY_OF_BITS = {6: "tag36h11", 5: "tag25h9", 4: "tag16h5"}
BODY_TYPES = ("simple", "board", "staggered_board")


class _Num(float):
    """A float that keeps the text YAML read it from (ROS times need all their digits)."""

    text: str = ""


class _Loader(yaml.SafeLoader):
    """SafeLoader keeping the source text of floats, and reading ``1e-5`` as a number as yaml-cpp does."""


def _float(loader: yaml.SafeLoader, node: yaml.Node) -> float:
    text = str(loader.construct_scalar(node))  # type: ignore[arg-type]
    value = _Num(yaml.SafeLoader.construct_yaml_float(loader, node))  # type: ignore[arg-type]
    value.text = text
    return value


_Loader.add_constructor("tag:yaml.org,2002:float", _float)
_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float", re.compile(r"^[-+]?[0-9]+(?:\.[0-9]*)?[eE][-+]?[0-9]+$"), list("-+0123456789")
)


@dataclass(frozen=True)
class TagslamPose:
    """A pose (4, 4) with its covariance (6, 6) in GTSAM's tangent order [rotation, position], or None."""

    T: FloatArray
    cov: FloatArray | None = None


@dataclass(frozen=True)
class TagslamTag:
    """A tag of a body: id, family (from ``bits``), edge length, T_body_tag or None (pose unknown)."""

    tag_id: int
    family: str
    size: float
    pose: TagslamPose | None


@dataclass(frozen=True)
class TagslamBody:
    """One entry of ``bodies``: ``pose`` is T_map_body (static bodies), tags in the body frame."""

    name: str
    type: str
    is_static: bool
    default_tag_size: float
    pose: TagslamPose | None
    tags: tuple[TagslamTag, ...]
    ignore_tags: frozenset[int] = frozenset()
    odom_topic: str = ""
    odom_frame_id: str = ""
    T_body_odom: FloatArray = field(default_factory=lambda: np.eye(4))
    odom_translation_noise: float = -1.0
    odom_rotation_noise: float = -1.0
    odom_acceleration: float = 5.0
    odom_angular_acceleration: float = 5.0
    fake_odom_translation_noise: float = -1.0
    fake_odom_rotation_noise: float = -1.0
    max_hamming_distance: int | None = None
    unused_keys: tuple[str, ...] = ()


@dataclass(frozen=True)
class TagslamCamera:
    """One camera of ``cameras.yaml`` with its pose from ``camera_poses.yaml`` (T_rig_cam) or None."""

    name: str
    camera: PinholeCamera
    tagtopic: str
    rostopic: str
    rig_body: str
    pose: TagslamPose | None
    wiggle: tuple[float, float] | None = None  # (rotation rad, translation m)
    unused_keys: tuple[str, ...] = ()


@dataclass(frozen=True)
class TagslamRemap:
    """``tag_id_remap``: detections of ``tag_id`` are ``remap_id`` in [start_ns, end_ns] (camera or all)."""

    tag_id: int
    remap_id: int
    camera: str | None
    start_ns: int
    end_ns: int


@dataclass(frozen=True)
class TagslamSquash:
    """``squash``: detections of ``tags`` dropped, at time ``t_ns`` (or always), on ``camera`` (or all)."""

    tags: tuple[int, ...]
    camera: str | None
    t_ns: int | None


@dataclass(frozen=True)
class TagslamFiles:
    """Everything the three files say, checked."""

    folder: Path
    bodies: tuple[TagslamBody, ...]
    default_body: str | None
    cameras: tuple[TagslamCamera, ...]
    parameters: dict[str, Any]
    amnesia: bool
    max_hamming_distance: int | None
    remaps: tuple[TagslamRemap, ...]
    squashes: tuple[TagslamSquash, ...]
    other_keys: tuple[str, ...]

    def body(self, name: str) -> TagslamBody | None:
        return next((b for b in self.bodies if b.name == name), None)


# ------------------------------------------------------------------------------------ scalars


def _load(path: Path, required: bool = True) -> dict[str, Any] | None:
    if not path.is_file():
        if required:
            raise ConfigError(
                f"{path}: not found; a TagSLAM configuration folder holds tagslam.yaml, "
                "cameras.yaml and camera_poses.yaml"
            )
        return None
    try:
        data = yaml.load(path.read_text(encoding="utf-8"), Loader=_Loader)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark
        where = f" line {mark.line + 1}" if mark is not None else ""
        raise ConfigError(f"{path}:{where}: invalid YAML: {exc.problem or exc}; fix the file") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: invalid YAML: {exc}; fix the file") from None
    if data is None and not required:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of keys at the top level, got {type(data).__name__}")
    return data


def _num(v: Any, path: Path, key: str, *, lo: float = -math.inf) -> float:
    if isinstance(v, str):
        try:
            v = float(v)
        except ValueError:
            pass
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(float(v)):
        raise ConfigError(f"{path}: {key} must be a number, got {v!r}")
    if float(v) < lo:
        raise ConfigError(f"{path}: {key} = {v} must be >= {lo:g}")
    return float(v)


def _int(v: Any, path: Path, key: str) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise ConfigError(f"{path}: {key} must be an integer, got {v!r}")
    return int(v)


def _bool(v: Any, path: Path, key: str) -> bool:
    if not isinstance(v, bool):
        raise ConfigError(f"{path}: {key} must be true or false, got {v!r}")
    return v


def _map(v: Any, path: Path, key: str) -> dict[str, Any]:
    if not isinstance(v, dict):
        raise ConfigError(f"{path}: {key} must be a mapping, got {v!r}")
    return v


def _xyz(v: Any, path: Path, key: str) -> FloatArray:
    d = _map(v, path, key)
    missing = [a for a in "xyz" if a not in d]
    if missing:
        raise ConfigError(f"{path}: {key} needs x, y and z (missing {', '.join(missing)})")
    return np.array([_num(d[a], path, f"{key}.{a}") for a in "xyz"])


def ros_time_ns(v: Any, path: Path, key: str) -> int:
    """A ROS time ``sec.nsec`` (9 digits of nanoseconds, as TagSLAM requires) as integer nanoseconds."""
    text = v.text if isinstance(v, _Num) else str(v)
    m = re.fullmatch(r"\s*(\d+)\.(\d{9})\s*", text)
    if m is None:
        raise ConfigError(
            f"{path}: {key} = {text!r} is not a ROS time 'sec.nsec' with 9 digits of "
            "nanoseconds (e.g. 1559249480.202706223)"
        )
    return int(m.group(1)) * 1_000_000_000 + int(m.group(2))


def _ids(v: Any, path: Path, key: str) -> tuple[int, ...]:
    if v is None:
        return ()
    if not isinstance(v, list):
        raise ConfigError(f"{path}: {key} must be a list of tag ids, got {v!r}")
    return tuple(_int(x, path, f"{key}[{i}]") for i, x in enumerate(v))


# ------------------------------------------------------------------------------------ poses


def _transform(d: dict[str, Any], path: Path, key: str) -> FloatArray:
    if "position" not in d or "rotation" not in d:
        raise ConfigError(f"{path}: {key} needs position and rotation (rotation: a rotation vector, rad)")
    p = _xyz(d["position"], path, f"{key}.position")
    r = _xyz(d["rotation"], path, f"{key}.rotation")
    return se3_from_rt(so3_exp(r), p)


def _noise(d: dict[str, Any], path: Path, key: str) -> FloatArray | None:
    if d.get("position_noise") is not None and d.get("rotation_noise") is not None:
        p = _xyz(d["position_noise"], path, f"{key}.position_noise")
        r = _xyz(d["rotation_noise"], path, f"{key}.rotation_noise")
        if np.any(p < 0) or np.any(r < 0):
            raise ConfigError(f"{path}: {key} noise must be >= 0 (standard deviations)")
        return np.diag(np.r_[r, p] ** 2)
    if d.get("R") is not None:
        vals = d["R"]
        if not isinstance(vals, list) or len(vals) != 36:
            raise ConfigError(
                f"{path}: {key}.R must be 36 numbers (a 6x6 matrix), got "
                f"{len(vals) if isinstance(vals, list) else vals!r}"
            )
        R = np.array([_num(x, path, f"{key}.R[{i}]") for i, x in enumerate(vals)]).reshape(6, 6)
        info = R.T @ R
        if np.linalg.matrix_rank(info) < 6:
            raise ConfigError(
                f"{path}: {key}.R is singular; it must be the square root of an information matrix"
            )
        return np.asarray(np.linalg.inv(info), dtype=np.float64)
    return None


def _pose(v: Any, path: Path, key: str, default_noise: tuple[float, float] | None) -> TagslamPose:
    d = _map(v, path, key)
    T = _transform(d, path, key)
    cov = _noise(d, path, key)
    if cov is None and default_noise is not None:
        pos, rot = default_noise
        cov = np.diag([rot**2] * 3 + [pos**2] * 3)
    return TagslamPose(T, cov)


# ------------------------------------------------------------------------------------ bodies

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
        odom_acceleration=_num(
            d.get("odom_acceleration_noise_min", d.get("odom_acceleration", 5.0)),
            path,
            f"{key}.odom_acceleration",
            lo=0.0,
        ),
        odom_angular_acceleration=_num(
            d.get("odom_angular_acceleration_noise_min", d.get("odom_angular_acceleration", 5.0)),
            path,
            f"{key}.odom_angular_acceleration",
            lo=0.0,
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


def _bodies(cfg: dict[str, Any], path: Path) -> tuple[TagslamBody, ...]:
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
    bodies = _bodies(cfg, path)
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
