"""The compiled corner loop gives the array path's numbers (residuals, pose and extrinsic
Jacobians, the Huber scaling and IRLS weights; every camera model) and defers where it does."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tagvio.estimator import tag_fast, tag_kernel
from tagvio.estimator.tag_factor import corner_points_w
from tagvio.geometry.camera import PinholeCamera
from tagvio.geometry.lie import se3_exp

from .test_tag_fast import EQUI, NONE, RADTAN, _data

RADTAN4 = PinholeCamera(752, 480, 458.0, 457.0, 367.0, 248.0, "radtan", (-0.28, 0.07, 2e-4, 1.8e-5))

pytestmark = pytest.mark.skipif(tag_kernel.kernel() is None, reason="numba is not installed")


def _pairs(camera: PinholeCamera, seed: int, huber_k: float, monkeypatch: pytest.MonkeyPatch):  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(seed)
    data, T_w_b = _data(camera, rng)
    p_w = corner_points_w(data, [T for T in data.tag_T_w_t if T is not None])
    compiled = tag_fast.fused_pair(camera, data.uv, p_w, data.T_b_c, 0.7, huber_k)
    with monkeypatch.context() as m:
        m.setattr(tag_kernel, "kernel", lambda: None)
        arrays = tag_fast.fused_pair(camera, data.uv, p_w, data.T_b_c, 0.7, huber_k)
    return compiled, arrays, T_w_b, data.T_b_c, rng


@pytest.mark.parametrize(
    "camera", [RADTAN, RADTAN4, NONE, EQUI], ids=["radtan5", "radtan4", "none", "equidistant"]
)
@pytest.mark.parametrize("huber_k", [1e9, 2.0])
def test_the_compiled_loop_gives_the_array_paths_numbers(
    camera: PinholeCamera, huber_k: float, monkeypatch: pytest.MonkeyPatch
) -> None:
    for seed in range(4):
        (err_c, lin_c), (err_a, lin_a), T_w_b, T_b_c, rng = _pairs(camera, seed, huber_k, monkeypatch)
        T = T_w_b @ se3_exp(rng.normal(0, 0.01, 6))
        T_bc = T_b_c @ se3_exp(rng.normal(0, 0.005, 6))
        for ext in (None, T_bc):
            e_c, e_a = err_c(T, ext), err_a(T, ext)
            assert e_c is not None and e_a is not None
            np.testing.assert_allclose(e_c, e_a, rtol=1e-12, atol=1e-12)
            l_c, l_a = lin_c(T, ext), lin_a(T, ext)
            assert l_c is not None and l_a is not None
            assert (l_c[2] is None) == (ext is None)
            for x_c, x_a in zip(l_c, l_a):
                if x_a is None:
                    assert x_c is None
                    continue
                np.testing.assert_allclose(x_c, x_a, rtol=1e-12, atol=1e-10)
        if huber_k < 10:  # the outlier (data's corner 3): sqrt(2 k e - k^2), e its whitened error
            (plain, _), _, _, _, _ = _pairs(camera, seed, 1e9, monkeypatch)
            p = plain(T, T_bc)  # e_c: the last loop's, at the moved extrinsics
            assert p is not None
            e = float(np.hypot(*p[6:8]))
            scaled = np.sqrt(2 * huber_k * e - huber_k**2)
            assert float(np.hypot(*e_c[6:8])) == pytest.approx(scaled, rel=1e-12)


def test_the_compiled_loop_defers_behind_the_camera(monkeypatch: pytest.MonkeyPatch) -> None:
    (err_c, lin_c), (err_a, lin_a), T_w_b, _, _ = _pairs(RADTAN, 1, 2.0, monkeypatch)
    away = T_w_b @ se3_exp(np.r_[0.0, np.pi, 0.0, 0.0, 0.0, 0.0])
    assert err_c(away) is None and lin_c(away) is None
    assert err_a(away) is None and lin_a(away) is None


def test_the_centre_of_the_equidistant_model_takes_its_series(monkeypatch: pytest.MonkeyPatch) -> None:
    """A corner on the optical axis (r = 0): the Jacobian's series, as the array path's."""
    T_b_c = np.eye(4)
    p_w = np.array([[0.0, 0.0, 2.0], [0.1, 0.05, 2.0]])
    uv = np.array([[370.5, 249.0], [393.0, 262.0]])
    compiled = tag_fast.fused_pair(EQUI, uv, p_w, T_b_c, 1.0, 1e9)
    with monkeypatch.context() as m:
        m.setattr(tag_kernel, "kernel", lambda: None)
        arrays = tag_fast.fused_pair(EQUI, uv, p_w, T_b_c, 1.0, 1e9)
    a, b = compiled[1](np.eye(4)), arrays[1](np.eye(4))
    assert a is not None and b is not None
    np.testing.assert_allclose(a[1], b[1], rtol=1e-12, atol=1e-12)
    assert np.all(np.isfinite(a[1]))


@pytest.mark.parametrize("scale", [1e-6, 1e-3, 0.05, 1.0])
def test_the_exposure_pose_is_gtsams(scale: float) -> None:
    """``T_wb Exp(t_d [omega_b, R_wb^T v_w])`` against gtsam's Expmap, across the series' switch."""
    import gtsam

    expo = tag_kernel.exposure()
    assert expo is not None
    rng = np.random.default_rng(int(scale * 1e6) % 1000)
    for _ in range(5):
        T_wb = se3_exp(rng.normal(0, 1.0, 6))
        v_w, omega_b = rng.normal(0, 1.0, 3), rng.normal(0, 1.0, 3) * scale / 0.02
        t_d = 0.02 * rng.choice([-1.0, 1.0])
        out = np.empty((4, 4))
        expo(T_wb, v_w, omega_b, t_d, out)
        xi = t_d * np.concatenate((omega_b, T_wb[:3, :3].T @ v_w))
        ref = T_wb @ gtsam.Pose3.Expmap(xi).matrix()
        np.testing.assert_allclose(out, ref, rtol=0, atol=1e-14)


def _tag_factor_case(camera: PinholeCamera, seed: int, est_ext: bool, time_offset: bool):  # type: ignore[no-untyped-def]
    """A corner factor with tags 1 and 2 of 3 estimated online, its values moved off the data."""
    import dataclasses

    import gtsam
    from gtsam.symbol_shorthand import C, D, T, V, X

    from tagvio.estimator.tag_factor import TimeOffsetTerm

    from .test_tag_factor import _data as factor_data
    from .test_tag_factor import _scene

    rng = np.random.default_rng(seed)
    T_w_b, T_b_c, tags = _scene(rng)
    data = factor_data(camera, T_w_b, T_b_c, tags, (False, True, True), est_ext, rng)
    if time_offset:
        data = dataclasses.replace(data, time_offset=TimeOffsetTerm(D(0), V(0), rng.normal(0, 0.5, 3)))
    v = gtsam.Values()
    v.insert(X(0), gtsam.Pose3(T_w_b @ se3_exp(rng.normal(0, 0.01, 6))))
    v.insert(C(0), gtsam.Pose3(T_b_c @ se3_exp(rng.normal(0, 0.005, 6))))
    for m in (1, 2):
        v.insert(T(m), gtsam.Pose3(tags[m] @ se3_exp(rng.normal(0, 0.01, 6))))
    v.insert(V(0), rng.normal(0, 1.0, 3))
    v.insert(D(0), np.array([0.004]))
    return data, v


@pytest.mark.parametrize(
    "camera", [RADTAN, RADTAN4, NONE, EQUI], ids=["radtan5", "radtan4", "none", "equidistant"]
)
@pytest.mark.parametrize("huber_k", [1e9, 1.5])
@pytest.mark.parametrize("est_ext", [False, True], ids=["fixed-ext", "est-ext"])
@pytest.mark.parametrize("time_offset", [False, True], ids=["no-td", "td"])
def test_tags_estimated_online_on_the_compiled_loop_give_the_general_paths_numbers(
    camera: PinholeCamera, huber_k: float, est_ext: bool, time_offset: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Error and every Jacobian block (pose, velocity and t_d, extrinsics, each estimated tag) of a
    corner factor with tags estimated online: the compiled loop against the general path."""
    from tagvio.estimator.tag_factor import _fast_pair, _Layout, make_tag_corner_factor

    for seed in range(3):
        data, v = _tag_factor_case(camera, seed, est_ext, time_offset)
        compiled = make_tag_corner_factor(data, sigma_px=0.7, huber_k=huber_k)
        assert _fast_pair(data, _Layout.of(data, [data.pose_key]), 0.7, huber_k)[0] is not None
        with monkeypatch.context() as m:
            m.setattr(tag_kernel, "kernel", lambda: None)
            general = make_tag_corner_factor(data, sigma_px=0.7, huber_k=huber_k)
            assert _fast_pair(data, _Layout.of(data, [data.pose_key]), 0.7, huber_k)[0] is None
        keys = list(compiled.keys())
        assert keys == list(general.keys()) and len(keys) == 1 + 2 * time_offset + est_ext + 2
        np.testing.assert_allclose(compiled.unwhitenedError(v), general.unwhitenedError(v), rtol=1e-12,
                                   atol=1e-12)
        A_c, b_c = compiled.linearize(v).jacobian()
        A_g, b_g = general.linearize(v).jacobian()
        np.testing.assert_allclose(b_c, b_g, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(A_c, A_g, rtol=1e-12, atol=1e-10)
        # the tag blocks are the estimated tags' own corners' rows only (corners 4-7 and 8-11)
        tag1 = A_c[:, -12:-6].reshape(-1, 2, 6)
        assert np.all(tag1[:4] == 0.0) and np.all(tag1[8:] == 0.0) and np.abs(tag1[4:8]).max() > 1.0


def test_tags_estimated_online_defer_behind_the_camera(monkeypatch: pytest.MonkeyPatch) -> None:
    """A corner behind the camera: the compiled loop hands over to the general path (zero rows)."""
    import gtsam
    from gtsam.symbol_shorthand import X

    from tagvio.estimator.tag_factor import make_tag_corner_factor

    data, v = _tag_factor_case(RADTAN, 0, True, False)
    v.update(X(0), gtsam.Pose3(v.atPose3(X(0)).matrix() @ se3_exp(np.r_[0.0, np.pi, 0.0, 0.0, 0.0, 0.0])))
    f = make_tag_corner_factor(data, sigma_px=0.7, huber_k=2.0)
    A, b = f.linearize(v).jacobian()
    assert np.all(np.isfinite(A)) and np.allclose(b, 0.0) and np.allclose(A, 0.0)


@pytest.mark.parametrize("time_offset", [False, True], ids=["no-td", "td"])
def test_pixel_errors_on_the_compiled_loop_are_the_general_paths(
    time_offset: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    """corner_errors_px with estimated extrinsics and tags: the compiled loop's norms equal the
    general path's; behind the camera it defers (NaN for the corners that do not project)."""
    import gtsam
    from gtsam.symbol_shorthand import X

    from tagvio.estimator.factor_seam import corner_errors_px

    data, v = _tag_factor_case(EQUI, 2, True, time_offset)
    assert data.compiled_pixel_errors is not None
    e_c = corner_errors_px(data, v)
    with monkeypatch.context() as m:
        m.setattr(tag_kernel, "kernel", lambda: None)
        plain = dataclasses.replace(data)  # a fresh cached property
        assert plain.compiled_pixel_errors is None
        e_g = corner_errors_px(plain, v)
    np.testing.assert_allclose(e_c, e_g, rtol=1e-12, atol=1e-12)
    assert np.all(np.isfinite(e_c)) and e_c.max() > 1.0
    v.update(X(0), gtsam.Pose3(v.atPose3(X(0)).matrix() @ se3_exp(np.r_[0.0, np.pi, 0.0, 0.0, 0.0, 0.0])))
    assert np.all(np.isnan(corner_errors_px(data, v)))
