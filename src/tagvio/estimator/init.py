"""Initialization helpers: the body pose from tags of known pose, stillness from the IMU, gravity
from the accelerometer, and a short visual-inertial alignment when moving from the start.

Frames: ``a`` is the anchor frame of the poses handed in (the world ``w`` with a tag map, else
the first seen tag's frame); ``b`` body; ``c`` camera. Gravity vectors in m/s^2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from tagvio.estimator.imu import ImuBuffer
from tagvio.estimator.pnp import check_corners, pnp_points, pnp_tag, reprojection_rms_px
from tagvio.estimator.sightings import usable_sightings
from tagvio.estimator.statics import StaticRegistry
from tagvio.estimator.tag_pnp import consistent_tags_pose
from tagvio.estimator.types import FrameMeasurements, TagKey
from tagvio.geometry.lie import so3_exp
from tagvio.io.tagmap import tag_corners

__all__ = [
    "PoseFix",
    "align_velocity_gravity",
    "anchor_tag_pose",
    "pose_from_known_tags",
    "still_imu",
    "zero_yaw_tilt",
]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class PoseFix:
    """A body pose ``T_a_b`` from PnP: ``n_tags`` tags, ``rms_px`` reprojection RMS, camera used."""

    T_a_b: FloatArray
    n_tags: int
    rms_px: float
    camera: str


def pose_from_known_tags(
    frame: FrameMeasurements, statics: StaticRegistry, min_side_px: float, max_rms_px: float
) -> tuple[PoseFix | None, str]:
    """``T_w_b`` from the tags of constant pose seen in ``frame`` (IPPE on the largest, refined on
    all of the camera's tags); the camera with the most such tags is used. Returns (fix, reason)."""
    best: PoseFix | None = None
    reason = "no tag of known pose in view"
    for cam_name in sorted(frame.tags):
        cal = statics.camera(cam_name)
        if cal is None:
            reason = f"camera {cam_name!r} has no calibration"
            continue
        P_w: list[FloatArray] = []
        uv: list[FloatArray] = []
        fixed: list[bool] = []
        largest: tuple[float, FloatArray, float, FloatArray] | None = None
        for det in frame.tags[cam_name].detections:
            c = np.asarray(det.corners, dtype=np.float64)
            if check_corners(c, min_side_px) is not None:
                continue
            slot = statics.tag((det.family, int(det.tag_id)))
            if slot is None or slot.T_w_t is None:
                continue
            pts = tag_corners(slot.size) @ slot.T_w_t[:3, :3].T + slot.T_w_t[:3, 3]
            P_w.append(pts)
            uv.append(c)
            fixed.append(not statics.is_prior_tag((det.family, int(det.tag_id))))
            side = float(np.linalg.norm(np.roll(c, -1, axis=0) - c, axis=1).min())
            if largest is None or side > largest[0]:
                largest = (side, c, slot.size, slot.T_w_t)
        if largest is None:
            continue
        T_c_t = pnp_tag(cal.camera, largest[1], largest[2])
        if T_c_t is None:
            reason = "PnP failed on the largest tag"
            continue
        T_c_w = T_c_t @ np.linalg.inv(largest[3])
        Pa, ua = np.concatenate(P_w), np.concatenate(uv)
        if len(P_w) > 1:
            refined = pnp_points(cal.camera, Pa, ua, T_c_w)
            if refined is not None:
                T_c_w = refined
        rms = reprojection_rms_px(cal.camera, T_c_w, Pa, ua)
        n_used = len(P_w)
        if rms > max_rms_px and len(P_w) > 1:  # a tag off its given pose (a prior): the consistent ones
            alt = consistent_tags_pose(cal.camera, P_w, uv, max_rms_px, fixed)
            if alt is not None:
                T_c_w, rms, n_used = alt[0], alt[1], len(alt[2])
        if rms > max_rms_px:
            reason = f"tag PnP reprojects with {rms:.1f} px RMS (limit {max_rms_px} px)"
            continue
        T_w_b = np.linalg.inv(T_c_w) @ np.linalg.inv(cal.T_b_c)
        fix = PoseFix(T_w_b, n_used, rms, cam_name)
        if best is None or fix.n_tags > best.n_tags:
            best = fix
    return best, ("" if best is not None else reason)


def known_tags_rms_px(frame: FrameMeasurements, statics: StaticRegistry, T_w_b: FloatArray) -> float:
    """RMS reprojection error (px) of the frame's tags of constant pose at body pose ``T_w_b``
    (inf when none is in view or a corner does not project): checks a predicted pose cheaply."""
    sq, n = 0.0, 0
    for cam_name, msg in frame.tags.items():
        cal = statics.camera(cam_name)
        if cal is None:
            continue
        P: list[FloatArray] = []
        uv: list[FloatArray] = []
        for det in msg.detections:
            slot = statics.tag((det.family, int(det.tag_id)))
            c = np.asarray(det.corners, dtype=np.float64)
            if slot is None or slot.T_w_t is None or not np.all(np.isfinite(c)):
                continue
            P.append(tag_corners(slot.size) @ slot.T_w_t[:3, :3].T + slot.T_w_t[:3, 3])
            uv.append(c)
        if not P:
            continue
        T_c_w = np.asarray(np.linalg.inv(T_w_b @ cal.T_b_c), dtype=np.float64)
        rms = reprojection_rms_px(cal.camera, T_c_w, np.concatenate(P), np.concatenate(uv))
        m = 4 * len(P)
        sq += rms**2 * m
        n += m
    return float(np.sqrt(sq / n)) if n and np.isfinite(sq) else float("inf")


def anchor_tag_pose(
    frame: FrameMeasurements,
    statics: StaticRegistry,
    min_side_px: float,
    max_rms_px: float,
    anchor: TagKey | None,
) -> tuple[TagKey, float, FloatArray] | None:
    """Without any tag of known pose: ``(tag, size, T_t_b)`` of the ``anchor`` tag (or, when None,
    the largest valid detection whose size is known) by IPPE."""
    best: tuple[float, TagKey, float, FloatArray] | None = None
    for _, cal, key, c in usable_sightings(frame, statics, min_side_px):
        if anchor is not None and key != anchor:
            continue
        size = statics.tag_size(key)
        if size is None:
            continue
        T_c_t = pnp_tag(cal.camera, c, size)
        if T_c_t is None or reprojection_rms_px(cal.camera, T_c_t, tag_corners(size), c) > max_rms_px:
            continue
        side = float(np.linalg.norm(np.roll(c, -1, axis=0) - c, axis=1).min())
        if best is None or side > best[0]:
            T_t_b = np.linalg.inv(T_c_t) @ np.linalg.inv(cal.T_b_c)
            best = (side, key, size, T_t_b)
    return None if best is None else (best[1], best[2], best[3])


def still_imu(
    imu: ImuBuffer, t_ns: int, window_s: float, gyro_std: float, accel_std: float
) -> tuple[bool, FloatArray, FloatArray, str]:
    """Whether the IMU was still over ``[t - window, t]``: per-axis sample standard deviations
    below the thresholds. Returns (still, mean gyro, mean accel, reason)."""
    t0 = t_ns - int(window_s * 1e9)
    first = imu.t_first_ns
    if first is None or first > t0:
        return False, np.zeros(3), np.zeros(3), "not enough IMU data before the frame"
    ts, g, a = imu.window(t0, t_ns)
    if ts.shape[0] < 5:
        return False, np.zeros(3), np.zeros(3), "fewer than 5 IMU samples before the frame"
    gs = float(np.max(np.std(g, axis=0)))
    as_ = float(np.max(np.std(a, axis=0)))
    still = gs < gyro_std and as_ < accel_std and abs(float(np.linalg.norm(a.mean(axis=0))) - 9.81) < 1.0
    why = "" if still else f"moving (gyro std {gs:.3f} rad/s, accel std {as_:.3f} m/s^2)"
    return still, g.mean(axis=0), a.mean(axis=0), why


def zero_yaw_tilt(up_b: FloatArray) -> FloatArray:
    """``R_w_b`` with zero yaw that maps the body-frame up direction ``up_b`` to ``+z``."""
    u = np.asarray(up_b, dtype=np.float64) / np.linalg.norm(up_b)
    axis = np.cross(u, [0.0, 0.0, 1.0])
    s = float(np.linalg.norm(axis))
    c = float(u[2])
    if s < 1e-12:
        R = np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    else:
        R = so3_exp(axis / s * np.arctan2(s, c))
    yaw = np.arctan2(R[1, 0], R[0, 0])
    return np.asarray(so3_exp(np.array([0.0, 0.0, -yaw])) @ R)


def align_velocity_gravity(
    T_a_b: list[FloatArray],
    dts: list[float],
    dps: list[FloatArray],
    dvs: list[FloatArray],
    g_mag: float,
) -> tuple[list[FloatArray], FloatArray, float] | None:
    """Velocities ``v_a_b`` of every frame and gravity ``g_a`` (|g| = g_mag) from body poses and the
    preintegrated IMU between consecutive frames (zero bias): linear least squares on
    ``p_k+1 = p_k + v_k dt + g dt^2/2 + R_k dp_k`` and ``v_k+1 = v_k + g dt + R_k dv_k``, then the
    velocities again with ``g`` scaled to ``g_mag``. None when |g| before scaling is more than 15%
    off ``g_mag``. Returns (velocities, g_a, relative |g| error)."""
    M = len(T_a_b)
    if M < 3:
        return None

    def solve(g_fixed: FloatArray | None) -> FloatArray:
        nx = 3 * M + (0 if g_fixed is not None else 3)
        rows: list[FloatArray] = []
        rhs: list[FloatArray] = []
        for k in range(M - 1):
            dt = dts[k]
            R = T_a_b[k][:3, :3]
            A1 = np.zeros((3, nx))
            A1[:, 3 * k : 3 * k + 3] = dt * np.eye(3)
            b1 = T_a_b[k + 1][:3, 3] - T_a_b[k][:3, 3] - R @ dps[k]
            A2 = np.zeros((3, nx))
            A2[:, 3 * k : 3 * k + 3] = -np.eye(3)
            A2[:, 3 * k + 3 : 3 * k + 6] = np.eye(3)
            b2 = R @ dvs[k]
            if g_fixed is None:
                A1[:, 3 * M :] = 0.5 * dt * dt * np.eye(3)
                A2[:, 3 * M :] = -dt * np.eye(3)
            else:
                b1 = b1 - 0.5 * dt * dt * g_fixed
                b2 = b2 + dt * g_fixed
            # weight the velocity rows like the position rows divided by dt (comparable units)
            rows += [A1 / dt, A2]
            rhs += [b1 / dt, b2]
        A = np.concatenate(rows)
        b = np.concatenate(rhs)
        x, *_ = np.linalg.lstsq(A, b, rcond=None)
        return np.asarray(x)

    x = solve(None)
    g = x[3 * M :]
    n = float(np.linalg.norm(g))
    if not np.isfinite(n) or n == 0.0:
        return None
    err = abs(n - g_mag) / g_mag
    if err > 0.15:
        return None
    g = g / n * g_mag
    x2 = solve(g)
    return [x2[3 * k : 3 * k + 3] for k in range(M)], g, err
