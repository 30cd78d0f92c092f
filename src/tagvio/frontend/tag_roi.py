"""Where to search for tags in the next image: regions of interest around the tags of the last one.

AprilTag detection on a 752x480 image costs a fixed part proportional to the image area
(thresholding, connected components, clustering of the decimated image: about 5 ms of the 7-8 ms
on the simulator's ``default`` scene) plus a part per tag. Between two frames at 20 Hz the tags
move little, so most frames need only the regions around the tags of the previous frame.
:class:`RoiPlanner` keeps, per camera, the tags of the last frame and plans the next frame's
search:

- **Full frame** on the first frame, every ``full_frame_interval``-th frame (new tags that appear
  outside the regions are found within that many frames), after a frame without tags, after a gap
  longer than ``max_gap_ns`` or a step back in time or an image of another size, on the frame
  after one where a detection touched the edge of a region or where a tag's corner moved more
  than ``max_motion_px`` since the frame before (fast motion: new tags come into view quickly and
  the prediction is uncertain; on the simulator's ``fast`` scene corners move 40-80 px a frame, on
  ``default`` at most 18 px), where most of the tags searched for were not found (a jump) or
  where most tags found had not been searched for (the view changes: a new tag's motion is not
  known yet; the first frame with tags is followed by a second full search), and when the
  regions would cover more than ``max_area_fraction`` of the image (no saving).
- Otherwise **regions**: each tag's bounding box at its position predicted by constant velocity
  (its last corner displacement between consecutive frames), together with its last position,
  grown by ``margin_px`` plus half the displacement; overlapping regions are merged. A tag not
  found in its region is searched for again at its last position in a region grown by
  ``3 margin_px``, then ``5 margin_px`` (it may have moved faster than the margin allows; small tags
  at the detection limit also come and go from frame to frame), until the next full-frame search.

While **no tag is in view** (the camera's last frame found none), the whole-image searches run
on an image decimated by ``tagless_decimate`` (2: about a quarter of the pixel stages' cost, which
dominate a tagless image: 22 -> 6 ms at 752x480), except every ``full_frame_interval``-th,
which runs at the detector's own decimation (small tags only that one finds). Where the coarse
search finds a quad, the regions around it are searched at the detector's own decimation in the
same frame, so every detection reported comes from that search (the corners the whole-image
search would give) and the next frame is searched in full (:meth:`RoiPlanner.coarse_regions`).
The trade-off: a tag too small for the coarse search that comes into view in a tagless stretch is
found up to ``full_frame_interval - 1`` frames late.

Regions are snapped to the detector's grid: their origin and size are multiples of ``align``
pixels (one of the library's threshold tiles, 4x4 pixels of the decimated image: 8 px at
``quad_decimate=2``), so a region sees the same decimated pixels and threshold tiles as the full
image and, away from its edges, the library finds the same quads: the corners equal the full-frame
detection's up to floating-point rounding (at most 5e-5 px over 10 s of the ``default`` scene).
A detection with a corner closer than ``edge_px`` (2 * ``align``: two tiles, the reach of the
library's tile-neighbourhood threshold) to a region edge inside the image may be cut or
thresholded differently: it is dropped and the next frame is searched in full.

Pixels: OpenCV convention (corners as the caller stores them); rectangles are half-open pixel
index ranges ``(x0, y0, x1, y1)``: columns ``x0 .. x1 - 1``, rows ``y0 .. y1 - 1``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from tagvio.errors import ConfigError
from tagvio.geometry.camera import PinholeCamera
from tagvio.io.tagmap import TagMap
from tagvio.schema import setting

__all__ = ["MapTagProjector", "Rect", "RoiConfig", "RoiPlanner", "grid_alignment", "merge_rects"]

Rect = tuple[int, int, int, int]
TagKey = tuple[str, int]


@dataclass(frozen=True)
class RoiConfig:
    """``full_frame_interval``: every this many frames the whole image is searched (1: always,
    regions off); ``margin_px``: growth of each tag's box; ``max_motion_px``: a tag corner that
    moved farther between two frames makes the next search a full one; ``max_area_fraction``:
    above it the whole image is searched; ``max_gap_ns``: a longer gap between frames searches the
    whole image; ``tagless_decimate``: quad decimation of the whole-image searches while no tag
    is in view (module docstring; 0 or not above the detector's own: off).
    ``predicted_margin_px``, ``predicted_full_frame_interval``: the margin of the tags whose corners
    the caller predicts (``expected`` in :meth:`RoiPlanner.plan`: from the tag map and a predicted
    camera pose) and the full-frame interval while it predicts them; ``max_prediction_error_px``:
    a prediction is used only while the last frame's tags were found within this distance of their
    predicted corners (a worse one, e.g. from a bad calibration, searches as without)."""

    full_frame_interval: int = setting(10, key=False)  # the run's frontend.tag_full_frame_interval
    margin_px: float = setting(24.0, lo=0.0, doc=
        "growth of each tag's box around the previous frame's corners (px)")
    predicted_margin_px: float = setting(16.0, lo=0.0, doc=
        "the margin of tags whose corners are predicted from the tag map and a predicted camera pose (px)")
    predicted_full_frame_interval: int = setting(30, lo=1, doc=
        "the whole-image search interval (frames) while tags are predicted")
    max_prediction_error_px: float = setting(4.0, lo=0.0, doc=
        "predictions are used only while the last frame's tags were found within this of their predicted "
        "corners (px)")
    max_motion_px: float = setting(24.0, gt=0.0, doc=
        "a corner that moved farther between two frames makes the next search a whole-image one (px)")
    max_area_fraction: float = setting(0.5, gt=0.0, hi=1.0, doc=
        "regions over this fraction of the image: the whole image is searched")
    max_gap_ns: int = setting(250_000_000, lo=1, doc=
        "a longer gap between two frames of a camera searches the whole image (ns)")
    tagless_decimate: float = setting(2.0, lo=0.0, doc=
        "quad decimation of the whole-image searches while no tag is in view (0, or not above "
        "`frontend.quad_decimate`: off)")

    def __post_init__(self) -> None:
        if int(self.full_frame_interval) < 1:
            raise ConfigError(
                f"RoiConfig: full_frame_interval must be >= 1, got {self.full_frame_interval!r}"
            )
        for name in ("margin_px", "predicted_margin_px", "max_prediction_error_px"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ConfigError(f"RoiConfig: {name} must be >= 0, got {v!r}")
        if int(self.predicted_full_frame_interval) < 1:
            raise ConfigError("RoiConfig: predicted_full_frame_interval must be >= 1, got "
                              f"{self.predicted_full_frame_interval!r}")
        if not self.max_motion_px > 0.0:
            raise ConfigError(f"RoiConfig: max_motion_px must be positive, got {self.max_motion_px!r}")
        if not 0.0 < self.max_area_fraction <= 1.0:
            raise ConfigError(
                f"RoiConfig: max_area_fraction must be in (0, 1], got {self.max_area_fraction!r}"
            )
        if int(self.max_gap_ns) <= 0:
            raise ConfigError(f"RoiConfig: max_gap_ns must be positive, got {self.max_gap_ns!r}")
        td = self.tagless_decimate
        if not (math.isfinite(td) and (td == 0.0 or td >= 1.0)):
            raise ConfigError(
                f"RoiConfig: tagless_decimate must be 0 (off) or >= 1, got {self.tagless_decimate!r}"
            )

    @property
    def enabled(self) -> bool:
        return int(self.full_frame_interval) > 1


class MapTagProjector:
    """The tags of a map that a camera at a given pose sees whole: the ``expected`` corners of
    :meth:`RoiPlanner.plan`. A tag is expected where its four corners lie in front of the camera,
    in the image ``border_px`` inside its edges, with every edge at least ``min_edge_px`` long
    (occlusion is not modelled: an expected tag not found costs its region's search)."""

    def __init__(self, tag_map: TagMap, border_px: float = 2.0, min_edge_px: float = 12.0) -> None:
        self.keys = [t.key for t in tag_map.tags]
        self._corners = np.stack([t.corners_m() for t in tag_map.tags]).reshape(-1, 3) if self.keys else None
        self.border_px, self.min_edge_px = float(border_px), float(min_edge_px)

    def expected(
        self, camera: PinholeCamera, T_w_c: NDArray[np.float64]
    ) -> dict[TagKey, NDArray[np.float64]]:
        """Corners (4, 2) by tag of the map's tags in view of ``camera`` at ``T_w_c`` (map = world)."""
        if self._corners is None:
            return {}
        R, t = T_w_c[:3, :3], T_w_c[:3, 3]
        p_c = (self._corners - t) @ R
        ahead = p_c[:, 2] > 0.05
        uv, valid = camera.project(np.where(ahead[:, None], p_c, [0.0, 0.0, 1.0]))
        ok = (ahead & valid & camera.in_image(uv, self.border_px)).reshape(-1, 4).all(axis=1)
        if not ok.any():
            return {}
        q = uv.reshape(-1, 4, 2)
        edge = np.linalg.norm(q - np.roll(q, 1, axis=1), axis=2).min(axis=1)
        keep = np.flatnonzero(ok & (edge >= self.min_edge_px)).tolist()
        return {self.keys[i]: q[i] for i in keep}


def grid_alignment(quad_decimate: float) -> int:
    """Pixels of the full image that keep the library's decimation and threshold tiles aligned.

    The library decimates by ``int(quad_decimate)`` (3x3 blocks into 2x2 for 1.5) and
    thresholds in tiles of 4x4 decimated pixels."""
    block = 6 if quad_decimate == 1.5 else 4 * int(quad_decimate)
    return max(block, 4)


def merge_rects(rects: list[Rect]) -> list[Rect]:
    """Rectangles merged into their bounding boxes until no two overlap (touching counts)."""
    out = list(rects)
    merged = True
    while merged:
        merged = False
        for i in range(len(out)):
            a = out[i]
            for j in range(i + 1, len(out)):
                b = out[j]
                if a[0] <= b[2] and b[0] <= a[2] and a[1] <= b[3] and b[1] <= a[3]:
                    out[i] = (min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3]))
                    del out[j]
                    merged = True
                    break
            if merged:
                break
    return sorted(out)


