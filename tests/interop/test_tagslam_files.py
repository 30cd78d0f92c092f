"""TagSLAM's files read by their rules (checked against TagSLAM's sources): poses, noise, boards,
sizes, times; errors name the file and the key."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tagvio.errors import BagError, ConfigError
from tagvio.geometry.lie import so3_exp
from tagvio.interop.tagslam_files import read_tagslam

CAMERAS = """\
cam0:
  camera_model: pinhole
  intrinsics: [500.0, 500.0, 320.0, 240.0]
  distortion_model: radtan
  distortion_coeffs: [0.1, -0.2, 0.001, 0.002, 0.05]
  resolution: [640, 480]
  tagtopic: cam0/tags
  rig_body: rig
"""

POSES = """\
cam0:
  pose:
    position: {x: 0.1, y: 0.0, z: 0.0}
    rotation: {x: -1.571, y: 0.0, z: 0.0}
    R: [1000, 0, 0, 0, 0, 0,  0, 1000, 0, 0, 0, 0,  0, 0, 1000, 0, 0, 0,
        0, 0, 0, 100, 0, 0,  0, 0, 0, 0, 100, 0,  0, 0, 0, 0, 0, 100]
"""


def _case(tmp_path: Path, bodies: str, extra: str = "", cameras: str = CAMERAS, poses: str = POSES) -> Path:
    (tmp_path / "tagslam.yaml").write_text(
        "tagslam_parameters: {pixel_noise: 1.0}\n"
        "body_defaults: {position_noise: 0.05, rotation_noise: 0.01}\n" + extra + "bodies:\n" + bodies
    )
    (tmp_path / "cameras.yaml").write_text(cameras)
    (tmp_path / "camera_poses.yaml").write_text(poses)
    return tmp_path


RIG = " - rig:\n     is_static: false\n     type: simple\n"


def test_simple_body_pose_rotation_vector_noise_and_sizes(tmp_path: Path) -> None:
    bodies = (
        """\
 - lab:
     is_static: true
     default_tag_size: 0.16
     type: simple
     pose:
       position: {x: 0, y: 0, z: 1.0}
       rotation: {x: 0, y: 0, z: 0}
       position_noise: {x: 0.0001, y: 0.0002, z: 0.0003}
       rotation_noise: {x: 1.0e-05, y: 2.0e-05, z: 3.0e-05}
     tags:
       - id: 2
         pose:
           position: {x: 0.5, y: 0, z: 1.0}
           rotation: {x: 1.571, y: 0, z: 0}
       - id: 3
         size: 0.1
"""
        + RIG
    )
    f = read_tagslam(_case(tmp_path, bodies))
    lab = f.body("lab")
    assert lab is not None and lab.is_static and lab.pose is not None
    np.testing.assert_allclose(lab.pose.T[:3, 3], [0, 0, 1.0])
    # covariance in GTSAM's order [rotation, position], variances of the given sigmas
    np.testing.assert_allclose(np.diag(lab.pose.cov), [1e-10, 4e-10, 9e-10, 1e-8, 4e-8, 9e-8])
    t2, t3 = lab.tags
    assert (t2.tag_id, t2.size, t2.family) == (2, 0.16, "tag36h11")  # default_tag_size
    assert t2.pose is not None
    np.testing.assert_allclose(t2.pose.T[:3, :3], so3_exp(np.array([1.571, 0, 0])), atol=1e-12)
    # a tag pose without noise takes body_defaults (position 0.05 m, rotation 0.01 rad)
    np.testing.assert_allclose(np.diag(t2.pose.cov), [1e-4] * 3 + [2.5e-3] * 3)
    assert (t3.tag_id, t3.size, t3.pose) == (3, 0.1, None)
    cam = f.cameras[0]
    assert cam.camera.distortion == "radtan" and len(cam.camera.dist_coeffs) == 5
    assert cam.pose is not None
    np.testing.assert_allclose(cam.pose.T[:3, 3], [0.1, 0, 0])
    # R is the square root of the information: sigma 1e-3 rad, 1e-2 m
    np.testing.assert_allclose(np.sqrt(np.diag(cam.pose.cov)), [1e-3] * 3 + [1e-2] * 3)
    assert cam.tagtopic == "cam0/tags"


def test_board_layout_ids_centres_and_pose(tmp_path: Path) -> None:
    bodies = (
        """\
 - board:
     is_static: true
     type: board
     board:
       tag_start_id: 10
       tag_size: 0.049
       tag_spacing: 0.5
       tag_rows: 3
       tag_columns: 3
       tag_position_noise: 0.001
       tag_rotation_noise: 0.002
       pose:
         position: {x: 0.0735, y: 0.0735, z: 0}
         rotation: {x: 0, y: 0, z: 0}
