"""Visual odometry in the run: the matching side (tags + features per frame) and the tracking side
(the estimator with map point factors), and the messages between them.

- :class:`VisualMeasurer` is the matching thread's work: per frame, the tag detections (given or
  detected) and one :class:`~tagvio.frontend.visual.VisualFrontend` per camera, seeded with the
  pose predicted from the IMU (:class:`ImuPredictor`, from the newest refined state it knows).
  Its output is a frozen :class:`~tagvio.estimator.types.FrameMeasurements` with ``points``.
- :class:`PoseFeedback` is the tracking thread's answer after each update: the window's refined
  states (immutable), which the matching side applies with ``VisualFrontend.update_poses`` (the
  keyframe poses used for triangulation) and uses for the next prediction.
- :func:`vo_estimator` builds a :class:`~tagvio.estimator.mhe.MovingHorizonEstimator` with the
  :class:`~tagvio.estimator.landmarks.MapPointModel` on the shared :class:`~tagvio.mapping.map.Map`.

Modes: ``tags`` (no visual frontend), ``tags+vo`` (both), ``vo`` (tags only until the estimator
is initialized; with ``init_without_tags`` not even then).
"""

from __future__ import annotations

import queue
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from tagvio.errors import ConfigError
from tagvio.estimator.config import EstimatorConfig
from tagvio.estimator.imu import ImuBuffer, predict, preintegration_params
from tagvio.estimator.landmarks import MapPointModel, PointStore
from tagvio.estimator.mhe import MovingHorizonEstimator
from tagvio.estimator.types import FrameMeasurements, State, StepResult
from tagvio.frontend.messages import FrontendResult
from tagvio.frontend.stereo_tracks import StereoLookup
from tagvio.frontend.tag_roi import MapTagProjector
from tagvio.frontend.tags import TagDetector
from tagvio.frontend.visual import VisualConfig, VisualFrontend
from tagvio.geometry.lie import se3_inv
from tagvio.io.calibration import SensorRig
from tagvio.io.records import ImuSample, TagDetectionsMessage
from tagvio.io.tagmap import TagMap
from tagvio.mapping.map import Map, MapSnapshot
from tagvio.pipeline.frames import FrameAssembler, PendingFrame
from tagvio.pipeline.measure import FrameFrontend, MeasuredFrame, decode_frame, measurement_stream
from tagvio.pipeline.measure import threaded as run_threaded
from tagvio.pipeline.setup import RunSetup

__all__ = [
    "VO_MODES",
    "CameraFrame",
    "DrivenFrame",
    "ImuPredictor",
    "PoseFeedback",
    "VisualMeasurer",
    "VoFrameFrontend",
    "VoFrontend",
    "drive",
    "feedback_from",
    "for_mode",
    "match_items",
    "track",
    "vo_estimator",
]

VO_MODES = ("tags", "tags+vo", "vo")

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class PoseFeedback:
    """Tracking -> matching: the window's states after an update and the gravity vector (w)."""

    states: tuple[State, ...]
    gravity_w: FloatArray


def feedback_from(est: MovingHorizonEstimator) -> PoseFeedback | None:
    """The feedback message of the estimator's current window (None before initialization)."""
    if not est.initialized:
        return None
    g = est.gravity_w() if est.use_imu else np.zeros(3)
    return PoseFeedback(tuple(est.window_states()), np.array(g, dtype=np.float64))


class ImuPredictor:
    """IMU propagation of the newest known state to a frame time (the matching side's prediction).

    Keeps its own IMU samples (it sees the stream before the estimator does)."""

    def __init__(self, rig: SensorRig, integration_sigma: float = 1e-4) -> None:
        self._params = preintegration_params(rig.imu, integration_sigma) if rig.imu is not None else None
        self._imu = ImuBuffer()
        self._state: State | None = None
        self._g = np.zeros(3)

    def add_imu(self, sample: ImuSample) -> None:
        self._imu.add(sample)

    def update(self, fb: PoseFeedback) -> None:
        if fb.states:
            self._state = fb.states[-1]
            self._g = fb.gravity_w
            self._imu.drop_before(self._state.t_ns - 1)

    def predict(self, t_ns: int) -> FloatArray | None:
        """``T_w_b`` at ``t_ns`` or None (no state yet, no IMU, no samples up to ``t_ns``)."""
        s = self._state
        if s is None or self._params is None:
            return None
        if t_ns <= s.t_ns:
            return s.T_w_b
        last = self._imu.t_last_ns
        if last is None or last < t_ns:
            return None
        iv = self._imu.interval(s.t_ns, t_ns)
        if iv is None:
            return None
        import gtsam

        pim = iv.integrate(self._params, gtsam.imuBias.ConstantBias(s.b_accel, s.b_gyro))
        T, _ = predict(s.T_w_b, s.v_w_b, pim, self._g)
        return T


