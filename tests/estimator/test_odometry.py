"""Odometry as relative-pose measurements between consecutive states (no IMU): the factor's
measurement and weights, and on the simulator a run whose tags end after 2 s holds on the
odometry (without it the run has no state once the tags are gone)."""

from __future__ import annotations

import numpy as np
import pytest

from tagvio.errors import ConfigError
from tagvio.estimator import EstimatorConfig, MovingHorizonEstimator, run_full_batch
from tagvio.estimator.keys import X
from tagvio.estimator.odometry import OdometryLinks
from tagvio.estimator.types import FrameMeasurements
from tagvio.geometry.lie import se3_exp
from tagvio.sim.recording import Recording, generate
from tagvio.sim.scenario import load_scenario

from ._helpers import frames_from, position_errors, run_mhe

SIGMA = 0.3  # the simulator's detection noise (px)
STEP = 1e-3  # odometry noise per frame (rad, m)
TAGS_S = 2.0  # tags only in the first seconds


def test_factor_measures_the_relative_pose_in_the_previous_body_frame() -> None:
    cfg = EstimatorConfig(odometry_sigma_rot_rad=0.02, odometry_sigma_pos_m=0.05)
    links = OdometryLinks(cfg)
    T_o_a = se3_exp(np.array([0.1, 0.2, -0.3, 1.0, 2.0, 3.0]))
    T_a_b = se3_exp(np.array([0.05, -0.02, 0.01, 0.3, 0.0, -0.1]))
    links.mark(4, FrameMeasurements(10, odometry=T_o_a))
    f = links.factor(4, 5, FrameMeasurements(20, odometry=T_o_a @ T_a_b))
    assert f is not None and list(f.keys()) == [X(4), X(5)]
    np.testing.assert_allclose(f.measured().matrix(), T_a_b, atol=1e-12)
    np.testing.assert_allclose(f.noiseModel().sigmas(), [0.02] * 3 + [0.05] * 3)
    T_w_a = se3_exp(np.array([0.0, 0.0, 1.0, -1.0, 0.5, 0.2]))  # any world frame: relative only
    np.testing.assert_allclose(links.predict(T_w_a, 4, FrameMeasurements(20, odometry=T_o_a @ T_a_b)),
                               T_w_a @ T_a_b, atol=1e-12)
    assert links.factor(3, 5, FrameMeasurements(20, odometry=T_o_a)) is None  # not the marked state
    assert links.factor(4, 5, FrameMeasurements(20)) is None  # no odometry at this frame
    links.mark(5, FrameMeasurements(20))
    assert links.factor(5, 6, FrameMeasurements(30, odometry=T_o_a)) is None


