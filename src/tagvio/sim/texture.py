"""Textures: procedural surface texture, AprilTag bit patterns, and mip pyramids.

Procedural texture: multi-scale value noise plus random rectangles and discs (sharp corners that
corner detectors track), deterministic per seed. AprilTag patterns come from the official bitmaps
(AprilRobotics/apriltag-imgs: one PNG per id, the black square plus a one-cell white border) when
their folder is available, else from OpenCV's aruco dictionaries, which hold the same codes rotated
by 180 degrees (a test checks every id against the official files).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from tagvio.errors import ScenarioError

FloatArray = NDArray[np.float64]
F32 = NDArray[np.float32]

__all__ = [
    "TAG_FAMILIES",
    "TextureShapes",
    "mip_pyramid",
    "official_bitmap_dir",
    "procedural_texture",
    "tag_bits",
    "tag_bits_official",
    "tag_bits_opencv",
    "texture_shapes",
]

# family -> (cells of the black square, cells including the white border, OpenCV dictionary, file prefix)
TAG_FAMILIES: dict[str, tuple[int, int, int, str, int]] = {
    "tag36h11": (8, 10, cv2.aruco.DICT_APRILTAG_36h11, "tag36_11_", 586),
    "tag25h9": (7, 9, cv2.aruco.DICT_APRILTAG_25h9, "tag25_09_", 34),
}


def official_bitmap_dir() -> Path | None:
    """The folder of official tag bitmaps: ``$TAGVIO_TAG_BITMAPS``,
    ``$TAGVIO_SHARED_DATA/apriltag_tag_bitmaps``
    or ``../shared/data/apriltag_tag_bitmaps`` next to a source checkout; None if none exists (then
    the patterns come from OpenCV)."""
    candidates = []
    if os.environ.get("TAGVIO_TAG_BITMAPS"):
        candidates.append(Path(os.environ["TAGVIO_TAG_BITMAPS"]))
    if os.environ.get("TAGVIO_SHARED_DATA"):
        candidates.append(Path(os.environ["TAGVIO_SHARED_DATA"]) / "apriltag_tag_bitmaps")
    candidates.append(Path(__file__).resolve().parents[3].parent / "shared" / "data" / "apriltag_tag_bitmaps")
    for c in candidates:
        if c.is_dir():
            return c
    return None


def _check_family(family: str, tag_id: int) -> tuple[int, int, int, str, int]:
    if family not in TAG_FAMILIES:
        raise ScenarioError(f"unknown tag family {family!r}; supported: {sorted(TAG_FAMILIES)}")
    spec = TAG_FAMILIES[family]
    if not 0 <= tag_id <= spec[4]:
        raise ScenarioError(f"tag id {tag_id} out of range for {family} (0..{spec[4]})")
    return spec


def tag_bits_official(family: str, tag_id: int, folder: Path) -> NDArray[np.uint8]:
    """The official bitmap (cells x cells incl. the white border), 0 = black, 1 = white."""
    spec = _check_family(family, tag_id)
    path = folder / family / f"{spec[3]}{tag_id:05d}.png"
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None or img.shape != (spec[1], spec[1]):
        raise ScenarioError(f"tag bitmap {path} is missing or not {spec[1]}x{spec[1]} pixels")
    return (img > 127).astype(np.uint8)


def tag_bits_opencv(family: str, tag_id: int) -> NDArray[np.uint8]:
    """The same bitmap generated from OpenCV's aruco dictionary (rotated into the official orientation)."""
    spec = _check_family(family, tag_id)
    d = cv2.aruco.getPredefinedDictionary(spec[2])
    marker = cv2.aruco.generateImageMarker(d, tag_id, spec[0])  # black square only
    bits = np.ones((spec[1], spec[1]), dtype=np.uint8)
    bits[1:-1, 1:-1] = np.rot90(marker > 127, 2)
    return bits


@lru_cache(maxsize=1024)
def tag_bits(family: str, tag_id: int) -> NDArray[np.uint8]:
    """Bit pattern of a tag (row 0 = top as seen from the front), official files when available."""
    folder = official_bitmap_dir()
    if folder is not None and (folder / family).is_dir():
        return tag_bits_official(family, tag_id, folder)
    return tag_bits_opencv(family, tag_id)


def _value_noise(rng: np.random.Generator, shape: tuple[int, int], cell: float) -> F32:
    gh = max(2, int(np.ceil(shape[0] / cell)) + 2)
    gw = max(2, int(np.ceil(shape[1] / cell)) + 2)
    grid = rng.random((gh, gw), dtype=np.float32)
    up = cv2.resize(grid, (int(gw * cell), int(gh * cell)), interpolation=cv2.INTER_CUBIC)
    return np.ascontiguousarray(up[: shape[0], : shape[1]])


