"""The keyframe policy's memory: it forgets the states that left the window."""

from __future__ import annotations

from tagvio.estimator.keyframes import WindowKeyframes


def test_keyframes_that_left_the_window_are_forgotten() -> None:
    kf = WindowKeyframes(interval_s=0.2, lag=2)
    dt = 50_000_000  # 20 Hz: every 4th state a keyframe
    slots: list[tuple[int, int]] = []
    for i in range(4000):
        kf.mark(i, i * dt, slots)
        slots = [*slots, (i, i * dt)][-10:]  # a window of the 10 newest states
    assert [s[0] for s in slots if kf.is_keyframe(s[0])] == [3992, 3996]
    assert len(kf._keyframes) <= len(slots)  # not the 1000 keyframes of the run
