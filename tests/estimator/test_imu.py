"""IMU side: preintegration parameters, exact interval integration, the gravity-direction factor's
sign convention, prediction against the simulator's exact IMU."""

from __future__ import annotations

import itertools

import gtsam
import numpy as np
import pytest

from tagvio.errors import EstimatorError
from tagvio.estimator.imu import ImuBuffer, imu_missing, imu_through, predict, preintegration_params
from tagvio.estimator.init import align_velocity_gravity, zero_yaw_tilt
from tagvio.io.calibration import ImuCalibration
from tagvio.io.records import ImuSample
from tagvio.sim.recording import generate
from tagvio.sim.scenario import load_scenario

CAL = ImuCalibration(1.7e-4, 1.9e-5, 2.0e-3, 3.0e-3)


def test_params_take_continuous_densities_squared() -> None:
    p = preintegration_params(CAL, integration_sigma=1e-4)
    np.testing.assert_allclose(p.getGyroscopeCovariance(), np.eye(3) * 1.7e-4**2)
    np.testing.assert_allclose(p.getAccelerometerCovariance(), np.eye(3) * 2.0e-3**2)
    np.testing.assert_allclose(p.getBiasOmegaCovariance(), np.eye(3) * 1.9e-5**2)
    np.testing.assert_allclose(p.getBiasAccCovariance(), np.eye(3) * 3.0e-3**2)
    np.testing.assert_allclose(np.asarray(p.n_gravity).ravel(), [0.0, 0.0, -9.81])


def test_params_reject_non_positive_density() -> None:
    with pytest.raises(EstimatorError, match="gyro_noise_density must be a positive density"):
        preintegration_params(ImuCalibration(0.0, 1.9e-5, 2.0e-3, 3.0e-3))


def _buffer(t_ns: np.ndarray, f) -> ImuBuffer:  # type: ignore[no-untyped-def]
    b = ImuBuffer()
    for t in t_ns:
        b.add(ImuSample(int(t), f(t * 1e-9), 2.0 * f(t * 1e-9)))
    return b