@dataclass
class _CameraState:
    t_ns: int
    shape: tuple[int, int]
    since_full: int  # frames since the last full-frame search (0: this one was full)
    # the tags to search for: last corners (4, 2), displacement per frame (2,) (0 if unknown) and
    # the number of frames since it was last found (0: found in this one)
    tags: dict[TagKey, tuple[NDArray[np.float64], NDArray[np.float64], int]] = field(default_factory=dict)
    full_next: bool = False


class RoiPlanner:
    """Per-camera plan of the next tag search (:meth:`plan`) and its update (:meth:`update`).

    Not thread-safe: the owner (:class:`~tagvio.frontend.tags.TagDetector`) serializes calls."""

    def __init__(self, config: RoiConfig, quad_decimate: float) -> None:
        self.config = config
        self.align = grid_alignment(quad_decimate)
        self.edge_px = 2.0 * self.align
        self._state: dict[str, _CameraState] = {}
        # per camera: the corners its last plan was given, and whether the predictions hold (the
        # tags found in the frame before lay within max_prediction_error_px of their prediction)
        self._expected: dict[str, Mapping[TagKey, NDArray[np.float64]]] = {}
        self._trusted: dict[str, bool] = {}

    def plan(self, camera: str, t_ns: int, shape: tuple[int, int],
             expected: Mapping[TagKey, NDArray[np.float64]] | None = None) -> list[Rect] | None:
        """The regions to search in the image of ``camera`` at ``t_ns``, or None: the whole image.

        ``expected``: the caller's prediction of the tags in view (corners (4, 2); from the tag
        map and a predicted pose, :class:`MapTagProjector`): they are searched around the
        predicted corners (``predicted_margin_px``) whether or not the last frame saw them, the
        other tags of the last frame as without; the whole image every
        ``predicted_full_frame_interval`` frames (tags not in the map)."""
        cfg = self.config
        s = self._state.get(camera)
        self._expected[camera] = expected or {}
        expected = (expected or {}) if self._trusted.get(camera, True) else {}
        interval = cfg.predicted_full_frame_interval if expected else cfg.full_frame_interval
        if (
            not cfg.enabled
            or s is None
            or s.full_next
            or not (s.tags or expected)
            or s.shape != shape
            or not 0 < t_ns - s.t_ns <= cfg.max_gap_ns
            or s.since_full + 1 >= interval
        ):
            return None
        # all tags at once (numpy's per-call overhead on each tag's 4x2 arrays cost more than the plan)
        tags = [v for k, v in s.tags.items() if k not in expected]
        pred = [(c, s.tags[k][2] if k in s.tags else 0) for k, c in expected.items()]
        corners = np.stack([t[0] for t in tags] + [np.asarray(c, dtype=np.float64) for c, _ in pred])
        disp = np.stack([t[1] for t in tags] + [np.zeros(2)] * len(pred))  # (T, 2)
        missed = np.array([min(t[2], 2) for t in tags] + [min(m, 2) for _, m in pred], dtype=np.float64)
        margin = np.r_[np.full(len(tags), cfg.margin_px), np.full(len(pred), cfg.predicted_margin_px)]
        return self._regions(corners, disp, missed, shape, margin)

    def tagless(self, camera: str, t_ns: int, shape: tuple[int, int]) -> bool:
        """Whether the whole-image search :meth:`plan` asked for may run on the coarse image: no
        tag in the camera's last frame, and not the ``full_frame_interval``-th such search."""
        cfg = self.config
        s = self._state.get(camera)
        return (cfg.enabled and s is not None and not s.tags and s.shape == shape
                and s.since_full + 1 < cfg.full_frame_interval)

    def coarse_regions(self, corners: NDArray[np.float64], shape: tuple[int, int]) -> list[Rect] | None:
        """The regions around quads (T, 4, 2) the coarse search found, to search at the detector's
        own decimation; None: the whole image (they would cover too much of it)."""
        c = np.asarray(corners, dtype=np.float64).reshape(-1, 4, 2)
        n = c.shape[0]
        return self._regions(c, np.zeros((n, 2)), np.zeros(n), shape, np.full(n, self.config.margin_px))

    def _regions(self, corners: NDArray[np.float64], disp: NDArray[np.float64], missed: NDArray[np.float64],
                 shape: tuple[int, int], margin: NDArray[np.float64]) -> list[Rect] | None:
        """Each tag's box at its last and predicted corners, grown and snapped (module docstring)."""
        cfg = self.config
        h, w = shape
        a = self.align
        moved = corners + disp[:, None, :]
        grow = (margin * (1 + 2 * missed) + 0.5 * np.hypot(disp[:, 0], disp[:, 1]))[:, None]
        lo = np.minimum(corners.min(axis=1), moved.min(axis=1)) - grow
        # half-open: hi includes the pixel of the largest coordinate
        hi = np.maximum(corners.max(axis=1), moved.max(axis=1)) + grow + 1.0
        x0 = np.maximum(0, np.floor(lo[:, 0] / a) * a).astype(np.int64).tolist()
        y0 = np.maximum(0, np.floor(lo[:, 1] / a) * a).astype(np.int64).tolist()
        x1 = np.minimum(w, np.ceil(hi[:, 0] / a) * a).astype(np.int64).tolist()
        y1 = np.minimum(h, np.ceil(hi[:, 1] / a) * a).astype(np.int64).tolist()
        rects: list[Rect] = [r for r in zip(x0, y0, x1, y1) if r[2] > r[0] and r[3] > r[1]]
        rects = merge_rects(rects)
        if not rects or sum((r[2] - r[0]) * (r[3] - r[1]) for r in rects) > cfg.max_area_fraction * h * w:
            return None
        return rects

    def bounds_near_edge(
        self, lo: list[float], hi: list[float], rect: Rect, shape: tuple[int, int]
    ) -> bool:
        """Whether corners with smallest ``lo`` = [u, v] and largest ``hi`` = [u, v] lie within
        ``edge_px`` of an edge of ``rect`` inside the image."""
        x0, y0, x1, y1 = rect
        h, w = shape
        e = self.edge_px
        u_min, v_min = lo
        u_max, v_max = hi
        return bool(
            (x0 > 0 and u_min < x0 + e)
            or (y0 > 0 and v_min < y0 + e)
            or (x1 < w and u_max > x1 - 1 - e)
            or (y1 < h and v_max > y1 - 1 - e)
        )

    def update(
        self,
        camera: str,
        t_ns: int,
        shape: tuple[int, int],
        rects: list[Rect] | None,
        found: dict[TagKey, NDArray[np.float64]],
        edge_dropped: bool,
        coarse: bool = False,
    ) -> None:
        """Record a frame's outcome: where it was searched (``rects``, None: the whole image) and
        the tags kept (corners (4, 2)); ``edge_dropped``: a detection at a region's edge was dropped;
        ``coarse``: the whole image was searched on the coarse image only (found nothing)."""
        searched_full = rects is None
        if not self.config.enabled:
            return
        prev = self._state.get(camera)
        consecutive = (
            prev is not None and prev.shape == shape and 0 < t_ns - prev.t_ns <= self.config.max_gap_ns
        )
        tags: dict[TagKey, tuple[NDArray[np.float64], NDArray[np.float64], int]] = {}
        fast = False
        given = self._expected.pop(camera, {})
        predicted = frozenset(given) if not searched_full and self._trusted.get(camera, True) else frozenset()
        err = [float(np.abs(np.asarray(c) - given[k]).max()) for k, c in found.items() if k in given]
        if err:  # the predictions' quality, judged on every frame that found a predicted tag
            self._trusted[camera] = max(err) <= self.config.max_prediction_error_px
        new = 0  # tags found that were neither searched for nor predicted: their motion is unknown
        tracked: list[TagKey] = []  # found in this frame and in the one before: their motion
        for key, c in found.items():
            old = prev.tags.get(key) if prev is not None and consecutive else None
            if old is None:
                new += key not in predicted
            elif old[2] == 0:
                tracked.append(key)
            tags[key] = (np.array(c, dtype=np.float64), np.zeros(2), 0)
        if tracked:  # all at once: the mean corner displacement and the largest corner motion
            assert prev is not None
            step = np.stack([tags[k][0] for k in tracked]) - np.stack([prev.tags[k][0] for k in tracked])
            disp_all = step.mean(axis=1)
            fast = float(np.abs(step).max()) > self.config.max_motion_px
            for k, d in zip(tracked, disp_all):
                tags[k] = (tags[k][0], d, 0)
        lost = 0
        if not searched_full and prev is not None:  # searched for, not found: again, wider
            for key, (c, _, missed) in prev.tags.items():
                if key not in found:
                    tags[key] = (c, np.zeros(2), missed + 1)
                    lost += 1
        jump = prev is not None and 2 * lost > len(prev.tags)  # most of them: search everywhere
        new_view = 2 * new > len(found)  # mostly new tags: the view changes, motion unknown
        self._state[camera] = _CameraState(
            t_ns=int(t_ns),
            shape=shape,
            since_full=0 if (searched_full and not coarse) or prev is None else prev.since_full + 1,
            tags=tags,
            full_next=edge_dropped or fast or jump or new_view,
        )
