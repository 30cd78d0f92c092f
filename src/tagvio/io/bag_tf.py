"""The transforms of a bag's tf topics as a frame tree, and the trajectory of one frame in another.

:func:`read_tf_edges` collects every transform of a tf topic (``tf2_msgs/TFMessage`` or ROS 1
``tf/tfMessage``) and of its static topic (``/tf_static`` unless named) as edges PARENT -> CHILD,
each with its stamped poses in bag order. :func:`chain_trajectory` gives T_parent_child for two
frames that are not published as one edge, by composing the edges on the path between them in the
tree (walked against an edge's direction, its inverse), as tf2 does:

- the times are the stamps of the path's dynamic edge with the fewest stamps (the others are
  interpolated there: linear position, slerp rotation, tf2's interpolation), left out where another
  dynamic edge has no stamp before or after (tf2 does not extrapolate);
- static edges are constant (their last transform).

evo instead resamples the lookup at 10 Hz from the bag's start; a pair published as one edge is read
as it was published (:mod:`tagvio.io.bag_poses`), every message kept.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from tagvio.errors import BagError
from tagvio.geometry.lie import interpolate_poses, se3_from_pos_quat_xyzw, se3_inv
from tagvio.io.bag_msgs import stamp_ns

__all__ = ["TfEdges", "chain_trajectory", "last_transforms", "read_tf_edges"]

Edge = tuple[str, str]


@dataclass
class _Series:
    t_ns: list[int] = field(default_factory=list)
    p: list[tuple[float, float, float]] = field(default_factory=list)
    q: list[tuple[float, float, float, float]] = field(default_factory=list)


@dataclass(frozen=True)
class TfEdges:
    """Edges (parent, child) -> (t_ns (N,), p (N, 3), q_xyzw (N, 4)) in bag order; ``static``: the
    edges of the static topic."""

    dynamic: dict[Edge, tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]]
    static: dict[Edge, tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]]

    def pairs(self, topic: str) -> list[str]:
        """Every edge as an evo tf ID on ``topic`` (static ones marked)."""
        out = [f"{topic}:{a}.{b}" for a, b in sorted(self.dynamic)]
        out += [f"{topic}:{a}.{b} (static)" for a, b in sorted(self.static) if (a, b) not in self.dynamic]
        return out


def read_tf_edges(reader: Any, topic: str, static_topic: str | None) -> TfEdges:
    """The edges of ``topic`` and ``static_topic`` (None or absent: no static edges) of an open
    reader. Frame names are compared without a leading ``/``."""
    out: dict[str, dict[Edge, _Series]] = {topic: {}, static_topic or "": {}}
    names = {topic} | ({static_topic} if static_topic else set())
    conns = [c for c in reader.connections if c.topic in names]
    if not conns:
        return TfEdges({}, {})
    for conn, _, raw in reader.messages(connections=conns):
        edges = out[conn.topic]
        for tr in reader.deserialize(raw, conn.msgtype).transforms:
            key = (tr.header.frame_id.lstrip("/"), tr.child_frame_id.lstrip("/"))
            s = edges.setdefault(key, _Series())
            v, r = tr.transform.translation, tr.transform.rotation
            s.t_ns.append(stamp_ns(tr.header.stamp))
            s.p.append((float(v.x), float(v.y), float(v.z)))
            s.q.append((float(r.x), float(r.y), float(r.z), float(r.w)))

    def arrays(d: dict[Edge, _Series]) -> dict[Edge, tuple[NDArray[np.int64], NDArray[np.float64],
                                                             NDArray[np.float64]]]:
        return {k: (np.array(s.t_ns, dtype=np.int64), np.array(s.p, dtype=np.float64).reshape(-1, 3),
                    np.array(s.q, dtype=np.float64).reshape(-1, 4)) for k, s in d.items()}

    static = arrays(out[static_topic]) if static_topic and static_topic != topic else {}
    return TfEdges(arrays(out[topic]), static)


def last_transforms(path: str | Path, topic: str = "/tf") -> dict[Edge, NDArray[np.float64]]:
    """The last transform T_parent_child (4, 4) of every (parent, child) edge on a bag's tf
    ``topic`` (frame names without a leading ``/``), e.g. a SLAM system's final estimate of its
    cameras and tags; empty without that topic."""
    from tagvio.io.bag_topics import open_reader

    with open_reader(path) as reader:
        edges = read_tf_edges(reader, topic, None)
    return {k: se3_from_pos_quat_xyzw(p[-1], q[-1]) for k, (_, p, q) in edges.dynamic.items()}


def _path(edges: TfEdges, parent: str, child: str) -> list[tuple[Edge, bool]] | None:
    """The steps (edge, forward) from ``parent`` to ``child`` in the tree, or None."""
    nbrs: dict[str, list[tuple[str, Edge, bool]]] = {}
    for e in (*edges.dynamic, *edges.static):
        nbrs.setdefault(e[0], []).append((e[1], e, True))
        nbrs.setdefault(e[1], []).append((e[0], e, False))
    prev: dict[str, tuple[str, Edge, bool] | None] = {parent: None}
    todo = deque([parent])
    while todo:
        f = todo.popleft()
        if f == child:
            steps: list[tuple[Edge, bool]] = []
            while (back := prev[f]) is not None:
                f, e, fwd = back
                steps.append((e, fwd))
            return steps[::-1]
        for g, e, fwd in nbrs.get(f, []):
            if g not in prev:
                prev[g] = (f, e, fwd)
                todo.append(g)
    return None


def _clean(t: NDArray[np.int64], p: NDArray[np.float64], q: NDArray[np.float64]
           ) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Sorted unique stamps (the last message of a repeated stamp) and their poses (N, 4, 4)."""
    order = np.argsort(t, kind="stable")
    t, p, q = t[order], p[order], q[order]
    last = np.concatenate([t[1:] != t[:-1], [True]])
    return t[last], se3_from_pos_quat_xyzw(p[last], q[last], tol=1e-3)


