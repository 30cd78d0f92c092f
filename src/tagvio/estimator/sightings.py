"""The usable tag sightings of a frame: what several estimator steps read the same way.

:func:`usable_sightings` yields, camera by camera in name order (a camera without calibration is
left out), every detection whose corners pass :func:`~tagvio.estimator.pnp.check_corners`, as
``(camera name, calibration, tag key, corners (4, 2))``; each step filters on top (a tag of known
pose, of known size, a given anchor).
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
from numpy.typing import NDArray

from tagvio.estimator.pnp import check_corners
from tagvio.estimator.statics import StaticRegistry
from tagvio.estimator.types import FrameMeasurements, TagKey
from tagvio.io.calibration import CameraCalibration

__all__ = ["usable_sightings"]


def usable_sightings(
    frame: FrameMeasurements, statics: StaticRegistry, min_side_px: float
) -> Iterator[tuple[str, CameraCalibration, TagKey, NDArray[np.float64]]]:
    """The frame's detections of calibrated cameras with usable corners (module docstring)."""
    for cam_name in sorted(frame.tags):
        cal = statics.camera(cam_name)
        if cal is None:
            continue
        for det in frame.tags[cam_name].detections:
            corners = np.asarray(det.corners, dtype=np.float64)
            if check_corners(corners, min_side_px) is None:
                yield cam_name, cal, (det.family, int(det.tag_id)), corners
