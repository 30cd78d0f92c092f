"""The real EuRoC cam_april calibration detections (stereo, tags only, no IMU): the estimator
runs with its random-walk motion model and reports the corner reprojection RMS."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tagvio.estimator import EstimatorConfig, MovingHorizonEstimator, run_full_batch
from tagvio.io.euroc import EurocDataset

from ._helpers import frames_from, run_mhe


def test_cam_april_tags_without_imu(cam_april_tags: Path) -> None:
    d = EurocDataset.open(cam_april_tags)
    assert d.rig.imu is None and d.tag_map is not None
    frames = frames_from({c: d.tag_detections(c) for c in d.camera_names})  # type: ignore[misc]
    est = MovingHorizonEstimator(d.rig, d.tag_map, EstimatorConfig())
    states, results = run_mhe(est, None, frames)
    print(
        f"cam_april_tags MHE: {len(states)} states, reprojection RMS {est.reprojection_rms_px:.3f} px, "
        f"{est.reprojection.n} corners, {est.reprojection.n_outliers} beyond the Huber threshold"
    )
    assert results[0].status == "ok: initialized"
    assert len(states) == len(frames) == 30
    assert est.reprojection.n == est.counts["corners"] > 7000
    assert 0.3 < est.reprojection_rms_px < 1.2
    # stereo extrinsics estimated in the full batch stay at EuRoC's calibration (11 cm baseline)
    b = run_full_batch(d.rig, d.tag_map, None, frames, EstimatorConfig(estimate_extrinsics=("cam1",)))
    T_c0_c1_cal = np.linalg.inv(d.rig.camera("cam0").T_b_c) @ d.rig.camera("cam1").T_b_c
    T_c0_c1 = np.linalg.inv(b.static.T_b_c["cam0"]) @ b.static.T_b_c["cam1"]
    print(
        f"cam_april_tags batch: reprojection RMS {b.reprojection_rms_px:.3f} px, "
        f"baseline {np.linalg.norm(T_c0_c1[:3, 3]) * 1e3:.2f} mm "
        f"(EuRoC {np.linalg.norm(T_c0_c1_cal[:3, 3]) * 1e3:.2f})"
    )
    assert np.linalg.norm(T_c0_c1[:3, 3] - T_c0_c1_cal[:3, 3]) < 3e-3
    assert b.reprojection_rms_px <= est.reprojection_rms_px + 1e-3