def chain_trajectory(edges: TfEdges, parent: str, child: str, where: str
                     ) -> tuple[NDArray[np.int64], NDArray[np.float64]] | None:
    """T_parent_child (t_ns (N,), T (N, 4, 4)) composed along the tree (module doc); None when the
    two frames are not connected. Raises :class:`BagError` (``where`` names bag and ID) when the path
    has no dynamic edge or its dynamic edges share no time."""
    steps = _path(edges, parent, child)
    if steps is None:
        return None
    series: list[tuple[NDArray[np.int64], NDArray[np.float64]] | None] = []
    for e, _ in steps:
        if e in edges.dynamic:
            series.append(_clean(*edges.dynamic[e]))
        else:
            series.append(None)
    dyn = [s for s in series if s is not None]
    if not dyn:
        raise BagError(f"{where}: {parent} -> {child} is made of static transforms only: a constant, not a "
                       "trajectory")
    t = min(dyn, key=lambda s: s[0].shape[0])[0]
    lo = max(int(s[0][0]) for s in dyn)
    hi = min(int(s[0][-1]) for s in dyn)
    t = t[(t >= lo) & (t <= hi)]
    if t.size == 0:
        raise BagError(f"{where}: the transforms on the way {parent} -> {child} share no time span "
                       f"({' -> '.join([parent, *[e[1] if fwd else e[0] for e, fwd in steps]])})")
    T = np.broadcast_to(np.eye(4), (t.shape[0], 4, 4)).copy()
    for (e, fwd), s in zip(steps, series):
        if s is None:
            _, ps, qs = edges.static[e]
            Te = np.broadcast_to(se3_from_pos_quat_xyzw(ps[-1:], qs[-1:], tol=1e-3)[0], T.shape)
        elif s[0].shape[0] == 1:
            Te = np.broadcast_to(s[1][0], T.shape)
        else:
            Te = interpolate_poses(t, s[0], s[1])
        T = T @ (Te if fwd else se3_inv(Te))
    return t, T
