"""frontend.tag_detector: the same options and defaults as TagDetector's keyword arguments."""

from __future__ import annotations

import dataclasses
import inspect

from tagvio.frontend.tag_config import TagDetectorConfig
from tagvio.frontend.tags import TagDetector


def test_the_section_has_every_detector_option_with_its_default() -> None:
    params = inspect.signature(TagDetector.__init__).parameters
    own = {"self", "families", "quad_decimate", "roi"}  # keys of their own in the run configuration
    assert {f.name for f in dataclasses.fields(TagDetectorConfig)} == set(params) - own
    for f in dataclasses.fields(TagDetectorConfig):
        assert f.default == params[f.name].default, f.name


def test_the_options_reach_the_detector() -> None:
    cfg = TagDetectorConfig(min_area_px2=100.0, max_hamming=1, duplicates="keep_best", decode_sharpening=0.5)
    det = TagDetector(**cfg.kwargs())
    got = (det.min_area_px2, det.max_hamming, det.duplicates, det.decode_sharpening)
    assert got == (100.0, 1, "keep_best", 0.5)
