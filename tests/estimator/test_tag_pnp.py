"""The camera pose the mutually consistent tags agree on (tags off their given pose left out)."""

from __future__ import annotations

import numpy as np

from tagvio.estimator.tag_pnp import consistent_tags_pose, per_tag_rms_px
from tagvio.geometry.camera import PinholeCamera
from tagvio.geometry.lie import se3_exp
from tagvio.io.tagmap import tag_corners

CAM = PinholeCamera(752, 480, 460.0, 460.0, 376.0, 240.0)
T_C_W = se3_exp(np.array([0.1, -0.2, 0.05, 0.2, -0.1, 3.0]))  # the true camera pose


def _scene(offsets: list[np.ndarray]) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Tags on a wall in front of the camera; corners seen at the true poses, world points at the
    given (true pose + ``offsets[m]`` (3,)) ones."""
    P_w, uv = [], []
    for m, off in enumerate(offsets):
        T_w_t = se3_exp(np.array([0.0, 0.3 * m - 0.4, 0.0, 0.35 * m - 0.6, 0.1 * m - 0.2, 0.0]))
        P = tag_corners(0.16) @ T_w_t[:3, :3].T + T_w_t[:3, 3]
        p_c = P @ T_C_W[:3, :3].T + T_C_W[:3, 3]
        px, ok = CAM.project(p_c)
        assert ok.all()
        P_w.append(P + off)
        uv.append(px)
    return P_w, uv


def test_tags_off_their_pose_are_left_out() -> None:
    offs = [np.zeros(3), np.array([0.5, 0.0, 0.0]), np.zeros(3), np.array([0.0, -0.3, 0.4]), np.zeros(3)]
    P_w, uv = _scene(offs)
    res = consistent_tags_pose(CAM, P_w, uv, 5.0)
    assert res is not None
    T, rms, inl = res
    assert inl == [0, 2, 4] and rms < 1e-6
    np.testing.assert_allclose(T, T_C_W, atol=1e-8)
    r = per_tag_rms_px(CAM, T, np.stack(P_w), np.stack(uv))
    assert r[1] > 40 and r[3] > 40


def test_fixed_tags_outvote_a_board_of_prior_tags_moved_together() -> None:
    shift = np.array([0.0, 0.4, 0.2])
    offs = [np.zeros(3), shift, shift, shift]  # three prior tags moved as one board
    P_w, uv = _scene(offs)
    res = consistent_tags_pose(CAM, P_w, uv, 5.0, fixed=[True, False, False, False])
    assert res is not None and res[2] == [0]
    np.testing.assert_allclose(res[0], T_C_W, atol=1e-6)
    res = consistent_tags_pose(CAM, P_w, uv, 5.0)  # without the flags the majority wins
    assert res is not None and res[2] == [1, 2, 3]
