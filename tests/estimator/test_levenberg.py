"""The Python-driven Levenberg-Marquardt: gtsam's steps, to the last bit, with Python's values."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from tagvio.estimator.levenberg import LevenbergMarquardt


def _range_problem(robust: bool) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
    """Four 2-D points held by Python range factors to three anchors (one range an outlier where
    ``robust``), with priors that make it determined; started 0.5 m off."""
    rng = np.random.default_rng(3)
    anchors = np.array([[0.0, 0.0], [4.0, 0.0], [0.0, 4.0]])
    truth = rng.uniform(0.5, 3.5, (4, 2))
    graph = gtsam.NonlinearFactorGraph()
    base = gtsam.noiseModel.Isotropic.Sigma(1, 0.01)
    huber = gtsam.noiseModel.mEstimator.Huber.Create(1.345)
    noise = gtsam.noiseModel.Robust.Create(huber, base) if robust else base
    for i, p in enumerate(truth):
        for j, a in enumerate(anchors):
            r = float(np.linalg.norm(p - a)) + (0.3 if (robust and i == 1 and j == 2) else 0.0)

            def err(this: gtsam.CustomFactor, v: gtsam.Values, H: list[np.ndarray] | None,
                    a: np.ndarray = a, r: float = r) -> np.ndarray:
                x = v.atVector(this.keys()[0])
                d = x - a
                n = float(np.linalg.norm(d))
                if H is not None:
                    H[0] = (d / n).reshape(1, 2)
                return np.array([n - r])

            graph.add(gtsam.CustomFactor(noise, [i], err))
        graph.add(gtsam.PriorFactorVector(i, p, gtsam.noiseModel.Isotropic.Sigma(2, 1.0)))
    values = gtsam.Values()
    for i, p in enumerate(truth):
        values.insert(i, p + np.array([0.5, -0.4]))
    return graph, values


def _params() -> gtsam.LevenbergMarquardtParams:
    p = gtsam.LevenbergMarquardtParams()
    p.setRelativeErrorTol(1e-10)
    p.setAbsoluteErrorTol(0.0)
    return p


@pytest.mark.parametrize("robust", [False, True])
def test_every_iteration_is_gtsams(robust: bool) -> None:
    """Ten iterations: the converged problem's last ones raise lambda to its bound and stop."""
    graph, values = _range_problem(robust)
    ref = gtsam.LevenbergMarquardtOptimizer(graph, values, _params())
    opt = LevenbergMarquardt(graph, values, _params())
    assert opt.error() == ref.error()
    for _ in range(10):
        ref.iterate()
        opt.iterate()
        assert opt.iterations() == ref.iterations()
        assert opt.lambda_() == ref.lambda_()
        assert opt.error() == ref.error()
        for i in range(4):
            np.testing.assert_array_equal(opt.values().atVector(i), ref.values().atVector(i))
    assert opt.iterations() >= 5 and opt.error() < 0.5 * graph.error(values)
    if not robust:
        assert opt.error() < 1e-20 and opt.lambda_() >= 1e5  # converged, then no step left


def test_the_start_is_copied() -> None:
    graph, values = _range_problem(False)
    start = values.atVector(0).copy()
    opt = LevenbergMarquardt(graph, values, _params())
    opt.iterate()
    np.testing.assert_array_equal(values.atVector(0), start)
    assert not np.array_equal(opt.values().atVector(0), start)


def _uphill(this: gtsam.CustomFactor, v: gtsam.Values, H: list[np.ndarray] | None) -> np.ndarray:
    x = v.atVector(this.keys()[0])
    if H is not None:
        H[0] = -np.eye(1)  # the true Jacobian of x - 5 is +1
    return np.asarray(x - 5.0, dtype=np.float64)


def test_no_descent_raises_lambda_to_its_bound_as_gtsam() -> None:
    graph = gtsam.NonlinearFactorGraph()
    graph.add(gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(1), [0], _uphill))
    values = gtsam.Values()
    values.insert(0, np.array([1.0]))
    ref = gtsam.LevenbergMarquardtOptimizer(graph, values, _params())
    opt = LevenbergMarquardt(graph, values, _params())
    ref.iterate()
    opt.iterate()
    assert opt.iterations() == ref.iterations() == 0
    assert opt.lambda_() == ref.lambda_() >= 1e5
    assert opt.error() == ref.error() == pytest.approx(8.0)


@pytest.mark.parametrize("option", ["setDiagonalDamping", "setUseFixedLambdaFactor"])
def test_other_schedules_are_refused(option: str) -> None:
    graph, values = _range_problem(False)
    p = _params()
    getattr(p, option)(option == "setDiagonalDamping")
    with pytest.raises(ValueError, match="diagonal damping and a varying lambda factor are not supported"):
        LevenbergMarquardt(graph, values, p)


def test_many_variables_cost_no_copies() -> None:
    """The reason for the class: a Python factor's callback inside gtsam's own iterate() copies the
    whole Values (pybind11 copies a C++ object it has no wrapper for); driven from Python, the
    callbacks see the one Values object the optimizer holds."""
    seen: set[int] = set()

    def err(this: gtsam.CustomFactor, v: gtsam.Values, H: list[np.ndarray] | None) -> np.ndarray:
        seen.add(id(v))
        if H is not None:
            H[0] = np.eye(1)
        return np.asarray(v.atVector(this.keys()[0]) - 1.0)

    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    for i in range(50):
        graph.add(gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(1), [i], err))
        values.insert(i, np.array([0.0]))
    opt = LevenbergMarquardt(graph, values, _params())
    seen.clear()
    opt.iterate()
    assert len(seen) <= 2  # the values linearized at and the trial values, once each
    assert opt.error() < 1e-8  # one damped Gauss-Newton step of a linear problem
