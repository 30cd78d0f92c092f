"""Odometry as relative-pose measurements between consecutive states (ConFusion's process
measurements).

A frame may carry ``FrameMeasurements.odometry``: the body pose ``T_o_b`` in the odometry frame
``o`` at the frame's time (the pipeline interpolates a ``nav_msgs/Odometry`` topic there). Between
two consecutive states that both have one, the measured relative pose
``T_o_b(i-1)^-1 T_o_b(i)`` enters as gtsam's C++ ``BetweenFactorPose3`` on ``X(i-1), X(i)``,
error ``Log(Z^-1 T_w_b(i-1)^-1 T_w_b(i))`` in gtsam's local coordinates (rotation, then
translation, both in the body frame of state i-1), with sigmas ``odometry_sigma_rot_rad`` and
``odometry_sigma_pos_m`` per measurement. It sits beside the process model (the random-walk
model without IMU, the IMU factor with one) and leaves the window with the state, into the
marginalization prior, as those do. Only the relative motion is used: the odometry frame ``o``
need not be the world frame, and its drift does not enter.

Without IMU, a frame with odometry gets a state even when it has no tag (the odometry constrains
it), and its initial guess is the previous state moved by the measured relative pose.
"""

from __future__ import annotations

import gtsam
import numpy as np
from numpy.typing import NDArray

from tagvio.estimator.config import EstimatorConfig
from tagvio.estimator.keys import X
from tagvio.estimator.types import FrameMeasurements

__all__ = ["OdometryLinks"]

FloatArray = NDArray[np.float64]


class OdometryLinks:
    """The odometry pose of the newest state, and the factors to the next one (one per run
    between re-initializations)."""

    def __init__(self, config: EstimatorConfig) -> None:
        self.config = config
        self._last: tuple[int, FloatArray] | None = None  # (state index, T_o_b)

    def relative(self, i_prev: int, frame: FrameMeasurements) -> FloatArray | None:
        """The measured ``T_b(i-1)_b(i)`` from the state ``i_prev`` to ``frame``; None when
        either has no odometry pose."""
        if frame.odometry is None or self._last is None or self._last[0] != i_prev:
            return None
        return np.asarray(np.linalg.inv(self._last[1]) @ np.asarray(frame.odometry, dtype=np.float64))

    def predict(self, T_w_prev: FloatArray, i_prev: int, frame: FrameMeasurements) -> FloatArray | None:
        """The pose at ``frame`` predicted from the state ``i_prev`` and the odometry, or None."""
        rel = self.relative(i_prev, frame)
        return None if rel is None else np.asarray(T_w_prev @ rel)

    def factor(self, i_prev: int, i: int, frame: FrameMeasurements) -> gtsam.BetweenFactorPose3 | None:
        """The relative-pose factor between the states ``i_prev`` and ``i``, or None."""
        rel = self.relative(i_prev, frame)
        if rel is None:
            return None
        c = self.config
        sig = np.r_[[c.odometry_sigma_rot_rad] * 3, [c.odometry_sigma_pos_m] * 3]
        noise = gtsam.noiseModel.Diagonal.Sigmas(sig)
        return gtsam.BetweenFactorPose3(X(i_prev), X(i), gtsam.Pose3(rel), noise)

    def mark(self, i: int, frame: FrameMeasurements) -> None:
        """The state ``i`` was made at ``frame``: keep its odometry pose (or forget the last one)."""
        self._last = None if frame.odometry is None else (i, np.asarray(frame.odometry, dtype=np.float64))
