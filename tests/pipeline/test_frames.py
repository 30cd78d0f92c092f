"""Frame assembly: stereo grouping, IMU ordering, clock shift, ignored records."""

from __future__ import annotations

import numpy as np
import pytest

from tagvio.io.records import ImageMessage, ImuSample, TagDetection, TagDetectionsMessage
from tagvio.pipeline.frames import FrameAssembler, PendingFrame

MS = 1_000_000


def imu(t: int) -> ImuSample:
    return ImuSample(t, np.zeros(3), np.array([0.0, 0.0, 9.81]))


def tags(t: int, cam: str, n: int = 1) -> TagDetectionsMessage:
    dets = tuple(TagDetection("tag36h11", i, np.zeros((4, 2))) for i in range(n))
    return TagDetectionsMessage(t, cam, dets)


def image(t: int, cam: str) -> ImageMessage:
    return ImageMessage(t, cam, lambda: np.zeros((4, 4), np.uint8), source=f"{cam}/{t}.png")


def feed(asm: FrameAssembler, records: list) -> list:
    out: list = []
    for r in records:
        out += asm.push(r)
    return out + asm.flush()


def kinds(items: list) -> list:
    return [
        ("imu", i.t_ns) if isinstance(i, ImuSample) else ("frame", i.t_ns, tuple(sorted(i.records)))
        for i in items
    ]


def test_stereo_pair_with_equal_stamps_is_one_frame_fed_after_its_imu_sample() -> None:
    asm = FrameAssembler(["cam0", "cam1"], recorded_tags=["cam0", "cam1"])
    recs = [imu(0), imu(5 * MS), tags(5 * MS, "cam0"), tags(5 * MS, "cam1"), imu(10 * MS)]
    assert kinds(feed(asm, recs)) == [
        ("imu", 0),
        ("imu", 5 * MS),
        ("frame", 5 * MS, ("cam0", "cam1")),
        ("imu", 10 * MS),
    ]


def test_frame_waits_for_an_imu_sample_at_or_after_it() -> None:
    asm = FrameAssembler(["cam0"], recorded_tags=["cam0"])
    # camera at 7 ms, IMU at 5 and 10 ms: the frame is fed right after the 10 ms sample
    out = feed(asm, [imu(5 * MS), tags(7 * MS, "cam0"), imu(10 * MS), imu(15 * MS)])
    assert kinds(out) == [("imu", 5 * MS), ("imu", 10 * MS), ("frame", 7 * MS, ("cam0",)), ("imu", 15 * MS)]


def test_without_imu_frames_are_released_when_complete() -> None:
    asm = FrameAssembler(["cam0", "cam1"], recorded_tags=["cam0", "cam1"], wait_for_imu=False)
    first = asm.push(tags(0, "cam0"))
    assert first == []
    second = asm.push(tags(0, "cam1"))
    assert kinds(second) == [("frame", 0, ("cam0", "cam1"))]


def test_missing_camera_closes_on_the_next_later_record() -> None:
    asm = FrameAssembler(["cam0", "cam1"], recorded_tags=["cam0", "cam1"], tolerance_ns=MS)
    recs = [imu(0), tags(0, "cam0"), imu(5 * MS), tags(50 * MS, "cam0"), tags(50 * MS, "cam1")]
    out = feed(asm, recs)
    assert kinds(out) == [
        ("imu", 0),
        ("frame", 0, ("cam0",)),
        ("imu", 5 * MS),
        ("frame", 50 * MS, ("cam0", "cam1")),
    ]


