"""The visual frontend's configuration (the run configuration's ``frontend.visual`` section).

Composed of the configurations of its parts: corner detection (:class:`FeatureConfig`, used by
:mod:`tagvio.frontend.features`), tracking (:class:`KltConfig`, :mod:`tagvio.frontend.tracker`),
reference patches (:class:`PatchConfig`, :mod:`tagvio.frontend.patches`), keyframes
(:mod:`tagvio.frontend.keyframes`) and new map points (:mod:`tagvio.mapping.new_points`). Here,
without OpenCV, so that reading a configuration (``tagvio run``'s start, before the matching
process is started) loads no image library; the modules that use them re-export them.
"""

from __future__ import annotations

from dataclasses import dataclass

from tagvio.errors import ConfigError
from tagvio.frontend.keyframes import KeyframePolicy
from tagvio.mapping.new_points import NewPointConfig
from tagvio.schema import setting

__all__ = ["FeatureConfig", "KltConfig", "PatchConfig", "StereoTrackConfig", "VisualConfig"]


@dataclass(frozen=True)
class FeatureConfig:
    """Extraction parameters (pixels unless stated)."""

    detector: str = setting("fast", choices=("fast", "gftt"), doc=
        "corner detector: `fast` (FAST) or `gftt` (Shi-Tomasi)")
    max_features: int = setting(200, lo=1, doc=
        "tracks wanted per image in total (new corners fill up to this)")
    grid_cols: int = setting(8, lo=1, doc="columns of the grid new corners are spread over")
    grid_rows: int = setting(5, lo=1, doc="rows of that grid")
    max_per_cell: int = setting(8, lo=1, doc="new corners per grid cell at most")
    min_distance_px: float = setting(15.0, lo=1.0, doc=
        "a new corner at least this far (px) from every track and other new corner")
    border_px: int = setting(16, lo=0, doc="no corner within this many pixels of the image border")
    fast_threshold: int = setting(15, lo=1, hi=255, doc="FAST's intensity threshold (gray levels)")
    gftt_quality: float = setting(0.01, gt=0.0, hi=1.0, doc=
        "Shi-Tomasi quality level (fraction of the best corner's score)")
    subpixel: bool = setting(True, 'refine new corners to sub-pixel positions')
    tag_margin_px: float = setting(8.0, lo=0.0, doc=
        "no corner on a detected tag or within this many pixels of it")

    def __post_init__(self) -> None:
        if self.detector not in ("fast", "gftt"):
            raise ConfigError(f"FeatureConfig: detector must be 'fast' or 'gftt', got {self.detector!r}")
        if self.max_features < 1 or self.grid_cols < 1 or self.grid_rows < 1 or self.max_per_cell < 1:
            raise ConfigError("FeatureConfig: max_features, grid_cols, grid_rows, max_per_cell must be >= 1")
        if self.min_distance_px < 1.0 or self.border_px < 0:
            raise ConfigError("FeatureConfig: min_distance_px must be >= 1 and border_px >= 0")


@dataclass(frozen=True)
class KltConfig:
    """``window_px`` (odd) search window, ``levels`` pyramid levels above the base, iteration
    limits, ``max_fb_error_px`` forward-backward tolerance (``backward_check``: whether to run the
    backward track at all), ``border_px`` margin inside the image, ``half_resolution``: track on
    the images reduced by 2 (window, levels and the KLT's epsilon then in half-image pixels;
    tolerances, margins and results in full-image pixels)."""

    window_px: int = setting(21, lo=5, doc=
        "KLT search window (odd, px; in half-image pixels with `half_resolution`)")
    levels: int = setting(3, lo=0, hi=8, doc="pyramid levels above the base (0..8)")
    max_iterations: int = setting(30, lo=1, doc="KLT iterations per level at most")
    epsilon: float = setting(0.01, gt=0.0, doc=
        "KLT stops once an iteration moves the point less than this (px)")
    max_fb_error_px: float = setting(1.0, gt=0.0, doc=
        "forward-backward tolerance (px): a track whose backward track misses its start by more is lost")
    border_px: float = setting(2.0, lo=0.0, doc="a track closer than this to the image border is lost (px)")
    min_eig_threshold: float = setting(1e-4, lo=0.0, doc=
        "OpenCV's minimum eigenvalue of the KLT's spatial gradient matrix (flat patches are lost)")
    backward_check: bool = setting(True, 'run the backward track (forward-backward check)')
    half_resolution: bool = setting(False,
        "track on the images reduced by 2 (window, levels and epsilon then in half-image pixels)")

    def __post_init__(self) -> None:
        if self.window_px < 5 or self.window_px % 2 == 0:
            raise ConfigError(f"KltConfig: window_px must be odd and >= 5, got {self.window_px}")
        if not 0 <= self.levels <= 8:
            raise ConfigError(f"KltConfig: levels must be in 0..8, got {self.levels}")
        if self.max_fb_error_px <= 0.0:
            raise ConfigError(f"KltConfig: max_fb_error_px must be positive, got {self.max_fb_error_px}")


