"""Tag pose from corners (PnP) and detection sanity checks.

``T_c_t`` from one tag uses OpenCV's IPPE for squares on undistorted, normalized corners (K = I),
so any distortion model works; several tags are refined jointly with OpenCV's LM.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from numpy.typing import NDArray

from tagvio.geometry.camera import PinholeCamera
from tagvio.geometry.lie import so3_exp, so3_log
from tagvio.io.tagmap import tag_corners

__all__ = ["check_corners", "pnp_points", "pnp_tag", "pnp_tag_candidates", "reprojection_rms_px"]

FloatArray = NDArray[np.float64]

# IPPE_SQUARE wants the corners in the order (-s/2, s/2), (s/2, s/2), (s/2, -s/2), (-s/2, -s/2):
# top-left, top-right, bottom-right, bottom-left = the conventions' order 3, 2, 1, 0.
_IPPE_ORDER = np.array([3, 2, 1, 0])


def check_corners(corners: FloatArray, min_side_px: float) -> str | None:
    """Why a detection's corners (4, 2) are unusable, or None: ``"nan_corners"`` (non-finite),
    ``"degenerate"`` (a side shorter than ``min_side_px``, or collinear / self-intersecting: the
    quadrilateral's area below 5% of its longest side squared).

    Scalar arithmetic on the eight coordinates (called for every detection of every frame)."""
    c = np.asarray(corners, dtype=np.float64)
    if c.shape != (4, 2):
        return "nan_corners"
    x0, y0, x1, y1, x2, y2, x3, y3 = c.ravel().tolist()
    if not all(map(math.isfinite, (x0, y0, x1, y1, x2, y2, x3, y3))):
        return "nan_corners"
    sides = (math.hypot(x1 - x0, y1 - y0), math.hypot(x2 - x1, y2 - y1),
             math.hypot(x3 - x2, y3 - y2), math.hypot(x0 - x3, y0 - y3))
    longest = max(sides)
    if min(sides) < min_side_px or longest <= 0.0:
        return "degenerate"
    area = 0.5 * abs((x0 * y1 + x1 * y2 + x2 * y3 + x3 * y0) - (y0 * x1 + y1 * x2 + y2 * x3 + y3 * x0))
    if area < 0.05 * longest**2:
        return "degenerate"
    return None


def _to_T(rvec: object, tvec: object) -> FloatArray:
    T = np.eye(4)
    T[:3, :3] = so3_exp(np.asarray(rvec, dtype=np.float64).reshape(3))
    T[:3, 3] = np.asarray(tvec, dtype=np.float64).reshape(3)
    return T


def reprojection_rms_px(camera: PinholeCamera, T_c_x: FloatArray, P_x: FloatArray, uv: FloatArray) -> float:
    """RMS corner reprojection error (px) of points ``P_x`` (N, 3) through ``T_c_x``; inf when a
    point is behind the camera."""
    p_c = P_x @ T_c_x[:3, :3].T + T_c_x[:3, 3]
    if np.any(p_c[:, 2] <= 1e-6):
        return float("inf")
    proj, valid = camera.project(p_c)
    if not np.all(valid):
        return float("inf")
    return float(np.sqrt(np.mean(np.sum((proj - uv) ** 2, axis=1))))


def pnp_tag(camera: PinholeCamera, corners_uv: FloatArray, size: float) -> FloatArray | None:
    """``T_c_t`` (4, 4) of one square tag of edge ``size`` from its corners (4, 2) (raw pixels,
    the conventions' order), by IPPE; None when undistortion or PnP fails."""
    xn = camera.undistort(np.asarray(corners_uv, dtype=np.float64))
    if not np.all(np.isfinite(xn)):
        return None
    obj = tag_corners(size)[_IPPE_ORDER]
    img = xn[_IPPE_ORDER].reshape(-1, 1, 2)
    ok, rvec, tvec = cv2.solvePnP(obj, img, np.eye(3), None, flags=cv2.SOLVEPNP_IPPE_SQUARE)
    if not ok:
        return None
    T = _to_T(rvec, tvec)
    return T if T[2, 3] > 0 else None


def pnp_tag_candidates(camera: PinholeCamera, corners_uv: FloatArray, size: float) -> list[FloatArray]:
    """Both IPPE solutions ``T_c_t`` (the planar pose ambiguity: a tag seen nearly head-on or
    small has two poses reprojecting almost equally well), in front of the camera."""
    xn = camera.undistort(np.asarray(corners_uv, dtype=np.float64))
    if not np.all(np.isfinite(xn)):
        return []
    obj = tag_corners(size)[_IPPE_ORDER]
    img = xn[_IPPE_ORDER].reshape(-1, 1, 2)
    n, rvecs, tvecs, _ = cv2.solvePnPGeneric(obj, img, np.eye(3), None, flags=cv2.SOLVEPNP_IPPE_SQUARE)
    out = [_to_T(rvecs[k], tvecs[k]) for k in range(int(n))]
    return [T for T in out if T[2, 3] > 0]


def pnp_points(
    camera: PinholeCamera, P_x: FloatArray, uv: FloatArray, T_c_x_guess: FloatArray
) -> FloatArray | None:
    """``T_c_x`` refined from points ``P_x`` (N, 3) in frame x and their pixels ``uv`` (N, 2),
    starting from ``T_c_x_guess`` (OpenCV LM on normalized coordinates)."""
    xn = camera.undistort(np.asarray(uv, dtype=np.float64))
    ok_rows = np.all(np.isfinite(xn), axis=1)
    if int(ok_rows.sum()) < 4:
        return None
    rvec = so3_log(T_c_x_guess[:3, :3]).reshape(3, 1).copy()
    tvec = T_c_x_guess[:3, 3].reshape(3, 1).copy()
    rvec_r, tvec_r = cv2.solvePnPRefineLM(
        np.ascontiguousarray(P_x[ok_rows], dtype=np.float64),
        np.ascontiguousarray(xn[ok_rows].reshape(-1, 1, 2), dtype=np.float64),
        np.eye(3),
        None,
        rvec,
        tvec,
    )
    T = _to_T(rvec_r, tvec_r)
    return T if np.all(np.isfinite(T)) else None
