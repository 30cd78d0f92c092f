"""Matching map points to a new image by projection from a predicted pose.

Each map point ``p_w_l`` is projected with the predicted camera pose ``T_w_c`` (IMU-propagated,
given by the caller) through the camera model; the image's keypoints within ``radius_px`` of the
prediction are candidates; the one with the smallest Hamming distance wins if it is at most
``max_hamming`` and below ``ratio`` times the second best. Each keypoint is given to at most one
map point (the one with the smaller distance). Vectorized over points x keypoints.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tagvio.frontend.features import NO_MATCH, best_two_masked
from tagvio.frontend.features import as_descriptors as _desc
from tagvio.geometry.camera import PinholeCamera
from tagvio.geometry.lie import se3_apply, se3_inv

__all__ = ["ProjectionMatches", "match_by_projection", "predict_pixels"]


def predict_pixels(
    camera: PinholeCamera, T_w_c: ArrayLike, p_w: ArrayLike, margin_px: float = 0.0
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Predicted raw pixels (N, 2) of world points (N, 3) and whether each is visible (in front,
    valid for the distortion model, inside the image by ``margin_px``)."""
    P = np.asarray(p_w, dtype=np.float64).reshape(-1, 3)
    if P.shape[0] == 0:
        return np.zeros((0, 2)), np.zeros(0, dtype=bool)
    p_c = se3_apply(se3_inv(np.asarray(T_w_c, dtype=np.float64)), P)
    uv, valid = camera.project(p_c)
    vis = valid & camera.in_image(np.where(np.isfinite(uv), uv, -1e9), margin_px)
    return uv, np.asarray(vis, dtype=bool)


@dataclass(frozen=True)
class ProjectionMatches:
    """``point_idx[k]`` (into the given points) matched to ``kp_idx[k]`` (into the keypoints)."""

    point_idx: NDArray[np.int64]
    kp_idx: NDArray[np.int64]
    hamming: NDArray[np.int64]
    pixel_dist: NDArray[np.float64]
    n_predicted: int  # points predicted inside the image

    def __len__(self) -> int:
        return int(self.point_idx.shape[0])


def match_by_projection(
    camera: PinholeCamera,
    T_w_c: ArrayLike,
    p_w: ArrayLike,
    point_desc: ArrayLike,
    kp_uv: ArrayLike,
    kp_desc: ArrayLike,
    radius_px: float = 15.0,
    max_hamming: int = 50,
    ratio: float = 0.8,
) -> ProjectionMatches:
    """Match world points (N, 3) with descriptors (N, 32) to keypoints (M, 2) with (M, 32)."""
    P = np.asarray(p_w, dtype=np.float64).reshape(-1, 3)
    kuv = np.asarray(kp_uv, dtype=np.float64).reshape(-1, 2)
    dp = _desc(point_desc, P.shape[0])
    dk = _desc(kp_desc, kuv.shape[0])
    z = np.zeros(0, np.int64)
    if P.shape[0] == 0 or kuv.shape[0] == 0:
        return ProjectionMatches(z, z, z, np.zeros(0), 0)
    uv, vis = predict_pixels(camera, T_w_c, P)
    pidx = np.flatnonzero(vis)
    if pidx.size == 0:
        return ProjectionMatches(z, z, z, np.zeros(0), 0)
    d2 = np.sum((uv[pidx, None, :] - kuv[None, :, :]) ** 2, axis=-1)  # (n, M)
    best, bc, sc = best_two_masked(dp[pidx], dk, d2 <= radius_px * radius_px)
    good = (best >= 0) & (bc <= max_hamming) & ((sc == NO_MATCH) | (bc < ratio * sc))
    r = np.flatnonzero(good)
    k = best[good]
    # one keypoint per point: the smaller distance wins
    order = np.lexsort((bc[r], k))
    r, k = r[order], k[order]
    first = np.ones(k.size, dtype=bool)
    first[1:] = k[1:] != k[:-1]
    r, k = r[first], k[first]
    return ProjectionMatches(
        pidx[r].astype(np.int64), k.astype(np.int64), bc[r], np.sqrt(d2[r, k]), int(pidx.size)
    )
