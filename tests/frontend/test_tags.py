"""TagDetector: pixel convention (-0.5 px), corner order, rejection filters, real photos."""

from __future__ import annotations

import re
import threading
from pathlib import Path

import cv2
import numpy as np
import pytest
from frontend_synth import load_tag_bitmap, render_tag, tag_homography, true_corners

from conftest import shared_dataset
from tagvio.errors import ConfigError, DatasetError
from tagvio.frontend.tags import TagDetector, quad_degeneracy
from tagvio.io.records import TagDetectionsMessage


@pytest.fixture(scope="module")
def detector() -> TagDetector:
    return TagDetector()


@pytest.fixture(scope="module")
def bitmap7() -> np.ndarray:
    return load_tag_bitmap(shared_dataset("apriltag_tag_bitmaps"), "tag36h11", 7)


# (angle in the image [rad], projective tilt, black-square size [px], centre)
POSES = [
    (0.0, 0.0, 80.0, (150.3, 121.7)),
    (0.3, 0.0, 64.0, (101.0, 99.5)),
    (2.0, 0.3, 60.0, (170.25, 110.8)),
    (-1.2, 0.5, 110.0, (160.0, 120.0)),
    (np.pi, 0.0, 40.0, (80.6, 60.4)),
]


@pytest.mark.parametrize(("angle", "tilt", "size", "centre"), POSES)
def test_rendered_tag_corners_within_0p1_px_in_conventions_order(
    detector: TagDetector,
    bitmap7: np.ndarray,
    angle: float,
    tilt: float,
    size: float,
    centre: tuple[float, float],
) -> None:
    H = tag_homography(10, centre, size, angle, tilt)
    img = render_tag(bitmap7, H, (240, 320))
    msg = detector.detect(img, 123, "cam0")
    assert isinstance(msg, TagDetectionsMessage)
    assert (msg.t_ns, msg.camera) == (123, "cam0")
    assert [(d.family, d.tag_id) for d in msg.detections] == [("tag36h11", 7)]
    got = msg.detections[0].corners
    want = true_corners(H, 10)  # bottom-left, bottom-right, top-right, top-left of the upright tag
    assert got.shape == (4, 2)
    np.testing.assert_array_less(np.abs(got - want), 0.1)
    # the library's own convention is 0.5 px off: without the shift the test above would fail
    assert np.all(np.abs(got + 0.5 - want).max(axis=1) > 0.4)


def test_upright_tag_order_is_bottom_left_first(detector: TagDetector, bitmap7: np.ndarray) -> None:
    H = tag_homography(10, (120.0, 100.0), 80.0, 0.0)
    c = detector.detect(render_tag(bitmap7, H, (200, 240)), 0, "cam0").detections[0].corners
    # image y points down: bottom-left has the largest v and smallest u
    np.testing.assert_allclose(c, [[80, 140], [160, 140], [160, 60], [80, 60]], atol=0.1)


def test_quad_decimate_two_still_subpixel(bitmap7: np.ndarray) -> None:
    det = TagDetector(quad_decimate=2.0)
    H = tag_homography(10, (150.3, 121.7), 90.0, 0.4, 0.2)
    msg = det.detect(render_tag(bitmap7, H, (240, 320)), 0, "cam0")
    assert len(msg.detections) == 1
    np.testing.assert_array_less(np.abs(msg.detections[0].corners - true_corners(H, 10)), 0.1)


def test_decode_sharpening_reaches_the_c_detector() -> None:
    det = TagDetector(decode_sharpening=0.25)
    assert det._detector.tag_detector_ptr.contents.decode_sharpening == pytest.approx(0.25)


def test_blank_black_saturated_images_report_status(detector: TagDetector) -> None:
    for value in (0, 255, 128):
        rep = detector.detect_with_report(np.full((480, 752), value, np.uint8), 5, "cam1")
        assert rep.status == "blank_image"
        assert rep.message.detections == ()
    noise = np.random.default_rng(0).integers(0, 256, (120, 160), dtype=np.uint8)
    assert detector.detect_with_report(noise, 0, "cam0").status in ("no_tags", "all_rejected")


def test_bad_image_input_raises_dataset_error(detector: TagDetector) -> None:
    with pytest.raises(DatasetError, match=r"camera 'cam0' at t_ns=7 has shape \(4, 4, 3\)"):
        detector.detect(np.zeros((4, 4, 3), np.uint8), 7, "cam0")
    with pytest.raises(DatasetError, match="dtype uint16"):
        detector.detect(np.zeros((4, 4), np.uint16), 7, "cam0")


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"families": ("tag99h1",)}, "unknown tag family 'tag99h1'"),
        ({"families": ()}, "families is empty"),
        ({"quad_decimate": 0.5}, "quad_decimate must be >= 1.0"),
        ({"max_hamming": 3}, "max_hamming must be 0, 1 or 2"),
        ({"duplicates": "first"}, "duplicates must be"),
    ],
)
def test_bad_configuration_raises_config_error(kwargs: dict[str, object], message: str) -> None:
    with pytest.raises(ConfigError, match=re.escape(message)):
        TagDetector(**kwargs)  # type: ignore[arg-type]


