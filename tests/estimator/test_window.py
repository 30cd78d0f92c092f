"""Window marginalization: the linear prior it leaves is the Schur complement, so the remaining
keys' marginal covariance and estimate equal those of the full problem."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from tagvio.estimator.keys import E, X
from tagvio.estimator.window import Window
from tagvio.geometry.lie import se3_exp


def _problem(rng: np.random.Generator) -> Window:
    w = Window(max_iterations=10)
    noise = gtsam.noiseModel.Diagonal.Sigmas(np.r_[[0.01] * 3, [0.02] * 3])
    T = [se3_exp(np.r_[0.1 * k, 0.0, 0.05 * k, k * 0.5, 0.0, 0.1]) for k in range(5)]
    w.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(T[0]), noise), "prior")
    w.add(gtsam.PriorFactorPose3(E(0), gtsam.Pose3(), gtsam.noiseModel.Isotropic.Sigma(6, 0.1)), "prior")
    for k in range(4):
        d = np.linalg.inv(T[k]) @ T[k + 1] @ se3_exp(rng.normal(0, 0.01, 6))
        w.add(gtsam.BetweenFactorPose3(X(k), X(k + 1), gtsam.Pose3(d), noise), "motion")
        # a static parameter seen from every state (like an extrinsic)
        w.add(gtsam.BetweenFactorPose3(X(k), E(0), gtsam.Pose3(np.linalg.inv(T[k])), noise), "static")
    vals = gtsam.Values()
    for k in range(5):
        vals.insert(X(k), gtsam.Pose3(T[k] @ se3_exp(rng.normal(0, 0.02, 6))))
    vals.insert(E(0), gtsam.Pose3(se3_exp(rng.normal(0, 0.02, 6))))
    w.insert(vals)
    return w


def test_marginalization_is_the_schur_complement() -> None:
    rng = np.random.default_rng(0)
    w = _problem(rng)
    w.optimize(20, relative_tol=1e-12)
    full_cov = w.covariance([X(2), X(3), X(4), E(0)])
    full_vals = gtsam.Values(w.values)
    removed = w.marginalize([X(0), X(1)])
    assert {r.kind for r in removed} >= {"prior", "motion", "static"}
    assert not w.values.exists(X(0)) and not w.values.exists(X(1))
    assert any(r.kind == "marginal" for r in w.records)
    marg_cov = w.covariance([X(2), X(3), X(4), E(0)])
    np.testing.assert_allclose(marg_cov, full_cov, rtol=1e-6, atol=1e-12)
    w.optimize(20, relative_tol=1e-12)  # at the optimum already: nothing moves
    for k in (X(2), X(3), X(4), E(0)):
        np.testing.assert_allclose(w.values.atPose3(k).matrix(), full_vals.atPose3(k).matrix(), atol=1e-8)


def test_back_substitution_recovers_the_full_smoother() -> None:
    """A state eliminated early, then the rest optimized: its conditional, solved at the final
    values of its separator, gives the full problem's estimate of it (to the linearization error
    of where it left: tiny once the problem converged), and not the estimate it had when it left."""
    from tagvio.estimator.keyframes import DeferredStates
    from tagvio.estimator.types import State

    rng = np.random.default_rng(3)
    w = _problem(rng)
    w.optimize(20, relative_tol=1e-12)
    full = gtsam.Values(w.values)
    # perturb and re-converge only partially on X(1)'s side, then eliminate X(1) mid-way
    w2 = _problem(np.random.default_rng(3))
    w2.optimize(1, relative_tol=1e-12)
    T1_left = w2.values.atPose3(X(1)).matrix()
    w2.marginalize([X(0)])
    _, cond = w2.marginalize_with_conditional([X(1)])
    assert cond.frontals == (X(1),) and set(cond.parents) == {X(2), E(0)}
    w2.optimize(20, relative_tol=1e-12)
    zero = np.zeros(3)
    deferred = DeferredStates(
        lambda prov, vals: State(prov.t_ns, vals.atPose3(X(1)).matrix(), zero, zero, zero)
    )
    deferred.add(State(1, T1_left, zero, zero, zero), cond)
    assert deferred.resolve(w2.values) == []  # X(2) is still in the window
    deferred.left_window(w2.values, [X(2)])
    w2.marginalize([X(2)])
    (st,) = deferred.resolve(w2.values)
    T1_full_inv = np.linalg.inv(full.atPose3(X(1)).matrix())
    err_now = np.linalg.norm(gtsam.Pose3.Logmap(gtsam.Pose3(T1_full_inv @ st.T_w_b)))
    err_left = np.linalg.norm(gtsam.Pose3.Logmap(gtsam.Pose3(T1_full_inv @ T1_left)))
    assert err_now < 1e-4 < err_left
    assert len(deferred) == 0


def test_gauss_newton_reaches_the_levenberg_marquardt_optimum() -> None:
    """The default solver (Gauss-Newton steps) ends where gtsam's LM ends, in fewer iterations
    than LM needs on this mildly nonlinear problem, without falling back."""
    rng = np.random.default_rng(5)
    gn = _problem(rng)
    lm = Window(max_iterations=10, optimizer="levenberg-marquardt")
    lm.records, lm.values = list(gn.records), gtsam.Values(gn.values)
    _, e_gn, it_gn = gn.optimize(20, relative_tol=1e-10)
    _, e_lm, it_lm = lm.optimize(20, relative_tol=1e-10)
    assert gn.fallbacks == 0
    assert abs(e_gn - e_lm) <= 1e-9 * max(e_lm, 1.0)
    for k in (X(0), X(4), E(0)):
        np.testing.assert_allclose(gn.values.atPose3(k).matrix(), lm.values.atPose3(k).matrix(), atol=1e-7)
    assert it_gn <= it_lm


def test_gauss_newton_falls_back_when_a_step_raises_the_cost() -> None:
    """Trilateration from three ranges, started far away on the wrong side: an undamped step
    raises the cost, so LM takes over from the last good values (counted) and ends where LM
    alone ends."""
    from tagvio.estimator.landmarks import L

    anchors = [[0.13, -0.13, 0.64], [0.1, -0.54, 0.36], [1.3, 0.95, -0.7]]
    ranges = [1.9, 1.72, 0.5]
    ends = []
    for optimizer in ("gauss-newton", "levenberg-marquardt"):
        w = Window(max_iterations=20, optimizer=optimizer)
        v = gtsam.Values()
        v.insert(L(9), np.array([-2.33, -0.22, -1.25]))
        for j, (a, r) in enumerate(zip(anchors, ranges)):
            tight = gtsam.noiseModel.Isotropic.Sigma(3, 1e-3)
            w.add(gtsam.PriorFactorPoint3(L(j), np.array(a), tight), "prior")
            w.add(gtsam.RangeFactor3(L(9), L(j), r, gtsam.noiseModel.Isotropic.Sigma(1, 0.1)), "motion")
            v.insert(L(j), np.array(a))
        w.insert(v)
        e0, e1, _ = w.optimize()
        assert w.failures == 0 and e1 < 2e-3 * e0
        ends.append((w.fallbacks, e1, np.asarray(w.values.atPoint3(L(9)))))
    (fb_gn, e_gn, p_gn), (fb_lm, e_lm, p_lm) = ends
    assert fb_gn == 1 and fb_lm == 0
    assert abs(e_gn - e_lm) < 1e-6
    np.testing.assert_allclose(p_gn, p_lm, atol=1e-6)


def test_covariance_from_the_last_step_equals_a_fresh_linearization() -> None:
    """After a Gauss-Newton update the covariance comes from the last step's system (no new
    linearization); it equals the full one at the optimum, also after marginalizing other keys,
    and any change of the window's factors or values falls back to a fresh linearization."""
    w = _problem(np.random.default_rng(7))
    w.optimize(20, relative_tol=1e-12)
    assert w._linear is not None
    cached = w.covariance([X(3), X(4), E(0)])
    w._linear, saved = None, w._linear
    fresh = w.covariance([X(3), X(4), E(0)])
    np.testing.assert_allclose(cached, fresh, rtol=1e-6, atol=1e-14)
    w._linear = saved
    w.marginalize([X(0), X(1)])
    np.testing.assert_allclose(w.covariance([X(3), X(4), E(0)]), fresh, rtol=1e-6, atol=1e-14)
    w.add(gtsam.PriorFactorPose3(X(4), gtsam.Pose3(), gtsam.noiseModel.Isotropic.Sigma(6, 0.01)), "prior")
    assert w._linear is None  # the new factor counts
    assert np.trace(w.covariance([X(4)])) < np.trace(fresh[6:12, 6:12])


