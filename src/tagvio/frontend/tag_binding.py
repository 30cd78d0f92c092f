"""The AprilTag 3 C detector through pyapriltags' ctypes binding, returning only what tagvio uses.

``pyapriltags.Detector.detect`` builds, per detection, a NamedTuple with copies of the homography
(through a ctypes array type created per call), the centre and the corners: about 15 us per
detection, 0.4 ms per frame with the 26 tags of the simulator's ``default`` scene. :class:`RawDetector`
makes the same C calls on the same detector (``apriltag_detector_detect``, then
``apriltag_detections_destroy`` and ``image_u8_destroy``) and reads each detection's family name,
id, hamming distance, decision margin and corners straight from the C struct: the same values,
bit for bit (tested against ``pyapriltags.Detector.detect``).

It relies on pyapriltags' ctypes declarations of the C structs (``_ApriltagDetection``,
``_ZArray``) and its ``_convert_image``; :func:`make_raw_detector` falls back to the binding's own
``detect`` when they are missing (another pyapriltags version).
"""

from __future__ import annotations

import ctypes
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

__all__ = ["RawDetection", "RawDetector", "make_raw_detector"]


class RawDetection(NamedTuple):
    """One detection as the library returns it (its pixel convention: pixel centres at +0.5)."""

    tag_family: bytes
    tag_id: int
    hamming: int
    decision_margin: float
    corners: NDArray[np.float64]  # (4, 2)


class RawDetector:
    """``detect(img) -> list[RawDetection]`` on a ``pyapriltags.Detector`` (not re-entrant, as it)."""

    def __init__(self, detector: Any, detection_struct: Any) -> None:
        self._det = detector
        self._lib = detector.libc
        self._struct = detection_struct
        self._ptr_size = ctypes.sizeof(ctypes.c_void_p)

    @property
    def tag_detector_ptr(self) -> Any:
        """The C detector (``apriltag_detector_t *``) of the wrapped binding."""
        return self._det.tag_detector_ptr

    def detect(self, img: NDArray[np.uint8]) -> list[RawDetection]:
        det, lib = self._det, self._lib
        c_img = det._convert_image(img)
        try:
            zs = lib.apriltag_detector_detect(det.tag_detector_ptr, c_img)
            try:
                za = zs.contents
                n = int(za.size)
                if n == 0:
                    return []
                if int(za.el_sz) != self._ptr_size:
                    raise RuntimeError(f"pyapriltags: detections array of {za.el_sz}-byte elements")
                addrs = (ctypes.c_void_p * n).from_address(za.data)  # apriltag_detection_t *[n]
                out = []
                for addr in addrs:
                    tag = self._struct.from_address(addr)
                    corners = np.frombuffer(tag.p, dtype=np.float64).reshape(4, 2).copy()
                    name = tag.family.contents.name
                    out.append(RawDetection(name, tag.id, tag.hamming, tag.decision_margin, corners))
                return out
            finally:
                lib.apriltag_detections_destroy(zs)
        finally:
            lib.image_u8_destroy(c_img)


def make_raw_detector(detector: Any) -> Any:
    """A :class:`RawDetector` on ``detector`` (a ``pyapriltags.Detector``), or the detector itself
    when the binding does not declare what :class:`RawDetector` reads."""
    try:
        from pyapriltags import apriltags as binding

        struct = binding._ApriltagDetection
        names = [f[0] for f in struct._fields_]
        if names[:4] != ["family", "id", "hamming", "decision_margin"] or "p" not in names:
            return detector
        if not callable(getattr(detector, "_convert_image", None)) or detector.libc is None:
            return detector
    except (ImportError, AttributeError):
        return detector
    return RawDetector(detector, struct)
