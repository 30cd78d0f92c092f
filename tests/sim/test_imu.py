"""The simulated IMU is consistent with the ground truth (by integration) and its noise with its model."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray

from tagvio.geometry.lie import quat_xyzw_to_matrix, so3_exp, so3_log
from tagvio.io.records import ImuData
from tagvio.sim import generate, load_scenario
from tagvio.sim.imu import ImuErrorModel, corrupt_imu, sensor_matrix

F = NDArray[np.float64]


def _qmul(a: F, b: F) -> F:
    w1, x1, y1, z1 = np.moveaxis(a, -1, 0)
    w2, x2, y2, z2 = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ],
        axis=-1,
    )


def _qrot(q: F, v: F) -> F:
    qv = np.concatenate([np.zeros((*v.shape[:-1], 1)), v], axis=-1)
    conj = q * np.array([1.0, -1.0, -1.0, -1.0])
    return _qmul(_qmul(q, qv), conj)[..., 1:]


def _to_matrix(q_wxyz: F) -> F:
    return quat_xyzw_to_matrix(np.roll(q_wxyz, -1, axis=-1))


def integrate_rk4(gyro: F, accel: F, dt: float, q0: F, v0: F, p0: F, g: float) -> tuple[F, F, F]:
    """Classical RK4 on (q, v, p) with step 2 dt using the exact samples k, k+1 (midpoint), k+2.

    ``gyro``/``accel`` (B, N, 3) with N odd; returns states at samples 0, 2, 4, ... (B, N//2+1, ...).
    """
    g_w = np.array([0.0, 0.0, -g])
    h = 2.0 * dt

    def f(q: F, v: F, w: F, a: F) -> tuple[F, F, F]:
        dq = 0.5 * _qmul(q, np.concatenate([np.zeros((*w.shape[:-1], 1)), w], axis=-1))
        return dq, _qrot(q, a) + g_w, v

    q, v, p = q0.copy(), v0.copy(), p0.copy()
    out_q, out_v, out_p = [q], [v], [p]
    for k in range(0, gyro.shape[1] - 2, 2):
        w0, w1, w2 = gyro[:, k], gyro[:, k + 1], gyro[:, k + 2]
        a0, a1, a2 = accel[:, k], accel[:, k + 1], accel[:, k + 2]
        k1 = f(q, v, w0, a0)
        k2 = f(q + 0.5 * h * k1[0], v + 0.5 * h * k1[1], w1, a1)
        k3 = f(q + 0.5 * h * k2[0], v + 0.5 * h * k2[1], w1, a1)
        k4 = f(q + h * k3[0], v + h * k3[1], w2, a2)
        q = q + h / 6.0 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        p = p + h / 6.0 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2])
        v = v + h / 6.0 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        q = q / np.linalg.norm(q, axis=-1, keepdims=True)
        out_q.append(q)
        out_v.append(v)
        out_p.append(p)
    return np.stack(out_q, 1), np.stack(out_v, 1), np.stack(out_p, 1)


def integrate_euler(gyro: F, accel: F, dt: float, g: float) -> tuple[F, F]:
    """Rectangle-rule dead reckoning from identity/rest, as preintegration does: (R (B, 3, 3), v (B, 3)).

    Its white-noise response is exactly the noise model's: Var = sigma_d^2 dt^2 N = density^2 t.
    """
    b = gyro.shape[0]
    R = np.tile(np.eye(3), (b, 1, 1))
    v = np.zeros((b, 3))
    g_w = np.array([0.0, 0.0, -g])
    for k in range(gyro.shape[1] - 1):
        v = v + (np.einsum("bij,bj->bi", R, accel[:, k]) + g_w) * dt
        R = R @ so3_exp(gyro[:, k] * dt)
    return R, v


@pytest.fixture(scope="module")
def quiet_recording():  # type: ignore[no-untyped-def]
    scen = load_scenario("default", overrides={"imu.noise": False, "imu.bias_walk": False})
    return generate(scen, seed=3, duration_s=10.0)


def _errors(rec, imu: ImuData) -> tuple[float, float]:  # type: ignore[no-untyped-def]
    gt = rec.ground_truth
    q0 = np.roll(gt.q_w_b_xyzw[0], 1)[None]
    q, _v, p = integrate_rk4(
        imu.gyro[None],
        imu.accel[None],
        1.0 / rec.scenario.imu.rate_hz,
        q0,
        gt.v_w_b[0][None],
        gt.p_w_b[0][None],
        rec.scenario.gravity,
    )
    idx = np.arange(0, len(gt), 2)[: q.shape[1]]
    pos_err = np.linalg.norm(p[0] - gt.p_w_b[idx], axis=1).max()
    R_est = _to_matrix(q[0])
    R_gt = quat_xyzw_to_matrix(gt.q_w_b_xyzw[idx])
    rot_err = np.linalg.norm(so3_log(np.swapaxes(R_gt, -1, -2) @ R_est), axis=1).max()
    return float(pos_err), float(np.rad2deg(rot_err))


def test_clean_imu_integrates_to_the_ground_truth(quiet_recording) -> None:  # type: ignore[no-untyped-def]
    rec = quiet_recording
    assert len(rec.imu) == 2001 and len(rec.ground_truth) == 2001
    pos_err, rot_err_deg = _errors(rec, rec.imu_clean)
    # The motion really moves (so the check is not trivial) ...
    assert np.ptp(rec.ground_truth.p_w_b, axis=0).max() > 0.5
    # ... and 10 s of RK4 dead reckoning from the true initial state stays on it.
    assert pos_err < 1e-3, pos_err
    assert rot_err_deg < 0.01, rot_err_deg


def test_noise_free_measurements_are_clean_plus_the_true_bias(quiet_recording) -> None:  # type: ignore[no-untyped-def]
    rec = quiet_recording
    gt = rec.ground_truth
    assert np.allclose(gt.b_gyro, gt.b_gyro[0]) and np.linalg.norm(gt.b_gyro[0]) > 0
    np.testing.assert_allclose(rec.imu.gyro - gt.b_gyro, rec.imu_clean.gyro, atol=1e-12)
    np.testing.assert_allclose(rec.imu.accel - gt.b_accel, rec.imu_clean.accel, atol=1e-12)
    corrected = ImuData(rec.imu.t_ns, rec.imu.gyro - gt.b_gyro, rec.imu.accel - gt.b_accel)
    pos_err, rot_err_deg = _errors(rec, corrected)
    assert pos_err < 1e-3 and rot_err_deg < 0.01
    # Without the bias correction the same integration drifts far away: the check has teeth.
    pos_bad, _ = _errors(rec, rec.imu)
    assert pos_bad > 0.1


def test_static_start_measures_gravity_only(quiet_recording) -> None:  # type: ignore[no-untyped-def]
    rec = quiet_recording
    still = (rec.imu.t_ns - rec.imu.t_ns[0]) < 0.9e9  # default: standing still for 1 s
    np.testing.assert_allclose(rec.imu_clean.gyro[still], 0.0, atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(rec.imu_clean.accel[still], axis=1), 9.81, atol=1e-12)


def test_noise_and_drift_match_the_noise_model() -> None:
    rate, T, seeds = 200.0, 10.0, 300
    n = int(rate * T) + 1
    dt = 1.0 / rate
    t = np.arange(n) * dt
    # A rotating, accelerating motion, so that noise enters through a changing attitude.
    gyro = np.stack([0.3 * np.sin(t), 0.2 * np.cos(0.7 * t), 0.5 + 0.0 * t], axis=1)
    accel = np.stack([0.5 * np.sin(2 * t), 0.0 * t, 9.81 + 0.3 * np.cos(t)], axis=1)
    clean = ImuData(np.arange(n, dtype=np.int64) * 5_000_000, gyro, accel)
    model = ImuErrorModel(initial_gyro_bias=(0.0, 0.0, 0.0), initial_accel_bias=(0.0, 0.0, 0.0))
    series = [corrupt_imu(clean, model, rate, np.random.default_rng([7, s])) for s in range(seeds)]
    white_g = np.stack([s.measured.gyro - s.b_gyro - gyro for s in series])
    white_a = np.stack([s.measured.accel - s.b_accel - accel for s in series])
    # Discrete white noise: sigma = density * sqrt(rate).
    np.testing.assert_allclose(white_g.std(), model.gyro_noise_density * np.sqrt(rate), rtol=0.01)
    np.testing.assert_allclose(white_a.std(), model.accel_noise_density * np.sqrt(rate), rtol=0.01)
    # Bias random walk: Var(b(T) - b(0)) = rw^2 T per axis.
    bg = np.stack([s.b_gyro[-1] - s.b_gyro[0] for s in series])
    ba = np.stack([s.b_accel[-1] - s.b_accel[0] for s in series])
    np.testing.assert_allclose(bg.var(), model.gyro_random_walk**2 * (n - 1) * dt, rtol=0.15)
    np.testing.assert_allclose(ba.var(), model.accel_random_walk**2 * (n - 1) * dt, rtol=0.15)
    # Dead-reckoning drift with white noise only (biases removed): attitude error variance
    # sigma_g^2 t and velocity error variance sigma_a^2 t per axis.
    g_in = np.stack([s.measured.gyro - s.b_gyro for s in series])
    a_in = np.stack([s.measured.accel - s.b_accel for s in series])
    R_ref, v_ref = integrate_euler(gyro[None], accel[None], dt, 9.81)
    R_est, _ = integrate_euler(g_in, np.broadcast_to(accel, g_in.shape), dt, 9.81)
    _, v_est = integrate_euler(np.broadcast_to(gyro, a_in.shape), a_in, dt, 9.81)
    att_err = so3_log(np.swapaxes(R_ref, -1, -2) @ R_est)  # (seeds, 3) in the body frame at T
    vel_err = v_est - v_ref
    # 300 seeds x 3 axes: the variance estimate has a relative spread of ~5 %.
    np.testing.assert_allclose((att_err**2).mean(), model.gyro_noise_density**2 * T, rtol=0.15)
    np.testing.assert_allclose((vel_err**2).mean(), model.accel_noise_density**2 * T, rtol=0.15)
    # Gyro bias random walk alone, no rotation: the attitude error is the integrated bias.
    still = ImuData(clean.t_ns, np.zeros_like(gyro), accel)
    walk = [
        corrupt_imu(
            still,
            ImuErrorModel(noise=False, initial_gyro_bias=(0.0, 0.0, 0.0), initial_accel_bias=(0.0, 0.0, 0.0)),
            rate,
            np.random.default_rng([8, s]),
        )
        for s in range(60)
    ]
    R_walk, _ = integrate_euler(
        np.stack([w.measured.gyro for w in walk]), np.broadcast_to(accel, (60, n, 3)), dt, 9.81
    )
    walk_var = (so3_log(R_walk) ** 2).mean()
    # Integrated random walk: Var = rw^2 T^3 / 3.
    np.testing.assert_allclose(walk_var, model.gyro_random_walk**2 * T**3 / 3.0, rtol=0.35)


def test_scale_and_misalignment_errors_are_applied() -> None:
    clean = ImuData(np.arange(3, dtype=np.int64), np.ones((3, 3)), np.full((3, 3), 2.0))
    model = ImuErrorModel(
        noise=False,
        bias_walk=False,
        initial_gyro_bias=(0.0, 0.0, 0.0),
        initial_accel_bias=(0.0, 0.0, 0.0),
        gyro_scale=(0.01, 0.0, -0.02),
        gyro_misalignment=(0.001, 0.0, 0.0),
        accel_scale=(0.0, 0.05, 0.0),
    )
    s = corrupt_imu(clean, model, 200.0, np.random.default_rng(0))
    np.testing.assert_allclose(s.measured.gyro[0], [1.011, 1.0, 0.98])
    np.testing.assert_allclose(s.measured.accel[0], [2.0, 2.1, 2.0])
    assert np.array_equal(sensor_matrix((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), np.eye(3))
