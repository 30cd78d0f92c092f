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

import operator
from collections.abc import Callable
from typing import Any

import gtsam
import numpy as np
import scipy.linalg
import scipy.linalg.lapack
from numpy.typing import NDArray

from tagvio.estimator.params import PARAMS, ParamKind

__all__ = ["cost_floor", "marginal_factor", "unit3_chart_jacobian"]

FloatArray = NDArray[np.float64]

_MACHINE_EPS = float(np.finfo(np.float64).eps)
_RANK_TOL = 1e-12  # pivots of the pivoted Cholesky below this fraction of the largest: the null space


def marginal_factor(linear: gtsam.GaussianFactor, values: gtsam.Values) -> gtsam.NonlinearFactor:
    """The nonlinear factor for a marginal (linear) factor linearized at ``values``."""
    keys = [int(k) for k in linear.keys()]
    if not any(kind is not None and kind.basis_dependent for kind in map(PARAMS.get, keys)):
        return gtsam.LinearContainerFactor(linear, values)
    return UnitAwareMarginal.create(linear, values, keys)


def cost_floor(factor: gtsam.NonlinearFactor) -> float:
    """The least cost a marginal prior can take, its constant: a ``LinearContainerFactor`` keeps
    the cost of every measurement marginalized into it that no value explains (the residuals at
    their optimum; it grows with the run), ``0.5 (c - g^T G^+ g)`` of its augmented information
    ``[[G, g], [g^T, c]]``; a :class:`UnitAwareMarginal` has none (``|A x - b|^2`` with ``b`` in
    the range of ``A``). Never more than the factor's cost at its linearization point."""
    if not isinstance(factor, gtsam.LinearContainerFactor):
        return 0.0
    info = np.asarray(factor.factor().augmentedInformation())
    c = float(info[-1, -1])
    _, b = _square_root(info)  # g^T G^+ g = |b|^2 (b = L^-1 g), rank deficient marginals included
    floor = 0.5 * (c - float(b @ b))
    return min(max(floor, 0.0), 0.5 * c) if np.isfinite(floor) else 0.0


class UnitAwareMarginal:
    """A marginal prior ``|A local(x_lin, x) - b|^2`` with Unit3 Jacobians in the current basis."""

    @staticmethod
    def create(linear: gtsam.GaussianFactor, values: gtsam.Values, keys: list[int]) -> gtsam.CustomFactor:
        if isinstance(linear, gtsam.JacobianFactor):
            Ab = np.asarray(linear.augmentedJacobian())
            A, b = Ab[:, :-1], Ab[:, -1]
        else:
            A, b = _square_root(np.asarray(linear.augmentedInformation()))
        kinds = [PARAMS.of(k) for k in keys]
        lins = [kind.read(values, k) for kind, k in zip(kinds, keys)]
        dims = [kind.tangent_dim(x0) for kind, x0 in zip(kinds, lins)]
        if sum(dims) != A.shape[1]:
            raise ValueError(f"marginal factor: {A.shape[1]} columns for variables of total dimension "
                             f"{sum(dims)}")
        starts = np.cumsum([0, *dims])
        blocks = [np.ascontiguousarray(A[:, starts[n]:starts[n + 1]]) for n in range(len(keys))]
        locals_ = [_local(kind, x0, k) for kind, x0, k in zip(kinds, lins, keys)]
        units = [(n, k, x0) for n, (kind, x0, k) in enumerate(zip(kinds, lins, keys)) if kind.basis_dependent]
        for _, _, x0 in units:
            if not isinstance(x0, gtsam.Unit3):
                raise ValueError(f"marginal factor: basis dependent variable of type {type(x0).__name__} "
                                 "(only Unit3 is known)")
        fixed = [(n, Ak) for n, Ak in enumerate(blocks) if all(n != u[0] for u in units)]

        def error(this: gtsam.CustomFactor, v: gtsam.Values, H: list[FloatArray] | None) -> FloatArray:
            r: FloatArray = A @ np.concatenate([f(v) for f in locals_]) - b
            if H is not None:
                for n, Ak in fixed:
                    H[n] = Ak
                for n, k, x0 in units:  # mapped into the current basis
                    H[n] = blocks[n] @ unit3_chart_jacobian(x0, v.atUnit3(k))
            return r

        return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(A.shape[0]), keys, error)


