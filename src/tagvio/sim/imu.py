"""IMU model: exact measurements from the motion, then white noise, bias random walk, scale errors.

Measurement model (body = IMU frame b, world w gravity-aligned, ``g_w = [0, 0, -g]``):

- gyroscope ``w_m = M_g omega_b + b_g + n_g``,
- accelerometer ``a_m = M_a R_w_b^T (a_w - g_w) + b_a + n_a``,

with discrete white noise ``n ~ N(0, (density * sqrt(rate))^2)`` per axis, biases following a random
walk ``b_{k+1} = b_k + rw * sqrt(dt) * N(0, 1)`` (Kalibr/EuRoC continuous-time units) and
``M = I + diag(scale) + upper-triangular misalignment`` (identity by default).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from tagvio.io.records import ImuData
from tagvio.sim.motion import Motion, MotionSample

FloatArray = NDArray[np.float64]

__all__ = ["ImuErrorModel", "ImuSeries", "clean_imu", "corrupt_imu", "interval_mean_imu", "sensor_matrix"]


@dataclass(frozen=True)
class ImuErrorModel:
    """Noise and errors of a simulated IMU. Defaults: EuRoC's ADIS16448 (Kalibr units)."""

    gyro_noise_density: float = 1.6968e-4  # rad/s/sqrt(Hz)
    gyro_random_walk: float = 1.9393e-5  # rad/s^2/sqrt(Hz)
    accel_noise_density: float = 2.0e-3  # m/s^2/sqrt(Hz)
    accel_random_walk: float = 3.0e-3  # m/s^3/sqrt(Hz)
    noise: bool = True  # white noise on/off
    bias_walk: bool = True  # bias random walk on/off
    initial_gyro_bias: tuple[float, float, float] | None = None  # rad/s; None: drawn with sigma below
    initial_accel_bias: tuple[float, float, float] | None = None  # m/s^2
    initial_gyro_bias_sigma: float = 0.003  # rad/s
    initial_accel_bias_sigma: float = 0.03  # m/s^2
    gyro_scale: tuple[float, float, float] = (0.0, 0.0, 0.0)  # relative scale error per axis
    gyro_misalignment: tuple[float, float, float] = (0.0, 0.0, 0.0)  # (xy, xz, yz) rad
    accel_scale: tuple[float, float, float] = (0.0, 0.0, 0.0)
    accel_misalignment: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class ImuSeries:
    """A simulated IMU: noisy measurements, exact ones, and the true biases at every sample."""

    measured: ImuData
    clean: ImuData  # exact omega_b and specific force: no bias, noise or scale error
    b_gyro: FloatArray  # (N, 3) rad/s
    b_accel: FloatArray  # (N, 3) m/s^2


def sensor_matrix(scale: tuple[float, float, float], misalignment: tuple[float, float, float]) -> FloatArray:
    """``I + diag(scale) + [[0, m_xy, m_xz], [0, 0, m_yz], [0, 0, 0]]``."""
    M = np.eye(3) + np.diag(np.asarray(scale, dtype=np.float64))
    M[0, 1], M[0, 2], M[1, 2] = misalignment
    return M


def clean_imu(t_ns: NDArray[np.int64], motion: MotionSample, gravity: float) -> ImuData:
    """Exact gyroscope (rad/s) and specific force (m/s^2) in the body frame at the states given."""
    g_w = np.array([0.0, 0.0, -gravity])
    f_w = motion.a_w_b - g_w
    accel = np.einsum("nji,nj->ni", motion.R_w_b, f_w)  # R_w_b^T f_w
    return ImuData(t_ns=np.asarray(t_ns, dtype=np.int64), gyro=motion.omega_b.copy(), accel=accel)


def interval_mean_imu(
    t_ns: NDArray[np.int64], t_s: FloatArray, motion: Motion, gravity: float, interval_s: float
) -> ImuData:
    """Exact means of the gyroscope and specific-force signals over ``[t - interval_s, t]`` (what an
    IMU with an averaging, decimating output filter writes), stamped ``t_ns``; ``t_s`` the same
    times in the motion's seconds. Gauss-Legendre quadrature with 6 nodes (exact for the smooth
    motion to far below any noise). To second order in the interval such a sample is the
    instantaneous one at ``t - interval_s / 2``: a constant delay of half the interval."""
    x, w = np.polynomial.legendre.leggauss(6)
    t = np.asarray(t_s, dtype=np.float64)
    gyro = np.zeros((t.size, 3))
    accel = np.zeros((t.size, 3))
    for xk, wk in zip(x, w, strict=True):
        m = motion.evaluate(t - 0.5 * interval_s * (1.0 - xk))
        c = clean_imu(np.asarray(t_ns, dtype=np.int64), m, gravity)
        gyro += 0.5 * wk * c.gyro
        accel += 0.5 * wk * c.accel
    return ImuData(t_ns=np.asarray(t_ns, dtype=np.int64).copy(), gyro=gyro, accel=accel)


def _initial_bias(
    value: tuple[float, float, float] | None, sigma: float, rng: np.random.Generator
) -> FloatArray:
    if value is not None:
        return np.asarray(value, dtype=np.float64)
    return sigma * rng.standard_normal(3)


def corrupt_imu(clean: ImuData, model: ImuErrorModel, rate_hz: float, rng: np.random.Generator) -> ImuSeries:
    """Apply the error model to exact measurements; the random draws come from ``rng`` only."""
    n = len(clean)
    dt = 1.0 / rate_hz
    bg0 = _initial_bias(model.initial_gyro_bias, model.initial_gyro_bias_sigma, rng)
    ba0 = _initial_bias(model.initial_accel_bias, model.initial_accel_bias_sigma, rng)
    # Always draw the same numbers, so that switching one error off leaves the others unchanged.
    walk = rng.standard_normal((2, n, 3))
    white = rng.standard_normal((2, n, 3))
    if model.bias_walk and n > 1:
        steps_g = model.gyro_random_walk * np.sqrt(dt) * walk[0, :-1]
        steps_a = model.accel_random_walk * np.sqrt(dt) * walk[1, :-1]
        bg = bg0 + np.vstack([np.zeros((1, 3)), np.cumsum(steps_g, axis=0)])
        ba = ba0 + np.vstack([np.zeros((1, 3)), np.cumsum(steps_a, axis=0)])
    else:
        bg = np.broadcast_to(bg0, (n, 3)).copy()
        ba = np.broadcast_to(ba0, (n, 3)).copy()
    Mg = sensor_matrix(model.gyro_scale, model.gyro_misalignment)
    Ma = sensor_matrix(model.accel_scale, model.accel_misalignment)
    gyro = clean.gyro @ Mg.T + bg
    accel = clean.accel @ Ma.T + ba
    if model.noise:
        gyro = gyro + model.gyro_noise_density * np.sqrt(rate_hz) * white[0]
        accel = accel + model.accel_noise_density * np.sqrt(rate_hz) * white[1]
    measured = ImuData(t_ns=clean.t_ns.copy(), gyro=gyro, accel=accel)
    return ImuSeries(measured=measured, clean=clean, b_gyro=bg, b_accel=ba)
