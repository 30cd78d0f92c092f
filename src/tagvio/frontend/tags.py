"""AprilTag detection at the sensor boundary: pyapriltags (AprilTag 3) into tagvio's conventions.

Conventions (``../shared/design/CONVENTIONS.md``):

- Pixels: OpenCV convention, the centre of the top-left pixel is ``(0, 0)``. The AprilTag 3 C
  library reports corners with the centre of the top-left pixel at ``(0.5, 0.5)``; this module
  subtracts 0.5 px once, here, and nowhere else (tested on analytically rendered tags).
- Corner order: bottom-left, bottom-right, top-right, top-left of the upright tag, i.e. tag-frame
  points ``(-s/2, -s/2)``, ``(s/2, -s/2)``, ``(s/2, s/2)``, ``(-s/2, s/2)``. This is the order
  the library returns (its ``lb-rb-rt-lt``); it is kept as is.
- Corners are raw (distorted) image coordinates; undistortion is the camera model's job.

Only ``pyapriltags`` is used: ``pupil-apriltags`` corrupts the heap in its destructor.

Thread safety: one :class:`TagDetector` owns one C detector, which is not re-entrant. Calls to
:meth:`TagDetector.detect` on the same object are serialized by an internal lock (so sharing one
object between threads is safe but gives no parallelism); use one detector per thread to detect
in parallel. ``nthreads > 1`` parallelizes inside one call. The C call releases the GIL.
Creating a detector is expensive (it builds the family's decode tables): create it once and reuse
it for every frame.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from tagvio.errors import ConfigError, DatasetError
from tagvio.frontend.tag_binding import make_raw_detector
from tagvio.frontend.tag_roi import Rect, RoiConfig, RoiPlanner
from tagvio.io.records import TagDetection, TagDetectionsMessage

__all__ = [
    "APRILTAG_PIXEL_OFFSET",
    "REJECTION_REASONS",
    "SUPPORTED_FAMILIES",
    "TagDetectionReport",
    "TagDetector",
    "quad_degeneracy",
]

# The AprilTag library's pixel convention minus OpenCV's: subtract it from the library's corners.
APRILTAG_PIXEL_OFFSET = 0.5

SUPPORTED_FAMILIES = (
    "tag16h5",
    "tag25h9",
    "tag36h11",
    "tagCircle21h7",
    "tagCircle49h12",
    "tagCustom48h12",
    "tagStandard41h12",
    "tagStandard52h13",
)

# Why a detection the library returned was not kept.
REJECTION_REASONS = ("nan_corners", "hamming", "decision_margin", "degenerate", "duplicate")


def quad_degeneracy(corners: NDArray[np.float64], min_area_px2: float, min_sin_angle: float) -> str | None:
    """Why four image corners (4, 2) do not form a usable tag quadrilateral, or None if they do.

    Checks, in pixels: every edge longer than 1 px; area at least ``min_area_px2``; convex with a
    consistent winding (all four cross products of consecutive edges of the same sign); every
    interior angle's sine at least ``min_sin_angle`` (no three nearly collinear corners).

    Scalar arithmetic on the eight coordinates (every detection of every frame goes through
    here: numpy's per-call overhead on 4x2 arrays cost more than the whole check).
    """
    c = np.asarray(corners, dtype=np.float64)
    if c.shape != (4, 2):
        return "non-finite corners"
    x0, y0, x1, y1, x2, y2, x3, y3 = c.ravel().tolist()
    if not all(map(math.isfinite, (x0, y0, x1, y1, x2, y2, x3, y3))):
        return "non-finite corners"
    ex = (x1 - x0, x2 - x1, x3 - x2, x0 - x3)  # edge k: corner k -> k+1
    ey = (y1 - y0, y2 - y1, y3 - y2, y0 - y3)
    lengths = [math.hypot(ex[k], ey[k]) for k in range(4)]
    shortest = min(lengths)
    if shortest <= 1.0:
        return f"edge of {shortest:.2f} px"
    area = 0.5 * ((x0 * y1 + x1 * y2 + x2 * y3 + x3 * y0) - (x1 * y0 + x2 * y1 + x3 * y2 + x0 * y3))
    if abs(area) < min_area_px2:
        return f"area {abs(area):.1f} px^2 < {min_area_px2}"
    cross = [ex[k] * ey[(k + 1) % 4] - ey[k] * ex[(k + 1) % 4] for k in range(4)]
    sign = math.copysign(1.0, area)
    if any(cr * sign <= 0.0 for cr in cross):
        return "non-convex or self-intersecting quadrilateral"
    sin_angle = min(abs(cross[k]) / (lengths[k] * lengths[(k + 1) % 4]) for k in range(4))
    if sin_angle < min_sin_angle:
        return f"nearly collinear corners (sin angle {sin_angle:.3f})"
    return None


@dataclass(frozen=True)
class TagDetectionReport:
    """The kept detections of one image plus what was rejected and why.

    ``rejected``: count per reason of :data:`REJECTION_REASONS`; ``decision_margins`` and
    ``hammings`` align with ``message.detections``; ``status`` is ``"ok"``, ``"no_tags"``
    (nothing found), ``"all_rejected"`` or ``"blank_image"`` (constant image: nothing to detect).
    """

    message: TagDetectionsMessage
    rejected: Mapping[str, int]
    decision_margins: tuple[float, ...]
    hammings: tuple[int, ...]
    status: str


@dataclass
class _Counts:
    frames: int = 0
    kept: int = 0
    full_frames: int = 0  # searched in full (the rest in regions of interest)
    coarse_frames: int = 0  # no tag in view: searched in full on the coarse image only, nothing found
    roi_edge_dropped: int = 0  # detections at a region's edge, dropped (the next frame is full)
    rejected: dict[str, int] = field(default_factory=lambda: dict.fromkeys(REJECTION_REASONS, 0))


class TagDetector:
    """AprilTag 3 detector (pyapriltags) that returns detections in tagvio's conventions.

    Parameters are the library's (``quad_decimate``: detect quads on an image decimated by this
    factor, faster, corners still refined at full resolution when ``refine_edges``; ``quad_sigma``:
    Gaussian blur sigma in px before quad detection; ``decode_sharpening``: sharpening of the
    decoded bits; ``nthreads``: threads inside one call) plus the filters applied afterwards:
    ``max_hamming`` (bit errors corrected; at most 2, the library's limit here),
    ``min_decision_margin`` (the library's decode confidence), ``min_area_px2`` and
    ``min_sin_angle`` (geometry of the corner quadrilateral, see :func:`quad_degeneracy`).

    ``duplicates``: what to do when one image shows the same (family, id) more than once.
    A tag map makes each id one physical tag, so at most one copy is real and the detector cannot
    tell which: ``"drop"`` (default) rejects every copy (an ambiguous measurement must not reach a
    tightly coupled estimator), ``"keep_best"`` keeps the copy with the highest decision margin,
    ``"keep_all"`` keeps them all (scenes with repeated ids). Copies dropped count as ``duplicate``.

    ``roi``: search only the regions around the previous frame's tags of the same camera, with a
    full-frame search every ``roi.full_frame_interval`` frames and whenever a region could miss a
    tag (:mod:`tagvio.frontend.tag_roi`). Default (``None``): ``RoiConfig()``, a full search
    every 10th frame; ``RoiConfig(full_frame_interval=1)`` searches every frame in full. The
    state is per camera name: frames of one camera come in time order (a step back, a gap or
    another image size searches in full).
    """

    def __init__(
        self,
        families: Sequence[str] = ("tag36h11",),
        quad_decimate: float = 1.0,
        quad_sigma: float = 0.0,
        refine_edges: bool = True,
        decode_sharpening: float = 0.25,
        nthreads: int = 1,
        min_decision_margin: float = 10.0,
        max_hamming: int = 0,
        min_area_px2: float = 64.0,
        min_sin_angle: float = 0.1,
        duplicates: str = "drop",
        roi: RoiConfig | None = None,
    ) -> None:
        if isinstance(families, str):
            families = (families,)
        fams = tuple(str(f) for f in families)
        if not fams:
            raise ConfigError("TagDetector: families is empty; give at least one, e.g. ('tag36h11',)")
        for f in fams:
            if f not in SUPPORTED_FAMILIES:
                raise ConfigError(
                    f"TagDetector: unknown tag family {f!r}; use one of {', '.join(SUPPORTED_FAMILIES)} "
                    "(spelled as the AprilTag 3 library spells them)"
                )
        if len(set(fams)) != len(fams):
            raise ConfigError(f"TagDetector: families {list(fams)} lists a family twice")
        if not (math.isfinite(quad_decimate) and quad_decimate >= 1.0):
            raise ConfigError(f"TagDetector: quad_decimate must be >= 1.0, got {quad_decimate!r}")
        if not (math.isfinite(quad_sigma) and quad_sigma >= 0.0):
            raise ConfigError(f"TagDetector: quad_sigma must be >= 0, got {quad_sigma!r}")
        if not (math.isfinite(decode_sharpening) and decode_sharpening >= 0.0):
            raise ConfigError(f"TagDetector: decode_sharpening must be >= 0, got {decode_sharpening!r}")
        if int(nthreads) < 1:
            raise ConfigError(f"TagDetector: nthreads must be >= 1, got {nthreads!r}")
        if not 0 <= int(max_hamming) <= 2:
            raise ConfigError(f"TagDetector: max_hamming must be 0, 1 or 2, got {max_hamming!r}")
        if not math.isfinite(min_decision_margin):
            raise ConfigError(f"TagDetector: min_decision_margin must be finite, got {min_decision_margin!r}")
        if not (math.isfinite(min_area_px2) and min_area_px2 >= 0.0):
            raise ConfigError(f"TagDetector: min_area_px2 must be >= 0, got {min_area_px2!r}")
        if not 0.0 <= min_sin_angle < 1.0:
            raise ConfigError(f"TagDetector: min_sin_angle must be in [0, 1), got {min_sin_angle!r}")
        if duplicates not in ("drop", "keep_best", "keep_all"):
            raise ConfigError(
                f"TagDetector: duplicates must be 'drop', 'keep_best' or 'keep_all', got {duplicates!r}"
            )
        self.families = fams
        self.quad_decimate = float(quad_decimate)
        self.quad_sigma = float(quad_sigma)
        self.refine_edges = bool(refine_edges)
        self.decode_sharpening = float(decode_sharpening)
        self.nthreads = int(nthreads)
        self.min_decision_margin = float(min_decision_margin)
        self.max_hamming = int(max_hamming)
        self.min_area_px2 = float(min_area_px2)
        self.min_sin_angle = float(min_sin_angle)
        self.duplicates = duplicates
        self.roi = roi if roi is not None else RoiConfig()
        self._planner = RoiPlanner(self.roi, self.quad_decimate)
        self._lock = threading.Lock()
        self._counts = _Counts()
        self._detector = self._create(self.quad_decimate)
        # the whole-image searches while no tag is in view (tag_roi's module docstring)
        td = float(self.roi.tagless_decimate)
        self._coarse_qd = td if td > self.quad_decimate else 0.0
        self._coarse: Any = None

    def _create(self, quad_decimate: float) -> Any:
        import pyapriltags  # the AprilTag 3 binding (never pupil-apriltags)

        det = pyapriltags.Detector(
            families=" ".join(self.families),
            nthreads=self.nthreads,
            quad_decimate=quad_decimate,
            quad_sigma=self.quad_sigma,
            refine_edges=int(self.refine_edges),
            decode_sharpening=self.decode_sharpening,
        )
        # pyapriltags 3.4.3.1 stores int(decode_sharpening) (0.25 -> 0, no sharpening): set the
        # C field (a double) directly so the requested value takes effect.
        ptr: Any = det.tag_detector_ptr
        ptr.contents.decode_sharpening = self.decode_sharpening
        return make_raw_detector(det)  # the same C calls without pyapriltags' per-detection copies

    def __repr__(self) -> str:
        return (
            f"TagDetector(families={self.families}, quad_decimate={self.quad_decimate}, "
            f"quad_sigma={self.quad_sigma}, refine_edges={self.refine_edges}, "
            f"decode_sharpening={self.decode_sharpening}, nthreads={self.nthreads}, "
            f"min_decision_margin={self.min_decision_margin}, max_hamming={self.max_hamming}, "
            f"roi={self.roi})"
        )

    @property
    def counts(self) -> Mapping[str, int]:
        """Totals since creation: ``frames``, ``kept``, ``full_frames`` (searched in full; the rest
        in regions of interest), ``coarse_frames`` (no tag in view: searched only on the coarse
        image, where nothing was found), ``roi_edge_dropped`` and ``rejected_<reason>`` for each
        reason."""
        with self._lock:
            out = {"frames": self._counts.frames, "kept": self._counts.kept,
                   "full_frames": self._counts.full_frames, "coarse_frames": self._counts.coarse_frames,
                   "roi_edge_dropped": self._counts.roi_edge_dropped}
            out.update({f"rejected_{k}": v for k, v in self._counts.rejected.items()})
        return MappingProxyType(out)

    def detect(self, image: NDArray[np.uint8], t_ns: int, camera: str,
               expected: Mapping[tuple[str, int], NDArray[np.float64]] | None = None) -> TagDetectionsMessage:
        """Detect tags in a grayscale uint8 image (H, W): corners in the OpenCV pixel convention.

        ``expected``: the tags the caller predicts in view, corners (4, 2) by (family, id) (from
        the tag map and a predicted pose: :class:`~tagvio.frontend.tag_roi.MapTagProjector`),
        searched around those corners (:meth:`~tagvio.frontend.tag_roi.RoiPlanner.plan`)."""
        return self.detect_with_report(image, t_ns, camera, expected).message

    def detect_with_report(
        self, image: NDArray[np.uint8], t_ns: int, camera: str,
        expected: Mapping[tuple[str, int], NDArray[np.float64]] | None = None,
    ) -> TagDetectionReport:
        """Like :meth:`detect`, plus rejection counts by reason, decision margins and a status."""
        img = _check_image(image, camera, t_ns)
        rejected = dict.fromkeys(REJECTION_REASONS, 0)
        shape = (int(img.shape[0]), int(img.shape[1]))
        if img.size == 0 or int(img.min()) == int(img.max()):
            msg = TagDetectionsMessage(int(t_ns), str(camera), ())
            self._account(0, rejected, True, 0)
            with self._lock:
                self._planner.update(str(camera), int(t_ns), shape, None, {}, False)
            return TagDetectionReport(msg, MappingProxyType(rejected), (), (), "blank_image")
        with self._lock:
            rects = self._planner.plan(str(camera), int(t_ns), shape, expected)
            coarse = (rects is None and bool(self._coarse_qd)
                      and self._planner.tagless(str(camera), int(t_ns), shape))
            if coarse:
                if self._coarse is None:
                    self._coarse = self._create(self._coarse_qd)
                quads = self._coarse.detect(img)
                if quads:  # a tag in view again: its regions at the detector's own decimation
                    c = np.array([d.corners for d in quads], dtype=np.float64).reshape(-1, 4, 2)
                    rects = self._planner.coarse_regions(c - APRILTAG_PIXEL_OFFSET, shape)
                    coarse = False
            raw = [] if coarse else self._search(img, rects)
        edge_dropped = 0
        candidates: list[tuple[TagDetection, float, int]] = []
        # every detection's corners at once: the offset into the OpenCV convention and the
        # region's origin, the finiteness and the bounds for the region-edge test
        n = len(raw)
        allc = np.array([d.corners for d, _ in raw], dtype=np.float64).reshape(n, 4, 2)
        allc -= APRILTAG_PIXEL_OFFSET
        origins = [(0, 0) if r is None else (r[0], r[1]) for _, r in raw]
        allc += np.array(origins, dtype=np.float64).reshape(n, 1, 2)
        allc.setflags(write=False)
        finite: list[bool] = np.asarray(np.isfinite(allc.reshape(n, 8)).all(axis=1)).tolist()
        lo: list[list[float]] = allc.min(axis=1).tolist()
        hi: list[list[float]] = allc.max(axis=1).tolist()
        for k, (d, rect) in enumerate(raw):
            corners = allc[k]
            if rect is not None and self._planner.bounds_near_edge(lo[k], hi[k], rect, shape):
                edge_dropped += 1
                continue
            if not finite[k]:  # NaN or inf anywhere
                rejected["nan_corners"] += 1
                continue
            if int(d.hamming) > self.max_hamming:
                rejected["hamming"] += 1
                continue
            if float(d.decision_margin) < self.min_decision_margin:
                rejected["decision_margin"] += 1
                continue
            if quad_degeneracy(corners, self.min_area_px2, self.min_sin_angle) is not None:
                rejected["degenerate"] += 1
                continue
            fam = d.tag_family.decode() if isinstance(d.tag_family, bytes) else str(d.tag_family)
            candidates.append(
                (TagDetection(fam, int(d.tag_id), corners), float(d.decision_margin), int(d.hamming))
            )
        keep = self._resolve_duplicates(candidates, rejected)
        dets = tuple(candidates[i][0] for i in keep)
        msg = TagDetectionsMessage(int(t_ns), str(camera), dets)
        self._account(len(dets), rejected, rects is None and not coarse, edge_dropped, coarse)
        with self._lock:
            found = {(d.family, d.tag_id): d.corners for d in dets}
            self._planner.update(str(camera), int(t_ns), shape, rects, found, edge_dropped > 0, coarse)
        if dets:
            status = "ok"
        elif sum(rejected.values()):
            status = "all_rejected"
        else:
            status = "no_tags"
        return TagDetectionReport(
            msg,
            MappingProxyType(rejected),
            tuple(candidates[i][1] for i in keep),
            tuple(candidates[i][2] for i in keep),
            status,
        )

    def _resolve_duplicates(
        self, candidates: list[tuple[TagDetection, float, int]], rejected: dict[str, int]
    ) -> list[int]:
        """Indices of the candidates to keep, sorted by (family, id, first corner)."""
        groups: dict[tuple[str, int], list[int]] = {}
        for i, (det, _, _) in enumerate(candidates):
            groups.setdefault((det.family, det.tag_id), []).append(i)
        keep: list[int] = []
        for idx in groups.values():
            if len(idx) == 1 or self.duplicates == "keep_all":
                keep.extend(idx)
            elif self.duplicates == "keep_best":
                keep.append(max(idx, key=lambda i: candidates[i][1]))
                rejected["duplicate"] += len(idx) - 1
            else:
                rejected["duplicate"] += len(idx)

        def order(i: int) -> tuple[str, int, float, float]:
            d = candidates[i][0]
            return (d.family, d.tag_id, float(d.corners[0, 0]), float(d.corners[0, 1]))

        return sorted(keep, key=order)

    def _search(self, img: NDArray[np.uint8], rects: list[Rect] | None) -> list[tuple[Any, Rect | None]]:
        """The library's raw detections in the whole image (``rects`` None) or in each region,
        with the region they come from (their corners are relative to its origin)."""
        if rects is None:
            return [(d, None) for d in self._detector.detect(img)]
        out: list[tuple[Any, Rect | None]] = []
        for r in rects:
            out.extend((d, r) for d in self._detector.detect(np.ascontiguousarray(img[r[1]:r[3], r[0]:r[2]])))
        return out

    def _account(self, kept: int, rejected: Mapping[str, int], full: bool, edge_dropped: int,
                 coarse: bool = False) -> None:
        with self._lock:
            self._counts.frames += 1
            self._counts.kept += kept
            self._counts.full_frames += int(full)
            self._counts.coarse_frames += int(coarse)
            self._counts.roi_edge_dropped += edge_dropped
            for k, v in rejected.items():
                self._counts.rejected[k] += v


def _check_image(image: Any, camera: str, t_ns: int) -> NDArray[np.uint8]:
    arr = np.asarray(image)
    where = f"image of camera {camera!r} at t_ns={t_ns}"
    if arr.ndim != 2:
        raise DatasetError(
            f"TagDetector: {where} has shape {arr.shape}; give a grayscale (H, W) image "
            "(convert colour images with cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))"
        )
    if arr.dtype != np.uint8:
        raise DatasetError(
            f"TagDetector: {where} has dtype {arr.dtype}; give uint8 (scale 16-bit images to 8 bit)"
        )
    return arr
