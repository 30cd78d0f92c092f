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
"""

from __future__ import annotations

import itertools
import time
from collections import Counter
from typing import TYPE_CHECKING

import gtsam
import numpy as np
from numpy.typing import NDArray

from tagvio.estimator.init import (
    align_velocity_gravity,
    anchor_tag_pose,
    pose_from_known_tags,
    still_imu,
    zero_yaw_tilt,
)
from tagvio.estimator.keys import GRAVITY, B, V, X
from tagvio.estimator.types import FrameMeasurements, State
from tagvio.estimator.vi_init import MAX_VELOCITY_SIGMA, TrackFrame, solve_vi_init
from tagvio.estimator.zupt import track_motion
from tagvio.io.calibration import CameraCalibration

if TYPE_CHECKING:
    from tagvio.estimator.mhe import MovingHorizonEstimator

__all__ = ["try_initialize"]

FloatArray = NDArray[np.float64]

STILL_VELOCITY_SIGMA = 0.02  # m/s: prior on the velocity of a still start
GAUGE_TILT_SIGMA = 0.3  # rad: roll/pitch of the first pose without tag map (the IMU decides them)
GRAVITY_PRIOR_SIGMA = 0.3  # rad: weak prior on the initial gravity direction (keeps it determined)


def _inv(T: FloatArray) -> FloatArray:
    return np.asarray(np.linalg.inv(T))


def try_initialize(
    est: MovingHorizonEstimator, frame: FrameMeasurements, counts: Counter[str]
) -> tuple[State | None, str]:
    cfg = est.config
    st = est.statics
    if frame.n_tag_detections == 0:
        if cfg.init_without_tags and est.use_imu and not st.map_tag_keys:
            return _start_still_without_tags(est, frame, counts)
        return None, "waiting for a frame with tag detections"
    has_known = bool(st.map_tag_keys)
    anchor: tuple[tuple[str, int], float] | None = None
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
        res = anchor_tag_pose(frame, st, cfg.min_tag_side_px, cfg.init_max_reproj_px, est._anchor)
        if res is None and est._anchor is not None:
            est._align.clear()
            est._anchor = None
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
    if not est.use_imu:
        if has_known:
            T_w_b = T_a_b
        else:
            assert anchor is not None
            T_w_b = np.eye(4)
            st.add_tag(anchor[0], anchor[1], _inv(T_a_b))
        return _start(
            est, frame, T_w_b, np.zeros(3), np.zeros(3), np.zeros(3), None, False, has_known, counts
        )
    first = est.imu.t_first_ns
    if first is None or first > frame.t_ns:
        return None, "waiting for IMU data"
    still, gm, am, why = still_imu(
        est.imu, frame.t_ns, cfg.init_still_window_s, cfg.init_still_gyro_std, cfg.init_still_accel_std
    )
    if still:
        up_b = am / np.linalg.norm(am)
        if has_known:
            T_w_b = T_a_b
            g_dir = -(T_w_b[:3, :3] @ up_b)
        else:
            assert anchor is not None
            T_w_b = np.eye(4)
            T_w_b[:3, :3] = zero_yaw_tilt(up_b)
            st.add_tag(anchor[0], anchor[1], T_w_b @ _inv(T_a_b))
            g_dir = np.array([0.0, 0.0, -1.0])
        return _start(est, frame, T_w_b, np.zeros(3), gm, np.zeros(3), g_dir, True, has_known, counts)
    # moving: visual-inertial alignment over the next frames
    if anchor is not None:
        est._anchor = anchor[0]
    est._align.append((frame.t_ns, T_a_b))
    n_need = cfg.init_align_frames
    if len(est._align) < n_need:
        return (
            None,
            f"{why}; collecting frames for the visual-inertial alignment ({len(est._align)}/{n_need})",
        )
    assert est._params is not None
    dts, dps, dvs = [], [], []
    for (t0, _), (t1, _) in zip(est._align[:-1], est._align[1:]):
        iv = est.imu.interval(t0, t1)
        if iv is None or iv.max_gap_s > cfg.max_imu_gap_s:
            est._align = est._align[-1:]
            return None, "IMU gap during the visual-inertial alignment; restarting it"
        pim = iv.integrate(est._params, gtsam.imuBias.ConstantBias())
        dts.append(float(pim.deltaTij()))
        dps.append(np.asarray(pim.deltaPij()).reshape(3))
        dvs.append(np.asarray(pim.deltaVij()).reshape(3))
    poses = [T for _, T in est._align]
    res_a = align_velocity_gravity(poses, dts, dps, dvs, est.g_mag)
    if res_a is None:
        est._align.pop(0)
        counts["init_alignment_failures"] += 1
        return None, "visual-inertial alignment inconsistent (|g| more than 15% off); waiting for more motion"
    vs, g_a, _ = res_a
    frame_last_t = est._align[-1][0]
    assert frame_last_t == frame.t_ns
    if has_known:
        T_w_b = poses[-1]
        v_w = vs[-1]
        g_dir = g_a / np.linalg.norm(g_a)
    else:
        assert est._anchor is not None
        a_size = st.tag_size(est._anchor)
        assert a_size is not None
        T_w_b0 = np.eye(4)
        T_w_b0[:3, :3] = zero_yaw_tilt(-(poses[0][:3, :3].T @ g_a))
        T_w_a = T_w_b0 @ _inv(poses[0])
        T_w_b = T_w_a @ poses[-1]
        v_w = T_w_a[:3, :3] @ vs[-1]
        st.add_tag(est._anchor, a_size, T_w_a)
        g_dir = np.array([0.0, 0.0, -1.0])
    est._align.clear()
    return _start(est, frame, T_w_b, v_w, np.zeros(3), np.zeros(3), g_dir, False, has_known, counts)


def _start_still_without_tags(
    est: MovingHorizonEstimator, frame: FrameMeasurements, counts: Counter[str]
) -> tuple[State | None, str]:
    """Start without tags (``init_without_tags``, no tag map). Still: the world is the first
    body pose, gravity-aligned (yaw 0, origin at the body), velocity 0. Moving: the closed-form
    visual-inertial start from the frontend's tracks (:mod:`tagvio.estimator.vi_init`) once they
    span ``init_vi_window_s``; the world is then the first body pose of that stretch, likewise
    gravity-aligned, and the tracks' points enter the map with their positions.

    "Still" needs both the IMU (its rates' spread below the thresholds) and, where there are
    tracks, the image: a constant velocity looks like rest to an IMU, not to the tracks (median
    flow above ``zupt_max_flow_px`` per frame over the last frames, the zero-velocity updates'
    threshold of a still image: moving)."""
    cfg = est.config
    first = est.imu.t_first_ns
    if first is None or first > frame.t_ns:
        return None, "waiting for IMU data"
    cam = _buffer_tracks(est, frame)
    still, gm, am, why = still_imu(
        est.imu, frame.t_ns, cfg.init_still_window_s, cfg.init_still_gyro_std, cfg.init_still_accel_std
    )
    if still and cam is not None:
        since = frame.t_ns - round(cfg.init_still_window_s * 1e9)
        flow = _median_flow_px(est._vi_frames, cam.camera.fx, since)
        if flow is not None and flow > cfg.zupt_max_flow_px:
            still = False
            why = (f"the IMU looks still but the image moves ({flow:.2f} px per frame: a constant "
                   "velocity)")
            counts["init_still_imu_moving_image"] += 1
    if not still:
        return _start_moving_without_tags(est, frame, cam, why, counts)
    est._vi_frames.clear()
    T_w_b = np.eye(4)
    T_w_b[:3, :3] = zero_yaw_tilt(am / np.linalg.norm(am))
    return _start(est, frame, T_w_b, np.zeros(3), gm, np.zeros(3), np.array([0.0, 0.0, -1.0]), True,
                  False, counts)


VI_INIT_EVERY = 4  # frames between two attempts of the closed-form start (each ~0.1 s of CPU)
VI_INIT_NOISE_PX = 1.0  # track noise assumed by the closed-form start's velocity uncertainty


def _buffer_tracks(est: MovingHorizonEstimator, frame: FrameMeasurements) -> CameraCalibration | None:
    """Keep the frame's tracks of the first camera with a frontend result (``init_vi_window_s``
    of them); returns that camera, or None without tracks."""
    cam = next((c for c in est.rig.cameras if c.name in frame.points), None)
    if cam is None:
        return None
    res = frame.points[cam.name]
    buf = est._vi_frames
    if buf and buf[-1][0] != cam.name:
        buf.clear()
    buf.append((cam.name, TrackFrame(frame.t_ns, np.asarray(res.point_ids, dtype=np.int64),
                                     np.asarray(res.xn, dtype=np.float64))))
    window_ns = round(est.config.init_vi_window_s * 1e9)
    while len(buf) > 2 and frame.t_ns - buf[1][1].t_ns >= window_ns:
        buf.pop(0)
    return cam


def _median_flow_px(buf: list[tuple[str, TrackFrame]], fx: float, since_ns: int) -> float | None:
    """Median motion (px per frame) of the tracks between consecutive buffered frames since
    ``since_ns``; None with fewer than 10 matched tracks."""
    frames = [f for _, f in buf if f.t_ns >= since_ns]
    moves = [track_motion(a.ids, a.xn, b.ids, b.xn) * fx for a, b in itertools.pairwise(frames)]
    if sum(m.size for m in moves) < 10:
        return None
    return float(np.median(np.concatenate(moves)))


def _start_moving_without_tags(
    est: MovingHorizonEstimator, frame: FrameMeasurements, cam: CameraCalibration | None, why_moving: str,
    counts: Counter[str],
) -> tuple[State | None, str]:
    cfg = est.config
    if cam is None or est._params is None:
        counts["init_not_still"] += 1
        return None, f"{why_moving}; without tags the start needs the IMU still or feature tracks"
    buf = est._vi_frames
    span_s = (frame.t_ns - buf[0][1].t_ns) * 1e-9
    if span_s < 0.999 * cfg.init_vi_window_s:
        counts["init_collecting_tracks"] += 1
        return None, f"{why_moving}; collecting tracks for the visual-inertial start ({span_s:.1f}/" \
                     f"{cfg.init_vi_window_s:g} s)"
    est._vi_attempt += 1
    if (est._vi_attempt - 1) % VI_INIT_EVERY:
        return None, f"{why_moving}; visual-inertial start: next attempt in a few frames"
    fx = cam.camera.fx
    sol, why = solve_vi_init([f for _, f in buf], est.imu, est._params, np.asarray(cam.T_b_c),
                             est.g_mag, cfg.init_max_reproj_px / fx, VI_INIT_NOISE_PX / fx)
    if sol is None:
        counts["init_vi_rejected"] += 1
        return None, f"{why_moving}; visual-inertial start: {why}"
    buf.clear()
    R_w_b0 = zero_yaw_tilt(-sol.g_b0)
    T_w_b0 = np.eye(4)
    T_w_b0[:3, :3] = R_w_b0
    for model in est.models:
        seed = getattr(model, "seed_points", None)
        if callable(seed):
            seed(sol.point_ids, sol.p_b0 @ R_w_b0.T, frame.t_ns)
    counts["init_visual_inertial_without_tags"] += 1
    return _start(est, frame, T_w_b0 @ sol.T_b0_bk, R_w_b0 @ sol.v_b0, np.zeros(3), np.zeros(3),
                  np.array([0.0, 0.0, -1.0]), False, False, counts, velocity_sigma=MAX_VELOCITY_SIGMA)


def _start(
    est: MovingHorizonEstimator,
    frame: FrameMeasurements,
    T_w_b: FloatArray,
    v_w: FloatArray,
    b_g: FloatArray,
    b_a: FloatArray,
    g_dir: FloatArray | None,
    still: bool,
    has_known: bool,
    counts: Counter[str],
    velocity_sigma: float | None = None,
) -> tuple[State | None, str]:
    cfg = est.config
    i = est._next_index
    vals = gtsam.Values()
    vals.insert(X(i), gtsam.Pose3(T_w_b))
    if est.use_imu:
        bias = gtsam.imuBias.ConstantBias(
            np.asarray(b_a, dtype=np.float64), np.asarray(b_g, dtype=np.float64)
        )
        vals.insert(V(i), np.asarray(v_w, dtype=np.float64))
        vals.insert(B(i), bias)
        if est.estimate_gravity and g_dir is not None:
            g = np.asarray(g_dir, dtype=np.float64) / np.linalg.norm(g_dir)
            vals.insert(GRAVITY, gtsam.Unit3(g))
            est._g_init = g * est.g_mag
    est.window.insert(vals)
    if est.keep_history and vals.exists(GRAVITY) and not est.history_values.exists(GRAVITY):
        est.history_values.insert(GRAVITY, vals.atUnit3(GRAVITY))
    if est.use_imu:
        sv = STILL_VELOCITY_SIGMA if still else (velocity_sigma or cfg.prior_sigma_vel)
        est._add(
            gtsam.PriorFactorVector(
                V(i), np.asarray(v_w, dtype=np.float64), gtsam.noiseModel.Isotropic.Sigma(3, sv)
            ),
            "prior",
        )
        sb = np.r_[[cfg.bias_prior_sigma_accel] * 3, [cfg.bias_prior_sigma_gyro] * 3]
        est._add(gtsam.PriorFactorConstantBias(B(i), bias, gtsam.noiseModel.Diagonal.Sigmas(sb)), "prior")
        if est.estimate_gravity and vals.exists(GRAVITY):
            est._add(
                gtsam.PriorFactorUnit3(
                    GRAVITY, vals.atUnit3(GRAVITY), gtsam.noiseModel.Isotropic.Sigma(2, GRAVITY_PRIOR_SIGMA)
                ),
                "prior",
            )
    if not has_known:
        R = T_w_b[:3, :3]
        s_tilt = GAUGE_TILT_SIGMA if est.use_imu else cfg.prior_sigma_rot_rad
        S_rot_w = np.diag([s_tilt**2, s_tilt**2, cfg.prior_sigma_rot_rad**2])
        cov = np.zeros((6, 6))
        cov[:3, :3] = R.T @ S_rot_w @ R  # rotation perturbation in the body frame: R_w = R omega
        cov[3:, 3:] = np.eye(3) * cfg.prior_sigma_pos_m**2  # translation perturbation R v, isotropic
        est._add(
            gtsam.PriorFactorPose3(X(i), gtsam.Pose3(T_w_b), gtsam.noiseModel.Gaussian.Covariance(cov)),
            "prior",
        )
    est._slots.append((i, frame.t_ns))
    if est.keep_history:
        est.history_slots.append((i, frame.t_ns))
    est._next_index += 1
    est._last_t = frame.t_ns
    est._initialized = True
    n = est._build_measurements(frame, i, T_w_b, counts)
    t0 = time.perf_counter()
    est.window.optimize(2 * cfg.max_iterations)
    est._last_opt_ms = 1e3 * (time.perf_counter() - t0)
    est.statics.refresh(est.window.values)
    counts["states"] += 1
    counts["initializations"] += 1
    if n == 0:
        counts["frames_without_tags"] += 1
    return est._state(est._slots[-1]), ""
