"""The sliding window of factors and values: optimization with bounded iterations and
marginalization of the oldest state into a linear prior (Schur complement).

Marginalization: the factors touching the leaving state's keys are linearized at the current
estimate and the keys eliminated (``eliminatePartialSequential``, i.e. the Schur complement of
the Gauss-Newton system); the remaining Gaussian factor over the neighbouring state and the static
parameters becomes a ``LinearContainerFactor`` (fixed linearization point, relinearized to first
order by gtsam), as a fixed-lag smoother does, or a gravity-aware equivalent
(:func:`tagvio.estimator.marginal.marginal_factor`). Static parameters never leave.
:meth:`Window.marginalize_with_conditional` also returns the conditional of the eliminated keys
given the rest (:class:`MarginalConditional`) for back-substitution.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import NDArray

from tagvio.estimator.config import OPTIMIZERS
from tagvio.estimator.factor_seam import (
    MeasurementFactors,
    ReprojectionStats,
    TagCornerFactorData,
    corner_errors_px,
)
from tagvio.estimator.keys import elimination_ordering
from tagvio.estimator.levenberg import LevenbergMarquardt
from tagvio.estimator.marginal import cost_floor, marginal_factor
from tagvio.estimator.params import PARAMS

__all__ = ["FactorRecord", "MarginalConditional", "ReprojectionStats", "Window", "corner_errors_px"]

FloatArray = NDArray[np.float64]


@dataclass(slots=True)
class FactorRecord:
    """A measurement's factor(s) in the window with its keys; ``tag_data`` for corner factors
    (reprojection RMS); ``kind`` names its cost (``prior``, ``marginal``, ``imu``, ``motion``,
    ``tags``, ...). ``factor`` is the record's handle (its first factor), ``extra`` the others of
    the same measurement (:class:`~tagvio.estimator.factor_seam.MeasurementFactors`), ``owned``
    the variables only these factors use (they leave the window with the record)."""

    factor: gtsam.NonlinearFactor
    keys: frozenset[int]
    kind: str
    tag_data: TagCornerFactorData | None = None
    extra: tuple[gtsam.NonlinearFactor, ...] = ()
    owned: tuple[int, ...] = ()

    @property
    def factors(self) -> tuple[gtsam.NonlinearFactor, ...]:
        """Every gtsam factor of the record (what a graph of it holds)."""
        return (self.factor, *self.extra) if self.extra else (self.factor,)


@dataclass(frozen=True)
class MarginalConditional:
    """The Gaussian conditional p(frontals | parents) that eliminating ``frontals`` left, with the
    linearization point of every key it involves: given final values of the parents, the
    frontals' estimate follows by back-substitution (what a full smoother does after elimination)."""

    bayes_net: gtsam.GaussianBayesNet
    frontals: tuple[int, ...]
    parents: tuple[int, ...]
    linearization: gtsam.Values

    def solve(self, parent_values: gtsam.Values) -> gtsam.Values:
        """The frontals' values given the parents' (``parent_values`` holds every parent)."""
        given = gtsam.VectorValues()
        if self.parents:
            lin = subset(self.linearization, self.parents)
            given = lin.localCoordinates(subset(parent_values, self.parents))
        delta = self.bayes_net.optimize(given)
        frontal_delta = gtsam.VectorValues()
        for k in self.frontals:
            frontal_delta.insert(k, delta.at(k))
        return subset(self.linearization, self.frontals).retract(frontal_delta)


def subset(values: gtsam.Values, keys: tuple[int, ...] | list[int]) -> gtsam.Values:
    """A copy of ``values`` restricted to ``keys`` (all present), read by the parameter registry."""
    return PARAMS.subset(values, keys)


def _conditional(
    bn: gtsam.GaussianBayesNet, frontals: list[int], values: gtsam.Values
) -> MarginalConditional:
    fset = set(frontals)
    parents = tuple(sorted({int(k) for k in bn.keyVector()} - fset))
    return MarginalConditional(bn, tuple(frontals), parents, subset(values, list(frontals) + list(parents)))