class VisualMeasurer:
    """The visual frontends of a run (one per camera, all writing into one :class:`Map`).

    Not thread-safe: one thread (the matching thread) calls every method; the tracking thread
    only reads the map (which locks itself) and sends :class:`PoseFeedback` messages."""

    def __init__(
        self,
        rig: SensorRig,
        cameras: Sequence[str],
        map_: Map,
        config: VisualConfig | None = None,
        integration_sigma: float = 1e-4,
    ) -> None:
        self.map = map_
        self.frontends: dict[str, VisualFrontend] = {}
        self._T_b_c: dict[str, FloatArray] = {}
        for cal in rig.cameras:
            if cal.name in cameras:
                self.frontends[cal.name] = VisualFrontend(cal.camera, cal.name, map_, config)
                self._T_b_c[cal.name] = np.asarray(cal.T_b_c, dtype=np.float64)
        self.predictor = ImuPredictor(rig, integration_sigma)
        #: the first camera's tracks looked up in the other cameras (frontend/stereo_tracks.py)
        self.stereo = StereoLookup(self._T_b_c, (config or VisualConfig()).stereo)
        self.status_counts: dict[str, int] = {}
        self._feedback: queue.SimpleQueue[PoseFeedback] = queue.SimpleQueue()
        #: called at the start of every :meth:`measure`, before the feedback is applied (the
        #: matching process waits there for the tracking side's feedback of an earlier frame)
        self.before_measure: Callable[[], None] | None = None
        #: whether the latest feedback came from an initialized estimator
        self.estimator_initialized = False
        self._predicted: tuple[int, FloatArray | None] | None = None  # made ahead of measure()

    def post_feedback(self, fb: PoseFeedback | None) -> None:
        """Thread-safe: queue refined states for the next :meth:`measure` (any thread); None:
        the estimator is not (or no longer) initialized."""
        self.estimator_initialized = fb is not None
        if fb is not None:
            self._feedback.put(fb)

    def _drain(self) -> None:
        last: PoseFeedback | None = None
        while True:
            try:
                last = self._feedback.get_nowait()
            except queue.Empty:
                break
        if last is not None:  # the newest window holds every refined pose the frontend needs
            self.feedback(last)

    def add_imu(self, sample: ImuSample) -> None:
        self.predictor.add_imu(sample)

    def feedback(self, fb: PoseFeedback) -> None:
        """Refined poses from the tracking side: keyframe poses and the next prediction's start."""
        self.predictor.update(fb)
        for name, fe in self.frontends.items():
            Tbc = self._T_b_c[name]
            fe.update_poses({s.t_ns: s.T_w_b @ Tbc for s in fb.states})

    def predict(self, t_ns: int) -> FloatArray | None:
        """The body pose ``T_w_b`` predicted at the frame ``t_ns`` (None before the estimator's
        first feedback): ``before_measure`` (the feedback due), the feedback applied, the IMU
        propagation. Made once per frame: :meth:`measure` of that frame uses it (a caller may
        ask first, e.g. to predict where the map's tags appear)."""
        t = int(t_ns)
        if self._predicted is not None and self._predicted[0] == t:
            return self._predicted[1]
        if self.before_measure is not None:
            self.before_measure()
        self._drain()
        self._predicted = (t, self.predictor.predict(t))
        return self._predicted[1]

    def expected_tags(
        self, t_ns: int, projector: MapTagProjector, cameras: Iterable[str]
    ) -> dict[str, dict[tuple[str, int], FloatArray]]:
        """The map's tags predicted in view of each of ``cameras`` at the frame ``t_ns`` (the
        pose of :meth:`predict`; none before the estimator's first feedback): where the tag
        detector searches (``TagDetector.detect(..., expected=)``)."""
        T_w_b = self.predict(t_ns)
        if T_w_b is None:
            return {}
        return {c: projector.expected(self.frontends[c].camera, T_w_b @ self._T_b_c[c])
                for c in cameras if c in self.frontends}

    def measure(
        self,
        t_ns: int,
        images: Mapping[str, NDArray[np.uint8]],
        tags: Mapping[str, TagDetectionsMessage],
    ) -> tuple[dict[str, FrontendResult], dict[str, float]]:
        """The frontend results of one frame's images and the stage times (ms, summed over
        cameras: ``klt``, ``extract``, ... as the frontend names them, and ``matching`` in all)."""
        T_w_b = self.predict(t_ns)
        self._predicted = None
        t0 = time.perf_counter()
        out: dict[str, FrontendResult] = {}
        timing: dict[str, float] = {}
        st = self.stereo
        for cam in sorted(images):
            fe = self.frontends.get(cam)
            if fe is None:
                continue
            T_w_c = None if T_w_b is None else T_w_b @ self._T_b_c[cam]
            found = None
            a = st.first
            if a is not None and cam in st.pairs and a in out:  # the first camera's tracks in cam
                ts = time.perf_counter()
                found = st.find(images[a], images[cam], out[a], fe.camera, cam, self._depths(out[a], T_w_b))
                timing["stereo_ms"] = 1e3 * (time.perf_counter() - ts)
            res = fe.process(images[cam], int(t_ns), T_w_c=T_w_c, tags=tags.get(cam, ()),
                             occupied=None if found is None else found.uv_b[found.ok])
            if found is not None and a is not None:
                n_own = len(res)
                res = st.merge(res, out[a], found)
                if len(res) > n_own:
                    self.map.add_observations(res.point_ids[n_own:], int(t_ns), cam, res.uv[n_own:])
            out[cam] = res
            self.status_counts[res.status] = self.status_counts.get(res.status, 0) + 1
            for k, v in res.timing_ms.items():
                timing[k] = timing.get(k, 0.0) + float(v)
        timing["matching"] = 1e3 * (time.perf_counter() - t0)
        return out, timing

    def _depths(self, res: FrontendResult, T_w_b: FloatArray | None) -> FloatArray | None:
        """The depths (N,) in the first camera of its points with a position under the predicted
        pose ``T_w_b`` (NaN for the others; None without a pose): the stereo lookup's seeds."""
        if T_w_b is None or not np.any(res.has_position):
            return None
        p, has = self.map.positions(res.point_ids)
        T_c_w = se3_inv(T_w_b @ self._T_b_c[res.camera])
        return np.where(has & res.has_position, p @ T_c_w[2, :3] + T_c_w[2, 3], np.nan)

    def totals(self) -> dict[str, int]:
        """Every frontend count summed over the cameras (``status_<status>`` included) and the
        stereo lookup's counts (``stereo_found``, ...)."""
        tot: dict[str, int] = dict(self.stereo.totals)
        for fe in self.frontends.values():
            for k, v in fe.totals.items():
                tot[k] = tot.get(k, 0) + int(v)
        return tot


