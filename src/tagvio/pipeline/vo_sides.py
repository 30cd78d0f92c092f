"""The matching sides the matching process can run, and the run's frontends that use it.

- :class:`DriveSpec` (with a picklable item source such as :class:`ArrayFrames`): the in-memory
  driver's matching side (``drive_process``): items read in the child, tags detected there, one
  :class:`~tagvio.pipeline.vo.VisualMeasurer`.
- :class:`RunSpec`: ``tagvio run``'s measurement stream (source, frame assembly, decoding, tag
  detection, visual frontends) on the pickled setup and assembler.
- :class:`ProcessVoFrontend`: the run's visual odometry frontend with that stream in a
  :class:`~tagvio.pipeline.vo_process.MatchingProcess` (``frontend.matching: process``);
  :func:`make_vo_frontend` chooses it or the in-process :class:`~tagvio.pipeline.vo.VoFrameFrontend`.
- :class:`ProcessTagsFrontend`: ``tags`` mode's stream (reading, decoding, tag detection;
  ``RunSpec(visual=False)``) in the process, with no feedback; :func:`make_tags_frontend` chooses
  it or the in-process :class:`~tagvio.pipeline.measure.FrameFrontend`.
"""

from __future__ import annotations

import pickle
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from tagvio.errors import ConfigError, TagvioError
from tagvio.estimator.types import FrameMeasurements
from tagvio.frontend.visual import VisualConfig
from tagvio.io.calibration import SensorRig
from tagvio.io.records import ImuSample
from tagvio.io.tagmap import TagMap
from tagvio.mapping.map import Map, MapSnapshot
from tagvio.pipeline.child import StartedChild
from tagvio.pipeline.frames import FrameAssembler
from tagvio.pipeline.map_mirror import MapMirror
from tagvio.pipeline.matching_child import MatchingFinal, Side
from tagvio.pipeline.measure import FrameFrontend, MeasuredFrame, measurement_stream
from tagvio.pipeline.setup import RunSetup
from tagvio.pipeline.vo import (
    CameraFrame,
    PoseFeedback,
    VisualMeasurer,
    VoFrameFrontend,
    VoFrontend,
    match_items,
    vo_summary,
)
from tagvio.pipeline.vo_process import MatchingProcess

__all__ = [
    "ArrayFrames",
    "DriveSpec",
    "ProcessTagsFrontend",
    "ProcessVoFrontend",
    "RunSpec",
    "make_tags_frontend",
    "make_vo_frontend",
]

ItemSource = Callable[[], Iterable[ImuSample | CameraFrame]]

_KEEP_RETIRED = 1_000_000  # DriveSpec(keep_points=True): the removed points kept for statistics


@dataclass(frozen=True)
class ArrayFrames:
    """A picklable item source for :func:`drive_process`: one camera's grayscale frames in an
    ``.npy`` file (N, H, W) uint8 (memory-mapped where it is read), their times, and the IMU.
    Yields, per frame, the IMU samples up to its time, then the frame (no recorded tags)."""

    images_path: str
    t_ns: NDArray[np.int64]
    imu_t_ns: NDArray[np.int64]
    gyro: NDArray[np.float64]
    accel: NDArray[np.float64]
    camera: str = "cam0"

    def __call__(self) -> Iterator[ImuSample | CameraFrame]:
        images = np.load(self.images_path, mmap_mode="r")
        if images.ndim != 3 or images.shape[0] != len(self.t_ns):
            raise TagvioError(f"{self.images_path}: expected {len(self.t_ns)} images (N, H, W), "
                              f"got shape {images.shape}")
        j = 0
        for k, t in enumerate(self.t_ns.tolist()):
            while j < len(self.imu_t_ns) and self.imu_t_ns[j] <= t:
                yield ImuSample(int(self.imu_t_ns[j]), self.gyro[j], self.accel[j])
                j += 1
            yield CameraFrame(int(t), {self.camera: np.asarray(images[k])}, {})


@dataclass(frozen=True)
class DriveSpec:
    """What the child of :func:`drive_process` builds: ``source()`` gives the items (read in the
    child), one :class:`VisualMeasurer` on ``cameras`` (none in ``tags`` mode) and, if
    ``detector`` (a picklable factory such as ``functools.partial(TagDetector,
    families=("tag36h11",))``), tags detected in the child (around ``tag_map``'s tags predicted in view,
    :func:`~tagvio.pipeline.vo.match_items`)."""

    source: ItemSource
    rig: SensorRig
    cameras: tuple[str, ...]
    mode: str = "tags+vo"
    frontend: VisualConfig | None = None
    detector: Callable[[], Any] | None = None
    integration_sigma: float = 1e-4
    # send every live and removed map point at the end (statistics: the child then keeps every
    # removed point's snapshot, ~10-20 KB each, for the whole run)
    keep_points: bool = False
    tag_map: TagMap | None = None

    def build(self) -> Side:
        return _DriveSide(self)


