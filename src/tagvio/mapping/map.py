"""The map: a thread-safe store of map points shared by the matching and the tracking threads.

One owner of the lock: the :class:`Map` itself. Every public method takes the lock for its whole
duration and returns immutable data (copies of arrays, frozen dataclasses), so readers never see
a half-updated point and never hold a reference into the store. Writers are the frontend
(candidates, observations, triangulation, removals) and the estimator (refined positions,
outliers, points leaving the window).

Frames and units: positions ``p_w_l`` in the world frame (metres); pixels raw, OpenCV convention;
``t_ns`` integer nanoseconds; reprojection errors in pixels.

Bounds: at most ``max_points`` live points (adding beyond evicts, oldest candidates first, then
the points seen least recently, reason ``bounded_size``); per point at most ``max_observations``
observations and ``max_history`` history entries are kept (``n_obs`` still counts them all).
Removed points leave nothing behind by default: a removed point's final snapshot (with its
observations and histories, ~10-20 KB) is kept only in an archive that statistics and tests ask
for (``max_retired`` > 0, the most recent ones; :meth:`Map.retired`). An archive in the run grew
the matching process by ~70 KB a frame (several removals a frame) until its bound. What every
consumer needs of a removal, its id, is in a journal of ids (:meth:`Map.removed_ids`, the most
recent ``removal_journal`` removals, at least ``2 * max_points``): memory is bounded by the live
points, whatever the length of the run.
"""

from __future__ import annotations

import itertools
import threading
from collections import deque
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tagvio.errors import GeometryError
from tagvio.mapping.mappoint import MapPoint, Observation, PointState, RemovalReason

__all__ = ["STATE_CODES", "Map", "MapSnapshot", "position_update"]

STATE_CODES: Mapping[PointState, int] = MappingProxyType(
    {PointState.CANDIDATE: 0, PointState.TRIANGULATED: 1, PointState.TRACKED: 2, PointState.REMOVED: 3}
)


def position_update(
    ids: ArrayLike, p_w_l: ArrayLike, reproj_err_px: ArrayLike | None, state: PointState, owner: str
) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64] | None]:
    """The checked arguments of a ``set_positions`` call (ids (N,), positions (N, 3), errors (N,)
    or None) of ``owner`` (the map, or the matching process's mirror of it, which must refuse the
    same input before it travels to the map); views of the inputs where they already fit."""
    pid = np.asarray(ids, dtype=np.int64).ravel()
    p = np.asarray(p_w_l, dtype=np.float64).reshape(-1, 3)
    if p.shape[0] != pid.shape[0]:
        raise GeometryError(f"{owner}.set_positions: {pid.shape[0]} ids but {p.shape[0]} positions")
    if not np.all(np.isfinite(p)):
        raise GeometryError(f"{owner}.set_positions: positions must be finite (remove the point instead)")
    err = None if reproj_err_px is None else np.asarray(reproj_err_px, dtype=np.float64).ravel()
    if err is not None and err.shape[0] != pid.shape[0]:
        raise GeometryError(f"{owner}.set_positions: {pid.shape[0]} ids but {err.shape[0]} errors")
    if state not in (PointState.TRIANGULATED, PointState.TRACKED):
        raise GeometryError(f"{owner}.set_positions: state must be triangulated or tracked, got {state}")
    return pid, p, err


@dataclass
class _Record:
    id: int
    state: PointState
    created_t_ns: int
    last_t_ns: int
    observations: deque[Observation]
    descriptor: NDArray[np.uint8] | None
    n_obs: int = 0
    p_w_l: NDArray[np.float64] | None = None
    reproj_err_px: deque[float] = field(default_factory=deque)
    position_history: deque[tuple[int, NDArray[np.float64]]] = field(default_factory=deque)
    n_obs_at_update: deque[int] = field(default_factory=deque)
    first: Observation | None = None

    def freeze(self, reason: RemovalReason | None = None) -> MapPoint:
        p = None if self.p_w_l is None else _ro(self.p_w_l.copy())
        return MapPoint(
            id=self.id,
            state=self.state,
            p_w_l=p,
            observations=tuple(self.observations),
            descriptor=None if self.descriptor is None else _ro(self.descriptor.copy()),
            n_obs=self.n_obs,
            created_t_ns=self.created_t_ns,
            last_t_ns=self.last_t_ns,
            reproj_err_px=tuple(self.reproj_err_px),
            position_history=tuple(self.position_history),
            n_obs_at_update=tuple(self.n_obs_at_update),
            removal_reason=reason,
            first_observation=self.first if self.first is not None else (
                self.observations[0] if self.observations else None),
        )