def test_removed_factors_leave_holes_that_change_nothing() -> None:
    """Factors taken out leave null slots in the window's graph: error, Gauss-Newton steps and
    marginalization give exactly (bitwise) what a window built from the remaining factors alone
    gives; compaction keeps the order; a factor object cannot enter twice."""
    import pytest

    def pair() -> tuple[Window, Window, list[int]]:
        a, b = _problem(np.random.default_rng(7)), _problem(np.random.default_rng(7))
        extra = []
        for k in range(5):  # factors that a then loses (as gated observations leave)
            f = gtsam.PriorFactorPose3(X(k), gtsam.Pose3(se3_exp(np.full(6, 0.3))),
                                       gtsam.noiseModel.Isotropic.Sigma(6, 0.5))
            a.add(f, "points")
            extra.append(id(f))
        # interleaved: b's later factors go into a after its doomed ones
        f_a = gtsam.PriorFactorPose3(X(4), gtsam.Pose3(), gtsam.noiseModel.Isotropic.Sigma(6, 2.0))
        f_b = gtsam.PriorFactorPose3(X(4), gtsam.Pose3(), gtsam.noiseModel.Isotropic.Sigma(6, 2.0))
        a.add(f_a, "prior")
        b.add(f_b, "prior")
        return a, b, extra

    a, b, extra = pair()
    assert a.remove_factors(set(extra) | {12345}) == 5
    assert a.n_factors == b.n_factors == len(a.records)
    assert [r.kind for r in a.records] == [r.kind for r in b.records]
    assert a.graph().error(a.values) == b.graph().error(b.values)
    ea, eb = a.optimize(20, 1e-12), b.optimize(20, 1e-12)
    assert ea == eb
    a.marginalize([X(0)])
    b.marginalize([X(0)])
    a.optimize(5, 1e-12)
    b.optimize(5, 1e-12)
    for k in (X(1), X(4), E(0)):
        assert np.array_equal(a.values.atPose3(k).matrix(), b.values.atPose3(k).matrix())
    np.testing.assert_array_equal(a.covariance([X(4)]), b.covariance([X(4)]))
    a.records = a.records  # compaction: same factors, same order, no holes
    assert [id(r.factor) for r in a.records] == [id(r.factor) for r in a._records.values()]
    assert a._graph.size() == a._size == a.n_factors
    with pytest.raises(ValueError, match="in the window already"):
        a.add(a.records[0].factor, "prior")


