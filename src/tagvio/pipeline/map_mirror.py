"""The estimator's view of a map that lives in another process (the matching process).

With the matching side in a process of its own (:mod:`tagvio.pipeline.vo_process`) the
:class:`~tagvio.mapping.map.Map` lives there, beside the visual frontends that write most of it.
The tracking side's :class:`~tagvio.estimator.landmarks.MapPointModel` needs four things of it
(the :class:`~tagvio.estimator.landmarks.PointStore` protocol): the positions of the points it
makes variables of, and three writes (refined positions, outliers, points leaving the window,
which returns the ids it removed). :class:`MapMirror` gives exactly those in the tracking process:

- **Child -> parent, per frame**: a :class:`MapDelta` made by :class:`DeltaTracker` right after the
  frame was measured: the ids observed in the frame (every camera; the map's ``last_t_ns`` of each
  becomes the frame time), the positions of those that have one, and the ids the map removed
  since the previous delta (any reason, from the map's journal of removed ids, ``Map.removed_ids``).
- **Parent -> child, per frame**: the estimator's writes, recorded by the mirror in order as
  :class:`MapOp` and replayed on the real map (:func:`apply_ops`) before the next frame it
  measures (with the feedback poses).

Consistency. The frontend sets a point's position once (candidate -> triangulated); after that
only the estimator writes it. So the mirror keeps its own (newest) position of a point and takes
the child's only for a point it has none for. Removed ids stay dead in the mirror (a frontend may
still report a point the map removed: its tracks outlive the removal) for
``dead_memory_ns`` of frame time. When the child measures frame k+1 only after it has replayed
the estimator's writes of frame k (a feedback lag of 0), the mirror answers every query exactly as
the real map would in the sequential run (tested: the trajectory is bit-identical); with a larger
lag the two agree up to the writes still in flight, and everything stays deterministic.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tagvio.errors import GeometryError
from tagvio.frontend.messages import FrontendResult
from tagvio.mapping.map import Map, position_update
from tagvio.mapping.mappoint import PointState, RemovalReason

__all__ = ["DeltaTracker", "MapDelta", "MapMirror", "MapOp", "apply_ops"]

IntArray = NDArray[np.int64]
FloatArray = NDArray[np.float64]

_EMPTY_IDS = np.zeros(0, dtype=np.int64)


@dataclass(frozen=True)
class MapDelta:
    """What changed in the matching process's map with one frame (see the module docstring)."""

    t_ns: int
    seen: IntArray  # ids observed in the frame
    pos_ids: IntArray  # ids among them with a position, and their positions (N, 3)
    positions: FloatArray
    removed: IntArray  # ids removed from the map since the previous delta


@dataclass(frozen=True)
class MapOp:
    """One write of the estimator on the map: ``getattr(map, name)(*args)``."""

    name: str
    args: tuple[Any, ...]


def apply_ops(map_: Map, ops: Iterable[MapOp]) -> None:
    """Replay the estimator's writes on the real map, in order."""
    for op in ops:
        if op.name not in ("set_positions", "remove", "remove_older_than"):
            raise GeometryError(f"apply_ops: unknown map operation {op.name!r}")
        getattr(map_, op.name)(*op.args)


class DeltaTracker:
    """Child side: the :class:`MapDelta` of each measured frame."""

    def __init__(self, map_: Map) -> None:
        self.map = map_
        self._n_removed = map_.n_removed
        # the live ids reported so far, less those reported removed: the fallback's reference
        # (bounded by the live points: an id reported after its removal is not added)
        self._known: set[int] = set()

    def delta(self, t_ns: int, results: Mapping[str, FrontendResult]) -> MapDelta:
        res = [results[c] for c in sorted(results)]
        seen = np.concatenate([r.point_ids for r in res]).astype(np.int64) if res else _EMPTY_IDS
        has = np.concatenate([r.has_position for r in res]) if res else np.zeros(0, dtype=bool)
        with_pos = seen[has]
        pos, ok = self.map.positions(with_pos)
        self._known.update(seen[self.map.alive(seen)].tolist())
        since, self._n_removed = self._n_removed, self.map.n_removed
        removed = _EMPTY_IDS
        if self._n_removed > since:
            journal = self.map.removed_ids(since)  # this frame's removals, from the map's journal
            if journal is not None:
                removed = np.array(journal, dtype=np.int64)
            else:  # more removals than the journal holds (Map(removal_journal=...)): the live ids
                live = set(self.map.snapshot().ids.tolist())
                removed = np.asarray(sorted(self._known - live), dtype=np.int64)
            self._known.difference_update(removed.tolist())
        return MapDelta(int(t_ns), seen, with_pos[ok], np.ascontiguousarray(pos[ok]), removed)


