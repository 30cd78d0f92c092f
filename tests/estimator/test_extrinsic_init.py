"""Cameras without a known pose (``estimator.extrinsics_unknown``): T_b_c initialized from the
data, not from the calibration, then estimated; detections held back until then."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from tagvio.errors import ConfigError, EstimatorError
from tagvio.estimator import EstimatorConfig, MovingHorizonEstimator, run_full_batch
from tagvio.estimator.extrinsic_init import AGREE_M, N_SAMPLES, agreeing, mean_pose
from tagvio.estimator.statics import StaticRegistry
from tagvio.geometry.lie import se3_exp
from tagvio.io.calibration import SensorRig
from tagvio.sim.recording import Recording, generate
from tagvio.sim.scenario import load_scenario

from ._helpers import frames_from, position_errors, run_mhe
from ._tagslam import tagslam_detections, tagslam_rig, tf_pose

SIGMA = 0.3  # the simulator's detection noise (px)


def _err(T_true: np.ndarray, T: np.ndarray) -> tuple[float, float]:
    d = np.linalg.inv(T_true) @ T
    return float(np.linalg.norm(d[:3, 3])), float(np.degrees(np.arccos(np.clip((np.trace(d[:3, :3]) - 1) / 2,
                                                                                 -1.0, 1.0))))


@pytest.fixture(scope="module")
def rec() -> Recording:
    return generate(load_scenario("stereo"), seed=1, duration_s=6.0)


def _rig_without_cam1_pose(rec: Recording) -> SensorRig:
    c0, c1 = rec.rig.cameras
    return SensorRig(rec.rig.imu, (c0, replace(c1, T_b_c=np.eye(4))))  # cam1's pose: nothing known


@pytest.mark.parametrize("use_imu", [True, False])
def test_unknown_extrinsics_are_found_from_the_data_and_estimated(rec: Recording, use_imu: bool) -> None:
    """cam1 given at the identity (its pose is about 90 deg and 6 cm from that): ignored, found
    from the data within 0.5 mm / 0.05 deg (measured 0.17 mm / 0.004 deg with and without IMU;
    the batch the same)."""
    frames = frames_from(rec.tag_detections)
    truth = rec.rig.cameras[1].T_b_c
    rig = _rig_without_cam1_pose(rec)
    cfg = EstimatorConfig(pixel_sigma_px=SIGMA, extrinsics_unknown=("cam1",), use_imu=use_imu)
    est = MovingHorizonEstimator(rig, rec.tag_map, cfg)
    states, results = run_mhe(est, rec.imu if use_imu else None, frames)
    dt, dr = _err(truth, est.static_parameters().T_b_c["cam1"])
    print(f"use_imu {use_imu}: cam1 T_b_c {dt * 1e3:.2f} mm {dr:.4f} deg, counts "
          f"{ {k: v for k, v in est.counts.items() if 'extr' in k} }")
    assert dt < 5e-4 and dr < 0.05
    assert est.counts["extrinsics_initialized"] == 1
    assert est.counts["extrinsic_init_samples"] >= N_SAMPLES
    # held back until initialized: only in the first frames, then every cam1 detection is used
    held = [r.counts.get("detections_held_extrinsics_unknown", 0) for r in results]
    first_used = next(k for k, r in enumerate(results) if r.counts.get("extrinsics_initialized"))
    assert sum(held) == est.counts["detections_held_extrinsics_unknown"] > 0
    assert all(h == 0 for h in held[first_used + 1:])
    for k in range(first_used + 1):  # before: every cam1 detection of a frame with a state
        if results[k].state is not None and "cam1" in frames[k].tags:
            assert held[k] == len(frames[k].tags["cam1"].detections)
    assert np.median(position_errors(states, rec.pose_at)) < (1e-3 if use_imu else 3e-3)
    if use_imu:
        b = run_full_batch(rig, rec.tag_map, rec.imu, frames, cfg)
        dt, dr = _err(truth, b.static.T_b_c["cam1"])
        assert dt < 5e-4 and dr < 0.05
        # the detections held back before cam1 was found join the batch (batch_views.py)
        assert b.counts["batch_detections_added"] == b.counts["detections_held_extrinsics_unknown"] > 0


def test_samples_agree_around_their_medoid_and_average() -> None:
    rng = np.random.default_rng(0)
    T0 = se3_exp(np.array([0.1, -0.2, 0.3, 0.11, 0.0, 0.01]))
    good = [T0 @ se3_exp(np.r_[rng.normal(0, 1e-3, 3), rng.normal(0, 1e-3, 3)]) for _ in range(6)]
    bad = T0 @ se3_exp(np.array([0.0, 0.0, 0.0, 3 * AGREE_M, 0.0, 0.0]))
    kept = agreeing([*good[:3], bad, *good[3:]])
    assert len(kept) == 6 and not any(T is bad for T in kept)
    m = mean_pose(kept)
    dt, dr = _err(T0, m)
    assert dt < 2e-3 and dr < 0.2
    np.testing.assert_allclose(m[:3, :3] @ m[:3, :3].T, np.eye(3), atol=1e-12)


def test_bad_extrinsics_unknown_settings_say_what_is_wrong(rec: Recording) -> None:
    with pytest.raises(ConfigError, match=r"estimator.extrinsics_unknown must be a list of camera names"):
        EstimatorConfig(extrinsics_unknown=(1,))  # type: ignore[arg-type]
    assert EstimatorConfig(extrinsics_unknown="cam1, cam2").extrinsics_unknown == ("cam1", "cam2")  # type: ignore[arg-type]
    with pytest.raises(EstimatorError, match=r"estimator.extrinsics_unknown names camera\(s\) \['cam7'\]"):
        StaticRegistry(rec.rig, rec.tag_map, EstimatorConfig(extrinsics_unknown=("cam7",)))
    with pytest.raises(EstimatorError, match=r"lists every camera \(cam0, cam1\): at least one camera needs"):
        StaticRegistry(rec.rig, rec.tag_map, EstimatorConfig(extrinsics_unknown=("cam0", "cam1")))


def test_a_pending_camera_is_hidden_until_initialized(rec: Recording) -> None:
    cfg = EstimatorConfig(extrinsics_unknown=("cam1",))
    st = StaticRegistry(_rig_without_cam1_pose(rec), rec.tag_map, cfg)
    assert st.camera("cam1") is None and st.calibration("cam1") is not None
    assert not st.extrinsic_known("cam1") and st.extrinsics_pending == ("cam1",)
    with pytest.raises(EstimatorError, match="not initialized yet"):
        st.extrinsic("cam1")
    T = rec.rig.cameras[1].T_b_c
    st.set_unknown_extrinsic("cam1", T)
    cal = st.camera("cam1")
    assert cal is not None and st.extrinsics_pending == ()
    np.testing.assert_array_equal(cal.T_b_c, T)
    key, T_b_c = st.extrinsic("cam1")
    assert key is not None
    np.testing.assert_array_equal(T_b_c, T)
    _, facs = st.take_pending()
    np.testing.assert_allclose(facs[0].noiseModel().sigmas(), np.ones(6))  # very weak prior


def test_tagslam_stereo_case_finds_the_camera_missing_from_camera_poses(tagslam_case) -> None:  # type: ignore[no-untyped-def]
    """TagSLAM's test_2: cam1 is missing from camera_poses.yaml (it looks about 90 deg away from
    cam0); one tag (306) is known, the 12 others are estimated online. tagvio finds cam1's pose
    from the data within 3 mm / 0.4 deg of TagSLAM's estimate (measured over 120 frames from the
    first sight of tag 306: 1.6 mm / 0.20 deg; over the whole run 1.4 mm / 0.19 deg)."""
    from tagvio.io.tagmap import TagMap, TagSpec

    case = tagslam_case(2)
    dets = tagslam_detections(case, {"cam0": "/stereo/left/tags", "cam1": "/stereo/right/tags"})
    frames = frames_from(dets)
    k0 = next(k for k, f in enumerate(frames)
              if "cam0" in f.tags and any(d.tag_id == 306 for d in f.tags["cam0"].detections))
    tags = TagMap((TagSpec("tag36h11", 306, 0.16, np.eye(4)),))  # tagslam.yaml: tag 306 at the origin
    cfg = EstimatorConfig(extrinsics_unknown=("cam1",), use_imu=False, tag_size_m=0.16)
    est = MovingHorizonEstimator(tagslam_rig(case), tags, cfg)
    run_mhe(est, None, frames[k0:k0 + 120])
    assert est.counts["extrinsics_initialized"] == 1
    dt, dr = _err(tf_pose(case / "reference.bag", "rig", "cam1"), est.static_parameters().T_b_c["cam1"])
    print(f"test_2 cam1 against TagSLAM: {dt * 1e3:.2f} mm, {dr:.3f} deg; corner RMS "
          f"{est.reprojection_rms_px:.2f} px")
    assert dt < 3e-3 and dr < 0.4
    assert est.reprojection_rms_px < 0.6
