"""Map point reprojection in the moving horizon estimator: landmarks as jointly optimized variables.

Each map point observed by the frontend (``FrameMeasurements.points``, one
:class:`~tagvio.frontend.messages.FrontendResult` per camera; only points with a position are used)
becomes a ``Point3`` variable ``L(n)`` (world frame, metres) once it has ``vo_min_views`` (2)
observations in the window, from two states or from two cameras of a stereo rig at one state;
before that its observations wait (a single view leaves its depth undetermined), and once the
rays from the observing camera centres span ``vo_min_parallax_deg``;
a weak prior at its map position (``vo_landmark_prior_sigma_m``, 1 m) keeps a variable with
little parallax well-posed. A candidate (no position yet) seen by two cameras at one state is
triangulated from that pair (``vo_stereo_init``, :mod:`~tagvio.estimator.stereo_init`). Every
observation, of every camera, is one gtsam C++ projection factor with a Huber-robust isotropic
pixel noise (``vo_pixel_sigma_px``, ``vo_huber_k``; one factor per observation, so the robust
weight is per observation):

- extrinsics fixed: ``GenericProjectionFactorCal3DS2`` / ``Cal3Fisheye`` / ``Cal3_S2`` with
  ``body_P_sensor = T_b_c`` on (``T_w_b``, ``p_w_l``);
- extrinsics estimated: ``gtsam_unstable.ProjectionFactorPPPCal3DS2`` / ``Cal3Fisheye`` /
  ``Cal3_S2`` on (``T_w_b``, ``T_b_c``, ``p_w_l``).

With ``estimate_time_offset`` the pixels are moved to the state's time by the offset's estimate
and each track's image velocity (:func:`~tagvio.estimator.landmark_obs.shift_by_time_offset`).

Chi-square gate (after every update, vectorized numpy over all observations of the window):
an observation whose squared pixel error over ``vo_gate_sigma_px``^2 exceeds ``vo_chi2_gate`` (2 DoF, 9.21 =
99 %) leaves the problem (``vo_obs_gated``); a landmark with half or more of its observations
gated, or left with fewer than two observations, leaves the problem, and in the first case the map too
(reason ``outlier``, ``vo_landmarks_outlier``). The refined positions are written back to the
:class:`~tagvio.mapping.map.Map` (``set_positions(..., state=TRACKED)``, with the RMS pixel
error), so the frontend and ``map.ply`` see them and each point keeps its history.

Budget (``vo_max_landmarks``): when more points are ready to become variables than the budget
leaves room for, the longest tracks (most observations in the window) go first; the others
wait (``vo_landmarks_over_budget``) while their observations stay in the window.

Marginalization policy (``vo_marginalization``) when a state leaves the window (docs/vo.md):
``"condition"`` (default: its observations leave the problem, their information, the state held
at its estimate, joins a Gaussian prior on the landmark alone, replaced at every step or lazily,
``vo_condition_refresh``; the states' prior stays sparse; the landmark is erased with its last
observation) or ``"marginalize"`` (landmarks first observed by the leaving state are eliminated
with it; a non-keyframe's observations are dropped, and landmarks left with fewer than two
observations leave the problem).

Map points not observed since the oldest state left are removed from the map (``left_window``).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from itertools import chain
from typing import Any

import gtsam
import numpy as np
from numpy.typing import ArrayLike, NDArray

from tagvio.estimator.conditioning import condition_priors
from tagvio.estimator.config import EstimatorConfig
from tagvio.estimator.landmark_obs import (
    ObservationTable,
    Track,
    camera_factor_maker,
    projection_factor_calibration,
    projection_factor_maker,
    reprojection_errors,
    shift_by_time_offset,
)
from tagvio.estimator.measurements import BuiltFactor, ModelHooks
from tagvio.estimator.params import MAP_POINT
from tagvio.estimator.point_store import PointStore
from tagvio.estimator.statics import StaticRegistry
from tagvio.estimator.stereo_init import seed_stereo
from tagvio.estimator.types import FrameMeasurements
from tagvio.mapping.mappoint import PointState, RemovalReason

__all__ = ["L", "MapPointModel", "PointStore"]

FloatArray = NDArray[np.float64]


def L(n: int) -> int:
    """Key of landmark variable number ``n`` (a new number for every variable created)."""
    return MAP_POINT.key(n)


@dataclass
class _Landmark:
    map_id: int
    key: int
    track: Track = field(default_factory=Track)  # its observations in the problem (rows, pose keys)
    n_gated: int = 0
    prior: Any = None
    conditioned: bool = False  # ("condition") its prior holds observations of states that left
    prior_info: Any = None  # ("condition") the conditioned information (3, 3) and mean (3,)
    prior_mean: Any = None
    graph_trace: float = 0.0  # ("condition") trace of the information of the prior in the graph


class MapPointModel(ModelHooks):
    """The map point measurement model (see the module docstring). One per estimator."""

    name = "points"

    def __init__(self, map_: PointStore, config: EstimatorConfig) -> None:
        self.map = map_
        self.config = config
        self._noise = gtsam.noiseModel.Robust.Create(
            gtsam.noiseModel.mEstimator.Huber.Create(config.vo_huber_k),
            gtsam.noiseModel.Isotropic.Sigma(2, config.vo_pixel_sigma_px),
        )
        self._prior = gtsam.noiseModel.Isotropic.Sigma(3, config.vo_landmark_prior_sigma_m)
        # ("condition") weight of an observation's information once its state left the window
        self._cond_scale = (config.vo_pixel_sigma_px / config.vo_conditioned_sigma_px) ** 2
        self._cal: dict[str, Any] = {}
        self._cams: dict[str, tuple[Any, int | None, FloatArray]] = {}  # camera, extrinsic key, T_b_c
        self._next = 0
        self.counts: Counter[str] = Counter()
        self.reset()

    def reset(self) -> None:
        """Forget every landmark variable (a re-initialization); the map keeps its points."""
        self._lm: dict[int, _Landmark] = {}  # map id -> landmark in the problem
        self._pending: dict[int, Track] = {}  # map id -> observations waiting for a 2nd state
        self._alive: dict[int, int] = {}  # pose keys of the window -> t_ns
        self._obs = ObservationTable()  # the rows of every track
        self._newest: tuple[int, float] = (0, float("nan"))  # pose key, median px error (after_update)
        self._last_uv: dict[str, tuple[int, NDArray[np.int64], FloatArray]] = {}  # per camera

    @property
    def n_landmarks(self) -> int:
        return len(self._lm)

    def _tracks(self) -> Iterator[Track]:
        return chain((lm.track for lm in self._lm.values()), self._pending.values())

    # --------------------------------------------------------------------------- building

    def factor(self, camera: str, uv: ArrayLike, pose_key: int, key: int, statics: StaticRegistry) -> Any:
        """The projection factor of one observation ``uv`` (px) from ``camera`` at state
        ``pose_key`` of landmark ``key``."""
        return self._maker(camera, statics)(np.asarray(uv, dtype=np.float64).reshape(2), pose_key, key)

    def seed_points(self, ids: ArrayLike, p_w: ArrayLike, t_ns: int) -> int:
        """Positions (N, 3) of map points found by the estimator's start without tags
        (:mod:`tagvio.estimator.vi_init`): written to the map as triangulated, so that the frontend
        and this model use them from the next frame on. Returns how many points took them."""
        n = self.map.set_positions(ids, p_w, t_ns, state=PointState.TRIANGULATED)
        self.counts["vo_points_seeded"] += n
        return n

    def _keys(self, camera: str, pose_key: int, key: int) -> frozenset[int]:
        ext_key = self._cams[camera][1]
        return frozenset((pose_key, key) if ext_key is None else (pose_key, ext_key, key))

    def build(
        self,
        frame: FrameMeasurements,
        pose_key: int,
        T_w_b: FloatArray,
        statics: StaticRegistry,
        counts: Counter[str],
    ) -> list[BuiltFactor]:
        self._alive[pose_key] = frame.t_ns
        self._newest = (pose_key, float("nan"))
        out: list[BuiltFactor] = []
        new_ids: list[int] = []
        n_obs = 0
        tab = self._obs
        t_d = statics.time_offsets_s()  # empty unless estimated; reading it creates nothing
        seeded = np.zeros(0, np.int64)  # candidates this stereo frame gave a position
        if self.config.vo_stereo_init and len(frame.points) > 1:
            seeded = seed_stereo(frame, T_w_b, statics, self.config.vo_min_parallax_deg, self.map, counts)
        for cam in sorted(frame.points):
            res = frame.points[cam]
            if statics.camera(cam) is None:
                counts["skipped_uncalibrated_camera"] += int(np.sum(res.has_position))
                continue
            sel = np.flatnonzero(res.has_position | np.isin(res.point_ids, seeded) if seeded.size
                                 else res.has_position)
            _, T_b_c = statics.extrinsic(cam)
            c_w = (T_w_b @ T_b_c)[:3, 3].copy()
            make = self._maker(cam, statics)
            uv_all, ids_all = np.asarray(res.uv, dtype=np.float64), np.asarray(res.point_ids, dtype=np.int64)
            if cam in t_d:  # the image's time is t + t_d: each pixel moved back to the state's
                prev, self._last_uv[cam] = self._last_uv.get(cam), (frame.t_ns, ids_all, uv_all)
                uv_all = shift_by_time_offset(prev, frame.t_ns, ids_all, uv_all, t_d[cam])
            uvs = uv_all[sel]
            tab.room(sel.size, self._tracks())
            r0 = tab.append(pose_key, cam, uvs, c_w)
            for i, pid in enumerate(res.point_ids[sel].tolist()):
                lm = self._lm.get(pid)
                if lm is not None:  # (each camera's observation at this state is a factor)
                    f = tab.factor[r0 + i] = make(uvs[i], pose_key, lm.key)
                    lm.track.append(r0 + i, pose_key)
                    out.append(BuiltFactor(f, keys=self._keys(cam, pose_key, lm.key)))
                    n_obs += 1
                    continue
                pend = self._pending.get(pid)
                if pend is None:
                    pend = self._pending[pid] = Track()
                elif pend.poses and pend.poses[0] not in self._alive:
                    pend.keep([p in self._alive for p in pend.poses])
                pend.append(r0 + i, pose_key)
                if len(pend) >= self.config.vo_min_views:
                    new_ids.append(pid)
        counts["vo_observations"] += n_obs
        if new_ids:
            out.extend(self._create(list(dict.fromkeys(new_ids)), statics, counts))  # (once per point)
        return out

    def _forget_pending(self, pose_key: int) -> None:
        """The waiting observations of state ``pose_key`` leave (it left or was not kept)."""
        for pid in list(self._pending):
            pend = self._pending[pid]
            while pend.pop_pose(pose_key) is not None:
                pass
            if not pend.rows:
                del self._pending[pid]

    def drop_state(self, pose_key: int) -> None:
        """The state ``pose_key`` was not kept (its frame built no factor, so the next frame takes
        its number): forget the frame, its entry among the window's states and its observations
        waiting for a second state, which would otherwise stand under the next frame's state."""
        self._alive.pop(pose_key, None)
        self._forget_pending(pose_key)
        if self._newest[0] == pose_key:
            self._newest = (0, float("nan"))

    def _maker(self, cam: str, statics: StaticRegistry) -> Any:
        """A function (uv, pose key, landmark key) -> factor for camera ``cam`` (class, calibration
        and extrinsics looked up once)."""
        cal = statics.camera(cam)
        assert cal is not None
        ext_key, T_b_c = statics.extrinsic(cam)
        self._cams[cam] = (cal.camera, ext_key, np.asarray(T_b_c, dtype=np.float64))
        intr_key = statics.intrinsics(cam)  # estimated intrinsics: the factor on K(k)
        if intr_key is not None:
            return projection_factor_maker(None, ext_key, T_b_c, self._noise, (cal.camera, intr_key))
        K = self._cal.get(cam)
        if K is None:  # the gtsam calibration, or the undistortion of a radtan camera with k3
            K = self._cal[cam] = projection_factor_calibration(
                cal.camera, cam, self.config.vo_pixel_sigma_px, self.config.vo_huber_k
            )
        return camera_factor_maker(K, ext_key, T_b_c, self._noise, self._obs)

    def _create(self, new_ids: list[int], statics: StaticRegistry, counts: Counter[str]) -> list[BuiltFactor]:
        """Landmark variables for the points in ``new_ids`` whose waiting observations span the
        parallax (first against newest ray, vectorized); the others keep waiting."""
        out: list[BuiltFactor] = []
        tab = self._obs
        pos, ok = self.map.positions(np.asarray(new_ids, dtype=np.int64))
        pend = [self._pending[pid] for pid in new_ids]
        par = tab.parallax_deg([q.rows[0] for q in pend], [q.rows[-1] for q in pend], pos)
        good = ok & np.all(np.isfinite(pos), axis=1)
        ready = good & (par >= self.config.vo_min_parallax_deg)
        budget = self.config.vo_max_landmarks - len(self._lm)
        n_ready = int(ready.sum())
        if n_ready > budget:  # over budget: the longest tracks (most views in the window) first
            order = sorted(np.flatnonzero(ready).tolist(), key=lambda k: (-len(pend[k]), k))
            over = order[max(budget, 0):]
            ready[over] = False
            counts["vo_landmarks_over_budget"] += len(over)
        makers: dict[str, Any] = {}
        for k, pid in enumerate(new_ids):
            if not good[k]:
                del self._pending[pid]
                continue
            if not ready[k]:
                if not par[k] >= self.config.vo_min_parallax_deg:
                    counts["vo_pending_low_parallax"] += 1
                continue  # waits (for more parallax, or room in the budget) while in the window
            track = self._pending.pop(pid)
            lm = _Landmark(pid, L(self._next), track)
            self._next += 1
            p = np.asarray(pos[k], dtype=np.float64)
            vals = gtsam.Values()
            vals.insert(lm.key, p)
            lm.prior = gtsam.PriorFactorPoint3(lm.key, p, self._prior)
            lm.prior_info = np.eye(3) / self.config.vo_landmark_prior_sigma_m**2
            lm.prior_mean = p
            out.append(BuiltFactor(lm.prior, values=vals, keys=frozenset((lm.key,))))
            for r, pk in zip(track.rows, track.poses):
                cam = tab.cameras[tab.cam[r]]
                make = makers.get(cam)
                if make is None:
                    make = makers[cam] = self._maker(cam, statics)
                f = tab.factor[r] = make(tab.uv[r], pk, lm.key)
                out.append(BuiltFactor(f, keys=self._keys(cam, pk, lm.key)))
            counts["vo_observations"] += len(track)
            self._lm[pid] = lm
            counts["vo_landmarks_added"] += 1
        return out

    # ----------------------------------------------------------------------- after update

    def after_update(self, window: Any, t_ns: int, statics: StaticRegistry, counts: Counter[str]) -> None:
        """Chi-square gate, then write the refined positions back to the map."""
        self._newest = (self._newest[0], float("nan"))
        if not self._lm:
            return
        values = window.values
        pids = np.fromiter(self._lm, dtype=np.int64, count=len(self._lm))
        lms = list(self._lm.values())
        n_obs = np.fromiter((len(lm.track.rows) for lm in lms), dtype=np.intp, count=len(lms))
        # pixel error of every observation in the problem, in landmark order (inf: not projecting)
        rows = np.fromiter(chain.from_iterable(lm.track.rows for lm in lms), dtype=np.intp)
        P_l = np.array([values.atPoint3(lm.key) for lm in lms], dtype=np.float64).reshape(-1, 3)
        err = reprojection_errors(self._obs, rows, np.repeat(P_l, n_obs, axis=0), values, statics)
        newest = err[self._obs.pose[rows] == self._newest[0]]  # before the gate takes them out
        if newest.size:
            self._newest = (self._newest[0], float(np.median(newest)))
        gate = np.sqrt(self.config.vo_chi2_gate) * self.config.vo_gate_sigma_px
        bad = ~(err <= gate)
        ok = np.isfinite(err) & ~bad
        gated = bool(np.any(bad))
        if gated:
            self._gate(bad, n_obs, window, counts)
        if not self._lm:
            return
        # RMS pixel error of each landmark over its observations that passed the gate
        starts = np.r_[0, np.cumsum(n_obs)[:-1]]
        e2 = np.where(ok, err, 0.0) ** 2
        nonempty = n_obs > 0
        sums = np.zeros(len(n_obs))
        cnt = np.zeros(len(n_obs))
        if err.size:
            sums[nonempty] = np.add.reduceat(e2, starts[nonempty])
            cnt[nonempty] = np.add.reduceat(ok.astype(np.float64), starts[nonempty])
        with np.errstate(invalid="ignore", divide="ignore"):
            rms_all = np.where(cnt > 0, np.sqrt(sums / np.maximum(cnt, 1.0)), np.nan)
        if gated:
            still = np.fromiter((int(i) in self._lm for i in pids), dtype=bool, count=pids.size)
            ids, pos, rms = pids[still], P_l[still], rms_all[still]
        else:
            ids, pos, rms = pids, P_l, rms_all
        fin = np.all(np.isfinite(pos), axis=1)
        self.map.set_positions(ids[fin], pos[fin], t_ns, rms[fin], state=PointState.TRACKED)

    def newest_reprojection_px(self) -> float:
        """The median pixel error of the newest state's map point observations at the last update's
        estimate, before the gate (NaN without any): the divergence check of a run without tags
        (a median: the mismatches the Huber loss and the gate are there for do not move it)."""
        return self._newest[1]

    def _gate(
        self, bad: NDArray[np.bool_], n_obs: NDArray[np.intp], window: Any, counts: Counter[str]
    ) -> None:
        """Take the gated observations (``bad``, in landmark order) out of the problem; a
        landmark with half or more of its observations gated leaves the problem and the map
        (outlier), one left with fewer than two observations leaves the problem."""
        owners = np.repeat(np.arange(len(n_obs)), n_obs)
        starts = np.r_[0, np.cumsum(n_obs)[:-1]]
        pid_list = list(self._lm)
        factor = self._obs.factor
        outliers: list[int] = []
        drop: set[int] = set()
        for j in np.unique(owners[bad]).tolist():
            pid = pid_list[j]
            lm = self._lm[pid]
            lo = int(starts[j])
            mine = bad[lo:lo + len(lm.track)]
            gated = [r for r, b in zip(lm.track.rows, mine.tolist()) if b]
            seen = len(lm.track) + lm.n_gated  # every observation it had in the problem
            lm.n_gated += len(gated)
            if 2 * lm.n_gated >= seen:
                outliers.append(pid)
                self._remove_landmark(pid, window)
                continue
            counts["vo_obs_gated"] += len(gated)
            lm.track.keep((~mine).tolist())
            ids = {id(factor[r]) for r in gated}
            if len(lm.track) < 2 and not lm.conditioned:
                window.remove_factors(ids)
                self._remove_landmark(pid, window)
                counts["vo_landmarks_underconstrained"] += 1
            else:
                drop |= ids
        if outliers:
            counts["vo_landmarks_outlier"] += len(outliers)
            self.map.remove(np.asarray(outliers, dtype=np.int64), RemovalReason.OUTLIER)
        if drop:
            window.remove_factors(drop)

    def _remove_landmark(self, pid: int, window: Any) -> None:
        """Take a landmark out of the problem now: its factors (observations and its own prior)
        leave the window and its value is erased (no marginal prior involves a landmark that is
        still a variable)."""
        lm = self._lm.pop(pid)
        ids = {id(self._obs.factor[r]) for r in lm.track.rows}
        ids.add(id(lm.prior))
        window.remove_factors(ids)
        if window.values.exists(lm.key):
            window.values.erase(lm.key)

    # ---------------------------------------------------------------------- marginalizing

    def _condition(self, lms: list[_Landmark], pose_key: int, window: Any, counts: Counter[str]) -> set[int]:
        """("condition") The leaving state's observations of ``lms`` leave the problem and their
        information, linearized at the current estimate with the state held there, joins each
        landmark's own prior (a Gaussian on its position alone, replacing the previous one): the
        landmark keeps what its whole track measured while the states' prior stays sparse.

        Vectorized over the observations (:func:`~tagvio.estimator.conditioning.condition_priors`)."""
        values = window.values
        tab = self._obs
        T_w_b = values.atPose3(pose_key).matrix()
        rows: list[int] = []
        owner: list[int] = []
        for j, lm in enumerate(lms):
            r = lm.track.pop_pose(pose_key)
            while r is not None:
                rows.append(r)
                owner.append(j)
                r = lm.track.pop_pose(pose_key)
        ri = np.asarray(rows, dtype=np.intp)
        cams = np.asarray(tab.cameras, dtype=str)[tab.cam[ri]]
        T_w_c = {}
        for cam in sorted(set(cams.tolist())):
            _, ext_key, T_b_c = self._cams[cam]
            T_w_c[cam] = T_w_b @ (values.atPose3(ext_key).matrix() if ext_key is not None else T_b_c)
        info, mean = condition_priors(
            np.array([lm.prior_info for lm in lms]), np.array([lm.prior_mean for lm in lms]),
            np.array([values.atPoint3(lm.key) for lm in lms], dtype=np.float64),
            owner, cams, tab.uv[ri], T_w_c, {c: v[0] for c, v in self._cams.items()},
            self.config.vo_pixel_sigma_px, self.config.vo_huber_k, self._cond_scale,
        )
        counts["vo_obs_conditioned"] += len(rows)
        gone = {id(tab.factor[r]) for r in rows}
        grow = 1.0 + self.config.vo_condition_refresh
        replace = window.replace  # the new prior takes the old one's slot
        trace = np.trace(info, axis1=1, axis2=2)
        for j, lm in enumerate(lms):
            lm.conditioned = True
            lm.prior_info, lm.prior_mean = info[j], mean[j]
            if not lm.track.rows:  # it leaves now (the caller): no prior to add and take out again
                gone.add(id(lm.prior))
                continue
            # the graph's prior is replaced once the information grew by vo_condition_refresh
            # since it was made, and while few observations are left beside it (docs/vo.md)
            if trace[j] <= grow * lm.graph_trace and len(set(lm.track.poses)) > 2:
                counts["vo_priors_deferred"] += 1
                continue
            noise = gtsam.noiseModel.Gaussian.Information(info[j])
            prior = gtsam.PriorFactorPoint3(lm.key, mean[j], noise)
            lm.graph_trace = float(trace[j])
            if replace(lm.prior, prior) is None:  # (not in the window: enters anew)
                window.add(prior, self.name, keys=frozenset((lm.key,)))
            lm.prior = prior
        return gone  # the factors to take out of the window (the caller does, once for all)

    def before_marginalize(self, pose_key: int, window: Any, counts: Counter[str]) -> list[int]:
        """Apply the marginalization policy for the leaving state ``pose_key``; returns landmark
        keys to eliminate with it (``marginalize`` policy) — their factors go into the prior."""
        t_leave = self._alive.pop(pose_key, None)
        # the oldest state of the window leaves, or a newer one (a non-keyframe, keyframe policy)
        oldest = t_leave is None or all(t > t_leave for t in self._alive.values())
        self._forget_pending(pose_key)
        factor = self._obs.factor
        extra: list[int] = []
        drop: set[int] = set()
        to_condition: list[int] = []
        policy = self.config.vo_marginalization
        for pid in list(self._lm):
            lm = self._lm[pid]
            tr = lm.track
            if pose_key not in tr.poses:
                continue
            if policy == "marginalize" and oldest and tr.poses[0] == pose_key:
                extra.append(lm.key)
                del self._lm[pid]
                counts["vo_landmarks_marginalized"] += 1
                continue
            if policy == "condition":
                to_condition.append(pid)
                continue
            # "marginalize" and a non-keyframe leaving: its observations are dropped, so that only
            # keyframes bring landmarks into the prior (docs/vo.md)
            r = tr.pop_pose(pose_key)
            while r is not None:
                drop.add(id(factor[r]))
                counts["vo_obs_dropped"] += 1
                r = tr.pop_pose(pose_key)
            if len(tr) < 2:
                window.remove_factors(drop)
                drop = set()
                self._remove_landmark(pid, window)
                counts["vo_landmarks_left_window"] += 1
                # its remaining observation may start the point again with later ones
                tr.keep([p in self._alive for p in tr.poses])
                if tr.rows:
                    for r in tr.rows:
                        factor[r] = None
                    self._pending[pid] = tr
        if to_condition:
            drop |= self._condition([self._lm[pid] for pid in to_condition], pose_key, window, counts)
            for pid in to_condition:
                lm = self._lm[pid]
                if not lm.track.rows:  # its information is its own: nothing to marginalize
                    del self._lm[pid]
                    window.values.erase(lm.key)
                    counts["vo_landmarks_left_window"] += 1
        if drop:
            window.remove_factors(drop)
        if t_leave is not None and oldest:
            # the oldest state left: points not observed since have no observation in the window
            # (a newer state leaving first, a non-keyframe, leaves older observations behind)
            gone = self.map.remove_older_than(t_leave + 1)
            counts["vo_map_points_left_window"] += int(gone.size)
            for pid in gone.tolist():
                self._pending.pop(int(pid), None)
                if int(pid) in self._lm and policy == "condition":
                    self._remove_landmark(int(pid), window)
        return extra