def _local(kind: ParamKind, x0: Any, key: int) -> Callable[[gtsam.Values], FloatArray]:
    """``values -> kind.local(x0, value of key)``, bound once (the marginal's error runs per
    iteration): gtsam's ``localCoordinates`` or, for vectors and points, the difference."""
    read = operator.methodcaller(kind.getter, int(key))
    if kind.euclidean:
        x0v = np.asarray(x0, dtype=np.float64).reshape(-1)
        return lambda v: np.asarray(read(v), dtype=np.float64).reshape(-1) - x0v
    local = x0.localCoordinates
    return lambda v: np.asarray(local(read(v)), dtype=np.float64).reshape(-1)


def unit3_chart_jacobian(lin: gtsam.Unit3, cur: gtsam.Unit3) -> FloatArray:
    """``d lin.localCoordinates(cur.retract(xi)) / d xi`` at ``xi = 0`` (2x2), analytic.

    gtsam's ``Unit3::localCoordinates(q) = B_p^T y(x) (q - x p)`` with ``x = p.q`` and
    ``y = acos(x) / sqrt(1 - x^2)`` (``1 - (x - 1) / 3`` where ``1 - x^2`` is below machine
    epsilon), and ``retract`` moves ``q`` along its basis ``B_q`` to first order. So the Jacobian
    is ``B_p^T [y' (q - x p) p^T + y (I - p p^T)] B_q`` with ``y' = (x y - 1) / (1 - x^2)``
    (``-1/3`` at the series). Antipodal points (gtsam's constant ``(pi, 0)``): zero."""
    p = np.asarray(lin.point3(), dtype=np.float64)
    q = np.asarray(cur.point3(), dtype=np.float64)
    B_p = np.asarray(lin.basis(), dtype=np.float64)
    B_q = np.asarray(cur.basis(), dtype=np.float64)
    x = float(p @ q)
    z = 1.0 - x * x
    if z < _MACHINE_EPS:
        if x <= 0.0:
            return np.zeros((2, 2))
        y, dy = 1.0 - (x - 1.0) / 3.0, -1.0 / 3.0
    else:
        y = float(np.arccos(x)) / np.sqrt(z)
        dy = (x * y - 1.0) / z
    # B_p^T p = 0 (the basis spans p's tangent plane): B_p^T (q - x p) = B_p^T q, B_p^T (I - p p^T) = B_p^T
    J: FloatArray = dy * np.outer(B_p.T @ q, p @ B_q) + y * (B_p.T @ B_q)
    return J


def _square_root(info: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``A``, ``b`` with ``A^T A = G`` and ``A^T b = g`` for the augmented information
    ``[[G, g], [g^T, c]]``: Cholesky (``A = L^T``, ``b = L^-1 g``); a marginal may be rank
    deficient, then the pivoted Cholesky (LAPACK's ``dpstrf``, pivots below 1e-12 of the largest
    dropped: ``G = P L L^T P^T`` with L of the rank's columns, ``A = L^T P^T``, ``b = L_r^-1 (P^T
    g)_r``, exact for ``g`` in the range of ``G``, as a marginal's is): the cost function
    ``|A x - b|^2`` of an eigendecomposition's square root, at about a third of its time (7 against
    24 ms at ~400 dimensions, docs/estimator.md)."""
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
    n = G.shape[0]
    top = float(np.max(np.diag(G), initial=0.0))
    if n == 0 or not top > 0.0:
        return np.zeros((0, n)), np.zeros(0)
    c, piv, rank, status = scipy.linalg.lapack.dpstrf(G, lower=1, tol=_RANK_TOL * top)
    if status < 0:  # an argument LAPACK refused: cannot happen for a symmetric float matrix
        raise ValueError(f"marginal factor: dpstrf failed ({status})")
    r = int(rank)
    p = np.asarray(piv, dtype=np.intp)[:n] - 1  # LAPACK's pivots count from 1
    L = np.tril(c)[:, :r]
    A = np.zeros((r, n))
    A[:, p] = L.T
    b = scipy.linalg.solve_triangular(L[:r, :r], g[p][:r], lower=True)
    return A, b