_EMPTY = MarginalConditional(gtsam.GaussianBayesNet(), (), (), gtsam.Values())


class Window:
    """Factors and values of the current window.

    The factors live in one ``NonlinearFactorGraph`` kept across updates: a new factor is
    appended, a removed one leaves a null slot (gtsam's linearization, error, elimination and
    ordering skip null factors: bitwise the results of a compact graph, tested), and the graph is
    compacted, in the same order, when the holes outnumber the factors 3 to 1 (measured: holes
    cost 1-3 % of a linearization; rebuilding the graph at every update cost ~1 ms on a VO window
    of 1,800 factors). :attr:`records` lists the factors in the order they entered, the graph's
    order."""

    def __init__(self, max_iterations: int, optimizer: str = "gauss-newton") -> None:
        if optimizer not in OPTIMIZERS:
            raise ValueError(f"optimizer must be one of {OPTIMIZERS}, got {optimizer!r}")
        self.values = gtsam.Values()
        self.max_iterations = max_iterations
        self.optimizer = optimizer
        self.failures = 0
        self.fallbacks = 0  # Gauss-Newton steps that did not lower the cost (Levenberg-Marquardt took over)
        self._linear: tuple[gtsam.GaussianFactorGraph, gtsam.VectorValues] | None = None
        self._clear()

    def _clear(self) -> None:
        self._graph = gtsam.NonlinearFactorGraph()
        self._size = 0  # the graph's size: factors and null slots
        self._records: dict[int, FactorRecord] = {}  # graph slot -> record, in the graph's order
        self._slot: dict[int, int] = {}  # id(factor) -> graph slot
        self._more: dict[int, list[int]] = {}  # graph slot -> slots of the record's other factors
        self._n_live = 0  # the graph's factors (not null slots)
        self._tags: dict[int, FactorRecord] = {}  # graph slot -> record of a corner factor
        self._floors: dict[int, float] = {}  # graph slot -> constant cost of a marginal prior
        self._floor = 0.0  # their sum: the part of the cost no value can lower

    @property
    def records(self) -> list[FactorRecord]:
        """The window's factor records, in the order they entered (a new list)."""
        return list(self._records.values())

    @records.setter
    def records(self, records: list[FactorRecord]) -> None:
        self._rebuild(records)
        self._linear = None

    def _rebuild(self, records: list[FactorRecord]) -> None:
        self._clear()
        for r in records:
            self._append(r)

    @property
    def n_factors(self) -> int:
        return len(self._records)

    def tag_records(self) -> list[FactorRecord]:
        """The records of corner factors (with ``tag_data``), in the window's order."""
        return list(self._tags.values())

    def _append(self, rec: FactorRecord) -> None:
        fid = id(rec.factor)
        if fid in self._slot:
            raise ValueError("Window.add: this factor object is in the window already")
        slot = self._size
        for f in rec.factors:
            self._graph.add(f)
        self._size += len(rec.factors)
        self._n_live += len(rec.factors)
        if rec.extra:
            self._more[slot] = list(range(slot + 1, self._size))
        self._records[slot] = rec
        self._slot[fid] = slot
        if rec.tag_data is not None:
            self._tags[slot] = rec
        if rec.kind == "marginal":
            self._set_floor(slot, cost_floor(rec.factor))

    def _set_floor(self, slot: int, floor: float) -> None:
        self._floor += floor - self._floors.pop(slot, 0.0)
        if floor:
            self._floors[slot] = floor
        if not self._floors:
            self._floor = 0.0  # no rounding residue once the last one left

    @property
    def constant_cost(self) -> float:
        """The marginal priors' constant (:func:`~tagvio.estimator.marginal.cost_floor`): the part
        of the window's cost that no value can lower; the solver's stopping tests are relative to
        the cost beyond it."""
        return self._floor

    def add(
        self,
        factor: gtsam.NonlinearFactor,
        kind: str,
        tag_data: TagCornerFactorData | None = None,
        keys: frozenset[int] | None = None,
    ) -> FactorRecord:
        """Append a factor (``keys``: its key set when the caller has it, else read from the
        factor); returns its record."""
        rec = FactorRecord(factor, frozenset(factor.keys()) if keys is None else keys, kind, tag_data)
        self._append(rec)
        self._linear = None  # the last step's system no longer is the window's
        return rec

    def add_measurement(self, m: MeasurementFactors, kind: str) -> FactorRecord:
        """Append one measurement's factors (:class:`~tagvio.estimator.factor_seam.MeasurementFactors`;
        its owned variables inserted first, where given); returns its record."""
        if m.owned_values is not None and m.owned_values.size():
            self.values.insert(m.owned_values)
        rec = FactorRecord(m.factors[0], m.keys, kind, m.stats, m.factors[1:], m.owned)
        self._append(rec)
        self._linear = None
        return rec

    def replace(self, old: gtsam.NonlinearFactor, new: gtsam.NonlinearFactor) -> FactorRecord | None:
        """Put ``new`` in the slot of ``old`` (the same keys and kind: a landmark's prior made
        anew); returns its record, or None when ``old`` is not in the window (nothing changes).
        Cheaper than a removal and an append, and it leaves no null slot."""
        slot = self._slot.get(id(old))
        if slot is None:
            return None
        rec = self._records[slot]
        if rec.extra:
            raise ValueError("Window.replace: the record holds several factors")
        new_rec = FactorRecord(new, rec.keys, rec.kind, rec.tag_data)
        if id(new) in self._slot:
            raise ValueError("Window.replace: the new factor object is in the window already")
        del self._slot[id(old)]
        self._graph.replace(slot, new)
        self._records[slot] = new_rec
        self._slot[id(new)] = slot
        if rec.tag_data is not None:
            self._tags[slot] = new_rec
        if rec.kind == "marginal":
            self._set_floor(slot, cost_floor(new))
        self._linear = None
        return new_rec

    def remove_factors(self, factor_ids: set[int], erase_owned: bool = True) -> int:
        """Remove the records whose factor object's ``id()`` is in ``factor_ids`` (gated or dropped
        observations) and, with ``erase_owned``, the variables they own; returns how many were
        removed."""
        n = 0
        for fid in factor_ids:
            slot = self._slot.pop(fid, None)
            if slot is None:
                continue
            rec = self._records.pop(slot)
            self._tags.pop(slot, None)
            if slot in self._floors:
                self._set_floor(slot, 0.0)
            self._graph.remove(slot)
            for s in self._more.pop(slot, ()):
                self._graph.remove(s)
            self._n_live -= len(rec.factors)
            for k in rec.owned if erase_owned else ():  # the record's own variables leave with it
                if self.values.exists(k):
                    self.values.erase(k)
            n += 1
        self._linear = None
        return n

    def insert(self, values: gtsam.Values) -> None:
        self.values.insert(values)
        self._linear = None

    def _live_graph(self) -> gtsam.NonlinearFactorGraph:
        """The window's graph (null slots where factors left), compacted first when the holes
        outnumber the factors 3 to 1."""
        if self._size > 4 * self._n_live + 1024:
            self._rebuild(list(self._records.values()))
        return self._graph

    def graph(self) -> gtsam.NonlinearFactorGraph:
        """A new graph of the window's factors (compact, in the window's order)."""
        g = gtsam.NonlinearFactorGraph()
        for r in self._records.values():
            for f in r.factors:
                g.add(f)
        return g

    def optimize(
        self, max_iterations: int | None = None, relative_tol: float = 1e-3, model_tol: float | None = None
    ) -> tuple[float, float, int]:
        """Minimize the window's cost from the current values, at most ``max_iterations``, stopping
        when the cost decreases by less than ``relative_tol`` (relative) or when the step's decrease
        was the quadratic model's prediction to within ``model_tol`` of the cost (default
        ``relative_tol``): a further step could only gain about the model's error. "The cost" in
        both tests is the cost beyond the marginal priors' constant (:attr:`constant_cost`), which
        grows with the run and which no step can lower: relative to the total, the tolerance
        would loosen as the run goes on (measured on a 30 s simulated run without a gravity
        variable: 96 % of the cost at its end). Returns
        (initial error, final error, iterations). On an indeterminant system the values stay and ``failures``
        counts it.

        ``gauss-newton`` (default): Gauss-Newton steps while each lowers the cost; the first that
        does not (or an indeterminant system) hands over to Levenberg-Marquardt from the last good
        values for the remaining iterations (``fallbacks``). A window starts each update near its
        optimum (the newest state predicted by the IMU), where the Gauss-Newton step is the
        Levenberg-Marquardt step without its damping trials: measured 14.5 -> ~9 ms per update on a
        VO window of 724 projection factors. ``levenberg-marquardt``: gtsam's LM throughout."""
        n_max = int(max_iterations or self.max_iterations)
        model_tol = relative_tol if model_tol is None else model_tol
        graph = self._live_graph()
        self._linear = None
        if self.optimizer == "levenberg-marquardt":
            return self._levenberg_marquardt(graph, self.values, n_max, relative_tol, 0, None)
        values = self.values
        floor = self._floor
        e0 = e = float(graph.error(values))
        for it in range(n_max):
            predicted = 0.0
            try:
                linear = graph.linearize(values)
                # sequential Cholesky; landmarks first, the states newest first, the static
                # parameters last (keys.elimination_ordering: 25 % less than gtsam's default COLAMD
                # ordering on a VO window, the same step to 1e-12). The Bayes net rather than the
                # multifrontal Bayes tree: elimination 2.19 -> 1.89 ms and back-substitution 0.166
                # -> 0.082 ms on a VO window of 3,235 factors, the same step to 1e-17 (nothing
                # here needs the tree's cliques)
                net = linear.eliminateSequential(gtsam.Ordering(elimination_ordering(linear.keyVector())))
                step = net.optimize()
                # the quadratic model's decrease at its minimum, -g.step / 2 (g the gradient at 0),
                # is |d|^2 / 2 of the eliminated system R x = d: the Bayes net's error at 0 (0.1
                # ms; the gradient took 0.9 ms on a VO window of 1,800 factors)
                zero = gtsam.VectorValues(step)
                zero.setZero()
                predicted = float(net.error(zero))
            except RuntimeError:
                step = None
            trial = values.retract(step) if step is not None else None
            e_new = float(graph.error(trial)) if trial is not None else float("inf")
            if trial is None or not e_new <= e:  # no descent (or NaN): damped steps from the last good values
                self.fallbacks += 1
                self._linear = None  # LM moves on from here: an earlier step's system is stale
                return self._levenberg_marquardt(graph, values, n_max - it, relative_tol, it, e0)
            values, e_prev, e = trial, e, e_new
            assert step is not None
            # converged when the cost hardly fell, or when the quadratic model predicted the fall
            # to within the tolerance: the step reached the model's minimum, and a further
            # iteration could only gain about the model's error
            self._linear = (linear, step)
            if (
                e_prev - e <= relative_tol * max(e_prev - floor, 0.0)
                or abs((e_prev - e) - predicted) <= model_tol * max(e - floor, 0.0)
                or e - floor < 1e-9
            ):
                self.values = values
                return e0, e, it + 1
        self.values = values
        return e0, e, n_max

    def _levenberg_marquardt(
        self, graph: gtsam.NonlinearFactorGraph, start: gtsam.Values, n_max: int, relative_tol: float,
        done: int, e_first: float | None,
    ) -> tuple[float, float, int]:
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(max(n_max, 1))
        floor = self._floor
        try:
            opt = LevenbergMarquardt(graph, start, params)
            e0 = e = float(opt.error())
            # gtsam's convergence test (relative decrease <= relative_tol, absolute <= 1e-9),
            # relative to the cost beyond the marginal priors' constant (see optimize)
            while opt.iterations() < max(n_max, 1):
                opt.iterate()
                e_prev, e = e, float(opt.error())
                if not np.isfinite(e) or e_prev - e <= max(relative_tol * max(e_prev - floor, 0.0), 1e-9):
                    break
            result = opt.values()
        except RuntimeError:
            self.failures += 1
            if done:  # keep the Gauss-Newton steps that lowered the cost
                self.values = start
                return e_first if e_first is not None else float("nan"), float(graph.error(start)), done
            return float("nan"), float("nan"), 0
        self.values = result
        return e_first if e_first is not None else e0, float(opt.error()), done + int(opt.iterations())

    def marginalize(self, keys: list[int]) -> list[FactorRecord]:
        """Remove ``keys`` (present in the values) and the factors touching them, adding their
        marginal as linear prior(s) on the remaining keys. Returns the removed records."""
        return self._eliminate(keys)[0]

    def marginalize_with_conditional(self, keys: list[int]) -> tuple[list[FactorRecord], MarginalConditional]:
        """:meth:`marginalize`, also returning the conditional of ``keys`` given the rest."""
        return self._eliminate(keys, conditional=True)

    def _eliminate(
        self, keys: list[int], conditional: bool = False
    ) -> tuple[list[FactorRecord], MarginalConditional]:
        kset = set(keys)
        linear = self._linear  # the Schur complement keeps the last step's marginals of the rest
        out = [r for r in self._records.values() if not r.keys.isdisjoint(kset)]
        g = gtsam.NonlinearFactorGraph()
        for r in out:
            for nf in r.factors:
                g.add(nf)
        gfg = g.linearize(self.values)
        # the leaving records' own variables (built-in corner factors' points) are eliminated
        # with the leaving keys, first: the marginal never involves them
        owned = [k for r in out for k in r.owned if k not in kset]
        self.remove_factors({id(r.factor) for r in out}, erase_owned=False)  # erased below
        keys = owned + list(keys)
        ordering = gtsam.Ordering()
        for k in keys:
            ordering.push_back(k)
        # Cholesky elimination (gtsam's default, EliminatePreferCholesky; QR was 16x slower on the
        # VO windows: 16 ms vs 1 ms mean, 263 ms vs 13 ms with 160 landmarks leaving at once); the
        # marginal comes out as a HessianFactor, which marginal_factor() takes as it is. Sequential:
        # 0.44 -> 0.41 ms against the multifrontal partial elimination on a VO window's leaving
        # state (146 factors), the same marginal to 1e-14 relative
        bn, remaining = gfg.eliminatePartialSequential(ordering)
        cond = _conditional(bn, keys, self.values) if conditional else _EMPTY
        for j in range(remaining.size()):
            f = remaining.at(j)
            if f is None or len(f.keys()) == 0:
                continue
            lcf = marginal_factor(f, self.values)
            self.add(lcf, "marginal", keys=frozenset(int(k) for k in lcf.keys()))
        for k in keys:
            self.values.erase(k)
        self._linear = linear
        return out, cond

    def corner_rms_px(self, pose_key: int) -> float:
        """RMS pixel error of the corners seen from the state ``pose_key`` (0 without corners)."""
        e = [
            corner_errors_px(r.tag_data, self.values)
            for r in self._tags.values()
            if r.tag_data is not None and r.tag_data.pose_key == pose_key
        ]
        ee = np.concatenate(e) if e else np.zeros(0)
        ee = ee[np.isfinite(ee)]
        return float(np.sqrt(np.mean(ee**2))) if ee.size else 0.0

    def covariance(self, keys: list[int]) -> FloatArray:
        """Joint marginal covariance of ``keys`` (in their order, each in gtsam's local coordinates).

        After a Gauss-Newton update it comes from the system of its last step (linearized at the
        values before that step, a step the update found converged), not from a new linearization
        of every factor (5 ms per frame on the demo scene, 3 of them the corner factors' Python
        callbacks): the marginal of keys still in the window is the same after marginalizing
        others (the Schur complement at the same linearization point)."""
        if self._linear is not None and all(self._linear[1].exists(k) for k in keys):
            m = gtsam.Marginals(*self._linear)
        else:
            m = gtsam.Marginals(self.graph(), self.values)
        kv = gtsam.KeyVector()
        for k in keys:
            kv.append(k)
        return np.asarray(m.jointMarginalCovariance(kv).fullMatrix())
