"""How well poses fit tag detections: per-frame reprojection RMS of the tag corners.

The objective check of an estimate on real data without ground truth: on the same detections and
the same camera model, a maximum likelihood fit reprojects the corners at about the detector's
noise, and a pose that is off shows as a frame whose corners reproject badly. The function takes
any solution: tagvio's states and tag poses, or a peer's (TagSLAM's ``/tf`` of bodies, cameras and
tags), so that both are judged by one rule.

:func:`frame_reprojection` projects the corners of every detected tag whose pose is given through
the camera model (:meth:`~tagvio.geometry.camera.PinholeCamera.project`) with ``T_w_c = T_w_b
T_b_c``, and reports per frame (one time stamp; all cameras of that time together) the RMS over
corners of the pixel error's norm, ``sqrt(mean(|uv - uv_detected|^2))``. Corners are those of
:func:`~tagvio.io.tagmap.tag_corners` (the conventions' order). Detections of tags without a pose,
frames without a pose, and corners behind the camera are left out and counted.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from tagvio.io.calibration import CameraCalibration
from tagvio.io.records import TagDetectionsMessage
from tagvio.io.tagmap import tag_corners

__all__ = ["FrameReprojection", "frame_reprojection"]

TagKey = tuple[str, int]


@dataclass(frozen=True)
class FrameReprojection:
    """Per frame with at least one corner: ``t_ns`` (F,), ``rms_px`` (F,), ``n_corners`` (F,);
    ``skipped``: detections left out by reason (``no_pose``: no pose at the frame's time,
    ``unknown_tag``: no pose of the tag, ``no_camera``: a camera not given, ``behind_camera``:
    corners that do not project)."""

    t_ns: NDArray[np.int64]
    rms_px: NDArray[np.float64]
    n_corners: NDArray[np.int64]
    skipped: Mapping[str, int] = field(default_factory=dict)

    @property
    def overall_rms_px(self) -> float:
        """RMS over every corner of every frame (NaN without any)."""
        n = int(self.n_corners.sum())
        return float(np.sqrt(np.sum(self.rms_px**2 * self.n_corners) / n)) if n else float("nan")

    @property
    def median_px(self) -> float:
        return float(np.median(self.rms_px)) if self.rms_px.size else float("nan")


def _pose_at(t: int, times: NDArray[np.int64], poses: list[NDArray[np.float64]], max_dt_ns: int
             ) -> NDArray[np.float64] | None:
    i = int(np.searchsorted(times, t))
    best = None
    for j in (i - 1, i):
        if 0 <= j < times.shape[0] and abs(int(times[j]) - t) <= max_dt_ns:
            if best is None or abs(int(times[j]) - t) < abs(int(times[best]) - t):
                best = j
    return None if best is None else poses[best]


def frame_reprojection(
    T_w_b: Mapping[int, NDArray[np.float64]],
    cameras: Mapping[str, CameraCalibration],
    tags: Mapping[TagKey, tuple[NDArray[np.float64], float]],
    detections: Iterable[TagDetectionsMessage],
    max_dt_ns: int = 0,
) -> FrameReprojection:
    """Per-frame corner reprojection RMS (see module).

    ``T_w_b``: body poses (4, 4) by time (ns); a detection message takes the pose within
    ``max_dt_ns`` of its time (0: the exact time). ``cameras``: by name, each camera's model and
    T_b_c. ``tags``: by (family, id), the tag's ``(T_w_t (4, 4), size_m)``. ``detections``: the
    messages to score (any order; messages of one time form one frame).
    """
    times = np.array(sorted(T_w_b), dtype=np.int64)
    poses = [np.asarray(T_w_b[int(t)], dtype=np.float64) for t in times]
    corners_w: dict[TagKey, NDArray[np.float64]] = {}
    for key, (T_w_t, size) in tags.items():
        T = np.asarray(T_w_t, dtype=np.float64)
        corners_w[key] = tag_corners(float(size)) @ T[:3, :3].T + T[:3, 3]
    sq: dict[int, float] = {}
    n: dict[int, int] = {}
    skipped = {"no_pose": 0, "unknown_tag": 0, "no_camera": 0, "behind_camera": 0}
    for msg in detections:
        if not msg.detections:
            continue
        cal = cameras.get(msg.camera)
        if cal is None:
            skipped["no_camera"] += len(msg.detections)
            continue
        pose = _pose_at(int(msg.t_ns), times, poses, max_dt_ns)
        if pose is None:
            skipped["no_pose"] += len(msg.detections)
            continue
        T_c_w = np.linalg.inv(pose @ np.asarray(cal.T_b_c, dtype=np.float64))
        pts, obs = [], []
        for det in msg.detections:
            c = corners_w.get((det.family, int(det.tag_id)))
            if c is None:
                skipped["unknown_tag"] += 1
                continue
            pts.append(c)
            obs.append(np.asarray(det.corners, dtype=np.float64))
        if not pts:
            continue
        p_c = np.concatenate(pts) @ T_c_w[:3, :3].T + T_c_w[:3, 3]
        uv, valid = cal.camera.project(p_c)
        skipped["behind_camera"] += int((~valid).sum())
        if not valid.any():
            continue
        err = uv[valid] - np.concatenate(obs)[valid]
        t = int(msg.t_ns)
        sq[t] = sq.get(t, 0.0) + float(np.sum(err**2))
        n[t] = n.get(t, 0) + int(valid.sum())
    ts = np.array(sorted(sq), dtype=np.int64)
    counts = np.array([n[int(t)] for t in ts], dtype=np.int64)
    rms = np.array([np.sqrt(sq[int(t)] / n[int(t)]) for t in ts], dtype=np.float64)
    return FrameReprojection(ts, rms, counts, {k: v for k, v in skipped.items() if v})