def test_adaptive_noise_is_the_departure_from_constant_velocity_clamped() -> None:
    """TagSLAM's adaptive odometry noise: steady motion gets the floor (accel_min dt^2), a jump
    its own size, and no more than the ceiling (accel_max dt^2); the first measurement departs
    from rest."""
    cfg = EstimatorConfig(odometry_noise="adaptive", odometry_accel_min_mps2=1.0,
                          odometry_accel_max_mps2=10.0,
                          odometry_angular_accel_min_radps2=0.1, odometry_angular_accel_max_radps2=1.0)
    links = OdometryLinks(cfg)
    dt2 = 0.2**2
    step = se3_exp(np.array([0.0, 0.0, 0.01, 0.1, 0.0, 0.0]))  # 0.5 m/s, 0.05 rad/s
    T = np.eye(4)
    links.mark(0, FrameMeasurements(0, odometry=T))
    f = links.factor(0, 1, FrameMeasurements(200_000_000, odometry=T @ step))
    assert f is not None  # from rest: the step itself, 0.1 m and 0.01 rad, above the floor
    np.testing.assert_allclose(f.noiseModel().sigmas(), [0.01] * 3 + [0.1] * 3, rtol=1e-5)
    T = T @ step
    links.mark(1, FrameMeasurements(200_000_000, odometry=T))
    f = links.factor(1, 2, FrameMeasurements(400_000_000, odometry=T @ step))
    assert f is not None  # constant velocity: the floor
    np.testing.assert_allclose(f.noiseModel().sigmas(), [0.1 * dt2] * 3 + [1.0 * dt2] * 3, rtol=1e-9)
    jump = se3_exp(np.array([0.0, 0.0, 0.01, 0.1, 0.25, 0.0]))  # 0.25 m sideways on top of the step
    f = links.factor(1, 2, FrameMeasurements(400_000_000, odometry=T @ jump))
    assert f is not None
    np.testing.assert_allclose(f.noiseModel().sigmas()[3:], [0.25] * 3, rtol=1e-5)
    wild = se3_exp(np.array([0.0, 0.0, 0.01, 0.1, 2.0, 0.0]))  # 2 m: held at the ceiling
    f = links.factor(1, 2, FrameMeasurements(400_000_000, odometry=T @ wild))
    assert f is not None
    np.testing.assert_allclose(f.noiseModel().sigmas()[3:], [10.0 * dt2] * 3, rtol=1e-9)
    fixed = OdometryLinks(EstimatorConfig(odometry_sigma_pos_m=0.05, odometry_sigma_rot_rad=0.02))
    fixed.mark(1, FrameMeasurements(200_000_000, odometry=T))
    f = fixed.factor(1, 2, FrameMeasurements(400_000_000, odometry=T @ wild))
    assert f is not None
    np.testing.assert_allclose(f.noiseModel().sigmas(), [0.02] * 3 + [0.05] * 3)


def test_adaptive_noise_settings_are_checked() -> None:
    msg = r"estimator.odometry_noise must be 'fixed' or 'adaptive', got 'tagslam'"
    with pytest.raises(ConfigError, match=msg):
        EstimatorConfig(odometry_noise="tagslam")
    low = OdometryLinks(EstimatorConfig(odometry_noise="adaptive", odometry_accel_max_mps2=1.0))
    low.mark(0, FrameMeasurements(0, odometry=np.eye(4)))
    f = low.factor(0, 1, FrameMeasurements(200_000_000, odometry=se3_exp(np.array([0, 0, 0, 3.0, 0, 0]))))
    assert f is not None  # a ceiling below the floor (5 m/s^2 by default): the floor holds
    np.testing.assert_allclose(f.noiseModel().sigmas()[3:], [5.0 * 0.2**2] * 3, rtol=1e-9)


@pytest.fixture(scope="module")
def rec() -> Recording:
    return generate(load_scenario("default"), seed=1, duration_s=8.0)


def _frames(rec: Recording, with_odometry: bool) -> tuple[list[FrameMeasurements], int]:
    frames = frames_from(rec.tag_detections)
    t = np.array([f.t_ns for f in frames])
    T = rec.pose_at(t)
    rng = np.random.default_rng(0)
    T_o_w = se3_exp(np.array([0.3, -0.2, 1.0, 5.0, -2.0, 0.5]))  # the odometry's own frame
    odo = [T_o_w @ T[0]]
    for k in range(1, len(frames)):
        odo.append(odo[-1] @ np.linalg.inv(T[k - 1]) @ T[k] @ se3_exp(rng.normal(0.0, STEP, 6)))
    t_end = frames[0].t_ns + round(TAGS_S * 1e9)
    out = [FrameMeasurements(f.t_ns, f.tags if f.t_ns <= t_end else {}, odometry=o if with_odometry else None)
           for f, o in zip(frames, odo)]
    return out, t_end


