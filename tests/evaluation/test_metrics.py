"""ATE/RPE/segment errors against hand-computed values, NEES consistency, bad input."""

from __future__ import annotations

import numpy as np
import pytest
from eval_synth import motion

from tagvio.errors import EvaluationError
from tagvio.evaluation import ate, axis_errors, default_segment_lengths, nees, rpe, segment_errors
from tagvio.evaluation.rpe import accumulated_distances
from tagvio.geometry.lie import se3_exp, so3_exp


def _line(n: int, step: float) -> np.ndarray:
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, 0, 3] = np.arange(n) * step
    return T


def test_ate_known_offset() -> None:
    ref = motion(np.linspace(0, 10, 100))
    est = ref.copy()
    est[:, :3, 3] += np.array([0.3, 0.4, 0.0])  # 0.5 m everywhere
    est[50:, :3, :3] = est[50:, :3, :3] @ so3_exp(np.array([0.0, 0.0, np.radians(2.0)]))
    res = ate(est, ref)
    assert res.trans.rmse == pytest.approx(0.5) and res.trans.std == pytest.approx(0.0, abs=1e-12)
    assert res.rot.max == pytest.approx(2.0) and res.rot.median == pytest.approx(1.0)


def _rpg_pairs_bruteforce(D: np.ndarray, L: float, tol: float) -> list[tuple[int, int]]:
    pairs = []
    for i in range(len(D)):
        best, err = -1, tol
        for j in range(i, len(D)):
            if abs(D[j] - (D[i] + L)) < err:
                best, err = j, abs(D[j] - (D[i] + L))
        if best != -1:
            pairs.append((i, best))
    return pairs


def test_segment_pairs_follow_rpg_rule() -> None:
    rng = np.random.default_rng(5)
    T = _line(300, 1.0)
    T[:, 0, 3] = np.cumsum(rng.uniform(0.0, 0.2, 300))
    T[100:120, 0, 3] = T[100, 0, 3]  # standing still: runs of equal distances
    D = accumulated_distances(T[:, :3, 3])
    for L in (2.0, 5.0, 11.3):
        (seg,) = segment_errors(T, T, (L,))
        assert [tuple(p) for p in seg.pairs.tolist()] == _rpg_pairs_bruteforce(D, L, 0.2 * L)
        assert np.all(seg.trans_err_m < 1e-12)


def test_relative_translation_error_of_a_scale_drift() -> None:
    ref = _line(201, 0.1)  # 20 m straight line
    est = ref.copy()
    est[:, :3, 3] *= 1.02  # 2 % scale error, no alignment
    segs = segment_errors(est, ref, (2.0, 5.0))
    D = accumulated_distances(ref[:, :3, 3])
    for s in segs:
        # the error is 2 % of the travelled sub-trajectory; near the end rpg accepts sub-trajectories
        # down to 0.8 L (and still divides by L)
        travelled = D[s.pairs[:, 1]] - D[s.pairs[:, 0]]
        np.testing.assert_allclose(s.trans_err_m, 0.02 * travelled, atol=1e-9)
        np.testing.assert_allclose(s.trans_err_pct, 2.0 * travelled / s.length_m, atol=1e-9)
        full = np.isclose(travelled, s.length_m)
        assert full.sum() == 201 - round(s.length_m / 0.1)
        assert np.all(travelled > 0.8 * s.length_m - 1e-9)
        np.testing.assert_allclose(s.rot_err_deg, 0.0, atol=1e-9)
    assert default_segment_lengths(20.0) == (2.0, 4.0, 6.0, 8.0, 10.0)
    assert default_segment_lengths(3.14159) == (0.31, 0.62, 0.94, 1.25, 1.57)
    assert [s.length_m for s in segment_errors(est, ref)] == [2.0, 4.0, 6.0, 8.0, 10.0]


