"""The tags of the retroactive start's walk (:mod:`tagvio.estimator.prestart`): those with a pose
for its PnP (:class:`KnownTags`) and new ones placed from its solved frames (:class:`TagPlacement`)."""

from __future__ import annotations

from typing import Any

import gtsam
import numpy as np
from numpy.typing import NDArray

from tagvio.estimator.pnp import pnp_tag_candidates, reprojection_rms_px
from tagvio.estimator.statics import StaticRegistry, TagSlot
from tagvio.estimator.types import TagKey
from tagvio.io.calibration import CameraCalibration
from tagvio.io.tagmap import tag_corners

__all__ = ["PLACE_MAX_SIGHTINGS", "PLACE_PARALLAX_DEG", "KnownTags", "TagPlacement"]

FloatArray = NDArray[np.float64]

PLACE_PARALLAX_DEG = 5.0  # a new tag's sightings span this (seen from the tag), or
PLACE_MAX_SIGHTINGS = 10  # that many sightings, before it is placed


class KnownTags:
    """The tags with a pose for the PnP of the walk: the registry's (map tags, the estimator's
    tags at their current values) and those the walk placed."""

    def __init__(self, statics: StaticRegistry, values: gtsam.Values,
                 placed: dict[TagKey, tuple[float, FloatArray]]) -> None:
        self._statics = statics
        self._values = values
        self._placed = placed

    def camera(self, name: str) -> CameraCalibration | None:
        return self._statics.camera(name)

    def is_prior_tag(self, key: TagKey) -> bool:
        return self._statics.is_prior_tag(key)

    def tag(self, key: TagKey) -> TagSlot | None:
        p = self._placed.get(key)
        if p is not None:
            return TagSlot(p[0], p[1], None)
        slot = self._statics.tag(key)
        if slot is None or slot.T_w_t is not None or slot.key is None or not self._values.exists(slot.key):
            return slot
        return TagSlot(slot.size, np.asarray(self._values.atPose3(slot.key).matrix()), slot.key)


class TagPlacement:
    """New tags placed from the solved frames' sightings, as
    :class:`~tagvio.estimator.measurements.PendingTags` places them online: both IPPE solutions of
    every sighting (through the frame's camera pose) are candidates; a tag is placed at the
    candidate that fits all its sightings best, once they span ``PLACE_PARALLAX_DEG`` (seen from
    the tag) or number ``PLACE_MAX_SIGHTINGS``, or when the walk is stuck without it (:meth:`force`)."""

    def __init__(self, max_rms_px: float) -> None:
        self.max_rms_px = max_rms_px
        self.placed: dict[TagKey, tuple[float, FloatArray]] = {}
        self._obs: dict[TagKey, list[tuple[Any, FloatArray, FloatArray]]] = {}
        self._cand: dict[TagKey, list[FloatArray]] = {}
        self._size: dict[TagKey, float] = {}

    def observe(self, key: TagKey, camera: Any, corners: FloatArray, size: float, T_w_c: FloatArray) -> None:
        obs = self._obs.setdefault(key, [])
        if len(obs) >= PLACE_MAX_SIGHTINGS:
            return
        self._size[key] = size
        P = tag_corners(size)
        self._cand.setdefault(key, []).extend(
            T_w_c @ T for T in pnp_tag_candidates(camera, corners, size)
            if reprojection_rms_px(camera, T, P, corners) <= self.max_rms_px)
        obs.append((camera, corners, T_w_c))
        if not self._cand[key]:
            return
        centre = np.mean([T[:3, 3] for T in self._cand[key]], axis=0)
        rays = np.stack([o[2][:3, 3] - centre for o in obs])
        rays /= np.linalg.norm(rays, axis=1, keepdims=True)
        spread = float(np.arccos(np.clip(np.min(rays @ rays[0]), -1.0, 1.0)))
        if spread >= np.radians(PLACE_PARALLAX_DEG) or len(obs) >= PLACE_MAX_SIGHTINGS:
            self._place(key)

    def force(self) -> int:
        """Place every tag with a candidate (the walk found no frame without them); how many."""
        keys = [k for k in self._obs if self._cand.get(k)]
        return sum(self._place(k) for k in keys)

    def _place(self, key: TagKey) -> bool:
        obs, cands = self._obs.pop(key), self._cand.pop(key, [])
        P = tag_corners(self._size[key])
        best, best_rms = None, np.inf
        for T in cands:
            rms = float(np.sqrt(np.mean([reprojection_rms_px(cam, np.linalg.inv(Twc) @ T, P, c) ** 2
                                         for cam, c, Twc in obs])))
            if rms < best_rms:
                best, best_rms = T, rms
        if best is None or best_rms > self.max_rms_px:
            return False
        self.placed[key] = (self._size[key], np.asarray(best))
        return True
