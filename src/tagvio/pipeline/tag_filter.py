"""Source-level rules on tag detections, applied to every frame before the estimator sees it.

The run configuration's ``source`` section sets them (docs/config.md, docs/tagslam.md):

- ``tag_id_remap``: a detection of ``id`` stands for tag ``to`` while its stamp lies in
  ``[start_ns, end_ns]`` (on ``camera``, or on every camera): a tag id used twice in a recording.
- ``ignore_tags``: detections dropped, by id (always), or per entry ``{ids, camera, start_ns,
  end_ns}`` (each optional but ``ids``).
- ``tag_ids``: only these ids are used (absent: every id).

Order, as TagSLAM's: ignored detections are dropped first (ids as detected), then ids are
remapped, then the ``tag_ids`` allow-list applies (to the remapped ids). Times compare with each
camera message's stamp (on the IMU clock). Every rule counts what it did (:attr:`TagFilter.counts`).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass, replace
from typing import TypeVar

from tagvio.estimator.types import FrameMeasurements
from tagvio.io.records import TagDetection, TagDetectionsMessage

__all__ = ["IgnoreRule", "RemapRule", "TagFilter"]

_INF = 2**63 - 1


@dataclass(frozen=True)
class IgnoreRule:
    """Drop detections of ``ids`` on ``camera`` (None: every camera) with stamps in [start_ns, end_ns]."""

    ids: frozenset[int]
    camera: str | None = None
    start_ns: int = 0
    end_ns: int = _INF

    def applies(self, tag_id: int, camera: str, t_ns: int) -> bool:
        return (
            tag_id in self.ids
            and (self.camera is None or self.camera == camera)
            and self.start_ns <= t_ns <= self.end_ns
        )


@dataclass(frozen=True)
class RemapRule:
    """A detection of ``tag_id`` is tag ``to`` on ``camera`` (None: every camera) in [start_ns, end_ns]."""

    tag_id: int
    to: int
    camera: str | None = None
    start_ns: int = 0
    end_ns: int = _INF

    def applies(self, tag_id: int, camera: str, t_ns: int) -> bool:
        return (
            tag_id == self.tag_id
            and (self.camera is None or self.camera == camera)
            and self.start_ns <= t_ns <= self.end_ns
        )


T = TypeVar("T")


class TagFilter:
    """The source's detection rules (see the module doc); :meth:`frame` applies them to a frame."""

    def __init__(
        self,
        *,
        ignore: Iterable[IgnoreRule] = (),
        remap: Iterable[RemapRule] = (),
        keep_ids: Iterable[int] | None = None,
    ) -> None:
        self.ignore = tuple(ignore)
        self.remap = tuple(remap)
        self.keep_ids = frozenset(keep_ids) if keep_ids is not None else None
        self.counts = {"tags_ignored": 0, "tags_remapped": 0, "tags_not_listed": 0}

    @property
    def active(self) -> bool:
        return bool(self.ignore or self.remap or self.keep_ids is not None)

    def message(self, msg: TagDetectionsMessage) -> TagDetectionsMessage:
        """One camera's detections with the rules applied."""
        out: list[TagDetection] = []
        changed = False
        for det in msg.detections:
            tid = det.tag_id
            if any(r.applies(tid, msg.camera, msg.t_ns) for r in self.ignore):
                self.counts["tags_ignored"] += 1
                changed = True
                continue
            for r in self.remap:
                if r.applies(tid, msg.camera, msg.t_ns):
                    tid = r.to  # the last rule that applies wins, as in TagSLAM
            if tid != det.tag_id:
                self.counts["tags_remapped"] += 1
            if self.keep_ids is not None and tid not in self.keep_ids:
                self.counts["tags_not_listed"] += 1
                changed = True
                continue
            if tid != det.tag_id:
                det = TagDetection(det.family, tid, det.corners)
                changed = True
            out.append(det)
        return replace(msg, detections=tuple(out)) if changed else msg

    def frame(self, fm: FrameMeasurements) -> FrameMeasurements:
        """A frame with every camera's detections filtered."""
        if not self.active or not fm.tags:
            return fm
        return replace(fm, tags={cam: self.message(m) for cam, m in fm.tags.items()})

    def notes(self) -> list[str]:
        """One line per rule that changed something, for the run's summary."""
        c = self.counts
        out = []
        if c["tags_ignored"]:
            out.append(f"{c['tags_ignored']} tag detections dropped by source.ignore_tags")
        if c["tags_not_listed"]:
            out.append(f"{c['tags_not_listed']} tag detections dropped: id not in source.tag_ids")
        if c["tags_remapped"]:
            out.append(f"{c['tags_remapped']} tag detections remapped by source.tag_id_remap")
        return out


def filtered(items: Iterator[T], tag_filter: TagFilter) -> Iterator[T]:
    """``items`` (IMU samples and measured frames) with ``tag_filter`` applied to each frame."""
    for item in items:
        fm = getattr(item, "measurements", None)
        if isinstance(fm, FrameMeasurements):
            item = replace(item, measurements=tag_filter.frame(fm))  # type: ignore[type-var]
        yield item
