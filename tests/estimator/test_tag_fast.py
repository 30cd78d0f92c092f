"""The fused error evaluation of the tag corner factor equals the general path (Huber on and
off, radtan with k3, equidistant and undistorted cameras) and defers to it for corners it does not
handle."""

from __future__ import annotations

import numpy as np
import pytest

from tagvio.estimator.tag_factor import (
    TagCornerFactorData,
    corner_points_w,
    huber_scale,
    tag_corner_residuals,
)
from tagvio.estimator.tag_fast import fused_pair
from tagvio.geometry.camera import PinholeCamera
from tagvio.geometry.lie import se3_exp
from tagvio.io.tagmap import tag_corners

RADTAN = PinholeCamera(752, 480, 458.0, 457.0, 367.0, 248.0, "radtan", (-0.28, 0.07, 2e-4, 1.8e-5, 0.01))
NONE = PinholeCamera(640, 480, 400.0, 401.0, 320.0, 240.0)
EQUI = PinholeCamera(752, 480, 460.0, 459.0, 370.0, 250.0, "equidistant", (0.01, -0.003, 0.002, -0.0005))


def _data(
    camera: PinholeCamera, rng: np.random.Generator, depth: float = 1.5
) -> tuple[TagCornerFactorData, np.ndarray]:
    T_w_b = se3_exp(np.r_[rng.normal(0, 0.1, 3), rng.normal(0, 0.2, 3)])
    T_b_c = se3_exp(np.r_[0.02, -0.01, 0.03, 0.05, 0.01, -0.02])
    T_w_c = T_w_b @ T_b_c
    tags = []
    for k in range(6):
        T_c_t = se3_exp(np.r_[np.pi + rng.normal(0, 0.2), rng.normal(0, 0.2), 0.0, 0.0, 0.0, 0.0])
        T_c_t[:3, 3] = [0.3 * (k % 3 - 1), 0.25 * (k // 3) - 0.1, depth + 0.1 * k]
        tags.append(T_w_c @ T_c_t)
    P = np.concatenate([tag_corners(0.16)] * len(tags))
    slot = np.repeat(np.arange(len(tags)), 4)
    data0 = TagCornerFactorData(camera, np.zeros((24, 2)), P, slot, tuple(tags), (None,) * 6, T_b_c, None, 0)
    p_w = corner_points_w(data0, tags)
    T_c_w = np.linalg.inv(T_w_c)
    uv, _ = camera.project(p_w @ T_c_w[:3, :3].T + T_c_w[:3, 3])
    uv = uv + rng.normal(0, 1.0, uv.shape)
    uv[3] += [25.0, -10.0]  # an outlier for the Huber loss
    data = TagCornerFactorData(camera, uv, P, slot, tuple(tags), (None,) * 6, T_b_c, None, 0)
    return data, T_w_b


def _general(data: TagCornerFactorData, T_w_b: np.ndarray, sigma: float, k: float) -> np.ndarray:
    p_w = corner_points_w(data, [T for T in data.tag_T_w_t if T is not None])
    r, _, _, _, _ = tag_corner_residuals(data, T_w_b, data.T_b_c, p_w, sigma, False)
    _, se = huber_scale(np.sqrt(np.sum(r * r, axis=1)), k)
    return (r * se[:, None]).reshape(-1)


@pytest.mark.parametrize("camera", [RADTAN, NONE, EQUI], ids=["radtan", "none", "equidistant"])
@pytest.mark.parametrize("huber_k", [1e9, 2.0])
def test_fused_error_equals_the_general_path(camera: PinholeCamera, huber_k: float) -> None:
    rng = np.random.default_rng(5)
    for _ in range(5):
        data, T_w_b = _data(camera, rng)
        p_w = corner_points_w(data, [T for T in data.tag_T_w_t if T is not None])
        f = fused_error(camera, data.uv, p_w, data.T_b_c, 0.7, huber_k)
        assert f is not None
        T = T_w_b @ se3_exp(rng.normal(0, 0.01, 6))
        out = f(T)
        assert out is not None
        np.testing.assert_allclose(out, _general(data, T, 0.7, huber_k), rtol=1e-12, atol=1e-10)
        if huber_k < 10:
            assert np.abs(out[6:8]).max() < np.abs(_general(data, T, 0.7, 1e9)[6:8]).max()  # outlier scaled


def test_fused_error_defers_for_corners_behind_the_camera_or_beyond_the_valid_range() -> None:
    rng = np.random.default_rng(1)
    data, T_w_b = _data(RADTAN, rng)
    p_w = corner_points_w(data, [T for T in data.tag_T_w_t if T is not None])
    f = fused_error(RADTAN, data.uv, p_w, data.T_b_c, 1.0, 2.0)
    assert f is not None
    flipped = T_w_b @ se3_exp(np.r_[0.0, np.pi, 0.0, 0.0, 0.0, 0.0])  # looks away: corners behind
    assert f(flipped) is None
    assert f(T_w_b) is not None
    # a radtan camera whose monotonic range ends inside the view: the corners beyond it defer
    narrow = PinholeCamera(752, 480, 458.0, 457.0, 367.0, 248.0, "radtan", (-6.0, 0.0, 0.0, 0.0, 0.0))
    assert narrow.max_radius2 < float(np.max(np.sum(_normalized(data, T_w_b) ** 2, axis=1)))
    g = fused_error(narrow, data.uv, p_w, data.T_b_c, 1.0, 2.0)
    assert g is not None and g(T_w_b) is None


def _normalized(data: TagCornerFactorData, T_w_b: np.ndarray) -> np.ndarray:
    T_c_w = np.linalg.inv(T_w_b @ data.T_b_c)
    p_w = corner_points_w(data, [T for T in data.tag_T_w_t if T is not None])
    p_c = p_w @ T_c_w[:3, :3].T + T_c_w[:3, 3]
    out: np.ndarray = p_c[:, :2] / p_c[:, 2:]
    return out


@pytest.mark.parametrize("camera", [RADTAN, NONE, EQUI], ids=["radtan", "none", "equidistant"])
@pytest.mark.parametrize("huber_k", [1e9, 2.0])
def test_fused_linearization_equals_the_general_path(camera: PinholeCamera, huber_k: float) -> None:
    rng = np.random.default_rng(8)
    for _ in range(5):
        data, T_w_b = _data(camera, rng)
        p_w = corner_points_w(data, [T for T in data.tag_T_w_t if T is not None])
        f = fused_linearization(camera, data.uv, p_w, data.T_b_c, 0.7, huber_k)
        assert f is not None
        T = T_w_b @ se3_exp(rng.normal(0, 0.01, 6))
        res = f(T)
        assert res is not None
        r, H, _, _, _ = tag_corner_residuals(data, T, data.T_b_c, p_w, 0.7, True)
        sw, _ = huber_scale(np.sqrt(np.sum(r * r, axis=1)), huber_k)
        np.testing.assert_allclose(res[0], (r * sw[:, None]).reshape(-1), rtol=1e-12, atol=1e-10)
        np.testing.assert_allclose(res[1], (H * sw[:, None, None]).reshape(-1, 6), rtol=1e-10, atol=1e-9)


def test_linearization_reuses_the_error_evaluations_projection_bitwise() -> None:
    """Gauss-Newton linearizes where it has just evaluated the error: the linearization then
    reuses that projection, with bitwise the numbers of a fresh one; the error is not changed
    by a later linearization, and another pose is projected anew."""
    rng = np.random.default_rng(9)
    data, T_w_b = _data(RADTAN, rng)
    p_w = corner_points_w(data, [T for T in data.tag_T_w_t if T is not None])
    args = (RADTAN, data.uv, p_w, data.T_b_c, 0.7, 2.0)
    fresh, warm = fused_pair(*args), fused_pair(*args)
    assert fresh is not None and warm is not None
    e = warm[0](T_w_b)
    a, b = fresh[1](T_w_b), warm[1](T_w_b)
    assert e is not None and a is not None and b is not None
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert np.array_equal(e, fresh[0](T_w_b)) and np.array_equal(warm[0](T_w_b), e)
    T2 = T_w_b @ se3_exp(np.full(6, 1e-3))
    c, d = fresh[1](T2), warm[1](T2)
    assert c is not None and d is not None and np.array_equal(c[1], d[1]) and not np.array_equal(c[1], b[1])


def fused_error(*args):  # type: ignore[no-untyped-def]
    pair = fused_pair(*args)
    return pair[0] if pair is not None else None


def fused_linearization(*args):  # type: ignore[no-untyped-def]
    pair = fused_pair(*args)
    return pair[1] if pair is not None else None


@pytest.mark.parametrize("camera", [RADTAN, NONE, EQUI], ids=["radtan", "none", "equidistant"])
def test_pixel_errors_by_the_fused_projection_equal_the_general_path(camera: PinholeCamera) -> None:
    import dataclasses

    import gtsam

    from tagvio.estimator.window import corner_errors_px

    rng = np.random.default_rng(9)
    data, T_w_b = _data(camera, rng)
    values = gtsam.Values()
    values.insert(data.pose_key, gtsam.Pose3(T_w_b))
    p_w = corner_points_w(data, list(data.tag_T_w_t))  # type: ignore[arg-type]
    r, _, _, _, _ = tag_corner_residuals(data, T_w_b, data.T_b_c, p_w, 1.0, False)
    ref = np.sqrt(np.sum(r * r, axis=1))
    assert data.pixel_errors is not None  # every camera model has the fused form
    np.testing.assert_allclose(corner_errors_px(data, values), ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(corner_errors_px(data, None, T_w_b), ref, rtol=0, atol=1e-9)  # the pose alone
    assert ref.max() > 20.0  # the outlier corner is in it
    # a corner behind the camera: NaN there, by the general path
    behind = T_w_b @ se3_exp(np.r_[0.0, 0.0, 0.0, 0.0, 0.0, 3.0])
    e = corner_errors_px(data, None, behind)
    assert np.isnan(e).any()
    # a tag estimated online: its corners depend on more than the pose, so no fused errors
    assert dataclasses.replace(data, tag_keys=(7,) + (None,) * 5,
                               tag_T_w_t=(None, *data.tag_T_w_t[1:])).pixel_errors is None
    with pytest.raises(ValueError, match="give the values or the pose"):
        corner_errors_px(data, None)


@pytest.mark.parametrize("camera", [RADTAN, NONE, EQUI], ids=["radtan-k3", "none", "equidistant"])
def test_fused_factor_jacobian_matches_numeric_derivatives_through_retract(camera: PinholeCamera) -> None:
    """The factor of constant tags and fixed extrinsics (the fused path for both its error and its
    linearization): its pose Jacobian against central differences of its error over gtsam's
    Pose3 retraction."""
    import gtsam

    from tagvio.estimator.tag_factor import make_tag_corner_factor

    rng = np.random.default_rng(11)
    data, T_w_b = _data(camera, rng)  # constant tags, fixed extrinsics, no time offset
    f = make_tag_corner_factor(data, sigma_px=0.7, huber_k=1e9)
    pose = gtsam.Pose3(T_w_b)
    v = gtsam.Values()
    v.insert(0, pose)
    A, b = f.linearize(v).jacobian()
    np.testing.assert_allclose(-b, f.unwhitenedError(v), rtol=0, atol=1e-12)
    N = np.zeros_like(A)
    h = 1e-7
    for j in range(6):
        d = np.zeros(6)
        d[j] = h
        vp, vm = gtsam.Values(), gtsam.Values()
        vp.insert(0, pose.retract(d))
        vm.insert(0, pose.retract(-d))
        N[:, j] = (f.unwhitenedError(vp) - f.unwhitenedError(vm)) / (2 * h)
    np.testing.assert_allclose(A, N, rtol=0, atol=1e-5 * np.abs(A).max())
