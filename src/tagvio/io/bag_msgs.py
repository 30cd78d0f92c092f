"""ROS message types for bags: the definitions tagvio ships, and conversions to and from records.

Message type names are rosbags' normalized ones (``sensor_msgs/msg/Imu`` for ROS 1 and ROS 2 alike).

AprilTag detection messages
---------------------------
Two families of detection messages carry corners:

* ROS 2 ``apriltag_msgs/msg/AprilTagDetectionArray`` (christianrauch/apriltag_msgs, used by
  christianrauch/apriltag_ros): ``header``, ``detections[]`` of ``AprilTagDetection`` (``family``,
  ``id``, ``hamming``, ``goodness``, ``decision_margin``, ``centre``, ``corners[4]`` of
  ``apriltag_msgs/Point`` (x, y), ``homography[9]``). Newer revisions store ``centre`` as
  ``float64[2]`` and ``corners`` as ``float64[8]``; both layouts are read (the bag's embedded
  definition decides).
* ROS 1 ``apriltag_msgs/ApriltagArrayStamped`` (TagSLAM's apriltag_msgs, versatran01/apriltag):
  ``header``, ``apriltags[]`` of ``Apriltag`` (``id``, ``family``, ``hamming``, ``border``, ``bits``,
  ``center``, ``corners[4]`` of ``geometry_msgs/Point``).

Pixel convention and corner order depend on the detector that wrote the message, which the message
only tells through its ``family`` field:

* ``mit``: TagSLAM's detector wrapper (versatran01/apriltag's ``apriltag_ros``) writes the detector
  type, not the family, into ``family``; ``mit`` is Kaess's C++ AprilTags (float corners). It fits
  its edge lines through pixel positions whose centres are integers and samples the code at
  ``int(x + 0.5)``: its corners are already in the OpenCV convention (offset 0).
* everything else (``umich``, an empty name, ``tag36h11``/``36h11``/``tf36h11``...): the AprilTag
  2/3 C library (UMich). Its line fit adds ``0.5`` ("adjust for pixel center bias") to the pixel
  positions: ``u_opencv = u_apriltag - 0.5``. TagSLAM's wrapper leaves ``family`` empty for this
  detector (on TagSLAM's shared test cases every empty-named message has float64 corners and
  corrections of 2 bits, as only the C library gives; every ``mit`` one float32 corners).

Readers therefore add ``tag_pixel_offset`` (default: per detector as above, ``detector_offset``) to
every corner coordinate, and writers add ``+0.5`` (tagvio writes AprilTag 3 family names, so a bag
tagvio writes looks like one an AprilTag 3 ROS detector wrote). Both detectors report the corners in
the same order, bottom-left, bottom-right, top-right, top-left of the upright tag (AprilTag 3's
``lb-rb-rt-lt``; TagSLAM's tag model has the same corner points in the same order): kept as is.

Family names: ``tf36h11``/``36h11``/``t36h11`` become the AprilTag 3 spelling ``tag36h11``; detector
names (``mit``, ``umich``) and an empty name are kept as they are (lower-case): they do not say
the family, which only the run can decide from its tag map and configuration
(:mod:`tagvio.pipeline.families`).
"""

from __future__ import annotations

import struct
from typing import Any

import numpy as np
from numpy.typing import NDArray
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from tagvio.errors import BagError
from tagvio.geometry.lie import quat_xyzw_to_matrix
from tagvio.io.records import TagDetection
from tagvio.io.tagnames import DETECTOR_NAMES, detector_offset, normalize_family

__all__ = [
    "APRILTAG_ROS1",
    "APRILTAG_ROS2",
    "DETECTOR_NAMES",
    "GROUND_TRUTH_TYPES",
    "IMAGE_ENCODINGS",
    "IMAGE_TYPES",
    "IMU_TYPE",
    "TAG_TYPES",
    "TF_MESSAGE",
    "TF_TYPES",
    "decode_image",
    "detector_offset",
    "ground_truth_from_msg",
    "imu_from_raw",
    "make_typestore",
    "normalize_family",
    "stamp_ns",
    "tags_from_msg",
]

IMU_TYPE = "sensor_msgs/msg/Imu"
IMAGE_RAW = "sensor_msgs/msg/Image"
IMAGE_COMPRESSED = "sensor_msgs/msg/CompressedImage"
IMAGE_TYPES = (IMAGE_RAW, IMAGE_COMPRESSED)
APRILTAG_ROS2 = "apriltag_msgs/msg/AprilTagDetectionArray"
APRILTAG_ROS1 = "apriltag_msgs/msg/ApriltagArrayStamped"
TAG_TYPES = (APRILTAG_ROS2, APRILTAG_ROS1)
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
TRANSFORM_STAMPED = "geometry_msgs/msg/TransformStamped"
ODOMETRY = "nav_msgs/msg/Odometry"
GROUND_TRUTH_TYPES = (POSE_STAMPED, TRANSFORM_STAMPED, ODOMETRY)
TF_MESSAGE = "tf2_msgs/msg/TFMessage"  # ground truth only with a chosen frame pair
#: tf topics' types: tf2 (ROS 1 and 2) and ROS 1's older tf (TagSLAM's bags); the same layout.
TF_TYPES = (TF_MESSAGE, "tf/msg/tfMessage")

