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

The window's state is a :class:`~tagvio.estimator.horizon.Horizon` the estimator owns: the start
(:class:`~tagvio.estimator.initializer.Initializer`) returns the first state, which the horizon
installs; :class:`~tagvio.estimator.propagation.Propagator` adds the next ones. A re-initialization
(an IMU gap, a divergence) is one reset (:meth:`MovingHorizonEstimator.reset`): the run segment's
horizon and initializer are replaced, the static parameters and the models restart.
"""

from __future__ import annotations

import time
from collections import Counter

import gtsam
import numpy as np
from numpy.typing import NDArray

from tagvio.errors import EstimatorError
from tagvio.estimator.config import EstimatorConfig
from tagvio.estimator.extrinsic_init import ExtrinsicInitModel
from tagvio.estimator.horizon import History, Horizon, StateLayout
from tagvio.estimator.imu import ImuBuffer, imu_gap_reason, imu_missing, preintegration_params
from tagvio.estimator.initializer import Initializer
from tagvio.estimator.keys import B, state_index
from tagvio.estimator.measurements import MeasurementModel, TagMeasurementModel
from tagvio.estimator.prestart import Prestart
from tagvio.estimator.propagation import Propagator
from tagvio.estimator.settling import MAX_WINDOW
from tagvio.estimator.statics import StaticRegistry
from tagvio.estimator.types import FrameMeasurements, State, StaticParameters, StepResult, TagKey
from tagvio.estimator.window import FactorRecord, ReprojectionStats, Window
from tagvio.io.calibration import SensorRig
from tagvio.io.records import ImuSample
from tagvio.io.tagmap import TagMap

__all__ = ["MAX_WINDOW", "MovingHorizonEstimator"]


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
        self.layout = StateLayout(self.use_imu, self.estimate_gravity, self.g_mag)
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
            TagMeasurementModel(self.config, self._body_rate if self.config.estimate_time_offset else None,
                                use_imu=self.use_imu)
        ]
        if self.config.extrinsics_unknown:  # cameras without a known pose: T_b_c from the data
            self.models.append(ExtrinsicInitModel(self.config))
        self.imu = ImuBuffer()
        self.counts: Counter[str] = Counter()
        self.reprojection = ReprojectionStats()
        self.history = History(keep_history)
        self._propagator = Propagator(self.config, self.imu, self._params, self.statics, self.models)
        self._finished: bool = False
        self._initialized: bool = False
        self.prestart = Prestart(self.config.prestart_buffer_s)  # frames before the start, solved after it
        self._new_segment(first_index=0)

    # ------------------------------------------------------------------------------ public

    @property
    def initialized(self) -> bool:
        return self._initialized

    @property
    def horizon(self) -> Horizon:
        """The window's state of the current run segment (replaced by :meth:`reset`)."""
        return self._horizon

    @property
    def window(self) -> Window:
        return self._horizon.window

    @property
    def imu_params(self) -> gtsam.PreintegrationCombinedParams | None:
        """The IMU's preintegration parameters (None without an IMU)."""
        return self._params

    @property
    def keep_history(self) -> bool:
        return self.history.keep

    @property
    def history_factors(self) -> list[FactorRecord]:
        return self.history.factors

    @property
    def history_values(self) -> gtsam.Values:
        return self.history.values

    @property
    def history_slots(self) -> list[tuple[int, int]]:
        return self.history.slots

    def add_model(self, model: MeasurementModel) -> None:
        """Add a measurement model (e.g. map point reprojection of the visual odometry)."""
        self.models.append(model)

    def add_imu(self, sample: ImuSample) -> None:
        if not self.imu.add(sample):
            self.counts["skipped_imu_samples"] += 1

    def reset(self, trust_window: bool) -> list[State]:
        """A re-initialization, the one reset of the run: the states not output yet (returned, in
        time order) leave with the window's estimates, the static parameters restart
        (``trust_window``: from the window's marginals, e.g. before an IMU gap; else, after a
        divergence, from their map priors), the models forget their variables, and a new horizon
        and initializer start the next segment."""
        h = self._horizon
        h.release.hold(self.prestart.step(self, self.counts, force=True))
        out = h.flush()
        self.prestart.clear(self.counts)
        # the frames that wait for a re-start follow a divergence or an IMU gap: not solved back
        # (a diverged segment's last frames would seed it), only those before the run's first start
        self.prestart = Prestart(0.0)
        self.counts["reinitializations"] += 1
        if trust_window and h.slots:
            self.statics.reset_for_reinitialization(h.window.graph(), h.values)
        else:
            self.statics.reset_for_reinitialization()
        for model in self.models:
            model.reset()
        self._new_segment(first_index=h.next_index)
        return out

    def add_frame(self, frame: FrameMeasurements) -> StepResult:
        if self._finished:
            raise EstimatorError("add_frame after finish(): the run is over; create a new estimator")
        t_start = time.perf_counter()
        counts: Counter[str] = Counter()
        timing: dict[str, float] = {}
        marginalized: list[State] = []
        status = "ok"
        h = self._horizon
        if h.last_t_ns is not None and frame.t_ns <= h.last_t_ns:
            counts["skipped_out_of_order_frames"] += 1
            return self._result(
                None, [], timing, "skipped: frame not after the previous one", counts, t_start
            )
        if self._initialized and self.use_imu:
            # a frame after the IMU's end or inside a hole is skipped (the first after a hole
            # re-initializes below)
            missing = imu_missing(self.imu, frame.t_ns, self.config.max_imu_gap_s)
            if missing is not None:
                counts[missing[0]] += 1
                return self._result(None, [], timing, f"skipped: {missing[1]}", counts, t_start)
            assert h.last_t_ns is not None
            gap = imu_gap_reason(self.imu, h.last_t_ns, frame.t_ns, self.config.max_imu_gap_s)
            if gap is not None:
                status = f"reinitialized: {gap}"
                marginalized = self.reset(trust_window=True)
                h = self._horizon
        if not self._initialized:
            init, why = self._initializer.attempt(frame, self.statics, h.next_index, counts)
            if init is None:
                counts["frames_waiting_for_initialization"] += 1
                if counts["init_no_pose"]:  # the tags gave no pose (the anchor not in view yet):
                    self.prestart.keep(frame, counts)  # solved back once the estimator has started
                st = (
                    f"initializing: {why}"
                    if not status.startswith("reinit")
                    else f"{status}; initializing: {why}"
                )
                return self._result(None, marginalized, timing, st, counts, t_start)
            self._initialized = True
            timing["optimize"] = h.install(init, frame, self.models, self.statics, counts)
            h.odometry.mark(h.slots[-1][0], frame)
            state = h.state(h.slots[-1])
            t1 = time.perf_counter()
            marginalized.extend(self.prestart.anchored(self, frame, counts))  # the frames before it
            timing["prestart"] = 1e3 * (time.perf_counter() - t1)
            return self._result(
                state, marginalized, timing, status if status != "ok" else "ok: initialized",
                counts, t_start,
            )
        t0 = time.perf_counter()
        ok = self._propagator.add_state(h, frame, counts)
        timing["build"] = 1e3 * (time.perf_counter() - t0)
        if not ok:
            return self._result(None, marginalized, timing, "skipped: no usable measurement", counts, t_start)
        t1 = time.perf_counter()
        failures, fallbacks = h.window.failures, h.window.fallbacks
        h.window.optimize(model_tol=self.config.model_tol)
        if h.window.failures > failures:
            counts["optimizer_failures"] += 1
        if h.window.fallbacks > fallbacks:
            counts["optimizer_fallbacks"] += 1
        timing["optimize"] = 1e3 * (time.perf_counter() - t1)
        self.statics.refresh(h.values)
        for model in self.models:
            model.after_update(h.window, frame.t_ns, self.statics, counts)
        why = h.divergence(self.models)
        if why:
            counts["divergences"] += 1
            marginalized.extend(self.reset(trust_window=False))
            return self._result(None, marginalized, timing, f"reinitialized: {why}", counts, t_start)
        t2 = time.perf_counter()
        h.release.hold(self.prestart.step(self, counts))  # frames before the start, once solvable
        marginalized.extend(self._marginalize(h, counts))
        timing["marginalize"] = 1e3 * (time.perf_counter() - t2)
        return self._result(h.state(h.slots[-1]), marginalized, timing, status, counts, t_start)

    def finish(self) -> list[State]:
        """The states not output yet, in time order: those still in the window (smoothed) and
        those that left it but wait for an older one (keyframe policy); the window's corners enter
        the reprojection stats. Ends the run: :meth:`add_frame` afterwards raises
        :class:`EstimatorError`."""
        if self._finished:  # a second call must not count the window's corners twice
            return self._horizon.output(force=True)
        self._finished = True
        self._horizon.release.hold(self.prestart.step(self, self.counts, force=True))
        return self._horizon.flush()

    def window_states(self) -> list[State]:
        """The states of the window, oldest first (current estimates)."""
        h = self._horizon
        return [h.state(s) for s in h.slots]

    def static_parameters(self) -> StaticParameters:
        self.statics.refresh(self._horizon.values)
        return StaticParameters(
            T_b_c=self.statics.T_b_c_all(),
            tags=self.statics.tags_all(),
            T_w_m=np.eye(4) if self.world_is_map else None,
            gravity_w=self.gravity_w() if self.use_imu else np.zeros(3),
            estimated_tags=tuple(self._estimated_tags()),
            prior_tags=self.statics.prior_tag_keys,
            time_offset_s=self.statics.time_offsets_s(),
            extrinsics_uninitialized=self.statics.extrinsics_pending,
            intrinsics=self.statics.intrinsics_all(),
        )

    def gravity_w(self) -> FloatArray:
        return self._horizon.gravity_w()

    def covariance_newest(self) -> FloatArray:
        """Covariance of the newest state: (15, 15) over [pose (rotation, translation in gtsam's
        local coordinates: body frame, right perturbation), velocity (world), accelerometer bias,
        gyroscope bias]; (6, 6) pose only without IMU."""
        h = self._horizon
        if not h.slots:
            raise EstimatorError("covariance_newest: the estimator is not initialized")
        return h.window.covariance(self.layout.state_keys(h.slots[-1][0]))

    def covariance_static(self) -> dict[str, FloatArray]:
        """Marginal covariances (6, 6, gtsam local coordinates) of the estimated static Pose3
        variables, named ``T_b_c:<camera>`` and ``T_w_t:<family>:<id>``; ``gravity`` (2, 2);
        ``time_offset`` (1, 1, s^2)."""
        h = self._horizon
        if not h.slots:
            raise EstimatorError("covariance_static: the estimator is not initialized")
        return self.statics.marginal_covariances(h.window.graph(), h.values)

    @property
    def reprojection_rms_px(self) -> float:
        """RMS corner error (px) of every state that left the window (and, after :meth:`finish`,
        of all states), corners flagged by the Huber loss included."""
        return self.reprojection.rms_px

    # ------------------------------------------------------------------------ internals

    def _new_segment(self, first_index: int) -> None:
        """A new horizon and initializer (construction and :meth:`reset`)."""
        self._horizon = Horizon(self.config, self.layout, self.history, self.reprojection, first_index,
                                lambda: self.prestart.floor_ns)
        self._initializer = Initializer(self.config, self.rig, self.imu, self._params, self.use_imu,
                                        self.estimate_gravity, self.g_mag)
        self._initialized = False

    def _marginalize(self, h: Horizon, counts: Counter[str]) -> list[State]:
        """States leave the window (non-keyframes after their lag, then the oldest beyond
        ``batch_size`` keyframes, unless they must stay while parameters settle); the states to
        output now."""
        pending: set[int] = set()
        if not self.use_imu:
            for model in self.models:
                pending |= model.pending_pose_keys()
        calibration = set(self.statics.extrinsic_keys.values()) | set(self.statics.intrinsics_keys.values())
        held = h.settling.holder(h.slots, h.window, calibration, pending)

        def settling(i: int) -> bool:
            return self.prestart.holds(i) or held(i)

        for slot in h.keyframes.leaving_non_keyframes(h.slots, settling):
            h.marginalize_non_keyframe(slot, self.models, counts)
            counts["non_keyframes_marginalized"] += 1
        while h.keyframes.n_keyframes(h.slots) > self.config.batch_size:
            if len(h.slots) < MAX_WINDOW and settling(h.slots[0][0]):
                counts["marginalizations_deferred"] += 1
                break
            h.marginalize_oldest(self.models, counts)
        return h.output(force=False)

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

    def _body_rate(self, t_ns: int, pose_key: int) -> FloatArray:
        """The bias-corrected gyroscope rate (3,) at ``t_ns`` (IMU interpolated, the newest sample
        held beyond it), with the gyroscope bias guess of the state of ``pose_key``: the body rate
        of the time offset term of the corner factors."""
        g = self.imu.gyro_at(t_ns)
        if g is None:
            return np.zeros(3)
        b = B(state_index(pose_key))
        values = self._horizon.values
        if values.exists(b):
            g = g - np.asarray(values.atConstantBias(b).gyroscope()).reshape(3)
        return g

    def _estimated_tags(self) -> list[TagKey]:
        return sorted(self.statics.variable_tags)
