"""Estimator configuration: one frozen dataclass, validated, loadable from a YAML mapping.

Units are SI (seconds, metres, radians, pixels); noise densities are continuous-time.
"""

from __future__ import annotations

import dataclasses
import difflib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

from tagvio import schema
from tagvio.errors import ConfigError
from tagvio.estimator.config_checks import (
    CORNER_FACTORS,
    ODOMETRY_NOISE,
    OPTIMIZERS,
    RETIRED_VO_POLICIES,
    check_estimator_config,
)
from tagvio.schema import setting

__all__ = ["CORNER_FACTORS", "OPTIMIZERS", "RETIRED_VO_POLICIES", "EstimatorConfig"]

def _camera_names(value: Any, ctx: schema.Context, key: str) -> Any:
    """``estimate_extrinsics`` / ``extrinsics_unknown``: a list (or ``cam0,cam1``) of camera names,
    checked by :class:`EstimatorConfig` itself (its message names the key and what to write)."""
    return tuple(value) if isinstance(value, list) else value


@dataclass(frozen=True)
class EstimatorConfig:
    """Options of the moving horizon estimator and the full batch.

    Every field is a key of the run configuration's ``estimator`` section: its default, allowed
    values and meaning are the field's :func:`~tagvio.schema.setting` (docs/config.md is generated
    from them, so the reference cannot disagree with the code). The checks below couple keys or
    keep the messages the estimator has always given; the notes here say how the keys work together.

    Window and solver
        ``batch_size``: states in the window (2..50). ``max_iterations``: solver iterations per
        update; ``batch_max_iterations``: for the full batch (each stage); ``batch_huber_k`` and
        ``batch_outlier_px``: its second stage (:mod:`tagvio.estimator.batch_refit`). ``optimizer``:
        ``gauss-newton`` (default: Gauss-Newton steps while they lower the cost, then
        Levenberg-Marquardt) or ``levenberg-marquardt`` (gtsam's LM throughout). ``model_tol``: an
        update's Gauss-Newton iterations stop once a step lowered the cost by what its quadratic model
        predicted to within this fraction of the cost (a further step could gain about that; the next
        frame's update goes on from there, as a real-time iteration scheme does); or once the cost
        fell by less than 0.1 %. Measured on the simulator (``docs/estimator.md``, Solver): 1e-2 takes
        1.05-1.11 iterations per update instead of 1.45-1.58 at 1e-3 (estimator CPU 1.26x lower), the
        same ATE with tags in view, +6 % over visual-only stretches. ``keyframe_interval_s``: keyframe
        policy (0: every frame is a keyframe). A frame less than this after the previous keyframe gets
        a state that is updated as the newest states and marginalized once ``non_keyframe_lag`` newer
        states exist (its information stays in the prior); only keyframes count towards
        ``batch_size``, so the window spans about ``batch_size * keyframe_interval_s``. Every state,
        keyframe or not, is output once in ``StepResult.marginalized``, in time order.
        ``vo_keyframe_interval_s``: the interval used instead when map points are in the estimator
        (``pipeline.vo.vo_estimator``; 0, every frame a keyframe, by default: a keyframe window with
        landmarks cost 2.5x).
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
        ``tag_boards``: boards of unknown pose whose tags' poses on the board are known, each
        estimated as one rigid body (:mod:`tagvio.estimator.boards`).
        ``tag_map_gravity_aligned``: True: the map's z is up (gravity ``-z``, fixed); False or
        None: the gravity direction in the map frame is estimated (2 DoF).
        ``static_settle_s`` / ``extrinsic_settle_s``: a state observing a tag estimated online
        (an estimated extrinsic) younger than this is not marginalized yet (the window grows, up
        to 50 states), so the marginal prior is not linearized at the parameter's first guess.
        ``divergence_reproj_px``: when the newest frame's corners reproject worse than this (RMS)
        for 3 updates in a row, the estimator re-initializes (counted as ``divergences``).
    Camera intrinsics
        ``estimate_intrinsics``: camera names whose intrinsics (fx, fy, cx, cy and the distortion
        coefficients of their model) are estimated, one block per camera
        (:mod:`tagvio.estimator.intrinsics`), with a prior of ``intrinsics_prior_sigma_px`` (px, on
        fx, fy, cx, cy) and ``intrinsics_prior_sigma_dist`` (on each coefficient) around the
        calibration. Off by default (the calibration is a constant).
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
        ``odometry_noise``: ``fixed`` (those sigmas) or ``adaptive`` (TagSLAM's: the deviation of
        each relative pose from the previous one's constant velocity, clamped to
        ``odometry_accel_min_mps2 * dt^2`` .. ``odometry_accel_max_mps2 * dt^2`` (position) and
        ``odometry_angular_accel_min_radps2`` .. ``_max_radps2`` times ``dt^2`` (rotation)).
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
        ``prestart_buffer_s``: the frames with tags that wait for the start are kept this long
        (seconds before the newest; older ones are counted as ``prestart_frames_beyond_bound``)
        and solved once the estimator has started (:mod:`tagvio.estimator.prestart`); 0: off.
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
        is gated out (2 DoF; 9.21 = 99 %); ``vo_min_views``: observations of a point (by any
        camera, at any states) before it becomes a variable; ``vo_min_parallax_deg``: the angle
        their rays must span; ``vo_stereo_init``: candidates seen by two cameras at one state are
        triangulated from that stereo pair (:mod:`tagvio.estimator.stereo_init`);
        ``vo_landmark_prior_sigma_m``: a weak prior at the point's map position (well-posedness);
        ``vo_max_landmarks``: bound on landmark variables;
        ``vo_marginalization``: ``condition`` (the leaving state's observations join a prior on
        the landmark alone, the state held at its estimate) or ``marginalize`` (landmarks leave
        with their first observing state, into the prior);
        ``vo_conditioned_sigma_px``: their pixel sigma there (``condition``);
        ``vo_condition_refresh``: a landmark's prior in the problem is replaced once its
        conditioned information grew by this fraction (trace) since the prior was made, or while
        it has two or fewer observing states left (0, the default: at every step; 0.25: 1.11x
        less estimator CPU, ATE +10 % over visual-only stretches, docs/vo.md).
    """

    # the checks of __post_init__ (their messages name the key) validate every value: the schema
    # converts lists to tuples and reads the keys, types and defaults for the docs
    __schema_checks_values__: ClassVar[bool] = False

    batch_size: int = setting(8, lo=2, hi=50, doc=
        "states in the window (2..50); keyframes only when `keyframe_interval_s` > 0")
    keyframe_interval_s: float = setting(0.2, lo=0.0, doc=
        "keyframe policy (docs/estimator.md): the window holds `batch_size` keyframes, one at least this "
        "long (s, less half a frame period) after the previous; the frames between get states too, "
        "marginalized once `non_keyframe_lag` newer states exist, and output (`trajectory.tum`) by "
        "back-substitution once the keyframes around them left. Measured over 8 simulated seeds (12 s, N "
        "= 8): 1.05x of the batch's ATE on average, at most 1.17x; 0 (every frame a keyframe, the "
        "thesis's window): 1.22x, at most 1.42x")
    vo_keyframe_interval_s: float = setting(0.0, lo=0.0, doc=
        "the keyframe interval of the visual odometry modes (`tags+vo`, `vo`), used instead of "
        "`keyframe_interval_s` when map points are in the estimator. Measured (rendered `tags-sparse`, 10 "
        "s, tags+vo, sequential): every frame a keyframe: ATE 4.5 mm, estimator median 12 ms; keyframes "
        "0.2 s: 3.8 mm, about 2.5x the time (31 ms with 80 landmarks)")
    non_keyframe_lag: int = setting(12, lo=1, doc=
        "newer states before a non-keyframe state is marginalized. With tags and IMU 2-12 give the same "
        "ATE (a tags-only run may set 2-4: a smaller window); 12 gives map points first seen in a "
        "non-keyframe more observations under `vo_marginalization: marginalize` (docs/estimator.md)")
    max_iterations: int = setting(5, lo=1, doc="solver iterations per update (at most)")
    model_tol: float = setting(1e-2, gt=0.0, doc=
        "an update's Gauss-Newton iterations stop once a step's decrease matched its quadratic model's "
        "prediction to this fraction of the cost (docs/estimator.md, Solver): 1.05-1.11 iterations per "
        "update instead of 1.45-1.58 at 0.001, estimator CPU 1.26x lower; ATE the same with tags in view, "
        "+6 % on average over visual-only stretches")
    optimizer: str = setting("gauss-newton", kind="`gauss-newton`, `levenberg-marquardt`", doc=
        "`gauss-newton` (Gauss-Newton steps while each lowers the cost, then Levenberg-Marquardt from the "
        "last good values; counted as `optimizer_fallbacks`) or `levenberg-marquardt` (gtsam's LM "
        "throughout)")
    batch_max_iterations: int = setting(50, lo=1, doc="iterations of the full batch (each of its two stages)")
    batch_huber_k: float | None = setting(None, gt=0.0, doc=
        "the full batch's second stage: Huber threshold of the corner factors in sigmas; null: plain "
        "least squares, the maximum likelihood fit under Gaussian corner noise (docs/estimator.md, "
        "Full batch)")
    batch_outlier_px: float | None = setting(10.0, gt=0.0, doc=
        "the full batch's second stage leaves out each detection with a corner reprojecting beyond this "
        "(px) after the first, robust stage (counted as `batch_detections_rejected`); null: none, the "
        "second stage is then the least-squares fit of every corner. Measured on TagSLAM's real cases "
        "after the first stage: largest corner error 0.40 px (test_16), 7.6 px (test_23). On EuRoC's "
        "AprilGrid stereo excerpt (30 frames) the batch's cam0-cam1 baseline lands within 3 mm of EuRoC's "
        "calibration at 10 px, 6.7 mm off with null; on TagSLAM's noisy test_7 null fits all corners at "
        "2.31 px RMS, 10 px at 3.52 px (median 0.40 -> 0.27 px); `tagvio import tagslam` writes null")
    pixel_sigma_px: float = setting(1.0, gt=0.0, doc="tag corner noise, 1 sigma (px)")
    huber_k: float = setting(2.0, gt=0.0, doc="Huber threshold in sigmas, per corner")
    corner_factors: str = setting("fused", choices=CORNER_FACTORS, doc=
        "tag corners in the window: `fused` (one Python factor per image, vectorized) or `builtin` "
        "(gtsam's C++ projection factor per corner, its known point a variable held by a tight prior; "
        "used where a corner's tag pose and the camera's intrinsics are fixed and no time offset is "
        "estimated, else the fused factor). The same cost and solution (to ~1e-9); on the simulator's "
        "default scene (27 tags a frame) `fused` took a third of the CPU (docs/estimator.md, Factors)")
    min_tag_side_px: float = setting(4.0, lo=0.0, doc=
        "detections with a shorter side are degenerate and skipped")
    estimate_extrinsics: tuple[str, ...] = setting((), parse=_camera_names, kind="list of camera names", doc=
        "cameras whose T_b_c is estimated (the others are fixed); `all` for every camera")
    extrinsics_unknown: tuple[str, ...] = setting((), parse=_camera_names, kind="list of camera names", doc=
        "cameras whose T_b_c is not known at all (e.g. missing from TagSLAM's `camera_poses.yaml`): the "
        "calibration's T_b_c is ignored; the camera's pose is found from the data (PnP on tags of known "
        "or estimated pose in frames where a camera of known pose sees tags too, 5 agreeing samples) and "
        "then estimated with a very weak prior (1 rad / 1 m). Until then its detections are held back "
        "(counted as `detections_held_extrinsics_unknown` in `summary.json`). At least one camera of the "
        "run must stay known (docs/estimator.md, \"Cameras without a known pose\")")
    extrinsic_prior_sigma_rot_rad: float = setting(0.05, gt=0.0, doc=
        "prior on estimated T_b_c around the calibration, rotation (rad)")
    extrinsic_prior_sigma_pos_m: float = setting(0.05, gt=0.0, doc="same, translation (m)")
    estimate_unknown_tags: bool = setting(True,
        "tags seen but not in the map are estimated from first sight (else skipped and counted)")
    tag_size_m: float | None = setting(None, gt=0.0, doc=
        "edge of tags not in the map; default the map's size when all its tags share one")
    tag_sizes_m: Mapping[int, float] = setting(default_factory=dict, doc=
        "`{tag id: edge length}` of tags not in the map whose size differs from `tag_size_m` (any family; "
        "TagSLAM's per-tag sizes of tags without a pose)")
    tag_boards: Mapping[str, Any] = setting(default_factory=dict, doc=
        "boards of unknown pose whose tags' poses on the board are known, each estimated as one rigid "
        "body: `{name: {sigma_pos_m, sigma_rot_rad, tags: {id: [x, y, z, qx, qy, qz, qw]}}}` (T_board_tag; "
        "the sigmas: each tag's noise on the board, default 0.001). When one tag of a board "
        "gets its variable, the others get theirs through the layout, tied to it by between factors of "
        "sqrt(2) times those sigmas; a tag is on one board, matched by id")
    static_settle_s: float = setting(1.0, gt=0.0, doc=
        "a state observing a tag estimated online that is younger than this (s) is not marginalized yet: "
        "the window grows (up to 50 states) so the prior is not linearized at the tag's first guess")
    init_settle_s: float = setting(2.5, lo=0.0, doc=
        "with an IMU, no state leaves the window during this long after the first state (up to 50 "
        "states), so biases and gravity settle before the first prior is linearized")
    divergence_reproj_px: float = setting(20.0, gt=0.0, doc=
        "when the newest frame's tag corners (RMS) or its map points (median, before the chi-square "
        "gate) reproject worse than this (px) for 3 updates in a row, the estimator re-initializes "
        "(counted as `divergences`)")
    extrinsic_settle_s: float = setting(3.0, gt=0.0, doc=
        "the same for an estimated extrinsic T_b_c or estimated intrinsics (s)")
    tag_map_gravity_aligned: bool | None = setting(None,
        "true: the map's z is up (gravity fixed to -z); false/null: gravity direction estimated")
    use_imu: bool = setting(True,
        "false: run without the IMU (random-walk pose model) even when the rig has one")
    bias_prior_sigma_gyro: float = setting(0.01, gt=0.0, doc=
        "prior on the first state's gyroscope bias (rad/s)")
    bias_prior_sigma_accel: float = setting(0.1, gt=0.0, doc=
        "prior on the first state's accelerometer bias (m/s^2)")
    max_imu_gap_s: float = setting(0.5, gt=0.0, doc=
        "a longer hole in the IMU between two frames re-initializes the estimator")
    integration_sigma: float = setting(1e-4, gt=0.0, doc="preintegration error")
    motion_sigma_rot: float = setting(1.0, gt=0.0, doc="no IMU: random-walk rotation sigma (rad/sqrt(s))")
    motion_sigma_pos: float = setting(1.0, gt=0.0, doc="no IMU: random-walk position sigma (m/sqrt(s))")
    odometry_sigma_rot_rad: float = setting(0.01, gt=0.0, doc=
        "with `source.topics.odometry`: sigma of each relative-pose measurement between consecutive "
        "states, rotation (rad, per axis of the earlier state's body frame)")
    odometry_sigma_pos_m: float = setting(0.01, gt=0.0, doc=
        "the same, translation (m, per axis of the earlier state's body frame)")
    odometry_noise: str = setting("fixed", choices=ODOMETRY_NOISE, doc=
        "`fixed`: the sigmas above; `adaptive` (TagSLAM's odometry noise): each relative pose's sigmas "
        "are how far it departs from the previous relative pose's constant velocity (position: the "
        "norm of `dp - v dt`, rotation: of `dtheta - w dt`), clamped between the floor and ceiling "
        "below times dt^2, so that a jump of the odometry weighs less")
    odometry_accel_min_mps2: float = setting(5.0, gt=0.0, doc=
        "adaptive odometry noise: position sigma at least this times dt^2 (m/s^2; TagSLAM's "
        "`odom_acceleration_noise_min`)")
    odometry_accel_max_mps2: float = setting(50.0, gt=0.0, doc=
        "adaptive odometry noise: position sigma at most this times dt^2 (m/s^2; TagSLAM's "
        "`odom_acceleration_noise_max`, 10x the floor by default; below the floor, the floor holds)")
    odometry_angular_accel_min_radps2: float = setting(5.0, gt=0.0, doc=
        "adaptive odometry noise: rotation sigma at least this times dt^2 (rad/s^2; TagSLAM's "
        "`odom_angular_acceleration_noise_min`)")
    odometry_angular_accel_max_radps2: float = setting(50.0, gt=0.0, doc=
        "adaptive odometry noise: rotation sigma at most this times dt^2 (rad/s^2; TagSLAM's "
        "`odom_angular_acceleration_noise_max`)")
    init_still_gyro_std: float = setting(0.03, gt=0.0, doc=
        "still detection: gyroscope std below this (rad/s)")
    init_still_accel_std: float = setting(0.2, gt=0.0, doc=
        "still detection: accelerometer std below this (m/s^2)")
    init_still_window_s: float = setting(0.25, gt=0.0, doc="still detection window (s)")
    init_align_frames: int = setting(8, lo=3, doc=
        "frames of the visual-inertial alignment when moving from the start")
    init_max_reproj_px: float = setting(5.0, gt=0.0, doc=
        "the first frame's PnP pose must reproject this well (px)")
    prior_sigma_rot_rad: float = setting(1e-3, gt=0.0, doc="gauge / initial state prior, rotation (rad)")
    prior_sigma_pos_m: float = setting(1e-3, gt=0.0, doc="gauge / initial state prior, position (m)")
    prior_sigma_vel: float = setting(1.0, gt=0.0, doc="initial velocity prior (m/s)")
    init_without_tags: bool = setting(False,
        "with an IMU, start without any tag: still (the IMU and, with tracks, the image: a constant "
        "velocity fools an IMU alone), the world is the first pose, gravity-aligned, yaw 0, origin at the "
        "body; moving, the closed-form visual-inertial start from the frontend's tracks "
        "(docs/estimator.md, Initialization)")
    prestart_buffer_s: float = setting(120.0, lo=0.0, doc=
        "the frames with tags that wait for the start are kept this long (s before the newest; older ones "
        "are counted as `prestart_frames_beyond_bound`) and solved once the estimator has started "
        "(docs/estimator.md, \"Frames before the start\"); 0: off")
    init_vi_window_s: float = setting(1.5, gt=0.0, doc=
        "seconds of feature tracks the moving start without tags uses (attempted every 4 frames once the "
        "tracks span it)")
    zero_velocity_updates: bool = setting(True,
        "with an IMU: a state taken at rest (the image still, the estimate slow, the IMU reading gravity "
        "alone) gets the prior v = 0, so the window does not drift while the body waits "
        "(docs/estimator.md)")
    zupt_max_flow_px: float = setting(0.3, gt=0.0, doc=
        "a still image: median motion (px) of the map point tracks and tag corners between the previous "
        "frame and this one at most this (at least 8 of them in one camera, else no update); also the "
        "start without tags' test of a still image")
    zupt_max_speed: float = setting(0.1, gt=0.0, doc=
        "at rest: the previous state's estimated speed (m/s) at most this")
    zupt_velocity_sigma: float = setting(0.01, gt=0.0, doc="sigma (m/s) of the zero-velocity prior")
    vo_pixel_sigma_px: float = setting(0.25, gt=0.0, doc=
        "map points (visual odometry modes): observation noise (px) in the window. 0.25 with the "
        "`condition` policy (docs/vo.md); the tracks are refined against their reference patch "
        "(docs/frontend.md: 0.04-0.08 px track error on the simulator); with `marginalize` 0.5 measured "
        "best")
    vo_huber_k: float = setting(1.345, gt=0.0, doc="map points: Huber threshold in sigmas, per observation")
    vo_chi2_gate: float = setting(9.21, gt=0.0, doc=
        "map points: squared error over `vo_gate_sigma_px`^2 beyond which an observation is gated out (2 "
        "DoF; 9.21 = 99 %)")
    vo_gate_sigma_px: float = setting(0.5, gt=0.0, doc=
        "map points: the pixel sigma of the chi-square gate (1.52 px with 9.21): the window weights "
        "observations with `vo_pixel_sigma_px` (0.25, tuned on the simulator's 0.05 px tracks) but gates "
        "them at 0.5 px, so that real tracks (EuRoC: 0.27 px median against ground-truth triangulation) "
        "are not gated out at 0.76 px")
    vo_min_views: int = setting(2, lo=2, doc=
        "map points: observations of a point (by any camera, at any states of the window) before it "
        "becomes a variable; a stereo rig gives two at one state")
    vo_max_landmarks: int = setting(400, lo=1, doc="map points: bound on landmark variables")
    vo_marginalization: str = setting("condition", kind="`condition`, `marginalize`", doc=
        "map points: `condition` (the leaving state's observations join a Gaussian prior on the landmark "
        "alone, the state held at its estimate: the landmark keeps its whole track, the states' prior "
        "stays sparse) or `marginalize` (landmarks leave with their first observing state, into the "
        "prior: the lower ATE after long stretches without tags). `keep` and `drop` were retired: they "
        "lost on every rendered scenario (docs/vo.md)")
    vo_min_parallax_deg: float = setting(1.0, gt=0.0, doc=
        "map points: the angle their rays must span (deg); for a stereo pair at one state the baseline "
        "seen from the point (1 deg: about 6 m for an 11 cm baseline)")
    vo_stereo_init: bool = setting(True,
        "map points: a candidate seen by two cameras at one state is triangulated from that pair and "
        "becomes a variable there, without waiting for motion (docs/vo.md, Stereo)")
    vo_landmark_prior_sigma_m: float = setting(1.0, gt=0.0, doc=
        "map points: a weak prior at the point's map position (m)")
    vo_conditioned_sigma_px: float = setting(0.5, gt=0.0, doc=
        "map points, `condition`: pixel sigma of an observation once its state left the window and it "
        "joined the landmark's prior (its information scaled by (`vo_pixel_sigma_px` / this)^2: "
        "conditioning ignores the left state's own uncertainty)")
    vo_condition_refresh: float = setting(0.0, lo=0.0, doc=
        "map points, `condition`: a landmark's prior in the problem is replaced once its conditioned "
        "information grew by this fraction (trace) since it was made, or while two or fewer observing "
        "states are left (0: at every step). 0.25: 81 % of the steps keep the prior, estimator CPU 1.11x "
        "lower, ATE +10 % on average over visual-only stretches (docs/vo.md)")
    estimate_time_offset: bool = setting(False,
        "estimate the camera-IMU time offset `t_d` (one shared by the cameras; needs an IMU) in Kalibr's "
        "convention `t_imu = t_cam + t_d`, on top of each camera's calibrated `timeshift_cam_imu` "
        "(docs/estimator.md, \"Camera-IMU time offset\"); `calibration.yaml` then holds the calibrated "
        "shift plus the estimate, `summary.json` the estimate under `static_parameters.time_offset_s`. "
        "Off: no variable, no cost")
    time_offset_s: float = setting(0.0, lo=-1.0, hi=1.0, doc=
        "initial value of `t_d` and centre of its prior (s, -1..1)")
    time_offset_sigma_s: float = setting(0.01, gt=0.0, doc="sigma of the prior on `t_d` (s)")
    estimate_intrinsics: tuple[str, ...] = setting((), parse=_camera_names, kind="list of camera names", doc=
        "cameras whose intrinsics (fx, fy, cx, cy and the distortion coefficients of their model: radtan "
        "k1, k2, p1, p2[, k3], equidistant k1..k4) are estimated, one block per camera, from the tag "
        "corners (and map points in the `vo` modes); `calibration.yaml` then holds the estimate, "
        "`summary.json` it under `static_parameters.intrinsics` (docs/estimator.md, \"Camera "
        "intrinsics\"). Off: the calibration is a constant")
    intrinsics_prior_sigma_px: float = setting(10.0, gt=0.0, doc=
        "sigma of the prior on fx, fy, cx, cy around the calibration (px)")
    intrinsics_prior_sigma_dist: float = setting(0.1, gt=0.0, doc=
        "sigma of the prior on each distortion coefficient around the calibration")

    def __post_init__(self) -> None:
        check_estimator_config(self)  # estimator/config_checks.py: types and ranges, normalized

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], source: str = "<dict>") -> EstimatorConfig:
        """Build from a mapping (e.g. the ``estimator:`` section of a YAML file), by the schema
        (:func:`tagvio.schema.parse`): unknown keys raise :class:`ConfigError` naming ``source``
        and the key; lists become tuples; types are checked, then the checks above."""
        if not isinstance(d, Mapping):
            raise ConfigError(
                f"{source}: the estimator configuration must be a mapping, got {type(d).__name__}"
            )
        names = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(str(k) for k in d if k not in names)
        if unknown:
            close = difflib.get_close_matches(unknown[0], names, n=1)
            hint = f" (did you mean {close[0]}?)" if close else ""
            raise ConfigError(
                f"{source}: unknown estimator option(s) {', '.join(unknown)}{hint}; "
                f"known options: {', '.join(sorted(names))}"
            )
        return schema.parse(cls, d, schema.Context(source), "estimator.")

    def to_dict(self) -> dict[str, Any]:
        """The options as a plain mapping (tuples as lists), e.g. for ``summary.json``."""
        return schema.to_dict(self)
