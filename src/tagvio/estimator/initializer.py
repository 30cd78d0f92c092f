"""Start (and restart) of the moving horizon estimator.

Policy (the estimator refuses to start, and says why in ``StepResult.status``, until it can):
1. A body pose: PnP (IPPE on the largest tag, refined on all) over the tags of known pose in one
   camera; without any (no tag map), the pose relative to the largest tag of known size.
2. Without IMU: start right away (the first pose is the world without a tag map).
3. With IMU, still (gyro/accel standard deviations over ``init_still_window_s`` below the
   thresholds): velocity zero, gyroscope bias = the mean rate, gravity = minus the mean specific
   force rotated into the world.
4. With IMU, moving: collect ``init_align_frames`` PnP poses (of the same anchor tag without a
   map), preintegrate the IMU between them and solve velocities and gravity by least squares
   (:func:`~tagvio.estimator.init.align_velocity_gravity`); |g| must come out within 15%.
The first state gets priors on velocity and biases; without a tag map also the gauge prior on its
pose (tight yaw and position, loose roll and pitch with IMU; tight everywhere without IMU).

:class:`Initializer` holds the progress of one start (the alignment's frames, the anchor tag, the
buffered tracks) and changes nothing else: :meth:`Initializer.attempt` returns an
:class:`InitialState` (the first state's values and priors, the anchor tag to create, the points
to seed) that the estimator installs (:meth:`~tagvio.estimator.horizon.Horizon.install`).
"""

from __future__ import annotations

import itertools
from collections import Counter
from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import NDArray

from tagvio.estimator.config import EstimatorConfig
from tagvio.estimator.imu import ImuBuffer
from tagvio.estimator.init import (
    align_velocity_gravity,
    anchor_tag_pose,
    pose_from_known_tags,
    still_imu,
    zero_yaw_tilt,
)
from tagvio.estimator.keys import GRAVITY, B, V, X
from tagvio.estimator.statics import StaticRegistry
from tagvio.estimator.types import FrameMeasurements, TagKey
from tagvio.estimator.vi_init import MAX_VELOCITY_SIGMA, TrackFrame, solve_vi_init
from tagvio.estimator.zupt import track_motion
from tagvio.io.calibration import CameraCalibration, SensorRig

__all__ = ["InitialState", "Initializer"]

FloatArray = NDArray[np.float64]

STILL_VELOCITY_SIGMA = 0.02  # m/s: prior on the velocity of a still start
GAUGE_TILT_SIGMA = 0.3  # rad: roll/pitch of the first pose without tag map (the IMU decides them)
GRAVITY_PRIOR_SIGMA = 0.3  # rad: weak prior on the initial gravity direction (keeps it determined)
VI_INIT_EVERY = 4  # frames between two attempts of the closed-form start (each ~0.1 s of CPU)
VI_INIT_NOISE_PX = 1.0  # track noise assumed by the closed-form start's velocity uncertainty


def _inv(T: FloatArray) -> FloatArray:
    return np.asarray(np.linalg.inv(T))


@dataclass(frozen=True)
class InitialState:
    """The first state of a run segment, as the start found it.

    ``values``: the state's variables (``X(index)``; with an IMU ``V``, ``B`` and, where gravity is
    estimated, ``GRAVITY``); ``priors``: their prior factors (velocity, biases, gravity; the gauge
    prior on the pose without a tag map); ``T_w_b``: the pose (the measurements' linearization
    point); ``how``: which start (``pose``, ``still``, ``aligned``, ``still_without_tags``,
    ``visual_inertial_without_tags``); ``g_init``: gravity (3,) of the start where it is estimated;
    ``anchor_tag``: ``(tag, size, T_w_t)`` of the tag the start measured the pose against without a
    tag map, to create as a tag estimated online at that pose; ``seed``: ``(point ids, p_w (N, 3))``
    of map points the start placed."""

    index: int
    t_ns: int
    T_w_b: FloatArray
    values: gtsam.Values
    priors: tuple[gtsam.NonlinearFactor, ...]
    how: str
    g_init: FloatArray | None = None
    anchor_tag: tuple[TagKey, float, FloatArray] | None = None
    seed: tuple[NDArray[np.int64], FloatArray] | None = None


