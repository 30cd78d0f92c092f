"""The map point model's observation table: tracks, compaction, and the vectorized reprojection
errors against gtsam's projection factors."""

from __future__ import annotations

import dataclasses

import gtsam
import numpy as np

from tagvio.estimator.config import EstimatorConfig
from tagvio.estimator.landmark_obs import (
    ObservationTable,
    Track,
    UndistortedObservations,
    camera_factor_maker,
    projection_factor_calibration,
    projection_factor_maker,
    reprojection_errors,
)
from tagvio.estimator.statics import StaticRegistry
from tagvio.geometry.camera import PinholeCamera
from tagvio.geometry.gtsam_adapter import calibration_from_camera
from tagvio.geometry.lie import se3_exp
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


K3_CAMERA = PinholeCamera(752, 480, 458.654, 457.296, 367.215, 248.375, "radtan",
                          (-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05, 0.02))


def _k3_case(n: int, seed: int):  # type: ignore[no-untyped-def]
    """Points over the whole k3 image in front of a camera at a random pose; pixels with 1 px noise."""
    rng = np.random.default_rng(seed)
    T_w_b = se3_exp(np.r_[rng.normal(0, 0.3, 3), rng.normal(0, 1.0, 3)])
    T_b_c = se3_exp(np.r_[0.02, -0.01, 0.03, 0.05, 0.01, -0.02])
    T_w_c = T_w_b @ T_b_c
    px = np.c_[rng.uniform(10, 742, n), rng.uniform(10, 470, n)]
    p_c = K3_CAMERA.unproject(px) * rng.uniform(1.0, 8.0, (n, 1))
    p_w = p_c @ T_w_c[:3, :3].T + T_w_c[:3, 3]
    uv = K3_CAMERA.project(p_c)[0] + rng.normal(0.0, 1.0, (n, 2))
    return T_w_b, T_b_c, p_w, uv


def test_k3_observations_are_undistorted_with_the_pixel_noise_carried_through() -> None:
    """A radtan camera with k3 (no gtsam calibration): the unit-camera factor on the undistorted
    observation has the whitened error of the pixel residual over sigma (to 0.5 % of it, the second
    order of a 1-2 px residual at the image corners; 2.4 % for a 25 px outlier), its landmark
    Jacobian has the Gram matrix of the pixel residual's, and the Huber weight acts on the pixel
    error."""
    sigma, k = 0.5, 1.345
    T_w_b, T_b_c, p_w, uv = _k3_case(40, 3)
    uv[0] += 25.0  # an outlier
    tab = ObservationTable()
    X = int(gtsam.symbol("x", 0))
    r0 = tab.append(X, "cam0", uv, np.zeros(3))
    cal = projection_factor_calibration(K3_CAMERA, "cam0", sigma, k)
    assert isinstance(cal, UndistortedObservations)
    for ext_key in (None, int(gtsam.symbol("e", 0))):
        make = camera_factor_maker(cal, ext_key, T_b_c, gtsam.noiseModel.Unit.Create(2), tab)
        values = gtsam.Values()
        values.insert(X, gtsam.Pose3(T_w_b))
        if ext_key is not None:
            values.insert(ext_key, gtsam.Pose3(T_b_c))
        T_c_w = np.linalg.inv(T_w_b @ T_b_c)
        for i in range(uv.shape[0]):
            Li = int(gtsam.symbol("l", i))
            values.insert(Li, p_w[i])
            f = make(tab.uv[r0 + i], X, Li)
            p_c = T_c_w[:3, :3] @ p_w[i] + T_c_w[:3, 3]
            e_px = K3_CAMERA.project(p_c[None])[0][0] - uv[i]
            e = np.linalg.norm(e_px) / sigma
            white = f.noiseModel().noise().whiten(f.unwhitenedError(values))  # before the Huber weight
            tol = 5e-3 if i else 0.05  # second order in the residual: 0.15 % at 1.8 px, 2.4 % at 25
            np.testing.assert_allclose(np.linalg.norm(white), e, rtol=tol)
            rho = 0.5 * e * e if e <= k else k * (e - 0.5 * k)  # Huber's cost of the pixel error
            np.testing.assert_allclose(f.error(values), rho, rtol=2 * tol)
            # the whitened landmark Jacobian against the pixel residual's (central differences)
            A = f.linearize(values).jacobian()[0][:, -3:]
            Jn = np.zeros((2, 3))
            for j in range(3):
                d = np.zeros(3)
                d[j] = 1e-6
                hi = K3_CAMERA.project((T_c_w[:3, :3] @ (p_w[i] + d) + T_c_w[:3, 3])[None])[0][0]
                lo = K3_CAMERA.project((T_c_w[:3, :3] @ (p_w[i] - d) + T_c_w[:3, 3])[None])[0][0]
                Jn[:, j] = (hi - lo) / 2e-6
            w = 1.0 if e <= k else k / e  # IRLS weight: the Gram matrix is w J^T J / sigma^2
            G = w * Jn.T @ Jn / sigma**2
            np.testing.assert_allclose(A.T @ A, G, rtol=3 * tol, atol=3 * tol * np.abs(G).max())


