"""Image quality checks of the visual frontend: black, saturated, textureless and frozen frames."""

from __future__ import annotations

import numpy as np

from tagvio.frontend.image_checks import image_quality


def _q(img: np.ndarray, prev: np.ndarray | None = None) -> str | None:
    return image_quality(img, prev, black_mean=10.0, saturated_mean=245.0, min_texture_std=3.0)


def test_statuses_by_mean_texture_and_repetition() -> None:
    rng = np.random.default_rng(0)
    img = rng.integers(20, 230, (480, 752), dtype=np.uint8)
    assert _q(img) is None
    assert _q(np.full_like(img, 5)) == "black_frame"
    assert _q(np.full_like(img, 250)) == "saturated_frame"
    flat = np.full_like(img, 120)
    flat[::4, ::4] += rng.integers(0, 2, flat[::4, ::4].shape, dtype=np.uint8)  # std 0.5 on the grid
    assert _q(flat) == "no_texture"
    assert _q(img, img.copy()) == "frozen_frame"
    other = img.copy()
    other[479, 751] ^= 1  # one bit in the last pixel (outside the 4x subsampled grid)
    assert _q(other, img) is None
    # views that are not contiguous (a crop) are compared element by element
    big = rng.integers(20, 230, (500, 800), dtype=np.uint8)
    crop = big[10:490, 20:772]
    assert _q(crop, crop.copy()) == "frozen_frame"
    moved = big[11:491, 20:772]
    assert _q(crop, moved) is None
