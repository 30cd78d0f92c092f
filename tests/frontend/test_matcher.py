"""Projection matching of map points from a predicted pose: window, descriptors, ratio test."""

from __future__ import annotations

import numpy as np

from tagvio.frontend.matcher import match_by_projection, predict_pixels
from tagvio.geometry.camera import PinholeCamera
from tagvio.geometry.lie import se3_apply, se3_from_rt, se3_inv, so3_exp

CAM = PinholeCamera(
    752,
    480,
    458.654,
    457.296,
    367.215,
    248.375,
    "radtan",
    (-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05),
)


def _setup(seed: int = 0):
    rng = np.random.default_rng(seed)
    n = 100
    p_w = np.c_[rng.uniform(-2, 2, n), rng.uniform(-1.2, 1.2, n), rng.uniform(3, 8, n)]
    T = se3_from_rt(so3_exp(np.array([0.01, 0.03, -0.02])), np.array([0.1, -0.05, 0.2]))
    uv, ok = CAM.project(se3_apply(se3_inv(T), p_w))
    desc = rng.integers(0, 256, (n, 32), dtype=np.uint8)
    return rng, p_w, T, uv, ok, desc


def test_predict_pixels_marks_points_outside_or_behind() -> None:
    p_w = np.array([[0.0, 0.0, 5.0], [0.0, 0.0, -5.0], [50.0, 0.0, 5.0]])
    uv, vis = predict_pixels(CAM, np.eye(4), p_w)
    assert vis.tolist() == [True, False, False]
    np.testing.assert_allclose(uv[0], [CAM.cx, CAM.cy])


def test_matches_points_under_a_wrong_prediction_within_the_window() -> None:
    rng, p_w, T, uv, ok, desc = _setup()
    kp_uv = uv[ok] + rng.normal(scale=0.5, size=(ok.sum(), 2))
    kp_desc = desc[ok].copy()
    kp_desc[:, 0] ^= 0x0F  # 4 bits differ
    perm = rng.permutation(ok.sum())
    T_pred = T @ se3_from_rt(so3_exp(np.array([0.0, 0.005, 0.0])), np.zeros(3))  # ~2.3 px off
    m = match_by_projection(CAM, T_pred, p_w, desc, kp_uv[perm], kp_desc[perm], radius_px=10.0)
    assert m.n_predicted == ok.sum()
    assert len(m) >= 0.95 * ok.sum()
    idx_ok = np.flatnonzero(ok)
    assert np.array_equal(idx_ok[perm[m.kp_idx]], m.point_idx)  # all correct
    assert len(set(m.kp_idx.tolist())) == len(m)
    assert np.all(m.pixel_dist <= 10.0) and np.all(m.hamming == 4)


def test_ratio_test_rejects_ambiguous_and_distance_gate_rejects_dissimilar() -> None:
    _, p_w, T, uv, ok, desc = _setup(1)
    i = int(np.flatnonzero(ok)[0])
    kp = np.stack([uv[i] + [1.0, 0.0], uv[i] - [1.0, 0.0]])
    kd = np.stack([desc[i], desc[i]])
    kd[0, 0] ^= 0xFF  # 8 bits away
    kd[1, 0] ^= 0xFF  # 9 bits away: too close to the best for the ratio test
    kd[1, 1] ^= 0x01
    m = match_by_projection(CAM, T, p_w[i : i + 1], desc[i : i + 1], kp, kd, ratio=0.8)
    assert len(m) == 0
    far = np.bitwise_not(desc[i : i + 1])  # 256 bits away
    m = match_by_projection(CAM, T, p_w[i : i + 1], desc[i : i + 1], kp[:1], far, max_hamming=50)
    assert len(m) == 0
    m = match_by_projection(CAM, T, p_w[i : i + 1], desc[i : i + 1], kp[:1] + 30.0, kd[:1], radius_px=15.0)
    assert len(m) == 0
