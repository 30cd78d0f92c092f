"""estimator.tag_sizes_m: per-id sizes of tags estimated online (TagSLAM's per-tag sizes)."""

from __future__ import annotations

import numpy as np
import pytest

from tagvio.errors import ConfigError
from tagvio.estimator.config import EstimatorConfig
from tagvio.estimator.statics import StaticRegistry
from tagvio.geometry.camera import PinholeCamera
from tagvio.io.calibration import CameraCalibration, SensorRig
from tagvio.io.tagmap import TagMap, TagSpec


def _rig() -> SensorRig:
    cam = PinholeCamera(640, 480, 500.0, 500.0, 320.0, 240.0)
    return SensorRig(None, (CameraCalibration("cam0", cam, np.eye(4)),))


def test_sizes_by_id_then_the_default_then_the_map() -> None:
    cfg = EstimatorConfig.from_dict({"tag_size_m": 0.16, "tag_sizes_m": {100: 0.1, 7: 0.05}})
    assert cfg.tag_sizes_m == {100: 0.1, 7: 0.05}
    tag_map = TagMap((TagSpec("tag36h11", 7, 0.2, np.eye(4)),))
    reg = StaticRegistry(_rig(), tag_map, cfg)
    assert reg.tag_size(("tag36h11", 100)) == 0.1  # estimated tag with a size of its own
    assert reg.tag_size(("tag25h9", 100)) == 0.1  # by id, any family
    assert reg.tag_size(("tag36h11", 101)) == 0.16  # the default
    assert reg.tag_size(("tag36h11", 7)) == 0.2  # a map tag keeps the map's size
    assert EstimatorConfig.from_dict(cfg.to_dict()) == cfg


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ({-1: 0.1}, "estimator.tag_sizes_m: key -1 must be a tag id (an integer >= 0)"),
        ({3: 0.0}, "estimator.tag_sizes_m: tag 3 must have a positive size (m), got 0.0"),
        ([0.1], "estimator.tag_sizes_m must map tag ids to sizes (m), e.g. {7: 0.1}, got (0.1,)"),
    ],
)
def test_bad_sizes_are_named(value: object, message: str) -> None:
    with pytest.raises(ConfigError) as e:
        EstimatorConfig.from_dict({"tag_sizes_m": value}, source="run.yaml")
    assert str(e.value) == f"run.yaml: {message}"
