"""Shared helpers of the estimator tests: feeding a simulated recording, errors against truth."""

from __future__ import annotations

import numpy as np

from tagvio.estimator.imu import imu_through
from tagvio.estimator.mhe import MovingHorizonEstimator
from tagvio.estimator.types import FrameMeasurements, State, StepResult
from tagvio.frontend.messages import FrontendResult
from tagvio.io.records import ImuData, ImuSample, TagDetectionsMessage
from tagvio.mapping.map import Map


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
    for f in frames:
        end = imu_through(imu.t_ns, k, f.t_ns) if imu is not None else 0
        for i in range(k, end):  # up to the frame and the first sample after it
            assert imu is not None
            est.add_imu(ImuSample(int(imu.t_ns[i]), imu.gyro[i], imu.accel[i]))
        k = max(k, end)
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


def finished_position_errors(est: MovingHorizonEstimator, states: dict[int, np.ndarray],
                             pose_at) -> np.ndarray:  # type: ignore[no-untyped-def]
    """Finish ``est`` into ``states`` (t_ns -> T_w_b, the marginalized ones so far) and return the
    position errors of every state in time order."""
    for s in est.finish():
        states[s.t_ns] = s.T_w_b
    return np.array([np.linalg.norm(states[t][:3, 3] - pose_at(t)[:3, 3]) for t in sorted(states)])


def rotation_errors_rad(states: list[State], pose_at) -> np.ndarray:  # type: ignore[no-untyped-def]
    t = np.array([s.t_ns for s in states], dtype=np.int64)
    T_true = pose_at(t)
    out = []
    for s, Tt in zip(states, T_true):
        dR = Tt[:3, :3].T @ s.T_w_b[:3, :3]
        out.append(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1)))
    return np.array(out)


def tracked_points(rec, m: Map, ids_map: np.ndarray, t_ns: int, T_w_b: np.ndarray,  # type: ignore[no-untyped-def]
                   rng: np.random.Generator, sigma_px: float, n_max: int) -> FrontendResult:
    """The frontend's result for the recording's first camera at body pose ``T_w_b``: the first
    ``n_max`` of the scene's points in view (in front, 5 px inside the image), their projections
    plus ``sigma_px`` noise, observed in ``m`` under the map ids ``ids_map`` (one per point)."""
    cal = rec.rig.cameras[0]
    T_w_c = T_w_b @ np.asarray(cal.T_b_c)
    p_c = (rec.landmarks_w - T_w_c[:3, 3]) @ T_w_c[:3, :3]
    uv, ok = cal.camera.project(p_c)
    ok &= (p_c[:, 2] > 0.3) & cal.camera.in_image(uv, margin=5.0)
    sel = np.flatnonzero(ok)[:n_max]
    uv = uv[sel] + rng.normal(0.0, sigma_px, (sel.size, 2))
    ids = ids_map[sel]
    m.add_observations(ids, t_ns, cal.name, uv)
    _, has = m.positions(ids)
    return FrontendResult(t_ns, cal.name, ids, uv, cal.camera.undistort(uv), has, np.zeros(0, np.int64),
                          False, "none", "ok", {}, {})
