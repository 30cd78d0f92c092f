"""Marginal priors on the gravity direction: Jacobians in the current tangent basis of the Unit3,
where gtsam's LinearContainerFactor keeps those of the linearization point (wrong after the
basis turns: for gravity near -z whenever |g_x| and |g_y| swap order)."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from tagvio.estimator.keys import GRAVITY, X
from tagvio.estimator.marginal import cost_floor, marginal_factor, unit3_chart_jacobian


def _unit(x: float, y: float) -> gtsam.Unit3:
    return gtsam.Unit3(np.array([x, y, -1.0]) / np.linalg.norm([x, y, -1.0]))


def _linear_prior(lin: gtsam.Values) -> gtsam.JacobianFactor:
    rng = np.random.default_rng(0)
    A_g = rng.normal(size=(8, 2))
    A_x = rng.normal(size=(8, 6))
    return gtsam.JacobianFactor(GRAVITY, A_g, X(0), A_x, rng.normal(size=8), gtsam.noiseModel.Unit.Create(8))


def _numeric_jacobian_g(f: gtsam.NonlinearFactor, v: gtsam.Values) -> np.ndarray:
    J = np.empty((8, 2))
    g = v.atUnit3(GRAVITY)
    for i in range(2):
        e = np.zeros(2)
        e[i] = 1e-6
        vp, vm = gtsam.Values(v), gtsam.Values(v)
        vp.update(GRAVITY, g.retract(e))
        vm.update(GRAVITY, g.retract(-e))
        J[:, i] = (f.unwhitenedError(vp) - f.unwhitenedError(vm)) / 2e-6
    return J


def test_gravity_prior_jacobian_follows_the_current_basis() -> None:
    lin = gtsam.Values()
    lin.insert(GRAVITY, _unit(0.002, 0.001))  # |x| > |y|: basis from the y axis
    lin.insert(X(0), gtsam.Pose3())
    cur = gtsam.Values(lin)
    cur.update(GRAVITY, _unit(0.001, 0.002))  # |x| < |y|: basis from the x axis (turned ~90 deg)
    ours = marginal_factor(_linear_prior(lin), lin)
    theirs = gtsam.LinearContainerFactor(_linear_prior(lin), lin)
    assert isinstance(ours, gtsam.CustomFactor)
    # same residual (same linear model) ...
    np.testing.assert_allclose(ours.unwhitenedError(cur), theirs.linearize(cur).jacobian()[1] * -1, atol=1e-9)
    # ... but only ours has the derivative of that residual along the optimizer's step
    J_num = _numeric_jacobian_g(ours, cur)
    J_ours = ours.linearize(cur).jacobian()[0][:, :2]
    J_theirs = theirs.linearize(cur).jacobian()[0][:, :2]
    np.testing.assert_allclose(J_ours, J_num, atol=1e-6)
    assert np.abs(J_theirs - J_num).max() > 0.3


def test_priors_without_gravity_stay_linear_container_factors() -> None:
    lin = gtsam.Values()
    lin.insert(X(0), gtsam.Pose3())
    lin.insert(X(1), gtsam.Pose3())
    jf = gtsam.JacobianFactor(X(0), np.eye(6), X(1), -np.eye(6), np.zeros(6), gtsam.noiseModel.Unit.Create(6))
    assert isinstance(marginal_factor(jf, lin), gtsam.LinearContainerFactor)


def _cost_hessian_vs_jacobian(rows: int) -> tuple[float, float]:
    """Cost at a perturbed point of the gravity prior from a HessianFactor (what Cholesky
    elimination leaves) and from the JacobianFactor it was made of; ``rows`` < 8 is rank deficient."""
    rng = np.random.default_rng(1)
    A_g, A_x, b = rng.normal(size=(rows, 2)), rng.normal(size=(rows, 6)), rng.normal(size=rows)
    jf = gtsam.JacobianFactor(GRAVITY, A_g, X(0), A_x, b, gtsam.noiseModel.Unit.Create(rows))
    lin = gtsam.Values()
    lin.insert(GRAVITY, _unit(0.002, 0.001))
    lin.insert(X(0), gtsam.Pose3())
    cur = gtsam.Values(lin)
    cur.update(GRAVITY, _unit(0.0025, 0.0012))
    cur.update(X(0), gtsam.Pose3.Expmap(0.01 * rng.normal(size=6)))
    from_hessian = marginal_factor(gtsam.HessianFactor(jf), lin)
    from_jacobian = marginal_factor(jf, lin)
    # the constant of the Hessian form drops: compare the cost differences to the linearization point
    def rise(f: gtsam.NonlinearFactor) -> float:
        return float(f.error(cur) - f.error(lin))

    return rise(from_hessian), rise(from_jacobian)


def test_gravity_prior_from_a_hessian_factor_has_the_same_cost() -> None:
    h, j = _cost_hessian_vs_jacobian(12)  # full rank: the Cholesky square root
    assert abs(h - j) < 1e-9 * max(1.0, abs(j)) and abs(j) > 1e-3
    h, j = _cost_hessian_vs_jacobian(5)  # rank 5 of 8: the eigendecomposition drops the null space
    assert abs(h - j) < 1e-9 * max(1.0, abs(j)) and abs(j) > 1e-3


def test_cost_floor_is_the_least_cost_of_a_marginal_prior() -> None:
    """A marginal over X(0) and X(1) with a residual no value explains (16 rows on 12 columns):
    its cost at the minimum (found by Levenberg-Marquardt) is the floor; a rank deficient one
    (8 rows on 12 columns) and the gravity-aware marginal have none."""
    rng = np.random.default_rng(1)
    lin = gtsam.Values()
    lin.insert(X(0), gtsam.Pose3())
    lin.insert(X(1), gtsam.Pose3(gtsam.Rot3.Rz(0.3), np.array([1.0, 0.0, 0.0])))
    A0, A1 = rng.normal(size=(8, 6)), rng.normal(size=(8, 6))
    jac = gtsam.JacobianFactor(X(0), A0, X(1), A1, rng.normal(size=8), gtsam.noiseModel.Unit.Create(8))
    extra = gtsam.JacobianFactor(X(0), np.vstack([np.eye(6), A0[:2]]), X(1), np.vstack([np.eye(6), A1[:2]]),
                                 rng.normal(size=8), gtsam.noiseModel.Unit.Create(8))
    g = gtsam.GaussianFactorGraph()
    g.add(jac)
    g.add(extra)
    f = marginal_factor(gtsam.HessianFactor(g), lin)  # 16 rows on 12 columns: not all explained
    graph = gtsam.NonlinearFactorGraph()
    graph.add(f)
    params = gtsam.LevenbergMarquardtParams()
    params.setRelativeErrorTol(1e-14)
    params.setAbsoluteErrorTol(1e-14)
    res = gtsam.LevenbergMarquardtOptimizer(graph, lin, params).optimize()
    floor = cost_floor(f)
    assert floor > 1.0
    assert abs(graph.error(res) - floor) < 1e-9 * floor
    assert cost_floor(marginal_factor(jac, lin)) < 1e-9  # 8 rows for 12 columns: all explained
    g_lin = gtsam.Values(lin)
    g_lin.insert(GRAVITY, _unit(0.002, 0.001))
    A = gtsam.JacobianFactor(GRAVITY, rng.normal(size=(8, 2)), X(0), A0, rng.normal(size=8),
                             gtsam.noiseModel.Unit.Create(8))
    assert cost_floor(marginal_factor(A, g_lin)) == 0.0


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-4, 0.3, 2.5])
def test_the_unit3_chart_jacobian_is_the_derivative_of_gtsams_chart(angle: float) -> None:
    """``d lin.localCoordinates(cur.retract(xi)) / d xi`` against central differences, from the
    same point (gtsam's series) to far apart, with the bases on both sides of a swap."""
    rng = np.random.default_rng(int(angle * 1e3) + 1)
    for _ in range(4):
        lin = _unit(*rng.normal(0, 0.01, 2))
        axis = np.cross(lin.point3(), rng.normal(size=3))
        cur = gtsam.Unit3(gtsam.Rot3.Rodrigues(angle * axis / np.linalg.norm(axis)).rotate(lin.point3()))
        J = unit3_chart_jacobian(lin, cur)
        num = np.empty((2, 2))
        for i in range(2):
            e = np.zeros(2)
            e[i] = 1e-6
            num[:, i] = (lin.localCoordinates(cur.retract(e)) - lin.localCoordinates(cur.retract(-e))) / 2e-6
        np.testing.assert_allclose(J, num, atol=2e-7)


@pytest.mark.parametrize("rank", [40, 31, 7, 0])
def test_the_square_root_of_a_marginal_of_any_rank(rank: int) -> None:
    """``A^T A = G`` and ``A^T b = g`` (g in the range of G, as a marginal's), with as many rows as
    the rank: Cholesky at full rank, the pivoted Cholesky below it (and nothing for G = 0)."""
    from tagvio.estimator.marginal import _square_root

    rng = np.random.default_rng(rank)
    J = rng.normal(size=(rank, 40)) * np.logspace(0, 3, 40)  # columns of different scales
    G, g = J.T @ J, J.T @ rng.normal(size=rank)
    info = np.zeros((41, 41))
    info[:40, :40], info[:40, 40], info[40, :40], info[40, 40] = G, g, g, 5.0
    A, b = _square_root(info)
    assert A.shape == (rank, 40) and b.shape == (rank,)
    scale = max(float(np.abs(G).max()), 1.0)
    np.testing.assert_allclose(A.T @ A, G, rtol=0, atol=1e-10 * scale)
    np.testing.assert_allclose(A.T @ b, g, rtol=0, atol=1e-8 * max(float(np.abs(g).max()), 1.0))
