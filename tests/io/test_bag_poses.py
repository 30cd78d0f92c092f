"""Trajectories from bags (io/bag_poses.py): every pose message type, evo's tf IDs, ROS 1 and ROS 2,
read exactly as written and as evo 1.38 reads them (the oracle); stamps that repeat; clear errors."""

from __future__ import annotations

import importlib
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tagvio.errors import BagError, TrajectoryError
from tagvio.geometry.lie import interpolate_poses, se3_exp, se3_from_pos_quat_xyzw, se3_inv
from tagvio.io.bag_msgs import make_typestore
from tagvio.io.bag_poses import parse_pose_topic, pose_topic_choices, read_bag_trajectory
from tagvio.io.bag_topics import BagTopics
from tagvio.io.bag_writer import BagWriter
from tagvio.io.records import GroundTruth
from tagvio.io.trajectory import Trajectory

T0 = 1_531_196_522_254_671_211


def _traj(n: int = 60, seed: int = 0) -> Trajectory:
    rng = np.random.default_rng(seed)
    t = T0 + np.cumsum(rng.integers(30_000_000, 40_000_000, n)).astype(np.int64)
    T = se3_exp(np.cumsum(rng.normal(0.0, 0.05, (n, 6)), axis=0))
    return Trajectory.from_matrices(t, T)


def _gt_bag(path: Path, traj: Trajectory, fmt: str, gt_type: str, topic: str = "/ground_truth") -> Path:
    n = len(traj)
    nan3 = np.full((n, 3), np.nan)
    with BagWriter(path, fmt, BagTopics(ground_truth=topic), ground_truth_type=gt_type) as w:  # type: ignore[arg-type]
        w.write_ground_truth(GroundTruth(traj.t_ns, traj.p, traj.q_xyzw, np.zeros((n, 3)), nan3, nan3))
    return path


def _evo_reader(path: Path, ros2: bool) -> Any:
    """evo's bag reader (its Python API; HOME moved while it writes its settings) or a skip."""
    old = os.environ.get("HOME")
    os.environ["HOME"] = str(path.parent)
    try:
        fi = importlib.import_module("evo.tools.file_interface")
    except ImportError as exc:
        pytest.skip(f"evo is not importable ({exc})")
    finally:
        if old is not None:
            os.environ["HOME"] = old
    from rosbags.rosbag1 import Reader as Reader1
    from rosbags.rosbag2 import Reader as Reader2

    return fi, (Reader2 if ros2 else Reader1)(path)


@pytest.mark.parametrize(
    ("fmt", "gt_type"), [("rosbag1", "odometry"), ("rosbag2", "pose"), ("mcap", "transform")]
)
def test_pose_topics_read_exactly_and_as_evo_reads_them(tmp_path: Path, fmt: str, gt_type: str) -> None:
    traj = _traj()
    bag = _gt_bag(tmp_path / ("gt.bag" if fmt == "rosbag1" else "gt"), traj, fmt, gt_type)
    got, order = read_bag_trajectory(bag, "/ground_truth")
    assert order.clean and order.n_read == len(traj)
    np.testing.assert_array_equal(got.t_ns, traj.t_ns)
    np.testing.assert_array_equal(got.p, traj.p)
    np.testing.assert_array_equal(got.q_xyzw, traj.q_xyzw)
    assert np.array_equal(read_bag_trajectory(bag, None)[0].p, traj.p)  # the only pose topic
    fi, reader = _evo_reader(bag, fmt != "rosbag1")
    reader.open()
    try:
        ev = fi.read_bag_trajectory(reader, "/ground_truth")
    finally:
        reader.close()
    np.testing.assert_array_equal(ev.positions_xyz, got.p)
    np.testing.assert_array_equal(ev.orientations_quat_wxyz[:, [1, 2, 3, 0]], got.q_xyzw)
    np.testing.assert_allclose(ev.timestamps, got.t_ns * 1e-9, rtol=0, atol=1e-6)


