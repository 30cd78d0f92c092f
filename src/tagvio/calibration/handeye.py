"""The camera-IMU rotation and time offset from the gyroscope and the camera's rotations.

The camera's angular rate between consecutive target views (``Log(R_c_t(k) R_c_t(k+1)^T) / dt``,
in the camera frame) and the gyroscope's mean rate over the same interval (in the body frame)
are the same rotation rate, ``w_b = R_b_c w_c + b_g``. The time offset (Kalibr's convention,
``t_imu = t_cam + t_d``) is where the two rates' magnitudes correlate best over
``+-MAX_OFFSET_S`` (Kalibr finds its start the same way); the rotation is then the least-squares
fit of the rates with their means removed (the gyroscope bias drops out): Kabsch's SVD.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from tagvio.errors import EstimatorError
from tagvio.geometry.lie import so3_log
from tagvio.io.records import ImuData

__all__ = ["MAX_OFFSET_S", "HandEye", "camera_rates", "hand_eye"]

FloatArray = NDArray[np.float64]

MAX_OFFSET_S = 0.1  # time offsets searched (s, either sign)
MAX_GAP_S = 0.15  # consecutive views further apart give no rate


@dataclass(frozen=True)
class HandEye:
    """``R_b_c`` (3, 3), ``time_offset_s`` (t_imu = t_cam + t_d), ``correlation`` of the rate
    magnitudes there, ``rms_rad_s`` of the fit, ``n`` rates used, ``excitation_rad_s`` (3,) the
    camera rate's standard deviation along the body axes (a small one: a poorly excited axis)."""

    R_b_c: FloatArray
    time_offset_s: float
    correlation: float
    rms_rad_s: float
    n: int
    excitation_rad_s: FloatArray


def camera_rates(T_c_t: dict[int, FloatArray]) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``(t0_s, t1_s, w_c (K, 3))``: the camera's mean angular rate (camera frame) between
    consecutive views less than ``MAX_GAP_S`` apart."""
    ts = sorted(T_c_t)
    t0, t1, w = [], [], []
    for a, b in itertools.pairwise(ts):
        dt = (b - a) * 1e-9
        if not 0 < dt <= MAX_GAP_S:
            continue
        dR = T_c_t[a][:3, :3] @ T_c_t[b][:3, :3].T  # R_ca_cb
        t0.append(a * 1e-9)
        t1.append(b * 1e-9)
        w.append(so3_log(dR) / dt)
    return np.array(t0), np.array(t1), np.array(w).reshape(-1, 3)


def _gyro_means(imu: ImuData, t0: FloatArray, t1: FloatArray) -> FloatArray:
    """The gyroscope's mean over each ``[t0, t1]`` (s), from its running integral."""
    t = imu.t_ns.astype(np.float64) * 1e-9
    g = np.asarray(imu.gyro, dtype=np.float64)
    dt = np.diff(t)
    integral = np.concatenate([np.zeros((1, 3)), np.cumsum(0.5 * (g[1:] + g[:-1]) * dt[:, None], axis=0)])
    a = np.stack([np.interp(t0, t, integral[:, k]) for k in range(3)], axis=1)
    b = np.stack([np.interp(t1, t, integral[:, k]) for k in range(3)], axis=1)
    return (b - a) / (t1 - t0)[:, None]


def hand_eye(T_c_t: dict[int, FloatArray], imu: ImuData, estimate_offset: bool = True) -> HandEye:
    """The hand-eye start from one camera's target poses ``T_c_t`` (t_ns camera clock -> (4, 4))."""
    t0, t1, wc = camera_rates(T_c_t)
    t_imu = imu.t_ns.astype(np.float64) * 1e-9
    if len(wc) < 10:
        raise EstimatorError(
            f"camera-IMU rotation: only {len(wc)} pairs of consecutive target views "
            f"(less than {MAX_GAP_S} s apart); record the target continuously"
        )
    inside = (t0 - MAX_OFFSET_S >= t_imu[0]) & (t1 + MAX_OFFSET_S <= t_imu[-1])
    t0, t1, wc = t0[inside], t1[inside], wc[inside]
    if len(wc) < 10:
        raise EstimatorError(
            "camera-IMU rotation: the IMU does not cover the camera's views "
            f"(IMU {t_imu[0]:.3f} .. {t_imu[-1]:.3f} s); check the stamps of both"
        )
    nc = np.linalg.norm(wc, axis=1)
    best, corr = 0.0, float("nan")
    if estimate_offset:
        shifts = np.arange(-MAX_OFFSET_S, MAX_OFFSET_S + 1e-9, 0.001)
        scores = np.array(
            [np.corrcoef(nc, np.linalg.norm(_gyro_means(imu, t0 + s, t1 + s), axis=1))[0, 1] for s in shifts]
        )
        scores = np.nan_to_num(scores, nan=-1.0)
        i = int(np.argmax(scores))
        best, corr = float(shifts[i]), float(scores[i])
        if 0 < i < len(shifts) - 1:  # parabola through the peak
            y0, y1, y2 = scores[i - 1], scores[i], scores[i + 1]
            den = y0 - 2 * y1 + y2
            if den < 0:
                best += 0.001 * 0.5 * (y0 - y2) / den
    wb = _gyro_means(imu, t0 + best, t1 + best)
    if not estimate_offset:
        corr = float(np.corrcoef(nc, np.linalg.norm(wb, axis=1))[0, 1])
    a = wc - wc.mean(axis=0)
    b = wb - wb.mean(axis=0)
    U, _, Vt = np.linalg.svd(b.T @ a)
    R = U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt
    res = b - a @ R.T
    return HandEye(
        R, best, corr, float(np.sqrt(np.mean(np.sum(res**2, axis=1)))), len(wc), np.std(wc @ R.T, axis=0)
    )
