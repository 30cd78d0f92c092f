"""Trajectories from ROS 1 / ROS 2 bags, as ``evo_ape bag`` reads them.

A pose topic is named as evo names it:

- a topic of ``geometry_msgs/PoseStamped``, ``geometry_msgs/PoseWithCovarianceStamped``,
  ``geometry_msgs/TransformStamped`` or ``nav_msgs/Odometry``: one pose per message, T_frame_child
  (the header's frame to the message's child or body frame);
- ``TOPIC:PARENT.CHILD`` (evo's tf ID, e.g. ``/tf:map.rig``, optionally ``:STATIC_TOPIC``, default
  ``/tf_static``): T_PARENT_CHILD from the ``tf2_msgs/TFMessage`` (or ROS 1 ``tf/tfMessage``) topic
  TOPIC. A pair published as one transform gives one pose per transform, as published; other frames
  of the same tree are composed along the path between them (:mod:`tagvio.io.bag_tf`: at the stamps
  of the path's sparsest dynamic transform, the others interpolated, static ones constant). evo
  samples its tf buffer at 10 Hz instead. Frame names are compared without a leading ``/``.

Times are the header stamps (integer ns, exact), poses in bag order, as evo reads them; what
happens to repeated or out-of-order stamps is the caller's ``on_disorder``
(:func:`tagvio.io.trajectory.apply_time_order`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from tagvio.errors import BagError
from tagvio.geometry.lie import se3_to_pos_quat_xyzw
from tagvio.io.bag_msgs import ODOMETRY, POSE_STAMPED, TF_TYPES, TRANSFORM_STAMPED, stamp_ns
from tagvio.io.bag_tf import chain_trajectory, read_tf_edges
from tagvio.io.bag_topics import TopicInfo, bag_kind, open_reader, topic_infos
from tagvio.io.csvio import QUAT_TOLERANCE
from tagvio.io.trajectory import TimeOrder, Trajectory, apply_time_order

__all__ = [
    "POSE_TYPES",
    "TF_TYPES",
    "PoseTopic",
    "is_bag",
    "parse_pose_topic",
    "pose_topic_choices",
    "read_bag_trajectory",
]

POSE_WITH_COV_STAMPED = "geometry_msgs/msg/PoseWithCovarianceStamped"
#: Message types with one pose each (rosbags' normalized names).
POSE_TYPES: tuple[str, ...] = (POSE_STAMPED, POSE_WITH_COV_STAMPED, TRANSFORM_STAMPED, ODOMETRY)


@dataclass(frozen=True)
class PoseTopic:
    """A parsed pose topic: ``topic`` and, for a tf ID, the ``parent`` and ``child`` frames."""

    topic: str
    parent: str | None = None
    child: str | None = None
    static_topic: str = "/tf_static"

    @property
    def is_tf(self) -> bool:
        return self.parent is not None

    def __str__(self) -> str:
        return f"{self.topic}:{self.parent}.{self.child}" if self.is_tf else self.topic


def is_bag(path: str | Path) -> bool:
    """Whether ``path`` is a ROS 1 bag, a ROS 2 bag folder or a .db3/.mcap file."""
    return bag_kind(Path(path)) is not None


def parse_pose_topic(text: str, option: str = "--topic") -> PoseTopic:
    """``/odom`` -> PoseTopic("/odom"); ``/tf:map.base_link`` (evo's tf ID, optionally followed by
    ``:/tf_static``) -> PoseTopic("/tf", "map", "base_link")."""
    s = text.strip()
    topic, sep, rest = s.partition(":")
    if not sep:
        if not topic:
            raise BagError(f"{option}: empty topic; give a topic such as /odom or /tf:map.base_link")
        return PoseTopic(topic)
    static = "/tf_static"
    if ":" in rest:
        rest, _, static = rest.rpartition(":")
    parent, dot, child = rest.partition(".")
    parent, child = parent.strip().lstrip("/"), child.strip().lstrip("/")
    if not topic or not dot or not parent or not child or not static:
        raise BagError(f"{option} {text!r}: a tf trajectory is named TOPIC:PARENT.CHILD as in evo, "
                       "e.g. /tf:map.base_link")
    return PoseTopic(topic, parent, child, static)


def _tf_pairs(reader: Any, topic: str, limit: int = 2000) -> list[str]:
    pairs: set[str] = set()
    conns = [c for c in reader.connections if c.topic == topic]
    if not conns:
        return []
    for k, (conn, _, raw) in enumerate(reader.messages(connections=conns)):
        if k >= limit:
            break
        for tr in reader.deserialize(raw, conn.msgtype).transforms:
            pairs.add(f"{topic}:{tr.header.frame_id.lstrip('/')}.{tr.child_frame_id.lstrip('/')}")
    return sorted(pairs)


def pose_topic_choices(path: str | Path) -> list[str]:
    """Every pose topic of a bag (with its type) and every tf ID of its tf topics, for messages."""
    with open_reader(path) as reader:
        return _choices(reader, topic_infos(reader))


def _choices(reader: Any, infos: list[TopicInfo]) -> list[str]:
    out = [f"{t.name} ({t.msgtype.replace('/msg/', '/')}, {t.count})" for t in infos
           if t.msgtype in POSE_TYPES]
    for t in infos:
        if t.msgtype in TF_TYPES and not t.name.endswith("_static"):  # static transforms are no trajectory
            out += _tf_pairs(reader, t.name)
    return out


def _pose_of(msgtype: str) -> Callable[[Any], tuple[Any, Any]]:
    if msgtype == TRANSFORM_STAMPED:
        return lambda m: (m.transform.translation, m.transform.rotation)
    if msgtype == POSE_STAMPED:
        return lambda m: (m.pose.position, m.pose.orientation)
    return lambda m: (m.pose.pose.position, m.pose.pose.orientation)  # Odometry, PoseWithCovariance


Arrays = tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]


def _pose_messages(reader: Any, topic: str, msgtype: str) -> Arrays:
    """(t_ns, p, q_xyzw) of every message of a pose topic, in bag order, at the header stamps."""
    t_ns: list[int] = []
    vals: list[tuple[float, ...]] = []
    get = _pose_of(msgtype)
    for conn, _, raw in reader.messages(connections=[c for c in reader.connections if c.topic == topic]):
        msg = reader.deserialize(raw, conn.msgtype)
        tr, rot = get(msg)
        t_ns.append(stamp_ns(msg.header.stamp))
        vals.append((float(tr.x), float(tr.y), float(tr.z), float(rot.x), float(rot.y), float(rot.z),
                     float(rot.w)))
    v = np.array(vals, dtype=np.float64).reshape(-1, 7)
    return np.array(t_ns, dtype=np.int64), v[:, :3].copy(), v[:, 3:].copy()


def _tf_poses(reader: Any, pt: PoseTopic, by_name: dict[str, TopicInfo], where: str) -> Arrays:
    """T_parent_child of a tf ID: the published transforms of that pair, else composed (module doc)."""
    assert pt.parent is not None and pt.child is not None
    info = by_name.get(pt.static_topic)
    static = pt.static_topic if info is not None and info.msgtype in TF_TYPES else None
    edges = read_tf_edges(reader, pt.topic, static)
    direct = edges.dynamic.get((pt.parent, pt.child))
    if direct is not None:
        return direct
    chain = chain_trajectory(edges, pt.parent, pt.child, where)
    if chain is None:
        raise BagError(f"{where}: no transform from {pt.parent} to {pt.child}, directly or through other "
                       f"frames; frame pairs there: {', '.join(edges.pairs(pt.topic)) or 'none'}")
    pos, q = se3_to_pos_quat_xyzw(chain[1])
    return chain[0], pos, q


def read_bag_trajectory(path: str | Path, topic: str | PoseTopic | None, *, on_disorder: str = "error",
                        option: str = "--topic") -> tuple[Trajectory, TimeOrder]:
    """The poses of one pose topic of a bag (see the module doc) and what their stamps held.

    ``topic`` None takes the bag's only pose topic (tf topics are never taken unasked). ``option``
    names the CLI option in messages (e.g. ``--ref-topic``). Raises :class:`BagError` naming the bag,
    the topic and the topics it could be; a NaN or infinite pose names its message.
    """
    p = Path(path)
    with open_reader(p) as reader:
        infos = topic_infos(reader)
        by_name = {t.name: t for t in infos}
        if topic is None:
            cands = [t.name for t in infos if t.msgtype in POSE_TYPES]
            if len(cands) != 1:
                raise BagError(f"{p}: {len(cands)} pose topics; choose one with {option}: "
                               f"{', '.join(_choices(reader, infos)) or 'none'}")
            topic = cands[0]
        pt = topic if isinstance(topic, PoseTopic) else parse_pose_topic(topic, option)
        info = by_name.get(pt.topic)
        if info is None:
            raise BagError(f"{p}: no topic {pt.topic!r}; pose topics there ({option}): "
                           f"{', '.join(_choices(reader, infos)) or 'none'}")
        if pt.is_tf != (info.msgtype in TF_TYPES) or (not pt.is_tf and info.msgtype not in POSE_TYPES):
            hint = (f"name a frame pair as evo does, e.g. {option} {pt.topic}:PARENT.CHILD; pairs there: "
                    f"{', '.join(_tf_pairs(reader, pt.topic)) or 'none'}" if info.msgtype in TF_TYPES
                    else "pose topics there: " + (', '.join(_choices(reader, infos)) or "none"))
            raise BagError(f"{p}: topic {pt.topic} has type {info.msgtype.replace('/msg/', '/')}, not a "
                           f"{'tf' if pt.is_tf else 'pose'} topic; {hint}")
        if pt.is_tf:
            t, pos, q = _tf_poses(reader, pt, by_name, f"{p}:{pt}")
        else:
            t, pos, q = _pose_messages(reader, pt.topic, info.msgtype)
            if t.size == 0:
                raise BagError(f"{p}: no poses on {pt}")
    bad = ~(np.isfinite(pos).all(axis=1) & np.isfinite(q).all(axis=1))
    if bad.any():
        i = int(np.argmax(bad))
        raise BagError(f"{p}: {pt}: {int(bad.sum())} pose(s) with NaN or infinite values, the first is pose "
                       f"{i} (t = {int(t[i])} ns)")
    norm = np.linalg.norm(q, axis=1)
    off = np.abs(norm - 1.0) > QUAT_TOLERANCE
    if off.any():
        i = int(np.argmax(off))
        xyzw = " ".join(f"{v:g}" for v in q[i])
        raise BagError(f"{p}: {pt}: {int(off.sum())} pose(s) whose orientation is not a unit quaternion, the "
                       f"first is pose {i} (t = {int(t[i])} ns, x y z w = {xyzw}); a topic whose messages "
                       "carry no orientation cannot be evaluated")
    keep, order = apply_time_order(t, None, on_disorder, f"{p}:{pt}")
    return Trajectory(t[keep], np.ascontiguousarray(pos[keep]), np.ascontiguousarray(q[keep])), order