"""
        + RIG
    )
    tags = read_tagslam(_case(tmp_path, bodies)).body("board").tags  # type: ignore[union-attr]
    assert [t.tag_id for t in tags] == list(range(10, 19))
    step = 0.049 * 1.5
    centres = np.array([t.pose.T[:3, 3] for t in tags])  # type: ignore[union-attr]
    # board.pose is T_board_body: the body's origin is at the centre tag (id 14), as TagSLAM's test_23
    np.testing.assert_allclose(centres[4], [0, 0, 0], atol=1e-15)
    np.testing.assert_allclose(centres[0], [-step, -step, 0])
    np.testing.assert_allclose(centres[5], [step, 0, 0], atol=1e-15)  # row 1, column 2
    np.testing.assert_allclose(centres[7], [0, step, 0], atol=1e-15)  # row 2, column 1
    assert all(np.allclose(t.pose.T[:3, :3], np.eye(3)) for t in tags)  # type: ignore[union-attr]
    np.testing.assert_allclose(np.diag(tags[0].pose.cov), [4e-6] * 3 + [1e-6] * 3)  # type: ignore[union-attr]


def test_staggered_board_skips_every_other_column(tmp_path: Path) -> None:
    bodies = (
        """\
 - sb:
     is_static: true
     type: staggered_board
     staggered_board: {tag_start_id: 0, tag_size: 0.1, tag_spacing: 0.2, tag_rows: 2, tag_columns: 4}
"""
        + RIG
    )
    tags = read_tagslam(_case(tmp_path, bodies)).body("sb").tags  # type: ignore[union-attr]
    c = np.array([t.pose.T[:3, 3] for t in tags])  # type: ignore[union-attr]
    assert [t.tag_id for t in tags] == [0, 1, 2, 3]
    # row 0: columns 0, 2; row 1: columns 1, 3, at y = -row * step
    np.testing.assert_allclose(c, [[0, 0, 0], [0.24, 0, 0], [0.12, -0.12, 0], [0.36, -0.12, 0]], atol=1e-15)


def test_override_tag_noise_and_remap_times_keep_every_digit(tmp_path: Path) -> None:
    bodies = (
        """\
 - lab:
     is_static: true
     default_tag_size: 0.2
     type: simple
     override_tag_position_noise: 0.5
     override_tag_rotation_noise: 0.25
     pose: {position: {x: 0, y: 0, z: 0}, rotation: {x: 0, y: 0, z: 0},
            position_noise: {x: 1.0e-4, y: 1.0e-4, z: 1.0e-4},
            rotation_noise: {x: 1.0e-5, y: 1.0e-5, z: 1.0e-5}}
     tags:
       - id: 1
         pose: {position: {x: 1, y: 0, z: 0}, rotation: {x: 0, y: 0, z: 0},
                position_noise: {x: 1.0e-4, y: 1.0e-4, z: 1.0e-4},
                rotation_noise: {x: 1e-5, y: 1e-5, z: 1e-5}}
