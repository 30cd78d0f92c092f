"""Visual-inertial initialization without tags while moving: gravity, velocity and metric map
points in closed form from feature tracks and the IMU (the linear formulation of Martinelli 2014,
"Closed-form solution of visual-inertial structure from motion", with known rotations as in
Kaiser et al. 2017).

Over the frames of a short stretch (``init_vi_frames``, ~1-2 s), in the frame of the first body
pose ``b0``: the rotations ``R_0k`` and the gravity-free position and velocity increments
``alpha_k``, ``beta_k`` come from preintegrating the gyroscope and accelerometer (zero bias guess:
the estimator refines the biases afterwards). The body position is then
``p_k = v_0 t_k + 1/2 g t_k^2 + alpha_k`` and every observation of track ``f`` in frame ``k`` with
bearing ``d = R_0k R_b_c [x_n, 1]`` says that ``P_f`` lies on that ray:

    [d]x (P_f - p_k - R_0k t_b_c) = 0,

linear in the unknowns ``v_0``, ``g`` (3 each) and the points ``P_f``. The points are eliminated
per track (Schur complement, a 6x6 system left); each residual is divided by the point's depth
(a second pass), so it is an angle. Then ``|g|`` is fixed to the IMU's magnitude and the
direction refined in its tangent plane (three Gauss-Newton steps of the same linear system).

Accepted only when the data determine the answer (else the reason, and the estimator keeps
collecting): enough tracks with parallax, the free ``|g|`` within 10 % of the IMU's (the scale is
right), the velocity's standard deviation from the least squares below ``0.1 m/s`` (a motion
with too little acceleration leaves the scale unobservable; at a constant velocity the least
squares even has an exact solution with the whole scene collapsed onto the cameras, refused by
the depth check), points in front of the cameras, and the angular residual RMS below
``max_rms_rad``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import NDArray

from tagvio.estimator.imu import ImuBuffer

__all__ = ["TrackFrame", "ViInitSolution", "solve_vi_init"]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

MIN_OBSERVATIONS = 4  # of a track used by the solution
MIN_PARALLAX_DEG = 2.0  # between a track's first and last ray
MAX_G_RATIO_ERROR = 0.1
MAX_VELOCITY_SIGMA = 0.1  # m/s
MIN_DEPTH_M = 0.05  # of the points along their rays


@dataclass(frozen=True)
class TrackFrame:
    """One frame of tracks: time, map point ids (N,) and normalized undistorted coordinates (N, 2)."""

    t_ns: int
    ids: IntArray
    xn: FloatArray


@dataclass(frozen=True)
class ViInitSolution:
    """In the first body frame ``b0``: gravity ``g_b0`` (3,, |g| fixed), the body pose ``T_b0_bk``
    (4, 4) and velocity ``v_b0`` (3,) at the last frame, the points ``p_b0`` (F, 3) of ``point_ids``;
    and the checks: free ``|g|`` over the IMU's, velocity sigma (m/s), angular RMS (rad)."""

    t_ns: int
    g_b0: FloatArray
    T_b0_bk: FloatArray
    v_b0: FloatArray
    point_ids: IntArray
    p_b0: FloatArray
    g_ratio: float
    velocity_sigma: float
    rms_rad: float
    n_tracks: int


def _skew_rows(d: FloatArray) -> FloatArray:
    """[d]x for each row of d (N, 3) -> (N, 3, 3)."""
    S = np.zeros((d.shape[0], 3, 3))
    S[:, 0, 1], S[:, 0, 2] = -d[:, 2], d[:, 1]
    S[:, 1, 0], S[:, 1, 2] = d[:, 2], -d[:, 0]
    S[:, 2, 0], S[:, 2, 1] = -d[:, 1], d[:, 0]
    return S


def _increments(
    frames: Sequence[TrackFrame], imu: ImuBuffer, params: gtsam.PreintegrationCombinedParams
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray] | None:
    """Times t_k (s since the first frame), R_0k (K, 3, 3), alpha_k, beta_k (K, 3) in b0."""
    K = len(frames)
    R = np.tile(np.eye(3), (K, 1, 1))
    a = np.zeros((K, 3))
    b = np.zeros((K, 3))
    t = np.array([(f.t_ns - frames[0].t_ns) * 1e-9 for f in frames])
    zero = gtsam.imuBias.ConstantBias()
    for k in range(1, K):
        iv = imu.interval(frames[k - 1].t_ns, frames[k].t_ns)
        if iv is None:
            return None
        pim = iv.integrate(params, zero)
        dt = t[k] - t[k - 1]
        a[k] = a[k - 1] + b[k - 1] * dt + R[k - 1] @ np.asarray(pim.deltaPij())
        b[k] = b[k - 1] + R[k - 1] @ np.asarray(pim.deltaVij())
        R[k] = R[k - 1] @ np.asarray(pim.deltaRij().matrix())
    return t, R, a, b