@dataclass(frozen=True)
class TextureShapes:
    """Random rectangles (x0, y0, x1, y1, value) and discs (cx, cy, radius, value) in texels."""

    rects: NDArray[np.float64]  # (R, 5)
    discs: NDArray[np.float64]  # (D, 4)

    def corner_texels(self, shape: tuple[int, int]) -> NDArray[np.float64]:
        """Visible rectangle corners (K, 2) as continuous texel coordinates (x = a / texel, y = b / texel).

        Rectangles are drawn in order over the discs; a corner covered by a later rectangle is dropped.
        """
        r = self.rects
        n = r.shape[0]
        pts = np.stack([r[:, [0, 1]], r[:, [2, 1]], r[:, [2, 3]], r[:, [0, 3]]], axis=1)  # (n, 4, 2)
        owner = np.repeat(np.arange(n), 4)
        pts = pts.reshape(-1, 2)
        x, y = pts[:, 0:1], pts[:, 1:2]
        inside = (
            (x >= r[None, :, 0] - 1)
            & (x <= r[None, :, 2] + 1)
            & (y >= r[None, :, 1] - 1)
            & (y <= r[None, :, 3] + 1)
        )
        later = np.arange(n)[None, :] > owner[:, None]
        covered = (inside & later).any(axis=1)
        h, w = shape
        keep = ~covered & (pts[:, 0] > 2) & (pts[:, 0] < w - 2) & (pts[:, 1] > 2) & (pts[:, 1] < h - 2)
        return pts[keep]


def texture_shapes(
    shape: tuple[int, int], seed: int, *, texel_m: float, shapes_per_m2: float = 12.0
) -> TextureShapes:
    """The random shapes of a procedural texture (cheap: no pixels), deterministic per seed.

    Sizes are set in metres through ``texel_m``: 3 to 40 cm, so walls of any size look alike.
    """
    rng = np.random.default_rng([seed, 1])
    h, w = shape
    n = int(shapes_per_m2 * h * w * texel_m * texel_m)
    size = np.exp(rng.uniform(np.log(0.03), np.log(0.4), n)) / texel_m
    cx, cy = rng.uniform(0, w, n), rng.uniform(0, h, n)
    dark = rng.random(n) < 0.5
    val = np.where(dark, rng.uniform(0.0, 0.25, n), rng.uniform(0.75, 1.0, n))
    is_rect = rng.random(n) < 0.6
    aspect = rng.uniform(0.4, 2.5, n)
    sw, sh = size * np.sqrt(aspect), size / np.sqrt(aspect)
    rects = np.stack(
        [np.rint(cx - sw / 2), np.rint(cy - sh / 2), np.rint(cx + sw / 2), np.rint(cy + sh / 2), val], axis=1
    )[is_rect]
    discs = np.stack([cx, cy, np.maximum(1.0, size / 2), val], axis=1)[~is_rect]
    return TextureShapes(rects, discs)


def procedural_texture(shape: tuple[int, int], seed: int, *, texel_m: float) -> F32:
    """A gray texture (H, W) in [0.08, 0.93]: value noise from 2 to 50 cm plus :func:`texture_shapes`.

    Texel (row, col) covers x in [col, col + 1), y in [row, row + 1) of the shapes' coordinates, so
    a rectangle corner (x0, y0) lies exactly on texel boundaries.
    """
    rng = np.random.default_rng([seed, 2])
    img = np.zeros(shape, dtype=np.float32)
    for cell_m, amp in ((0.5, 0.35), (0.15, 0.25), (0.05, 0.2), (0.02, 0.12)):
        cell = max(2.0, cell_m / texel_m)
        img += amp * (_value_noise(rng, shape, cell) - 0.5)
    img += 0.5
    shapes = texture_shapes(shape, seed, texel_m=texel_m)
    for d in shapes.discs:
        cv2.circle(img, (int(d[0]), int(d[1])), int(d[2]), float(d[3]), thickness=-1, lineType=cv2.LINE_AA)
    for r in shapes.rects:  # in order: later rectangles cover earlier ones
        cv2.rectangle(img, (int(r[0]), int(r[1])), (int(r[2]) - 1, int(r[3]) - 1), float(r[4]), thickness=-1)
    img = np.clip(img, 0.0, 1.0)
    lo, hi = np.percentile(img, [1.0, 99.0])
    img = np.clip((img - lo) / max(float(hi - lo), 1e-3), 0.0, 1.0) * 0.85 + 0.08
    return img.astype(np.float32)


def mip_pyramid(tex: F32, max_levels: int = 12) -> tuple[F32, ...]:
    """Box-filtered 2x2 pyramid (level l texel = mean of 2^l x 2^l base texels), down to ~2 texels."""
    levels = [np.ascontiguousarray(tex, dtype=np.float32)]
    while len(levels) < max_levels and min(levels[-1].shape) >= 4:
        t = levels[-1]
        h, w = t.shape[0] // 2 * 2, t.shape[1] // 2 * 2
        t = t[:h, :w]
        levels.append(0.25 * (t[0::2, 0::2] + t[1::2, 0::2] + t[0::2, 1::2] + t[1::2, 1::2]))
    return tuple(levels)
