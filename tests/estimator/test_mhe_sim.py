"""The moving horizon estimator and the full batch on simulated tag + IMU data (6 s scenes):
accuracy against the truth and against each other, extrinsic and tag-pose convergence, NEES,
the moving-start initialization."""

from __future__ import annotations

from dataclasses import replace

import gtsam
import numpy as np
import pytest

from tagvio.errors import ConfigError
from tagvio.estimator import EstimatorConfig, MovingHorizonEstimator, run_full_batch
from tagvio.estimator.imu import imu_through
from tagvio.geometry.lie import se3_exp
from tagvio.io.calibration import SensorRig
from tagvio.io.records import ImuSample
from tagvio.io.tagmap import TagMap
from tagvio.sim.recording import Recording, generate
from tagvio.sim.scenario import load_scenario

from ._helpers import frames_from, position_errors, rotation_errors_rad, run_mhe

SIGMA = 0.3  # the simulator's detection noise (px)


@pytest.fixture(scope="module")
def rec() -> Recording:
    return generate(load_scenario("default"), seed=1, duration_s=6.0)


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x**2)))


def _pose_err(T_true: np.ndarray, T_est: np.ndarray) -> tuple[float, float]:
    d = np.linalg.inv(T_true) @ T_est
    ang = np.degrees(np.arccos(np.clip((np.trace(d[:3, :3]) - 1) / 2, -1.0, 1.0)))
    return float(np.linalg.norm(d[:3, 3])), float(ang)


def test_mhe_against_full_batch_and_batch_near_truth(rec: Recording) -> None:
    """Full batch near the truth; the MHE within 1.2x of it, with the default window (8
    keyframes 0.2 s apart; measured 0.45 vs 0.40 mm) and with 50 keyframes (0.41 mm)."""
    frames = frames_from(rec.tag_detections)
    batch = run_full_batch(
        rec.rig, rec.tag_map, rec.imu, frames, EstimatorConfig(pixel_sigma_px=SIGMA, batch_size=50)
    )
    ate_batch = _rms(position_errors(batch.states, rec.pose_at))
    ate_mhe50 = _rms(position_errors(batch.mhe_states, rec.pose_at))
    est = MovingHorizonEstimator(rec.rig, rec.tag_map, EstimatorConfig(pixel_sigma_px=SIGMA))
    states8, _ = run_mhe(est, rec.imu, frames)
    ate_mhe8 = _rms(position_errors(states8, rec.pose_at))
    print(
        f"ATE batch {ate_batch * 1e3:.2f} mm, MHE N=50 {ate_mhe50 * 1e3:.2f} mm, "
        f"MHE N=8 {ate_mhe8 * 1e3:.2f} mm, "
        f"batch reprojection {batch.reprojection_rms_px:.3f} px"
    )
    assert len(batch.states) == len(batch.mhe_states) == len(states8) >= 110
    assert ate_batch < 2e-3  # 0.3 px corners of ~28 tags at 2-4 m: about a millimetre
    assert np.degrees(rotation_errors_rad(batch.states, rec.pose_at)).max() < 0.2
    assert ate_mhe50 <= 1.2 * ate_batch
    assert ate_mhe8 <= 1.2 * ate_batch
    # corner residual norms: sqrt(2) sigma for 2-D Gaussian noise
    assert batch.reprojection_rms_px == pytest.approx(np.sqrt(2) * SIGMA, rel=0.1)
    # gravity (the world is the tag map frame; here it is gravity-aligned, so g = [0, 0, -9.81])
    g = batch.static.gravity_w
    assert np.degrees(np.arccos(-g[2] / np.linalg.norm(g))) < 0.1
    assert batch.final_error < batch.initial_error


def test_mhe_within_1_2x_of_the_batch_on_a_longer_run() -> None:
    """12 s, default configuration: the states as they left the window (``finish()`` excluded,
    so no state is judged on the window's final, batch-like values) against the full batch at the
    same times. Measured over 8 seeds (docs/estimator.md): 0.93x-1.17x, mean 1.05x; every frame
    a keyframe (``keyframe_interval_s`` = 0): 1.03x-1.42x."""
    rec = generate(load_scenario("default"), seed=2, duration_s=12.0)
    frames = frames_from(rec.tag_detections)
    batch = run_full_batch(
        rec.rig, rec.tag_map, rec.imu, frames, EstimatorConfig(pixel_sigma_px=SIGMA, batch_size=50)
    )
    by_t = {s.t_ns: s for s in batch.states}
    est = MovingHorizonEstimator(rec.rig, rec.tag_map, EstimatorConfig(pixel_sigma_px=SIGMA))
    _, results = run_mhe(est, rec.imu, frames)
    left = [s for r in results for s in r.marginalized]
    assert len(left) >= 200 and [s.t_ns for s in left] == sorted({s.t_ns for s in left})
    ate_mhe = _rms(position_errors(left, rec.pose_at))
    ate_batch = _rms(position_errors([by_t[s.t_ns] for s in left], rec.pose_at))
    print(f"12 s: MHE {ate_mhe * 1e3:.3f} mm, batch {ate_batch * 1e3:.3f} mm ({ate_mhe / ate_batch:.2f}x)")
    assert ate_mhe <= 1.2 * ate_batch


