"""Reading ROS 1 / ROS 2 bags as tagvio records: :class:`BagSource`.

Time: every record's ``t_ns`` is the message's ``header.stamp`` (integer ns, exact) by default, or
the bag's receive time with ``time_source="receive"``.

Order: bags store messages in receive order, which across topics is not the order of their stamps
(images arrive tens of ms after their exposure). :meth:`BagSource.stream` re-orders through a
bounded buffer: a message is released once a message stamped ``reorder_window_s`` later has been
read, so memory is bounded by the window (about 20 images of 752x480 at 2 x 20 Hz and 0.5 s), never
by the bag's length. At equal ``t_ns``: IMU first, then tag detections, then images, then ground
truth. Images are decoded lazily: an :class:`ImageMessage` holds the serialized message and decodes
it when :meth:`ImageMessage.image` is called.

Bad samples within one topic (a stamp equal to or older than the previous one on that topic) are
handled by ``on_disorder``: ``"error"`` (default) raises a :class:`BagError` naming topic, message
index and time; ``"drop"`` drops them; ``"sort"`` keeps out-of-order samples (ordered by stamp; in a
stream only within the reorder window) and drops exact duplicates. IMU samples that are NaN, infinite
or beyond ``imu_limits`` (:class:`~tagvio.io.imu_checks.ImuLimits`: 100 rad/s, 1000 m/s^2) are an
error naming topic, message and stamp unless ``imu_limits.on_invalid`` is ``"drop"`` or
``on_disorder`` is not ``"error"``: then they are dropped. Ground-truth messages with a NaN or infinite
pose are always dropped (ground truth is optional). Dropped samples are counted in
:attr:`BagSource.dropped` (by topic) and :attr:`BagSource.skips` (by reason).

Images must fit the calibration: an image whose size differs from its camera's calibrated
resolution (``rig``) cannot be decoded (``ImageMessage.image()`` raises a :class:`BagError` naming
topic, message and both sizes; the run counts it as unreadable).

Calibration and tag map: bags carry none. ``rig``/``tag_map`` may be given (objects or file paths);
otherwise they are looked up in the side-car folder ``<bag>.calibration/`` that :class:`BagWriter`
writes (Kalibr ``camchain.yaml`` + ``imu.yaml``, ``tags.yaml``, ``topics.yaml``).
"""

from __future__ import annotations

import heapq
import math
import struct
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from tagvio.errors import BagError
from tagvio.io.bag_images import ImageFormat, first_image_format, lazy_image
from tagvio.io.bag_msgs import (
    TF_TYPES,
    TRANSFORM_STAMPED,
    ground_truth_from_msg,
    imu_from_raw,
    stamp_ns,
    tags_from_msg,
)
from tagvio.io.bag_sidecar import calibration_dir, kalibr_topics, load_rig, load_tag_map, rig_files
from tagvio.io.bag_topics import (
    BagTopics,
    TopicInfo,
    open_reader,
    read_topics_file,
    resolve_topics,
    tf_frame_pairs,
    topic_infos,
)
from tagvio.io.calibration import SensorRig
from tagvio.io.imu_checks import INVALID_IMU_HINT, ImuLimits
from tagvio.io.records import (
    GroundTruth,
    GroundTruthState,
    ImageMessage,
    ImuData,
    ImuSample,
    Record,
    TagDetectionsMessage,
)
from tagvio.io.tagmap import TagMap
from tagvio.io.trajectory import Trajectory

__all__ = ["BagSource", "ImageFormat", "Stamper"]  # ImageFormat: from bag_images

OnDisorder = Literal["error", "drop", "sort"]
_PRIO = {"imu": 0, "tags": 1, "image": 2, "gt": 3}
_HEADER = "std_msgs/msg/Header"


