"""A small, exactly known EuRoC folder for the pipeline tests (not a test module).

A body moves smoothly in front of a wall of tags at x = 3 m; two cameras look along +x (stereo,
11 cm baseline, equal stamps). Tag detections are exact projections (plus optional noise), so a
test knows what every frame holds. Frames: world w (z up), body b = IMU, cameras c0/c1 (OpenCV).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from tagvio.geometry.camera import PinholeCamera
from tagvio.geometry.lie import matrix_to_quat_xyzw, se3_from_rt, se3_inv, so3_exp
from tagvio.io.calibration import CameraCalibration, ImuCalibration, SensorRig
from tagvio.io.euroc_writer import EurocWriter
from tagvio.io.records import GroundTruthState, TagDetection, TagDetectionsMessage
from tagvio.io.tagmap import TagMap, TagSpec

T0_NS = 1_000_000_000_000
IMU_DT_NS = 5_000_000
CAM_DT_NS = 50_000_000
TAG_SIZE = 0.2

R_B_C = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # camera z along body x
R_W_T = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # tag faces -x (toward the body)


def camera_model() -> PinholeCamera:
    return PinholeCamera(640, 480, 400.0, 400.0, 319.5, 239.5)


def rig(n_cameras: int = 2, imu: bool = True) -> SensorRig:
    cams = tuple(
        CameraCalibration(f"cam{i}", camera_model(), se3_from_rt(R_B_C, np.array([0.0, -0.11 * i, 0.0])))
        for i in range(n_cameras)
    )
    return SensorRig(ImuCalibration(1.7e-4, 1.9e-5, 2e-3, 3e-3) if imu else None, cams)


def tag_map() -> TagMap:
    specs = []
    for k, (y, z) in enumerate([(-0.4, 0.3), (0.0, 0.3), (0.4, 0.3), (-0.4, -0.3), (0.0, -0.3), (0.4, -0.3)]):
        specs.append(TagSpec("tag36h11", k, TAG_SIZE, se3_from_rt(R_W_T, np.array([3.0, y, z]))))
    return TagMap(tuple(specs))


def pose(t_ns: int) -> NDArray[np.float64]:
    """T_w_b at t_ns: a slow sway in y and z with a small yaw."""
    t = (t_ns - T0_NS) * 1e-9
    p = np.array([0.1 * np.sin(0.5 * t), 0.2 * np.sin(t), 0.1 * np.cos(0.7 * t) - 0.1])
    R = so3_exp(np.array([0.0, 0.0, 0.05 * np.sin(0.8 * t)]))
    return se3_from_rt(R, p)


def detections(
    t_ns: int,
    cam: CameraCalibration,
    tmap: TagMap,
    noise_px: float = 0.0,
    rng: np.random.Generator | None = None,
) -> TagDetectionsMessage:
    T_c_w = se3_inv(pose(t_ns) @ cam.T_b_c)
    dets = []
    for spec in tmap.tags:
        p_w = spec.corners_m()
        p_c = p_w @ T_c_w[:3, :3].T + T_c_w[:3, 3]
        uv, ok = cam.camera.project(p_c)
        if not ok.all() or not cam.camera.in_image(uv).all():
            continue
        if noise_px and rng is not None:
            uv = uv + rng.normal(scale=noise_px, size=uv.shape)
        dets.append(TagDetection(spec.family, spec.tag_id, uv))
    return TagDetectionsMessage(t_ns, cam.name, tuple(dets))


def write_dataset(
    path: Path,
    duration_s: float = 1.0,
    n_cameras: int = 2,
    with_imu: bool = True,
    with_ground_truth: bool = True,
    with_tag_map: bool = True,
    drop_frames: tuple[int, ...] = (),
    blind_frames: tuple[int, ...] = (),
    with_images: bool = False,
    imu_beyond_s: float = 0.0,
) -> Path:
    """Write the EuRoC folder; ``drop_frames``: frame indices at which cam1 has no detections;
    ``blind_frames``: frame indices at which no camera has any; ``with_images``: blank images
    listed in camN/data.csv (their times only matter); ``imu_beyond_s``: IMU samples recorded
    for that long after the last frame."""
    r = rig(n_cameras, imu=with_imu)
    tmap = tag_map()
    n_imu = round((duration_s + imu_beyond_s) * 1e9 / IMU_DT_NS) + 1
    with EurocWriter(path) as w:
        w.write_rig(r)
        if with_tag_map:
            w.write_tag_map(tmap)
        if with_imu:
            for i in range(n_imu):
                w.add_imu(T0_NS + i * IMU_DT_NS, np.zeros(3), np.array([0.0, 0.0, 9.81]))
        n_cam = round(duration_s * 1e9 / CAM_DT_NS) + 1
        for k in range(n_cam):
            t = T0_NS + k * CAM_DT_NS
            for cam in r.cameras:
                if with_images:
                    w.add_image(cam.name, t, np.zeros((4, 4), np.uint8))
                if (cam.name == "cam1" and k in drop_frames) or k in blind_frames:
                    continue
                w.add_tag_detections(detections(t, cam, tmap))
        if with_ground_truth:
            for i in range(n_imu):
                t = T0_NS + i * IMU_DT_NS
                T = pose(t)
                w.add_ground_truth(
                    GroundTruthState(
                        t, T[:3, 3], matrix_to_quat_xyzw(T[:3, :3]), np.zeros(3), np.zeros(3), np.zeros(3)
                    )
                )
    return path
