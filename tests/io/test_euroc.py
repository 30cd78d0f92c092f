"""EuRoC/ASL folders: the real recordings, writer round trips, the stream, and bad input."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tagvio.errors import CalibrationError, DatasetError
from tagvio.geometry.camera import PinholeCamera
from tagvio.geometry.lie import se3_exp, se3_from_pos_quat_xyzw, se3_inv, se3_to_pos_quat_xyzw
from tagvio.io.calibration import CameraCalibration, ImuCalibration, SensorRig
from tagvio.io.euroc import EurocDataset, EurocWriter
from tagvio.io.imu_checks import ImuLimits
from tagvio.io.records import (
    GroundTruth,
    ImageMessage,
    ImuData,
    ImuSample,
    TagDetection,
    TagDetectionsMessage,
)
from tagvio.io.tagmap import TagMap, TagSpec

T0 = 1403715273262142976

# ------------------------------------------------------------------------------------ real data


def test_real_euroc_micro(euroc_micro: Path) -> None:
    ds = EurocDataset.open(euroc_micro)
    assert ds.camera_names == ("cam0", "cam1")
    imu = ds.imu()
    assert len(imu) == 29_120 and imu.t_ns[0] == T0
    assert imu.gyro[0].tolist() == [-0.0020943951023931952, 0.017453292519943295, 0.07749261878854824]
    assert imu.accel[0].tolist() == [9.0874956666666655, 0.13075533333333333, -3.6938381666666662]
    t0, t1 = ds.image_times("cam0"), ds.image_times("cam1")
    assert len(t0) == 95 and len(t1) == 95
    assert len(np.intersect1d(t0, t1)) == 95  # 95 stereo pairs
    assert "cam0" not in ds.missing_images
    assert len(ds.missing_images["cam1"]) == 4 and ds.missing_images["cam1"][0] == "1403715278012143104.png"
    assert any("4 of 99 listed images are missing" in w for w in ds.warnings)
    gt = ds.ground_truth()
    assert gt is not None and len(gt) == 2895 and ds.ground_truth_source == "state_groundtruth_estimate0"
    q = np.array([-0.824237, -0.106942, -0.551702, 0.069433])  # file: qw qx qy qz, stored xyzw
    assert np.allclose(gt.q_w_b_xyzw[0], q / np.linalg.norm(q), atol=1e-15)
    assert gt.v_w_b[0].tolist() == [0.00157587, 0.00179383, -0.00231615]
    assert gt.b_accel[0].tolist() == [-0.0180115, 0.0659796, 0.0309774]
    c0 = ds.rig.camera("cam0")
    assert (c0.camera.fx, c0.camera.fy, c0.camera.cx, c0.camera.cy) == (458.654, 457.296, 367.215, 248.375)
    assert c0.camera.dist_coeffs == (-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05)
    assert c0.T_b_c[0, 3] == -0.0216401454975
    assert ds.rig.camera("cam1").camera.fx == 457.587
    assert ds.rig.imu is not None and ds.rig.imu.gyro_noise_density == 1.6968e-04
    msg = next(ds.images("cam0"))
    img = msg.image()
    assert img.shape == (480, 752) and img.dtype == np.uint8 and msg.t_ns == T0
    assert ds.tag_map is None and ds.tag_detections("cam0") is None
    assert EurocDataset.open(euroc_micro / "mav0").camera_names == ("cam0", "cam1")  # mav0 itself


def test_real_euroc_stream_order(euroc_micro: Path) -> None:
    ds = EurocDataset.open(euroc_micro)
    recs = list(ds.stream(ground_truth=True, imu_tail_s=None))
    assert len(recs) == 29_120 + 190 + 2895
    # its images end 4.7 s in, its IMU 145.6 s in: by default the IMU stops 1 s after the images
    assert ds.imu_after_cameras(ds.camera_names) == 27_979
    assert len(list(ds.stream(ground_truth=True))) == 29_120 - 27_979 + 190 + 2895
    t = np.array([r.t_ns for r in recs])
    assert np.all(np.diff(t) >= 0)
    first = recs[:4]  # all at T0: IMU, then the images of cam0 and cam1, then ground truth
    assert [type(r).__name__ for r in first] == [
        "ImuSample",
        "ImageMessage",
        "ImageMessage",
        "GroundTruthState",
    ]
    assert [getattr(r, "camera", None) for r in first[1:3]] == ["cam0", "cam1"]
    only_cam1 = [r for r in ds.stream(cameras=["cam1"]) if isinstance(r, ImageMessage)]
    assert len(only_cam1) == 95 and {r.camera for r in only_cam1} == {"cam1"}


def test_real_cam_april_tags(cam_april_tags: Path) -> None:
    ds = EurocDataset.open(cam_april_tags)
    assert ds.tag_map is not None and len(ds.tag_map) == 36
    assert not ds.has_imu and len(ds.imu()) == 0 and ds.rig.imu is None
    for cam, n_det in (("cam0", 932), ("cam1", 1016)):
        msgs = ds.tag_detections(cam)
        assert msgs is not None and len(msgs) == 30
        assert sum(len(m.detections) for m in msgs) == n_det
        assert all(m.camera == cam for m in msgs)
    m0 = ds.tag_detections("cam0")[0]  # type: ignore[index]
    d = m0.detections[0]
    assert (m0.t_ns, d.family, d.tag_id) == (1403709385487836928, "tag36h11", 6)
    assert d.corners.tolist() == [
        [274.6642, 57.4390],
        [235.9239, 51.5984],
        [230.3795, 90.6358],
        [269.4448, 95.5830],
    ]
    assert ds.rig.camera("cam1").camera.cx == 379.999
    recs = list(ds.stream())
    assert len(recs) == 60 and all(isinstance(r, TagDetectionsMessage) for r in recs)
    assert [r.camera for r in recs[:2]] == ["cam0", "cam1"]


def test_real_v102_excerpt(euroc_v102_excerpt: Path) -> None:
    ds = EurocDataset.open(euroc_v102_excerpt)
    assert len(ds.imu()) == 7999 and ds.imu().t_ns[0] == 1403715523912140000
    gt = ds.ground_truth()
    assert gt is not None and len(gt) == 3340
    assert ds.ground_truth_source == "gt0" and ds.ground_truth_kind == "full"
    assert gt.p_w_b[0].tolist() == [0.515292, 1.996597, 0.971028]
    assert ds.rig.imu is None and any("imu0/sensor.yaml: not found" in w for w in ds.warnings)


# ------------------------------------------------------------------------------ synthetic folders


def _rig() -> SensorRig:
    cams = tuple(
        CameraCalibration(
            f"cam{i}",
            PinholeCamera(16, 12, 10.5, 10.25, 7.5, 5.5, "radtan", (-0.1, 0.01, 1e-4, -1e-5)),
            se3_exp(np.full(6, 0.1 * (i + 1))),
            20.0,
        )
        for i in range(2)
    )
    return SensorRig(ImuCalibration(1.1e-4, 2.2e-5, 3.3e-3, 4.4e-4, 200.0), cams)


def _dataset(root: Path, n_imu: int = 40) -> dict[str, object]:
    rng = np.random.default_rng(0)
    t_imu = T0 + np.arange(n_imu, dtype=np.int64) * 5_000_000
    imu = ImuData(t_imu, rng.normal(size=(n_imu, 3)) * 1e-3, rng.normal(size=(n_imu, 3)) * 9.81)
    frames = t_imu[::10]
    images = {
        (c, int(t)): rng.integers(0, 256, (12, 16), dtype=np.uint8) for c in ("cam0", "cam1") for t in frames
    }
    tags = [
        TagDetectionsMessage(
            int(t),
            c,
            (
                TagDetection("tag36h11", 3, rng.uniform(0, 16, (4, 2))),
                TagDetection("tag25h9", 0, rng.uniform(0, 16, (4, 2))),
            ),
        )
        for c in ("cam0", "cam1")
        for t in frames[1:]
    ]
    n = 8
    T = se3_exp(rng.normal(size=(n, 6)))
    p, q = se3_to_pos_quat_xyzw(T)
    gt = GroundTruth(t_imu[: n * 5 : 5], p, q, *(rng.normal(size=(n, 3)) for _ in range(3)))
    tmap = TagMap((TagSpec("tag36h11", 3, 0.1, se3_exp(rng.normal(size=6))),))
    with EurocWriter(root) as w:
        w.write_rig(_rig())
        w.write_imu(imu)
        for (c, t), img in sorted(images.items(), key=lambda kv: kv[0][1]):
            w.add_image(c, t, img)
        for m in tags:
            w.add_tag_detections(m)
        w.write_ground_truth(gt)
        w.write_tag_map(tmap)
    return {"imu": imu, "images": images, "tags": tags, "gt": gt, "tmap": tmap}


def test_writer_round_trip_is_exact(tmp_path: Path) -> None:
    src = _dataset(tmp_path / "ds")
    assert (tmp_path / "ds" / "mav0" / "cam0" / "sensor.yaml").read_text().startswith("%YAML:1.0\n")
    assert (
        (tmp_path / "ds" / "mav0" / "imu0" / "data.csv")
        .read_text()
        .startswith(
            "#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],a_RS_S_x [m s^-2],"
        )
    )
    ds = EurocDataset.open(tmp_path / "ds")
    imu, out = src["imu"], ds.imu()
    assert isinstance(imu, ImuData)
    assert np.array_equal(out.t_ns, imu.t_ns) and np.array_equal(out.gyro, imu.gyro)
    assert np.array_equal(out.accel, imu.accel)
    for c in ("cam0", "cam1"):
        msgs = list(ds.images(c))
        assert len(msgs) == 4
        for m in msgs:
            assert np.array_equal(m.image(), src["images"][(c, m.t_ns)])  # type: ignore[index]
    tags = [m for c in ("cam0", "cam1") for m in (ds.tag_detections(c) or [])]
    assert len(tags) == len(src["tags"])  # type: ignore[arg-type]
    for a, b in zip(sorted(src["tags"], key=lambda m: (m.camera, m.t_ns)), tags):  # type: ignore[arg-type]
        assert (a.t_ns, a.camera) == (b.t_ns, b.camera)
        for da, db in zip(a.detections, b.detections):
            assert (da.family, da.tag_id) == (db.family, db.tag_id)
            assert np.array_equal(da.corners, db.corners)
    gt, back = src["gt"], ds.ground_truth()
    assert isinstance(gt, GroundTruth) and back is not None
    for f in ("t_ns", "p_w_b", "q_w_b_xyzw", "v_w_b", "b_gyro", "b_accel"):
        assert np.array_equal(getattr(gt, f), getattr(back, f)), f
    rig = _rig()
    for a, b in zip(rig.cameras, ds.rig.cameras):
        assert a.camera == b.camera and np.array_equal(a.T_b_c, b.T_b_c) and a.name == b.name
    assert ds.rig.imu is not None and ds.rig.imu.accel_random_walk == 4.4e-4
    assert ds.tag_map is not None and np.allclose(
        ds.tag_map.tags[0].T_m_t,
        src["tmap"].tags[0].T_m_t,  # type: ignore[attr-defined]
        atol=1e-15,
    )
    assert all(r.clean for r in ds.order_reports.values()) and ds.warnings == []


def test_stream_ties_imu_then_tags_then_images(tmp_path: Path) -> None:
    _dataset(tmp_path / "ds")
    ds = EurocDataset.open(tmp_path / "ds")
    recs = list(ds.stream())
    t_tie = T0 + 10 * 5_000_000  # an IMU sample, tags of both cameras and images of both cameras
    kinds = [(type(r).__name__, getattr(r, "camera", "")) for r in recs if r.t_ns == t_tie]
    assert kinds == [
        ("ImuSample", ""),
        ("TagDetectionsMessage", "cam0"),
        ("TagDetectionsMessage", "cam1"),
        ("ImageMessage", "cam0"),
        ("ImageMessage", "cam1"),
    ]
    assert sum(isinstance(r, ImuSample) for r in recs) == 40
    assert not any(isinstance(r, ImageMessage) for r in ds.stream(images=False))



def test_stream_leaves_out_the_imu_long_after_the_last_camera_record(tmp_path: Path) -> None:
    # an excerpt whose images stop at 0.15 s and its tags at 0.5 s while its IMU runs 5 s
    rng = np.random.default_rng(1)
    t_imu = T0 + np.arange(1000, dtype=np.int64) * 5_000_000
    with EurocWriter(tmp_path / "ds") as w:
        w.write_rig(_rig())
        w.write_imu(ImuData(t_imu, rng.normal(size=(1000, 3)), rng.normal(size=(1000, 3))))
        for t in t_imu[:40:10]:
            w.add_image("cam0", int(t), rng.integers(0, 256, (12, 16), dtype=np.uint8))
        w.add_tag_detections(TagDetectionsMessage(int(t_imu[100]), "cam1", (
            TagDetection("tag36h11", 3, rng.uniform(0, 16, (4, 2))),)))
    ds = EurocDataset.open(tmp_path / "ds")

    def n_imu(**kw: Any) -> int:
        return sum(isinstance(r, ImuSample) for r in ds.stream(**kw))

    # last image at sample 30: samples 0 .. 230 (1 s later) streamed, 769 left out
    assert ds.imu_after_cameras(["cam0"], tags=False) == 769
    assert n_imu(cameras=["cam0"], tags=False) == 231
    assert n_imu(cameras=["cam0"], tags=False, imu_tail_s=0.5) == 131
    assert n_imu() == 301  # the tag row at sample 100 is the last camera record of both cameras
    assert ds.imu_after_cameras(["cam0", "cam1"]) == 699
    assert n_imu(imu_tail_s=None) == n_imu(images=False, tags=False) == 1000  # nothing cut
    assert n_imu(cameras=["cam1"], tags=False) == 1000  # cam1 has no image: no camera record

def test_missing_and_corrupt_images(tmp_path: Path) -> None:
    _dataset(tmp_path / "ds")
    data = tmp_path / "ds" / "mav0" / "cam0" / "data"
    gone = f"{T0 + 10 * 5_000_000}.png"
    (data / gone).unlink()
    (data / f"{T0 + 20 * 5_000_000}.png").write_bytes(b"not a png")
    ds = EurocDataset.open(tmp_path / "ds")
    assert ds.missing_images == {"cam0": (gone,)}
    recs = list(ds.stream())  # lazy: streaming decodes nothing, so the corrupt file does not stop it
    assert sum(isinstance(r, ImageMessage) for r in recs) == 3 + 4
    msgs = list(ds.images("cam0"))
    assert len(msgs) == 3
    with pytest.raises(DatasetError, match=r"cam0/data/\d+\.png: not a readable image"):
        msgs[1].image()


def test_image_size_must_match_calibration(tmp_path: Path) -> None:
    _dataset(tmp_path / "ds")
    rig = _rig()
    small = SensorRig(
        rig.imu,
        tuple(
            CameraCalibration(c.name, PinholeCamera(8, 6, 5.0, 5.0, 4.0, 3.0), c.T_b_c) for c in rig.cameras
        ),
    )
    ds = EurocDataset.open(tmp_path / "ds", rig=small)
    with pytest.raises(DatasetError, match=r"image is 16x12 but the camera's calibration says 8x6; frame "
                       r"skipped$"):
        next(ds.images("cam0")).image()


def _imu_csv(root: Path, rows: list[str]) -> None:
    p = root / "mav0" / "imu0"
    p.mkdir(parents=True, exist_ok=True)
    (p / "data.csv").write_text("#timestamp [ns],wx,wy,wz,ax,ay,az\n" + "".join(r + "\n" for r in rows))


def test_disorder_is_an_error_by_default_and_sorted_or_dropped_on_request(tmp_path: Path) -> None:
    _imu_csv(
        tmp_path, ["10,1,0,0,0,0,9", "30,3,0,0,0,0,9", "20,2,0,0,0,0,9", "30,4,0,0,0,0,9", "40,5,0,0,0,0,9"]
    )
    with pytest.raises(
        DatasetError,
        match=r"imu0/data\.csv: line 4: timestamp 20 is earlier than the one "
        r"before it \(30\); 1 out-of-order and 1 duplicated.*source.on_disorder in the run "
        r"configuration \(--config\) to 'sort'",
    ):
        EurocDataset.open(tmp_path)
    ds = EurocDataset.open(tmp_path, on_disorder="sort")
    assert ds.imu().t_ns.tolist() == [10, 20, 30, 40] and ds.imu().gyro[:, 0].tolist() == [1, 2, 3, 5]
    rep = next(iter(ds.order_reports.values()))
    assert (rep.n_out_of_order, rep.n_duplicates, rep.n_dropped, rep.action) == (1, 1, 1, "sorted")
    assert ds.skips == {"samples_out_of_order": 1}
    assert any("1 out-of-order and 1 duplicated timestamps; sorted (1 dropped)" in w for w in ds.warnings)
    ds = EurocDataset.open(tmp_path, on_disorder="drop")
    assert ds.imu().t_ns.tolist() == [10, 30, 40]


@pytest.mark.parametrize(
    ("rows", "match"),
    [
        (["10,1,0,0,0,0,9", "20,nan,0,0,0,0,9"],
         r"imu0/data\.csv: line 3: w_RS_S_x is nan .*source.on_invalid_imu: drop"),
        (["10,1,0,0,0,0,9", "20,1,0,0,0,0,inf"], r"line 3: a_RS_S_z is inf"),
        (["10,1,0,0,0,0,9", "20,1,0,0,0"], r"line 3 has 5 fields, expected 7 .*truncated"),
        (["10,1,0,0,0,0,9,7", "20,1,0,0,0,0,9"], r"line 2 has 8 fields, expected 7"),
    ],
)
def test_bad_imu_rows(tmp_path: Path, rows: list[str], match: str) -> None:
    _imu_csv(tmp_path, rows)
    with pytest.raises(DatasetError, match=match):
        EurocDataset.open(tmp_path)


def test_missing_things(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="folder not found"):
        EurocDataset.open(tmp_path / "nothing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match=r"empty: no mav0/ folder.*EuRoC/ASL layout"):
        EurocDataset.open(tmp_path / "empty")
    (tmp_path / "a" / "mav0" / "imu0").mkdir(parents=True)
    with pytest.raises(DatasetError, match=r"imu0/data\.csv: file not found"):
        EurocDataset.open(tmp_path / "a")
    _dataset(tmp_path / "ds")
    (tmp_path / "ds" / "mav0" / "cam1" / "sensor.yaml").unlink()
    with pytest.raises(
        CalibrationError, match=r"cam1/sensor\.yaml: file not found; every camera folder needs"
    ):
        EurocDataset.open(tmp_path / "ds")
    assert EurocDataset.open(tmp_path / "ds", rig=_rig()).rig.camera("cam1").camera.fx == 10.5
    with pytest.raises(DatasetError, match=r"no camera 'cam7'"):
        EurocDataset.open(tmp_path / "ds", rig=_rig()).images("cam7")
    with pytest.raises(DatasetError,
                       match=r"vicon0/data\.csv: file not found \(ground truth 'vicon0' asked for\)"):
        EurocDataset.open(tmp_path / "ds", rig=_rig(), ground_truth="vicon0")


def test_empty_camera_folder_is_ignored_with_a_warning(tmp_path: Path) -> None:
    _dataset(tmp_path / "ds")
    (tmp_path / "ds" / "mav0" / "cam2").mkdir()
    ds = EurocDataset.open(tmp_path / "ds")
    assert ds.camera_names == ("cam0", "cam1")
    assert any(
        "cam2: no data.csv, tag_detections.csv or sensor.yaml; folder ignored" in w for w in ds.warnings
    )


def test_unknown_distortion_in_sensor_yaml(tmp_path: Path) -> None:
    _dataset(tmp_path / "ds")
    p = tmp_path / "ds" / "mav0" / "cam0" / "sensor.yaml"
    p.write_text(p.read_text().replace("distortion_model: radial-tangential", "distortion_model: fov"))
    with pytest.raises(CalibrationError, match=r"cam0/sensor\.yaml: distortion_model 'fov' is not supported"):
        EurocDataset.open(tmp_path / "ds")


def test_tag_detection_rows(tmp_path: Path) -> None:
    cam = tmp_path / "mav0" / "cam0"
    cam.mkdir(parents=True)
    (cam / "sensor.yaml").write_text(
        "%YAML:1.0\nT_BS: {rows: 4, cols: 4, data: [1,0,0,0, 0,1,0,0, 0,0,1,0, 0,0,0,1]}\n"
        "resolution: [16, 12]\n"
        "intrinsics: [10, 10, 8, 6]\ndistortion_model: radtan\ndistortion_coefficients: [0, 0, 0, 0]\n"
    )
    head = "#timestamp [ns],family,tag_id,u0,v0,u1,v1,u2,v2,u3,v3\n"
    row = ",{f},{i},1,2,3,4,5,6,7,8\n"
    (cam / "tag_detections.csv").write_text(
        head
        + "5"
        + row.format(f="tag36h11", i=1)
        + "5"
        + row.format(f="tag36h11", i=1)
        + "7"
        + row.format(f="tag36h11", i=2)
    )
    with pytest.raises(DatasetError, match=r"line 3: tag tag36h11 id 1 at t=5 repeats line 2"):
        EurocDataset.open(tmp_path)
    ds = EurocDataset.open(tmp_path, on_disorder="drop")
    msgs = ds.tag_detections("cam0")
    assert msgs is not None and [len(m.detections) for m in msgs] == [1, 1]
    assert next(iter(ds.order_reports.values())).n_duplicates == 1
    # detectors' spellings and names are read (the run resolves a detector's name: pipeline.families)
    for written, read in (("36h11", "tag36h11"), ("tf36h11", "tag36h11"), ("", ""), ("MIT", "mit")):
        (cam / "tag_detections.csv").write_text(head + "5" + row.format(f=written, i=1))
        got = EurocDataset.open(tmp_path).tag_detections("cam0")
        assert got is not None and got[0].detections[0].family == read
    (cam / "tag_detections.csv").write_text(head + "5" + row.format(f="tag99h1", i=1))
    with pytest.raises(DatasetError, match=r"line 2: unknown tag family 'tag99h1'; use one of tag36h11"):
        EurocDataset.open(tmp_path)


def test_vicon_pose_ground_truth_is_moved_to_the_body(tmp_path: Path) -> None:
    _imu_csv(tmp_path, ["10,1,0,0,0,0,9"])
    vicon = tmp_path / "mav0" / "vicon0"
    vicon.mkdir()
    T_b_s = se3_exp(np.array([0.1, -0.2, 0.3, 0.05, 0.01, -0.02]))
    T_w_s = se3_exp(np.array([0.5, 0.4, -0.3, 1.0, 2.0, 3.0]))
    p, q = se3_to_pos_quat_xyzw(T_w_s)
    (vicon / "data.csv").write_text(
        "#timestamp [ns], p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [],"
        " q_RS_y [], q_RS_z []\n10," + ",".join(repr(float(x)) for x in (*p, q[3], *q[:3])) + "\n"
    )
    data = ", ".join(repr(float(x)) for x in T_b_s.ravel())
    (vicon / "sensor.yaml").write_text(f"%YAML:1.0\nT_BS:\n  cols: 4\n  rows: 4\n  data: [{data}]\n")
    ds = EurocDataset.open(tmp_path)
    gt = ds.ground_truth()
    assert gt is not None and ds.ground_truth_source == "vicon0" and ds.ground_truth_kind == "pose"
    T_w_b = se3_from_pos_quat_xyzw(gt.p_w_b, gt.q_w_b_xyzw)[0]
    assert np.allclose(T_w_b @ T_b_s, T_w_s, atol=1e-12)
    assert np.all(np.isnan(gt.v_w_b)) and np.all(np.isnan(gt.b_gyro))
    assert EurocDataset.open(tmp_path, ground_truth="none").ground_truth() is None


def test_writer_checks_its_input(tmp_path: Path) -> None:
    with EurocWriter(tmp_path / "w") as w:
        w.add_imu(10, [0, 0, 0], [0, 0, 9.81])
        with pytest.raises(DatasetError, match="does not follow the previous one"):
            w.add_imu(10, [0, 0, 0], [0, 0, 9.81])
        with pytest.raises(DatasetError, match="NaN or infinite"):
            w.add_imu(20, [np.nan, 0, 0], [0, 0, 9.81])
        with pytest.raises(DatasetError, match="must be cam0, cam1"):
            w.add_image("left", 10, np.zeros((4, 4), np.uint8))
        with pytest.raises(DatasetError, match="must be uint8/uint16"):
            w.add_image("cam0", 10, np.zeros((4, 4)))
        with pytest.raises(DatasetError, match="detects tag36h11 id 1 twice"):
            d = TagDetection("tag36h11", 1, np.zeros((4, 2)))
            w.add_tag_detections(TagDetectionsMessage(10, "cam0", (d, d)))
    with pytest.raises(DatasetError, match="the EurocWriter is closed"):
        w.add_imu(30, [0, 0, 0], [0, 0, 9.81])
    with pytest.raises(DatasetError, match=r"already exists and is not empty; write into a new folder "
                       r"\(for tagvio simulate: another --out\), or delete this one first"):
        EurocWriter(tmp_path / "w")
    with EurocWriter(tmp_path / "w" / "mav0", overwrite=True) as w:
        w.add_imu(5, [0, 0, 0], [0, 0, 9.81])
    assert EurocDataset.open(tmp_path / "w").imu().t_ns.tolist() == [5]


def test_pose_only_ground_truth_round_trip(tmp_path: Path) -> None:
    n = 3
    T = se3_exp(np.random.default_rng(3).normal(size=(n, 6)))
    p, q = se3_to_pos_quat_xyzw(T)
    nan = np.full((n, 3), np.nan)
    with EurocWriter(tmp_path) as w:
        w.add_imu(1, [0, 0, 0], [0, 0, 9.81])
        w.write_ground_truth(GroundTruth(np.array([1, 2, 3]), p, q, nan, nan, nan))
    ds = EurocDataset.open(tmp_path)
    gt = ds.ground_truth()
    assert gt is not None and ds.ground_truth_kind == "pose"
    assert np.array_equal(gt.p_w_b, p) and np.array_equal(gt.q_w_b_xyzw, q)
    assert np.allclose(se3_inv(T[0]) @ se3_from_pos_quat_xyzw(gt.p_w_b[0], gt.q_w_b_xyzw[0]), np.eye(4))


def test_physically_impossible_imu_values_name_the_line_or_are_dropped_and_counted(tmp_path: Path) -> None:
    """#18.2: a gyro sample of -1.26e302 reached the preintegration (LinAlgError: SVD did not converge)."""
    _imu_csv(tmp_path, ["10,1,0,0,0,0,9", "20,0,-1.26e302,0,0,0,9", "30,1,0,0,0,0,9", "40,0,0,0,0,0,2000",
                        "50,1,0,0,0,0,9"])
    with pytest.raises(DatasetError) as err:
        EurocDataset.open(tmp_path)
    assert str(err.value) == (
        f"{tmp_path / 'mav0' / 'imu0' / 'data.csv'}: line 3: w_RS_S_y = -1.26e+302 rad/s is beyond the "
        "physically possible range +-100 rad/s (2 such lines); repair or delete that line, or set "
        "source.on_invalid_imu: drop in the run configuration (--config) to drop and count such samples "
        "(source.max_gyro_rad_s and source.max_accel_m_s2 set the limits)")
    ds = EurocDataset.open(tmp_path, imu_limits=ImuLimits(on_invalid="drop"))
    assert ds.imu().t_ns.tolist() == [10, 30, 50] and ds.skips == {"imu_samples_invalid": 2}
    assert any("2 IMU samples non-finite or beyond +-100 rad/s, +-1000 m/s^2 dropped" in w
               for w in ds.warnings)
    # the limits are settings: 2000 m/s^2 is accepted under a limit of 3000
    with pytest.raises(DatasetError, match=r"line 3: w_RS_S_y = -1\.26e\+302 rad/s .*\(1 such line\)"):
        EurocDataset.open(tmp_path, imu_limits=ImuLimits(max_accel_m_s2=3000.0))
    # a NaN follows the same setting
    _imu_csv(tmp_path, ["10,1,0,0,0,0,9", "20,nan,0,0,0,0,9"])
    assert len(EurocDataset.open(tmp_path, imu_limits=ImuLimits(on_invalid="drop")).imu()) == 1


