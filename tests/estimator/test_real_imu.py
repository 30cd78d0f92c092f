"""The real EuRoC IMU (V1_02_medium excerpt, 200 Hz, real motion and biases) with tag corners
synthesized from its ground truth: virtual 0.3 m tags on the walls of the Vicon room, projected
through EuRoC's cam0 calibration with 0.5 px noise. The estimator runs on the real IMU and
reports its reprojection RMS and ATE."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tagvio.estimator import EstimatorConfig, FrameMeasurements, MovingHorizonEstimator
from tagvio.geometry.lie import interpolate_poses, se3_from_pos_quat_xyzw, se3_from_rt
from tagvio.io.calibration import SensorRig, read_euroc_camera, read_euroc_imu
from tagvio.io.euroc import EurocDataset
from tagvio.io.records import ImuData, TagDetection, TagDetectionsMessage
from tagvio.io.tagmap import TagMap, TagSpec

from ._helpers import position_errors, run_mhe

SIGMA = 0.5
SIZE = 0.3


def _wall_tags() -> TagMap:
    """Tags every metre on the four walls of a 9 x 9.5 m room around the flight, facing inward."""
    specs = []
    for axis, wall, inward in ((0, -4.5, 1.0), (0, 4.5, -1.0), (1, -4.0, 1.0), (1, 5.5, -1.0)):
        z = np.zeros(3)
        z[axis] = inward  # tag z toward the room
        x = np.cross([0.0, 0.0, 1.0], z)
        R = np.stack([x, np.cross(z, x), z], axis=1)
        for a in np.arange(-4.0, 5.01, 1.0):
            for h in (0.8, 1.6, 2.4):
                p = np.array([a, a, h])
                p[axis] = wall
                specs.append(TagSpec("tag36h11", len(specs), SIZE, se3_from_rt(R, p)))
    return TagMap(tuple(specs))


def test_real_euroc_imu_with_synthesized_tags(euroc_v102_excerpt: Path, euroc_micro: Path) -> None:
    ds = EurocDataset.open(euroc_v102_excerpt)
    imu, gt = ds.imu(), ds.ground_truth()
    assert gt is not None
    cam = read_euroc_camera(euroc_micro / "mav0" / "cam0" / "sensor.yaml", "cam0")
    rig = SensorRig(read_euroc_imu(euroc_micro / "mav0" / "imu0" / "sensor.yaml"), (cam,))
    tags = _wall_tags()
    T_gt = se3_from_pos_quat_xyzw(gt.p_w_b, gt.q_w_b_xyzw)
    t0 = max(int(imu.t_ns[0]), int(gt.t_ns[0])) + 500_000_000
    t_frames = t0 + np.arange(0, 160) * 50_000_000  # 8 s at 20 Hz
    T_w_b = interpolate_poses(t_frames, gt.t_ns, T_gt)
    rng = np.random.default_rng(0)
    frames = []
    for t, T in zip(t_frames, T_w_b):
        T_c_w = np.linalg.inv(T @ cam.T_b_c)
        dets = []
        for spec in tags.tags:
            p_c = spec.corners_m() @ T_c_w[:3, :3].T + T_c_w[:3, 3]
            n_c = T_c_w[:3, :3] @ spec.T_m_t[:3, 2]
            if np.any(p_c[:, 2] < 0.3) or float(n_c @ p_c.mean(axis=0)) > 0:
                continue
            uv, valid = cam.camera.project(p_c)
            if not np.all(valid) or not np.all(cam.camera.in_image(uv, margin=2.0)):
                continue
            if np.linalg.norm(uv[1] - uv[0]) < 15.0:
                continue
            dets.append(TagDetection(spec.family, spec.tag_id, uv + rng.normal(0.0, SIGMA, uv.shape)))
        frames.append(FrameMeasurements(int(t), {"cam0": TagDetectionsMessage(int(t), "cam0", tuple(dets))}))
    n_tags = [len(f.tags["cam0"].detections) for f in frames]
    assert np.median(n_tags) >= 3
    est = MovingHorizonEstimator(
        rig, tags, EstimatorConfig(pixel_sigma_px=SIGMA, tag_map_gravity_aligned=True)
    )
    sel = (imu.t_ns >= t0 - 1_000_000_000) & (imu.t_ns <= t_frames[-1])
    states, _ = run_mhe(est, ImuData(imu.t_ns[sel], imu.gyro[sel], imu.accel[sel]), frames)
    ate = float(np.sqrt(np.mean(position_errors(states, lambda t: interpolate_poses(t, gt.t_ns, T_gt)) ** 2)))
    print(
        f"real EuRoC IMU + synthesized tags (median {np.median(n_tags):.0f} in view): {len(states)} states, "
        f"reprojection RMS {est.reprojection_rms_px:.3f} px, ATE {ate * 1e3:.1f} mm, "
        f"counts {dict(est.counts)}"
    )
    assert len(states) >= 140
    assert est.reprojection_rms_px < 2.0 * np.sqrt(2) * SIGMA
    assert ate < 0.02