class _DriveSide:
    def __init__(self, spec: DriveSpec) -> None:
        self.spec = spec
        self.map = Map(max_retired=_KEEP_RETIRED if spec.keep_points else 0)
        self.measurer: VisualMeasurer | None = (
            None if spec.mode == "tags"
            else VisualMeasurer(spec.rig, spec.cameras, self.map, spec.frontend, spec.integration_sigma))

    def items(self) -> Iterator[ImuSample | MeasuredFrame]:
        det = self.spec.detector() if self.spec.detector is not None else None
        return match_items(self.spec.source(), self.measurer, self.spec.mode, det, self.spec.tag_map)

    def stats(self) -> dict[str, Any]:
        return {}

    def final(self) -> MatchingFinal:
        if self.measurer is None:  # tags mode: no map
            return MatchingFinal(self.map.snapshot(), {}, {})
        pts = (*self.map.points(), *self.map.retired()) if self.spec.keep_points else None
        return MatchingFinal(self.map.snapshot(), vo_summary(self.map, self.measurer),
                             dict(self.measurer.status_counts), pts)


@dataclass(frozen=True)
class RunSpec:
    """What the child of a ``tagvio run`` builds: the run's measurement stream (source, frame
    assembly, decoding, tag detection and, with ``visual``, the visual frontends) on the pickled
    setup and assembler. ``visual=False`` (``tags`` mode): no visual frontend, no feedback, the
    map stays empty."""

    setup: RunSetup
    assembler: FrameAssembler
    visual: bool = True

    def build(self) -> Side:
        return _RunSide(self.setup, self.assembler, self.visual)


class _RunSide:
    def __init__(self, setup: RunSetup, assembler: FrameAssembler, visual: bool) -> None:
        self.setup, self.assembler = setup, assembler
        self.map = Map()
        self.measurer: VisualMeasurer | None = None
        self.frontend = FrameFrontend(setup)
        if visual:
            self.frontend = vo = VoFrameFrontend(setup, self.map)
            self.measurer = vo.visual

    def items(self) -> Iterator[ImuSample | MeasuredFrame]:
        return measurement_stream(self.setup, self.assembler, self.frontend)

    def stats(self) -> dict[str, Any]:
        return _run_stats(self.assembler, self.frontend)

    def final(self) -> MatchingFinal:
        if self.measurer is None:
            return MatchingFinal(self.map.snapshot(), {}, {})
        return MatchingFinal(self.map.snapshot(), vo_summary(self.map, self.measurer),
                             dict(self.measurer.status_counts))


def _run_stats(assembler: FrameAssembler, frontend: FrameFrontend) -> dict[str, Any]:
    """What the parent's frontend mirrors of the child's after every frame (the summary's counts)."""
    return {"assembler_counts": dict(assembler.counts), "first_t_ns": assembler.first_t_ns,
            "last_t_ns": assembler.last_t_ns, "last_frame_t_ns": assembler.last_frame_t_ns,
            "counts": dict(frontend.counts),
            "errors": list(frontend.errors), "detector_counts": frontend.detector_counts()}


class _ProcessStream:
    """A run's measurement stream from a :class:`MatchingProcess`: starts it on ``spec`` and
    mirrors the child's counts into the parent's ``frontend`` and ``assembler`` with every frame
    (what the summary reads), so that nothing counted is lost when the run stops early."""

    def __init__(self, frontend: FrameFrontend, lag: int | None, mirror: MapMirror | None,
                 start_method: str, child: StartedChild | None = None) -> None:
        self.frontend, self.lag, self.mirror, self.start_method = frontend, lag, mirror, start_method
        self.child = child  # started ahead of the run (tagvio.pipeline.child), or None
        self.proc: MatchingProcess | None = None
        self.detector_counts: dict[str, int] = {}
        self.cpu_s: float | None = None  # the child's CPU time since it started measuring

    def items(self, spec: RunSpec) -> Iterator[ImuSample | MeasuredFrame]:
        try:
            pickle.dumps(spec)
        except Exception as exc:
            raise ConfigError(f"frontend.matching: process: the input {spec.setup.path} cannot be handed "
                              f"to a matching process ({type(exc).__name__}: {exc}); set frontend.matching: "
                              "thread") from exc
        child, self.child = self.child, None
        self.proc = MatchingProcess(spec, self.lag, mirror=self.mirror, start_method=self.start_method,
                                    child=child)
        for item in self.proc.items():
            if isinstance(item, MeasuredFrame):
                self._sync(spec.assembler)
            yield item
        self._sync(spec.assembler)

    def _sync(self, assembler: FrameAssembler) -> None:
        s = self.proc.stats if self.proc is not None else {}
        if not s:
            return
        assembler.counts.update(s["assembler_counts"])
        assembler.first_t_ns, assembler.last_t_ns = s["first_t_ns"], s["last_t_ns"]
        assembler.last_frame_t_ns = s["last_frame_t_ns"]
        self.frontend.counts.update(s["counts"])
        self.frontend.errors[:] = s["errors"]
        self.detector_counts = dict(s["detector_counts"])
        self.cpu_s = s.get("cpu_s")

    def close(self) -> None:
        if self.child is not None:  # started ahead, never used (the run stopped first)
            self.child.close()
        if self.proc is not None:
            self.proc.close()