def test_k3_undistortion_is_batched_over_the_table_and_survives_compaction() -> None:
    """Rows appended since the last lookup are undistorted together; after a compaction (rows
    renumbered) or for another table (a reset) the cache is rebuilt; a pixel not in the table
    is undistorted alone; one without a preimage gets a factor of no weight."""
    _, _, _, uv = _k3_case(30, 4)
    cal = UndistortedObservations(K3_CAMERA, "cam0", 0.5, 1.345)
    tab = ObservationTable(capacity=32)
    r0 = tab.append(1, "cam0", uv[:20], np.zeros(3))
    tab.append(1, "cam1", uv[20:], np.zeros(3))  # another camera's rows are not looked at
    xn, _ = cal.lookup(tab.uv[r0 + 5], tab)
    np.testing.assert_allclose(xn, K3_CAMERA.undistort(uv[5:6])[0], rtol=0, atol=1e-14)
    assert len(cal._cache) == 20  # the camera's rows at once
    a, b = Track(), Track()
    for r in range(0, 20, 2):
        a.append(r, 1)
    tab.room(20, [a, b])  # compacted: 10 live rows
    assert tab.compactions == 1
    r1 = tab.append(2, "cam0", uv[20:], np.zeros(3))
    xn, _ = cal.lookup(tab.uv[r1], tab)
    np.testing.assert_allclose(xn, K3_CAMERA.undistort(uv[20:21])[0], rtol=0, atol=1e-14)
    assert len(cal._cache) == 20  # forgotten, then the 10 live rows and the 10 new
    other = ObservationTable()
    other.append(3, "cam0", uv[:3], np.zeros(3))
    cal.lookup(uv[1], other)
    assert len(cal._cache) == 3
    xn, _ = cal.lookup(np.array([300.0, 200.0]), other)  # not a row: alone
    np.testing.assert_allclose(xn, K3_CAMERA.undistort([[300.0, 200.0]])[0], rtol=0, atol=1e-14)
    narrow = dataclasses.replace(K3_CAMERA, dist_coeffs=(-0.28, 0.074, 0.0, 0.0, -0.02))
    assert narrow.max_radius2 < 2.0
    far = np.array([-1e4, -1e4])  # far outside the monotonic range: no preimage
    xn, noise = UndistortedObservations(narrow, "cam0", 0.5, 1.345).lookup(far, other)
    assert np.all(xn == 0.0) and np.allclose(noise.sigmas(), 1e6)


def test_cameras_with_a_gtsam_calibration_keep_it() -> None:
    for cam in (dataclasses.replace(K3_CAMERA, dist_coeffs=K3_CAMERA.dist_coeffs[:4]),
                PinholeCamera(640, 480, 400.0, 400.0, 320.0, 240.0)):
        cal = projection_factor_calibration(cam, "cam0", 0.5, 1.345)
        assert type(cal) is type(calibration_from_camera(cam))
