"""The run loop of ``tagvio run``: source stream -> frames -> frontend -> estimator -> output files.

In stream order; step 2 (the producer) runs by default in a process of its own, on the other
core (``frontend.matching: process``: the matching process, also in ``tags`` mode where tags are
detected in images), else in a thread (``matching: thread``) or in sequence (``threaded: false``),
handing the same immutable items to this tracking loop:

1. :func:`~tagvio.pipeline.setup.prepare_run` opens and checks the input.
2. :func:`~tagvio.pipeline.measure.measurement_stream` reads the time-ordered records, groups
   them into frames (:class:`~tagvio.pipeline.frames.FrameAssembler`: stereo grouping, IMU
   ordering, camera clock shift) and measures each frame (recorded tag detections, or AprilTag
   detection in the images), yielding IMU samples and one
   :class:`~tagvio.estimator.types.FrameMeasurements` per frame.
3. The estimator takes them in that order.
4. Outputs are written as the run goes (:class:`~tagvio.pipeline.outputs.RunOutputs`): states
   when they leave the window, the newest state per frame, timing per frame; the static
   parameters and ``summary.json`` every ``output.static_every_frames`` frames and at the end.

A stop request (:class:`~tagvio.pipeline.stop.StopRequest`: ``tagvio run`` sets it on SIGINT and
SIGTERM) is checked after every record: the run then stops reading, finishes the window (every
state written), writes the static parameters, the map (visual odometry modes; from the matching
process as it is then) and ``summary.json`` with ``status: "interrupted"``, stops the matching
process, and returns. A :class:`KeyboardInterrupt` (Ctrl-C without a stop request, or a second
signal) does the same and re-raises. Any other exception writes ``status: "failed"`` with the
message and re-raises (a write error as :class:`~tagvio.pipeline.outputs.OutputWriteError`,
naming the file; with a full disk ``summary.json`` is shortened in place, else the error says it
still reads ``running``). Either way the files hold everything finished before it. A run that
read its input to the end but estimated no state ends ``failed``, a full batch that did not
converge ``not_converged``, each with its ``reason`` (:mod:`tagvio.pipeline.outcome`).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from tagvio.errors import TagvioError
from tagvio.estimator.batch import BatchNotInitializedError
from tagvio.estimator.config import EstimatorConfig
from tagvio.estimator.mhe import MovingHorizonEstimator as MovingHorizonEstimatorType
from tagvio.estimator.types import FrameMeasurements, State, StaticParameters, StepResult
from tagvio.geometry.lie import se3_from_pos_quat_xyzw
from tagvio.io.calibration import SensorRig
from tagvio.io.records import ImuData, ImuSample
from tagvio.io.tagmap import TagMap
from tagvio.pipeline.child import StartedChild
from tagvio.pipeline.config import RunConfig
from tagvio.pipeline.frames import FrameAssembler
from tagvio.pipeline.measure import FrameFrontend, MeasuredFrame, measurement_stream, threaded
from tagvio.pipeline.odometry import OdometryTrack, with_odometry
from tagvio.pipeline.outputs import OutputWriteError, RunOutputs, writing
from tagvio.pipeline.progress import ProgressInfo
from tagvio.pipeline.setup import RunSetup, prepare_run
from tagvio.pipeline.stop import StopRequest
from tagvio.pipeline.summary import RunClock, SummaryBuilder
from tagvio.pipeline.tag_filter import TagFilter, filtered
from tagvio.pipeline.vo import VoFrontend, feedback_from, for_mode, vo_estimator
from tagvio.pipeline.vo_sides import (
    ProcessTagsFrontend,
    ProcessVoFrontend,
    make_tags_frontend,
    make_vo_frontend,
)
from tagvio.threads import limit_blas_threads

__all__ = ["Estimator", "EstimatorFactory", "ProgressInfo", "RunResult", "run", "run_setup"]


class Estimator(Protocol):
    """What the run loop needs of an estimator (``MovingHorizonEstimator`` implements it)."""

    def add_imu(self, sample: ImuSample) -> None: ...

    def add_frame(self, frame: FrameMeasurements) -> StepResult: ...

    def finish(self) -> list[State]: ...

    def static_parameters(self) -> StaticParameters: ...

    @property
    def counts(self) -> Mapping[str, int]: ...


EstimatorFactory = Callable[[SensorRig, TagMap | None, EstimatorConfig], Estimator]
BatchSolver = Callable[
    [SensorRig, TagMap | None, ImuData | None, list[FrameMeasurements], EstimatorConfig], Any]


@dataclass(frozen=True)
class RunResult:
    """The outcome of a run: the output folder and the summary written to ``summary.json``."""

    out_dir: Path
    summary: Mapping[str, Any] = field(repr=False)

    @property
    def status(self) -> str:
        return str(self.summary["status"])

    @property
    def real_time_factor(self) -> float | None:
        v = self.summary.get("real_time_factor")
        return None if v is None else float(v)

    @property
    def ate_rmse_m(self) -> float | None:
        ate = self.summary.get("ate")
        if not isinstance(ate, Mapping) or "translation_m" not in ate:
            return None
        return float(ate["translation_m"]["rmse"])


def _default_estimator(rig: SensorRig, tag_map: TagMap | None, config: EstimatorConfig) -> Estimator:
    from tagvio.estimator.mhe import MovingHorizonEstimator

    est: Estimator = MovingHorizonEstimator(rig, tag_map, config)
    return est


def _default_batch(rig: SensorRig, tag_map: TagMap | None, imu: ImuData | None,
                   frames: list[FrameMeasurements], config: EstimatorConfig) -> Any:
    from tagvio.estimator.batch import run_full_batch

    return run_full_batch(rig, tag_map, imu, frames, config)


def run(path: str | Path, out_dir: str | Path, config: RunConfig | None = None, *,
        progress: Callable[[ProgressInfo], None] | None = None,
        estimator_factory: EstimatorFactory | None = None,
        batch_solver: BatchSolver | None = None,
        matching_child: StartedChild | None = None,
        stop: StopRequest | None = None) -> RunResult:
    """Run the estimator on an EuRoC folder or a bag and write the outputs into ``out_dir``.

    ``progress`` is called after every frame; ``estimator_factory``/``batch_solver`` replace the
    moving horizon estimator / full batch (same contract); ``matching_child``: a matching process
    started ahead (:class:`~tagvio.pipeline.child.StartedChild`), which the run takes
    over (and stops if it does not need it); ``stop``: a
    :class:`~tagvio.pipeline.stop.StopRequest` checked after every record (once set, the run
    finishes its outputs and returns with status ``interrupted``). Raises :class:`TagvioError`
    for bad input before anything is written, and for an output it cannot write.
    """
    try:
        setup = prepare_run(path, config if config is not None else RunConfig())
        return run_setup(setup, out_dir, progress=progress, estimator_factory=estimator_factory,
                         batch_solver=batch_solver, matching_child=matching_child, stop=stop)
    finally:
        if matching_child is not None:  # one the run never took (bad input); else a no-op
            matching_child.close()


def run_setup(setup: RunSetup, out_dir: str | Path, *, progress: Callable[[ProgressInfo], None] | None = None,
              estimator_factory: EstimatorFactory | None = None,
              batch_solver: BatchSolver | None = None,
              matching_child: StartedChild | None = None,
              stop: StopRequest | None = None) -> RunResult:
    """Like :func:`run` on an already prepared input."""
    try:
        return _run_setup(setup, out_dir, progress, estimator_factory, batch_solver, matching_child, stop)
    finally:
        if matching_child is not None:  # a child the run never took (it failed first, or needs
            matching_child.close()      # none) stops here; one it took is its frontend's to stop


def _run_setup(setup: RunSetup, out_dir: str | Path, progress: Callable[[ProgressInfo], None] | None,
               estimator_factory: EstimatorFactory | None, batch_solver: BatchSolver | None,
               matching_child: StartedChild | None, stop: StopRequest | None) -> RunResult:
    limit_blas_threads()  # many small matrices: one BLAS thread per process (tagvio.threads)
    cfg = setup.config
    timeshift = {c.name: int(c.timeshift_ns) for c in setup.rig.cameras if c.name in setup.cameras}
    vo = cfg.mode != "tags"
    recorded = [c for c, v in setup.detections.items() if v == "file"]
    # visual odometry needs the images of every camera, also of those whose tags are recorded
    assembler = FrameAssembler(setup.cameras, recorded,
                               tolerance_ns=round(cfg.source.sync_tolerance_ms * 1e6),
                               wait_for_imu=setup.use_imu, timeshift_ns=timeshift,
                               image_clock=setup.image_clock, paired_images=recorded if vo else (),
                               stamp_camera=cfg.source.frame_time_camera)
    if vo and cfg.full_batch:
        raise TagvioError(f"--full-batch runs tags only; mode {cfg.mode!r} needs the moving horizon "
                          "estimator (drop --full-batch or use --mode tags)")
    if vo and setup.config.mode == "vo" and not setup.estimator.init_without_tags:
        from dataclasses import replace as _replace
        setup = _replace(setup, estimator=_replace(setup.estimator, init_without_tags=True))
    # the measuring side (reading, decoding, tags; visual odometry: matching) in this process
    # (threaded or sequential) or in one of its own
    frontend: FrameFrontend = (make_vo_frontend(setup, matching_child) if vo
                               else make_tags_frontend(setup, matching_child))
    span = _expected_span(setup) if progress is not None else (None, None)
    tag_filter = cfg.source.tag_filter()
    summary = SummaryBuilder(setup, Path(out_dir))
    est: Estimator | None = None
    if not cfg.full_batch:  # created before any file is written: a refusal leaves no output
        if isinstance(frontend, VoFrontend) and estimator_factory is None:
            est = vo_estimator(setup.rig, setup.tag_map, setup.estimator, frontend.point_store)
        else:
            est = (estimator_factory or _default_estimator)(setup.rig, setup.tag_map, setup.estimator)
    try:
        if stop is not None and stop.requested:  # stopped while the input was opened: an earlier
            raise KeyboardInterrupt               # run's files in out_dir stay as they are
        inv = cfg.output.invert_trajectory
        outputs = RunOutputs(out_dir, setup.rig, setup.tag_map, setup.cameras, vo=vo,
                             invert_trajectory=None if inv is None else
                             se3_from_pos_quat_xyzw(inv[:3], inv[3:]))
    except BaseException:
        frontend.close()
        raise
    with outputs as out:
        clock = RunClock()
        items: Iterator[ImuSample | MeasuredFrame] | None = None
        try:
            summary.write_progress(out, assembler, frontend, clock)  # status "running" from the start
            items = _items(setup, assembler, frontend, summary.notes, tag_filter)
            if est is None:
                stopped = _run_batch(setup, items, frontend, out, summary, batch_solver or _default_batch,
                                     progress, span, stop)
            else:
                stopped = _run_online(setup, assembler, items, frontend, est, out, summary, progress, span,
                                      clock, stop)
            if stopped and stop is not None:
                stop.begin_finishing()
            _finish(setup, items, frontend, est, out, summary, stopped)
        except BaseException as exc:
            interrupted = isinstance(exc, KeyboardInterrupt)
            if stop is not None:
                stop.begin_finishing()  # a further signal must not break the files being written
            if interrupted:  # forced (a second signal): finish what can be, as after a stop
                _finish(setup, items, frontend, est, out, summary, True, after_error=True)
            else:
                # the estimator may be inconsistent: only what already left the window is kept
                _guard(summary, "failure", lambda: _close(items, frontend))
                if est is not None:
                    _guard(summary, "failure", lambda: _collect(summary, est))
            error = None if interrupted else _error_text(exc)
            status = "interrupted" if interrupted else "failed"
            reason = _stop_reason(stop) if interrupted else error
            summary.notes.extend(tag_filter.notes())
            try:
                summary.finalize(out, assembler, frontend, clock, status=status, error=error, reason=reason)
            except OutputWriteError:  # e.g. the disk is full: a short summary in place, if it can
                out.write_summary_fallback(status, reason)
            if isinstance(exc, OutputWriteError) and not out.summary_written:
                raise OutputWriteError(f"{exc}; summary.json could not be updated either (it still "
                                       "says running)") from exc
            raise
        summary.notes.extend(tag_filter.notes())
        try:
            final = summary.finalize(out, assembler, frontend, clock,
                                     status="interrupted" if stopped else "complete",
                                     reason=_stop_reason(stop) if stopped else None)
        except OutputWriteError as exc:
            if not out.write_summary_fallback("failed", str(exc)):
                raise OutputWriteError(f"{exc}; summary.json could not be updated either (it still "
                                       "says running)") from exc
            raise
    return RunResult(Path(out_dir), final)


def _stop_reason(stop: StopRequest | None) -> str:
    if stop is None or not stop.requested:
        return "interrupted (KeyboardInterrupt)"
    return f"{stop.reason}" + ("; again, so stopped at once" if stop.forced else "")


def _error_text(exc: BaseException) -> str:
    """The summary's text of a run stopped by ``exc``: the message of a tagvio error (it names
    the file and what to do), else the type and the message."""
    return str(exc) if isinstance(exc, TagvioError) else f"{type(exc).__name__}: {exc}"


def _guard(summary: SummaryBuilder, when: str, step: Callable[[], object]) -> None:
    """Run one finishing step; a failure becomes a note (the files written so far stay valid)."""
    try:
        step()
    except Exception as exc:
        summary.notes.append(f"after the {when}: {type(exc).__name__}: {exc}")


def _close(items: Iterator[Any] | None, frontend: FrameFrontend) -> None:
    """Stop the measurement stream (a producer thread is joined) and the frontend (its process)."""
    close = getattr(items, "close", None)
    if close is not None:
        close()
    frontend.close()


def _finish(setup: RunSetup, items: Iterator[Any] | None, frontend: FrameFrontend, est: Estimator | None,
            out: RunOutputs, summary: SummaryBuilder, stopped: bool, after_error: bool = False) -> None:
    """After the stream's end, or a stop: the window's states, the static parameters, the map
    (visual odometry modes) and the frontend's counts; then the frontend is stopped. After a
    stop, the map comes from the matching process as it is then (a thread of this process is
    stopped first, so that nothing writes the map while it is saved)."""
    when = "interruption" if stopped else "end"
    in_process = not isinstance(frontend, ProcessVoFrontend)
    if stopped and in_process:
        _guard(summary, when, lambda: _close(items, frontend))
    if est is not None:
        if after_error:
            _guard(summary, when, lambda: summary.finish_window(est.finish(), out))
            _guard(summary, when, lambda: _collect(summary, est))
        else:
            summary.finish_window(est.finish(), out)
            _collect(summary, est)
        if stopped:
            _guard(summary, when, lambda: _collect_vo(summary, frontend, out))
        else:
            _collect_vo(summary, frontend, out)
    if after_error:
        _guard(summary, when, lambda: _close(items, frontend))
    else:
        _close(items, frontend)


def _items(setup: RunSetup, assembler: FrameAssembler, frontend: FrameFrontend,
           notes: list[str], tag_filter: TagFilter) -> Iterator[ImuSample | MeasuredFrame]:
    """The measurement stream, in a thread of its own where there are images to detect tags in;
    the frames with their odometry poses (``source.topics.odometry``; a note on those without) and
    the source's rules on tag detections applied (``source.ignore_tags`` and the like)."""
    odometry = OdometryTrack(setup.odometry) if setup.odometry is not None else None
    if isinstance(frontend, (VoFrontend, ProcessTagsFrontend)):  # matching thread or process, in sequence
        items = frontend.items(setup, assembler)
    else:
        items = measurement_stream(setup, assembler, frontend)
        if setup.config.frontend.threaded and "images" in setup.detections.values():
            items = threaded(items)
    if tag_filter.active:
        items = filtered(items, tag_filter)
    return with_odometry(items, odometry, notes)


