"""Frame assembly: camera records of one instant grouped into one frame, ordered with the IMU.

A :class:`FrameAssembler` takes the records of a time-ordered stream (IMU samples, tag detection
messages, images) and returns, in the order to feed them to the estimator, IMU samples and
:class:`PendingFrame` objects:

- **Stereo grouping.** Camera records whose times (on the IMU clock) lie within
  ``tolerance_ns`` of the first record of the open frame join it; the frame takes that first
  stamp, or that of ``stamp_camera``'s record where it has one. A frame closes when every
  expected camera has reported, when a record beyond the tolerance arrives, or when a camera
  reports twice.
- **IMU first.** With an IMU, a closed frame waits until an IMU sample at or after its time has
  been handed out, so that the estimator can integrate up to the frame (at most one sample beyond
  the frame is fed first). At the end of the stream every frame is released.
- **Clocks.** A camera record's time ``t_cam`` becomes ``t_cam + timeshift_ns`` (Kalibr's
  ``timeshift_cam_imu``: ``t_imu = t_cam + shift``); records are re-stamped accordingly.
- **Where detections come from.** Cameras in ``recorded_tags`` take tag detection records and
  ignore their images; the others take images (detected later by the frontend) and ignore tag
  records. Records of cameras not in use are ignored. Ignored records are counted.
- **Frames without detections.** A recorded-detections file has no row for an image without
  tags. For the cameras in ``image_clock`` (recorded detections *and* a list of image times), an
  image with no detection record at its stamp becomes an empty detection message, so that the
  estimator still gets that frame (with an IMU it adds a state there).
- **Images beside recorded detections.** The visual odometry modes need every image, also of the
  cameras whose tags are recorded: for the cameras in ``paired_images`` an image joins the frame
  of its stamp in :attr:`PendingFrame.images` (the tags still come from the record), and an
  image with no detection record at its stamp gets an empty one (counted
  ``images_without_recorded_detections``); a detection record without an image at its stamp keeps
  its frame (tags only: counted ``detections_without_image``).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

from tagvio.io.records import GroundTruthState, ImageMessage, ImuSample, Record, TagDetectionsMessage

__all__ = ["FrameAssembler", "PendingFrame"]

CameraRecord = TagDetectionsMessage | ImageMessage


@dataclass(frozen=True)
class PendingFrame:
    """The camera records of one frame at ``t_ns`` (IMU clock), by camera name."""

    t_ns: int
    records: Mapping[str, CameraRecord] = field(default_factory=dict)
    #: images of cameras whose tags are recorded (``paired_images``: for the visual frontend)
    images: Mapping[str, ImageMessage] = field(default_factory=dict)


class FrameAssembler:
    """Groups camera records into frames and orders them with IMU samples (see module doc)."""

    def __init__(self, cameras: Sequence[str], recorded_tags: Iterable[str] = (), *,
                 tolerance_ns: int = 1_000_000, wait_for_imu: bool = True,
                 timeshift_ns: Mapping[str, int] | None = None, image_clock: Iterable[str] = (),
                 paired_images: Iterable[str] = (), stamp_camera: str | None = None) -> None:
        if tolerance_ns < 0:
            raise ValueError(f"tolerance_ns must be >= 0, got {tolerance_ns}")
        if stamp_camera is not None and stamp_camera not in cameras:
            raise ValueError(f"stamp_camera {stamp_camera!r} is not one of the cameras {list(cameras)}")
        self.stamp_camera = stamp_camera
        self.cameras = tuple(cameras)
        self.recorded_tags = frozenset(recorded_tags)
        self.image_clock = frozenset(image_clock) & self.recorded_tags
        self.paired_images = frozenset(paired_images) & self.recorded_tags
        self.tolerance_ns = int(tolerance_ns)
        self.wait_for_imu = wait_for_imu
        self.timeshift_ns = dict(timeshift_ns or {})
        self.counts: dict[str, int] = {"ignored_images": 0, "ignored_tag_records": 0,
                                       "ignored_other_cameras": 0, "duplicate_camera_records": 0,
                                       "images_without_recorded_detections": 0,
                                       "detections_without_image": 0}
        self._last_cam_t: dict[str, int] = {}
        self._open_t: int | None = None
        self._open: dict[str, CameraRecord] = {}
        self._open_images: dict[str, ImageMessage] = {}
        self._ready: deque[PendingFrame] = deque()
        self._imu_t: int | None = None
        self.first_t_ns: int | None = None
        self.last_t_ns: int | None = None
        self.last_frame_t_ns: int | None = None  # the latest frame's time (its first record's)

    def push(self, record: Record) -> list[ImuSample | PendingFrame]:
        """Take one record; return what is ready to feed, in order."""
        out: list[ImuSample | PendingFrame] = []
        if isinstance(record, GroundTruthState):
            return out
        if isinstance(record, ImuSample):
            t = int(record.t_ns)
            self._seen(t)
            if self._open_t is not None and t > self._open_t + self.tolerance_ns:
                self._close()
                self._release(out, final=False)  # frames the IMU already covers go first
            out.append(record)
            if self._imu_t is None or t > self._imu_t:
                self._imu_t = t
            self._release(out, final=False)
            return out
        cam = record.camera
        if cam not in self.cameras:
            self.counts["ignored_other_cameras"] += 1
            return out
        if isinstance(record, ImageMessage) and cam in self.paired_images:
            self._join(record, self._open_images, out)
            return out
        if isinstance(record, ImageMessage) and cam in self.recorded_tags:
            t_img = int(record.t_ns) + self.timeshift_ns.get(cam, 0)
            last = self._last_cam_t.get(cam)
            if cam not in self.image_clock:
                self.counts["ignored_images"] += 1
                return out
            if last is not None and t_img <= last:
                return out  # its detections (same stamp) are already in a frame
            # An image without a detection record: a frame in which the camera saw no tag.
            self.counts["images_without_recorded_detections"] += 1
            record = TagDetectionsMessage(int(record.t_ns), cam, ())
        if isinstance(record, TagDetectionsMessage) and cam not in self.recorded_tags:
            self.counts["ignored_tag_records"] += 1
            return out
        self._last_cam_t[cam] = self._join(record, self._open, out)
        return out

    def _join(self, record: CameraRecord, slots: dict[str, Any], out: list[ImuSample | PendingFrame]) -> int:
        """A camera record into the frame of its stamp on the IMU clock (``slots``: the open
        frame's records, or its images beside recorded detections); returns that stamp."""
        cam = record.camera
        t = int(record.t_ns) + self.timeshift_ns.get(cam, 0)
        self._seen(t)
        if t != record.t_ns:
            record = replace(record, t_ns=t)
        self._open_for(t, cam in slots)
        slots[cam] = record
        self._close_if_complete()
        self._release(out, final=False)
        return t

    def _open_for(self, t: int, taken: bool) -> None:
        """Close the open frame if a record at ``t`` cannot join it (beyond the tolerance, or its
        slot ``taken`` already), then open one at ``t`` if none is."""
        if self._open_t is not None and (t > self._open_t + self.tolerance_ns or taken):
            if taken and t <= self._open_t + self.tolerance_ns:
                self.counts["duplicate_camera_records"] += 1
            self._close()
        if self._open_t is None:
            self._open_t = t

    def _close_if_complete(self) -> None:
        if len(self._open) == len(self.cameras) and self.paired_images <= self._open_images.keys():
            self._close()

    def flush(self) -> list[ImuSample | PendingFrame]:
        """End of stream: close the open frame and release every waiting frame."""
        self._close()
        out: list[ImuSample | PendingFrame] = []
        self._release(out, final=True)
        return out

    def _seen(self, t: int) -> None:
        if self.first_t_ns is None or t < self.first_t_ns:
            self.first_t_ns = t
        if self.last_t_ns is None or t > self.last_t_ns:
            self.last_t_ns = t

    def _close(self) -> None:
        if self._open_t is None:
            return
        for cam in self.paired_images:
            if cam in self._open_images and cam not in self._open:  # the camera saw no tag
                self.counts["images_without_recorded_detections"] += 1
                self._open[cam] = TagDetectionsMessage(self._open_images[cam].t_ns, cam, ())
            elif cam in self._open and cam not in self._open_images:
                self.counts["detections_without_image"] += 1
        t = self._open_t
        ref = self._open.get(self.stamp_camera) if self.stamp_camera is not None else None
        if ref is not None:  # within the tolerance of the first stamp: the frames stay in order
            t = int(ref.t_ns)
        self._ready.append(PendingFrame(t, dict(self._open), dict(self._open_images)))
        if self.last_frame_t_ns is None or t > self.last_frame_t_ns:
            self.last_frame_t_ns = t
        self._open_t = None
        self._open.clear()  # in place: _join holds them
        self._open_images.clear()

    def _release(self, out: list[ImuSample | PendingFrame], final: bool) -> None:
        while self._ready:
            head = self._ready[0]
            if not (final or not self.wait_for_imu or (self._imu_t is not None and head.t_ns <= self._imu_t)):
                break
            out.append(self._ready.popleft())
