"""The one adapter between tagvio's arrays and gtsam's geometry types.

The only module of ``tagvio.geometry`` that imports gtsam. Conventions (verified by the tests on the
gtsam 4.3 wheel):

- ``gtsam.Pose3`` of a 4x4 ``T_a_b`` is the same transform (``p_a = T * p_b``).
- Tangent vectors are ``xi = [omega, v]`` in both, and ``Pose3.retract(xi) == T @ se3_exp(xi)``
  (full exponential map, not the Cayley retraction), ``Pose3.Logmap == se3_log``; likewise
  ``Rot3.retract(w) == R @ so3_exp(w)``.
- ``gtsam.Rot3.Quaternion(w, x, y, z)`` takes w first; ``Quaternion.coeffs()`` returns x, y, z, w.
- ``Cal3DS2`` is the radtan model with ``(k1, k2, p1, p2)`` (no ``k3``); ``Cal3Fisheye`` is the
  equidistant model ``(k1..k4)``; ``Cal3_S2`` the undistorted pinhole. All in the OpenCV pixel
  convention of :class:`~tagvio.geometry.camera.PinholeCamera`.
- The three map one-to-one onto :class:`PinholeCamera` (:func:`calibration_from_camera`,
  :func:`camera_from_calibration`): the same pixels (tested to 1e-9 px) and the same Jacobians;
  gtsam's calibration vector is ``(fx, fy, s, u0, v0, *coefficients)``, tagvio's
  (:meth:`PinholeCamera.as_params`) the same without the skew ``s`` (:func:`calibration_param_index`).
  A radtan camera with ``k3 != 0`` has no gtsam calibration (:func:`has_calibration`).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import gtsam
import numpy as np
from numpy.typing import ArrayLike, NDArray

from tagvio.errors import GeometryError
from tagvio.geometry.camera import PinholeCamera

__all__ = [
    "cal3_s2_from_camera",
    "cal3ds2_from_camera",
    "cal3fisheye_from_camera",
    "calibration_from_camera",
    "calibration_param_index",
    "camera_from_calibration",
    "has_calibration",
    "matrices_from_poses3",
    "matrix_from_pose3",
    "matrix_from_rot3",
    "pose3_from_matrix",
    "poses3_from_matrices",
    "rot3_from_matrix",
]

FloatArray = NDArray[np.float64]

_ORTHO_TOL = 1e-6


def _check_rotation(R: FloatArray, what: str, tol: float) -> None:
    if not np.all(np.isfinite(R)):
        raise GeometryError(f"{what}: rotation has NaN or infinite entries")
    err = float(np.abs(R.T @ R - np.eye(3)).max())
    if err > tol or np.linalg.det(R) <= 0.0:
        raise GeometryError(
            f"{what}: not a rotation matrix (|R^T R - I| = {err:.3g}, det = {np.linalg.det(R):.3g}, "
            f"tolerance {tol:g}); re-orthonormalize it first"
        )


def rot3_from_matrix(R: ArrayLike, *, tol: float = _ORTHO_TOL) -> Any:
    """A 3x3 rotation matrix -> ``gtsam.Rot3``. Rejects non-orthonormal matrices beyond ``tol``."""
    Ra = np.asarray(R, dtype=np.float64)
    if Ra.shape != (3, 3):
        raise GeometryError(f"rot3_from_matrix: expected shape (3, 3), got {Ra.shape}")
    _check_rotation(Ra, "rot3_from_matrix", tol)
    return gtsam.Rot3(Ra)


def matrix_from_rot3(r: Any) -> FloatArray:
    """``gtsam.Rot3`` -> 3x3 rotation matrix (a new float64 array)."""
    return np.array(r.matrix(), dtype=np.float64)


def pose3_from_matrix(T: ArrayLike, *, tol: float = _ORTHO_TOL) -> Any:
    """A 4x4 rigid transform ``T_a_b`` -> ``gtsam.Pose3`` (the same transform)."""
    Ta = np.asarray(T, dtype=np.float64)
    if Ta.shape != (4, 4):
        raise GeometryError(f"pose3_from_matrix: expected shape (4, 4), got {Ta.shape}")
    if not np.all(np.isfinite(Ta)):
        raise GeometryError("pose3_from_matrix: transform has NaN or infinite entries")
    if np.any(np.abs(Ta[3] - [0.0, 0.0, 0.0, 1.0]) > 1e-12):
        raise GeometryError(f"pose3_from_matrix: last row must be [0, 0, 0, 1], got {Ta[3].tolist()}")
    _check_rotation(Ta[:3, :3], "pose3_from_matrix", tol)
    return gtsam.Pose3(gtsam.Rot3(Ta[:3, :3]), Ta[:3, 3].copy())


def matrix_from_pose3(p: Any) -> FloatArray:
    """``gtsam.Pose3`` -> 4x4 transform (a new float64 array)."""
    return np.array(p.matrix(), dtype=np.float64)


def poses3_from_matrices(T: ArrayLike, *, tol: float = _ORTHO_TOL) -> list[Any]:
    """Transforms (N, 4, 4) -> a list of N ``gtsam.Pose3``."""
    Ta = np.asarray(T, dtype=np.float64)
    if Ta.ndim != 3 or Ta.shape[1:] != (4, 4):
        raise GeometryError(f"poses3_from_matrices: expected shape (N, 4, 4), got {Ta.shape}")
    return [pose3_from_matrix(t, tol=tol) for t in Ta]


def matrices_from_poses3(poses: Iterable[Any]) -> FloatArray:
    """An iterable of ``gtsam.Pose3`` -> transforms (N, 4, 4)."""
    mats = [np.asarray(p.matrix(), dtype=np.float64) for p in poses]
    return np.stack(mats) if mats else np.zeros((0, 4, 4))


def cal3ds2_from_camera(cam: PinholeCamera) -> Any:
    """A radtan (or undistorted) :class:`PinholeCamera` -> ``gtsam.Cal3DS2`` (zero skew).

    Raises :class:`GeometryError` for equidistant cameras (use :func:`cal3fisheye_from_camera`) and
    for radtan cameras with a non-zero ``k3``, which ``Cal3DS2`` cannot represent.
    """
    if cam.distortion == "equidistant":
        raise GeometryError(
            "cal3ds2_from_camera: Cal3DS2 is the radtan model; this camera is equidistant "
            "(use cal3fisheye_from_camera or calibration_from_camera)"
        )
    c = cam.dist_coeffs if cam.distortion == "radtan" else (0.0, 0.0, 0.0, 0.0)
    if len(c) == 5 and c[4] != 0.0:
        raise GeometryError(
            f"cal3ds2_from_camera: Cal3DS2 has no k3 term, but this radtan camera has k3 = {c[4]:g}"
        )
    return gtsam.Cal3DS2(cam.fx, cam.fy, 0.0, cam.cx, cam.cy, c[0], c[1], c[2], c[3])


def cal3fisheye_from_camera(cam: PinholeCamera) -> Any:
    """An equidistant :class:`PinholeCamera` -> ``gtsam.Cal3Fisheye`` (zero skew)."""
    if cam.distortion != "equidistant":
        raise GeometryError(
            "cal3fisheye_from_camera: Cal3Fisheye is the equidistant model; "
            f"this camera is {cam.distortion!r}"
        )
    k1, k2, k3, k4 = cam.dist_coeffs
    return gtsam.Cal3Fisheye(cam.fx, cam.fy, 0.0, cam.cx, cam.cy, k1, k2, k3, k4)


def cal3_s2_from_camera(cam: PinholeCamera) -> Any:
    """An undistorted (``none``) :class:`PinholeCamera` -> ``gtsam.Cal3_S2``."""
    if cam.distortion != "none":
        raise GeometryError(
            f"cal3_s2_from_camera: Cal3_S2 has no distortion; this camera is {cam.distortion!r} "
            "(use calibration_from_camera)"
        )
    return gtsam.Cal3_S2(cam.fx, cam.fy, 0.0, cam.cx, cam.cy)


def calibration_from_camera(cam: PinholeCamera) -> Any:
    """The gtsam calibration of a camera's model: ``Cal3_S2``, ``Cal3DS2`` or ``Cal3Fisheye``."""
    if cam.distortion == "none":
        return cal3_s2_from_camera(cam)
    if cam.distortion == "equidistant":
        return cal3fisheye_from_camera(cam)
    return cal3ds2_from_camera(cam)


