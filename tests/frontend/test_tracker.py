"""KLT tracking: sub-pixel accuracy on a known shift, forward-backward rejection, prediction."""

from __future__ import annotations

import numpy as np
import pytest
from frontend_synth import shift_image, textured_image

from tagvio.errors import GeometryError
from tagvio.frontend.features import FeatureConfig, build_mask, detect_corners
from tagvio.frontend.tracker import KltConfig, track_klt


def test_known_subpixel_shift_is_recovered() -> None:
    img = textured_image(seed=1)
    moved = shift_image(img, 3.3, -1.7)
    cfg = FeatureConfig(border_px=30)
    uv = detect_corners(img, cfg, build_mask(img.shape, cfg))
    res = track_klt(img, moved, uv)
    assert res.ok.mean() > 0.95
    err = res.uv[res.ok] - (uv[res.ok] + [3.3, -1.7])
    assert np.median(np.linalg.norm(err, axis=1)) < 0.1
    assert np.all(res.fb_error_px[res.ok] <= 1.0)


def test_points_on_a_changed_region_fail_the_forward_backward_check() -> None:
    img = textured_image(seed=2)
    other = textured_image(seed=9)
    moved = shift_image(img, 2.0, 0.0)
    moved[:, 376:] = other[:, 376:]  # right half replaced: no consistent track there
    uv = np.array([[u, v] for u in range(60, 700, 40) for v in range(60, 420, 40)], dtype=float)
    res = track_klt(img, moved, uv)
    right = uv[:, 0] > 400
    assert res.ok[~right].mean() > 0.9
    assert res.ok[right].mean() < 0.3
    assert res.counts["lost_klt"] + res.counts["lost_fb"] >= int((~res.ok[right]).sum()) - 1
    assert np.isnan(res.uv[~res.ok]).all()


def test_prediction_helps_a_large_motion() -> None:
    img = textured_image(seed=4, blur=1.5)
    moved = shift_image(img, 45.0, 0.0)
    uv = np.array([[u, v] for u in range(100, 600, 50) for v in range(100, 400, 50)], dtype=float)
    cfg = KltConfig(levels=1, window_px=11)
    blind = track_klt(img, moved, uv, cfg)
    guided = track_klt(img, moved, uv, cfg, uv_pred=uv + np.array([44.0, 0.5]))
    assert guided.ok.mean() > 0.95 and blind.ok.mean() < 0.5
    np.testing.assert_allclose(guided.uv[guided.ok], uv[guided.ok] + [45.0, 0.0], atol=0.1)


def test_empty_input_and_leaving_the_image() -> None:
    img = textured_image(seed=6)
    assert track_klt(img, img, np.zeros((0, 2))).uv.shape == (0, 2)
    moved = shift_image(img, 20.0, 0.0)
    res = track_klt(img, moved, np.array([[745.0, 200.0], [300.0, 200.0]]))
    assert res.ok.tolist() == [False, True]


def test_without_the_backward_check_the_forward_track_is_the_same() -> None:
    img = textured_image(seed=2)
    other = textured_image(seed=9)
    moved = shift_image(img, 2.0, 0.0)
    moved[:, 376:] = other[:, 376:]
    uv = np.array([[u, v] for u in range(60, 700, 40) for v in range(60, 420, 40)], dtype=float)
    both = track_klt(img, moved, uv)
    fwd = track_klt(img, moved, uv, KltConfig(backward_check=False))
    assert fwd.counts["lost_fb"] == 0 and np.all(fwd.fb_error_px[fwd.ok] == 0.0)
    np.testing.assert_array_equal(fwd.uv[both.ok], both.uv[both.ok])  # same forward pass
    right = uv[:, 0] > 400
    # the backward track is what rejects the changed half: without it a caller must check tracks
    assert fwd.ok[right].sum() > both.ok[right].sum()


def test_reusing_the_previous_reduced_image_gives_the_same_tracks_bit_for_bit() -> None:
    img = textured_image(seed=3)
    a, b = shift_image(img, 1.3, 0.4), shift_image(img, 2.9, 1.1)
    cfg = KltConfig(half_resolution=True, window_px=11, backward_check=False)
    uv = np.array([[u, v] for u in range(60, 700, 40) for v in range(60, 420, 40)], dtype=float)
    first = track_klt(img, a, uv, cfg)
    assert first.curr_tracked is not None and first.curr_tracked.shape == (240, 376)
    fresh = track_klt(a, b, first.uv, cfg)
    reused = track_klt(a, b, first.uv, cfg, prev_tracked=first.curr_tracked)
    np.testing.assert_array_equal(reused.uv, fresh.uv)
    np.testing.assert_array_equal(reused.ok, fresh.ok)
    with pytest.raises(GeometryError, match=r"prev_tracked is 752x480, expected 376x240"):
        track_klt(a, b, first.uv, cfg, prev_tracked=a)