def test_newest_state_nees_is_consistent(rec: Recording) -> None:
    """NEES of the newest pose (6 DoF) over the run: its mean should be near 6."""
    frames = frames_from(rec.tag_detections)
    est = MovingHorizonEstimator(rec.rig, rec.tag_map, EstimatorConfig(pixel_sigma_px=SIGMA))
    k, nees = 0, []
    for j, f in enumerate(frames):
        end = imu_through(rec.imu.t_ns, k, f.t_ns)
        for i in range(k, end):
            est.add_imu(ImuSample(int(rec.imu.t_ns[i]), rec.imu.gyro[i], rec.imu.accel[i]))
        k = max(k, end)
        res = est.add_frame(f)
        if res.state is not None and j % 4 == 0 and j > 10:
            P = est.covariance_newest()
            assert P.shape == (15, 15)
            assert np.all(np.linalg.eigvalsh(P) > 0)
            e = gtsam.Pose3(rec.pose_at(f.t_ns).reshape(4, 4)).localCoordinates(gtsam.Pose3(res.state.T_w_b))
            nees.append(float(e @ np.linalg.solve(P[:6, :6], e)))
    mean = float(np.mean(nees))
    print(f"newest-state pose NEES: mean {mean:.2f} (6 expected) over {len(nees)} frames")
    assert 1.5 < mean < 18.0


def test_extrinsics_converge_from_2cm_2deg_off(rec: Recording) -> None:
    frames = frames_from(rec.tag_detections)
    cam = rec.rig.cameras[0]
    off = se3_exp(np.r_[np.radians(2.0) * np.array([1.0, 1.0, 0.0]) / np.sqrt(2), 0.02, 0.0, 0.0])
    rig = SensorRig(rec.rig.imu, (replace(cam, T_b_c=cam.T_b_c @ off),))
    start = _pose_err(cam.T_b_c, rig.cameras[0].T_b_c)
    assert start[0] == pytest.approx(0.02, rel=1e-3) and start[1] == pytest.approx(2.0, rel=1e-3)
    est = MovingHorizonEstimator(
        rig, rec.tag_map, EstimatorConfig(pixel_sigma_px=SIGMA, estimate_extrinsics=("cam0",))
    )
    run_mhe(est, rec.imu, frames)
    dt, dr = _pose_err(cam.T_b_c, est.static_parameters().T_b_c["cam0"])
    print(f"extrinsics after 6 s: {dt * 1e3:.2f} mm, {dr:.3f} deg")
    assert dt < 3e-3 and dr < 0.2
    cov = est.covariance_static()["T_b_c:cam0"]
    assert cov.shape == (6, 6) and np.all(np.sqrt(np.diag(cov)) < 0.01)


def test_unknown_tags_are_estimated_and_converge(rec: Recording) -> None:
    frames = frames_from(rec.tag_detections)
    unknown = {t.key: t.T_m_t for t in rec.tag_map.tags if t.size == 0.2}
    known = TagMap(tuple(t for t in rec.tag_map.tags if t.key not in unknown))
    est = MovingHorizonEstimator(rec.rig, known, EstimatorConfig(pixel_sigma_px=SIGMA, tag_size_m=0.2))
    run_mhe(est, rec.imu, frames)
    st = est.static_parameters()
    seen = {(d.family, d.tag_id) for f in frames for m in f.tags.values() for d in m.detections}
    assert set(st.estimated_tags) == set(unknown) & seen
    assert len(st.estimated_tags) >= 3
    errs = np.array([_pose_err(unknown[k], st.tags[k]) for k in st.estimated_tags])
    print("unknown tags (mm, deg):", np.round(errs * [1e3, 1.0], 2).tolist())
    assert np.all(errs[:, 0] < 5e-3) and np.all(errs[:, 1] < 1.0)
    assert np.median(errs[:, 0]) < 2e-3
    assert est.counts["tags_added"] == len(st.estimated_tags)


