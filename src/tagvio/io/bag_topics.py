"""Bag topics: what a bag holds (:func:`list_topics`) and which topics a run reads (:class:`BagTopics`).

A bag is a ROS 1 ``.bag`` file, a ROS 2 bag folder (``metadata.yaml`` with sqlite3 or mcap storage),
or a bare ROS 2 storage file (``.db3``, ``.mcap``). Errors of the rosbags library are re-raised as
:class:`~tagvio.errors.BagError` naming the file and what to do.
"""

from __future__ import annotations

import sqlite3
import struct
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tagvio.errors import BagError
from tagvio.io.bag_msgs import (
    GROUND_TRUTH_TYPES,
    IMAGE_TYPES,
    IMU_TYPE,
    ODOMETRY,
    TAG_TYPES,
    TF_MESSAGE,
    TF_TYPES,
    make_typestore,
)
from tagvio.io.yamlio import load_yaml

__all__ = ["BagTopics", "TopicInfo", "bag_kind", "list_topics", "open_reader", "resolve_topics",
           "tf_frame_pairs"]


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a bag: name, message type (rosbags' normalized name), message count."""

    name: str
    msgtype: str
    count: int


@dataclass(frozen=True)
class BagTopics:
    """The topics to read. ``None`` means "select automatically"; ``""``/``{}`` means "none".

    ``images`` and ``tags`` map camera names (``cam0``, ``cam1``, ...) to topics. Automatic selection
    takes the only ``sensor_msgs/Imu`` topic, the image topics in sorted order as cam0, cam1, ...
    (a raw topic wins over its ``/compressed`` twin; two image topics in one namespace, such as
    ``image_raw`` and ``image_rect``, are ambiguous), the tag topics matched to those cameras by the
    longest shared namespace (or in sorted order), and the only ground-truth topic
    (PoseStamped/TransformStamped/Odometry). Where that is ambiguous a :class:`BagError` lists the
    candidates. ``odometry``: a ``nav_msgs/Odometry`` topic of the body's odometry (``T_o_b``, the
    estimator's relative-pose measurements); never selected automatically (``""``, the default:
    none), and left out of the automatic ground-truth choice.
    """

    imu: str | None = None
    images: Mapping[str, str] | None = None
    tags: Mapping[str, str] | None = None
    ground_truth: str | None = None
    odometry: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {"imu": self.imu, "images": None if self.images is None else dict(self.images),
                "tags": None if self.tags is None else dict(self.tags), "ground_truth": self.ground_truth,
                "odometry": self.odometry}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], source: str = "topics") -> BagTopics:
        unknown = set(d) - {"imu", "images", "tags", "ground_truth", "odometry"}
        if unknown:
            raise BagError(f"{source}: unknown keys {sorted(unknown)}; allowed: imu, images, tags, "
                           "ground_truth, odometry")
        images, tags = d.get("images"), d.get("tags")
        for key, m in (("images", images), ("tags", tags)):
            if m is not None and not isinstance(m, Mapping):
                raise BagError(f"{source}: {key} must map camera names to topics, got {m!r}")
        return cls(d.get("imu"), None if images is None else {str(k): str(v) for k, v in images.items()},
                   None if tags is None else {str(k): str(v) for k, v in tags.items()},
                   d.get("ground_truth"), str(d.get("odometry") or ""))


def bag_kind(path: Path) -> str | None:
    """``"rosbag1"``, ``"rosbag2"`` (folder with metadata.yaml), ``"db3"``, ``"mcap"`` or None."""
    if path.is_dir():
        return "rosbag2" if (path / "metadata.yaml").is_file() else None
    return {".bag": "rosbag1", ".db3": "db3", ".mcap": "mcap"}.get(path.suffix.lower())


