"""The visual-inertial batch on exact data (no IMU noise, bias or walk, 0.01 px corners, true
intrinsics, no time offset), started at the truth, stays at the truth: a discretization error of
the IMU integration shows here as a bias of the camera-IMU extrinsics (2.7 mm / 0.13 deg on this
3 s scene at 200 Hz before the half-step rotation of estimator/imu.py, 0.09 mm / 0.0004 deg after)."""

from __future__ import annotations

import dataclasses

import numpy as np

from tagvio.calibration.visual_inertial import RESTAMP_S, ViSolution, solve_visual_inertial
from tagvio.geometry.lie import so3_log
from tagvio.sim import Scenario, generate, load_scenario
from tagvio.sim.imu import ImuErrorModel

from ._scenes import frames_of, grid_map


def _exact(time_offset_s: float, estimate: bool) -> tuple[Scenario, ViSolution]:
    """3 s of the sweep with exact IMU samples (200 Hz) and 0.01 px corners, the cameras
    ``time_offset_s`` behind the IMU; solved from the true extrinsics with the offset started at 0."""
    sc = load_scenario("calib-aprilgrid")
    exact = ImuErrorModel(
        noise=False, bias_walk=False, initial_gyro_bias=(0.0, 0.0, 0.0), initial_accel_bias=(0.0, 0.0, 0.0)
    )
    sc = dataclasses.replace(
        sc,
        imu=dataclasses.replace(sc.imu, rate_hz=200.0, errors=exact),
        cameras=tuple(dataclasses.replace(c, time_offset_s=time_offset_s) for c in sc.cameras),
        detections=dataclasses.replace(sc.detections, pixel_sigma=0.01),
    )
    rec = generate(sc, seed=0, duration_s=3.0)
    sol = solve_visual_inertial(
        rec.rig.imu,
        {c.name: c.camera for c in sc.cameras},
        {c.name: c.T_b_c for c in sc.cameras},
        {c.name: c.rate_hz for c in sc.cameras},
        grid_map(),
        rec.imu,
        frames_of(rec),
        time_offset_s=0.0,
        estimate_time_offset=estimate,
        pixel_sigma_px=0.3,
    )
    return sc, sol


def test_exact_data_keep_the_extrinsics_at_the_truth() -> None:
    sc, sol = _exact(0.0, estimate=False)
    assert sol.batch.converged
    for c in sc.cameras:
        est = next(x for x in sol.rig.cameras if x.name == c.name)
        E = np.linalg.inv(c.T_b_c) @ est.T_b_c
        assert np.linalg.norm(E[:3, 3]) < 1.2e-4, (c.name, E[:3, 3])
        assert np.degrees(np.linalg.norm(so3_log(E[:3, :3]))) < 0.005, c.name


def test_a_12_ms_offset_is_solved_at_its_own_stamps_and_keeps_the_extrinsics() -> None:
    """Exact data with the cameras 12 ms behind the IMU, the offset started at 0 (3 s): the corner
    factors model the remainder of the offset to first order (the state's pose moved by the body
    twist), which ignores the acceleration over it; solved once, T_b_c was 3.5 mm / 0.07 deg off
    and the offset 0.07 ms. The frames are re-stamped by the estimate and solved again until the
    remainder is under ``RESTAMP_S``: measured T_b_c within 0.095 mm / 0.0004 deg, the offset
    within 0.3 us. (The last frame, 12 ms after the IMU's last sample, is skipped: integrated up to
    with the last sample held, it put T_b_c 0.6 mm off with the offset known.)"""
    sc, sol = _exact(0.012, estimate=True)
    assert sol.batch.converged and sol.time_offset_s is not None
    assert sol.batch.counts["skipped_frames_imu_behind"] == 1  # the last frame, after the IMU's end
    assert abs(sol.time_offset_s - 0.012) < 5e-6
    rest = next(iter(sol.batch.static.time_offset_s.values()))
    assert abs(rest) <= RESTAMP_S  # the last solve's remainder
    for c in sc.cameras:
        est = next(x for x in sol.rig.cameras if x.name == c.name)
        assert est.timeshift_ns == round(sol.time_offset_s * 1e9)
        E = np.linalg.inv(c.T_b_c) @ est.T_b_c
        assert np.linalg.norm(E[:3, 3]) < 2e-4, (c.name, E[:3, 3])
        assert np.degrees(np.linalg.norm(so3_log(E[:3, :3]))) < 0.002, c.name
