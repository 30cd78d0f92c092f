"""Two-view geometry for the frontend: RANSAC outlier rejection and epipolar-guided matching.

All geometry is in normalized undistorted coordinates ``xn`` (the camera model's ``undistort``),
so distortion never biases it; thresholds are given in pixels and divided by the focal length.

- :func:`essential_inliers`: RANSAC on the essential matrix between two views (5-point solver).
- :func:`pnp_inliers`: RANSAC PnP of known 3-D points (world frame) against their observations,
  optionally seeded by a predicted pose ``T_w_c``.
- :func:`epipolar_match`: for each feature of view a, the best descriptor match in view b among
  the features lying within ``max_line_dist_px`` of its epipolar line (and in front of both
  cameras, within a depth range), with a ratio test (OpenCV's brute-force matcher under the
  geometric mask): the guided search of the thesis's outlook instead of a whole-image search.

Relative pose convention: ``T_b_a`` maps points of camera a into camera b (``p_b = T_b_a p_a``);
then ``x_b^T E x_a = 0`` with ``E = [t_b_a]x R_b_a``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from tagvio.frontend.features import NO_MATCH, best_two_masked
from tagvio.frontend.features import as_descriptors as _desc
from tagvio.geometry.lie import se3_inv, skew

__all__ = ["EpipolarMatches", "epipolar_match", "essential_from_pose", "essential_inliers", "pnp_inliers"]


def essential_from_pose(T_b_a: ArrayLike) -> NDArray[np.float64]:
    """``E = [t]x R`` of ``T_b_a`` (4, 4): ``x_b^T E x_a = 0`` for normalized homogeneous x."""
    T = np.asarray(T_b_a, dtype=np.float64)
    return np.asarray(skew(T[:3, 3]) @ T[:3, :3], dtype=np.float64)


def essential_inliers(
    xn_a: ArrayLike,
    xn_b: ArrayLike,
    threshold_px: float,
    focal_px: float,
    confidence: float = 0.999,
    min_points: int = 8,
) -> NDArray[np.bool_]:
    """Inlier mask (N,) of correspondences under a RANSAC essential matrix (all True when there are
    fewer than ``min_points`` or the motion is too small to constrain E: pure rotation or standstill
    make every point consistent, and RANSAC on E would reject at random)."""
    a = np.asarray(xn_a, dtype=np.float64).reshape(-1, 2)
    b = np.asarray(xn_b, dtype=np.float64).reshape(-1, 2)
    n = a.shape[0]
    if n < max(min_points, 5):
        return np.ones(n, dtype=bool)
    # median flow below the threshold: no translation can be observed, keep all
    if float(np.median(np.linalg.norm(a - b, axis=1))) * focal_px < threshold_px:
        return np.ones(n, dtype=bool)
    E, mask = cv2.findEssentialMat(
        a, b, np.eye(3), method=cv2.RANSAC, prob=confidence, threshold=threshold_px / focal_px
    )
    if E is None or mask is None:
        return np.ones(n, dtype=bool)
    return np.asarray(mask.ravel() != 0, dtype=bool)


def pnp_inliers(
    p_w: ArrayLike,
    xn: ArrayLike,
    threshold_px: float,
    focal_px: float,
    T_w_c_guess: ArrayLike | None = None,
    min_points: int = 6,
    iterations: int = 100,
) -> tuple[NDArray[np.bool_], NDArray[np.float64] | None]:
    """RANSAC PnP of world points (N, 3) against normalized observations (N, 2).

    Returns the inlier mask and the estimated ``T_w_c`` (or None when it failed or there are
    fewer than ``min_points``: then all points are kept)."""
    P = np.asarray(p_w, dtype=np.float64).reshape(-1, 3)
    x = np.asarray(xn, dtype=np.float64).reshape(-1, 2)
    n = P.shape[0]
    if n < min_points:
        return np.ones(n, dtype=bool), None
    use_guess = T_w_c_guess is not None
    r0: Any = np.zeros((3, 1))
    t0: Any = np.zeros((3, 1))
    if use_guess:
        T_c_w = se3_inv(np.asarray(T_w_c_guess, dtype=np.float64))
        r0 = np.asarray(cv2.Rodrigues(T_c_w[:3, :3])[0], dtype=np.float64).reshape(3, 1)
        t0 = T_c_w[:3, 3].reshape(3, 1).copy()
    ok, rvec, tvec, inl = cv2.solvePnPRansac(
        P,
        x,
        np.eye(3),
        None,
        r0,
        t0,
        useExtrinsicGuess=use_guess,
        iterationsCount=iterations,
        reprojectionError=threshold_px / focal_px,
        confidence=0.999,
        flags=cv2.SOLVEPNP_ITERATIVE if use_guess else cv2.SOLVEPNP_EPNP,
    )
    if not ok or inl is None or len(inl) < min_points:
        return np.ones(n, dtype=bool), None
    mask = np.zeros(n, dtype=bool)
    mask[np.asarray(inl, dtype=np.intp).ravel()] = True
    T_c_w = np.eye(4)
    T_c_w[:3, :3] = cv2.Rodrigues(rvec)[0]
    T_c_w[:3, 3] = np.asarray(tvec).ravel()
    return mask, se3_inv(T_c_w)


@dataclass(frozen=True)
class EpipolarMatches:
    """Index pairs ``(idx_a[k], idx_b[k])``, their Hamming distance and epipolar distance (px)."""

    idx_a: NDArray[np.int64]
    idx_b: NDArray[np.int64]
    hamming: NDArray[np.int64]
    line_dist_px: NDArray[np.float64]

    def __len__(self) -> int:
        return int(self.idx_a.shape[0])


def epipolar_match(
    xn_a: ArrayLike,
    desc_a: ArrayLike,
    xn_b: ArrayLike,
    desc_b: ArrayLike,
    T_b_a: ArrayLike,
    focal_px: float,
    max_line_dist_px: float = 2.0,
    max_hamming: int = 50,
    ratio: float = 0.8,
    min_depth_m: float = 0.05,
    max_depth_m: float = 100.0,
) -> EpipolarMatches:
    """Match features of view a to view b along the epipolar lines predicted by ``T_b_a``.

    Candidates in b: within ``max_line_dist_px`` of the line ``l = E x_a`` (distance in normalized
    units times the focal length) and with a two-view depth in ``[min_depth_m, max_depth_m]`` in
    camera a. The best candidate must have Hamming distance <= ``max_hamming`` and be better than
    ``ratio`` times the second best (when there is one); each b feature is used at most once
    (by the a feature closest in descriptor distance).
    """
    a = np.asarray(xn_a, dtype=np.float64).reshape(-1, 2)
    b = np.asarray(xn_b, dtype=np.float64).reshape(-1, 2)
    da = _desc(desc_a, a.shape[0])
    db = _desc(desc_b, b.shape[0])
    empty = EpipolarMatches(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0))
    if a.shape[0] == 0 or b.shape[0] == 0:
        return empty
    T = np.asarray(T_b_a, dtype=np.float64)
    R, t = T[:3, :3], T[:3, 3]
    E = skew(t) @ R
    ha = np.c_[a, np.ones(a.shape[0])]
    hb = np.c_[b, np.ones(b.shape[0])]
    lines = ha @ E.T  # (Na, 3): l_i = E x_a_i in view b
    norm = np.hypot(lines[:, 0], lines[:, 1])
    dist = np.abs(lines @ hb.T) / np.maximum(norm, 1e-12)[:, None] * focal_px  # (Na, Nb) px
    # depth of the point in camera a from the two rays (least squares along ray a): z_a solves
    # z_a (R x_a) - z_b x_b = -t  in the component orthogonal to x_b
    Rx = ha @ R.T  # (Na, 3)
    c = np.cross(Rx[:, None, :], hb[None, :, :])  # (Na, Nb, 3)
    d = np.cross(-t[None, None, :], hb[None, :, :])  # (1, Nb, 3)
    z_a = np.einsum("abk,abk->ab", c, np.broadcast_to(d, c.shape)) / np.maximum(
        np.einsum("abk,abk->ab", c, c), 1e-18
    )
    gate = (dist <= max_line_dist_px) & (z_a >= min_depth_m) & (z_a <= max_depth_m)
    best, bc, sc = best_two_masked(da, db, gate)
    good = (best >= 0) & (bc <= max_hamming) & ((sc == NO_MATCH) | (bc < ratio * sc))
    ia = np.flatnonzero(good)
    ib = best[ia]
    # each feature of b goes to at most one of a: the one with the smallest distance
    order = np.lexsort((bc[ia], ib))
    ia, ib = ia[order], ib[order]
    first = np.ones(ib.size, dtype=bool)
    first[1:] = ib[1:] != ib[:-1]
    ia, ib = ia[first], ib[first]
    srt = np.argsort(ia)
    ia, ib = ia[srt], ib[srt]
    best_cost = bc
    return EpipolarMatches(ia.astype(np.int64), ib.astype(np.int64), best_cost[ia], dist[ia, ib])