def test_interval_splits_samples_and_interpolates_frame_times_exactly() -> None:
    """A linear signal integrated between frame times that fall between samples: the integral
    of the piecewise-linear interpolation is exact for it."""
    t = np.arange(0, 21) * 5_000_000  # 200 Hz, 0 .. 100 ms
    slope = np.array([1.0, -2.0, 0.5])
    buf = _buffer(t, lambda s: slope * s + 0.1)
    t0, t1 = 12_345_678, 87_654_321
    iv = buf.interval(t0, t1)
    assert iv is not None
    assert iv.dt.sum() == pytest.approx((t1 - t0) * 1e-9, abs=1e-15)
    integral = np.sum(iv.gyro * iv.dt[:, None], axis=0)
    a, b = t0 * 1e-9, t1 * 1e-9
    np.testing.assert_allclose(integral, slope * (b * b - a * a) / 2 + 0.1 * (b - a), rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(
        np.sum(iv.accel * iv.dt[:, None], axis=0), 2 * integral, rtol=1e-12, atol=1e-15
    )
    assert iv.max_gap_s == pytest.approx(0.005)


def test_interval_reports_gaps_and_rejects_bad_samples() -> None:
    t = np.r_[np.arange(0, 10), np.arange(60, 70)] * 5_000_000  # a 255 ms hole
    buf = _buffer(t, lambda s: np.ones(3))
    iv = buf.interval(10_000_000, 330_000_000)
    assert iv is not None and iv.max_gap_s == pytest.approx(0.255)
    assert not buf.add(ImuSample(1, np.zeros(3), np.zeros(3)))  # out of order
    assert not buf.add(ImuSample(10**12, np.array([np.nan, 0, 0]), np.zeros(3)))


def test_interval_is_reused_until_the_samples_change() -> None:
    """The estimator asks for the same interval twice per frame (gap check, preintegration): the
    second answer is the first; a new sample, or dropped old ones, make it compute again."""
    t = np.arange(0, 21) * 5_000_000
    buf = _buffer(t, lambda s: np.full(3, s))
    iv = buf.interval(12_000_000, 97_000_000)
    assert iv is not None and buf.interval(12_000_000, 97_000_000) is iv
    assert buf.interval(12_000_000, 98_000_000) is not iv
    held = buf.interval(12_000_000, 103_000_000)  # past the newest sample (100 ms): held
    assert held is not None and held.gyro[-1, 0] == pytest.approx(0.1)
    assert buf.add(ImuSample(105_000_000, np.full(3, 1.0), np.full(3, 1.0)))
    fresh = buf.interval(12_000_000, 103_000_000)
    assert fresh is not None and fresh is not held and fresh.gyro[-1, 0] > 0.1 + 0.1  # now interpolated
    buf.drop_before(50_000_000)
    again = buf.interval(12_000_000, 103_000_000)
    assert again is not fresh and again is not None and again.t0_ns == 12_000_000


def test_gravity_direction_factor_wants_the_direction_of_gravity() -> None:
    """CombinedImuFactorWithGravityDirection: the Unit3 is the direction gravity points to."""
    from gtsam.symbol_shorthand import B, G, V, X

    p = preintegration_params(CAL)
    pim = gtsam.PreintegratedCombinedMeasurements(p, gtsam.imuBias.ConstantBias())
    d = np.array([0.3, 0.1, -0.9]) / np.linalg.norm([0.3, 0.1, -0.9])  # gravity in a tilted map frame
    for _ in range(100):  # still body: the accelerometer measures -g in the body (= map) frame
        pim.integrateMeasurement(-9.81 * d, np.zeros(3), 0.01)
    f = gtsam.CombinedImuFactorWithGravityDirection(X(0), V(0), X(1), V(1), B(0), B(1), G(0), pim, 9.81)
    v = gtsam.Values()
    for i in range(2):
        v.insert(X(i), gtsam.Pose3())
        v.insert(V(i), np.zeros(3))
        v.insert(B(i), gtsam.imuBias.ConstantBias())
    right, wrong = gtsam.Values(v), gtsam.Values(v)
    right.insert(G(0), gtsam.Unit3(d))
    wrong.insert(G(0), gtsam.Unit3(-d))
    assert f.error(right) < 1e-9
    assert f.error(wrong) > 1e3


def test_predict_matches_the_simulated_motion() -> None:
    rec = generate(load_scenario("default"), seed=3, duration_s=4.0)
    buf = ImuBuffer()
    buf.add_data(rec.imu_clean)
    p = preintegration_params(rec.rig.imu)
    t0, t1 = 2_000_000_000 + rec.imu.t_ns[0] + 2_500_000, 2_050_000_000 + rec.imu.t_ns[0] + 1_000_000
    iv = buf.interval(int(t0), int(t1))
    assert iv is not None
    pim = iv.integrate(p, gtsam.imuBias.ConstantBias())
    s0, s1 = rec.state_at(int(t0)), rec.state_at(int(t1))
    T1, v1 = predict(s0.T_w_b().reshape(4, 4), s0.v_w_b.reshape(3), pim, np.array([0.0, 0.0, -9.81]))
    assert np.linalg.norm(T1[:3, 3] - s1.p_w_b.reshape(3)) < 2e-5
    assert np.linalg.norm(v1 - s1.v_w_b.reshape(3)) < 5e-4


def test_zero_yaw_tilt_maps_up_to_z_without_yaw() -> None:
    up = np.array([0.2, -0.3, 0.9])
    R = zero_yaw_tilt(up)
    np.testing.assert_allclose(R @ (up / np.linalg.norm(up)), [0, 0, 1], atol=1e-12)
    assert abs(np.arctan2(R[1, 0], R[0, 0])) < 1e-12


def test_alignment_recovers_velocity_and_gravity_from_exact_data() -> None:
    rec = generate(
        load_scenario("default", {"trajectory.static_s": 0.0, "trajectory.ramp_s": 0.0}),
        seed=0,
        duration_s=2.0,
    )
    buf = ImuBuffer()
    buf.add_data(rec.imu_clean)
    p = preintegration_params(rec.rig.imu)
    times = rec.frame_times_ns["cam0"][2:10]
    poses = [rec.pose_at(int(t)).reshape(4, 4) for t in times]
    dts, dps, dvs = [], [], []
    for a, b in itertools.pairwise(times):
        iv = buf.interval(int(a), int(b))
        assert iv is not None
        pim = iv.integrate(p, gtsam.imuBias.ConstantBias())
        dts.append(pim.deltaTij())
        dps.append(np.asarray(pim.deltaPij()))
        dvs.append(np.asarray(pim.deltaVij()))
    out = align_velocity_gravity(poses, dts, dps, dvs, 9.81)
    assert out is not None
    vs, g, err = out
    np.testing.assert_allclose(g, [0, 0, -9.81], atol=0.02)
    v_true = rec.state_at(times).v_w_b.reshape(-1, 3)
    assert np.max(np.abs(np.stack(vs) - v_true)) < 5e-3
    assert err < 0.01


def test_feeding_through_the_first_sample_after_a_frame_and_what_is_missing() -> None:
    """``imu_through``: the samples up to a frame and the first after it (none more at an exact
    stamp); ``imu_missing``: a frame after the last sample or inside a hole beyond the limit."""
    t = np.array([0, 5, 10, 15, 700, 705], dtype=np.int64) * 1_000_000
    assert imu_through(t, 0, 7_000_000) == 3  # 0, 5 and 10 ms
    assert imu_through(t, 0, 10_000_000) == 3  # the frame on a sample: no later one needed
    assert imu_through(t, 3, 7_000_000) == 3  # never backwards
    assert imu_through(t, 0, 900_000_000) == 6  # after the end: all there is
    buf = ImuBuffer()
    for ti in t[:4]:
        buf.add(ImuSample(int(ti), np.zeros(3), np.array([0.0, 0.0, 9.81])))
    assert buf.around(7_000_000) == (5_000_000, 10_000_000) and buf.around(5_000_000) == (5_000_000,) * 2
    assert imu_missing(buf, 12_000_000, 0.5) is None
    assert imu_missing(buf, 18_000_000, 0.5) == (
        "skipped_frames_imu_behind", "no IMU data up to the frame (newest sample 3.0 ms older)")
    for ti in t[4:]:
        buf.add(ImuSample(int(ti), np.zeros(3), np.array([0.0, 0.0, 9.81])))
    assert imu_missing(buf, 300_000_000, 0.5) == (
        "skipped_frames_in_imu_gap", "the frame lies in an IMU gap of 0.685 s (limit max_imu_gap_s = 0.5 s)")
    assert imu_missing(buf, 300_000_000, 1.0) is None

