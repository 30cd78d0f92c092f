"""Alignment: exact recovery of known SE(3), Sim(3) and 4-DoF transforms; first K poses; bad input."""

from __future__ import annotations

import numpy as np
import pytest
from eval_synth import motion
from hypothesis import given, settings
from hypothesis import strategies as st

from tagvio.errors import EvaluationError
from tagvio.evaluation import align, ate, rpe, umeyama
from tagvio.geometry.lie import se3_from_rt, so3_exp, so3_log


def _truth(n: int = 200) -> np.ndarray:
    return motion(np.linspace(0.0, 20.0, n))


def _sim3(T: np.ndarray, R: np.ndarray, t: np.ndarray, s: float) -> np.ndarray:
    out = T.copy()
    out[:, :3, :3] = R @ T[:, :3, :3]
    out[:, :3, 3] = s * T[:, :3, 3] @ R.T + t
    return out


@pytest.mark.parametrize(("method", "s"), [("se3", 1.0), ("sim3", 0.7)])
def test_umeyama_recovers_known_transform(method: str, s: float) -> None:
    ref = _truth()
    R = so3_exp(np.array([0.3, -0.2, 2.0]))
    t = np.array([1.0, -4.0, 0.3])
    # est = S^-1 ref, so that aligning est gives ref back
    Rinv, tinv = R.T, -(R.T @ t) / s
    est = _sim3(ref, Rinv, tinv, 1.0 / s)
    al = align(est, ref, method)
    np.testing.assert_allclose(al.R, R, atol=1e-10)
    np.testing.assert_allclose(al.t, t, atol=1e-9)
    assert al.s == pytest.approx(s, abs=1e-12)
    np.testing.assert_allclose(al.apply(est), ref, atol=1e-9)
    np.testing.assert_allclose(al.matrix()[:3, :3], s * R, atol=1e-10)


def test_posyaw_recovers_yaw_and_translation_only() -> None:
    ref = _truth()
    yaw = 2.5
    Rz = so3_exp(np.array([0.0, 0.0, yaw]))
    t = np.array([3.0, 1.0, -2.0])
    est = _sim3(ref, Rz.T, -(Rz.T @ t), 1.0)
    al = align(est, ref, "posyaw")
    np.testing.assert_allclose(al.R, Rz, atol=1e-10)
    np.testing.assert_allclose(al.t, t, atol=1e-9)
    assert al.yaw_deg() == pytest.approx(np.degrees(yaw))
    # with a pitch offset the 4-DoF alignment stays a rotation about z (SE(3) would not)
    tilted = _sim3(est, so3_exp(np.array([0.0, 0.05, 0.0])), np.zeros(3), 1.0)
    al2 = align(tilted, ref, "posyaw")
    assert al2.R[2, 2] == pytest.approx(1.0) and abs(al2.R[0, 2]) < 1e-15
    assert abs(align(tilted, ref, "se3").R[0, 2]) > 1e-3


def test_n_first_uses_only_the_first_poses() -> None:
    ref = _truth()
    G = se3_from_rt(so3_exp(np.array([0.0, 0.1, 0.7])), np.array([1.0, 2.0, 3.0]))
    est = G @ ref
    est[100:, :3, 3] += 5.0  # later poses are far off
    al = align(est, ref, "se3", n_first=50)
    assert al.n_used == 50
    np.testing.assert_allclose(al.apply(est)[:50], ref[:50], atol=1e-9)
    # K = 1 aligns the first pose exactly (rpg's first_frame), with posyaw from its orientation
    al1 = align(est, ref, "se3", n_first=1)
    np.testing.assert_allclose(al1.apply(est[:1]), ref[:1], atol=1e-12)
    rz = se3_from_rt(so3_exp(np.array([0.0, 0.0, 0.9])), np.array([1.0, 0.0, 0.0]))
    aly = align(rz @ ref, ref, "posyaw", n_first=1)
    np.testing.assert_allclose(aly.apply((rz @ ref)[:1]), ref[:1], atol=1e-12)


def test_none_is_identity() -> None:
    ref = _truth(20)
    al = align(ref + 0.0, ref, "none")
    np.testing.assert_array_equal(al.matrix(), np.eye(4))