def _pose_covariance(est: Any) -> Any:
    """The newest state's pose covariance (6, 6) [rotation, translation] in gtsam's local
    coordinates (right perturbation), or None if the estimator cannot give it now."""
    try:
        C = np.asarray(est.covariance_newest(), dtype=np.float64)[:6, :6]
    except Exception:  # a singular system, not initialized: no covariance for this state
        return None
    return C if np.all(np.isfinite(C)) else None


def _collect(summary: SummaryBuilder, est: Estimator) -> None:
    summary.static = est.static_parameters()
    summary.estimator_counts = dict(est.counts)
    summary.reprojection_rms_px = _finite_or_none(getattr(est, "reprojection_rms_px", None))


def _collect_vo(summary: SummaryBuilder, frontend: FrameFrontend, out: RunOutputs) -> None:
    """``map.ply`` and the map / visual frontend counts of the summary (VO modes)."""
    if not isinstance(frontend, VoFrontend):
        return
    from tagvio.mapping.ply import write_map_ply

    snapshot, summary.vo = frontend.map_summary()
    with writing(out.out_dir / "map.ply"):
        write_map_ply(out.out_dir / "map.ply", snapshot)


def _finite_or_none(x: Any) -> float | None:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if np.isfinite(v) else None


def _expected_span(setup: RunSetup) -> tuple[int | None, int | None]:
    try:
        imu = setup.source.imu() if setup.use_imu else None
    except TagvioError:
        imu = None
    if imu is not None and len(imu):
        return int(imu.t_ns[0]), int(imu.t_ns[-1])
    return None, None


