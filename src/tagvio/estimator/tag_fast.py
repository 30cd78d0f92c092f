"""A fused evaluation of the tag corner factor for its common case.

Levenberg-Marquardt evaluates the error of every factor after each trial step, more often than
it linearizes (measured: 45 error evaluations and 27 linearizations of corner factors per update
of the default window). For a factor whose tags are constants and whose extrinsics are fixed,
without a time offset, and a camera without distortion or with radtan, :func:`fused_pair` gives
``error(T_w_b)`` and ``lin(T_w_b)``: the whitened, Huber-scaled residual (and the pose Jacobian)
of :func:`tagvio.estimator.tag_factor.make_tag_corner_factor` in a few array operations, with
the projection inlined (:class:`_Corners` holds what both share). They return None, and the
caller takes the general path, whenever a corner needs the general path's care: behind the
camera or outside the distortion's valid range. Tested equal to the general path to 1e-12
(tests/estimator/test_tag_fast.py). The two share the projection: Gauss-Newton linearizes at the
values whose error it has just evaluated, and the linearization then reuses
that evaluation's projection (bitwise the same numbers; measured in the 10 s ``tags+vo`` run:
103 -> 74 us per linearization callback).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from tagvio.geometry.camera import PinholeCamera

__all__ = ["PixelErrors", "fused_pair"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class _Corners:
    """The constants of one factor's fused evaluation."""

    radtan: bool
    k: tuple[float, float, float, float, float]  # k1, k2, p1, p2, k3 (zeros without distortion)
    f: tuple[float, float, float, float]  # fx, fy, cx, cy
    r2max: float
    inv_s: float
    R_bc: FloatArray
    t_bc: FloatArray
    u_m: FloatArray
    v_m: FloatArray
    p_w: FloatArray
    huber_k: float

    @staticmethod
    def make(
        camera: PinholeCamera,
        uv: FloatArray,
        p_w: FloatArray,
        T_b_c: FloatArray,
        sigma: float,
        huber_k: float,
    ) -> _Corners | None:
        if camera.distortion not in ("none", "radtan"):
            return None
        radtan = camera.distortion == "radtan"
        c = (tuple(float(v) for v in camera.dist_coeffs) + (0.0,) * 5)[:5] if radtan else (0.0,) * 5
        return _Corners(
            radtan,
            (c[0], c[1], c[2], c[3], c[4]),
            (camera.fx, camera.fy, camera.cx, camera.cy),
            camera.max_radius2,
            1.0 / sigma,
            np.ascontiguousarray(T_b_c[:3, :3]),
            np.ascontiguousarray(T_b_c[:3, 3]),
            np.ascontiguousarray(uv[:, 0]),
            np.ascontiguousarray(uv[:, 1]),
            np.ascontiguousarray(p_w),
            huber_k,
        )

    def project(self, T_w_b: FloatArray) -> _Projection | None:
        """Whitened residuals at ``T_w_b`` and what the Jacobian reuses; None when a corner is
        behind the camera or outside the distortion's valid range."""
        R_wb = T_w_b[:3, :3]
        p_b = (self.p_w - T_w_b[:3, 3]) @ R_wb
        p = (p_b - self.t_bc) @ self.R_bc
        z = p[:, 2]
        if z.min() <= 1e-6:
            return None
        iz = 1.0 / z
        x = p[:, 0] * iz
        y = p[:, 1] * iz
        r2 = x * x + y * y
        if r2.max() >= self.r2max:
            return None
        k1, k2, p1, p2, k3 = self.k
        fx, fy, cx, cy = self.f
        inv_s = self.inv_s
        n = x.shape[0]
        r = np.empty((n, 2))
        radial = xy = None
        if self.radtan:
            radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            xy = x * y
            r[:, 0] = (fx * (x * radial + 2.0 * p1 * xy + p2 * (r2 + 2.0 * x * x)) + cx - self.u_m) * inv_s
            r[:, 1] = (fy * (y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * xy) + cy - self.v_m) * inv_s
        else:
            r[:, 0] = (fx * x + cx - self.u_m) * inv_s
            r[:, 1] = (fy * y + cy - self.v_m) * inv_s
        return _Projection(r, p_b, x, y, iz, r2, radial, xy)

    def jacobian(self, q: _Projection) -> FloatArray:
        """d r / d p_b (N, 2, 3) at the projection ``q``."""
        x, y, r2 = q.x, q.y, q.r2
        n = x.shape[0]
        k1, k2, p1, p2, k3 = self.k
        fx, fy = self.f[0], self.f[1]
        inv_s = self.inv_s
        if self.radtan:
            assert q.radial is not None and q.xy is not None
            radial, xy = q.radial, q.xy
            drad = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
            j00 = radial + 2.0 * x * x * drad + 2.0 * p1 * y + 6.0 * p2 * x
            j01 = 2.0 * xy * drad + 2.0 * p1 * x + 2.0 * p2 * y
            j11 = radial + 2.0 * y * y * drad + 6.0 * p1 * y + 2.0 * p2 * x
        else:
            j00 = np.ones(n)
            j01 = np.zeros(n)
            j11 = j00
        a = fx * inv_s * q.iz
        b = fy * inv_s * q.iz
        P = np.empty((n, 2, 3))  # d pi / d p_c, whitened
        P[:, 0, 0] = a * j00
        P[:, 0, 1] = a * j01
        P[:, 0, 2] = -a * (j00 * x + j01 * y)
        P[:, 1, 0] = b * j01
        P[:, 1, 1] = b * j11
        P[:, 1, 2] = -b * (j01 * x + j11 * y)
        out: FloatArray = (P.reshape(2 * n, 3) @ self.R_bc.T).reshape(n, 2, 3)  # d r / d p_b
        return out

    def residuals(
        self, T_w_b: FloatArray, jac: bool
    ) -> tuple[FloatArray, FloatArray | None, FloatArray | None] | None:
        """Whitened residuals (N, 2) and, with ``jac``, d r / d p_b (N, 2, 3) and ``p_b`` (N, 3);
        None when a corner is behind the camera or outside the distortion's valid range."""
        q = self.project(T_w_b)
        if q is None:
            return None
        if not jac:
            return q.r, None, None
        return q.r, self.jacobian(q), q.p_b


