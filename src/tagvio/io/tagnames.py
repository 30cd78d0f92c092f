"""Tag family names as recorded detections write them, and the detector they tell of.

Detectors and their ROS wrappers do not all write the AprilTag 3 spelling (``tag36h11``) into a
detection's family: ``36h11``, ``tf36h11`` and ``t36h11`` are common, and TagSLAM's wrapper
(versatran01/apriltag's ``apriltag_ros``) writes the detector type (``mit``) or nothing at all (its
UMich detector). :func:`normalize_family` makes the spelling AprilTag 3's where the name says the
family and keeps a detector name as it is (lower-case); which family such a detection has is the
run's decision (:mod:`tagvio.pipeline.families`). :func:`detector_offset` is the pixel offset of
the detector a name tells of (see :mod:`tagvio.io.bag_msgs` for the sources).
"""

from __future__ import annotations

__all__ = ["DETECTOR_NAMES", "detector_offset", "normalize_family"]

#: Names detectors write in place of a family (TagSLAM's wrapper: the detector type, or nothing).
DETECTOR_NAMES = ("", "mit", "umich")


def normalize_family(name: str) -> str:
    """The AprilTag 3 spelling of a family name: ``tf36h11``, ``36h11``, ``t36h11`` -> ``tag36h11``;
    a detector name (``mit``, ``umich``, any case) or an empty name is returned lower-case, as it
    is (it does not name a family)."""
    n = name.strip()
    if n.lower() in DETECTOR_NAMES:
        return n.lower()
    if n.startswith("tag"):
        return n
    if n.startswith("tf"):
        n = n[2:]
    elif n.startswith("t") and n[1:2].isdigit():
        n = n[1:]
    return "tag" + n


def detector_offset(name: str) -> float:
    """The pixel offset (px) that brings the corners of a detector's message into the OpenCV
    convention, by the (normalized) name in its ``family`` field: 0.0 for ``mit`` (Kaess's
    detector), -0.5 for every other (the AprilTag 2/3 library). See the module docstring."""
    return 0.0 if name == "mit" else -0.5
