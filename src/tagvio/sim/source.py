"""A generated :class:`~tagvio.sim.recording.Recording` as an in-memory ``tagvio.io.source.Source``.

The pipeline can run on a simulation without writing it to disk: :func:`recording_source` offers
the same ``stream()`` as the dataset readers (time ordered; at equal ``t_ns``: IMU, tag detections,
images, ground truth), with images rendered lazily when a consumer decodes them.
"""

from __future__ import annotations

import heapq
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path

from tagvio.errors import DatasetError
from tagvio.io.calibration import SensorRig
from tagvio.io.records import GroundTruth, ImageMessage, ImuData, ImuSample, Record
from tagvio.io.tagmap import TagMap
from tagvio.sim.recording import Recording

__all__ = ["RecordingSource", "recording_source"]


@dataclass(frozen=True)
class RecordingSource:
    """Source protocol over a Recording (``path`` is ``sim:<scenario>#<seed>``, not a file)."""

    recording: Recording
    with_tag_detections: bool = True

    @property
    def path(self) -> Path:
        return Path(f"sim:{self.recording.scenario.name}#{self.recording.seed}")

    @property
    def rig(self) -> SensorRig:
        return self.recording.rig

    @property
    def tag_map(self) -> TagMap:
        return self.recording.tag_map

    @property
    def camera_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.recording.rig.cameras)

    def imu(self) -> ImuData:
        return self.recording.imu

    def ground_truth(self) -> GroundTruth:
        return self.recording.ground_truth

    def _images(self, camera: str) -> Iterator[ImageMessage]:
        rec = self.recording
        for t in rec.frame_times_ns[camera].tolist():
            yield ImageMessage(t, camera, partial(rec.render, camera, t), source=f"{self.path}:{camera}@{t}")

    def stream(
        self,
        cameras: Sequence[str] | None = None,
        images: bool = True,
        tags: bool = True,
        ground_truth: bool = False,
    ) -> Iterator[Record]:
        """All records in time order; images are rendered only when their ``image()`` is called."""
        cams = list(self.camera_names if cameras is None else cameras)
        unknown = set(cams) - set(self.camera_names)
        if unknown:
            raise DatasetError(
                f"{self.path}: no cameras {sorted(unknown)}; the simulation has {self.camera_names}"
            )
        rec = self.recording
        sources: list[Iterator[tuple[int, int, int, int, Record]]] = []

        def keyed(it: Iterator[Record], prio: int, cam: int) -> Iterator[tuple[int, int, int, int, Record]]:
            for i, r in enumerate(it):
                yield (r.t_ns, prio, cam, i, r)

        imu = rec.imu
        sources.append(
            keyed((ImuSample(int(t), g, a) for t, g, a in zip(imu.t_ns, imu.gyro, imu.accel)), 0, 0)
        )
        for k, c in enumerate(cams):
            if tags and self.with_tag_detections:
                sources.append(keyed(iter(rec.tag_detections[c]), 1, k))
            if images:
                sources.append(keyed(self._images(c), 2, k))
        if ground_truth:
            sources.append(keyed(iter(rec.ground_truth.states()), 3, 0))
        for *_, r in heapq.merge(*sources):
            yield r


def recording_source(recording: Recording, tag_detections: bool = True) -> RecordingSource:
    """The recording as a Source; ``tag_detections=False`` leaves the true detections out (the
    pipeline then detects tags in the rendered images)."""
    return RecordingSource(recording, tag_detections)
