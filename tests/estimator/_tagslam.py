"""Helpers of the tests on TagSLAM's shared cases: the cameras (read by the importer), detections
with the family named as the tag map names it, and poses from TagSLAM's solution (``/tf``)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path

import numpy as np

from tagvio.io.calibration import SensorRig
from tagvio.io.records import TagDetectionsMessage


def tagslam_rig(case: Path) -> SensorRig:
    """The cameras of a TagSLAM case as the importer reads them, every pose unknown (identity)."""
    from tagvio.interop import import_tagslam, read_tagslam

    cams = import_tagslam(read_tagslam(case)).cameras
    return SensorRig(None, tuple(replace(c, T_b_c=np.eye(4)) for c in cams))


def tf_pose(bag: Path, parent: str, child: str) -> np.ndarray:
    """The last ``parent -> child`` transform on the /tf of a ROS 1 bag."""
    from tagvio.io.bag_tf import last_transforms

    found = last_transforms(bag).get((parent, child))
    assert found is not None, f"no {parent} -> {child} on /tf of {bag}"
    return found


def tf_poses(bag: Path, parent: str, prefix: str) -> dict[str, np.ndarray]:
    """The last ``parent -> child`` transform of every child whose name starts with ``prefix``."""
    from tagvio.io.bag_tf import last_transforms

    return {c: T for (p, c), T in last_transforms(bag).items() if p == parent and c.startswith(prefix)}


def tagslam_detections(case: Path, topics: Mapping[str, str],
                       family: str = "tag36h11") -> dict[str, list[TagDetectionsMessage]]:
    """The detections of ``tag_detections.bag`` per camera, their family named ``family`` (the
    MIT detector's ``mit`` or ``""``: the family rule is not what these tests test)."""
    from tagvio.io.bag import BagSource, BagTopics

    src = BagSource(case / "tag_detections.bag",
                    topics=BagTopics(imu="", images={}, tags=dict(topics), ground_truth=""))
    out = {}
    for cam in topics:
        out[cam] = [TagDetectionsMessage(m.t_ns, m.camera, tuple(replace(d, family=family)
                                                                 for d in m.detections))
                    for m in src.tag_detections(cam) or []]
    return out
