"""The full batch's Levenberg-Marquardt loop: the same steps as gtsam's ``optimize()``, and why it
stopped (converged, no iteration, the iteration limit); :class:`LevenbergMarquardt` against
gtsam's optimizer."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from tagvio.estimator.batch import STOP_REASONS, _optimize
from tagvio.estimator.levenberg import LevenbergMarquardt


def _pose_problem() -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
    """Three poses with priors and between factors, started far from the solution."""
    graph = gtsam.NonlinearFactorGraph()
    noise = gtsam.noiseModel.Isotropic.Sigma(6, 0.1)
    truth = [gtsam.Pose3(gtsam.Rot3.Rz(0.3 * i), gtsam.Point3(i, 0.5 * i, 0.0)) for i in range(3)]
    graph.add(gtsam.PriorFactorPose3(0, truth[0], noise))
    for i in range(2):
        graph.add(gtsam.BetweenFactorPose3(i, i + 1, truth[i].between(truth[i + 1]), noise))
    graph.add(gtsam.PriorFactorPose3(2, truth[2], noise))
    values = gtsam.Values()
    for i, T in enumerate(truth):
        values.insert(i, T.compose(gtsam.Pose3(gtsam.Rot3.Rx(1.0 + 0.2 * i), gtsam.Point3(2.0, -1.0, 3.0))))
    return graph, values


def _params(max_iterations: int) -> gtsam.LevenbergMarquardtParams:
    p = gtsam.LevenbergMarquardtParams()
    p.setMaxIterations(max_iterations)
    p.setRelativeErrorTol(1e-7)
    p.setAbsoluteErrorTol(1e-9)
    return p


def test_the_loop_takes_gtsams_steps_and_says_it_converged() -> None:
    graph, values = _pose_problem()
    reference = gtsam.LevenbergMarquardtOptimizer(graph, values, _params(50))
    expected = reference.optimize()
    opt = LevenbergMarquardt(graph, values, _params(50))
    assert _optimize(opt, _params(50), 50) == (True, "converged")
    assert opt.iterations() == reference.iterations() > 1
    assert opt.error() == reference.error() < 1e-12
    for i in range(3):
        np.testing.assert_array_equal(opt.values().atPose3(i).matrix(), expected.atPose3(i).matrix())


def test_the_iteration_limit_is_not_convergence() -> None:
    graph, values = _pose_problem()
    opt = LevenbergMarquardt(graph, values, _params(1))
    assert _optimize(opt, _params(1), 1) == (False, "max_iterations")
    assert opt.iterations() == 1 and 1e-6 < opt.error() < graph.error(values)


def _wrong_jacobian(this: gtsam.CustomFactor, v: gtsam.Values, H: list[np.ndarray] | None) -> np.ndarray:
    x = v.atVector(this.keys()[0])
    if H is not None:
        H[0] = -np.eye(1)  # the true Jacobian of x - 5 is +1: every step goes uphill
    return np.asarray(x - 5.0, dtype=np.float64)


def test_no_step_lowering_the_cost_is_no_iteration() -> None:
    """A cost LM cannot lower from its start (here: a wrong Jacobian; in a real run, e.g. a start
    its linearization does not describe): gtsam's optimize() ends as if converged with 0
    iterations, the loop says it made none."""
    graph = gtsam.NonlinearFactorGraph()
    graph.add(gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(1), [0], _wrong_jacobian))
    values = gtsam.Values()
    values.insert(0, np.array([1.0]))
    reference = gtsam.LevenbergMarquardtOptimizer(graph, values, _params(50))
    reference.optimize()
    assert reference.iterations() == 0 and reference.error() == pytest.approx(8.0)  # silently "done"
    opt = LevenbergMarquardt(graph, values, _params(50))
    converged, reason = _optimize(opt, _params(50), 50)
    assert (converged, reason) == (False, "no_iteration")
    assert opt.iterations() == 0 and opt.error() == pytest.approx(8.0)
    assert "made no iteration" in STOP_REASONS[reason]


def test_a_non_finite_start_is_reported() -> None:
    graph, values = _pose_problem()
    values.update(1, gtsam.Pose3(gtsam.Rot3(), gtsam.Point3(np.nan, 0.0, 0.0)))
    opt = LevenbergMarquardt(graph, values, _params(50))
    assert _optimize(opt, _params(50), 50) == (False, "non_finite")
