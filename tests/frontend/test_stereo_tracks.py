"""The first camera's tracks found in the second camera of the same frame
(tagvio.frontend.stereo_tracks), on the simulator's rendered EuRoC stereo pair, against the true
pixel: the ray of each cam0 corner cast into the scene and projected into cam1."""

from __future__ import annotations

import numpy as np
import pytest

from tagvio.errors import ConfigError
from tagvio.frontend.features import FeatureConfig, build_mask, detect_corners
from tagvio.frontend.messages import FrontendResult
from tagvio.frontend.stereo_tracks import StereoLookup, StereoTrackConfig, axes_overlap, stereo_track
from tagvio.geometry.lie import se3_inv
from tagvio.sim import generate, load_scenario


@pytest.fixture(scope="module")
def pair():  # type: ignore[no-untyped-def]
    rec = generate(load_scenario("stereo"), seed=0, duration_s=1.0)
    t = int(rec.frame_times_ns["cam0"][5])
    c0, c1 = rec.rig.cameras[0], rec.rig.cameras[1]
    img0, img1 = rec.render("cam0", t), rec.render("cam1", t)
    cfg = FeatureConfig()
    uv0 = detect_corners(img0, cfg, build_mask(img0.shape, cfg), 200)
    xn0 = c0.camera.undistort(uv0)
    T_w_c0 = rec.pose_at(t) @ np.asarray(c0.T_b_c)
    T_w_c1 = rec.pose_at(t) @ np.asarray(c1.T_b_c)
    d = np.c_[xn0, np.ones(len(xn0))] @ T_w_c0[:3, :3].T
    s, _ = rec.world.intersect(np.repeat(T_w_c0[:3, 3][None], len(d), axis=0), d)
    p_w = T_w_c0[:3, 3] + s[:, None] * d
    p_c1 = (se3_inv(T_w_c1) @ np.c_[p_w, np.ones(len(p_w))].T).T[:, :3]
    uv1_true, vis = c1.camera.project(p_c1)
    vis &= np.isfinite(s)
    # (vis: 10 px inside cam1's image, where the KLT window fits; the found ones are all inside)
    vis = vis & c1.camera.in_image(uv1_true, margin=10.0), vis & c1.camera.in_image(uv1_true)
    T_a_b = se3_inv(np.asarray(c0.T_b_c)) @ np.asarray(c1.T_b_c)
    return rec, img0, img1, uv0, xn0, uv1_true, vis, s, T_a_b


def test_cam0_corners_found_in_cam1_at_the_true_pixel(pair) -> None:  # type: ignore[no-untyped-def]
    """Of the cam0 corners cam1 sees, most are found (measured 97 %), at the true pixel (median
    0.08 px, 98 % within 0.5 px, the largest 0.9 px: KLT can slide along an edge parallel to the
    baseline, which the epipolar check cannot see; with a 0.5 px forward-backward and 1 px
    epipolar tolerance that reached 3.7 px here), at their true depth; those outside cam1's
    image are not found."""
    rec, img0, img1, uv0, xn0, uv1_true, (vis, inside), s, T_a_b = pair
    cam1 = rec.rig.cameras[1].camera
    r = stereo_track(img0, img1, uv0, xn0, cam1, T_a_b)
    assert vis.sum() > 100
    assert r.ok[vis].mean() > 0.85, r.counts
    assert not np.any(r.ok & ~inside)
    e = np.linalg.norm(r.uv_b[r.ok] - uv1_true[r.ok], axis=1)
    assert np.median(e) < 0.15 and np.mean(e < 0.5) > 0.97 and np.all(e < 1.5), np.sort(e)[-10:]
    good = r.ok & (np.linalg.norm(r.uv_b - uv1_true, axis=1) < 0.5)
    # (ray of unit z in camera a: s is the depth); 0.5 px of disparity at 2-3 m is ~2 %
    np.testing.assert_allclose(r.depth_a[good], s[good], rtol=0.05)
    assert r.counts["stereo_found"] == int(r.ok.sum())
    np.testing.assert_allclose(r.xn_b[r.ok], cam1.undistort(r.uv_b[r.ok]))


def test_wrong_extrinsics_fail_the_epipolar_check(pair) -> None:  # type: ignore[no-untyped-def]
    """With cam1 given 2 cm lower than it is, the pixels KLT finds lie off their epipolar lines
    and are rejected (``stereo_epipolar``)."""
    rec, img0, img1, uv0, xn0, _, (vis, _), _, T_a_b = pair
    wrong = T_a_b.copy()
    wrong[:3, 3] += T_a_b[:3, :3] @ np.array([0.0, 0.02, 0.0])
    r = stereo_track(img0, img1, uv0, xn0, rec.rig.cameras[1].camera, wrong)
    assert r.ok[vis].mean() < 0.2, r.counts
    assert r.counts["stereo_epipolar"] > 0.5 * vis.sum()


def test_lookup_pairs_and_merge(pair) -> None:  # type: ignore[no-untyped-def]
    """The rig's pairs: the first camera against cameras looking the same way only; merging
    adds the first camera's found points to the second camera's result once, keeping its own."""
    rec, img0, img1, uv0, xn0, _, _, _, T_a_b = pair
    T_b_c = {c.name: np.asarray(c.T_b_c) for c in rec.rig.cameras}
    side = T_b_c["cam0"].copy()
    side[:3, :3] = side[:3, :3] @ np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # 90 deg
    look = StereoLookup({**T_b_c, "cam2": side})
    assert look.first == "cam0" and sorted(look.pairs) == ["cam1"]
    np.testing.assert_allclose(look.pairs["cam1"], T_a_b)
    assert axes_overlap(T_a_b, 60.0) and not axes_overlap(se3_inv(T_b_c["cam0"]) @ side, 60.0)
    assert StereoLookup(T_b_c, StereoTrackConfig(enabled=False)).pairs == {}
    n = len(uv0)
    ids = np.arange(n, dtype=np.int64)
    res_a = FrontendResult(1, "cam0", ids, uv0, xn0, np.arange(n) % 2 == 0, np.zeros(0, np.int64),
                           False, "none", "ok", {}, {})
    found = look.find(img0, img1, res_a, rec.rig.cameras[1].camera, "cam1")
    own = np.array([1000, int(ids[np.flatnonzero(found.ok)[0]])])  # cam1 tracks one of them itself
    res_b = FrontendResult(1, "cam1", own, np.zeros((2, 2)), np.zeros((2, 2)), np.zeros(2, bool),
                           np.zeros(0, np.int64), False, "none", "ok", {}, {})
    merged = look.merge(res_b, res_a, found)
    assert len(merged) == 2 + int(found.ok.sum()) - 1
    assert len(set(merged.point_ids.tolist())) == len(merged)
    added = merged.point_ids[2:]
    np.testing.assert_array_equal(merged.has_position[2:], np.isin(added, ids[::2]))
    assert look.totals["stereo_found"] == int(found.ok.sum())
    skipped = FrontendResult(1, "cam1", np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros((0, 2)),
                             np.zeros(0, bool), np.zeros(0, np.int64), False, "none", "frozen_frame", {}, {})
    assert look.merge(skipped, res_a, found) is skipped


def test_bad_settings_are_refused() -> None:
    with pytest.raises(ConfigError, match="min_depth_m < max_depth_m"):
        StereoTrackConfig(min_depth_m=5.0, max_depth_m=1.0)
    with pytest.raises(ConfigError, match="must be positive"):
        StereoTrackConfig(max_epipolar_px=0.0)