def _write_raw(path: Path, ros2: bool, messages: list[tuple[str, str, int, Any]]) -> Path:
    """A bag of the given (topic, msgtype, t_ns, build(types) -> msg) messages, in that order."""
    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import Writer as Writer2

    store = make_typestore(2 if ros2 else 1)
    if "tf2_msgs/msg/TFMessage" not in store.types:  # rosbags' ROS 1 store lacks it
        from rosbags.typesys import get_types_from_msg

        store.register(
            get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage")
        )
    w: Any = Writer2(path, version=9) if ros2 else Writer1(path)
    w.open()
    conns: dict[str, Any] = {}
    for topic, msgtype, t, build in messages:
        if topic not in conns:
            conns[topic] = w.add_connection(topic, msgtype, typestore=store)
        msg = build(store.types)
        w.write(
            conns[topic], t, store.serialize_cdr(msg, msgtype) if ros2 else store.serialize_ros1(msg, msgtype)
        )
    w.close()
    return path


def _header(T: Any, t: int, frame: str, ros2: bool) -> Any:
    stamp = T["builtin_interfaces/msg/Time"](sec=t // 1_000_000_000, nanosec=t % 1_000_000_000)
    if ros2:
        return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)
    return T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame)


def _tf(T: Any, t: int, parent: str, child: str, p: Any, q: Any, ros2: bool) -> Any:
    return T["geometry_msgs/msg/TransformStamped"](
        header=_header(T, t, parent, ros2),
        child_frame_id=child,
        transform=T["geometry_msgs/msg/Transform"](
            translation=T["geometry_msgs/msg/Vector3"](x=p[0], y=p[1], z=p[2]),
            rotation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
        ),
    )


def _pose_cov(T: Any, t: int, p: Any, q: Any, ros2: bool) -> Any:
    pose = T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
        orientation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
    )
    return T["geometry_msgs/msg/PoseWithCovarianceStamped"](
        header=_header(T, t, "map", ros2),
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
    )


@pytest.mark.parametrize("ros2", [False, True])
def test_tf_frame_pair_as_evo_names_it(tmp_path: Path, ros2: bool) -> None:
    traj = _traj(40, seed=1)
    cam = _traj(40, seed=2)
    msgs = []
    for i in range(len(traj)):
        t = int(traj.t_ns[i])

        def build(T: Any, i: int = i, t: int = t) -> Any:
            return T["tf2_msgs/msg/TFMessage"](
                transforms=[
                    _tf(T, t, "/map", "rig", traj.p[i], traj.q_xyzw[i], ros2),
                    _tf(T, t + 5, "rig", "cam0", cam.p[i], cam.q_xyzw[i], ros2),
                ]
            )

        msgs.append(("/tf", "tf2_msgs/msg/TFMessage", t, build))
    p_imu, q_imu = np.array([0.1, -0.2, 0.05]), np.array([0.0, 0.0, np.sin(0.2), np.cos(0.2)])
    msgs.append(
        (
            "/tf_static",
            "tf2_msgs/msg/TFMessage",
            T0,
            lambda T: T["tf2_msgs/msg/TFMessage"](
                transforms=[
                    _tf(T, T0, "rig", "imu", p_imu, q_imu, ros2),
                    _tf(T, T0, "world", "odom", p_imu, q_imu, ros2),
                ]
            ),
        )
    )
    bag = _write_raw(tmp_path / ("tf" if ros2 else "tf.bag"), ros2, msgs)
    got, _ = read_bag_trajectory(bag, "/tf:map.rig")  # the leading "/" of a frame name is ignored
    np.testing.assert_array_equal(got.t_ns, traj.t_ns)
    np.testing.assert_array_equal(got.p, traj.p)
    got, _ = read_bag_trajectory(bag, "/tf:rig.cam0:/tf_static")
    np.testing.assert_array_equal(got.t_ns, traj.t_ns + 5)
    np.testing.assert_array_equal(got.q_xyzw, cam.q_xyzw)
    assert pose_topic_choices(bag) == ["/tf:map.rig", "/tf:rig.cam0"]
    # composed along the tree: at map -> rig's stamps within rig -> cam0's span, cam0 interpolated
    got, order = read_bag_trajectory(bag, "/tf:map.cam0")
    assert order.clean
    np.testing.assert_array_equal(got.t_ns, traj.t_ns[1:])
    want = traj.matrices()[1:] @ interpolate_poses(traj.t_ns[1:], traj.t_ns + 5, cam.matrices())
    np.testing.assert_allclose(got.matrices(), want, atol=1e-12)
    # against an edge's direction (its inverse), and through a static transform of /tf_static
    got, _ = read_bag_trajectory(bag, "/tf:imu.map")
    want = se3_inv(traj.matrices() @ se3_from_pos_quat_xyzw(p_imu, q_imu))
    np.testing.assert_allclose(got.matrices(), want, atol=1e-12)
    with pytest.raises(BagError) as err:
        read_bag_trajectory(bag, "/tf:map.odom", option="--ref-topic")
    assert str(err.value) == (
        f"{bag}:/tf:map.odom: no transform from map to odom, directly or through other frames; frame pairs "
        "there: /tf:map.rig, /tf:rig.cam0, /tf:rig.imu (static), /tf:world.odom (static)"
    )
    with pytest.raises(BagError) as err:
        read_bag_trajectory(bag, "/tf:world.odom")
    assert str(err.value) == (
        f"{bag}:/tf:world.odom: world -> odom is made of static transforms only: a constant, not a trajectory"
    )
    with pytest.raises(BagError) as err:
        read_bag_trajectory(bag, "/tf", option="--ref-topic")
    assert str(err.value) == (
        f"{bag}: topic /tf has type tf2_msgs/TFMessage, not a pose topic; name a frame "
        "pair as evo does, e.g. --ref-topic /tf:PARENT.CHILD; pairs there: /tf:map.rig, "
        "/tf:rig.cam0"
    )
    with pytest.raises(BagError) as err:
        read_bag_trajectory(bag, None, option="--est-topic")
    assert str(err.value) == f"{bag}: 0 pose topics; choose one with --est-topic: /tf:map.rig, /tf:rig.cam0"


