"""Corner extraction: grid spread, per-cell caps, masks (tags, tracks, border), ORB, Hamming."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from frontend_synth import textured_image

from tagvio.errors import ConfigError
from tagvio.frontend.features import FeatureConfig, build_mask, compute_orb, detect_corners, hamming_matrix


@pytest.mark.parametrize("detector", ["fast", "gftt"])
def test_corners_spread_over_the_grid_with_caps(detector: str) -> None:
    img = textured_image()
    cfg = FeatureConfig(detector=detector, max_features=200, grid_cols=8, grid_rows=5, max_per_cell=6)
    uv = detect_corners(img, cfg, build_mask(img.shape, cfg))
    assert 150 <= uv.shape[0] <= 200
    cx = (uv[:, 0] * 8 / 752).astype(int)
    cy = (uv[:, 1] * 5 / 480).astype(int)
    per_cell = np.bincount(cy * 8 + cx, minlength=40)
    assert per_cell.max() <= 6 and np.count_nonzero(per_cell) == 40  # every cell has corners
    d = np.linalg.norm(uv[:, None] - uv[None], axis=-1) + np.eye(len(uv)) * 1e9
    assert d.min() > 0.5 * cfg.min_distance_px  # one per min-distance square at most
    assert np.all((uv >= cfg.border_px - 1) & (uv <= np.array([752, 480]) - cfg.border_px))


def test_masks_exclude_tags_and_existing_tracks() -> None:
    img = textured_image(seed=3)
    cfg = FeatureConfig(max_features=400, max_per_cell=20, min_distance_px=8.0, tag_margin_px=5.0)
    quad = np.array([[100.0, 300.0], [300.0, 300.0], [300.0, 100.0], [100.0, 100.0]])
    tracks = np.array([[500.0, 240.0], [600.0, 100.0]])
    mask = build_mask(img.shape, cfg, [quad], tracks)
    assert mask[200, 200] == 0 and mask[96, 200] == 0 and mask[90, 200] == 255  # dilated by 5 px
    uv = detect_corners(img, cfg, mask)
    inside = (uv[:, 0] > 95) & (uv[:, 0] < 305) & (uv[:, 1] > 95) & (uv[:, 1] < 305)
    assert not inside.any()
    assert np.linalg.norm(uv[:, None] - tracks[None], axis=-1).min() >= 7.0
    assert uv.shape[0] > 100


def test_blank_image_gives_no_corners() -> None:
    cfg = FeatureConfig()
    for v in (0, 128, 255):
        img = np.full((480, 752), v, np.uint8)
        assert detect_corners(img, cfg, build_mask(img.shape, cfg)).shape == (0, 2)


def test_subpixel_refinement_locates_a_corner() -> None:
    img = np.full((100, 100), 40, np.uint8)
    img[50:, 50:] = 220  # a checkerboard saddle between pixels 49 and 50: at (49.5, 49.5)
    img[:50, :50] = 220
    img = cv2.GaussianBlur(img, (0, 0), 1.0)
    cfg = FeatureConfig(detector="gftt", border_px=5)
    uv = detect_corners(img, cfg, build_mask(img.shape, cfg), 1)
    np.testing.assert_allclose(uv[0], [49.5, 49.5], atol=0.05)


def test_orb_descriptors_and_hamming() -> None:
    img = textured_image(seed=5)
    uv = np.array([[100.0, 100.0], [5.0, 5.0], [400.0, 300.0]])
    desc, ok = compute_orb(img, uv)
    assert ok.tolist() == [True, False, True]  # too close to the border for ORB's patch
    assert desc.shape == (3, 32) and not desc[1].any()
    d = hamming_matrix(desc[[0, 2]], desc[[0, 2]])
    assert d[0, 0] == 0 and d[1, 1] == 0 and d[0, 1] > 30
    ref = np.unpackbits(desc[0] ^ desc[2]).sum()
    assert d[0, 1] == ref


def test_bad_config() -> None:
    with pytest.raises(ConfigError, match="detector must be 'fast' or 'gftt'"):
        FeatureConfig(detector="sift")
