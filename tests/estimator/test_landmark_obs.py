"""The map point model's observation table: tracks, compaction, and the vectorized reprojection
errors against gtsam's projection factors."""

from __future__ import annotations

import gtsam
import numpy as np

from tagvio.estimator.config import EstimatorConfig
from tagvio.estimator.landmark_obs import (
    ObservationTable,
    Track,
    projection_factor_maker,
    reprojection_errors,
)
from tagvio.estimator.statics import StaticRegistry
from tagvio.geometry.gtsam_adapter import calibration_from_camera
from tagvio.sim.recording import generate
from tagvio.sim.scenario import load_scenario


def test_track_pops_states_and_keeps_by_mask() -> None:
    tr = Track()
    for r, p in ((4, 10), (7, 11), (9, 12)):
        tr.append(r, p)
    assert tr.pop_pose(99) is None and len(tr) == 3
    assert tr.pop_pose(11) == 7 and tr.rows == [4, 9] and tr.poses == [10, 12]
    assert tr.keep([False, True]) == [4] and tr.rows == [9] and tr.poses == [12]


def test_compaction_renumbers_rows_in_order_and_grows() -> None:
    tab = ObservationTable(capacity=8)
    a, b = Track(), Track()
    r0 = tab.append(1, "cam0", np.arange(10.0).reshape(5, 2), np.zeros(3))
    r1 = tab.append(2, "cam1", np.full((3, 2), -1.0), np.ones(3))
    for k in (0, 2, 4):
        a.append(r0 + k, 1)
        tab.factor[r0 + k] = f"f{k}"
    b.append(r1 + 1, 2)
    tab.room(7, [a, b])  # 8 rows used, 4 live: compacted, then 11 needed: grown
    assert tab.n == 4 and tab.capacity >= 11 and 2 * (4 + 7) <= tab.capacity
    assert a.rows == [0, 1, 2] and b.rows == [3]
    np.testing.assert_array_equal(tab.uv[a.rows], [[0.0, 1.0], [4.0, 5.0], [8.0, 9.0]])
    assert [tab.factor[r] for r in a.rows] == ["f0", "f2", "f4"] and tab.factor[3] is None
    assert tab.cameras[tab.cam[3]] == "cam1" and tab.pose[3] == 2 and np.all(tab.c_w[3] == 1.0)
    assert tab.append(3, "cam0", np.zeros((7, 2)), np.zeros(3)) == 4


def test_reprojection_errors_equal_the_projection_factors() -> None:
    """Pixel error norms of the vectorized pass equal gtsam's factors' unwhitened errors (radtan
    camera, body_P_sensor), at two poses."""
    rec = generate(load_scenario("default"), seed=0, duration_s=0.5)
    cfg = EstimatorConfig()
    statics = StaticRegistry(rec.rig, rec.tag_map, cfg)
    cal = rec.rig.cameras[0]
    T_b_c = np.asarray(cal.T_b_c)
    rng = np.random.default_rng(2)
    tab = ObservationTable()
    values = gtsam.Values()
    make = projection_factor_maker(calibration_from_camera(cal.camera), None, T_b_c,
                                   gtsam.noiseModel.Isotropic.Sigma(2, 1.0))
    rows, p_w, ref = [], [], []
    for i, T in enumerate((rec.pose_at(int(rec.frame_times_ns["cam0"][0])), rec.pose_at(int(2e8)))):
        X = int(gtsam.symbol("x", i))
        values.insert(X, gtsam.Pose3(T))
        T_w_c = T @ T_b_c
        p_c = np.c_[rng.uniform(-1, 1, (6, 2)), rng.uniform(2, 5, 6)]
        uv, _ = cal.camera.project(p_c)
        uv = uv + rng.normal(0, 2.0, uv.shape)
        pw = p_c @ T_w_c[:3, :3].T + T_w_c[:3, 3]
        r0 = tab.append(X, cal.name, uv, T_w_c[:3, 3])
        for k in range(6):
            Lk = int(gtsam.symbol("l", 10 * i + k))
            values.insert(Lk, pw[k])
            ref.append(np.linalg.norm(make(uv[k], X, Lk).unwhitenedError(values)))
        rows.extend(range(r0, r0 + 6))
        p_w.append(pw)
    err = reprojection_errors(tab, np.asarray(rows[::-1]), np.concatenate(p_w)[::-1], values, statics)
    np.testing.assert_allclose(err, np.asarray(ref)[::-1], rtol=1e-9, atol=1e-9)
    # a point 3 m behind the camera of the first row (the second pose's) does not project
    T_w_c = values.atPose3(int(tab.pose[rows[-1]])).matrix() @ T_b_c
    behind = reprojection_errors(tab, np.asarray(rows[-1:]), (T_w_c[:3, 3] - 3 * T_w_c[:3, 2])[None],
                                 values, statics)
    assert np.isinf(behind[0])
