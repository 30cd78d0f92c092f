"""Message conversions: image encodings, AprilTag message layouts and families, ground-truth types."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace
from typing import Any

import cv2
import numpy as np
import pytest
from rosbags.typesys import get_types_from_msg

from tagvio.errors import BagError
from tagvio.io.bag import BagSource, BagTopics
from tagvio.io.bag_msgs import decode_image, ground_truth_from_msg, make_typestore, normalize_family

T0 = 1_500_000_000_000_000_001


def raw_image(img: np.ndarray, encoding: str, bigendian: int = 0) -> Any:
    h, w = img.shape[:2]
    data = np.frombuffer(img.tobytes(), dtype=np.uint8)
    return SimpleNamespace(
        height=h, width=w, encoding=encoding, is_bigendian=bigendian, step=data.size // h, data=data
    )


def test_decode_raw_encodings() -> None:
    rng = np.random.default_rng(0)
    gray = rng.integers(0, 256, (5, 7), dtype=np.uint8)
    np.testing.assert_array_equal(decode_image(raw_image(gray, "mono8"), "sensor_msgs/msg/Image", "x"), gray)
    m16 = rng.integers(0, 65536, (5, 7)).astype(np.uint16)
    np.testing.assert_array_equal(
        decode_image(raw_image(m16, "mono16"), "sensor_msgs/msg/Image", "x"), (m16 >> 8).astype(np.uint8)
    )
    np.testing.assert_array_equal(
        decode_image(raw_image(m16.astype(">u2"), "mono16", bigendian=1), "sensor_msgs/msg/Image", "x"),
        (m16 >> 8).astype(np.uint8),
    )
    bgr = rng.integers(0, 256, (5, 7, 3), dtype=np.uint8)
    expect = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
    np.testing.assert_array_equal(decode_image(raw_image(bgr, "bgr8"), "sensor_msgs/msg/Image", "x"), expect)
    np.testing.assert_array_equal(
        decode_image(raw_image(bgr[..., ::-1].copy(), "rgb8"), "sensor_msgs/msg/Image", "x"), expect
    )
    bayer = rng.integers(0, 256, (6, 8), dtype=np.uint8)
    np.testing.assert_array_equal(
        decode_image(raw_image(bayer, "bayer_rggb8"), "sensor_msgs/msg/Image", "x"),
        cv2.cvtColor(bayer, cv2.COLOR_BayerRG2GRAY),
    )


def test_decode_compressed() -> None:
    rng = np.random.default_rng(1)
    gray = rng.integers(0, 256, (16, 16), dtype=np.uint8)
    ok, png = cv2.imencode(".png", gray)
    assert ok
    msg = SimpleNamespace(format="png", data=png.ravel())
    np.testing.assert_array_equal(decode_image(msg, "sensor_msgs/msg/CompressedImage", "x"), gray)
    ok, jpg = cv2.imencode(".jpg", np.full((16, 16, 3), 128, np.uint8))
    out = decode_image(
        SimpleNamespace(format="jpeg", data=jpg.ravel()), "sensor_msgs/msg/CompressedImage", "x"
    )
    assert out.shape == (16, 16) and out.dtype == np.uint8 and abs(int(out.mean()) - 128) <= 1
    with pytest.raises(BagError, match=r"where: compressed image \('jpeg'\) cannot be decoded"):
        decode_image(
            SimpleNamespace(format="jpeg", data=np.frombuffer(b"garbage", np.uint8)),
            "sensor_msgs/msg/CompressedImage",
            "where",
        )


@pytest.mark.parametrize(
    ("name", "expected"),
    [
        ("tag36h11", "tag36h11"),
        ("tf36h11", "tag36h11"),
        ("36h11", "tag36h11"),
        ("t25h9", "tag25h9"),
        ("tfStandard41h12", "tagStandard41h12"),
        ("", ""),  # detector names are kept: the run resolves them (pipeline.families)
        ("mit", "mit"),
        (" MIT ", "mit"),
        ("umich", "umich"),
    ],
)
def test_normalize_family(name: str, expected: str) -> None:
    assert normalize_family(name) == expected


def test_detector_offsets_follow_the_detector_sources() -> None:
    from tagvio.io.tagnames import detector_offset

    assert detector_offset("mit") == 0.0  # Kaess's detector: OpenCV's pixel centres
    for name in ("", "umich", "tag36h11", "tag25h9"):  # the AprilTag 2/3 library: +0.5 px
        assert detector_offset(name) == -0.5


def test_odometry_twist_is_rotated_into_the_world() -> None:
    c, s = np.cos(0.3), np.sin(0.3)  # rotation about z by 0.3 rad
    q = np.array([0.0, 0.0, np.sin(0.15), np.cos(0.15)])
    v3 = SimpleNamespace
    msg = SimpleNamespace(
        pose=SimpleNamespace(
            pose=SimpleNamespace(
                position=v3(x=1.0, y=2.0, z=3.0), orientation=v3(x=q[0], y=q[1], z=q[2], w=q[3])
            )
        ),
        twist=SimpleNamespace(twist=SimpleNamespace(linear=v3(x=1.0, y=0.0, z=0.0))),
    )
    p, qq, v = ground_truth_from_msg(msg, "nav_msgs/msg/Odometry")
    np.testing.assert_array_equal(p, [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(qq, q)
    np.testing.assert_allclose(v, [c, s, 0.0], atol=1e-15)


NEW_ROS2_DETECTION = (
    "string family\nint32 id\nint32 hamming\nfloat32 goodness\nfloat32 decision_margin\n"
    "float64[2] centre\nfloat64[8] corners\nfloat64[9] homography\n"
)


def test_embedded_definitions_of_a_newer_apriltag_layout(tmp_path: Path) -> None:
    """A ROS 2 bag whose AprilTagDetection uses float64[8] corners: the bag's own definition is used."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    types = get_types_from_msg(NEW_ROS2_DETECTION, "apriltag_msgs/msg/AprilTagDetection")
    types.update(
        get_types_from_msg(
            "std_msgs/Header header\nAprilTagDetection[] detections\n",
            "apriltag_msgs/msg/AprilTagDetectionArray",
        )
    )
    store.register(types)
    T = store.types
    corners = np.array([1.5, 2.5, 11.5, 2.5, 11.5, 12.5, 1.5, 12.5])
    det = T["apriltag_msgs/msg/AprilTagDetection"](
        family="36h11",
        id=12,
        hamming=0,
        goodness=0.0,
        decision_margin=50.0,
        centre=np.array([6.5, 7.5]),
        corners=corners,
        homography=np.zeros(9),
    )
    hdr = T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=T0 // 10**9, nanosec=T0 % 10**9), frame_id="cam"
    )
    msg = T["apriltag_msgs/msg/AprilTagDetectionArray"](header=hdr, detections=[det])
    path = tmp_path / "new_layout"
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection("/detections", "apriltag_msgs/msg/AprilTagDetectionArray", typestore=store)
        w.write(conn, T0 + 5, store.serialize_cdr(msg, "apriltag_msgs/msg/AprilTagDetectionArray"))
    # tagvio's own (released) layout differs: reading must use the definition in the bag
    assert (
        make_typestore(2).fielddefs["apriltag_msgs/msg/AprilTagDetection"]
        != types["apriltag_msgs/msg/AprilTagDetection"]
    )
    got = BagSource(path / "new_layout.mcap").tag_detections("cam0")
    assert got is not None and got[0].t_ns == T0
    d = got[0].detections[0]
    assert (d.family, d.tag_id) == ("tag36h11", 12)
    np.testing.assert_array_equal(d.corners, corners.reshape(4, 2) - 0.5)


