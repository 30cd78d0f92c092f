"""BagSource on bags as recorders write them: receive times behind header stamps, disorder, bad samples."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tagvio.errors import BagError
from tagvio.io.bag import BagSource
from tagvio.io.bag_msgs import make_typestore
from tagvio.io.imu_checks import ImuLimits
from tagvio.io.records import ImageMessage, ImuSample

T0 = 1_600_000_000_123_456_789
MS = 1_000_000


def write_raw(path: Path, fmt: str, msgs: list[tuple[str, str, int, Callable[[Any], Any]]]) -> None:
    """A bag written with rosbags directly: (topic, msgtype, receive time, message factory(store))."""
    from rosbags.rosbag1 import Writer as W1
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as W2

    ros2 = fmt != "rosbag1"
    store = make_typestore(2 if ros2 else 1)
    w: Any = (
        W2(path, version=9, storage_plugin=StoragePlugin.MCAP if fmt == "mcap" else StoragePlugin.SQLITE3)
        if ros2
        else W1(path)
    )
    conns: dict[str, Any] = {}
    with w:
        for topic, msgtype, recv, make in msgs:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msgtype, typestore=store)
            m = make(store)
            w.write(
                conns[topic],
                recv,
                store.serialize_cdr(m, msgtype) if ros2 else store.serialize_ros1(m, msgtype),
            )


def header(store: Any, t: int, frame: str = "f") -> Any:
    T = store.types
    stamp = T["builtin_interfaces/msg/Time"](sec=t // 10**9, nanosec=t % 10**9)
    if "seq" in T["std_msgs/msg/Header"].__dataclass_fields__:
        return T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame)
    return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)


def imu_msg(t: int, gx: float = 0.0) -> Callable[[Any], Any]:
    def make(store: Any) -> Any:
        T = store.types
        v = T["geometry_msgs/msg/Vector3"]
        return T["sensor_msgs/msg/Imu"](
            header=header(store, t),
            orientation=T["geometry_msgs/msg/Quaternion"](x=0, y=0, z=0, w=1),
            orientation_covariance=np.zeros(9),
            angular_velocity=v(x=gx, y=0.0, z=0.0),
            angular_velocity_covariance=np.zeros(9),
            linear_acceleration=v(x=0.0, y=0.0, z=9.81),
            linear_acceleration_covariance=np.zeros(9),
        )

    return make


def image_msg(
    t: int, value: int, h: int = 4, w: int = 6, step: int | None = None, encoding: str = "mono8"
) -> Callable[[Any], Any]:
    def make(store: Any) -> Any:
        s = w if step is None else step
        return store.types["sensor_msgs/msg/Image"](
            header=header(store, t),
            height=h,
            width=w,
            encoding=encoding,
            is_bigendian=0,
            step=s,
            data=np.full(s * h, value, dtype=np.uint8),
        )

    return make


def delayed_bag(path: Path, fmt: str, delay_ns: int, n_img: int = 10) -> None:
    """IMU at 200 Hz received on time; images at 20 Hz received delay_ns after their stamps."""
    msgs = [
        ("/imu", "sensor_msgs/msg/Imu", T0 + k * 5 * MS, imu_msg(T0 + k * 5 * MS)) for k in range(n_img * 10)
    ]
    msgs += [
        ("/cam/image", "sensor_msgs/msg/Image", T0 + k * 50 * MS + delay_ns, image_msg(T0 + k * 50 * MS, k))
        for k in range(n_img)
    ]
    msgs.sort(key=lambda m: m[2])  # as a recorder writes them: receive order
    write_raw(path, fmt, msgs)


def bag_path(tmp_path: Path, fmt: str, name: str = "b") -> Path:
    return tmp_path / (f"{name}.bag" if fmt == "rosbag1" else name)


@pytest.mark.parametrize("fmt", ["rosbag1", "rosbag2", "mcap"])
def test_stream_orders_by_header_stamp(tmp_path: Path, fmt: str) -> None:
    path = bag_path(tmp_path, fmt)
    delayed_bag(path, fmt, 30 * MS)
    recs = list(BagSource(path).stream())
    t = [r.t_ns for r in recs]
    assert t == sorted(t) and len(recs) == 110
    imgs = [r for r in recs if isinstance(r, ImageMessage)]
    assert [m.t_ns for m in imgs] == [T0 + k * 50 * MS for k in range(10)]
    assert [int(m.image()[0, 0]) for m in imgs] == list(range(10))
    # receive times instead
    recv = list(BagSource(path, time_source="receive").stream())
    assert [m.t_ns for m in recv if isinstance(m, ImageMessage)] == [
        T0 + k * 50 * MS + 30 * MS for k in range(10)
    ]


def test_lag_beyond_window_is_reported_or_dropped(tmp_path: Path) -> None:
    path = bag_path(tmp_path, "rosbag1")
    delayed_bag(path, "rosbag1", 30 * MS)
    with pytest.raises(BagError, match=r"topic /cam/image: a message stamped .* raise "
                       r"source.reorder_window_s"):
        list(BagSource(path, reorder_window_s=0.01).stream())
    src = BagSource(path, reorder_window_s=0.01, on_disorder="drop")
    recs = list(src.stream())
    t = [r.t_ns for r in recs]
    assert t == sorted(t)
    assert src.dropped["/cam/image"] == 10 and sum(isinstance(r, ImuSample) for r in recs) == 100


def test_stream_memory_is_bounded_by_the_window(tmp_path: Path) -> None:
    """Records are released while reading: never more than the window's worth are held."""
    path = bag_path(tmp_path, "rosbag2")
    delayed_bag(path, "rosbag2", 30 * MS, n_img=40)
    src = BagSource(path, reorder_window_s=0.05)
    read = 0
    inner = src._messages

    def counting(routes: Any) -> Any:
        nonlocal read
        for item in inner(routes):
            read += 1
            yield item

    src._messages = counting  # type: ignore[method-assign]
    held = []
    for k, _ in enumerate(src.stream(), start=1):
        held.append(read - k)
    # 50 ms of IMU (10) + up to 2 images + the one just read
    assert max(held) <= 14 and len(held) == 440