@dataclass(frozen=True)
class _Start:
    """The start's estimate of the first state, before it becomes values and priors."""

    T_w_b: FloatArray
    v_w: FloatArray
    b_g: FloatArray
    g_dir: FloatArray | None
    still: bool
    how: str
    velocity_sigma: float | None = None
    anchor_tag: tuple[TagKey, float, FloatArray] | None = None
    seed: tuple[NDArray[np.int64], FloatArray] | None = None


class Initializer:
    """The start of one run segment (a re-initialization makes a new one): call :meth:`attempt`
    with each frame until it returns an :class:`InitialState`."""

    def __init__(self, config: EstimatorConfig, rig: SensorRig, imu: ImuBuffer,
                 params: gtsam.PreintegrationCombinedParams | None, use_imu: bool, estimate_gravity: bool,
                 g_mag: float) -> None:
        self.config = config
        self.rig = rig
        self.imu = imu
        self.params = params  # the IMU preintegration parameters (None without IMU)
        self.use_imu = use_imu
        self.estimate_gravity = estimate_gravity
        self.g_mag = g_mag
        self._align: list[tuple[int, FloatArray]] = []  # (t_ns, T_a_b) for the alignment
        self._anchor: TagKey | None = None  # the alignment's tag without a tag map
        self._vi_frames: list[tuple[str, TrackFrame]] = []  # (camera, tracks) for a start without tags
        self._vi_attempt = 0

    def attempt(self, frame: FrameMeasurements, statics: StaticRegistry, index: int,
                counts: Counter[str]) -> tuple[InitialState | None, str]:
        """The first state (``index``) at ``frame``, or None and why not yet (``statics`` is read
        only; the start's anchor tag comes back in the :class:`InitialState`)."""
        start, why = self._find(frame, statics, counts)
        if start is None:
            return None, why
        return self._initial_state(start, frame, index, bool(statics.map_tag_keys)), ""

    # ------------------------------------------------------------------------- the starts

    def _find(self, frame: FrameMeasurements, st: StaticRegistry,
              counts: Counter[str]) -> tuple[_Start | None, str]:
        cfg = self.config
        if frame.n_tag_detections == 0:
            if cfg.init_without_tags and self.use_imu and not st.map_tag_keys:
                return self._still_without_tags(frame, counts)
            return None, "waiting for a frame with tag detections"
        has_known = bool(st.map_tag_keys)
        anchor: tuple[TagKey, float] | None = None
        if has_known:
            fix, why = pose_from_known_tags(frame, st, cfg.min_tag_side_px, cfg.init_max_reproj_px)
            if fix is None:
                seen = sorted({(d.family, int(d.tag_id)) for m in frame.tags.values() for d in m.detections})
                if not set(seen) & st.map_tag_keys:
                    why = (
                        f"none of the {len(seen)} tags seen ({', '.join(f'{f}:{i}' for f, i in seen[:6])}) "
                        "is in the tag map"
                    )
                counts["init_no_pose"] += 1
                return None, why
            T_a_b = fix.T_a_b
        else:
            res = anchor_tag_pose(frame, st, cfg.min_tag_side_px, cfg.init_max_reproj_px, self._anchor)
            if res is None and self._anchor is not None:
                self._align.clear()
                self._anchor = None
                res = anchor_tag_pose(frame, st, cfg.min_tag_side_px, cfg.init_max_reproj_px, None)
            if res is None:
                hint = (
                    ""
                    if st.default_tag_size is not None
                    else " (no tag map and no tag_size_m: tag sizes unknown)"
                )
                counts["init_no_pose"] += 1
                return None, f"no tag detection usable for PnP{hint}"
            key, size, T_a_b = res
            anchor = (key, size)
        zero = np.zeros(3)
        if not self.use_imu:
            if has_known:
                return _Start(T_a_b, zero, zero, None, False, "pose"), ""
            assert anchor is not None
            return _Start(np.eye(4), zero, zero, None, False, "pose",
                          anchor_tag=(anchor[0], anchor[1], _inv(T_a_b))), ""
        first = self.imu.t_first_ns
        if first is None or first > frame.t_ns:
            return None, "waiting for IMU data"
        still, gm, am, why = still_imu(
            self.imu, frame.t_ns, cfg.init_still_window_s, cfg.init_still_gyro_std, cfg.init_still_accel_std
        )
        if still:
            up_b = am / np.linalg.norm(am)
            if has_known:
                return _Start(T_a_b, zero, gm, -(T_a_b[:3, :3] @ up_b), True, "still"), ""
            assert anchor is not None
            T_w_b = np.eye(4)
            T_w_b[:3, :3] = zero_yaw_tilt(up_b)
            return _Start(T_w_b, zero, gm, np.array([0.0, 0.0, -1.0]), True, "still",
                          anchor_tag=(anchor[0], anchor[1], T_w_b @ _inv(T_a_b))), ""
        return self._aligned(frame, st, T_a_b, anchor, has_known, why, counts)

    def _aligned(self, frame: FrameMeasurements, st: StaticRegistry, T_a_b: FloatArray,
                 anchor: tuple[TagKey, float] | None, has_known: bool, why: str,
                 counts: Counter[str]) -> tuple[_Start | None, str]:
        """Moving: the visual-inertial alignment over the next frames."""
        cfg = self.config
        if anchor is not None:
            self._anchor = anchor[0]
        self._align.append((frame.t_ns, T_a_b))
        n_need = cfg.init_align_frames
        if len(self._align) < n_need:
            return (
                None,
                f"{why}; collecting frames for the visual-inertial alignment ({len(self._align)}/{n_need})",
            )
        assert self.params is not None
        dts, dps, dvs = [], [], []
        for (t0, _), (t1, _) in itertools.pairwise(self._align):
            iv = self.imu.interval(t0, t1)
            if iv is None or iv.max_gap_s > cfg.max_imu_gap_s:
                self._align = self._align[-1:]
                return None, "IMU gap during the visual-inertial alignment; restarting it"
            pim = iv.integrate(self.params, gtsam.imuBias.ConstantBias())
            dts.append(float(pim.deltaTij()))
            dps.append(np.asarray(pim.deltaPij()).reshape(3))
            dvs.append(np.asarray(pim.deltaVij()).reshape(3))
        poses = [T for _, T in self._align]
        res_a = align_velocity_gravity(poses, dts, dps, dvs, self.g_mag)
        if res_a is None:
            self._align.pop(0)
            counts["init_alignment_failures"] += 1
            return None, ("visual-inertial alignment inconsistent (|g| more than 15% off); waiting for more "
                          "motion")
        vs, g_a, _ = res_a
        assert self._align[-1][0] == frame.t_ns
        zero = np.zeros(3)
        self._align.clear()
        if has_known:
            return _Start(poses[-1], vs[-1], zero, g_a / np.linalg.norm(g_a), False, "aligned"), ""
        assert self._anchor is not None
        a_size = st.tag_size(self._anchor)
        assert a_size is not None
        T_w_b0 = np.eye(4)
        T_w_b0[:3, :3] = zero_yaw_tilt(-(poses[0][:3, :3].T @ g_a))
        T_w_a = T_w_b0 @ _inv(poses[0])
        return _Start(T_w_a @ poses[-1], T_w_a[:3, :3] @ vs[-1], zero, np.array([0.0, 0.0, -1.0]), False,
                      "aligned", anchor_tag=(self._anchor, a_size, T_w_a)), ""

    def _still_without_tags(self, frame: FrameMeasurements,
                            counts: Counter[str]) -> tuple[_Start | None, str]:
        """Start without tags (``init_without_tags``, no tag map). Still: the world is the first
        body pose, gravity-aligned (yaw 0, origin at the body), velocity 0. Moving: the closed-form
        visual-inertial start from the frontend's tracks (:mod:`tagvio.estimator.vi_init`) once they
        span ``init_vi_window_s``; the world is then the first body pose of that stretch, likewise
        gravity-aligned, and the tracks' points enter the map with their positions.

        "Still" needs both the IMU (its rates' spread below the thresholds) and, where there are
        tracks, the image: a constant velocity looks like rest to an IMU, not to the tracks (median
        flow above ``zupt_max_flow_px`` per frame over the last frames, the zero-velocity updates'
        threshold of a still image: moving)."""
        cfg = self.config
        first = self.imu.t_first_ns
        if first is None or first > frame.t_ns:
            return None, "waiting for IMU data"
        cam = self._buffer_tracks(frame)
        still, gm, am, why = still_imu(
            self.imu, frame.t_ns, cfg.init_still_window_s, cfg.init_still_gyro_std, cfg.init_still_accel_std
        )
        if still and cam is not None:
            since = frame.t_ns - round(cfg.init_still_window_s * 1e9)
            flow = _median_flow_px(self._vi_frames, cam.camera.fx, since)
            if flow is not None and flow > cfg.zupt_max_flow_px:
                still = False
                why = (f"the IMU looks still but the image moves ({flow:.2f} px per frame: a constant "
                       "velocity)")
                counts["init_still_imu_moving_image"] += 1
        if not still:
            return self._moving_without_tags(frame, cam, why, counts)
        self._vi_frames.clear()
        T_w_b = np.eye(4)
        T_w_b[:3, :3] = zero_yaw_tilt(am / np.linalg.norm(am))
        return _Start(T_w_b, np.zeros(3), gm, np.array([0.0, 0.0, -1.0]), True, "still_without_tags"), ""

    def _buffer_tracks(self, frame: FrameMeasurements) -> CameraCalibration | None:
        """Keep the frame's tracks of the first camera with a frontend result (``init_vi_window_s``
        of them); returns that camera, or None without tracks."""
        cam = next((c for c in self.rig.cameras if c.name in frame.points), None)
        if cam is None:
            return None
        res = frame.points[cam.name]
        buf = self._vi_frames
        if buf and buf[-1][0] != cam.name:
            buf.clear()
        buf.append((cam.name, TrackFrame(frame.t_ns, np.asarray(res.point_ids, dtype=np.int64),
                                         np.asarray(res.xn, dtype=np.float64))))
        window_ns = round(self.config.init_vi_window_s * 1e9)
        while len(buf) > 2 and frame.t_ns - buf[1][1].t_ns >= window_ns:
            buf.pop(0)
        return cam

    def _moving_without_tags(self, frame: FrameMeasurements, cam: CameraCalibration | None, why_moving: str,
                             counts: Counter[str]) -> tuple[_Start | None, str]:
        cfg = self.config
        if cam is None or self.params is None:
            counts["init_not_still"] += 1
            return None, f"{why_moving}; without tags the start needs the IMU still or feature tracks"
        buf = self._vi_frames
        span_s = (frame.t_ns - buf[0][1].t_ns) * 1e-9
        if span_s < 0.999 * cfg.init_vi_window_s:
            counts["init_collecting_tracks"] += 1
            return None, f"{why_moving}; collecting tracks for the visual-inertial start ({span_s:.1f}/" \
                         f"{cfg.init_vi_window_s:g} s)"
        self._vi_attempt += 1
        if (self._vi_attempt - 1) % VI_INIT_EVERY:
            return None, f"{why_moving}; visual-inertial start: next attempt in a few frames"
        fx = cam.camera.fx
        sol, why = solve_vi_init([f for _, f in buf], self.imu, self.params, np.asarray(cam.T_b_c),
                                 self.g_mag, cfg.init_max_reproj_px / fx, VI_INIT_NOISE_PX / fx)
        if sol is None:
            counts["init_vi_rejected"] += 1
            return None, f"{why_moving}; visual-inertial start: {why}"
        buf.clear()
        R_w_b0 = zero_yaw_tilt(-sol.g_b0)
        T_w_b0 = np.eye(4)
        T_w_b0[:3, :3] = R_w_b0
        counts["init_visual_inertial_without_tags"] += 1
        return _Start(T_w_b0 @ sol.T_b0_bk, R_w_b0 @ sol.v_b0, np.zeros(3), np.array([0.0, 0.0, -1.0]), False,
                      "visual_inertial_without_tags", velocity_sigma=MAX_VELOCITY_SIGMA,
                      seed=(np.asarray(sol.point_ids, dtype=np.int64), sol.p_b0 @ R_w_b0.T)), ""

    # ------------------------------------------------------------------- values and priors

    def _initial_state(self, s: _Start, frame: FrameMeasurements, i: int, has_known: bool) -> InitialState:
        cfg = self.config
        vals = gtsam.Values()
        vals.insert(X(i), gtsam.Pose3(s.T_w_b))
        priors: list[gtsam.NonlinearFactor] = []
        g_init = None
        if self.use_imu:
            bias = gtsam.imuBias.ConstantBias(np.zeros(3), np.asarray(s.b_g, dtype=np.float64))
            vals.insert(V(i), np.asarray(s.v_w, dtype=np.float64))
            vals.insert(B(i), bias)
            if self.estimate_gravity and s.g_dir is not None:
                g = np.asarray(s.g_dir, dtype=np.float64) / np.linalg.norm(s.g_dir)
                vals.insert(GRAVITY, gtsam.Unit3(g))
                g_init = g * self.g_mag
            sv = STILL_VELOCITY_SIGMA if s.still else (s.velocity_sigma or cfg.prior_sigma_vel)
            priors.append(gtsam.PriorFactorVector(
                V(i), np.asarray(s.v_w, dtype=np.float64), gtsam.noiseModel.Isotropic.Sigma(3, sv)))
            sb = np.r_[[cfg.bias_prior_sigma_accel] * 3, [cfg.bias_prior_sigma_gyro] * 3]
            priors.append(gtsam.PriorFactorConstantBias(B(i), bias, gtsam.noiseModel.Diagonal.Sigmas(sb)))
            if vals.exists(GRAVITY):
                priors.append(gtsam.PriorFactorUnit3(
                    GRAVITY, vals.atUnit3(GRAVITY), gtsam.noiseModel.Isotropic.Sigma(2, GRAVITY_PRIOR_SIGMA)))
        if not has_known:
            R = s.T_w_b[:3, :3]
            s_tilt = GAUGE_TILT_SIGMA if self.use_imu else cfg.prior_sigma_rot_rad
            S_rot_w = np.diag([s_tilt**2, s_tilt**2, cfg.prior_sigma_rot_rad**2])
            cov = np.zeros((6, 6))
            cov[:3, :3] = R.T @ S_rot_w @ R  # rotation perturbation in the body frame: R_w = R omega
            cov[3:, 3:] = np.eye(3) * cfg.prior_sigma_pos_m**2  # translation perturbation R v, isotropic
            priors.append(gtsam.PriorFactorPose3(
                X(i), gtsam.Pose3(s.T_w_b), gtsam.noiseModel.Gaussian.Covariance(cov)))
        return InitialState(i, frame.t_ns, np.asarray(s.T_w_b), vals, tuple(priors), s.how, g_init,
                            s.anchor_tag, s.seed)


def _median_flow_px(buf: list[tuple[str, TrackFrame]], fx: float, since_ns: int) -> float | None:
    """Median motion (px per frame) of the tracks between consecutive buffered frames since
    ``since_ns``; None with fewer than 10 matched tracks."""
    frames = [f for _, f in buf if f.t_ns >= since_ns]
    moves = [track_motion(a.ids, a.xn, b.ids, b.xn) * fx for a, b in itertools.pairwise(frames)]
    if sum(m.size for m in moves) < 10:
        return None
    return float(np.median(np.concatenate(moves)))