def _solve(
    S: FloatArray, c: FloatArray, t: FloatArray, w: FloatArray, track: IntArray, n_tracks: int,
    g_fixed: FloatArray | None, basis: FloatArray | None,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Weighted least squares of ``w [d]x (P_f - t v0 - t^2/2 g) = w [d]x c`` over the rows.

    Core unknowns: v0 and g (6), or v0 and the tangent step of a fixed g (5, ``basis`` (3, 2)).
    Returns (core, points (F, 3), residuals (N, 3), core covariance per unit residual variance)."""
    WS = S * w[:, None, None]
    rhs = np.einsum("nij,nj->ni", WS, c)
    if g_fixed is not None:  # the known gravity term moves to the right-hand side
        rhs = rhs + np.einsum("nij,j->ni", WS, g_fixed) * (0.5 * t**2)[:, None]
    cols = [-(WS * t[:, None, None])]  # v0
    if basis is None:
        cols.append(-(WS * (0.5 * t**2)[:, None, None]))  # g
    else:
        cols.append(-np.einsum("nij,jk->nik", WS, basis) * (0.5 * t**2)[:, None, None])
    C = np.concatenate(cols, axis=2)  # (N, 3, m) core columns; point columns: WS
    m = C.shape[2]
    # normal equations, points eliminated per track
    Hpp = np.zeros((n_tracks, 3, 3))
    Hpc = np.zeros((n_tracks, 3, m))
    bp = np.zeros((n_tracks, 3))
    np.add.at(Hpp, track, np.einsum("nki,nkj->nij", WS, WS))
    np.add.at(Hpc, track, np.einsum("nki,nkj->nij", WS, C))
    np.add.at(bp, track, np.einsum("nki,nk->ni", WS, rhs))
    Hcc = np.einsum("nki,nkj->ij", C, C)
    bc = np.einsum("nki,nk->i", C, rhs)
    Hpp_inv = np.linalg.inv(Hpp + 1e-12 * np.eye(3))
    Scc = Hcc - np.einsum("fki,fkl,flj->ij", Hpc, Hpp_inv, Hpc)
    sc = bc - np.einsum("fki,fkl,fl->i", Hpc, Hpp_inv, bp)
    cov = np.linalg.inv(Scc)
    core = cov @ sc
    P = np.einsum("fij,fj->fi", Hpp_inv, bp - np.einsum("fij,j->fi", Hpc, core))
    r = np.einsum("nij,nj->ni", WS, P[track]) + np.einsum("nij,j->ni", C, core) - rhs
    return core, P, r, cov


def solve_vi_init(
    frames: Sequence[TrackFrame],
    imu: ImuBuffer,
    params: gtsam.PreintegrationCombinedParams,
    T_b_c: FloatArray,
    g_mag: float,
    max_rms_rad: float,
    noise_rad: float,
    min_tracks: int = 15,
) -> tuple[ViInitSolution | None, str]:
    """The closed-form start (module docstring) over ``frames`` (oldest first), or None and why.

    ``max_rms_rad``: the largest angular residual RMS accepted; ``noise_rad``: the bearing noise
    (1 sigma, rad) below which the residuals' own spread is not trusted for the velocity's
    uncertainty (tracks that fit perfectly do not make an unobservable scale observable)."""
    if len(frames) < 3:
        return None, f"{len(frames)} frames of tracks (need 3 or more)"
    inc = _increments(frames, imu, params)
    if inc is None:
        return None, "no IMU data between the frames of tracks"
    t_k, R_0k, alpha, beta = inc
    R_bc, t_bc = T_b_c[:3, :3], T_b_c[:3, 3]
    # observations: (frame k, track id, bearing in b0)
    ks, ids, ds = [], [], []
    for k, f in enumerate(frames):
        if f.ids.size == 0:
            continue
        d = np.c_[f.xn, np.ones(f.ids.size)] @ (R_0k[k] @ R_bc).T
        ks.append(np.full(f.ids.size, k))
        ids.append(f.ids)
        ds.append(d / np.linalg.norm(d, axis=1, keepdims=True))
    if not ids:
        return None, "no tracked features"
    k_obs, id_obs, d_obs = np.concatenate(ks), np.concatenate(ids), np.concatenate(ds)
    uniq, first, track, count = np.unique(id_obs, return_index=True, return_inverse=True, return_counts=True)
    # parallax of each track: angle between its first and last ray (rotations compensated); the
    # observations are in frame order, so those are each id's first and last occurrence
    last = id_obs.size - 1 - np.unique(id_obs[::-1], return_index=True)[1]
    cosang = np.einsum("ni,ni->n", d_obs[first], d_obs[last])
    parallax_deg = np.degrees(np.arccos(np.clip(cosang, -1.0, 1.0)))
    good = (count >= MIN_OBSERVATIONS) & (parallax_deg >= MIN_PARALLAX_DEG)
    if int(good.sum()) < min_tracks:
        return None, (f"{int(good.sum())} tracks seen {MIN_OBSERVATIONS}+ times with {MIN_PARALLAX_DEG:g}+ "
                      f"deg parallax (need {min_tracks}): move more")
    keep = good[track]
    remap = -np.ones(uniq.size, dtype=np.int64)
    remap[good] = np.arange(int(good.sum()))
    tr, kk, d = remap[track[keep]], k_obs[keep], d_obs[keep]
    n_tr = int(good.sum())
    S = _skew_rows(d)
    t = t_k[kk]
    c = alpha[kk] + np.einsum("nij,j->ni", R_0k[kk], t_bc)  # camera centre minus the unknown part
    w = np.ones(tr.size)
    core, P, r, cov = _solve(S, c, t, w, tr, n_tr, None, None)
    for _ in range(2):  # residuals as angles: divide by the depth of the point along the ray
        depth = np.einsum("ni,ni->n", P[tr] - c - t[:, None] * core[:3] - 0.5 * (t**2)[:, None] * core[3:], d)
        w = 1.0 / np.clip(np.abs(depth), 0.1, 100.0)
        core, P, r, cov = _solve(S, c, t, w, tr, n_tr, None, None)
    g_free = core[3:]
    g_ratio = float(np.linalg.norm(g_free) / g_mag)
    if abs(g_ratio - 1.0) > MAX_G_RATIO_ERROR:
        return None, (f"gravity comes out at {g_ratio:.2f} of the IMU's magnitude: too little motion "
                      "to fix the scale; keep moving (accelerate)")
    g = g_free / np.linalg.norm(g_free) * g_mag
    v0 = core[:3]
    for _ in range(3):  # |g| fixed: its direction in the tangent plane
        e1 = np.cross(g, [1.0, 0.0, 0.0] if abs(g[0]) < 0.9 * g_mag else [0.0, 1.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(g / g_mag, e1)
        basis = g_mag * np.c_[e1, e2]
        core, P, r, cov = _solve(S, c, t, w, tr, n_tr, g, basis)
        g = g + basis @ core[3:5]
        g = g / np.linalg.norm(g) * g_mag
        v0 = core[:3]
    dof = max(r.size * 2 // 3 - (5 + 3 * n_tr), 1)  # rank 2 per observation
    var = max(float(np.sum(r * r)) / dof, noise_rad**2)
    v_sigma = float(np.sqrt(max(np.max(np.diag(cov)[:3]) * var, 0.0)))
    rms = float(np.sqrt(np.sum(r * r) / max(r.size * 2 // 3, 1)))
    if v_sigma > MAX_VELOCITY_SIGMA:
        return None, f"velocity undetermined (sigma {v_sigma:.2f} m/s): keep moving (accelerate)"
    if rms > max_rms_rad:
        return None, f"tracks disagree with the IMU motion ({np.degrees(rms) * 60:.1f} arcmin RMS)"
    depth = np.einsum("ni,ni->n", P[tr] - c - t[:, None] * v0 - 0.5 * (t**2)[:, None] * g, d)
    if np.median(np.abs(depth)) < MIN_DEPTH_M:  # the scene collapsed onto the cameras
        return None, "the scale is unobservable (no acceleration to fix it): keep moving (accelerate)"
    if np.mean(depth > MIN_DEPTH_M) < 0.9:
        return None, "the points come out behind the cameras"
    K = len(frames) - 1
    T = np.eye(4)
    T[:3, :3] = R_0k[K]
    T[:3, 3] = v0 * t_k[K] + 0.5 * g * t_k[K] ** 2 + alpha[K]
    v_K = v0 + g * t_k[K] + beta[K]
    return ViInitSolution(frames[-1].t_ns, g, T, v_K, uniq[good], P, g_ratio, v_sigma, rms, n_tr), "ok"
