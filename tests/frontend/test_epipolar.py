"""Essential-matrix RANSAC, PnP RANSAC and epipolar-guided matching on exact synthetic geometry."""

from __future__ import annotations

import numpy as np

from tagvio.frontend.epipolar import epipolar_match, essential_from_pose, essential_inliers, pnp_inliers
from tagvio.geometry.lie import se3_apply, se3_from_rt, se3_inv, so3_exp

F = 450.0


def _scene(n: int = 120, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.c_[rng.uniform(-2, 2, n), rng.uniform(-1.5, 1.5, n), rng.uniform(3, 8, n)]


def _xn(T_w_c: np.ndarray, p_w: np.ndarray) -> np.ndarray:
    p = se3_apply(se3_inv(T_w_c), p_w)
    return p[:, :2] / p[:, 2:3]


T_W_B = se3_from_rt(so3_exp(np.array([0.02, -0.05, 0.01])), np.array([0.3, 0.05, 0.1]))


def test_essential_from_pose_satisfies_the_epipolar_constraint() -> None:
    p = _scene()
    xa, xb = _xn(np.eye(4), p), _xn(T_W_B, p)
    E = essential_from_pose(se3_inv(T_W_B))  # T_b_a
    r = np.einsum("ni,ij,nj->n", np.c_[xb, np.ones(len(p))], E, np.c_[xa, np.ones(len(p))])
    assert np.abs(r).max() < 1e-12


def test_essential_ransac_flags_exactly_the_gross_outliers() -> None:
    rng = np.random.default_rng(1)
    p = _scene()
    xa, xb = _xn(np.eye(4), p), _xn(T_W_B, p) + rng.normal(scale=0.3 / F, size=(len(p), 2))
    bad = np.zeros(len(p), dtype=bool)
    bad[::10] = True
    xb[bad] += rng.choice([-1, 1], size=(bad.sum(), 2)) * 15.0 / F
    inl = essential_inliers(xa, xb, 1.0, F)
    assert np.array_equal(~inl, bad)


def test_essential_ransac_keeps_all_without_translation_or_points() -> None:
    p = _scene()
    xa = _xn(np.eye(4), p)
    assert essential_inliers(xa, xa + 1e-5, 1.0, F).all()  # standstill
    assert essential_inliers(xa[:5], xa[:5] + 0.1, 1.0, F).all()  # too few


def test_pnp_ransac_recovers_the_pose_and_flags_outliers() -> None:
    rng = np.random.default_rng(2)
    p = _scene(80)
    x = _xn(T_W_B, p) + rng.normal(scale=0.3 / F, size=(80, 2))
    x[:8] += 20.0 / F
    for guess in (None, T_W_B @ se3_from_rt(so3_exp(np.array([0.01, 0, 0])), np.array([0.02, 0, 0]))):
        inl, T = pnp_inliers(p, x, 2.0, F, guess)
        assert not inl[:8].any() and inl[8:].all()
        assert T is not None
        assert np.linalg.norm(T[:3, 3] - T_W_B[:3, 3]) < 0.01
    inl, T = pnp_inliers(p[:4], x[:4], 2.0, F)
    assert T is None and inl.all()


def test_epipolar_match_finds_the_true_correspondences() -> None:
    rng = np.random.default_rng(3)
    p = _scene(150)
    xa, xb = _xn(np.eye(4), p), _xn(T_W_B, p)
    desc = rng.integers(0, 256, (150, 32), dtype=np.uint8)
    noisy = desc.copy()
    flip = rng.random((150, 32)) < 0.03  # a few bits differ between the views
    noisy[flip] ^= np.uint8(1)
    perm = rng.permutation(150)
    m = epipolar_match(xa, desc, xb[perm], noisy[perm], se3_inv(T_W_B), F, max_line_dist_px=1.0)
    assert len(m) >= 140
    assert np.array_equal(perm[m.idx_b], m.idx_a)  # every match is right
    assert m.line_dist_px.max() < 1e-6


def test_epipolar_match_uses_geometry_not_only_descriptors() -> None:
    # identical descriptors everywhere: only the epipolar line and depth gate can disambiguate
    p = np.array([[0.0, 0.0, 5.0], [0.0, 1.0, 5.0], [1.0, -1.0, 4.0]])
    T = se3_from_rt(np.eye(3), np.array([0.2, 0.0, 0.0]))  # horizontal baseline: horizontal lines
    xa, xb = _xn(np.eye(4), p), _xn(T, p)
    desc = np.zeros((3, 32), np.uint8)
    m = epipolar_match(xa, desc, xb[::-1], desc, se3_inv(T), F, max_line_dist_px=1.0)
    assert len(m) == 3 and np.array_equal(2 - m.idx_b, m.idx_a)
    empty = epipolar_match(xa[:0], desc[:0], xb, desc, se3_inv(T), F)
    assert len(empty) == 0
