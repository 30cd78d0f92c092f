"""Triangulation: exact and noisy recovery, degenerate cases, OpenCV agreement, bad input."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from tagvio.errors import GeometryError
from tagvio.geometry.lie import se3_apply, se3_from_rt, se3_inv, so3_exp
from tagvio.geometry.triangulation import triangulate_point, triangulate_points


def _rig(rng: np.random.Generator, m: int, k: int, baseline: float = 1.0) -> np.ndarray:
    """(M, K, 4, 4) camera poses T_w_c near the origin, looking roughly along world +z."""
    R = so3_exp(rng.normal(0.0, 0.15, (m, k, 3)))
    t = rng.uniform(-0.5, 0.5, (m, k, 3)) * baseline
    return se3_from_rt(R, t)


def _observe(T_w_c: np.ndarray, p_w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normalized observations (M, K, 2) and depths (M, K) of points p_w (M, 3)."""
    q = se3_apply(se3_inv(T_w_c), p_w[:, None, :])
    return q[..., :2] / q[..., 2:], q[..., 2]


def _points(rng: np.random.Generator, m: int) -> np.ndarray:
    return np.stack([rng.uniform(-2, 2, m), rng.uniform(-2, 2, m), rng.uniform(3, 8, m)], axis=-1)


@pytest.mark.parametrize("k", [2, 3, 5])
def test_noise_free_exact_recovery(k: int) -> None:
    rng = np.random.default_rng(k)
    T = _rig(rng, 200, k)
    p = _points(rng, 200)
    xn, depth = _observe(T, p)
    res = triangulate_points(T, xn)
    assert res.ok.all(), set(res.reason)
    np.testing.assert_allclose(res.p_w, p, rtol=0, atol=1e-9)
    np.testing.assert_allclose(res.depths, depth, rtol=1e-9)
    assert res.reproj_err.max() < 1e-12
    # linear solution alone is exact too
    lin = triangulate_points(T, xn, refine=False)
    np.testing.assert_allclose(lin.p_w, p, rtol=0, atol=1e-8)
    assert np.all(lin.iterations == 0)


def test_single_point_and_parallax() -> None:
    # two cameras 1 m apart on x, both looking along +z, point 5 m ahead in the middle
    T = np.stack([se3_from_rt(np.eye(3), [-0.5, 0, 0]), se3_from_rt(np.eye(3), [0.5, 0, 0])])
    p = np.array([0.0, 0.0, 5.0])
    xn = np.array([[0.5 / 5.0, 0.0], [-0.5 / 5.0, 0.0]])
    r = triangulate_point(T, xn)
    assert r.ok and r.reason == ""
    np.testing.assert_allclose(r.p_w, p, atol=1e-12)
    np.testing.assert_allclose(r.depths, [5.0, 5.0], atol=1e-12)
    assert r.parallax_rad == pytest.approx(2.0 * np.arctan(0.1), rel=1e-12)
    assert r.reproj_err.shape == (2,)


def test_noisy_recovery_is_statistically_consistent() -> None:
    """GN result: errors match the first-order covariance (mean NEES ~ 3) and beat the linear one."""
    rng = np.random.default_rng(7)
    m, k, sigma = 400, 4, 1.0 / 460.0  # 1 px at EuRoC's focal length
    T = _rig(rng, m, k)
    p = _points(rng, m)
    xn_true, _ = _observe(T, p)
    xn = xn_true + rng.normal(0.0, sigma, xn_true.shape)
    res = triangulate_points(T, xn)
    lin = triangulate_points(T, xn, refine=False)
    assert res.ok.all()
    # the refinement lowers the reprojection cost of every point (never raises it)
    cost = np.sum(res.reproj_err**2, axis=1)
    cost_lin = np.sum(lin.reproj_err**2, axis=1)
    assert np.all(cost <= cost_lin * (1 + 1e-12))
    assert np.mean(cost) < np.mean(cost_lin)
    # mean squared residual: sigma^2 (2K - 3) per point for a ML estimate
    assert np.mean(cost) / sigma**2 == pytest.approx(2 * k - 3, rel=0.12)
    # first-order covariance at the truth: sigma^2 (sum J^T J)^-1
    q = se3_apply(se3_inv(T), p[:, None, :])
    R_cw = np.swapaxes(T[..., :3, :3], -1, -2)
    Jp = np.zeros((m, k, 2, 3))
    Jp[..., 0, 0] = 1 / q[..., 2]
    Jp[..., 1, 1] = 1 / q[..., 2]
    Jp[..., 0, 2] = -q[..., 0] / q[..., 2] ** 2
    Jp[..., 1, 2] = -q[..., 1] / q[..., 2] ** 2
    J = Jp @ R_cw
    info = np.einsum("mkij,mkil->mjl", J, J) / sigma**2
    e = res.p_w - p
    nees = np.einsum("mi,mij,mj->m", e, info, e)
    assert 2.5 < nees.mean() < 3.6