# christianrauch/apriltag_msgs (ROS 2, released layout).
_ROS2_DEFS = {
    "apriltag_msgs/msg/Point": "float64 x\nfloat64 y\n",
    "apriltag_msgs/msg/AprilTagDetection": (
        "string family\nint32 id\nint32 hamming\nfloat32 goodness\nfloat32 decision_margin\n"
        "Point centre\nPoint[4] corners\nfloat64[9] homography\n"
    ),
    APRILTAG_ROS2: "std_msgs/Header header\nAprilTagDetection[] detections\n",
}
# TagSLAM's apriltag_msgs (ROS 1).
_ROS1_DEFS = {
    "apriltag_msgs/msg/Apriltag": (
        "int32 id\nstring family\nint32 hamming\nint32 border\nint32 bits\n"
        "geometry_msgs/Point center\ngeometry_msgs/Point[4] corners\n"
    ),
    APRILTAG_ROS1: "std_msgs/Header header\nApriltag[] apriltags\n",
}


def make_typestore(ros_version: int) -> Typestore:
    """A typestore with the standard messages (ROS 1 Noetic or ROS 2 Humble) plus both AprilTag
    detection message sets (each in the ROS version it was made for, and the other one too, so a
    ROS 1 bag may carry the ROS 2 array and vice versa)."""
    store = get_typestore(Stores.ROS1_NOETIC if ros_version == 1 else Stores.ROS2_HUMBLE)
    types: dict[str, Any] = {}
    for defs in (_ROS2_DEFS, _ROS1_DEFS):
        for name, text in defs.items():
            types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


def stamp_ns(stamp: Any) -> int:
    """A ROS time (``sec``, ``nanosec``) as integer nanoseconds, exactly."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


_IMU_TAIL = 296  # orientation (4), 3 covariances (3 x 9), angular velocity (3), acceleration (3): float64


def imu_from_raw(raw: bytes | memoryview, ros2: bool
                 ) -> tuple[int, tuple[float, ...], tuple[float, ...]] | None:
    """Header stamp (ns), gyro and accel of a serialized ``sensor_msgs/Imu`` read at their offsets,
    without deserializing the message (10x faster); None when the bytes do not have the standard
    layout (the caller then deserializes)."""
    n = len(raw)
    if ros2:
        if n < 16 or raw[0] != 0 or raw[1] not in (0, 1):
            return None
        e = "<" if raw[1] == 1 else ">"
        sec, nsec, slen = struct.unpack_from(e + "iII", raw, 4)
        pos = 12 + slen  # payload offset (after the 4-byte encapsulation header) of the end of frame_id
        pos = (pos + 7) & ~7  # float64 alignment, relative to the payload
        base = 4 + pos
        if n - base != _IMU_TAIL:
            return None
    else:
        if n < 16:
            return None
        e = "<"
        sec, nsec, slen = struct.unpack_from("<III", raw, 4)
        base = 16 + slen
        if n - base != _IMU_TAIL:
            return None
    gyro = struct.unpack_from(e + "3d", raw, base + 104)
    accel = struct.unpack_from(e + "3d", raw, base + 200)
    return int(sec) * 1_000_000_000 + int(nsec), gyro, accel


def _xy(points: Any) -> NDArray[np.float64]:
    """Corners as (4, 2) from a list of Point messages or a flat float64[8] array."""
    if isinstance(points, np.ndarray):
        return np.asarray(points, dtype=np.float64).reshape(-1, 2)
    return np.array([[p.x, p.y] for p in points], dtype=np.float64).reshape(-1, 2)


def tags_from_msg(msg: Any, offset_px: float | None, topic: str) -> tuple[TagDetection, ...]:
    """The detections of one AprilTag array message, corners shifted by ``offset_px``, or by the
    detector's own offset (:func:`detector_offset`) where it is None (see module)."""
    if hasattr(msg, "detections"):
        items = msg.detections
    elif hasattr(msg, "apriltags"):
        items = msg.apriltags
    else:  # pragma: no cover - guarded by the type check of the caller
        raise BagError(f"topic {topic}: message has neither 'detections' nor 'apriltags'")
    out = []
    for det in items:
        corners = _xy(det.corners)
        if corners.shape != (4, 2):
            raise BagError(
                f"topic {topic}: tag {det.family}:{det.id} has {corners.shape[0]} corners, expected 4"
            )
        family = normalize_family(det.family)
        offset = detector_offset(family) if offset_px is None else offset_px
        if offset != 0.0:
            corners = corners + offset
        out.append(TagDetection(family, int(det.id), corners))
    return tuple(out)


