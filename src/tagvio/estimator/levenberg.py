"""gtsam's Levenberg-Marquardt, its steps driven from Python so that the values stay Python's.

gtsam's ``LevenbergMarquardtOptimizer.iterate()`` keeps its values in C++. A Python
``CustomFactor`` evaluated there receives them through pybind11, which copies a C++ object that
has no Python wrapper: every callback copies the whole ``Values``. On a full batch (one corner
factor per frame and camera, three variables per frame) that is quadratic in the recording:
measured on one LM iteration over 3,000 poses with one Python factor each, 12.3 s against 0.15 s
with built-in factors; on ``tagvio calibrate``'s 60 s stereo batch, 2.9 s of an iteration's 3.4 s.
Called from Python, ``linearize`` and ``error`` hand the callbacks the Python object that holds
the values, with no copy.

:class:`LevenbergMarquardt` is gtsam's algorithm step for step (``LevenbergMarquardtOptimizer.cpp``:
the damped system of one isotropic prior ``sqrt(lambda) I`` per variable, the multifrontal
Cholesky solve in COLAMD order, the model-fidelity test, the lambda schedule, the small-change
stop), with the same interface as far as tagvio uses it (``iterate``, ``values``, ``error``,
``iterations``, ``lambda_``), so the same results.
"""

from __future__ import annotations

import gtsam
import numpy as np

__all__ = ["MIN_MODEL_FIDELITY", "LevenbergMarquardt"]

#: gtsam's ``LevenbergMarquardtParams::minModelFidelity`` default (not exposed to Python)
MIN_MODEL_FIDELITY = 1e-3


class LevenbergMarquardt:
    """Minimize ``graph`` from ``values`` (copied) with ``params``' lambda schedule and relative
    tolerance; gtsam's defaults elsewhere (no diagonal damping, multifrontal Cholesky, COLAMD)."""

    def __init__(
        self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, params: gtsam.LevenbergMarquardtParams
    ) -> None:
        if params.getDiagonalDamping() or not params.getUseFixedLambdaFactor():
            raise ValueError(
                "LevenbergMarquardt: diagonal damping and a varying lambda factor are not supported "
                "(gtsam's defaults: neither)"
            )
        self.graph = graph
        self._values = gtsam.Values(values)
        self._error = float(graph.error(self._values))
        self._lambda = float(params.getlambdaInitial())
        self._factor = float(params.getlambdaFactor())
        self._lower = float(params.getlambdaLowerBound())
        self._upper = float(params.getlambdaUpperBound())
        self._relative_tol = float(params.getRelativeErrorTol())
        self._iterations = 0
        self._ordering = graph.orderingCOLAMD()
        zero = self._values.zeroVectors()
        self._dims = [(int(k), int(zero.at(k).shape[0])) for k in self._values.keys()]
        self._priors: dict[int, tuple[np.ndarray, np.ndarray]] = {
            d: (np.eye(d), np.zeros(d)) for d in {d for _, d in self._dims}
        }

    def values(self) -> gtsam.Values:
        return self._values

    def error(self) -> float:
        return self._error

    def iterations(self) -> int:
        return self._iterations

    def lambda_(self) -> float:
        return self._lambda

    def _damped(self, linear: gtsam.GaussianFactorGraph) -> gtsam.GaussianFactorGraph:
        damped = gtsam.GaussianFactorGraph()
        damped.push_back(linear)
        sigma = 1.0 / np.sqrt(self._lambda)
        models = {d: gtsam.noiseModel.Isotropic.Sigma(d, sigma) for d in self._priors}
        for key, d in self._dims:
            A, b = self._priors[d]
            damped.push_back(gtsam.JacobianFactor(key, A, b, models[d]))
        return damped

    def iterate(self) -> None:
        """One outer iteration: linearize once, then raise lambda until a step is taken, lambda
        reaches its upper bound, or the cost change is below the relative tolerance (the latter
        two leave ``iterations`` unchanged, as gtsam's)."""
        linear = self.graph.linearize(self._values)
        zero = self._values.zeroVectors()
        while True:
            try:
                delta = self._damped(linear).optimize(self._ordering)
                solved = True
            except RuntimeError:  # gtsam's IndeterminantLinearSystemException
                solved = False
            success = stop = False
            if solved:
                old_lin = float(linear.error(zero))
                lin_change = old_lin - float(linear.error(delta))
                if lin_change >= 0:
                    new_values = self._values.retract(delta)
                    new_error = float(self.graph.error(new_values))
                    change = self._error - new_error
                    if lin_change > np.finfo(float).eps * old_lin:
                        success = change / lin_change > MIN_MODEL_FIDELITY  # the model's fidelity
                    if abs(change) < self._relative_tol * self._error:
                        stop = True
            if success:
                self._lambda = max(self._lower, self._lambda / self._factor)
                self._values, self._error = new_values, new_error
                self._iterations += 1
                return
            if stop:
                return
            self._lambda *= self._factor
            if self._lambda >= self._upper:
                return
