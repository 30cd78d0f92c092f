"""Relative pose errors: evo's RPE (delta in frames, metres or seconds) and segment-length errors.

For a pair of matched poses (i, j) the relative error is (TUM RGB-D / evo notation)
``E_ij = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j)`` with Q the reference and P the aligned estimate; its
translation error is ``|t(E_ij)|`` (m), its rotation error ``angle(R(E_ij))`` (deg).

- :func:`rpe` picks pairs the way evo 1.38 does (``evo.core.filters``): ``unit="f"`` every
  ``delta`` frames (consecutive) or all pairs ``(i, i + delta)``; ``unit="m"`` consecutive pairs
  whose travelled path (of the estimate, evo's default, or the reference) first reaches
  ``delta`` with the path reset at each pair end, or with ``all_pairs`` for every i the j whose
  path is nearest ``delta`` within ``rel_tol * delta``. ``unit="s"`` (not in evo) does the same
  with time instead of path.
- :func:`segment_errors` is rpg_trajectory_evaluation's relative error: for each sub-trajectory
  length L (default 10..50 % of the reference path length) and every start pose i, the end pose
  j >= i whose reference path distance is nearest ``D_i + L`` within ``0.2 L``; errors are
  ``|t(E_ij)|`` in m and in % of L, ``angle(R(E_ij))`` in deg and deg/m. This is the thesis'
  "relative translation error" (docs/metrics.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from tagvio.errors import EvaluationError
from tagvio.evaluation.metrics import ErrorStats, check_matched, rotation_angle_deg

__all__ = [
    "RpeResult",
    "SegmentErrors",
    "accumulated_distances",
    "default_segment_lengths",
    "pairs_by_frames",
    "pairs_by_path",
    "path_steps",
    "relative_errors",
    "rpe",
    "segment_errors",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


def path_steps(p: FloatArray) -> FloatArray:
    """Distances (N-1,) m between consecutive positions (N, 3)."""
    return np.linalg.norm(np.diff(p, axis=0), axis=1)


def accumulated_distances(p: FloatArray) -> FloatArray:
    """Path length from the first position to each one, (N,) m."""
    return np.concatenate(([0.0], np.cumsum(path_steps(p))))


def relative_errors(est: FloatArray, ref: FloatArray, pairs: IntArray) -> tuple[FloatArray, FloatArray]:
    """Translation (m) and rotation (deg) errors of ``E_ij = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j)`` for
    index pairs (K, 2). ``|t(E_ij)| = |R_i^T (p_j - p_i) - R*_i^T (p*_j - p*_i)|`` (a rotation keeps
    the norm) and ``R(E_ij) = R*_j^T R*_i R_i^T R_j``, computed without 4x4 products."""
    i, j = pairs[:, 0], pairs[:, 1]
    Ri, Rj = est[i, :3, :3], est[j, :3, :3]
    Qi, Qj = ref[i, :3, :3], ref[j, :3, :3]
    tp = np.einsum("nji,nj->ni", Ri, est[j, :3, 3] - est[i, :3, 3])
    tq = np.einsum("nji,nj->ni", Qi, ref[j, :3, 3] - ref[i, :3, 3])
    RE = np.swapaxes(Qj, 1, 2) @ (Qi @ (np.swapaxes(Ri, 1, 2) @ Rj))
    return np.linalg.norm(tp - tq, axis=1), rotation_angle_deg(RE)


def pairs_by_frames(n: int, delta: int, all_pairs: bool = False) -> IntArray:
    """evo's ``filter_pairs_by_index``: (K, 2) index pairs ``delta`` frames apart."""
    if all_pairs:
        i = np.arange(max(n - delta, 0), dtype=np.int64)
    else:
        ids = np.arange(0, n, delta, dtype=np.int64)
        i = ids[:-1]
    return np.stack([i, i + delta], axis=1).reshape(-1, 2)


def _nearest_target(D: FloatArray, delta: float, tol: float, strict: bool) -> IntArray:
    """For every i < N-1: the first j > i minimizing |(D_j - D_i) - delta|, or -1 beyond ``tol``.

    ``D`` is non-decreasing, so the minimum sits where ``(D_j - D_i) - delta`` changes sign; the
    first index of a run of equal values wins (numpy's argmin, evo's rule). ``strict`` rejects
    ``|.| == tol`` (rpg's ``<``) instead of accepting it (evo's ``> tol`` rejection).
    """
    n = D.shape[0]
    i = np.arange(n - 1)
    k = np.searchsorted(D, D[i] + delta, side="left")
    k = np.clip(k, i + 1, n - 1)
    # fix rounding: make k the first j > i with (D_j - D_i) - delta >= 0 (or n - 1)
    f = lambda jj: (D[jj] - D[i]) - delta  # noqa: E731
    back = (k - 1 > i) & (f(np.maximum(k - 1, 0)) >= 0.0)
    k = np.where(back, k - 1, k)
    fwd = (k < n - 1) & (f(k) < 0.0)
    k = np.where(fwd, k + 1, k)
    km1 = np.maximum(k - 1, i + 1)
    a_k = np.abs(f(k))
    a_m = np.abs(f(km1))
    use_m = (km1 < k) & (a_m <= a_k)
    # first index of the run of equal D values ending at km1
    first_m = np.maximum(np.searchsorted(D, D[km1], side="left"), i + 1)
    best = np.where(use_m, first_m, k)
    err = np.where(use_m, a_m, a_k)
    bad = err >= tol if strict else err > tol
    return np.where(bad, -1, best)


