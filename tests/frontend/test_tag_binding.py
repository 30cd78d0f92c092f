"""The direct read of the C detections gives what pyapriltags' own ``detect`` gives, bit for bit."""

from __future__ import annotations

import numpy as np
import pyapriltags

from tagvio.frontend.tag_binding import RawDetector, make_raw_detector
from tagvio.frontend.tags import TagDetector


def test_raw_detections_equal_the_bindings() -> None:
    from tagvio.sim import generate, load_scenario

    rec = generate(load_scenario("default"), seed=0, duration_s=0.1)
    det = TagDetector(families=("tag25h9", "tag36h11"), quad_decimate=2.0)
    raw = det._detector
    assert isinstance(raw, RawDetector)
    img = rec.render("cam0", int(rec.frame_times_ns["cam0"][0]))
    got, want = raw.detect(img), raw._det.detect(img)
    assert len(got) == len(want) > 20
    for a, b in zip(got, want):
        assert (a.tag_family, a.tag_id, a.hamming, a.decision_margin) == (
            b.tag_family, b.tag_id, b.hamming, b.decision_margin)
        assert a.corners.dtype == np.float64 and np.array_equal(a.corners, b.corners)
        assert a.corners.flags.owndata  # a copy: the C memory is freed after the call
    assert raw.detect(np.full((60, 80), 128, np.uint8)) == []
    assert raw.tag_detector_ptr is raw._det.tag_detector_ptr


def test_falls_back_to_the_bindings_detect_without_its_declarations() -> None:
    class Other:  # a binding without pyapriltags' private helpers
        libc = None

    other = Other()
    assert make_raw_detector(other) is other
    real = pyapriltags.Detector(families="tag36h11")
    assert isinstance(make_raw_detector(real), RawDetector)