def test_rotation_drift_in_deg_per_m() -> None:
    ref = _line(101, 0.1)
    est = ref.copy()
    yaw = np.radians(0.5) * np.arange(101) * 0.1  # 0.5 deg per metre of heading drift
    est[:, :3, :3] = so3_exp(np.stack([np.zeros(101), np.zeros(101), yaw], axis=1))
    (s,) = segment_errors(est, ref, (4.0,))
    full = (s.pairs[:, 1] - s.pairs[:, 0]) == 40
    assert full.sum() == 61
    np.testing.assert_allclose(s.rot_err_deg[full], 2.0, atol=1e-9)
    np.testing.assert_allclose(s.rot_err_deg_per_m[full], 0.5, atol=1e-9)


def test_rpe_in_seconds() -> None:
    n = 200
    t = (np.arange(n) * 50_000_000).astype(np.int64)  # 20 Hz
    ref = _line(n, 0.05)
    res = rpe(ref, ref, 1.0, "s", t_ns=t)
    assert (np.diff(res.pairs, axis=1) == 20).all() and res.pairs[0].tolist() == [0, 20]
    assert res.t_ns[0] == t[20]
    res_all = rpe(ref, ref, 1.0, "s", all_pairs=True, t_ns=t)
    # every start with at least 0.9 s ahead (evo's 10 % tolerance) gets a pair
    assert res_all.pairs.shape[0] == n - 18


def test_rpe_bad_input() -> None:
    T = _line(50, 0.01)
    with pytest.raises(
        EvaluationError, match=r"delta = 5 metres produced no pose pairs from the aligned estimate's path of "
        r"0\.490 m"
    ):
        rpe(T, T, 5.0, "m")
    with pytest.raises(EvaluationError, match="delta in frames must be an integer"):
        rpe(T, T, 1.5, "f")
    with pytest.raises(EvaluationError, match="estimate has 49 poses but reference has 50"):
        rpe(T[:-1], T, 1, "f")
    bad = T.copy()
    bad[3, 0, 3] = np.nan
    with pytest.raises(EvaluationError, match="estimate pose 3 has NaN"):
        ate(bad, T)
    with pytest.raises(EvaluationError, match="at least two"):
        ate(T[:1], T[:1])
    with pytest.raises(EvaluationError, match="no sub-trajectory of length 100 m fits"):
        segment_errors(T, T, (100.0,))


def _consistent(n: int, scale_cov: float, seed: int = 2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    ref = motion(np.linspace(0, 30, n))
    A = rng.normal(size=(6, 6)) * 0.02
    P = A @ A.T + np.diag([1e-4, 1e-4, 4e-4, 1e-3, 1e-3, 2e-3])
    xi = rng.multivariate_normal(np.zeros(6), P, size=n)
    est = ref @ se3_exp(xi)
    return est, ref, np.tile(P * scale_cov, (n, 1, 1))


def test_nees_of_a_consistent_estimate() -> None:
    est, ref, cov = _consistent(3000, 1.0)
    res = nees(est, ref, cov)
    assert res.bounds_6[0] < res.mean < res.bounds_6[1]
    assert res.bounds_3[0] < res.mean_rot < res.bounds_3[1]
    assert res.bounds_3[0] < res.mean_pos < res.bounds_3[1]
    # an overconfident covariance (4x too small) is caught
    over = nees(est, ref, cov / 4.0)
    assert over.mean == pytest.approx(4.0 * res.mean, rel=1e-6) and over.mean > over.bounds_6[1]


def test_axis_errors_and_sigmas() -> None:
    est, ref, cov = _consistent(2000, 1.0)
    ax = axis_errors(est, ref, cov)
    assert ax.sigma_theta_b is not None and ax.sigma_p_w is not None
    np.testing.assert_allclose(ax.sigma_theta_b, np.sqrt(np.diag(cov[0])[:3])[None].repeat(2000, 0))
    # the world-frame position sigmas keep the trace of the position block
    np.testing.assert_allclose(np.sum(ax.sigma_p_w**2, axis=1), np.trace(cov[0][3:, 3:]), rtol=1e-12)
    # about 99.7 % of the errors lie within 3 sigma per axis
    inside = np.abs(ax.dp_w) <= 3 * ax.sigma_p_w
    assert 0.99 < inside.mean() <= 1.0
    with pytest.raises(EvaluationError, match=r"covariance: expected shape \(2000, 6, 6\)"):
        nees(est, ref, cov[:10])