class _Projection(NamedTuple):
    """One evaluation's whitened residuals (N, 2) (before the Huber weights) and the
    intermediates the Jacobian reuses."""

    r: FloatArray
    p_b: FloatArray
    x: FloatArray
    y: FloatArray
    iz: FloatArray
    r2: FloatArray
    radial: FloatArray | None
    xy: FloatArray | None


class PixelErrors:
    """Pixel error norms of one factor's corners at a pose, by the fused projection: for the
    reprojection statistics and the divergence test, which read every frame's corners once or
    twice (measured: 2.7 % of the parent process in a ``tagvio run``). Made once per factor
    (:func:`TagCornerFactorData.pixel_errors`)."""

    def __init__(self, corners: _Corners) -> None:
        self._c = corners

    @staticmethod
    def make(camera: PinholeCamera, uv: FloatArray, p_w: FloatArray, T_b_c: FloatArray) -> PixelErrors | None:
        """For corners ``p_w`` (N, 3) seen at ``uv`` (N, 2); None where the camera model has no
        fused form (equidistant)."""
        c = _Corners.make(camera, uv, p_w, T_b_c, 1.0, float("inf"))
        return PixelErrors(c) if c is not None else None

    def at(self, T_w_b: FloatArray) -> FloatArray | None:
        """|uv_hat - uv| (N,) at ``T_w_b``; None where a corner needs the general path (behind
        the camera, outside the distortion's valid range)."""
        q = self._c.project(T_w_b)
        if q is None:
            return None
        r = q.r
        return np.sqrt(r[:, 0] * r[:, 0] + r[:, 1] * r[:, 1])


def fused_pair(
    camera: PinholeCamera,
    uv: FloatArray,
    p_w: FloatArray,
    T_b_c: FloatArray,
    sigma_px: float,
    huber_k: float,
) -> tuple[Callable[[FloatArray], FloatArray | None],
           Callable[[FloatArray], tuple[FloatArray, FloatArray] | None]] | None:
    """``(error, lin)`` of one factor for corners ``p_w`` (N, 3) seen at ``uv`` (N, 2), or None
    when the camera model has no fused form (equidistant). ``error(T_w_b) -> r (2N,) | None``;
    ``lin(T_w_b) -> (sqrt(w) r (2N,), sqrt(w) dr/dxi_wb (2N, 6)) | None``: the IRLS-weighted
    residual and pose Jacobian of the general path (``J R_b_c^T [[p_b]x, -I]``); both None where
    a corner needs the general path. ``lin`` reuses the last error evaluation's projection at the
    same pose (Gauss-Newton linearizes where it has just evaluated; bitwise the same numbers,
    ~25 us of ~85 us per linearization of 100 corners)."""
    c = _Corners.make(camera, uv, p_w, T_b_c, sigma_px, huber_k)
    if c is None:
        return None
    kk = huber_k * huber_k
    last: list[Any] = [None, None]  # the pose (bytes) and projection of the last error evaluation

    def error(T_w_b: FloatArray) -> FloatArray | None:
        q = c.project(T_w_b)
        if q is None:
            return None
        last[0], last[1] = T_w_b.tobytes(), q
        r = q.r.copy()
        e2 = r[:, 0] * r[:, 0] + r[:, 1] * r[:, 1]
        big = e2 > kk
        if big.any():  # Huber: r * sqrt(2 rho(e)) / e on the corners beyond k sigmas
            qk = huber_k / np.sqrt(e2[big])
            r[big] *= np.sqrt(np.maximum(2.0 * qk - qk * qk, 0.0))[:, None]
        return r.reshape(-1)

    def lin(T_w_b: FloatArray) -> tuple[FloatArray, FloatArray] | None:
        q = last[1] if last[0] == T_w_b.tobytes() else c.project(T_w_b)
        if q is None:
            return None
        A = c.jacobian(q)
        r, p_b = q.r.copy(), q.p_b
        n = r.shape[0]
        H = np.empty((n, 2, 6))
        a0, a1, a2 = A[:, :, 0], A[:, :, 1], A[:, :, 2]
        q0, q1, q2 = p_b[:, 0:1], p_b[:, 1:2], p_b[:, 2:3]
        H[:, :, 0] = a1 * q2 - a2 * q1
        H[:, :, 1] = a2 * q0 - a0 * q2
        H[:, :, 2] = a0 * q1 - a1 * q0
        H[:, :, 3:] = -A
        e2 = r[:, 0] * r[:, 0] + r[:, 1] * r[:, 1]
        big = e2 > kk
        if big.any():  # IRLS: sqrt(w) = sqrt(k / e) on the corners beyond k sigmas
            sw = np.sqrt(huber_k / np.sqrt(e2[big]))
            r[big] *= sw[:, None]
            H[big] *= sw[:, None, None]
        return r.reshape(2 * n), H.reshape(2 * n, 6)

    return error, lin
