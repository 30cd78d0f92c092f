"""tagvio.evaluation: trajectory metrics that agree with evo, plots and the run report.

Numbers (no matplotlib import): :func:`associate`, :func:`align`, :func:`ate`, :func:`rpe`,
:func:`segment_errors`, :func:`nees`, :func:`evaluate_trajectories`. Plots live in
:mod:`tagvio.evaluation.plots`, the HTML report in :mod:`tagvio.evaluation.report`, run folders in
:mod:`tagvio.evaluation.run_folder`. Definitions: docs/metrics.md.
"""

from tagvio.evaluation.alignment import ALIGN_METHODS, Alignment, align, align_posyaw, umeyama
from tagvio.evaluation.association import Association, associate, matching_time_indices
from tagvio.evaluation.evaluate import Evaluation, EvaluationConfig, evaluate_trajectories
from tagvio.evaluation.metrics import AteResult, AxisErrors, ErrorStats, NeesResult, ate, axis_errors, nees
from tagvio.evaluation.rpe import (
    RpeResult,
    SegmentErrors,
    accumulated_distances,
    default_segment_lengths,
    rpe,
    segment_errors,
)

__all__ = [
    "ALIGN_METHODS",
    "Alignment",
    "Association",
    "AteResult",
    "AxisErrors",
    "ErrorStats",
    "Evaluation",
    "EvaluationConfig",
    "NeesResult",
    "RpeResult",
    "SegmentErrors",
    "accumulated_distances",
    "align",
    "align_posyaw",
    "associate",
    "ate",
    "axis_errors",
    "default_segment_lengths",
    "evaluate_trajectories",
    "matching_time_indices",
    "nees",
    "rpe",
    "segment_errors",
    "umeyama",
]
