"""open_source: EuRoC folders and bags behind one Source protocol."""

from __future__ import annotations

from itertools import islice
from pathlib import Path

import numpy as np
import pytest

from tagvio.errors import DatasetError
from tagvio.io.bag import BagSource, BagWriter
from tagvio.io.records import ImageMessage, ImuData, ImuSample, TagDetectionsMessage
from tagvio.io.source import Source, open_source, source_kind

T0 = 1_403_715_273_262_142_976


def tiny_bag(path: Path, fmt: str) -> None:
    with BagWriter(path, fmt) as w:
        t = T0 + np.arange(20, dtype=np.int64) * 5_000_000
        w.write_imu(ImuData(t, np.zeros((20, 3)), np.ones((20, 3))))
        w.add_image("cam0", T0, np.full((4, 5), 9, np.uint8))


@pytest.mark.parametrize("fmt", ["rosbag1", "rosbag2", "mcap"])
def test_open_source_recognizes_bags(tmp_path: Path, fmt: str) -> None:
    path = tmp_path / ("r.bag" if fmt == "rosbag1" else "r")
    tiny_bag(path, fmt)
    src = open_source(path, time_source="receive")
    assert isinstance(src, BagSource) and isinstance(src, Source)
    assert source_kind(path) == fmt if fmt == "rosbag1" else source_kind(path) == "rosbag2"
    assert len(src.imu()) == 20 and src.camera_names == ("cam0",)
    if fmt != "rosbag1":  # the bare storage file inside the folder reads too
        storage = next(p for p in path.iterdir() if p.suffix in (".db3", ".mcap"))
        assert source_kind(storage) == {"rosbag2": "db3", "mcap": "mcap"}[fmt]
        assert len(open_source(storage).imu()) == 20


def test_open_source_errors(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match=r"nope: no such file or folder; expected an EuRoC/ASL folder"):
        open_source(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match=r"empty: not a recording tagvio reads; expected .*\.db3/\.mcap"):
        open_source(tmp_path / "empty")
    (tmp_path / "data.csv").write_text("1,2\n")
    with pytest.raises(DatasetError, match=r"data\.csv: not a recording"):
        open_source(tmp_path / "data.csv")
    tiny_bag(tmp_path / "x.bag", "rosbag1")
    with pytest.raises(DatasetError, match=r"option\(s\) \['bogus'\] not accepted for a bag"):
        open_source(tmp_path / "x.bag", bogus=1)


def test_euroc_folder_and_its_bag_stream_the_same(tmp_path: Path, euroc_micro: Path) -> None:
    """The real EuRoC clip opened as a folder, written as a ROS 1 bag, and read back identically."""
    ds = open_source(euroc_micro)
    assert source_kind(euroc_micro) == "euroc" and isinstance(ds, Source)
    imu = ds.imu()
    assert len(imu) == 29_120
    bag = tmp_path / "v1_01.bag"
    with BagWriter(bag, "rosbag1") as w:
        assert ds.rig is not None
        w.write_rig(ds.rig)
        w.write_imu(imu)
        for rec in ds.stream(images=True, tags=False):
            if isinstance(rec, ImageMessage):
                w.add_image(rec.camera, rec.t_ns, rec.image())
    src = open_source(bag)
    assert src.camera_names == ("cam0", "cam1")
    got = src.imu()
    np.testing.assert_array_equal(got.t_ns, imu.t_ns)
    np.testing.assert_array_equal(got.gyro, imu.gyro)
    np.testing.assert_array_equal(got.accel, imu.accel)
    assert src.rig is not None and [c.name for c in src.rig.cameras] == ["cam0", "cam1"]
    assert src.rig.camera("cam1").camera == ds.rig.camera("cam1").camera
    a = list(islice(ds.stream(), 400))
    b = list(islice(src.stream(), 400))
    assert [(type(r), r.t_ns, getattr(r, "camera", "")) for r in a] == [
        (type(r), r.t_ns, getattr(r, "camera", "")) for r in b
    ]
    n_img = 0
    for ra, rb in zip(a, b):
        if isinstance(ra, ImageMessage):
            assert isinstance(rb, ImageMessage)
            np.testing.assert_array_equal(ra.image(), rb.image())
            n_img += 1
        elif isinstance(ra, ImuSample):
            assert isinstance(rb, ImuSample)
            np.testing.assert_array_equal(ra.gyro, rb.gyro)
    assert n_img > 10
    pairs = sum(isinstance(r, ImageMessage) for r in src.stream(tags=False)) // 2
    assert pairs == 95


def test_tag_detections_folder_to_mcap(tmp_path: Path, cam_april_tags: Path) -> None:
    ds = open_source(cam_april_tags)
    assert ds.tag_map is not None
    path = tmp_path / "tags_mcap"
    with BagWriter(path, "mcap") as w:
        assert ds.rig is not None
        w.write_rig(ds.rig)
        w.write_tag_map(ds.tag_map)
        for rec in ds.stream(images=False):
            assert isinstance(rec, TagDetectionsMessage)
            w.add_tag_detections(rec)
    src = open_source(path)
    assert src.tag_map is not None and len(src.tag_map) == len(ds.tag_map) == 36
    a = [r for r in ds.stream(images=False) if isinstance(r, TagDetectionsMessage)]
    b = [r for r in src.stream(images=False) if isinstance(r, TagDetectionsMessage)]
    assert len(a) == len(b) == 60
    for ra, rb in zip(a, b):
        assert (ra.t_ns, ra.camera, [d.tag_id for d in ra.detections]) == (
            rb.t_ns,
            rb.camera,
            [d.tag_id for d in rb.detections],
        )
        for da, db in zip(ra.detections, rb.detections):
            assert np.max(np.abs(da.corners - db.corners)) < 1e-12
