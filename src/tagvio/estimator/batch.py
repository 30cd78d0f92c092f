"""Full batch (ConFusion's batch mode): every state and static parameter at once.

The same factors as the moving horizon estimator (built by it, so initialization, skips and
static parameters follow the same rules), initialized at the MHE's smoothed estimates and then
optimized all together with Levenberg-Marquardt (``batch_max_iterations``) without any
marginalization: the accuracy reference for the MHE, and the mode for calibration.

Two stages: (1) the MHE's factors as they are (robust corner factors, ``huber_k``); (2) from that
solution, the corner factors rebuilt with ``batch_huber_k`` (default: plain least squares, the
maximum likelihood fit) and the detections reprojecting beyond ``batch_outlier_px`` left out
(:mod:`tagvio.estimator.batch_refit`), then Levenberg-Marquardt again. The result is stage two's.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import gtsam
import numpy as np
from numpy.typing import NDArray

from tagvio.errors import EstimatorError
from tagvio.estimator.batch_refit import refit_graph
from tagvio.estimator.batch_views import missing_views
from tagvio.estimator.config import EstimatorConfig
from tagvio.estimator.imu import imu_through
from tagvio.estimator.keys import GRAVITY, B, V, X
from tagvio.estimator.levenberg import LevenbergMarquardt
from tagvio.estimator.mhe import MovingHorizonEstimator
from tagvio.estimator.tag_factor import TagCornerFactorData, make_tag_corner_factor
from tagvio.estimator.types import FrameMeasurements, State, StaticParameters
from tagvio.estimator.window import FactorRecord, corner_errors_px
from tagvio.io.calibration import SensorRig
from tagvio.io.records import ImuData, ImuSample
from tagvio.io.tagmap import TagMap

__all__ = ["BatchNotInitializedError", "BatchResult", "run_full_batch"]

FloatArray = NDArray[np.float64]


class BatchNotInitializedError(EstimatorError):
    """The moving horizon estimator the batch starts from never initialized: no state to solve
    for. ``counts``: its skip counts (why)."""

    def __init__(self, message: str, counts: dict[str, int]) -> None:
        super().__init__(message)
        self.counts = counts


@dataclass(frozen=True)
class BatchResult:
    """The full-batch solution: ``states`` (time order), ``static`` parameters, the MHE's
    smoothed states it started from (``mhe_states``), LM ``iterations``, ``initial_error`` and
    ``final_error`` (gtsam cost), ``reprojection_rms_px`` of all corners, ``counts`` of skips,
    ``timing_s`` (``mhe``, ``batch``: both stages, ``stage1``, ``stage2``); ``converged`` (gtsam's
    convergence test on the last step) and ``stop_reason``, why Levenberg-Marquardt stopped
    (:data:`STOP_REASONS`). All of these are the second stage's (the module docstring; its
    ``initial_error`` is its cost at the first stage's solution); ``stage1_*``: the first stage's
    iterations, costs, corner RMS (px, all corners), convergence and stop reason.
    ``covariances`` (with ``covariances=True``): the estimated static parameters' marginal
    covariances at the solution (:meth:`StaticRegistry.marginal_covariances
    <tagvio.estimator.statics.StaticRegistry.marginal_covariances>`: ``T_b_c:<camera>``,
    ``intrinsics:<camera>``, ``time_offset``, ``gravity``, tags).
    ``counts["batch_detections_rejected"]``: detections the second stage left out, each in
    ``rejected_detections`` as (its frame's ``t_ns``, its corners (4, 2) as the estimator read them)."""

    states: list[State]
    static: StaticParameters
    mhe_states: list[State]
    iterations: int
    initial_error: float
    final_error: float
    reprojection_rms_px: float
    counts: dict[str, int]
    timing_s: dict[str, float] = field(default_factory=dict)
    converged: bool = True
    stop_reason: str = "converged"
    stage1_iterations: int = 0
    stage1_initial_error: float = float("nan")
    stage1_final_error: float = float("nan")
    stage1_reprojection_rms_px: float = float("nan")
    stage1_converged: bool = True
    stage1_stop_reason: str = "converged"
    rejected_detections: tuple[tuple[int, FloatArray], ...] = ()
    covariances: dict[str, FloatArray] = field(default_factory=dict)


# Why Levenberg-Marquardt stopped; all but the first two leave the solution not converged.
STOP_REASONS = {
    "converged": "the cost decrease fell below the tolerances",
    "at_minimum": "no step lowered the cost further (lambda at its upper bound)",
    "no_iteration": "no step lowered the cost from the start (lambda at its upper bound): the "
                    "batch made no iteration and its result is the moving horizon estimate",
    "max_iterations": "batch_max_iterations reached before convergence",
    "non_finite": "the cost became NaN or infinite",
}


def run_full_batch(
    rig: SensorRig,
    tag_map: TagMap | None,
    imu: ImuData | None,
    frames: list[FrameMeasurements],
    config: EstimatorConfig | None = None,
    covariances: bool = False,
) -> BatchResult:
    """Solve the whole recording at once. ``frames`` in any order (sorted here); IMU may be None;
    ``covariances``: also the static parameters' marginal covariances (``tagvio calibrate``)."""
    cfg = config or EstimatorConfig()
    est = MovingHorizonEstimator(rig, tag_map, cfg, keep_history=True)
    frames = sorted(frames, key=lambda f: f.t_ns)
    t0 = time.perf_counter()
    mhe_states: list[State] = []
    k = 0
    for f in frames:
        end = imu_through(imu.t_ns, k, f.t_ns) if imu is not None else 0
        for i in range(k, end):  # up to the frame and the first sample after it
            assert imu is not None
            est.add_imu(ImuSample(int(imu.t_ns[i]), imu.gyro[i], imu.accel[i]))
        k = max(k, end)
        mhe_states.extend(est.add_frame(f).marginalized)
    mhe_states.extend(est.finish())
    t_mhe = time.perf_counter() - t0
    if not est.history_slots:
        raise BatchNotInitializedError(
            f"full batch: the estimator never initialized over {len(frames)} frames; "
            f"skip counts {dict(est.counts)}", dict(est.counts))
    values = gtsam.Values(est.history_values)
    values.update(est.window.values)
    records = [*est.history_factors, *_missing_records(est, frames, values, cfg)]
    graph = gtsam.NonlinearFactorGraph()
    for r in records:
        for nf in r.factors:
            graph.add(nf)
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(cfg.batch_max_iterations)
    params.setRelativeErrorTol(1e-7)
    params.setAbsoluteErrorTol(1e-9)
    t1 = time.perf_counter()
    stage1 = _solve(graph, values, params, cfg.batch_max_iterations)
    tag_data = [r.tag_data for r in records if r.tag_data is not None]
    rms1 = _rms(tag_data, stage1.values)
    t_stage1 = time.perf_counter() - t1
    counts = dict(est.counts)
    added = records[len(est.history_factors):]
    counts["batch_detections_added"] = sum(len(r.tag_data.tag_keys) for r in added if r.tag_data is not None)
    if stage1.stop_reason == "non_finite":  # nothing to refit from: the first stage's result stands
        stage2, rms2, graph2 = stage1, rms1, graph
        counts["batch_detections_rejected"] = 0
        rejected: tuple[tuple[int, FloatArray], ...] = ()
    else:
        refit = refit_graph(records, stage1.values, cfg.pixel_sigma_px, cfg.batch_huber_k,
                            cfg.batch_outlier_px)
        counts["batch_detections_rejected"] = len(refit.rejected)
        t_of = {X(i): t for i, t in est.history_slots}
        rejected = tuple((t_of.get(key, -1), uv) for key, uv in refit.rejected)
        if refit.kept_sole_view:
            counts["batch_outliers_kept_sole_view"] = refit.kept_sole_view
        graph2 = refit.graph
        stage2 = _solve(refit.graph, stage1.values, params, cfg.batch_max_iterations)
        if stage2.stop_reason == "no_iteration" and stage1.converged:
            # started at a converged solution: no lower cost of the second stage's is its minimum
            # (e.g. no corner beyond huber_k and nothing left out: the same cost as the first's)
            stage2 = dataclasses.replace(stage2, converged=True, stop_reason="at_minimum")
        rms2 = _rms(refit.tag_data, stage2.values)
    result = stage2.values
    t_batch = time.perf_counter() - t1
    states = [_state(result, i, t, est.use_imu) for i, t in est.history_slots]
    if not est.use_imu:
        for j in range(1, len(states)):
            dt = max((states[j].t_ns - states[j - 1].t_ns) * 1e-9, 1e-9)
            vel = (states[j].T_w_b[:3, 3] - states[j - 1].T_w_b[:3, 3]) / dt
            states[j] = State(states[j].t_ns, states[j].T_w_b, vel, states[j].b_gyro, states[j].b_accel)
    st = est.statics
    st.refresh(result)
    cov = st.marginal_covariances(graph2, result) if covariances else {}
    if est.estimate_gravity and result.exists(GRAVITY):
        g = np.asarray(result.atUnit3(GRAVITY).point3()).reshape(3) * est.g_mag
    elif est.use_imu:
        g = np.array([0.0, 0.0, -est.g_mag])
    else:
        g = np.zeros(3)
    static = StaticParameters(
        st.T_b_c_all(),
        st.tags_all(),
        np.eye(4) if est.world_is_map else None,
        g,
        tuple(sorted(st.variable_tags)),
        st.time_offsets_s(),
        prior_tags=st.prior_tag_keys,
        extrinsics_uninitialized=st.extrinsics_pending,
        intrinsics=st.intrinsics_all(),
    )
    return BatchResult(
        states=states,
        static=static,
        mhe_states=sorted(mhe_states, key=lambda s: s.t_ns),
        iterations=stage2.iterations,
        initial_error=stage2.initial_error,
        final_error=stage2.final_error,
        reprojection_rms_px=rms2,
        counts=counts,
        timing_s={"mhe": t_mhe, "batch": t_batch, "stage1": t_stage1, "stage2": t_batch - t_stage1},
        converged=stage2.converged,
        stop_reason=stage2.stop_reason,
        stage1_iterations=stage1.iterations,
        stage1_initial_error=stage1.initial_error,
        stage1_final_error=stage1.final_error,
        stage1_reprojection_rms_px=rms1,
        stage1_converged=stage1.converged,
        stage1_stop_reason=stage1.stop_reason,
        rejected_detections=rejected,
        covariances=cov,
    )


def _missing_records(est: MovingHorizonEstimator, frames: list[FrameMeasurements], values: gtsam.Values,
                     cfg: EstimatorConfig) -> list[FactorRecord]:
    """Corner factors (the MHE's robust ones) of the states' detections the MHE could not use
    when their frame came (:mod:`tagvio.estimator.batch_views`)."""
    out: list[FactorRecord] = []
    for d in missing_views(frames, est.history_slots, est.history_factors, est.statics, values, cfg):
        f = make_tag_corner_factor(d, cfg.pixel_sigma_px, cfg.huber_k)
        out.append(FactorRecord(f, frozenset(int(k) for k in f.keys()), "tags", d))
    return out


@dataclass(frozen=True)
class _Stage:
    """One Levenberg-Marquardt solve of the batch."""

    values: gtsam.Values
    iterations: int
    initial_error: float
    final_error: float
    converged: bool
    stop_reason: str


def _solve(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, params: gtsam.LevenbergMarquardtParams,
           max_iterations: int) -> _Stage:
    e0 = float(graph.error(values))
    opt = LevenbergMarquardt(graph, values, params)  # gtsam's LM with Python's values (no copies)
    converged, stop_reason = _optimize(opt, params, max_iterations)
    return _Stage(opt.values(), int(opt.iterations()), e0, float(opt.error()), converged, stop_reason)


def _rms(tag_data: list[TagCornerFactorData], values: gtsam.Values) -> float:
    """Corner reprojection RMS (px) of ``tag_data`` at ``values`` (corners that project)."""
    sq, n = 0.0, 0
    for d in tag_data:
        e = corner_errors_px(d, values)
        ok = np.isfinite(e)
        sq += float(np.sum(e[ok] ** 2))
        n += int(ok.sum())
    return float(np.sqrt(sq / n)) if n else float("nan")


def _optimize(opt: LevenbergMarquardt, params: gtsam.LevenbergMarquardtParams,
              max_iterations: int) -> tuple[bool, str]:
    """gtsam's ``optimize()`` loop (NonlinearOptimizer::defaultOptimize, same steps and the same
    result) in Python, to know why it stopped: (converged, a key of :data:`STOP_REASONS`).

    gtsam counts an LM ``iterate()`` that finds no step lowering the cost (lambda at its upper
    bound) as no iteration and then stops as if converged (no change in the cost): that is told
    apart here, as ``no_iteration`` when it happens at the first step."""
    error = float(opt.error())
    if not np.isfinite(error):
        return False, "non_finite"
    if error <= params.getErrorTol():
        return True, "converged"
    if max_iterations <= 0:
        return False, "max_iterations"
    while True:
        before = int(opt.iterations())
        opt.iterate()
        new = float(opt.error())
        if int(opt.iterations()) == before:  # LM gave up: no lower cost at lambda's upper bound
            return (False, "no_iteration") if before == 0 else (True, "at_minimum")
        if not np.isfinite(new):
            return False, "non_finite"
        if gtsam.checkConvergence(params.getRelativeErrorTol(), params.getAbsoluteErrorTol(),
                                  params.getErrorTol(), error, new):
            return True, "converged"
        if int(opt.iterations()) >= max_iterations:
            return False, "max_iterations"
        error = new


def _state(values: gtsam.Values, i: int, t: int, use_imu: bool) -> State:
    T = values.atPose3(X(i)).matrix()
    if not use_imu:
        return State(t, T, np.zeros(3), np.zeros(3), np.zeros(3))
    b = values.atConstantBias(B(i))
    return State(
        t,
        T,
        np.asarray(values.atVector(V(i))).reshape(3),
        np.asarray(b.gyroscope()).reshape(3),
        np.asarray(b.accelerometer()).reshape(3),
    )