@dataclass(frozen=True)
class PatchConfig:
    """``radius_px``: the patch is (2 r + 1)^2 pixels; Gauss-Newton stops after ``max_iterations``
    or when a step moves no pixel of the patch by more than (about) ``epsilon_px``; ``max_shift_px`` (distance
    from the KLT pixel), ``min_zncc`` (drop), ``reanchor_zncc`` and ``max_scale_change``
    (re-anchor); ``min_texture`` (gray levels RMS of the reference patch's gradient: flatter
    references are not refined, the KLT pixel is kept)."""

    enabled: bool = setting(True,
        "refine every track against its reference patch (where it was created or last re-anchored), so "
        "frame-to-frame errors do not accumulate")
    radius_px: int = setting(7, lo=2, hi=20, doc="the patch is (2 r + 1)^2 pixels (2..20)")
    max_iterations: int = setting(4, lo=1, doc="Gauss-Newton iterations of the refinement at most")
    epsilon_px: float = setting(0.1, gt=0.0, doc=
        "the refinement stops when a step moves no pixel of the patch by more than about this (px)")
    max_shift_px: float = setting(2.0, gt=0.0, doc=
        "a refined pixel farther than this from the KLT pixel loses the track (px)")
    min_zncc: float = setting(0.75, lo=-1.0, hi=1.0, doc=
        "a refined patch matching its reference worse than this (ZNCC) loses the track")
    reanchor_zncc: float = setting(0.9, lo=-1.0, hi=1.0, doc=
        "below this ZNCC the track is re-anchored (the current patch becomes its reference)")
    max_scale_change: float = setting(1.3, gt=1.0, doc=
        "a track whose patch scale changed by more than this factor is re-anchored (> 1)")
    min_texture: float = setting(2.0, lo=0.0, doc=
        "references flatter than this (gray levels RMS of the gradient) are not refined: the KLT pixel is "
        "kept")
    compiled: bool = setting(True,
        "run the refinement's Gauss-Newton loop compiled (numba, installed with tagvio; ~3x cheaper, "
        "pixels within ~0.02 px of the numpy path's); false: the numpy path")

    def __post_init__(self) -> None:
        if not 2 <= self.radius_px <= 20:
            raise ConfigError(f"PatchConfig: radius_px must be in 2..20, got {self.radius_px}")
        if self.max_iterations < 1:
            raise ConfigError(f"PatchConfig: max_iterations must be >= 1, got {self.max_iterations}")
        if not -1.0 <= self.min_zncc <= self.reanchor_zncc <= 1.0:
            raise ConfigError(
                f"PatchConfig: need -1 <= min_zncc <= reanchor_zncc <= 1, got {self.min_zncc}, "
                f"{self.reanchor_zncc}"
            )
        if self.max_scale_change <= 1.0:
            raise ConfigError(f"PatchConfig: max_scale_change must be > 1, got {self.max_scale_change}")
        if self.max_shift_px <= 0.0:
            raise ConfigError(f"PatchConfig: max_shift_px must be positive, got {self.max_shift_px}")


@dataclass(frozen=True)
class StereoTrackConfig:
    """Settings of the stereo lookup (:mod:`tagvio.frontend.stereo_tracks`; pixels, metres,
    degrees): the first camera's tracks searched in the other cameras of the same frame."""

    enabled: bool = setting(True, "look the first camera's tracks up in the other cameras (stereo)")
    klt: KltConfig = setting(
        default_factory=lambda: KltConfig(window_px=21, levels=3, max_fb_error_px=0.2),
        doc="the KLT from image a into image b (full resolution, forward-backward checked)")
    max_epipolar_px: float = setting(0.5, gt=0.0, doc=
        "largest distance of the found pixel from its epipolar line (px)")
    min_depth_m: float = setting(0.1, gt=0.0, doc=
        "nearest depth in camera a of the two rays' intersection (m)")
    max_depth_m: float = setting(100.0, gt=0.0, doc="farthest such depth (m)")
    seed_depth_m: float = setting(3.0, gt=0.0, doc=
        "the depth that seeds the search for points without a position (m)")
    max_axis_angle_deg: float = setting(60.0, gt=0.0, hi=180.0, doc=
        "camera pairs whose optical axes differ more are not searched (deg)")

    def __post_init__(self) -> None:
        if not 0.0 < self.min_depth_m < self.max_depth_m:
            raise ConfigError(
                "StereoTrackConfig: need 0 < min_depth_m < max_depth_m, "
                f"got {self.min_depth_m}, {self.max_depth_m}"
            )
        if not (self.max_epipolar_px > 0.0 and self.seed_depth_m > 0.0):
            raise ConfigError("StereoTrackConfig: max_epipolar_px and seed_depth_m must be positive")