def has_calibration(cam: PinholeCamera) -> bool:
    """Whether gtsam has a calibration of the camera's model: all but radtan with ``k3 != 0``."""
    return not (cam.distortion == "radtan" and len(cam.dist_coeffs) == 5 and cam.dist_coeffs[4] != 0.0)


def calibration_param_index(cam: PinholeCamera) -> tuple[int, ...]:
    """Where each of :attr:`PinholeCamera.param_names` sits in the vector of the camera's gtsam
    calibration (``vector()``, the columns of ``uncalibrate``'s ``Dcal``): all but the skew."""
    return (0, 1, 3, 4, *range(5, 5 + len(cam.dist_coeffs)))


def camera_from_calibration(cal: Any, width: int, height: int) -> PinholeCamera:
    """The :class:`PinholeCamera` of a ``Cal3_S2``, ``Cal3DS2`` or ``Cal3Fisheye`` (zero skew) and
    an image size: the inverse of :func:`calibration_from_camera`."""
    kinds = {"Cal3_S2": "none", "Cal3DS2": "radtan", "Cal3Fisheye": "equidistant"}
    kind = kinds.get(type(cal).__name__)
    if kind is None:
        raise GeometryError(
            f"camera_from_calibration: {type(cal).__name__} is not one of {', '.join(kinds)}"
        )
    if cal.skew() != 0.0:
        raise GeometryError(
            f"camera_from_calibration: skew {cal.skew():g} is not supported (OpenCV has none)"
        )
    coeffs: tuple[float, ...] = ()
    if kind == "radtan":
        coeffs = (cal.k1(), cal.k2(), cal.p1(), cal.p2())
    elif kind == "equidistant":  # Cal3Fisheye.vector() has no coefficients in the Python wrapper
        coeffs = (cal.k1(), cal.k2(), cal.k3(), cal.k4())
    return PinholeCamera(
        int(width), int(height), cal.fx(), cal.fy(), cal.px(), cal.py(), kind, coeffs  # type: ignore[arg-type]
    )
