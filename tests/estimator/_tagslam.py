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
    from rosbags.highlevel import AnyReader

    from tagvio.geometry.lie import se3_from_pos_quat_xyzw

    found = None
    with AnyReader([bag]) as r:
        for c, _, raw in r.messages(connections=[c for c in r.connections if c.topic == "/tf"]):
            for tr in r.deserialize(raw, c.msgtype).transforms:
                if (tr.header.frame_id, tr.child_frame_id) == (parent, child):
                    p, q = tr.transform.translation, tr.transform.rotation
                    found = se3_from_pos_quat_xyzw(np.array([p.x, p.y, p.z]), np.array([q.x, q.y, q.z, q.w]))
    assert found is not None, f"no {parent} -> {child} on /tf of {bag}"
    return found


def tf_poses(bag: Path, parent: str, prefix: str) -> dict[str, np.ndarray]:
    """The last ``parent -> child`` transform of every child whose name starts with ``prefix``."""
    from rosbags.highlevel import AnyReader

    from tagvio.geometry.lie import se3_from_pos_quat_xyzw

    out: dict[str, np.ndarray] = {}
    with AnyReader([bag]) as r:
        for c, _, raw in r.messages(connections=[c for c in r.connections if c.topic == "/tf"]):
            for tr in r.deserialize(raw, c.msgtype).transforms:
                if tr.header.frame_id == parent and tr.child_frame_id.startswith(prefix):
                    p, q = tr.transform.translation, tr.transform.rotation
                    out[tr.child_frame_id] = se3_from_pos_quat_xyzw(np.array([p.x, p.y, p.z]),
                                                                     np.array([q.x, q.y, q.z, q.w]))
    return out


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
