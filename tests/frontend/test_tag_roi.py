"""Tag search in regions of interest: the planner's rules, and the same corners as a full search."""

from __future__ import annotations

import numpy as np
import pytest
from frontend_synth import load_tag_bitmap, render_tag, tag_homography, true_corners

from conftest import shared_dataset
from tagvio.errors import ConfigError
from tagvio.frontend.tag_roi import RoiConfig, RoiPlanner, grid_alignment, merge_rects
from tagvio.frontend.tags import TagDetector

KEY = ("tag36h11", 7)
SHAPE = (480, 752)


def square(x: float, y: float, s: float = 40.0) -> np.ndarray:
    return np.array([[x, y + s], [x + s, y + s], [x + s, y], [x, y]], dtype=np.float64)


def test_alignment_and_merging() -> None:
    assert [grid_alignment(d) for d in (1.0, 1.5, 2.0, 3.0)] == [4, 6, 8, 12]
    got = merge_rects([(0, 0, 10, 10), (10, 5, 20, 30), (50, 50, 60, 60)])
    assert got == [(0, 0, 20, 30), (50, 50, 60, 60)]
    # a merge can make a box overlap a third one: merged until no two overlap
    assert merge_rects([(0, 0, 10, 10), (30, 0, 40, 10), (5, 5, 35, 8)]) == [(0, 0, 40, 10)]
    for bad in (dict(full_frame_interval=0), dict(margin_px=-1.0), dict(max_area_fraction=0.0),
                dict(max_gap_ns=0)):
        with pytest.raises(ConfigError, match="RoiConfig"):
            RoiConfig(**bad)  # type: ignore[arg-type]


def test_plan_full_frame_rules_and_aligned_regions() -> None:
    p = RoiPlanner(RoiConfig(full_frame_interval=4, margin_px=10.0), quad_decimate=2.0)
    assert p.plan("cam0", 0, SHAPE) is None  # first frame
    p.update("cam0", 0, SHAPE, None, {KEY: square(100.3, 200.7)}, False)
    p.update("cam0", 50, SHAPE, [(64, 160, 200, 296)], {KEY: square(104.3, 202.7)}, False)  # moving +4, +2
    rects = p.plan("cam0", 100, SHAPE)
    assert rects is not None and len(rects) == 1
    x0, y0, x1, y1 = rects[0]
    assert all(v % 8 == 0 for v in (x0, y0, x1, y1))  # the decimation / threshold grid
    # last box and the predicted one (+4, +2), grown by the margin and half the displacement
    assert x0 <= 104.3 - 10 and x1 >= 104.3 + 44 + 10 and y0 <= 202.7 - 10 and y1 >= 202.7 + 42 + 10
    assert p.plan("cam1", 100, SHAPE) is None  # per camera
    assert p.plan("cam0", 50, SHAPE) is None  # not after the last frame
    assert p.plan("cam0", 50 + 250_000_001, SHAPE) is None  # gap
    assert p.plan("cam0", 100, (240, 320)) is None  # another image size
    p.update("cam0", 100, SHAPE, rects, {KEY: square(108.3, 204.7)}, False)
    assert p.plan("cam0", 150, SHAPE) is not None
    p.update("cam0", 150, SHAPE, p.plan("cam0", 150, SHAPE), {KEY: square(112.3, 206.7)}, False)
    assert p.plan("cam0", 200, SHAPE) is None  # every 4th frame in full
    # a detection dropped at a region's edge: the next frame in full
    p.update("cam0", 200, SHAPE, None, {KEY: square(112.3, 206.7)}, False)
    p.update("cam0", 250, SHAPE, [(64, 160, 200, 296)], {KEY: square(112.3, 206.7)}, True)
    assert p.plan("cam0", 300, SHAPE) is None
    # regions covering more than max_area_fraction of the image: in full
    big = RoiPlanner(RoiConfig(full_frame_interval=4, max_area_fraction=0.01), 2.0)
    big.update("cam0", 0, SHAPE, None, {KEY: square(100.0, 100.0, 80.0)}, False)
    assert big.plan("cam0", 50, SHAPE) is None