def vo_estimator(
    rig: SensorRig, tag_map: TagMap | None, config: EstimatorConfig, map_: PointStore
) -> MovingHorizonEstimator:
    """A moving horizon estimator with map point reprojection factors on ``map_`` (the
    :class:`~tagvio.mapping.map.Map`, or the :class:`~tagvio.pipeline.map_mirror.MapMirror` of a
    map in the matching process). Its keyframe interval is ``vo_keyframe_interval_s`` (map points
    make a keyframe window costly: docs/estimator.md)."""
    config = replace(config, keyframe_interval_s=config.vo_keyframe_interval_s)
    est = MovingHorizonEstimator(rig, tag_map, config)
    est.add_model(MapPointModel(map_, config))
    return est


def for_mode(mode: str, fm: FrameMeasurements, initialized: bool) -> FrameMeasurements:
    """The measurements the estimator gets in ``mode``: ``tags`` drops map points, ``vo`` drops
    the tags once the estimator is initialized."""
    if mode not in VO_MODES:
        raise ConfigError(f"mode {mode!r} is not one of {', '.join(VO_MODES)}")
    if mode == "tags" and fm.points:
        return replace(fm, points={})
    if mode == "vo" and initialized and fm.tags:
        return replace(fm, tags={})
    return fm


class VoFrontend(FrameFrontend):
    """What the run loop needs of a visual odometry frame frontend, in this process
    (:class:`VoFrameFrontend`) or in a process of its own
    (:class:`~tagvio.pipeline.vo_process.ProcessVoFrontend`)."""

    needs_images = True
    #: the map as the estimator's :class:`~tagvio.estimator.landmarks.MapPointModel` sees it
    point_store: PointStore

    def items(self, setup: RunSetup, assembler: FrameAssembler) -> Iterator[ImuSample | MeasuredFrame]:
        """The measurement stream of the run (IMU samples and measured frames, in order)."""
        raise NotImplementedError

    def post_feedback(self, fb: PoseFeedback | None) -> None:
        """The tracking side's refined states after a frame (any thread)."""
        raise NotImplementedError

    def map_summary(self) -> tuple[MapSnapshot, dict[str, Any]]:
        """At the end of the run: the map (for ``map.ply``) and the summary's ``map`` and
        ``visual_frontend`` sections."""
        raise NotImplementedError


