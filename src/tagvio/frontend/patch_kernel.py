"""The compiled Gauss-Newton loop of the reference-patch refinement (numba), one track at a time.

The same algorithm as :meth:`tagvio.frontend.patches.ReferencePatches._align`'s numpy path (the
inverse compositional affine + gain/bias alignment, its stopping rule and its ``border`` /
``diverged`` verdicts inside the loop), with two differences in the numbers: the patch is sampled
by exact bilinear interpolation in float64 (``cv2.remap`` quantizes the sample positions to
1/32 px), and the sums run in a fixed order per track. Refined pixels agree with the numpy path
to ~0.02 px (tested; docs/frontend.md). ``kernel()`` is None where numba is not installed: the
refinement then takes the numpy path (``PatchConfig.compiled`` chooses too).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import Any

import numpy as np

__all__ = ["kernel"]


def _align(img: Any, tmpl: Any, tx: Any, ty: Any, Hinv: Any, A: Any, gb: Any, t: Any, xs: Any,
           ys: Any, r: float, max_it: int, eps: float) -> tuple[Any, Any]:  # pragma: no cover (compiled)
    """For each track k: ``A[k]``, ``t[k]``, ``gb[k]`` updated in place where it ends ``ok`` (0);
    returns the status (K,) (0 ok, 1 border, 2 diverged) and each ok track's last sampled patch
    (K, P) (for the ZNCC)."""
    K, P = tmpl.shape
    h, w = img.shape
    status = np.zeros(K, np.int8)
    last = np.zeros((K, P), np.float32)
    warped = np.empty(P, np.float64)
    r8 = np.empty(8)
    d = np.empty(8)
    for k in range(K):
        a00, a01, a10, a11 = A[k, 0, 0], A[k, 0, 1], A[k, 1, 0], A[k, 1, 1]
        t0, t1 = t[k, 0], t[k, 1]
        g, b = gb[k, 0], gb[k, 1]
        for it in range(max_it):
            ru = r * (abs(a00) + abs(a01))  # the farthest sample from the centre along u, v
            rv = r * (abs(a10) + abs(a11))
            if not ((t0 - ru >= 0) and (t1 - rv >= 0) and (t0 + ru <= w - 1) and (t1 + rv <= h - 1)):
                status[k] = 1
                break
            for p in range(P):
                u = a00 * xs[p] + a01 * ys[p] + t0
                v = a10 * xs[p] + a11 * ys[p] + t1
                iu = min(int(u), w - 2)  # u, v >= 0 inside the image: int() is floor()
                iv = min(int(v), h - 2)
                fu = u - iu
                fv = v - iv
                top = img[iv, iu] * (1.0 - fu) + img[iv, iu + 1] * fu
                bot = img[iv + 1, iu] * (1.0 - fu) + img[iv + 1, iu + 1] * fu
                warped[p] = top * (1.0 - fv) + bot * fv
            for q in range(8):
                r8[q] = 0.0
            for p in range(P):  # steepest-descent images times the error, summed
                e = warped[p] - g * tmpl[k, p] - b
                ex = tx[k, p] * e
                ey = ty[k, p] * e
                r8[0] += ex * xs[p]
                r8[1] += ey * xs[p]
                r8[2] += ex * ys[p]
                r8[3] += ey * ys[p]
                r8[4] += ex
                r8[5] += ey
                r8[6] += tmpl[k, p] * e
                r8[7] += e
            finite = True
            for q in range(8):
                s = 0.0
                for j in range(8):
                    s += Hinv[k, q, j] * r8[j]
                d[q] = s
                finite = finite and math.isfinite(s)
            for q in range(6):  # the gain scales the geometric columns of the Jacobian
                d[q] /= g
            det = (1.0 + d[0]) * (1.0 + d[3]) - d[1] * d[2]
            if not finite or not abs(det) > 1e-6:
                status[k] = 2
                break
            # inverse composition W <- W o W(d)^-1
            i00, i01 = (1.0 + d[3]) / det, -d[2] / det
            i10, i11 = -d[1] / det, (1.0 + d[0]) / det
            n00, n01 = a00 * i00 + a01 * i10, a00 * i01 + a01 * i11
            n10, n11 = a10 * i00 + a11 * i10, a10 * i01 + a11 * i11
            m0 = n00 * d[4] + n01 * d[5]
            m1 = n10 * d[4] + n11 * d[5]
            c0 = max(abs((n00 - a00) * r + (n01 - a01) * r), abs((n00 - a00) * r - (n01 - a01) * r))
            c1 = max(abs((n10 - a10) * r + (n11 - a11) * r), abs((n10 - a10) * r - (n11 - a11) * r))
            a00, a01, a10, a11 = n00, n01, n10, n11
            t0 -= m0
            t1 -= m1
            g += d[6]
            b += d[7]
            if math.hypot(abs(m0) + c0, abs(m1) + c1) < eps or it == max_it - 1:
                if not math.hypot(m0, m1) <= eps:  # the pixel still moved: no convergence
                    status[k] = 2
                for p in range(P):
                    last[k, p] = warped[p]
                break
        if status[k] == 0:
            A[k, 0, 0], A[k, 0, 1], A[k, 1, 0], A[k, 1, 1] = a00, a01, a10, a11
            t[k, 0], t[k, 1] = t0, t1
            gb[k, 0], gb[k, 1] = g, b
    return status, last


# compiled (or loaded from numba's cache) by the first ReferencePatches made with ``compiled`` on
# (the visual frontend, built when the matching process starts), not at the first frame and not
# in runs without map points (importing numba costs ~0.5-1 s)
_SIGNATURE = ("Tuple((int8[::1], float32[:, ::1]))(float32[:, ::1], float32[:, ::1], float32[:, ::1], "
              "float32[:, ::1], float64[:, :, ::1], float64[:, :, ::1], float64[:, ::1], float64[:, ::1], "
              "float64[::1], float64[::1], float64, int64, float64)")


@functools.cache
def kernel() -> Callable[..., tuple[Any, Any]] | None:
    """The compiled loop, or None where numba is not installed (the numpy path); made once."""
    try:
        from numba import njit
    except ImportError:  # the numpy path
        return None
    fn: Callable[..., tuple[Any, Any]] = njit(_SIGNATURE, cache=True, nogil=True)(_align)
    return fn