class ProcessVoFrontend(VoFrontend):
    """The run's visual odometry frontend with the matching side in a process of its own
    (``frontend.matching: process``). The parent holds the counts the summary reads, updated from
    the child with every frame; :meth:`close` stops the child."""

    def __init__(self, setup: RunSetup, lag: int | None = 1, start_method: str = "spawn",
                 child: StartedChild | None = None) -> None:
        super().__init__(setup)  # counts and errors; its detector is never created here
        self.point_store: MapMirror = MapMirror()
        self._stream = _ProcessStream(self, lag, self.point_store, start_method, child)

    def items(self, setup: RunSetup, assembler: FrameAssembler) -> Iterator[ImuSample | MeasuredFrame]:
        return self._stream.items(RunSpec(setup, assembler))

    def measure(self, frame: Any) -> tuple[FrameMeasurements, float]:
        raise TagvioError("ProcessVoFrontend measures in its matching process; iterate items()")

    def add_imu(self, sample: ImuSample) -> None:
        """The child has its own copy of the IMU stream."""

    def detector_counts(self) -> dict[str, int]:
        return dict(self._stream.detector_counts)

    def process_cpu_s(self) -> float | None:
        return self._stream.cpu_s

    def post_feedback(self, fb: PoseFeedback | None) -> None:
        if self._stream.proc is not None:
            self._stream.proc.post_feedback(fb)

    def map_summary(self) -> tuple[MapSnapshot, dict[str, Any]]:
        """The final map; when the run stopped before the stream's end, the child's map as it
        is then (:meth:`~tagvio.pipeline.vo_process.MatchingProcess.finish_early`)."""
        proc = self._stream.proc
        if proc is None:
            raise TagvioError("ProcessVoFrontend.map_summary before the run")
        final = proc.finish() if proc.ended else proc.finish_early()
        if final is None:
            raise TagvioError("map.ply not written: the matching process did not send its map (it had "
                              "stopped, or did not answer within 5 s)")
        return final.snapshot, final.summary

    def close(self) -> None:
        self._stream.close()


class ProcessTagsFrontend(FrameFrontend):
    """``tags`` mode's frame frontend with reading, decoding and tag detection in a process of
    its own (``frontend.matching: process`` with ``threaded``, where tags are detected in images):
    gtsam's optimizer and the tag factor hold the GIL, so a detection thread overlaps little with
    the estimator. No feedback flows back: the child runs up to a few frames ahead and the
    measurements are those of the sequential run, in the same order (identical results)."""

    def __init__(self, setup: RunSetup, start_method: str = "spawn",
                 child: StartedChild | None = None) -> None:
        super().__init__(setup)  # counts and errors; its detector is never created here
        self._stream = _ProcessStream(self, None, None, start_method, child)

    def items(self, setup: RunSetup, assembler: FrameAssembler) -> Iterator[ImuSample | MeasuredFrame]:
        """The measurement stream of the run (IMU samples and measured frames, in order)."""
        return self._stream.items(RunSpec(setup, assembler, visual=False))

    def measure(self, frame: Any) -> tuple[FrameMeasurements, float]:
        raise TagvioError("ProcessTagsFrontend measures in its process; iterate items()")

    def detector_counts(self) -> dict[str, int]:
        return dict(self._stream.detector_counts)

    def process_cpu_s(self) -> float | None:
        return self._stream.cpu_s

    def close(self) -> None:
        self._stream.close()


def make_vo_frontend(setup: RunSetup, child: StartedChild | None = None) -> VoFrontend:
    """The run's visual odometry frontend: with ``frontend.threaded``, in a process of its own
    (``frontend.matching: process``, the default; ``child``: one started ahead) or in a thread of
    this one (``thread``); without, in sequence (an unused ``child`` is stopped)."""
    fc = setup.config.frontend
    if fc.threaded and fc.matching == "process":
        return ProcessVoFrontend(setup, lag=fc.feedback_lag, child=child)
    if child is not None:
        child.close()
    return VoFrameFrontend(setup, Map())


def make_tags_frontend(setup: RunSetup, child: StartedChild | None = None) -> FrameFrontend:
    """``tags`` mode's frame frontend: where tags are detected in images and ``frontend.threaded``
    with ``matching: process`` (the defaults), reading, decoding and detection in a process of
    their own (``child``: one started ahead); else in this process (the run then puts it in a
    thread with ``threaded``; an unused ``child`` is stopped)."""
    fc = setup.config.frontend
    if fc.threaded and fc.matching == "process" and "images" in setup.detections.values():
        return ProcessTagsFrontend(setup, child=child)
    if child is not None:
        child.close()
    return FrameFrontend(setup)
