"""Triangulation of candidate tracks with parallax, depth and reprojection checks."""

from __future__ import annotations

import numpy as np
import pytest

from tagvio.errors import ConfigError
from tagvio.geometry.lie import se3_apply, se3_from_rt, se3_inv, so3_exp
from tagvio.mapping.new_points import NewPointConfig, triangulate_tracks


def _views(p_w: np.ndarray, centres: np.ndarray, noise_px: float = 0.0, f: float = 450.0, seed: int = 0):
    rng = np.random.default_rng(seed)
    Ts, xs = [], []
    for c in centres:
        T = se3_from_rt(so3_exp(np.array([0.0, 0.02 * c[0], 0.0])), c)
        x = se3_apply(se3_inv(T), p_w[None])[0]
        Ts.append(T)
        xs.append(x[:2] / x[2] + rng.normal(scale=noise_px / f, size=2))
    return np.stack(Ts), np.stack(xs)


def test_accepts_good_tracks_with_subpixel_error_and_exact_position() -> None:
    p = np.array([0.3, -0.2, 4.0])
    T, x = _views(p, np.array([[0.0, 0, 0], [0.2, 0, 0], [0.4, 0.05, 0]]))
    res = triangulate_tracks([T, T[:2]], [x, x[:2]], 450.0)
    assert res.verdict == ("ok", "ok") and res.counts["ok"] == 2
    np.testing.assert_allclose(res.p_w_l, [p, p], atol=1e-9)
    assert res.parallax_deg[0] == pytest.approx(np.degrees(np.arctan2(0.4, 4.0)), abs=0.6)


def test_noisy_track_position_error_is_small() -> None:
    p = np.array([0.3, -0.2, 4.0])
    T, x = _views(p, np.array([[0.0, 0, 0], [0.3, 0, 0], [0.6, 0, 0], [0.9, 0.0, 0]]), noise_px=0.5)
    res = triangulate_tracks([T], [x], 450.0)
    assert res.verdict == ("ok",) and res.max_reproj_px[0] < 1.5
    assert np.linalg.norm(res.p_w_l[0] - p) < 0.1  # ~ depth^2 / (f * baseline) * noise


def test_verdicts_low_parallax_too_far_behind_reprojection() -> None:
    p = np.array([0.0, 0.0, 4.0])
    T_small, x_small = _views(p, np.array([[0.0, 0, 0], [0.01, 0, 0]]))  # 0.14 deg
    T_far, x_far = _views(np.array([0.0, 0.0, 200.0]), np.array([[0.0, 0, 0], [5.0, 0, 0]]))
    T_bad, x_bad = _views(p, np.array([[0.0, 0, 0], [0.3, 0, 0], [0.6, 0, 0]]))
    x_bad[1] += 20.0 / 450.0  # a 20 px mismatch
    T_beh, x_beh = _views(p, np.array([[0.0, 0, 0], [0.5, 0, 0]]))
    x_beh[1, 0] = x_beh[0, 0] + 0.2  # rays diverge: intersection behind the cameras
    T_same = np.stack([np.eye(4), np.eye(4)])
    x_same = np.zeros((2, 2))
    res = triangulate_tracks(
        [T_small, T_far, T_bad, T_beh, T_same],
        [x_small, x_far, x_bad, x_beh, x_same],
        450.0,
        NewPointConfig(min_parallax_deg=1.0, max_depth_m=60.0),
    )
    assert res.verdict == ("low_parallax", "too_far", "reprojection", "behind_camera", "low_parallax")
    assert res.rejected.tolist() == [False, False, True, True, False]
    assert res.ok.tolist() == [False] * 5


def test_bad_config() -> None:
    with pytest.raises(ConfigError, match="min_depth_m < max_depth_m"):
        NewPointConfig(min_depth_m=5.0, max_depth_m=1.0)
