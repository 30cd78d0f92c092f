"""The state of the moving horizon estimator's window, owned by the estimator: one object per run
segment (from a start to the next re-initialization), replaced whole by the estimator's reset.

:class:`Horizon` holds the window (variables and factors), its states (``slots``: index and time,
oldest first), the keyframe policy, the settling of static parameters, the odometry links, the
zero-velocity detector, the states that left the window but wait for their output
(:class:`~tagvio.estimator.keyframes.DeferredStates`, :class:`~tagvio.estimator.keyframes.OrderedRelease`)
and the divergence count. :class:`History` (the full batch's input) and the reprojection statistics
belong to the whole run and are shared by the segments.

Propagation (:mod:`tagvio.estimator.propagation`) and the start (:meth:`Horizon.install` of an
:class:`~tagvio.estimator.initializer.InitialState`) change the window only through this API.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import gtsam
import numpy as np
from numpy.typing import NDArray

from tagvio.estimator.config import EstimatorConfig
from tagvio.estimator.corner_builtin import fused_equivalent
from tagvio.estimator.factor_seam import MeasurementFactors
from tagvio.estimator.initializer import InitialState
from tagvio.estimator.keyframes import DeferredStates, OrderedRelease, WindowKeyframes
from tagvio.estimator.keys import GRAVITY, B, V, X, imu_state_from_values, is_state_key, state_index
from tagvio.estimator.measurements import BuiltFactor, MeasurementModel
from tagvio.estimator.odometry import OdometryLinks
from tagvio.estimator.params import PARAMS
from tagvio.estimator.settling import Settling
from tagvio.estimator.statics import StaticRegistry
from tagvio.estimator.types import FrameMeasurements, State
from tagvio.estimator.window import FactorRecord, ReprojectionStats, Window, corner_errors_px, subset
from tagvio.estimator.zupt import StillnessDetector

__all__ = ["History", "Horizon", "Slot", "StateLayout"]

FloatArray = NDArray[np.float64]
Slot = tuple[int, int]  # (state index, t_ns)


@dataclass(frozen=True)
class StateLayout:
    """What a state is in this run: pose, velocity and biases with an IMU (``use_imu``), else the
    pose alone; whether gravity is a variable (``estimate_gravity``) and its magnitude."""

    use_imu: bool
    estimate_gravity: bool
    g_mag: float

    def state_keys(self, i: int) -> list[int]:
        """The variable keys of state ``i``."""
        return [X(i), V(i), B(i)] if self.use_imu else [X(i)]


class History:
    """Every nonlinear factor, state and final state value of the run, for the full batch (kept
    across re-initializations; empty unless ``keep``)."""

    def __init__(self, keep: bool) -> None:
        self.keep = keep
        self.factors: list[FactorRecord] = []
        self.values = gtsam.Values()
        self.slots: list[Slot] = []

    def add_slot(self, slot: Slot) -> None:
        if self.keep:
            self.slots.append(slot)

    def add_factor(self, rec: FactorRecord) -> None:
        if self.keep:
            self.factors.append(rec)

    def add_new_values(self, vals: gtsam.Values) -> None:
        """Variables entering the window other than states (static parameters, gravity): a
        re-initialization re-creates their keys, the history keeps the first of each."""
        if not self.keep:
            return
        fresh = gtsam.Values(vals)
        for k in vals.keys():
            if self.values.exists(k):
                fresh.erase(k)
        self.values.insert(fresh)

    def save_states(self, values: gtsam.Values, slots: Sequence[Slot], layout: StateLayout) -> None:
        """The states ``slots`` at ``values`` (their estimate when they leave the window)."""
        if not self.keep:
            return
        for i, _ in slots:
            for key in layout.state_keys(i):
                if not self.values.exists(key):
                    self.values.insert(key, PARAMS.of(key).read(values, key))


class Horizon:
    """The window's state of one run segment (see the module docstring); ``first_index``: the
    index of its first state (indices stay unique over the run, the history holds them all)."""

    def __init__(self, config: EstimatorConfig, layout: StateLayout, history: History,
                 reprojection: ReprojectionStats, first_index: int,
                 output_floor: Callable[[], int | None] | None = None) -> None:
        self.config = config
        self.output_floor = output_floor  # the time (ns) before which states still wait, if any
        self.layout = layout
        self.history = history
        self.reprojection = reprojection
        self.window = Window(config.max_iterations, config.optimizer)
        self.slots: list[Slot] = []  # the window's states, oldest first
        self.keyframes = WindowKeyframes(config.keyframe_interval_s, config.non_keyframe_lag)
        self.settling = Settling(config, layout.use_imu)  # which states must stay for now
        self.odometry = OdometryLinks(config)  # relative-pose factors from FrameMeasurements.odometry
        self.stillness = (  # zero-velocity updates (tagvio.estimator.zupt)
            StillnessDetector(config.zupt_max_flow_px, config.zupt_max_speed)
            if config.zero_velocity_updates and layout.use_imu else None)
        self.release = OrderedRelease()  # states that left the window, until older ones have too
        self.deferred = DeferredStates(self.resolved_state)  # non-keyframes awaiting their separator
        self.next_index = first_index
        self.last_t_ns: int | None = None
        self.g_init = np.array([0.0, 0.0, -layout.g_mag])  # gravity of the start (estimated gravity)
        self.prev_pose: tuple[int, FloatArray] | None = None  # (t_ns, T_w_b) of the last state out
        self.bad_updates = 0  # consecutive updates beyond divergence_reproj_px
        self.current_t_ns = 0  # the frame being built

    # ------------------------------------------------------------------------------- reading

    @property
    def values(self) -> gtsam.Values:
        return self.window.values

    @property
    def pending_outputs(self) -> int:
        """States that left the window and are not output yet (deferred or held)."""
        return len(self.deferred) + len(self.release)

    def gravity_w(self) -> FloatArray:
        """Gravity (3,) in the world: the estimate, the start's, or ``-z`` (fixed)."""
        if self.layout.estimate_gravity and self.values.exists(GRAVITY):
            return np.asarray(self.values.atUnit3(GRAVITY).point3()).reshape(3) * self.layout.g_mag
        if self.layout.estimate_gravity:
            return self.g_init
        return np.array([0.0, 0.0, -self.layout.g_mag])

    def state(self, slot: Slot) -> State:
        """The current estimate of the window's state ``slot`` (without IMU the velocity is the
        finite difference to the previous state)."""
        i, t = slot
        v = self.values
        if self.layout.use_imu:
            return imu_state_from_values(v, i, t)
        T = v.atPose3(X(i)).matrix()
        vel = np.zeros(3)
        idx = [s[0] for s in self.slots]
        k = idx.index(i) if i in idx else -1
        if k > 0:
            j, tj = self.slots[k - 1]
            vel = (T[:3, 3] - v.atPose3(X(j)).matrix()[:3, 3]) / max((t - tj) * 1e-9, 1e-9)
        elif self.prev_pose is not None and self.prev_pose[0] < t:
            vel = (T[:3, 3] - self.prev_pose[1][:3, 3]) / max((t - self.prev_pose[0]) * 1e-9, 1e-9)
        return State(t, T, vel, np.zeros(3), np.zeros(3))

    def resolved_state(self, provisional: State, vals: gtsam.Values) -> State:
        """A deferred state at its back-substituted values ``vals``."""
        i = state_index(next(k for k in vals.keys() if is_state_key(k)))
        if not self.layout.use_imu:
            T = vals.atPose3(X(i)).matrix()
            return State(provisional.t_ns, T, provisional.v_w_b, provisional.b_gyro, provisional.b_accel)
        return imu_state_from_values(vals, i, provisional.t_ns)

    def divergence(self, models: Sequence[MeasurementModel] = ()) -> str:
        """Non-empty (the reason) when the newest frame's corners reprojected worse than
        ``divergence_reproj_px`` RMS, or its map points (``models``' median, before the gate)
        worse than it, for 3 updates in a row, or the estimate is not finite."""
        i = self.slots[-1][0]
        T = self.values.atPose3(X(i)).matrix()
        if not np.all(np.isfinite(T)):
            return "the estimate is not finite"
        limit = self.config.divergence_reproj_px
        rms = self.window.corner_rms_px(X(i))
        pts = max((v for m in models if not np.isnan(v := float(m.newest_reprojection_px()))),
                  default=float("nan"))
        bad = rms > limit or pts > limit
        self.bad_updates = self.bad_updates + 1 if bad else 0
        if self.bad_updates >= 3:
            if rms > limit:
                return f"diverged (newest corners reproject with {rms:.1f} px RMS for 3 frames)"
            return f"diverged (newest map points reproject with {pts:.1f} px median for 3 frames)"
        return ""

    # ------------------------------------------------------------------------------ building

    def insert(self, values: gtsam.Values) -> None:
        self.window.insert(values)

    def erase(self, key: int) -> None:
        """Take a variable without factors out again (a state that got no measurement)."""
        self.window.values.erase(key)

    def add_factor(self, factor: gtsam.NonlinearFactor, kind: str, tag_data: Any = None,
                   keys: frozenset[int] | None = None) -> None:
        """A factor into the window (and the history)."""
        self.history.add_factor(self.window.add(factor, kind, tag_data, keys))

    def add_measurement(self, m: MeasurementFactors, kind: str) -> None:
        """A measurement's factors into the window through the seam; the history (full batch)
        keeps its fused form where it owns variables (``corner_builtin.fused_equivalent``)."""
        rec = self.window.add_measurement(m, kind)
        if not self.history.keep:
            return
        if m.owned:
            f = fused_equivalent(m, self.config.pixel_sigma_px, self.config.huber_k)
            rec = FactorRecord(f.factor, f.keys, kind, f.stats)
        self.history.add_factor(rec)

    def append_state(self, index: int, t_ns: int) -> None:
        """State ``index`` at ``t_ns`` (its variables already inserted) joins the window."""
        self.slots.append((index, t_ns))
        self.history.add_slot((index, t_ns))
        self.next_index = index + 1
        self.last_t_ns = t_ns

    def install(self, init: InitialState, frame: FrameMeasurements, models: Sequence[MeasurementModel],
                statics: StaticRegistry, counts: Counter[str]) -> float:
        """The start: the initializer's first state with its priors, the frame's measurements,
        optimized (twice the iterations of an update). Returns the optimization's time (ms)."""
        if init.anchor_tag is not None:
            statics.add_tag(*init.anchor_tag)
        if init.seed is not None:
            for model in models:
                model.seed_points(init.seed[0], init.seed[1], frame.t_ns)
        if init.g_init is not None:
            self.g_init = init.g_init
        self.insert(init.values)
        # gravity is one variable for the run: after a re-initialization its new prior is the
        # window's only (the full batch's history holds the first one)
        gravity_known = self.history.values.exists(GRAVITY)
        if init.values.exists(GRAVITY):
            self.history.add_new_values(subset(init.values, [GRAVITY]))
        for f in init.priors:
            if gravity_known and GRAVITY in list(f.keys()):
                self.window.add(f, "prior")
            else:
                self.add_factor(f, "prior")
        self.append_state(init.index, frame.t_ns)
        n = self.build_measurements(frame, init.index, init.T_w_b, models, statics, counts)
        t0 = time.perf_counter()
        self.window.optimize(2 * self.config.max_iterations)
        ms = 1e3 * (time.perf_counter() - t0)
        statics.refresh(self.values)
        counts["states"] += 1
        counts["initializations"] += 1
        if n == 0:
            counts["frames_without_tags"] += 1
        return ms

    def insert_pending_statics(self, statics: StaticRegistry) -> None:
        """Static variables created since (a new tag, an extrinsic) and their priors."""
        vals, facs = statics.take_pending()
        for k in vals.keys():
            self.settling.born(int(k), self.current_t_ns)
        if vals.size():
            self.insert(vals)
            self.history.add_new_values(vals)
        for f in facs:
            self.add_factor(f, "prior")
        for f in statics.take_repeated_priors():  # in the history once: the window only
            self.window.add(f, "prior")

    def build_measurements(self, frame: FrameMeasurements, i: int, T_guess: FloatArray,
                           models: Sequence[MeasurementModel], statics: StaticRegistry,
                           counts: Counter[str]) -> int:
        """Every model's factors of ``frame`` on state ``i``; returns how many entered now."""
        self.current_t_ns = frame.t_ns
        n = 0
        for model in models:
            built = model.build(frame, X(i), T_guess, statics, counts)
            if built:  # static variables the model created (a new tag) enter before its factors
                self.insert_pending_statics(statics)
            for bf in built:
                if bf.late_t_ns is not None:
                    self.add_late(bf, model.name, counts)
                    continue
                if bf.values is not None:
                    self.insert(bf.values)
                if bf.measurement is not None:
                    self.add_measurement(bf.measurement, model.name)
                else:
                    self.add_factor(bf.factor, model.name, bf.tag_data, bf.keys)
                n += 1
        self.insert_pending_statics(statics)
        return n

    def add_late(self, bf: BuiltFactor, kind: str, counts: Counter[str]) -> None:
        """A late sighting's factor (:class:`~tagvio.estimator.measurements.PendingTags`): into the
        window where its state still is there, else only into the full batch's history (where the
        state is kept); dropped (counted) where neither holds the state of that time."""
        assert bf.tag_data is not None
        key = bf.tag_data.pose_key
        slot = (state_index(key), bf.late_t_ns)
        if slot in self.slots and self.values.exists(key):
            self.add_factor(bf.factor, kind, bf.tag_data, bf.keys)
        elif self.history.keep and slot in self.history.slots:
            self.history.add_factor(FactorRecord(bf.factor, frozenset(bf.factor.keys()), kind, bf.tag_data))
        else:
            counts["tag_sightings_late_dropped"] += 1

    # ----------------------------------------------------------------------- leaving, output

    def account(self, rec: FactorRecord, pose: FloatArray | None = None,
                velocity: FloatArray | None = None) -> None:
        """Add a corner factor's errors to the reprojection stats (``pose``, ``velocity``: its
        state's final estimate when the state already left the values)."""
        assert rec.tag_data is not None
        window = self.values
        vals = window
        alone = pose is not None and rec.tag_data.pixel_errors is not None  # the pose alone suffices
        if pose is not None and not alone:
            vals = gtsam.Values()
            vals.insert(rec.tag_data.pose_key, gtsam.Pose3(pose))
            to = rec.tag_data.time_offset
            for k in rec.keys:
                if k == rec.tag_data.pose_key or not window.exists(k):
                    continue
                vals.insert(k, PARAMS.of(k).read(window, k))
            if to is not None:
                vals.insert(to.velocity_key, np.asarray(velocity, dtype=np.float64).reshape(3))
        e = corner_errors_px(rec.tag_data, None if alone else vals, pose)
        self.reprojection.add(e, self.config.huber_k * self.config.pixel_sigma_px)

    def output(self, force: bool) -> list[State]:
        """States to output now, in time order: those older than every state still in the window
        or awaiting back-substitution. ``force`` (finish, re-initialization): every state not
        output yet, the window's at their current estimates."""
        self.release.hold(self.deferred.resolve(self.values, force=force))
        if force:
            self.release.hold([self.state(s) for s in self.slots])
            return self.release.release(None)
        oldest = (self.deferred.oldest_t_ns, self.slots[0][1] if self.slots else None,
                  self.output_floor() if self.output_floor is not None else None)
        waits = [t for t in oldest if t is not None]
        return self.release.release(min(waits) if waits else None)

    def marginalize_oldest(self, models: Sequence[MeasurementModel], counts: Counter[str]) -> None:
        """The oldest state leaves the window, its estimate now final (held for :meth:`output`)."""
        slot = self.slots.pop(0)
        if not self.layout.use_imu:
            self.prev_pose = (slot[1], self.state(slot).T_w_b)
        self.release.hold([self._marginalize(slot, models, counts, defer=False)])

    def marginalize_non_keyframe(self, slot: Slot, models: Sequence[MeasurementModel],
                                 counts: Counter[str]) -> None:
        """A non-keyframe leaves the window; its output waits for back-substitution
        (:class:`~tagvio.estimator.keyframes.DeferredStates`)."""
        self.slots.remove(slot)
        self._marginalize(slot, models, counts, defer=True)

    def _marginalize(self, slot: Slot, models: Sequence[MeasurementModel], counts: Counter[str],
                     defer: bool) -> State:
        state = self.state(slot)
        i = slot[0]
        self.history.save_states(self.values, [slot], self.layout)
        keys = self.layout.state_keys(i)
        n_state = len(keys)
        for model in models:
            keys.extend(model.before_marginalize(X(i), self.window, counts))
        if defer:
            removed, cond = self.window.marginalize_with_conditional(keys)
            self.deferred.add(state, cond)
        else:
            self.deferred.left_window(self.values, keys[:n_state])
            removed = self.window.marginalize(keys)
        for r in removed:
            if r.tag_data is not None and r.tag_data.pose_key == X(i):
                self.account(r, state.T_w_b, state.v_w_b)
        return state

    def flush(self) -> list[State]:
        """The end of the segment (finish, re-initialization): every state not output yet, in time
        order; the window's corners enter the reprojection stats, its states the history."""
        out = self.output(force=True)
        for r in self.window.tag_records():
            self.account(r)
        self.history.save_states(self.values, self.slots, self.layout)
        return out