def test_backwards_and_repeated_stamps(tmp_path: Path) -> None:
    ts = [T0 + k * 5 * MS for k in range(10)]
    ts[5], ts[6] = ts[6], ts[5]  # one sample out of order
    ts[8] = ts[7]  # one duplicate
    path = bag_path(tmp_path, "rosbag1")
    write_raw(
        path,
        "rosbag1",
        [("/imu", "sensor_msgs/msg/Imu", T0 + k * MS, imu_msg(t, float(k))) for k, t in enumerate(ts)],
    )
    with pytest.raises(BagError, match=r"topic /imu, message 6 \(t = \d+ ns\): stamp goes back"):
        BagSource(path).imu()
    dropped = BagSource(path, on_disorder="drop")
    imu = dropped.imu()
    assert len(imu) == 8 and dropped.dropped["/imu"] == 2
    assert np.all(np.diff(imu.t_ns) > 0)
    s = BagSource(path, on_disorder="sort")
    imu = s.imu()
    assert len(imu) == 9 and s.dropped["/imu"] == 1  # the duplicate only
    np.testing.assert_array_equal(imu.t_ns, sorted(set(ts)))
    np.testing.assert_array_equal(imu.gyro[5:7, 0], [6.0, 5.0])  # values travel with their stamps


def test_non_finite_imu_sample(tmp_path: Path) -> None:
    path = bag_path(tmp_path, "mcap")
    write_raw(
        path,
        "mcap",
        [
            ("/imu", "sensor_msgs/msg/Imu", T0 + k, imu_msg(T0 + k, np.nan if k == 2 else 0.0))
            for k in range(4)
        ],
    )
    with pytest.raises(BagError, match=r"topic /imu, message 2 .*gyro x is nan .*"
                       r"source.on_invalid_imu: drop"):
        BagSource(path).imu()
    assert len(BagSource(path, on_disorder="drop").imu()) == 3


