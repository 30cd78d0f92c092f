"""The visual frontend of one camera: track, reject outliers, choose keyframes, create map points.

Per image (:meth:`VisualFrontend.process`):

1. Image checks. A black, saturated, textureless or frozen (identical to the previous) image is
   skipped: no observations, the tracks and the reference image are kept, so tracking resumes
   when good images return; the result's ``status`` says which.
2. Pyramidal KLT with a forward-backward check from the previous image, seeded by predicted
   pixels where the caller gives a predicted pose ``T_w_c`` and a point has a position; or, with
   ``matcher="projection"``, points with a position are searched in a window around their
   predicted pixel among the image's ORB corners (descriptor distance and ratio test). Then each
   track is refined against its reference patch (the patch where it was created or last
   re-anchored; :mod:`tagvio.frontend.patches`), so that frame-to-frame errors do not accumulate
   into a slide along the texture; tracks the reference no longer matches are lost.
3. Outlier rejection: RANSAC on the essential matrix between the previous and this image
   (normalized coordinates), then RANSAC PnP on the points with positions. Rejected tracks leave
   the map (reason ``outlier``).
   Lost candidates leave the map (``lost``); lost points with a position stay in it, inactive,
   because their earlier observations still constrain the estimator's window, until they have not
   been seen for ``point_window_ns`` (``left_window``, checked on keyframes) or the estimator
   removes them; the projection matcher can re-find them (``refound_projection``).
4. Observations go to the :class:`~tagvio.mapping.map.Map`.
5. Keyframe policy (:mod:`tagvio.frontend.keyframes`). On a keyframe: candidates seen in at least
   two keyframes with known poses are triangulated (:mod:`tagvio.mapping.new_points`); new
   corners are detected where there are no tracks and no tags, described with ORB and added as
   candidates.

Poses: ``T_w_c`` (4, 4) maps camera to world; the caller passes the predicted (IMU-propagated) or
estimated pose of each image, and may refine keyframe poses later with :meth:`update_poses`.
Without poses the frontend still tracks (2-D tracks, no triangulation).

Threading: a VisualFrontend is used by one thread (the matching thread); the Map it writes is
shared and locks itself. The returned :class:`FrontendResult` is immutable.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from types import MappingProxyType

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from tagvio.errors import DatasetError
from tagvio.frontend.epipolar import essential_inliers, pnp_inliers
from tagvio.frontend.features import build_mask, compute_orb, detect_corners
from tagvio.frontend.image_checks import check_image, image_quality
from tagvio.frontend.matcher import match_by_projection, predict_pixels
from tagvio.frontend.messages import FrontendResult
from tagvio.frontend.patches import STATUS_BORDER, ReferencePatches, as_float_image
from tagvio.frontend.tracker import track_klt
from tagvio.frontend.visual_config import VisualConfig
from tagvio.geometry.camera import PinholeCamera
from tagvio.io.records import TagDetectionsMessage
from tagvio.mapping.map import Map
from tagvio.mapping.mappoint import PointState, RemovalReason
from tagvio.mapping.new_points import triangulate_tracks

__all__ = ["VisualConfig", "VisualFrontend"]


class VisualFrontend:
    """Feature tracking and map point creation for one camera, writing into a shared Map."""

    def __init__(
        self, camera: PinholeCamera, camera_name: str, map_: Map, config: VisualConfig | None = None
    ) -> None:
        self.camera = camera
        self.camera_name = str(camera_name)
        self.map = map_
        self.config = config or VisualConfig()
        self._focal = 0.5 * (camera.fx + camera.fy)
        self._prev: NDArray[np.uint8] | None = None
        self._prev_t: int | None = None
        # the previous image as the KLT tracked it (reduced by 2), reused by the next frame's KLT
        self._prev_tracked: NDArray[np.uint8] | None = None
        self._next_tracked: NDArray[np.uint8] | None = None
        self._ids = np.zeros(0, dtype=np.int64)
        self._uv = np.zeros((0, 2))
        self._kf_uv = np.zeros((0, 2))  # each track's pixel at the last keyframe (NaN if newer)
        self._last_kf_t: int | None = None
        self._n_at_kf = 0
        self._xn = np.zeros((0, 2))  # normalized coordinates of self._uv (undistorted once)
        self._kf_xn = np.zeros((0, 2))  # normalized coordinates of self._kf_uv
        self._kf_obs: dict[int, list[tuple[int, NDArray[np.float64]]]] = {}  # id -> [(t_ns, xn)]
        self._refs = ReferencePatches(self.config.patches)  # aligned with self._ids
        self._has: NDArray[np.bool_] | None = None  # tracks with a position, as _track read them
        self._poses: OrderedDict[int, NDArray[np.float64]] = OrderedDict()
        self._orb = cv2.ORB.create(edgeThreshold=19, patchSize=31)
        self._totals: dict[str, int] = {}

    # ------------------------------------------------------------------------------ poses

    def update_poses(self, poses: Mapping[int, ArrayLike]) -> None:
        """Replace remembered camera poses ``T_w_c`` by refined ones (keyed by image ``t_ns``)."""
        for t, T in poses.items():
            self._remember_pose(int(t), np.asarray(T, dtype=np.float64))

    def _remember_pose(self, t_ns: int, T: NDArray[np.float64]) -> None:
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise DatasetError(f"VisualFrontend {self.camera_name}: pose at t_ns={t_ns} must be a finite 4x4")
        self._poses[t_ns] = T.copy()
        self._poses.move_to_end(t_ns)
        while len(self._poses) > self.config.max_poses:
            self._poses.popitem(last=False)

    @property
    def totals(self) -> Mapping[str, int]:
        """Every count and ``status_<status>`` summed over all frames so far (for summary.json)."""
        return MappingProxyType(dict(self._totals))

    @property
    def track_ids(self) -> NDArray[np.int64]:
        return self._ids.copy()

    # ---------------------------------------------------------------------------- process

    def process(
        self,
        image: NDArray[np.uint8],
        t_ns: int,
        T_w_c: ArrayLike | None = None,
        tags: TagDetectionsMessage | Sequence[ArrayLike] = (),
        occupied: ArrayLike | None = None,
    ) -> FrontendResult:
        """Process one image (grayscale uint8 (H, W) of this camera) taken at ``t_ns``.

        ``occupied`` (K, 2): pixels where this image already observes map points of another
        camera (the stereo lookup, :func:`~tagvio.frontend.stereo_tracks.stereo_track`): no new corner
        is detected near them, so the same point does not become two."""
        t0 = time.perf_counter()
        img = check_image(image, self.camera, self.camera_name, t_ns)
        counts: dict[str, int] = {}
        timing: dict[str, float] = {}
        T = None if T_w_c is None else np.asarray(T_w_c, dtype=np.float64)
        if T is not None:
            self._remember_pose(int(t_ns), T)
        quads: list[ArrayLike] = (
            [d.corners for d in tags.detections] if isinstance(tags, TagDetectionsMessage) else list(tags)
        )

        cfg = self.config
        skip = image_quality(img, self._prev, cfg.black_mean, cfg.saturated_mean, cfg.min_texture_std)
        if self._prev_t is not None and int(t_ns) <= self._prev_t:
            skip = "out_of_order_frame"  # a repeated or late message: never step back in time
        if skip is not None:
            counts[skip] = 1
            counts["tracks_kept"] = int(self._ids.size)
            return self._result(
                t_ns, np.zeros(0, np.int64), False, "none", skip, counts, timing, t0, observed=False
            )

        first = self._prev is None
        n_before = int(self._ids.size)
        self._has = None
        self._next_tracked = None
        if not first and self._ids.size:
            self._track(img, T, counts, timing)
        ts = time.perf_counter()
        if self._ids.size:
            self.map.add_observations(self._ids, int(t_ns), self.camera_name, self._uv)
        timing["map_ms"] = 1e3 * (time.perf_counter() - ts)

        par_ref = ~np.isnan(self._kf_uv[:, 0])
        dec = self.config.keyframes.decide(
            int(t_ns),
            self._last_kf_t,
            int(self._ids.size),
            self._n_at_kf,
            self._derotated_kf_uv(T, par_ref),
            self._uv[par_ref],
        )
        new_ids = np.zeros(0, np.int64)
        if dec.is_keyframe:
            new_ids = self._keyframe(img, int(t_ns), quads, counts, timing, occupied)
        self._prev, self._prev_t, self._prev_tracked = img, int(t_ns), self._next_tracked
        if first:
            status = "first_frame"
        elif self._ids.size == 0:
            status = "no_texture"
        elif n_before and counts.get("tracked", 0) < self.config.lost_fraction * n_before:
            status = "tracking_lost"
        else:
            status = "ok"
        counts["tracks"] = int(self._ids.size)
        return self._result(
            t_ns, new_ids, dec.is_keyframe, dec.reason, status, counts, timing, t0, observed=True
        )

    # ------------------------------------------------------------------------------ steps

    def _derotated_kf_uv(self, T: NDArray[np.float64] | None, sel: NDArray[np.bool_]) -> NDArray[np.float64]:
        """The tracks' pixels at the last keyframe, rotated into the current camera orientation
        when both poses are known: the remaining displacement is parallax from translation only
        (pure rotation triggers no keyframe: it cannot triangulate anything)."""
        kf = self._kf_uv[sel]
        T_kf = None if self._last_kf_t is None else self._poses.get(self._last_kf_t)
        if T is None or T_kf is None or kf.shape[0] == 0:
            return kf
        R = T[:3, :3].T @ T_kf[:3, :3]  # R_c_ckf
        xn = self._kf_xn[sel]
        rays = np.c_[xn, np.ones(xn.shape[0])] @ R.T
        uv, valid = self.camera.project(np.where(np.isfinite(rays), rays, [0.0, 0.0, 1.0]))
        return np.where((valid & np.all(np.isfinite(rays), axis=1))[:, None], uv, kf)

    def _track(
        self,
        img: NDArray[np.uint8],
        T: NDArray[np.float64] | None,
        counts: dict[str, int],
        timing: dict[str, float],
    ) -> None:
        assert self._prev is not None
        cfg = self.config
        ts = time.perf_counter()
        n = int(self._ids.size)
        p, has = self.map.positions(self._ids)
        pred = None
        if T is not None and np.any(has):
            uvp, vis = predict_pixels(self.camera, T, np.where(has[:, None], p, 0.0))
            pred = np.where((has & vis)[:, None], uvp, np.nan)
        uv_new = np.full((n, 2), np.nan)
        ok = np.zeros(n, dtype=bool)
        by_proj = np.zeros(n, dtype=bool)
        refound_ids = np.zeros(0, np.int64)
        refound_uv = np.zeros((0, 2))
        if cfg.matcher == "projection" and T is not None:
            by_proj, refound_ids, refound_uv = self._match_projection(img, T, has, uv_new, ok, counts)
        rest = ~by_proj
        klt = track_klt(self._prev, img, self._uv[rest], cfg.klt, None if pred is None else pred[rest],
                        prev_tracked=self._prev_tracked)
        self._next_tracked = klt.curr_tracked
        uv_new[rest] = klt.uv
        ok[rest] = klt.ok
        for k, v in klt.counts.items():
            counts[k] = v
        timing["klt_ms" if cfg.matcher == "klt" else "matching_ms"] = 1e3 * (time.perf_counter() - ts)
        tr = time.perf_counter()
        if cfg.patches.enabled:  # against each track's reference patch: no accumulated drift
            imgf = as_float_image(img)  # converted once for the refinement and the re-anchoring
            ref = self._refs.refine(imgf, uv_new)
            border = ref.status == STATUS_BORDER  # the patch leaves the image: keep the KLT pixel
            lost_ref = ok & ~ref.ok & ~border
            uv_new = np.where((ok & ref.ok)[:, None], ref.uv, uv_new)
            ok &= ref.ok | border
            self._refs.reanchor(imgf, uv_new, ref.reanchor & ok)
            for k, v in ref.counts.items():
                counts[k] = v
            counts["lost_patch"] = int(lost_ref.sum())
        timing["refine_ms"] = 1e3 * (time.perf_counter() - tr)
        self._drop_lost(~ok, has)
        xn_prev = self._xn[ok]
        p, has = p[ok], has[ok]  # the positions of the tracks kept (read once per frame)
        self._keep(ok, uv_new[ok], self._undistort(uv_new[ok]))

        ts = time.perf_counter()
        xn = self._xn
        good = np.all(np.isfinite(xn), axis=1) & np.all(np.isfinite(xn_prev), axis=1)
        inl = np.zeros(self._ids.size, dtype=bool)
        inl[good] = essential_inliers(xn_prev[good], xn[good], cfg.essential_threshold_px, self._focal)
        counts["outlier_essential"] = int((~inl).sum())
        self.map.remove(self._ids[~inl], RemovalReason.OUTLIER)
        self._keep(inl, self._uv[inl], self._xn[inl])
        p, has = p[inl], has[inl]
        if refound_ids.size:  # re-identified points join the tracks (checked by PnP below)
            self._refs.append(img, refound_uv)
            self._ids = np.r_[self._ids, refound_ids]
            self._uv = np.r_[self._uv, refound_uv]
            self._xn = np.r_[self._xn, self._undistort(refound_uv)]
            self._kf_uv = np.r_[self._kf_uv, np.full((refound_ids.size, 2), np.nan)]
            self._kf_xn = np.r_[self._kf_xn, np.full((refound_ids.size, 2), np.nan)]
            p_re, has_re = self.map.positions(refound_ids)
            p, has = np.r_[p, p_re], np.r_[has, has_re]
        xn = self._xn
        use = has & np.all(np.isfinite(xn), axis=1)
        pnp_ok = np.ones(self._ids.size, dtype=bool)
        if int(use.sum()) >= 6:
            mask, _ = pnp_inliers(p[use], xn[use], cfg.pnp_threshold_px, self._focal, T)
            pnp_ok[np.flatnonzero(use)[~mask]] = False
        counts["outlier_pnp"] = int((~pnp_ok).sum())
        self.map.remove(self._ids[~pnp_ok], RemovalReason.OUTLIER)
        self._keep(pnp_ok, self._uv[pnp_ok], self._xn[pnp_ok])
        self._has = has[pnp_ok]
        counts["tracked"] = int(self._ids.size)
        timing["outlier_ms"] = 1e3 * (time.perf_counter() - ts)

    def _drop_lost(self, lost: NDArray[np.bool_], has_position: NDArray[np.bool_]) -> None:
        """Lost candidates leave the map; lost points with a position stay in it (their earlier
        observations still constrain the estimator's window) until they leave the window."""
        gone = lost if not self.config.keep_lost_points else lost & ~has_position
        self.map.remove(self._ids[gone], RemovalReason.LOST)

    def _match_projection(
        self,
        img: NDArray[np.uint8],
        T: NDArray[np.float64],
        has: NDArray[np.bool_],
        uv_new: NDArray[np.float64],
        ok: NDArray[np.bool_],
        counts: dict[str, int],
    ) -> tuple[NDArray[np.bool_], NDArray[np.int64], NDArray[np.float64]]:
        """Projection matching of the tracked points with a position and of the map's inactive
        points (lost earlier, still in the map); fills ``uv_new``/``ok`` for the tracked ones and
        returns the mask of tracked points handled here plus the re-found inactive points."""
        cfg = self.config
        desc, has_desc = self.map.descriptors(self._ids)
        sel = has & has_desc
        snap = self.map.snapshot()
        inactive = snap.with_position() & snap.has_descriptor & ~np.isin(snap.ids, self._ids)
        p_tr, _ = self.map.positions(self._ids[sel])
        P = np.r_[p_tr, snap.p_w_l[inactive]]
        D = np.r_[desc[sel], snap.descriptors[inactive]]
        if P.shape[0] == 0:
            return sel, np.zeros(0, np.int64), np.zeros((0, 2))
        fcfg = cfg.projection_features
        kuv = detect_corners(img, fcfg, build_mask(img.shape, fcfg), cfg.projection_keypoints)
        kdesc, kok = compute_orb(img, kuv, self._orb)
        kuv, kdesc = kuv[kok], kdesc[kok]
        m = match_by_projection(
            self.camera,
            T,
            P,
            D,
            kuv,
            kdesc,
            cfg.projection_radius_px,
            cfg.projection_max_hamming,
            cfg.projection_ratio,
        )
        n_tr = int(sel.sum())
        tr = m.point_idx < n_tr
        idx = np.flatnonzero(sel)[m.point_idx[tr]]
        uv_new[idx] = kuv[m.kp_idx[tr]]
        ok[idx] = True
        re_ids = snap.ids[inactive][m.point_idx[~tr] - n_tr]
        re_uv = kuv[m.kp_idx[~tr]]
        counts["matched_projection"] = int(tr.sum())
        counts["lost_projection"] = n_tr - int(tr.sum())
        counts["refound_projection"] = int(re_ids.size)
        return sel, np.asarray(re_ids, dtype=np.int64), re_uv

    def _undistort(self, uv: NDArray[np.float64]) -> NDArray[np.float64]:
        return self.camera.undistort(uv) if uv.shape[0] else np.zeros((0, 2))

    def _keep(self, mask: NDArray[np.bool_], uv: NDArray[np.float64], xn: NDArray[np.float64]) -> None:
        """Keep the tracks selected by ``mask``; ``uv``/``xn`` are their new pixels/coordinates."""
        for i in self._ids[~mask].tolist():
            self._kf_obs.pop(int(i), None)
        self._ids = self._ids[mask]
        self._refs.select(mask)
        self._kf_uv = self._kf_uv[mask]
        self._kf_xn = self._kf_xn[mask]
        self._uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        self._xn = np.asarray(xn, dtype=np.float64).reshape(-1, 2)

    def _keyframe(
        self,
        img: NDArray[np.uint8],
        t_ns: int,
        quads: list[ArrayLike],
        counts: dict[str, int],
        timing: dict[str, float],
        occupied: ArrayLike | None = None,
    ) -> NDArray[np.int64]:
        cfg = self.config
        for i, xn in zip(self._ids.tolist(), self._xn):
            obs = self._kf_obs.setdefault(int(i), [])
            obs.append((t_ns, xn.copy()))
            del obs[: -cfg.max_keyframe_obs]
        if cfg.point_window_ns is not None:
            counts["left_window"] = int(self.map.remove_older_than(t_ns - cfg.point_window_ns).size)
        ts = time.perf_counter()
        self._triangulate(t_ns, counts)
        timing["triangulation_ms"] = 1e3 * (time.perf_counter() - ts)

        ts = time.perf_counter()
        want = cfg.features.max_features - int(self._ids.size)
        new_ids = np.zeros(0, np.int64)
        if want > 0:
            taken = self._uv if occupied is None else np.r_[self._uv, np.asarray(occupied).reshape(-1, 2)]
            mask = build_mask(img.shape, cfg.features, quads, taken)
            uv_new = detect_corners(img, cfg.features, mask, want)
            desc = None
            if cfg.descriptors and uv_new.shape[0]:
                desc, _ = compute_orb(img, uv_new, self._orb)
            if uv_new.shape[0]:
                new_ids = np.asarray(
                    self.map.add_candidates(t_ns, self.camera_name, uv_new, desc), dtype=np.int64
                )
                xn_new = self._undistort(uv_new)
                self._refs.append(img, uv_new)
                self._ids = np.r_[self._ids, new_ids]
                self._uv = np.r_[self._uv, uv_new]
                self._xn = np.r_[self._xn, xn_new]
                for i, xn in zip(new_ids.tolist(), xn_new):
                    self._kf_obs[int(i)] = [(t_ns, xn.copy())]
        counts["new"] = int(new_ids.size)
        timing["extraction_ms"] = 1e3 * (time.perf_counter() - ts)
        self._kf_uv = self._uv.copy()
        self._kf_xn = self._xn.copy()
        self._last_kf_t = t_ns
        self._n_at_kf = int(self._ids.size)
        return new_ids

    def _triangulate(self, t_ns: int, counts: dict[str, int]) -> None:
        _, has = self.map.positions(self._ids)
        cand = self._ids[~has]
        Ts, xs, ids = [], [], []
        for i in cand.tolist():
            obs = [(t, xn) for t, xn in self._kf_obs.get(int(i), []) if t in self._poses]
            if len(obs) < 2:
                continue
            ids.append(int(i))
            Ts.append(np.stack([self._poses[t] for t, _ in obs]))
            xs.append(np.stack([xn for _, xn in obs]))
        counts["triangulated"] = 0
        if not ids:
            return
        res = triangulate_tracks(Ts, xs, self._focal, self.config.new_points)
        ok = res.ok
        idarr = np.asarray(ids, dtype=np.int64)
        self.map.set_positions(idarr[ok], res.p_w_l[ok], t_ns, res.max_reproj_px[ok], PointState.TRIANGULATED)
        rej = res.rejected
        if np.any(rej):
            self.map.remove(idarr[rej], RemovalReason.OUTLIER)
            keep = ~np.isin(self._ids, idarr[rej])
            self._keep(keep, self._uv[keep], self._xn[keep])
        counts["triangulated"] = int(ok.sum())
        counts["triangulation_rejected"] = int(rej.sum())
        counts["triangulation_waiting"] = int((~ok & ~rej).sum())

    def _result(
        self,
        t_ns: int,
        new_ids: NDArray[np.int64],
        is_kf: bool,
        reason: str,
        status: str,
        counts: dict[str, int],
        timing: dict[str, float],
        t0: float,
        observed: bool,
    ) -> FrontendResult:
        if observed:
            ids, uv, xn = self._ids, self._uv, self._xn
            if self._has is not None and not is_kf and self._has.shape == ids.shape:
                has = self._has  # no step since _track's read changed the tracks' positions
            else:  # a keyframe triangulated, added (and may have evicted) points: read again
                _, has = self.map.positions(ids)
        else:
            ids, uv, xn, has = (
                np.zeros(0, np.int64),
                np.zeros((0, 2)),
                np.zeros((0, 2)),
                np.zeros(0, dtype=bool),
            )
        timing["total_ms"] = 1e3 * (time.perf_counter() - t0)
        for k, v in counts.items():
            self._totals[k] = self._totals.get(k, 0) + v
        self._totals[f"status_{status}"] = self._totals.get(f"status_{status}", 0) + 1
        return FrontendResult(
            t_ns=int(t_ns),
            camera=self.camera_name,
            point_ids=ids,
            uv=uv,
            xn=xn,
            has_position=has,
            new_ids=new_ids,
            is_keyframe=is_kf,
            keyframe_reason=reason,
            status=status,
            counts=counts,
            timing_ms=timing,
        )
