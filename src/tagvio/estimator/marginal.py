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

from typing import Any

import gtsam
import numpy as np
from numpy.typing import NDArray

from tagvio.estimator.params import PARAMS, ParamKind

__all__ = ["cost_floor", "marginal_factor"]

FloatArray = NDArray[np.float64]

_EPS = 1e-6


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
        charts = [PARAMS.chart(k, values) for k in keys]
        cols: list[slice] = []
        j = 0
        for d, _, _ in charts:
            cols.append(slice(j, j + d))
            j += d
        if j != A.shape[1]:
            raise ValueError(f"marginal factor: {A.shape[1]} columns for variables of total dimension {j}")
        lin_units = {k: (PARAMS.of(k), PARAMS.of(k).read(values, k))
                     for k, (_, _, is_u) in zip(keys, charts) if is_u}

        def error(this: gtsam.CustomFactor, v: gtsam.Values, H: list[FloatArray] | None) -> FloatArray:
            delta = np.concatenate([f(v) for _, f, _ in charts])
            r: FloatArray = A @ delta - b
            if H is not None:
                for n, (k, (_, _, is_u)) in enumerate(zip(keys, charts)):
                    Ak = A[:, cols[n]]
                    if is_u:
                        kind, lin = lin_units[k]
                        Ak = Ak @ _chart_jacobian(kind, lin, kind.read(v, k))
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


def _chart_jacobian(kind: ParamKind, lin: Any, cur: Any) -> FloatArray:
    """d local(lin, cur.retract(xi)) / d xi at xi = 0 for a basis-dependent kind (Unit3: 2x2), by
    central differences."""
    d = kind.tangent_dim(cur)
    J = np.empty((d, d))
    for i in range(d):
        e = np.zeros(d)
        e[i] = _EPS
        plus = kind.local(lin, kind.retract(cur, e))
        minus = kind.local(lin, kind.retract(cur, -e))
        J[:, i] = (plus - minus) / (2 * _EPS)
    return J
