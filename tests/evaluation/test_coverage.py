"""The denominator of a run's coverage: frames whose detections include a map or estimated tag."""

from __future__ import annotations

from tagvio.evaluation.coverage import frames_with_known_tags


def test_map_tags_and_tags_estimated_from_placed_frames() -> None:
    frames = [
        {"cam0": [7]},  # tag 7 alone, not in the map and not estimated yet: not placeable
        {"cam0": [1, 7]},  # a map tag: placeable, and 7 is estimated from here on
        {"cam0": [7]},  # 7 is now known
        {"cam0": []},  # no detection: not a frame with detections
        {"cam0": [9], "cam1": [1]},  # cam1 sees a map tag; cam0 sees only the unknown 9
        {"cam0": [9]},  # 9 was seen in a placed frame
        {"cam0": [5]},  # 5 never in a placed frame
    ]
    cov = frames_with_known_tags(frames, {1, 2})
    assert (cov.frames, cov.placeable) == (6, 4)
    assert cov.placeable_mask == (False, True, True, False, True, True, False)
    assert cov.per_camera == {"cam0": 3, "cam1": 1}
    assert not cov.anchored_without_map
    assert cov.ratio(3) == 0.75


def test_tags_outside_the_map_never_known_when_not_estimated() -> None:
    frames = [{"cam0": [1, 7]}, {"cam0": [7]}, {"cam0": [1]}]
    cov = frames_with_known_tags(frames, {1}, estimate_unknown_tags=False)
    assert cov.placeable_mask == (True, False, True)
    assert cov.ratio(2) == 1.0


def test_without_a_map_the_first_frame_anchors() -> None:
    frames = [{"cam0": []}, {"cam0": [3]}, {"cam0": [3, 4]}, {"cam0": [4]}, {"cam0": [8]}]
    cov = frames_with_known_tags(frames, ())
    assert cov.anchored_without_map
    assert cov.placeable_mask == (False, True, True, True, False)
    assert cov.placeable == 3 and cov.frames == 4
    assert frames_with_known_tags([], ()).ratio(0) is None