def test_replace_puts_the_new_factor_in_the_old_ones_slot() -> None:
    """A landmark prior made anew takes its predecessor's slot: the same record order, no hole,
    the cost of the window with the new factor; an absent factor is not replaced."""
    import pytest

    w = _problem(np.random.default_rng(3))
    old = gtsam.PriorFactorPose3(X(2), gtsam.Pose3(), gtsam.noiseModel.Isotropic.Sigma(6, 1.0))
    moved = gtsam.Pose3(se3_exp(np.full(6, 0.1)))
    new = gtsam.PriorFactorPose3(X(2), moved, gtsam.noiseModel.Isotropic.Sigma(6, 0.5))
    w.add(old, "points")
    tail = gtsam.PriorFactorPose3(X(3), gtsam.Pose3(), gtsam.noiseModel.Isotropic.Sigma(6, 3.0))
    w.add(tail, "prior")
    n, size = w.n_factors, w._size
    before = [id(r.factor) for r in w.records]
    rec = w.replace(old, new)
    assert rec is not None and rec.factor is new and rec.kind == "points" and rec.keys == frozenset((X(2),))
    after = [id(r.factor) for r in w.records]
    assert after == [id(new) if i == id(old) else i for i in before]
    assert (w.n_factors, w._size) == (n, size)
    ref = _problem(np.random.default_rng(3))
    ref.add(new, "points")
    ref.add(tail, "prior")
    assert w.graph().error(w.values) == pytest.approx(ref.graph().error(ref.values), rel=1e-15)
    assert w.replace(old, new) is None  # old left the window
    assert w.remove_factors({id(old)}) == 0 and w.remove_factors({id(new)}) == 1
    with pytest.raises(ValueError, match="in the window already"):
        w.replace(tail, tail)


