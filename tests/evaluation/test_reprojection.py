"""evaluation.reprojection: per-frame corner reprojection RMS, exact on synthetic poses, and on
TagSLAM's shared cases the proof of the corner order and pixel convention of its detectors."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from tagvio.evaluation.reprojection import frame_reprojection
from tagvio.geometry.camera import PinholeCamera
from tagvio.io.calibration import CameraCalibration
from tagvio.io.records import TagDetection, TagDetectionsMessage
from tagvio.io.tagmap import tag_corners

CAM = CameraCalibration("cam0", PinholeCamera(640, 480, 500.0, 500.0, 320.0, 240.0), np.eye(4))


def _tag_at(z: float) -> np.ndarray:
    T = np.eye(4)
    T[2, 3] = z
    return T


def test_exact_corners_give_zero_and_a_shift_gives_its_norm() -> None:
    T_w_t = _tag_at(2.0)
    uv, _ = CAM.camera.project(tag_corners(0.2) + T_w_t[:3, 3])
    msgs = [TagDetectionsMessage(10, "cam0", (TagDetection("tag36h11", 3, uv),)),
            TagDetectionsMessage(20, "cam0", (TagDetection("tag36h11", 3, uv + np.array([0.3, 0.4])),
                                              TagDetection("tag36h11", 4, uv)))]
    r = frame_reprojection({10: np.eye(4), 20: np.eye(4)}, {"cam0": CAM},
                           {("tag36h11", 3): (T_w_t, 0.2)}, msgs)
    assert r.t_ns.tolist() == [10, 20]
    np.testing.assert_allclose(r.rms_px, [0.0, 0.5], atol=1e-9)
    assert r.n_corners.tolist() == [4, 4] and dict(r.skipped) == {"unknown_tag": 1}
    assert r.overall_rms_px == pytest.approx(np.sqrt(0.25 / 2))


def test_poses_are_matched_within_the_tolerance_and_counted_when_missing() -> None:
    T_w_t = _tag_at(2.0)
    uv, _ = CAM.camera.project(tag_corners(0.2) + T_w_t[:3, 3])
    msgs = [TagDetectionsMessage(1_000, "cam0", (TagDetection("tag36h11", 3, uv),)),
            TagDetectionsMessage(9_000, "cam0", (TagDetection("tag36h11", 3, uv),)),
            TagDetectionsMessage(9_000, "cam7", (TagDetection("tag36h11", 3, uv),))]
    r = frame_reprojection({1_400: np.eye(4)}, {"cam0": CAM}, {("tag36h11", 3): (T_w_t, 0.2)}, msgs,
                           max_dt_ns=500)
    assert r.t_ns.tolist() == [1_000]
    assert dict(r.skipped) == {"no_pose": 1, "no_camera": 1}


ORDERS = {"as recorded": [0, 1, 2, 3], "rotated by one": [1, 2, 3, 0], "rotated by two": [2, 3, 0, 1],
          "reversed": [3, 2, 1, 0]}


def _tagslam_solution(case: Path, n: int) -> tuple[dict[int, np.ndarray], CameraCalibration,
                                                     dict[tuple[str, int], tuple[np.ndarray, float]]]:
    """TagSLAM's poses (T_w_b by time), camera (T_b_c from its /tf) and tags of a case."""
    from _tagslam_cases import reference_tf
    from tagvio.interop import import_tagslam, read_tagslam

    tf = reference_tf(case)
    cal = import_tagslam(read_tagslam(case)).cameras[0]
    if n == 16:  # world: TagSLAM's map; body: the camera rig
        T_map_lab = tf[("map", "lab")][0][1]
        tags = {("tag36h11", int(c[4:])): (T_map_lab @ v[-1][1], 0.16)
                for (p, c), v in tf.items() if p == "lab" and c.startswith("tag_")}
        T_w_b = dict(tf[("map", "cam_rig")])
        T_b_c = tf[("cam_rig", "cam0")][-1][1]
    else:  # 23: a static camera watching a moving board; world: the board
        T_map_rig = tf[("map", "rig")][-1][1]
        T_w_b = {t: np.linalg.inv(T) @ T_map_rig for t, T in tf[("map", "tag_board")]}
        tags = {("tag36h11", int(c[4:])): (v[-1][1], 0.049)
                for (p, c), v in tf.items() if p == "tag_board" and c.startswith("tag_")}
        T_b_c = tf[("rig", "cam0")][-1][1]
    return T_w_b, replace(cal, T_b_c=T_b_c), tags


@pytest.mark.parametrize(("n", "name", "offset", "rms_as_recorded"),
                         [(16, "mit", 0.0, 0.2), (23, "", -0.5, 1.0)])
def test_tagslam_detections_reproject_in_the_recorded_corner_order(
        tagslam_case: Callable[[int], Path], n: int, name: str, offset: float,
        rms_as_recorded: float) -> None:
    """TagSLAM's messages (test 16: MIT detector, family 'mit'; test 23: UMich, family '') keep the
    conventions' corner order: TagSLAM's own solution (its /tf) reprojects the corners as tagvio
    reads them at its fit's level (~0.1 px and ~0.9 px), every other order at tens of pixels. The
    reader's per-detector offset (0 for mit, -0.5 for the AprilTag library) is applied."""
    from tagvio.interop import import_tagslam, read_bag_info, read_tagslam
    from tagvio.io.bag import BagTopics
    from tagvio.io.bag_reader import BagSource

    case = tagslam_case(n)
    topic = import_tagslam(read_tagslam(case), read_bag_info(case / "tag_detections.bag")).tag_topics["cam0"]
    src = BagSource(case / "tag_detections.bag", topics=BagTopics(tags={"cam0": topic}))
    msgs = [r for r in src.stream(images=False, imu=False) if isinstance(r, TagDetectionsMessage)]
    assert {d.family for m in msgs for d in m.detections} == {name}
    raw = BagSource(case / "tag_detections.bag", topics=BagTopics(tags={"cam0": topic}), tag_pixel_offset=0.0)
    first_raw = next(r for r in raw.stream(images=False, imu=False) if isinstance(r, TagDetectionsMessage))
    np.testing.assert_allclose(msgs[0].detections[0].corners - first_raw.detections[0].corners, offset)
    T_w_b, cal, tags = _tagslam_solution(case, n)
    rms = {}
    for order, perm in ORDERS.items():
        ms = [TagDetectionsMessage(m.t_ns, m.camera, tuple(TagDetection("tag36h11", d.tag_id, d.corners[perm])
                                                           for d in m.detections)) for m in msgs]
        r = frame_reprojection(T_w_b, {"cam0": cal}, tags, ms, max_dt_ns=2_000_000)
        assert r.t_ns.size == len(msgs) and not r.skipped
        rms[order] = r.overall_rms_px
    assert rms["as recorded"] < rms_as_recorded
    assert min(v for k, v in rms.items() if k != "as recorded") > 50.0
