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

With ``odometry_noise: adaptive`` the sigmas of each measurement are TagSLAM's adaptive ones
(its ``OdometryProcessor``): how far the relative pose departs from constant velocity, i.e. from
the previous relative pose scaled to this interval (``|dp - v dt|`` for the position,
``|dtheta - w dt|`` for the rotation vector, ``v``, ``w`` the previous measurement's rates; zero
before the first), clamped between ``odometry_accel_min_mps2 * dt^2`` and
``odometry_accel_max_mps2 * dt^2`` (rotation: the angular pair), isotropic per block. Steady
odometry gets the floor; a jump (wheel slip, a VIO reset) weighs less, down to the ceiling.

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

__all__ = ["OdometryLinks", "adaptive_sigmas"]

FloatArray = NDArray[np.float64]


MIN_DT_S = 1e-3  # TagSLAM's floor of the interval between two odometry measurements


def _increment(rel: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The rotation vector (rad) and translation (m) of the relative pose ``rel``."""
    return np.asarray(gtsam.Rot3.Logmap(gtsam.Rot3(rel[:3, :3])), dtype=np.float64), rel[:3, 3]


def adaptive_sigmas(
    rel: FloatArray, dt: float, rates: tuple[FloatArray, FloatArray] | None, config: EstimatorConfig
) -> tuple[float, float]:
    """TagSLAM's adaptive sigmas (rotation rad, position m) of the relative pose ``rel`` over
    ``dt`` s, given the previous measurement's rates ``(w, v)`` (None: at rest)."""
    dt = max(dt, MIN_DT_S)
    dtheta, dp = _increment(rel)
    w, v = rates if rates is not None else (np.zeros(3), np.zeros(3))
    c, dt2 = config, dt * dt
    rot = max(min(float(np.linalg.norm(dtheta - w * dt)), c.odometry_angular_accel_max_radps2 * dt2),
              c.odometry_angular_accel_min_radps2 * dt2)  # a ceiling below the floor: the floor
    pos = max(min(float(np.linalg.norm(dp - v * dt)), c.odometry_accel_max_mps2 * dt2),
              c.odometry_accel_min_mps2 * dt2)
    return rot, pos


class OdometryLinks:
    """The odometry pose of the newest state, and the factors to the next one (one per run
    between re-initializations)."""

    def __init__(self, config: EstimatorConfig) -> None:
        self.config = config
        self._last: tuple[int, FloatArray, int] | None = None  # (state index, T_o_b, t_ns)
        self._rates: tuple[FloatArray, FloatArray] | None = None  # (w, v) of the last measurement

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
        if c.odometry_noise == "adaptive":
            assert self._last is not None
            rot, pos = adaptive_sigmas(rel, (frame.t_ns - self._last[2]) * 1e-9, self._rates, c)
        else:
            rot, pos = c.odometry_sigma_rot_rad, c.odometry_sigma_pos_m
        sig = np.r_[[rot] * 3, [pos] * 3]
        noise = gtsam.noiseModel.Diagonal.Sigmas(sig)
        return gtsam.BetweenFactorPose3(X(i_prev), X(i), gtsam.Pose3(rel), noise)

    def mark(self, i: int, frame: FrameMeasurements) -> None:
        """The state ``i`` was made at ``frame``: keep its odometry pose (or forget the last one)
        and the rates of the measurement that led to it (for the adaptive noise of the next)."""
        if frame.odometry is None:
            self._last = self._rates = None
            return
        T = np.asarray(frame.odometry, dtype=np.float64)
        self._rates = None
        if self.config.odometry_noise == "adaptive" and self._last is not None and frame.t_ns > self._last[2]:
            dtheta, dp = _increment(np.linalg.inv(self._last[1]) @ T)
            dt = max((frame.t_ns - self._last[2]) * 1e-9, MIN_DT_S)
            self._rates = (dtheta / dt, dp / dt)
        self._last = (i, T, frame.t_ns)
