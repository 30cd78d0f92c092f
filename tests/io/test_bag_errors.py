"""Bad input to the bag reader and writer: each gets a BagError naming the file/topic and what to do."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from tagvio.errors import BagError, DatasetError
from tagvio.io.bag import BagSource, BagTopics, BagWriter, list_topics
from tagvio.io.records import ImuData, TagDetection, TagDetectionsMessage

T0 = 1_000_000_000_000


def small_bag(
    path: Path,
    fmt: str = "rosbag1",
    imu_topics: tuple[str, ...] = ("/imu0",),
    n: int = 400,
    images: bool = True,
) -> None:
    rng = np.random.default_rng(0)
    with BagWriter(path, fmt) as w:
        for topic in imu_topics:
            w._imu_topic = topic  # several IMU topics: only possible through the writer's internals
            t = T0 + np.arange(n, dtype=np.int64) * 5_000_000
            w.write_imu(ImuData(t, rng.normal(size=(n, 3)), rng.normal(size=(n, 3))))
        if images:
            for k in range(8):
                w.add_image("cam0", T0 + k * 50_000_000, rng.integers(0, 256, (120, 160), dtype=np.uint8))


def test_missing_topic_lists_what_the_bag_holds(tmp_path: Path) -> None:
    path = tmp_path / "a.bag"
    small_bag(path)
    with pytest.raises(
        BagError,
        match=r"a\.bag: topic '/imu1' \(IMU\) is not in the bag; it holds: "
        r"/cam0/image_raw \[sensor_msgs/msg/Image, 8\]; /imu0 \[sensor_msgs/msg/Imu, 400\]",
    ):
        BagSource(path, BagTopics(imu="/imu1"))
    with pytest.raises(
        BagError, match=r"topic '/imu0' has type sensor_msgs/msg/Imu, expected images of cam0"
    ):
        BagSource(path, BagTopics(images={"cam0": "/imu0"}))


def test_ambiguous_imu_lists_candidates_and_how_to_choose(tmp_path: Path) -> None:
    path = tmp_path / "two_imus.bag"
    small_bag(path, imu_topics=("/imu_a", "/imu_b"), images=False)
    (path.with_name(path.name + ".calibration") / "topics.yaml").unlink()  # force automatic selection
    with pytest.raises(
        BagError,
        match=r"2 IMU topics, choose one: /imu_a \[sensor_msgs/msg/Imu, 400\]; "
        r"/imu_b \[sensor_msgs/msg/Imu, 400\] \(tagvio run/inspect --topics imu=TOPIC, config key "
        r"source\.topics\.imu; BagTopics\(imu=\.\.\.\)\)",
    ):
        BagSource(path)
    assert len(BagSource(path, BagTopics(imu="/imu_b")).imu()) == 400
    assert BagSource(path, BagTopics(imu="")).imu().t_ns.shape == (0,)  # "" = no IMU


def test_tag_topics_that_cannot_be_matched_to_cameras(tmp_path: Path) -> None:
    path = tmp_path / "tags.bag"
    with BagWriter(
        path,
        "rosbag1",
        BagTopics(
            tags={"cam0": "/x/tags", "cam1": "/y/tags"},
            images={"cam0": "/a/img", "cam1": "/b/img", "cam2": "/c/img"},
        ),
    ) as w:
        for cam in ("cam0", "cam1", "cam2"):
            w.add_image(cam, T0, np.zeros((2, 2), np.uint8))
        for cam in ("cam0", "cam1"):
            w.add_tag_detections(
                TagDetectionsMessage(T0, cam, (TagDetection("tag36h11", 0, np.zeros((4, 2))),))
            )
    (path.with_name(path.name + ".calibration") / "topics.yaml").unlink()
    with pytest.raises(
        BagError, match=r"cannot tell which camera each tag topic belongs to.*--topics cam0\.tags=TOPIC"
    ):
        BagSource(path)
    src = BagSource(path, BagTopics(tags={"cam1": "/y/tags"}))
    assert src.topics.images == {"cam0": "/a/img", "cam1": "/b/img", "cam2": "/c/img"}
    with pytest.raises(BagError, match=r"no topics for cameras \['cam7'\]"):
        list(src.stream(cameras=["cam7"]))


def test_tag_topics_matched_by_namespace(tmp_path: Path) -> None:
    path = tmp_path / "ns.bag"
    with BagWriter(
        path,
        "rosbag1",
        BagTopics(tags={"cam0": "/right/tags"}, images={"cam0": "/left/img", "cam1": "/right/img"}),
    ) as w:
        w.add_image("cam0", T0, np.zeros((2, 2), np.uint8))
        w.add_image("cam1", T0, np.zeros((2, 2), np.uint8))
        w.add_tag_detections(TagDetectionsMessage(T0, "cam0", ()))
    (path.with_name(path.name + ".calibration") / "topics.yaml").unlink()
    assert BagSource(path).topics.tags == {"cam1": "/right/tags"}  # /right/tags goes with /right/img


def test_not_a_bag_and_missing(tmp_path: Path) -> None:
    with pytest.raises(BagError, match=r"nothing\.bag: bag not found"):
        BagSource(tmp_path / "nothing.bag")
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(BagError, match=r"notes\.txt: not a bag: expected a ROS 1 \.bag file"):
        list_topics(tmp_path / "notes.txt")
    assert issubclass(BagError, DatasetError)


@pytest.mark.parametrize("fmt", ["rosbag1", "rosbag2", "mcap"])
def test_truncated_bag(tmp_path: Path, fmt: str) -> None:
    path = tmp_path / ("t.bag" if fmt == "rosbag1" else "t")
    small_bag(path, fmt)
    if fmt == "rosbag1":
        data = path.read_bytes()
        bad = tmp_path / "cut.bag"
        bad.write_bytes(data[: len(data) // 2])
    else:
        bad = tmp_path / "cut"
        shutil.copytree(path, bad)
        f = next(x for x in bad.iterdir() if x.suffix in (".db3", ".mcap"))
        f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    with pytest.raises(BagError, match=r"cut(\.bag)?: cannot open the bag .*truncated or corrupt.*reindex"):
        BagSource(bad)


def test_writer_errors(tmp_path: Path) -> None:
    path = tmp_path / "w.bag"
    small_bag(path, images=False)
    with pytest.raises(BagError, match=r"w\.bag exists already; choose a new path"):
        BagWriter(path)
    with pytest.raises(BagError, match=r"unknown bag format 'ros3'"):
        BagWriter(tmp_path / "x.bag", "ros3")  # type: ignore[arg-type]
    with BagWriter(tmp_path / "y", "rosbag2") as w:
        with pytest.raises(
            BagError, match=r"camera cam0: image must be uint8 \(H, W\) or \(H, W, 3\), got float64"
        ):
            w.add_image("cam0", T0, np.zeros((2, 2)))
        with pytest.raises(BagError, match=r"negative time -1 ns"):
            w.add_imu(-1, np.zeros(3), np.zeros(3))
    with pytest.raises(BagError, match=r"y\.calibration exists already"):
        shutil.rmtree(tmp_path / "y")
        BagWriter(tmp_path / "y", "rosbag2")


def test_writer_rejects_disorder_and_non_finite_values(tmp_path: Path) -> None:
    with BagWriter(tmp_path / "v.bag") as w:
        w.add_imu(T0, np.zeros(3), np.zeros(3))
        with pytest.raises(BagError, match=r"topic /imu0: t_ns=1000000000000 is not after the previous"):
            w.add_imu(T0, np.zeros(3), np.zeros(3))
        with pytest.raises(BagError, match=r"IMU sample at t_ns=1000000000001 has NaN or infinite values"):
            w.add_imu(T0 + 1, np.array([0.0, np.inf, 0.0]), np.zeros(3))
        with pytest.raises(BagError, match=r"camera cam0, t_ns=1000000000000: tag tag36h11:3 has NaN"):
            w.add_tag_detections(
                TagDetectionsMessage(T0, "cam0", (TagDetection("tag36h11", 3, np.full((4, 2), np.nan)),))
            )
        w.add_image("cam0", T0, np.zeros((2, 2), np.uint8))
        with pytest.raises(BagError, match=r"topic /cam0/image_raw: t_ns=999999999999 is not after"):
            w.add_image("cam0", T0 - 1, np.zeros((2, 2), np.uint8))
        assert w.counts == {"/imu0": 1, "/cam0/image_raw": 1}


def test_two_image_topics_of_one_camera_are_ambiguous(tmp_path: Path) -> None:
    path = tmp_path / "one_cam.bag"
    topics = BagTopics(images={"a": "/camera/image_raw", "b": "/camera/image_rect"})
    with BagWriter(path, "rosbag1", topics) as w:
        for cam in ("a", "b"):
            w.add_image(cam, T0, np.zeros((2, 2), np.uint8))
    (path.with_name(path.name + ".calibration") / "topics.yaml").unlink()
    with pytest.raises(
        BagError, match=r"image topics \['/camera/image_raw', '/camera/image_rect'\] look like one camera"
    ):
        BagSource(path)
    src = BagSource(path, BagTopics(images={"cam0": "/camera/image_rect"}))
    assert src.camera_names == ("cam0",)
