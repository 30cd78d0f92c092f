"""Estimator configuration: one frozen dataclass, validated, loadable from a YAML mapping.

Units are SI (seconds, metres, radians, pixels); noise densities are continuous-time.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from tagvio.errors import ConfigError

__all__ = ["OPTIMIZERS", "EstimatorConfig"]

OPTIMIZERS = ("gauss-newton", "levenberg-marquardt")  # estimator.window.Window.optimize


@dataclass(frozen=True)
class EstimatorConfig:
    """Options of the moving horizon estimator and the full batch.

    Window and solver
        ``batch_size``: states in the window (2..50). ``max_iterations``: solver iterations per
        update; ``batch_max_iterations``: for the full batch. ``optimizer``: ``gauss-newton``
        (default: Gauss-Newton steps while they lower the cost, then Levenberg-Marquardt) or
        ``levenberg-marquardt`` (gtsam's LM throughout). ``model_tol``: an update's Gauss-Newton
        iterations stop once a step lowered the cost by what its quadratic model predicted to
        within this fraction of the cost (a further step could gain about that; the next frame's
        update goes on from there, as a real-time iteration scheme does); or once the cost fell
        by less than 0.1 %. Measured on the simulator (``docs/estimator.md``, Solver): 1e-2 takes
        1.05-1.11 iterations per update instead of 1.45-1.58 at 1e-3 (estimator CPU 1.26x
        lower), the same ATE with tags in view, +6 % over visual-only stretches.
        ``keyframe_interval_s``: keyframe policy (0, the default: every frame is a keyframe). A
        frame less than this after the previous keyframe gets a state that is updated as the
        newest states and marginalized once ``non_keyframe_lag`` newer states exist (its
        information stays in the prior); only keyframes count towards ``batch_size``, so the
        window spans about ``batch_size * keyframe_interval_s``. Every state, keyframe or not, is
        output once in ``StepResult.marginalized``, in time order. ``vo_keyframe_interval_s``:
        the interval used instead when map points are in the estimator (``pipeline.vo.vo_estimator``;
        0, every frame a keyframe, by default: a keyframe window with landmarks cost 2.5x).
    Tag corners
        ``pixel_sigma_px``: corner noise (1 sigma, px). ``huber_k``: Huber threshold in sigmas,
        applied per corner. ``min_tag_side_px``: shorter detections are degenerate and skipped.
    Static parameters
        ``estimate_extrinsics``: camera names whose T_b_c is estimated (others fixed), with a
        prior of ``extrinsic_prior_sigma_rot_rad`` / ``extrinsic_prior_sigma_pos_m`` around the
        calibration. ``extrinsics_unknown``: camera names whose T_b_c is not known at all (the
        calibration's is ignored): initialized from the data (:mod:`tagvio.estimator.extrinsic_init`:
        PnP on tags of known or estimated pose in frames whose body pose other cameras fix), then
        estimated with a very weak prior; until then their detections are held back (counted as
        ``detections_held_extrinsics_unknown``). ``estimate_unknown_tags``: tags seen but not in
        the tag map are estimated (initialized from PnP at first sight); else their detections are
        skipped and counted.
        ``tag_size_m``: edge length of tags not in the tag map (default: the map's size when all
        its tags share one; without either, unknown tags are skipped and counted).
        ``tag_sizes_m``: ``{tag id: edge length}`` of tags not in the map whose size differs from
        ``tag_size_m`` (any family; TagSLAM's per-tag sizes of tags without a pose).
        ``tag_map_gravity_aligned``: True: the map's z is up (gravity ``-z``, fixed); False or
        None: the gravity direction in the map frame is estimated (2 DoF).
        ``static_settle_s`` / ``extrinsic_settle_s``: a state observing a tag estimated online
        (an estimated extrinsic) younger than this is not marginalized yet (the window grows, up
        to 50 states), so the marginal prior is not linearized at the parameter's first guess.
        ``divergence_reproj_px``: when the newest frame's corners reproject worse than this (RMS)
        for 3 updates in a row, the estimator re-initializes (counted as ``divergences``).
    Camera-IMU time offset (needs an IMU)
        ``estimate_time_offset``: estimate ``t_d``, one offset shared by the cameras, in Kalibr's
        convention (``t_imu = t_cam + t_d``) on top of the calibration's ``timeshift_cam_imu``
        (already applied to the frame times): the corners of a frame at ``t`` were seen at
        ``t + t_d``. ``time_offset_s``: its initial value (the prior's centre);
        ``time_offset_sigma_s``: the prior's sigma. Off by default (no variable, no cost).
    IMU
        ``use_imu``: False runs without IMU even when the rig has one (the motion model below).
        ``bias_prior_sigma_gyro`` (rad/s), ``bias_prior_sigma_accel`` (m/s^2): prior on the
        first state's biases. ``max_imu_gap_s``: a longer hole in the IMU stream between two
        frames re-initializes the estimator. ``integration_sigma``: preintegration error.
    No IMU
        A random-walk pose process model between consecutive states: a between factor
        (identity) with sigmas ``motion_sigma_rot`` (rad/sqrt(s)) and ``motion_sigma_pos``
        (m/sqrt(s)) times sqrt(dt).
    Odometry (:mod:`tagvio.estimator.odometry`; frames with ``FrameMeasurements.odometry``)
        ``odometry_sigma_rot_rad`` (rad), ``odometry_sigma_pos_m`` (m): sigmas of each
        relative-pose measurement between consecutive states (gtsam's ``BetweenFactorPose3``).
    Initialization
        ``init_still_gyro_std`` (rad/s) and ``init_still_accel_std`` (m/s^2): the IMU is still
        over ``init_still_window_s`` when the sample standard deviations are below these.
        ``init_align_frames``: frames used by the visual-inertial alignment when moving.
        ``init_max_reproj_px``: the PnP pose of the first frame must reproject this well.
        ``prior_sigma_rot_rad`` / ``prior_sigma_pos_m`` / ``prior_sigma_vel``: the gauge and
        initial state priors. ``init_without_tags``: with an IMU, start without any tag once the
        IMU is still (world: the first pose, gravity-aligned, yaw 0, origin at the body), or,
        moving, from the visual frontend's tracks over ``init_vi_window_s`` (closed form,
        :mod:`tagvio.estimator.vi_init`; the world then is the first pose of that stretch).
    Zero-velocity updates (with an IMU; :mod:`tagvio.estimator.zupt`)
        ``zero_velocity_updates``: a new state taken at rest gets the prior ``v = 0`` (sigma
        ``zupt_velocity_sigma``, m/s). At rest: the map point tracks and tag corners seen in this
        frame and the previous one moved at most ``zupt_max_flow_px`` (median, raw pixels), the
        previous state's estimated speed is at most ``zupt_max_speed`` (m/s) and the mean specific
        force is gravity's (within 1 m/s^2).
    Map points (visual odometry; :mod:`tagvio.estimator.landmarks`)
        ``vo_pixel_sigma_px``: observation noise (px); ``vo_huber_k``: Huber threshold (sigmas,
        per observation); ``vo_chi2_gate``: squared error over ``vo_gate_sigma_px``^2 (0.5 px: wider than the
        window's 0.25 px, for real tracks noisier than the simulator's) beyond which an observation
        is gated out (2 DoF; 9.21 = 99 %); ``vo_min_views``: states observing a point before it
        becomes a variable; ``vo_min_parallax_deg``: the angle their rays must span;
        ``vo_landmark_prior_sigma_m``: a weak prior at the point's map position (well-posedness);
        ``vo_max_landmarks``: bound on landmark variables;
        ``vo_marginalization``: ``marginalize`` (landmarks leave with their first observing state,
        into the prior), ``keep`` (landmarks stay while observed in the window), ``drop`` (their
        observations of the leaving state are dropped: sparse prior) or ``condition`` (those
        observations join a prior on the landmark alone, the state held at its estimate);
        ``vo_conditioned_sigma_px``: their pixel sigma there (``condition``);
        ``vo_condition_refresh``: a landmark's prior in the problem is replaced once its
        conditioned information grew by this fraction (trace) since the prior was made, or while
        it has two or fewer observing states left (0, the default: at every step; 0.25: 1.11x
        less estimator CPU, ATE +10 % over visual-only stretches, docs/vo.md).
    """

    batch_size: int = 8
    keyframe_interval_s: float = 0.2
    vo_keyframe_interval_s: float = 0.0
    non_keyframe_lag: int = 12
    max_iterations: int = 5
    model_tol: float = 1e-2
    optimizer: str = "gauss-newton"
    batch_max_iterations: int = 50
    pixel_sigma_px: float = 1.0
    huber_k: float = 2.0
    min_tag_side_px: float = 4.0
    estimate_extrinsics: tuple[str, ...] = ()
    extrinsics_unknown: tuple[str, ...] = ()
    extrinsic_prior_sigma_rot_rad: float = 0.05
    extrinsic_prior_sigma_pos_m: float = 0.05
    estimate_unknown_tags: bool = True
    tag_size_m: float | None = None
    tag_sizes_m: Mapping[int, float] = dataclasses.field(default_factory=dict)
    static_settle_s: float = 1.0
    init_settle_s: float = 2.5
    divergence_reproj_px: float = 20.0
    extrinsic_settle_s: float = 3.0
    tag_map_gravity_aligned: bool | None = None
    use_imu: bool = True
    bias_prior_sigma_gyro: float = 0.01
    bias_prior_sigma_accel: float = 0.1
    max_imu_gap_s: float = 0.5
    integration_sigma: float = 1e-4
    motion_sigma_rot: float = 1.0
    motion_sigma_pos: float = 1.0
    odometry_sigma_rot_rad: float = 0.01
    odometry_sigma_pos_m: float = 0.01
    init_still_gyro_std: float = 0.03
    init_still_accel_std: float = 0.2
    init_still_window_s: float = 0.25
    init_align_frames: int = 8
    init_max_reproj_px: float = 5.0
    prior_sigma_rot_rad: float = 1e-3
    prior_sigma_pos_m: float = 1e-3
    prior_sigma_vel: float = 1.0
    init_without_tags: bool = False
    init_vi_window_s: float = 1.5
    zero_velocity_updates: bool = True
    zupt_max_flow_px: float = 0.3
    zupt_max_speed: float = 0.1
    zupt_velocity_sigma: float = 0.01
    vo_pixel_sigma_px: float = 0.25
    vo_huber_k: float = 1.345
    vo_chi2_gate: float = 9.21
    vo_gate_sigma_px: float = 0.5
    vo_min_views: int = 2
    vo_max_landmarks: int = 400
    vo_marginalization: str = "condition"
    vo_min_parallax_deg: float = 1.0
    vo_landmark_prior_sigma_m: float = 1.0
    vo_conditioned_sigma_px: float = 0.5
    vo_condition_refresh: float = 0.0
    estimate_time_offset: bool = False
    time_offset_s: float = 0.0
    time_offset_sigma_s: float = 0.01

    def __post_init__(self) -> None:
        if not isinstance(self.batch_size, int) or not 2 <= self.batch_size <= 50:
            raise ConfigError(f"estimator.batch_size must be an integer in 2..50, got {self.batch_size!r}")
        for name in ("max_iterations", "batch_max_iterations", "init_align_frames", "non_keyframe_lag"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ConfigError(f"estimator.{name} must be a positive integer, got {v!r}")
        if self.init_align_frames < 3:
            raise ConfigError(f"estimator.init_align_frames must be >= 3, got {self.init_align_frames}")
        positive = (
            "pixel_sigma_px",
            "huber_k",
            "model_tol",
            "extrinsic_prior_sigma_rot_rad",
            "extrinsic_prior_sigma_pos_m",
            "bias_prior_sigma_gyro",
            "bias_prior_sigma_accel",
            "max_imu_gap_s",
            "integration_sigma",
            "motion_sigma_rot",
            "motion_sigma_pos",
            "odometry_sigma_rot_rad",
            "odometry_sigma_pos_m",
            "init_still_gyro_std",
            "init_still_accel_std",
            "init_still_window_s",
            "init_max_reproj_px",
            "init_vi_window_s",
            "zupt_max_flow_px",
            "zupt_max_speed",
            "zupt_velocity_sigma",
            "prior_sigma_rot_rad",
            "prior_sigma_pos_m",
            "prior_sigma_vel",
            "static_settle_s",
            "extrinsic_settle_s",
            "divergence_reproj_px",
            "vo_pixel_sigma_px",
            "vo_huber_k",
            "vo_chi2_gate",
            "vo_gate_sigma_px",
            "vo_min_parallax_deg",
            "vo_landmark_prior_sigma_m",
            "vo_conditioned_sigma_px",
            "time_offset_sigma_s",
        )
        for name in positive:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ConfigError(f"estimator.{name} must be a positive number, got {v!r}")
            object.__setattr__(self, name, float(v))
        if (
            isinstance(self.min_tag_side_px, bool)
            or not isinstance(self.min_tag_side_px, (int, float))
            or not self.min_tag_side_px >= 0
        ):
            raise ConfigError(f"estimator.min_tag_side_px must be >= 0, got {self.min_tag_side_px!r}")
        v = self.vo_condition_refresh
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
            raise ConfigError(f"estimator.vo_condition_refresh must be a number >= 0, got {v!r}")
        object.__setattr__(self, "vo_condition_refresh", float(v))
        for name in ("estimate_extrinsics", "extrinsics_unknown"):
            ext = getattr(self, name)
            if isinstance(ext, str):
                ext = tuple(s.strip() for s in ext.split(",") if s.strip())
            if not isinstance(ext, (tuple, list)) or not all(isinstance(s, str) and s for s in ext):
                raise ConfigError(f"estimator.{name} must be a list of camera names, got {ext!r}")
            object.__setattr__(self, name, tuple(ext))
        for name in ("keyframe_interval_s", "vo_keyframe_interval_s", "init_settle_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ConfigError(f"estimator.{name} must be a number >= 0 (s), got {v!r}")
            object.__setattr__(self, name, float(v))
        if self.tag_size_m is not None:
            v = self.tag_size_m
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ConfigError(f"estimator.tag_size_m must be a positive length (m) or null, got {v!r}")
            object.__setattr__(self, "tag_size_m", float(v))
        sizes = self.tag_sizes_m
        if not isinstance(sizes, Mapping):
            raise ConfigError(f"estimator.tag_sizes_m must map tag ids to sizes (m), e.g. {{7: 0.1}}, "
                              f"got {sizes!r}")
        clean: dict[int, float] = {}
        for k, v in sizes.items():
            if isinstance(k, bool) or not isinstance(k, int) or k < 0:
                raise ConfigError(f"estimator.tag_sizes_m: key {k!r} must be a tag id (an integer >= 0)")
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ConfigError(f"estimator.tag_sizes_m: tag {k} must have a positive size (m), got {v!r}")
            clean[int(k)] = float(v)
        object.__setattr__(self, "tag_sizes_m", clean)
        for name in ("vo_min_views", "vo_max_landmarks"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < (2 if name == "vo_min_views" else 1):
                raise ConfigError(f"estimator.{name} must be an integer >= "
                                  f"{2 if name == 'vo_min_views' else 1}, got {v!r}")
        if self.optimizer not in OPTIMIZERS:
            raise ConfigError(
                f"estimator.optimizer must be 'gauss-newton' or 'levenberg-marquardt', got {self.optimizer!r}"
            )
        if self.vo_marginalization not in ("drop", "marginalize", "keep", "condition"):
            raise ConfigError(
                "estimator.vo_marginalization must be 'drop', 'marginalize', 'keep' or 'condition', "
                f"got {self.vo_marginalization!r}"
            )
        v = self.time_offset_s
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or abs(v) > 1.0:
            raise ConfigError(f"estimator.time_offset_s must be a number in -1..1 (s), got {v!r}")
        object.__setattr__(self, "time_offset_s", float(v))
        for name in ("estimate_unknown_tags", "use_imu", "init_without_tags", "estimate_time_offset",
                     "zero_velocity_updates"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"estimator.{name} must be true or false, got {getattr(self, name)!r}")
        if self.tag_map_gravity_aligned is not None and not isinstance(self.tag_map_gravity_aligned, bool):
            raise ConfigError(
                "estimator.tag_map_gravity_aligned must be true, false or null, "
                f"got {self.tag_map_gravity_aligned!r}"
            )

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], source: str = "<dict>") -> EstimatorConfig:
        """Build from a mapping (e.g. the ``estimator:`` section of a YAML file).

        Unknown keys raise :class:`ConfigError` naming ``source`` and the key; lists become tuples.
        """
        if not isinstance(d, Mapping):
            raise ConfigError(
                f"{source}: the estimator configuration must be a mapping, got {type(d).__name__}"
            )
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(str(k) for k in d if k not in names)
        if unknown:
            raise ConfigError(
                f"{source}: unknown estimator option(s) {', '.join(unknown)}; "
                f"known options: {', '.join(sorted(names))}"
            )
        kwargs: dict[str, Any] = {}
        for k, v in d.items():
            kwargs[str(k)] = tuple(v) if isinstance(v, list) else v
        try:
            return cls(**kwargs)
        except ConfigError as e:
            raise ConfigError(f"{source}: {e}") from None

    def to_dict(self) -> dict[str, Any]:
        """The options as a plain mapping (tuples as lists), e.g. for ``summary.json``."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            out[f.name] = list(v) if isinstance(v, tuple) else (dict(v) if isinstance(v, Mapping) else v)
        return out