def test_odometry_holds_the_run_after_the_tags_end(rec: Recording) -> None:
    """Measured: all 161 frames get a state, within 25 mm after 6 s on the odometry alone (1 mm
    and 1 mrad noise per frame, about 13 mm random walk); without odometry the 120 frames after
    the tags have no state at all."""
    cfg = EstimatorConfig(pixel_sigma_px=SIGMA, use_imu=False, odometry_sigma_pos_m=STEP,
                          odometry_sigma_rot_rad=STEP)
    frames, t_end = _frames(rec, True)
    est = MovingHorizonEstimator(rec.rig, rec.tag_map, cfg)
    states, _ = run_mhe(est, None, frames)
    late = [s for s in states if s.t_ns > t_end]
    assert len(states) == len(frames) and len(late) == sum(f.t_ns > t_end for f in frames) > 100
    assert est.counts["odometry_factors"] == len(frames) - 1
    e_late = position_errors(late, rec.pose_at)
    print(f"after the tags: {len(late)} states, position error median {np.median(e_late) * 1e3:.1f} mm, "
          f"max {e_late.max() * 1e3:.1f} mm")
    assert e_late.max() < 0.05
    assert np.median(position_errors([s for s in states if s.t_ns <= t_end], rec.pose_at)) < 3e-3
    res = run_full_batch(rec.rig, rec.tag_map, None, frames, cfg)
    assert len(res.states) == len(frames)
    assert position_errors([s for s in res.states if s.t_ns > t_end], rec.pose_at).max() < 0.05

    plain, _ = _frames(rec, False)
    est0 = MovingHorizonEstimator(rec.rig, rec.tag_map, EstimatorConfig(pixel_sigma_px=SIGMA, use_imu=False))
    states0, _ = run_mhe(est0, None, plain)
    assert not [s for s in states0 if s.t_ns > t_end]  # without odometry the run loses the body
    assert est0.counts["skipped_frames_without_measurements"] == len(late)


def test_bad_odometry_sigmas_are_rejected() -> None:
    from tagvio.errors import ConfigError

    with pytest.raises(ConfigError, match=r"estimator.odometry_sigma_pos_m must be a positive number, got 0"):
        EstimatorConfig(odometry_sigma_pos_m=0)
    with pytest.raises(ConfigError, match=r"estimator.odometry_sigma_rot_rad must be a positive number"):
        EstimatorConfig.from_dict({"odometry_sigma_rot_rad": "x"})


def test_with_an_imu_the_odometry_factors_sit_beside_the_imu_factors() -> None:
    """Measured (6 s, tags all along): 0.31 mm median without, 0.36 mm with odometry of 1 mm /
    1 mrad per frame; one factor per consecutive pair of states. The ratio varies with the seed
    (seeds 1-4: 1.15, 1.08, 1.02, 1.03; before the IMU integration's half-step rotation 0.96, 1.06,
    1.18, 1.03), hence the bound of 1.2x."""
    rec = generate(load_scenario("default"), seed=1, duration_s=6.0)
    frames = frames_from(rec.tag_detections)
    T = rec.pose_at(np.array([f.t_ns for f in frames]))
    rng = np.random.default_rng(0)
    odo = [T[0]]
    for k in range(1, len(frames)):
        odo.append(odo[-1] @ np.linalg.inv(T[k - 1]) @ T[k] @ se3_exp(rng.normal(0.0, STEP, 6)))
    cfg = EstimatorConfig(pixel_sigma_px=SIGMA, odometry_sigma_pos_m=STEP, odometry_sigma_rot_rad=STEP)
    err = {}
    for with_odo in (False, True):
        F = [FrameMeasurements(f.t_ns, f.tags, odometry=o if with_odo else None) for f, o in zip(frames, odo)]
        est = MovingHorizonEstimator(rec.rig, rec.tag_map, cfg)
        states, _ = run_mhe(est, rec.imu, F)
        err[with_odo] = float(np.median(position_errors(states, rec.pose_at)))
        if with_odo:
            assert est.counts["odometry_factors"] == len(states) - 1
    assert err[True] < 1.2 * err[False] and err[True] < 1e-3
