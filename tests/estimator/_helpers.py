"""Shared helpers of the estimator tests: feeding a simulated recording, errors against truth."""

from __future__ import annotations

import numpy as np

from tagvio.estimator.mhe import MovingHorizonEstimator
from tagvio.estimator.types import FrameMeasurements, State, StepResult
from tagvio.io.records import ImuData, TagDetectionsMessage


def frames_from(tag_detections: dict[str, list[TagDetectionsMessage]]) -> list[FrameMeasurements]:
    by_t: dict[int, dict[str, TagDetectionsMessage]] = {}
    for cam, msgs in tag_detections.items():
        for m in msgs:
            by_t.setdefault(int(m.t_ns), {})[cam] = m
    return [FrameMeasurements(t, by_t[t]) for t in sorted(by_t)]


def run_mhe(
    est: MovingHorizonEstimator, imu: ImuData | None, frames: list[FrameMeasurements]
) -> tuple[list[State], list[StepResult]]:
    """Feed IMU and frames in time order (IMU first at equal times); smoothed states + results."""
    results: list[StepResult] = []
    smoothed: list[State] = []
    k = 0
    n_imu = len(imu) if imu is not None else 0
    for f in frames:
        while imu is not None and k < n_imu and int(imu.t_ns[k]) <= f.t_ns:
            from tagvio.io.records import ImuSample

            est.add_imu(ImuSample(int(imu.t_ns[k]), imu.gyro[k], imu.accel[k]))
            k += 1
        r = est.add_frame(f)
        results.append(r)
        smoothed.extend(r.marginalized)
    smoothed.extend(est.finish())
    return smoothed, results


def position_errors(states: list[State], pose_at) -> np.ndarray:  # type: ignore[no-untyped-def]
    t = np.array([s.t_ns for s in states], dtype=np.int64)
    T_true = pose_at(t)
    p = np.stack([s.T_w_b[:3, 3] for s in states])
    return np.linalg.norm(p - T_true[:, :3, 3], axis=1)


def rotation_errors_rad(states: list[State], pose_at) -> np.ndarray:  # type: ignore[no-untyped-def]
    t = np.array([s.t_ns for s in states], dtype=np.int64)
    T_true = pose_at(t)
    out = []
    for s, Tt in zip(states, T_true):
        dR = Tt[:3, :3].T @ s.T_w_b[:3, :3]
        out.append(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1)))
    return np.array(out)
