"""Round trips through BagWriter -> BagSource for ROS 1, ROS 2 sqlite3 and ROS 2 mcap bags."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tagvio.geometry.camera import PinholeCamera
from tagvio.geometry.lie import matrix_to_quat_xyzw, se3_exp
from tagvio.io.bag import BagSource, BagTopics, BagWriter, calibration_dir, list_topics
from tagvio.io.calibration import CameraCalibration, ImuCalibration, SensorRig
from tagvio.io.records import (
    GroundTruth,
    GroundTruthState,
    ImageMessage,
    ImuData,
    ImuSample,
    TagDetection,
    TagDetectionsMessage,
)
from tagvio.io.tagmap import TagMap, TagSpec

FORMATS = ("rosbag1", "rosbag2", "mcap")
T0 = 1_403_715_273_262_142_976  # EuRoC-like stamps: ns precision matters


def bag_path(tmp_path: Path, fmt: str) -> Path:
    return tmp_path / ("rec.bag" if fmt == "rosbag1" else f"rec_{fmt}")


def make_data(seed: int = 0, n_imu: int = 120, n_img: int = 6):
    rng = np.random.default_rng(seed)
    t_imu = T0 + np.arange(n_imu, dtype=np.int64) * 5_000_000 + rng.integers(0, 999, n_imu)
    imu = ImuData(np.sort(t_imu), rng.normal(size=(n_imu, 3)), rng.normal(scale=9.0, size=(n_imu, 3)))
    t_img = T0 + np.arange(n_img, dtype=np.int64) * 50_000_000 + 7  # odd ns
    images = {
        cam: [rng.integers(0, 256, (24, 40), dtype=np.uint8) for _ in range(n_img)]
        for cam in ("cam0", "cam1")
    }
    tags = []
    for k, t in enumerate(t_img):
        dets = tuple(
            TagDetection("tag36h11", int(i), rng.uniform(-0.5, 751.5, (4, 2))) for i in range(k % 3)
        )  # 0, 1 or 2 detections: empty messages too
        tags.append(TagDetectionsMessage(int(t), "cam0", dets))
    n_gt = 30
    xi = rng.normal(scale=0.5, size=(n_gt, 6))
    T = se3_exp(xi)
    gt = GroundTruth(
        T0 + np.arange(n_gt, dtype=np.int64) * 25_000_000 + 3,
        T[:, :3, 3],
        matrix_to_quat_xyzw(T[:, :3, :3]),
        rng.normal(size=(n_gt, 3)),
        np.full((n_gt, 3), np.nan),
        np.full((n_gt, 3), np.nan),
    )
    return imu, t_img, images, tags, gt


def write_bag(path: Path, fmt: str, data, **kw) -> None:
    imu, t_img, images, tags, gt = data
    with BagWriter(path, fmt, **kw) as w:
        w.write_imu(imu)
        for k, t in enumerate(t_img):
            for cam in images:
                w.add_image(cam, int(t), images[cam][k])
            w.add_tag_detections(tags[k])
        w.write_ground_truth(gt)


@pytest.mark.parametrize("fmt", FORMATS)
def test_round_trip_exact(tmp_path: Path, fmt: str) -> None:
    data = make_data()
    imu, t_img, images, tags, gt = data
    path = bag_path(tmp_path, fmt)
    write_bag(path, fmt, data, tag_pixel_offset=0.0)
    src = BagSource(path, tag_pixel_offset=0.0)
    assert src.topics == BagTopics(
        "/imu0",
        {"cam0": "/cam0/image_raw", "cam1": "/cam1/image_raw"},
        {"cam0": "/cam0/tags"},
        "/ground_truth",
    )
    assert src.camera_names == ("cam0", "cam1")

    got = src.imu()
    assert got.t_ns.dtype == np.int64
    np.testing.assert_array_equal(got.t_ns, imu.t_ns)
    np.testing.assert_array_equal(got.gyro, imu.gyro)
    np.testing.assert_array_equal(got.accel, imu.accel)

    for cam in ("cam0", "cam1"):
        msgs = list(src.images(cam))
        assert [m.t_ns for m in msgs] == [int(t) for t in t_img]
        for m, ref in zip(msgs, images[cam]):
            assert m.camera == cam
            np.testing.assert_array_equal(m.image(), ref)

    dets = src.tag_detections("cam0")
    assert dets is not None and len(dets) == len(tags)
    for a, b in zip(dets, tags):
        assert (a.t_ns, a.camera, len(a.detections)) == (b.t_ns, b.camera, len(b.detections))
        for da, db in zip(a.detections, b.detections):
            assert (da.family, da.tag_id) == (db.family, db.tag_id)
            np.testing.assert_array_equal(da.corners, db.corners)  # bit-exact without the offset
    assert src.tag_detections("cam1") is None

    g = src.ground_truth()
    assert g is not None
    np.testing.assert_array_equal(g.t_ns, gt.t_ns)
    np.testing.assert_array_equal(g.p_w_b, gt.p_w_b)
    np.testing.assert_array_equal(g.q_w_b_xyzw, gt.q_w_b_xyzw)
    # Odometry's twist is in the child frame: rotated there and back
    np.testing.assert_allclose(g.v_w_b, gt.v_w_b, rtol=0, atol=1e-12)
    assert np.isnan(g.b_gyro).all() and np.isnan(g.b_accel).all()


@pytest.mark.parametrize("fmt", FORMATS)
def test_tag_corners_apriltag_convention(tmp_path: Path, fmt: str) -> None:
    """Default: corners are stored +0.5 px (as AprilTag 3 ROS detectors publish) and read back -0.5 px."""
    rng = np.random.default_rng(3)
    corners = rng.uniform(0.0, 700.0, (4, 2))
    path = bag_path(tmp_path, fmt)
    with BagWriter(path, fmt) as w:
        w.add_tag_detections(TagDetectionsMessage(T0, "cam0", (TagDetection("tag25h9", 7, corners),)))
    raw = BagSource(path, tag_pixel_offset=0.0).tag_detections("cam0")
    assert raw is not None
    np.testing.assert_allclose(raw[0].detections[0].corners, corners + 0.5, rtol=0, atol=1e-12)
    back = BagSource(path).tag_detections("cam0")
    assert back is not None
    d = back[0].detections[0]
    assert (d.family, d.tag_id) == ("tag25h9", 7)
    assert np.max(np.abs(d.corners - corners)) < 1e-12


@pytest.mark.parametrize("fmt", FORMATS)
def test_tag_corners_of_the_mit_detector_are_not_shifted(tmp_path: Path, fmt: str) -> None:
    """A detection named 'mit' (Kaess's detector, OpenCV's pixel centres) is written and read
    without the half-pixel shift of the AprilTag 3 families; the family name stays 'mit'."""
    corners = np.random.default_rng(4).uniform(0.0, 700.0, (4, 2))
    path = bag_path(tmp_path, fmt)
    with BagWriter(path, fmt) as w:
        w.add_tag_detections(TagDetectionsMessage(T0, "cam0", (TagDetection("mit", 7, corners),
                                                               TagDetection("tag36h11", 8, corners))))
    raw = BagSource(path, tag_pixel_offset=0.0).tag_detections("cam0")
    assert raw is not None
    np.testing.assert_allclose(raw[0].detections[0].corners, corners, rtol=0, atol=0)
    np.testing.assert_allclose(raw[0].detections[1].corners, corners + 0.5, rtol=0, atol=1e-12)
    back = BagSource(path).tag_detections("cam0")
    assert back is not None
    assert [d.family for d in back[0].detections] == ["mit", "tag36h11"]
    for d in back[0].detections:
        assert np.max(np.abs(d.corners - corners)) < 1e-12
    exact = np.array([[10.25, 20.5], [30.0, 20.75], [30.125, 40.0], [10.0, 40.5]])  # dyadic: exact
    path2 = tmp_path / ("b2.bag" if fmt == "rosbag1" else "b2")
    with BagWriter(path2, fmt) as w:
        w.add_tag_detections(TagDetectionsMessage(T0, "cam0", (TagDetection("tag36h11", 1, exact),)))
    back2 = BagSource(path2).tag_detections("cam0")
    assert back2 is not None
    np.testing.assert_array_equal(back2[0].detections[0].corners, exact)


@pytest.mark.parametrize("fmt", FORMATS)
def test_png_images_and_pose_ground_truth(tmp_path: Path, fmt: str) -> None:
    rng = np.random.default_rng(1)
    imgs = [rng.integers(0, 256, (30, 50), dtype=np.uint8) for _ in range(3)]
    bgr = rng.integers(0, 256, (30, 50, 3), dtype=np.uint8)
    path = bag_path(tmp_path, fmt)
    T = se3_exp(rng.normal(size=(4, 6)))
    gt = GroundTruth(
        T0 + np.arange(4, dtype=np.int64),
        T[:, :3, 3],
        matrix_to_quat_xyzw(T[:, :3, :3]),
        np.zeros((4, 3)),
        np.zeros((4, 3)),
        np.zeros((4, 3)),
    )
    with BagWriter(path, fmt, image_format="png", ground_truth_type="pose") as w:
        for k, im in enumerate(imgs):
            w.add_image("cam0", T0 + k * 1000, im)
        w.add_image("cam1", T0, bgr)
        w.write_ground_truth(gt)
    infos = {t.name: t for t in list_topics(path)}
    assert infos["/cam0/image_raw/compressed"].msgtype == "sensor_msgs/msg/CompressedImage"
    assert infos["/cam0/image_raw/compressed"].count == 3
    assert infos["/ground_truth"].msgtype == "geometry_msgs/msg/PoseStamped"
    src = BagSource(path)
    for m, ref in zip(src.images("cam0"), imgs):
        np.testing.assert_array_equal(m.image(), ref)  # PNG is lossless
    import cv2

    np.testing.assert_array_equal(
        next(iter(src.images("cam1"))).image(), cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
    )
    g = src.ground_truth()
    assert g is not None
    np.testing.assert_array_equal(g.p_w_b, gt.p_w_b)
    np.testing.assert_array_equal(g.q_w_b_xyzw, gt.q_w_b_xyzw)
    assert np.isnan(g.v_w_b).all()  # a PoseStamped has no velocity


@pytest.mark.parametrize("fmt", FORMATS)
def test_stream_time_order_and_priorities(tmp_path: Path, fmt: str) -> None:
    data = make_data(seed=2)
    imu, t_img, images, tags, gt = data
    # one IMU sample exactly at each image time: it must come first, then tags, then images
    t_all = np.sort(np.concatenate([imu.t_ns, t_img]))
    n = t_all.size
    imu2 = ImuData(t_all, np.zeros((n, 3)), np.ones((n, 3)))
    path = bag_path(tmp_path, fmt)
    write_bag(path, fmt, (imu2, t_img, images, tags, gt))
    src = BagSource(path)
    recs = list(src.stream(ground_truth=True))
    assert len(recs) == n + 2 * len(t_img) + len(tags) + len(gt)
    keys = [
        (r.t_ns, {ImuSample: 0, TagDetectionsMessage: 1, ImageMessage: 2, GroundTruthState: 3}[type(r)])
        for r in recs
    ]
    assert keys == sorted(keys)
    at = [type(r).__name__ for r in recs if r.t_ns == int(t_img[1])]
    assert at == ["ImuSample", "TagDetectionsMessage", "ImageMessage", "ImageMessage"]
    # selections
    only_cam1 = list(src.stream(cameras=["cam1"], tags=True, imu=False))
    assert {type(r) for r in only_cam1} == {ImageMessage}
    assert all(r.camera == "cam1" for r in only_cam1 if isinstance(r, ImageMessage))
    no_images = list(src.stream(images=False))
    assert not any(isinstance(r, ImageMessage) for r in no_images)
    assert sum(isinstance(r, ImuSample) for r in no_images) == n


@pytest.mark.parametrize("fmt", FORMATS)
def test_rig_and_tag_map_beside_the_bag(tmp_path: Path, fmt: str) -> None:
    cam = PinholeCamera(
        752,
        480,
        458.654,
        457.296,
        367.215,
        248.375,
        "radtan",
        (-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05),
    )
    T_b_c = se3_exp(np.array([0.01, -0.02, 0.03, 0.1, 0.2, -0.05]))
    rig = SensorRig(
        ImuCalibration(1.7e-4, 1.9e-5, 2.0e-3, 3.0e-3, 200.0),
        (CameraCalibration("cam0", cam, T_b_c, 20.0, 1234),),
    )
    tag_map = TagMap((TagSpec("tag36h11", 4, 0.088, se3_exp(np.array([0.1, 0, 0, 1.0, 2.0, 0.5]))),))
    path = bag_path(tmp_path, fmt)
    topics = BagTopics(imu="/sensors/imu", images={"cam0": "/left/image"})
    with BagWriter(path, fmt, topics) as w:
        w.write_rig(rig)
        w.write_tag_map(tag_map)
        w.add_imu(T0, np.zeros(3), np.array([0, 0, 9.81]))
        w.add_image("cam0", T0, np.zeros((480, 752), np.uint8))
    side = calibration_dir(path)
    assert sorted(p.name for p in side.iterdir()) == ["camchain.yaml", "imu.yaml", "tags.yaml", "topics.yaml"]
    src = BagSource(path)
    assert src.topics.imu == "/sensors/imu" and src.topics.images == {"cam0": "/left/image"}
    assert src.rig is not None and src.rig.imu is not None
    c = src.rig.camera("cam0")
    assert c.camera == cam and c.timeshift_ns == 1234
    np.testing.assert_allclose(c.T_b_c, T_b_c, atol=1e-9)
    assert src.rig.imu.gyro_noise_density == pytest.approx(1.7e-4)
    assert src.tag_map is not None and len(src.tag_map) == 1
    np.testing.assert_allclose(src.tag_map.tags[0].T_m_t, tag_map.tags[0].T_m_t, atol=1e-9)
    # explicit objects win over the side-car files
    other = TagMap(())
    assert BagSource(path, tag_map=other).tag_map is other


def test_kalibr_rostopics_choose_the_topics(tmp_path: Path) -> None:
    """Without topics.yaml, the camchain's rostopic entries map cameras to topics (here against the
    sorted-order guess, which would swap them)."""
    cam = PinholeCamera(64, 48, 50.0, 50.0, 32.0, 24.0)
    rig = SensorRig(ImuCalibration(1e-4, 1e-5, 1e-3, 1e-4),
                    (CameraCalibration("cam0", cam, np.eye(4)), CameraCalibration("cam1", cam, np.eye(4))))
    path = tmp_path / "k.bag"
    topics = BagTopics(imu="/imu", images={"cam0": "/z/image", "cam1": "/a/image"})
    with BagWriter(path, "rosbag1", topics) as w:
        w.write_rig(rig)
        w.add_imu(T0, np.zeros(3), np.zeros(3))
        w.add_image("cam0", T0, np.zeros((48, 64), np.uint8))
        w.add_image("cam1", T0, np.ones((48, 64), np.uint8))
    side = calibration_dir(path)
    (side / "topics.yaml").unlink()
    src = BagSource(path)
    assert src.topics.images == {"cam0": "/z/image", "cam1": "/a/image"} and src.topics.imu == "/imu"
    assert int(next(iter(src.images("cam1"))).image()[0, 0]) == 1
    # the same files given explicitly, from elsewhere
    other = tmp_path / "calib"
    side.rename(other)
    src = BagSource(path, rig=other / "camchain.yaml")
    assert src.topics.images == {"cam0": "/z/image", "cam1": "/a/image"}
    assert src.rig is not None and src.rig.imu is not None and len(src.rig.cameras) == 2
    assert src.warnings == []
    # without calibration: automatic (sorted) order
    assert BagSource(path).topics.images == {"cam0": "/a/image", "cam1": "/z/image"}
    # a rig whose camera names do not match the bag's
    lone = SensorRig(None, (CameraCalibration("left", cam, np.eye(4)),))
    assert BagSource(path, rig=lone).warnings == [
        "cameras ['cam0', 'cam1'] have topics but no calibration (the calibration has ['left']); name "
        "the topics with the calibration's camera names: --topics left=TOPIC (source.topics.images)",
        "calibrated cameras ['left'] have no image or tag topic in the bag",
    ]
