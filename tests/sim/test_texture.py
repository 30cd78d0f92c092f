"""Tag bit patterns (official bitmaps vs OpenCV), procedural texture, mip pyramid."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tagvio.errors import ScenarioError
from tagvio.sim.texture import (
    TAG_FAMILIES,
    mip_pyramid,
    procedural_texture,
    tag_bits_official,
    tag_bits_opencv,
    texture_shapes,
)


@pytest.mark.parametrize("family", sorted(TAG_FAMILIES))
def test_opencv_patterns_match_the_official_bitmaps_for_every_id(family: str, tag_bitmaps: Path) -> None:
    _inner, total, _, _, last = TAG_FAMILIES[family]
    for tag_id in range(last + 1):
        official = tag_bits_official(family, tag_id, tag_bitmaps)
        assert official.shape == (total, total)
        # White border one cell wide, black square of `inner` cells.
        assert official[0].all() and official[-1].all() and official[:, 0].all() and official[:, -1].all()
        assert not official[1, 1:-1].any() and not official[1:-1, 1].any()
        np.testing.assert_array_equal(
            tag_bits_opencv(family, tag_id), official, err_msg=f"{family} id {tag_id}"
        )
    with pytest.raises(ScenarioError, match=f"tag id {last + 1} out of range for {family}"):
        tag_bits_opencv(family, last + 1)


def test_procedural_texture_is_deterministic_and_varied() -> None:
    a = procedural_texture((200, 300), seed=5, texel_m=0.004)
    b = procedural_texture((200, 300), seed=5, texel_m=0.004)
    c = procedural_texture((200, 300), seed=6, texel_m=0.004)
    assert a.dtype == np.float32 and a.shape == (200, 300)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).mean() > 0.05
    assert 0.05 <= a.min() and a.max() <= 0.95 and a.std() > 0.1


def test_texture_corner_points_are_corners_of_the_texture() -> None:
    shape = (300, 400)
    tex = procedural_texture(shape, seed=2, texel_m=0.004)
    pts = texture_shapes(shape, 2, texel_m=0.004).corner_texels(shape)
    assert len(pts) > 20
    # At a corner (x, y) on texel boundaries, the 2x2 texels around it are not all alike: the
    # rectangle covers exactly one or three of them.
    x, y = pts[:, 0].astype(int), pts[:, 1].astype(int)
    quad = np.stack([tex[y - 1, x - 1], tex[y - 1, x], tex[y, x - 1], tex[y, x]], axis=1)
    assert np.mean(np.ptp(quad, axis=1) > 0.05) > 0.9


def test_mip_pyramid_is_a_box_filter() -> None:
    tex = np.arange(64, dtype=np.float32).reshape(8, 8)
    mips = mip_pyramid(tex)
    assert [m.shape for m in mips] == [(8, 8), (4, 4), (2, 2)]
    assert mips[1][0, 0] == np.mean(tex[:2, :2]) and mips[2][1, 1] == np.mean(tex[4:, 4:])
