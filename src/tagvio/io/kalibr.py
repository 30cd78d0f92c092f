"""Kalibr calibration files: ``camchain.yaml`` (cameras) and ``imu.yaml`` (IMU noise), read and write.

Frames: Kalibr's ``T_cam_imu`` is T_c_b (body/IMU points into the camera), the inverse of tagvio's
``T_b_c``; ``T_cn_cnm1`` is T_cn_c(n-1); ``T_i_b`` in ``imu.yaml`` is T_s_b, the inverse of
``ImuCalibration.T_b_s``. ``timeshift_cam_imu`` is in seconds (t_imu = t_cam + shift) and becomes the
integer ``timeshift_ns``. Re-exported by :mod:`tagvio.io.calibration`.
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping, Sequence
from decimal import Decimal, InvalidOperation
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from tagvio.errors import CalibrationError, ImuCalibrationError
from tagvio.geometry.lie import se3_inv
from tagvio.io.calibration import CameraCalibration, ImuCalibration, make_camera
from tagvio.io.yamlio import (
    field_float,
    field_matrix4,
    format_float,
    format_matrix_rows,
    load_yaml_mapping,
    require,
    write_text_atomic,
)

__all__ = ["read_kalibr_camchain", "read_kalibr_imu", "write_kalibr_camchain", "write_kalibr_imu"]

#: Largest allowed entry-wise difference between ``T_cn_cnm1`` and the one implied by ``T_cam_imu``.
CHAIN_TOLERANCE = 1e-4
_KALIBR_DISTORTION = {"radtan": "radtan", "equidistant": "equidistant", "none": "none"}


#: Largest clock offset (s) accepted: 4e9 s (127 years) covers a camera stamped in time since boot
#: and an IMU in Unix time; beyond it shifted stamps would not fit int64 nanoseconds.
MAX_TIMESHIFT_S = 4e9


def _seconds_to_ns(value: Any, path: Path, name: str) -> int:
    x = field_float(value, path, name)
    if abs(x) > MAX_TIMESHIFT_S:
        raise CalibrationError(f"{path}: {name} = {x:g} s is beyond +-{MAX_TIMESHIFT_S:g} s (no two clocks "
                               "differ by more); it is Kalibr's camera-to-IMU time offset in seconds")
    try:
        return int((Decimal(repr(x)) * 1_000_000_000).to_integral_value())
    except InvalidOperation:  # pragma: no cover - finite floats always convert
        raise CalibrationError(f"{path}: {name} {value!r} is not a number of seconds") from None


def _ns_to_seconds_text(ns: int) -> str:
    sign = "-" if ns < 0 else ""
    a = abs(int(ns))
    return f"{sign}{a // 1_000_000_000}.{a % 1_000_000_000:09d}"


def _cam_keys(d: Mapping[str, Any], path: Path) -> list[str]:
    keys = [k for k in d if isinstance(k, str) and re.fullmatch(r"cam\d+", k)]
    other = [k for k in d if k not in keys]
    if not keys:
        raise CalibrationError(f"{path}: no cam0, cam1, ... entries; is this a Kalibr camchain.yaml?")
    if other:
        raise CalibrationError(f"{path}: unexpected top-level keys {other}; a camchain.yaml holds only "
                               "cam0, cam1, ... entries")
    keys.sort(key=lambda k: int(k[3:]))
    return keys


def read_kalibr_camchain(path: str | os.PathLike[str], *, check_chain: bool = True,
                         rate_hz: float = 20.0) -> tuple[CameraCalibration, ...]:
    """The cameras of a Kalibr ``camchain.yaml``, in index order, with ``T_b_c = inv(T_cam_imu)``.

    A camera without ``T_cam_imu`` (a camera-only calibration) is placed through ``T_cn_cnm1`` from the
    camera before it; when no camera has ``T_cam_imu``, the body frame is cam0's. With
    ``check_chain``, a ``T_cn_cnm1`` given alongside both cameras' ``T_cam_imu`` must agree with them
    within :data:`CHAIN_TOLERANCE`. Kalibr has no frame rate: ``rate_hz`` is used unless a camera
    carries tagvio's ``rate_hz`` extension key.
    """
    p = Path(path)
    d = load_yaml_mapping(p)
    cams: list[CameraCalibration] = []
    T_c_b_prev: NDArray[np.float64] | None = None
    for i, key in enumerate(_cam_keys(d, p)):
        c = d[key]
        if not isinstance(c, dict):
            raise CalibrationError(f"{p}: {key} must be a mapping of camera fields, got {c!r}")
        ctx = f"{key}."
        cam = make_camera(p, ctx, require(c, "camera_model", p, key), require(c, "distortion_model", p, key),
                          c.get("distortion_coeffs", []), require(c, "intrinsics", p, key),
                          require(c, "resolution", p, key))
        T_cn_cnm1 = (field_matrix4(c["T_cn_cnm1"], p, f"{key}.T_cn_cnm1")
                     if c.get("T_cn_cnm1") is not None and i > 0 else None)
        if c.get("T_cam_imu") is not None:
            T_c_b = field_matrix4(c["T_cam_imu"], p, f"{key}.T_cam_imu")
            if check_chain and T_cn_cnm1 is not None and T_c_b_prev is not None:
                implied = T_c_b @ se3_inv(T_c_b_prev)
                err = float(np.max(np.abs(implied - T_cn_cnm1)))
                if err > CHAIN_TOLERANCE:
                    raise CalibrationError(
                        f"{p}: {key}.T_cn_cnm1 disagrees with the T_cam_imu of {key} and the camera before "
                        f"it (max entry difference {err:.3g} > {CHAIN_TOLERANCE:g}); fix the file, or delete "
                        f"{key}.T_cn_cnm1 to use the T_cam_imu of each camera alone"
                    )
        elif i == 0:
            if any(isinstance(d[k], dict) and d[k].get("T_cam_imu") is not None for k in d):
                raise CalibrationError(f"{p}: cam0 has no T_cam_imu but later cameras do; add cam0.T_cam_imu")
            T_c_b = np.eye(4)
        elif T_cn_cnm1 is not None and T_c_b_prev is not None:
            T_c_b = T_cn_cnm1 @ T_c_b_prev
        else:
            raise CalibrationError(f"{p}: {key} has neither T_cam_imu nor T_cn_cnm1; add one of them")
        shift = _seconds_to_ns(c.get("timeshift_cam_imu", 0.0), p, f"{key}.timeshift_cam_imu")
        rate = field_float(c.get("rate_hz", rate_hz), p, f"{key}.rate_hz", positive=True)
        cams.append(CameraCalibration(key, cam, se3_inv(T_c_b), rate, shift))
        T_c_b_prev = T_c_b
    return tuple(cams)


def write_kalibr_camchain(path: str | os.PathLike[str], cams: Sequence[CameraCalibration], *,
                          topics: Mapping[str, str] | None = None, imu: bool = True) -> None:
    """Write cameras as a Kalibr ``camchain.yaml`` (``T_cam_imu = inv(T_b_c)``, ``T_cn_cnm1`` for
    every camera after the first, ``timeshift_cam_imu`` in seconds, exact to the nanosecond).
    ``imu=False``: a camera-only chain as Kalibr's ``kalibr_calibrate_cameras`` writes it (no
    ``T_cam_imu``, no ``timeshift_cam_imu``; read back with cam0 as the body frame).

    ``topics`` maps camera names to ``rostopic`` values (default ``/<name>/image_raw``). tagvio's
    ``rate_hz`` is written as an extra key that Kalibr ignores.
    """
    if not cams:
        raise CalibrationError(f"{path}: no cameras to write")
    out: list[str] = []
    names = [c.name for c in cams]
    T_c_b_prev: NDArray[np.float64] | None = None
    for cal in cams:
        c = cal.camera
        T_c_b = se3_inv(np.asarray(cal.T_b_c, dtype=np.float64))
        out.append(f"{cal.name}:\n" + ("  T_cam_imu:\n" + format_matrix_rows(T_c_b, "  ") if imu else ""))
        if T_c_b_prev is not None:
            out.append("  T_cn_cnm1:\n" + format_matrix_rows(T_c_b @ se3_inv(T_c_b_prev), "  "))
        overlaps = [str(i) for i, n in enumerate(names) if n != cal.name]
        topic = (topics or {}).get(cal.name, f"/{cal.name}/image_raw")
        out.append(
            f"  cam_overlaps: [{', '.join(overlaps)}]\n"
            "  camera_model: pinhole\n"
            f"  distortion_coeffs: [{', '.join(format_float(k) for k in c.dist_coeffs)}]\n"
            f"  distortion_model: {_KALIBR_DISTORTION[c.distortion]}\n"
            f"  intrinsics: [{', '.join(format_float(v) for v in (c.fx, c.fy, c.cx, c.cy))}]\n"
            f"  resolution: [{c.width}, {c.height}]\n"
            f"  rostopic: {topic}\n"
            + (f"  timeshift_cam_imu: {_ns_to_seconds_text(cal.timeshift_ns)}\n" if imu else "")
            + f"  rate_hz: {format_float(cal.rate_hz)}\n"
        )
        T_c_b_prev = T_c_b
    write_text_atomic(path, "".join(out))


_IMU_KEYS = ("accelerometer_noise_density", "accelerometer_random_walk", "gyroscope_noise_density",
             "gyroscope_random_walk", "update_rate")


def read_kalibr_imu(path: str | os.PathLike[str], name: str = "imu0") -> ImuCalibration:
    """An IMU from a Kalibr ``imu.yaml``: either Kalibr's input form (keys at the top level) or its
    output form (under ``imu0:``). ``T_i_b`` (T_s_b, default identity) is inverted into ``T_b_s``.
    Errors are :class:`~tagvio.errors.ImuCalibrationError` (the IMU's, not a camera's)."""
    try:
        return _read_kalibr_imu(path, name)
    except ImuCalibrationError:
        raise
    except CalibrationError as exc:
        raise ImuCalibrationError(str(exc)) from None


def _read_kalibr_imu(path: str | os.PathLike[str], name: str) -> ImuCalibration:
    p = Path(path)
    d = load_yaml_mapping(p)
    ctx = ""
    if name in d and isinstance(d[name], dict):
        d, ctx = d[name], name
    elif not any(k in d for k in _IMU_KEYS):
        imus = [k for k in d if isinstance(k, str) and k.startswith("imu")]
        raise CalibrationError(f"{p}: no {name} entry and no IMU noise keys (found {imus or list(d)}); "
                               "is this a Kalibr imu.yaml?")

    def num(key: str) -> float:
        full = f"{ctx}.{key}" if ctx else key
        return field_float(require(d, key, p, ctx), p, full, positive=True)

    T_s_b = field_matrix4(d["T_i_b"], p, "T_i_b") if d.get("T_i_b") is not None else np.eye(4)
    g = field_float(d.get("gravity_magnitude", 9.81), p, "gravity_magnitude", positive=True)
    return ImuCalibration(
        gyro_noise_density=num("gyroscope_noise_density"),
        gyro_random_walk=num("gyroscope_random_walk"),
        accel_noise_density=num("accelerometer_noise_density"),
        accel_random_walk=num("accelerometer_random_walk"),
        rate_hz=num("update_rate"),
        T_b_s=se3_inv(T_s_b),
        gravity_magnitude=g,
    )


def write_kalibr_imu(path: str | os.PathLike[str], imu: ImuCalibration, *, rostopic: str = "/imu0") -> None:
    """Write a Kalibr ``imu.yaml`` (output form, under ``imu0:``); ``T_i_b = inv(T_b_s)``."""
    f = format_float
    text = (
        "imu0:\n  T_i_b:\n" + format_matrix_rows(se3_inv(np.asarray(imu.T_b_s, dtype=np.float64)), "  ") +
        f"  accelerometer_noise_density: {f(imu.accel_noise_density)}\n"
        f"  accelerometer_random_walk: {f(imu.accel_random_walk)}\n"
        f"  gyroscope_noise_density: {f(imu.gyro_noise_density)}\n"
        f"  gyroscope_random_walk: {f(imu.gyro_random_walk)}\n"
        "  model: calibrated\n"
        f"  rostopic: {rostopic}\n"
        "  time_offset: 0.0\n"
        f"  update_rate: {f(imu.rate_hz)}\n"
        f"  gravity_magnitude: {f(imu.gravity_magnitude)}\n"
    )
    write_text_atomic(path, text)
