"""The start without tags while moving: gravity, velocity and metric points in closed form from
feature tracks and the IMU, checked against the simulator's truth; a constant velocity (the IMU
looks still, the scale is unobservable) is refused with the reason."""

from __future__ import annotations

import numpy as np
import pytest

from tagvio.estimator.config import EstimatorConfig
from tagvio.estimator.imu import ImuBuffer, imu_through, preintegration_params
from tagvio.estimator.landmarks import MapPointModel
from tagvio.estimator.mhe import MovingHorizonEstimator
from tagvio.estimator.types import FrameMeasurements
from tagvio.estimator.vi_init import TrackFrame, solve_vi_init
from tagvio.frontend.messages import FrontendResult
from tagvio.io.records import ImuData, ImuSample
from tagvio.mapping.map import Map
from tagvio.sim import generate, load_scenario

G = 9.81


@pytest.fixture(scope="module")
def moving():  # type: ignore[no-untyped-def]
    """The no-tags scene started in motion (no still phase), 5 s."""
    sc = load_scenario("no-tags", {"trajectory.static_s": 0.0, "trajectory.ramp_s": 0.0})
    return generate(sc, seed=0, duration_s=5.0)


def _tracks(rec, T_w_b_at, times, rng, sigma_px=0.5, n_max=150, with_uv=False):  # type: ignore[no-untyped-def]
    """Landmark projections as the frontend gives them: ids, noisy raw pixels and their
    normalized undistorted coordinates."""
    cal = rec.rig.cameras[0]
    out, uvs = [], []
    for t in times:
        T_w_c = T_w_b_at(int(t)) @ np.asarray(cal.T_b_c)
        p_c = (rec.landmarks_w - T_w_c[:3, 3]) @ T_w_c[:3, :3]
        uv, ok = cal.camera.project(p_c)
        ok &= (p_c[:, 2] > 0.3) & cal.camera.in_image(uv, margin=5.0)
        ids = np.flatnonzero(ok)[:n_max].astype(np.int64)
        uv = uv[ids] + rng.normal(0.0, sigma_px, (ids.size, 2))
        out.append(TrackFrame(int(t), ids, cal.camera.undistort(uv)))
        uvs.append(uv)
    return (out, uvs) if with_uv else out


def test_closed_form_start_recovers_gravity_velocity_and_scale(moving) -> None:  # type: ignore[no-untyped-def]
    rec = moving
    imu = ImuBuffer()
    imu.add_data(rec.imu)
    tf = rec.frame_times_ns["cam0"]
    times = tf[(tf >= tf[10]) & (tf <= tf[10] + int(1.5e9))]
    frames = _tracks(rec, rec.pose_at, times, np.random.default_rng(0))
    cal = rec.rig.cameras[0]
    sol, why = solve_vi_init(frames, imu, preintegration_params(rec.rig.imu), np.asarray(cal.T_b_c), G,
                             5.0 / cal.camera.fx, 1.0 / cal.camera.fx)
    assert sol is not None, why
    T0, TK = rec.pose_at(int(times[0])), rec.pose_at(int(times[-1]))
    g_true = T0[:3, :3].T @ np.array([0.0, 0.0, -G])
    assert np.degrees(np.arccos(sol.g_b0 @ g_true / G**2)) < 0.5  # measured 0.15 deg
    assert abs(sol.g_ratio - 1.0) < 0.02
    v_true = T0[:3, :3].T @ rec.state_at(int(times[-1])).v_w_b.reshape(3)
    assert np.linalg.norm(sol.v_b0 - v_true) < 0.05  # m/s, of 0.46 (measured 0.007)
    d_true = (np.linalg.inv(T0) @ TK)[:3, 3]
    assert np.linalg.norm(sol.T_b0_bk[:3, 3] - d_true) < 0.05 * np.linalg.norm(d_true)  # measured 2 %
    p_true = (rec.landmarks_w[sol.point_ids] - T0[:3, 3]) @ T0[:3, :3]
    rel = np.linalg.norm(sol.p_b0 - p_true, axis=1) / np.linalg.norm(p_true, axis=1)
    assert np.median(rel) < 0.03 and sol.n_tracks >= 100


def _constant_velocity(rec, v=(0.4, 0.0, 0.0)):  # type: ignore[no-untyped-def]
    """Uniform motion without rotation: the IMU reads gravity's specific force only."""
    t = np.arange(0, int(3e9), int(5e6), dtype=np.int64) + int(1e12)
    T0 = rec.pose_at(int(rec.frame_times_ns["cam0"][0]))
    R = T0[:3, :3]
    imu = ImuData(t, np.zeros((t.size, 3)), np.tile(R.T @ np.array([0.0, 0.0, G]), (t.size, 1)))

    def pose(tn: int) -> np.ndarray:
        T = T0.copy()
        T[:3, 3] = T0[:3, 3] + np.asarray(v) * (tn - t[0]) * 1e-9
        return T

    return imu, pose, t[::10][1:]


