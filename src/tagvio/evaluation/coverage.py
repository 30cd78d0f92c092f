"""Which frames a tag-based estimator can give a state: the denominator of a run's coverage.

A frame can be placed when its detections include a tag of known pose: a tag of the tag map, or
a tag already estimated, i.e. seen in an earlier frame that could be placed (from that frame on
its pose is known in the world). Without any map tag the first frame with detections anchors the
world (tagvio takes a tag of it as the world frame), so it counts and its tags become known.

:func:`frames_with_known_tags` walks the frames in time order with that rule. It takes the
detections as a run uses them (after the source's tag filters: ``source.tag_ids``,
``source.ignore_tags``, ``source.tag_id_remap``); it does not judge whether a detection is large
enough to be used, nor whether a camera's extrinsics are known (a camera's detections count from
the first frame on).
"""

from __future__ import annotations

from collections.abc import Collection, Hashable, Iterable, Mapping
from dataclasses import dataclass, field

__all__ = ["TagCoverage", "frames_with_known_tags"]


@dataclass(frozen=True)
class TagCoverage:
    """``frames``: frames with at least one detection; ``placeable``: frames whose detections
    include a map tag or an already estimated tag (the denominator); ``per_camera``: per camera,
    the frames in which that camera sees such a tag; ``anchored_without_map``: whether the first
    frame with detections anchored the world (no map tag was known); ``placeable_mask``: one bool
    per frame handed in."""

    frames: int
    placeable: int
    per_camera: Mapping[str, int] = field(default_factory=dict)
    anchored_without_map: bool = False
    placeable_mask: tuple[bool, ...] = ()

    def ratio(self, states: int) -> float | None:
        """``states / placeable`` (None without a placeable frame)."""
        return states / self.placeable if self.placeable else None


def frames_with_known_tags(
    frames: Iterable[Mapping[str, Collection[Hashable]]],
    map_tags: Collection[Hashable],
    *,
    estimate_unknown_tags: bool = True,
) -> TagCoverage:
    """Count the frames a tag-based estimator can place (module docstring: the rule).

    ``frames``: in time order, per frame the tag keys (ids, or (family, id)) each camera detected;
    ``map_tags``: the keys of the tag map; ``estimate_unknown_tags``: whether tags outside the map
    become known once seen in a placed frame (``estimator.estimate_unknown_tags``).
    """
    known: set[Hashable] = set(map_tags)
    anchored = False
    n_frames = 0
    n_placeable = 0
    per_camera: dict[str, int] = {}
    mask: list[bool] = []
    for frame in frames:
        seen: set[Hashable] = set()
        for ids in frame.values():
            seen.update(ids)
        if not seen:
            mask.append(False)
            continue
        n_frames += 1
        if not known and estimate_unknown_tags and not anchored:
            known.update(seen)  # the first frame with detections anchors the world
            anchored = True
        placed = bool(seen & known)
        mask.append(placed)
        if not placed:
            continue
        n_placeable += 1
        for cam, ids in frame.items():
            if known.intersection(ids):
                per_camera[cam] = per_camera.get(cam, 0) + 1
        if estimate_unknown_tags:
            known.update(seen)
    return TagCoverage(n_frames, n_placeable, dict(sorted(per_camera.items())), anchored, tuple(mask))
