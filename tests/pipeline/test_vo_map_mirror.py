"""MapMirror answers the estimator's map queries as the real Map does, fed by DeltaTracker deltas,
and the estimator's writes replay on the real map (tagvio.pipeline.map_mirror)."""

from __future__ import annotations

import numpy as np
import pytest

from tagvio.errors import GeometryError
from tagvio.frontend.messages import FrontendResult
from tagvio.mapping.map import Map
from tagvio.mapping.mappoint import PointState, RemovalReason
from tagvio.pipeline.map_mirror import DeltaTracker, MapMirror, apply_ops


def _result(m: Map, t_ns: int, ids: np.ndarray) -> FrontendResult:
    _, has = m.positions(ids)
    n = ids.size
    return FrontendResult(t_ns, "cam0", ids.astype(np.int64), np.zeros((n, 2)), np.zeros((n, 2)), has,
                          np.zeros(0, np.int64), False, "none", "ok", {}, {})


@pytest.mark.parametrize("journal", [None, 1])  # 1: removals found by comparing live ids
def test_mirror_matches_the_map_through_frontend_and_estimator_writes(journal: int | None) -> None:
    m, mirror = Map(removal_journal=journal), MapMirror()
    tracker = DeltaTracker(m)
    rng = np.random.default_rng(0)
    ids = m.add_candidates(100, "cam0", rng.uniform(0, 500, (6, 2)))
    m.set_positions(ids[:4], rng.normal(size=(4, 3)), 100)  # the frontend triangulates four
    mirror.apply(tracker.delta(100, {"cam0": _result(m, 100, ids)}))
    m.add_observations(ids[1:], 200, "cam0", np.zeros((5, 2)))  # ids[0] not seen again
    m.remove(ids[5:], RemovalReason.LOST)
    mirror.apply(tracker.delta(200, {"cam0": _result(m, 200, ids[1:])}))  # a removed id still tracked

    p, ok = mirror.positions(ids)
    p_map, ok_map = m.positions(ids)
    np.testing.assert_array_equal(ok, ok_map)
    np.testing.assert_array_equal(p[ok], p_map[ok_map])
    # the estimator's writes: refined positions, an outlier, the points older than t = 150
    mirror.set_positions(ids[1:3], np.ones((2, 3)), 200, np.ones(2), state=PointState.TRACKED)
    mirror.remove(ids[3:4], RemovalReason.OUTLIER)
    gone = mirror.remove_older_than(150)
    np.testing.assert_array_equal(gone, [ids[0]])
    apply_ops(m, mirror.take_ops())
    assert mirror.take_ops() == []
    assert sorted(m.snapshot().ids.tolist()) == sorted([int(ids[1]), int(ids[2]), int(ids[4])]) == sorted(
        int(i) for i in ids if i in mirror)
    p, ok = mirror.positions(ids)
    p_map, ok_map = m.positions(ids)
    np.testing.assert_array_equal(ok, ok_map)
    np.testing.assert_array_equal(p[ok], p_map[ok_map])
    assert m.point(int(ids[1])).state == PointState.TRACKED
    assert dict(m.removal_counts) == {"lost": 1, "outlier": 1, "left_window": 1, "bounded_size": 0}
    # the next delta reports the replayed removals; the mirror stays consistent
    mirror.apply(tracker.delta(300, {"cam0": _result(m, 300, ids[1:3])}))
    assert sorted(int(i) for i in ids if i in mirror) == sorted(m.snapshot().ids.tolist())


@pytest.mark.parametrize("owner", ["Map", "MapMirror"])
def test_bad_position_updates_are_refused_alike(owner: str) -> None:
    """The mirror refuses what the map would, at the call (not later, in the other process)."""
    store = Map() if owner == "Map" else MapMirror()
    ids = np.array([1, 2])
    with pytest.raises(GeometryError, match=rf"{owner}\.set_positions: 2 ids but 1 positions"):
        store.set_positions(ids, np.zeros((1, 3)), 0)
    with pytest.raises(GeometryError, match=rf"{owner}\.set_positions: positions must be finite"):
        store.set_positions(ids, np.full((2, 3), np.nan), 0)
    with pytest.raises(GeometryError, match=rf"{owner}\.set_positions: 2 ids but 3 errors"):
        store.set_positions(ids, np.zeros((2, 3)), 0, reproj_err_px=np.zeros(3))
    with pytest.raises(GeometryError, match=rf"{owner}\.set_positions: state must be triangulated or"):
        store.set_positions(ids, np.zeros((2, 3)), 0, state=PointState.CANDIDATE)
