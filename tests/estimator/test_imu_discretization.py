"""The preintegrated deltas over a camera interval against the simulator's exact motion: the error
of integrating instantaneous samples must be of second order in the sample interval (gtsam's
forward-Euler step alone rotates the specific force by the step's start rotation, a first-order
error that biased the camera-IMU extrinsics by millimetres; estimator/imu.py corrects it)."""

from __future__ import annotations

import dataclasses
import itertools

import gtsam
import numpy as np
from numpy.typing import NDArray

from tagvio.estimator.imu import ImuBuffer, preintegration_params
from tagvio.geometry.lie import so3_log
from tagvio.io.calibration import ImuCalibration
from tagvio.io.records import ImuData
from tagvio.sim import load_scenario
from tagvio.sim.build import imu_times_ns, make_motion, seconds
from tagvio.sim.imu import clean_imu

F = NDArray[np.float64]


def _max_errors(rate_hz: float, b_gyro: F, b_accel: F) -> tuple[float, float, float]:
    """Largest (rotation deg, velocity m/s, position m) error of the preintegrated deltas over 40
    camera intervals of 50 ms (frame times between IMU samples) of the calibration sweep, the
    samples carrying the bias the integration is told."""
    sc = load_scenario("calib-aprilgrid")
    sc = dataclasses.replace(sc, imu=dataclasses.replace(sc.imu, rate_hz=rate_hz), duration_s=4.5)
    motion = make_motion(sc)
    t = imu_times_ns(sc)
    clean = clean_imu(t, motion.evaluate(seconds(sc, t)), sc.gravity)
    buf = ImuBuffer()
    buf.add_data(ImuData(t_ns=clean.t_ns, gyro=clean.gyro + b_gyro, accel=clean.accel + b_accel))
    params = preintegration_params(
        ImuCalibration(1.7e-4, 1.9e-5, 2.0e-3, 3.0e-3, gravity_magnitude=sc.gravity)
    )
    bias = gtsam.imuBias.ConstantBias(b_accel, b_gyro)
    g_w = np.array([0.0, 0.0, -sc.gravity])
    frames = sc.start_time_ns + 2_012_345_678 + 50_000_000 * np.arange(41)
    worst = np.zeros(3)
    for t0, t1 in itertools.pairwise(frames):
        iv = buf.interval(int(t0), int(t1))
        assert iv is not None
        pim = iv.integrate(params, bias)
        m = motion.evaluate(seconds(sc, np.array([t0, t1])))
        R0, dt = m.R_w_b[0], (t1 - t0) * 1e-9
        dR = R0.T @ m.R_w_b[1]
        dv = R0.T @ (m.v_w_b[1] - m.v_w_b[0] - g_w * dt)
        dp = R0.T @ (m.p_w_b[1] - m.p_w_b[0] - m.v_w_b[0] * dt - 0.5 * g_w * dt * dt)
        err = (
            np.degrees(np.linalg.norm(so3_log(dR.T @ pim.deltaRij().matrix()))),
            np.linalg.norm(np.asarray(pim.deltaVij()) - dv),
            np.linalg.norm(np.asarray(pim.deltaPij()) - dp),
        )
        worst = np.maximum(worst, err)
    return float(worst[0]), float(worst[1]), float(worst[2])


def test_preintegrated_deltas_match_the_true_motion_to_second_order() -> None:
    zero = np.zeros(3)
    rot200, v200, p200 = _max_errors(200.0, zero, zero)
    # forward Euler with the mean of two samples: 1.6 mm/s and 0.040 mm here; with the half-step
    # rotation 0.011 mm/s and 0.0017 mm (the rotation error, 1.2e-4 deg, was never the problem)
    assert v200 < 3e-5, v200
    assert p200 < 5e-6, p200
    assert rot200 < 5e-4, rot200
    rot1k, v1k, p1k = _max_errors(1000.0, zero, zero)
    assert v1k < 2e-6 and p1k < 3e-7 and rot1k < 3e-5, (v1k, p1k, rot1k)
    # second order: 5x the rate, about 25x smaller errors (forward Euler alone: 4.8x)
    assert v200 / v1k > 15.0 and p200 / p1k > 15.0, (v200 / v1k, p200 / p1k)


def test_the_half_step_rotation_uses_the_bias_corrected_rates() -> None:
    # samples carrying a bias, integrated with that bias: the same accuracy as without
    rot, v, p = _max_errors(200.0, np.array([0.02, -0.03, 0.01]), np.array([0.3, -0.2, 0.4]))
    assert v < 3e-5 and p < 5e-6 and rot < 5e-4, (v, p, rot)
