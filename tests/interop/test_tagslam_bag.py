"""TagSLAM's synchronizer emulated on stamps: exact sets, ApproximateTime sets with jitter and drops."""

from __future__ import annotations

import numpy as np

from tagvio.interop.tagslam_bag import match_topic, median_period_ns, sync_sets

MS = 1_000_000


def test_exact_sets_are_the_shared_stamps() -> None:
    a = np.array([0, 100, 200, 300]) * MS
    b = np.array([0, 100, 150, 300, 400]) * MS
    s = sync_sets({"cam0": a, "cam1": b}, approximate=False)
    np.testing.assert_array_equal(s.sets[:, 0], [0, 100 * MS, 300 * MS])
    assert s.max_spread_ns == 0 and dict(s.unmatched) == {"cam0": 1, "cam1": 2}


def test_approximate_sets_take_one_message_per_camera() -> None:
    rng = np.random.default_rng(1)
    t = np.arange(50) * 200 * MS
    a = t + rng.integers(0, 5 * MS, 50)
    b = t + 15 * MS + rng.integers(0, 5 * MS, 50)
    c = np.delete(t - 12 * MS, 20)  # camera c missed one frame
    s = sync_sets({"a": a, "b": b, "c": c}, approximate=True)
    # the frame c missed has no set (ApproximateTime drops a's and b's messages there), every other
    # frame one set of the three messages of that frame
    assert len(s.sets) == 49 and dict(s.unmatched) == {"a": 1, "b": 1, "c": 0}
    assert 27 * MS <= s.max_spread_ns <= 32 * MS
    np.testing.assert_array_equal(s.sets[:, 2], c)
    np.testing.assert_array_equal(s.sets[:, 0], np.delete(a, 20))
    assert median_period_ns(a) in range(190 * MS, 210 * MS)


def test_topic_names_with_and_without_the_slash() -> None:
    assert match_topic("a/tags", ["/a/tags"]) == "/a/tags"
    assert match_topic("/a/tags", ["a/tags"]) == "a/tags"
    assert match_topic("/a/tags", ["/a/tags", "a/tags"]) == "/a/tags"
    assert match_topic("b", ["/a"]) is None
