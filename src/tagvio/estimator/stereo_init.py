"""Map points from one stereo frame: candidates seen by two or more cameras at one state.

A candidate (a track without a position yet) that the frame observes in several cameras is
triangulated from these rays alone, at the state's pose and the cameras' extrinsics (the linear
``[x]x M P = 0`` of :func:`~tagvio.mapping.new_points.triangulate_tracks`, then Gauss-Newton),
and accepted when the rays span ``vo_min_parallax_deg`` (the baseline seen from the point: 1 deg
is about 6 m for EuRoC's 11 cm), the point lies 0.1-60 m in front of every camera and reprojects
within 2 px in each. Its position goes to the map as triangulated; the map point model then
makes it a variable from these two observations, so visual odometry starts without motion, as
OKVIS, Basalt, VINS-Fusion and OpenVINS start on a stereo rig.
"""

from __future__ import annotations

from collections import Counter

import numpy as np
from numpy.typing import NDArray

from tagvio.estimator.point_store import PointStore
from tagvio.estimator.statics import StaticRegistry
from tagvio.estimator.types import FrameMeasurements
from tagvio.mapping.mappoint import PointState
from tagvio.mapping.new_points import NewPointConfig, triangulate_tracks

__all__ = ["seed_stereo", "triangulate_stereo"]

FloatArray = NDArray[np.float64]


def triangulate_stereo(
    frame: FrameMeasurements, T_w_b: FloatArray, statics: StaticRegistry, min_parallax_deg: float,
    counts: Counter[str],
) -> tuple[NDArray[np.int64], FloatArray, FloatArray]:
    """The candidates of ``frame`` observed by two or more calibrated cameras, triangulated at the
    body pose ``T_w_b`` (see the module docstring): ids (M,), world positions (M, 3) and the
    largest reprojection error of each (px), for the accepted ones. Counts
    ``vo_stereo_triangulated`` and ``vo_stereo_rejected``."""
    obs: dict[int, list[tuple[FloatArray, FloatArray]]] = {}
    focal: list[float] = []
    for cam in sorted(frame.points):
        cal = statics.camera(cam)
        res = frame.points[cam]
        if cal is None or len(res) == 0:
            continue
        cand = np.flatnonzero(~res.has_position & np.all(np.isfinite(res.xn), axis=1))
        if cand.size == 0:
            continue
        focal.append(0.5 * (cal.camera.fx + cal.camera.fy))
        T_w_c = T_w_b @ np.asarray(statics.extrinsic(cam)[1], dtype=np.float64)
        for pid, xn in zip(res.point_ids[cand].tolist(), res.xn[cand]):
            obs.setdefault(int(pid), []).append((T_w_c, xn))
    ids = [pid for pid, o in obs.items() if len(o) >= 2]
    if not ids:
        return np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0)
    Ts = [np.stack([T for T, _ in obs[pid]]) for pid in ids]
    xs = [np.stack([x for _, x in obs[pid]]) for pid in ids]
    tri = triangulate_tracks(Ts, xs, float(np.mean(focal)), NewPointConfig(min_parallax_deg=min_parallax_deg))
    ok = tri.ok
    counts["vo_stereo_triangulated"] += int(ok.sum())
    counts["vo_stereo_rejected"] += int((~ok).sum())
    return np.asarray(ids, dtype=np.int64)[ok], tri.p_w_l[ok], tri.max_reproj_px[ok]


def seed_stereo(
    frame: FrameMeasurements, T_w_b: FloatArray, statics: StaticRegistry, min_parallax_deg: float,
    map_: PointStore, counts: Counter[str],
) -> NDArray[np.int64]:
    """:func:`triangulate_stereo`, the positions written to the map (as triangulated); returns
    the ids of the points that took one."""
    ids, p_w, err = triangulate_stereo(frame, T_w_b, statics, min_parallax_deg, counts)
    if ids.size == 0:
        return ids
    map_.set_positions(ids, p_w, frame.t_ns, err, state=PointState.TRIANGULATED)
    _, ok = map_.positions(ids)
    return ids[ok]
