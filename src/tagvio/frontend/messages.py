"""Immutable per-frame messages of the visual frontend (the matching thread's output).

A :class:`FrontendResult` is what the matching thread puts on the queue to the tracking thread
(the estimator): frozen, with read-only arrays, safe to share between threads.

Units: pixels raw (distorted), OpenCV convention; ``xn`` normalized undistorted coordinates;
time ``t_ns``; timings in milliseconds.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np
from numpy.typing import NDArray

__all__ = ["FRAME_STATUSES", "FeatureObservation", "FrontendResult", "frozen_array"]

# Why a frame gave what it gave; "ok" when tracking went normally.
FRAME_STATUSES = (
    "ok",
    "first_frame",
    "black_frame",  # mean intensity below the threshold: lens covered, exposure failure
    "saturated_frame",  # mean intensity above the threshold: blinded
    "frozen_frame",  # identical to the previous frame of this camera (driver repeating a buffer)
    "out_of_order_frame",  # t_ns not after the last processed frame (a repeated or late message)
    "no_texture",  # no corners found and no track survived
    "tracking_lost",  # most tracks lost at once (a jump, a cut): new corners detected, a restart
)


def frozen_array(a: NDArray[np.generic]) -> NDArray[np.generic]:  # type: ignore[type-arg]
    """A read-only copy."""
    b = np.array(a, copy=True)
    b.setflags(write=False)
    return b


@dataclass(frozen=True)
class FeatureObservation:
    """One map point observed in one image: ids from the :class:`~tagvio.mapping.map.Map`."""

    point_id: int
    uv: tuple[float, float]  # raw pixel, OpenCV convention


@dataclass(frozen=True)
class FrontendResult:
    """What the frontend made of one image of one camera.

    ``point_ids`` (N,) and ``uv`` (N, 2) / ``xn`` (N, 2): every map point observed in this image
    (tracked candidates and points with positions alike; ``has_position`` (N,) marks the latter,
    the ones the estimator can use as reprojection factors). ``new_ids``: candidates created in
    this image. ``is_keyframe`` and ``keyframe_reason``: the keyframe policy's decision.
    ``status`` is one of :data:`FRAME_STATUSES`; ``counts`` explains it (``tracked``, ``lost_klt``,
    ``lost_fb``, ``outlier_essential``, ``outlier_pnp``, ``new``, ``triangulated``, ...);
    ``timing_ms`` per stage.
    """

    t_ns: int
    camera: str
    point_ids: NDArray[np.int64]
    uv: NDArray[np.float64]
    xn: NDArray[np.float64]
    has_position: NDArray[np.bool_]
    new_ids: NDArray[np.int64]
    is_keyframe: bool
    keyframe_reason: str
    status: str
    counts: Mapping[str, int]
    timing_ms: Mapping[str, float]

    def __post_init__(self) -> None:
        for name in ("point_ids", "uv", "xn", "has_position", "new_ids"):
            a = getattr(self, name)
            if a.flags.writeable:
                object.__setattr__(self, name, frozen_array(a))
        if not isinstance(self.counts, MappingProxyType):
            object.__setattr__(self, "counts", MappingProxyType(dict(self.counts)))
        if not isinstance(self.timing_ms, MappingProxyType):
            object.__setattr__(self, "timing_ms", MappingProxyType(dict(self.timing_ms)))

    def __len__(self) -> int:
        return int(self.point_ids.shape[0])

    def observations(self) -> tuple[FeatureObservation, ...]:
        """The observations as small records (convenient, not for hot paths)."""
        return tuple(
            FeatureObservation(int(i), (float(u), float(v)))
            for i, (u, v) in zip(self.point_ids.tolist(), self.uv.tolist())
        )
