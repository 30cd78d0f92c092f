"""Target views: per camera and frame, the target's corners seen (target-frame points and pixels).

A view keeps the detections of the target's tags only (other tags, wrong families and tags of the
target seen twice in one image are counted and left out); a view with fewer than ``min_tags``
tags is left out too (counted as ``views_too_few_tags``), as Kalibr's ``minTagsForValidObs``.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from tagvio.estimator.types import FrameMeasurements
from tagvio.io.tagmap import TagMap

__all__ = ["COVERAGE_CELLS", "TargetView", "empty_cells", "target_views"]

COVERAGE_CELLS = (8, 6)  # image cells (columns, rows) of the coverage check; an empty one is reported

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class TargetView:
    """One camera's view of the target at ``t_ns`` (camera clock): ``P_t`` (N, 3) corners in the
    target frame, ``uv`` (N, 2) their pixels, ``tag_ids`` (N // 4,) in detection order."""

    camera: str
    t_ns: int
    P_t: FloatArray
    uv: FloatArray
    tag_ids: tuple[int, ...]


def target_views(
    frames: Iterable[FrameMeasurements],
    tag_map: TagMap,
    cameras: Iterable[str],
    min_tags: int = 2,
    counts: Counter[str] | None = None,
) -> dict[str, list[TargetView]]:
    """Per camera its views of the target (time order)."""
    counts = counts if counts is not None else Counter()
    corners = {t.key: t.corners_m() for t in tag_map.tags}
    out: dict[str, list[TargetView]] = {c: [] for c in cameras}
    for f in sorted(frames, key=lambda f: f.t_ns):
        for cam, msg in f.tags.items():
            if cam not in out:
                continue
            P: list[FloatArray] = []
            uv: list[FloatArray] = []
            ids: list[int] = []
            seen: Counter[tuple[str, int]] = Counter((d.family, int(d.tag_id)) for d in msg.detections)
            for d in msg.detections:
                key = (d.family, int(d.tag_id))
                if key not in corners:
                    counts["detections_not_on_target"] += 1
                    continue
                if seen[key] > 1:
                    counts["detections_repeated_in_image"] += 1
                    continue
                c = np.asarray(d.corners, dtype=np.float64)
                if c.shape != (4, 2) or not np.all(np.isfinite(c)):
                    counts["detections_malformed"] += 1
                    continue
                P.append(corners[key])
                uv.append(c)
                ids.append(key[1])
            if len(ids) < min_tags:
                if ids:
                    counts["views_too_few_tags"] += 1
                continue
            out[cam].append(TargetView(cam, int(f.t_ns), np.concatenate(P), np.concatenate(uv), tuple(ids)))
    return out


def empty_cells(uv: FloatArray, width: int, height: int) -> int:
    """Cells of the :data:`COVERAGE_CELLS` grid over the image that no target corner falls in."""
    nx, ny = COVERAGE_CELLS
    if not len(uv):
        return nx * ny
    H, _, _ = np.histogram2d(
        uv[:, 0], uv[:, 1], bins=(nx, ny), range=((-0.5, width - 0.5), (-0.5, height - 0.5))
    )
    return int(np.sum(H == 0))
