"""SO(3) and SE(3): the one module that owns rotation and rigid-transform math.

Every function is vectorized over leading batch axes, like scipy's ``Rotation``: a rotation is an
array ``(..., 3, 3)``, a rigid transform an array ``(..., 4, 4)``, a tangent vector of SO(3)
``(..., 3)`` and one of SE(3) ``(..., 6)``.

Tangent ordering follows GTSAM's ``Pose3``: ``xi = [omega, v]`` (rotation first, then
translation), and perturbations are on the right, ``T * Exp(xi)``, as in GTSAM.

Jacobians:
- right Jacobian ``Jr(x)``: ``Exp(x + d) ~= Exp(x) Exp(Jr(x) d)``
- left Jacobian ``Jl(x)``: ``Exp(x + d) ~= Exp(Jl(x) d) Exp(x)``; ``Jl(x) == Jr(-x)``.

Quaternion order is always in the name: ``quat_xyzw`` or ``quat_wxyz``. Quaternions returned
by this module are unit and canonical (``w >= 0``).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tagvio.errors import GeometryError

if TYPE_CHECKING:
    from scipy.spatial.transform import Rotation

__all__ = [
    "interpolate_poses",
    "matrix_to_quat_wxyz",
    "matrix_to_quat_xyzw",
    "quat_wxyz_to_matrix",
    "quat_xyzw_to_matrix",
    "se3_adjoint",
    "se3_apply",
    "se3_exp",
    "se3_from_pos_quat_xyzw",
    "se3_from_rt",
    "se3_interpolate",
    "se3_inv",
    "se3_left_jacobian",
    "se3_log",
    "se3_right_jacobian",
    "se3_to_pos_quat_xyzw",
    "skew",
    "so3_exp",
    "so3_left_jacobian",
    "so3_left_jacobian_inv",
    "so3_log",
    "so3_right_jacobian",
    "so3_right_jacobian_inv",
    "vee",
]

FloatArray = NDArray[np.float64]


def _rotation() -> type[Rotation]:
    """scipy's ``Rotation``, imported at first use: ``scipy.spatial`` costs ~0.4 s of import,
    which every process (the matching process among them) paid at start-up for a few calls."""
    from scipy.spatial.transform import Rotation

    return Rotation

_SMALL = 1e-5  # below this angle (rad) the series expansions are used


def _as_float(x: ArrayLike, last: tuple[int, ...], name: str) -> FloatArray:
    a = np.asarray(x, dtype=np.float64)
    if a.shape[a.ndim - len(last) :] != last:
        raise GeometryError(f"{name}: expected shape (..., {', '.join(map(str, last))}), got {a.shape}")
    return a


# --------------------------------------------------------------------------------------------- SO(3)


def skew(v: ArrayLike) -> FloatArray:
    """The cross-product matrix ``[v]x`` of ``v`` (..., 3) -> (..., 3, 3)."""
    v = _as_float(v, (3,), "skew")
    out = np.zeros((*v.shape[:-1], 3, 3))
    out[..., 0, 1] = -v[..., 2]
    out[..., 0, 2] = v[..., 1]
    out[..., 1, 0] = v[..., 2]
    out[..., 1, 2] = -v[..., 0]
    out[..., 2, 0] = -v[..., 1]
    out[..., 2, 1] = v[..., 0]
    return out


def vee(m: ArrayLike) -> FloatArray:
    """Inverse of :func:`skew`: (..., 3, 3) -> (..., 3)."""
    m = _as_float(m, (3, 3), "vee")
    return np.stack([m[..., 2, 1], m[..., 0, 2], m[..., 1, 0]], axis=-1)


def _theta(phi: FloatArray) -> tuple[FloatArray, FloatArray]:
    theta = np.linalg.norm(phi, axis=-1)
    return theta, theta < _SMALL


def so3_exp(phi: ArrayLike) -> FloatArray:
    """Exponential map (Rodrigues): rotation vector (..., 3) -> rotation matrix (..., 3, 3)."""
    phi = _as_float(phi, (3,), "so3_exp")
    theta, small = _theta(phi)
    th = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(th) / th)
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(th)) / th**2)
    k = skew(phi)
    eye = np.broadcast_to(np.eye(3), k.shape)
    return eye + a[..., None, None] * k + b[..., None, None] * (k @ k)


def so3_log(R: ArrayLike) -> FloatArray:
    """Logarithm map: rotation matrix (..., 3, 3) -> rotation vector (..., 3), angle in [0, pi]."""
    R = _as_float(R, (3, 3), "so3_log")
    if not np.all(np.isfinite(R)):
        raise GeometryError("so3_log: rotation matrix has NaN or infinite entries")
    flat = R.reshape(-1, 3, 3)
    out = _rotation().from_matrix(flat).as_rotvec()
    return out.reshape((*R.shape[:-2], 3))


def so3_right_jacobian(phi: ArrayLike) -> FloatArray:
    """Right Jacobian of SO(3) at ``phi`` (..., 3) -> (..., 3, 3)."""
    phi = _as_float(phi, (3,), "so3_right_jacobian")
    theta, small = _theta(phi)
    th = np.where(small, 1.0, theta)
    a = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(th)) / th**2)
    b = np.where(small, 1.0 / 6.0 - theta**2 / 120.0, (th - np.sin(th)) / th**3)
    k = skew(phi)
    eye = np.broadcast_to(np.eye(3), k.shape)
    return eye - a[..., None, None] * k + b[..., None, None] * (k @ k)


def so3_left_jacobian(phi: ArrayLike) -> FloatArray:
    """Left Jacobian of SO(3): ``Jl(phi) = Jr(-phi)``."""
    return so3_right_jacobian(-np.asarray(phi, dtype=np.float64))


def so3_right_jacobian_inv(phi: ArrayLike) -> FloatArray:
    """Inverse of the right Jacobian of SO(3), in closed form (valid for angles below 2 pi)."""
    phi = _as_float(phi, (3,), "so3_right_jacobian_inv")
    theta, small = _theta(phi)
    th = np.where(small, 1.0, theta)
    c = np.where(
        small,
        1.0 / 12.0 + theta**2 / 720.0,
        1.0 / th**2 - (1.0 + np.cos(th)) / (2.0 * th * np.sin(np.where(small, 1.0, th))),
    )
    k = skew(phi)
    eye = np.broadcast_to(np.eye(3), k.shape)
    return eye + 0.5 * k + c[..., None, None] * (k @ k)


def so3_left_jacobian_inv(phi: ArrayLike) -> FloatArray:
    """Inverse of the left Jacobian of SO(3)."""
    return so3_right_jacobian_inv(-np.asarray(phi, dtype=np.float64))


# --------------------------------------------------------------------------------------------- SE(3)


def se3_from_rt(R: ArrayLike, t: ArrayLike) -> FloatArray:
    """Assemble (..., 4, 4) transforms from rotations (..., 3, 3) and translations (..., 3)."""
    R = _as_float(R, (3, 3), "se3_from_rt: R")
    t = _as_float(t, (3,), "se3_from_rt: t")
    shape = np.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    T = np.zeros((*shape, 4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def se3_inv(T: ArrayLike) -> FloatArray:
    """Inverse of rigid transforms (..., 4, 4), exact (no general matrix inversion)."""
    T = _as_float(T, (4, 4), "se3_inv")
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    return se3_from_rt(Rt, -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3]))


def se3_apply(T: ArrayLike, p: ArrayLike) -> FloatArray:
    """Apply transforms (..., 4, 4) to points (..., 3), broadcasting batch axes: ``R p + t``."""
    T = _as_float(T, (4, 4), "se3_apply: T")
    p = _as_float(p, (3,), "se3_apply: p")
    return np.einsum("...ij,...j->...i", T[..., :3, :3], p) + T[..., :3, 3]


def se3_exp(xi: ArrayLike) -> FloatArray:
    """Exponential map of SE(3): ``xi = [omega, v]`` (..., 6) -> (..., 4, 4)."""
    xi = _as_float(xi, (6,), "se3_exp")
    omega, v = xi[..., :3], xi[..., 3:]
    return se3_from_rt(so3_exp(omega), np.einsum("...ij,...j->...i", so3_left_jacobian(omega), v))


def se3_log(T: ArrayLike) -> FloatArray:
    """Logarithm map of SE(3): (..., 4, 4) -> ``xi = [omega, v]`` (..., 6)."""
    T = _as_float(T, (4, 4), "se3_log")
    omega = so3_log(T[..., :3, :3])
    v = np.einsum("...ij,...j->...i", so3_left_jacobian_inv(omega), T[..., :3, 3])
    return np.concatenate([omega, v], axis=-1)


def se3_adjoint(T: ArrayLike) -> FloatArray:
    """Adjoint (..., 6, 6) for ``xi = [omega, v]``: ``T Exp(xi) T^-1 = Exp(Ad_T xi)``."""
    T = _as_float(T, (4, 4), "se3_adjoint")
    R, t = T[..., :3, :3], T[..., :3, 3]
    ad = np.zeros((*T.shape[:-2], 6, 6))
    ad[..., :3, :3] = R
    ad[..., 3:, 3:] = R
    ad[..., 3:, :3] = skew(t) @ R
    return ad


def _se3_q(omega: FloatArray, v: FloatArray) -> FloatArray:
    """The coupling block Q(omega, v) of the left Jacobian of SE(3) (Barfoot, eq. 7.86)."""
    theta = np.linalg.norm(omega, axis=-1)
    # The closed forms of c2 and c3 cancel catastrophically below ~1e-2 rad: use their series there.
    small = theta < 1e-2
    th = np.where(small, 1.0, theta)
    t2 = theta**2
    c1 = np.where(small, 1.0 / 6.0 - t2 / 120.0 + t2**2 / 5040.0, (th - np.sin(th)) / th**3)
    c2 = np.where(
        small, 1.0 / 24.0 - t2 / 720.0 + t2**2 / 40320.0, (th**2 + 2.0 * np.cos(th) - 2.0) / (2.0 * th**4)
    )
    c3 = np.where(
        small,
        1.0 / 120.0 - t2 / 2520.0 + t2**2 / 120960.0,
        (2.0 * th - 3.0 * np.sin(th) + th * np.cos(th)) / (2.0 * th**5),
    )
    W = skew(omega)
    V = skew(v)
    WV = W @ V
    VW = V @ W
    WVW = WV @ W
    return (
        0.5 * V
        + c1[..., None, None] * (WV + VW + WVW)
        + c2[..., None, None] * (W @ WV + VW @ W - 3.0 * WVW)
        + c3[..., None, None] * (WVW @ W + W @ WVW)
    )


def se3_left_jacobian(xi: ArrayLike) -> FloatArray:
    """Left Jacobian of SE(3) at ``xi = [omega, v]``: (..., 6) -> (..., 6, 6)."""
    xi = _as_float(xi, (6,), "se3_left_jacobian")
    omega, v = xi[..., :3], xi[..., 3:]
    jl = so3_left_jacobian(omega)
    out = np.zeros((*xi.shape[:-1], 6, 6))
    out[..., :3, :3] = jl
    out[..., 3:, 3:] = jl
    out[..., 3:, :3] = _se3_q(omega, v)
    return out


def se3_right_jacobian(xi: ArrayLike) -> FloatArray:
    """Right Jacobian of SE(3): ``Jr(xi) = Jl(-xi)``."""
    return se3_left_jacobian(-np.asarray(xi, dtype=np.float64))


def se3_interpolate(T0: ArrayLike, T1: ArrayLike, alpha: ArrayLike) -> FloatArray:
    """Interpolate between transforms: slerp of rotation and linear interpolation of translation.

    ``alpha`` in [0, 1] broadcasts against the batch axes of ``T0`` and ``T1``.
    """
    T0 = _as_float(T0, (4, 4), "se3_interpolate: T0")
    T1 = _as_float(T1, (4, 4), "se3_interpolate: T1")
    a = np.asarray(alpha, dtype=np.float64)
    R0 = T0[..., :3, :3]
    dR = so3_log(np.swapaxes(R0, -1, -2) @ T1[..., :3, :3])
    R = R0 @ so3_exp(a[..., None] * dR)
    t = (1.0 - a[..., None]) * T0[..., :3, 3] + a[..., None] * T1[..., :3, 3]
    return se3_from_rt(R, t)


def interpolate_poses(t_query_ns: ArrayLike, t_ns: ArrayLike, T: ArrayLike) -> FloatArray:
    """Poses of a trajectory ``(t_ns (N,), T (N, 4, 4))`` at ``t_query_ns`` (M,) -> (M, 4, 4).

    Times are integers of nanoseconds; queries must lie within ``[t_ns[0], t_ns[-1]]``.
    """
    tq = np.asarray(t_query_ns, dtype=np.int64)
    ts = np.asarray(t_ns, dtype=np.int64)
    T = _as_float(T, (4, 4), "interpolate_poses: T")
    if ts.ndim != 1 or T.shape[0] != ts.shape[0] or ts.shape[0] < 2:
        raise GeometryError("interpolate_poses: need at least two poses with one time each")
    if np.any(np.diff(ts) <= 0):
        raise GeometryError("interpolate_poses: times must be strictly increasing")
    if tq.size and (tq.min() < ts[0] or tq.max() > ts[-1]):
        raise GeometryError("interpolate_poses: query times outside the trajectory's time span")
    rel = (ts - ts[0]).astype(np.float64)
    q_rel = (tq - ts[0]).astype(np.float64)
    from scipy.spatial.transform import Slerp

    rot = Slerp(rel, _rotation().from_matrix(T[:, :3, :3]))(q_rel).as_matrix()
    pos = np.stack([np.interp(q_rel, rel, T[:, k, 3]) for k in range(3)], axis=-1)
    return se3_from_rt(rot, pos)


# ---------------------------------------------------------------------------------------- quaternions


def _canonical_xyzw(q: FloatArray) -> FloatArray:
    return np.where(q[..., 3:4] < 0.0, -q, q)


def _check_unit(q: FloatArray, name: str, tol: float) -> FloatArray:
    if not np.all(np.isfinite(q)):
        raise GeometryError(f"{name}: quaternion has NaN or infinite entries")
    n = np.linalg.norm(q, axis=-1)
    if np.any(np.abs(n - 1.0) > tol):
        worst = float(np.max(np.abs(n - 1.0)))
        raise GeometryError(f"{name}: quaternion norm differs from 1 by {worst:.3g} (tolerance {tol:g})")
    return q / n[..., None]


def quat_xyzw_to_matrix(q: ArrayLike, *, tol: float = 1e-3) -> FloatArray:
    """Unit quaternions ``[x, y, z, w]`` (..., 4) -> rotation matrices (..., 3, 3).

    Quaternions whose norm is off by more than ``tol`` are rejected (not silently normalized).
    """
    qa = _check_unit(_as_float(q, (4,), "quat_xyzw_to_matrix"), "quat_xyzw_to_matrix", tol)
    return _rotation().from_quat(qa.reshape(-1, 4)).as_matrix().reshape((*qa.shape[:-1], 3, 3))


def quat_wxyz_to_matrix(q: ArrayLike, *, tol: float = 1e-3) -> FloatArray:
    """Unit quaternions ``[w, x, y, z]`` (..., 4) -> rotation matrices (..., 3, 3)."""
    qa = _as_float(q, (4,), "quat_wxyz_to_matrix")
    return quat_xyzw_to_matrix(np.roll(qa, -1, axis=-1), tol=tol)


def matrix_to_quat_xyzw(R: ArrayLike) -> FloatArray:
    """Rotation matrices (..., 3, 3) -> canonical unit quaternions ``[x, y, z, w]`` (..., 4)."""
    Ra = _as_float(R, (3, 3), "matrix_to_quat_xyzw")
    if not np.all(np.isfinite(Ra)):
        raise GeometryError("matrix_to_quat_xyzw: rotation matrix has NaN or infinite entries")
    return _canonical_xyzw(_quat_of_matrices(Ra.reshape(-1, 3, 3))).reshape((*Ra.shape[:-2], 4))


def _quat_of_matrices(R: FloatArray) -> FloatArray:
    """Quaternions ``[x, y, z, w]`` (N, 4) of matrices (N, 3, 3) by the method scipy's
    ``Rotation.from_matrix`` uses (the largest of trace and diagonal picks the formula; measured
    bitwise equal to scipy 1.17's on 10,000 random rotations; scipy projects a matrix off
    orthogonality first, this takes the formula's quaternion), without its object: one matrix
    45 -> 7.5 us (a trajectory line of every state in the run)."""
    if R.shape[0] == 1:  # one matrix (the common call): the same arithmetic on Python floats
        return np.array([_quat_of_matrix(R[0].tolist())])
    tr = R[:, 0, 0] + R[:, 1, 1] + R[:, 2, 2]
    choice = np.stack([R[:, 0, 0], R[:, 1, 1], R[:, 2, 2], tr], axis=1).argmax(axis=1)
    q = np.empty((R.shape[0], 4))
    for c in np.unique(choice).tolist():
        m = choice == c
        Rm, qm = R[m], np.empty((int(m.sum()), 4))
        if c == 3:
            qm[:, 0] = Rm[:, 2, 1] - Rm[:, 1, 2]
            qm[:, 1] = Rm[:, 0, 2] - Rm[:, 2, 0]
            qm[:, 2] = Rm[:, 1, 0] - Rm[:, 0, 1]
            qm[:, 3] = 1.0 + tr[m]
        else:
            i, j, k = c, (c + 1) % 3, (c + 2) % 3
            qm[:, i] = 1.0 - tr[m] + 2.0 * Rm[:, i, i]
            qm[:, j] = Rm[:, j, i] + Rm[:, i, j]
            qm[:, k] = Rm[:, k, i] + Rm[:, i, k]
            qm[:, 3] = Rm[:, k, j] - Rm[:, j, k]
        q[m] = qm
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _quat_of_matrix(R: list[list[float]]) -> list[float]:
    """:func:`_quat_of_matrices` of one matrix (nested lists), in the same order of operations."""
    tr = R[0][0] + R[1][1] + R[2][2]
    dec = (R[0][0], R[1][1], R[2][2], tr)
    c = max(range(4), key=dec.__getitem__)  # the first of equal largest, as argmax
    q = [0.0, 0.0, 0.0, 0.0]
    if c == 3:
        q = [R[2][1] - R[1][2], R[0][2] - R[2][0], R[1][0] - R[0][1], 1.0 + tr]
    else:
        i, j, k = c, (c + 1) % 3, (c + 2) % 3
        q[i] = 1.0 - tr + 2.0 * R[i][i]
        q[j] = R[j][i] + R[i][j]
        q[k] = R[k][i] + R[i][k]
        q[3] = R[k][j] - R[j][k]
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return [x / n for x in q]


def matrix_to_quat_wxyz(R: ArrayLike) -> FloatArray:
    """Rotation matrices (..., 3, 3) -> canonical unit quaternions ``[w, x, y, z]`` (..., 4)."""
    return matrix_to_quat_xyzw(R)[..., [3, 0, 1, 2]]


def se3_from_pos_quat_xyzw(p: ArrayLike, q_xyzw: ArrayLike, *, tol: float = 1e-3) -> FloatArray:
    """Transforms (..., 4, 4) from positions (..., 3) and quaternions ``[x, y, z, w]`` (..., 4)."""
    return se3_from_rt(quat_xyzw_to_matrix(q_xyzw, tol=tol), p)


def se3_to_pos_quat_xyzw(T: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Positions (..., 3) and canonical quaternions ``[x, y, z, w]`` (..., 4) of transforms."""
    Ta = _as_float(T, (4, 4), "se3_to_pos_quat_xyzw")
    return Ta[..., :3, 3].copy(), matrix_to_quat_xyzw(Ta[..., :3, :3])