def test_tagslam_message_in_a_ros1_bag(tmp_path: Path) -> None:
    from rosbags.rosbag1 import Writer

    store = make_typestore(1)
    T = store.types
    P = T["geometry_msgs/msg/Point"]
    pts = [(10.5, 20.5), (30.5, 20.5), (30.5, 40.5), (10.5, 40.5)]
    tag = T["apriltag_msgs/msg/Apriltag"](
        id=3,
        family="tf36h11",
        hamming=0,
        border=1,
        bits=6,
        center=P(x=20.5, y=30.5, z=0.0),
        corners=[P(x=u, y=v, z=0.0) for u, v in pts],
    )
    hdr = T["std_msgs/msg/Header"](
        seq=1, stamp=T["builtin_interfaces/msg/Time"](sec=1, nanosec=2), frame_id="cam"
    )
    path = tmp_path / "tagslam.bag"
    with Writer(path) as w:
        conn = w.add_connection("/cam0/apriltags", "apriltag_msgs/msg/ApriltagArrayStamped", typestore=store)
        w.write(
            conn,
            5,
            store.serialize_ros1(
                T["apriltag_msgs/msg/ApriltagArrayStamped"](header=hdr, apriltags=[tag]),
                "apriltag_msgs/msg/ApriltagArrayStamped",
            ),
        )
    src = BagSource(path, topics=BagTopics(tags={"left": "/cam0/apriltags"}))
    assert src.camera_names == ("left",)
    got = src.tag_detections("left")
    assert got is not None and got[0].t_ns == 1_000_000_002 and got[0].camera == "left"
    np.testing.assert_array_equal(got[0].detections[0].corners, np.array(pts) - 0.5)
    assert got[0].detections[0].family == "tag36h11"


