"""Alignment: exact recovery of known SE(3), Sim(3) and 4-DoF transforms; first K poses; bad input."""

from __future__ import annotations

import numpy as np
import pytest
from eval_synth import motion
from hypothesis import given, settings
from hypothesis import strategies as st

from tagvio.errors import EvaluationError
from tagvio.evaluation import align, rpe, umeyama
from tagvio.geometry.lie import se3_from_rt, so3_exp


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
        align(T, T, "se3")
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
