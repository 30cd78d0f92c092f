"""Camera intrinsics as a parameter block: gtsam's calibration Jacobians against numeric
derivatives of the pixels, the tag corner and map point factors on the block against numeric
derivatives through the registry's retract, and the prior."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from tagvio.errors import EstimatorError
from tagvio.estimator.intrinsics import (
    camera_at,
    intrinsics_names,
    intrinsics_prior,
    intrinsics_vector,
    make_map_point_factor,
    pixel_jacobian_intrinsics,
)
from tagvio.estimator.keys import TIME_OFFSET, E, K, T, V, X
from tagvio.estimator.landmarks import L
from tagvio.estimator.params import PARAMS
from tagvio.estimator.tag_factor import TagCornerFactorData, TimeOffsetTerm, make_tag_corner_factor
from tagvio.geometry.camera import PinholeCamera
from tagvio.geometry.lie import se3_exp
from tagvio.io.tagmap import tag_corners

CAMERAS = {
    "radtan": PinholeCamera(752, 480, 458.0, 457.0, 367.0, 248.0, "radtan", (-0.28, 0.07, 2e-4, 1.8e-5)),
    "radtan-k3": PinholeCamera(752, 480, 458.0, 457.0, 367.0, 248.0, "radtan",
                               (-0.28, 0.07, 2e-4, 1.8e-5, 0.02)),
    "equidistant": PinholeCamera(752, 480, 460.0, 459.0, 370.0, 250.0, "equidistant",
                                 (0.01, -0.003, 0.002, -0.0005)),
    "pinhole": PinholeCamera(640, 480, 500.0, 501.0, 320.0, 240.0),
}


def _numeric(f, v: gtsam.Values, key: int, eps: float = 1e-6) -> np.ndarray:
    """d whitened error / d local coordinates of ``key`` by central differences through retract."""
    kind = PARAMS.of(key)
    x0 = kind.read(v, key)
    cols = []
    for j in range(kind.tangent_dim(x0)):
        d = np.zeros(kind.tangent_dim(x0))
        d[j] = eps
        vp, vm = gtsam.Values(v), gtsam.Values(v)
        vp.update(key, kind.retract(x0, d))
        vm.update(key, kind.retract(x0, -d))
        cols.append((f.whitenedError(vp) - f.whitenedError(vm)) / (2 * eps))
    return np.stack(cols, axis=1)


def _check_jacobians(f, v: gtsam.Values, keys: list[int]) -> None:
    A, _ = f.linearize(v).jacobian()
    col = 0
    for key in keys:
        num = _numeric(f, v, key)
        ana = A[:, col:col + num.shape[1]]
        scale = np.maximum(1.0, np.abs(num))
        np.testing.assert_allclose(ana / scale, num / scale, atol=2e-5, err_msg=PARAMS.of(key).name)
        col += num.shape[1]
    assert col == A.shape[1]


@pytest.mark.parametrize("name", list(CAMERAS))
def test_gtsam_calibration_jacobian_matches_numeric_derivative_of_the_pixels(name: str) -> None:
    cam = CAMERAS[name]
    rng = np.random.default_rng(0)
    p = np.c_[rng.uniform(-0.6, 0.6, (8, 2)), np.ones(8)] * rng.uniform(1, 3, (8, 1))
    J = pixel_jacobian_intrinsics(cam, p[:, :2] / p[:, 2:])
    th = intrinsics_vector(cam)
    assert J.shape == (8, 2, th.shape[0]) and len(intrinsics_names(cam)) == th.shape[0]
    for i in range(th.shape[0]):
        h = 1e-6 * max(1.0, abs(th[i]))
        e = np.zeros_like(th)
        e[i] = h
        num = (camera_at(cam, th + e).project(p)[0] - camera_at(cam, th - e).project(p)[0]) / (2 * h)
        np.testing.assert_allclose(J[:, :, i], num, atol=1e-6 * max(1.0, float(np.abs(num).max())))


def test_intrinsics_names_follow_the_model() -> None:
    assert intrinsics_names(CAMERAS["radtan-k3"]) == ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")
    assert intrinsics_names(CAMERAS["equidistant"])[4:] == ("k1", "k2", "k3", "k4")
    with pytest.raises(EstimatorError, match="intrinsics block of 5 values for a radtan camera with 4"):
        camera_at(CAMERAS["radtan"], np.ones(5))


def _tag_scene(cam: PinholeCamera, rng: np.random.Generator):
    T_w_b = se3_exp(np.r_[rng.normal(0, 0.1, 3), 0.1, -0.2, 0.05])
    T_b_c = se3_exp(np.r_[0.02, -0.01, 0.03, 0.05, 0.01, -0.02])
    T_w_c = T_w_b @ T_b_c
    tags = []
    for k in range(2):
        T_c_t = se3_exp(np.r_[np.pi + rng.normal(0, 0.2), rng.normal(0, 0.2), 0.0, 0.0, 0.0, 0.0])
        T_c_t[:3, 3] = [0.3 * (k - 0.5), 0.1 * rng.normal(), 1.0 + 0.3 * k]
        tags.append(T_w_c @ T_c_t)
    P = np.concatenate([tag_corners(0.16)] * 2)
    T_c_w = np.linalg.inv(T_w_c)
    p_w = np.concatenate([tag_corners(0.16) @ Tt[:3, :3].T + Tt[:3, 3] for Tt in tags])
    uv = cam.project(p_w @ T_c_w[:3, :3].T + T_c_w[:3, 3])[0] + rng.normal(0, 1.0, (8, 2))
    return T_w_b, T_b_c, tags, P, uv


@pytest.mark.parametrize("name", list(CAMERAS))
@pytest.mark.parametrize("time_offset", [False, True], ids=["no-offset", "offset"])
def test_tag_corner_factor_on_intrinsics_jacobians_match_numeric(name: str, time_offset: bool) -> None:
    cam = CAMERAS[name]
    rng = np.random.default_rng(4)
    T_w_b, T_b_c, tags, P, uv = _tag_scene(cam, rng)
    to = TimeOffsetTerm(TIME_OFFSET, V(0), np.array([0.3, -0.2, 0.5])) if time_offset else None
    data = TagCornerFactorData(
        camera=cam, uv=uv, P_t=P, tag_slot=np.repeat(np.arange(2), 4), tag_T_w_t=(tags[0], None),
        tag_keys=(None, T(1)), T_b_c=T_b_c, extrinsic_key=E(0), pose_key=X(0), time_offset=to,
        intrinsics_key=K(0),
    )
    f = make_tag_corner_factor(data, sigma_px=0.7, huber_k=1e9)
    v = gtsam.Values()
    v.insert(X(0), gtsam.Pose3(T_w_b))
    v.insert(E(0), gtsam.Pose3(T_b_c))
    v.insert(T(1), gtsam.Pose3(tags[1]))
    theta = intrinsics_vector(cam) * (1.0 + 0.02 * rng.normal(size=4 + len(cam.dist_coeffs)))
    v.insert(K(0), theta)
    keys = [X(0), E(0), T(1), K(0)]
    if to is not None:
        v.insert(V(0), np.array([0.4, -0.3, 0.1]))
        v.insert(TIME_OFFSET, np.array([0.012]))
        keys = [X(0), V(0), TIME_OFFSET, E(0), T(1), K(0)]
    assert [int(k) for k in f.keys()] == keys
    _check_jacobians(f, v, keys)
    # the factor projects at the variable: at the true intrinsics its error is that of a factor
    # with the calibration as a constant
    v.update(K(0), intrinsics_vector(cam))
    fixed = make_tag_corner_factor(
        TagCornerFactorData(camera=cam, uv=uv, P_t=P, tag_slot=data.tag_slot, tag_T_w_t=data.tag_T_w_t,
                            tag_keys=data.tag_keys, T_b_c=T_b_c, extrinsic_key=E(0), pose_key=X(0),
                            time_offset=to), sigma_px=0.7, huber_k=1e9)
    assert f.error(v) == pytest.approx(fixed.error(v), rel=1e-12)


@pytest.mark.parametrize("name", list(CAMERAS))
@pytest.mark.parametrize("estimated_extrinsics", [False, True], ids=["fixed-ext", "est-ext"])
def test_map_point_factor_on_intrinsics_jacobians_match_numeric(
    name: str, estimated_extrinsics: bool
) -> None:
    cam = CAMERAS[name]
    rng = np.random.default_rng(7)
    T_w_b = se3_exp(np.r_[0.1, -0.2, 0.3, 0.5, 0.2, -0.1])
    T_b_c = se3_exp(np.r_[0.02, -0.01, 0.03, 0.05, 0.01, -0.02])
    T_w_c = T_w_b @ T_b_c
    p_w = T_w_c[:3, :3] @ np.array([0.3, -0.2, 2.0]) + T_w_c[:3, 3]
    noise = gtsam.noiseModel.Isotropic.Sigma(2, 0.5)
    uv = np.array([400.0, 200.0])
    ext = E(0) if estimated_extrinsics else None
    f = make_map_point_factor(cam, uv, noise, X(0), L(3), K(0), ext_key=ext, T_b_c=None if ext else T_b_c)
    v = gtsam.Values()
    v.insert(X(0), gtsam.Pose3(T_w_b))
    if ext is not None:
        v.insert(ext, gtsam.Pose3(T_b_c))
    v.insert(L(3), p_w)
    v.insert(K(0), intrinsics_vector(cam) * (1.0 + 0.02 * rng.normal(size=4 + len(cam.dist_coeffs))))
    keys = [X(0)] + ([ext] if ext is not None else []) + [L(3), K(0)]
    _check_jacobians(f, v, keys)
    # residual: the projection at the variable minus the pixel, whitened by the noise model
    c = camera_at(cam, v.atVector(K(0)))
    T_c_w = np.linalg.inv(T_w_c)
    expect = (c.project((T_c_w[:3, :3] @ p_w + T_c_w[:3, 3])[None])[0][0] - uv) / 0.5
    np.testing.assert_allclose(f.whitenedError(v), expect, rtol=1e-12)


def test_map_point_behind_the_camera_gives_zero_rows() -> None:
    cam = CAMERAS["radtan"]
    f = make_map_point_factor(cam, np.array([1.0, 2.0]), gtsam.noiseModel.Unit.Create(2), X(0), L(0), K(0),
                              T_b_c=np.eye(4))
    v = gtsam.Values()
    v.insert(X(0), gtsam.Pose3())
    v.insert(L(0), np.array([0.0, 0.0, -1.0]))
    v.insert(K(0), intrinsics_vector(cam))
    A, b = f.linearize(v).jacobian()
    assert np.all(A == 0.0) and np.all(b == 0.0)


def test_prior_is_centred_on_the_calibration_with_the_configured_sigmas() -> None:
    cam = CAMERAS["radtan-k3"]
    prior = intrinsics_prior(K(0), cam, sigma_px=4.0, sigma_dist=0.05)
    v = gtsam.Values()
    theta = intrinsics_vector(cam)
    v.insert(K(0), theta)
    assert prior.error(v) == 0.0
    v.update(K(0), theta + np.r_[4.0, 0, 0, 0, 0.05, 0, 0, 0, 0])
    assert prior.error(v) == pytest.approx(0.5 * (1.0 + 1.0))


def test_map_point_factors_of_the_vo_model_take_the_block() -> None:
    from tagvio.estimator.landmark_obs import projection_factor_maker

    cam = CAMERAS["radtan-k3"]  # k3: no gtsam calibration, the block's factor still projects it
    noise = gtsam.noiseModel.Isotropic.Sigma(2, 0.5)
    make = projection_factor_maker(None, None, np.eye(4), noise, (cam, K(0)))
    f = make(np.array([300.0, 200.0]), X(0), L(5))
    assert [int(k) for k in f.keys()] == [X(0), L(5), K(0)]
    make_ext = projection_factor_maker(None, E(0), np.eye(4), noise, (cam, K(0)))
    assert [int(k) for k in make_ext(np.array([300.0, 200.0]), X(0), L(5)).keys()] == [X(0), E(0), L(5), K(0)]


def test_estimate_intrinsics_names_cameras_of_the_rig() -> None:
    from tagvio.errors import ConfigError
    from tagvio.estimator.config import EstimatorConfig
    from tagvio.estimator.statics import StaticRegistry
    from tagvio.io.calibration import CameraCalibration, SensorRig

    rig = SensorRig(None, (CameraCalibration("cam0", CAMERAS["radtan"], np.eye(4)),))
    with pytest.raises(EstimatorError, match=r"^estimator.estimate_intrinsics names camera\(s\) \['cam7'\] "
                       r"that the rig does not have; it has \['cam0'\]$"):
        StaticRegistry(rig, None, EstimatorConfig(estimate_intrinsics=("cam7",)))
    with pytest.raises(ConfigError, match=r"^estimator.estimate_intrinsics must be a list of camera names"):
        EstimatorConfig(estimate_intrinsics=(3,))  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"^estimator.intrinsics_prior_sigma_px must be a positive number"):
        EstimatorConfig(intrinsics_prior_sigma_px=0.0)
    assert EstimatorConfig.from_dict({"estimate_intrinsics": "cam0"}).estimate_intrinsics == ("cam0",)
    # the registry makes the block on first use: initial value the calibration, with its prior
    cfg = EstimatorConfig(estimate_intrinsics=("cam0",), intrinsics_prior_sigma_px=2.0)
    st = StaticRegistry(rig, None, cfg)
    assert st.intrinsics("cam0") == K(0) and st.intrinsics("cam0") == K(0)
    values, factors = st.take_pending()
    np.testing.assert_array_equal(values.atVector(K(0)), intrinsics_vector(CAMERAS["radtan"]))
    assert len(factors) == 1
    moved = intrinsics_vector(CAMERAS["radtan"]) + np.r_[2.0, 0, 0, 0, 0, 0, 0, 0]
    values.update(K(0), moved)
    assert factors[0].error(values) == pytest.approx(0.5)
    st.refresh(values)  # read back through the registry: the camera is at the estimate
    cal = st.camera("cam0")
    assert cal is not None and cal.camera.fx == pytest.approx(moved[0])
    np.testing.assert_array_equal(st.intrinsics_all()["cam0"], moved)