@pytest.mark.parametrize("ros2", [False, True])
def test_imu_fast_path_matches_deserialization(ros2: bool) -> None:
    from tagvio.io.bag_msgs import imu_from_raw

    store = make_typestore(2 if ros2 else 1)
    T = store.types
    rng = np.random.default_rng(5)
    for n in range(10):  # frame_id lengths 0..9: every CDR alignment case
        g, a = rng.normal(size=3), rng.normal(size=3)
        v = T["geometry_msgs/msg/Vector3"]
        stamp = T["builtin_interfaces/msg/Time"](sec=1_403_715_273, nanosec=262_142_976 + n)
        hdr = (
            T["std_msgs/msg/Header"](stamp=stamp, frame_id="x" * n)
            if ros2
            else T["std_msgs/msg/Header"](seq=n, stamp=stamp, frame_id="x" * n)
        )
        msg = T["sensor_msgs/msg/Imu"](
            header=hdr,
            orientation=T["geometry_msgs/msg/Quaternion"](x=0.1, y=0.2, z=0.3, w=0.9),
            orientation_covariance=rng.normal(size=9),
            angular_velocity=v(x=g[0], y=g[1], z=g[2]),
            angular_velocity_covariance=rng.normal(size=9),
            linear_acceleration=v(x=a[0], y=a[1], z=a[2]),
            linear_acceleration_covariance=rng.normal(size=9),
        )
        raw = bytes(
            store.serialize_cdr(msg, "sensor_msgs/msg/Imu")
            if ros2
            else store.serialize_ros1(msg, "sensor_msgs/msg/Imu")
        )
        got = imu_from_raw(raw, ros2)
        assert got is not None
        assert got[0] == 1_403_715_273_262_142_976 + n
        np.testing.assert_array_equal(got[1], g)
        np.testing.assert_array_equal(got[2], a)
        assert imu_from_raw(raw + b"\0" * 8, ros2) is None  # not the standard layout: deserialize instead


@pytest.mark.parametrize("fmt", ["rosbag1", "mcap"])
def test_ground_truth_from_a_tf_frame_pair(tmp_path: Path, fmt: str) -> None:
    from rosbags.rosbag1 import Writer as W1
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as W2

    ros2 = fmt != "rosbag1"
    store = make_typestore(2 if ros2 else 1)
    if "tf2_msgs/msg/TFMessage" not in store.fielddefs:
        tf_def = "geometry_msgs/TransformStamped[] transforms\n"
        store.register(get_types_from_msg(tf_def, "tf2_msgs/msg/TFMessage"))
    T = store.types

    def tr(t: int, parent: str, child: str, x: float) -> Any:
        stamp = T["builtin_interfaces/msg/Time"](sec=t // 10**9, nanosec=t % 10**9)
        hdr = (T["std_msgs/msg/Header"](stamp=stamp, frame_id=parent) if ros2
               else T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=parent))
        return T["geometry_msgs/msg/TransformStamped"](
            header=hdr, child_frame_id=child, transform=T["geometry_msgs/msg/Transform"](
                translation=T["geometry_msgs/msg/Vector3"](x=x, y=0.0, z=1.0),
                rotation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)))

    path = tmp_path / ("tf.bag" if fmt == "rosbag1" else "tf")
    w: Any = W2(path, version=9, storage_plugin=StoragePlugin.MCAP) if ros2 else W1(path)
    with w:
        conn = w.add_connection("/tf", "tf2_msgs/msg/TFMessage", typestore=store)
        for k in range(5):
            t = T0 + k * 10_000_000
            msg = T["tf2_msgs/msg/TFMessage"](transforms=[tr(t, "world", "other", -1.0),
                                                          tr(t + 1, "/world", "vicon/body", float(k))])
            raw = store.serialize_cdr(msg, "tf2_msgs/msg/TFMessage") if ros2 else \
                store.serialize_ros1(msg, "tf2_msgs/msg/TFMessage")
            w.write(conn, t + 500, raw)
    assert BagSource(path).ground_truth() is None  # /tf is never guessed
    src = BagSource(path, tf_frames=("world", "vicon/body"))
    assert src.topics.ground_truth == "/tf"
    gt = src.ground_truth()
    assert gt is not None
    np.testing.assert_array_equal(gt.t_ns, T0 + 1 + np.arange(5) * 10_000_000)
    np.testing.assert_array_equal(gt.p_w_b[:, 0], np.arange(5.0))
    np.testing.assert_array_equal(gt.q_w_b_xyzw, np.tile([0.0, 0.0, 0.0, 1.0], (5, 1)))
    assert len([r for r in src.stream(ground_truth=True)]) == 5
    with pytest.raises(BagError, match=r"no transform world -> nothing on /tf; frame pairs there: "
                                       r"\['world -> other', 'world -> vicon/body'\]"):
        BagSource(path, tf_frames=("world", "nothing")).ground_truth()
    with pytest.raises(BagError) as err:
        BagSource(path, BagTopics(ground_truth="/tf"))
    assert str(err.value) == (
        f"{path}: topic '/tf' is a tf2_msgs/TFMessage, not a ground-truth topic; evaluate a run against one "
        "of its frame pairs with tagvio evaluate RUN/trajectory.tum BAG --ref-topic /tf:PARENT.CHILD (tagvio "
        "inspect --tf-frames PARENT CHILD shows it as ground truth; tagvio run: source.tf_frames: [PARENT, "
        "CHILD] in the run configuration)")
