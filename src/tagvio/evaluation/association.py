"""Associating an estimated trajectory with a reference one by timestamp.

The default rule is evo's (``evo.core.sync.associate_trajectories``, nearest-time method, evo
1.38): starting from the trajectory with fewer poses (the estimate when both have as many), each
of its poses takes the pose of the other trajectory nearest in time, provided the two are at most
``max_diff_ns`` apart; on a tie the earlier pose wins. The same pose of the longer trajectory may
be taken twice. ``offset_ns`` is added to the estimate's times before matching (``t_ref ~= t_est
+ offset_ns``), exactly like evo's ``--t_offset``.

With ``interpolate=True`` the reference is instead interpolated (slerp of rotation, linear
translation) at every estimate time that falls inside the reference's time span and whose
bracketing reference poses are at most ``max_gap_ns`` apart (evo interpolates whichever
trajectory is longer; this always interpolates the reference).

Poses are ``T_w_b`` as 4x4 matrices; frames are whatever the trajectories use.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from tagvio.errors import EvaluationError, GeometryError, TrajectoryError
from tagvio.geometry.lie import interpolate_poses, se3_from_pos_quat_xyzw
from tagvio.io.trajectory import Trajectory, time_order

__all__ = ["Association", "associate", "matching_time_indices", "trajectory_matrices"]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

QUAT_NORM_TOL = 1e-3


@dataclass(frozen=True)
class Association:
    """Matched poses of an estimate and a reference, in the row order of the trajectory with fewer
    poses (time order unless its times were kept out of order, as evo keeps them).

    ``t_est_ns``/``t_ref_ns`` (N,) are each trajectory's own times of the matched poses (for an
    interpolated reference ``t_ref_ns = t_est_ns + offset_ns``); ``est_index``/``ref_index`` (N,)
    are the row indices into the input trajectories (``ref_index`` is -1 where the reference was
    interpolated). ``T_est``/``T_ref`` (N, 4, 4) are the poses; ``cov_est`` (N, 6, 6) the
    estimate's covariances, where it carries them.
    """

    t_est_ns: IntArray
    t_ref_ns: IntArray
    est_index: IntArray
    ref_index: IntArray
    T_est: FloatArray
    T_ref: FloatArray
    cov_est: FloatArray | None
    n_est: int
    n_ref: int
    interpolated: bool

    def __len__(self) -> int:
        return int(self.t_est_ns.shape[0])

    @property
    def t_s(self) -> FloatArray:
        """Seconds since the first matched estimate pose (for plots)."""
        return (self.t_est_ns - self.t_est_ns[0]).astype(np.float64) * 1e-9


def trajectory_matrices(traj: Trajectory, name: str) -> FloatArray:
    """Validated (N, 4, 4) poses of a trajectory; ``name`` (e.g. "estimate") is used in messages.

    Rejects fewer than two poses, NaN or infinite values and quaternions whose norm is off by more
    than 1e-3 (they are normalized otherwise). Repeated or out-of-order times are accepted, as evo
    accepts them (the readers' ``on_disorder`` decides whether they reach this point).
    """
    n = len(traj)
    if n < 2:
        raise EvaluationError(f"{name}: has {n} pose(s); at least two are needed to evaluate a trajectory")
    t = np.asarray(traj.t_ns)
    if not np.issubdtype(t.dtype, np.integer):
        raise TrajectoryError(f"{name}: t_ns must be integers of nanoseconds, got dtype {t.dtype}")
    for field, arr in (("position", traj.p), ("quaternion", traj.q_xyzw)):
        bad = ~np.all(np.isfinite(arr), axis=1)
        if np.any(bad):
            i = int(np.argmax(bad))
            raise TrajectoryError(
                f"{name}: {int(bad.sum())} pose(s) have a NaN or infinite {field}, the first is pose {i} "
                f"(t_ns={int(t[i])}); remove them before evaluating"
            )
    norms = np.linalg.norm(traj.q_xyzw, axis=1)
    off = np.abs(norms - 1.0) > QUAT_NORM_TOL
    if np.any(off):
        i = int(np.argmax(off))
        raise TrajectoryError(
            f"{name}: {int(off.sum())} quaternion(s) are not unit (tolerance {QUAT_NORM_TOL:g}), the first "
            f"is pose {i} (t_ns={int(t[i])}) with norm {norms[i]:.6g}; check the column order of the file "
            f"(TUM: qx qy qz qw, EuRoC: qw qx qy qz) or its --format"
        )
    try:
        return se3_from_pos_quat_xyzw(traj.p, traj.q_xyzw, tol=QUAT_NORM_TOL)
    except GeometryError as exc:  # pragma: no cover - guarded by the checks above
        raise TrajectoryError(f"{name}: {exc}") from exc


def matching_time_indices(
    t_short_ns: IntArray, t_long_ns: IntArray, max_diff_ns: int
) -> tuple[IntArray, IntArray]:
    """evo's nearest-time rule, vectorized: indices (short, long) of the matched pairs.

    For each short time the nearest long time within ``max_diff_ns`` is taken. Where ``t_long_ns``
    never decreases (repeats allowed) this is evo's binary search: on a tie the earlier time wins
    (``diff_lb <= diff_ub``); of repeated long times a time above them takes the last copy, one below
    the first, one equal to them the last (the one before it at the very end of ``t_long_ns``). Where
    it goes back, evo falls back to a linear search (``argmin |t_long - t|``: the first pose in file
    order among the nearest), and so does this.
    """
    s = np.asarray(t_short_ns, dtype=np.int64)
    lg = np.asarray(t_long_ns, dtype=np.int64)
    n = lg.shape[0]
    if n > 1 and np.any(np.diff(lg) < 0):
        return _matching_unsorted(s, lg, max_diff_ns)
    in_range = (s >= lg[0] - max_diff_ns) & (s <= lg[-1] + max_diff_ns)
    idx = np.minimum(np.searchsorted(lg, s, side="right"), n - 1)
    diff_ub = lg[idx] - s
    has_lb = idx > 0
    big = np.iinfo(np.int64).max
    diff_lb = np.where(has_lb, s - lg[np.maximum(idx - 1, 0)], big)
    take_ub = (diff_ub <= max_diff_ns) & (diff_ub < diff_lb)
    take_lb = ~take_ub & has_lb & (diff_lb <= max_diff_ns) & (diff_lb <= diff_ub)
    ok = in_range & (take_ub | take_lb)
    best = np.where(take_ub, idx, idx - 1)
    return np.flatnonzero(ok).astype(np.int64), best[ok].astype(np.int64)


def _matching_unsorted(s: IntArray, lg: IntArray, max_diff_ns: int) -> tuple[IntArray, IntArray]:
    """evo's linear search for a long trajectory whose times go back: for every short time the
    first index (file order) of the long times nearest to it, kept within ``max_diff_ns``."""
    vals, inverse = np.unique(lg, return_inverse=True)
    first = np.full(vals.shape[0], lg.shape[0], dtype=np.int64)
    np.minimum.at(first, inverse.reshape(-1), np.arange(lg.shape[0], dtype=np.int64))
    m = vals.shape[0]
    k = np.searchsorted(vals, s, side="left")  # vals[k - 1] < s <= vals[k]
    hi = np.minimum(k, m - 1)
    lo = np.maximum(k - 1, 0)
    big = np.iinfo(np.int64).max
    d_hi = np.where(k < m, vals[hi] - s, big)
    d_lo = np.where(k > 0, s - vals[lo], big)
    best = np.minimum(d_hi, d_lo)
    cand_hi = np.where(d_hi == best, first[hi], big)
    cand_lo = np.where(d_lo == best, first[lo], big)
    idx = np.minimum(cand_hi, cand_lo)
    ok = best <= max_diff_ns
    return np.flatnonzero(ok).astype(np.int64), idx[ok].astype(np.int64)


def associate(
    est: Trajectory,
    ref: Trajectory,
    max_diff_ns: int = 10_000_000,
    offset_ns: int = 0,
    interpolate: bool = False,
    max_gap_ns: int = 100_000_000,
) -> Association:
    """Match ``est`` and ``ref`` by time (evo's rule, see the module doc) -> :class:`Association`.

    Raises :class:`EvaluationError` when no pose (or a single one) can be matched, naming the
    time spans of both trajectories, and :class:`TrajectoryError` for malformed trajectories.
    """
    if max_diff_ns < 0:
        raise EvaluationError(f"associate: max_diff_ns must be >= 0, got {max_diff_ns}")
    T_e = trajectory_matrices(est, "estimate")
    T_r = trajectory_matrices(ref, "reference")
    t_e = np.asarray(est.t_ns, dtype=np.int64)
    t_r = np.asarray(ref.t_ns, dtype=np.int64)
    if interpolate:
        if len(t_r) > 1 and np.any(np.diff(t_r) <= 0):
            o = time_order(t_r, "reference")
            raise EvaluationError(
                f"reference: {o.n_repeated} repeated and {o.n_backwards} backward timestamps: "
                "--interpolate needs reference times that increase strictly; drop --interpolate or "
                "repair the reference with --on-disorder sort or drop"
            )
        tq = t_e + offset_ns
        lo = np.searchsorted(t_r, tq, side="right") - 1
        inside = (tq >= t_r[0]) & (tq <= t_r[-1])
        lo_c = np.clip(lo, 0, len(t_r) - 1)
        hi_c = np.clip(lo + 1, 0, len(t_r) - 1)
        gap = t_r[hi_c] - t_r[lo_c]
        ok = inside & ((tq == t_r[lo_c]) | (gap <= max_gap_ns))
        ie = np.flatnonzero(ok).astype(np.int64)
        _require_matches(ie.size, est, ref, max_diff_ns, offset_ns, "interpolated")
        T_ref = interpolate_poses(tq[ie], t_r, T_r)
        ir = np.full(ie.shape, -1, dtype=np.int64)
        t_ref_m = tq[ie]
    else:
        est_longer = len(est) > len(ref)
        if est_longer:
            i_short, i_long = matching_time_indices(t_r, t_e + offset_ns, max_diff_ns)
            ir, ie = i_short, i_long
        else:
            i_short, i_long = matching_time_indices(t_e, t_r - offset_ns, max_diff_ns)
            ie, ir = i_short, i_long
        _require_matches(ie.size, est, ref, max_diff_ns, offset_ns, "matched")
        T_ref = T_r[ir]
        t_ref_m = t_r[ir]
    cov = None if est.cov is None else np.asarray(est.cov, dtype=np.float64)[ie]
    return Association(
        t_est_ns=t_e[ie],
        t_ref_ns=t_ref_m,
        est_index=ie,
        ref_index=ir,
        T_est=T_e[ie],
        T_ref=T_ref,
        cov_est=cov,
        n_est=len(est),
        n_ref=len(ref),
        interpolated=interpolate,
    )


def _span(traj: Trajectory) -> str:
    return f"{traj.t_ns[0] * 1e-9:.3f} .. {traj.t_ns[-1] * 1e-9:.3f} s ({len(traj)} poses)"


def _require_matches(
    n: int, est: Trajectory, ref: Trajectory, max_diff_ns: int, offset_ns: int, how: str
) -> None:
    if n >= 2:
        return
    raise EvaluationError(
        f"associate: only {n} pose(s) of the estimate could be {how} with the reference within "
        f"{max_diff_ns * 1e-6:g} ms (time offset {offset_ns * 1e-6:g} ms); estimate spans {_span(est)}, "
        f"reference spans {_span(ref)}. Check that both use the same clock, or pass an offset "
        f"(--offset-ms) or a larger tolerance (--max-diff-ms)"
    )
