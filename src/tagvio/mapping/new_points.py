"""Triangulation of new map points from candidate tracks, with parallax, depth and reprojection checks.

Each track is one candidate seen in K >= 2 views: the camera poses ``T_w_c`` (K, 4, 4) of the
views and the observations ``xn`` (K, 2) in normalized undistorted coordinates (the camera
model's ``undistort`` of the raw pixels). Tracks are grouped by K and triangulated in batches by
:func:`tagvio.geometry.triangulation.triangulate_points` (linear ``[p]x M P = 0`` over all views,
then Gauss-Newton). A track's verdict:

- ``ok``: parallax, depth range and every view's reprojection error pass; becomes TRIANGULATED.
- ``reprojection`` (checked first: the rays disagree whatever the parallax), ``behind_camera``
  (with enough parallax) or ``degenerate``: the track is inconsistent; reject it (removal reason
  ``outlier``).
- ``low_parallax`` (depth, even its sign, not determined yet) or ``too_far``: keep it a candidate;
  more motion may give enough parallax.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tagvio.errors import ConfigError, GeometryError
from tagvio.geometry.triangulation import triangulate_points
from tagvio.schema import setting

__all__ = ["RETRY_VERDICTS", "VERDICTS", "NewPointConfig", "NewPoints", "triangulate_tracks"]

VERDICTS = ("ok", "low_parallax", "too_far", "behind_camera", "reprojection", "degenerate")
RETRY_VERDICTS = frozenset({"low_parallax", "too_far"})


@dataclass(frozen=True)
class NewPointConfig:
    """Acceptance thresholds: parallax (degrees, the largest angle between the rays), depth in
    every view (metres), reprojection error in every view (pixels, ``focal_px`` times normalized)."""

    min_parallax_deg: float = setting(1.0, lo=0.0, hi=89.999, doc=
        "a candidate becomes a map point once its rays span at least this angle (deg, 0..90)")
    min_depth_m: float = setting(0.1, gt=0.0, doc=
        "and it lies at least this far in front of every camera that saw it (m)")
    max_depth_m: float = setting(60.0, gt=0.0, doc="and at most this far (m)")
    max_reproj_px: float = setting(2.0, gt=0.0, doc="and it reprojects within this in every view (px)")

    def __post_init__(self) -> None:
        if not (0.0 <= self.min_parallax_deg < 90.0):
            raise ConfigError(
                f"NewPointConfig: min_parallax_deg must be in [0, 90), got {self.min_parallax_deg}"
            )
        if not (0.0 < self.min_depth_m < self.max_depth_m):
            raise ConfigError(
                "NewPointConfig: need 0 < min_depth_m < max_depth_m, "
                f"got {self.min_depth_m}, {self.max_depth_m}"
            )
        if not (self.max_reproj_px > 0.0 and math.isfinite(self.max_reproj_px)):
            raise ConfigError(f"NewPointConfig: max_reproj_px must be positive, got {self.max_reproj_px}")


@dataclass(frozen=True)
class NewPoints:
    """Per track: ``p_w_l`` (N, 3) (NaN where undefined), ``verdict`` (one of :data:`VERDICTS`),
    ``parallax_deg`` (N,), ``max_reproj_px`` (N,), ``min_depth_m`` (N,); ``counts`` per verdict."""

    p_w_l: NDArray[np.float64]
    verdict: tuple[str, ...]
    parallax_deg: NDArray[np.float64]
    max_reproj_px: NDArray[np.float64]
    min_depth_m: NDArray[np.float64]
    counts: Mapping[str, int]

    @property
    def ok(self) -> NDArray[np.bool_]:
        return np.array([v == "ok" for v in self.verdict], dtype=bool)

    @property
    def rejected(self) -> NDArray[np.bool_]:
        """Tracks to drop as outliers (not merely waiting for parallax)."""
        return np.array([v not in RETRY_VERDICTS and v != "ok" for v in self.verdict], dtype=bool)


def triangulate_tracks(
    T_w_c: Sequence[ArrayLike],
    xn: Sequence[ArrayLike],
    focal_px: float,
    config: NewPointConfig | None = None,
) -> NewPoints:
    """Triangulate N tracks: ``T_w_c[i]`` (K_i, 4, 4) and ``xn[i]`` (K_i, 2) for track i.

    ``focal_px`` converts normalized reprojection errors to pixels (use the mean focal length).
    """
    cfg = config or NewPointConfig()
    n = len(xn)
    if len(T_w_c) != n:
        raise GeometryError(f"triangulate_tracks: {len(T_w_c)} pose sets but {n} observation sets")
    p = np.full((n, 3), np.nan)
    par = np.zeros(n)
    err = np.full(n, np.nan)
    dmin = np.full(n, np.nan)
    verdict = ["degenerate"] * n
    groups: dict[int, list[int]] = {}
    xs = [np.asarray(x, dtype=np.float64) for x in xn]
    Ts = [np.asarray(T, dtype=np.float64) for T in T_w_c]
    for i, x in enumerate(xs):
        if x.ndim != 2 or x.shape[1] != 2 or Ts[i].shape != (x.shape[0], 4, 4):
            raise GeometryError(
                f"triangulate_tracks: track {i} has xn {x.shape} and T_w_c {Ts[i].shape}; "
                "need (K, 2) and (K, 4, 4)"
            )
        if x.shape[0] >= 2 and np.all(np.isfinite(x)):
            groups.setdefault(x.shape[0], []).append(i)
    for idx in groups.values():
        batch = triangulate_points(np.stack([Ts[i] for i in idx]), np.stack([xs[i] for i in idx]))
        for j, i in enumerate(idx):
            par[i] = math.degrees(float(batch.parallax_rad[j]))
            low = par[i] < cfg.min_parallax_deg
            if not np.all(np.isfinite(batch.p_w[j])):
                verdict[i] = "low_parallax" if low else "degenerate"  # parallel rays or no baseline
                continue
            p[i] = batch.p_w[j]
            err[i] = float(np.max(batch.reproj_err[j])) * focal_px
            dmin[i] = float(np.min(batch.depths[j]))
            dmax = float(np.max(batch.depths[j]))
            # the rays disagree whatever the parallax: an outlier; with too little parallax the
            # depth is not determined yet (even its sign), so wait for more motion
            if err[i] > cfg.max_reproj_px:
                verdict[i] = "reprojection"
            elif low:
                verdict[i] = "low_parallax"
            elif dmin[i] <= cfg.min_depth_m:
                verdict[i] = "behind_camera"
            elif dmax > cfg.max_depth_m:
                verdict[i] = "too_far"
            else:
                verdict[i] = "ok"
    counts = dict.fromkeys(VERDICTS, 0)
    for v in verdict:
        counts[v] += 1
    return NewPoints(p, tuple(verdict), par, err, dmin, MappingProxyType(counts))
