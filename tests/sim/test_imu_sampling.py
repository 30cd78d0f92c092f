"""Averaged IMU samples (the mean over the sample interval, as an IMU with an averaging output
filter writes them) are the instantaneous ones half an interval earlier, to second order; the
estimator's integration of instantaneous samples therefore sees such an IMU as delayed by half a
sample interval (a time offset), not as a different motion."""

from __future__ import annotations

import dataclasses
import itertools

import gtsam
import numpy as np

from tagvio.estimator.imu import ImuBuffer, preintegration_params
from tagvio.io.calibration import ImuCalibration
from tagvio.sim import load_scenario
from tagvio.sim.build import imu_times_ns, make_motion, seconds
from tagvio.sim.imu import clean_imu, interval_mean_imu


def test_averaged_samples_are_instantaneous_ones_half_an_interval_earlier() -> None:
    sc = load_scenario("calib-aprilgrid")
    sc = dataclasses.replace(sc, duration_s=4.0)
    motion = make_motion(sc)
    t = imu_times_ns(sc)
    ts = seconds(sc, t)
    dt = 1.0 / sc.imu.rate_hz
    mean = interval_mean_imu(t, ts, motion, sc.gravity, dt)
    now = clean_imu(t, motion.evaluate(ts), sc.gravity)
    half = clean_imu(t, motion.evaluate(ts - 0.5 * dt), sc.gravity)
    d_now = np.abs(mean.accel - now.accel).max()
    d_half = np.abs(mean.accel - half.accel).max()
    g_now = np.abs(mean.gyro - now.gyro).max()
    g_half = np.abs(mean.gyro - half.gyro).max()
    print(f"accel {d_now:.2e} -> {d_half:.2e} m/s^2, gyro {g_now:.2e} -> {g_half:.2e} rad/s")
    # against the sample at its stamp: first order (dt/2 x the signal's rate of change); against
    # the sample at t - dt/2: second order (dt^2/24 x its second derivative)
    assert d_half < 4e-4 and g_half < 1e-4, (d_half, g_half)
    assert d_half < d_now / 50.0 and g_half < g_now / 50.0, (d_now, d_half, g_now, g_half)


def test_averaged_samples_integrate_to_the_motion_half_an_interval_earlier() -> None:
    sc = load_scenario("calib-aprilgrid")
    sc = dataclasses.replace(sc, duration_s=4.0)
    motion = make_motion(sc)
    t = imu_times_ns(sc)
    dt_ns = int(t[1] - t[0])
    buf = ImuBuffer()
    buf.add_data(interval_mean_imu(t, seconds(sc, t), motion, sc.gravity, dt_ns * 1e-9))
    params = preintegration_params(ImuCalibration(1.7e-4, 1.9e-5, 2e-3, 3e-3, gravity_magnitude=sc.gravity))
    g_w = np.array([0.0, 0.0, -sc.gravity])
    frames = sc.start_time_ns + 2_000_000_000 + 50_000_000 * np.arange(21)
    worst = {0: 0.0, dt_ns // 2: 0.0}
    for t0, t1 in itertools.pairwise(frames):
        iv = buf.interval(int(t0), int(t1))
        assert iv is not None
        dv_est = np.asarray(iv.integrate(params, gtsam.imuBias.ConstantBias()).deltaVij())
        for shift in worst:
            m = motion.evaluate(seconds(sc, np.array([t0, t1]) - shift))
            dv = m.R_w_b[0].T @ (m.v_w_b[1] - m.v_w_b[0] - g_w * (t1 - t0) * 1e-9)
            worst[shift] = max(worst[shift], float(np.linalg.norm(dv_est - dv)))
    print(
        f"velocity-delta error: as stamped {worst[0]:.2e}, half a sample earlier {worst[dt_ns // 2]:.2e} m/s"
    )
    # read as instantaneous: off by the half-interval delay; shifted by it: at the accuracy of
    # instantaneous samples (0.011 mm/s, tests/estimator/test_imu_discretization.py)
    assert worst[0] > 1e-3, worst
    assert worst[dt_ns // 2] < 3e-5, worst
