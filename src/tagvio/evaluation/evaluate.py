"""One call for the whole evaluation of an estimate against a reference (used by the CLI, report).

``evaluate_trajectories(est, ref, config)``: associate (evo's rule), align, then ATE, RPE for one
delta, rpg-style segment errors and, where the estimate carries covariance, NEES. A metric that
cannot be computed for this input (e.g. an RPE delta longer than the path) is not silently
empty: it is None and ``skipped`` says why.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from tagvio.errors import EvaluationError
from tagvio.evaluation.alignment import ALIGN_METHODS, Alignment, align
from tagvio.evaluation.association import Association, associate
from tagvio.evaluation.metrics import AteResult, AxisErrors, NeesResult, ate, axis_errors, nees
from tagvio.evaluation.rpe import (
    RpeResult,
    SegmentErrors,
    accumulated_distances,
    default_segment_lengths,
    rpe,
    segment_errors,
)
from tagvio.io.trajectory import Trajectory
from tagvio.schema import setting

__all__ = ["Evaluation", "EvaluationConfig", "evaluate_trajectories"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class EvaluationConfig:
    """What to compute. ``max_diff_ms``: association tolerance; ``offset_ns``: added to the
    estimate's times; ``rpe_unit`` "m" (metres), "f" (frames) or "s" (seconds); ``segments_m``
    None for rpg's default: 10..50 % of the path length of the whole reference.

    Also the run configuration's ``evaluation`` section (the ATE in ``summary.json``): its keys
    are ``align`` and ``max_diff_ms``; the others are options of ``tagvio evaluate`` and
    ``tagvio report`` (the run computes no RPE)."""

    align: str = setting("se3", choices=("se3", "sim3", "posyaw", "none"), doc=
        "alignment of the estimate to the ground truth before the ATE. The world frame of a run with a "
        "tag map is the map's frame, not the ground truth's, hence the default.")
    n_align: int | None = setting(None, key=False)
    max_diff_ms: float = setting(10.0, lo=0.0, hi=10_000.0, doc=
        "association tolerance: each estimated pose takes the nearest ground-truth pose within this (ms).")
    offset_ns: int = setting(0, key=False)
    interpolate: bool = setting(False, key=False)
    rpe_delta: float = setting(1.0, key=False)
    rpe_unit: str = setting("m", key=False)
    rpe_all_pairs: bool = setting(False, key=False)
    rpe_rel_tol: float = setting(0.1, key=False)
    rpe_pairs_from_reference: bool = setting(False, key=False)
    segments_m: tuple[float, ...] | None = setting(None, key=False)

    @property
    def max_diff_ns(self) -> int:
        """``max_diff_ms`` in ns."""
        return round(self.max_diff_ms * 1e6)

    def __post_init__(self) -> None:
        if self.align not in ALIGN_METHODS:
            raise EvaluationError(
                f"unknown alignment {self.align!r}; choose one of {', '.join(ALIGN_METHODS)}"
            )
        if self.rpe_unit not in ("m", "f", "s"):
            raise EvaluationError(f"unknown RPE delta unit {self.rpe_unit!r}; use m, f or s")


@dataclass(frozen=True)
class Evaluation:
    """All results of one estimate against one reference (matched poses in ``association``)."""

    config: EvaluationConfig
    association: Association
    alignment: Alignment
    T_est_aligned: FloatArray
    ate: AteResult
    axis: AxisErrors
    rpe: RpeResult | None
    segments: tuple[SegmentErrors, ...]
    nees: NeesResult | None
    path_length_m: float
    duration_s: float
    skipped: dict[str, str] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (statistics only, no per-pose arrays)."""
        a = self.association
        return {
            "matched_poses": len(a),
            "estimate_poses": a.n_est,
            "reference_poses": a.n_ref,
            "interpolated_reference": a.interpolated,
            "max_diff_ms": self.config.max_diff_ns * 1e-6,
            "offset_ms": self.config.offset_ns * 1e-6,
            "duration_s": self.duration_s,
            "reference_path_length_m": self.path_length_m,
            "alignment": self.alignment.to_dict(),
            "ate": self.ate.to_dict(),
            "rpe": None if self.rpe is None else self.rpe.to_dict(),
            "segments": [s.to_dict() for s in self.segments],
            "nees": None if self.nees is None else self.nees.to_dict(),
            "skipped": dict(self.skipped),
        }


def evaluate_trajectories(
    est: Trajectory, ref: Trajectory, config: EvaluationConfig | None = None
) -> Evaluation:
    """Evaluate ``est`` against ``ref`` (see the module doc). Raises :class:`EvaluationError`
    (or :class:`TrajectoryError` for malformed input) when nothing can be compared."""
    cfg = config or EvaluationConfig()
    a = associate(est, ref, cfg.max_diff_ns, cfg.offset_ns, cfg.interpolate)
    al = align(a.T_est, a.T_ref, cfg.align, cfg.n_align)
    T = al.apply(a.T_est)
    skipped: dict[str, str] = {}
    res_ate = ate(T, a.T_ref, a.t_est_ns)
    cov = a.cov_est
    res_axis = axis_errors(T, a.T_ref, cov, a.t_est_ns)
    res_rpe: RpeResult | None = None
    try:
        res_rpe = rpe(
            T,
            a.T_ref,
            cfg.rpe_delta,
            cfg.rpe_unit,
            cfg.rpe_all_pairs,
            rel_tol=cfg.rpe_rel_tol,
            pairs_from_reference=cfg.rpe_pairs_from_reference,
            t_ns=a.t_est_ns,
        )
    except EvaluationError as exc:
        skipped["rpe"] = str(exc)
    segs: tuple[SegmentErrors, ...] = ()
    # rpg's preset lengths come from the path length of the whole reference, not the matched part
    lengths = cfg.segments_m or default_segment_lengths(float(accumulated_distances(ref.p)[-1]))
    try:
        segs = segment_errors(T, a.T_ref, lengths)
    except EvaluationError as exc:
        skipped["segments"] = str(exc)
    res_nees: NeesResult | None = None
    if cov is None:
        skipped["nees"] = "the estimate carries no covariance"
    else:
        if al.s != 1.0:
            skipped["nees_note"] = "NEES after a Sim(3) alignment ignores the scale's effect on P"
        res_nees = nees(T, a.T_ref, cov, a.t_est_ns)
    return Evaluation(
        config=cfg,
        association=a,
        alignment=al,
        T_est_aligned=T,
        ate=res_ate,
        axis=res_axis,
        rpe=res_rpe,
        segments=segs,
        nees=res_nees,
        path_length_m=float(accumulated_distances(a.T_ref[:, :3, 3])[-1]),
        duration_s=float((a.t_est_ns.max() - a.t_est_ns.min()) * 1e-9),
        skipped=skipped,
    )