@contextmanager
def open_reader(path: str | Path) -> Iterator[Any]:
    """An open ``rosbags.highlevel.AnyReader`` on ``path``; rosbags' errors become BagError."""
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.rosbag1 import ReaderError as Reader1Error
    from rosbags.rosbag2 import ReaderError as Reader2Error
    from rosbags.serde import SerdeError
    from rosbags.typesys import TypesysError

    p = Path(path)
    if not p.exists():
        raise BagError(f"{p}: bag not found; give a .bag file, a ROS 2 bag folder or a .db3/.mcap file")
    kind = bag_kind(p)
    if kind is None:
        raise BagError(f"{p}: not a bag: expected a ROS 1 .bag file, a ROS 2 bag folder with "
                       "metadata.yaml, or a .db3/.mcap file")
    # What rosbags, sqlite3 and struct raise on truncated or corrupt files (bags carry no checksums:
    # damage inside a message's payload goes unnoticed).
    # A corrupt length field makes a reader allocate a buffer of that length: MemoryError. rosbags
    # reads ROS 2 sqlite3 storage through apsw.
    errors: tuple[type[BaseException], ...] = (
        AnyReaderError, Reader1Error, Reader2Error, SerdeError, TypesysError, sqlite3.DatabaseError,
        struct.error, ValueError, AssertionError, EOFError, OSError, MemoryError, OverflowError,
        *_apsw_errors())
    # Opening runs rosbags' code only: a corrupt message definition fails there in any way.
    open_errors: tuple[type[BaseException], ...] = (*errors, KeyError, IndexError, TypeError, AttributeError,
                                                    RecursionError)
    try:
        reader = AnyReader([p], default_typestore=make_typestore(1 if kind == "rosbag1" else 2))
        reader.open()
    except open_errors as exc:
        raise BagError(
            f"{p}: cannot open the bag ({type(exc).__name__}: {exc}); it may be truncated or corrupt: "
            "re-copy it, or for ROS 1 run `rosbag reindex` / for ROS 2 `ros2 bag reindex`"
        ) from exc
    try:
        yield reader
    except errors as exc:
        raise BagError(
            f"{p}: reading failed ({type(exc).__name__}: {exc}); the bag may be truncated or corrupt: "
            "re-copy it or reindex it (`rosbag reindex`, `ros2 bag reindex`)"
        ) from exc
    finally:
        reader.close()


def _apsw_errors() -> tuple[type[Exception], ...]:
    try:
        import apsw
    except ImportError:  # pragma: no cover - rosbags' sqlite3 storage needs it
        return ()
    return (apsw.Error,)


def topic_infos(reader: Any) -> list[TopicInfo]:
    """The topics of an open reader, sorted by name."""
    return sorted((TopicInfo(name, str(info.msgtype), int(info.msgcount or 0))
                   for name, info in reader.topics.items()), key=lambda t: t.name)


def list_topics(path: str | Path) -> list[TopicInfo]:
    """The topics of a bag with message type and count, sorted by name."""
    with open_reader(path) as reader:
        return topic_infos(reader)


def tf_frame_pairs(path: str | Path, topic: str = "/tf", limit: int = 2000) -> list[str]:
    """The ``parent -> child`` frame pairs in the first ``limit`` messages of a TFMessage topic."""
    pairs: set[str] = set()
    with open_reader(path) as reader:
        conns = [c for c in reader.connections
                 if c.topic == topic and c.msgtype in TF_TYPES]
        if not conns:  # rosbags reads every topic when given no connection
            return []
        for k, (conn, _, raw) in enumerate(reader.messages(connections=conns)):
            if k >= limit:
                break
            for tr in reader.deserialize(raw, conn.msgtype).transforms:
                pairs.add(f"{tr.header.frame_id.strip('/')} -> {tr.child_frame_id.strip('/')}")
    return sorted(pairs)


def _listing(infos: list[TopicInfo]) -> str:
    return "; ".join(f"{t.name} [{t.msgtype}, {t.count}]" for t in infos) or "no topics"


def _shared_prefix(a: str, b: str) -> int:
    n = 0
    for x, y in zip(a.strip("/").split("/"), b.strip("/").split("/")):
        if x != y:
            break
        n += 1
    return n


def _auto_single(infos: list[TopicInfo], types: tuple[str, ...], what: str, option: str,
                 path: Path) -> str | None:
    cands = [t for t in infos if t.msgtype in types]
    if not cands:
        return None
    if len(cands) > 1:
        raise BagError(
            f"{path}: {len(cands)} {what} topics, choose one: {_listing(cands)} "
            f"(tagvio run/inspect --topics {option}=TOPIC, config key source.topics.{option}; "
            f"BagTopics({option}=...))"
        )
    return cands[0].name


def _auto_images(infos: list[TopicInfo], path: Path) -> dict[str, str]:
    names = {t.name for t in infos if t.msgtype in IMAGE_TYPES}
    chosen = sorted(n for n in names if not (n.endswith("/compressed") and n[: -len("/compressed")] in names))
    by_ns: dict[str, list[str]] = {}
    for n in chosen:
        by_ns.setdefault(n.rsplit("/", 1)[0], []).append(n)
    same = [v for v in by_ns.values() if len(v) > 1]
    if same:  # /camera/image_raw and /camera/image_rect: one camera, two streams
        raise BagError(
            f"{path}: image topics {same[0]} look like one camera (same namespace); choose the topic of "
            "each camera with --topics cam0=TOPIC (tagvio run/inspect; config key source.topics.images; "
            "BagTopics(images={'cam0': ...}))"
        )
    return {f"cam{i}": n for i, n in enumerate(chosen)}


