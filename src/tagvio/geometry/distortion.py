"""The distortion models on normalized image coordinates: the one implementation of each model.

Every projection of tagvio goes through these functions: :class:`~tagvio.geometry.camera.PinholeCamera`
(the simulator, the frontend, the reprojection statistics, the landmark gate and conditioning) and
the fused tag corner factor (:mod:`tagvio.estimator.tag_fast`). They work on coordinate arrays
``x, y`` (N,) and return arrays, so a caller on the hot path pays no (N, 2, 2) allocation.

``x, y``: undistorted normalized coordinates ``(X/Z, Y/Z)``; ``xd, yd``: distorted normalized
coordinates (pixels are ``u = fx xd + cx``, ``v = fy yd + cy``). Models (OpenCV's):

- ``none``: ``xd = x``.
- ``radtan`` ``(k1, k2, p1, p2, k3)`` (``k3 = 0`` for four coefficients), ``r2 = x^2 + y^2``:
  ``xd = x (1 + k1 r2 + k2 r2^2 + k3 r2^3) + 2 p1 x y + p2 (r2 + 2 x^2)``,
  ``yd = y (1 + ...) + p1 (r2 + 2 y^2) + 2 p2 x y``.
- ``equidistant`` ``(k1, k2, k3, k4)``: ``theta = atan(r)``,
  ``theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)``, ``xd = x theta_d / r``.

The Jacobian ``d (xd, yd) / d (x, y)`` of all three models is symmetric: :func:`distort_jac`
returns its entries ``j00, j01 (= j10), j11``. :func:`coeff_jacobian` is
``d (xd, yd) / d coefficients`` (N, 2, n) in the order of the coefficients.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "SMALL_R",
    "Parts",
    "coeff_jacobian",
    "distort",
    "distort_jac",
    "distort_jacobian",
    "distort_parts",
    "radtan5",
    "smallest_positive_root",
]

FloatArray = NDArray[np.float64]
Coeffs = tuple[float, ...]
Parts = tuple[Any, ...]  # an evaluation's intermediates (distort_parts)

SMALL_R = 1e-8  # equidistant: below this radius the model is the identity to machine precision


def radtan5(coeffs: Coeffs) -> tuple[float, float, float, float, float]:
    """``(k1, k2, p1, p2, k3)`` of radtan coefficients of 4 or 5 entries."""
    k3 = coeffs[4] if len(coeffs) == 5 else 0.0
    return coeffs[0], coeffs[1], coeffs[2], coeffs[3], k3


def distort(
    model: str, coeffs: Coeffs, x: FloatArray, y: FloatArray, r2: FloatArray | None = None
) -> tuple[FloatArray, FloatArray]:
    """Distorted normalized coordinates ``(xd, yd)`` of ``(x, y)`` (for ``none``, ``x`` and ``y``
    themselves: do not write into them). ``r2``: ``x^2 + y^2`` when the caller has it."""
    xd, yd, _ = distort_parts(model, coeffs, x, y, r2)
    return xd, yd


def distort_parts(
    model: str, coeffs: Coeffs, x: FloatArray, y: FloatArray, r2: FloatArray | None = None
) -> tuple[FloatArray, FloatArray, Parts]:
    """:func:`distort` and the intermediates :func:`distort_jacobian` reuses at the same point
    (``parts``: an evaluation's radial terms; the optimizer linearizes where it has just
    evaluated the error)."""
    if model == "radtan":
        k1, k2, p1, p2, k3 = radtan5(coeffs)
        if r2 is None:
            r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xy = x * y
        xd = x * radial + 2.0 * p1 * xy + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * xy
        return xd, yd, (r2, radial, xy)
    if model == "equidistant":
        parts = _equidistant_scale(coeffs, x, y)
        return parts[0] * x, parts[0] * y, parts
    return x, y, ()  # none: the inputs themselves


def distort_jac(
    model: str, coeffs: Coeffs, x: FloatArray, y: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """``(xd, yd, j00, j01, j11)``: the distorted coordinates and the entries of the symmetric
    Jacobian ``d (xd, yd) / d (x, y) = [[j00, j01], [j01, j11]]``."""
    xd, yd, parts = distort_parts(model, coeffs, x, y)
    return (xd, yd, *distort_jacobian(model, coeffs, x, y, parts))


def distort_jacobian(
    model: str, coeffs: Coeffs, x: FloatArray, y: FloatArray, parts: Parts | None = None
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``(j00, j01, j11)``, the entries of ``d (xd, yd) / d (x, y) = [[j00, j01], [j01, j11]]``
    (for ``none``: ones, zeros, ones). ``parts``: :func:`distort_parts`' at the same point."""
    if model == "radtan":
        k1, k2, p1, p2, k3 = radtan5(coeffs)
        if parts is None:
            parts = distort_parts(model, coeffs, x, y)[2]
        r2, radial, xy = parts
        drad = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)  # d radial / d r2
        j00 = radial + 2.0 * x * x * drad + 2.0 * p1 * y + 6.0 * p2 * x
        j01 = 2.0 * xy * drad + 2.0 * p1 * x + 2.0 * p2 * y
        j11 = radial + 2.0 * y * y * drad + 6.0 * p1 * y + 2.0 * p2 * x
        return j00, j01, j11
    if model == "equidistant":
        k1, k2, k3, k4 = coeffs
        scale, th, rs, small = parts if parts is not None else _equidistant_scale(coeffs, x, y)
        t2 = th * th
        dthd_dth = 1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + t2 * (7.0 * k3 + t2 * 9.0 * k4)))
        # (d scale / d r) / r, the rank-one part of the Jacobian; its series at r -> 0
        ds_over_r = np.where(
            small, 2.0 * (k1 - 1.0 / 3.0), (dthd_dth / (1.0 + rs * rs) * rs - scale * rs) / (rs * rs * rs)
        )
        return scale + ds_over_r * x * x, ds_over_r * x * y, scale + ds_over_r * y * y
    n = x.shape[0]
    return np.ones(n), np.zeros(n), np.ones(n)


