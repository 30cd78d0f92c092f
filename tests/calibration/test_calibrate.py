"""The visual-inertial calibration on a short simulated AprilGrid recording (stereo, IMU, camera
clocks 12 ms behind the IMU's): from nothing but the image sizes, against the truth; from a bad
start of the camera-IMU extrinsics (5 cm / 10 deg off), the same result."""

from __future__ import annotations

import numpy as np

from tagvio.calibration.calibrate import CalibrationOptions, calibrate
from tagvio.calibration.visual_inertial import solve_visual_inertial
from tagvio.geometry.lie import se3_exp, so3_log

from ._scenes import frames_of, grid_map, sim_recording

NAMES = ("cam0", "cam1")


def test_visual_inertial_from_nothing_and_from_a_bad_start() -> None:
    rec = sim_recording(4.0)
    frames = frames_of(rec)
    r = calibrate(rec.rig, grid_map(), frames, rec.imu, NAMES, CalibrationOptions(time_offset=True))
    truth = {c.name: c for c in rec.scenario.cameras}
    assert r.vi is not None and r.hand_eye is not None and r.vi.batch.converged
    # time offset (Kalibr's t_imu = t_cam + t_d) within 0.5 ms, the correlation's start within 1 ms
    # (the batch's standard deviation, 0.06 ms, is smaller than its error here, 0.22 ms:
    # benchmarks/calibrate_bench.py measures the NEES over seeds)
    td, sd = r.vi.time_offset_s, float(np.sqrt(r.vi.batch.covariances["time_offset"][0, 0]))
    assert td is not None and abs(td - 0.012) < 5e-4, (td, sd)
    assert abs(r.hand_eye.time_offset_s - 0.012) < 1e-3
    # hand-eye rotation within 0.5 deg of the truth
    R_true = truth["cam0"].T_b_c[:3, :3]
    assert np.degrees(np.linalg.norm(so3_log(R_true.T @ r.hand_eye.R_b_c))) < 0.5
    for cal in r.rig.cameras:
        t = truth[cal.name]
        err = cal.camera.as_params() - t.camera.as_params()
        assert np.all(np.abs(err) < 3 * r.cameras.std[cal.name]["intrinsics"]), err
        E = np.linalg.inv(t.T_b_c) @ cal.T_b_c
        # the batch's extrinsics are within 0.3 deg / 1 cm of the truth (its standard deviations are
        # smaller than its errors here: benchmarks/calibrate_bench.py measures the NEES)
        assert np.degrees(np.linalg.norm(so3_log(E[:3, :3]))) < 0.3
        assert np.linalg.norm(E[:3, 3]) < 0.01
        assert cal.timeshift_ns == round(td * 1e9)
    # a bad start: the true extrinsics 5 cm / 10 deg off, the time offset 10 ms off
    bad = {
        c: truth[c].T_b_c @ se3_exp(np.r_[np.radians(10.0) * np.array([0.0, 0.6, 0.8]), 0.05, 0.0, 0.0])
        for c in NAMES
    }
    again = solve_visual_inertial(
        rec.rig.imu,
        r.cameras.cameras,
        bad,
        {c: 20.0 for c in NAMES},
        grid_map(),
        rec.imu,
        frames,
        time_offset_s=0.002,
        estimate_time_offset=True,
        pixel_sigma_px=r.cameras.sigma_px,
    )
    assert again.time_offset_s is not None and abs(again.time_offset_s - td) < 0.05 * sd
    for a, b in zip(again.rig.cameras, r.rig.cameras):
        D = np.linalg.inv(a.T_b_c) @ b.T_b_c
        sd_b = np.sqrt(np.diag(r.vi.batch.covariances[f"T_b_c:{b.name}"]))  # the same within 0.1 sigma
        assert np.linalg.norm(so3_log(D[:3, :3])) < 0.1 * sd_b[:3].min()
        assert np.linalg.norm(D[:3, 3]) < 0.1 * sd_b[3:].min()
