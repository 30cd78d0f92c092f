"""Map points against the truth of a simulated scene: association and refinement.

Two ways to find the true point of a map point:

- :func:`truth_by_ray` (exact for a rendered scene): its first observation's ray, cast
  from the true camera pose, intersected with the scene (``Recording.world.intersect``). This is
  the scene point the feature was detected on.
- :func:`associate_points` (with only a list of true points, e.g. ``landmarks.csv``): a map point
  is associated with the true landmark its observation rays point at: for each of its
observations (pixel ``uv`` at ``t_ns``, undistorted with the camera model, cast from the true
camera pose), the true landmarks within ``max_px`` pixels (angular distance times the focal
length) of the ray are candidates; the one seen by most rays wins (ties: nearest to the
estimated position). A point whose rays agree on no landmark is not associated. This does not
depend on the estimate, so a wrong estimate is measured, not hidden.

:func:`refinement_errors` gives, for every position update of every associated point, the number
of observations at that update and the error (m): the data of the map point refinement plot
(``tagvio.evaluation.plots.plot_map_point_refinement``).

:func:`track_drift` measures the tracks themselves: for every stored observation, the distance
(px) between the observed pixel and the true projection of the point's true scene point (its
first observation's ray, as :func:`truth_by_ray`), against the observation's age (observations
since the first). A track that slides on the texture shows a distance growing with age.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from tagvio.geometry.camera import PinholeCamera
from tagvio.mapping.mappoint import MapPoint, Observation

__all__ = [
    "RefinementData",
    "TrackDrift",
    "associate_points",
    "refinement_errors",
    "track_drift",
    "truth_by_ray",
]

FloatArray = NDArray[np.float64]


def associate_points(
    points: Sequence[MapPoint],
    landmarks_w: FloatArray,
    camera: PinholeCamera,
    T_w_c_at: Callable[[int], FloatArray],
    max_px: float = 1.5,
    max_rays: int = 4,
) -> dict[int, FloatArray]:
    """Map point id -> its true landmark (3,) (see the module docstring)."""
    L = np.asarray(landmarks_w, dtype=np.float64)
    f = 0.5 * (camera.fx + camera.fy)
    tol = max_px / f
    out: dict[int, FloatArray] = {}
    for p in points:
        obs = p.observations[:: max(1, len(p.observations) // max_rays)][:max_rays]
        if not obs:
            continue
        votes: dict[int, int] = {}
        for o in obs:
            T = T_w_c_at(o.t_ns)
            ray_c = camera.unproject(np.asarray(o.uv, dtype=np.float64).reshape(1, 2))[0]
            ray_w = T[:3, :3] @ (ray_c / np.linalg.norm(ray_c))
            d = L - T[:3, 3]
            along = d @ ray_w
            perp = np.linalg.norm(d - along[:, None] * ray_w, axis=1)
            ok = (along > 0.05) & (perp < tol * along)
            for k in np.flatnonzero(ok).tolist():
                votes[k] = votes.get(k, 0) + 1
        if not votes:
            continue
        best = max(votes.values())
        if best < max(1, (len(obs) + 1) // 2):
            continue
        cands = [k for k, v in votes.items() if v == best]
        if p.p_w_l is not None and len(cands) > 1:
            cands.sort(key=lambda k: float(np.linalg.norm(L[k] - p.p_w_l)))
        out[p.id] = L[cands[0]].copy()
    return out


def truth_by_ray(
    points: Sequence[MapPoint],
    camera: PinholeCamera,
    T_w_c_at: Callable[[int], FloatArray],
    intersect: Callable[[FloatArray, FloatArray], tuple[FloatArray, NDArray[np.int64]]],
) -> dict[int, FloatArray]:
    """Map point id -> true scene point (3,) hit by the ray of its first observation (the one it
    was created from: ``MapPoint.first_observation``, else the oldest stored one)
    (``intersect(origins (N, 3), dirs (N, 3)) -> (s (N,), index (N,))``, inf where nothing is hit)."""
    pts = [p for p in points if p.first_observation is not None or p.observations]
    if not pts:
        return {}
    o = np.empty((len(pts), 3))
    d = np.empty((len(pts), 3))
    for k, p in enumerate(pts):
        ob = p.first_observation if p.first_observation is not None else p.observations[0]
        T = T_w_c_at(ob.t_ns)
        ray = camera.unproject(np.asarray(ob.uv, dtype=np.float64).reshape(1, 2))[0]
        o[k] = T[:3, 3]
        d[k] = T[:3, :3] @ (ray / np.linalg.norm(ray))
    s, _ = intersect(o, d)
    return {p.id: o[k] + s[k] * d[k] for k, p in enumerate(pts) if np.isfinite(s[k])}


@dataclass(frozen=True)
class RefinementData:
    """Per position update of associated points: ``n_obs`` (K,) and ``err_m`` (K,); ``final_*``:
    one entry per point (its last position)."""

    n_obs: NDArray[np.int64]
    err_m: FloatArray
    final_n_obs: NDArray[np.int64]
    final_err_m: FloatArray
    n_points: int

    def median_by_obs(
        self, bins: Sequence[int] = (2, 5, 10, 20, 40, 80, 160)
    ) -> list[tuple[str, int, float]]:
        """(label, count, median error m) of the updates in the bins ``[b_k, b_k+1)``."""
        rows = []
        edges = [*bins, np.iinfo(np.int64).max]
        for lo, hi in itertools.pairwise(edges):
            m = (self.n_obs >= lo) & (self.n_obs < hi)
            label = f"{lo}-{hi - 1}" if hi != np.iinfo(np.int64).max else f">={lo}"
            rows.append((label, int(m.sum()), float(np.median(self.err_m[m])) if m.any() else float("nan")))
        return rows


def refinement_errors(points: Sequence[MapPoint], truth: Mapping[int, FloatArray]) -> RefinementData:
    """Errors (m) of every recorded position of the points that have a truth (id -> (3,))."""
    n: list[int] = []
    e: list[float] = []
    fn: list[int] = []
    fe: list[float] = []
    for p in points:
        q = truth.get(p.id)
        if q is None or p.p_w_l is None:
            continue
        for (_, pos), n_obs in zip(p.position_history, p.n_obs_at_update):
            n.append(int(n_obs))
            e.append(float(np.linalg.norm(np.asarray(pos) - q)))
        fn.append(int(p.n_obs))
        fe.append(float(np.linalg.norm(p.p_w_l - q)))
    return RefinementData(
        np.asarray(n, dtype=np.int64), np.asarray(e), np.asarray(fn, dtype=np.int64), np.asarray(fe), len(fn)
    )


@dataclass(frozen=True)
class TrackDrift:
    """Per stored observation (K,): ``age`` (observations since the point's first; 0 is the first
    itself, left out), ``err_px`` (observed pixel minus the true projection, norm), ``depth_m``
    (true depth in the observing camera), ``point_id``."""

    age: NDArray[np.int64]
    err_px: FloatArray
    depth_m: FloatArray
    point_id: NDArray[np.int64]

    def by_age(
        self, bins: Sequence[int] = (1, 2, 5, 10, 20, 40, 80, 160)
    ) -> list[tuple[str, int, float, float]]:
        """(label, count, median px, 90th percentile px) of the observations with age in
        ``[b_k, b_k+1)``."""
        rows = []
        edges = [*bins, np.iinfo(np.int64).max]
        for lo, hi in itertools.pairwise(edges):
            m = (self.age >= lo) & (self.age < hi)
            label = f"{lo}-{hi - 1}" if hi != np.iinfo(np.int64).max else f">={lo}"
            if m.any():
                rows.append((label, int(m.sum()), float(np.median(self.err_px[m])),
                             float(np.percentile(self.err_px[m], 90))))
            else:
                rows.append((label, 0, float("nan"), float("nan")))
        return rows


def track_drift(
    points: Sequence[MapPoint],
    camera: PinholeCamera,
    T_w_c_at: Callable[[int], FloatArray],
    intersect: Callable[[FloatArray, FloatArray], tuple[FloatArray, NDArray[np.int64]]],
) -> TrackDrift:
    """Drift of every stored observation of ``points`` against the true projection of the scene
    point their first observation was detected on (see the module docstring). Observations the
    true point does not project into (behind the camera) are left out; occlusion is not checked
    (the scene point may be hidden in a later view, which shows as a large error)."""
    truth = truth_by_ray(points, camera, T_w_c_at, intersect)
    ages: list[NDArray[np.int64]] = []
    errs: list[FloatArray] = []
    depths: list[FloatArray] = []
    pids: list[NDArray[np.int64]] = []
    poses: dict[int, FloatArray] = {}  # T_w_c by image time, computed once
    for p in points:
        q = truth.get(p.id)
        obs: tuple[Observation, ...] = p.observations
        if q is None or not obs:
            continue
        first_age = p.n_obs - len(obs)  # the age of the oldest stored observation
        age = first_age + np.arange(len(obs), dtype=np.int64)
        keep = age >= 1
        if not keep.any():
            continue
        sel = [o for o, k in zip(obs, keep) if k]
        for o in sel:
            if o.t_ns not in poses:
                poses[o.t_ns] = np.asarray(T_w_c_at(o.t_ns), dtype=np.float64)
        T = np.stack([poses[o.t_ns] for o in sel])
        p_c = np.einsum("kji,kj->ki", T[:, :3, :3], q[None, :] - T[:, :3, 3])
        uv, valid = camera.project(p_c)
        ok = valid & (p_c[:, 2] > 0)
        obs_uv = np.stack([np.asarray(o.uv, dtype=np.float64) for o in sel])
        ages.append(age[keep][ok])
        errs.append(np.linalg.norm(obs_uv[ok] - uv[ok], axis=1))
        depths.append(p_c[ok, 2])
        pids.append(np.full(int(ok.sum()), p.id, dtype=np.int64))
    if not ages:
        z = np.zeros(0)
        return TrackDrift(np.zeros(0, np.int64), z, z.copy(), np.zeros(0, np.int64))
    return TrackDrift(
        np.concatenate(ages), np.concatenate(errs), np.concatenate(depths), np.concatenate(pids)
    )
