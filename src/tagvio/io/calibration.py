"""Calibration records (camera, IMU, rig) and their EuRoC and Kalibr readers and writers.

Frames: ``T_b_c`` maps camera-frame points into the body (IMU) frame. EuRoC's ``sensor.yaml`` stores
``T_BS`` = T_b_s directly; Kalibr's ``camchain.yaml`` stores ``T_cam_imu`` = T_c_b (the inverse) and
``imu.yaml`` stores ``T_i_b`` = T_s_b. Kalibr's ``timeshift_cam_imu`` (seconds, t_imu = t_cam +
shift) becomes the integer ``timeshift_ns``. The Kalibr readers and writers are in
:mod:`tagvio.io.kalibr` (which imports these records). See docs/formats.md.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from tagvio.errors import CalibrationError, GeometryError, ImuCalibrationError
from tagvio.geometry.camera import Distortion, PinholeCamera
from tagvio.io.yamlio import (
    EUROC_YAML_HEADER,
    field_float,
    field_float_list,
    field_int,
    field_matrix4,
    format_float,
    load_yaml,
    load_yaml_mapping,
    require,
    write_text_atomic,
)

__all__ = [
    "CameraCalibration",
    "ImuCalibration",
    "SensorRig",
    "load_yaml",
    "make_camera",
    "read_euroc_camera",
    "read_euroc_imu",
    "write_euroc_camera",
    "write_euroc_imu",
]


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


# ------------------------------------------------------------------------------------ camera models

#: Distortion model names accepted in files, mapped to tagvio's names.
DISTORTION_NAMES: dict[str, Distortion] = {
    "radial-tangential": "radtan",
    "radtan": "radtan",
    "plumb_bob": "radtan",
    "equidistant": "equidistant",
    "equi": "equidistant",
    "fisheye": "equidistant",
    "none": "none",
}
_SUPPORTED_DISTORTION = "radial-tangential (radtan), equidistant (equi) or none"
_N_COEFFS = {"radtan": (4, 5), "equidistant": (4,), "none": (0,)}


def make_camera(path: str | os.PathLike[str], context: str, camera_model: Any, distortion_model: Any,
                coeffs: Any, intrinsics: Any, resolution: Any) -> PinholeCamera:
    """A :class:`PinholeCamera` from file fields, with errors naming ``path`` and the field.

    ``context`` prefixes field names in messages (e.g. ``"cam1."``). Only the pinhole camera model is
    supported; distortion names of EuRoC, Kalibr, ROS and OpenCV are mapped (see
    :data:`DISTORTION_NAMES`).
    """
    model = str(camera_model).strip().lower()
    if model != "pinhole":
        raise CalibrationError(
            f"{path}: {context}camera_model {camera_model!r} is not supported; tagvio supports the pinhole "
            f"camera model with {_SUPPORTED_DISTORTION} distortion (recalibrate with camera model "
            "pinhole-radtan or pinhole-equi)"
        )
    dname = str(distortion_model).strip().lower()
    if dname not in DISTORTION_NAMES:
        raise CalibrationError(
            f"{path}: {context}distortion_model {distortion_model!r} is not supported; use "
            f"{_SUPPORTED_DISTORTION}"
        )
    dist = DISTORTION_NAMES[dname]
    k = field_float_list(coeffs if coeffs is not None else [], path, f"{context}distortion coefficients")
    if dist == "none" and any(c != 0.0 for c in k):
        raise CalibrationError(f"{path}: {context}distortion_model is none but the coefficients are "
                               f"{list(k)}; set the distortion model or clear the coefficients")
    if dist == "none":
        k = ()
    if len(k) not in _N_COEFFS[dist]:
        want = " or ".join(str(n) for n in _N_COEFFS[dist])
        raise CalibrationError(f"{path}: {context}distortion model {distortion_model} takes {want} "
                               f"coefficients, the file has {len(k)}")
    fx, fy, cx, cy = field_float_list(intrinsics, path, f"{context}intrinsics [fu, fv, cu, cv]", (4,))
    if not isinstance(resolution, (list, tuple)) or len(resolution) != 2:
        raise CalibrationError(f"{path}: {context}resolution must be [width, height], got {resolution!r}")
    w = field_int(resolution[0], path, f"{context}resolution[0] (width)", positive=True)
    h = field_int(resolution[1], path, f"{context}resolution[1] (height)", positive=True)
    try:
        return PinholeCamera(w, h, fx, fy, cx, cy, dist, tuple(k))
    except GeometryError as exc:
        raise CalibrationError(f"{path}: {context}invalid camera: {exc}") from None


_EUROC_DISTORTION = {"radtan": "radial-tangential", "equidistant": "equidistant", "none": "none"}


def _camera_name_from(path: Path) -> str:
    name = path.parent.name
    return name if re.fullmatch(r"cam\d+", name) else "cam0"


def _check_sensor_type(d: dict[str, Any], path: Path, expected: str) -> None:
    kind = d.get("sensor_type")
    if kind is not None and str(kind).lower() != expected:
        raise CalibrationError(f"{path}: sensor_type is {kind!r}, expected {expected!r}; is this the "
                               f"right sensor.yaml?")


# ------------------------------------------------------------------------------ EuRoC sensor.yaml


def read_euroc_camera(path: str | os.PathLike[str], name: str | None = None) -> CameraCalibration:
    """A camera from an EuRoC ``camN/sensor.yaml`` (T_BS = T_b_c, intrinsics, distortion, rate).

    ``name`` defaults to the parent folder's name (``cam0``, ``cam1``, ...). ``camera_model`` defaults
    to pinhole when absent. An optional ``timeshift_ns`` key (tagvio's extension) sets the clock
    offset t_imu = t_cam + timeshift_ns.
    """
    p = Path(path)
    d = load_yaml_mapping(p)
    _check_sensor_type(d, p, "camera")
    cam = make_camera(p, "", d.get("camera_model", "pinhole"), require(d, "distortion_model", p),
                      d.get("distortion_coefficients", []), require(d, "intrinsics", p),
                      require(d, "resolution", p))
    T_b_c = field_matrix4(require(d, "T_BS", p), p, "T_BS")
    rate = field_float(d["rate_hz"], p, "rate_hz", positive=True) if d.get("rate_hz") is not None else 20.0
    shift = field_int(d.get("timeshift_ns", 0), p, "timeshift_ns")
    if abs(shift) > 4_000_000_000_000_000_000:  # (the limit of Kalibr's timeshift_cam_imu, in ns)
        raise CalibrationError(f"{p}: field timeshift_ns = {shift} is beyond +-4e18 ns (127 years); it is "
                               "the camera-to-IMU clock offset in nanoseconds")
    return CameraCalibration(name or _camera_name_from(p), cam, T_b_c, rate, shift)


def _euroc_matrix(T: NDArray[np.float64]) -> str:
    rows = [", ".join(format_float(v) for v in row) for row in np.asarray(T, dtype=np.float64)]
    body = ",\n         ".join(rows)
    return f"T_BS:\n  cols: 4\n  rows: 4\n  data: [{body}]\n"


def _flow(values: Any) -> str:
    return "[" + ", ".join(format_float(v) for v in values) + "]"


def write_euroc_camera(path: str | os.PathLike[str], cam: CameraCalibration) -> None:
    """Write an EuRoC camera ``sensor.yaml`` (with the ``%YAML:1.0`` first line), floats exact."""
    c = cam.camera
    text = (
        f"{EUROC_YAML_HEADER}\n# General sensor definitions.\nsensor_type: camera\ncomment: {cam.name}\n\n"
        "# Sensor extrinsics wrt. the body-frame (T_b_c).\n" + _euroc_matrix(cam.T_b_c) + "\n"
        "# Camera specific definitions.\n"
        f"rate_hz: {format_float(cam.rate_hz)}\n"
        f"resolution: [{c.width}, {c.height}]\n"
        "camera_model: pinhole\n"
        f"intrinsics: {_flow([c.fx, c.fy, c.cx, c.cy])} # fu, fv, cu, cv\n"
        f"distortion_model: {_EUROC_DISTORTION[c.distortion]}\n"
        f"distortion_coefficients: {_flow(c.dist_coeffs)}\n"
    )
    if cam.timeshift_ns:
        text += f"timeshift_ns: {int(cam.timeshift_ns)} # t_imu = t_cam + timeshift_ns\n"
    write_text_atomic(path, text)


def read_euroc_imu(path: str | os.PathLike[str]) -> ImuCalibration:
    """An IMU from an EuRoC ``imu0/sensor.yaml``: noise densities, random walks, rate_hz, T_BS.
    Errors are :class:`~tagvio.errors.ImuCalibrationError` (the IMU's, not a camera's)."""
    try:
        return _read_euroc_imu(path)
    except ImuCalibrationError:
        raise
    except CalibrationError as exc:
        raise ImuCalibrationError(str(exc)) from None


def _read_euroc_imu(path: str | os.PathLike[str]) -> ImuCalibration:
    p = Path(path)
    d = load_yaml_mapping(p)
    _check_sensor_type(d, p, "imu")

    def num(key: str) -> float:
        return field_float(require(d, key, p), p, key, positive=True)

    g = field_float(d.get("gravity_magnitude", 9.81), p, "gravity_magnitude", positive=True)
    return ImuCalibration(
        gyro_noise_density=num("gyroscope_noise_density"),
        gyro_random_walk=num("gyroscope_random_walk"),
        accel_noise_density=num("accelerometer_noise_density"),
        accel_random_walk=num("accelerometer_random_walk"),
        rate_hz=num("rate_hz"),
        T_b_s=field_matrix4(require(d, "T_BS", p), p, "T_BS"),
        gravity_magnitude=g,
    )


def write_euroc_imu(path: str | os.PathLike[str], imu: ImuCalibration) -> None:
    """Write an EuRoC IMU ``sensor.yaml`` (``%YAML:1.0`` first line), floats exact."""
    f = format_float
    text = (
        f"{EUROC_YAML_HEADER}\n# Default imu sensor yaml file\nsensor_type: imu\ncomment: IMU\n\n"
        "# Sensor extrinsics wrt. the body-frame (T_b_s).\n" + _euroc_matrix(imu.T_b_s) +
        f"rate_hz: {f(imu.rate_hz)}\n\n"
        "# inertial sensor noise model parameters (static)\n"
        f"gyroscope_noise_density: {f(imu.gyro_noise_density)} # [ rad / s / sqrt(Hz) ]\n"
        f"gyroscope_random_walk: {f(imu.gyro_random_walk)} # [ rad / s^2 / sqrt(Hz) ]\n"
        f"accelerometer_noise_density: {f(imu.accel_noise_density)} # [ m / s^2 / sqrt(Hz) ]\n"
        f"accelerometer_random_walk: {f(imu.accel_random_walk)} # [ m / s^3 / sqrt(Hz) ]\n"
        f"gravity_magnitude: {f(imu.gravity_magnitude)} # [ m / s^2 ] (tagvio extension)\n"
    )
    write_text_atomic(path, text)

