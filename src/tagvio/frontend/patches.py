"""Track refinement against reference patches: affine, photometric, inverse compositional.

Frame-to-frame KLT accumulates its small per-frame errors (about 0.03-0.04 px each) and the
patch's deformation into a slide along the texture: on the simulator's ``default`` scene a
track's pixel is a median 0.27 px from the true projection of its scene point after 10-19
frames and 0.7-0.8 px after 40-159 frames (docs/frontend.md). Here each track keeps the patch
around the pixel where it was created (or last re-anchored) in that image, its *reference*, and
after the frame-to-frame KLT its position is refined by aligning the
reference patch with the current image under an affine warp and an affine intensity model
(Shi and Tomasi, "Good features to track", 1994, monitored features against their first
appearance the same way; Baker and Matthews, "Lucas-Kanade 20 years on", for the inverse
compositional form used here)::

    I(A x + t) = g T(x) + b      for the offsets x of the reference patch T (centre at x = 0)

``t`` is the track's pixel: the image of the reference point, so the error does not accumulate.
``A`` (2x2) carries the patch's deformation from frame to frame (its initial value is the
previous frame's), ``g``/``b`` the exposure change. Gauss-Newton in the inverse compositional
form: the Jacobian depends on the reference patch only (the gain scales its geometric columns:
``H(g) = D H(1) D``, ``D = diag(g, .., g, 1, 1)``), so the inverse normal matrix at unit gain is
computed once per reference; each iteration samples the current image once per patch pixel
(``cv2.remap``, all tracks at once) and applies one 8x8 matrix per track.

Verdicts per track (``RefineResult.status``): ``ok``; ``border`` (the warped patch leaves the
image); ``diverged`` (no convergence: the pixel still moved by more than ``epsilon_px`` in the
last iteration; or the refined pixel lies farther than ``max_shift_px`` from the KLT pixel, or
the warp degenerates); ``zncc`` (zero-mean normalized cross-correlation with the
reference below ``min_zncc``: the point is occluded or is not the same surface point any more).
A track whose deformation or appearance has changed much (singular values of ``A`` outside
``1/max_scale_change .. max_scale_change``, or ZNCC below ``reanchor_zncc``) is re-anchored: its
reference becomes the patch at its refined pixel in the current image.

Pixels: raw image coordinates, OpenCV convention (pixel centres at integers), as ``cv2.remap``
and the KLT use them.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from tagvio.errors import GeometryError
from tagvio.frontend import patch_kernel
from tagvio.frontend.visual_config import PatchConfig

__all__ = ["PatchConfig", "ReferencePatches", "RefineResult", "as_float_image"]

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]

STATUS_OK, STATUS_BORDER, STATUS_DIVERGED, STATUS_ZNCC = 0, 1, 2, 3
STATUS_NAMES = ("ok", "border", "diverged", "zncc")


@dataclass(frozen=True)
class RefineResult:
    """``uv`` (N, 2) refined pixels (NaN where not ok), ``ok`` (N,), ``status`` (N,) int8 codes of
    ``STATUS_NAMES``, ``zncc`` (N,), ``shift_px`` (N,) distance from the KLT pixel, ``reanchor``
    (N,) tracks to re-anchor (ok ones only), ``counts`` by verdict (``refine_<status>``) of the
    tracks given with a finite pixel, and ``reanchored``."""

    uv: F64
    ok: NDArray[np.bool_]
    status: NDArray[np.int8]
    zncc: F64
    shift_px: F64
    reanchor: NDArray[np.bool_]
    counts: Mapping[str, int]


class ReferencePatches:
    """Reference patches of a set of tracks, in the order of the caller's track arrays.

    The caller keeps this object aligned with its tracks: :meth:`append` for new tracks,
    :meth:`select` with the same mask as its own arrays, :meth:`reanchor` where :meth:`refine`
    says so.
    """

    def __init__(self, config: PatchConfig | None = None) -> None:
        self.config = config or PatchConfig()
        # the compiled loop, made here (the frontend's start), not at the first frame
        self._kernel = patch_kernel.kernel() if self.config.compiled else None
        r = self.config.radius_px
        g = np.arange(-r, r + 1, dtype=np.float64)
        xx, yy = np.meshgrid(g, g)
        self._x = xx.ravel()  # (P,) offsets of the patch pixels
        self._y = yy.ravel()
        self._g32 = g.astype(np.float32)
        self._gx = np.arange(-r - 1, r + 2, dtype=np.float32)  # with a 1 px border for gradients
        self._n = 0
        p = self._x.size
        self._tmpl = np.zeros((0, p), np.float32)  # reference intensities
        self._tx = np.zeros((0, p), np.float32)  # reference gradients
        self._ty = np.zeros((0, p), np.float32)
        self._xy = np.stack([self._x, self._y], axis=1).astype(np.float32)  # (P, 2)
        self._Hinv = np.zeros((0, 8, 8))  # inverse normal matrices at unit gain (see _Refs.build)
        self._A = np.zeros((0, 2, 2))  # current affine part of the warp
        self._gb = np.zeros((0, 2))  # current gain, bias
        self._textured = np.zeros(0, dtype=bool)

    def __len__(self) -> int:
        return self._n

    # ------------------------------------------------------------------ bookkeeping

    def append(self, img: NDArray[np.uint8] | F32, uv: ArrayLike) -> None:
        """References for new tracks at pixels ``uv`` (M, 2) of ``img``, appended at the end."""
        new = _Refs.build(self, img, np.asarray(uv, dtype=np.float64).reshape(-1, 2))
        self._tmpl = np.r_[self._tmpl, new.tmpl]
        self._tx, self._ty = np.r_[self._tx, new.tx], np.r_[self._ty, new.ty]
        self._Hinv = np.r_[self._Hinv, new.Hinv]
        self._A = np.r_[self._A, np.tile(np.eye(2), (new.n, 1, 1))]
        self._gb = np.r_[self._gb, np.tile([1.0, 0.0], (new.n, 1))]
        self._textured = np.r_[self._textured, new.textured]
        self._n += new.n

    def select(self, mask: ArrayLike) -> None:
        """Keep the tracks of the boolean ``mask`` (N,) (or of an index array), in that order."""
        m = np.asarray(mask)
        if m.dtype == bool and m.shape == (self._n,) and m.all():
            return
        self._tmpl, self._tx, self._ty = self._tmpl[m], self._tx[m], self._ty[m]
        self._Hinv = self._Hinv[m]
        self._A, self._gb, self._textured = self._A[m], self._gb[m], self._textured[m]
        self._n = int(self._A.shape[0])

    def reanchor(self, img: NDArray[np.uint8] | F32, uv: ArrayLike, mask: ArrayLike) -> None:
        """New references at pixels ``uv`` (N, 2) of ``img`` for the tracks of ``mask`` (N,)."""
        m = np.asarray(mask, dtype=bool)
        if not m.any():
            return
        new = _Refs.build(self, img, np.asarray(uv, dtype=np.float64).reshape(-1, 2)[m])
        self._tmpl[m], self._tx[m], self._ty[m] = new.tmpl, new.tx, new.ty
        self._Hinv[m] = new.Hinv
        self._A[m] = np.eye(2)
        self._gb[m] = [1.0, 0.0]
        self._textured[m] = new.textured

    # ------------------------------------------------------------------ refinement

    def refine(self, img: NDArray[np.uint8] | F32, uv_klt: ArrayLike) -> RefineResult:
        """Align every reference with ``img`` starting at the KLT pixels ``uv_klt`` (N, 2) (rows
        with NaN are not refined and come back not ok, status ``diverged``, not counted).

        Images are grayscale (H, W), uint8 or float32 with the same 0..255 intensities (a caller
        that also re-anchors or appends on the same image converts it once with
        :func:`as_float_image`)."""
        cfg = self.config
        start = np.asarray(uv_klt, dtype=np.float64).reshape(-1, 2)
        if start.shape[0] != self._n:
            raise GeometryError(f"ReferencePatches.refine: {start.shape[0]} pixels for {self._n} references")
        n = self._n
        status = np.full(n, STATUS_OK, dtype=np.int8)
        zncc = np.full(n, np.nan)
        finite = np.all(np.isfinite(start), axis=1)
        status[~finite] = STATUS_DIVERGED
        act = finite & self._textured  # refined; untextured references keep the KLT pixel
        idx = np.flatnonzero(act)
        uv = start.copy()
        reanchor = np.zeros(n, dtype=bool)
        if idx.size:
            st, zn, A, t, gb = self._align(as_float_image(img), idx, start[idx])
            status[idx], zncc[idx], uv[idx] = st, zn, t
            good = st == STATUS_OK
            self._A[idx[good]], self._gb[idx[good]] = A[good], gb[good]
            smax, smin = _sv2(A)
            deformed = (smax > cfg.max_scale_change) | (smin < 1.0 / cfg.max_scale_change)
            reanchor[idx] = good & (deformed | (zn < cfg.reanchor_zncc))
        shift = np.where(act, np.linalg.norm(uv - start, axis=1), 0.0)
        uv[status != STATUS_OK] = np.nan
        return _result(uv, status, zncc, shift, reanchor, finite)

    def _align(
        self, imgf: F32, idx: NDArray[np.intp], start: F64
    ) -> tuple[NDArray[np.int8], F64, F64, F64, F64]:
        """Gauss-Newton for the references ``idx`` from the pixels ``start`` (K, 2): status, ZNCC,
        affine (K, 2, 2), pixel (K, 2), gain/bias (K, 2). The ZNCC is the one of the last
        evaluated warp (before the last step, which moved the pixel by less than ``epsilon_px``)."""
        cfg = self.config
        h, w = imgf.shape[:2]
        k = idx.size
        if k == self._n:  # every track (the common case): no copies of the references
            tmpl, tx, ty, Hinv = self._tmpl, self._tx, self._ty, self._Hinv
        else:
            tmpl, tx, ty, Hinv = self._tmpl[idx], self._tx[idx], self._ty[idx], self._Hinv[idx]
        A, gb = self._A[idx].copy(), self._gb[idx].copy()
        t = start.copy()
        if self._kernel is not None:  # the same loop, compiled (patch_kernel; made when compiled is on)
            c = np.ascontiguousarray
            status, last = self._kernel(c(imgf), c(tmpl), c(tx), c(ty), c(Hinv), A, gb, t,
                                        self._x, self._y, float(cfg.radius_px),
                                        int(cfg.max_iterations), float(cfg.epsilon_px))
        else:
            status, last = self._iterate(imgf, tmpl, tx, ty, Hinv, A, gb, t)
        return self._verdicts(status, last, tmpl, A, t, gb, start, w, h)

    def _iterate(self, imgf: F32, tmpl: F32, tx: F32, ty: F32, Hinv: F64, A: F64, gb: F64,
                 t: F64) -> tuple[NDArray[np.int8], F32]:
        """The Gauss-Newton iterations of all tracks at once (numpy): ``A``, ``t``, ``gb`` updated
        in place; the status after the loop and each track's last evaluated warp."""
        cfg = self.config
        h, w = imgf.shape[:2]
        k = tmpl.shape[0]
        status = np.full(k, STATUS_OK, dtype=np.int8)
        last = np.zeros_like(tmpl)  # each track's last evaluated warp (for the ZNCC)
        a = np.arange(k)  # the tracks still iterating
        for it in range(cfg.max_iterations):
            if a.size == 0:
                break
            full = a.size == k
            tm = tmpl if full else tmpl[a]
            warped, inside = self._sample(imgf, A[a], t[a], w, h)
            g, b = gb[a, 0], gb[a, 1]
            e = warped - g.astype(np.float32)[:, None] * tm  # (K, P)
            e -= b.astype(np.float32)[:, None]
            r = np.empty((a.size, 8))
            ex = (tx if full else tx[a]) * e  # steepest-descent images times e, summed:
            ey = (ty if full else ty[a]) * e  # [tx x, ty x, tx y, ty y, tx, ty] . e
            mx, my = ex @ self._xy, ey @ self._xy
            r[:, 0], r[:, 1], r[:, 2], r[:, 3] = mx[:, 0], my[:, 0], mx[:, 1], my[:, 1]
            r[:, 4], r[:, 5] = ex.sum(axis=1), ey.sum(axis=1)
            r[:, 6] = np.einsum("kp,kp->k", tm, e)
            r[:, 7] = e.sum(axis=1)
            # gain g scales the geometric columns of the Jacobian: J = [g SD, T, 1], so
            # H(g) = D H(1) D and d = D^-1 H(1)^-1 D^-1 (D r) = D^-1 H(1)^-1 r, D = diag(g x6, 1, 1)
            d = np.matmul(Hinv if full else Hinv[a], r[:, :, None])[:, :, 0]
            d[:, :6] /= g[:, None]
            # inverse composition W <- W o W(d)^-1, with W(d): x -> (I + [[d0, d2], [d1, d3]]) x + d[4:6]
            det = (1.0 + d[:, 0]) * (1.0 + d[:, 3]) - d[:, 1] * d[:, 2]
            ok = np.all(np.isfinite(d), axis=1) & (np.abs(det) > 1e-6) & inside
            status[a[~inside]] = STATUS_BORDER
            status[a[~ok & inside]] = STATUS_DIVERGED
            rows = np.flatnonzero(ok)  # rows of warped still iterating
            a, d, det = a[ok], d[ok], det[ok]
            Di = np.empty((a.size, 2, 2))  # (I + D)^-1
            Di[:, 0, 0], Di[:, 0, 1] = (1.0 + d[:, 3]) / det, -d[:, 2] / det
            Di[:, 1, 0], Di[:, 1, 1] = -d[:, 1] / det, (1.0 + d[:, 0]) / det
            An = A[a] @ Di
            move = An[:, :, 0] * d[:, 4, None] + An[:, :, 1] * d[:, 5, None]
            # largest displacement of a patch corner (+-r, +-r) by this step
            dA = (An - A[a]) * cfg.radius_px
            corner = np.maximum(np.abs(dA[:, :, 0] + dA[:, :, 1]), np.abs(dA[:, :, 0] - dA[:, :, 1]))
            A[a], t[a] = An, t[a] - move
            gb[a] += d[:, 6:8]
            step = np.hypot(np.abs(move[:, 0]) + corner[:, 0], np.abs(move[:, 1]) + corner[:, 1])
            done = (step < cfg.epsilon_px) | (it == cfg.max_iterations - 1)
            # no convergence: the track's pixel still moved by more than epsilon_px in the last
            # iteration (the warp's corners may still move: the pixel is what the track gives,
            # the warp carries over to the next frame; measured on an 8 % zoom and 6 deg turn
            # from 1.4 px off: after 4 iterations 12 of 17 tracks still move, 10 in the warp
            # only, their pixels within 0.047 px of the truth, 0.038 px after 20 iterations)
            status[a[done & ~(np.hypot(move[:, 0], move[:, 1]) <= cfg.epsilon_px)]] = STATUS_DIVERGED
            last[a[done]] = warped[rows[done]]
            a = a[~done]
        return status, last

    def _verdicts(self, status: NDArray[np.int8], last: F32, tmpl: F32, A: F64, t: F64, gb: F64,
                  start: F64, w: int, h: int) -> tuple[NDArray[np.int8], F64, F64, F64, F64]:
        cfg = self.config
        zncc = np.where(status == STATUS_OK, _zncc(last, tmpl), np.nan)
        inside = _inside(t, cfg.radius_px * np.abs(A).sum(axis=2), w, h)
        status[(status == STATUS_OK) & ~inside] = STATUS_BORDER
        smax, smin = _sv2(A)
        status[(status == STATUS_OK) & ~((smin >= 0.5) & (smax <= 2.0))] = STATUS_DIVERGED
        shift = np.linalg.norm(t - start, axis=1)
        status[(status == STATUS_OK) & ~(shift <= cfg.max_shift_px)] = STATUS_DIVERGED
        status[(status == STATUS_OK) & ~(zncc >= cfg.min_zncc)] = STATUS_ZNCC
        return status, zncc, A, t, gb

    def _sample(self, imgf: F32, A: F64, t: F64, w: int, h: int) -> tuple[F32, NDArray[np.bool_]]:
        """Intensities (K, P) of the image at the warped patch pixels, and (K,) all inside.

        The grid is separable: ``u[i, j] = A00 g_j + (A01 g_i + t0)``, one broadcast sum per axis."""
        g = self._g32
        A32 = A.astype(np.float32)
        gx = A32[:, :, 0, None] * g  # (K, 2, 2r+1): A00 g_j (u), A10 g_j (v)
        gy = A32[:, :, 1, None] * g + t.astype(np.float32)[:, :, None]  # A01 g_i + t0, A11 g_i + t1
        k = A.shape[0]
        uv = (gy[:, :, :, None] + gx[:, :, None, :]).reshape(k, 2, -1)  # rows i (y), columns j (x)
        u, v = uv[:, 0], uv[:, 1]
        inside = _inside(t, self.config.radius_px * np.abs(A).sum(axis=2), w, h)
        # samples outside the image only occur in rows that are not ``inside`` (their track gets
        # ``border``; up to float32 rounding at the edge): a constant border is cheaper than
        # replicating it and changes no refined track (the same results on the whole default run)
        out = cv2.remap(imgf, u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        return np.asarray(out, dtype=np.float32), inside


def _inside(t: F64, reach: F64, w: int, h: int) -> NDArray[np.bool_]:
    """Whether patches centred at ``t`` (K, 2) with extents ``reach`` (K, 2) (the farthest sample
    from the centre along u and v) lie in a ``w`` x ``h`` image (pixel centres 0 .. w - 1)."""
    return np.all(t - reach >= 0, axis=1) & np.all(t + reach <= [w - 1, h - 1], axis=1)


def as_float_image(img: NDArray[np.uint8] | F32) -> F32:
    """A grayscale image as float32 (0..255): uint8 converted, float32 as it is."""
    if img.dtype == np.float32:
        return np.asarray(img, dtype=np.float32)
    if img.dtype != np.uint8:
        raise GeometryError(f"ReferencePatches: images must be uint8 or float32, got {img.dtype}")
    return img.astype(np.float32)


def _sv2(A: F64) -> tuple[F64, F64]:
    """Singular values (largest, smallest) of a stack of 2x2 matrices (K, 2, 2), closed form."""
    a, b, c, d = A[:, 0, 0], A[:, 0, 1], A[:, 1, 0], A[:, 1, 1]
    s1 = np.hypot(a + d, c - b)
    s2 = np.hypot(a - d, c + b)
    return 0.5 * (s1 + s2), 0.5 * np.abs(s1 - s2)


@dataclass(frozen=True)
class _Refs:
    n: int
    tmpl: F32
    tx: F32
    ty: F32
    Hinv: F64
    textured: NDArray[np.bool_]

    @staticmethod
    def build(owner: ReferencePatches, img: NDArray[np.uint8] | F32, uv: F64) -> _Refs:
        n = uv.shape[0]
        r = owner.config.radius_px
        s = 2 * r + 3
        gx = owner._gx
        uu = (uv[:, 0, None, None] + gx[None, None, :]).astype(np.float32)
        vv = (uv[:, 1, None, None] + gx[None, :, None]).astype(np.float32)
        uu = np.broadcast_to(uu, (n, s, s)).reshape(n, s * s)
        vv = np.broadcast_to(vv, (n, s, s)).reshape(n, s * s)
        if n:
            big = np.asarray(
                cv2.remap(as_float_image(img), uu, vv, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE),
                dtype=np.float32,
            ).reshape(n, s, s)
        else:
            big = np.zeros((0, s, s), np.float32)
        tmpl = big[:, 1:-1, 1:-1].reshape(n, -1)
        tx = (0.5 * (big[:, 1:-1, 2:] - big[:, 1:-1, :-2])).reshape(n, -1)
        ty = (0.5 * (big[:, 2:, 1:-1] - big[:, :-2, 1:-1])).reshape(n, -1)
        x = owner._x.astype(np.float32)  # (P,) column offsets
        y = owner._y.astype(np.float32)  # (P,) row offsets
        # Jacobian rows at unit gain: steepest-descent images [tx x, ty x, tx y, ty y, tx, ty], T, 1
        J = np.empty((n, 8, tmpl.shape[1]))
        J[:, 0], J[:, 1], J[:, 2], J[:, 3] = tx * x, ty * x, tx * y, ty * y
        J[:, 4], J[:, 5], J[:, 6], J[:, 7] = tx, ty, tmpl, 1.0
        H = np.matmul(J, np.transpose(J, (0, 2, 1)))  # normal matrices at unit gain
        grad_rms = np.sqrt(np.mean(tx.astype(np.float64) ** 2 + ty.astype(np.float64) ** 2, axis=1))
        textured = grad_rms >= owner.config.min_texture
        H += (1e-9 * np.trace(H, axis1=1, axis2=2) + 1e-9)[:, None, None] * np.eye(8)  # damping
        Hinv = np.zeros((n, 8, 8))
        if n:
            try:
                Hinv = np.linalg.inv(H)
            except np.linalg.LinAlgError:  # a singular one among them: invert one by one
                for i in range(n):
                    try:
                        Hinv[i] = np.linalg.inv(H[i])
                    except np.linalg.LinAlgError:
                        textured[i] = False
            # condition number (Frobenius norms, an upper bound of the 2-norm one's order)
            cond = np.linalg.norm(H, axis=(1, 2)) * np.linalg.norm(Hinv, axis=(1, 2))
            textured &= np.isfinite(cond) & (cond < 1e12)
            Hinv[~textured] = 0.0
        return _Refs(n, tmpl, tx, ty, Hinv, textured)


def _zncc(a: F32, b: F32) -> F64:
    """Zero-mean normalized cross-correlation of the rows of ``a`` and ``b`` (K, P); 0 for a flat row."""
    a0 = a - a.mean(axis=1, keepdims=True)
    b0 = b - b.mean(axis=1, keepdims=True)
    num = np.einsum("kp,kp->k", a0, b0).astype(np.float64)
    den = np.sqrt(np.einsum("kp,kp->k", a0, a0).astype(np.float64) * np.einsum("kp,kp->k", b0, b0))
    return np.divide(num, den, out=np.zeros_like(num), where=den > 0)


def _result(
    uv: F64,
    status: NDArray[np.int8],
    zncc: F64,
    shift: F64,
    reanchor: NDArray[np.bool_],
    given: NDArray[np.bool_],
) -> RefineResult:
    counts = {f"refine_{nm}": int(((status == code) & given).sum()) for code, nm in enumerate(STATUS_NAMES)}
    counts["reanchored"] = int(reanchor.sum())
    return RefineResult(
        uv, status == STATUS_OK, status, zncc, shift, reanchor, MappingProxyType(counts)
    )
