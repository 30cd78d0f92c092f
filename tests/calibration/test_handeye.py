"""The hand-eye start: the camera-IMU rotation and time offset from the gyroscope and the camera's
target poses, on the simulator with a camera clock 40 ms ahead of the IMU's."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tagvio.calibration.camera_ba import solve_cameras
from tagvio.calibration.handeye import hand_eye
from tagvio.calibration.start import start_cameras
from tagvio.calibration.views import target_views
from tagvio.errors import EstimatorError
from tagvio.geometry.lie import so3_log
from tagvio.sim import generate, load_scenario

from ._scenes import frames_of, grid_map


def test_rotation_and_offset_of_a_40_ms_clock_offset() -> None:
    sc = load_scenario("calib-aprilgrid")
    sc = dataclasses.replace(sc, cameras=(dataclasses.replace(sc.cameras[0], time_offset_s=-0.04),))
    rec = generate(sc, seed=2, duration_s=4.0)
    views = target_views(frames_of(rec), grid_map(), ("cam0",))
    st = start_cameras(views, {"cam0": (752, 480)}, {"cam0": "radtan"})
    sol = solve_cameras(st.views, st.cameras, st.T_c_c0, st.T_c0_t)
    he = hand_eye(sol.T_c0_t, rec.imu)
    assert abs(he.time_offset_s + 0.04) < 1e-3
    R = sc.cameras[0].T_b_c[:3, :3]
    assert np.degrees(np.linalg.norm(so3_log(R.T @ he.R_b_c))) < 0.3
    assert he.correlation > 0.99 and np.all(he.excitation_rad_s > 0.1)
    with pytest.raises(EstimatorError, match="only 4 pairs of consecutive target views"):
        hand_eye(dict(list(sol.T_c0_t.items())[:5]), rec.imu)
