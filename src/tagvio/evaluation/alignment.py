"""Aligning an estimated trajectory to a reference: none, SE(3), Sim(3) (Umeyama), position + yaw.

An alignment is a similarity ``S = (s, R, t)`` mapping the estimate's world frame into the
reference's: an estimated pose ``T = (R_i, p_i)`` becomes ``(R R_i, s R p_i + t)`` (evo's
``PosePath3D.align``: scale the translations, then left-multiply by the rigid part).

- ``se3``/``sim3``: Umeyama's closed form (IEEE PAMI 1991) on the positions, exactly as evo 1.38
  (``evo.core.geometry.umeyama_alignment``), vectorized.
- ``posyaw``: 4 degrees of freedom, a rotation about the reference's z axis (gravity) plus a
  translation, the unobservable directions of a visual-inertial estimate. Closed form: with
  centred positions x (estimate) and y (reference), ``yaw = atan2(sum(x0 y1 - x1 y0), sum(x0 y0 +
  x1 y1))`` and ``t = mean(y) - Rz(yaw) mean(x)``. With one pose the yaw of the pose pair is
  used (rpg_trajectory_evaluation's ``alignPositionYawSingle``); positions without horizontal
  spread are aligned by the orientations (below).
- ``none``: identity.
- **Positions that do not fix the rotation.** A robot standing still, or driving along a line,
  leaves the rotation of a position-based alignment to the estimate's noise (a standing MAV's
  positions spread ~1 mm; Umeyama then returns any rotation, and the rotation "error" comes out
  at 100 degrees). When the reference positions' spread in the directions the rotation needs
  (``se3``/``sim3``: the second principal direction; ``posyaw``: the first horizontal one) is
  under twice the position residual of the position-based alignment, the rotation comes from the
  orientations instead: the chordal mean of ``R_ref_i R_est_i^T`` (``posyaw``: its yaw), the
  translation matching the mean positions, scale 1. :attr:`Alignment.basis` says which, and
  :attr:`Alignment.note` why.

``n_first`` uses only the first K matched poses (evo's ``--n_to_align``); K = 1 with ``se3``
aligns the first pose exactly (rpg's "first_frame").
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from tagvio.errors import EvaluationError

__all__ = ["ALIGN_METHODS", "AlignMethod", "Alignment", "align", "align_posyaw", "umeyama"]

FloatArray = NDArray[np.float64]
AlignMethod = Literal["none", "se3", "sim3", "posyaw"]
ALIGN_METHODS: tuple[str, ...] = ("none", "se3", "sim3", "posyaw")


@dataclass(frozen=True)
class Alignment:
    """A similarity from the estimate's world frame into the reference's: ``p_ref = s R p + t``."""

    method: str
    R: FloatArray
    t: FloatArray
    s: float
    n_used: int
    basis: str = "positions"  # what fixed the rotation: "positions", or "orientations" (module doc)
    note: str | None = None  # why the orientations did

    def matrix(self) -> FloatArray:
        """The (4, 4) Sim(3) matrix ``[[s R, t], [0, 1]]`` (evo's ``alignment_transformation_sim3``)."""
        M = np.eye(4)
        M[:3, :3] = self.s * self.R
        M[:3, 3] = self.t
        return M

    def apply(self, T: FloatArray) -> FloatArray:
        """Aligned poses (N, 4, 4): rotation ``R R_i``, translation ``s R p_i + t``."""
        out = np.array(T, dtype=np.float64, copy=True)
        out[..., :3, :3] = np.einsum("ij,...jk->...ik", self.R, T[..., :3, :3])
        out[..., :3, 3] = self.apply_points(T[..., :3, 3])
        return out

    def apply_points(self, p: FloatArray) -> FloatArray:
        """Aligned points (..., 3): ``s R p + t``."""
        return np.einsum("ij,...j->...i", self.R, self.s * np.asarray(p, dtype=np.float64)) + self.t

    def yaw_deg(self) -> float:
        """Rotation about z of the alignment, in degrees (for reports)."""
        return float(np.degrees(np.arctan2(self.R[1, 0], self.R[0, 0])))

    def to_dict(self) -> dict[str, object]:
        return {
            "method": self.method,
            "rotation": self.R.tolist(),
            "translation_m": self.t.tolist(),
            "scale": self.s,
            "n_used": self.n_used,
            "basis": self.basis,
            **({"note": self.note} if self.note else {}),
        }


def umeyama(x: FloatArray, y: FloatArray, with_scale: bool = False) -> tuple[FloatArray, FloatArray, float]:
    """Least-squares ``(R, t, s)`` with ``y ~= s R x + t`` for points x, y (N, 3) (Umeyama 1991).

    Raises :class:`EvaluationError` when the points are degenerate (fewer than two non-zero
    singular values of the cross-covariance: all coincident or collinear).
    """
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    if x.shape != y.shape or x.ndim != 2 or x.shape[1] != 3:
        raise EvaluationError(f"umeyama: point sets must both be (N, 3), got {x.shape} and {y.shape}")
    n = x.shape[0]
    mx = x.mean(axis=0)
    my = y.mean(axis=0)
    xc = x - mx
    yc = y - my
    sigma_x = float(np.sum(xc * xc)) / n
    cov = (yc.T @ xc) / n
    u, d, vt = np.linalg.svd(cov)
    if np.count_nonzero(d > np.finfo(d.dtype).eps) < 2:
        raise EvaluationError(
            f"alignment: the {n} positions used are degenerate (coincident or collinear), so a rotation "
            "cannot be estimated; use more poses (--n-align), --align posyaw or --align none"
        )
    S = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0.0:
        S[2, 2] = -1.0
    R = u @ S @ vt
    s = float(np.trace(np.diag(d) @ S) / sigma_x) if with_scale else 1.0
    t = my - s * (R @ mx)
    return R, t, s


def _rz(yaw: float) -> FloatArray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def align_posyaw(
    x: FloatArray, y: FloatArray, R_x0: FloatArray | None = None, R_y0: FloatArray | None = None
) -> tuple[FloatArray, FloatArray]:
    """Yaw rotation ``Rz`` and translation t with ``y ~= Rz x + t`` for points x, y (N, 3).

    ``R_x0``/``R_y0`` (3, 3), the orientations of the first pose pair, give the yaw when the
    points have no horizontal spread (or N = 1).
    """
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    mx = x.mean(axis=0)
    my = y.mean(axis=0)
    xc = x - mx
    yc = y - my
    num = float(np.sum(xc[:, 0] * yc[:, 1] - xc[:, 1] * yc[:, 0]))
    den = float(np.sum(xc[:, 0] * yc[:, 0] + xc[:, 1] * yc[:, 1]))
    spread = float(np.sqrt(np.sum(xc[:, :2] ** 2) * np.sum(yc[:, :2] ** 2)))
    if x.shape[0] >= 2 and np.hypot(num, den) > 1e-9 * max(spread, 1e-300) and spread > 1e-12:
        yaw = float(np.arctan2(num, den))
    elif R_x0 is not None and R_y0 is not None:
        dR = R_y0 @ R_x0.T
        yaw = float(np.arctan2(dR[1, 0], dR[0, 0]))
    else:
        raise EvaluationError(
            "alignment: the positions used have no horizontal spread, so a yaw cannot be estimated "
            "from them; use more poses (--n-align) or --align none"
        )
    Rz = _rz(yaw)
    return Rz, my - Rz @ mx


def align(est: FloatArray, ref: FloatArray, method: str = "se3", n_first: int | None = None) -> Alignment:
    """The alignment of matched estimated poses ``est`` to ``ref`` (both (N, 4, 4)).

    ``method`` is one of "none", "se3", "sim3", "posyaw"; ``n_first`` uses only the first K poses.
    Apply it with :meth:`Alignment.apply`.
    """
    est = np.asarray(est, dtype=np.float64)
    ref = np.asarray(ref, dtype=np.float64)
    if est.shape != ref.shape or est.ndim != 3 or est.shape[1:] != (4, 4):
        raise EvaluationError(
            f"align: estimate and reference must be matched (N, 4, 4) poses of the same length, "
            f"got {est.shape} and {ref.shape}; associate them first"
        )
    if method not in ALIGN_METHODS:
        raise EvaluationError(f"align: unknown method {method!r}; choose one of {', '.join(ALIGN_METHODS)}")
    n = est.shape[0]
    if n_first is not None:
        if n_first < 1:
            raise EvaluationError(f"align: n_first must be >= 1, got {n_first}")
        n = min(n, int(n_first))
    x = est[:n, :3, 3]
    y = ref[:n, :3, 3]
    if method == "none":
        return Alignment("none", np.eye(3), np.zeros(3), 1.0, 0)
    if method == "se3" and n == 1:
        R = ref[0, :3, :3] @ est[0, :3, :3].T
        return Alignment("se3", R, ref[0, :3, 3] - R @ est[0, :3, 3], 1.0, 1)
    degenerate = False  # the positions fix no rotation at all (Umeyama refuses them)
    try:
        if method == "posyaw":
            R, t = align_posyaw(x, y, est[0, :3, :3], ref[0, :3, :3])
            s = 1.0
        else:
            R, t, s = umeyama(x, y, with_scale=method == "sim3")
    except EvaluationError:
        if n < 2:
            raise
        degenerate = True
        R, t, s = np.eye(3), y.mean(axis=0) - x.mean(axis=0), 1.0  # only for the note's residual
    if n >= 2:
        resid = float(np.sqrt(np.mean(np.sum((y - (s * x @ R.T + t)) ** 2, axis=1))))
        yc = y - y.mean(axis=0)
        if method == "posyaw":
            sv = np.linalg.svd(yc[:, :2], compute_uv=False) / np.sqrt(n)
            spread, which = float(sv[0]), "horizontally"
        else:
            sv = np.linalg.svd(yc, compute_uv=False) / np.sqrt(n)
            spread, which = float(sv[1]), "in their second principal direction"
        if degenerate or spread < 2.0 * resid or spread <= 1e-9 * max(float(sv[0]), 1e-300):
            return _by_orientations(method, est[:n], ref[:n], spread, resid, which)
    if method == "sim3" and not (np.isfinite(s) and s > 0.0):
        raise EvaluationError(f"alignment: Sim(3) scale is {s}; the estimate has no spatial extent")
    return Alignment(method, R, t, s, n)


def _by_orientations(method: str, est: FloatArray, ref: FloatArray, spread: float, resid: float,
                     which: str) -> Alignment:
    """The alignment whose rotation is the chordal mean of ``R_ref_i R_est_i^T`` (``posyaw``: its
    yaw), translation matching the mean positions, scale 1 (module docstring)."""
    M = np.einsum("nij,nkj->ik", ref[:, :3, :3], est[:, :3, :3])
    if method == "posyaw":
        R = _rz(float(np.arctan2(M[1, 0] - M[0, 1], M[0, 0] + M[1, 1])))
    else:
        u, _, vt = np.linalg.svd(M)
        S = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt)) or 1.0])
        R = u @ S @ vt
    t = ref[:, :3, 3].mean(axis=0) - R @ est[:, :3, 3].mean(axis=0)
    note = (f"the reference positions spread {1e3 * spread:.2f} mm (RMS) {which}, under twice the "
            f"position residual of a position-based alignment ({1e3 * resid:.2f} mm): they do not fix "
            f"the rotation, so it was aligned by the orientations"
            + (" (scale 1)" if method == "sim3" else ""))
    return Alignment(method, R, t, 1.0, est.shape[0], basis="orientations", note=note)
