"""The ``condition`` step's vectorized information equals gtsam's linearization of the projection
factors (Huber-robust, body_P_sensor) with the pose held fixed, inliers and an outlier alike."""

from __future__ import annotations

import gtsam
import numpy as np

from tagvio.estimator.conditioning import condition_priors
from tagvio.geometry.camera import PinholeCamera
from tagvio.geometry.gtsam_adapter import calibration_from_camera
from tagvio.geometry.lie import se3_exp


def test_information_matches_gtsam_linearization() -> None:
    rng = np.random.default_rng(4)
    cam = PinholeCamera(752, 480, 458.0, 457.0, 367.0, 248.0, "radtan", (-0.28, 0.07, 0.0002, 0.00002))
    T_w_b = se3_exp(np.r_[0.1, -0.2, 0.05, 0.3, 0.1, 1.0])
    T_b_c = se3_exp(np.r_[-1.2, 0.0, -1.5, 0.05, -0.02, 0.01])
    T_w_c = T_w_b @ T_b_c
    p_c_true = np.c_[rng.uniform(-1, 1, (4, 2)), rng.uniform(2.0, 4.0, 4)]
    p_w = p_c_true @ T_w_c[:3, :3].T + T_w_c[:3, 3]
    p0 = p_w + rng.normal(0, 0.0005, p_w.shape)  # the estimates, off the truth
    uv, _ = cam.project(p_c_true)
    uv = uv + rng.normal(0, 0.05, uv.shape)
    uv[2] += 8.0  # an outlier: Huber's weight k / |e|
    sigma, k = 0.5, 1.345
    prior_info = np.tile(np.eye(3) * 1e-2, (4, 1, 1))
    prior_mean = p0 + 0.05
    obs = [(j, "cam0", uv[j]) for j in range(4)] + [(0, "cam0", uv[0] + 0.2)]  # landmark 0 twice

    def rows(o: list) -> tuple:  # type: ignore[type-arg]
        return [j for j, _, _ in o], [c for _, c, _ in o], np.array([z for _, _, z in o])

    info, mean = condition_priors(prior_info, prior_mean, p0, *rows(obs), {"cam0": T_w_c}, {"cam0": cam},
                                  sigma, k, 1.0)

    K = calibration_from_camera(cam)
    noise = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(k),
                                           gtsam.noiseModel.Isotropic.Sigma(2, sigma))
    X, L = gtsam.symbol("x", 0), [gtsam.symbol("l", j) for j in range(4)]
    values = gtsam.Values()
    values.insert(X, gtsam.Pose3(T_w_b))
    for j in range(4):
        values.insert(L[j], p0[j])
    info_ref = prior_info.copy()
    vec_ref = np.einsum("nij,nj->ni", prior_info, prior_mean)
    for j, _, z in obs:
        f = gtsam.GenericProjectionFactorCal3DS2(z, noise, X, L[j], K, False, False, gtsam.Pose3(T_b_c))
        Ab = np.asarray(f.linearize(values).augmentedJacobian())
        A, b = Ab[:, 6:9], Ab[:, -1]  # the point's columns (the pose's are 0-5)
        info_ref[j] += A.T @ A
        vec_ref[j] += A.T @ (A @ p0[j] + b)
    np.testing.assert_allclose(info, info_ref, rtol=1e-6)
    np.testing.assert_allclose(mean, np.linalg.solve(info_ref, vec_ref[:, :, None])[:, :, 0], atol=1e-7)
    # the outlier's information is down-weighted by Huber (k / |e| ~ 0.08), the inliers' not; a
    # landmark seen twice gets both observations' information
    args = ({"cam0": T_w_c}, {"cam0": cam}, sigma)
    plain, _ = condition_priors(prior_info, prior_mean, p0, *rows(obs), *args, 1e9, 1.0)
    gain = np.trace(info - prior_info, axis1=1, axis2=2) / np.trace(plain - prior_info, axis1=1, axis2=2)
    assert gain[2] < 0.2 and np.allclose(gain[[0, 1, 3]], 1.0)
    once, _ = condition_priors(prior_info, prior_mean, p0, *rows(obs[:4]), *args, k, 1.0)
    np.testing.assert_allclose(info[0] - prior_info[0], 2 * (once[0] - prior_info[0]), rtol=1e-9)
