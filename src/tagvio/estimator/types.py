"""Estimator inputs and outputs: frame measurements, states, static parameters, step results.

Frames (see ``../shared/design/CONVENTIONS.md``):
- ``w`` is the world frame of the run. With a tag map, ``w`` *is* the tag map frame ``m`` (tag
  poses are the map's ``T_m_t``), and the direction of gravity in it is estimated unless the
  configuration says the map is gravity-aligned. Without a tag map, ``w`` is gravity-aligned
  (z up, gravity ``[0, 0, -g]``) with its origin and yaw at the first state.
- ``b`` is the body (IMU) frame; ``c`` a camera's OpenCV optical frame; ``t`` a tag's frame.

Times are integer nanoseconds; velocities in m/s; biases in rad/s (gyroscope) and m/s^2
(accelerometer).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from tagvio.frontend.messages import FrontendResult
from tagvio.io.records import TagDetectionsMessage

__all__ = ["FrameMeasurements", "State", "StaticParameters", "StepResult", "TagKey"]

FloatArray = NDArray[np.float64]
TagKey = tuple[str, int]  # (family, tag_id)


@dataclass(frozen=True)
class FrameMeasurements:
    """All measurements taken at one frame time ``t_ns`` (the IMU clock).

    ``tags`` maps a camera name to the tag detections of its image at ``t_ns`` (cameras of a
    synchronized rig share the time stamp; a camera with no detections may be left out).
    ``points`` maps a camera name to the visual frontend's result for its image (map point
    observations; used by :class:`~tagvio.estimator.landmarks.MapPointModel`).
    ``odometry``: the body pose ``T_o_b`` (4, 4) in the odometry frame at ``t_ns`` (interpolated
    from an odometry topic), or None; consecutive states' poses give relative-pose factors
    (:mod:`tagvio.estimator.odometry`).
    """

    t_ns: int
    tags: Mapping[str, TagDetectionsMessage] = field(default_factory=dict)
    points: Mapping[str, FrontendResult] = field(default_factory=dict)
    odometry: FloatArray | None = None

    @property
    def n_tag_detections(self) -> int:
        return sum(len(m.detections) for m in self.tags.values())


@dataclass(frozen=True)
class State:
    """One state of the window at ``t_ns``: pose ``T_w_b`` (4, 4), velocity ``v_w_b`` (3,) in w,
    gyroscope bias ``b_gyro`` (3,) rad/s and accelerometer bias ``b_accel`` (3,) m/s^2.

    Without an IMU the biases are zero and ``v_w_b`` is the finite-difference velocity."""

    t_ns: int
    T_w_b: FloatArray
    v_w_b: FloatArray
    b_gyro: FloatArray
    b_accel: FloatArray


@dataclass(frozen=True)
class StaticParameters:
    """Parameters that are never marginalized.

    - ``T_b_c``: per camera name, the camera-to-body transform (estimated or the calibration's).
    - ``tags``: per ``(family, id)``, the tag pose ``T_w_t`` in the world frame (map tags and
      tags estimated online).
    - ``T_w_m``: the tag map frame in the world frame: the identity when a tag map defines the
      world (``w = m``), ``None`` without a tag map.
    - ``gravity_w``: the gravity vector in the world frame, m/s^2 (estimated direction when the
      world is a tag map frame that is not gravity-aligned; ``[0, 0, -g]`` otherwise; zeros
      for a run without an IMU).
    - ``estimated_tags``: keys of the tags estimated online (not from the tag map).
    - ``prior_tags``: keys of the tag map's tags with a prior (estimated where seen; the others of
      the map are fixed).
    - ``extrinsics_uninitialized``: cameras of ``extrinsics_unknown`` whose pose the run never
      found (their ``T_b_c`` here is the input's, not an estimate; their detections went unused).
    - ``time_offset_s``: per camera name, the estimated camera-IMU time offset ``t_d`` (s) beyond
      the camera's calibrated ``timeshift_ns`` (Kalibr's convention, ``t_imu = t_cam + t_d``; the
      camera's total shift is ``timeshift_ns * 1e-9 + t_d``); empty when not estimated.
    - ``intrinsics``: per camera of ``estimate_intrinsics``, its estimated intrinsics block
      (fx, fy, cx, cy, distortion coefficients; :mod:`tagvio.estimator.intrinsics`); empty when
      none is estimated.
    """

    T_b_c: dict[str, FloatArray]
    tags: dict[TagKey, FloatArray]
    T_w_m: FloatArray | None
    gravity_w: FloatArray
    estimated_tags: tuple[TagKey, ...] = ()
    time_offset_s: dict[str, float] = field(default_factory=dict)
    prior_tags: tuple[TagKey, ...] = ()
    extrinsics_uninitialized: tuple[str, ...] = ()
    intrinsics: dict[str, FloatArray] = field(default_factory=dict)


@dataclass(frozen=True)
class StepResult:
    """What one :meth:`MovingHorizonEstimator.add_frame` call produced.

    - ``state``: the newest state after the update (None until initialized or when the frame was
      skipped).
    - ``marginalized``: states that left the window in this step (their final, smoothed estimate).
    - ``timing_ms``: stage times (``build``, ``optimize``, ``marginalize``, ``total``) in ms.
    - ``status``: ``"ok"``, ``"initializing: <why>"``, ``"skipped: <why>"`` or
      ``"reinitialized: <why>"``.
    - ``counts``: the counters of this step (e.g. ``corners``, ``skipped_nan_corners``).
    """

    state: State | None
    marginalized: list[State]
    timing_ms: dict[str, float]
    status: str
    counts: dict[str, int]