def test_quad_degeneracy_reasons() -> None:
    square = np.array([[0.0, 10.0], [10.0, 10.0], [10.0, 0.0], [0.0, 0.0]])
    assert quad_degeneracy(square, 64.0, 0.1) is None
    assert "area" in str(quad_degeneracy(square * 0.5, 64.0, 0.1))
    collinear = np.array([[0.0, 0.0], [10.0, -0.1], [20.0, 0.0], [10.0, 10.0]])
    assert "collinear" in str(quad_degeneracy(collinear, 1.0, 0.1))
    dart = np.array([[0.0, 0.0], [10.0, 0.0], [3.0, 3.0], [0.0, 10.0]])
    assert "non-convex" in str(quad_degeneracy(dart, 1.0, 0.1))
    nan = square.copy()
    nan[1, 0] = np.nan
    assert quad_degeneracy(nan, 1.0, 0.1) == "non-finite corners"


def test_quad_degeneracy_on_random_quadrilaterals() -> None:
    """Convex quads pass in either winding; swapping two neighbouring corners (a bow tie) and
    pulling one corner inside the triangle of the others (a dart) fail; exact messages."""
    rng = np.random.default_rng(3)
    for _ in range(200):
        c = rng.uniform(50, 600, 2)
        ang = np.sort(rng.uniform(0, 2 * np.pi, 4))
        if np.min(np.diff(np.r_[ang, ang[0] + 2 * np.pi])) < 0.5:  # keep every angle well open
            continue
        q = c + rng.uniform(20, 60) * np.c_[np.cos(ang), np.sin(ang)]
        assert quad_degeneracy(q, 64.0, 0.1) is None and quad_degeneracy(q[::-1], 64.0, 0.1) is None
        bow = q[[1, 0, 2, 3]]
        assert quad_degeneracy(bow, 0.0, 0.0) == "non-convex or self-intersecting quadrilateral"
        dart = q.copy()
        dart[2] = (q[0] + q[1] + q[3]) / 3  # the centroid of the other three: a reflex angle
        assert quad_degeneracy(dart, 1.0, 0.0) == "non-convex or self-intersecting quadrilateral"
    tiny = np.array([[0.0, 0.0], [0.5, 0.0], [0.5, 0.5], [0.0, 0.5]])
    assert quad_degeneracy(tiny, 0.0, 0.1) == "edge of 0.50 px"
    square = np.array([[0.0, 10.0], [10.0, 10.0], [10.0, 0.0], [0.0, 0.0]])
    assert quad_degeneracy(square, 150.0, 0.1) == "area 100.0 px^2 < 150.0"
    assert quad_degeneracy(np.where(square == 0.0, np.inf, square), 1.0, 0.1) == "non-finite corners"
    assert quad_degeneracy(square[:3], 1.0, 0.1) == "non-finite corners"


def test_min_area_and_margin_filters_count_by_reason(bitmap7: np.ndarray) -> None:
    img = render_tag(bitmap7, tag_homography(10, (60.0, 60.0), 40.0, 0.2), (120, 120))
    det = TagDetector(min_area_px2=40.0**2 * 1.5)
    rep = det.detect_with_report(img, 0, "cam0")
    assert rep.message.detections == () and rep.rejected["degenerate"] == 1 and rep.status == "all_rejected"
    det = TagDetector(min_decision_margin=1e6)
    rep = det.detect_with_report(img, 0, "cam0")
    assert rep.rejected["decision_margin"] == 1
    assert det.counts["rejected_decision_margin"] == 1 and det.counts["frames"] == 1


def test_duplicate_policy(bitmap7: np.ndarray) -> None:
    img = render_tag(bitmap7, tag_homography(10, (60.0, 60.0), 60.0, 0.0), (120, 260))
    img = np.minimum(img, render_tag(bitmap7, tag_homography(10, (190.0, 60.0), 60.0, 0.0), (120, 260)))
    assert len(TagDetector(duplicates="keep_all").detect(img, 0, "c").detections) == 2
    assert len(TagDetector(duplicates="keep_best").detect(img, 0, "c").detections) == 1
    rep = TagDetector().detect_with_report(img, 0, "c")
    assert rep.message.detections == () and rep.rejected["duplicate"] == 2