def test_a_tag_not_found_is_searched_for_in_wider_regions() -> None:
    p = RoiPlanner(RoiConfig(full_frame_interval=10, margin_px=24.0), quad_decimate=2.0)
    k_a, k_b, k_c = ("tag36h11", 1), ("tag36h11", 2), ("tag36h11", 3)
    tags = {k_a: square(60.0, 60.0), k_b: square(600.0, 60.0), k_c: square(300.0, 300.0)}
    p.update("cam0", 0, SHAPE, None, tags, False)
    assert p.plan("cam0", 50, SHAPE) is None  # all new: their motion is unknown
    p.update("cam0", 50, SHAPE, None, tags, False)
    areas = []
    for k in range(2, 6):
        rects = p.plan("cam0", 50 * k, SHAPE)
        assert rects is not None and len(rects) == 3
        c_rect = next(r for r in rects if r[0] <= 300 < r[2] and r[1] <= 300 < r[3])
        areas.append((c_rect[2] - c_rect[0]) * (c_rect[3] - c_rect[1]))
        p.update("cam0", 50 * k, SHAPE, rects, {k_a: tags[k_a], k_b: tags[k_b]}, False)  # not C
    # margin 24, then 72, then 120 px (and no more) around C's last position
    assert areas[0] < areas[1] < areas[2] == areas[3]
    assert 88 * 88 <= areas[0] and 184 * 184 <= areas[1] and 280 * 280 <= areas[2] <= 296 * 296


def test_fast_motion_a_jump_or_a_new_view_search_in_full() -> None:
    def planner_after(moves: list[dict[tuple[str, int], np.ndarray]]) -> RoiPlanner:
        p = RoiPlanner(RoiConfig(full_frame_interval=10, margin_px=24.0, max_motion_px=24.0), 2.0)
        for k, found in enumerate(moves):
            p.update("cam0", 50 * k, SHAPE, None if k < 2 else p.plan("cam0", 50 * k, SHAPE), found, False)
        return p

    k_a, k_b, k_c = ("tag36h11", 1), ("tag36h11", 2), ("tag36h11", 3)
    still = {k_a: square(60.0, 60.0), k_b: square(600.0, 60.0), k_c: square(300.0, 300.0)}
    assert planner_after([still, still, still]).plan("cam0", 150, SHAPE) is not None
    moved = {k: c + np.array([30.0, 0.0]) for k, c in still.items()}  # 30 px in one frame
    assert planner_after([still, moved]).plan("cam0", 100, SHAPE) is None
    slow = {k: c + np.array([10.0, 0.0]) for k, c in still.items()}
    assert planner_after([still, slow]).plan("cam0", 100, SHAPE) is not None
    # two of the three not found in their regions: a jump
    assert planner_after([still, still, {k_a: still[k_a]}]).plan("cam0", 150, SHAPE) is None
    # mostly tags that were not searched for: the view changes
    more = {**still, ("tag36h11", 4): square(400.0, 100.0), ("tag36h11", 5): square(500.0, 100.0),
            ("tag36h11", 6): square(500.0, 200.0), ("tag36h11", 7): square(600.0, 300.0)}
    assert planner_after([still, still, more]).plan("cam0", 150, SHAPE) is None


def tag_frames(det: TagDetector, centres: list[float]) -> list[tuple[int, np.ndarray | None, np.ndarray]]:
    """Detect tag 7 rendered at each centre u (v = 120) in consecutive frames: (full frames so far,
    corners or None, true corners) per frame."""
    bitmap = load_tag_bitmap(shared_dataset("apriltag_tag_bitmaps"), "tag36h11", 7)
    out = []
    for k, cx in enumerate(centres):
        H = tag_homography(10, (cx, 120.0), 60.0, 0.2)
        got = det.detect(render_tag(bitmap, H, (240, 320)), 1000 + 50 * k, "cam0").detections
        assert len(got) <= 1
        out.append((det.counts["full_frames"], got[0].corners if got else None, true_corners(H, 10)))
    return out


def test_a_tag_at_a_region_edge_is_dropped_and_found_in_full_next() -> None:
    det = TagDetector(roi=RoiConfig(full_frame_interval=10, margin_px=8.0))  # align 4, edge 8 px
    # new (full twice: its motion is unknown), moving 2 px (in a region), 6 px: detected within
    # 8 px of the region's edge, dropped; the next frame in full
    res = tag_frames(det, [100.0, 100.0, 102.0, 108.0, 108.0])
    assert [r[0] for r in res] == [1, 2, 2, 2, 3]
    assert res[3][1] is None and det.counts["roi_edge_dropped"] == 1
    for _, got, want in (res[0], res[1], res[2], res[4]):
        assert got is not None and np.abs(got - want).max() < 0.1


