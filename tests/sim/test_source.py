"""A Recording as an in-memory Source: the same stream as the dataset written from it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tagvio.errors import DatasetError
from tagvio.io.euroc import EurocDataset
from tagvio.io.records import GroundTruthState, ImageMessage, ImuSample, TagDetectionsMessage
from tagvio.io.source import Source
from tagvio.sim import generate, load_scenario, recording_source, write_recording


def _signature(records) -> list[tuple[str, int, str]]:  # type: ignore[no-untyped-def]
    return [(type(r).__name__, r.t_ns, getattr(r, "camera", "")) for r in records]


def test_stream_matches_the_written_dataset(tmp_path: Path) -> None:
    rec = generate(load_scenario("stereo"), seed=2, duration_s=0.3)
    src = recording_source(rec)
    assert isinstance(src, Source)
    assert src.camera_names == ("cam0", "cam1") and src.rig is rec.rig and src.tag_map is rec.tag_map
    ds = EurocDataset.open(write_recording(rec, tmp_path / "ds"))
    mem = list(src.stream())
    disk = list(ds.stream())
    # Same records in the same order.
    assert _signature(mem) == _signature(disk)
    imgs = [r for r in mem if isinstance(r, ImageMessage)]
    disk_imgs = [r for r in disk if isinstance(r, ImageMessage)]
    np.testing.assert_array_equal(imgs[3].image(), disk_imgs[3].image())
    kinds = [type(r) for r in src.stream(cameras=["cam1"], images=False, ground_truth=True)]
    assert ImageMessage not in kinds and GroundTruthState in kinds and ImuSample in kinds
    assert TagDetectionsMessage not in {type(r) for r in recording_source(rec, tag_detections=False).stream()}
    with pytest.raises(DatasetError, match="no cameras \\['cam7'\\]"):
        list(src.stream(cameras=["cam7"]))
