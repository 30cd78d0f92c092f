"""A fused evaluation of the tag corner factor for its common case.

Levenberg-Marquardt evaluates the error of every factor after each trial step, more often than
it linearizes (measured: 45 error evaluations and 27 linearizations of corner factors per update
of the default window). For a factor whose tags are constants and whose intrinsics are fixed
(the extrinsics constant or a variable, with or without a time offset), :func:`fused_pair` gives
``error`` and ``lin``: the whitened, Huber-scaled residual (and the pose and extrinsic Jacobians) of
:func:`tagvio.estimator.tag_factor.make_tag_corner_factor` in a few array operations on
coordinate arrays (:class:`_Corners` holds what both share). The camera model is
:mod:`tagvio.geometry.distortion`, the one of :class:`~tagvio.geometry.camera.PinholeCamera`
(every model: none, radtan with or without k3, equidistant). They return None, and the
caller takes the general path, whenever a corner needs the general path's care: behind the
camera or outside the distortion's valid range. Tested equal to the general path to 1e-12
(tests/estimator/test_tag_fast.py). The two share the projection: Gauss-Newton linearizes at the
values whose error it has just evaluated, and the linearization then reuses
that evaluation's projection (bitwise the same numbers; measured in the 10 s ``tags+vo`` run:
103 -> 74 us per linearization callback). :func:`fused_tags_pair` does the same for a factor with
tags estimated online (their Jacobians too), on the compiled loop only: where numba is absent
such a factor takes the general path (tested equal to it in tests/estimator/test_tag_kernel.py).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

import tagvio.estimator.tag_kernel as tag_kernel
from tagvio.geometry.camera import PinholeCamera
from tagvio.geometry.distortion import Parts, distort_jacobian, distort_parts

__all__ = ["PixelErrors", "cross_rows", "fused_pair", "fused_tags_pair"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class _Corners:
    """The constants of one factor's fused evaluation."""

    model: str
    coeffs: tuple[float, ...]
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
    ) -> _Corners:
        return _Corners(
            camera.distortion,
            camera.dist_coeffs,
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

    def project(self, T_w_b: FloatArray, T_b_c: FloatArray | None = None) -> _Projection | None:
        """Whitened residuals at ``T_w_b`` (and ``T_b_c``, default the constant extrinsics) and
        what the Jacobian reuses; None when a corner is behind the camera or outside the
        distortion's valid range."""
        R_bc, t_bc = (self.R_bc, self.t_bc) if T_b_c is None else (T_b_c[:3, :3], T_b_c[:3, 3])
        R_wb = T_w_b[:3, :3]
        p_b = (self.p_w - T_w_b[:3, 3]) @ R_wb
        p = (p_b - t_bc) @ R_bc
        z = p[:, 2]
        if z.min() <= 1e-6:
            return None
        iz = 1.0 / z
        x = p[:, 0] * iz
        y = p[:, 1] * iz
        r2 = None
        if self.r2max < math.inf:
            r2 = x * x + y * y
            if r2.max() >= self.r2max:
                return None
        fx, fy, cx, cy = self.f
        inv_s = self.inv_s
        xd, yd, parts = distort_parts(self.model, self.coeffs, x, y, r2)
        r = np.empty((x.shape[0], 2))
        r[:, 0] = (fx * xd + cx - self.u_m) * inv_s
        r[:, 1] = (fy * yd + cy - self.v_m) * inv_s
        return _Projection(r, p_b, x, y, iz, parts, R_bc)

    def jacobian_c(self, q: _Projection) -> FloatArray:
        """d r / d p_c (N, 2, 3), the camera-frame point, at the projection ``q``."""
        x, y = q.x, q.y
        n = x.shape[0]
        a = (self.f[0] * self.inv_s) * q.iz
        b = (self.f[1] * self.inv_s) * q.iz
        P = np.empty((n, 2, 3))  # d pi / d p_c, whitened
        if self.model == "none":
            P[:, 0, 0] = a
            P[:, 0, 1] = 0.0
            P[:, 0, 2] = -a * x
            P[:, 1, 0] = 0.0
            P[:, 1, 1] = b
            P[:, 1, 2] = -b * y
        else:
            j00, j01, j11 = distort_jacobian(self.model, self.coeffs, x, y, q.parts)
            P[:, 0, 0] = a * j00
            P[:, 0, 1] = a * j01
            P[:, 0, 2] = -a * (j00 * x + j01 * y)
            P[:, 1, 0] = b * j01
            P[:, 1, 1] = b * j11
            P[:, 1, 2] = -b * (j01 * x + j11 * y)
        return P


class _Projection(NamedTuple):
    """One evaluation's whitened residuals (N, 2) (before the Huber weights) and the
    intermediates the Jacobian reuses."""

    r: FloatArray
    p_b: FloatArray
    x: FloatArray
    y: FloatArray
    iz: FloatArray
    parts: Parts  # the distortion's intermediates (geometry.distortion.distort_parts)
    R_bc: FloatArray  # the extrinsic rotation projected with


class PixelErrors:
    """Pixel error norms of one factor's corners at a pose, by the fused projection: for the
    reprojection statistics and the divergence test, which read every frame's corners once or
    twice (measured: 2.7 % of the parent process in a ``tagvio run``). Made once per factor
    (:func:`TagCornerFactorData.pixel_errors`)."""

    def __init__(self, corners: _Corners) -> None:
        self._c = corners

    @staticmethod
    def make(camera: PinholeCamera, uv: FloatArray, p_w: FloatArray, T_b_c: FloatArray) -> PixelErrors:
        """For corners ``p_w`` (N, 3) seen at ``uv`` (N, 2)."""
        return PixelErrors(_Corners.make(camera, uv, p_w, T_b_c, 1.0, float("inf")))

    def at(self, T_w_b: FloatArray) -> FloatArray | None:
        """|uv_hat - uv| (N,) at ``T_w_b``; None where a corner needs the general path (behind
        the camera, outside the distortion's valid range)."""
        q = self._c.project(T_w_b)
        if q is None:
            return None
        r = q.r
        return np.sqrt(r[:, 0] * r[:, 0] + r[:, 1] * r[:, 1])


def cross_rows(A: FloatArray, p: FloatArray, out: FloatArray) -> None:
    """``out[n, i] = A[n, i] x p[n]`` (rows of ``A [p]x``) for A (N, 2, 3), p (N, 3)."""
    a0, a1, a2 = A[:, :, 0], A[:, :, 1], A[:, :, 2]
    q0, q1, q2 = p[:, 0:1], p[:, 1:2], p[:, 2:3]
    out[:, :, 0] = a1 * q2 - a2 * q1
    out[:, :, 1] = a2 * q0 - a0 * q2
    out[:, :, 2] = a0 * q1 - a1 * q0


ErrorFn = Callable[[FloatArray, FloatArray | None], FloatArray | None]
LinFn = Callable[[FloatArray, FloatArray | None], tuple[FloatArray, FloatArray, FloatArray | None] | None]


def fused_pair(
    camera: PinholeCamera,
    uv: FloatArray,
    p_w: FloatArray,
    T_b_c: FloatArray,
    sigma_px: float,
    huber_k: float,
) -> tuple[ErrorFn, LinFn]:
    """``(error, lin)`` of one factor for corners ``p_w`` (N, 3) seen at ``uv`` (N, 2).

    ``error(T_w_b, T_b_c=None) -> r (2N,) | None``: the Huber-scaled whitened residual;
    ``lin(T_w_b, T_b_c=None) -> (sqrt(w) r (2N,), sqrt(w) dr/dxi_wb (2N, 6), sqrt(w) dr/dxi_bc
    (2N, 6) | None) | None``: the IRLS-weighted residual, pose Jacobian (``J R_b_c^T [[p_b]x,
    -I]``) and, where ``T_b_c`` is given (the extrinsics a variable), extrinsic Jacobian
    (``J [[p_c]x, -I]``), as the general path's. ``T_b_c`` None: the constant ``T_b_c`` given
    here. Both None where a corner needs the general path. The factor with a time offset hands
    its exposure pose as ``T_w_b``. ``error`` returns its last result again at the same
    arguments (each update starts with the cost where the previous one ended), and ``lin``
    reuses the last error evaluation's projection there (Gauss-Newton linearizes where it has
    just evaluated; bitwise the same numbers, ~25 us of ~85 us per linearization of 100
    corners)."""
    c = _Corners.make(camera, uv, p_w, T_b_c, sigma_px, huber_k)
    kern = tag_kernel.kernel()
    if kern is not None:
        return _compiled_pair(c, kern)
    kk = huber_k * huber_k
    # the arguments (bytes) of the last error evaluation, its projection and its result
    last: list[Any] = [None, None, None]

    def key(T_w_b: FloatArray, T_b_c: FloatArray | None) -> bytes:
        return T_w_b.tobytes() if T_b_c is None else T_w_b.tobytes() + T_b_c.tobytes()

    def error(T_w_b: FloatArray, T_b_c: FloatArray | None = None) -> FloatArray | None:
        at = key(T_w_b, T_b_c)
        if at == last[0]:
            return last[2]  # type: ignore[no-any-return]
        q = c.project(T_w_b, T_b_c)
        if q is None:
            return None
        r = q.r.copy()
        e2 = r[:, 0] * r[:, 0] + r[:, 1] * r[:, 1]
        big = e2 > kk
        if big.any():  # Huber: r * sqrt(2 rho(e)) / e on the corners beyond k sigmas
            qk = huber_k / np.sqrt(e2[big])
            r[big] *= np.sqrt(np.maximum(2.0 * qk - qk * qk, 0.0))[:, None]
        out = r.reshape(-1)
        last[0], last[1], last[2] = at, q, out
        return out

    def lin(T_w_b: FloatArray, T_b_c: FloatArray | None = None
            ) -> tuple[FloatArray, FloatArray, FloatArray | None] | None:
        q = last[1] if last[0] == key(T_w_b, T_b_c) else c.project(T_w_b, T_b_c)
        if q is None:
            return None
        P = c.jacobian_c(q)
        r = q.r.copy()
        n = r.shape[0]
        A = (P.reshape(2 * n, 3) @ q.R_bc.T).reshape(n, 2, 3)  # d r / d p_b
        H = np.empty((n, 2, 6))
        cross_rows(A, q.p_b, H[:, :, :3])
        H[:, :, 3:] = -A
        Hc: FloatArray | None = None
        if T_b_c is not None:
            z = 1.0 / q.iz
            p_c = np.stack((q.x * z, q.y * z, z), axis=1)
            Hc = np.empty((n, 2, 6))
            cross_rows(P, p_c, Hc[:, :, :3])
            Hc[:, :, 3:] = -P
        e2 = r[:, 0] * r[:, 0] + r[:, 1] * r[:, 1]
        big = e2 > kk
        if big.any():  # IRLS: sqrt(w) = sqrt(k / e) on the corners beyond k sigmas
            sw = np.sqrt(huber_k / np.sqrt(e2[big]))
            r[big] *= sw[:, None]
            H[big] *= sw[:, None, None]
            if Hc is not None:
                Hc[big] *= sw[:, None, None]
        return r.reshape(2 * n), H.reshape(2 * n, 6), None if Hc is None else Hc.reshape(2 * n, 6)

    return error, lin


def _compiled_pair(c: _Corners, kern: Callable[..., int]) -> tuple[ErrorFn, LinFn]:
    """:func:`fused_pair` on the compiled loop (:mod:`tagvio.estimator.tag_kernel`): the same
    results; ``error`` keeps its last result, and ``lin`` recomputes (the loop is cheaper than
    what reusing the projection saved)."""
    n = c.u_m.shape[0]
    args, T_bc0 = _kernel_constants(c)
    none = _NONE
    no_tags = _NO_TAGS
    last: list[Any] = [None, None]

    def error(T_w_b: FloatArray, T_b_c: FloatArray | None = None) -> FloatArray | None:
        at = T_w_b.tobytes() if T_b_c is None else T_w_b.tobytes() + T_b_c.tobytes()
        if at == last[0]:
            return last[1]  # type: ignore[no-any-return]
        r = np.empty(2 * n)
        if kern(*args, T_w_b, T_bc0 if T_b_c is None else T_b_c, c.p_w, c.u_m, c.v_m, 0, r, none, none,
                *no_tags):
            return None
        last[0], last[1] = at, r
        return r

    def lin(T_w_b: FloatArray, T_b_c: FloatArray | None = None
            ) -> tuple[FloatArray, FloatArray, FloatArray | None] | None:
        r = np.empty(2 * n)
        H = np.empty((2 * n, 6))
        Hc = np.empty((2 * n, 6)) if T_b_c is not None else none
        if kern(*args, T_w_b, T_bc0 if T_b_c is None else T_b_c, c.p_w, c.u_m, c.v_m,
                1 if T_b_c is None else 2, r, H, Hc, *no_tags):
            return None
        return r, H, None if T_b_c is None else Hc

    return error, lin


def _kernel_constants(c: _Corners) -> tuple[tuple[Any, ...], FloatArray]:
    """The compiled loop's leading arguments for the constants ``c`` (model, coefficients,
    focal lengths and centre, valid radius, 1 / sigma, Huber threshold) and the constant T_b_c."""
    args = (tag_kernel.MODEL_IDS[c.model], tag_kernel.coefficients(c.model, c.coeffs),
            np.array(c.f, dtype=np.float64), float(c.r2max), float(c.inv_s), float(c.huber_k))
    T_bc0 = np.eye(4)
    T_bc0[:3, :3] = c.R_bc
    T_bc0[:3, 3] = c.t_bc
    return args, T_bc0


_NONE = np.zeros((0, 0))  # an output the compiled loop does not write (read-only use)
# the compiled loop's tag arguments of a factor without tags estimated online
_NO_TAGS = (np.zeros(0, dtype=np.int64), np.zeros((0, 3)), np.zeros(0, dtype=np.int64), np.zeros((0, 4, 4)),
            np.zeros((0, 0, 0)))

TagsErrorFn = Callable[[FloatArray, FloatArray | None, FloatArray], FloatArray | None]
TagsLinFn = Callable[[FloatArray, FloatArray | None, FloatArray],
                     tuple[FloatArray, FloatArray, FloatArray | None, FloatArray] | None]


def fused_tags_pair(
    camera: PinholeCamera,
    uv: FloatArray,
    P_t: FloatArray,
    tag_slot: NDArray[np.int64],
    p_w_const: FloatArray,
    estimated_slots: list[int],
    T_b_c: FloatArray,
    sigma_px: float,
    huber_k: float,
) -> tuple[TagsErrorFn, TagsLinFn] | None:
    """:func:`fused_pair` for a factor with tags estimated online, on the compiled loop only (None
    where numba is not installed: the general path of :mod:`tagvio.estimator.tag_factor`).

    ``P_t`` (N, 3) the corners in their tags' frames, ``tag_slot`` (N,) their tags' slots,
    ``p_w_const`` (N, 3) the world points of the corners of tags of constant pose (rows of the
    estimated tags ignored), ``estimated_slots`` the slots of the estimated tags in the order of
    the ``T_w_t`` (M, 4, 4) given to ``error(T_w_b, T_b_c, T_w_t)`` and ``lin(T_w_b, T_b_c, T_w_t)``;
    ``lin`` also returns the tag Jacobians (M, 2N, 6), zero on the rows of the other tags' corners.
    ``error`` returns its last result again at the same arguments."""
    kern = tag_kernel.kernel()
    if kern is None:
        return None
    c = _Corners.make(camera, uv, p_w_const, T_b_c, sigma_px, huber_k)
    n = c.u_m.shape[0]
    m_tags = len(estimated_slots)
    n_slots = int(tag_slot.max()) + 1 if tag_slot.size else 0
    t_out = np.full(max(n_slots, max(estimated_slots, default=-1) + 1), -1, dtype=np.int64)
    for m, s in enumerate(estimated_slots):
        t_out[s] = m
    slot = np.ascontiguousarray(tag_slot, dtype=np.int64)
    P = np.ascontiguousarray(P_t, dtype=np.float64)
    args, T_bc0 = _kernel_constants(c)
    none = _NONE
    no_ht = _NO_TAGS[4]
    last: list[Any] = [None, None]

    def error(T_w_b: FloatArray, T_b_c: FloatArray | None, T_w_t: FloatArray) -> FloatArray | None:
        at = T_w_b.tobytes() + T_w_t.tobytes() + (b"" if T_b_c is None else T_b_c.tobytes())
        if at == last[0]:
            return last[1]  # type: ignore[no-any-return]
        r = np.empty(2 * n)
        if kern(*args, T_w_b, T_bc0 if T_b_c is None else T_b_c, c.p_w, c.u_m, c.v_m, 0, r, none, none,
                slot, P, t_out, T_w_t, no_ht):
            return None
        last[0], last[1] = at, r
        return r

    def lin(T_w_b: FloatArray, T_b_c: FloatArray | None, T_w_t: FloatArray
            ) -> tuple[FloatArray, FloatArray, FloatArray | None, FloatArray] | None:
        r = np.empty(2 * n)
        H = np.empty((2 * n, 6))
        Hc = np.empty((2 * n, 6)) if T_b_c is not None else none
        Ht = np.zeros((m_tags, 2 * n, 6))
        if kern(*args, T_w_b, T_bc0 if T_b_c is None else T_b_c, c.p_w, c.u_m, c.v_m,
                1 if T_b_c is None else 2, r, H, Hc, slot, P, t_out, T_w_t, Ht):
            return None
        return r, H, None if T_b_c is None else Hc, Ht

    return error, lin
