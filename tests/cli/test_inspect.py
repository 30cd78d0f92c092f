"""``tagvio inspect``: what a bag or dataset folder holds."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tagvio.cli.main import main
from tagvio.io.bag import BagTopics, BagWriter
from tagvio.io.records import GroundTruth, ImuData, TagDetection, TagDetectionsMessage

T0 = 1_403_715_273_262_142_976


def make_bag(path: Path, fmt: str = "rosbag1", topics: BagTopics | None = None) -> None:
    n = 401  # 2 s of IMU at 200 Hz
    t = T0 + np.arange(n, dtype=np.int64) * 5_000_000
    with BagWriter(path, fmt, topics) as w:
        w.write_imu(ImuData(t, np.zeros((n, 3)), np.ones((n, 3))))
        for k in range(21):  # 1 s of images at 20 Hz
            w.add_image("cam0", T0 + k * 50_000_000, np.zeros((8, 8), np.uint8))
            w.add_tag_detections(
                TagDetectionsMessage(
                    T0 + k * 50_000_000, "cam0", (TagDetection("tag36h11", 1, np.zeros((4, 2))),)
                )
            )
        q = np.tile([0.0, 0.0, 0.0, 1.0], (5, 1))
        w.write_ground_truth(
            GroundTruth(
                T0 + np.arange(5, dtype=np.int64) * 100_000_000,
                np.zeros((5, 3)),
                q,
                np.zeros((5, 3)),
                np.zeros((5, 3)),
                np.zeros((5, 3)),
            )
        )


@pytest.mark.parametrize("fmt", ["rosbag1", "mcap"])
def test_inspect_bag(tmp_path: Path, capsys: pytest.CaptureFixture[str], fmt: str) -> None:
    path = tmp_path / ("b.bag" if fmt == "rosbag1" else "b")
    make_bag(path, fmt)
    assert main(["inspect", str(path)]) == 0
    out = capsys.readouterr().out
    kind = "ROS 1 bag" if fmt == "rosbag1" else "ROS 2 bag folder"
    assert out.splitlines()[0].startswith(f"{path}: {kind}, ")
    assert "topics (4), times from header stamps:" in out
    lines = {ln.split()[0]: ln for ln in out.splitlines() if ln.startswith("  /")}
    assert lines["/imu0"].split()[1:5] == ["sensor_msgs/msg/Imu", "401", "200.0", "Hz"]
    assert lines["/cam0/image_raw"].split()[1:5] == ["sensor_msgs/msg/Image", "21", "20.0", "Hz"]
    assert "(2.000 s)" in lines["/imu0"] and "(1.000 s)" in lines["/cam0/image_raw"]
    tag_type = (
        "apriltag_msgs/msg/ApriltagArrayStamped"
        if fmt == "rosbag1"
        else "apriltag_msgs/msg/AprilTagDetectionArray"
    )
    assert lines["/cam0/tags"].split()[1:3] == [tag_type, "21"]
    assert lines["/ground_truth"].split()[1:5] == ["nav_msgs/msg/Odometry", "5", "10.0", "Hz"]
    assert "time span: 1403715273.262 .. 1403715275.262 s (2.000 s)" in out
    assert (
        "  imu: /imu0\n  cam0: images /cam0/image_raw, tags /cam0/tags\n  ground truth: /ground_truth" in out
    )
    assert "calibration: none" in out and "tag map: none" in out


def test_inspect_quick_and_ambiguous(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "two.bag"
    with BagWriter(path, "rosbag1") as w:
        for topic in ("/imu_a", "/imu_b"):
            w._imu_topic = topic
            w.add_imu(T0, np.zeros(3), np.zeros(3))
    (tmp_path / "two.bag.calibration" / "topics.yaml").unlink()
    assert main(["inspect", "--quick", str(path)]) == 0
    out = capsys.readouterr().out
    assert "topics (2):" in out and "rate" not in out
    assert "selection: not automatic: " in out and "2 IMU topics, choose one" in out
    assert main(["inspect", str(path), "--imu-topic", "/imu_b"]) == 0
    assert "  imu: /imu_b" in capsys.readouterr().out
    assert main(["inspect", str(path), "--imu-topic", "/nope"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("tagvio inspect: error: ") and "topic '/nope' (IMU) is not in the bag" in err


def test_inspect_reports_disorder(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Header stamps that go back or repeat while the receive times increase, as recorders write them."""
    from rosbags.rosbag1 import Writer

    from tagvio.io.bag_msgs import make_typestore

    store = make_typestore(1)
    T = store.types
    path = tmp_path / "d.bag"
    with Writer(path) as w:
        conn = w.add_connection("/imu", "sensor_msgs/msg/Imu", typestore=store)
        for k, t in enumerate((T0, T0 + 10, T0 + 5, T0 + 5, T0 + 20)):
            v = T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
            msg = T["sensor_msgs/msg/Imu"](
                header=T["std_msgs/msg/Header"](
                    seq=k,
                    stamp=T["builtin_interfaces/msg/Time"](sec=t // 10**9, nanosec=t % 10**9),
                    frame_id="imu",
                ),
                orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
                orientation_covariance=np.zeros(9),
                angular_velocity=v,
                angular_velocity_covariance=np.zeros(9),
                linear_acceleration=v,
                linear_acceleration_covariance=np.zeros(9),
            )
            w.write(conn, T0 + 1000 * k, store.serialize_ros1(msg, "sensor_msgs/msg/Imu"))
    assert main(["inspect", str(path)]) == 0
    assert "[1 stamps go back, 1 repeat]" in capsys.readouterr().out
    assert main(["inspect", str(path), "--time-source", "receive"]) == 0
    assert "stamps go back" not in capsys.readouterr().out


def test_inspect_bad_paths(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["inspect", str(tmp_path / "missing.bag")]) == 1
    assert "no such file or folder" in capsys.readouterr().err
    (tmp_path / "x.txt").write_text("")
    assert main(["inspect", str(tmp_path / "x.txt")]) == 1
    assert "not a recording tagvio reads" in capsys.readouterr().err
    assert main(["inspect", str(tmp_path), "--image-topic", "cam0"]) == 1


def test_inspect_euroc_folder(capsys: pytest.CaptureFixture[str], euroc_micro: Path) -> None:
    assert main(["inspect", str(euroc_micro)]) == 0
    out = capsys.readouterr().out
    assert "EuRoC/ASL dataset folder" in out
    assert "imu0: 29120 samples, 200.0 Hz" in out
    assert "cam0: 95 images, 20.0 Hz" in out
    assert "cam1: 95 images" in out and "(4 listed in data.csv but missing, skipped)" in out
    assert "ground truth: 2895 states" in out
    assert "calibration: 2 camera(s), IMU yes" in out and "cam0: 752x480 radtan" in out


def test_inspect_tag_detections_folder(capsys: pytest.CaptureFixture[str], cam_april_tags: Path) -> None:
    assert main(["inspect", str(cam_april_tags)]) == 0
    out = capsys.readouterr().out
    assert "cam0: 0 images; tag detections: 30 frames, 932 tags" in out
    assert "tag map: 36 tags" in out and "ground truth: none" in out


def test_inspect_tf_ground_truth(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from rosbags.rosbag2 import StoragePlugin, Writer

    from tagvio.io.bag_msgs import make_typestore

    store = make_typestore(2)
    T = store.types
    path = tmp_path / "tf"
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection("/tf", "tf2_msgs/msg/TFMessage", typestore=store)
        for k in range(3):
            t = T0 + k * 10_000_000
            hdr = T["std_msgs/msg/Header"](
                stamp=T["builtin_interfaces/msg/Time"](sec=t // 10**9, nanosec=t % 10**9), frame_id="world"
            )
            tr = T["geometry_msgs/msg/TransformStamped"](
                header=hdr,
                child_frame_id="vicon/body",
                transform=T["geometry_msgs/msg/Transform"](
                    translation=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                    rotation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
                ),
            )
            msg = T["tf2_msgs/msg/TFMessage"](transforms=[tr])
            w.write(conn, t, store.serialize_cdr(msg, "tf2_msgs/msg/TFMessage"))
    assert main(["inspect", str(path)]) == 0
    out = capsys.readouterr().out
    assert "tf frame pairs on /tf: world -> vicon/body" in out and "  ground truth: none" in out
    assert main(["inspect", str(path), "--tf-frames", "world", "vicon/body"]) == 0
    assert "  ground truth: /tf" in capsys.readouterr().out


def test_inspect_names_the_options_tagvio_run_has(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Two ground-truth topics: the advice is tagvio run's --topics / source.topics, which inspect takes
    too (it used to name a --ground-truth-topic that only inspect had)."""
    path = tmp_path / "two_gt.bag"
    q = np.tile([0.0, 0.0, 0.0, 1.0], (3, 1))
    with BagWriter(path, "rosbag1") as w:
        w.add_imu(T0, np.zeros(3), np.zeros(3))
        for topic in ("/vicon/a", "/vicon/b"):
            w._gt_topic = topic
            w.write_ground_truth(
                GroundTruth(
                    T0 + np.arange(3, dtype=np.int64) * 10_000_000,
                    np.zeros((3, 3)),
                    q,
                    np.zeros((3, 3)),
                    np.zeros((3, 3)),
                    np.zeros((3, 3)),
                )
            )
    (tmp_path / "two_gt.bag.calibration" / "topics.yaml").unlink()
    assert main(["inspect", "--quick", str(path)]) == 0
    out = capsys.readouterr().out
    assert (
        "selection: not automatic: " + str(path) + ": 2 ground-truth topics, choose one: /vicon/a "
        "[nav_msgs/msg/Odometry, 3]; /vicon/b [nav_msgs/msg/Odometry, 3] (tagvio run/inspect --topics "
        "ground_truth=TOPIC, config key source.topics.ground_truth; BagTopics(ground_truth=...))\n"
    ) in out
    assert main(["inspect", "--quick", str(path), "--topics", "ground_truth=/vicon/b", "imu=/imu0"]) == 0
    out = capsys.readouterr().out
    assert "  imu: /imu0\n  ground truth: /vicon/b\n" in out
    assert (
        "  (choose others with tagvio run --topics imu=/imu0 ground_truth=/vicon/b; "
        "config key source.topics)\n" in out
    )
    with pytest.raises(SystemExit):
        main(["inspect", "--help"])
    helptext = capsys.readouterr().out
    assert "--topics KEY=TOPIC" in helptext and "--ground-truth-topic" not in helptext
    assert "--imu-topic" not in helptext


def test_inspect_lists_tagslam_tf_pairs_as_evaluate_names_them(
    tagslam_case: object, capsys: pytest.CaptureFixture[str]
) -> None:
    bag = tagslam_case(2) / "reference.bag"  # type: ignore[operator]
    assert main(["inspect", "--quick", str(bag)]) == 0
    out = capsys.readouterr().out
    assert "tf frame pairs on /tf: map -> perch, map -> rig, " in out  # ROS 1 tf/tfMessage, listed
    assert (
        "  (a run is evaluated against one with tagvio evaluate RUN/trajectory.tum reference.bag "
        "--ref-topic /tf:PARENT.CHILD, e.g. /tf:map.perch)\n"
    ) in out
    assert "  ground truth: /tagslam/odom/body_rig\n" in out
    assert main(["inspect", "--quick", str(bag), "--tf-frames", "map", "rig"]) == 0
    assert "  ground truth: /tf\n" in capsys.readouterr().out
    from tagvio.io.bag import BagSource

    gt = BagSource(bag, tf_frames=("map", "rig")).ground_truth()  # ROS 1 tf/tfMessage read as tf2's
    assert gt is not None and len(gt) == 461
