"""The AprilTag detector's options as a configuration section (``frontend.tag_detector``).

The same options, with the same defaults, as :class:`~tagvio.frontend.tags.TagDetector`'s keyword
arguments (tested); the families, ``quad_decimate`` and the region-of-interest search are keys of
their own (``frontend.families``, ``frontend.quad_decimate``, ``frontend.roi``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

from tagvio.schema import setting

__all__ = ["TagDetectorConfig"]


@dataclass(frozen=True)
class TagDetectorConfig:
    """Options of the AprilTag 3 library and the filters applied to its detections."""

    quad_sigma: float = setting(0.0, lo=0.0, doc=
        "Gaussian blur (sigma, px) of the image before quad detection (AprilTag 3's `quad_sigma`; "
        "0: none)")
    refine_edges: bool = setting(True, "refine the quad edges on the full-resolution image (AprilTag 3)")
    decode_sharpening: float = setting(0.25, lo=0.0, doc=
        "sharpening of the decoded bits (AprilTag 3's `decode_sharpening`)")
    nthreads: int = setting(1, lo=1, doc=
        "threads inside one detection call (the run already overlaps detection with the estimator)")
    min_decision_margin: float = setting(10.0, doc=
        "detections with a lower decode confidence (the library's decision margin) are rejected "
        "(`skips.detector_rejected_margin`)")
    max_hamming: int = setting(0, lo=0, hi=2, doc=
        "bit errors corrected in a tag's code (0..2); more finds damaged tags but risks wrong ids")
    min_area_px2: float = setting(64.0, lo=0.0, doc=
        "detections whose corner quadrilateral is smaller than this (px^2) are rejected")
    min_sin_angle: float = setting(0.1, lo=0.0, hi=0.999999, doc=
        "detections whose quadrilateral has a corner angle with a sine below this (degenerate, seen "
        "edge-on) are rejected")
    duplicates: str = setting("drop", choices=("drop", "keep_best", "keep_all"), doc=
        "one image showing the same (family, id) more than once: `drop` every copy (the tag map "
        "makes each id one physical tag, so at most one is real), `keep_best` (highest decision "
        "margin) or `keep_all` (scenes with repeated ids)")

    def kwargs(self) -> dict[str, Any]:
        """The options as :class:`~tagvio.frontend.tags.TagDetector` keyword arguments."""
        return asdict(self)
