"""Bad input: clear errors or counted skips, never a crash or a silent drift."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from tagvio.errors import ConfigError, EstimatorError
from tagvio.estimator import EstimatorConfig, FrameMeasurements, MovingHorizonEstimator
from tagvio.estimator.pnp import check_corners
from tagvio.io.records import ImuData, TagDetection, TagDetectionsMessage
from tagvio.io.tagmap import TagMap
from tagvio.sim.recording import Recording, generate
from tagvio.sim.scenario import load_scenario

from ._helpers import frames_from, position_errors, run_mhe

CFG = EstimatorConfig(pixel_sigma_px=0.3)


@pytest.fixture(scope="module")
def rec() -> Recording:
    return generate(load_scenario("default"), seed=4, duration_s=3.0)


def _with(frame: FrameMeasurements, extra: list[TagDetection], camera: str = "cam0") -> FrameMeasurements:
    msg = frame.tags[camera]
    tags = dict(frame.tags)
    tags[camera] = TagDetectionsMessage(msg.t_ns, camera, msg.detections + tuple(extra))
    return FrameMeasurements(frame.t_ns, tags)


def test_check_corners_reasons() -> None:
    good = np.array([[0.0, 10.0], [10.0, 10.0], [10.0, 0.0], [0.0, 0.0]])
    assert check_corners(good, 4.0) is None
    assert check_corners(np.where(np.eye(4, 2) > 0, np.nan, good), 4.0) == "nan_corners"
    assert check_corners(np.array([[0.0, 0.0], [10.0, 0.0], [20.0, 0.0], [30.0, 0.0]]), 4.0) == "degenerate"
    assert check_corners(good * 0.2, 4.0) == "degenerate"  # 2 px sides


def test_nan_degenerate_duplicate_and_uncalibrated_are_counted_skips(rec: Recording) -> None:
    frames = frames_from(rec.tag_detections)
    nan = TagDetection("tag36h11", 0, np.full((4, 2), np.nan))
    line = TagDetection(
        "tag36h11", 1, np.array([[100.0, 100.0], [150.0, 101.0], [200.0, 102.0], [250.0, 103.0]])
    )
    dup = frames[30].tags["cam0"].detections[0]
    bad = list(frames)
    for k in (30, 31, 32):
        bad[k] = _with(bad[k], [nan, line])
    bad[33] = _with(bad[33], [dup])
    msg = frames[34].tags["cam0"]
    bad[34] = FrameMeasurements(frames[34].t_ns, {**frames[34].tags, "cam7": replace(msg, camera="cam7")})
    est = MovingHorizonEstimator(rec.rig, rec.tag_map, CFG)
    states, _ = run_mhe(est, rec.imu, bad)
    assert est.counts["skipped_nan_corners"] == 3
    assert est.counts["skipped_degenerate"] == 3
    assert est.counts["skipped_duplicate_tag"] == 1
    assert est.counts["skipped_uncalibrated_camera"] == len(msg.detections)
    assert np.sqrt(np.mean(position_errors(states, rec.pose_at) ** 2)) < 3e-3


def test_tag_map_without_the_seen_tags_refuses_to_start_and_says_why(rec: Recording) -> None:
    frames = frames_from(rec.tag_detections)[:10]
    unseen = rec.tag_map.get("tag36h11", 105)  # the floor tag: never in view
    assert unseen is not None
    est = MovingHorizonEstimator(rec.rig, TagMap((unseen,)), CFG)
    _, results = run_mhe(est, rec.imu, frames)
    assert not est.initialized
    assert all(r.state is None for r in results)
    assert "is in the tag map" in results[-1].status and results[-1].status.startswith(
        "initializing: none of the"
    )
    assert est.counts["frames_waiting_for_initialization"] == 10


def test_a_map_tag_never_seen_is_harmless_and_unknown_tags_can_be_refused(rec: Recording) -> None:
    frames = frames_from(rec.tag_detections)
    grid = TagMap(tuple(t for t in rec.tag_map.tags if t.size == 0.12 or t.tag_id == 105))
    est = MovingHorizonEstimator(rec.rig, grid, replace(CFG, estimate_unknown_tags=False))
    states, _ = run_mhe(est, rec.imu, frames)
    assert est.counts["skipped_unknown_tag"] > 0
    assert est.static_parameters().estimated_tags == ()
    assert ("tag36h11", 105) in est.static_parameters().tags
    assert np.sqrt(np.mean(position_errors(states, rec.pose_at) ** 2)) < 3e-3


def test_imu_gap_longer_than_the_limit_reinitializes(rec: Recording) -> None:
    frames = frames_from(rec.tag_detections)
    t = rec.imu.t_ns
    hole = (t > t[0] + 1_500_000_000) & (t < t[0] + 2_200_000_000)
    imu = ImuData(t[~hole], rec.imu.gyro[~hole], rec.imu.accel[~hole])
    est = MovingHorizonEstimator(rec.rig, rec.tag_map, CFG)
    states, results = run_mhe(est, imu, frames)
    re = [r.status for r in results if r.status.startswith("reinitialized")]
    # the frames inside the 0.7 s hole are skipped; the first after it re-initializes, once
    assert len(re) == 1 and "IMU gap of 0.700 s" in re[0] and "max_imu_gap_s = 0.5 s" in re[0]
    assert est.counts["reinitializations"] == 1
    in_hole = [f for f in frames if t[0] + 1_500_000_000 < f.t_ns < t[0] + 2_200_000_000]
    assert est.counts["skipped_frames_in_imu_gap"] == len(in_hole) > 10
    skipped = [r.status for r in results if r.status.startswith("skipped: the frame lies in an IMU gap")]
    assert skipped and skipped[0] == ("skipped: the frame lies in an IMU gap of 0.700 s (limit "
                                      "max_imu_gap_s = 0.5 s)")
    assert est.initialized
    assert np.sqrt(np.mean(position_errors(states, rec.pose_at) ** 2)) < 5e-3


def test_out_of_order_frame_is_skipped(rec: Recording) -> None:
    frames = frames_from(rec.tag_detections)[:30]
    frames.insert(25, frames[10])
    est = MovingHorizonEstimator(rec.rig, rec.tag_map, CFG)
    _, results = run_mhe(est, rec.imu, frames)
    assert results[25].status == "skipped: frame not after the previous one"
    assert est.counts["skipped_out_of_order_frames"] == 1


def test_configuration_errors_name_the_key_and_file(rec: Recording) -> None:
    with pytest.raises(ConfigError, match=r"run.yaml: unknown estimator option\(s\) batchsize"):
        EstimatorConfig.from_dict({"batchsize": 8}, source="run.yaml")
    with pytest.raises(
        ConfigError, match=r"run.yaml: estimator.batch_size must be an integer in 2..50, got 51"
    ):
        EstimatorConfig.from_dict({"batch_size": 51}, source="run.yaml")
    with pytest.raises(ConfigError, match=r"estimator\.pixel_sigma_px must be a positive number"):
        EstimatorConfig(pixel_sigma_px=-1.0)
    with pytest.raises(ConfigError, match=r"estimator\.model_tol must be a positive number, got 0"):
        EstimatorConfig(model_tol=0)
    assert EstimatorConfig.from_dict({"estimate_extrinsics": ["cam0"]}).estimate_extrinsics == ("cam0",)
    assert EstimatorConfig.from_dict(EstimatorConfig().to_dict()) == EstimatorConfig()
    with pytest.raises(EstimatorError, match=r"estimate_extrinsics names camera\(s\) \['cam9'\]"):
        MovingHorizonEstimator(rec.rig, rec.tag_map, EstimatorConfig(estimate_extrinsics=("cam9",)))


def test_without_imu_and_without_tag_map_the_first_pose_is_the_world(rec: Recording) -> None:
    grid = {
        cam: [
            replace(m, detections=tuple(d for d in m.detections if d.family == "tag36h11" and d.tag_id < 24))
            for m in msgs
        ]
        for cam, msgs in rec.tag_detections.items()
    }
    frames = frames_from(grid)[:50]
    est = MovingHorizonEstimator(
        replace(rec.rig, imu=None), None, EstimatorConfig(pixel_sigma_px=0.3, tag_size_m=0.12)
    )
    states, results = run_mhe(est, None, frames)
    assert results[0].status == "ok: initialized"
    np.testing.assert_allclose(states[0].T_w_b, np.eye(4), atol=1e-3)
    assert len(est.static_parameters().estimated_tags) >= 20  # the 0.12 m grid tags
    assert est.reprojection_rms_px < 0.6
    assert est.covariance_newest().shape == (6, 6)


def test_divergence_is_detected_and_reinitializes(rec: Recording) -> None:
    """Detections that jump by 80 px (a wrong tag map, a bad clock): the IMU keeps the state,
    the corners do not fit, and after 3 such frames the estimator restarts, saying why."""
    frames = frames_from(rec.tag_detections)
    bad = list(frames)
    for k in range(40, 50):
        m = bad[k].tags["cam0"]
        shifted = tuple(replace(d, corners=d.corners + np.array([80.0, 0.0])) for d in m.detections)
        bad[k] = FrameMeasurements(bad[k].t_ns, {"cam0": replace(m, detections=shifted)})
    est = MovingHorizonEstimator(rec.rig, rec.tag_map, CFG)
    _, results = run_mhe(est, rec.imu, bad)
    statuses = [r.status for r in results]
    prefix = "reinitialized: diverged (newest corners reproject with"
    assert any(s.startswith(prefix) for s in statuses[40:44])
    assert est.counts["divergences"] >= 1
    assert est.initialized and results[-1].status == "ok"


def test_full_batch_across_a_reinitialization_keeps_one_variable_per_static(rec: Recording) -> None:
    from tagvio.estimator import run_full_batch

    frames = frames_from(rec.tag_detections)
    t = rec.imu.t_ns
    hole = (t > t[0] + 1_500_000_000) & (t < t[0] + 2_200_000_000)
    imu = ImuData(t[~hole], rec.imu.gyro[~hole], rec.imu.accel[~hole])
    b = run_full_batch(rec.rig, rec.tag_map, imu, frames, replace(CFG, estimate_extrinsics=("cam0",)),
                       covariances=True)
    assert b.counts["reinitializations"] == 1
    assert len(b.states) == len(b.mhe_states) > 30
    # 3 s with a still first second: the extrinsic translation is weakly observable, the camera
    # poses (what the tags fix) are not
    T_b_c = b.static.T_b_c["cam0"]
    cams = [replace(st, T_w_b=st.T_w_b @ T_b_c) for st in b.states]
    assert (
        np.sqrt(np.mean(position_errors(cams, lambda t: rec.pose_at(t) @ rec.rig.cameras[0].T_b_c) ** 2))
        < 3e-3
    )
    # within 3 sigma of its marginal per axis (measured 2.4, 2.3, 0.9 cm against sigmas of 3.2, 3.9,
    # 1.5 cm), and the sigmas say "weakly observable"
    d = np.linalg.inv(rec.rig.cameras[0].T_b_c) @ T_b_c
    sigma_t = np.sqrt(np.diag(b.covariances["T_b_c:cam0"])[3:])
    assert np.all(np.abs(d[:3, 3]) < 3.0 * sigma_t), (d[:3, 3], sigma_t)
    assert np.all(sigma_t < 0.06)


def test_a_reinitialization_leaves_each_static_prior_once_in_the_full_batch_history(rec: Recording) -> None:
    """After an IMU hole the new window needs priors on the extrinsics, the time offset and the
    gravity direction again (they restart from their estimates); the full batch's history, which
    holds every factor of the run once, must keep only the first of each: the second is centred
    on an estimate from the same data (counted twice) and doubles the prior's weight."""
    import gtsam

    from tagvio.estimator.keys import GRAVITY, TIME_OFFSET, E

    frames = frames_from(rec.tag_detections)
    t = rec.imu.t_ns
    hole = (t > t[0] + 1_500_000_000) & (t < t[0] + 2_200_000_000)
    imu = ImuData(t[~hole], rec.imu.gyro[~hole], rec.imu.accel[~hole])
    cfg = replace(CFG, estimate_extrinsics=("cam0",), estimate_time_offset=True)
    est = MovingHorizonEstimator(rec.rig, rec.tag_map, cfg, keep_history=True)
    run_mhe(est, imu, frames)
    assert est.counts["reinitializations"] == 1 and est.estimate_gravity
    for key in (E(0), TIME_OFFSET, GRAVITY):
        in_history = [r for r in est.history_factors if r.kind == "prior" and r.keys == {key}]
        assert len(in_history) == 1, (gtsam.DefaultKeyFormatter(key), len(in_history))
        # the window after the restart has its own prior (its marginal, once that state left)
        assert any(key in r.keys and r.kind in ("prior", "marginal") for r in est.window.records)