def vo_summary(m: Map, measurer: VisualMeasurer) -> dict[str, Any]:
    """The summary's ``map`` / ``visual_frontend`` sections of a map and its frontends."""
    return {
        "map": {"points": len(m), "by_state": dict(m.state_counts()),
                "removed_by_reason": dict(m.removal_counts)},
        "visual_frontend": {"frame_status": dict(measurer.status_counts), "counts": measurer.totals()},
    }


class VoFrameFrontend(VoFrontend):
    """The run's frame frontend with visual odometry, in this process: tag measurements as
    :class:`~tagvio.pipeline.measure.FrameFrontend` makes them (recorded or detected), plus the
    visual frontend on every decoded image. Feedback from the tracking side arrives through
    :meth:`post_feedback` (thread-safe, any thread) and is applied before the next frame."""

    def __init__(self, setup: RunSetup, map_: Map, config: VisualConfig | None = None) -> None:
        super().__init__(setup)
        self.point_store = map_
        self.visual = VisualMeasurer(setup.rig, setup.cameras, map_,
                                     config if config is not None else setup.config.frontend.visual,
                                     setup.estimator.integration_sigma)
        self.last_timing: dict[str, float] = {}
        self.tag_ms = 0.0
        self._vo_only = setup.config.mode == "vo"
        # the map's tags predicted in view from the matching side's pose (the estimator's world is
        # the tag map's frame when there is one): searched where they should appear
        self._projector = _projector(setup.tag_map)

    def items(self, setup: RunSetup, assembler: FrameAssembler) -> Iterator[ImuSample | MeasuredFrame]:
        """In the matching thread (``frontend.threaded``) or in sequence (deterministic)."""
        stream = measurement_stream(setup, assembler, self)
        return run_threaded(stream, name="tagvio-matching") if setup.config.frontend.threaded else stream

    def post_feedback(self, fb: PoseFeedback | None) -> None:
        self.visual.post_feedback(fb)

    def map_summary(self) -> tuple[MapSnapshot, dict[str, Any]]:
        return self.visual.map.snapshot(), vo_summary(self.visual.map, self.visual)

    def add_imu(self, sample: ImuSample) -> None:
        self.visual.add_imu(sample)

    def measure(self, frame: PendingFrame) -> tuple[FrameMeasurements, float]:
        t0 = time.perf_counter()
        tags, images = decode_frame(frame, self.counts, self.errors)
        self.resolve_families(tags)
        # ``vo`` uses tags only to start: once the estimator runs they are not searched for
        # (AprilTag's whole-image search was most of the frontend's time on tag-free data)
        search = not (self._vo_only and self.visual.estimator_initialized)
        expected: dict[str, dict[tuple[str, int], FloatArray]] = {}
        wait = 0.0
        detect = [c for c in images if c in self.detect_cameras]
        if search and self._projector is not None and detect:
            tw = time.perf_counter()  # (the matching process waits in predict() for its feedback)
            expected = self.visual.expected_tags(frame.t_ns, self._projector, detect)
            wait = time.perf_counter() - tw
        for cam, image in images.items():
            if cam not in self.detect_cameras:  # its tags are recorded (the frame's record)
                continue
            if search:
                tags[cam] = self._detector.detect(image, frame.t_ns, cam, expected.get(cam))
            else:
                tags[cam] = TagDetectionsMessage(int(frame.t_ns), cam, ())
                self.counts["vo_tags_not_searched"] = self.counts.get("vo_tags_not_searched", 0) + 1
        t1 = time.perf_counter()
        points, timing = self.visual.measure(frame.t_ns, images, tags)
        self.tag_ms = 1e3 * (t1 - t0 - wait)
        timing["tags"] = self.tag_ms
        self.last_timing = timing
        return FrameMeasurements(frame.t_ns, tags, points), (time.perf_counter() - t0) * 1e3


