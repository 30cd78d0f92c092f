"""What the importer needs from the bag a TagSLAM configuration goes with: its topics, the header
stamps of its tag topics, and from them the frames TagSLAM's synchronizer forms.

TagSLAM feeds its graph one frame per synchronized set of tag messages, one message per camera:
with ``use_approximate_sync: false`` (its default) only messages with the same header stamp form a
set (ROS ``message_filters`` exact sync), with ``true`` the sets of ROS's ``ApproximateTime``
policy (one message per topic, the sets as tight as possible). :func:`sync_sets` emulates both on
the stamps, so that the importer can choose tagvio's ``source.sync_tolerance_ms`` to form the
same frames.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from tagvio.errors import BagError
from tagvio.io.bag_reader import Stamper
from tagvio.io.bag_topics import TopicInfo, open_reader, topic_infos

__all__ = ["BagInfo", "SyncSets", "match_topic", "read_bag_info", "sync_sets"]

IntArray = NDArray[np.int64]


@dataclass(frozen=True)
class BagInfo:
    """A bag's path, topics and the sorted header stamps (ns) of the topics asked for."""

    path: Path
    topics: tuple[TopicInfo, ...]
    stamps: Mapping[str, IntArray] = field(default_factory=dict)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(t.name for t in self.topics)


def read_bag_info(path: str | Path, stamp_topics: Sequence[str] | None = None) -> BagInfo:
    """The topics of the bag at ``path`` and the header stamps of ``stamp_topics`` (None: of every
    topic whose type carries a header)."""
    p = Path(path)
    with open_reader(p) as reader:
        infos = tuple(topic_infos(reader))
        stamper = Stamper(reader.typestore, bool(reader.is2), False)
        wanted = set(stamp_topics) if stamp_topics is not None else {t.name for t in infos}
        conns = [c for c in reader.connections if c.topic in wanted and stamper.has_header(c.msgtype)]
        stamps: dict[str, list[int]] = {}
        for conn, recv_ns, raw in reader.messages(connections=conns):
            stamps.setdefault(conn.topic, []).append(stamper.raw(raw, conn.msgtype, recv_ns))
    return BagInfo(p, infos, {k: np.sort(np.asarray(v, dtype=np.int64)) for k, v in stamps.items()})


def match_topic(name: str, bag_topics: Sequence[str]) -> str | None:
    """The bag's topic for a TagSLAM topic name: the same name, else the name with or without its
    leading slash (TagSLAM's relative names resolve in the node's namespace, usually ``/``)."""
    if name in bag_topics:
        return name
    for cand in ("/" + name.lstrip("/"), name.lstrip("/")):
        if cand in bag_topics:
            return cand
    return None


@dataclass(frozen=True)
class SyncSets:
    """The sets a synchronizer forms on per-camera stamps: ``sets`` (n, cameras) stamps, the
    largest spread within a set (ns), and per camera the messages left out of every set."""

    sets: IntArray
    max_spread_ns: int
    unmatched: Mapping[str, int]


def sync_sets(stamps: Mapping[str, IntArray], approximate: bool) -> SyncSets:
    """Emulate TagSLAM's synchronizer on ``stamps`` (camera -> sorted header stamps).

    Exact: a set per stamp that every camera has. Approximate (ROS ``ApproximateTime`` on sorted
    streams, greedily): the latest of the cameras' next messages anchors a set, and every camera
    contributes its message nearest to it (the messages it skips belong to no set). Both give one
    message per camera per set, every message in at most one set."""
    cams = list(stamps)
    if not cams:
        return SyncSets(np.zeros((0, 0), dtype=np.int64), 0, {})
    if len(cams) == 1:
        s = np.asarray(stamps[cams[0]], dtype=np.int64).reshape(-1, 1)
        return SyncSets(s, 0, {cams[0]: 0})
    if not approximate:
        common = set(stamps[cams[0]].tolist())
        for c in cams[1:]:
            common &= set(stamps[c].tolist())
        shared = np.array(sorted(common), dtype=np.int64)
        sets = np.repeat(shared[:, None], len(cams), axis=1)
        return SyncSets(sets, 0, {c: int(len(stamps[c]) - len(shared)) for c in cams})
    arrays = {c: np.asarray(stamps[c], dtype=np.int64) for c in cams}
    idx = {c: 0 for c in cams}
    out: list[list[int]] = []
    while all(idx[c] < len(arrays[c]) for c in cams):
        # the set is anchored on the latest head: every camera takes its message nearest to it
        # (messages skipped on the way stay out of every set)
        t_anchor = max(int(arrays[c][idx[c]]) for c in cams)
        row: list[int] = []
        for c in cams:
            a, j = arrays[c], idx[c]
            while j + 1 < len(a) and abs(int(a[j + 1]) - t_anchor) <= abs(int(a[j]) - t_anchor):
                j += 1
            row.append(int(a[j]))
            idx[c] = j + 1
        out.append(row)
    sets = np.asarray(out, dtype=np.int64).reshape(-1, len(cams))
    spread = int((sets.max(axis=1) - sets.min(axis=1)).max()) if len(sets) else 0
    return SyncSets(sets, spread, {c: int(len(arrays[c]) - len(out)) for c in cams})


def median_period_ns(stamps: IntArray) -> int:
    """The median interval between consecutive distinct stamps (0 with fewer than two)."""
    d = np.diff(np.unique(np.asarray(stamps, dtype=np.int64)))
    return int(np.median(d.astype(np.float64))) if d.size else 0


def require_topic(info: BagInfo, name: str, what: str) -> str:
    """The bag's topic for ``name`` or a :class:`BagError` listing what the bag holds."""
    found = match_topic(name, info.names)
    if found is None:
        raise BagError(
            f"{info.path}: {what} topic {name!r} is not in the bag (with or without a leading "
            f"slash); it holds: {', '.join(info.names) or 'no topics'}"
        )
    return found