def test_agrees_with_cv2_triangulate_points() -> None:
    rng = np.random.default_rng(11)
    T = _rig(rng, 1, 2)[0]
    p = _points(rng, 50)
    xn, _ = _observe(np.broadcast_to(T, (50, 2, 4, 4)), p)
    P0 = se3_inv(T[0])[:3]
    P1 = se3_inv(T[1])[:3]
    ref_h = cv2.triangulatePoints(P0, P1, xn[:, 0].T.copy(), xn[:, 1].T.copy())
    ref = (ref_h[:3] / ref_h[3]).T
    ours = triangulate_points(T, xn)  # poses (K, 4, 4) shared by all points
    np.testing.assert_allclose(ours.p_w, ref, rtol=0, atol=1e-8)
    # with noise: both linear solutions are close to each other, and GN is no worse than OpenCV
    xn_noisy = xn + rng.normal(0.0, 1e-3, xn.shape)
    ref_h = cv2.triangulatePoints(P0, P1, xn_noisy[:, 0].T.copy(), xn_noisy[:, 1].T.copy())
    ref = (ref_h[:3] / ref_h[3]).T
    lin = triangulate_points(T, xn_noisy, refine=False)
    gn = triangulate_points(T, xn_noisy)
    err_ref = np.linalg.norm(ref - p, axis=1)
    assert np.median(np.linalg.norm(lin.p_w - ref, axis=1) / np.linalg.norm(p, axis=1)) < 0.01
    cv_q = se3_apply(se3_inv(T)[None], ref[:, None, :])
    cv_cost = np.sum((cv_q[..., :2] / cv_q[..., 2:] - xn_noisy) ** 2, axis=(1, 2))
    assert np.all(np.sum(gn.reproj_err**2, axis=1) <= cv_cost * (1 + 1e-9))
    assert np.median(np.linalg.norm(gn.p_w - p, axis=1)) <= 1.1 * np.median(err_ref)


# -------------------------------------------------------------------------------- degenerate cases


def test_one_view_is_not_ok() -> None:
    r = triangulate_point(np.eye(4)[None], np.array([[0.1, 0.2]]))
    assert not r.ok and r.reason == "needs at least two views, got 1"
    assert np.all(np.isnan(r.p_w))


def test_zero_baseline_is_not_ok() -> None:
    T = np.stack([np.eye(4), se3_from_rt(so3_exp([0.0, 0.2, 0.0]), [0.0, 0.0, 0.0])])
    p = np.array([[0.3, 0.1, 4.0]])
    xn, _ = _observe(T[None], p)
    r = triangulate_point(T, xn[0])
    assert not r.ok and r.reason == "zero baseline: all camera centres coincide"
    assert r.parallax_rad < 1e-15  # the rays are one and the same
    assert np.all(np.isnan(r.p_w)) and np.all(np.isnan(r.depths))


def test_point_behind_a_camera_is_not_ok() -> None:
    # camera 1 stands beyond the point and looks the same way: the point is behind it
    T = np.stack([se3_from_rt(np.eye(3), [0, 0, 0]), se3_from_rt(np.eye(3), [1.0, 0.0, 8.0])])
    p = np.array([[0.2, 0.1, 4.0]])
    xn, depth = _observe(T[None], p)
    assert depth[0, 1] < 0
    r = triangulate_point(T, xn[0])
    assert not r.ok
    assert r.reason.startswith("point behind camera 1 (depth -4")