def test_constant_velocity_is_refused_as_unobservable(moving) -> None:  # type: ignore[no-untyped-def]
    rec = moving
    imu_data, pose, times = _constant_velocity(rec)
    imu = ImuBuffer()
    imu.add_data(imu_data)
    frames = _tracks(rec, pose, times[times <= times[0] + int(1.5e9)], np.random.default_rng(1))
    cal = rec.rig.cameras[0]
    sol, why = solve_vi_init(frames, imu, preintegration_params(rec.rig.imu), np.asarray(cal.T_b_c), G,
                             5.0 / cal.camera.fx, 1.0 / cal.camera.fx)
    assert sol is None
    assert "keep moving (accelerate)" in why


def _feed(rec, est, m, imu_data, pose, times, rng):  # type: ignore[no-untyped-def]
    """The estimator fed like the pipeline does: IMU, then each frame's tracks (map ids)."""
    cam = rec.rig.cameras[0].name
    ids_map = m.add_candidates(int(times[0]), cam, np.zeros((len(rec.landmarks_w), 2)))
    results, j = [], 0
    frames, uvs = _tracks(rec, pose, times, rng, with_uv=True)
    for fr, uv in zip(frames, uvs):
        end = imu_through(imu_data.t_ns, j, fr.t_ns)
        for i in range(j, end):
            est.add_imu(ImuSample(int(imu_data.t_ns[i]), imu_data.gyro[i], imu_data.accel[i]))
        j = max(j, end)
        ids = ids_map[fr.ids]
        m.add_observations(ids, fr.t_ns, cam, uv)
        _, has = m.positions(ids)
        res = FrontendResult(fr.t_ns, cam, ids, uv, fr.xn, has, np.zeros(0, np.int64), False, "none", "ok",
                             {}, {})
        results.append(est.add_frame(FrameMeasurements(fr.t_ns, {}, {cam: res})))
    return results


def test_still_imu_with_moving_image_does_not_start_as_still(moving) -> None:  # type: ignore[no-untyped-def]
    rec = moving
    imu_data, pose, times = _constant_velocity(rec)
    m = Map()
    cfg = EstimatorConfig(init_without_tags=True)
    est = MovingHorizonEstimator(rec.rig, None, cfg)
    est.add_model(MapPointModel(m, cfg))
    results = _feed(rec, est, m, imu_data, pose, times, np.random.default_rng(2))
    assert est.counts["initializations"] == 0
    assert est.counts["init_still_imu_moving_image"] > 0
    assert any("the IMU looks still but the image moves" in r.status for r in results)
    assert "keep moving" in results[-1].status


def test_moving_start_without_tags_then_tracking(moving) -> None:  # type: ignore[no-untyped-def]
    """The estimator starts from the closed form after init_vi_window_s of tracks, with the truth's
    tilt and velocity, seeds the map with the points, and tracks on them (no frontend here
    triangulates new points: 2 s after the start, while the seeded points are in view)."""
    rec = moving
    m = Map()
    cfg = EstimatorConfig(init_without_tags=True)
    est = MovingHorizonEstimator(rec.rig, None, cfg)
    model = MapPointModel(m, cfg)
    est.add_model(model)
    times = rec.frame_times_ns["cam0"]
    results = _feed(rec, est, m, rec.imu, rec.pose_at, times, np.random.default_rng(3))
    assert est.counts["init_visual_inertial_without_tags"] == 1
    assert model.counts["vo_points_seeded"] >= 100
    first = next(k for k, r in enumerate(results) if r.state is not None)
    t0 = int(times[first])
    assert 1.5 <= (t0 - times[0]) * 1e-9 < 2.0  # the window, then an attempt
    s0 = results[first].state
    z = np.array([0.0, 0.0, 1.0])
    tilt = np.degrees(np.arccos(np.clip((s0.T_w_b[:3, :3].T @ z) @ (rec.pose_at(t0)[:3, :3].T @ z), -1, 1)))
    assert tilt < 0.5  # the world is gravity-aligned: the body's up agrees with the truth's
    v_b = s0.T_w_b[:3, :3].T @ s0.v_w_b  # velocity in the body frame (the world's yaw is arbitrary)
    v_b_true = rec.pose_at(t0)[:3, :3].T @ rec.state_at(t0).v_w_b.reshape(3)
    assert np.linalg.norm(v_b - v_b_true) < 0.05
    states = {s.t_ns: s.T_w_b for r in results for s in r.marginalized}
    states.update({s.t_ns: s.T_w_b for s in est.finish()})
    ts = [t for t in sorted(states) if t <= t0 + int(2e9)]
    A = rec.pose_at(ts[0]) @ np.linalg.inv(states[ts[0]])  # the world is the first pose's
    err = np.array([np.linalg.norm((A @ states[t])[:3, 3] - rec.pose_at(t)[:3, 3]) for t in ts])
    p_true = np.stack([rec.pose_at(t)[:3, 3] for t in ts])
    dist = float(np.sum(np.linalg.norm(np.diff(p_true, axis=0), axis=1)))
    assert err.max() < 0.01 * dist, (err.max(), dist)
