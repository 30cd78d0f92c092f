"""Measurement records: what every reader yields and every consumer takes.

Single records (one IMU sample, one image, the tag detections of one image) are what a time-ordered
stream yields. Array records (:class:`ImuData`, :class:`GroundTruth`) hold a whole sensor's series
for vectorized work. All times are integer nanoseconds (``t_ns``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "GroundTruth",
    "GroundTruthState",
    "ImageMessage",
    "ImuData",
    "ImuSample",
    "Record",
    "TagDetection",
    "TagDetectionsMessage",
]


@dataclass(frozen=True)
class ImuSample:
    """One IMU sample in the IMU frame: angular velocity (rad/s) and specific force (m/s^2)."""

    t_ns: int
    gyro: NDArray[np.float64]  # (3,)
    accel: NDArray[np.float64]  # (3,)


@dataclass(frozen=True)
class ImageMessage:
    """One camera image; decoded only when :meth:`image` is called (streams stay small)."""

    t_ns: int
    camera: str  # "cam0", "cam1", ...
    decode: Callable[[], NDArray[np.uint8]] = field(repr=False, compare=False)
    source: str = ""  # file path or "bag:topic#index", for error messages

    def image(self) -> NDArray[np.uint8]:
        """The decoded image, grayscale uint8 (H, W)."""
        return self.decode()


@dataclass(frozen=True)
class TagDetection:
    """One detected tag: its four corners (4, 2) in raw pixels, OpenCV convention.

    Corner order is the conventions': bottom-left, bottom-right, top-right, top-left.
    """

    family: str
    tag_id: int
    corners: NDArray[np.float64]  # (4, 2)


@dataclass(frozen=True)
class TagDetectionsMessage:
    """All tag detections of one image of one camera (possibly none)."""

    t_ns: int
    camera: str
    detections: tuple[TagDetection, ...]


@dataclass(frozen=True)
class GroundTruthState:
    """One ground-truth state of the body (IMU) frame in the world frame."""

    t_ns: int
    p_w_b: NDArray[np.float64]  # (3,)
    q_w_b_xyzw: NDArray[np.float64]  # (4,)
    v_w_b: NDArray[np.float64]  # (3,)
    b_gyro: NDArray[np.float64]  # (3,)
    b_accel: NDArray[np.float64]  # (3,)


Record = ImuSample | ImageMessage | TagDetectionsMessage | GroundTruthState


@dataclass(frozen=True)
class ImuData:
    """A series of IMU samples as arrays: ``t_ns`` (N,) int64, ``gyro`` and ``accel`` (N, 3)."""

    t_ns: NDArray[np.int64]
    gyro: NDArray[np.float64]
    accel: NDArray[np.float64]

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    def samples(self) -> list[ImuSample]:
        return [ImuSample(int(t), g, a) for t, g, a in zip(self.t_ns, self.gyro, self.accel)]


@dataclass(frozen=True)
class GroundTruth:
    """Ground-truth states as arrays (EuRoC's columns): T_w_b as p and quat_xyzw, v, biases."""

    t_ns: NDArray[np.int64]  # (N,)
    p_w_b: NDArray[np.float64]  # (N, 3)
    q_w_b_xyzw: NDArray[np.float64]  # (N, 4)
    v_w_b: NDArray[np.float64]  # (N, 3)
    b_gyro: NDArray[np.float64]  # (N, 3)
    b_accel: NDArray[np.float64]  # (N, 3)

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    def states(self) -> list[GroundTruthState]:
        return [
            GroundTruthState(int(self.t_ns[i]), self.p_w_b[i], self.q_w_b_xyzw[i], self.v_w_b[i],
                             self.b_gyro[i], self.b_accel[i])
            for i in range(len(self))
        ]