def test_moving_start_initializes_by_visual_inertial_alignment() -> None:
    sc = load_scenario("default", {"trajectory.static_s": 0.0, "trajectory.ramp_s": 0.0})
    rec = generate(sc, seed=2, duration_s=4.0)
    frames = frames_from(rec.tag_detections)
    est = MovingHorizonEstimator(rec.rig, rec.tag_map, EstimatorConfig(pixel_sigma_px=SIGMA))
    states, results = run_mhe(est, rec.imu, frames)
    waiting = [r.status for r in results if r.state is None]
    assert any("visual-inertial alignment" in s for s in waiting)
    assert len(waiting) < 15
    assert _rms(position_errors(states, rec.pose_at)) < 3e-3
    t = np.array([s.t_ns for s in states])
    v_true = rec.state_at(t).v_w_b.reshape(-1, 3)
    v_est = np.stack([s.v_w_b for s in states])
    assert np.max(np.linalg.norm(v_est - v_true, axis=1)) < 0.05


def test_tilted_tag_map_defines_the_world_and_gravity_is_estimated_in_it() -> None:
    """The tag map frame on the north wall (not gravity-aligned): states come out in the map frame
    and the estimated gravity direction matches the truth R_m_w [0, 0, -g]."""
    rec = generate(load_scenario("default", {"world.tag_map_frame": "wall_north"}), seed=5, duration_s=5.0)
    T_m_w = np.linalg.inv(rec.T_w_m)
    assert np.degrees(np.arccos(np.clip(T_m_w[2, 2], -1, 1))) > 45  # really tilted
    frames = frames_from(rec.tag_detections)
    est = MovingHorizonEstimator(rec.rig, rec.tag_map, EstimatorConfig(pixel_sigma_px=SIGMA))
    states, _ = run_mhe(est, rec.imu, frames)
    st = est.static_parameters()
    g_true = T_m_w[:3, :3] @ np.array([0.0, 0.0, -9.81])
    ang = np.degrees(np.arccos(np.clip(st.gravity_w @ g_true / (9.81 * np.linalg.norm(st.gravity_w)), -1, 1)))
    print(f"tilted map: gravity direction error {ang:.3f} deg")
    # 0.096 deg on this seed, as the full batch's (its 1 sigma: 0.052 deg per axis; seeds 6, 7:
    # 0.056 / 0.045 deg, MHE and batch equal to 0.001 deg)
    assert ang < 0.2
    np.testing.assert_allclose(st.T_w_m, np.eye(4))
    err = position_errors(states, lambda t: T_m_w @ rec.pose_at(t))
    assert _rms(err) < 3e-3
    assert "gravity" in est.covariance_static()


def test_keyframe_policy_spans_the_window_over_more_time(rec: Recording) -> None:
    """keyframe_interval_s = 0.2 at 20 Hz: every 4th frame is a keyframe, the window of 8
    keyframes spans 1.4 s, every frame gets an online state and, once, a smoothed one, in time
    order, though non-keyframes leave the window before the keyframes older than them."""
    frames = frames_from(rec.tag_detections)
    est = MovingHorizonEstimator(
        rec.rig, rec.tag_map, EstimatorConfig(pixel_sigma_px=SIGMA, keyframe_interval_s=0.2)
    )
    k, online, smoothed, spans = 0, 0, [], []
    for f in frames:
        end = imu_through(rec.imu.t_ns, k, f.t_ns)
        for i in range(k, end):
            est.add_imu(ImuSample(int(rec.imu.t_ns[i]), rec.imu.gyro[i], rec.imu.accel[i]))
        k = max(k, end)
        res = est.add_frame(f)
        online += res.state is not None
        smoothed.extend(res.marginalized)
        w = est.window_states()
        if w:
            spans.append((w[-1].t_ns - w[0].t_ns) * 1e-9)
            if (w[-1].t_ns - frames[0].t_ns) * 1e-9 > 3.0:  # after the start-up settling (2.5 s)
                assert len(w) <= 8 + 12
            else:
                assert len(w) <= 50
    smoothed.extend(est.finish())
    assert online >= 110 and est.counts["non_keyframes_marginalized"] > 60
    t = np.array([s.t_ns for s in smoothed])
    assert np.all(np.diff(t) > 0)
    # every state once: the online ones and those of the frames before the start (estimator/prestart.py)
    assert len(smoothed) == online + est.counts["prestart_states"]
    assert max(spans) >= 1.4
    ate = _rms(position_errors(smoothed, rec.pose_at))
    print(f"keyframes every 0.2 s: {len(smoothed)} states, ATE {ate * 1e3:.2f} mm")
    assert ate < 1e-3
    with pytest.raises(ConfigError):
        EstimatorConfig(keyframe_interval_s=-0.1)