def test_repeated_stamps_and_errors(tmp_path: Path) -> None:
    traj = _traj(30, seed=3)
    t = traj.t_ns.copy()
    t[10] = t[9]  # a repeated stamp
    t[20], t[21] = t[21], t[20]  # one that goes back
    msgs = [
        (
            "/pose",
            "geometry_msgs/msg/PoseWithCovarianceStamped",
            T0 + i,
            lambda T, i=i: _pose_cov(T, int(t[i]), traj.p[i], traj.q_xyzw[i], False),
        )
        for i in range(30)
    ]
    msgs.append(
        (
            "/imu",
            "sensor_msgs/msg/Imu",
            T0 + 99,
            lambda T: T["sensor_msgs/msg/Imu"](
                header=_header(T, T0, "imu", False),
                orientation=T["geometry_msgs/msg/Quaternion"](x=0, y=0, z=0, w=1),
                orientation_covariance=np.zeros(9),
                angular_velocity=T["geometry_msgs/msg/Vector3"](x=0, y=0, z=0),
                angular_velocity_covariance=np.zeros(9),
                linear_acceleration=T["geometry_msgs/msg/Vector3"](x=0, y=0, z=0),
                linear_acceleration_covariance=np.zeros(9),
            ),
        )
    )
    bag = _write_raw(tmp_path / "rep.bag", False, msgs)
    got, order = read_bag_trajectory(bag, "/pose", on_disorder="keep")
    np.testing.assert_array_equal(got.t_ns, t)  # bag order, as evo keeps it
    np.testing.assert_array_equal(got.p, traj.p)
    assert (order.n_repeated, order.n_backwards, order.action) == (1, 1, "kept")
    assert order.describe().startswith(
        f"{bag}:/pose: 1 pose(s) repeat an earlier timestamp, 1 pose(s) go back"
    )
    got, order = read_bag_trajectory(bag, "/pose", on_disorder="sort")
    assert len(got) == 29 and bool(np.all(np.diff(got.t_ns) > 0))
    with pytest.raises(TrajectoryError) as terr:
        read_bag_trajectory(bag, "/pose")
    assert str(terr.value).startswith(f"{bag}:/pose: pose 10: timestamp {t[10]} repeats the one before it")
    assert "choose with --on-disorder: keep" in str(terr.value)
    with pytest.raises(BagError) as err:
        read_bag_trajectory(bag, "/imu", option="--est-topic")
    assert str(err.value) == (
        f"{bag}: topic /imu has type sensor_msgs/Imu, not a pose topic; pose topics "
        "there: /pose (geometry_msgs/PoseWithCovarianceStamped, 30)"
    )
    with pytest.raises(BagError) as err:
        read_bag_trajectory(bag, "/odom", option="--est-topic")
    assert str(err.value) == (
        f"{bag}: no topic '/odom'; pose topics there (--est-topic): /pose "
        "(geometry_msgs/PoseWithCovarianceStamped, 30)"
    )
    with pytest.raises(BagError) as err:
        read_bag_trajectory(bag, "/pose:map", option="--est-topic")
    assert str(err.value) == (
        "--est-topic '/pose:map': a tf trajectory is named TOPIC:PARENT.CHILD as in evo, "
        "e.g. /tf:map.base_link"
    )