def test_one_detector_shared_by_threads_gives_identical_results(
    detector: TagDetector, bitmap7: np.ndarray
) -> None:
    H = tag_homography(10, (150.3, 121.7), 80.0, 0.7, 0.1)
    img = render_tag(bitmap7, H, (240, 320))
    ref = detector.detect(img, 0, "cam0").detections[0].corners
    out: list[np.ndarray] = []

    def work() -> None:
        for _ in range(5):
            out.append(detector.detect(img, 0, "cam0").detections[0].corners)

    threads = [threading.Thread(target=work) for _ in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(out) == 15 and all(np.array_equal(c, ref) for c in out)


def _read_reference(txt: Path) -> list[tuple[int, np.ndarray]]:
    rows = []
    for line in txt.read_text().splitlines():
        nums = [float(x) for x in re.findall(r"-?\d+(?:\.\d+)?", line)]
        rows.append((int(nums[0]), np.array(nums[1:9]).reshape(4, 2)))
    return rows


def test_real_photos_match_apriltag_reference_corners() -> None:
    folder = shared_dataset("apriltag_reference_detections")
    # the reference's settings (AprilTag's test/test_detection.c): full resolution, no edge
    # refinement, the library's hamming limit; its corners are in the library's convention (+0.5)
    det = TagDetector(refine_edges=False, max_hamming=2, min_decision_margin=0.0, duplicates="keep_all")
    errs: list[float] = []
    for txt in sorted(folder.glob("*.txt")):
        ref = _read_reference(txt)
        img = cv2.imread(str(txt.with_suffix(".jpg")), cv2.IMREAD_GRAYSCALE)
        msg = det.detect(img, 0, "cam0")
        assert len(msg.detections) == len(ref), txt.name
        for tag_id, want in ref:
            errs.append(
                min(np.abs(d.corners + 0.5 - want).max() for d in msg.detections if d.tag_id == tag_id)
            )
    # OpenCV's JPEG decoder differs slightly from the library's (pjpeg): a few grey levels move
    # one weak (hamming 2) tag's corners by ~0.14 px; all others agree to within 0.05 px.
    e = np.array(errs)
    assert e.size == 47
    assert np.median(e) < 0.005 and np.mean(e < 0.1) >= 0.95 and e.max() < 0.2, np.round(e, 3)


def test_duckietown_rotation_images_keep_corner_order() -> None:
    folder = shared_dataset("apriltag_dt_test_images")
    det = TagDetector()
    for angle in range(-70, 80, 10):
        img = cv2.imread(str(folder / f"test_image_rotation_{angle}.png"), cv2.IMREAD_GRAYSCALE)
        msg = det.detect(img, 0, "cam0")
        assert [d.tag_id for d in msg.detections] == [76], angle
        c = msg.detections[0].corners
        up = (c[2] + c[3]) / 2 - (c[0] + c[1]) / 2  # bottom edge -> top edge: the tag's +y
        tilt_deg = np.degrees(np.arctan2(up[0], -up[1]))  # 0 when the tag's +y is image-up
        assert abs(tilt_deg) < 5.0, (angle, tilt_deg)


def test_duckietown_multiple_tags() -> None:
    folder = shared_dataset("apriltag_dt_test_images")
    det = TagDetector()
    img = cv2.imread(str(folder / "test_image_multiple_01.png"), cv2.IMREAD_GRAYSCALE)
    assert [d.tag_id for d in det.detect(img, 0, "cam0").detections] == [22, 24, 58, 85, 144, 198]


class _FakeRaw:
    """Stands in for pyapriltags' C detector: returns prepared raw detections."""

    def __init__(self, dets: list[object]) -> None:
        self.dets = dets

    def detect(self, img: np.ndarray) -> list[object]:
        return self.dets


def test_nan_hamming_and_degenerate_raw_detections_are_rejected_by_reason() -> None:
    from collections import namedtuple

    Raw = namedtuple("Raw", "tag_family tag_id hamming decision_margin corners")
    good = np.array([[10.5, 60.5], [60.5, 60.5], [60.5, 10.5], [10.5, 10.5]])  # library convention
    nan = good.copy()
    nan[2, 1] = np.nan
    collinear = np.array([[10.5, 10.5], [30.5, 10.6], [50.5, 10.5], [30.5, 10.4]])
    det = TagDetector(max_hamming=0, min_decision_margin=20.0)
    det._detector = _FakeRaw(
        [
            Raw(b"tag36h11", 1, 0, 50.0, good),
            Raw(b"tag36h11", 2, 0, 50.0, nan),
            Raw(b"tag36h11", 3, 1, 50.0, good + 100.0),
            Raw(b"tag36h11", 4, 0, 5.0, good + 200.0),
            Raw(b"tag36h11", 5, 0, 50.0, collinear),
        ]
    )
    rep = det.detect_with_report(textured_image_small(), 9, "cam0")
    assert [d.tag_id for d in rep.message.detections] == [1]
    np.testing.assert_array_equal(rep.message.detections[0].corners, good - 0.5)
    assert dict(rep.rejected) == {
        "nan_corners": 1,
        "hamming": 1,
        "decision_margin": 1,
        "degenerate": 1,
        "duplicate": 0,
    }
    assert rep.decision_margins == (50.0,) and rep.hammings == (0,)
    with pytest.raises(ValueError, match="read-only"):
        rep.message.detections[0].corners[0, 0] = 0.0


def textured_image_small() -> np.ndarray:
    return np.random.default_rng(0).integers(0, 256, (80, 80), dtype=np.uint8)
