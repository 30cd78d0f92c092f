"""The moving horizon estimator (ConFusion-style): a window of the last N states, tightly
coupled IMU and tag corners, static parameters, marginalization into a prior.

Objective (thesis): the marginalization prior + the process costs (IMU preintegration between
consecutive states, or the motion model without IMU) + the update costs (tag corner
reprojection; map points later, through :class:`~tagvio.estimator.measurements.MeasurementModel`),
minimized jointly over the window's states and the static parameters.

World frame and gauge (see :mod:`tagvio.estimator.types`):
- tag map + IMU: ``w = m``; gravity is a Unit3 variable ``G`` (its direction in m, |g| from the
  IMU calibration) in gtsam's ``CombinedImuFactorWithGravityDirection`` (G points along gravity,
  i.e. "down"; verified in the tests), unless ``tag_map_gravity_aligned`` fixes it to ``-z``.
  The map's tags fix the gauge.
- no tag map + IMU: ``w`` gravity-aligned (z up), origin and yaw at the first state: a prior on
  the first pose, tight in yaw and position, loose in roll and pitch; every tag is estimated.
- no IMU: states are poses only with a random-walk motion model (see :class:`EstimatorConfig`);
  without a tag map the first pose is the world (tight prior).

States enter one per frame that has measurements (or, with an IMU, every frame). With
``keyframe_interval_s`` > 0 only keyframes count towards ``batch_size``; the other states are
marginalized after ``non_keyframe_lag`` newer states arrived (:mod:`tagvio.estimator.keyframes`,
docs/estimator.md). ``StepResult.marginalized`` lists every state once, in time order.
"""

from __future__ import annotations

import time
from collections import Counter, deque
from typing import Any

import gtsam
import numpy as np
from numpy.typing import NDArray

from tagvio.errors import EstimatorError
from tagvio.estimator.config import EstimatorConfig
from tagvio.estimator.extrinsic_init import ExtrinsicInitModel
from tagvio.estimator.imu import (
    ImuBuffer,
    imu_behind,
    imu_gap_reason,
    preintegration_params,
)
from tagvio.estimator.keyframes import DeferredStates, KeyframePolicy, OrderedRelease
from tagvio.estimator.keys import (
    GRAVITY,
    B,
    V,
    X,
    imu_state_from_values,
    is_state_key,
    state_index,
)
from tagvio.estimator.measurements import MeasurementModel, TagMeasurementModel
from tagvio.estimator.odometry import OdometryLinks
from tagvio.estimator.propagation import add_state
from tagvio.estimator.settling import Settling
from tagvio.estimator.statics import StaticRegistry
from tagvio.estimator.types import FrameMeasurements, State, StaticParameters, StepResult, TagKey
from tagvio.estimator.window import FactorRecord, ReprojectionStats, Window, corner_errors_px
from tagvio.estimator.zupt import StillnessDetector
from tagvio.io.calibration import SensorRig
from tagvio.io.records import ImuSample
from tagvio.io.tagmap import TagMap

__all__ = ["MAX_WINDOW", "MovingHorizonEstimator"]

MAX_WINDOW = 50  # states: hard bound of the window, also while static parameters settle

FloatArray = NDArray[np.float64]