class Stamper:
    """Reads a message's time: header stamp straight from the serialized bytes where the type starts
    with ``std_msgs/Header`` (no deserialization, for lazily decoded images), else from the message."""

    def __init__(self, store: Any, ros2: bool, receive: bool) -> None:
        self.store, self.ros2, self.receive = store, ros2, receive
        self._fast: dict[str, bool] = {}

    def has_header(self, msgtype: str) -> bool:
        if msgtype not in self._fast:
            fields = self.store.fielddefs[msgtype][1]
            self._fast[msgtype] = bool(fields) and fields[0][0] == "header" and fields[0][1][1] == _HEADER
        return self._fast[msgtype]

    def raw(self, raw: bytes, msgtype: str, recv_ns: int) -> int:
        if self.receive or not self.has_header(msgtype):
            return recv_ns
        if self.ros2:  # CDR: 4-byte encapsulation header (byte 1: 1 = little endian), then int32 sec
            sec, nsec = struct.unpack_from("<iI" if raw[1] == 1 else ">iI", raw, 4)
        else:  # ROS 1: uint32 seq, uint32 sec, uint32 nsec
            sec, nsec = struct.unpack_from("<II", raw, 4)
        return int(sec) * 1_000_000_000 + int(nsec)

    def msg(self, msg: Any, recv_ns: int) -> int:
        if self.receive or not hasattr(msg, "header"):
            return recv_ns
        return stamp_ns(msg.header.stamp)


