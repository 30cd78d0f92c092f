"""Helpers of the tests on TagSLAM's shared cases: the cameras of ``cameras.yaml``, detections
with the family named as the tag map names it, and poses from TagSLAM's solution (``/tf``)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path

import numpy as np

from tagvio.io.calibration import SensorRig
from tagvio.io.records import TagDetectionsMessage


def tagslam_rig(case: Path) -> SensorRig:
    """The cameras of a TagSLAM case's cameras.yaml, every pose unknown (identity)."""
    import yaml

    from tagvio.geometry.camera import PinholeCamera
    from tagvio.io.calibration import CameraCalibration

    d = yaml.safe_load((case / "cameras.yaml").read_text())
    cams = []
    for name in sorted(d):
        c = d[name]
        fx, fy, cx, cy = c["intrinsics"]
        w, h = c["resolution"]
        model = {"equidistant": "equidistant", "plumb_bob": "radtan"}[c["distortion_model"]]
        pinhole = PinholeCamera(w, h, fx, fy, cx, cy, model, tuple(c["distortion_coeffs"]))
        cams.append(CameraCalibration(name, pinhole, np.eye(4)))
    return SensorRig(None, tuple(cams))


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