class MovingHorizonEstimator:
    """Feed IMU samples (:meth:`add_imu`) and frames (:meth:`add_frame`) in time order.

    ``keep_history=True`` keeps every nonlinear factor and final estimate (for the full batch).
    """

    def __init__(
        self,
        rig: SensorRig,
        tag_map: TagMap | None,
        config: EstimatorConfig | None = None,
        *,
        keep_history: bool = False,
    ) -> None:
        self.config = config or EstimatorConfig()
        self.rig = rig
        self.tag_map = tag_map if tag_map is not None and len(tag_map) > 0 else None
        if not rig.cameras:
            raise EstimatorError("the rig has no camera calibration; the estimator needs at least one camera")
        self.use_imu = bool(self.config.use_imu and rig.imu is not None)
        self.g_mag = float(rig.imu.gravity_magnitude) if rig.imu is not None else 9.81
        self.world_is_map = self.tag_map is not None
        self.estimate_gravity = (
            self.use_imu and self.world_is_map and self.config.tag_map_gravity_aligned is not True
        )
        self._params = (
            preintegration_params(rig.imu, self.config.integration_sigma)
            if (self.use_imu and rig.imu is not None)
            else None
        )
        self.statics = StaticRegistry(rig, self.tag_map, self.config)
        if self.config.estimate_time_offset and not self.use_imu:
            raise EstimatorError(
                "estimate_time_offset needs an IMU (the offset is relative to the IMU clock); "
                "this run has none (use_imu false or no IMU calibration): set estimate_time_offset false"
            )
        self.models: list[MeasurementModel] = [
            TagMeasurementModel(self.config, self._body_rate if self.config.estimate_time_offset else None)
        ]
        if self.config.extrinsics_unknown:  # cameras without a known pose: T_b_c from the data
            self.models.append(ExtrinsicInitModel(self.config))
        self.imu = ImuBuffer()
        self.counts: Counter[str] = Counter()
        self.reprojection = ReprojectionStats()
        self.keep_history = keep_history
        self.history_factors: list[FactorRecord] = []
        self.history_values = gtsam.Values()
        self.history_slots: list[tuple[int, int]] = []
        self._next_index = 0
        self._step_counts: Counter[str] = Counter()
        self._imu_rate_hz = float(rig.imu.rate_hz) if rig.imu is not None else 200.0
        self._release = OrderedRelease()  # states that left the window, until older ones have too
        self._deferred = DeferredStates(self._resolved_state)  # non-keyframes awaiting their separator
        self._finished: bool = False
        self._reset()

    # ------------------------------------------------------------------------------ public

    @property
    def initialized(self) -> bool:
        return self._initialized

    def add_model(self, model: MeasurementModel) -> None:
        """Add a measurement model (e.g. map point reprojection of the visual odometry)."""
        self.models.append(model)

    def add_imu(self, sample: ImuSample) -> None:
        if not self.imu.add(sample):
            self.counts["skipped_imu_samples"] += 1

    def add_frame(self, frame: FrameMeasurements) -> StepResult:
        if self._finished:
            raise EstimatorError("add_frame after finish(): the run is over; create a new estimator")
        t_start = time.perf_counter()
        counts: Counter[str] = Counter()
        self._step_counts = counts
        timing: dict[str, float] = {}
        marginalized: list[State] = []
        status = "ok"
        if self._last_t is not None and frame.t_ns <= self._last_t:
            counts["skipped_out_of_order_frames"] += 1
            return self._result(
                None, [], timing, "skipped: frame not after the previous one", counts, t_start
            )
        if self._initialized and self.use_imu:
            assert self._last_t is not None
            gap = imu_gap_reason(self.imu, self._last_t, frame.t_ns, self.config.max_imu_gap_s)
            if gap is not None:
                marginalized = self._flush()
                self.counts["reinitializations"] += 1
                self.statics.reset_for_reinitialization(self.window.graph(), self.window.values)
                self._reset()
                status = f"reinitialized: {gap}"
        if not self._initialized:
            state, why = self._try_initialize(frame, counts)
            if state is None:
                counts["frames_waiting_for_initialization"] += 1
                st = (
                    f"initializing: {why}"
                    if not status.startswith("reinit")
                    else f"{status}; initializing: {why}"
                )
                return self._result(None, marginalized, timing, st, counts, t_start)
            timing["optimize"] = self._last_opt_ms
            self.odometry.mark(self._slots[-1][0], frame)
            return self._result(
                state, marginalized, timing, status if status != "ok" else "ok: initialized", counts, t_start
            )
        if self.use_imu and imu_behind(self.imu, frame.t_ns, self._imu_rate_hz):
            counts["skipped_frames_imu_behind"] += 1
            last = self.imu.t_last_ns or 0
            return self._result(
                None,
                marginalized,
                timing,
                f"skipped: no IMU data up to the frame (newest sample {(frame.t_ns - last) * 1e-6:.1f} ms "
                "older)",
                counts,
                t_start,
            )
        t0 = time.perf_counter()
        ok = add_state(self, frame, counts)
        timing["build"] = 1e3 * (time.perf_counter() - t0)
        if not ok:
            return self._result(None, marginalized, timing, "skipped: no usable measurement", counts, t_start)
        t1 = time.perf_counter()
        failures, fallbacks = self.window.failures, self.window.fallbacks
        self.window.optimize(model_tol=self.config.model_tol)
        if self.window.failures > failures:
            counts["optimizer_failures"] += 1
        if self.window.fallbacks > fallbacks:
            counts["optimizer_fallbacks"] += 1
        timing["optimize"] = 1e3 * (time.perf_counter() - t1)
        self.statics.refresh(self.window.values)
        for model in self.models:
            hook = getattr(model, "after_update", None)
            if callable(hook):
                hook(self.window, frame.t_ns, self.statics, counts)
        why = self._divergence()
        if why:
            marginalized.extend(self._flush())
            self.counts["reinitializations"] += 1
            counts["divergences"] += 1
            self.statics.reset_for_reinitialization()
            self._reset()
            return self._result(None, marginalized, timing, f"reinitialized: {why}", counts, t_start)
        t2 = time.perf_counter()
        pending: set[int] = set()
        if not self.use_imu:
            for model in self.models:
                keys = getattr(model, "pending_pose_keys", None)
                if callable(keys):
                    pending |= keys()
        settling = self._settle.holder(self._slots, self.window, set(self.statics.extrinsic_keys.values()),
                                       pending)
        for slot in self._kf.leaving_non_keyframes(self._slots, settling):
            self._slots.remove(slot)
            self._marginalize_slot(slot, defer=True)
            counts["non_keyframes_marginalized"] += 1
        while self._kf.n_keyframes(self._slots) > self.config.batch_size:
            if len(self._slots) < MAX_WINDOW and settling(self._slots[0][0]):
                counts["marginalizations_deferred"] += 1
                break
            self._release.hold([self._marginalize_oldest()])
        marginalized.extend(self._output(force=False))
        timing["marginalize"] = 1e3 * (time.perf_counter() - t2)
        return self._result(self._state(self._slots[-1]), marginalized, timing, status, counts, t_start)

    def finish(self) -> list[State]:
        """The states not output yet, in time order: those still in the window (smoothed) and
        those that left it but wait for an older one (keyframe policy); the window's corners enter
        the reprojection stats. Ends the run: :meth:`add_frame` afterwards raises
        :class:`EstimatorError`."""
        out = self._output(force=True)
        if not self._finished:  # a second call must not count the window's corners twice
            self._finished = True
            for r in self.window.tag_records():
                self._account(r)
            if self.keep_history:
                self._save_history_values(list(self._slots))
        return out

    def window_states(self) -> list[State]:
        """The states of the window, oldest first (current estimates)."""
        return [self._state(s) for s in self._slots]

    def static_parameters(self) -> StaticParameters:
        self.statics.refresh(self.window.values)
        return StaticParameters(
            T_b_c=self.statics.T_b_c_all(),
            tags=self.statics.tags_all(),
            T_w_m=np.eye(4) if self.world_is_map else None,
            gravity_w=self.gravity_w() if self.use_imu else np.zeros(3),
            estimated_tags=tuple(self._estimated_tags()),
            prior_tags=self.statics.prior_tag_keys,
            time_offset_s=self.statics.time_offsets_s(),
            extrinsics_uninitialized=self.statics.extrinsics_pending,
        )

    def gravity_w(self) -> FloatArray:
        if self.estimate_gravity and self.window.values.exists(GRAVITY):
            return np.asarray(self.window.values.atUnit3(GRAVITY).point3()).reshape(3) * self.g_mag
        if self.estimate_gravity:
            return self._g_init
        return np.array([0.0, 0.0, -self.g_mag])

    def covariance_newest(self) -> FloatArray:
        """Covariance of the newest state: (15, 15) over [pose (rotation, translation in gtsam's
        local coordinates: body frame, right perturbation), velocity (world), accelerometer bias,
        gyroscope bias]; (6, 6) pose only without IMU."""
        if not self._slots:
            raise EstimatorError("covariance_newest: the estimator is not initialized")
        i = self._slots[-1][0]
        keys = [X(i), V(i), B(i)] if self.use_imu else [X(i)]
        return self.window.covariance(keys)

    def covariance_static(self) -> dict[str, FloatArray]:
        """Marginal covariances (6, 6, gtsam local coordinates) of the estimated static Pose3
        variables, named ``T_b_c:<camera>`` and ``T_w_t:<family>:<id>``; ``gravity`` (2, 2);
        ``time_offset`` (1, 1, s^2)."""
        if not self._slots:
            raise EstimatorError("covariance_static: the estimator is not initialized")
        return self.statics.marginal_covariances(self.window.graph(), self.window.values)

    @property
    def reprojection_rms_px(self) -> float:
        """RMS corner error (px) of every state that left the window (and, after :meth:`finish`,
        of all states), corners flagged by the Huber loss included."""
        return self.reprojection.rms_px

    # ------------------------------------------------------------------------ internals

    def _reset(self) -> None:
        self.window = Window(self.config.max_iterations, self.config.optimizer)
        self._slots: deque[tuple[int, int]] = deque()  # (index, t_ns)
        self._kf = KeyframePolicy(self.config.keyframe_interval_s, self.config.non_keyframe_lag)
        self._settle = Settling(self.config, self.use_imu)  # which states must stay for now
        self.odometry = OdometryLinks(self.config)  # relative-pose factors from FrameMeasurements.odometry
        self._initialized = False
        self._last_t: int | None = None
        self._bias = gtsam.imuBias.ConstantBias()
        self._g_init = np.array([0.0, 0.0, -self.g_mag])
        self._align: list[tuple[int, FloatArray]] = []
        self._vi_frames: list[tuple[str, Any]] = []  # (camera, TrackFrame) for a start without tags
        self._vi_attempt = 0
        self._stillness = (  # zero-velocity updates (tagvio.estimator.zupt)
            StillnessDetector(self.config.zupt_max_flow_px, self.config.zupt_max_speed)
            if self.config.zero_velocity_updates and self.use_imu else None)
        self._anchor: TagKey | None = None
        self._prev_pose: tuple[int, FloatArray] | None = None
        self._last_opt_ms = 0.0
        self._bad_updates = 0
        for model in getattr(self, "models", []):
            reset = getattr(model, "reset", None)
            if callable(reset):
                reset()
        self._current_t = 0
        self._step_counts = Counter()

    def _result(
        self,
        state: State | None,
        marg: list[State],
        timing: dict[str, float],
        status: str,
        counts: Counter[str],
        t_start: float,
    ) -> StepResult:
        self.counts.update(counts)
        timing["total"] = 1e3 * (time.perf_counter() - t_start)
        return StepResult(state, marg, timing, status, dict(counts))

    def _divergence(self) -> str:
        """Non-empty (the reason) when the newest frame's corners reprojected worse than
        ``divergence_reproj_px`` RMS for 3 updates in a row, or the estimate is not finite."""
        i = self._slots[-1][0]
        T = self.window.values.atPose3(X(i)).matrix()
        if not np.all(np.isfinite(T)):
            return "the estimate is not finite"
        rms = self.window.corner_rms_px(X(i))
        self._bad_updates = self._bad_updates + 1 if rms > self.config.divergence_reproj_px else 0
        if self._bad_updates >= 3:
            return f"diverged (newest corners reproject with {rms:.1f} px RMS for 3 frames)"
        return ""

    def _body_rate(self, t_ns: int, pose_key: int) -> FloatArray:
        """The bias-corrected gyroscope rate (3,) at ``t_ns`` (IMU interpolated, the newest sample
        held beyond it), with the gyroscope bias guess of the state of ``pose_key``: the body rate
        of the time offset term of the corner factors."""
        g = self.imu.gyro_at(t_ns)
        if g is None:
            return np.zeros(3)
        b = B(state_index(pose_key))
        if self.window.values.exists(b):
            g = g - np.asarray(self.window.values.atConstantBias(b).gyroscope()).reshape(3)
        return g

    def _state(self, slot: tuple[int, int]) -> State:
        i, t = slot
        v = self.window.values
        if self.use_imu:
            return imu_state_from_values(v, i, t)
        T = v.atPose3(X(i)).matrix()
        vel = np.zeros(3)
        idx = [s[0] for s in self._slots]
        k = idx.index(i) if i in idx else -1
        if k > 0:
            j, tj = self._slots[k - 1]
            vel = (T[:3, 3] - v.atPose3(X(j)).matrix()[:3, 3]) / max((t - tj) * 1e-9, 1e-9)
        elif self._prev_pose is not None and self._prev_pose[0] < t:
            vel = (T[:3, 3] - self._prev_pose[1][:3, 3]) / max((t - self._prev_pose[0]) * 1e-9, 1e-9)
        return State(t, T, vel, np.zeros(3), np.zeros(3))

    def _estimated_tags(self) -> list[TagKey]:
        return sorted(self.statics.variable_tags)

    def _account(
        self, rec: FactorRecord, pose: FloatArray | None = None, velocity: FloatArray | None = None
    ) -> None:
        """Add a corner factor's errors to the reprojection stats (``pose``, ``velocity``: its
        state's final estimate when the state already left the values)."""
        assert rec.tag_data is not None
        vals = self.window.values
        alone = pose is not None and rec.tag_data.pixel_errors is not None  # the pose alone suffices
        if pose is not None and not alone:
            vals = gtsam.Values()
            vals.insert(rec.tag_data.pose_key, gtsam.Pose3(pose))
            to = rec.tag_data.time_offset
            for k in rec.keys:
                if k == rec.tag_data.pose_key or not self.window.values.exists(k):
                    continue
                if to is not None and k == to.key:
                    vals.insert(k, self.window.values.atVector(k))
                else:
                    vals.insert(k, self.window.values.atPose3(k))
            if to is not None:
                vals.insert(to.velocity_key, np.asarray(velocity, dtype=np.float64).reshape(3))
        e = corner_errors_px(rec.tag_data, None if alone else vals, pose)
        self.reprojection.add(e, self.config.huber_k * self.config.pixel_sigma_px)

    def _save_history_values(self, slots: list[tuple[int, int]]) -> None:
        v = self.window.values
        for i, _ in slots:
            for key in [X(i), V(i), B(i)] if self.use_imu else [X(i)]:
                if not self.history_values.exists(key):
                    if key == X(i):
                        self.history_values.insert(key, v.atPose3(key))
                    elif key == V(i):
                        self.history_values.insert(key, v.atVector(key))
                    else:
                        self.history_values.insert(key, v.atConstantBias(key))

    def _output(self, force: bool) -> list[State]:
        """States to output now, in time order: those older than every state still in the window
        or awaiting back-substitution. ``force`` (finish, re-initialization): every state not
        output yet, the window's at their current estimates."""
        self._release.hold(self._deferred.resolve(self.window.values, force=force))
        if force:
            self._release.hold([self._state(s) for s in self._slots])
            return self._release.release(None)
        oldest = (self._deferred.oldest_t_ns, self._slots[0][1] if self._slots else None)
        waits = [t for t in oldest if t is not None]
        return self._release.release(min(waits) if waits else None)

    def _resolved_state(self, provisional: State, vals: gtsam.Values) -> State:
        i = state_index(next(k for k in vals.keys() if is_state_key(k)))
        if not self.use_imu:
            T = vals.atPose3(X(i)).matrix()
            return State(provisional.t_ns, T, provisional.v_w_b, provisional.b_gyro, provisional.b_accel)
        return imu_state_from_values(vals, i, provisional.t_ns)

    def _marginalize_oldest(self) -> State:
        slot = self._slots.popleft()
        if not self.use_imu:
            self._prev_pose = (slot[1], self._state(slot).T_w_b)
        return self._marginalize_slot(slot)

    def _marginalize_slot(self, slot: tuple[int, int], defer: bool = False) -> State:
        """Marginalize a state; ``defer`` (a non-keyframe): its output waits for back-substitution
        (:class:`~tagvio.estimator.keyframes.DeferredStates`), else its estimate now is final."""
        state = self._state(slot)
        i = slot[0]
        if self.keep_history:
            self._save_history_values([slot])
        keys = [X(i), V(i), B(i)] if self.use_imu else [X(i)]
        for model in self.models:
            hook = getattr(model, "before_marginalize", None)
            if callable(hook):
                keys.extend(hook(X(i), self.window, self._step_counts))
        if defer:
            removed, cond = self.window.marginalize_with_conditional(keys)
            self._deferred.add(state, cond)
        else:
            self._deferred.left_window(self.window.values, keys[: 3 if self.use_imu else 1])
            removed = self.window.marginalize(keys)
        for r in removed:
            if r.tag_data is not None and r.tag_data.pose_key == X(i):
                self._account(r, state.T_w_b, state.v_w_b)
        return state

    def _flush(self) -> list[State]:
        """Before a re-initialization: every state not output yet, in time order."""
        out = self._output(force=True)
        for r in self.window.tag_records():
            self._account(r)
        if self.keep_history:
            self._save_history_values(list(self._slots))
        return out

    def _add(self, factor: gtsam.NonlinearFactor, kind: str, tag_data: Any = None,
             keys: frozenset[int] | None = None) -> None:
        rec = self.window.add(factor, kind, tag_data, keys)
        if self.keep_history:
            self.history_factors.append(rec)

    def _insert_pending(self) -> None:
        vals, facs = self.statics.take_pending()
        for k in vals.keys():
            self._settle.born(int(k), self._current_t)
        if vals.size():
            self.window.insert(vals)
            if self.keep_history:
                fresh = gtsam.Values(vals)
                for k in vals.keys():  # a re-initialization re-creates extrinsic keys: keep one variable
                    if self.history_values.exists(k):
                        fresh.erase(k)
                self.history_values.insert(fresh)
        for f in facs:
            self._add(f, "prior")
        for f in self.statics.take_repeated_priors():  # in the history once: the window only
            self.window.add(f, "prior")

    def _build_measurements(
        self, frame: FrameMeasurements, i: int, T_guess: FloatArray, counts: Counter[str]
    ) -> int:
        self._current_t = frame.t_ns
        n = 0
        for model in self.models:
            built = model.build(frame, X(i), T_guess, self.statics, counts)
            if built:  # static variables the model created (a new tag) enter before its factors
                self._insert_pending()
            for bf in built:
                if bf.late_t_ns is not None:
                    self._add_late(bf, model.name)
                    continue
                if bf.values is not None:
                    self.window.insert(bf.values)
                self._add(bf.factor, model.name, bf.tag_data, bf.keys)
                n += 1
        self._insert_pending()
        return n

    def _add_late(self, bf: Any, kind: str) -> None:
        """A late sighting's factor (:class:`~tagvio.estimator.measurements.PendingTags`): into the
        window where its state still is there, else only into the full batch's history (where the
        state is kept); dropped (counted) where neither holds the state of that time."""
        key = bf.tag_data.pose_key
        i = state_index(key)
        t = bf.late_t_ns
        if any(s == (i, t) for s in self._slots) and self.window.values.exists(key):
            self._add(bf.factor, kind, bf.tag_data, bf.keys)
        elif self.keep_history and any(s == (i, t) for s in self.history_slots):
            rec = FactorRecord(bf.factor, frozenset(bf.factor.keys()), kind, bf.tag_data)
            self.history_factors.append(rec)
        else:
            self.counts["tag_sightings_late_dropped"] += 1

    def _try_initialize(self, frame: FrameMeasurements, counts: Counter[str]) -> tuple[State | None, str]:
        from tagvio.estimator.initializer import try_initialize

        return try_initialize(self, frame, counts)
