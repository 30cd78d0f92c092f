"""Multi-view triangulation: the linear method ``[p_i]x M_i P = 0`` by SVD, then Gauss-Newton.

Inputs:
- ``T_w_c`` (K, 4, 4): the pose of each observing camera in the world (``p_w = T_w_c p_c``).
- ``xn`` (K, 2): the observation in each view in normalized, undistorted image coordinates
  (``PinholeCamera.undistort`` of the raw pixels), i.e. the ray ``p_i = [x, y, 1]`` in the camera.

Method: ``M_i = [R | t]`` is ``T_c_w = T_w_c^-1`` (the projection matrix in normalized coordinates;
``K [R | t]`` in pixels). The two independent rows of ``[p_i]x M_i P = 0`` (the third is a
combination of them since ``p_i`` has unit third entry) are stacked over all views and solved for
the homogeneous point ``P`` by SVD, in a frame centred on the mean camera centre and scaled by the
spread of the centres (for conditioning). The result is refined by Gauss-Newton on the sum of
squared reprojection errors in normalized coordinates.

The result reports what callers need to reject bad points: the parallax angle (the largest angle
between two observed rays, in the world frame, radians), the depth of the point in every view
(metres, along the camera's z axis) and the reprojection error in every view (normalized units;
multiply by the focal length for approximate pixels). Degenerate input (one view, coinciding camera
centres, a point at infinity or behind a camera, too little parallax, too large an error) gives
``ok=False`` with a ``reason``; only malformed arrays raise :class:`GeometryError`. Where the point
is undefined (coinciding centres, parallel rays) ``p_w``, ``depths`` and ``reproj_err`` are NaN.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tagvio.errors import GeometryError

__all__ = ["Triangulation", "TriangulationBatch", "triangulate_point", "triangulate_points"]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

_MIN_DEPTH = 1e-6  # metres


@dataclass(frozen=True)
class Triangulation:
    """One triangulated point.

    ``p_w`` (3,) world point (metres); ``ok`` whether it passed every check; ``parallax_rad`` the
    largest angle between two observed rays; ``depths`` (K,) z of the point in each camera (m);
    ``reproj_err`` (K,) norm of the reprojection error per view (normalized units); ``reason`` why
    ``ok`` is False (empty when ok); ``iterations`` Gauss-Newton iterations taken.
    """

    p_w: FloatArray
    ok: bool
    parallax_rad: float
    depths: FloatArray
    reproj_err: FloatArray
    reason: str = ""
    iterations: int = 0


@dataclass(frozen=True)
class TriangulationBatch:
    """M triangulated points with K views each: arrays with a leading point axis.

    ``p_w`` (M, 3), ``ok`` (M,), ``parallax_rad`` (M,), ``depths`` (M, K), ``reproj_err`` (M, K),
    ``reason`` (M,) strings (empty where ok), ``iterations`` (M,).
    """

    p_w: FloatArray
    ok: BoolArray
    parallax_rad: FloatArray
    depths: FloatArray
    reproj_err: FloatArray
    reason: tuple[str, ...]
    iterations: NDArray[np.int64]

    def __len__(self) -> int:
        return int(self.p_w.shape[0])

    def __getitem__(self, i: int) -> Triangulation:
        return Triangulation(
            p_w=self.p_w[i].copy(),
            ok=bool(self.ok[i]),
            parallax_rad=float(self.parallax_rad[i]),
            depths=self.depths[i].copy(),
            reproj_err=self.reproj_err[i].copy(),
            reason=self.reason[i],
            iterations=int(self.iterations[i]),
        )


def _check_inputs(T_w_c: ArrayLike, xn: ArrayLike) -> tuple[FloatArray, FloatArray]:
    x = np.asarray(xn, dtype=np.float64)
    if x.ndim != 3 or x.shape[2] != 2:
        raise GeometryError(f"triangulate_points: xn must have shape (M, K, 2), got {x.shape}")
    m, k = x.shape[:2]
    T = np.asarray(T_w_c, dtype=np.float64)
    if T.shape == (k, 4, 4):
        T = np.broadcast_to(T, (m, k, 4, 4))
    if T.shape != (m, k, 4, 4):
        raise GeometryError(
            f"triangulate_points: T_w_c must have shape (M, K, 4, 4) or (K, 4, 4) matching xn {x.shape}, "
            f"got {T.shape}"
        )
    if not np.all(np.isfinite(x)):
        raise GeometryError("triangulate_points: xn has NaN or infinite values (undistortion failed?)")
    if not np.all(np.isfinite(T)):
        raise GeometryError("triangulate_points: T_w_c has NaN or infinite values")
    if np.any(np.abs(T[..., 3, :] - np.array([0.0, 0.0, 0.0, 1.0])) > 1e-9):
        raise GeometryError("triangulate_points: T_w_c must be rigid transforms with last row [0, 0, 0, 1]")
    return T, x


def _residuals(
    R_cw: FloatArray, t_cw: FloatArray, X: FloatArray, xn: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Points in cameras (M, K, 3) and reprojection residuals (M, K, 2) for world points X (M, 3)."""
    q = np.einsum("mkij,mj->mki", R_cw, X) + t_cw
    z = q[..., 2]
    zs = np.where(np.abs(z) > 1e-300, z, 1e-300)
    return q, q[..., :2] / zs[..., None] - xn