def test_bad_image_fails_at_decode_naming_the_message(tmp_path: Path) -> None:
    path = bag_path(tmp_path, "rosbag2")
    write_raw(
        path,
        "rosbag2",
        [
            ("/cam/image", "sensor_msgs/msg/Image", T0, image_msg(T0, 1)),
            ("/cam/image", "sensor_msgs/msg/Image", T0 + MS, image_msg(T0 + MS, 2, step=3)),
            (
                "/cam/image",
                "sensor_msgs/msg/Image",
                T0 + 2 * MS,
                image_msg(T0 + 2 * MS, 3, encoding="yuv422"),
            ),
        ],
    )
    msgs = list(BagSource(path).images("cam0"))  # listing does not decode
    assert len(msgs) == 3 and msgs[0].image().shape == (4, 6)
    with pytest.raises(BagError, match=r"bag:/cam/image#1: image buffer too small"):
        msgs[1].image()
    with pytest.raises(BagError, match=r"bag:/cam/image#2: image encoding 'yuv422' is not supported"):
        msgs[2].image()


def test_row_padding_is_removed(tmp_path: Path) -> None:
    path = bag_path(tmp_path, "rosbag1")

    def padded(store: Any) -> Any:
        data = np.zeros(8 * 3, np.uint8)
        data.reshape(3, 8)[:, :6] = np.arange(18).reshape(3, 6)
        data.reshape(3, 8)[:, 6:] = 255  # padding
        return store.types["sensor_msgs/msg/Image"](
            header=header(store, T0), height=3, width=6, encoding="mono8", is_bigendian=0, step=8, data=data
        )

    write_raw(path, "rosbag1", [("/img", "sensor_msgs/msg/Image", T0, padded)])
    img = next(iter(BagSource(path).images("cam0"))).image()
    np.testing.assert_array_equal(img, np.arange(18).reshape(3, 6))


@pytest.mark.parametrize("fmt", ["rosbag1", "rosbag2"])
def test_physically_impossible_imu_values_name_topic_and_stamp_or_are_dropped(tmp_path: Path,
                                                                               fmt: str) -> None:
    """#18.2: random bytes decoding to -1.26e302 reached the preintegration (LinAlgError)."""
    path = bag_path(tmp_path, fmt)
    write_raw(path, fmt, [("/imu", "sensor_msgs/msg/Imu", T0 + k, imu_msg(T0 + k, -1.26e302 if k in (1, 3)
                                                                          else 0.5)) for k in range(5)])
    expected = (f"{path}: topic /imu, message 1 (t = {T0 + 1} ns): gyro x = -1.26e+302 rad/s is beyond the "
                "physically possible range +-100 rad/s")
    with pytest.raises(BagError) as err:
        BagSource(path).imu()
    assert str(err.value).startswith(expected + " (2 such messages); set source.on_invalid_imu: drop")
    with pytest.raises(BagError) as err:
        list(BagSource(path).stream())
    assert str(err.value).startswith(expected + "; set source.on_invalid_imu: drop")
    src = BagSource(path, imu_limits=ImuLimits(on_invalid="drop"))
    assert len(src.imu()) == 3 and src.skips == {"imu_samples_invalid": 2} and src.dropped == {"/imu": 2}
    src = BagSource(path, imu_limits=ImuLimits(on_invalid="drop"))
    got = [r.t_ns - T0 for r in src.stream() if isinstance(r, ImuSample)]
    assert got == [0, 2, 4] and src.skips == {"imu_samples_invalid": 2}
    assert len(src.imu()) == 3 and src.skips == {"imu_samples_invalid": 2}  # each message counts once
    # under a larger limit the values are kept (then nothing is wrong with 0.5 rad/s either)
    assert len(BagSource(path, imu_limits=ImuLimits(max_gyro_rad_s=1e303)).imu()) == 5
