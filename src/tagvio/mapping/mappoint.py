"""Map points as immutable snapshots: identity, position, observations, lifecycle, statistics.

Frames and units: ``p_w_l`` is the point (landmark l) in the world frame, metres; observation
pixels ``uv`` are raw (distorted) image coordinates in the OpenCV convention; time is ``t_ns``.

Lifecycle (``PointState``)::

    candidate --(triangulated by the frontend)--> triangulated --(refined by the estimator)--> tracked
        \\____________________________ removed (reason: RemovalReason) ___________________________/

Every removal carries one :class:`RemovalReason` and is counted by the :class:`~tagvio.mapping.map.Map`.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np
from numpy.typing import NDArray

__all__ = ["MapPoint", "Observation", "PointState", "RemovalReason"]


class PointState(str, Enum):
    """Where a map point is in its life."""

    CANDIDATE = "candidate"  # tracked in 2-D, no position yet
    TRIANGULATED = "triangulated"  # position from the frontend's triangulation
    TRACKED = "tracked"  # position refined by the estimator
    REMOVED = "removed"


class RemovalReason(str, Enum):
    """Why a map point left the map."""

    LOST = "lost"  # tracking failed (KLT, forward-backward check, out of the image)
    OUTLIER = "outlier"  # rejected by RANSAC, PnP, the estimator's gate or failed triangulation
    LEFT_WINDOW = "left_window"  # all its observations were marginalized out of the window
    BOUNDED_SIZE = "bounded_size"  # evicted to keep the map within its size limit


@dataclass(frozen=True)
class Observation:
    """One sighting of a point: image time, camera name and raw pixel (2,) (OpenCV convention)."""

    t_ns: int
    camera: str
    uv: NDArray[np.float64]


@dataclass(frozen=True)
class MapPoint:
    """Immutable view of one map point at the time of the snapshot.

    ``observations`` keeps the most recent ones (bounded by the map's ``max_observations``);
    ``first_observation`` is the one the point was created from (kept whatever the bound: it
    defines the point, e.g. its truth in a simulation); ``n_obs`` counts all observations ever
    added. ``reproj_err_px`` and ``position_history``
    (``(t_ns, p_w_l)`` pairs, one per position update) are bounded histories for the map point
    refinement plot (error against truth versus number of observations).
    """

    id: int
    state: PointState
    p_w_l: NDArray[np.float64] | None  # (3,) metres, world frame; None for candidates
    observations: tuple[Observation, ...]
    descriptor: NDArray[np.uint8] | None  # (32,) ORB, or None
    n_obs: int
    created_t_ns: int
    last_t_ns: int
    reproj_err_px: tuple[float, ...]
    position_history: tuple[tuple[int, NDArray[np.float64]], ...]
    n_obs_at_update: tuple[int, ...]  # n_obs when each position_history entry was recorded
    removal_reason: RemovalReason | None = None
    first_observation: Observation | None = None  # None only for hand-made snapshots

    @property
    def has_position(self) -> bool:
        return self.p_w_l is not None
