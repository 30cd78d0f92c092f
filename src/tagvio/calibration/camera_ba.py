"""Camera-only calibration: one bundle adjustment of the target's corners over every view.

Unknowns: per camera its intrinsics ``theta = [fx, fy, cx, cy, *distortion]`` (the model's
:meth:`~tagvio.geometry.camera.PinholeCamera.as_params`), per camera after the first its pose
``T_ci_c0`` from the first camera (camera-camera extrinsics), per frame (a time stamp) the
target's pose in the first camera ``T_c0_t``. The cost is the plain sum of squared pixel errors
(OpenCV's ``calibrateCamera`` cost; the same minimum for one camera), minimized by
Levenberg-Marquardt with the frame poses eliminated (Schur complement: a 6x6 block per frame).
Poses are perturbed on the left, ``T <- Exp([omega, v]) T``.

Standard deviations: ``sqrt(diag(S^-1)) * sigma``, with ``S`` the Schur complement of the
calibration parameters at the solution and ``sigma^2 = sum(r^2) / (n_residuals - n_unknowns)``
(OpenCV's ``stdDeviationsIntrinsics``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from tagvio.calibration.views import TargetView
from tagvio.errors import EstimatorError
from tagvio.geometry.camera import PinholeCamera
from tagvio.geometry.lie import se3_exp, skew

__all__ = ["CameraSolution", "solve_cameras"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class CameraSolution:
    """The camera-only calibration: ``cameras`` (name -> model), ``T_c_c0`` (name -> (4, 4), the
    first camera's identity), ``T_c0_t`` (t_ns -> (4, 4)), ``sigma_px`` (the residuals' standard
    deviation), ``std`` (name -> standard deviations: ``intrinsics`` in the model's order,
    ``T_c_c0`` (6,) [rotation rad, translation m] for the cameras after the first),
    ``covariance`` (of every calibration parameter, ``names`` their labels), per camera the
    residuals ``errors`` (t_ns (M,), uv (M, 2) observed, e (M, 2) predicted - observed, used (M,)),
    ``rms_px`` per camera (used corners), ``iterations``, ``converged``, ``rejected`` corners."""

    cameras: dict[str, PinholeCamera]
    T_c_c0: dict[str, FloatArray]
    T_c0_t: dict[int, FloatArray]
    sigma_px: float
    std: dict[str, dict[str, FloatArray]]
    covariance: FloatArray
    names: tuple[str, ...]
    errors: dict[str, tuple[NDArray[np.int64], FloatArray, FloatArray, NDArray[np.bool_]]]
    rms_px: dict[str, float]
    iterations: int
    converged: bool
    rejected: int = 0
    cost_history: list[float] = field(default_factory=list)


@dataclass
class _Obs:
    f: NDArray[np.int64]
    P: FloatArray
    uv: FloatArray
    t_ns: NDArray[np.int64]
    w: FloatArray


def _pose_jac(p: FloatArray) -> FloatArray:
    """d p / d xi of ``Exp(xi) p`` at xi = 0: ``[-[p]x, I]`` (N, 3, 6)."""
    J = np.zeros((p.shape[0], 3, 6))
    J[:, :, :3] = -skew(p)
    J[:, :, 3:] = np.eye(3)
    return J


class _Problem:
    def __init__(self, names: list[str], views: dict[str, list[TargetView]], frames: list[int]) -> None:
        self.names = names
        self.frame_of = {t: i for i, t in enumerate(frames)}
        self.obs: dict[str, _Obs] = {}
        for c in names:
            vs = views.get(c, [])
            if not vs:
                raise EstimatorError(f"camera {c} never sees the target: nothing to calibrate it with")
            f = np.concatenate([np.full(len(v.uv), self.frame_of[v.t_ns]) for v in vs]).astype(np.int64)
            t = np.concatenate([np.full(len(v.uv), v.t_ns) for v in vs]).astype(np.int64)
            P = np.concatenate([v.P_t for v in vs])
            uv = np.concatenate([v.uv for v in vs])
            order = np.argsort(f, kind="stable")  # by frame (sums per frame run over contiguous rows)
            self.obs[c] = _Obs(f[order], P[order], uv[order], t[order], np.ones(len(uv)))

    def layout(self, cams: dict[str, PinholeCamera]) -> tuple[dict[str, slice], dict[str, slice], int]:
        th: dict[str, slice] = {}
        ex: dict[str, slice] = {}
        k = 0
        for c in self.names:
            n = len(cams[c].as_params())
            th[c] = slice(k, k + n)
            k += n
        for c in self.names[1:]:
            ex[c] = slice(k, k + 6)
            k += 6
        return th, ex, k

    def residuals(
        self, cams: dict[str, PinholeCamera], ext: dict[str, FloatArray], poses: FloatArray, c: str, jac: bool
    ) -> tuple[FloatArray, NDArray[np.bool_], FloatArray | None, FloatArray | None, FloatArray | None]:
        o = self.obs[c]
        R0, t0 = poses[o.f, :3, :3], poses[o.f, :3, 3]
        p0 = np.einsum("nij,nj->ni", R0, o.P) + t0
        E = ext[c]
        pc = p0 @ E[:3, :3].T + E[:3, 3]
        if not jac:
            uv, valid = cams[c].project(pc)
            return uv - o.uv, valid, None, None, None
        uv, Jp, Jth, valid = cams[c].project_with_jacobians(pc)
        # batched matmuls: numpy's three-operand einsum here took 3.4 s of a 60 s stereo
        # calibration's 10 s camera-only part (the J^T J products below: ~1.2x faster as matmuls)
        Jf = np.matmul(Jp @ E[:3, :3], _pose_jac(p0))
        Je = np.matmul(Jp, _pose_jac(pc))
        return uv - o.uv, valid, Jf, Jth, Je

    def cost(self, cams: dict[str, PinholeCamera], ext: dict[str, FloatArray], poses: FloatArray) -> float:
        s = 0.0
        for c in self.names:
            r, valid, *_ = self.residuals(cams, ext, poses, c, False)
            w = self.obs[c].w * valid
            s += float(np.sum(w[:, None] * np.nan_to_num(r) ** 2))
        return 0.5 * s


def solve_cameras(
    views: dict[str, list[TargetView]],
    cameras: dict[str, PinholeCamera],
    T_c_c0: dict[str, FloatArray],
    T_c0_t: dict[int, FloatArray],
    *,
    max_iterations: int = 100,
    outlier_k: float | None = 5.0,
    fix: tuple[str, ...] = (),
) -> CameraSolution:
    """Refine a start (``cameras`` in the order to solve: the first is the reference, ``T_c_c0``
    of the others, ``T_c0_t`` of every frame stamp in ``views``) by the bundle adjustment.

    ``outlier_k``: after converging, corners whose error exceeds ``outlier_k`` times the RMS error
    (and 1 px) are left out and the problem solved again, up to three times while that leaves
    corners out (counted in ``rejected``); None: every
    corner is kept (OpenCV's behaviour). ``fix``: camera names whose intrinsics stay as given."""
    names = list(cameras)
    frames = sorted(T_c0_t)
    prob = _Problem(names, views, frames)
    cams = dict(cameras)
    ext = {c: (np.eye(4) if i == 0 else np.asarray(T_c_c0[c], dtype=np.float64)) for i, c in enumerate(names)}
    poses = np.stack([np.asarray(T_c0_t[t], dtype=np.float64) for t in frames])
    it, ok, hist = _lm(prob, cams, ext, poses, max_iterations, fix)
    rejected = 0
    for _ in range(3 if outlier_k is not None else 0):  # until no corner more is left out
        assert outlier_k is not None
        thr = max(outlier_k * _rms_all(prob, cams, ext, poses), 1.0)
        new = 0
        for c in names:
            r, valid, *_ = prob.residuals(cams, ext, poses, c, False)
            bad = ~valid | ~(np.linalg.norm(np.nan_to_num(r, nan=1e9), axis=1) <= thr)
            new += int(np.sum(bad & (prob.obs[c].w > 0)))
            prob.obs[c].w = np.where(bad, 0.0, prob.obs[c].w)
        if not new:
            break
        rejected += new
        it2, ok, h2 = _lm(prob, cams, ext, poses, max_iterations, fix)
        it += it2
        hist += h2
    return _solution(prob, cams, ext, poses, frames, it, ok, rejected, hist, fix)


def _rms_all(
    prob: _Problem, cams: dict[str, PinholeCamera], ext: dict[str, FloatArray], poses: FloatArray
) -> float:
    sq, n = 0.0, 0
    for c in prob.names:
        r, valid, *_ = prob.residuals(cams, ext, poses, c, False)
        m = valid & (prob.obs[c].w > 0)
        sq += float(np.sum(r[m] ** 2))
        n += int(m.sum())
    return float(np.sqrt(sq / max(n, 1)))


def _sum_by(f: NDArray[np.int64], X: FloatArray, F: int) -> FloatArray:
    """Rows of ``X`` summed per frame index ``f`` (sorted), into (F, ...)."""
    out = np.zeros((F, *X.shape[1:]))
    if len(f) == 0:
        return out
    starts = np.r_[0, np.flatnonzero(np.diff(f)) + 1]
    out[f[starts]] += np.add.reduceat(X, starts, axis=0)
    return out


def _normal_equations(
    prob: _Problem,
    cams: dict[str, PinholeCamera],
    ext: dict[str, FloatArray],
    poses: FloatArray,
    fix: tuple[str, ...],
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    th, ex, m = prob.layout(cams)
    F = poses.shape[0]
    A = np.zeros((F, 6, 6))
    B = np.zeros((F, 6, m))
    C = np.zeros((m, m))
    gf = np.zeros((F, 6))
    gc = np.zeros(m)
    for c in prob.names:
        r, valid, Jf, Jth, Je = prob.residuals(cams, ext, poses, c, True)
        assert Jf is not None and Jth is not None and Je is not None
        o = prob.obs[c]
        w = (o.w * valid)[:, None, None]
        r = np.where(w[:, :, 0] > 0, np.nan_to_num(r), 0.0)
        Jf = np.where(w > 0, np.nan_to_num(Jf), 0.0)
        Jth = np.where(w > 0, np.nan_to_num(Jth), 0.0) * (0.0 if c in fix else 1.0)
        Je = np.where(w > 0, np.nan_to_num(Je), 0.0)
        cols = np.r_[
            np.arange(th[c].start, th[c].stop),
            np.arange(ex[c].start, ex[c].stop) if c in ex else np.zeros(0, dtype=np.int64),
        ].astype(np.int64)
        Jc = np.concatenate([Jth, Je], axis=2) if c in ex else Jth  # the camera's own columns
        JfT = Jf.transpose(0, 2, 1)
        A += _sum_by(o.f, np.matmul(JfT, Jf), F)
        B[:, :, cols] += _sum_by(o.f, np.matmul(JfT, Jc), F)
        gf += _sum_by(o.f, np.matmul(JfT, r[:, :, None])[:, :, 0], F)
        Jflat = Jc.reshape(-1, Jc.shape[2])
        C[np.ix_(cols, cols)] += Jflat.T @ Jflat
        gc[cols] += Jflat.T @ r.reshape(-1)
    for c in fix:  # a fixed camera's intrinsics: no step (unit diagonal keeps S invertible)
        C[th[c], th[c]] = np.eye(th[c].stop - th[c].start)
    return A, B, C, gf, gc


def _step(
    A: FloatArray, B: FloatArray, C: FloatArray, gf: FloatArray, gc: FloatArray, lam: float
) -> tuple[FloatArray, FloatArray]:
    Ad = A + lam * np.einsum("nii->ni", A)[:, :, None] * np.eye(6) + 1e-12 * np.eye(6)
    Cd = C + lam * np.diag(np.diag(C)) + 1e-12 * np.eye(len(C))
    Ainv = np.linalg.inv(Ad)
    BtAi = np.einsum("nki,nkj->nij", B, Ainv)  # B^T A^-1 (F, m, 6)
    S = Cd - np.einsum("nij,njk->ik", BtAi, B)
    rhs = -(gc - np.einsum("nij,nj->i", BtAi, gf))
    dc = np.linalg.solve(S, rhs)
    df = np.einsum("nij,nj->ni", Ainv, -gf - np.einsum("nij,j->ni", B, dc))
    return df, dc


def _apply(
    prob: _Problem,
    cams: dict[str, PinholeCamera],
    ext: dict[str, FloatArray],
    poses: FloatArray,
    df: FloatArray,
    dc: FloatArray,
) -> tuple[dict[str, PinholeCamera], dict[str, FloatArray], FloatArray]:
    th, ex, _ = prob.layout(cams)
    new_cams = {c: cams[c].with_params(cams[c].as_params() + dc[th[c]]) for c in prob.names}
    new_ext = {c: (se3_exp(dc[ex[c]]) @ ext[c] if c in ex else ext[c]) for c in prob.names}
    new_poses = np.einsum("nij,njk->nik", se3_exp(df), poses)
    return new_cams, new_ext, new_poses


def _lm(
    prob: _Problem,
    cams: dict[str, PinholeCamera],
    ext: dict[str, FloatArray],
    poses: FloatArray,
    max_iterations: int,
    fix: tuple[str, ...],
) -> tuple[int, bool, list[float]]:
    """Levenberg-Marquardt in place on ``cams``/``ext``/``poses``: (iterations, converged, costs)."""
    lam = 1e-4
    cost = prob.cost(cams, ext, poses)
    hist = [cost]
    it = 0
    while it < max_iterations:
        A, B, C, gf, gc = _normal_equations(prob, cams, ext, poses, fix)
        improved = False
        for _ in range(12):
            try:
                df, dc = _step(A, B, C, gf, gc, lam)
                c2, e2, p2 = _apply(prob, cams, ext, poses, df, dc)
                new = prob.cost(c2, e2, p2)
            except (np.linalg.LinAlgError, ValueError, ArithmeticError):
                new = np.inf
            if np.isfinite(new) and new < cost:
                improved = True
                break
            lam *= 10.0
        it += 1
        if not improved:
            return it, True, hist  # no step lowers the cost: at the minimum
        cams.update(c2)
        ext.update(e2)
        poses[...] = p2
        lam = max(lam / 10.0, 1e-12)
        done = cost - new <= 1e-12 * cost + 1e-15
        cost = new
        hist.append(cost)
        if done:
            return it, True, hist
    return it, False, hist


def _solution(
    prob: _Problem,
    cams: dict[str, PinholeCamera],
    ext: dict[str, FloatArray],
    poses: FloatArray,
    frames: list[int],
    it: int,
    ok: bool,
    rejected: int,
    hist: list[float],
    fix: tuple[str, ...],
) -> CameraSolution:
    A, B, C, _, _ = _normal_equations(prob, cams, ext, poses, fix)
    Ainv = np.linalg.inv(A + 1e-12 * np.eye(6))
    S = C - np.einsum("nki,nkl,nlj->ij", B, Ainv, B)
    th, ex, m = prob.layout(cams)
    errors = {}
    rms: dict[str, float] = {}
    sq, n_res = 0.0, 0
    for c in prob.names:
        r, valid, *_ = prob.residuals(cams, ext, poses, c, False)
        o = prob.obs[c]
        used = valid & (o.w > 0)
        errors[c] = (o.t_ns, o.uv, r, used)
        rms[c] = float(np.sqrt(np.mean(np.sum(r[used] ** 2, axis=1)))) if used.any() else float("nan")
        sq += float(np.sum(r[used] ** 2))
        n_res += 2 * int(used.sum())
    dof = n_res - (m + 6 * len(frames))
    sigma = float(np.sqrt(sq / dof)) if dof > 0 else float("nan")
    try:
        cov = np.linalg.inv(S) * sigma**2
    except np.linalg.LinAlgError:
        cov = np.full((m, m), np.nan)
    labels: list[str] = []
    std: dict[str, dict[str, FloatArray]] = {}
    for c in prob.names:
        labels += [f"{c}.{p}" for p in cams[c].param_names]
        std[c] = {"intrinsics": np.sqrt(np.clip(np.diag(cov)[th[c]], 0, None))}
        if c in fix:
            std[c]["intrinsics"] = np.zeros(th[c].stop - th[c].start)
    for c in prob.names[1:]:
        labels += [f"{c}.T_c_c0.{a}" for a in ("rx", "ry", "rz", "x", "y", "z")]
        std[c]["T_c_c0"] = np.sqrt(np.clip(np.diag(cov)[ex[c]], 0, None))
    return CameraSolution(
        cameras=dict(cams),
        T_c_c0={c: ext[c].copy() for c in prob.names},
        T_c0_t={t: poses[i].copy() for i, t in enumerate(frames)},
        sigma_px=sigma,
        std=std,
        covariance=cov,
        names=tuple(labels),
        errors=errors,
        rms_px=rms,
        iterations=it,
        converged=ok,
        rejected=rejected,
        cost_history=hist,
    )