def ground_truth_from_msg(msg: Any, msgtype: str) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                                          NDArray[np.float64]]:
    """Position, quaternion xyzw and velocity (world frame; NaN when the message has none) of a
    ground-truth message: PoseStamped, TransformStamped or Odometry (twist taken, as REP 103/105
    define it, in the child frame and rotated into the world frame)."""
    if msgtype == TRANSFORM_STAMPED:
        t, r = msg.transform.translation, msg.transform.rotation
    elif msgtype == POSE_STAMPED:
        t, r = msg.pose.position, msg.pose.orientation
    else:
        t, r = msg.pose.pose.position, msg.pose.pose.orientation
    p = np.array([t.x, t.y, t.z], dtype=np.float64)
    q = np.array([r.x, r.y, r.z, r.w], dtype=np.float64)
    with np.errstate(over="ignore", invalid="ignore"):
        unit = bool(abs(float(np.linalg.norm(q)) - 1.0) <= 1e-3)
    if msgtype == ODOMETRY and unit:  # (a message with another q is the caller's to reject)
        lin = msg.twist.twist.linear
        with np.errstate(over="ignore", invalid="ignore"):
            v = quat_xyzw_to_matrix(q) @ np.array([lin.x, lin.y, lin.z], dtype=np.float64)
        if not np.isfinite(v).all():
            v = np.full(3, np.nan)  # the velocity is optional: not measured
    else:
        v = np.full(3, np.nan)
    return p, q, v


_BAYER = {
    "bayer_rggb8": "COLOR_BayerRG2GRAY",
    "bayer_bggr8": "COLOR_BayerBG2GRAY",
    "bayer_gbrg8": "COLOR_BayerGB2GRAY",
    "bayer_grbg8": "COLOR_BayerGR2GRAY",
}
_CHANNELS = {"mono8": 1, "8UC1": 1, "mono16": 1, "16UC1": 1, "bgr8": 3, "rgb8": 3, "bgra8": 4,
             "rgba8": 4, **{k: 1 for k in _BAYER}}
#: Raw ``sensor_msgs/Image`` encodings :func:`decode_image` reads (as grayscale uint8).
IMAGE_ENCODINGS: tuple[str, ...] = tuple(sorted(_CHANNELS))


def decode_image(msg: Any, msgtype: str, where: str) -> NDArray[np.uint8]:
    """A ROS image (raw or compressed) as a grayscale uint8 (H, W) array.

    Raw encodings: mono8/8UC1 as is (copied out of the message buffer); mono16/16UC1 keep the high
    byte (``>> 8``, cv_bridge's mono16 -> mono8); bgr8/rgb8/bgra8/rgba8 by OpenCV's luma weights;
    bayer_*8 by OpenCV's demosaicing to gray. Row padding (``step``) is honoured.
    Compressed images are decoded by OpenCV (``cv2.imdecode``), then converted as raw ones.
    """
    import cv2

    if msgtype == IMAGE_COMPRESSED:
        buf = np.frombuffer(msg.data, dtype=np.uint8)
        dec = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED) if buf.size else None
        if dec is None:
            raise BagError(f"{where}: compressed image ({msg.format!r}) cannot be decoded by OpenCV")
        img: NDArray[Any] = np.asarray(dec)
        if img.dtype == np.uint16:
            img = (img.astype(np.uint16) >> 8).astype(np.uint8)
        if img.ndim == 3:  # same luma weights as for raw bgr8 images
            img = cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY)
        if img.dtype != np.uint8:
            raise BagError(f"{where}: compressed image of type {img.dtype} is not supported (uint8/uint16)")
        return np.asarray(img, dtype=np.uint8)
    enc = str(msg.encoding)
    if enc not in _CHANNELS:
        raise BagError(
            f"{where}: image encoding {enc!r} is not supported; supported: {sorted(_CHANNELS)}"
        )
    h, w, step, ch = int(msg.height), int(msg.width), int(msg.step), _CHANNELS[enc]
    depth = 2 if enc in ("mono16", "16UC1") else 1
    data = np.asarray(msg.data, dtype=np.uint8)
    if step < w * ch * depth or data.size < step * h:
        raise BagError(
            f"{where}: image buffer too small: {data.size} bytes for {h}x{w} {enc} with step {step}"
        )
    rows = data[: step * h].reshape(h, step)[:, : w * ch * depth]
    if depth == 2:
        dt = np.dtype(">u2" if msg.is_bigendian else "<u2")
        return np.ascontiguousarray((rows.view(dt).reshape(h, w) >> 8).astype(np.uint8))
    if ch == 1:
        if enc in _BAYER:
            return np.asarray(cv2.cvtColor(np.ascontiguousarray(rows), getattr(cv2, _BAYER[enc])),
                              dtype=np.uint8)
        return np.array(rows, dtype=np.uint8)  # copy: the message buffer is not kept alive
    px = np.ascontiguousarray(rows.reshape(h, w, ch))
    code = {"bgr8": cv2.COLOR_BGR2GRAY, "rgb8": cv2.COLOR_RGB2GRAY, "bgra8": cv2.COLOR_BGRA2GRAY,
            "rgba8": cv2.COLOR_RGBA2GRAY}[enc]
    return np.asarray(cv2.cvtColor(px, code), dtype=np.uint8)
