"""Tag corner factor: analytic Jacobians against numeric derivatives through gtsam's retract,
the per-corner Huber weighting, and gtsam's Pose3 retraction convention."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import C, T, X

from tagvio.estimator.tag_factor import TagCornerFactorData, huber_scale, make_tag_corner_factor
from tagvio.geometry.camera import PinholeCamera
from tagvio.geometry.lie import se3_exp
from tagvio.io.tagmap import tag_corners

CAM_RADTAN = PinholeCamera(752, 480, 458.0, 457.0, 367.0, 248.0, "radtan", (-0.28, 0.07, 2e-4, 1.8e-5))
CAM_K3 = PinholeCamera(752, 480, 458.0, 457.0, 367.0, 248.0, "radtan", (-0.28, 0.07, 2e-4, 1.8e-5, 0.02))
CAM_EQUI = PinholeCamera(752, 480, 460.0, 459.0, 370.0, 250.0, "equidistant", (0.01, -0.003, 0.002, -0.0005))


def _scene(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    T_w_b = se3_exp(np.r_[rng.normal(0, 0.1, 3), 0.0, 0.0, 0.0])
    T_b_c = se3_exp(np.r_[0.02, -0.01, 0.03, 0.05, 0.01, -0.02])
    T_w_c = T_w_b @ T_b_c
    tags = []
    for k in range(3):
        T_c_t = se3_exp(np.r_[np.pi + rng.normal(0, 0.2), rng.normal(0, 0.2), 0.0, 0.0, 0.0, 0.0])
        T_c_t[:3, 3] = [0.25 * (k - 1), 0.1 * rng.normal(), 1.2 + 0.2 * k]
        tags.append(T_w_c @ T_c_t)
    return T_w_b, T_b_c, tags


def _data(camera: PinholeCamera, T_w_b, T_b_c, tags, variable: tuple[bool, ...], est_ext: bool, rng):
    size = 0.16
    P = np.concatenate([tag_corners(size)] * len(tags))
    slot = np.repeat(np.arange(len(tags)), 4)
    T_c_w = np.linalg.inv(T_w_b @ T_b_c)
    p_w = np.concatenate([tag_corners(size) @ Tt[:3, :3].T + Tt[:3, 3] for Tt in tags])
    uv, _ = camera.project(p_w @ T_c_w[:3, :3].T + T_c_w[:3, 3])
    uv = uv + rng.normal(0, 2.0, uv.shape)
    return TagCornerFactorData(
        camera=camera,
        uv=uv,
        P_t=P,
        tag_slot=slot,
        tag_T_w_t=tuple(None if v else Tt for v, Tt in zip(variable, tags)),
        tag_keys=tuple(T(m) if v else None for m, v in enumerate(variable)),
        T_b_c=T_b_c,
        extrinsic_key=C(0) if est_ext else None,
        pose_key=X(0),
    )


@pytest.mark.parametrize("camera", [CAM_RADTAN, CAM_K3, CAM_EQUI], ids=["radtan", "radtan-k3", "equidistant"])
@pytest.mark.parametrize("huber_k", [1e9, 1.0])
@pytest.mark.parametrize("path", ["general", "compiled", "fused"])
def test_jacobians_match_numeric_derivatives_through_retract(
    camera: PinholeCamera, huber_k: float, path: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Pose and extrinsics variables, with tags estimated online (the general path where numba
    is absent, else the compiled loop) or all tags constants (the fused path of
    tagvio.estimator.tag_fast, extrinsic Jacobian included)."""
    from tagvio.estimator import tag_kernel
    from tagvio.estimator.tag_factor import _fast_pair, _Layout

    variable_tags = path != "fused"
    if path == "general":
        monkeypatch.setattr(tag_kernel, "kernel", lambda: None)
    elif path == "compiled" and tag_kernel.kernel() is None:
        pytest.skip("numba is not installed")
    rng = np.random.default_rng(3)
    T_w_b, T_b_c, tags = _scene(rng)
    data = _data(camera, T_w_b, T_b_c, tags, (False, variable_tags, variable_tags), True, rng)
    f = make_tag_corner_factor(data, sigma_px=0.7, huber_k=huber_k)
    assert (_fast_pair(data, _Layout.of(data, [X(0)]), 0.7, huber_k)[0] is None) == (path == "general")
    v = gtsam.Values()
    v.insert(X(0), gtsam.Pose3(T_w_b))
    v.insert(C(0), gtsam.Pose3(T_b_c))
    keys = [X(0), C(0)]
    if variable_tags:
        v.insert(T(1), gtsam.Pose3(tags[1]))
        v.insert(T(2), gtsam.Pose3(tags[2]))
        keys += [T(1), T(2)]
    lin = f.linearize(v)
    A, b = lin.jacobian()
    # the linearized residual of the IRLS model: sqrt(w) r (whitened); numeric derivative with the
    # weights frozen at the linearization point
    r0 = -b
    e0 = np.linalg.norm(f.unwhitenedError(v).reshape(-1, 2), axis=1)  # huber-scaled norms
    assert np.all(np.isfinite(A)) and A.shape == (2 * data.n_corners, 6 * len(keys))
    eps = 1e-6
    big = huber_k > 1e8
    col = 0
    for key in keys:
        for j in range(6):
            d = np.zeros(6)
            d[j] = eps
            vp, vm = gtsam.Values(v), gtsam.Values(v)
            vp.update(key, v.atPose3(key).retract(d))
            vm.update(key, v.atPose3(key).retract(-d))
            num = (_raw(f, vp, data) - _raw(f, vm, data)) / (2 * eps)
            if not big:
                num = num * _sqrt_w(r0, A, f, v, data, huber_k)
            np.testing.assert_allclose(A[:, col], num, rtol=1e-5, atol=1e-6)
            col += 1
    assert e0.shape == (data.n_corners,)


