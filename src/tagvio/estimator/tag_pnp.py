"""Camera pose from tags of known pose when some of them are off their given pose.

A map tag with a prior (``tags.yaml``'s sigmas) may be far from where the map puts it (TagSLAM
moves such tags by decimetres); PnP refined on all known tags of a frame then fits none of them.
:func:`consistent_tags_pose` takes each tag's own pose hypotheses (both IPPE solutions of its
four corners, placed by its world pose), keeps the one under which the most tags reproject within
the limit, and refines it on those tags alone: the pose the mutually consistent tags agree on.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from tagvio.estimator.pnp import pnp_points
from tagvio.geometry.camera import PinholeCamera
from tagvio.geometry.lie import so3_exp

__all__ = ["consistent_tags_pose", "per_tag_rms_px"]

FloatArray = NDArray[np.float64]


def per_tag_rms_px(camera: PinholeCamera, T_c_w: FloatArray, P_w: FloatArray, uv: FloatArray) -> FloatArray:
    """Per tag (M,) the RMS corner error (px) of corners ``P_w`` (M, 4, 3) at pixels ``uv``
    (M, 4, 2) through ``T_c_w``; inf for a tag with a corner behind the camera or not projecting."""
    M = P_w.shape[0]
    p_c = P_w.reshape(-1, 3) @ T_c_w[:3, :3].T + T_c_w[:3, 3]
    proj, valid = camera.project(p_c)
    e2 = np.sum((proj - uv.reshape(-1, 2)) ** 2, axis=1)
    ok = valid & (p_c[:, 2] > 1e-6) & np.isfinite(e2)
    e2 = np.where(ok, e2, np.inf).reshape(M, 4)
    return np.asarray(np.sqrt(np.mean(e2, axis=1)))


def _hypotheses(camera: PinholeCamera, P: FloatArray, uv: FloatArray) -> list[FloatArray]:
    """Both IPPE poses ``T_c_w`` of one tag's four world points ``P`` (4, 3) seen at ``uv``."""
    xn = camera.undistort(np.asarray(uv, dtype=np.float64))
    if not np.all(np.isfinite(xn)):
        return []
    try:
        n, rvecs, tvecs, _ = cv2.solvePnPGeneric(
            np.ascontiguousarray(P, dtype=np.float64), np.ascontiguousarray(xn.reshape(-1, 1, 2)),
            np.eye(3), None, flags=cv2.SOLVEPNP_IPPE)
    except cv2.error:
        return []
    out = []
    for k in range(int(n)):
        T = np.eye(4)
        T[:3, :3] = so3_exp(np.asarray(rvecs[k], dtype=np.float64).reshape(3))
        T[:3, 3] = np.asarray(tvecs[k], dtype=np.float64).reshape(3)
        if np.all(np.isfinite(T)):
            out.append(T)
    return out


def consistent_tags_pose(
    camera: PinholeCamera, P_w: list[FloatArray], uv: list[FloatArray], max_rms_px: float,
    fixed: list[bool] | None = None,
) -> tuple[FloatArray, float, list[int]] | None:
    """``(T_c_w, rms_px, inliers)``: the camera pose the most tags (corners ``P_w[m]`` (4, 3) in the
    world, pixels ``uv[m]`` (4, 2)) agree on within ``max_rms_px``, refined on those tags; None
    when no tag's own pose reprojects it within the limit. ``fixed`` (per tag): tags without a
    prior count first (a board of prior tags moved as a whole agrees with itself, not with them)."""
    if not P_w:
        return None
    P = np.stack(P_w)
    U = np.stack(uv)
    F = np.asarray(fixed if fixed is not None else [False] * len(P_w), dtype=bool)
    best: tuple[tuple[int, int], float, FloatArray, NDArray[np.bool_]] | None = None
    for m in range(P.shape[0]):
        for T in _hypotheses(camera, P[m], U[m]):
            rms = per_tag_rms_px(camera, T, P, U)
            inl = rms <= max_rms_px
            if not inl.any():
                continue
            n = (int((inl & F).sum()), int(inl.sum()))
            score = float(np.sum(rms[inl] ** 2))
            if best is None or n > best[0] or (n == best[0] and score < best[1]):
                best = (n, score, T, inl)
    if best is None:
        return None
    _, _, T, inl = best
    refined = pnp_points(camera, P[inl].reshape(-1, 3), U[inl].reshape(-1, 2), T)
    if refined is not None:
        r = per_tag_rms_px(camera, refined, P[inl], U[inl])
        if np.all(np.isfinite(r)):
            T = refined
    rms_in = per_tag_rms_px(camera, T, P[inl], U[inl])
    total = float(np.sqrt(np.mean(rms_in**2)))
    if not np.isfinite(total) or total > max_rms_px:
        return None
    return T, total, [int(k) for k in np.flatnonzero(inl)]