@dataclass(frozen=True)
class CameraFrame:
    """One frame for :func:`drive`: images (grayscale uint8) and tag detections by camera."""

    t_ns: int
    images: Mapping[str, NDArray[np.uint8]]
    tags: Mapping[str, TagDetectionsMessage]


@dataclass(frozen=True)
class DrivenFrame:
    """What :func:`drive` yields per frame: the measurements, the step result and the matching
    side's time (ms)."""

    measurements: FrameMeasurements
    result: StepResult
    matching_ms: float


def _projector(tag_map: TagMap | None) -> MapTagProjector | None:
    """The projector of a tag map's tags (None without tags)."""
    return MapTagProjector(tag_map) if tag_map is not None and len(tag_map) else None


def match_items(
    items: Iterable[ImuSample | CameraFrame],
    measurer: VisualMeasurer | None,
    mode: str,
    detector: TagDetector | None = None,
    tag_map: TagMap | None = None,
) -> Iterator[ImuSample | MeasuredFrame]:
    """The matching side of :func:`drive`: IMU samples as they come (after the measurer's
    predictor has them) and each frame measured (tags detected if ``detector``, around the
    ``tag_map``'s tags predicted in view where the measurer has a pose; visual frontend unless
    ``mode`` is ``tags``)."""
    projector = _projector(tag_map) if measurer is not None and mode != "tags" else None
    for item in items:
        if isinstance(item, ImuSample):
            if measurer is not None:
                measurer.add_imu(item)
            yield item
            continue
        t0 = time.perf_counter()
        tags = dict(item.tags)
        if detector is not None:
            exp = (measurer.expected_tags(item.t_ns, projector, item.images)
                   if projector is not None and measurer is not None else {})
            tags = {c: detector.detect(img, item.t_ns, c, expected=exp.get(c))
                    for c, img in item.images.items()}
        points: dict[str, FrontendResult] = {}
        if measurer is not None and mode != "tags":
            points, _ = measurer.measure(item.t_ns, item.images, tags)
        fm = FrameMeasurements(item.t_ns, tags, points)
        yield MeasuredFrame(fm, 1e3 * (time.perf_counter() - t0))


def drive(
    items: Iterable[ImuSample | CameraFrame],
    est: MovingHorizonEstimator,
    measurer: VisualMeasurer | None,
    mode: str = "tags+vo",
    threaded: bool = False,
    queue_size: int = 16,
    detector: TagDetector | None = None,
    tag_map: TagMap | None = None,
) -> Iterator[DrivenFrame]:
    """Run frames through matching (``measurer``) and tracking (``est``) in memory.

    ``threaded=False``: the deterministic mode: each frame is matched, then tracked, then the
    refined poses are fed back before the next frame; identical results run after run.
    ``threaded=True``: matching runs in its own thread, ahead of tracking by at most
    ``queue_size`` items (bounded queue of immutable messages); feedback arrives when it does.
    ``detector``: tags are detected in the images on the matching side (replacing ``tags``),
    around the ``tag_map``'s tags predicted in view (:func:`match_items`).
    """
    if mode not in VO_MODES:
        raise ConfigError(f"mode {mode!r} is not one of {', '.join(VO_MODES)}")
    matching = match_items(items, measurer, mode, detector, tag_map)
    stream = run_threaded(matching, maxsize=queue_size, name="tagvio-matching") if threaded else matching
    post = measurer.post_feedback if measurer is not None and mode != "tags" else None
    yield from track(stream, est, mode, post)


def track(
    stream: Iterable[ImuSample | MeasuredFrame],
    est: MovingHorizonEstimator,
    mode: str,
    post_feedback: Callable[[PoseFeedback | None], None] | None,
) -> Iterator[DrivenFrame]:
    """The tracking side of :func:`drive`: IMU samples and frames into the estimator; after each
    frame the window's states go to ``post_feedback`` (the matching side)."""
    for got in stream:
        if isinstance(got, ImuSample):
            est.add_imu(got)
            continue
        fm = for_mode(mode, got.measurements, est.initialized)
        res = est.add_frame(fm)
        if post_feedback is not None:
            post_feedback(feedback_from(est))
        yield DrivenFrame(fm, res, got.frontend_ms)