def _raw(f, values, data, sigma: float = 0.7) -> np.ndarray:
    """The whitened residual without robust scaling: recomputed with a huge Huber threshold."""
    g = make_tag_corner_factor(data, sigma_px=sigma, huber_k=1e12)
    return g.unwhitenedError(values)


def _sqrt_w(r0, A, f, values, data, k) -> np.ndarray:
    raw = _raw(f, values, data).reshape(-1, 2)
    sw, _ = huber_scale(np.linalg.norm(raw, axis=1), k)
    return np.repeat(sw, 2)


def test_error_equals_huber_cost_per_corner() -> None:
    rng = np.random.default_rng(5)
    T_w_b, T_b_c, tags = _scene(rng)
    data = _data(CAM_RADTAN, T_w_b, T_b_c, tags, (False, False, False), False, rng)
    k = 1.5
    f = make_tag_corner_factor(data, sigma_px=0.5, huber_k=k)
    v = gtsam.Values()
    v.insert(X(0), gtsam.Pose3(T_w_b))
    raw = _raw(f, v, data, sigma=0.5).reshape(-1, 2)
    e = np.linalg.norm(raw, axis=1)
    assert np.any(e > k) and np.any(e < k)  # both regimes present (2 px noise, 0.5 px sigma)
    rho = np.where(e <= k, 0.5 * e**2, k * e - 0.5 * k**2)
    assert f.error(v) == pytest.approx(float(rho.sum()), rel=1e-12)
    # the linearized system carries the IRLS weights: b = -sqrt(w) r
    _, b = f.linearize(v).jacobian()
    w = np.minimum(1.0, k / e)
    np.testing.assert_allclose(-b.reshape(-1, 2), raw * np.sqrt(w)[:, None], rtol=1e-12)


def test_corner_behind_camera_gives_zero_rows_not_nan() -> None:
    rng = np.random.default_rng(7)
    T_w_b, T_b_c, tags = _scene(rng)
    data = _data(CAM_RADTAN, T_w_b, T_b_c, tags, (False, False, False), False, rng)
    f = make_tag_corner_factor(data, sigma_px=1.0, huber_k=2.0)
    v = gtsam.Values()
    flipped = T_w_b @ se3_exp(np.r_[0.0, np.pi, 0.0, 0.0, 0.0, 0.0])  # looking away
    v.insert(X(0), gtsam.Pose3(flipped))
    A, b = f.linearize(v).jacobian()
    assert np.all(np.isfinite(A)) and np.all(np.isfinite(b))
    assert np.allclose(b, 0.0) and np.allclose(A, 0.0)


def test_gtsam_pose3_retract_is_the_exponential_map() -> None:
    xi = np.array([0.3, -0.2, 0.5, 1.0, 2.0, 3.0])
    P = gtsam.Pose3(se3_exp(np.r_[0.1, 0.2, -0.3, 0.5, -1.0, 2.0]))
    np.testing.assert_allclose(P.retract(xi).matrix(), P.matrix() @ se3_exp(xi), atol=1e-12)
    np.testing.assert_allclose(P.localCoordinates(P.retract(xi)), xi, atol=1e-12)
