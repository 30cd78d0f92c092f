"""The measurement stage of the run: from the recording's records to the estimator's input.

:func:`measurement_stream` is the producer side of the run: it reads the source, assembles
frames (:class:`~tagvio.pipeline.frames.FrameAssembler`) and measures them
(:class:`FrameFrontend`), yielding immutable items (IMU samples and :class:`MeasuredFrame`) in
the order the estimator must take them. The run loop consumes them. The visual odometry work adds
feature matching to the frontend and can run this producer in its own thread, handing the same
immutable items to the tracking loop through a queue.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from tagvio.errors import TagvioError
from tagvio.estimator.types import FrameMeasurements
from tagvio.io.records import ImageMessage, ImuSample, TagDetectionsMessage
from tagvio.pipeline.families import FamilyRule
from tagvio.pipeline.frames import FrameAssembler, PendingFrame
from tagvio.pipeline.setup import RunSetup

__all__ = ["FrameFrontend", "MeasuredFrame", "measurement_stream", "threaded"]


@dataclass(frozen=True)
class MeasuredFrame:
    """One frame's measurements and the frontend time (ms) it took to make them."""

    measurements: FrameMeasurements
    frontend_ms: float


class FrameFrontend:
    """Turns a pending frame into :class:`FrameMeasurements`: recorded detections as they are,
    images decoded and detected (one detector, created only when a camera needs it).

    ``counts``: ``images_unreadable`` (an image that cannot be decoded: skipped, the frame goes on
    without that camera); ``errors`` the first 20 such messages. :meth:`measure` returns the
    measurements and the time it took (ms): image decoding plus tag detection.
    """

    def __init__(self, setup: RunSetup) -> None:
        self.counts: dict[str, int] = {"images_unreadable": 0, "tag_ids_out_of_range": 0}
        # the cameras whose tags are detected in their images (the others' are recorded)
        self.detect_cameras = frozenset(c for c, v in setup.detections.items() if v == "images")
        self._families = setup.families
        self._frontend_config = setup.config.frontend
        self._detector_obj: Any = None
        self.errors: list[str] = []
        #: the family rule for recorded detections (pipeline.families), with its counts
        self.family_rule = FamilyRule(setup.tag_map, setup.config.frontend.families, setup.config.origin,
                                      setup.recorded_families)
        self._where = {c: f"{setup.path}: recorded tag detections of {c}" for c in setup.cameras}

    @property
    def _detector(self) -> Any:
        """The AprilTag detector (created on first use: where frames are measured, which is
        another process for :class:`~tagvio.pipeline.vo_process.ProcessVoFrontend`), or None
        when no camera's tags are detected in its images."""
        if self._detector_obj is None and self.detect_cameras:
            from tagvio.frontend.tags import TagDetector

            self._detector_obj = TagDetector(**self._frontend_config.detector_kwargs(self._families))
        return self._detector_obj

    def close(self) -> None:
        """Release what the frontend holds (a matching process); nothing here. Idempotent."""

    #: whether every frame's images are needed (the visual odometry frontend), not just for tags
    needs_images = False

    def add_imu(self, sample: ImuSample) -> None:
        """Hook for frontends that predict with the IMU (visual odometry); nothing here."""

    def detector_counts(self) -> dict[str, int]:
        """The tag detector's counts (frames, kept, rejections), and the family rule's
        (``detections:<family>``, ``map_detections``; :mod:`tagvio.pipeline.families`)."""
        det = self._detector
        out = dict(det.counts) if det is not None else {}
        out.update({k: v for k, v in self.family_rule.counts.items() if k != "tag_ids_out_of_range"})
        return out

    def resolve_families(self, tags: dict[str, TagDetectionsMessage]) -> None:
        """Recorded detections (in place, by camera) with their families resolved by the run's
        family rule; detections of ids a family does not have are dropped and counted."""
        for cam, msg in tags.items():
            tags[cam] = self.family_rule.apply(msg, self._where.get(cam, cam))
        self.counts["tag_ids_out_of_range"] = self.family_rule.counts["tag_ids_out_of_range"]

    def process_cpu_s(self) -> float | None:
        """CPU time (s) of a process of the frontend's own since the run started; None here (the
        frontend runs in the run's process)."""
        return None

    def measure(self, frame: PendingFrame) -> tuple[FrameMeasurements, float]:
        t0 = time.perf_counter()
        tags, images = decode_frame(frame, self.counts, self.errors)
        self.resolve_families(tags)
        for cam, image in images.items():
            if cam in self.detect_cameras:
                tags[cam] = self._detector.detect(image, frame.t_ns, cam)
        self.family_rule.count(tags.values())
        return FrameMeasurements(t_ns=frame.t_ns, tags=tags), (time.perf_counter() - t0) * 1e3


