"""Map: lifecycle, removal counts, bounds, snapshots, thread safety."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from tagvio.errors import GeometryError
from tagvio.mapping.map import STATE_CODES, Map
from tagvio.mapping.mappoint import PointState, RemovalReason


def test_lifecycle_candidate_triangulated_tracked_removed() -> None:
    m = Map(max_retired=10)  # keep removed points' snapshots (statistics)
    ids = m.add_candidates(10, "cam0", [[1.0, 2.0], [3.0, 4.0]], np.arange(64, dtype=np.uint8).reshape(2, 32))
    assert ids.tolist() == [0, 1]
    assert m.point(0).state == PointState.CANDIDATE and m.point(0).p_w_l is None
    assert m.add_observations(ids, 20, "cam0", [[1.5, 2.5], [3.5, 4.5]]) == 2
    m.set_positions([0], [[1.0, 2.0, 3.0]], 20, reproj_err_px=[0.4])
    p = m.point(0)
    assert p.state == PointState.TRIANGULATED and p.n_obs == 2 and p.last_t_ns == 20
    np.testing.assert_array_equal(p.p_w_l, [1.0, 2.0, 3.0])
    assert [o.t_ns for o in p.observations] == [10, 20]
    np.testing.assert_array_equal(p.observations[1].uv, [1.5, 2.5])
    np.testing.assert_array_equal(p.descriptor, np.arange(32))
    m.set_positions([0], [[1.1, 2.0, 3.0]], 30, reproj_err_px=[0.2], state=PointState.TRACKED)
    m.set_positions([0], [[1.2, 2.0, 3.0]], 40)  # a later triangulation does not demote a tracked point
    p = m.point(0)
    assert p.state == PointState.TRACKED
    assert p.reproj_err_px == (0.4, 0.2) and [t for t, _ in p.position_history] == [20, 30, 40]
    assert p.n_obs_at_update == (2, 2, 2)
    assert m.remove([0], RemovalReason.OUTLIER) == 1
    assert 0 not in m and 1 in m
    with pytest.raises(KeyError, match="map point 0 is not in the map"):
        m.point(0)
    retired = m.retired()
    assert len(retired) == 1 and retired[0].removal_reason == RemovalReason.OUTLIER
    assert retired[0].state == PointState.REMOVED
    assert m.removal_counts["outlier"] == 1 and sum(m.removal_counts.values()) == 1
    assert m.state_counts() == {"candidate": 1, "triangulated": 0, "tracked": 0}


def test_snapshots_are_immutable_copies() -> None:
    m = Map()
    m.add_candidates(0, "cam0", np.zeros((3, 2)))
    m.set_positions([1], [[0.0, 0.0, 5.0]], 0)
    s = m.snapshot()
    assert s.ids.tolist() == [0, 1, 2]
    assert s.states.tolist() == [STATE_CODES[PointState.CANDIDATE], STATE_CODES[PointState.TRIANGULATED], 0]
    assert s.with_position().tolist() == [False, True, False]
    assert np.isnan(s.p_w_l[0]).all() and s.p_w_l[1, 2] == 5.0
    with pytest.raises(ValueError, match="read-only"):
        s.p_w_l[1, 2] = 1.0
    v = s.version
    m.set_positions([1], [[0.0, 0.0, 6.0]], 1)
    assert s.p_w_l[1, 2] == 5.0 and m.snapshot().p_w_l[1, 2] == 6.0 and m.version > v
    pt = m.point(1)
    with pytest.raises(ValueError, match="read-only"):
        pt.observations[0].uv[0] = 3.0
    p, has = m.positions([2, 1, 99])
    assert has.tolist() == [False, True, False] and p[1, 2] == 6.0


def test_stored_pixels_and_positions_are_private_read_only_copies() -> None:
    m = Map()
    uv = np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]])
    ids = m.add_candidates(0, "cam0", uv)
    obs = uv + 10.0
    assert m.add_observations([ids[2], 77, ids[0]], 5, "cam0", obs) == 2  # 77: unknown, skipped
    p = np.array([[0.0, 0.0, 4.0], [1.0, 1.0, 5.0]])
    assert m.set_positions([ids[1], ids[2]], p, 5, reproj_err_px=[0.3, 0.1]) == 2
    uv[:] = -1.0  # the caller's arrays may change afterwards: the map keeps what it was given
    obs[:] = -1.0
    p[:] = -1.0
    pt0, pt2 = m.point(int(ids[0])), m.point(int(ids[2]))
    np.testing.assert_array_equal(pt0.observations[0].uv, [1.0, 2.0])
    np.testing.assert_array_equal(pt0.observations[1].uv, [15.0, 16.0])  # row 2 of obs
    np.testing.assert_array_equal(pt2.observations[1].uv, [11.0, 12.0])  # row 0
    assert pt2.last_t_ns == 5 and pt2.n_obs == 2 and pt2.reproj_err_px == (0.1,)
    np.testing.assert_array_equal(pt2.p_w_l, [1.0, 1.0, 5.0])
    np.testing.assert_array_equal(pt2.position_history[0][1], [1.0, 1.0, 5.0])
    with pytest.raises(ValueError, match="read-only"):
        pt2.position_history[0][1][0] = 0.0
    pos, has = m.positions([ids[2], 99, ids[0], ids[1]])
    assert has.tolist() == [True, False, False, True]
    np.testing.assert_array_equal(pos[[0, 3]], [[1.0, 1.0, 5.0], [0.0, 0.0, 4.0]])
    assert np.isnan(pos[[1, 2]]).all()
    pos[0] = 7.0  # a copy: the map's point is unchanged
    np.testing.assert_array_equal(m.positions([ids[2]])[0], [[1.0, 1.0, 5.0]])
    m.add_observations([ids[2]], 3, "cam0", [[0.0, 0.0]])  # a late observation: last_t_ns stays
    assert m.point(int(ids[2])).last_t_ns == 5


def test_bounded_size_evicts_candidates_first_then_least_recent() -> None:
    m = Map(max_points=4)
    a = m.add_candidates(0, "cam0", np.zeros((2, 2)))
    m.set_positions(a, np.ones((2, 3)), 0)  # two triangulated points, seen at t=0
    b = m.add_candidates(5, "cam0", np.zeros((2, 2)))  # two candidates
    m.add_observations(a[:1], 9, "cam0", np.zeros((1, 2)))  # point 0 seen recently
    c = m.add_candidates(10, "cam0", np.zeros((3, 2)))
    live = set(m.snapshot().ids.tolist())
    assert len(live) == 4
    assert not (set(b.tolist()) & live)  # the candidates went first
    assert 0 in live and 1 not in live  # then the least recently seen
    assert set(c.tolist()) <= live
    assert m.removal_counts["bounded_size"] == 3
    with pytest.raises(GeometryError, match="cannot add 5 points to a map bounded to 4"):
        m.add_candidates(11, "cam0", np.zeros((5, 2)))


def test_observations_and_history_are_bounded_but_counted() -> None:
    m = Map(max_observations=3, max_history=2)
    (i,) = m.add_candidates(0, "cam0", np.zeros((1, 2))).tolist()
    for t in range(1, 10):
        m.add_observations([i], t, "cam0", [[float(t), 0.0]])
        m.set_positions([i], [[0.0, 0.0, float(t)]], t, [0.1 * t])
    p = m.point(i)
    assert p.n_obs == 10 and [o.t_ns for o in p.observations] == [7, 8, 9]
    assert len(p.position_history) == 2 and p.reproj_err_px == pytest.approx((0.8, 0.9))


def test_removed_points_leave_only_their_ids_in_a_bounded_journal() -> None:
    """By default a removed point keeps nothing (no archive: it grew the matching process by
    ~70 KB a frame); its id is in the journal, the most recent ``removal_journal`` removals."""
    m = Map(max_points=10, removal_journal=5)
    for t in range(100):  # 100 frames: 3 new points, 3 removed (the oldest live ones)
        m.add_candidates(t, "cam0", np.zeros((3, 2)))
        if len(m) > 6:
            m.remove(m.snapshot().ids[:3], RemovalReason.LOST)
    assert m.retired() == () and len(m._retired) == 0  # no archive
    assert len(m._journal) == 5 and m.n_removed == sum(m.removal_counts.values()) == 3 * 98
    assert len(m) == 6 and m.alive([294, 299, 293, 1000]).tolist() == [True, True, False, False]
    np.testing.assert_array_equal(m.removed_ids(m.n_removed - 3), [291, 292, 293])
    np.testing.assert_array_equal(m.removed_ids(m.n_removed - 5), [289, 290, 291, 292, 293])
    assert m.removed_ids(m.n_removed).size == 0
    assert m.removed_ids(m.n_removed - 6) is None  # older than the journal holds
    with pytest.raises(GeometryError, match="since=1000 is beyond the 294 removals"):
        m.removed_ids(1000)
    with pytest.raises(GeometryError, match="need removal_journal >= 1, got 0"):
        Map(removal_journal=0)


def test_left_window_and_unknown_ids() -> None:
    m = Map()
    ids = m.add_candidates(0, "cam0", np.zeros((3, 2)))
    m.add_observations(ids[2:], 100, "cam0", np.zeros((1, 2)))
    assert m.remove_older_than(50).tolist() == [0, 1]
    assert m.removal_counts["left_window"] == 2
    assert m.remove([0, 77], RemovalReason.LOST) == 0  # already gone / never existed
    assert m.add_observations([77], 5, "cam0", np.zeros((1, 2))) == 0


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda m: m.add_candidates(0, "c", np.zeros((2, 3))), r"pixels must have shape \(N, 2\)"),
        (lambda m: m.add_candidates(0, "c", [[np.nan, 0.0]]), "pixels must be finite"),
        (lambda m: m.add_candidates(0, "c", np.zeros((2, 2)), np.zeros((2, 16))), "descriptors must be"),
        (lambda m: m.set_positions([0], [[np.inf, 0.0, 0.0]], 0), "positions must be finite"),
        (lambda m: m.set_positions([0, 1], [[0.0, 0.0, 0.0]], 0), "2 ids but 1 positions"),
        (lambda m: m.set_positions([0], [[0.0, 0, 0]], 0, state=PointState.REMOVED), "state must be"),
    ],
)
def test_bad_input_raises_geometry_error(call: object, message: str) -> None:
    m = Map()
    m.add_candidates(0, "c", np.zeros((2, 2)))
    with pytest.raises(GeometryError, match=message):
        call(m)  # type: ignore[operator]


def test_concurrent_writers_and_readers_keep_the_map_consistent() -> None:
    m = Map(max_points=100_000)
    n_writers, per_writer = 4, 200
    errors: list[BaseException] = []
    stop = threading.Event()

    def writer(w: int) -> None:
        try:
            for k in range(per_writer):
                ids = m.add_candidates(k, f"cam{w}", np.full((3, 2), float(k)))
                m.add_observations(ids, k + 1, f"cam{w}", np.zeros((3, 2)))
                m.set_positions(ids[:2], np.full((2, 3), float(w)), k + 1)
                m.remove(ids[2:], RemovalReason.LOST)
        except BaseException as exc:  # pragma: no cover - reported below
            errors.append(exc)

    def reader() -> None:
        try:
            while not stop.is_set():
                s = m.snapshot()
                # every snapshot is internally consistent: points with a position are exactly
                # the triangulated ones, and no candidate has one
                assert np.array_equal(s.with_position(), np.all(np.isfinite(s.p_w_l), axis=1))
                assert len(set(s.ids.tolist())) == len(s)
                for p in m.points(s.ids[:5]):
                    assert p.n_obs >= 1
        except BaseException as exc:  # pragma: no cover
            errors.append(exc)

    readers = [threading.Thread(target=reader) for _ in range(2)]
    writers = [threading.Thread(target=writer, args=(w,)) for w in range(n_writers)]
    for t in readers + writers:
        t.start()
    for t in writers:
        t.join()
    stop.set()
    for t in readers:
        t.join()
    assert not errors, errors
    total = n_writers * per_writer * 3
    assert len(m) == total * 2 // 3
    assert m.removal_counts["lost"] == total // 3
    s = m.snapshot()
    assert len(set(s.ids.tolist())) == len(s) and int(s.ids.max()) < total
    assert np.all(s.n_obs == 2)