def test_ground_truth_with_nan_rows_is_used_without_them_and_an_unreadable_one_is_a_warning(
        tmp_path: Path) -> None:
    """#18.6: a ground-truth file with a NaN aborted the whole run (ground truth is optional)."""
    _imu_csv(tmp_path, ["10,1,0,0,0,0,9", "20,1,0,0,0,0,9"])
    gt_dir = tmp_path / "mav0" / "state_groundtruth_estimate0"
    gt_dir.mkdir()
    row = ",0,0,0,1,0,0,0,0,0,0,0,0,0,0,0,0"
    (gt_dir / "data.csv").write_text("#t\n10" + row + "\n20,nan" + row[2:] + "\n30" + row + "\n")
    ds = EurocDataset.open(tmp_path)
    gt = ds.ground_truth()
    assert gt is not None and gt.t_ns.tolist() == [10, 30] and ds.skips == {"ground_truth_rows_invalid": 1}
    assert any("1 rows with NaN or infinite values skipped" in w for w in ds.warnings)
    # asked for by name, the file must be right
    with pytest.raises(DatasetError,
                       match=r"state_groundtruth_estimate0/data\.csv: line 3: column p_x is 'nan'"):
        EurocDataset.open(tmp_path, ground_truth="state_groundtruth_estimate0")
    (gt_dir / "data.csv").write_text("#t\n10" + row + "\n20,0,0\n")
    ds = EurocDataset.open(tmp_path)
    assert ds.ground_truth() is None
    assert any(w.startswith("ground truth not used: ") and "line 3 has 3 fields" in w for w in ds.warnings)


def test_only_the_chosen_cameras_data_is_read(tmp_path: Path) -> None:
    """``cameras``: the other cameras keep their calibration, their data is not read (a broken
    file there is then no error)."""
    _dataset(tmp_path / "ds")
    with open(tmp_path / "ds" / "mav0" / "cam1" / "tag_detections.csv", "a") as f:
        f.write("not,a,detection\n")
    with pytest.raises(DatasetError, match=r"cam1/tag_detections.csv: line \d+ has 3 fields"):
        EurocDataset.open(tmp_path / "ds")
    ds = EurocDataset.open(tmp_path / "ds", cameras=["cam0"])
    assert [c.name for c in ds.rig.cameras] == ["cam0", "cam1"]
    assert len(list(ds.images("cam0"))) == 4 and len(ds.tag_detections("cam0") or []) == 3
    assert list(ds.images("cam1")) == [] and not ds.tag_detections("cam1")