def test_degenerate_and_mismatched_input() -> None:
    T = np.tile(np.eye(4), (10, 1, 1))
    T[:, 0, 3] = np.arange(10.0)  # collinear positions
    with pytest.raises(EvaluationError, match=r"degenerate \(coincident or collinear"):
        umeyama(T[:, :3, 3], T[:, :3, 3])
    al = align(T, T, "se3")  # the positions leave the roll about their line free: the orientations fix it
    assert al.basis == "orientations" and "do not fix the rotation" in str(al.note)
    np.testing.assert_allclose(al.matrix(), np.eye(4), atol=1e-12)
    with pytest.raises(EvaluationError, match="same length"):
        align(T[:5], T, "se3")
    with pytest.raises(EvaluationError, match="unknown method 'affine'"):
        align(T, T, "affine")
    with pytest.raises(EvaluationError, match="must both be"):
        umeyama(np.zeros((3, 2)), np.zeros((3, 2)))
    flat = np.tile(np.eye(4), (10, 1, 1))
    flat[:, 2, 3] = np.arange(10.0)  # vertical only: no yaw from positions, falls back to orientation
    al = align(flat, flat, "posyaw")
    np.testing.assert_allclose(al.R, np.eye(3), atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(
    rv=st.tuples(*[st.floats(-3.0, 3.0)] * 3),
    t=st.tuples(*[st.floats(-100.0, 100.0)] * 3),
    s=st.floats(0.2, 5.0),
)
def test_alignment_inverts_any_similarity(
    rv: tuple[float, float, float], t: tuple[float, float, float], s: float
) -> None:
    ref = _truth(60)
    R = so3_exp(np.array(rv))
    est = _sim3(ref, R, np.array(t), s)
    al = align(est, ref, "sim3")
    np.testing.assert_allclose(al.apply(est), ref, atol=1e-7)
    assert al.s == pytest.approx(1.0 / s, rel=1e-9)
    # relative motion, hence RPE, does not depend on a rigid alignment
    rigid = _sim3(ref, R, np.array(t), 1.0)
    np.testing.assert_allclose(rpe(rigid, ref, 3, "f").trans_err_m, 0.0, atol=1e-9)


def test_positions_within_their_noise_are_aligned_by_the_orientations() -> None:
    """A robot standing still: positions spread ~1 mm, the estimate's noise as large. Umeyama on the
    positions returns a rotation of the noise (once 100 degrees of "rotation error" on EuRoC's
    standing MAV); the orientations give the true one."""
    rng = np.random.default_rng(4)
    n = 90
    ref = np.tile(np.eye(4), (n, 1, 1))
    ref[:, :3, 3] = np.array([0.9, 2.2, 0.9]) + 5e-4 * rng.standard_normal((n, 3))
    for k in range(n):
        ref[k, :3, :3] = so3_exp(np.array([0.01, -0.02, 1.3]) + 1e-3 * rng.standard_normal(3))
    G = se3_from_rt(so3_exp(np.array([0.3, -0.2, 2.0])), np.array([1.0, -2.0, 0.5]))
    est = np.linalg.inv(G) @ ref
    est[:, :3, 3] += 1e-3 * rng.standard_normal((n, 3))  # the estimate's position noise
    for k in range(n):  # and its orientation noise, 0.1 degree
        est[k, :3, :3] = est[k, :3, :3] @ so3_exp(np.radians(0.1) * rng.standard_normal(3) / np.sqrt(3))
    for method in ("se3", "sim3"):
        al = align(est, ref, method)
        assert al.basis == "orientations" and al.s == 1.0
        assert np.degrees(np.linalg.norm(so3_log(al.R @ G[:3, :3].T))) < 0.05, method
        res = ate(al.apply(est), ref)
        assert res.rot.rmse < 0.15 and res.trans.rmse < 2.5e-3
    al = align(est, ref, "posyaw")
    assert al.basis == "orientations" and abs(al.R[2, 2] - 1.0) < 1e-12
    # spread out, the same noise leaves the position-based alignment in charge (evo's)
    wide = ref.copy()
    wide[:, :3, 3] += np.stack([np.linspace(0, 3, n), np.sin(np.linspace(0, 6, n)), np.zeros(n)], axis=1)
    est_w = np.linalg.inv(G) @ wide
    est_w[:, :3, 3] += 1e-3 * rng.standard_normal((n, 3))
    al = align(est_w, wide, "se3")
    assert al.basis == "positions" and al.note is None
    R, _, _ = umeyama(est_w[:, :3, 3], wide[:, :3, 3])
    np.testing.assert_allclose(al.R, R, atol=1e-15)
