"""Zero-velocity updates: where the IMU and the images say the body is at rest, its velocity is 0.

A body at rest (a robot waiting, or before it sets off) gives the IMU nothing to integrate but
its biases and gravity, which rest cannot tell apart; without a measurement of the rest the
window's states drift (0.5 b t^2: an accelerometer bias of 0.03 m/s^2 moves them 6 cm in 2 s).
With tags in view the corners hold the states; without, nothing does, and what the frontend
triangulates once the motion starts inherits the drift (measured on the simulator's ``no-tags``
scene, still for its first 2 s: 55 mm of error at the end of the still phase, 80-95 mm for the
rest of the run). A zero-velocity update (as OpenVINS' ``zupt``; here a factor in the window)
gives each new state taken at rest the prior ``v = 0``; the IMU factor between two such states
then also says the pose did not move, and the accelerometer's reading fixes the sum of bias and
gravity direction that rest observes.

"Still", over the interval since the previous state, needs

- the images: the median motion between the previous frame and this one of the map point tracks
  and tag corners seen in both (raw pixels) at most ``max_flow_px``, with at least
  :data:`MIN_MATCHES` such points in one camera (else there is no evidence of rest and no
  update); a constant velocity looks like rest to an IMU, not to the images;
- the estimate: the previous state's speed at most ``max_speed`` (the estimator does not believe
  it is moving: a far scene seen while driving slowly forward barely moves in the image);
- the IMU: samples over the interval whose mean specific force is within ``MAX_ACCEL`` of what
  rest would read at the previous state's estimate (gravity rotated into the body, plus the
  accelerometer bias).

The IMU's spread is not asked: a still platform often vibrates (EuRoC's MAV on the floor with its
rotors on: 0.5-1.5 m/s^2 of accelerometer spread at rest, while its images move 0.02-0.2 px per
frame). These are OpenVINS' zero-velocity rules (disparity and velocity thresholds).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from numpy.typing import NDArray

from tagvio.estimator.imu import ImuBuffer
from tagvio.estimator.types import FrameMeasurements

__all__ = ["MAX_ACCEL", "MIN_MATCHES", "StillnessDetector", "image_motion_px", "track_motion"]

FloatArray = NDArray[np.float64]

MIN_MATCHES = 8  # image points seen in both frames (one camera) needed to call the image still
MAX_ACCEL = 1.0  # m/s^2: mean specific force off rest's by more than this: accelerating

_Points = tuple[NDArray[np.int64], FloatArray, dict[tuple[str, int, int], FloatArray]]


def _frame_points(frame: FrameMeasurements) -> dict[str, _Points]:
    """Per camera: the tracked map points (ids, raw pixels) and the tag corners by (family, id,
    corner index)."""
    out: dict[str, _Points] = {}
    for cam in sorted(set(frame.points) | set(frame.tags)):
        res = frame.points.get(cam)
        ids = np.asarray(res.point_ids, dtype=np.int64) if res is not None else np.zeros(0, np.int64)
        uv = np.asarray(res.uv, dtype=np.float64).reshape(-1, 2) if res is not None else np.zeros((0, 2))
        corners: dict[tuple[str, int, int], FloatArray] = {}
        msg = frame.tags.get(cam)
        if msg is not None:
            for d in msg.detections:
                for k in range(4):
                    corners[(d.family, int(d.tag_id), k)] = np.asarray(d.corners[k], dtype=np.float64)
        out[cam] = (ids, uv, corners)
    return out


def track_motion(ids_a: NDArray[np.int64], p_a: FloatArray, ids_b: NDArray[np.int64],
                 p_b: FloatArray) -> FloatArray:
    """How far (N,) each track seen in both frames moved: ``ids`` unique per frame, positions
    (n, 2) in the frames' order of ids."""
    _, ia, ib = np.intersect1d(ids_a, ids_b, assume_unique=True, return_indices=True)
    return np.asarray(np.linalg.norm(p_b[ib] - p_a[ia], axis=1))


def image_motion_px(a: Mapping[str, _Points], b: Mapping[str, _Points]) -> float | None:
    """The median motion (px) of the image points seen in both frames, over the camera with the
    most such points; None where no camera has :data:`MIN_MATCHES` of them."""
    best: FloatArray | None = None
    for cam in sorted(set(a) & set(b)):  # in name order: a tie goes to the same camera in every run
        ids_a, uv_a, c_a = a[cam]
        ids_b, uv_b, c_b = b[cam]
        moves = [track_motion(ids_a, uv_a, ids_b, uv_b)]
        common = sorted(c_a.keys() & c_b.keys())
        if common:
            moves.append(np.array([float(np.linalg.norm(c_b[k] - c_a[k])) for k in common]))
        m = np.concatenate(moves)
        if m.size >= MIN_MATCHES and (best is None or m.size > best.size):
            best = m
    return None if best is None else float(np.median(best))


class StillnessDetector:
    """Whether the body was at rest between consecutive states (module docstring). Feed it every
    frame that becomes a state (:meth:`still`), in time order; a new detector after a restart."""

    def __init__(self, max_flow_px: float, max_speed: float) -> None:
        self.max_flow_px, self.max_speed = max_flow_px, max_speed
        self._prev: tuple[int, dict[str, _Points]] | None = None

    def still(self, imu: ImuBuffer, frame: FrameMeasurements, speed: float, f_rest_b: FloatArray) -> bool:
        """At rest since the previous frame fed (False for the first one). ``speed``: the previous
        state's estimated speed (m/s); ``f_rest_b``: the accelerometer's reading at rest there
        (body frame: ``R_w_b^T (-g_w) + b_a``)."""
        pts = _frame_points(frame)
        prev, self._prev = self._prev, (frame.t_ns, pts)
        if prev is None or prev[0] >= frame.t_ns or not speed <= self.max_speed:
            return False
        flow = image_motion_px(prev[1], pts)
        if flow is None or flow > self.max_flow_px:
            return False
        _, _, accel = imu.window(prev[0], frame.t_ns)
        return accel.shape[0] >= 2 and float(np.linalg.norm(accel.mean(axis=0) - f_rest_b)) <= MAX_ACCEL
