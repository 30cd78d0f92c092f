"""Writing tagvio records to ROS 1 bags and ROS 2 bags (sqlite3 or mcap): :class:`BagWriter`.

Messages (record time = ``header.stamp`` = ``t_ns``):

* IMU: ``sensor_msgs/Imu`` (orientation unknown: ``orientation_covariance[0] = -1``, REP 145).
* Images: ``sensor_msgs/Image`` ``mono8`` (``bgr8`` for (H, W, 3) input), or with
  ``image_format="png"`` a lossless ``sensor_msgs/CompressedImage``; topic ``/<camera>/image_raw``
  (``.../compressed`` for PNG).
* Tag detections: ROS 1 TagSLAM ``apriltag_msgs/ApriltagArrayStamped`` in ROS 1 bags, ROS 2
  ``apriltag_msgs/AprilTagDetectionArray`` in ROS 2 bags (topic ``/<camera>/tags``), with corners in
  the convention of the detector their family names, as ROS detectors publish them:
  ``-tag_pixel_offset`` is added (default: per detector, +0.5 px for AprilTag 3 families, 0 for
  ``mit``; :func:`~tagvio.io.tagnames.detector_offset`), which :class:`BagSource` takes off again
  (the round trip is exact up to one rounding of the addition, < 1e-13 px; pass
  ``tag_pixel_offset=0.0`` to both for bit-exact corners). The centre is the mean of the corners;
  hamming, goodness, margin and homography are written as 0.
* Ground truth: ``nav_msgs/Odometry`` on ``/ground_truth`` (frame ``world``, child ``body``,
  twist in the child frame as REP 105 has it; biases are not stored), or ``PoseStamped`` /
  ``TransformStamped`` with ``ground_truth_type``.

Calibration and the tag map stay out of the bag: :meth:`write_rig` and :meth:`write_tag_map` write a
Kalibr ``camchain.yaml`` + ``imu.yaml`` and a ``tags.yaml`` into the side-car folder
``<bag>.calibration/``, and :meth:`close` writes the chosen topics there as ``topics.yaml``;
:class:`BagSource` reads all of them back.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tagvio.errors import BagError
from tagvio.io.bag_msgs import (
    APRILTAG_ROS1,
    APRILTAG_ROS2,
    IMAGE_COMPRESSED,
    IMAGE_RAW,
    IMU_TYPE,
    ODOMETRY,
    POSE_STAMPED,
    TRANSFORM_STAMPED,
    make_typestore,
)
from tagvio.io.bag_sidecar import calibration_dir
from tagvio.io.bag_topics import BagTopics
from tagvio.io.calibration import SensorRig
from tagvio.io.records import GroundTruth, GroundTruthState, ImuData, TagDetectionsMessage
from tagvio.io.tagmap import TagMap
from tagvio.io.tagnames import detector_offset, normalize_family

__all__ = ["BagFormat", "BagWriter"]

BagFormat = Literal["rosbag1", "rosbag2", "mcap"]
_GT_TYPES = {"odometry": ODOMETRY, "pose": POSE_STAMPED, "transform": TRANSFORM_STAMPED}
_BITS = {"tag36h11": 6, "tag25h9": 5, "tag16h5": 4}


class BagWriter:
    """Writes a bag with the methods of ``EurocWriter`` (see the module docstring for messages).

    Args:
        path: the ``.bag`` file (rosbag1) or the ROS 2 bag folder (rosbag2, mcap); must not exist.
        fmt: ``"rosbag1"``, ``"rosbag2"`` (sqlite3 storage) or ``"mcap"`` (ROS 2, mcap storage).
        topics: topic names; fields left None take the defaults ``/imu0``, ``/<cam>/image_raw``,
            ``/<cam>/tags``, ``/ground_truth``.
        image_format: ``"raw"`` (sensor_msgs/Image) or ``"png"`` (CompressedImage, lossless).
        ground_truth_type: ``"odometry"``, ``"pose"`` or ``"transform"``.
        tag_pixel_offset: the reader's offset; corners are written with ``-tag_pixel_offset`` added
            (None: per detector, as the reader's default).
    """

    def __init__(
        self,
        path: str | Path,
        fmt: BagFormat = "rosbag1",
        topics: BagTopics | None = None,
        *,
        image_format: Literal["raw", "png"] = "raw",
        ground_truth_type: Literal["odometry", "pose", "transform"] = "odometry",
        tag_pixel_offset: float | None = None,
        frame_id: str = "world",
    ) -> None:
        from rosbags.rosbag1 import Writer as Writer1
        from rosbags.rosbag2 import StoragePlugin
        from rosbags.rosbag2 import Writer as Writer2

        if fmt not in ("rosbag1", "rosbag2", "mcap"):
            raise BagError(f"{path}: unknown bag format {fmt!r}; use 'rosbag1', 'rosbag2' or 'mcap'")
        if image_format not in ("raw", "png"):
            raise BagError(f"{path}: image_format must be 'raw' or 'png', got {image_format!r}")
        if ground_truth_type not in _GT_TYPES:
            raise BagError(f"{path}: ground_truth_type must be one of {sorted(_GT_TYPES)}")
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f"{self.path} exists already; choose a new path or delete it (bags are never "
                           "overwritten)")
        if not self.path.parent.is_dir():
            raise BagError(f"{self.path}: parent folder {self.path.parent} does not exist; create it first")
        if calibration_dir(self.path).exists():
            raise BagError(f"{calibration_dir(self.path)} exists already (the side-car folder of an earlier "
                           "bag of that name); delete it or choose a new path")
        self.fmt: BagFormat = fmt
        self.ros2 = fmt != "rosbag1"
        self.image_format = image_format
        self.gt_type = _GT_TYPES[ground_truth_type]
        self.offset = None if tag_pixel_offset is None else -float(tag_pixel_offset)
        self.frame_id = frame_id
        t = topics or BagTopics()
        self._imu_topic = t.imu if t.imu is not None else "/imu0"
        self._image_topics: dict[str, str] = dict(t.images or {})
        self._images_given = t.images is not None
        self._tag_topics: dict[str, str] = dict(t.tags or {})
        self._tags_given = t.tags is not None
        self._gt_topic = t.ground_truth if t.ground_truth is not None else "/ground_truth"
        self.store = make_typestore(2 if self.ros2 else 1)
        self._conns: dict[str, Any] = {}
        self._seq: Counter[str] = Counter()
        self._last: dict[str, int] = {}
        self.counts: Counter[str] = Counter()  # messages written per topic
        self._writer: Any
        if self.ros2:
            plugin = StoragePlugin.MCAP if fmt == "mcap" else StoragePlugin.SQLITE3
            self._writer = Writer2(self.path, version=9, storage_plugin=plugin)
        else:
            self._writer = Writer1(self.path)
        self._writer.open()
        self._open = True

    # -- context manager -----------------------------------------------------------------------
    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def close(self) -> None:
        """Finish the bag (index, metadata) and write ``topics.yaml`` into the side-car folder."""
        if not self._open:
            return
        self._open = False
        self._writer.close()
        import yaml

        used = BagTopics(
            self._imu_topic if self._imu_topic in self._conns else "",
            {c: tp for c, tp in self._image_topics.items() if tp in self._conns},
            {c: tp for c, tp in self._tag_topics.items() if tp in self._conns},
            self._gt_topic if self._gt_topic in self._conns else "",
        )
        side = self._side()
        (side / "topics.yaml").write_text(
            "# topics of the bag " + self.path.name + " (tagvio BagTopics; camera -> topic)\n"
            + yaml.safe_dump(used.to_dict(), sort_keys=False)
        )

    def _side(self) -> Path:
        side = calibration_dir(self.path)
        side.mkdir(exist_ok=True)
        return side

    # -- low level -----------------------------------------------------------------------------
    def _conn(self, topic: str, msgtype: str) -> Any:
        conn = self._conns.get(topic)
        if conn is None:
            conn = self._writer.add_connection(topic, msgtype, typestore=self.store)
            self._conns[topic] = conn
        elif conn.msgtype != msgtype:
            raise BagError(f"{self.path}: topic {topic} already holds {conn.msgtype}, cannot add {msgtype}")
        return conn

    def _write(self, topic: str, msgtype: str, t_ns: int, msg: Any) -> None:
        if not self._open:
            raise BagError(f"{self.path}: writer is closed")
        conn = self._conn(topic, msgtype)
        data = (self.store.serialize_cdr(msg, msgtype) if self.ros2
                else self.store.serialize_ros1(msg, msgtype))
        self._writer.write(conn, int(t_ns), data)
        self.counts[topic] += 1

    def _check_time(self, topic: str, t_ns: int) -> int:
        """Times increase strictly per topic (as EurocWriter requires per sensor)."""
        t = int(t_ns)
        prev = self._last.get(topic)
        if prev is not None and t <= prev:
            raise BagError(f"{self.path}: topic {topic}: t_ns={t} is not after the previous message's "
                           f"{prev}; write each sensor's messages in increasing time")
        self._last[topic] = t
        return t

    def _header(self, topic: str, t_ns: int, frame_id: str) -> Any:
        t = int(t_ns)
        if t < 0:
            raise BagError(f"{self.path}: topic {topic}: negative time {t} ns cannot be stored")
        T = self.store.types
        stamp = T["builtin_interfaces/msg/Time"](sec=t // 1_000_000_000, nanosec=t % 1_000_000_000)
        if self.ros2:
            return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)
        seq = self._seq[topic]
        self._seq[topic] += 1
        return T["std_msgs/msg/Header"](seq=seq, stamp=stamp, frame_id=frame_id)

    def _vec(self, v: Any) -> Any:
        return self.store.types["geometry_msgs/msg/Vector3"](x=float(v[0]), y=float(v[1]), z=float(v[2]))

    def _point(self, v: Any) -> Any:
        return self.store.types["geometry_msgs/msg/Point"](x=float(v[0]), y=float(v[1]), z=float(v[2]))

    def _quat(self, q: Any) -> Any:
        return self.store.types["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]),
                                                                 z=float(q[2]), w=float(q[3]))

    # -- EurocWriter's methods -----------------------------------------------------------------
    def write_rig(self, rig: SensorRig) -> None:
        """Calibration into ``<bag>.calibration/``: Kalibr ``camchain.yaml`` (with each camera's image
        topic as ``rostopic``) and, with an IMU, ``imu.yaml``."""
        from tagvio.io.kalibr import write_kalibr_camchain, write_kalibr_imu

        side = self._side()
        if rig.cameras:
            topics = {c.name: self._image_topic(c.name) for c in rig.cameras}
            write_kalibr_camchain(side / "camchain.yaml", rig.cameras, topics=topics)
        if rig.imu is not None:
            write_kalibr_imu(side / "imu.yaml", rig.imu, rostopic=self._imu_topic or "/imu0")

    def write_tag_map(self, tag_map: TagMap) -> None:
        """The tag map as ``<bag>.calibration/tags.yaml``."""
        from tagvio.io.tagmap import write_tag_map

        write_tag_map(self._side() / "tags.yaml", tag_map)

    def add_imu(self, t_ns: int, gyro: ArrayLike, accel: ArrayLike) -> None:
        """One IMU sample: angular velocity (rad/s) and specific force (m/s^2) in the IMU frame."""
        if not self._imu_topic:
            raise BagError(f"{self.path}: the bag was opened without an IMU topic; cannot write IMU samples")
        g = np.asarray(gyro, dtype=np.float64).reshape(3)
        a = np.asarray(accel, dtype=np.float64).reshape(3)
        if not (np.isfinite(g).all() and np.isfinite(a).all()):
            raise BagError(f"{self.path}: IMU sample at t_ns={int(t_ns)} has NaN or infinite values")
        t_ns = self._check_time(self._imu_topic, t_ns)
        T = self.store.types
        cov = np.zeros(9)
        ocov = np.zeros(9)
        ocov[0] = -1.0
        msg = T[IMU_TYPE](
            header=self._header(self._imu_topic, t_ns, "imu0"), orientation=self._quat((0.0, 0.0, 0.0, 1.0)),
            orientation_covariance=ocov, angular_velocity=self._vec(g), angular_velocity_covariance=cov,
            linear_acceleration=self._vec(a), linear_acceleration_covariance=cov.copy(),
        )
        self._write(self._imu_topic, IMU_TYPE, t_ns, msg)

    def write_imu(self, imu: ImuData) -> None:
        """All samples of an :class:`ImuData`."""
        for t, g, a in zip(imu.t_ns, imu.gyro, imu.accel):
            self.add_imu(int(t), g, a)

    def _image_topic(self, camera: str) -> str:
        if camera not in self._image_topics:
            if self._images_given:
                raise BagError(f"{self.path}: no image topic for camera {camera!r}; the bag's image topics "
                               f"are for {sorted(self._image_topics)}")
            suffix = "/compressed" if self.image_format == "png" else ""
            self._image_topics[camera] = f"/{camera}/image_raw{suffix}"
        return self._image_topics[camera]

    def add_image(self, camera: str, t_ns: int, image: NDArray[np.uint8]) -> None:
        """One image: uint8 (H, W) grayscale, or (H, W, 3) BGR."""
        img = np.asarray(image)
        if img.dtype != np.uint8 or not (img.ndim == 2 or (img.ndim == 3 and img.shape[2] == 3)):
            raise BagError(f"{self.path}: camera {camera}: image must be uint8 (H, W) or (H, W, 3), got "
                           f"{img.dtype} {img.shape}")
        topic = self._image_topic(camera)
        t_ns = self._check_time(topic, t_ns)
        header = self._header(topic, t_ns, camera)
        T = self.store.types
        if self.image_format == "png":
            import cv2

            ok, buf = cv2.imencode(".png", img)
            if not ok:  # pragma: no cover - OpenCV encodes any uint8 image
                raise BagError(f"{self.path}: camera {camera}: PNG encoding failed")
            msg = T[IMAGE_COMPRESSED](header=header, format="png", data=np.asarray(buf, np.uint8).ravel())
            self._write(topic, IMAGE_COMPRESSED, t_ns, msg)
            return
        h, w = img.shape[:2]
        ch = 1 if img.ndim == 2 else 3
        msg = T[IMAGE_RAW](header=header, height=h, width=w, encoding="mono8" if ch == 1 else "bgr8",
                           is_bigendian=0, step=w * ch, data=np.ascontiguousarray(img).reshape(-1))
        self._write(topic, IMAGE_RAW, t_ns, msg)

    def add_tag_detections(self, msg: TagDetectionsMessage) -> None:
        """The tag detections of one image (corners in OpenCV pixels, conventions' order)."""
        cam = msg.camera
        if cam not in self._tag_topics:
            if self._tags_given:
                raise BagError(f"{self.path}: no tag topic for camera {cam!r}; the bag's tag topics are for "
                               f"{sorted(self._tag_topics)}")
            self._tag_topics[cam] = f"/{cam}/tags"
        topic = self._tag_topics[cam]
        for d in msg.detections:
            if not np.isfinite(np.asarray(d.corners, dtype=np.float64)).all():
                raise BagError(f"{self.path}: camera {cam}, t_ns={msg.t_ns}: tag {d.family}:{d.tag_id} has "
                               "NaN or infinite corners")
        self._check_time(topic, msg.t_ns)
        header = self._header(topic, msg.t_ns, cam)
        T = self.store.types
        dets = []
        for d in msg.detections:
            add = -detector_offset(normalize_family(d.family)) if self.offset is None else self.offset
            c = np.asarray(d.corners, dtype=np.float64).reshape(4, 2) + add
            centre = c.mean(axis=0)
            if self.ros2:
                P = T["apriltag_msgs/msg/Point"]
                dets.append(T["apriltag_msgs/msg/AprilTagDetection"](
                    family=d.family, id=int(d.tag_id), hamming=0, goodness=0.0, decision_margin=0.0,
                    centre=P(x=float(centre[0]), y=float(centre[1])),
                    corners=[P(x=float(u), y=float(v)) for u, v in c], homography=np.zeros(9)))
            else:
                dets.append(T["apriltag_msgs/msg/Apriltag"](
                    id=int(d.tag_id), family=d.family, hamming=0, border=1, bits=_BITS.get(d.family, 0),
                    center=self._point((centre[0], centre[1], 0.0)),
                    corners=[self._point((u, v, 0.0)) for u, v in c]))
        if self.ros2:
            out = T[APRILTAG_ROS2](header=header, detections=dets)
            self._write(topic, APRILTAG_ROS2, msg.t_ns, out)
        else:
            out = T[APRILTAG_ROS1](header=header, apriltags=dets)
            self._write(topic, APRILTAG_ROS1, msg.t_ns, out)

    def add_ground_truth(self, s: GroundTruthState) -> None:
        """One ground-truth state T_w_b (as Odometry also the velocity, NaN passing through; biases are
        not stored). p and q must be finite."""
        if not self._gt_topic:
            raise BagError(f"{self.path}: the bag was opened without a ground-truth topic; cannot write "
                           "ground truth")
        from tagvio.geometry.lie import quat_xyzw_to_matrix

        pos = np.asarray(s.p_w_b, dtype=np.float64).reshape(3)
        q = np.asarray(s.q_w_b_xyzw, dtype=np.float64).reshape(4)
        if not (np.isfinite(pos).all() and np.isfinite(q).all()):
            raise BagError(f"{self.path}: ground-truth state at t_ns={int(s.t_ns)} has a NaN or infinite "
                           "pose")
        t = self._check_time(self._gt_topic, s.t_ns)
        T = self.store.types
        header = self._header(self._gt_topic, t, self.frame_id)
        msg: Any
        if self.gt_type == POSE_STAMPED:
            msg = T[POSE_STAMPED](header=header, pose=T["geometry_msgs/msg/Pose"](
                position=self._point(pos), orientation=self._quat(q)))
        elif self.gt_type == TRANSFORM_STAMPED:
            msg = T[TRANSFORM_STAMPED](header=header, child_frame_id="body",
                                       transform=T["geometry_msgs/msg/Transform"](
                                           translation=self._vec(pos), rotation=self._quat(q)))
        else:  # REP 105: the twist is expressed in the child (body) frame
            v_b = quat_xyzw_to_matrix(q).T @ np.asarray(s.v_w_b, dtype=np.float64).reshape(3)
            zero36 = np.zeros(36)
            pose = T["geometry_msgs/msg/PoseWithCovariance"](pose=T["geometry_msgs/msg/Pose"](
                position=self._point(pos), orientation=self._quat(q)), covariance=zero36)
            twist = T["geometry_msgs/msg/TwistWithCovariance"](twist=T["geometry_msgs/msg/Twist"](
                linear=self._vec(v_b), angular=self._vec((0.0, 0.0, 0.0))), covariance=zero36.copy())
            msg = T[ODOMETRY](header=header, child_frame_id="body", pose=pose, twist=twist)
        self._write(self._gt_topic, self.gt_type, t, msg)

    def write_ground_truth(self, gt: GroundTruth) -> None:
        """All states of ``gt`` (see :meth:`add_ground_truth`)."""
        for st in gt.states():
            self.add_ground_truth(st)
