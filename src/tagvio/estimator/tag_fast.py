"""A fused error evaluation of the tag corner factor for its common case.

Levenberg-Marquardt evaluates the error of every factor after each trial step, more often than
it linearizes (measured: 45 error evaluations and 27 linearizations of corner factors per update
of the default window). For a factor whose tags are constants and whose extrinsics are fixed,
without a time offset, and a camera without distortion or with radtan, :func:`fused_error`
computes the whitened, Huber-scaled residual of :func:`tagvio.estimator.tag_factor.make_tag_corner_factor`
in a few array operations (the camera transform folded into one rotation, the projection
inlined). It returns None, and the caller takes the general path, whenever a corner needs the
general path's care: behind the camera or outside the distortion's valid range. Tested equal to
the general path to 1e-12 (tests/estimator/test_tag_fast.py).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from tagvio.geometry.camera import PinholeCamera

__all__ = ["fused_error", "fused_linearization"]

FloatArray = NDArray[np.float64]


def fused_error(
    camera: PinholeCamera,
    uv: FloatArray,
    p_w: FloatArray,
    T_b_c: FloatArray,
    sigma_px: float,
    huber_k: float,
) -> Callable[[FloatArray], FloatArray | None] | None:
    """``error(T_w_b) -> r (2N,) | None`` for corners ``p_w`` (N, 3) seen at ``uv`` (N, 2), or
    None when the camera model has no fused form (equidistant)."""
    if camera.distortion not in ("none", "radtan"):
        return None
    radtan = camera.distortion == "radtan"
    c = tuple(camera.dist_coeffs) + (0.0,) * 5
    k1, k2, p1, p2, k3 = c[:5] if radtan else (0.0,) * 5
    fx, fy, cx, cy = camera.fx, camera.fy, camera.cx, camera.cy
    r2max = camera.max_radius2
    inv_s = 1.0 / sigma_px
    R_bc = np.ascontiguousarray(T_b_c[:3, :3])
    t_bc = np.ascontiguousarray(T_b_c[:3, 3])
    u_m = np.ascontiguousarray(uv[:, 0])
    v_m = np.ascontiguousarray(uv[:, 1])
    pw = np.ascontiguousarray(p_w)
    n = pw.shape[0]
    kk = huber_k * huber_k

    def error(T_w_b: FloatArray) -> FloatArray | None:
        R = T_w_b[:3, :3]
        R_wc = R @ R_bc
        t_wc = R @ t_bc + T_w_b[:3, 3]
        p = (pw - t_wc) @ R_wc
        z = p[:, 2]
        if z.min() <= 1e-6:
            return None
        iz = 1.0 / z
        x = p[:, 0] * iz
        y = p[:, 1] * iz
        r2 = x * x + y * y
        if r2.max() >= r2max:
            return None
        r = np.empty((n, 2))
        if radtan:
            radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            xy = x * y
            r[:, 0] = (fx * (x * radial + 2.0 * p1 * xy + p2 * (r2 + 2.0 * x * x)) + cx - u_m) * inv_s
            r[:, 1] = (fy * (y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * xy) + cy - v_m) * inv_s
        else:
            r[:, 0] = (fx * x + cx - u_m) * inv_s
            r[:, 1] = (fy * y + cy - v_m) * inv_s
        e2 = r[:, 0] * r[:, 0] + r[:, 1] * r[:, 1]
        big = e2 > kk
        if big.any():  # Huber: r * sqrt(2 rho(e)) / e on the corners beyond k sigmas
            q = huber_k / np.sqrt(e2[big])
            r[big] *= np.sqrt(np.maximum(2.0 * q - q * q, 0.0))[:, None]
        return r.reshape(2 * n)

    return error


def fused_linearization(
    camera: PinholeCamera,
    uv: FloatArray,
    p_w: FloatArray,
    T_b_c: FloatArray,
    sigma_px: float,
    huber_k: float,
) -> Callable[[FloatArray], tuple[FloatArray, FloatArray] | None] | None:
    """``lin(T_w_b) -> (sqrt(w) r (2N,), sqrt(w) dr/dxi_wb (2N, 6)) | None``: the IRLS-weighted
    residual and pose Jacobian of the general path (``J R_b_c^T [[p_b]x, -I]``), same cases as
    :func:`fused_error`."""
    if camera.distortion not in ("none", "radtan"):
        return None
    radtan = camera.distortion == "radtan"
    c = tuple(camera.dist_coeffs) + (0.0,) * 5
    k1, k2, p1, p2, k3 = c[:5] if radtan else (0.0,) * 5
    fx, fy, cx, cy = camera.fx, camera.fy, camera.cx, camera.cy
    r2max = camera.max_radius2
    inv_s = 1.0 / sigma_px
    R_bc = np.ascontiguousarray(T_b_c[:3, :3])
    R_cb = np.ascontiguousarray(R_bc.T)
    t_bc = np.ascontiguousarray(T_b_c[:3, 3])
    u_m = np.ascontiguousarray(uv[:, 0])
    v_m = np.ascontiguousarray(uv[:, 1])
    pw = np.ascontiguousarray(p_w)
    n = pw.shape[0]
    kk = huber_k * huber_k

    def lin(T_w_b: FloatArray) -> tuple[FloatArray, FloatArray] | None:
        R_wb = T_w_b[:3, :3]
        p_b = (pw - T_w_b[:3, 3]) @ R_wb
        p = (p_b - t_bc) @ R_bc
        z = p[:, 2]
        if z.min() <= 1e-6:
            return None
        iz = 1.0 / z
        x = p[:, 0] * iz
        y = p[:, 1] * iz
        r2 = x * x + y * y
        if r2.max() >= r2max:
            return None
        r = np.empty((n, 2))
        q0, q1, q2 = p_b[:, 0], p_b[:, 1], p_b[:, 2]
        if radtan:
            radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            drad = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
            xy = x * y
            r[:, 0] = (fx * (x * radial + 2.0 * p1 * xy + p2 * (r2 + 2.0 * x * x)) + cx - u_m) * inv_s
            r[:, 1] = (fy * (y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * xy) + cy - v_m) * inv_s
            j00 = radial + 2.0 * x * x * drad + 2.0 * p1 * y + 6.0 * p2 * x
            j01 = 2.0 * xy * drad + 2.0 * p1 * x + 2.0 * p2 * y
            j11 = radial + 2.0 * y * y * drad + 6.0 * p1 * y + 2.0 * p2 * x
        else:
            r[:, 0] = (fx * x + cx - u_m) * inv_s
            r[:, 1] = (fy * y + cy - v_m) * inv_s
            j00 = np.ones(n)
            j01 = np.zeros(n)
            j11 = j00
        a = fx * inv_s * iz
        b = fy * inv_s * iz
        P = np.empty((n, 2, 3))  # d pi / d p_c, whitened
        P[:, 0, 0] = a * j00
        P[:, 0, 1] = a * j01
        P[:, 0, 2] = -a * (j00 * x + j01 * y)
        P[:, 1, 0] = b * j01
        P[:, 1, 1] = b * j11
        P[:, 1, 2] = -b * (j01 * x + j11 * y)
        A = (P.reshape(2 * n, 3) @ R_cb).reshape(n, 2, 3)  # d r / d p_b
        H = np.empty((n, 2, 6))
        a0, a1, a2 = A[:, :, 0], A[:, :, 1], A[:, :, 2]
        H[:, :, 0] = a1 * q2[:, None] - a2 * q1[:, None]
        H[:, :, 1] = a2 * q0[:, None] - a0 * q2[:, None]
        H[:, :, 2] = a0 * q1[:, None] - a1 * q0[:, None]
        H[:, :, 3:] = -A
        e2 = r[:, 0] * r[:, 0] + r[:, 1] * r[:, 1]
        big = e2 > kk
        if big.any():  # IRLS: sqrt(w) = sqrt(k / e) on the corners beyond k sigmas
            sw = np.sqrt(huber_k / np.sqrt(e2[big]))
            r[big] *= sw[:, None]
            H[big] *= sw[:, None, None]
        return r.reshape(2 * n), H.reshape(2 * n, 6)

    return lin
