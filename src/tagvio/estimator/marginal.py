"""Marginal priors: the Gaussian factor that marginalization leaves, as a nonlinear factor.

gtsam's ``LinearContainerFactor`` keeps the linear factor's Jacobians in the tangent space of its
linearization point and evaluates ``A * local(x_lin, x) - b``, applying the Jacobians unchanged
to the optimizer's step, which is taken in the tangent space at the *current* estimate. For
Pose3, vectors and biases the two tangent spaces agree to first order. For the gravity direction
(``Unit3``) they need not: gtsam builds a Unit3's tangent basis from the point itself, using the
world axis with the smallest component, so for gravity near the map's -z the basis turns by
about 90 degrees whenever |g_x| and |g_y| swap order (measured: 24 times in a 6 s simulated run),
and a prior linearized before such a swap pulls gravity in the wrong tangent directions. Over a
long window that corrupted the estimate (6 s simulation, 50 keyframes: ATE 1.34 mm; with the
direction fixed 0.41 mm).

:func:`marginal_factor` therefore keeps ``LinearContainerFactor`` (C++, fast) for priors without a
Unit3 key and wraps priors on gravity in :class:`UnitAwareMarginal`: a CustomFactor (one or two
per window) with the same linear model whose gravity Jacobian is mapped into the current tangent
basis, ``A_g * d local(g_lin, g Exp(xi)) / d xi``.
"""

from __future__ import annotations

from collections.abc import Callable

import gtsam
import numpy as np
from numpy.typing import NDArray

from tagvio.estimator.keys import GRAVITY

__all__ = ["marginal_factor"]

FloatArray = NDArray[np.float64]

_EPS = 1e-6


def _chart(key: int, lin: gtsam.Values) -> tuple[int, Callable[[gtsam.Values], FloatArray], bool]:
    """(dimension, local coordinates of the current value at the linearization point, is Unit3)."""
    c = chr(gtsam.Symbol(key).chr())
    if c == "g":
        u = lin.atUnit3(key)
        return 2, lambda v: np.asarray(u.localCoordinates(v.atUnit3(key))), True
    if c in "xet":
        p = lin.atPose3(key)
        return 6, lambda v: np.asarray(p.localCoordinates(v.atPose3(key))), False
    if c == "b":
        b = lin.atConstantBias(key)
        return 6, lambda v: np.asarray(b.localCoordinates(v.atConstantBias(key))), False
    if c == "l":
        q = np.asarray(lin.atPoint3(key))
        return 3, lambda v: np.asarray(v.atPoint3(key)) - q, False
    x0 = np.asarray(lin.atVector(key))
    return x0.shape[0], lambda v: np.asarray(v.atVector(key)) - x0, False


def marginal_factor(linear: gtsam.GaussianFactor, values: gtsam.Values) -> gtsam.NonlinearFactor:
    """The nonlinear factor for a marginal (linear) factor linearized at ``values``."""
    keys = [int(k) for k in linear.keys()]
    if GRAVITY not in keys:
        return gtsam.LinearContainerFactor(linear, values)
    return UnitAwareMarginal.create(linear, values, keys)



class UnitAwareMarginal:
    """A marginal prior ``|A local(x_lin, x) - b|^2`` with Unit3 Jacobians in the current basis."""

    @staticmethod
    def create(linear: gtsam.GaussianFactor, values: gtsam.Values, keys: list[int]) -> gtsam.CustomFactor:
        if isinstance(linear, gtsam.JacobianFactor):
            Ab = np.asarray(linear.augmentedJacobian())
            A, b = Ab[:, :-1], Ab[:, -1]
        else:
            A, b = _square_root(np.asarray(linear.augmentedInformation()))
        charts = [_chart(k, values) for k in keys]
        cols: list[slice] = []
        j = 0
        for d, _, _ in charts:
            cols.append(slice(j, j + d))
            j += d
        if j != A.shape[1]:
            raise ValueError(f"marginal factor: {A.shape[1]} columns for variables of total dimension {j}")
        lin_units = {k: values.atUnit3(k) for k, (_, _, is_u) in zip(keys, charts) if is_u}

        def error(this: gtsam.CustomFactor, v: gtsam.Values, H: list[FloatArray] | None) -> FloatArray:
            delta = np.concatenate([f(v) for _, f, _ in charts])
            r: FloatArray = A @ delta - b
            if H is not None:
                for n, (k, (_, _, is_u)) in enumerate(zip(keys, charts)):
                    Ak = A[:, cols[n]]
                    if is_u:
                        Ak = Ak @ _unit_chart_jacobian(lin_units[k], v.atUnit3(k))
                    H[n] = Ak
            return r

        return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(A.shape[0]), keys, error)


def _square_root(info: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``A``, ``b`` with ``A^T A = G`` and ``A^T b = g`` for the augmented information
    ``[[G, g], [g^T, c]]``: Cholesky (``A = L^T``, ``b = L^-1 g``); a marginal may be rank
    deficient, then an eigendecomposition whose null space is dropped (eigh is ~40x slower)."""
    G, g = info[:-1, :-1], info[:-1, -1]
    G = 0.5 * (G + G.T)
    try:
        Lc = np.linalg.cholesky(G)
    except np.linalg.LinAlgError:
        Lc = None
    if Lc is not None and np.min(np.diag(Lc)) > 1e-6 * np.max(np.diag(Lc)):
        A: FloatArray = np.ascontiguousarray(Lc.T)
        b: FloatArray = np.linalg.solve(Lc, g)
        return A, b
    s, U = np.linalg.eigh(G)
    keep = s > 1e-12 * max(float(s.max(initial=0.0)), 1e-300)
    r = np.sqrt(s[keep])
    Uk = U[:, keep]
    return r[:, None] * Uk.T, (Uk.T @ g) / r


def _unit_chart_jacobian(lin: gtsam.Unit3, cur: gtsam.Unit3) -> FloatArray:
    """d local(lin, cur.retract(xi)) / d xi at xi = 0 (2, 2), by central differences."""
    J = np.empty((2, 2))
    for i in range(2):
        e = np.zeros(2)
        e[i] = _EPS
        plus = np.asarray(lin.localCoordinates(cur.retract(e)))
        minus = np.asarray(lin.localCoordinates(cur.retract(-e)))
        J[:, i] = (plus - minus) / (2 * _EPS)
    return J
