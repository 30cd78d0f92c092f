"""The importer on TagSLAM's own test cases (shared data; skipped where absent): the files it writes
load with tagvio's readers, and what they say agrees with TagSLAM's solution (``reference.bag``)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from tagvio.errors import ConfigError
from tagvio.estimator.config import EstimatorConfig
from tagvio.interop import import_tagslam, read_bag_info, read_tagslam, write_import
from tagvio.interop.tagslam_bag import match_topic
from tagvio.io.bag import BagSource, BagTopics
from tagvio.io.bag_tf import last_transforms
from tagvio.io.kalibr import read_kalibr_camchain
from tagvio.io.records import TagDetectionsMessage
from tagvio.io.tagmap import read_tag_map
from tagvio.pipeline.config import RunConfig, load_run_config
from tagvio.pipeline.families import FamilyRule
from tagvio.pipeline.frames import FrameAssembler, PendingFrame

ESTIMATOR_KEYS = {f.name for f in dataclasses.fields(EstimatorConfig)}


def _import(case: Path, out: Path, **kw: object):  # type: ignore[no-untyped-def]
    files = read_tagslam(case)
    bag = read_bag_info(case / "tag_detections.bag")
    result = import_tagslam(files, bag, **kw)  # type: ignore[arg-type]
    write_import(result, out, case)
    return result


def _reference_tf(case: Path) -> dict[tuple[str, str], np.ndarray]:
    return last_transforms(case / "reference.bag")


def _angle_deg(A: np.ndarray, B: np.ndarray) -> float:
    c = (np.trace(A[:3, :3].T @ B[:3, :3]) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def _frames(case: Path, topics: dict[str, str], tolerance_ms: float,
            stamp_camera: str | None = None) -> list[PendingFrame]:
    src = BagSource(
        case / "tag_detections.bag", topics=BagTopics(imu="", images={}, tags=topics, ground_truth="")
    )
    asm = FrameAssembler(
        sorted(topics), sorted(topics), tolerance_ns=round(tolerance_ms * 1e6), wait_for_imu=False,
        stamp_camera=stamp_camera,
    )
    frames: list[PendingFrame] = []
    for rec in src.stream(images=False, tags=True):
        frames += [f for f in asm.push(rec) if isinstance(f, PendingFrame)]
    return frames + [f for f in asm.flush() if isinstance(f, PendingFrame)]


def test_one_known_tag_test_16_agrees_with_tagslams_solution(tagslam_case, tmp_path: Path) -> None:
    case = tagslam_case(16)
    result = _import(case, tmp_path)
    tf = _reference_tf(case)
    (cam,) = read_kalibr_camchain(tmp_path / "camchain.yaml")
    # camera_poses.yaml's pose is T_rig_cam: TagSLAM's own tf cam_rig -> cam0
    np.testing.assert_allclose(cam.T_b_c, tf[("cam_rig", "cam0")], atol=2e-4)
    assert cam.camera.distortion == "radtan" and len(cam.camera.dist_coeffs) == 5  # k3 kept
    (tag,) = read_tag_map(tmp_path / "tags.yaml").tags
    T_ref = tf[("map", "lab")] @ tf[("lab", "tag_2")]  # the body's pose (z = 1) times the tag's
    assert np.linalg.norm(tag.T_m_t[:3, 3] - T_ref[:3, 3]) < 1e-3 and _angle_deg(tag.T_m_t, T_ref) < 0.05
    np.testing.assert_allclose(tag.T_m_t[:3, 3], [0, 0, 2.0], atol=1e-12)
    assert tag.has_prior and max(tag.position_sigma_m) < 2e-4  # type: ignore[arg-type]
    cfg = load_run_config(tmp_path / "run.yaml")
    assert cfg.cameras == ("cam0",) and dict(cfg.source.topics.tags) == {"cam0": "/detector/tags"}
    assert cfg.source.topics.ground_truth == ""  # none: TagSLAM's reference is another bag
    assert (
        cfg.source.calibration == tmp_path / "camchain.yaml" and cfg.source.tag_map == tmp_path / "tags.yaml"
    )
    assert cfg.frontend.detections == "file"
    assert cfg.frontend.families == ("tag36h11",)
    assert cfg.estimator.tag_size_m == 0.16 and cfg.estimator.estimate_unknown_tags
    assert RunConfig.from_dict(cfg.to_dict(), base_dir=tmp_path) == cfg
    assert result.reference_topic == "/tagslam/odom/body_cam_rig"
    assert "ignored (no counterpart in tagvio):" in (tmp_path / "run.yaml").read_text()


def test_board_case_test_13_tags_match_tagslams_solution(tagslam_case, tmp_path: Path) -> None:
    case = tagslam_case(13)
    result = _import(case, tmp_path)
    tags = read_tag_map(tmp_path / "tags.yaml")
    assert sorted(t.tag_id for t in tags.tags) == list(range(60, 66))  # board_60 is the one with a pose
    tf = _reference_tf(case)
    for t in tags.tags:
        T_ref = tf[("map", "board_60")] @ tf[("board_60", f"tag_{t.tag_id}")]
        assert np.linalg.norm(t.T_m_t[:3, 3] - T_ref[:3, 3]) < 1e-3, t.tag_id
        assert _angle_deg(t.T_m_t, T_ref) < 0.01, t.tag_id
    cfg = load_run_config(tmp_path / "run.yaml")
    # no default body: tags listed nowhere are ignored, as TagSLAM does; there is no board 78
    assert cfg.source.tag_ids is not None and 78 not in cfg.source.tag_ids and 77 in cfg.source.tag_ids
    assert len(cfg.source.tag_ids) == 16 * 6 and cfg.estimator.tag_size_m == 0.12
    assert len(cfg.source.ignore_tags) == 40  # TagSLAM's squash entries
    assert RunConfig.from_dict(cfg.to_dict(), base_dir=tmp_path) == cfg
    assert any("board_6' without a pose: its 6 tags are estimated as one rigid body" in m
               for m in result.mapped)
    # the boards without a pose as rigid bodies: their layout as TagSLAM solved it
    boards = cfg.estimator.tag_boards
    assert "board_60" not in boards and sorted(boards["board_6"]["tags"]) == list(range(6, 12))
    assert boards["board_6"]["sigma_pos_m"] == 0.001 and boards["board_6"]["sigma_rot_rad"] == 0.001
    from tagvio.estimator.boards import board_of_tags

    b6 = board_of_tags(boards)[6]
    for j in range(7, 12):
        T_ref = np.linalg.inv(tf[("board_6", "tag_6")]) @ tf[("board_6", f"tag_{j}")]
        rel = b6.relative(6, j)
        assert np.linalg.norm(rel[:3, 3] - T_ref[:3, 3]) < 3e-3 and _angle_deg(rel, T_ref) < 0.3, j
    text = (tmp_path / "run.yaml").read_text()
    assert "# not supported:" in text and "tagslam.yaml: distance_measurements" in text


def test_stereo_with_a_missing_camera_pose_test_2(tagslam_case, tmp_path: Path) -> None:
    case = tagslam_case(2)
    result = _import(case, tmp_path)
    assert result.extrinsics_unknown == ("cam1",)
    assert result.run["estimator"]["extrinsics_unknown"] == ["cam1"]
    cams = read_kalibr_camchain(tmp_path / "camchain.yaml")
    np.testing.assert_array_equal(cams[1].T_b_c, np.eye(4))  # placeholder, said so in the file
    assert (
        "cam1: no pose in camera_poses.yaml; T_cam_imu is an identity placeholder"
        in (tmp_path / "camchain.yaml").read_text()
    )
    assert [c.camera.distortion for c in cams] == ["equidistant", "equidistant"]
    # TagSLAM's exact sync: 778 stamps shared by both cameras; tagvio's tolerance 0 pairs the same
    assert result.run["source"]["sync_tolerance_ms"] == 0.0
    frames = _frames(case, dict(result.tag_topics), 0.0)
    both = [f for f in frames if len(f.records) == 2]
    assert len(both) == 778 and len(frames) == 778 + 39 + 294
    assert all(r.t_ns == f.t_ns for f in both for r in f.records.values())
    if "extrinsics_unknown" not in ESTIMATOR_KEYS:
        pytest.skip("estimator.extrinsics_unknown is not in this tagvio's EstimatorConfig yet")
    cfg = load_run_config(tmp_path / "run.yaml")
    assert cfg.cameras == ("cam0", "cam1")


def test_per_tag_sizes_and_approximate_sync_test_21(tagslam_case, tmp_path: Path) -> None:
    case = tagslam_case(21)
    result = _import(case, tmp_path)
    est = result.run["estimator"]
    assert est["tag_size_m"] == 0.16 and est["tag_sizes_m"] == {i: 0.1 for i in range(100, 109)}
    assert est["pixel_sigma_px"] == 2.0 and est["extrinsics_unknown"] == ["cam1", "cam2", "cam3"]
    src = result.run["source"]
    assert src["topics"]["odometry"] == "/vio_node/odom"
    p, q = src["odometry_frame"]["position"], src["odometry_frame"]["quat_xyzw"]
    assert p == pytest.approx([0.010699568316340447, 0, 0]) and abs(q[2]) > 0.9999  # about pi around z
    # no fixed odometry noise: TagSLAM's adaptive one, floor odom_acceleration 1 m/s^2, ceiling 10x
    assert est["odometry_noise"] == "adaptive" and "odometry_sigma_pos_m" not in est
    assert est["odometry_accel_min_mps2"] == 1.0 and est["odometry_accel_max_mps2"] == 10.0
    assert est["odometry_angular_accel_min_radps2"] == 1.0
    assert est["odometry_angular_accel_max_radps2"] == 10.0
    # approximate sync: the tolerance forms the 431 sets of four cameras TagSLAM forms
    tol = src["sync_tolerance_ms"]
    assert 20.0 < tol < 100.0
    frames = _frames(case, dict(result.tag_topics), tol, src["frame_time_camera"])
    assert len(frames) == 431 and all(len(f.records) == 4 for f in frames)
    # each frame at its first camera's stamp (cam0, /t265/fisheye1/tags), as TagSLAM's; the
    # earliest stamp of a set is up to 15 ms before it (/right_tof/tags)
    assert src["frame_time_camera"] == "cam0"
    assert all(f.t_ns == f.records["cam0"].t_ns for f in frames)
    assert max(f.t_ns - min(r.t_ns for r in f.records.values()) for f in frames) > 10_000_000
    assert result.run["evaluation"]["max_diff_ms"] > 20.0  # TagSLAM stamps a set with cam0's stamp
    plain = import_tagslam(read_tagslam(case), read_bag_info(case / "tag_detections.bag"), odometry=False)
    assert (
        "odometry" not in plain.run["source"]["topics"]
        and "odometry_noise" not in plain.run["estimator"]
    )
    if not {"extrinsics_unknown"} <= ESTIMATOR_KEYS:
        pytest.skip("estimator.extrinsics_unknown is not in this tagvio's EstimatorConfig yet")
    write_import(plain, tmp_path / "plain", case)
    cfg = load_run_config(tmp_path / "plain" / "run.yaml")
    assert cfg.estimator.tag_sizes_m == {i: 0.1 for i in range(100, 109)}


def test_static_camera_watching_a_board_test_23_swaps_the_roles(tagslam_case, tmp_path: Path) -> None:
    """test_23: a static camera (body ``rig``, posed in the map) watching a moving 3x3 board. The
    board is tagvio's world, the rig moves in it; the run writes the board's pose in TagSLAM's map
    (``output.invert_trajectory`` = T_map_rig), which agrees with TagSLAM's odometry of the board
    without any alignment."""
    case = tagslam_case(23)
    result = _import(case, tmp_path)
    assert result.swap is not None
    assert (result.rig_body, result.swap.world_body) == ("rig", "tag_board")
    assert result.reference_topic == "/tagslam/odom/body_tag_board"
    tf = _reference_tf(case)
    # the board's tags in the board frame, as TagSLAM has them (its layout and board pose)
    tags = read_tag_map(tmp_path / "tags.yaml").tags
    assert sorted(t.tag_id for t in tags) == list(range(9))
    for t in tags:
        T_ref = tf[("tag_board", f"tag_{t.tag_id}")]
        # TagSLAM moves them within a few sigmas of their 1 mm / 1 mrad prior
        assert np.linalg.norm(t.T_m_t[:3, 3] - T_ref[:3, 3]) < 2e-3 and _angle_deg(t.T_m_t, T_ref) < 0.3
    cfg = load_run_config(tmp_path / "run.yaml")
    inv = cfg.output.invert_trajectory
    assert inv is not None
    T_map_rig = tf[("map", "rig")]  # TagSLAM's estimate of the rig's pose: its prior, moved by mm
    assert np.linalg.norm(np.asarray(inv[:3]) - T_map_rig[:3, 3]) < 0.01
    assert RunConfig.from_dict(cfg.to_dict(), base_dir=tmp_path) == cfg
    assert any("roles swapped, 'tag_board' is tagvio's world" in m for m in result.mapped)
    assert (
        "bodies.rig.pose noise: the static rig's pose in the map is taken as exact "
        "(output.invert_trajectory); its noise does not enter the estimate"
    ) in result.unsupported
    from tagvio.evaluation.evaluate import EvaluationConfig, evaluate_trajectories
    from tagvio.io.trajectory import Trajectory, read_trajectory
    from tagvio.pipeline.runner import run

    res = run(case / "tag_detections.bag", tmp_path / "run", cfg)
    assert res.summary["states"] == 372
    gt = BagSource(
        case / "reference.bag",
        topics=BagTopics(imu="", images={}, tags={}, ground_truth=result.reference_topic),
    ).ground_truth()
    ref = Trajectory(gt.t_ns, gt.p_w_b, gt.q_w_b_xyzw)
    ev = evaluate_trajectories(read_trajectory(tmp_path / "run" / "trajectory.tum"), ref,
                               EvaluationConfig(align="none"))
    d = ev.to_dict()
    assert d["matched_poses"] == 372
    # measured: median 0.75 mm, 0.11 deg (a board 0.4 m from the camera)
    assert d["ate"]["translation_m"]["median"] < 0.002, d["ate"]
    assert float(np.median(ev.ate.rot_err_deg)) < 0.3


def test_static_cameras_watching_a_cube_test_15_swap_the_roles(tagslam_case, tmp_path: Path) -> None:
    """test_15: two static cameras of the lab (the map body itself) watching a moving cube whose
    tag 0 defines its frame; the cube's other tags have priors of 1 m / 1 rad (estimated)."""
    case = tagslam_case(15)
    result = _import(case, tmp_path)
    assert result.swap is not None and result.swap.world_body == "cube" and result.rig_body == "grasp_lab"
    np.testing.assert_allclose(result.swap.T_map_rig, np.eye(4))
    tags = {t.tag_id: t for t in read_tag_map(tmp_path / "tags.yaml").tags}
    assert sorted(tags) == list(range(18))
    assert np.allclose(tags[0].T_m_t, np.eye(4))  # 1e-4 m / 1e-5 rad: fixed (sigmas <= 1e-4)
    assert max(tags[0].position_sigma_m + tags[0].rotation_sigma_rad) <= 1e-4  # type: ignore[operator]
    assert tags[1].has_prior and tags[1].rotation_sigma_rad == pytest.approx((1.0, 1.0, 1.0))
    cams = read_kalibr_camchain(tmp_path / "camchain.yaml")
    tf = _reference_tf(case)
    for c in cams:  # the static cameras' poses are the rig's extrinsics
        assert np.linalg.norm(c.T_b_c[:3, 3] - tf[("grasp_lab", c.name)][:3, 3]) < 0.01, c.name
    cfg = load_run_config(tmp_path / "run.yaml")
    assert cfg.cameras == ("cam0", "cam1") and cfg.estimator.estimate_unknown_tags
    assert cfg.output.invert_trajectory == (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
    assert cfg.estimator.motion_sigma_pos == pytest.approx(0.2 / np.sqrt(0.201), rel=0.01)


def test_static_cameras_without_a_moving_tagged_body_are_refused(tmp_path: Path) -> None:
    (tmp_path / "tagslam.yaml").write_text(
        "bodies:\n"
        " - lab: {is_static: true, type: simple, default_tag_size: 0.1,\n"
        "         pose: {position: {x: 0, y: 0, z: 0}, rotation: {x: 0, y: 0, z: 0}}}\n"
        " - cart: {is_static: false, type: simple}\n"
    )
    (tmp_path / "cameras.yaml").write_text(
        "cam0: {intrinsics: [500, 500, 320, 240], distortion_model: radtan,\n"
        "       distortion_coeffs: [0, 0, 0, 0], resolution: [640, 480], tagtopic: /tags, rig_body: lab}\n"
    )
    (tmp_path / "camera_poses.yaml").write_text(
        "cam0: {pose: {position: {x: 0, y: 0, z: 0}, rotation: {x: 0, y: 0, z: 0}}}\n"
    )
    with pytest.raises(ConfigError) as e:
        import_tagslam(read_tagslam(tmp_path))
    assert str(e.value) == (
        f"{tmp_path / 'cameras.yaml'}: every camera is on a static body (lab) watching the moving bodies "
        "cart, and no moving body has tags (nor is the default_body): nothing moves that tagvio could "
        "estimate; give the moving body its tags in tagslam.yaml"
    )


def test_relative_topic_names_match_the_bags(tagslam_case) -> None:
    case = tagslam_case(15)  # cameras.yaml: tagtopic detector_1/tags, and so it is in the bag
    names = read_bag_info(case / "tag_detections.bag", stamp_topics=[]).names
    assert match_topic("detector_1/tags", names) == "detector_1/tags"
    assert match_topic("/detector_1/tags", names) == "detector_1/tags"
    assert match_topic("detector_0/tags", names) == "/detector_0/tags"
    assert match_topic("detector_2/tags", names) is None


def test_tags_of_the_map_survive_the_detection_rules(tagslam_case, tmp_path: Path) -> None:
    """On test_16's real messages (family 'mit'), the family rule with the imported tag map and
    frontend.families makes every detection a tag36h11 one, and the source's rules keep them: the
    map's tag 2 is then found in the frames that see it."""
    case = tagslam_case(16)
    _import(case, tmp_path)
    cfg = load_run_config(tmp_path / "run.yaml")
    frames = _frames(case, dict(cfg.source.topics.tags), 1.0)
    flt = cfg.source.tag_filter()
    rule = FamilyRule(read_tag_map(cfg.source.tag_map), cfg.frontend.families)
    raw = frames[0].records["cam0"]
    assert isinstance(raw, TagDetectionsMessage) and {d.family for d in raw.detections} == {"mit"}
    seen = 0
    for f in frames:
        msg = flt.message(rule.apply(f.records["cam0"], "cam0"))  # type: ignore[arg-type]
        seen += any((d.family, d.tag_id) == ("tag36h11", 2) for d in msg.detections)
    assert seen > 200 and rule.counts["tag_ids_out_of_range"] == 0


def test_an_odometry_topic_missing_from_the_bag_is_reported(tagslam_case) -> None:
    case = tagslam_case(21)
    info = read_bag_info(case / "tag_detections.bag")
    without = dataclasses.replace(info, topics=tuple(t for t in info.topics if t.name != "/vio_node/odom"))
    result = import_tagslam(read_tagslam(case), without)
    assert "odometry" not in result.run["source"]["topics"] and "odometry_frame" not in result.run["source"]
    assert ("bodies.rig.odom_topic '/vio_node/odom' is not in the bag: the run uses the tags alone"
            in result.unsupported)
