"""Absolute trajectory error (ATE), per-axis errors with 3-sigma bounds, and NEES.

Inputs are matched, already aligned poses ``T_est``, ``T_ref`` (N, 4, 4) (see
:mod:`tagvio.evaluation.association` and :mod:`tagvio.evaluation.alignment`). Definitions, with
their formulas and how they relate to evo and rpg_trajectory_evaluation, are in docs/metrics.md.

- ATE translation error ``e_i = |p_est_i - p_ref_i|`` (m), rotation error ``angle(R_est_i^T
  R_ref_i)`` (deg): evo's APE ``translation_part`` and ``rotation_angle_deg``.
- NEES with the estimate's covariance in GTSAM's tangent ``[omega, v]`` with right perturbation:
  ``T_est = T_ref Exp(xi)``, ``xi = Log(T_ref^-1 T_est)``, ``NEES = xi^T P^-1 xi`` (6 DoF), and its
  rotation-only and position-only parts (3 DoF each). A left-multiplied SE(3) alignment leaves
  ``xi`` and ``P`` unchanged; a scale does not (NEES after a Sim(3) alignment is approximate).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from tagvio.errors import EvaluationError
from tagvio.geometry.lie import se3_inv, se3_log, so3_log

__all__ = [
    "AteResult",
    "AxisErrors",
    "ErrorStats",
    "NeesResult",
    "ate",
    "axis_errors",
    "check_matched",
    "nees",
    "rotation_angle_deg",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True)
class ErrorStats:
    """Statistics of an error array, as evo computes them (std is the population std)."""

    rmse: float
    mean: float
    median: float
    std: float
    min: float
    max: float
    n: int

    @classmethod
    def of(cls, e: FloatArray, what: str = "error") -> ErrorStats:
        e = np.asarray(e, dtype=np.float64)
        if e.size == 0:
            raise EvaluationError(f"{what}: no values to compute statistics from")
        if not np.all(np.isfinite(e)):
            raise EvaluationError(f"{what}: {int(np.sum(~np.isfinite(e)))} value(s) are NaN or infinite")
        return cls(
            rmse=math.sqrt(float(np.mean(e * e))),
            mean=float(np.mean(e)),
            median=float(np.median(e)),
            std=float(np.std(e)),
            min=float(np.min(e)),
            max=float(np.max(e)),
            n=int(e.size),
        )

    def to_dict(self) -> dict[str, float | int]:
        return {
            "rmse": self.rmse,
            "mean": self.mean,
            "median": self.median,
            "std": self.std,
            "min": self.min,
            "max": self.max,
            "n": self.n,
        }


def check_matched(est: FloatArray, ref: FloatArray, what: str) -> tuple[FloatArray, FloatArray]:
    """Both (N, 4, 4), same N >= 2, finite; raises :class:`EvaluationError` naming ``what``."""
    est = np.asarray(est, dtype=np.float64)
    ref = np.asarray(ref, dtype=np.float64)
    if est.ndim != 3 or est.shape[1:] != (4, 4) or ref.ndim != 3 or ref.shape[1:] != (4, 4):
        raise EvaluationError(f"{what}: poses must be (N, 4, 4) arrays, got {est.shape} and {ref.shape}")
    if est.shape[0] != ref.shape[0]:
        raise EvaluationError(
            f"{what}: estimate has {est.shape[0]} poses but reference has {ref.shape[0]}; "
            "associate them by time first (tagvio.evaluation.associate)"
        )
    if est.shape[0] < 2:
        raise EvaluationError(f"{what}: {est.shape[0]} matched pose(s); at least two are needed")
    for name, a in (("estimate", est), ("reference", ref)):
        bad = ~np.all(np.isfinite(a.reshape(a.shape[0], -1)), axis=1)
        if np.any(bad):
            raise EvaluationError(f"{what}: {name} pose {int(np.argmax(bad))} has NaN or infinite entries")
    return est, ref


def rotation_angle_deg(R: FloatArray) -> FloatArray:
    """Rotation angles (deg) of rotation matrices (..., 3, 3): ``|Log(R)|``, computed as
    ``atan2(|vee(R - R^T)| / 2, (trace(R) - 1) / 2)``, accurate at small angles and near 180 deg."""
    R = np.asarray(R, dtype=np.float64)
    wx = R[..., 2, 1] - R[..., 1, 2]
    wy = R[..., 0, 2] - R[..., 2, 0]
    wz = R[..., 1, 0] - R[..., 0, 1]
    s = 0.5 * np.sqrt(wx * wx + wy * wy + wz * wz)
    c = 0.5 * (R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2] - 1.0)
    return np.degrees(np.arctan2(s, c))


@dataclass(frozen=True)
class AteResult:
    """Absolute trajectory error per matched pose and its statistics."""

    t_ns: IntArray
    trans_err_m: FloatArray
    rot_err_deg: FloatArray
    trans: ErrorStats
    rot: ErrorStats

    def to_dict(self) -> dict[str, object]:
        return {"translation_m": self.trans.to_dict(), "rotation_deg": self.rot.to_dict()}


def ate(est: FloatArray, ref: FloatArray, t_ns: IntArray | None = None) -> AteResult:
    """ATE of aligned, matched poses ``est`` against ``ref`` (N, 4, 4); ``t_ns`` (N,) for plots."""
    est, ref = check_matched(est, ref, "ATE")
    e_t = np.linalg.norm(est[:, :3, 3] - ref[:, :3, 3], axis=1)
    dR = np.swapaxes(est[:, :3, :3], 1, 2) @ ref[:, :3, :3]
    e_r = rotation_angle_deg(dR)
    t = np.arange(est.shape[0], dtype=np.int64) if t_ns is None else np.asarray(t_ns, dtype=np.int64)
    return AteResult(t, e_t, e_r, ErrorStats.of(e_t, "ATE translation"), ErrorStats.of(e_r, "ATE rotation"))


@dataclass(frozen=True)
class AxisErrors:
    """Estimate minus truth per axis, with 1-sigma where covariance exists.

    ``dp_w`` (N, 3) m: position error in the world frame, ``p_est - p_ref``; ``sigma_p_w`` (N, 3)
    the standard deviations of ``R_est v`` (the position perturbation mapped to world).
    ``dtheta_b`` (N, 3) rad: rotation error ``Log(R_ref^T R_est)`` in the body frame;
    ``sigma_theta_b`` (N, 3) from the omega block. Sigmas are None without covariance.
    """

    t_ns: IntArray
    dp_w: FloatArray
    dtheta_b: FloatArray
    sigma_p_w: FloatArray | None
    sigma_theta_b: FloatArray | None


def _check_cov(cov: FloatArray, n: int) -> FloatArray:
    cov = np.asarray(cov, dtype=np.float64)
    if cov.shape != (n, 6, 6):
        raise EvaluationError(f"covariance: expected shape ({n}, 6, 6), got {cov.shape}")
    if not np.all(np.isfinite(cov)):
        raise EvaluationError("covariance: has NaN or infinite entries")
    return cov


def axis_errors(
    est: FloatArray, ref: FloatArray, cov: FloatArray | None = None, t_ns: IntArray | None = None
) -> AxisErrors:
    """Per-axis errors of aligned, matched poses, with sigmas from ``cov`` (N, 6, 6) if given."""
    est, ref = check_matched(est, ref, "axis errors")
    n = est.shape[0]
    dp = est[:, :3, 3] - ref[:, :3, 3]
    dth = so3_log(np.swapaxes(ref[:, :3, :3], 1, 2) @ est[:, :3, :3])
    sp = st = None
    if cov is not None:
        P = _check_cov(cov, n)
        R = est[:, :3, :3]
        Pw = R @ P[:, 3:, 3:] @ np.swapaxes(R, 1, 2)
        sp = np.sqrt(np.clip(np.diagonal(Pw, axis1=1, axis2=2), 0.0, None))
        st = np.sqrt(np.clip(np.diagonal(P[:, :3, :3], axis1=1, axis2=2), 0.0, None))
    t = np.arange(n, dtype=np.int64) if t_ns is None else np.asarray(t_ns, dtype=np.int64)
    return AxisErrors(t, dp, dth, sp, st)


@dataclass(frozen=True)
class NeesResult:
    """NEES per matched pose: full pose (6 DoF), rotation (3) and position (3) parts.

    ``bounds_*`` are the two-sided 95 % chi-square bounds of the mean NEES over N poses
    (``chi2.ppf([0.025, 0.975], N * dof) / N``); a consistent estimator's mean lies inside.
    """

    t_ns: IntArray
    nees: FloatArray
    nees_rot: FloatArray
    nees_pos: FloatArray
    mean: float
    mean_rot: float
    mean_pos: float
    bounds_6: tuple[float, float]
    bounds_3: tuple[float, float]

    def to_dict(self) -> dict[str, object]:
        return {
            "mean_pose_6dof": self.mean,
            "mean_rotation_3dof": self.mean_rot,
            "mean_position_3dof": self.mean_pos,
            "bounds95_mean_6dof": list(self.bounds_6),
            "bounds95_mean_3dof": list(self.bounds_3),
            "n": int(self.nees.size),
        }


def _quad(xi: FloatArray, P: FloatArray) -> FloatArray:
    try:
        sol = np.linalg.solve(P, xi[..., None])[..., 0]
    except np.linalg.LinAlgError as exc:
        raise EvaluationError(f"NEES: a covariance block is singular ({exc}); NEES needs P > 0") from exc
    return np.einsum("...i,...i->...", xi, sol)


def nees(est: FloatArray, ref: FloatArray, cov: FloatArray, t_ns: IntArray | None = None) -> NeesResult:
    """NEES of matched poses ``est`` with covariances ``cov`` (N, 6, 6) against truth ``ref``.

    ``xi = Log(T_ref^-1 T_est) = [omega, v]`` (right perturbation, GTSAM order).
    """
    est, ref = check_matched(est, ref, "NEES")
    n = est.shape[0]
    P = _check_cov(cov, n)
    xi = se3_log(se3_inv(ref) @ est)
    e6 = _quad(xi, P)
    er = _quad(xi[:, :3], P[:, :3, :3])
    ep = _quad(xi[:, 3:], P[:, 3:, 3:])
    from scipy.stats import chi2  # here: scipy.stats costs ~1 s to import (start-up of every command)

    b6 = chi2.ppf([0.025, 0.975], n * 6) / n
    b3 = chi2.ppf([0.025, 0.975], n * 3) / n
    t = np.arange(n, dtype=np.int64) if t_ns is None else np.asarray(t_ns, dtype=np.int64)
    return NeesResult(
        t_ns=t,
        nees=e6,
        nees_rot=er,
        nees_pos=ep,
        mean=float(np.mean(e6)),
        mean_rot=float(np.mean(er)),
        mean_pos=float(np.mean(ep)),
        bounds_6=(float(b6[0]), float(b6[1])),
        bounds_3=(float(b3[0]), float(b3[1])),
    )