_A = TypeVar("_A", bound=np.ndarray)  # type: ignore[type-arg]


def _ro(a: _A) -> _A:
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class MapSnapshot:
    """Columnar, read-only copy of the live points at one instant (vectorized consumers).

    ``ids`` (N,) int64; ``states`` (N,) int8 codes of :data:`STATE_CODES`; ``p_w_l`` (N, 3), NaN
    rows for candidates; ``n_obs`` (N,); ``last_t_ns`` (N,); ``descriptors`` (N, 32) uint8 (zeros
    where a point has none) and ``has_descriptor`` (N,) bool. ``version`` increases with every write.
    """

    version: int
    ids: NDArray[np.int64]
    states: NDArray[np.int8]
    p_w_l: NDArray[np.float64]
    n_obs: NDArray[np.int64]
    last_t_ns: NDArray[np.int64]
    descriptors: NDArray[np.uint8]
    has_descriptor: NDArray[np.bool_]

    def __len__(self) -> int:
        return int(self.ids.shape[0])

    def with_position(self) -> NDArray[np.bool_]:
        """Mask of points that have a position (triangulated or tracked)."""
        return np.asarray(self.states == STATE_CODES[PointState.TRIANGULATED], dtype=bool) | (
            self.states == STATE_CODES[PointState.TRACKED]
        )