def _run_online(setup: RunSetup, assembler: FrameAssembler, items: Iterator[ImuSample | MeasuredFrame],
                frontend: FrameFrontend, est: Estimator, out: RunOutputs, summary: SummaryBuilder,
                progress: Callable[[ProgressInfo], None] | None, span: tuple[int | None, int | None],
                clock: RunClock, stop: StopRequest | None) -> bool:
    """The online run over ``items``; True if it stopped early on ``stop``."""
    every = setup.config.output.static_every_frames
    want_cov = setup.config.output.covariance and hasattr(est, "covariance_newest")

    for item in items:
        if stop is not None and stop.requested:
            return True
        if isinstance(item, ImuSample):
            if setup.use_imu:
                est.add_imu(item)
                summary.imu_samples += 1
            continue
        fm, frontend_ms = item.measurements, item.frontend_ms
        timing_fe: dict[str, float] = {}
        if isinstance(frontend, VoFrontend):
            fm = for_mode(setup.config.mode, fm, bool(getattr(est, "initialized", True)))
            matching = sum(float(r.timing_ms.get("total_ms", 0.0)) for r in item.measurements.points.values())
            timing_fe = {"frontend_matching": matching, "frontend_tags": max(frontend_ms - matching, 0.0)}
        result = est.add_frame(fm)
        if isinstance(frontend, VoFrontend) and isinstance(est, MovingHorizonEstimatorType):
            frontend.post_feedback(feedback_from(est))
        summary.step(fm, result, frontend_ms)
        summary.add_smoothed(out.add_states(result.marginalized))
        if result.state is not None and out.add_online(result.state):
            cov = _pose_covariance(est) if want_cov else None
            if cov is not None:
                out.add_online_covariance(result.state.t_ns, cov)
            summary.add_online(result.state, cov)
        out.add_timing(summary.frames - 1, fm.t_ns, frontend_ms, {**result.timing_ms, **timing_fe},
                       result.status)
        if summary.frames % every == 0:
            summary.static = est.static_parameters()
            summary.estimator_counts = dict(est.counts)
            summary.write_progress(out, assembler, frontend, clock)
        if progress is not None:
            progress(ProgressInfo(summary.frames, fm.t_ns, span[0], span[1], out.n_states, result.status))
    return stop is not None and stop.requested


