"""estimator.tag_boards: tags of a board of unknown pose estimated as one rigid body."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from tagvio.errors import ConfigError
from tagvio.estimator.boards import board_of_tags, tie_factor
from tagvio.estimator.config import EstimatorConfig
from tagvio.estimator.statics import StaticRegistry
from tagvio.geometry.camera import PinholeCamera
from tagvio.geometry.lie import se3_exp, se3_from_pos_quat_xyzw, se3_inv
from tagvio.io.calibration import CameraCalibration, SensorRig
from tagvio.io.tagmap import TagMap, TagSpec

C = float(np.cos(np.pi / 8))
S = float(np.sin(np.pi / 8))
BOARD = {
    "sigma_pos_m": 0.001,
    "sigma_rot_rad": 0.002,
    "tags": {
        10: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
        11: [0.15, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
        12: [0.0, 0.15, 0.02, 0.0, 0.0, S, C],  # 45 deg about z, off the plane
    },
}


def _rig() -> SensorRig:
    cam = PinholeCamera(640, 480, 500.0, 500.0, 320.0, 240.0)
    return SensorRig(None, (CameraCalibration("cam0", cam, np.eye(4)),))


def _layout(i: int) -> np.ndarray:
    v = BOARD["tags"][i]  # type: ignore[index]
    return se3_from_pos_quat_xyzw(np.asarray(v[:3]), np.asarray(v[3:]))


def test_a_boards_first_tag_brings_the_others_tied_by_the_layout() -> None:
    cfg = EstimatorConfig.from_dict(
        {"tag_size_m": 0.1, "tag_sizes_m": {12: 0.05}, "tag_boards": {"b": BOARD}}
    )
    reg = StaticRegistry(_rig(), TagMap((TagSpec("tag36h11", 0, 0.2, np.eye(4)),)), cfg)
    T_w_t11 = se3_exp(np.array([0.1, -0.2, 0.3, 1.0, 2.0, 3.0]))
    reg.add_tag(("tag36h11", 11), 0.1, T_w_t11)
    assert sorted(reg.variable_tags) == [("tag36h11", 10), ("tag36h11", 11), ("tag36h11", 12)]
    assert reg.tag_size(("tag36h11", 12)) == 0.05  # its own size (estimator.tag_sizes_m)
    T_w_board = T_w_t11 @ se3_inv(_layout(11))
    for i in (10, 12):  # initialized through the layout
        np.testing.assert_allclose(reg.tag_pose(("tag36h11", i)), T_w_board @ _layout(i), atol=1e-12)
    values, factors = reg.take_pending()
    assert values.size() == 3 and len(factors) == 2
    # at the layout the ties cost nothing; a tag moved by 1 mm along x costs (1 / (sqrt 2 * 1))^2 / 2
    for f in factors:
        assert f.error(values) == pytest.approx(0.0, abs=1e-18)
    k10 = reg.variable_tags[("tag36h11", 10)]
    moved = gtsam.Values(values)
    moved.update(k10, gtsam.Pose3(values.atPose3(k10).matrix() @ se3_exp(np.array([0, 0, 0, 1e-3, 0, 0]))))
    costs = sorted(f.error(moved) for f in factors)
    assert costs[0] == pytest.approx(0.0, abs=1e-18) and costs[1] == pytest.approx(0.25, rel=1e-6)
    # a tag not on a board is unaffected
    reg.add_tag(("tag36h11", 30), 0.1, np.eye(4))
    assert len(reg.variable_tags) == 4 and len(reg.take_pending()[1]) == 0


def test_the_tie_of_two_tags_is_their_relative_pose_with_sqrt2_sigmas() -> None:
    board = board_of_tags(EstimatorConfig(tag_boards={"b": BOARD}).tag_boards)[12]
    f = tie_factor(board, 1, 2, 10, 12)
    np.testing.assert_allclose(f.measured().matrix(), _layout(12), atol=1e-12)
    np.testing.assert_allclose(
        f.noiseModel().sigmas(), np.sqrt(2) * np.array([0.002] * 3 + [0.001] * 3), rtol=1e-12
    )


def test_boards_round_trip_and_bad_boards_are_named() -> None:
    cfg = EstimatorConfig.from_dict({"tag_boards": {"b": BOARD}})
    assert EstimatorConfig.from_dict(cfg.to_dict()) == cfg
    # ids as text (summary.json's echo) read back as ids
    text = {"b": {**BOARD, "tags": {str(k): v for k, v in BOARD["tags"].items()}}}  # type: ignore[attr-defined]
    assert EstimatorConfig.from_dict({"tag_boards": text}) == cfg
    cases = [
        ({"b": {"tags": {1: [0, 0, 0, 0, 0, 0, 1]}}},
         "estimator.tag_boards.b needs tags: {id: [x, y, z, qx, qy, qz, qw]} with at least two tags"),
        ({"b": {"tags": {1: [0, 0, 0, 0, 0, 0, 1], 2: [0, 0, 0, 0, 0, 0, 2]}}},
         "estimator.tag_boards.b.tags.2: the quaternion has norm 2; it must be a unit quaternion"),
        ({"b": {"tags": {1: [0, 0, 0, 0, 0, 0, 1], 2: [0, 0, 0]}}},
         "estimator.tag_boards.b.tags.2 must be [x, y, z, qx, qy, qz, qw] (T_board_tag), got [0, 0, 0]"),
        ({"a": BOARD, "b": BOARD},
         "estimator.tag_boards.b.tags: tag 10 is also on board 'a'; a tag is on one board"),
        ({"b": {**BOARD, "sigma": 1}},
         "estimator.tag_boards.b: unknown key(s) sigma; known: sigma_pos_m, sigma_rot_rad, tags"),
        ({"b": {**BOARD, "sigma_pos_m": -1}},
         "estimator.tag_boards.b.sigma_pos_m must be a number >= 0, got -1"),
    ]
    for value, message in cases:
        with pytest.raises(ConfigError) as e:
            EstimatorConfig.from_dict({"tag_boards": value}, source="run.yaml")
        assert str(e.value) == f"run.yaml: {message}"
