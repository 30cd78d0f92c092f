"""source.odometry_frame (TagSLAM's T_body_odom): the odometry's relative motions in the body frame."""

from __future__ import annotations

import numpy as np

from tagvio.geometry.lie import se3_exp, se3_from_pos_quat_xyzw, se3_inv, se3_to_pos_quat_xyzw
from tagvio.io.trajectory import Trajectory
from tagvio.pipeline.setup import body_poses_of_odometry


def test_relative_motions_are_conjugated_by_t_body_odom() -> None:
    rng = np.random.default_rng(2)
    P = se3_exp(rng.normal(size=(6, 6)))  # poses of the odometry's frame
    p, q = se3_to_pos_quat_xyzw(P)
    T_bo = se3_exp(np.array([0.01, -0.02, 3.1, 0.0107, 0.0, 0.0]))  # test_21's: about pi around z
    bp, bq = se3_to_pos_quat_xyzw(T_bo)
    out = body_poses_of_odometry(Trajectory(np.arange(6, dtype=np.int64), p, q), (*bp, *bq))
    B = se3_from_pos_quat_xyzw(out.p, out.q_xyzw)
    for k in range(5):
        d_body = se3_inv(B[k]) @ B[k + 1]
        d_odom = se3_inv(P[k]) @ P[k + 1]
        np.testing.assert_allclose(d_body, T_bo @ d_odom @ se3_inv(T_bo), atol=1e-9)  # TagSLAM's rule