def test_elimination_ordering_landmarks_first_states_newest_first_statics_last() -> None:
    from tagvio.estimator.keys import GRAVITY, B, V, elimination_ordering
    from tagvio.estimator.keys import T as TagKey
    from tagvio.estimator.landmarks import L

    keys = [GRAVITY, X(3), L(7), V(3), E(0), B(2), X(2), TagKey(1), L(2), V(2), B(3)]
    order = elimination_ordering(keys)
    assert sorted(order) == sorted(keys)
    assert order[:2] == [L(7), L(2)]
    assert set(order[2:5]) == {X(3), V(3), B(3)} and set(order[5:8]) == {X(2), V(2), B(2)}
    assert set(order[8:]) == {GRAVITY, E(0), TagKey(1)}


def test_optimize_with_the_window_ordering_reaches_the_optimum() -> None:
    """The Gauss-Newton steps in the window's own ordering end where gtsam's LM does."""
    rng = np.random.default_rng(5)
    w = _problem(rng)
    lm = gtsam.LevenbergMarquardtOptimizer(w.graph(), w.values).optimize()
    w.optimize(20, relative_tol=1e-12)
    for k in (X(0), X(2), X(4), E(0)):
        np.testing.assert_allclose(w.values.atPose3(k).matrix(), lm.atPose3(k).matrix(), atol=1e-7)


def _with_marginal_constant(w: Window, extra: float, optimizer: str = "gauss-newton") -> Window:
    """A copy of ``w`` whose marginal prior (on two keys) carries ``extra`` more constant cost:
    what a long run's marginal holds, the residuals of every measurement marginalized before."""
    out = Window(max_iterations=w.max_iterations, optimizer=optimizer)
    out.records, out.values = list(w.records), gtsam.Values(w.values)
    (rec,) = [r for r in out.records if r.kind == "marginal"]
    h = rec.factor.factor()
    j1, j2 = (int(k) for k in h.keys())
    info = np.asarray(h.augmentedInformation())
    G11, G12, G22 = info[:6, :6], info[:6, 6:12], info[6:12, 6:12]
    g1, g2, f = info[:6, 12], info[6:12, 12], float(info[12, 12])
    lin = gtsam.Values()
    lin.insert(j1, w.values.atPose3(j1))
    lin.insert(j2, w.values.atPose3(j2))
    new = gtsam.LinearContainerFactor(gtsam.HessianFactor(j1, j2, G11, G12, g1, G22, g2, f + extra), lin)
    assert out.replace(rec.factor, new) is not None
    return out


@pytest.mark.parametrize("optimizer", ["gauss-newton", "levenberg-marquardt"])
def test_the_marginal_priors_constant_does_not_loosen_the_stopping_rule(optimizer: str) -> None:
    """The marginal prior keeps the cost of every measurement marginalized before (a constant
    that grows with the run, about 0.5 per corner residual): the stopping tests (relative decrease,
    model agreement) must not scale with it, or a long run stops after one step."""
    rng = np.random.default_rng(3)
    w = _problem(rng)
    w.marginalize([X(0)])  # at the noisy start: the window is far from its optimum
    vals = gtsam.Values()
    for k in (X(1), X(2), X(3), X(4), E(0)):
        vals.insert(k, w.values.atPose3(k).compose(gtsam.Pose3(se3_exp(rng.normal(0, 0.15, 6)))))
    runs = []
    base = w.constant_cost
    assert base > 0.0  # the marginalized prior and motion factors left a residual
    for extra in (0.0, 1e7):
        wc = _with_marginal_constant(w, extra, optimizer)
        assert abs(wc.constant_cost - (base + 0.5 * extra)) < 1e-6 * (base + extra)
        wc.values = gtsam.Values(vals)
        _, e, it = wc.optimize(10, relative_tol=1e-3, model_tol=1e-2)
        runs.append((it, e - 0.5 * extra, {k: wc.values.atPose3(k).matrix() for k in (X(1), X(4), E(0))}))
    (it0, e0, v0), (it1, e1, v1) = runs
    assert it0 >= 2  # the problem needs more than one step
    assert it1 == it0, (it0, it1)
    assert abs(e1 - e0) < 1e-6 * max(e0, 1.0)
    for k in v0:
        np.testing.assert_allclose(v1[k], v0[k], atol=1e-9)
