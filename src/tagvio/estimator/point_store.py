"""What the estimator's map point model needs of the map (:class:`PointStore`)."""

from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tagvio.mapping.mappoint import PointState, RemovalReason

__all__ = ["PointStore"]


class PointStore(Protocol):
    """What the model needs of the map: :class:`~tagvio.mapping.map.Map` itself, or
    :class:`~tagvio.pipeline.map_mirror.MapMirror` when the map lives in the matching process."""

    def positions(self, ids: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.bool_]]: ...

    def set_positions(self, ids: ArrayLike, p_w_l: ArrayLike, t_ns: int,
                      reproj_err_px: ArrayLike | None = ..., state: PointState = ...) -> int: ...

    def remove(self, ids: ArrayLike, reason: RemovalReason) -> int: ...

    def remove_older_than(self, t_ns: int) -> NDArray[np.int64]: ...