def test_a_tag_that_left_its_region_is_found_again() -> None:
    det = TagDetector(roi=RoiConfig(full_frame_interval=10, margin_px=8.0))
    res = tag_frames(det, [100.0, 100.0, 102.0, 130.0, 130.0])  # jumps 28 px: out of its region
    assert res[3][1] is None and res[3][0] == 2  # searched in the region: not there
    assert res[4][0] == 3 and res[4][1] is not None  # its only tag lost: a full search finds it
    assert np.abs(res[4][1] - res[4][2]).max() < 0.1


@pytest.mark.parametrize("quad_decimate", [2.0, 1.0])
def test_regions_give_the_full_frame_corners_on_rendered_frames(quad_decimate: float) -> None:
    from tagvio.sim import generate, load_scenario

    rec = generate(load_scenario("default"), seed=0, duration_s=0.8)
    fams = tuple(sorted({t.family for t in rec.tag_map.tags}))
    full = TagDetector(families=fams, quad_decimate=quad_decimate, roi=RoiConfig(full_frame_interval=1))
    roi = TagDetector(families=fams, quad_decimate=quad_decimate, roi=RoiConfig(full_frame_interval=8))
    n_tags = 0
    for t in rec.frame_times_ns["cam0"].tolist():
        img = rec.render("cam0", int(t))
        a = {(d.family, d.tag_id): d.corners for d in full.detect(img, int(t), "cam0").detections}
        b = {(d.family, d.tag_id): d.corners for d in roi.detect(img, int(t), "cam0").detections}
        assert set(b) == set(a)  # no tag enters the view in these frames
        for k in a:
            np.testing.assert_allclose(b[k], a[k], atol=1e-3)  # measured: 5e-5 px (rounding)
        n_tags += len(a)
    assert n_tags > 20 * 17
    assert full.counts["full_frames"] == full.counts["frames"] == 17
    assert roi.counts["full_frames"] <= 5  # the rest in regions


def test_plan_has_every_tag_box() -> None:
    # three tags (two moving, one missed once) far apart: one region each, the box of the last
    # and the predicted corners grown by margin (x3 once missed) + half the motion, on the grid
    p = RoiPlanner(RoiConfig(full_frame_interval=10), quad_decimate=1.0)
    a, b, c = ("tag36h11", 1), ("tag36h11", 2), ("tag36h11", 3)
    p.update("cam0", 0, SHAPE, None, {a: square(100.2, 100.7), b: square(400.0, 300.0, 30.0),
                                      c: square(600.5, 50.5, 20.0)}, False)
    p.update("cam0", 50, SHAPE, None, {a: square(100.2, 100.7), b: square(400.0, 300.0, 30.0),
                                       c: square(600.5, 50.5, 20.0)}, False)
    p.update("cam0", 100, SHAPE, [(0, 0, 752, 480)], {a: square(106.2, 98.7), b: square(397.0, 304.0, 30.0)},
             False)  # c searched for, not found: missed once

    def box(x: float, y: float, s: float, dx: float, dy: float, grow: float) -> tuple[int, int, int, int]:
        lo_u, lo_v = min(x, x + dx) - grow, min(y, y + dy) - grow
        hi_u, hi_v = max(x + s, x + s + dx) + grow + 1.0, max(y + s, y + s + dy) + grow + 1.0
        return (max(0, int(np.floor(lo_u / 4) * 4)), max(0, int(np.floor(lo_v / 4) * 4)),  # align 4
                min(752, int(np.ceil(hi_u / 4) * 4)), min(480, int(np.ceil(hi_v / 4) * 4)))

    want = sorted([box(106.2, 98.7, 40.0, 6.0, -2.0, 24.0 + 0.5 * np.hypot(6.0, 2.0)),
                   box(397.0, 304.0, 30.0, -3.0, 4.0, 24.0 + 2.5),
                   box(600.5, 50.5, 20.0, 0.0, 0.0, 72.0)])
    assert p.plan("cam0", 150, SHAPE) == want


def _tagless_sequence(det: TagDetector, sizes: list[float | None]) -> list[np.ndarray | None]:
    """Frames of a smooth tag-free image, or of tag 7 (``size`` px) in the middle: the corners
    found in each (None: none)."""
    bitmap = load_tag_bitmap(shared_dataset("apriltag_tag_bitmaps"), "tag36h11", 7)
    out: list[np.ndarray | None] = []
    for k, size in enumerate(sizes):
        if size is None:
            img = np.tile(np.linspace(90, 200, 320), (240, 1)).astype(np.uint8)
        else:
            H = tag_homography(10, (160.0, 120.0), size, 0.2)
            img = render_tag(bitmap, H, (240, 320), background=170)
        got = det.detect(img, 1000 + 50 * k, "cam0").detections
        out.append(got[0].corners if got else None)
    return out


