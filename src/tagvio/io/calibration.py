"""Calibration records (camera, IMU, rig) and, by the io work, their readers and writers."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from tagvio.geometry.camera import PinholeCamera

__all__ = ["CameraCalibration", "ImuCalibration", "SensorRig"]


@dataclass(frozen=True)
class CameraCalibration:
    """One camera: its model, extrinsics T_b_c (camera to body/IMU), rate, and clock offset.

    ``timeshift_ns`` is Kalibr's ``timeshift_cam_imu``: t_imu = t_cam + timeshift.
    """

    name: str  # "cam0", "cam1", ...
    camera: PinholeCamera
    T_b_c: NDArray[np.float64]  # (4, 4)
    rate_hz: float = 20.0
    timeshift_ns: int = 0


@dataclass(frozen=True)
class ImuCalibration:
    """IMU noise model (continuous-time densities, Kalibr/EuRoC units) and extrinsics T_b_s."""

    gyro_noise_density: float  # rad/s/sqrt(Hz)
    gyro_random_walk: float  # rad/s^2/sqrt(Hz)
    accel_noise_density: float  # m/s^2/sqrt(Hz)
    accel_random_walk: float  # m/s^3/sqrt(Hz)
    rate_hz: float = 200.0
    T_b_s: NDArray[np.float64] = field(default_factory=lambda: np.eye(4))
    gravity_magnitude: float = 9.81


@dataclass(frozen=True)
class SensorRig:
    """All sensors of a recording: the IMU (or None) and the cameras in name order."""

    imu: ImuCalibration | None
    cameras: tuple[CameraCalibration, ...]

    def camera(self, name: str) -> CameraCalibration:
        for c in self.cameras:
            if c.name == name:
                return c
        from tagvio.errors import CalibrationError

        raise CalibrationError(
            f"no calibration for camera {name!r}; the rig has {[c.name for c in self.cameras]}"
        )
