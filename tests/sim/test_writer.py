"""simulate -> dataset on disk -> the io readers give back exactly what was simulated."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from tagvio.errors import ScenarioError
from tagvio.io.euroc import EurocDataset
from tagvio.io.records import ImageMessage, ImuSample, TagDetectionsMessage
from tagvio.io.source import open_source
from tagvio.sim import SCENARIOS, generate, load_scenario, simulate, write_recording
from tagvio.sim.recording import Recording


def _check_common(rec: Recording, src, exact: bool) -> None:  # type: ignore[no-untyped-def]
    atol = 0.0 if exact else 1e-9
    imu = src.imu()
    np.testing.assert_array_equal(imu.t_ns, rec.imu.t_ns)
    np.testing.assert_allclose(imu.gyro, rec.imu.gyro, rtol=0, atol=atol)
    np.testing.assert_allclose(imu.accel, rec.imu.accel, rtol=0, atol=atol)
    gt = src.ground_truth()
    assert gt is not None
    np.testing.assert_array_equal(gt.t_ns, rec.ground_truth.t_ns)
    np.testing.assert_allclose(gt.p_w_b, rec.ground_truth.p_w_b, rtol=0, atol=1e-12)
    dots = np.abs(np.sum(gt.q_w_b_xyzw * rec.ground_truth.q_w_b_xyzw, axis=1))
    np.testing.assert_allclose(dots, 1.0, atol=1e-12)
    assert src.rig is not None
    assert [c.name for c in src.rig.cameras] == [c.name for c in rec.rig.cameras]
    for a, b in zip(src.rig.cameras, rec.rig.cameras):
        assert a.camera == b.camera
        np.testing.assert_allclose(a.T_b_c, b.T_b_c, atol=1e-12)
    assert src.tag_map is not None and len(src.tag_map) == len(rec.tag_map)
    for t in rec.tag_map.tags:
        got = src.tag_map.get(*t.key)
        assert got is not None and got.size == t.size
        np.testing.assert_allclose(got.T_m_t, t.T_m_t, atol=1e-12)
    # Tag detections and images in one time-ordered stream.
    dets: dict[str, list[TagDetectionsMessage]] = {}
    images: dict[str, list[ImageMessage]] = {}
    last = -1
    n_imu = 0
    for r in src.stream():
        assert r.t_ns >= last
        last = r.t_ns
        if isinstance(r, ImuSample):
            n_imu += 1
        elif isinstance(r, TagDetectionsMessage):
            dets.setdefault(r.camera, []).append(r)
        elif isinstance(r, ImageMessage):
            images.setdefault(r.camera, []).append(r)
    assert n_imu == len(rec.imu)
    for cam in rec.frame_times_ns:
        assert [m.t_ns for m in images[cam]] == rec.frame_times_ns[cam].tolist()
        k = len(images[cam]) // 2
        np.testing.assert_array_equal(images[cam][k].image(), rec.render(cam, images[cam][k].t_ns))
        want = {
            (m.t_ns, d.family, d.tag_id): d.corners for m in rec.tag_detections[cam] for d in m.detections
        }
        got = {(m.t_ns, d.family, d.tag_id): d.corners for m in dets.get(cam, []) for d in m.detections}
        assert got.keys() == want.keys()
        for key, c in want.items():
            np.testing.assert_allclose(got[key], c, rtol=0, atol=atol)


@pytest.mark.parametrize("name", SCENARIOS)
@pytest.mark.parametrize("fmt", ["euroc", "rosbag1", "rosbag2"])
def test_every_scenario_reads_back(tmp_path: Path, name: str, fmt: str) -> None:
    rec = generate(load_scenario(name), seed=11, duration_s=0.1)
    out = write_recording(rec, tmp_path / ("ds.bag" if fmt == "rosbag1" else "ds"), fmt)  # type: ignore[arg-type]
    src = open_source(out)
    _check_common(rec, src, exact=fmt == "euroc")
    side = out if fmt == "euroc" else Path(str(out) + ".calibration")
    truth = yaml.safe_load((side / "sim_truth.yaml").read_text())
    assert truth["scenario"] == name and truth["seed"] == 11
    np.testing.assert_allclose(truth["T_w_m"], rec.T_w_m)
    np.testing.assert_allclose(truth["initial_gyro_bias"], rec.ground_truth.b_gyro[0])
    lm = np.loadtxt(side / "landmarks.csv", delimiter=",", comments="#")
    np.testing.assert_array_equal(lm, rec.landmarks_w)


def test_euroc_ground_truth_keeps_velocity_and_biases(tmp_path: Path) -> None:
    scen = load_scenario("default")
    out = simulate(scen, tmp_path / "ds", seed=3, duration_s=2.0, render=False)
    ds = EurocDataset.open(out)
    rec = generate(scen, seed=3, duration_s=2.0)  # deterministic: the same recording again
    gt = ds.ground_truth()
    assert gt is not None
    np.testing.assert_array_equal(gt.v_w_b, rec.ground_truth.v_w_b)
    np.testing.assert_array_equal(gt.b_gyro, rec.ground_truth.b_gyro)
    np.testing.assert_array_equal(gt.b_accel, rec.ground_truth.b_accel)
    assert not (out / "mav0" / "cam0" / "data").exists()  # render=False writes no images
    assert ds.tag_detections("cam0") is not None


def test_true_detections_are_the_projections_of_the_tag_map() -> None:
    rec = generate(load_scenario("stereo", overrides={"detections.pixel_sigma": 0.0}), duration_s=3.0)
    for cam in rec.rig.cameras:
        n = 0
        for msg in rec.tag_detections[cam.name]:
            T_c_w = np.linalg.inv(rec.pose_at(msg.t_ns) @ cam.T_b_c)
            for d in msg.detections:
                tag = rec.tag_map.get(d.family, d.tag_id)
                assert tag is not None
                p_w = tag.corners_m() @ rec.T_w_m[:3, :3].T + rec.T_w_m[:3, 3]
                uv, ok = cam.camera.project(p_w @ T_c_w[:3, :3].T + T_c_w[:3, 3])
                assert ok.all() and cam.camera.in_image(uv, margin=2.0).all()
                np.testing.assert_allclose(d.corners, uv, atol=1e-9)
                n += 1
        assert n > 100
    # With noise, the corners scatter by the configured sigma.
    noisy = generate(load_scenario("default"), duration_s=3.0)
    clean = generate(load_scenario("default", overrides={"detections.pixel_sigma": 0.0}), duration_s=3.0)
    diff = np.concatenate(
        [
            (a.corners - b.corners).ravel()
            for ma, mb in zip(noisy.tag_detections["cam0"], clean.tag_detections["cam0"])
            for a, b in zip(ma.detections, mb.detections)
        ]
    )
    np.testing.assert_allclose(diff.std(), 0.3, rtol=0.1)


def test_occluded_and_distant_tags_are_not_detected(tmp_path: Path) -> None:
    p = tmp_path / "occ.yaml"
    # A box between the camera and tag 7; tag 8 beside it stays visible; tag 9 is too small to count.
    p.write_text(
        "extends: default\n"
        "trajectory: {static_s: 5.0, x: 0.0, y: 0.0, z: 1.3, yaw_deg: 90.0, pitch_deg: 0.0, roll_deg: 0.0}\n"
        "world:\n  grids: []\n  boxes: [{name: wall, center: [0.0, 1.5, 1.3], size: [0.4, 0.1, 0.4]}]\n"
        "  tags:\n"
        "    - {family: tag36h11, id: 7, size: 0.2, plane: wall_north, center: [4.0, 1.3]}\n"
        "    - {family: tag36h11, id: 8, size: 0.2, plane: wall_north, center: [5.0, 1.3]}\n"
        "    - {family: tag36h11, id: 9, size: 0.05, plane: wall_north, center: [3.0, 1.3]}\n"
        "duration_s: 1.0\n"
    )
    rec = generate(load_scenario(p))
    ids = {d.tag_id for m in rec.tag_detections["cam0"] for d in m.detections}
    assert ids == {8}


def test_unknown_format_is_rejected(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="unknown output format 'hdf5'"):
        simulate(load_scenario("default"), tmp_path / "x", fmt="hdf5", duration_s=0.1)  # type: ignore[arg-type]


def test_generate_checks_a_longer_duration_and_rejects_a_bad_one(tmp_path: Path) -> None:
    p = tmp_path / "drift.yaml"
    # Drifts 0.1 m/s along x: fine for 10 s, out of the room (x < 3.95 m) after ~40 s.
    p.write_text("extends: default\nduration_s: 10\ntrajectory: {x: {base: 0.0, rate: 0.1}}\n")
    scen = load_scenario(p)
    assert len(generate(scen, duration_s=5.0).imu) == 1001
    with pytest.raises(ScenarioError, match="the body leaves the room"):
        generate(scen, duration_s=60.0)
    with pytest.raises(ScenarioError, match="duration_s must be > 0"):
        generate(scen, duration_s=0.0)
