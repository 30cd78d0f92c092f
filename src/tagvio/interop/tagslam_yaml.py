"""TagSLAM's YAML as TagSLAM reads it: the loader, scalars, ROS times, poses with their noise, and
the records :mod:`tagvio.interop.tagslam_files` returns (rules: that module's docstring)."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from tagvio.errors import ConfigError
from tagvio.geometry.camera import PinholeCamera
from tagvio.geometry.lie import se3_from_rt, so3_exp

__all__ = [
    "TagslamBody",
    "TagslamCamera",
    "TagslamFiles",
    "TagslamPose",
    "TagslamRemap",
    "TagslamSquash",
    "TagslamTag",
    "ros_time_ns",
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
    odom_acceleration: float = 5.0  # odom_acceleration_noise_min (or the older odom_acceleration)
    odom_angular_acceleration: float = 5.0
    odom_acceleration_max: float = 50.0  # odom_acceleration_noise_max (TagSLAM: 10x the floor)
    odom_angular_acceleration_max: float = 50.0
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