def measurement_stream(setup: RunSetup, assembler: FrameAssembler,
                       frontend: FrameFrontend) -> Iterator[ImuSample | MeasuredFrame]:
    """IMU samples and measured frames of ``setup``'s source, in the order to feed them."""
    needs_images = (frontend.needs_images or any(v == "images" for v in setup.detections.values())
                    or bool(setup.image_clock))
    needs_tags = any(v == "file" for v in setup.detections.values())
    records = setup.source.stream(cameras=list(setup.cameras), images=needs_images, tags=needs_tags,
                                  ground_truth=False)

    def measured(items: list[ImuSample | PendingFrame]) -> Iterator[ImuSample | MeasuredFrame]:
        for item in items:
            if isinstance(item, ImuSample):
                frontend.add_imu(item)
                yield item
            else:
                fm, ms = frontend.measure(item)
                yield MeasuredFrame(fm, ms)

    for record in records:
        yield from measured(assembler.push(record))
    yield from measured(assembler.flush())


class _End:
    pass


@dataclass(frozen=True)
class _Failed:
    exc: BaseException


def threaded(items: Iterator[ImuSample | MeasuredFrame], maxsize: int = 16,
             name: str = "tagvio-frontend") -> Iterator[ImuSample | MeasuredFrame]:
    """Run the producer ``items`` in its own thread, handing its items over a bounded queue.

    The consumer sees exactly the same items in the same order as without the thread (the run's
    results do not change); only the producer's work (image decoding, tag detection: C code that
    releases the GIL) overlaps with the consumer's. An exception in the producer is re-raised in
    the consumer; when the consumer stops early (an exception, Ctrl-C), the producer is told to
    stop and joined.
    """
    q: queue.Queue[ImuSample | MeasuredFrame | _End | _Failed] = queue.Queue(maxsize)
    stop = threading.Event()

    def put(item: ImuSample | MeasuredFrame | _End | _Failed) -> bool:
        while not stop.is_set():
            try:
                q.put(item, timeout=0.05)
                return True
            except queue.Full:
                continue
        return False

    def produce() -> None:
        try:
            for item in items:
                if not put(item):
                    return
            put(_End())
        except BaseException as exc:  # handed to the consumer, which re-raises it
            put(_Failed(exc))

    worker = threading.Thread(target=produce, name=name, daemon=True)
    worker.start()
    try:
        while True:
            got = q.get()
            if isinstance(got, _End):
                return
            if isinstance(got, _Failed):
                raise got.exc
            yield got
    finally:
        stop.set()
        worker.join(timeout=10.0)


def decode_frame(
    frame: PendingFrame, counts: dict[str, int], errors: list[str]
) -> tuple[dict[str, TagDetectionsMessage], dict[str, NDArray[np.uint8]]]:
    """A frame's recorded tag detections and decoded images (also those beside recorded
    detections, :attr:`PendingFrame.images`), by camera. An image that cannot be
    decoded is counted (``images_unreadable``) and its message kept in ``errors`` (at most 20)."""
    tags: dict[str, TagDetectionsMessage] = {}
    images: dict[str, NDArray[np.uint8]] = {}
    for cam, rec in [*frame.records.items(), *frame.images.items()]:
        if isinstance(rec, TagDetectionsMessage):
            tags[cam] = rec
            continue
        assert isinstance(rec, ImageMessage)
        try:
            images[cam] = rec.image()
        except (TagvioError, OSError, ValueError) as exc:
            counts["images_unreadable"] = counts.get("images_unreadable", 0) + 1
            if len(errors) < 20:
                errors.append(f"{rec.source or cam}: {exc}")
    return tags, images
