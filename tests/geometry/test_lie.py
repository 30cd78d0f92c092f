"""SO(3)/SE(3): group laws (hypothesis), Jacobians vs numeric, quaternions, interpolation, errors."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from tagvio.errors import GeometryError
from tagvio.geometry import lie

FINITE = st.floats(-10.0, 10.0, allow_nan=False, allow_infinity=False)
vec3 = arrays(np.float64, (3,), elements=FINITE)
vec6 = arrays(np.float64, (6,), elements=FINITE)
SETTINGS = settings(max_examples=40, deadline=None)


def _clip_angle(w: np.ndarray, max_angle: float) -> np.ndarray:
    n = np.linalg.norm(w)
    return w if n < max_angle else w * (max_angle / n)


def _rand_T(seed: int, n: int | None = None) -> np.ndarray:
    rng = np.random.default_rng(seed)
    shape = (6,) if n is None else (n, 6)
    return lie.se3_exp(rng.normal(0.0, 1.0, shape))


# ------------------------------------------------------------------------------------------ laws


@SETTINGS
@given(w=vec3)
def test_so3_log_exp_is_identity_below_pi(w: np.ndarray) -> None:
    w = _clip_angle(w, np.pi - 1e-3)
    R = lie.so3_exp(w)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(lie.so3_log(R), w, rtol=0, atol=1e-9)


@SETTINGS
@given(xi=vec6)
def test_se3_log_exp_is_identity_below_pi(xi: np.ndarray) -> None:
    xi = xi.copy()
    xi[:3] = _clip_angle(xi[:3], np.pi - 1e-3)
    T = lie.se3_exp(xi)
    np.testing.assert_array_equal(T[3], [0.0, 0.0, 0.0, 1.0])
    np.testing.assert_allclose(lie.se3_log(T), xi, rtol=0, atol=1e-8)
    np.testing.assert_allclose(lie.se3_exp(lie.se3_log(T)), T, rtol=0, atol=1e-10)


@SETTINGS
@given(a=vec6, b=vec6, p=vec3)
def test_compose_invert_apply(a: np.ndarray, b: np.ndarray, p: np.ndarray) -> None:
    A, B = lie.se3_exp(a), lie.se3_exp(b)
    np.testing.assert_allclose(A @ lie.se3_inv(A), np.eye(4), atol=1e-12)
    np.testing.assert_allclose(lie.se3_inv(A), np.linalg.inv(A), atol=1e-10)
    np.testing.assert_allclose(lie.se3_inv(A @ B), lie.se3_inv(B) @ lie.se3_inv(A), atol=1e-10)
    np.testing.assert_allclose(lie.se3_apply(A @ B, p), lie.se3_apply(A, lie.se3_apply(B, p)), atol=1e-9)
    np.testing.assert_allclose(lie.se3_apply(lie.se3_inv(A), lie.se3_apply(A, p)), p, atol=1e-9)


@SETTINGS
@given(a=vec6, xi=vec6)
def test_adjoint_moves_perturbations(a: np.ndarray, xi: np.ndarray) -> None:
    T = lie.se3_exp(a)
    xi = xi * 0.1
    lhs = T @ lie.se3_exp(xi) @ lie.se3_inv(T)
    np.testing.assert_allclose(lhs, lie.se3_exp(lie.se3_adjoint(T) @ xi), atol=1e-9)


def test_exp_small_angle_branch_is_accurate() -> None:
    for ang in [0.0, 1e-9, 3e-6, 2e-5, 1e-3]:
        w = np.array([0.6, -0.8, 0.0]) * ang
        np.testing.assert_allclose(lie.so3_exp(w), Rotation.from_rotvec(w).as_matrix(), atol=1e-15)
        xi = np.concatenate([w, [0.1, 0.2, 0.3]])
        np.testing.assert_allclose(lie.se3_log(lie.se3_exp(xi)), xi, atol=1e-14)


def test_skew_vee_and_batching() -> None:
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(2, 5, 3))
    np.testing.assert_allclose(lie.skew(a) @ b[..., None], np.cross(a, b)[..., None], atol=1e-15)
    np.testing.assert_array_equal(lie.vee(lie.skew(a)), a)
    w = rng.normal(size=(2, 4, 3))
    R = lie.so3_exp(w)
    assert R.shape == (2, 4, 3, 3)
    np.testing.assert_allclose(R[1, 2], lie.so3_exp(w[1, 2]), atol=0)
    T = lie.se3_exp(rng.normal(size=(3, 6)))
    assert lie.se3_log(T).shape == (3, 6) and lie.se3_inv(T).shape == (3, 4, 4)
    np.testing.assert_allclose(
        lie.so3_exp(w.reshape(-1, 3)), Rotation.from_rotvec(w.reshape(-1, 3)).as_matrix()
    )


# ------------------------------------------------------------------------------------ Jacobians


def _num_jac_so3(x: np.ndarray, right: bool) -> np.ndarray:
    h = 1e-6
    J = np.zeros((3, 3))
    R = lie.so3_exp(x)
    for i in range(3):
        d = np.zeros(3)
        d[i] = h
        Rp, Rm = lie.so3_exp(x + d), lie.so3_exp(x - d)
        if right:
            J[:, i] = (lie.so3_log(R.T @ Rp) - lie.so3_log(R.T @ Rm)) / (2 * h)
        else:
            J[:, i] = (lie.so3_log(Rp @ R.T) - lie.so3_log(Rm @ R.T)) / (2 * h)
    return J


def _num_jac_se3(x: np.ndarray, right: bool) -> np.ndarray:
    h = 1e-6
    J = np.zeros((6, 6))
    T, Ti = lie.se3_exp(x), lie.se3_inv(lie.se3_exp(x))
    for i in range(6):
        d = np.zeros(6)
        d[i] = h
        Tp, Tm = lie.se3_exp(x + d), lie.se3_exp(x - d)
        if right:
            J[:, i] = (lie.se3_log(Ti @ Tp) - lie.se3_log(Ti @ Tm)) / (2 * h)
        else:
            J[:, i] = (lie.se3_log(Tp @ Ti) - lie.se3_log(Tm @ Ti)) / (2 * h)
    del T
    return J


@SETTINGS
@given(w=vec3, scale=st.sampled_from([1.0, 1e-3, 1e-6, 0.0]))
def test_so3_jacobians_match_numeric(w: np.ndarray, scale: float) -> None:
    w = _clip_angle(w, 2.5) * scale
    Jr, Jl = lie.so3_right_jacobian(w), lie.so3_left_jacobian(w)
    np.testing.assert_allclose(Jr, _num_jac_so3(w, right=True), atol=1e-7)
    np.testing.assert_allclose(Jl, _num_jac_so3(w, right=False), atol=1e-7)
    np.testing.assert_allclose(lie.so3_right_jacobian_inv(w) @ Jr, np.eye(3), atol=1e-10)
    np.testing.assert_allclose(lie.so3_left_jacobian_inv(w) @ Jl, np.eye(3), atol=1e-10)


@SETTINGS
@given(xi=vec6, scale=st.sampled_from([1.0, 1e-3, 1e-6]))
def test_se3_jacobians_match_numeric(xi: np.ndarray, scale: float) -> None:
    xi = xi.copy()
    xi[:3] = _clip_angle(xi[:3], 2.5) * scale
    xi[3:] = np.clip(xi[3:], -3.0, 3.0)
    # the numeric Jacobian's rounding (the logs' over 2h) grows with the translation: 1.1e-6 at
    # xi = (6e-5, 0, 0, 0, 2, 0) and 1.4e-6 at (1e-6, 0, 0, 3, 0, 0), both found by hypothesis
    tol = 1e-6 * (1.0 + float(np.linalg.norm(xi[3:])))
    np.testing.assert_allclose(lie.se3_right_jacobian(xi), _num_jac_se3(xi, right=True), atol=tol)
    np.testing.assert_allclose(lie.se3_left_jacobian(xi), _num_jac_se3(xi, right=False), atol=tol)


def test_se3_jacobian_block_layout_is_omega_first() -> None:
    xi = np.array([0.3, -0.2, 0.5, 1.0, 2.0, -1.0])
    J = lie.se3_left_jacobian(xi)
    np.testing.assert_array_equal(J[:3, 3:], np.zeros((3, 3)))  # rotation does not depend on v
    np.testing.assert_allclose(J[:3, :3], lie.so3_left_jacobian(xi[:3]), atol=0)


# ---------------------------------------------------------------------------------- quaternions


def test_quaternion_orders_against_known_values() -> None:
    s = np.sqrt(0.5)
    Rz90 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(lie.quat_xyzw_to_matrix([0.0, 0.0, s, s]), Rz90, atol=1e-15)
    np.testing.assert_allclose(lie.quat_wxyz_to_matrix([s, 0.0, 0.0, s]), Rz90, atol=1e-15)
    np.testing.assert_allclose(lie.matrix_to_quat_xyzw(Rz90), [0.0, 0.0, s, s], atol=1e-15)
    np.testing.assert_allclose(lie.matrix_to_quat_wxyz(Rz90), [s, 0.0, 0.0, s], atol=1e-15)


@SETTINGS
@given(q=arrays(np.float64, (4,), elements=st.floats(-1.0, 1.0)).filter(lambda q: np.linalg.norm(q) > 0.1))
def test_quaternion_round_trips_both_orders(q: np.ndarray) -> None:
    q = q / np.linalg.norm(q)
    R = lie.quat_xyzw_to_matrix(q)
    back = lie.matrix_to_quat_xyzw(R)
    assert back[3] >= 0.0  # canonical
    # the same rotation, the sign chosen so that w >= 0 (either sign when w == 0)
    sign = 1.0 if np.allclose(back, q, atol=1e-12) else -1.0
    np.testing.assert_allclose(back, sign * q, atol=1e-12)
    if abs(q[3]) > 1e-9:
        assert sign == np.sign(q[3])
    wxyz = np.roll(q, 1)
    np.testing.assert_allclose(lie.quat_wxyz_to_matrix(wxyz), R, atol=1e-12)
    np.testing.assert_allclose(lie.matrix_to_quat_wxyz(R), np.roll(back, 1), atol=1e-15)
    T = lie.se3_from_pos_quat_xyzw([1.0, 2.0, 3.0], q)
    p, q2 = lie.se3_to_pos_quat_xyzw(T)
    np.testing.assert_array_equal(p, [1.0, 2.0, 3.0])
    np.testing.assert_allclose(q2, back, atol=1e-12)



def test_matrix_to_quaternion_is_scipys_bitwise_one_by_one_and_batched() -> None:
    from scipy.spatial.transform import Rotation

    R = Rotation.random(2000, random_state=7).as_matrix()
    half = np.diag([1.0, -1.0, -1.0])  # 180 degrees about x: trace -1, a diagonal entry picks
    R = np.concatenate([R, np.eye(3)[None], half[None], np.diag([-1.0, 1.0, -1.0])[None]])
    ref = Rotation.from_matrix(R).as_quat()
    ref = np.where(ref[:, 3:] < 0.0, -ref, ref)
    np.testing.assert_array_equal(lie.matrix_to_quat_xyzw(R), ref)
    np.testing.assert_array_equal(np.array([lie.matrix_to_quat_xyzw(r) for r in R]), ref)
    np.testing.assert_array_equal(lie.matrix_to_quat_wxyz(R.reshape(-1, 1, 3, 3)), ref[:, None, [3, 0, 1, 2]])
    # a matrix off orthogonality by 1e-3 (scipy projects it first; here the formula's quaternion)
    np.testing.assert_allclose(lie.matrix_to_quat_xyzw(R[:50] * 1.001), ref[:50], atol=1e-3)

# -------------------------------------------------------------------------------- interpolation


def test_se3_interpolate_endpoints_and_midpoint() -> None:
    T0, T1 = _rand_T(1), _rand_T(2)
    np.testing.assert_allclose(lie.se3_interpolate(T0, T1, 0.0), T0, atol=1e-12)
    np.testing.assert_allclose(lie.se3_interpolate(T0, T1, 1.0), T1, atol=1e-12)
    mid = lie.se3_interpolate(T0, T1, 0.5)
    dR = lie.so3_log(T0[:3, :3].T @ T1[:3, :3])
    np.testing.assert_allclose(mid[:3, :3], T0[:3, :3] @ lie.so3_exp(0.5 * dR), atol=1e-12)
    np.testing.assert_allclose(mid[:3, 3], 0.5 * (T0[:3, 3] + T1[:3, 3]), atol=1e-15)
    many = lie.se3_interpolate(T0, T1, np.array([0.0, 0.5, 1.0]))
    assert many.shape == (3, 4, 4)
    np.testing.assert_allclose(many[1], mid, atol=1e-15)


def test_interpolate_poses_hits_samples_and_midpoints() -> None:
    T = _rand_T(3, 4)
    t_ns = np.array([0, 10_000_000, 30_000_000, 60_000_000], dtype=np.int64)
    out = lie.interpolate_poses(t_ns, t_ns, T)
    np.testing.assert_allclose(out, T, atol=1e-12)
    mid = lie.interpolate_poses([20_000_000], t_ns, T)[0]
    np.testing.assert_allclose(mid, lie.se3_interpolate(T[1], T[2], 0.5), atol=1e-12)


# ------------------------------------------------------------------------------------ bad input


def test_bad_input_errors() -> None:
    with pytest.raises(GeometryError, match=r"so3_exp: expected shape \(\.\.\., 3\), got \(4,\)"):
        lie.so3_exp(np.zeros(4))
    with pytest.raises(GeometryError, match=r"se3_log: expected shape \(\.\.\., 4, 4\), got \(3, 3\)"):
        lie.se3_log(np.eye(3))
    with pytest.raises(GeometryError, match="so3_log: rotation matrix has NaN or infinite entries"):
        lie.so3_log(np.full((3, 3), np.nan))
    with pytest.raises(GeometryError, match="quaternion norm differs from 1 by 1"):
        lie.quat_xyzw_to_matrix([0.0, 0.0, 0.0, 2.0])
    with pytest.raises(GeometryError, match="quaternion has NaN or infinite entries"):
        lie.quat_wxyz_to_matrix([np.nan, 0.0, 0.0, 1.0])
    with pytest.raises(GeometryError, match="matrix_to_quat_xyzw: rotation matrix has NaN"):
        lie.matrix_to_quat_xyzw(np.full((3, 3), np.inf))
    T = _rand_T(4, 3)
    with pytest.raises(GeometryError, match="times must be strictly increasing"):
        lie.interpolate_poses([0], [0, 5, 5], T)
    with pytest.raises(GeometryError, match="query times outside the trajectory's time span"):
        lie.interpolate_poses([11], [0, 5, 10], T)
    with pytest.raises(GeometryError, match="need at least two poses"):
        lie.interpolate_poses([0], [0], T[:1])