@dataclass(frozen=True)
class VisualConfig:
    """Composed configuration of the visual frontend (pixels, intensities 0..255, nanoseconds)."""

    features: FeatureConfig = setting(default_factory=FeatureConfig, doc=
        "new corners: detection and spreading over the image")
    # KLT forward only at half resolution (11 px, 3 levels: the range of 21 px at full resolution,
    # a third of the cost): the reference patches check every track and refine it at full
    # resolution; with ``patches.enabled=False`` give ``klt=KltConfig()`` (full, forward-backward).
    klt: KltConfig = setting(
        default_factory=lambda: KltConfig(window_px=11, backward_check=False, half_resolution=True),
        doc="frame-to-frame tracking (pyramidal KLT); by default forward only at half resolution, the "
        "reference patches checking and refining every track at full resolution")
    patches: PatchConfig = setting(default_factory=PatchConfig, doc=
        "refinement of every track against its reference patch")
    keyframes: KeyframePolicy = setting(default_factory=KeyframePolicy, doc=
        "when a frame becomes a keyframe of the visual frontend (new corners, triangulation)")
    new_points: NewPointConfig = setting(default_factory=NewPointConfig, doc=
        "acceptance of triangulated map points")
    stereo: StereoTrackConfig = setting(default_factory=StereoTrackConfig, doc=
        "the first camera's tracks looked up in the other cameras of the frame (both views of a point)")
    essential_threshold_px: float = setting(1.5, gt=0.0, doc=
        "RANSAC threshold of the essential matrix between consecutive images (px)")
    pnp_threshold_px: float = setting(3.0, gt=0.0, doc=
        "RANSAC threshold of the PnP check of points with a position (px)")
    black_mean: float = setting(10.0, lo=0.0, hi=255.0, doc=
        "an image with a mean below this (gray levels) is skipped as black")
    saturated_mean: float = setting(245.0, lo=0.0, hi=255.0, doc=
        "an image with a mean above this is skipped as saturated")
    min_texture_std: float = setting(3.0, lo=0.0, doc=
        "an image with a standard deviation below this is skipped as textureless")
    descriptors: bool = setting(True, 'describe new corners with ORB (needed by the projection matcher)')
    max_keyframe_obs: int = setting(8, lo=2, doc="keyframe observations kept per track for triangulation")
    max_poses: int = setting(256, lo=1, doc="camera poses remembered (by time) for triangulation")
    lost_fraction: float = setting(0.2, lo=0.0, hi=1.0, doc=
        "frame status `tracking_lost` when fewer than this fraction of the previous tracks survive (0..1)")
    # "klt": every track by KLT. "projection": points with a position and a descriptor are found
    # by projecting them with the given pose and searching a window (descriptor + ratio test);
    # candidates (no position yet) still by KLT. Without a pose, KLT for all.
    matcher: str = setting("klt", choices=("klt", "projection"), doc=
        "`klt`: every track by KLT; `projection`: points with a "
        "position and a descriptor are searched around their predicted pixel among the image's ORB "
        "corners (candidates still by KLT)")
    projection_radius_px: float = setting(15.0, gt=0.0, doc=
        "projection matcher: search radius around the predicted pixel (px)")
    projection_max_hamming: int = setting(60, lo=0, hi=256, doc=
        "projection matcher: largest descriptor distance accepted (bits)")
    projection_ratio: float = setting(0.85, gt=0.0, hi=1.0, doc=
        "projection matcher: Lowe ratio of the best to the second-best distance")
    projection_keypoints: int = setting(1500, lo=1, doc=
        "projection matcher: ORB corners detected per image at most")
    keep_lost_points: bool = setting(True,
        "lost points with a position stay in the map (inactive; their earlier observations still "
        "constrain the window) until `point_window_ns`")
    point_window_ns: int | None = setting(2_000_000_000, lo=1, doc=
        "points unseen this long leave the map (ns; null: never)")
    projection_features: FeatureConfig = setting(
        default_factory=lambda: FeatureConfig(max_per_cell=40, min_distance_px=6.0),
        doc='projection matcher: corner detection of the searched image')

    def __post_init__(self) -> None:
        if self.matcher not in ("klt", "projection"):
            raise ConfigError(f"VisualConfig: matcher must be 'klt' or 'projection', got {self.matcher!r}")
        if not 0.0 <= self.lost_fraction <= 1.0:
            raise ConfigError(f"VisualConfig: lost_fraction must be in [0, 1], got {self.lost_fraction}")
