"""Keyframe policy: when a frame becomes a keyframe (new corners, triangulation, a new state).

A frame is a keyframe, checked in this order (the first reason that applies is reported):

1. ``first``: the first frame.
2. ``min_interval``: never twice within ``min_interval_ns`` (default 0: no limit).
3. ``few_tracks``: fewer than ``min_tracks`` tracks survive, or fewer than ``min_tracked_ratio``
   of those at the last keyframe: new corners are needed now.
4. ``parallax``: the median pixel displacement of the tracks since the last keyframe exceeds
   ``min_parallax_px``: enough baseline to triangulate. The VisualFrontend removes the rotation
   between the two frames first when it knows both poses, so pure rotation does not count.
5. ``max_interval``: ``max_interval_ns`` passed since the last keyframe (keeps the map fresh when
   the camera hovers).

Otherwise the frame is not a keyframe (reason ``none``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from tagvio.errors import ConfigError
from tagvio.schema import setting

__all__ = ["KeyframeDecision", "KeyframePolicy"]


@dataclass(frozen=True)
class KeyframeDecision:
    is_keyframe: bool
    reason: str
    median_parallax_px: float


@dataclass(frozen=True)
class KeyframePolicy:
    """Thresholds of the keyframe decision (see the module docstring)."""

    min_parallax_px: float = setting(20.0, gt=0.0, doc=
        "a keyframe once the median track displacement since the last keyframe (rotation removed when "
        "both poses are known) exceeds this (px)")
    min_tracks: int = setting(60, lo=0, doc=
        "a keyframe when fewer tracks than this survive (new corners are needed)")
    min_tracked_ratio: float = setting(0.6, lo=0.0, hi=1.0, doc=
        "a keyframe when fewer than this fraction of the tracks at the last keyframe survive")
    max_interval_ns: int = setting(500_000_000, lo=1, doc=
        "a keyframe at the latest this long after the previous (ns)")
    min_interval_ns: int = setting(0, lo=0, doc="never two keyframes within this (ns; 0: no limit)")

    def __post_init__(self) -> None:
        if self.min_parallax_px <= 0.0 or not 0.0 <= self.min_tracked_ratio <= 1.0:
            raise ConfigError("KeyframePolicy: min_parallax_px must be > 0 and min_tracked_ratio in [0, 1]")
        if (
            self.max_interval_ns <= 0
            or self.min_interval_ns < 0
            or self.min_interval_ns > self.max_interval_ns
        ):
            raise ConfigError(
                "KeyframePolicy: need 0 <= min_interval_ns <= max_interval_ns and max_interval_ns > 0"
            )

    def decide(
        self,
        t_ns: int,
        last_kf_t_ns: int | None,
        n_tracks: int,
        n_tracks_at_last_kf: int,
        uv_last_kf: ArrayLike | None = None,
        uv_now: ArrayLike | None = None,
    ) -> KeyframeDecision:
        """Decide for a frame at ``t_ns``; ``uv_last_kf``/``uv_now`` (N, 2): the surviving tracks'
        pixels at the last keyframe (rotation-compensated by the caller if it can) and now."""
        par = 0.0
        if uv_last_kf is not None and uv_now is not None:
            a = np.asarray(uv_last_kf, dtype=np.float64).reshape(-1, 2)
            b = np.asarray(uv_now, dtype=np.float64).reshape(-1, 2)
            if a.shape[0]:
                par = float(np.median(np.linalg.norm(a - b, axis=1)))
        if last_kf_t_ns is None:
            return KeyframeDecision(True, "first", par)
        dt = int(t_ns) - int(last_kf_t_ns)
        if dt < self.min_interval_ns:
            return KeyframeDecision(False, "min_interval", par)
        if n_tracks < self.min_tracks or n_tracks < self.min_tracked_ratio * n_tracks_at_last_kf:
            return KeyframeDecision(True, "few_tracks", par)
        if par > self.min_parallax_px:
            return KeyframeDecision(True, "parallax", par)
        if dt >= self.max_interval_ns:
            return KeyframeDecision(True, "max_interval", par)
        return KeyframeDecision(False, "none", par)
