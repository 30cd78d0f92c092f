"""Trajectories from ROS 1 / ROS 2 bags, as ``evo_ape bag`` reads them.

A pose topic is named as evo names it:

- a topic of ``geometry_msgs/PoseStamped``, ``geometry_msgs/PoseWithCovarianceStamped``,
  ``geometry_msgs/TransformStamped`` or ``nav_msgs/Odometry``: one pose per message, T_frame_child
  (the header's frame to the message's child or body frame);
- ``TOPIC:PARENT.CHILD`` (evo's tf ID, e.g. ``/tf:map.rig``): the transforms PARENT -> CHILD carried by
  the ``tf2_msgs/TFMessage`` (or ROS 1 ``tf/tfMessage``) topic TOPIC, one pose per transform. Only
  transforms published directly between the two frames are read (evo also composes chains of frames
  through its tf buffer and resamples them at 10 Hz); a third part (evo's ``:/tf_static``) is accepted
  and not needed. Frame names are compared without a leading ``/``.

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

from tagvio.errors import BagError
from tagvio.io.bag_msgs import ODOMETRY, POSE_STAMPED, TF_TYPES, TRANSFORM_STAMPED, stamp_ns
from tagvio.io.bag_topics import TopicInfo, bag_kind, open_reader, topic_infos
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
    if ":" in rest:
        rest = rest.rpartition(":")[0]
    parent, dot, child = rest.partition(".")
    parent, child = parent.strip().lstrip("/"), child.strip().lstrip("/")
    if not topic or not dot or not parent or not child:
        raise BagError(f"{option} {text!r}: a tf trajectory is named TOPIC:PARENT.CHILD as in evo, "
                       "e.g. /tf:map.base_link")
    return PoseTopic(topic, parent, child)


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
        if t.msgtype in TF_TYPES:
            out += _tf_pairs(reader, t.name)
    return out


def _pose_of(msgtype: str) -> Callable[[Any], tuple[Any, Any]]:
    if msgtype == TRANSFORM_STAMPED:
        return lambda m: (m.transform.translation, m.transform.rotation)
    if msgtype == POSE_STAMPED:
        return lambda m: (m.pose.position, m.pose.orientation)
    return lambda m: (m.pose.pose.position, m.pose.pose.orientation)  # Odometry, PoseWithCovariance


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
        t_ns: list[int] = []
        xyz: list[tuple[float, float, float]] = []
        quat: list[tuple[float, float, float, float]] = []
        conns = [c for c in reader.connections if c.topic == pt.topic]
        get = _pose_of(info.msgtype)
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            if pt.is_tf:
                items = [(tr.header.stamp, tr.transform.translation, tr.transform.rotation)
                         for tr in msg.transforms
                         if tr.header.frame_id.lstrip("/") == pt.parent
                         and tr.child_frame_id.lstrip("/") == pt.child]
            else:
                items = [(msg.header.stamp, *get(msg))]
            for stamp, tr, rot in items:
                t_ns.append(stamp_ns(stamp))
                xyz.append((float(tr.x), float(tr.y), float(tr.z)))
                quat.append((float(rot.x), float(rot.y), float(rot.z), float(rot.w)))
        if not t_ns:
            extra = (f"; frame pairs there: {', '.join(_tf_pairs(reader, pt.topic)) or 'none'}"
                     if pt.is_tf else "")
            raise BagError(f"{p}: no poses on {pt}{extra}")
    pos, q = np.array(xyz, dtype=np.float64), np.array(quat, dtype=np.float64)
    bad = ~(np.isfinite(pos).all(axis=1) & np.isfinite(q).all(axis=1))
    if bad.any():
        i = int(np.argmax(bad))
        raise BagError(f"{p}: {pt}: {int(bad.sum())} pose(s) with NaN or infinite values, the first is pose "
                       f"{i} (t = {t_ns[i]} ns)")
    t = np.array(t_ns, dtype=np.int64)
    keep, order = apply_time_order(t, None, on_disorder, f"{p}:{pt}")
    return Trajectory(t[keep], np.ascontiguousarray(pos[keep]), np.ascontiguousarray(q[keep])), order
