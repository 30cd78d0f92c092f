"""The first camera's tracks found in the other cameras of the same frame (the stereo lookup).

Every peer with a stereo rig (OKVIS, Basalt, VINS-Fusion, OpenVINS) gives a map point its
observation in each camera that sees it at one instant. :func:`stereo_track` finds the tracks of
camera a (map points and candidates alike) in the image of camera b taken at the same time, as
VINS-Fusion does: pyramidal KLT from image a into image b, seeded where the point's depth (its
map position under the predicted pose, else ``seed_depth_m``) puts it, a forward-backward check,
then the distance from the epipolar line of the known extrinsics and the depth range in camera a
of the two rays' intersection.

:class:`StereoLookup` holds the rig's pairs: the first camera (by name) against every other
camera whose optical axis is within ``max_axis_angle_deg`` of its own (cameras that look
elsewhere see other scenes and are not searched); :meth:`StereoLookup.merge` adds the found points
to camera b's :class:`~tagvio.frontend.messages.FrontendResult` (the estimator then has both
observations of each, at one state). Camera b keeps its own tracks; its new corners are not
detected near the found points (``VisualFrontend.process(occupied=)``), so that one point does
not become two.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tagvio.frontend.messages import FrontendResult
from tagvio.frontend.tracker import track_klt
from tagvio.frontend.visual_config import StereoTrackConfig
from tagvio.geometry.camera import PinholeCamera
from tagvio.geometry.lie import se3_inv, skew

__all__ = ["StereoLookup", "StereoTrackConfig", "StereoTracks", "axes_overlap", "stereo_track"]

FloatArray = NDArray[np.float64]

# frame statuses of an image the frontend skipped (it has no observations)
SKIPPED_STATUSES = ("black_frame", "saturated_frame", "frozen_frame", "out_of_order_frame")


@dataclass(frozen=True)
class StereoTracks:
    """:func:`stereo_track` for N tracks of camera a: ``ok`` (N,) found in image b, ``uv_b`` /
    ``xn_b`` (N, 2) their pixels and normalized coordinates there (NaN where not found),
    ``depth_a`` (N,) the two rays' depth in camera a, and ``counts`` (``stereo_lost_klt``,
    ``stereo_epipolar``, ``stereo_depth``, ``stereo_found``)."""

    ok: NDArray[np.bool_]
    uv_b: FloatArray
    xn_b: FloatArray
    depth_a: FloatArray
    counts: Mapping[str, int]


def axes_overlap(T_a_b: ArrayLike, max_angle_deg: float) -> bool:
    """Whether the optical axes of cameras a and b (``T_a_b``) are within ``max_angle_deg``."""
    R = np.asarray(T_a_b, dtype=np.float64)[:3, :3]
    return bool(R[2, 2] >= np.cos(np.radians(max_angle_deg)))


def stereo_track(
    img_a: NDArray[np.uint8],
    img_b: NDArray[np.uint8],
    uv_a: ArrayLike,
    xn_a: ArrayLike,
    cam_b: PinholeCamera,
    T_a_b: ArrayLike,
    config: StereoTrackConfig | None = None,
    depth_a: ArrayLike | None = None,
) -> StereoTracks:
    """Find the pixels ``uv_a`` (N, 2; normalized ``xn_a``) of image a in image b, taken at the
    same time by camera b (``T_a_b``: camera b to camera a, metres).

    ``depth_a`` (N,; NaN where unknown): each point's expected depth in camera a, which seeds the
    search where it projects in b (else ``seed_depth_m``). A found pixel passed KLT's
    forward-backward check, lies within ``max_epipolar_px`` of its epipolar line and puts the
    point at a depth in ``[min_depth_m, max_depth_m]`` in camera a."""
    cfg = config or StereoTrackConfig()
    ua = np.asarray(uv_a, dtype=np.float64).reshape(-1, 2)
    xa = np.asarray(xn_a, dtype=np.float64).reshape(-1, 2)
    n = ua.shape[0]
    if n == 0:
        z = np.zeros((0, 2))
        return StereoTracks(np.zeros(0, dtype=bool), z, z.copy(), np.zeros(0), _counts(0, 0, 0, 0))
    T_b_a = se3_inv(np.asarray(T_a_b, dtype=np.float64))
    R, t = T_b_a[:3, :3], T_b_a[:3, 3]
    d = np.full(n, cfg.seed_depth_m) if depth_a is None else np.asarray(depth_a, dtype=np.float64).reshape(n)
    d = np.where(np.isfinite(d) & (d > 0.0), d, cfg.seed_depth_m)
    fin_a = np.all(np.isfinite(xa), axis=1)
    ha = np.c_[np.where(fin_a[:, None], xa, 0.0), np.ones(n)]
    p_b = (d[:, None] * ha) @ R.T + t
    pred, vis = cam_b.project(p_b)
    pred = np.where((vis & fin_a)[:, None], pred, np.nan)
    klt = track_klt(img_a, img_b, ua, cfg.klt, pred)
    found = klt.ok & fin_a
    xb = np.full((n, 2), np.nan)
    if np.any(found):
        xb[found] = cam_b.undistort(klt.uv[found])
    found &= np.all(np.isfinite(xb), axis=1)
    hb = np.c_[np.where(found[:, None], xb, 0.0), np.ones(n)]
    lines = ha @ (skew(t) @ R).T  # l = E x_a in view b
    focal_b = 0.5 * (cam_b.fx + cam_b.fy)
    with np.errstate(invalid="ignore", divide="ignore"):
        dist = np.abs(np.sum(lines * hb, axis=1)) / np.hypot(lines[:, 0], lines[:, 1]) * focal_b
        # depth in camera a: z_a (R x_a) - z_b x_b = -t, in the component orthogonal to x_b
        c = np.cross(ha @ R.T, hb)
        z_a = np.sum(c * np.cross(-t, hb), axis=1) / np.sum(c * c, axis=1)
    epi = found & ~(dist <= cfg.max_epipolar_px)
    dep = found & ~epi & ~((z_a >= cfg.min_depth_m) & (z_a <= cfg.max_depth_m))
    ok = found & ~epi & ~dep
    return StereoTracks(
        ok,
        np.where(ok[:, None], klt.uv, np.nan),
        np.where(ok[:, None], xb, np.nan),
        np.where(ok, z_a, np.nan),
        _counts(int((~found).sum()), int(epi.sum()), int(dep.sum()), int(ok.sum())),
    )


def _counts(lost: int, epi: int, dep: int, found: int) -> dict[str, int]:
    return {"stereo_lost_klt": lost, "stereo_epipolar": epi, "stereo_depth": dep, "stereo_found": found}


class StereoLookup:
    """The rig's stereo pairs (the first camera against each camera looking the same way, given
    the extrinsics ``T_b_c`` by name) and the lookup's totals (see the module docstring)."""

    def __init__(self, T_b_c: Mapping[str, ArrayLike], config: StereoTrackConfig | None = None) -> None:
        self.config = config or StereoTrackConfig()
        names = sorted(T_b_c)
        self.first: str | None = names[0] if names else None
        #: camera b -> T_a_b (camera b to the first camera a)
        self.pairs: dict[str, FloatArray] = {}
        if self.config.enabled and len(names) > 1:
            T_c_b0 = se3_inv(np.asarray(T_b_c[names[0]], dtype=np.float64))
            for name in names[1:]:
                T_a_b = T_c_b0 @ np.asarray(T_b_c[name], dtype=np.float64)
                if axes_overlap(T_a_b, self.config.max_axis_angle_deg):
                    self.pairs[name] = T_a_b
        self.totals: dict[str, int] = {}

    def find(
        self, img_a: NDArray[np.uint8], img_b: NDArray[np.uint8], res_a: FrontendResult, cam_b: PinholeCamera,
        name_b: str, depth_a: ArrayLike | None = None,
    ) -> StereoTracks:
        """The tracks of the first camera's result ``res_a`` found in camera ``name_b``'s image."""
        return stereo_track(img_a, img_b, res_a.uv, res_a.xn, cam_b, self.pairs[name_b], self.config, depth_a)

    def merge(self, res_b: FrontendResult, res_a: FrontendResult, found: StereoTracks) -> FrontendResult:
        """Camera b's result with the first camera's points ``found`` in its image added (ids it
        tracks itself are not repeated; none when its image was skipped). Counts the totals."""
        if res_b.status in SKIPPED_STATUSES:
            return res_b
        for k, v in found.counts.items():
            self.totals[k] = self.totals.get(k, 0) + v
        sel = found.ok & ~np.isin(res_a.point_ids, res_b.point_ids)
        counts = {**res_b.counts, **found.counts}
        if not np.any(sel):
            return replace(res_b, counts=counts)
        return replace(
            res_b,
            point_ids=np.r_[res_b.point_ids, res_a.point_ids[sel]],
            uv=np.r_[res_b.uv, found.uv_b[sel]],
            xn=np.r_[res_b.xn, found.xn_b[sel]],
            has_position=np.r_[res_b.has_position, res_a.has_position[sel]],
            counts=counts,
        )
