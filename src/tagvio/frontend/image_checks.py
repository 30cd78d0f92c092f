"""Checks of the images given to the visual frontend: shape and type (errors), and quality
(frames to skip, with the reason as the frame's status).

Quality, on a 4x subsampled image: mean below ``black_mean`` -> ``black_frame``; above
``saturated_mean`` -> ``saturated_frame``; intensity standard deviation below ``min_texture_std``
-> ``no_texture``; bit-identical to the previous image -> ``frozen_frame`` (a repeated buffer must
not tell the estimator "no motion").
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from tagvio.errors import DatasetError
from tagvio.geometry.camera import PinholeCamera

__all__ = ["check_image", "image_quality"]


def check_image(image: object, camera: PinholeCamera, camera_name: str, t_ns: int) -> NDArray[np.uint8]:
    """The image as a grayscale uint8 (H, W) array of the camera's size, else DatasetError."""
    a = np.asarray(image)
    where = f"VisualFrontend {camera_name}: image at t_ns={t_ns}"
    if a.ndim != 2 or a.dtype != np.uint8:
        raise DatasetError(f"{where} is {a.dtype} {a.shape}; give a grayscale uint8 (H, W) image")
    if a.shape != (camera.height, camera.width):
        raise DatasetError(
            f"{where} is {a.shape[1]}x{a.shape[0]} but the calibration says "
            f"{camera.width}x{camera.height}; check the camera's resolution"
        )
    return a


def image_quality(
    img: NDArray[np.uint8],
    prev: NDArray[np.uint8] | None,
    black_mean: float,
    saturated_mean: float,
    min_texture_std: float,
) -> str | None:
    """The status of a frame to skip (see the module docstring), or None for a usable frame."""
    sub = np.ascontiguousarray(img[::4, ::4])
    m, sd = cv2.meanStdDev(sub)  # one pass (numpy's mean and std: three, and slower)
    mean, std = float(m[0, 0]), float(sd[0, 0])
    if mean < black_mean:
        return "black_frame"
    if mean > saturated_mean:
        return "saturated_frame"
    if std < min_texture_std:
        return "no_texture"
    if prev is not None and _identical(img, prev):
        return "frozen_frame"
    return None


def _identical(a: NDArray[np.uint8], b: NDArray[np.uint8]) -> bool:
    """Bit-identical images (a memory compare for contiguous buffers)."""
    if a.shape != b.shape:
        return False
    if a.flags.c_contiguous and b.flags.c_contiguous:
        return bool(a.data == b.data)
    return bool(np.array_equal(a, b))