"""
        + RIG
    )
    extra = (
        "tag_id_remap:\n  - id: 5\n    remaps:\n      - {remap_id: 105, camera: cam0, "
        "start_time: 1559249480.202706223, end_time: 1559249490.000000001}\n"
    )
    f = read_tagslam(_case(tmp_path, bodies, extra))
    np.testing.assert_allclose(np.diag(f.body("lab").tags[0].pose.cov), [0.0625] * 3 + [0.25] * 3)  # type: ignore
    (r,) = f.remaps
    assert (r.tag_id, r.remap_id, r.camera) == (5, 105, "cam0")
    assert (r.start_ns, r.end_ns) == (1559249480202706223, 1559249490000000001)


def test_errors_name_the_file_and_the_key(tmp_path: Path) -> None:
    bad_type = " - lab:\n     is_static: true\n     type: grid\n" + RIG
    with pytest.raises(ConfigError) as e:
        read_tagslam(_case(tmp_path, bad_type))
    assert str(e.value) == (
        f"{tmp_path / 'tagslam.yaml'}: bodies.lab.type = 'grid' is not one of simple, board, staggered_board"
    )
    no_size = " - lab:\n     is_static: true\n     type: simple\n     tags:\n       - id: 4\n" + RIG
    with pytest.raises(ConfigError) as e:
        read_tagslam(_case(tmp_path, no_size))
    assert str(e.value) == (
        f"{tmp_path / 'tagslam.yaml'}: bodies.lab.tags[0] (id 4) has no size and "
        "bodies.lab.default_tag_size is not set; give the tag a size"
    )
    board = (
        " - b:\n     is_static: true\n     type: board\n     board: {tag_start_id: 0, tag_size: 0.1, "
        "tag_rows: 2}\n" + RIG
    )
    with pytest.raises(ConfigError) as e:
        read_tagslam(_case(tmp_path, board))
    assert str(e.value) == (
        f"{tmp_path / 'tagslam.yaml'}: bodies.b.board.tag_columns is missing; a board needs "
        "tag_start_id, tag_size, tag_rows and tag_columns"
    )
    with pytest.raises(ConfigError) as e:
        read_tagslam(_case(tmp_path, RIG, cameras=CAMERAS.replace("rig_body: rig", "rig_body: cart")))
    assert str(e.value) == (
        f"{tmp_path / 'cameras.yaml'}: cam0.rig_body 'cart' is not a body of "
        f"{tmp_path / 'tagslam.yaml'} (rig)"
    )
    with pytest.raises(ConfigError) as e:
        read_tagslam(
            _case(
                tmp_path,
                RIG,
                extra="tag_id_remap:\n  - id: 5\n    remaps:\n      - {remap_id: 6, "
                "start_time: 12.5, end_time: 13.000000000}\n",
            )
        )
    assert str(e.value) == (
        f"{tmp_path / 'tagslam.yaml'}: tag_id_remap[0].remaps[0].start_time = '12.5' is not a "
        "ROS time 'sec.nsec' with 9 digits of nanoseconds (e.g. 1559249480.202706223)"
    )
    with pytest.raises(ConfigError) as e:
        read_tagslam(_case(tmp_path, RIG, cameras=CAMERAS.replace("radtan", "kannala")))
    assert "cam0.distortion_model 'kannala' is not supported" in str(e.value)
    assert str(e.value).startswith(str(tmp_path / "cameras.yaml"))


def test_tag_priors_propagate_the_body_noise(tmp_path: Path) -> None:
    """The prior of a tag of a noisy body: the first-order covariance of T_map_body Exp(xb)
    T_body_tag Exp(xt), checked against samples of the same perturbations."""
    from tagvio.geometry.lie import se3_exp, se3_log
    from tagvio.interop.tagslam import import_tagslam

    bodies = (
        """\
 - lab:
     is_static: true
     default_tag_size: 0.2
     type: simple
     pose: {position: {x: 1, y: 2, z: 0}, rotation: {x: 0, y: 0, z: 0.5},
            position_noise: {x: 0.01, y: 0.02, z: 0.005}, rotation_noise: {x: 0.02, y: 0.01, z: 0.03}}
     tags:
       - id: 1
         pose: {position: {x: 2, y: 0.5, z: 1}, rotation: {x: 1.2, y: 0, z: 0},
                position_noise: {x: 0.001, y: 0.001, z: 0.001},
                rotation_noise: {x: 0.002, y: 0.002, z: 0.002}}
"""
        + RIG
    )
    files = read_tagslam(_case(tmp_path, bodies))
    (spec,) = import_tagslam(files).tag_map.tags
    lab = files.body("lab")
    assert lab is not None and lab.pose is not None and lab.tags[0].pose is not None
    rng = np.random.default_rng(0)
    sb, st = np.sqrt(np.diag(lab.pose.cov)), np.sqrt(np.diag(lab.tags[0].pose.cov))
    n = 20000
    xb, xt = rng.normal(size=(n, 6)) * sb, rng.normal(size=(n, 6)) * st
    T = lab.pose.T @ se3_exp(xb) @ lab.tags[0].pose.T @ se3_exp(xt)
    d = se3_log(np.linalg.inv(spec.T_m_t) @ T)  # right perturbations of the tag, [omega, v]
    rot = d[:, :3].std(axis=0)
    pos = T[:, :3, 3].std(axis=0)  # per map axis
    np.testing.assert_allclose(spec.rotation_sigma_rad, rot, rtol=0.03)
    np.testing.assert_allclose(spec.position_sigma_m, pos, rtol=0.03)
    # the lever arm dominates: 2 m from a body turning by 0.03 rad about z moves the tag by ~6 cm
    assert max(spec.position_sigma_m) > 0.05  # type: ignore[arg-type]


def test_relative_tag_topics_with_and_without_the_bag(tmp_path: Path) -> None:
    from tagvio.interop.tagslam import import_tagslam
    from tagvio.interop.tagslam_bag import BagInfo
    from tagvio.io.bag_topics import TopicInfo

    files = read_tagslam(_case(tmp_path, RIG))
    plain = import_tagslam(files)
    assert plain.tag_topics == {"cam0": "/cam0/tags"}
    assert any("cam0's tag topic 'cam0/tags' is relative: written as '/cam0/tags'" in m for m in plain.mapped)
    bag = BagInfo(tmp_path / "x.bag", (TopicInfo("cam0/tags", "apriltag_msgs/msg/ApriltagArrayStamped", 3),))
    assert import_tagslam(files, bag).tag_topics == {"cam0": "cam0/tags"}
    with pytest.raises(BagError) as e:
        import_tagslam(files, BagInfo(tmp_path / "x.bag", (TopicInfo("/other", "std_msgs/msg/String", 1),)))
    assert str(e.value) == (
        f"{tmp_path / 'x.bag'}: cam0's tag topic 'cam0/tags' is not in the bag (with or "
        "without a leading slash); it holds: /other"
    )


def test_what_the_importer_maps_and_what_it_reports(tmp_path: Path) -> None:
    from tagvio.interop.tagslam import import_tagslam

    bodies = """\
 - lab:
     is_static: true
     default_tag_size: 0.2
     type: simple
     ignore_tags: [7, 8, 9]
     max_hamming_distance: 1
     pose: {position: {x: 0, y: 0, z: 0}, rotation: {x: 0, y: 0, z: 0},
            position_noise: {x: 1.0e-4, y: 1.0e-4, z: 1.0e-4},
            rotation_noise: {x: 1.0e-5, y: 1.0e-5, z: 1.0e-5}}
     tags:
       - id: 9
         size: 0.1
 - cart:
     is_static: false
     type: simple
     default_tag_size: 0.1
     tags:
       - id: 20
 - rig:
     is_static: false
     type: simple
     fake_odom_translation_noise: 0.1
     fake_odom_rotation_noise: 0.05