def _auto_tags(infos: list[TopicInfo], images: Mapping[str, str], path: Path) -> dict[str, str]:
    tags = sorted(t.name for t in infos if t.msgtype in TAG_TYPES)
    if not tags:
        return {}
    if not images:
        return {f"cam{i}": n for i, n in enumerate(tags)}
    out: dict[str, str] = {}
    for topic in tags:
        scores = {cam: _shared_prefix(topic, img) for cam, img in images.items()}
        best = max(scores.values())
        cams = [c for c, s in scores.items() if s == best]
        if best > 0 and len(cams) == 1 and cams[0] not in out:
            out[cams[0]] = topic
        else:
            out = {}
            break
    if out:
        return out
    if len(tags) == len(images):
        return dict(zip(sorted(images), tags))
    raise BagError(
        f"{path}: cannot tell which camera each tag topic belongs to: tags {tags}, images "
        f"{dict(images)}; give --topics cam0.tags=TOPIC (tagvio run/inspect; config key source.topics.tags; "
        "BagTopics(tags={'cam0': ...}))"
    )


def _check(infos: list[TopicInfo], topic: str, types: tuple[str, ...], what: str, path: Path) -> None:
    by_name = {t.name: t for t in infos}
    if topic not in by_name:
        raise BagError(f"{path}: topic {topic!r} ({what}) is not in the bag; it holds: {_listing(infos)}")
    if by_name[topic].msgtype in TF_TYPES and TF_MESSAGE not in types:
        raise BagError(f"{path}: topic {topic!r} is a tf2_msgs/TFMessage, not a ground-truth topic; "
                       "evaluate a run against one of its frame pairs with tagvio evaluate "
                       "RUN/trajectory.tum BAG --ref-topic /tf:PARENT.CHILD (tagvio inspect --tf-frames "
                       "PARENT CHILD shows it as ground truth; tagvio run: source.tf_frames: [PARENT, "
                       "CHILD] in the run configuration)")
    if by_name[topic].msgtype not in types:
        raise BagError(
            f"{path}: topic {topic!r} has type {by_name[topic].msgtype}, expected {what} "
            f"({' or '.join(types)})"
        )


def read_topics_file(path: Path) -> BagTopics | None:
    """A ``topics.yaml`` (BagTopics as YAML) if it exists, else None."""
    if not path.is_file():
        return None
    d = load_yaml(path, error=BagError)
    if not isinstance(d, Mapping):
        raise BagError(f"{path}: expected a mapping with imu, images, tags, ground_truth")
    return BagTopics.from_dict(d, source=str(path))


def resolve_topics(infos: list[TopicInfo], requested: BagTopics | None, path: Path, *,
                   tf: bool = False) -> BagTopics:
    """Fill the automatic (``None``) fields of ``requested`` and check every named topic exists with
    a supported type. Returns a BagTopics without None fields (``""``/``{}`` for absent sensors).
    With ``tf`` (a frame pair chosen), ground truth comes from a TFMessage topic (default ``/tf``)."""
    req = requested or BagTopics()
    imu = req.imu if req.imu is not None else _auto_single(infos, (IMU_TYPE,), "IMU", "imu", path)
    images = dict(req.images) if req.images is not None else _auto_images(infos, path)
    tags = dict(req.tags) if req.tags is not None else _auto_tags(infos, images, path)
    gt_types = TF_TYPES if tf else GROUND_TRUTH_TYPES
    odom = req.odometry
    gt: str | None
    if req.ground_truth is not None:
        gt = req.ground_truth
    elif tf:
        gt = "/tf"
    else:
        gt = _auto_single([i for i in infos if i.name != odom], GROUND_TRUTH_TYPES, "ground-truth",
                          "ground_truth", path)
    if imu:
        _check(infos, imu, (IMU_TYPE,), "IMU", path)
    for cam, topic in images.items():
        _check(infos, topic, IMAGE_TYPES, f"images of {cam}", path)
    for cam, topic in tags.items():
        _check(infos, topic, TAG_TYPES, f"tag detections of {cam}", path)
    if gt:
        _check(infos, gt, gt_types, "ground truth", path)
    if odom:
        _check(infos, odom, (ODOMETRY,), "odometry (source.topics.odometry)", path)
    return BagTopics(imu or "", images, tags, gt or "", odom)