class MapMirror:
    """Parent side: the :class:`~tagvio.estimator.landmarks.PointStore` the estimator uses when
    the map lives in the matching process. Not thread-safe (the tracking thread alone uses it)."""

    def __init__(self, dead_memory_ns: int = 60_000_000_000) -> None:
        self._pos: dict[int, FloatArray] = {}
        self._last: dict[int, int] = {}
        self._dead: set[int] = set()
        self._dead_log: deque[tuple[int, IntArray]] = deque()
        self._dead_memory_ns = int(dead_memory_ns)
        self._ops: list[MapOp] = []
        self._t = 0  # the newest frame time seen

    def __len__(self) -> int:
        return len(self._last)

    def __contains__(self, pid: object) -> bool:
        return isinstance(pid, (int, np.integer)) and int(pid) in self._last

    # ------------------------------------------------------------------ from the child

    def apply(self, delta: MapDelta) -> None:
        t = self._t = max(self._t, int(delta.t_ns))
        dead = self._dead
        last = self._last
        for i in delta.seen.tolist():
            if i not in dead:
                last[i] = t
        for i, p in zip(delta.pos_ids.tolist(), delta.positions):
            if i in last and i not in self._pos:
                self._pos[i] = np.array(p, dtype=np.float64)
        self._kill(delta.removed, t)
        while self._dead_log and self._dead_log[0][0] < t - self._dead_memory_ns:
            _, ids = self._dead_log.popleft()
            dead.difference_update(ids.tolist())

    def _kill(self, ids: IntArray, t_ns: int) -> None:
        if ids.size == 0:
            return
        lst = ids.tolist()
        for i in lst:
            self._last.pop(i, None)
            self._pos.pop(i, None)
        self._dead.update(lst)
        self._dead_log.append((int(t_ns), np.asarray(ids, dtype=np.int64).copy()))

    def take_ops(self) -> list[MapOp]:
        """The writes recorded since the last call (for the matching process), oldest first."""
        ops, self._ops = self._ops, []
        return ops

    # ------------------------------------------------------------ the PointStore protocol

    def positions(self, ids: ArrayLike) -> tuple[FloatArray, NDArray[np.bool_]]:
        pid = np.asarray(ids, dtype=np.int64).ravel()
        out = np.full((pid.shape[0], 3), np.nan)
        for k, i in enumerate(pid.tolist()):
            p = self._pos.get(i)
            if p is not None:
                out[k] = p
        return out, np.all(np.isfinite(out), axis=1)

    def set_positions(self, ids: ArrayLike, p_w_l: ArrayLike, t_ns: int,
                      reproj_err_px: ArrayLike | None = None,
                      state: PointState = PointState.TRIANGULATED) -> int:
        pid, p, err = position_update(ids, p_w_l, reproj_err_px, state, "MapMirror")
        pid, p = pid.copy(), p.copy()  # the op travels later: the caller may reuse its arrays
        err = None if err is None else err.copy()
        self._ops.append(MapOp("set_positions", (pid, p, int(t_ns), err, PointState(state))))
        n = 0
        for i, row in zip(pid.tolist(), p):
            if i in self._last:
                self._pos[i] = row
                n += 1
        return n

    def remove(self, ids: ArrayLike, reason: RemovalReason) -> int:
        pid = np.array(ids, dtype=np.int64).ravel()
        self._ops.append(MapOp("remove", (pid, RemovalReason(reason))))
        live = np.asarray([i for i in pid.tolist() if i in self._last], dtype=np.int64)
        self._kill(live, self._t)
        return int(live.size)

    def remove_older_than(self, t_ns: int) -> IntArray:
        self._ops.append(MapOp("remove_older_than", (int(t_ns),)))
        old = np.asarray(sorted(i for i, t in self._last.items() if t < int(t_ns)), dtype=np.int64)
        self._kill(old, int(t_ns))
        return old