def _run_batch(setup: RunSetup, items: Iterator[ImuSample | MeasuredFrame], frontend: FrameFrontend,
               out: RunOutputs, summary: SummaryBuilder, solver: BatchSolver,
               progress: Callable[[ProgressInfo], None] | None, span: tuple[int | None, int | None],
               stop: StopRequest | None) -> bool:
    """Collect every frame, then solve them all at once; True if stopped early on ``stop`` (then
    nothing is solved: the states of a full batch exist only once it is solved)."""
    frames: list[FrameMeasurements] = []
    t_imu: list[int] = []
    gyro: list[Any] = []
    accel: list[Any] = []

    for item in items:
        if stop is not None and stop.requested:
            summary.notes.append(f"the full batch was not solved: stopped while collecting frames "
                                 f"({len(frames)} collected)")
            return True
        if isinstance(item, ImuSample):
            summary.imu_samples += 1
            t_imu.append(int(item.t_ns))
            gyro.append(item.gyro)
            accel.append(item.accel)
            continue
        fm = item.measurements
        frames.append(fm)
        summary.frontend_only(fm, item.frontend_ms)
        out.add_timing(len(frames) - 1, fm.t_ns, item.frontend_ms, {}, "collected")
        if progress is not None:
            progress(ProgressInfo(len(frames), fm.t_ns, span[0], span[1], 0, "collecting frames"))
    imu: ImuData | None = None
    if setup.use_imu:
        imu = ImuData(np.asarray(t_imu, dtype=np.int64), np.asarray(gyro, dtype=np.float64).reshape(-1, 3),
                      np.asarray(accel, dtype=np.float64).reshape(-1, 3))
    t0 = time.perf_counter()
    try:
        result = solver(setup.rig, setup.tag_map, imu, frames, setup.estimator)
    except BatchNotInitializedError as exc:  # no state: the summary's reason says why (outcome.py)
        summary.batch_ms = (time.perf_counter() - t0) * 1e3
        summary.estimator_counts = dict(exc.counts)
        summary.last_status = "the estimator the full batch starts from never initialized"
        return False
    summary.batch_ms = (time.perf_counter() - t0) * 1e3
    states = list(result.states)
    summary.add_smoothed(out.add_states(states))
    summary.static = result.static
    summary.estimator_counts = dict(getattr(result, "counts", {}) or {})
    summary.reprojection_rms_px = _finite_or_none(getattr(result, "reprojection_rms_px", None))
    info = {k: getattr(result, k) for k in ("iterations", "initial_error", "final_error", "converged",
                                            "stop_reason", "stage1_iterations", "stage1_final_error",
                                            "stage1_reprojection_rms_px", "stage1_converged",
                                            "stage1_stop_reason") if hasattr(result, k)}
    timing_s = getattr(result, "timing_s", None)
    if isinstance(timing_s, Mapping):
        info["timing_s"] = {str(k): float(v) for k, v in timing_s.items()}
    summary.batch_info = info or None
    return False