class BagSource:
    """A ROS 1 or ROS 2 bag as a tagvio source (see the module docstring for time, order, bad samples).

    Args:
        path: ``.bag`` file, ROS 2 bag folder, or ``.db3``/``.mcap`` file.
        topics: which topics to read. None: the side-car ``topics.yaml``, else the ``rostopic`` entries
            of the Kalibr calibration (when all are in the bag), else automatic selection (see
            :class:`BagTopics`).
        rig: SensorRig, a Kalibr ``camchain.yaml`` (with ``imu.yaml`` beside it), a folder holding
            them, or None (side-car folder, else no calibration).
        tag_map: TagMap, a ``tags.yaml`` path, or None (side-car folder, else no map).
        time_source: ``"header"`` (header.stamp) or ``"receive"`` (the bag's record time).
        tag_pixel_offset: added to every corner coordinate of AprilTag messages; None: by the
            detector the message names (:func:`~tagvio.io.bag_msgs.detector_offset`: 0.0 for
            ``mit``, -0.5 for the AprilTag 3 convention of every other); a number: for every message.
        reorder_window_s: stamp span (s) of the re-ordering buffer of :meth:`stream`.
        on_disorder: ``"error"``, ``"drop"`` or ``"sort"`` (see the module docstring).
        tf_frames: ``(parent, child)``: ground truth is T_parent_child from a ``tf2_msgs/TFMessage``
            topic (``/tf`` unless ``topics.ground_truth`` names another), e.g. ``("world", "vicon/body")``.
        imu_limits: what IMU samples are possible (see the module docstring).
    """

    def __init__(
        self,
        path: str | Path,
        topics: BagTopics | None = None,
        rig: SensorRig | str | Path | None = None,
        tag_map: TagMap | str | Path | None = None,
        *,
        time_source: Literal["header", "receive"] = "header",
        tag_pixel_offset: float | None = None,
        reorder_window_s: float = 0.5,
        on_disorder: OnDisorder = "error",
        tf_frames: tuple[str, str] | None = None,
        imu_limits: ImuLimits | None = None,
    ) -> None:
        if time_source not in ("header", "receive"):
            raise BagError(f"source.time_source must be 'header' or 'receive', got {time_source!r}")
        if on_disorder not in ("error", "drop", "sort"):
            raise BagError(f"source.on_disorder must be 'error', 'drop' or 'sort', got {on_disorder!r}")
        if not reorder_window_s >= 0.0:
            raise BagError(f"source.reorder_window_s must be >= 0, got {reorder_window_s}")
        self.path = Path(path)
        self.time_source = time_source
        self.tag_pixel_offset = None if tag_pixel_offset is None else float(tag_pixel_offset)
        self.reorder_window_ns = round(reorder_window_s * 1e9)
        self.on_disorder: OnDisorder = on_disorder
        self.dropped: Counter[str] = Counter()
        self._skipped: dict[str, set[tuple[str, int]]] = {}  # reason -> (topic, message index)
        self.imu_limits = imu_limits if imu_limits is not None else ImuLimits()
        self.tf_frames = None if tf_frames is None else (tf_frames[0].strip("/"), tf_frames[1].strip("/"))
        with open_reader(self.path) as reader:
            self.topic_infos: list[TopicInfo] = topic_infos(reader)
            self.start_ns, self.end_ns = int(reader.start_time), int(reader.end_time)
        side = calibration_dir(self.path)
        files = None if isinstance(rig, SensorRig) else rig_files(rig, side)
        if topics is None:
            topics = read_topics_file(side / "topics.yaml") or kalibr_topics(files, self.topic_infos)
        self.topics: BagTopics = resolve_topics(self.topic_infos, topics, self.path,
                                                tf=self.tf_frames is not None)
        self.rig: SensorRig | None = rig if isinstance(rig, SensorRig) else load_rig(files)
        self.tag_map: TagMap | None = load_tag_map(tag_map, side)
        self.warnings: list[str] = []  # human-readable notes on what does not fit together
        if self.rig is not None:
            calibrated = {c.name for c in self.rig.cameras}
            if missing := [c for c in self.camera_names if c not in calibrated]:
                self.warnings.append(f"cameras {missing} have topics but no calibration (the calibration has "
                                     f"{sorted(calibrated)}); name the topics with the calibration's camera "
                                     f"names: --topics {sorted(calibrated)[0]}=TOPIC (source.topics.images)")
            if unused := sorted(calibrated - set(self.camera_names)):
                self.warnings.append(f"calibrated cameras {unused} have no image or tag topic in the bag")

    # -- what it holds -------------------------------------------------------------------------
    @property
    def camera_names(self) -> tuple[str, ...]:
        """Cameras with images or tag detections, sorted."""
        assert self.topics.images is not None and self.topics.tags is not None
        return tuple(sorted(set(self.topics.images) | set(self.topics.tags)))

    @property
    def skips(self) -> dict[str, int]:
        """Samples dropped so far, by reason (``imu_samples_invalid``, ``ground_truth_rows_invalid``,
        ``samples_out_of_order``); each message counts once however often it was read."""
        return {k: len(v) for k, v in sorted(self._skipped.items()) if v}

    def _skip(self, reason: str, topic: str, indices: Any) -> None:
        self._skipped.setdefault(reason, set()).update((topic, int(i)) for i in np.atleast_1d(indices))

    def count(self, topic: str) -> int:
        return next((t.count for t in self.topic_infos if t.name == topic), 0)

    def tag_family_names(self, cameras: Sequence[str] | None = None, max_messages: int = 200
                         ) -> dict[str, int]:
        """How many detections name each family (normalized: ``mit`` or an empty name stay as they
        are) in the first ``max_messages`` messages of each tag topic of ``cameras`` (None: all)."""
        assert self.topics.tags is not None
        wanted = {t for c, t in self.topics.tags.items() if cameras is None or c in cameras}
        counts: Counter[str] = Counter()
        seen: Counter[str] = Counter()
        with open_reader(self.path) as reader:
            conns = [c for c in reader.connections if c.topic in wanted]
            if not conns:
                return {}
            store, ros2 = reader.typestore, bool(reader.is2)
            deser: Callable[[bytes, str], Any] = store.deserialize_cdr if ros2 else store.deserialize_ros1
            for conn, _, raw in reader.messages(connections=conns):
                if seen[conn.topic] >= max_messages:
                    if all(seen[t] >= max_messages for t in {c.topic for c in conns}):
                        break
                    continue
                seen[conn.topic] += 1
                for det in tags_from_msg(deser(raw, conn.msgtype), 0.0, conn.topic):
                    counts[det.family] += 1
        return dict(counts)

    # -- streaming -----------------------------------------------------------------------------
    def _routes(self, cameras: Sequence[str] | None, imu: bool, images: bool, tags: bool,
                ground_truth: bool) -> dict[str, tuple[str, str]]:
        """topic -> (kind, camera) for the selected sensors."""
        t = self.topics
        assert t.images is not None and t.tags is not None
        cams = set(self.camera_names if cameras is None else cameras)
        unknown = cams - set(self.camera_names)
        if unknown:
            raise BagError(f"{self.path}: no topics for cameras {sorted(unknown)}; the bag has "
                           f"images {dict(t.images)} and tags {dict(t.tags)}")
        routes: dict[str, tuple[str, str]] = {}
        if imu and t.imu:
            routes[t.imu] = ("imu", "")
        if ground_truth and t.ground_truth:
            routes[t.ground_truth] = ("gt", "")
        for cam in sorted(cams):
            if tags and cam in t.tags:
                routes[t.tags[cam]] = ("tags", cam)
            if images and cam in t.images:
                routes[t.images[cam]] = ("image", cam)
        return routes

    def _bad(self, topic: str, index: int, t_ns: int, why: str) -> None:
        """Handle one bad sample: raise under on_disorder="error", else count it as dropped."""
        if self.on_disorder == "error":
            raise BagError(
                f"{self.path}: topic {topic}, message {index} (t = {t_ns} ns): {why}; set "
                "source.on_disorder in the run configuration (--config) to 'drop' (or 'sort' for "
                "out-of-order samples) to continue without it"
            )
        self.dropped[topic] += 1
        self._skip("samples_out_of_order", topic, index)

    def _bad_imu(self, topic: str, index: int, t_ns: int, gyro: Any, accel: Any, all_bad: Any = None
                 ) -> None:
        """An invalid IMU sample (non-finite or beyond the limits): an error, or dropped and counted
        (``all_bad``: the message indices of every such sample, when they are known at once)."""
        lim = self.imu_limits
        bad = np.atleast_1d(index if all_bad is None else all_bad)
        if lim.on_invalid == "error" and self.on_disorder == "error":
            more = f" ({bad.size} such messages)" if bad.size > 1 else ""
            raise BagError(f"{self.path}: topic {topic}, message {index} (t = {t_ns} ns): "
                           f"{lim.why(gyro, accel)}{more}; {INVALID_IMU_HINT}")
        self.dropped[topic] += int(bad.size)
        self._skip("imu_samples_invalid", topic, bad)

    def _messages(self, routes: dict[str, tuple[str, str]]) -> Iterator[tuple[int, int, str, Record]]:
        """(t_ns, priority, topic, record) in bag (receive) order, bad samples filtered per topic."""
        with open_reader(self.path) as reader:
            conns = [c for c in reader.connections if c.topic in routes]
            if not conns:
                return
            store, ros2 = reader.typestore, bool(reader.is2)
            stamper = Stamper(store, ros2, self.time_source == "receive")
            deser: Callable[[bytes, str], Any] = store.deserialize_cdr if ros2 else store.deserialize_ros1
            last: dict[str, int] = {}
            index: Counter[str] = Counter()
            for conn, recv_ns, raw in reader.messages(connections=conns):
                topic, msgtype = conn.topic, conn.msgtype
                kind, cam = routes[topic]
                i = index[topic]
                index[topic] += 1
                msg: Any = None
                if msgtype in TF_TYPES:  # ground truth as one frame pair of /tf
                    for tr in deser(raw, msgtype).transforms:
                        if (tr.header.frame_id.strip("/"), tr.child_frame_id.strip("/")) != self.tf_frames:
                            continue
                        t = recv_ns if stamper.receive else stamp_ns(tr.header.stamp)
                        if self._in_order(topic, i, t, last):
                            rec = self._record(kind, cam, topic, i, t, tr, raw, TRANSFORM_STAMPED, store,
                                               ros2)
                            if rec is not None:
                                yield t, _PRIO[kind], topic, rec
                    continue
                fast = imu_from_raw(raw, ros2) if kind == "imu" else None
                if kind == "image":
                    t = stamper.raw(raw, msgtype, recv_ns)
                elif fast is not None:
                    t = recv_ns if stamper.receive else fast[0]
                    msg = fast
                else:
                    msg = deser(raw, msgtype)
                    t = stamper.msg(msg, recv_ns)
                if not self._in_order(topic, i, t, last):
                    continue
                rec = self._record(kind, cam, topic, i, t, msg, raw, msgtype, store, ros2)
                if rec is not None:
                    yield t, _PRIO[kind], topic, rec

    def _in_order(self, topic: str, i: int, t: int, last: dict[str, int]) -> bool:
        """Whether message i of a topic is kept: its stamp must be later than the topic's latest."""
        prev = last.get(topic)
        if prev is not None and t <= prev:
            if t == prev or self.on_disorder != "sort":
                what = "repeats" if t == prev else "goes back"
                self._bad(topic, i, t, f"stamp {what} (previous {prev} ns)")
                return False
        last[topic] = t if prev is None else max(prev, t)
        return True

    def _record(self, kind: str, cam: str, topic: str, i: int, t: int, msg: Any, raw: bytes,
                msgtype: str, store: Any, ros2: bool) -> Record | None:
        if kind == "imu":
            if isinstance(msg, tuple):  # (stamp, gyro, accel) read straight from the bytes
                g6 = msg[1] + msg[2]
            else:
                g, a = msg.angular_velocity, msg.linear_acceleration
                g6 = (g.x, g.y, g.z, a.x, a.y, a.z)
            gyro, accel = np.array(g6[:3], dtype=np.float64), np.array(g6[3:], dtype=np.float64)
            lim = self.imu_limits
            if not all(math.isfinite(x) and abs(x) <= (lim.max_gyro_rad_s if j < 3 else lim.max_accel_m_s2)
                       for j, x in enumerate(g6)):
                self._bad_imu(topic, i, t, gyro, accel)
                return None
            return ImuSample(t, gyro, accel)
        if kind == "tags":
            return TagDetectionsMessage(t, cam, tags_from_msg(msg, self.tag_pixel_offset, topic))
        if kind == "image":
            where = f"bag:{topic}#{i}"
            return ImageMessage(t, cam, lazy_image(raw, msgtype, store, ros2, where,
                                                   self._calibrated_size(cam)), where)
        p, q, v = ground_truth_from_msg(msg, msgtype)
        with np.errstate(over="ignore", invalid="ignore"):
            unit = bool(abs(float(np.linalg.norm(q)) - 1.0) <= 1e-3)
        if not (np.isfinite(p).all() and unit):  # ground truth is optional: skipped and counted
            self.dropped[topic] += 1
            self._skip("ground_truth_rows_invalid", topic, i)
            return None
        nan3 = np.full(3, np.nan)
        return GroundTruthState(t, p, q, v, nan3, nan3.copy())

    def stream(self, cameras: Sequence[str] | None = None, images: bool = True, tags: bool = True,
               ground_truth: bool = False, imu: bool = True) -> Iterator[Record]:
        """One time-ordered generator over the chosen sensors (see the module docstring)."""
        routes = self._routes(cameras, imu, images, tags, ground_truth)
        window = self.reorder_window_ns
        heap: list[tuple[int, int, int, Record]] = []
        newest = -(2**63)
        released: tuple[int, int] | None = None
        seq = 0
        for t, prio, topic, rec in self._messages(routes):
            if released is not None and (t, prio) < released:
                if self.on_disorder == "drop":
                    self.dropped[topic] += 1
                    self._skip("samples_out_of_order", topic, -t)  # (not a message index: its stamp)
                    continue
                raise BagError(
                    f"{self.path}: topic {topic}: a message stamped {t} ns is read after messages up to "
                    f"{released[0]} ns were streamed: its stamp lags its bag position by more than the "
                    f"re-ordering window ({window / 1e9:g} s); in the run configuration (--config) raise "
                    "source.reorder_window_s, set source.time_source to 'receive', or "
                    "source.on_disorder to 'drop'"
                )
            heapq.heappush(heap, (t, prio, seq, rec))
            seq += 1
            newest = max(newest, t)
            while heap and heap[0][0] < newest - window:
                t0, p0, _, r0 = heapq.heappop(heap)
                released = (t0, p0)
                yield r0
        while heap:
            yield heapq.heappop(heap)[3]

    def _calibrated_size(self, camera: str) -> tuple[str, int, int] | None:
        """(camera, width, height) of the camera's calibration, or None without one."""
        if self.rig is None:
            return None
        cal = next((c for c in self.rig.cameras if c.name == camera), None)
        return None if cal is None else (camera, cal.camera.width, cal.camera.height)

    def first_image(self, camera: str) -> ImageFormat | None:
        """The format of the first image on ``camera``'s topic (None without one); see
        :func:`~tagvio.io.bag_images.first_image_format`."""
        assert self.topics.images is not None
        topic = self.topics.images.get(camera)
        return first_image_format(self.path, topic) if topic else None

    # -- whole series --------------------------------------------------------------------------
    def _series(self, kind: str, topic: str, camera: str = "") -> list[tuple[int, Record]]:
        recs = [(t, r) for t, _, _, r in self._messages({topic: (kind, camera)})]
        if self.on_disorder == "sort":
            recs.sort(key=lambda x: x[0])
        return recs

    def imu(self) -> ImuData:
        """All IMU samples as arrays (empty when the bag has no IMU topic); bad samples per ``on_disorder``.

        A lean path (no per-sample records; vectorized checks): ~10x faster than :meth:`stream`."""
        topic = self.topics.imu
        if not topic:
            return ImuData(np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3)))
        ts: list[int] = []
        vals: list[tuple[float, ...]] = []
        receive = self.time_source == "receive"
        with open_reader(self.path) as reader:
            conns = [c for c in reader.connections if c.topic == topic]
            ros2 = bool(reader.is2)
            deser = reader.typestore.deserialize_cdr if ros2 else reader.typestore.deserialize_ros1
            for conn, recv_ns, raw in reader.messages(connections=conns):
                fast = imu_from_raw(raw, ros2)
                if fast is None:
                    m = deser(raw, conn.msgtype)
                    g, a = m.angular_velocity, m.linear_acceleration
                    fast = (stamp_ns(m.header.stamp), (g.x, g.y, g.z), (a.x, a.y, a.z))
                ts.append(recv_ns if receive else fast[0])
                vals.append(fast[1] + fast[2])
        t = np.array(ts, dtype=np.int64)
        v = np.array(vals, dtype=np.float64).reshape(-1, 6)
        idx = np.arange(t.shape[0])
        bad = self.imu_limits.invalid(v[:, :3], v[:, 3:])
        if bad.any():
            i = int(np.argmax(bad))
            self._bad_imu(topic, i, int(t[i]), v[i, :3], v[i, 3:], np.flatnonzero(bad))
            t, v, idx = t[~bad], v[~bad], idx[~bad]
        keep = self._order(topic, t, idx)
        return ImuData(t[keep], v[keep, :3].copy(), v[keep, 3:].copy())

    def _order(self, topic: str, t: NDArray[np.int64], idx: NDArray[np.int64]) -> NDArray[np.intp]:
        """Indices into ``t`` to keep, in time order, per ``on_disorder`` (``idx``: message indices)."""
        if t.shape[0] < 2:
            return np.arange(t.shape[0])
        prev = np.maximum.accumulate(t)[:-1]
        bad = t[1:] <= prev
        if not bad.any():
            return np.arange(t.shape[0])
        if self.on_disorder == "error":
            i = int(np.argmax(bad)) + 1
            what = "repeats" if t[i] == prev[i - 1] else "goes back"
            n_back, n_rep = int((t[1:] < prev).sum()), int((t[1:] == prev).sum())
            self._bad(topic, int(idx[i]), int(t[i]), f"stamp {what} (previous {int(prev[i - 1])} ns); "
                      f"{n_back} out-of-order and {n_rep} repeated stamps in all")
        if self.on_disorder == "drop":
            keep = np.concatenate([[True], ~bad])
            self.dropped[topic] += int(bad.sum())
            self._skip("samples_out_of_order", topic, idx[1:][bad])
            return np.flatnonzero(keep)
        order = np.argsort(t, kind="stable")
        first = np.concatenate([[True], np.diff(t[order]) != 0])
        self.dropped[topic] += int((~first).sum())
        self._skip("samples_out_of_order", topic, idx[order[~first]])
        return order[first]

    def ground_truth(self) -> GroundTruth | None:
        """Ground truth as arrays (None without a ground-truth topic). Velocity is NaN unless the topic
        is an Odometry; biases are always NaN (ROS messages carry none). The pose is that of the
        message's child frame (a Vicon marker frame, say), which need not be the IMU frame."""
        if not self.topics.ground_truth:
            return None
        recs = [r for _, r in self._series("gt", self.topics.ground_truth)]
        n = len(recs)
        if n == 0 and self.tf_frames is not None:
            raise BagError(f"{self.path}: no transform {self.tf_frames[0]} -> {self.tf_frames[1]} on "
                           f"{self.topics.ground_truth}; frame pairs there: "
                           f"{tf_frame_pairs(self.path, self.topics.ground_truth)}")

        def stack(name: str, k: int) -> NDArray[np.float64]:
            return np.array([getattr(r, name) for r in recs], dtype=np.float64).reshape(n, k)

        return GroundTruth(np.array([r.t_ns for r in recs], dtype=np.int64), stack("p_w_b", 3),
                           stack("q_w_b_xyzw", 4), stack("v_w_b", 3), stack("b_gyro", 3),
                           stack("b_accel", 3))

    def odometry(self) -> Trajectory | None:
        """The odometry topic (``topics.odometry``, ``nav_msgs/Odometry``: the pose ``T_o_b`` of the
        message's child frame, the body, in its odometry frame ``o``) as a trajectory; None
        without one. Bad or out-of-order samples per ``on_disorder``; fewer than two poses are
        an error naming the topic."""
        topic = self.topics.odometry
        if not topic:
            return None
        recs = [r for _, r in self._series("gt", topic) if isinstance(r, GroundTruthState)]
        if len(recs) < 2:
            raise BagError(f"{self.path}: odometry topic {topic} has {len(recs)} usable message(s); "
                           "relative-pose measurements need at least two (check source.topics.odometry)")
        return Trajectory(np.array([r.t_ns for r in recs], dtype=np.int64),
                          np.array([r.p_w_b for r in recs], dtype=np.float64).reshape(-1, 3),
                          np.array([r.q_w_b_xyzw for r in recs], dtype=np.float64).reshape(-1, 4))

    def images(self, camera: str) -> Iterator[ImageMessage]:
        """The images of one camera, lazily decoded, in time order."""
        for rec in self.stream(cameras=[camera], images=True, tags=False, imu=False):
            assert isinstance(rec, ImageMessage)
            yield rec

    def tag_detections(self, camera: str) -> list[TagDetectionsMessage] | None:
        """The tag detection messages of one camera (None when the bag has no tag topic for it)."""
        assert self.topics.tags is not None
        if camera not in self.topics.tags:
            return None
        return [r for _, r in self._series("tags", self.topics.tags[camera], camera)  # type: ignore[misc]
                if isinstance(r, TagDetectionsMessage)]
