"""Stereo matching between two calibrated cameras by epipolar-guided descriptor search.

Corners are extracted in both images (grid-spread, :mod:`tagvio.frontend.features`), described
with ORB, and each corner of camera a is matched among the corners of camera b near its epipolar
line given the known extrinsics ``T_a_b`` (camera b to camera a), with a depth gate, a ratio
test and mutual best (:func:`tagvio.frontend.epipolar.epipolar_match`). The matches can be
triangulated right away (:func:`stereo_points`), giving map points with metric depth at the
first frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from tagvio.frontend.epipolar import epipolar_match
from tagvio.frontend.features import FeatureConfig, build_mask, compute_orb, detect_corners
from tagvio.geometry.camera import PinholeCamera
from tagvio.geometry.lie import se3_inv
from tagvio.mapping.new_points import NewPointConfig, NewPoints, triangulate_tracks

__all__ = ["StereoMatches", "stereo_match", "stereo_points"]


@dataclass(frozen=True)
class StereoMatches:
    """Matched raw pixels ``uv_a``/``uv_b`` (N, 2), normalized ``xn_a``/``xn_b``, ORB ``desc_a``,
    Hamming distances, and how many corners each image had."""

    uv_a: NDArray[np.float64]
    uv_b: NDArray[np.float64]
    xn_a: NDArray[np.float64]
    xn_b: NDArray[np.float64]
    desc_a: NDArray[np.uint8]
    hamming: NDArray[np.int64]
    n_corners_a: int
    n_corners_b: int

    def __len__(self) -> int:
        return int(self.uv_a.shape[0])


def _describe(
    img: NDArray[np.uint8], cam: PinholeCamera, cfg: FeatureConfig, n: int, orb: cv2.ORB
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.uint8]]:
    uv = detect_corners(img, cfg, build_mask(img.shape, cfg), n)
    desc, ok = compute_orb(img, uv, orb)
    uv, desc = uv[ok], desc[ok]
    xn = cam.undistort(uv) if uv.shape[0] else np.zeros((0, 2))
    fin = np.all(np.isfinite(xn), axis=1)
    return uv[fin], xn[fin], desc[fin]


def stereo_match(
    img_a: NDArray[np.uint8],
    img_b: NDArray[np.uint8],
    cam_a: PinholeCamera,
    cam_b: PinholeCamera,
    T_a_b: ArrayLike,
    config: FeatureConfig | None = None,
    max_line_dist_px: float = 2.0,
    max_hamming: int = 60,
    ratio: float = 0.85,
    n_corners_b_factor: float = 2.5,
    config_b: FeatureConfig | None = None,
) -> StereoMatches:
    """Match corners of image a to image b (``T_a_b``: camera b to camera a, metres).

    Image b is searched among more, denser corners (``config_b``, default 30 per cell, 8 px apart,
    ``n_corners_b_factor`` times as many) so that a's corners find their counterparts."""
    cfg = config or FeatureConfig()
    cfg_b = config_b or FeatureConfig(max_per_cell=30, min_distance_px=8.0)
    orb = cv2.ORB.create(edgeThreshold=19, patchSize=31)
    uv_a, xn_a, d_a = _describe(img_a, cam_a, cfg, cfg.max_features, orb)
    uv_b, xn_b, d_b = _describe(img_b, cam_b, cfg_b, int(n_corners_b_factor * cfg.max_features), orb)
    T_b_a = se3_inv(np.asarray(T_a_b, dtype=np.float64))
    m = epipolar_match(
        xn_a, d_a, xn_b, d_b, T_b_a, 0.5 * (cam_b.fx + cam_b.fy), max_line_dist_px, max_hamming, ratio
    )
    return StereoMatches(
        uv_a[m.idx_a],
        uv_b[m.idx_b],
        xn_a[m.idx_a],
        xn_b[m.idx_b],
        d_a[m.idx_a],
        m.hamming,
        int(uv_a.shape[0]),
        int(uv_b.shape[0]),
    )


def stereo_points(
    matches: StereoMatches,
    T_w_a: ArrayLike,
    T_a_b: ArrayLike,
    focal_px: float,
    config: NewPointConfig | None = None,
) -> NewPoints:
    """Triangulate stereo matches given camera a's pose ``T_w_a`` and the extrinsics ``T_a_b``."""
    Ta = np.asarray(T_w_a, dtype=np.float64)
    Tb = Ta @ np.asarray(T_a_b, dtype=np.float64)
    n = len(matches)
    Ts = [np.stack([Ta, Tb])] * n
    xs = [np.stack([matches.xn_a[i], matches.xn_b[i]]) for i in range(n)]
    return triangulate_tracks(Ts, xs, focal_px, config or NewPointConfig(min_parallax_deg=0.2))