def test_records_within_tolerance_join_and_take_the_first_stamp() -> None:
    asm = FrameAssembler(
        ["cam0", "cam1"], recorded_tags=["cam0", "cam1"], tolerance_ns=MS, wait_for_imu=False
    )
    out = feed(asm, [tags(100, "cam0"), tags(100 + MS // 2, "cam1"), tags(100 + 3 * MS, "cam0")])
    frames = [o for o in out if isinstance(o, PendingFrame)]
    assert [(f.t_ns, sorted(f.records)) for f in frames] == [
        (100, ["cam0", "cam1"]),
        (100 + 3 * MS, ["cam0"]),
    ]
    assert frames[0].records["cam1"].t_ns == 100 + MS // 2  # records keep their own stamps


def test_a_frame_takes_the_stamp_camera_s_stamp_where_it_has_one() -> None:
    """``stamp_camera`` (source.frame_time_camera, TagSLAM's first camera): a frame with that
    camera takes its stamp, a frame without it the earliest; an IMU run waits for a sample at or
    after the frame's time (cam1's here, 3 ms after the first record)."""
    asm = FrameAssembler(["cam0", "cam1"], recorded_tags=["cam0", "cam1"], tolerance_ns=5 * MS,
                         stamp_camera="cam1")
    recs = [imu(0), tags(10 * MS, "cam0"), tags(13 * MS, "cam1"), imu(12 * MS), imu(14 * MS),
            tags(50 * MS, "cam0"), imu(60 * MS)]
    assert kinds(feed(asm, recs)) == [
        ("imu", 0),
        ("imu", 12 * MS),
        ("imu", 14 * MS),
        ("frame", 13 * MS, ("cam0", "cam1")),
        ("imu", 60 * MS),
        ("frame", 50 * MS, ("cam0",)),
    ]
    assert asm.last_frame_t_ns == 50 * MS
    with pytest.raises(ValueError, match=r"^stamp_camera 'cam3' is not one of the cameras \['cam0'\]$"):
        FrameAssembler(["cam0"], stamp_camera="cam3")


def test_same_camera_twice_splits_frames_and_is_counted() -> None:
    asm = FrameAssembler(
        ["cam0", "cam1"], recorded_tags=["cam0", "cam1"], tolerance_ns=10 * MS, wait_for_imu=False
    )
    out = feed(asm, [tags(0, "cam0"), tags(2 * MS, "cam0")])
    assert kinds(out) == [("frame", 0, ("cam0",)), ("frame", 2 * MS, ("cam0",))]
    assert asm.counts["duplicate_camera_records"] == 1


def test_detection_source_per_camera_and_other_cameras_ignored() -> None:
    asm = FrameAssembler(["cam0", "cam1"], recorded_tags=["cam0"], wait_for_imu=False)
    out = feed(asm, [tags(0, "cam0"), image(0, "cam0"), tags(0, "cam1"), image(0, "cam1"), image(0, "cam2")])
    frames = [o for o in out if isinstance(o, PendingFrame)]
    assert len(frames) == 1
    assert isinstance(frames[0].records["cam0"], TagDetectionsMessage)
    assert isinstance(frames[0].records["cam1"], ImageMessage)
    assert asm.counts == {
        "ignored_images": 1,
        "ignored_tag_records": 1,
        "ignored_other_cameras": 1,
        "duplicate_camera_records": 0,
        "images_without_recorded_detections": 0,
        "detections_without_image": 0,
    }


def test_camera_timeshift_moves_frames_onto_the_imu_clock() -> None:
    asm = FrameAssembler(["cam0"], recorded_tags=["cam0"], timeshift_ns={"cam0": 3 * MS})
    out = feed(asm, [imu(0), tags(0, "cam0"), imu(5 * MS)])
    assert kinds(out) == [("imu", 0), ("imu", 5 * MS), ("frame", 3 * MS, ("cam0",))]
    frame = out[2]
    assert frame.records["cam0"].t_ns == 3 * MS


def test_end_of_stream_releases_frames_beyond_the_imu() -> None:
    asm = FrameAssembler(["cam0"], recorded_tags=["cam0"])
    out = feed(asm, [imu(0), tags(10 * MS, "cam0"), tags(60 * MS, "cam0")])
    assert kinds(out) == [("imu", 0), ("frame", 10 * MS, ("cam0",)), ("frame", 60 * MS, ("cam0",))]
    assert (asm.first_t_ns, asm.last_t_ns) == (0, 60 * MS)


def test_images_give_the_frame_times_of_cameras_with_recorded_detections() -> None:
    asm = FrameAssembler(
        ["cam0", "cam1"], recorded_tags=["cam0", "cam1"], image_clock=["cam0", "cam1"], wait_for_imu=False
    )
    # t=0: both cameras have detections; t=50 ms: only cam0; t=100 ms: none (the rows are absent)
    recs = [
        tags(0, "cam0"),
        tags(0, "cam1"),
        image(0, "cam0"),
        image(0, "cam1"),
        tags(50 * MS, "cam0"),
        image(50 * MS, "cam0"),
        image(50 * MS, "cam1"),
        image(100 * MS, "cam0"),
        image(100 * MS, "cam1"),
    ]
    frames = [o for o in feed(asm, recs) if isinstance(o, PendingFrame)]
    assert [(f.t_ns, sorted(f.records)) for f in frames] == [
        (0, ["cam0", "cam1"]),
        (50 * MS, ["cam0", "cam1"]),
        (100 * MS, ["cam0", "cam1"]),
    ]
    assert [len(frames[1].records[c].detections) for c in ("cam0", "cam1")] == [1, 0]
    assert all(isinstance(r, TagDetectionsMessage) and not r.detections for r in frames[2].records.values())
    assert asm.counts["images_without_recorded_detections"] == 3 and asm.counts["ignored_images"] == 0


def test_camera_timeshift_restamps_images_too() -> None:
    asm = FrameAssembler(["cam0"], timeshift_ns={"cam0": -2 * MS}, wait_for_imu=False)
    (frame,) = feed(asm, [image(10 * MS, "cam0")])
    rec = frame.records["cam0"]
    assert frame.t_ns == rec.t_ns == 8 * MS
    assert isinstance(rec, ImageMessage) and rec.image().shape == (4, 4) and rec.source == "cam0/10000000.png"


def test_images_beside_recorded_detections_join_their_frames() -> None:
    """Visual odometry with recorded tags: each image joins the frame of its stamp (either order,
    within the tolerance), an image without a detection row gets an empty one, a row without an
    image keeps its frame (tags only), and the IMU still orders the frames."""
    asm = FrameAssembler(["cam0", "cam1"], recorded_tags=["cam0"], paired_images=["cam0"])
    recs = [
        imu(0),
        tags(0, "cam0"), image(0, "cam0"), image(0, "cam1"),  # tags first
        imu(5 * MS),
        image(50 * MS, "cam0"), tags(50 * MS, "cam0"), image(50 * MS + MS // 2, "cam1"),  # image first
        imu(55 * MS),
        image(100 * MS, "cam0"), image(100 * MS, "cam1"),  # cam0 saw no tag
        imu(105 * MS),
        tags(150 * MS, "cam0"), image(150 * MS, "cam1"),  # cam0's image is missing
        imu(155 * MS),
    ]
    out = feed(asm, recs)
    frames = [o for o in out if isinstance(o, PendingFrame)]
    assert [(f.t_ns, sorted(f.records), sorted(f.images)) for f in frames] == [
        (0, ["cam0", "cam1"], ["cam0"]),
        (50 * MS, ["cam0", "cam1"], ["cam0"]),
        (100 * MS, ["cam0", "cam1"], ["cam0"]),
        (150 * MS, ["cam0", "cam1"], []),
    ]
    assert isinstance(frames[0].records["cam0"], TagDetectionsMessage)
    assert isinstance(frames[0].records["cam1"], ImageMessage)
    assert [len(f.records["cam0"].detections) for f in frames] == [1, 1, 0, 1]  # type: ignore[union-attr]
    assert frames[2].records["cam0"].t_ns == 100 * MS
    assert asm.counts["images_without_recorded_detections"] == 1
    assert asm.counts["detections_without_image"] == 1
    assert asm.counts["ignored_images"] == 0 and asm.counts["duplicate_camera_records"] == 0
    # every frame after the IMU sample at or after it
    assert kinds(out)[:4] == [("imu", 0), ("frame", 0, ("cam0", "cam1")), ("imu", 5 * MS), ("imu", 55 * MS)]


def test_paired_images_follow_the_camera_timeshift() -> None:
    asm = FrameAssembler(["cam0"], recorded_tags=["cam0"], paired_images=["cam0"],
                         timeshift_ns={"cam0": -2 * MS}, wait_for_imu=False)
    (frame,) = feed(asm, [tags(10 * MS, "cam0"), image(10 * MS, "cam0")])
    assert frame.t_ns == frame.images["cam0"].t_ns == frame.records["cam0"].t_ns == 8 * MS
    assert frame.images["cam0"].source == "cam0/10000000.png"