def pairs_by_path(steps: FloatArray, delta: float, tol: float, all_pairs: bool) -> IntArray:
    """evo's ``filter_pairs_by_path`` on the path steps (N-1,) between consecutive poses."""
    steps = np.asarray(steps, dtype=np.float64)
    D = np.concatenate(([0.0], np.cumsum(steps)))
    n = D.shape[0]
    if all_pairs:
        j = _nearest_target(D, delta, tol, strict=False)
        i = np.arange(n - 1, dtype=np.int64)
        keep = j >= 0
        return np.stack([i[keep], j[keep]], axis=1).astype(np.int64).reshape(-1, 2)
    ids = [0]
    start = 0
    while start < n - 1:
        # candidate from the global cumulative sum, then exact: evo sums the steps from zero
        guess = int(np.searchsorted(D, D[start] + delta, side="left"))
        stop = min(n - 1, max(guess, start + 1) + 2)
        while True:
            local = np.cumsum(steps[start:stop])
            hit = np.flatnonzero(local >= delta)
            if hit.size or stop >= n - 1:
                break
            stop = min(n - 1, stop + max(16, stop - start))
        if not hit.size:
            break
        start = start + int(hit[0]) + 1
        ids.append(start)
    a = np.asarray(ids, dtype=np.int64)
    return np.stack([a[:-1], a[1:]], axis=1).reshape(-1, 2)


def _span_text(est: FloatArray, ref: FloatArray, unit: str, pairs_from_reference: bool,
               t_ns: IntArray | None) -> str:
    """What the pairs were picked on, for the message of an RPE without pairs."""
    n = est.shape[0]
    if unit == "f":
        return f"{n} matched poses"
    if unit == "s":
        assert t_ns is not None
        return f"{n} matched poses over {(int(t_ns[-1]) - int(t_ns[0])) * 1e-9:.3f} s"
    d_est = float(accumulated_distances(est[:, :3, 3])[-1])
    d_ref = float(accumulated_distances(ref[:, :3, 3])[-1])
    if pairs_from_reference:
        return f"the reference's path of {d_ref:.3f} m (pairs picked on the reference)"
    return (f"the aligned estimate's path of {d_est:.3f} m (pairs are picked on the estimate, as evo "
            f"does; the reference's path is {d_ref:.3f} m: --pairs-from-reference picks them there)")


@dataclass(frozen=True)
class RpeResult:
    """RPE for one delta: pairs (K, 2) of matched-pose indices and their errors."""

    delta: float
    unit: str
    all_pairs: bool
    pairs: IntArray
    t_ns: IntArray
    trans_err_m: FloatArray
    rot_err_deg: FloatArray
    trans: ErrorStats
    rot: ErrorStats

    def to_dict(self) -> dict[str, object]:
        return {
            "delta": self.delta,
            "delta_unit": self.unit,
            "all_pairs": self.all_pairs,
            "translation_m": self.trans.to_dict(),
            "rotation_deg": self.rot.to_dict(),
        }


_UNITS = {"f": "frames", "m": "metres", "s": "seconds"}