def test_tagless_frames_are_searched_on_the_coarse_image() -> None:
    """No tag in view: whole-image searches at quad_decimate 2 but every full_frame_interval-th;
    a tag the coarse search finds is reported from the search at the detector's own decimation
    (the full search's corners) in that frame; one only the fine search finds waits for it."""
    big, small = 30.0, 11.0  # 11 px: quad_decimate 1 finds it, 2 does not
    det = TagDetector(roi=RoiConfig(full_frame_interval=4))
    got = _tagless_sequence(det, [None, None, big, big])
    assert got[0] is None and got[1] is None and got[2] is not None and got[3] is not None
    assert (det.counts["full_frames"], det.counts["coarse_frames"]) == (2, 1)  # f0 full, f1 coarse, f3 full
    full = TagDetector(roi=RoiConfig(full_frame_interval=1))
    want = _tagless_sequence(full, [None, None, big, big])
    for a, b in zip(got[2:], want[2:]):
        assert a is not None and b is not None
        np.testing.assert_allclose(a, b, atol=1e-3)
    det = TagDetector(roi=RoiConfig(full_frame_interval=4))
    got = _tagless_sequence(det, [None, small, small, small, small, small])
    # f0 in full, f1-f3 coarse (missed), f4 in full again: found 3 frames late
    assert [g is not None for g in got] == [False, False, False, False, True, True]
    assert det.counts["coarse_frames"] == 3
    off = TagDetector(roi=RoiConfig(full_frame_interval=4, tagless_decimate=0.0))
    got = _tagless_sequence(off, [None, small, small])
    assert [g is not None for g in got] == [False, True, True] and off.counts["coarse_frames"] == 0
    with pytest.raises(ConfigError, match=r"tagless_decimate must be 0 \(off\) or >= 1, got 0\.5"):
        RoiConfig(tagless_decimate=0.5)


def _box(c: np.ndarray, grow: float, align: int = 4) -> tuple[int, int, int, int]:
    """The region of corners ``c`` (4, 2) grown by ``grow``, snapped to the grid (no motion)."""
    lo, hi = c.min(axis=0) - grow, c.max(axis=0) + grow + 1.0
    return (max(0, int(np.floor(lo[0] / align) * align)), max(0, int(np.floor(lo[1] / align) * align)),
            min(752, int(np.ceil(hi[0] / align) * align)), min(480, int(np.ceil(hi[1] / align) * align)))


def test_predicted_tags_are_searched_where_predicted() -> None:
    """``expected`` corners (from the map and a predicted pose): each predicted tag's box at its
    predicted corners grown by ``predicted_margin_px``, also a tag the last frame did not see; the
    last frame's other tags as before; the whole image every ``predicted_full_frame_interval``
    frames; tags found where predicted are no "new view"."""
    cfg = RoiConfig(full_frame_interval=4, predicted_full_frame_interval=6, predicted_margin_px=8.0)
    p = RoiPlanner(cfg, quad_decimate=1.0)
    a, b, c, u = ("tag36h11", 1), ("tag36h11", 2), ("tag36h11", 3), ("tag36h11", 99)  # u, c: not in the map
    last = {a: square(100.0, 100.0), u: square(500.0, 300.0)}
    for t in (0, 50):  # the first frame with tags is followed by a second full search
        p.update("cam0", t, SHAPE, None, last, False)
    exp = {a: square(110.0, 104.0), b: square(300.0, 200.0)}
    rects = p.plan("cam0", 100, SHAPE, exp)
    assert rects == sorted([_box(exp[a], 8.0), _box(exp[b], 8.0), _box(last[u], 24.0)])
    found = {a: exp[a] + 0.5, b: exp[b] - 0.5, c: square(600.0, 40.0)}
    p.update("cam0", 100, SHAPE, rects, found, False)
    assert p.plan("cam0", 150, SHAPE, exp) is not None  # b was predicted, c alone new: no new view
    # the same frames without a prediction: two of three tags found unsearched, a new view
    q = RoiPlanner(cfg, quad_decimate=1.0)
    for t in (0, 50):
        q.update("cam0", t, SHAPE, None, last, False)
    q.update("cam0", 100, SHAPE, q.plan("cam0", 100, SHAPE), found, False)
    assert q.plan("cam0", 150, SHAPE) is None
    # with the prediction, the whole image only every predicted_full_frame_interval-th frame
    for k in range(3, 7):
        assert p.plan("cam0", 50 * k, SHAPE, exp) is not None, k
        p.update("cam0", 50 * k, SHAPE, [(0, 0, 8, 8)], found, False)
    assert p.plan("cam0", 350, SHAPE, exp) is None


