"""The fused tag corner factor's compiled loop (numba): residuals and Jacobians, one corner at a time.

The same numbers as :mod:`tagvio.estimator.tag_fast`'s array path (to round-off: tested to 1e-12
in tests/estimator/test_tag_kernel.py), which stays where numba is not installed: the rigid
transforms ``p_b = R_wb^T (p_w - t_wb)``, ``p_c = R_bc^T (p_b - t_bc)``; the models of
:mod:`tagvio.geometry.distortion` (``none``, ``radtan`` with ``k3``, ``equidistant``, with its
series at the centre); the whitened residual; the Huber scaling of the error (``sqrt(2 rho(e)) /
e``) or the IRLS weight of the linearization (``sqrt(k / e)``); the pose Jacobian
``J R_bc^T [[p_b]x, -I]``, the extrinsic one ``J [[p_c]x, -I]`` and, for tags estimated online,
the tag one ``J R_bc^T R_wb^T R_wt [-[P_t]x, I]`` (tested against the general path of
:mod:`tagvio.estimator.tag_factor`, which stays where numba is not installed). The array path spends most
of its time on the many small array operations of a factor of 100-150 corners (measured on 144
radtan corners, ``benchmarks/tag_factor_bench.py``: an error evaluation 69 -> 6.9 us, an error
and a linearization 166 -> 18 us). The compiled loop returns 1
(the caller takes the general path) where a corner is behind the camera or outside the distortion's
valid range, as the array path returns None.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import Any

import numpy as np

from tagvio.geometry.distortion import SMALL_R  # a constant of the compiled loop

__all__ = ["MODEL_IDS", "coefficients", "exposure", "kernel"]

#: the kernel's model numbers
MODEL_IDS = {"none": 0, "radtan": 1, "equidistant": 2}


def _corners(model: int, kc: Any, f: Any, r2max: float, inv_s: float, huber_k: float, T_wb: Any,
             T_bc: Any, p_w_const: Any, u_m: Any, v_m: Any, mode: int, r: Any, H: Any,
             Hc: Any, slot: Any, P_t: Any, t_out: Any, T_wt: Any,
             Ht: Any) -> int:  # pragma: no cover (compiled; tested against the array path)
    """``mode`` 0: the Huber-scaled residual into ``r`` (2N,); 1: the IRLS-weighted residual and
    pose Jacobian into ``r``, ``H`` (2N, 6); 2: also the extrinsic Jacobian into ``Hc`` (2N, 6).
    ``kc``: radtan ``(k1, k2, p1, p2, k3)``, equidistant ``(k1, k2, k3, k4, 0)``. Tags estimated
    online (``T_wt`` (M, 4, 4) their poses, M > 0): corner i of tag slot ``slot[i]`` belongs to
    estimated tag ``t_out[slot[i]]`` (-1: a tag of constant pose, its point in ``p_w_const``),
    its world point ``R_wt P_t[i] + t_wt``, and in modes 1 and 2 the tag Jacobian
    ``d r / d p_w R_wt [-[P_t]x, I]`` goes into ``Ht[t_out[slot[i]]]`` (M, 2N, 6; the caller zeroes
    the other tags' rows). Returns 0, or 1 where a corner needs the general path (nothing usable
    written then)."""
    n = p_w_const.shape[0]
    fx, fy, cx, cy = f[0], f[1], f[2], f[3]
    kk = huber_k * huber_k
    n_tags = T_wt.shape[0]
    p_w = p_w_const.copy() if n_tags > 0 else p_w_const
    if n_tags > 0:
        for i in range(n):
            m = t_out[slot[i]]
            if m >= 0:
                for j in range(3):
                    p_w[i, j] = (T_wt[m, j, 0] * P_t[i, 0] + T_wt[m, j, 1] * P_t[i, 1]
                                 + T_wt[m, j, 2] * P_t[i, 2] + T_wt[m, j, 3])
    for i in range(n):  # the array path's test first: every corner in front and in range
        d0 = p_w[i, 0] - T_wb[0, 3]
        d1 = p_w[i, 1] - T_wb[1, 3]
        d2 = p_w[i, 2] - T_wb[2, 3]
        b0 = d0 * T_wb[0, 0] + d1 * T_wb[1, 0] + d2 * T_wb[2, 0] - T_bc[0, 3]
        b1 = d0 * T_wb[0, 1] + d1 * T_wb[1, 1] + d2 * T_wb[2, 1] - T_bc[1, 3]
        b2 = d0 * T_wb[0, 2] + d1 * T_wb[1, 2] + d2 * T_wb[2, 2] - T_bc[2, 3]
        z = b0 * T_bc[0, 2] + b1 * T_bc[1, 2] + b2 * T_bc[2, 2]
        if z <= 1e-6:
            return 1
        if r2max < math.inf:
            x = (b0 * T_bc[0, 0] + b1 * T_bc[1, 0] + b2 * T_bc[2, 0]) / z
            y = (b0 * T_bc[0, 1] + b1 * T_bc[1, 1] + b2 * T_bc[2, 1]) / z
            if x * x + y * y >= r2max:
                return 1
    for i in range(n):
        d0 = p_w[i, 0] - T_wb[0, 3]
        d1 = p_w[i, 1] - T_wb[1, 3]
        d2 = p_w[i, 2] - T_wb[2, 3]
        pb0 = d0 * T_wb[0, 0] + d1 * T_wb[1, 0] + d2 * T_wb[2, 0]
        pb1 = d0 * T_wb[0, 1] + d1 * T_wb[1, 1] + d2 * T_wb[2, 1]
        pb2 = d0 * T_wb[0, 2] + d1 * T_wb[1, 2] + d2 * T_wb[2, 2]
        b0 = pb0 - T_bc[0, 3]
        b1 = pb1 - T_bc[1, 3]
        b2 = pb2 - T_bc[2, 3]
        pc0 = b0 * T_bc[0, 0] + b1 * T_bc[1, 0] + b2 * T_bc[2, 0]
        pc1 = b0 * T_bc[0, 1] + b1 * T_bc[1, 1] + b2 * T_bc[2, 1]
        pc2 = b0 * T_bc[0, 2] + b1 * T_bc[1, 2] + b2 * T_bc[2, 2]
        iz = 1.0 / pc2
        x = pc0 * iz
        y = pc1 * iz
        j00 = 1.0
        j01 = 0.0
        j11 = 1.0
        if model == 1:
            r2 = x * x + y * y
            radial = 1.0 + r2 * (kc[0] + r2 * (kc[1] + r2 * kc[4]))
            xy = x * y
            xd = x * radial + 2.0 * kc[2] * xy + kc[3] * (r2 + 2.0 * x * x)
            yd = y * radial + kc[2] * (r2 + 2.0 * y * y) + 2.0 * kc[3] * xy
            if mode > 0:
                drad = kc[0] + r2 * (2.0 * kc[1] + 3.0 * kc[4] * r2)
                j00 = radial + 2.0 * x * x * drad + 2.0 * kc[2] * y + 6.0 * kc[3] * x
                j01 = 2.0 * xy * drad + 2.0 * kc[2] * x + 2.0 * kc[3] * y
                j11 = radial + 2.0 * y * y * drad + 6.0 * kc[2] * y + 2.0 * kc[3] * x
        elif model == 2:
            rr = math.hypot(x, y)
            th = math.atan(rr)
            t2 = th * th
            small = rr < SMALL_R
            rs = 1.0 if small else rr
            th_d = th * (1.0 + t2 * (kc[0] + t2 * (kc[1] + t2 * (kc[2] + t2 * kc[3]))))
            scale = 1.0 if small else th_d / rs
            xd = scale * x
            yd = scale * y
            if mode > 0:
                if small:
                    dsr = 2.0 * (kc[0] - 1.0 / 3.0)
                else:
                    dd = 1.0 + t2 * (3.0 * kc[0] + t2 * (5.0 * kc[1] + t2 * (7.0 * kc[2] + t2 * 9.0 * kc[3])))
                    dsr = (dd / (1.0 + rs * rs) * rs - scale * rs) / (rs * rs * rs)
                j00 = scale + dsr * x * x
                j01 = dsr * x * y
                j11 = scale + dsr * y * y
        else:
            xd = x
            yd = y
        r0 = (fx * xd + cx - u_m[i]) * inv_s
        r1 = (fy * yd + cy - v_m[i]) * inv_s
        e2 = r0 * r0 + r1 * r1
        if mode == 0:
            if e2 > kk:
                qk = huber_k / math.sqrt(e2)
                s = math.sqrt(max(2.0 * qk - qk * qk, 0.0))
                r0 *= s
                r1 *= s
            r[2 * i] = r0
            r[2 * i + 1] = r1
            continue
        sw = math.sqrt(huber_k / math.sqrt(e2)) if e2 > kk else 1.0
        r[2 * i] = r0 * sw
        r[2 * i + 1] = r1 * sw
        a = fx * inv_s * iz * sw
        b = fy * inv_s * iz * sw
        # d r / d p_c (whitened, weighted)
        P00 = a * j00
        P01 = a * j01
        P02 = -a * (j00 * x + j01 * y)
        P10 = b * j01
        P11 = b * j11
        P12 = -b * (j01 * x + j11 * y)
        for row in range(2):
            q0 = P00 if row == 0 else P10
            q1 = P01 if row == 0 else P11
            q2 = P02 if row == 0 else P12
            # d r / d p_b = P R_bc^T
            a0 = q0 * T_bc[0, 0] + q1 * T_bc[0, 1] + q2 * T_bc[0, 2]
            a1 = q0 * T_bc[1, 0] + q1 * T_bc[1, 1] + q2 * T_bc[1, 2]
            a2 = q0 * T_bc[2, 0] + q1 * T_bc[2, 1] + q2 * T_bc[2, 2]
            k = 2 * i + row
            H[k, 0] = a1 * pb2 - a2 * pb1
            H[k, 1] = a2 * pb0 - a0 * pb2
            H[k, 2] = a0 * pb1 - a1 * pb0
            H[k, 3] = -a0
            H[k, 4] = -a1
            H[k, 5] = -a2
            if mode == 2:
                Hc[k, 0] = q1 * pc2 - q2 * pc1
                Hc[k, 1] = q2 * pc0 - q0 * pc2
                Hc[k, 2] = q0 * pc1 - q1 * pc0
                Hc[k, 3] = -q0
                Hc[k, 4] = -q1
                Hc[k, 5] = -q2
            if n_tags > 0:
                m = t_out[slot[i]]
                if m >= 0:
                    # d r / d p_w = (d r / d p_b) R_wb^T, then times R_wt
                    w0 = a0 * T_wb[0, 0] + a1 * T_wb[0, 1] + a2 * T_wb[0, 2]
                    w1 = a0 * T_wb[1, 0] + a1 * T_wb[1, 1] + a2 * T_wb[1, 2]
                    w2 = a0 * T_wb[2, 0] + a1 * T_wb[2, 1] + a2 * T_wb[2, 2]
                    c0 = w0 * T_wt[m, 0, 0] + w1 * T_wt[m, 1, 0] + w2 * T_wt[m, 2, 0]
                    c1 = w0 * T_wt[m, 0, 1] + w1 * T_wt[m, 1, 1] + w2 * T_wt[m, 2, 1]
                    c2 = w0 * T_wt[m, 0, 2] + w1 * T_wt[m, 1, 2] + w2 * T_wt[m, 2, 2]
                    Ht[m, k, 0] = c2 * P_t[i, 1] - c1 * P_t[i, 2]
                    Ht[m, k, 1] = c0 * P_t[i, 2] - c2 * P_t[i, 0]
                    Ht[m, k, 2] = c1 * P_t[i, 0] - c0 * P_t[i, 1]
                    Ht[m, k, 3] = c0
                    Ht[m, k, 4] = c1
                    Ht[m, k, 5] = c2
    return 0


def _exposure(T_wb: Any, v_w: Any, omega_b: Any, t_d: float, T_e: Any) -> None:  # pragma: no cover
    """The exposure pose ``T_e = T_wb Exp(t_d [omega_b, R_wb^T v_w])`` into ``T_e`` (4, 4): gtsam's
    ``Pose3.Expmap`` (rotation by Rodrigues, translation by the left Jacobian of SO(3); the
    series below 1e-4 rad), tested equal to it to 1e-15."""
    w0, w1, w2 = t_d * omega_b[0], t_d * omega_b[1], t_d * omega_b[2]
    u0 = t_d * (T_wb[0, 0] * v_w[0] + T_wb[1, 0] * v_w[1] + T_wb[2, 0] * v_w[2])
    u1 = t_d * (T_wb[0, 1] * v_w[0] + T_wb[1, 1] * v_w[1] + T_wb[2, 1] * v_w[2])
    u2 = t_d * (T_wb[0, 2] * v_w[0] + T_wb[1, 2] * v_w[1] + T_wb[2, 2] * v_w[2])
    th2 = w0 * w0 + w1 * w1 + w2 * w2
    if th2 < 1e-8:
        A = 1.0 - th2 / 6.0
        B = 0.5 - th2 / 24.0
        C = 1.0 / 6.0 - th2 / 120.0
    else:
        th = math.sqrt(th2)
        A = math.sin(th) / th
        B = (1.0 - math.cos(th)) / th2
        C = (1.0 - A) / th2
    W = np.empty((3, 3))
    W[0, 0], W[0, 1], W[0, 2] = 0.0, -w2, w1
    W[1, 0], W[1, 1], W[1, 2] = w2, 0.0, -w0
    W[2, 0], W[2, 1], W[2, 2] = -w1, w0, 0.0
    w = (w0, w1, w2)
    R = np.empty((3, 3))
    V = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            W2 = w[i] * w[j] - (th2 if i == j else 0.0)
            eye = 1.0 if i == j else 0.0
            R[i, j] = eye + A * W[i, j] + B * W2
            V[i, j] = eye + B * W[i, j] + C * W2
    t = np.empty(3)  # the translation of Exp(xi): V u
    for i in range(3):
        t[i] = V[i, 0] * u0 + V[i, 1] * u1 + V[i, 2] * u2
    for i in range(3):
        for j in range(3):
            T_e[i, j] = T_wb[i, 0] * R[0, j] + T_wb[i, 1] * R[1, j] + T_wb[i, 2] * R[2, j]
        T_e[i, 3] = T_wb[i, 0] * t[0] + T_wb[i, 1] * t[1] + T_wb[i, 2] * t[2] + T_wb[i, 3]
    T_e[3, 0], T_e[3, 1], T_e[3, 2], T_e[3, 3] = 0.0, 0.0, 0.0, 1.0


_EXPOSURE_SIGNATURE = "void(float64[:, :], float64[:], float64[:], float64, float64[:, :])"


@functools.cache
def exposure() -> Callable[..., None] | None:
    """The compiled exposure pose, or None where numba is not installed; made once."""
    try:
        from numba import njit
    except ImportError:
        return None
    fn: Callable[..., None] = njit(_EXPOSURE_SIGNATURE, cache=True, nogil=True)(_exposure)
    return fn


_SIGNATURE = (
    "int64(int64, float64[:], float64[:], float64, float64, float64, float64[:, :], float64[:, :], "
    "float64[:, :], float64[:], float64[:], int64, float64[:], float64[:, :], float64[:, :], int64[:], "
    "float64[:, :], int64[:], float64[:, :, :], float64[:, :, :])"
)


@functools.cache
def kernel() -> Callable[..., int] | None:
    """The compiled loop, or None where numba is not installed (the array path); made once."""
    try:
        from numba import njit
    except ImportError:  # the array path
        return None
    fn: Callable[..., int] = njit(_SIGNATURE, cache=True, nogil=True)(_corners)
    return fn


def coefficients(model: str, coeffs: tuple[float, ...]) -> np.ndarray:
    """The kernel's five coefficients of a camera model (:data:`MODEL_IDS`' order)."""
    out = np.zeros(5)
    if model == "radtan":
        out[:4] = coeffs[:4]
        out[4] = coeffs[4] if len(coeffs) == 5 else 0.0
    elif model == "equidistant":
        out[:4] = coeffs
    return out