def rpe(
    est: FloatArray,
    ref: FloatArray,
    delta: float = 1.0,
    unit: str = "f",
    all_pairs: bool = False,
    rel_tol: float = 0.1,
    pairs_from_reference: bool = False,
    t_ns: IntArray | None = None,
) -> RpeResult:
    """evo-compatible RPE of aligned, matched poses (N, 4, 4) for ``delta`` in ``unit`` f|m|s.

    ``t_ns`` (N,) is needed for ``unit="s"``; the result's ``t_ns`` are the pair end times.
    Raises :class:`EvaluationError` when no pair fits (e.g. ``delta`` longer than the path).
    """
    est, ref = check_matched(est, ref, "RPE")
    n = est.shape[0]
    if unit not in _UNITS:
        raise EvaluationError(f"RPE: unknown delta unit {unit!r}; use 'f' (frames), 'm' or 's'")
    if not delta > 0:
        raise EvaluationError(f"RPE: delta must be positive, got {delta}")
    src = ref if pairs_from_reference else est
    if unit == "f":
        if float(delta) != int(delta):
            raise EvaluationError(f"RPE: delta in frames must be an integer, got {delta}")
        pairs = pairs_by_frames(n, int(delta), all_pairs)
    elif unit == "m":
        pairs = pairs_by_path(path_steps(src[:, :3, 3]), float(delta), delta * rel_tol, all_pairs)
    else:
        if t_ns is None:
            raise EvaluationError("RPE: a delta in seconds needs the pose times t_ns")
        steps_s = np.diff(np.asarray(t_ns, dtype=np.int64)).astype(np.float64) * 1e-9
        if np.any(steps_s < 0):
            raise EvaluationError("RPE: a delta in seconds needs times that never go back; use a delta "
                                  "in m or f (--delta-unit), or --on-disorder sort or drop")
        pairs = pairs_by_path(steps_s, float(delta), delta * rel_tol, all_pairs)
    if pairs.shape[0] == 0:
        raise EvaluationError(f"RPE: delta = {delta:g} {_UNITS[unit]} produced no pose pairs from "
                              f"{_span_text(est, ref, unit, pairs_from_reference, t_ns)}; use a smaller "
                              "--delta")
    e_t, e_r = relative_errors(est, ref, pairs)
    t = np.asarray(t_ns, dtype=np.int64)[pairs[:, 1]] if t_ns is not None else pairs[:, 1].astype(np.int64)
    return RpeResult(
        delta=float(delta),
        unit=unit,
        all_pairs=all_pairs,
        pairs=pairs,
        t_ns=t,
        trans_err_m=e_t,
        rot_err_deg=e_r,
        trans=ErrorStats.of(e_t, "RPE translation"),
        rot=ErrorStats.of(e_r, "RPE rotation"),
    )


@dataclass(frozen=True)
class SegmentErrors:
    """rpg-style relative errors for one sub-trajectory length ``length_m``."""

    length_m: float
    pairs: IntArray
    trans_err_m: FloatArray
    trans_err_pct: FloatArray
    rot_err_deg: FloatArray
    rot_err_deg_per_m: FloatArray
    trans: ErrorStats
    trans_pct: ErrorStats
    rot: ErrorStats
    rot_per_m: ErrorStats

    def to_dict(self) -> dict[str, object]:
        return {
            "length_m": self.length_m,
            "translation_m": self.trans.to_dict(),
            "translation_pct": self.trans_pct.to_dict(),
            "rotation_deg": self.rot.to_dict(),
            "rotation_deg_per_m": self.rot_per_m.to_dict(),
        }


def default_segment_lengths(
    path_length_m: float, fractions: tuple[float, ...] = (0.1, 0.2, 0.3, 0.4, 0.5)
) -> tuple[float, ...]:
    """rpg's preset lengths: each fraction of the path length, truncated to centimetres."""
    return tuple(float(np.trunc(f * path_length_m * 100.0) / 100.0) for f in fractions)


def segment_errors(
    est: FloatArray,
    ref: FloatArray,
    lengths: tuple[float, ...] | None = None,
    max_dist_diff_frac: float = 0.2,
) -> tuple[SegmentErrors, ...]:
    """rpg_trajectory_evaluation's relative errors over sub-trajectory lengths (module doc).

    ``est`` must be aligned (a Sim(3) alignment's scale is thereby applied, as rpg does).
    Lengths for which no pair fits are left out; if none fits, :class:`EvaluationError`.
    """
    est, ref = check_matched(est, ref, "segment errors")
    D = accumulated_distances(ref[:, :3, 3])
    if lengths is None:
        lengths = default_segment_lengths(float(D[-1]))
    out: list[SegmentErrors] = []
    for L in lengths:
        if not L > 0:
            continue
        j = _nearest_target(D, float(L), max_dist_diff_frac * L, strict=True)
        i = np.arange(D.shape[0] - 1, dtype=np.int64)
        keep = j >= 0
        if not np.any(keep):
            continue
        pairs = np.stack([i[keep], j[keep]], axis=1).astype(np.int64)
        e_t, e_r = relative_errors(est, ref, pairs)
        e_pct = e_t / L * 100.0
        e_rm = e_r / L
        out.append(
            SegmentErrors(
                length_m=float(L),
                pairs=pairs,
                trans_err_m=e_t,
                trans_err_pct=e_pct,
                rot_err_deg=e_r,
                rot_err_deg_per_m=e_rm,
                trans=ErrorStats.of(e_t),
                trans_pct=ErrorStats.of(e_pct),
                rot=ErrorStats.of(e_r),
                rot_per_m=ErrorStats.of(e_rm),
            )
        )
    if not out:
        raise EvaluationError(
            f"segment errors: no sub-trajectory of length {', '.join(f'{x:g}' for x in lengths)} m fits "
            f"in a reference path of {D[-1]:.3f} m; use shorter --segments"
        )
    return tuple(out)