def _equidistant_scale(
    coeffs: Coeffs, x: FloatArray, y: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, NDArray[np.bool_]]:
    """``theta_d / r`` (1 at the centre), ``theta``, the radius (1 where small) and ``r < 1e-8``."""
    k1, k2, k3, k4 = coeffs
    r = np.hypot(x, y)
    th = np.arctan(r)
    t2 = th * th
    th_d = th * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
    small = r < SMALL_R
    rs = np.where(small, 1.0, r)
    return np.where(small, 1.0, th_d / rs), th, rs, small


def coeff_jacobian(model: str, coeffs: Coeffs, x: FloatArray, y: FloatArray) -> FloatArray:
    """``d (xd, yd) / d coefficients`` (N, 2, len(coeffs)), columns in the coefficients' order
    (radtan ``k1, k2, p1, p2[, k3]``; equidistant ``k1..k4``; none: no columns)."""
    n = x.shape[0]
    out = np.zeros((n, 2, len(coeffs)))
    if model == "radtan":
        r2 = x * x + y * y
        xy2 = 2.0 * x * y
        out[:, 0, 0], out[:, 1, 0] = x * r2, y * r2
        out[:, 0, 1], out[:, 1, 1] = x * r2 * r2, y * r2 * r2
        out[:, 0, 2], out[:, 1, 2] = xy2, r2 + 2.0 * y * y
        out[:, 0, 3], out[:, 1, 3] = r2 + 2.0 * x * x, xy2
        if len(coeffs) == 5:
            r6 = r2 * r2 * r2
            out[:, 0, 4], out[:, 1, 4] = x * r6, y * r6
    elif model == "equidistant":
        r = np.hypot(x, y)
        th = np.arctan(r)
        small = r < SMALL_R
        th_over_r = np.where(small, 1.0, th / np.where(small, 1.0, r))  # d theta_d/d k_i = theta^(2i+1)
        t2 = th * th
        p = th_over_r * t2
        for i in range(4):
            out[:, 0, i], out[:, 1, i] = p * x, p * y
            p = p * t2
    return out


def smallest_positive_root(coeffs_low_to_high: list[float]) -> float:
    """Smallest positive real root of a polynomial given low-to-high coefficients (inf if none)."""
    c = np.asarray(coeffs_low_to_high, dtype=np.float64)
    # negligible leading coefficients only put roots at astronomically large radii: drop them
    scale = float(np.abs(c).max())
    while c.size > 1 and abs(c[-1]) <= 1e-12 * scale:
        c = c[:-1]
    if c.size <= 1:
        return math.inf
    roots = np.roots(c[::-1])
    real = roots[np.abs(roots.imag) <= 1e-9 * np.maximum(1.0, np.abs(roots.real))].real
    pos = real[real > 0.0]
    return float(pos.min()) if pos.size else math.inf
