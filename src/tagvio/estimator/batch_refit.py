"""The second stage of the full batch: the maximum likelihood fit of the corners.

Stage one (:func:`tagvio.estimator.batch.run_full_batch`) optimizes the factors the moving
horizon estimator built, with their robust (Huber, ``huber_k``) corner factors: robust to the
gross errors a start far from the optimum or a bad detection would otherwise spread over the
whole solution. At its optimum each corner is down-weighted where its error exceeds
``huber_k * pixel_sigma_px``, which a plain least-squares fit would not do: with Gaussian corner
noise the Huber optimum is not the maximum likelihood one (on TagSLAM's test_23 the robust batch
reprojects at 0.5926 px RMS, the plain least-squares one at 0.5888 px).

Stage two starts from stage one's solution: every detection (one tag in one image) with a corner
reprojecting beyond ``batch_outlier_px`` there is left out (counted as
``batch_detections_rejected``), the remaining corners' factors are rebuilt from the
:class:`~tagvio.estimator.tag_factor.TagCornerFactorData` each carries with ``batch_huber_k``
(None: plain least squares), and Levenberg-Marquardt runs again. A detection is kept, whatever its
error, where leaving it out would leave a parameter the batch estimates with no view at all (a
tag's pose, a camera's extrinsics or intrinsics: it would be held by its prior alone, if any;
counted as ``batch_outliers_kept_sole_view``). A detection none of whose corners projects at
stage one's solution (behind its camera) has no residual there, in either stage, and is kept: a
state whose only detections these are stays where its data put it (leaving them out would hand it
to the motion model alone; measured on TagSLAM's test_8: two such states moved by 1.3 m, and the
suite's corner RMS of the case, on all its cameras, went from 0.064 to 291 px).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import NDArray

from tagvio.estimator.tag_factor import TagCornerFactorData, make_tag_corner_factor
from tagvio.estimator.window import FactorRecord, corner_errors_px

__all__ = ["RefitGraph", "detection_errors_px", "refit_graph"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class RefitGraph:
    """Stage two's factors: ``graph``; ``tag_data`` of its corner factors (for the RMS);
    ``rejected``: the detections left out, each as (its state's pose key, its corners (4, 2) as
    measured); ``kept_sole_view``: outlying detections kept because they were the only views of an
    estimated tag, extrinsics or intrinsics."""

    graph: gtsam.NonlinearFactorGraph
    tag_data: list[TagCornerFactorData]
    rejected: list[tuple[int, FloatArray]]
    kept_sole_view: int


def detection_errors_px(data: TagCornerFactorData, values: gtsam.Values) -> FloatArray:
    """The largest error (px) of the corners that project of each tag slot of ``data`` at
    ``values``: 0 where none projects, NaN for a slot with no corner (module docstring)."""
    e = corner_errors_px(data, values)
    out = np.full(len(data.tag_T_w_t), np.nan)
    for m in range(len(out)):
        sel = data.tag_slot == m
        if sel.any():
            ok = e[sel][np.isfinite(e[sel])]
            out[m] = float(np.max(ok)) if ok.size else 0.0
    return out


def _statics(data: TagCornerFactorData, slot: int) -> list[int]:
    """The keys of the estimated statics a detection (tag ``slot`` of ``data``) observes."""
    keys = [data.tag_keys[slot], data.extrinsic_key, data.intrinsics_key]
    return [k for k in keys if k is not None]


def _subset(data: TagCornerFactorData, slots: Iterable[int]) -> TagCornerFactorData:
    """``data`` with only the corners of tag ``slots`` (slots renumbered in that order)."""
    keep = list(slots)
    new_index = {m: j for j, m in enumerate(keep)}
    rows = np.isin(data.tag_slot, keep)
    return dataclasses.replace(
        data,
        uv=np.ascontiguousarray(data.uv[rows]),
        P_t=np.ascontiguousarray(data.P_t[rows]),
        tag_slot=np.array([new_index[int(m)] for m in data.tag_slot[rows]], dtype=np.int64),
        tag_T_w_t=tuple(data.tag_T_w_t[m] for m in keep),
        tag_keys=tuple(data.tag_keys[m] for m in keep),
    )


def refit_graph(records: list[FactorRecord], values: gtsam.Values, sigma_px: float,
                huber_k: float | None, outlier_px: float | None) -> RefitGraph:
    """Stage two's graph from the history ``records`` at stage one's ``values`` (module docstring):
    corner factors rebuilt with ``huber_k`` (None: plain least squares), detections with a corner
    beyond ``outlier_px`` (None: none) left out; every other factor as it is."""
    k = float("inf") if huber_k is None else float(huber_k)
    limit = float("inf") if outlier_px is None else float(outlier_px)
    worst = [detection_errors_px(r.tag_data, values) if r.tag_data is not None else None for r in records]
    # the kept views of each estimated static (tag, extrinsics, intrinsics): an outlying detection
    # stays where one of its statics has no other view
    views_left: dict[int, int] = {}
    for r, w in zip(records, worst):
        if r.tag_data is None or w is None:
            continue
        for m in range(len(w)):
            if np.isfinite(w[m]) and w[m] <= limit:
                for key in _statics(r.tag_data, m):
                    views_left[key] = views_left.get(key, 0) + 1
    graph = gtsam.NonlinearFactorGraph()
    datas: list[TagCornerFactorData] = []
    rejected: list[tuple[int, FloatArray]] = []
    kept_sole = 0
    for r, w in zip(records, worst):
        data = r.tag_data
        if data is None or w is None:
            graph.add(r.factor)
            continue
        slots: list[int] = []
        for m in range(len(w)):
            if np.isnan(w[m]):  # a slot with no corner in this image
                continue
            if w[m] <= limit:
                slots.append(m)
            elif any(views_left.get(key, 0) == 0 for key in _statics(data, m)):
                slots.append(m)
                kept_sole += 1
            else:
                rejected.append((data.pose_key, data.uv[data.tag_slot == m].copy()))
        if not slots:
            continue
        sub = data if len(slots) == len(data.tag_T_w_t) else _subset(data, slots)
        graph.add(make_tag_corner_factor(sub, sigma_px, k))
        datas.append(sub)
    return RefitGraph(graph, datas, rejected, kept_sole)