class Map:
    """Thread-safe point store; see the module docstring for the locking and bounds policies."""

    def __init__(
        self,
        max_points: int = 5000,
        max_observations: int = 64,
        max_history: int = 64,
        max_retired: int = 0,
        descriptor_bytes: int = 32,
        removal_journal: int | None = None,
    ) -> None:
        if max_points < 1 or max_observations < 2 or max_history < 1 or max_retired < 0:
            raise GeometryError(
                f"Map: need max_points >= 1, max_observations >= 2, max_history >= 1, max_retired >= 0; got "
                f"{max_points}, {max_observations}, {max_history}, {max_retired}"
            )
        journal = 2 * int(max_points) if removal_journal is None else int(removal_journal)
        if journal < 1:
            raise GeometryError(f"Map: need removal_journal >= 1, got {removal_journal}")
        self.max_points = int(max_points)
        self.max_observations = int(max_observations)
        self.max_history = int(max_history)
        self.descriptor_bytes = int(descriptor_bytes)
        self._lock = threading.RLock()
        self._points: dict[int, _Record] = {}
        self._next_id = 0
        self._version = 0
        self._removed: dict[RemovalReason, int] = dict.fromkeys(RemovalReason, 0)
        self._retired: deque[MapPoint] = deque(maxlen=int(max_retired))
        self._n_removed = 0  # removals ever (the journal's numbering)
        self._journal: deque[int] = deque(maxlen=journal)  # ids of the most recent removals

    # ----------------------------------------------------------------------------- writers

    def add_candidates(
        self,
        t_ns: int,
        camera: str,
        uv: ArrayLike,
        descriptors: ArrayLike | None = None,
    ) -> NDArray[np.int64]:
        """New candidate points first seen at (t_ns, camera) at pixels ``uv`` (N, 2); returns their ids.

        ``descriptors`` (N, descriptor_bytes) uint8 or None. Evicts points (``bounded_size``) when
        the map would exceed ``max_points``.
        """
        px = _as_uv(uv, "Map.add_candidates")
        desc = None
        if descriptors is not None:
            desc = np.asarray(descriptors, dtype=np.uint8)
            if desc.shape != (px.shape[0], self.descriptor_bytes):
                raise GeometryError(
                    f"Map.add_candidates: descriptors must be ({px.shape[0]}, {self.descriptor_bytes}) "
                    f"uint8, got {desc.shape}"
                )
        n = px.shape[0]
        with self._lock:
            self._make_room(n)
            ids = np.arange(self._next_id, self._next_id + n, dtype=np.int64)
            self._next_id += n
            rows = _ro_rows(px)
            for k in range(n):
                obs = Observation(int(t_ns), str(camera), rows[k])
                rec = _Record(
                    id=int(ids[k]),
                    state=PointState.CANDIDATE,
                    created_t_ns=int(t_ns),
                    last_t_ns=int(t_ns),
                    observations=deque([obs], maxlen=self.max_observations),
                    descriptor=None if desc is None else desc[k].copy(),
                    n_obs=1,
                    reproj_err_px=deque(maxlen=self.max_history),
                    position_history=deque(maxlen=self.max_history),
                    n_obs_at_update=deque(maxlen=self.max_history),
                    first=obs,
                )
                self._points[rec.id] = rec
            self._version += 1
        ids.setflags(write=False)
        return ids

    def add_observations(self, ids: ArrayLike, t_ns: int, camera: str, uv: ArrayLike) -> int:
        """Append one observation per id (pixels ``uv`` (N, 2)); unknown or removed ids are skipped.

        Returns how many were added."""
        pid = np.asarray(ids, dtype=np.int64).ravel()
        px = _as_uv(uv, "Map.add_observations")
        if px.shape[0] != pid.shape[0]:
            raise GeometryError(f"Map.add_observations: {pid.shape[0]} ids but {px.shape[0]} pixels")
        t, cam = int(t_ns), str(camera)
        rows = _ro_rows(px)
        added = 0
        with self._lock:
            get = self._points.get
            for i, row in zip(pid.tolist(), rows):
                rec = get(i)
                if rec is None:
                    continue
                rec.observations.append(Observation(t, cam, row))
                rec.n_obs += 1
                if t > rec.last_t_ns:
                    rec.last_t_ns = t
                added += 1
            self._version += 1
        return added

    def set_positions(
        self,
        ids: ArrayLike,
        p_w_l: ArrayLike,
        t_ns: int,
        reproj_err_px: ArrayLike | None = None,
        state: PointState = PointState.TRIANGULATED,
    ) -> int:
        """Set positions (N, 3) of live points: the frontend's triangulation (``state=TRIANGULATED``)
        or the estimator's refinement (``state=TRACKED``). Records each in the point's history
        (with ``t_ns`` and, if given, its reprojection error). Unknown ids are skipped; returns the
        number updated. A TRACKED point does not go back to TRIANGULATED."""
        pid, p, err = position_update(ids, p_w_l, reproj_err_px, state, "Map")
        t = int(t_ns)
        rows = _ro_rows(p)  # one private read-only copy: the position and its history entry
        errs = [None] * len(rows) if err is None else err.tolist()
        keep_tracked = state == PointState.TRIANGULATED
        n = 0
        with self._lock:
            get = self._points.get
            for i, row, e in zip(pid.tolist(), rows, errs):
                rec = get(i)
                if rec is None:
                    continue
                rec.p_w_l = row
                if not (keep_tracked and rec.state == PointState.TRACKED):
                    rec.state = state
                rec.position_history.append((t, row))
                rec.n_obs_at_update.append(rec.n_obs)
                if e is not None:
                    rec.reproj_err_px.append(e)
                n += 1
            self._version += 1
        return n

    def remove(self, ids: ArrayLike, reason: RemovalReason) -> int:
        """Remove live points for ``reason``; unknown ids are skipped. Returns the number removed."""
        reason = RemovalReason(reason)
        pid = np.asarray(ids, dtype=np.int64).ravel()
        with self._lock:
            n = self._remove_locked(pid.tolist(), reason)
            self._version += 1
        return n

    def remove_older_than(self, t_ns: int) -> NDArray[np.int64]:
        """Remove points whose last observation is before ``t_ns`` (they left the estimator's
        window: reason ``left_window``); returns their ids."""
        with self._lock:
            old = [i for i, r in self._points.items() if r.last_t_ns < int(t_ns)]
            self._remove_locked(old, RemovalReason.LEFT_WINDOW)
            self._version += 1
        return np.asarray(old, dtype=np.int64)

    def _remove_locked(self, ids: Iterable[int], reason: RemovalReason) -> int:
        n = 0
        for i in ids:
            rec = self._points.pop(int(i), None)
            if rec is None:
                continue
            rec.state = PointState.REMOVED
            if self._retired.maxlen:
                self._retired.append(rec.freeze(reason))
            self._journal.append(rec.id)
            self._n_removed += 1
            self._removed[reason] += 1
            n += 1
        return n

    def _make_room(self, n_new: int) -> None:
        excess = len(self._points) + n_new - self.max_points
        if excess <= 0:
            return
        if n_new > self.max_points:
            raise GeometryError(f"Map: cannot add {n_new} points to a map bounded to {self.max_points}")
        # candidates first (they carry least information), then those seen least recently
        order = sorted(
            self._points.values(), key=lambda r: (r.state != PointState.CANDIDATE, r.last_t_ns, r.id)
        )
        self._remove_locked([r.id for r in order[:excess]], RemovalReason.BOUNDED_SIZE)

    # ----------------------------------------------------------------------------- readers

    def __len__(self) -> int:
        with self._lock:
            return len(self._points)

    @property
    def version(self) -> int:
        with self._lock:
            return self._version

    def __contains__(self, pid: object) -> bool:
        with self._lock:
            return isinstance(pid, (int, np.integer)) and int(pid) in self._points

    def alive(self, ids: ArrayLike) -> NDArray[np.bool_]:
        """Mask (N,) of the given ids that are live points."""
        pid = np.asarray(ids, dtype=np.int64).ravel()
        with self._lock:
            pts = self._points
            return np.fromiter((i in pts for i in pid.tolist()), dtype=bool, count=pid.shape[0])

    def positions(self, ids: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """Positions (N, 3) of the given ids (NaN rows where a point is not live or has none) and
        the mask of those that have one. Cheap: touches only the given ids."""
        pid = np.asarray(ids, dtype=np.int64).ravel()
        out = np.full((pid.shape[0], 3), np.nan)
        has = np.zeros(pid.shape[0], dtype=bool)
        rows: list[int] = []
        vals: list[NDArray[np.float64]] = []
        with self._lock:
            get = self._points.get
            for k, i in enumerate(pid.tolist()):
                rec = get(i)
                if rec is not None and rec.p_w_l is not None:
                    rows.append(k)
                    vals.append(rec.p_w_l)
        if rows:
            out[rows] = vals
            has[rows] = True
        return out, has

    def descriptors(self, ids: ArrayLike) -> tuple[NDArray[np.uint8], NDArray[np.bool_]]:
        """Descriptors (N, descriptor_bytes) of the given ids (zero rows where a point is not live
        or has none) and the mask of those that have one."""
        pid = np.asarray(ids, dtype=np.int64).ravel()
        out = np.zeros((pid.shape[0], self.descriptor_bytes), dtype=np.uint8)
        has = np.zeros(pid.shape[0], dtype=bool)
        with self._lock:
            for k, i in enumerate(pid.tolist()):
                rec = self._points.get(i)
                if rec is not None and rec.descriptor is not None:
                    out[k] = rec.descriptor
                    has[k] = True
        return out, has

    def point(self, pid: int) -> MapPoint:
        """Snapshot of one live point (KeyError if it is not live)."""
        with self._lock:
            rec = self._points.get(int(pid))
            if rec is None:
                raise KeyError(f"map point {pid} is not in the map (removed or never added)")
            return rec.freeze()

    def points(self, ids: Sequence[int] | NDArray[np.int64] | None = None) -> tuple[MapPoint, ...]:
        """Snapshots of the given live points (all live points when None); unknown ids are skipped."""
        with self._lock:
            if ids is None:
                return tuple(r.freeze() for r in self._points.values())
            return tuple(self._points[int(i)].freeze() for i in ids if int(i) in self._points)

    def retired(self) -> tuple[MapPoint, ...]:
        """Final snapshots of removed points (the most recent ``max_retired``; none with the
        default ``max_retired=0``), oldest first."""
        with self._lock:
            return tuple(self._retired)

    @property
    def n_removed(self) -> int:
        """Points removed so far (every reason): the numbering of :meth:`removed_ids`."""
        with self._lock:
            return self._n_removed

    def removed_ids(self, since: int) -> NDArray[np.int64] | None:
        """The ids of the removals after the first ``since`` (``since`` an earlier
        :attr:`n_removed`), oldest first; None when the journal no longer holds them all."""
        with self._lock:
            new = self._n_removed - int(since)
            if new < 0:
                raise GeometryError(
                    f"Map.removed_ids: since={since} is beyond the {self._n_removed} removals")
            if new > len(self._journal):
                return None
            out = np.fromiter(itertools.islice(self._journal, len(self._journal) - new, None),
                              dtype=np.int64, count=new)
        out.setflags(write=False)
        return out

    @property
    def removal_counts(self) -> Mapping[str, int]:
        """Points removed so far, per reason (``lost``, ``outlier``, ``left_window``, ``bounded_size``)."""
        with self._lock:
            return MappingProxyType({r.value: n for r, n in self._removed.items()})

    def state_counts(self) -> Mapping[str, int]:
        """Live points per state."""
        with self._lock:
            out = {s.value: 0 for s in PointState if s != PointState.REMOVED}
            for r in self._points.values():
                out[r.state.value] += 1
            return MappingProxyType(out)

    def snapshot(self) -> MapSnapshot:
        """Columnar read-only copy of all live points, in id order."""
        with self._lock:
            recs = [self._points[i] for i in sorted(self._points)]
            n = len(recs)
            ids = np.fromiter((r.id for r in recs), dtype=np.int64, count=n)
            states = np.fromiter((STATE_CODES[r.state] for r in recs), dtype=np.int8, count=n)
            p = np.full((n, 3), np.nan)
            desc = np.zeros((n, self.descriptor_bytes), dtype=np.uint8)
            has = np.zeros(n, dtype=bool)
            for k, r in enumerate(recs):
                if r.p_w_l is not None:
                    p[k] = r.p_w_l
                if r.descriptor is not None:
                    desc[k] = r.descriptor
                    has[k] = True
            n_obs = np.fromiter((r.n_obs for r in recs), dtype=np.int64, count=n)
            last = np.fromiter((r.last_t_ns for r in recs), dtype=np.int64, count=n)
            version = self._version
        for a in (ids, states, p, desc, has, n_obs, last):
            a.setflags(write=False)
        return MapSnapshot(version, ids, states, p, n_obs, last, desc, has)


def _ro_rows(a: NDArray[np.float64]) -> list[NDArray[np.float64]]:
    """The rows of a private read-only copy of ``a`` (views: one buffer for all of them)."""
    c = np.array(a, dtype=np.float64, copy=True)
    c.setflags(write=False)
    return list(c)


def _as_uv(uv: ArrayLike, what: str) -> NDArray[np.float64]:
    a = np.asarray(uv, dtype=np.float64)
    if a.ndim == 1 and a.shape[0] == 0:
        a = a.reshape(0, 2)
    if a.ndim != 2 or a.shape[1] != 2:
        raise GeometryError(f"{what}: pixels must have shape (N, 2), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise GeometryError(f"{what}: pixels must be finite")
    return a