def test_a_prediction_off_by_more_than_its_tolerance_is_not_used() -> None:
    cfg = RoiConfig(predicted_margin_px=8.0, max_prediction_error_px=4.0)
    p = RoiPlanner(cfg, quad_decimate=1.0)
    a = ("tag36h11", 1)
    for t in (0, 50):
        p.update("cam0", t, SHAPE, None, {a: square(100.0, 100.0)}, False)
    rects = p.plan("cam0", 100, SHAPE, {a: square(100.0, 100.0)})
    assert rects == [_box(square(100.0, 100.0), 8.0)]
    p.update("cam0", 100, SHAPE, rects, {a: square(106.0, 100.0)}, False)  # found 6 px off
    # the next plan ignores the prediction: constant velocity (6 px a frame), 24 px + half the motion
    got = p.plan("cam0", 150, SHAPE, {a: square(112.0, 100.0)})
    both = np.r_[square(106.0, 100.0), square(112.0, 100.0)]
    assert got == [_box(both, 24.0 + 3.0)]
    p.update("cam0", 150, SHAPE, got, {a: square(113.0, 100.0)}, False)  # 1 px from that prediction
    assert p.plan("cam0", 200, SHAPE, {a: square(119.0, 100.0)}) == [_box(square(119.0, 100.0), 8.0)]


def test_map_tag_projector_predicts_the_tags_in_view() -> None:
    from tagvio.frontend.tag_roi import MapTagProjector
    from tagvio.geometry.camera import PinholeCamera
    from tagvio.io.tagmap import TagMap, TagSpec

    cam = PinholeCamera(752, 480, 458.0, 457.0, 367.0, 248.0)

    def at(x: float, z: float) -> np.ndarray:
        T = np.eye(4)
        T[0, 3], T[2, 3] = x, z
        return T

    tags = (TagSpec("tag36h11", 1, 0.2, at(0.1, 2.0)),   # in view, ~46 px edges
            TagSpec("tag36h11", 2, 0.2, at(0.0, -2.0)),  # behind the camera
            TagSpec("tag36h11", 3, 0.2, at(0.0, 9.0)),   # ~10 px edges: below 12 px
            TagSpec("tag36h11", 4, 0.2, at(3.0, 2.0)))   # outside the image
    proj = MapTagProjector(TagMap(tags))
    got = proj.expected(cam, np.eye(4))
    assert set(got) == {("tag36h11", 1)}
    np.testing.assert_allclose(got[("tag36h11", 1)], cam.project(tags[0].corners_m())[0], atol=1e-12)
    assert set(proj.expected(cam, at(0.0, 2.5))) == {("tag36h11", 3)}  # 6.5 m from tag 3: 14 px
    assert MapTagProjector(TagMap(())).expected(cam, np.eye(4)) == {}


def test_regions_predicted_from_the_pose_give_the_full_frame_corners_on_rendered_frames() -> None:
    """Tags predicted from the map and the true pose: every tag of a full search found, with its
    corners, and the whole image searched only on the first two frames."""
    from tagvio.frontend.tag_roi import MapTagProjector
    from tagvio.sim import generate, load_scenario

    rec = generate(load_scenario("default"), seed=0, duration_s=0.8)
    fams = tuple(sorted({t.family for t in rec.tag_map.tags}))
    cal = rec.rig.cameras[0]
    proj = MapTagProjector(rec.tag_map)
    full = TagDetector(families=fams, roi=RoiConfig(full_frame_interval=1))
    pred = TagDetector(families=fams, roi=RoiConfig(full_frame_interval=8))
    n_tags = 0
    for t in rec.frame_times_ns["cam0"].tolist():
        img = rec.render("cam0", int(t))
        exp = proj.expected(cal.camera, rec.pose_at(int(t)) @ np.asarray(cal.T_b_c))
        a = {(d.family, d.tag_id): d.corners for d in full.detect(img, int(t), "cam0").detections}
        b = {(d.family, d.tag_id): d.corners for d in pred.detect(img, int(t), "cam0", exp).detections}
        assert set(b) == set(a)
        for k in a:
            np.testing.assert_allclose(b[k], a[k], atol=1e-3)
        n_tags += len(a)
    assert n_tags > 20 * 17
    assert pred.counts["full_frames"] == 2