def test_parse_pose_topic() -> None:
    assert str(parse_pose_topic("/odom")) == "/odom" and not parse_pose_topic("/odom").is_tf
    pt = parse_pose_topic("/tf:/world.vicon/body.marker")
    assert (pt.topic, pt.parent, pt.child) == ("/tf", "world", "vicon/body.marker")


def test_tagslam_reference_bag_odometry_and_tf(tagslam_case: Any) -> None:
    bag = tagslam_case(2) / "reference.bag"
    odom, order = read_bag_trajectory(bag, None)  # the only pose topic: /tagslam/odom/body_rig
    assert order.source.endswith(":/tagslam/odom/body_rig") and len(odom) == 461 and order.clean
    tf, _ = read_bag_trajectory(bag, "/tf:map.rig")
    np.testing.assert_array_equal(tf.t_ns, odom.t_ns)
    np.testing.assert_array_equal(tf.p, odom.p)
    # the same rotations (TagSLAM writes q and -q)
    dots = np.abs(np.sum(tf.q_xyzw * odom.q_xyzw, axis=1))
    np.testing.assert_allclose(dots, 1.0, atol=1e-12)
    fi, reader = _evo_reader(bag, False)
    reader.open()
    try:
        ev = fi.read_bag_trajectory(reader, "/tagslam/odom/body_rig")
    finally:
        reader.close()
    np.testing.assert_array_equal(ev.positions_xyz, odom.p)
    assert "/tf:rig.cam1" in pose_topic_choices(bag)


def test_tagslam_camera_trajectory_composed_through_the_rig(tagslam_case: Any) -> None:
    """TagSLAM publishes map -> rig and rig -> cam0: map -> cam0 is their product at map -> rig's
    stamps (rig -> cam0 is published at each of them, so nothing is interpolated)."""
    bag = tagslam_case(2) / "reference.bag"
    rig, _ = read_bag_trajectory(bag, "/tf:map.rig")
    cam, _ = read_bag_trajectory(bag, "/tf:rig.cam0", on_disorder="sort")
    got, order = read_bag_trajectory(bag, "/tf:map.cam0")
    assert order.clean and len(got) == 461
    np.testing.assert_array_equal(got.t_ns, rig.t_ns)
    i = np.searchsorted(cam.t_ns, got.t_ns)
    np.testing.assert_array_equal(cam.t_ns[i], got.t_ns)
    np.testing.assert_allclose(got.matrices(), rig.matrices() @ cam.matrices()[i], atol=1e-12)


def test_poses_without_orientation_are_refused(tmp_path: Path) -> None:
    """Odometry publishers that fill no orientation write (0, 0, 0, 0): named, not evaluated as NaN."""
    traj = _traj(5, seed=4)
    q = traj.q_xyzw.copy()
    q[3] = 0.0
    msgs = [
        (
            "/odom_like",
            "geometry_msgs/msg/PoseWithCovarianceStamped",
            T0 + i,
            lambda T, i=i: _pose_cov(T, int(traj.t_ns[i]), traj.p[i], q[i], True),
        )
        for i in range(5)
    ]
    bag = _write_raw(tmp_path / "noq", True, msgs)
    with pytest.raises(BagError) as err:
        read_bag_trajectory(bag, None)
    assert str(err.value) == (
        f"{bag}: /odom_like: 1 pose(s) whose orientation is not a unit quaternion, the first is pose 3 "
        f"(t = {int(traj.t_ns[3])} ns, x y z w = 0 0 0 0); a topic whose messages carry no orientation "
        "cannot be evaluated"
    )