"""
    extra = "default_body: lab\namnesia: true\nsquash:\n  - {camera: cam0, tags: [3]}\n"
    cams = CAMERAS + "  wiggle_rotation: 0.01\n  wiggle_translation: 0.01\n"
    r = import_tagslam(read_tagslam(_case(tmp_path, bodies, extra, cameras=cams)))
    src, est = r.run["source"], r.run["estimator"]
    # the default body's ignore_tags (9 is listed on a body: not affected), the moving cart's tags,
    # and TagSLAM's camera squash
    assert src["ignore_tags"] == [7, 8, 20, {"ids": [3], "camera": "cam0"}]
    assert est["tag_size_m"] == 0.2 and est["tag_sizes_m"] == {9: 0.1}
    # camera_poses.yaml's R: 1e-3 rad, 1e-2 m: estimated with that prior
    assert est["estimate_extrinsics"] == ["cam0"]
    assert est["extrinsic_prior_sigma_rot_rad"] == pytest.approx(1e-3)
    assert est["extrinsic_prior_sigma_pos_m"] == pytest.approx(1e-2)
    # fake odometry: the random walk, per-frame sigma over sqrt(dt) (0.1 s assumed without the bag)
    assert est["motion_sigma_pos"] == pytest.approx(0.1 / np.sqrt(0.1))
    assert src["topics"]["ground_truth"] == "" and r.run["frontend"]["families"] == ["tag36h11"]
    assert set(r.unsupported) >= {
        "moving bodies cart: tagvio estimates one moving body (the rig 'rig'); their tags are ignored "
        "(source.ignore_tags)",
        "amnesia: true (TagSLAM forgets the graph at every frame); tagvio estimates as usual",
        "bodies.lab.max_hamming_distance: tagvio's detection records carry no Hamming distance",
        "cam0.wiggle_rotation/wiggle_translation: tagvio's extrinsics are rigid, they do not wiggle per "
        "frame",
    }


def test_camera_names_become_kalibrs(tmp_path: Path) -> None:
    from tagvio.interop.tagslam import import_tagslam, write_import
    from tagvio.io.kalibr import read_kalibr_camchain

    two = CAMERAS.replace("cam0:", "right:") + CAMERAS.replace("cam0:", "left:").replace(
        "cam0/tags", "cam1/tags"
    )
    poses = POSES.replace("cam0:", "left:")
    files = read_tagslam(_case(tmp_path, RIG, cameras=two, poses=poses))
    r = import_tagslam(files)
    assert r.run["cameras"] == ["cam0", "cam1"] and r.extrinsics_unknown == ("cam0",)
    assert "camera 'right' is 'cam0' (Kalibr's camchain names cameras cam0, cam1, ...)" in r.mapped
    write_import(r, tmp_path / "out", tmp_path)
    cams = read_kalibr_camchain(tmp_path / "out" / "camchain.yaml")
    assert [c.name for c in cams] == ["cam0", "cam1"]
    np.testing.assert_allclose(cams[1].T_b_c[:3, 3], [0.1, 0, 0])  # left's pose, now cam1
    # cameras listed cam1 first are written in Kalibr's order
    swapped = CAMERAS.replace("cam0:", "cam1:") + CAMERAS.replace("cam0/tags", "x/tags")
    r2 = import_tagslam(read_tagslam(_case(tmp_path, RIG, cameras=swapped)))
    assert [c.name for c in r2.cameras] == ["cam0", "cam1"] and r2.run["cameras"] == ["cam0", "cam1"]
