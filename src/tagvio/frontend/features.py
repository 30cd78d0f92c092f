"""Corner extraction spread over the image by a grid, masks around tags and tracks, ORB descriptors.

Pixels are raw (distorted) image coordinates in the OpenCV convention (centre of the top-left
pixel at (0, 0)); OpenCV's keypoint coordinates use the same convention.

Extraction: FAST (or Shi-Tomasi, ``detector="gftt"``) corners on the whole image under a mask,
then thinned so that no two are closer than ``min_distance_px`` (strongest first), bucketed
into a ``grid_cols x grid_rows`` grid keeping at most ``max_per_cell`` strongest per cell, refined
to sub-pixel accuracy. The mask excludes the image border, the tags' quadrilaterals dilated by
``tag_margin_px`` (tag corners belong to the tag factors, and a tag's inner pattern is not a
static scene point when tags are estimated), and disks of ``min_distance_px`` around tracks.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from tagvio.errors import GeometryError
from tagvio.frontend.visual_config import FeatureConfig

__all__ = [
    "NO_MATCH",
    "FeatureConfig",
    "as_descriptors",
    "best_two_masked",
    "build_mask",
    "compute_orb",
    "detect_corners",
    "hamming_matrix",
]

NO_MATCH = 1 << 30  # distance reported where there is no candidate

_POPCOUNT8 = np.array([bin(i).count("1") for i in range(256)], dtype=np.uint8)


def as_descriptors(desc: ArrayLike, n: int, n_bytes: int = 32) -> NDArray[np.uint8]:
    """``desc`` as a contiguous (n, n_bytes) uint8 array (GeometryError if it is not that shape)."""
    d = np.ascontiguousarray(np.asarray(desc, dtype=np.uint8))
    if d.size == 0 and n == 0:
        return np.zeros((0, n_bytes), dtype=np.uint8)
    if d.shape != (n, n_bytes):
        raise GeometryError(f"descriptors must have shape ({n}, {n_bytes}), got {d.shape}")
    return d


def best_two_masked(
    da: NDArray[np.uint8], db: NDArray[np.uint8], allowed: NDArray[np.bool_]
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """For each row of ``da``: the index into ``db`` of the nearest descriptor (Hamming) among the
    ``allowed`` (Na, Nb) ones, its distance and the second-best distance (OpenCV's brute-force
    matcher with a mask). Rows without a candidate get index -1 and distance ``NO_MATCH``; rows
    with one candidate get second distance ``NO_MATCH``."""
    na = da.shape[0]
    best = np.full(na, -1, dtype=np.int64)
    d1 = np.full(na, NO_MATCH, dtype=np.int64)
    d2 = np.full(na, NO_MATCH, dtype=np.int64)
    if na == 0 or db.shape[0] == 0 or not allowed.any():
        return best, d1, d2
    bf = cv2.BFMatcher(cv2.NORM_HAMMING)
    knn = bf.knnMatch(da, db, k=2, mask=np.ascontiguousarray(allowed, dtype=np.uint8))
    for i, ms in enumerate(knn):
        if ms:
            best[i] = ms[0].trainIdx
            d1[i] = round(ms[0].distance)
            if len(ms) > 1:
                d2[i] = round(ms[1].distance)
    return best, d1, d2


def hamming_matrix(a: ArrayLike, b: ArrayLike) -> NDArray[np.int64]:
    """Hamming distances (Na, Nb) between binary descriptors ``a`` (Na, B) and ``b`` (Nb, B) uint8."""
    da = np.ascontiguousarray(np.asarray(a, dtype=np.uint8))
    db = np.ascontiguousarray(np.asarray(b, dtype=np.uint8))
    if da.ndim != 2 or db.ndim != 2 or da.shape[1] != db.shape[1]:
        raise GeometryError(
            f"hamming_matrix: need (N, B) descriptors with equal B, got {da.shape}, {db.shape}"
        )
    if da.shape[0] == 0 or db.shape[0] == 0:
        return np.zeros((da.shape[0], db.shape[0]), dtype=np.int64)
    if da.shape[1] % 8 == 0 and hasattr(np, "bitwise_count"):  # numpy >= 2: popcount on 64-bit words
        c = np.bitwise_count(da.view(np.uint64)[:, None, :] ^ db.view(np.uint64)[None, :, :])
        out = c[..., 0].astype(np.int64)
        for j in range(1, c.shape[-1]):
            out += c[..., j]
        return out
    x8 = da[:, None, :] ^ db[None, :, :]
    return np.asarray(_POPCOUNT8[x8].sum(axis=-1, dtype=np.int64), dtype=np.int64)


def build_mask(
    shape: tuple[int, int],
    config: FeatureConfig,
    tag_quads: Sequence[ArrayLike] = (),
    existing_uv: ArrayLike | None = None,
) -> NDArray[np.uint8]:
    """Where new corners may be detected (255) for an image of ``shape`` (H, W).

    ``tag_quads``: corner arrays (4, 2) of detected tags (masked, dilated by ``tag_margin_px``);
    ``existing_uv`` (N, 2): current tracks (a disk of ``min_distance_px`` around each is masked).
    """
    h, w = shape
    mask = np.zeros((h, w), dtype=np.uint8)
    b = int(config.border_px)
    if h > 2 * b and w > 2 * b:
        mask[b : h - b, b : w - b] = 255
    for quad in tag_quads:
        q = np.asarray(quad, dtype=np.float64).reshape(4, 2)
        if not np.all(np.isfinite(q)):
            continue
        c = q.mean(axis=0)
        d = q - c
        n = np.linalg.norm(d, axis=1, keepdims=True)
        grown = c + d * (1.0 + config.tag_margin_px / np.maximum(n, 1e-9))
        cv2.fillConvexPoly(mask, np.rint(grown).astype(np.int32), 0)
    if existing_uv is not None:
        uv = np.asarray(existing_uv, dtype=np.float64).reshape(-1, 2)
        r = max(1, round(config.min_distance_px))
        for u, v in np.rint(uv[np.all(np.isfinite(uv), axis=1)]).astype(np.int32):
            cv2.circle(mask, (int(u), int(v)), r, 0, -1)
    return mask


def detect_corners(
    image: NDArray[np.uint8],
    config: FeatureConfig,
    mask: NDArray[np.uint8] | None = None,
    n_wanted: int | None = None,
) -> NDArray[np.float64]:
    """Up to ``n_wanted`` (default ``max_features``) corners (N, 2) spread by the grid, strongest first
    within each cell; sub-pixel refined when ``config.subpixel``."""
    want = config.max_features if n_wanted is None else int(n_wanted)
    if want <= 0:
        return np.zeros((0, 2))
    h, w = image.shape
    if config.detector == "fast":
        fast = cv2.FastFeatureDetector.create(threshold=config.fast_threshold, nonmaxSuppression=True)
        kps = fast.detect(image, mask)
        if not kps:
            return np.zeros((0, 2))
        pts = np.asarray(cv2.KeyPoint.convert(kps), dtype=np.float64).reshape(-1, 2)
        score = np.fromiter((k.response for k in kps), dtype=np.float64, count=len(kps))
    else:
        n_cells = config.grid_cols * config.grid_rows
        g = cv2.goodFeaturesToTrack(
            image,
            maxCorners=min(4 * want, n_cells * config.max_per_cell),
            qualityLevel=config.gftt_quality,
            minDistance=config.min_distance_px,
            mask=mask,
        )
        if g is None:
            return np.zeros((0, 2))
        pts = g.reshape(-1, 2).astype(np.float64)
        score = -np.arange(pts.shape[0], dtype=np.float64)  # returned strongest first
    pts = _bucket(pts, score, (h, w), config, want)
    if config.subpixel and pts.shape[0]:
        crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 10, 0.01)
        refined = cv2.cornerSubPix(image, pts.astype(np.float32).reshape(-1, 1, 2), (3, 3), (-1, -1), crit)
        ref = refined.reshape(-1, 2).astype(np.float64)
        # keep the refinement only where it stayed close (flat regions can drift)
        close = np.linalg.norm(ref - pts, axis=1) < 2.0
        pts = np.where(close[:, None], ref, pts)
    return pts


def _bucket(
    pts: NDArray[np.float64],
    score: NDArray[np.float64],
    shape: tuple[int, int],
    config: FeatureConfig,
    want: int,
) -> NDArray[np.float64]:
    h, w = shape
    order = np.argsort(-score, kind="stable")
    pts, score = pts[order], score[order]
    # non-maximum suppression: no two corners closer than min_distance (strongest wins, greedy)
    keep = _suppress(pts, config.min_distance_px)
    pts, score = pts[keep], score[keep]
    # at most max_per_cell per grid cell, ranked by score within the cell
    cx = np.minimum((pts[:, 0] * config.grid_cols / w).astype(np.int64), config.grid_cols - 1)
    cy = np.minimum((pts[:, 1] * config.grid_rows / h).astype(np.int64), config.grid_rows - 1)
    cell = cy * config.grid_cols + cx
    idx = np.lexsort((-score, cell))
    cell_sorted = cell[idx]
    starts = np.r_[0, np.flatnonzero(np.diff(cell_sorted)) + 1]
    rank = np.arange(idx.size) - np.repeat(starts, np.diff(np.r_[starts, idx.size]))
    sel = idx[rank < config.max_per_cell]
    rank_sel = rank[rank < config.max_per_cell]
    # fill round-robin over cells (rank 0 of every cell first), strongest first within a round
    final = sel[np.lexsort((-score[sel], rank_sel))][:want]
    return pts[final]


def _suppress(pts: NDArray[np.float64], d: float) -> NDArray[np.int64]:
    """Indices of ``pts`` (sorted strongest first) such that no two kept are closer than ``d``.

    Vectorized: keep the strongest corner of each ``d x d`` square, then drop a kept corner when a
    stronger kept corner of one of the 8 neighbouring squares lies within ``d`` (non-greedy: may
    drop slightly more than a sequential greedy pass would)."""
    n = pts.shape[0]
    if n < 2:
        return np.arange(n)
    gx = np.floor(pts[:, 0] / d).astype(np.int64) + 1
    gy = np.floor(pts[:, 1] / d).astype(np.int64) + 1
    w = int(gx.max()) + 2
    h = int(gy.max()) + 2
    cell = gy * w + gx
    _, first = np.unique(cell, return_index=True)  # strongest per square (input is sorted)
    first = np.sort(first)
    grid = np.full(h * w, -1, dtype=np.int64)
    grid[cell[first]] = first
    keep = np.ones(first.size, dtype=bool)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            if dx == 0 and dy == 0:
                continue
            nb = grid[cell[first] + dy * w + dx]
            has = nb >= 0
            close = np.zeros(first.size, dtype=bool)
            diff = pts[nb[has]] - pts[first[has]]
            close[has] = np.einsum("ij,ij->i", diff, diff) < d * d
            stronger = nb < first  # lower index = stronger
            keep &= ~(has & close & stronger)
    return first[keep]


def compute_orb(
    image: NDArray[np.uint8], uv: ArrayLike, orb: cv2.ORB | None = None
) -> tuple[NDArray[np.uint8], NDArray[np.bool_]]:
    """ORB descriptors (N, 32) for pixels ``uv`` (N, 2); ``valid`` (N,) is False where ORB could
    not describe a point (too close to the border); those rows are zero."""
    p = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    n = p.shape[0]
    desc = np.zeros((n, 32), dtype=np.uint8)
    valid = np.zeros(n, dtype=bool)
    if n == 0:
        return desc, valid
    extractor = orb if orb is not None else cv2.ORB.create(edgeThreshold=19, patchSize=31)
    kps = [cv2.KeyPoint(float(u), float(v), 31.0, -1.0, 0.0, 0, i) for i, (u, v) in enumerate(p)]
    kept, d = extractor.compute(image, kps)
    if d is None or not kept:
        return desc, valid
    ids = np.array([k.class_id for k in kept], dtype=np.int64)
    desc[ids] = d
    valid[ids] = True
    return desc, valid