def triangulate_points(
    T_w_c: ArrayLike,
    xn: ArrayLike,
    *,
    refine: bool = True,
    max_iterations: int = 10,
    min_parallax_rad: float = 0.0,
    max_reproj_err: float = math.inf,
    min_depth: float = _MIN_DEPTH,
) -> TriangulationBatch:
    """Triangulate M points, each seen in K views: ``T_w_c`` (M, K, 4, 4) or (K, 4, 4) shared by
    all points, ``xn`` (M, K, 2) normalized observations. See the module docstring.

    ``ok`` requires K >= 2, distinct camera centres, a finite point, ``depth > min_depth`` in every
    view, ``parallax_rad >= min_parallax_rad`` and every ``reproj_err <= max_reproj_err``.
    """
    T, x = _check_inputs(T_w_c, xn)
    m, k = x.shape[:2]
    if k < 2:
        return TriangulationBatch(
            p_w=np.full((m, 3), np.nan),
            ok=np.zeros(m, dtype=bool),
            parallax_rad=np.zeros(m),
            depths=np.full((m, k), np.nan),
            reproj_err=np.full((m, k), np.nan),
            reason=(f"needs at least two views, got {k}",) * m,
            iterations=np.zeros(m, dtype=np.int64),
        )
    R_wc = T[..., :3, :3]
    C = T[..., :3, 3]  # camera centres in the world (M, K, 3)
    R_cw = np.swapaxes(R_wc, -1, -2)
    t_cw = -np.einsum("mkij,mkj->mki", R_cw, C)

    # parallax: largest angle between observed rays, rotated into the world frame
    rays = np.concatenate([x, np.ones((m, k, 1))], axis=-1)
    rays_w = np.einsum("mkij,mkj->mki", R_wc, rays)
    rays_w /= np.linalg.norm(rays_w, axis=-1, keepdims=True)
    chord = np.linalg.norm(rays_w[:, :, None, :] - rays_w[:, None, :, :], axis=-1).max(axis=(1, 2))
    parallax = 2.0 * np.arcsin(np.clip(0.5 * chord, 0.0, 1.0))  # accurate for small angles too

    # linear: the first two rows of [p]x M_i in a conditioned frame X = s X' + c
    c_mean = C.mean(axis=1)  # (M, 3)
    spread = np.sqrt(np.mean(np.sum((C - c_mean[:, None, :]) ** 2, axis=-1), axis=1))  # (M,)
    centre_scale = np.linalg.norm(C, axis=-1).max(axis=1)
    # the point is undefined (NaN) when all centres coincide or the rays are parallel
    zero_baseline = spread <= 1e-9 + 1e-12 * centre_scale
    s = np.where(zero_baseline, 1.0, spread)
    M3 = np.zeros((m, k, 3, 4))
    M3[..., :3] = R_cw * s[:, None, None, None]
    M3[..., 3] = np.einsum("mkij,mj->mki", R_cw, c_mean) + t_cw
    A = np.empty((m, k, 2, 4))
    A[:, :, 0, :] = x[..., 0, None] * M3[:, :, 2, :] - M3[:, :, 0, :]
    A[:, :, 1, :] = x[..., 1, None] * M3[:, :, 2, :] - M3[:, :, 1, :]
    _, _, vt = np.linalg.svd(A.reshape(m, 2 * k, 4))
    Ph = vt[:, -1, :]
    w = Ph[:, 3]
    at_inf = np.abs(w) < 1e-10 * np.linalg.norm(Ph, axis=1)
    w_safe = np.where(at_inf, 1.0, w)
    X = c_mean + s[:, None] * Ph[:, :3] / w_safe[:, None]

    # Gauss-Newton on the reprojection error
    iterations = np.zeros(m, dtype=np.int64)
    q, r = _residuals(R_cw, t_cw, X, x)
    cost = np.einsum("mki,mki->m", r, r)
    active = ~zero_baseline & ~at_inf & np.all(q[..., 2] > min_depth, axis=1)
    if refine:
        for _ in range(max(0, int(max_iterations))):
            idx = np.flatnonzero(active)
            if idx.size == 0:
                break
            qa, ra = q[idx], r[idx]
            inv_z = 1.0 / qa[..., 2]
            Jp = np.zeros((idx.size, k, 2, 3))
            Jp[..., 0, 0] = inv_z
            Jp[..., 1, 1] = inv_z
            Jp[..., 0, 2] = -qa[..., 0] * inv_z**2
            Jp[..., 1, 2] = -qa[..., 1] * inv_z**2
            J = np.einsum("akij,akjl->akil", Jp, R_cw[idx])  # (A, K, 2, 3)
            H = np.einsum("akij,akil->ajl", J, J)
            g = np.einsum("akij,aki->aj", J, ra)
            H += 1e-12 * np.trace(H, axis1=1, axis2=2)[:, None, None] * np.eye(3)
            try:
                step = -np.linalg.solve(H, g[..., None])[..., 0]
            except np.linalg.LinAlgError:
                break
            Xn = X[idx] + step
            qn, rn = _residuals(R_cw[idx], t_cw[idx], Xn, x[idx])
            cn = np.einsum("mki,mki->m", rn, rn)
            accept = (
                (cn <= cost[idx]) & np.all(qn[..., 2] > min_depth, axis=1) & np.all(np.isfinite(Xn), axis=1)
            )
            sel = idx[accept]
            X[sel], q[sel], r[sel], cost[sel] = Xn[accept], qn[accept], rn[accept], cn[accept]
            iterations[sel] += 1
            rel = np.linalg.norm(step, axis=1) / (1.0 + np.linalg.norm(X[idx] - c_mean[idx], axis=1))
            active[idx[~accept | (rel < 1e-12)]] = False

    undefined = zero_baseline | at_inf
    X[undefined] = np.nan
    depths = np.where(undefined[:, None], np.nan, q[..., 2])
    reproj = np.where(undefined[:, None], np.nan, np.linalg.norm(r, axis=-1))
    reasons: list[str] = []
    ok = np.zeros(m, dtype=bool)
    for i in range(m):
        reason = ""
        if zero_baseline[i]:
            reason = "zero baseline: all camera centres coincide"
        elif at_inf[i]:
            reason = "point at infinity: the rays are parallel"
        elif np.any(depths[i] <= min_depth):
            j = int(np.argmin(depths[i]))
            reason = f"point behind camera {j} (depth {depths[i, j]:.3g} m)"
        elif parallax[i] < min_parallax_rad:
            reason = f"parallax {parallax[i]:.3g} rad below {min_parallax_rad:.3g} rad"
        elif np.any(reproj[i] > max_reproj_err):
            j = int(np.argmax(reproj[i]))
            reason = f"reprojection error {reproj[i, j]:.3g} in view {j} above {max_reproj_err:.3g}"
        ok[i] = reason == ""
        reasons.append(reason)
    return TriangulationBatch(
        p_w=X,
        ok=ok,
        parallax_rad=np.asarray(parallax, dtype=np.float64),
        depths=depths,
        reproj_err=reproj,
        reason=tuple(reasons),
        iterations=iterations,
    )


def triangulate_point(
    T_w_c: ArrayLike,
    xn: ArrayLike,
    *,
    refine: bool = True,
    max_iterations: int = 10,
    min_parallax_rad: float = 0.0,
    max_reproj_err: float = math.inf,
    min_depth: float = _MIN_DEPTH,
) -> Triangulation:
    """Triangulate one point seen in K views: ``T_w_c`` (K, 4, 4), ``xn`` (K, 2) normalized.

    Same method and checks as :func:`triangulate_points`.
    """
    x = np.asarray(xn, dtype=np.float64)
    T = np.asarray(T_w_c, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 2:
        raise GeometryError(f"triangulate_point: xn must have shape (K, 2), got {x.shape}")
    if T.shape != (x.shape[0], 4, 4):
        raise GeometryError(f"triangulate_point: T_w_c must have shape ({x.shape[0]}, 4, 4), got {T.shape}")
    return triangulate_points(
        T[None],
        x[None],
        refine=refine,
        max_iterations=max_iterations,
        min_parallax_rad=min_parallax_rad,
        max_reproj_err=max_reproj_err,
        min_depth=min_depth,
    )[0]