def test_parallel_rays_are_not_ok() -> None:
    T = np.stack([se3_from_rt(np.eye(3), [0, 0, 0]), se3_from_rt(np.eye(3), [1.0, 0.0, 0.0])])
    r = triangulate_point(T, np.array([[0.1, 0.05], [0.1, 0.05]]))
    assert not r.ok
    assert r.reason == "point at infinity: the rays are parallel"
    assert r.parallax_rad == 0.0 and np.all(np.isnan(r.p_w))
    # nearly parallel rays that meet behind the cameras
    r = triangulate_point(T, np.array([[0.1, 0.05], [0.1 + 1e-9, 0.05]]))
    assert not r.ok and r.reason.startswith("point behind camera 0")


def test_thresholds_give_reasons() -> None:
    rng = np.random.default_rng(3)
    T = _rig(rng, 1, 3)[0]
    p = np.array([[0.1, 0.0, 5.0]])
    xn, _ = _observe(T[None], p)
    r = triangulate_point(T, xn[0], min_parallax_rad=1.0)
    assert not r.ok and r.reason.startswith("parallax ") and "below 1 rad" in r.reason
    noisy = xn[0] + np.array([[0.01, 0.0], [0.0, 0.0], [0.0, 0.0]])
    r = triangulate_point(T, noisy, max_reproj_err=1e-4)
    assert not r.ok and r.reason.startswith("reprojection error ")
    assert triangulate_point(T, noisy, max_reproj_err=0.05).ok


def test_batch_mixes_good_and_bad_points() -> None:
    T = np.stack([se3_from_rt(np.eye(3), [0, 0, 0]), se3_from_rt(np.eye(3), [1.0, 0.0, 8.0])])
    p = np.array([[0.2, 0.1, 4.0], [0.5, 0.0, 12.0]])
    xn, _ = _observe(np.broadcast_to(T, (2, 2, 4, 4)), p)
    res = triangulate_points(T, xn)
    assert len(res) == 2
    np.testing.assert_array_equal(res.ok, [False, True])
    np.testing.assert_allclose(res[1].p_w, p[1], atol=1e-9)
    assert res[1].reason == "" and res[0].reason.startswith("point behind camera 1")


# ------------------------------------------------------------------------------------ bad input


def test_malformed_input_raises() -> None:
    T = np.stack([np.eye(4), se3_from_rt(np.eye(3), [1.0, 0, 0])])
    with pytest.raises(GeometryError, match=r"triangulate_point: xn must have shape \(K, 2\), got \(2, 3\)"):
        triangulate_point(T, np.zeros((2, 3)))
    with pytest.raises(GeometryError, match=r"T_w_c must have shape \(3, 4, 4\), got \(2, 4, 4\)"):
        triangulate_point(T, np.zeros((3, 2)))
    with pytest.raises(GeometryError, match=r"xn must have shape \(M, K, 2\)"):
        triangulate_points(T, np.zeros((2, 2)))
    with pytest.raises(GeometryError, match=r"T_w_c must have shape \(M, K, 4, 4\) or \(K, 4, 4\)"):
        triangulate_points(np.stack([T, T, T]), np.zeros((2, 2, 2)))
    with pytest.raises(GeometryError, match="xn has NaN or infinite values"):
        triangulate_point(T, np.array([[0.0, np.nan], [0.0, 0.0]]))
    bad = T.copy()
    bad[1, 3, 0] = 1.0
    with pytest.raises(GeometryError, match=r"last row \[0, 0, 0, 1\]"):
        triangulate_point(bad, np.zeros((2, 2)))
    bad = T.copy()
    bad[0, 0, 3] = np.inf
    with pytest.raises(GeometryError, match="T_w_c has NaN or infinite values"):
        triangulate_point(bad, np.zeros((2, 2)))
