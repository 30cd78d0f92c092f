"""project_points: world points through a posed camera (its Jacobians are checked against gtsam's
in tests/geometry/test_gtsam_adapter.py); here the frames and the bad input."""

from __future__ import annotations

import numpy as np
import pytest

from tagvio.errors import GeometryError
from tagvio.geometry.camera import PinholeCamera
from tagvio.geometry.lie import se3_exp
from tagvio.geometry.projection import project_points

CAM = PinholeCamera(640, 480, 400.0, 410.0, 320.0, 240.0, "radtan", (-0.2, 0.05, 0.001, -0.002, 0.01))


def test_world_points_project_like_camera_points() -> None:
    T_w_c = se3_exp(np.r_[0.1, -0.2, 0.3, 1.0, 2.0, -0.5])
    p_c = np.array([[0.1, -0.2, 2.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0]])
    p_w = p_c @ T_w_c[:3, :3].T + T_w_c[:3, 3]
    pr = project_points(CAM, T_w_c, p_w)
    uv, valid = CAM.project(p_c)
    np.testing.assert_allclose(pr.uv[:2], uv[:2], rtol=0, atol=1e-9)
    assert pr.valid.tolist() == valid.tolist() == [True, True, False]
    assert np.isnan(pr.uv[2]).all() and np.isnan(pr.J_pose[2]).all()
    assert pr.J_pose.shape == (3, 2, 6) and pr.J_point.shape == (3, 2, 3) and pr.J_params.shape == (3, 2, 9)


def test_bad_shapes_are_refused() -> None:
    with pytest.raises(GeometryError, match=r"project_points: T_w_c must have shape \(4, 4\), got \(3, 4\)"):
        project_points(CAM, np.eye(4)[:3], np.zeros((1, 3)))
    with pytest.raises(GeometryError, match=r"project_points: p_w must have shape \(N, 3\), got \(3,\)"):
        project_points(CAM, np.eye(4), np.zeros(3))
