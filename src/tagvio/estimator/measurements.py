"""Measurement models: turn the measurements of one frame into factors on its state.

A :class:`MeasurementModel` is the extension point of the estimator: tag corners now
(:class:`TagMeasurementModel`), map point observations later (the visual odometry work adds a
model with the same protocol). Each model receives the frame, the key of the frame's pose, the
current guess of ``T_w_b`` and the static parameter registry, and returns its factors (with the
data needed to evaluate reprojection errors afterwards) and skip counts.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import gtsam
import numpy as np
from numpy.typing import NDArray

from tagvio.errors import EstimatorError
from tagvio.estimator.config import EstimatorConfig
from tagvio.estimator.corner_builtin import make_corner_factors
from tagvio.estimator.factor_seam import MeasurementFactors
from tagvio.estimator.keys import V, state_index
from tagvio.estimator.pnp import check_corners, pnp_tag_candidates, reprojection_rms_px
from tagvio.estimator.sightings import usable_sightings
from tagvio.estimator.statics import StaticRegistry
from tagvio.estimator.tag_factor import TagCornerFactorData, TimeOffsetTerm, make_tag_corner_factor
from tagvio.estimator.tag_hypotheses import (
    DECIDE_MIN_SIGHTINGS,
    Hypothesis,
    choose_jointly,
    decided,
    tag_hypotheses,
)
from tagvio.estimator.types import FrameMeasurements
from tagvio.estimator.window import Window
from tagvio.io.tagmap import tag_corners

__all__ = ["BuiltFactor", "MeasurementModel", "ModelHooks", "PendingTags", "TagMeasurementModel"]

FloatArray = NDArray[np.float64]

FORCE_MIN_SIGHTINGS = 2  # earlier sightings a pending tag needs to be created where a frame is stuck


@dataclass(frozen=True)
class BuiltFactor:
    """A factor and, for reprojection factors, the data to recompute its pixel residuals;
    ``values``: new variables the factor needs (inserted into the window before it); ``keys``:
    the factor's key set when the model knows it (else read from the factor)."""

    factor: gtsam.NonlinearFactor
    tag_data: TagCornerFactorData | None = None
    values: gtsam.Values | None = None
    keys: frozenset[int] | None = None
    #: a late sighting: the factor is on an earlier state (at ``late_t_ns``), made when its tag was
    #: added; it joins the window where that state still is, else only the full batch's history
    late_t_ns: int | None = None
    #: the measurement's factors through the window's seam (:mod:`tagvio.estimator.factor_seam`),
    #: where the model built several or owns variables; ``factor`` is then its first
    measurement: MeasurementFactors | None = None


class MeasurementModel(Protocol):
    """Builds the factors of one measurement type for one frame, and takes part in the window's
    life through hooks (:class:`ModelHooks` gives every hook a no-op default)."""

    name: str

    def build(
        self,
        frame: FrameMeasurements,
        pose_key: int,
        T_w_b: FloatArray,
        statics: StaticRegistry,
        counts: Counter[str],
    ) -> list[BuiltFactor]:
        """Factors on ``pose_key`` (and static parameters) from ``frame``; skips go to ``counts``."""
        ...

    def after_update(self, window: Window, t_ns: int, statics: StaticRegistry, counts: Counter[str]) -> None:
        """After the window's optimization of the frame at ``t_ns`` (gates, write-backs)."""
        ...

    def before_marginalize(self, pose_key: int, window: Window, counts: Counter[str]) -> list[int]:
        """The state of ``pose_key`` leaves the window: keys the model eliminates with it."""
        ...

    def pending_pose_keys(self) -> set[int]:
        """Pose keys of states the model still needs in the window (without IMU: held)."""
        ...

    def seed_points(self, ids: NDArray[np.int64], p_w: FloatArray, t_ns: int) -> int:
        """Map point positions ``p_w`` (N, 3) of ``ids`` found by the start; returns how many took them."""
        ...

    def reset(self) -> None:
        """A re-initialization: forget the variables and the state of the run segment."""
        ...

    def drop_state(self, pose_key: int) -> None:
        """The state of ``pose_key`` got no factor and is erased (no IMU): forget the frame (its
        state number is reused by the next frame)."""
        ...

    def newest_reprojection_px(self) -> float:
        """The median pixel error of the newest state's observations (NaN: none), for the
        divergence test."""
        ...


class ModelHooks:
    """No-op defaults of :class:`MeasurementModel`'s hooks (a model overrides those it needs)."""

    def after_update(self, window: Window, t_ns: int, statics: StaticRegistry, counts: Counter[str]) -> None:
        return None

    def before_marginalize(self, pose_key: int, window: Window, counts: Counter[str]) -> list[int]:
        return []

    def pending_pose_keys(self) -> set[int]:
        return set()

    def seed_points(self, ids: NDArray[np.int64], p_w: FloatArray, t_ns: int) -> int:
        return 0

    def reset(self) -> None:
        return None

    def drop_state(self, pose_key: int) -> None:
        return None

    def newest_reprojection_px(self) -> float:
        return float("nan")


class PendingTags:
    """Initialization of tags estimated online, robust to the planar pose ambiguity.

    Each sighting of an unknown tag adds both IPPE solutions (as ``T_w_t`` through the current
    camera pose) to its candidates. The tag is created once the camera centres of its sightings,
    seen from the tag, span ``min_parallax_deg`` (or after ``max_sightings``): the candidate with
    the smallest reprojection RMS over all its sightings, if below ``max_rms_px``; earlier where
    its sightings already decide between the two IPPE branches
    (:func:`~tagvio.estimator.tag_hypotheses.decided`). Until then its
    detections are skipped (counted as ``tag_sightings_pending_init``), but kept: once the tag is
    created, :meth:`take_sightings` returns the earlier sightings' payloads, so that their corners
    constrain the states they were seen from (a start-up that sees only a small known tag and
    larger unknown ones is otherwise fitted to the known tag alone).
    """

    def __init__(self, max_rms_px: float, min_parallax_deg: float = 5.0, max_sightings: int = 30,
                 sigma_px: float = 1.0) -> None:
        self.max_rms_px = max_rms_px
        self.sigma_px = sigma_px
        self.min_parallax_rad = np.radians(min_parallax_deg)
        self.max_sightings = max_sightings
        self._obs: dict[tuple[str, int], list[tuple[Any, FloatArray, FloatArray]]] = {}
        self._cand: dict[tuple[str, int], list[FloatArray]] = {}
        self._payload: dict[tuple[str, int], list[Any]] = {}
        self._released: dict[tuple[str, int], list[Any]] = {}

    def sighted_from(self) -> set[Any]:
        """The pose keys (``payload[1]``) of the sightings of tags still pending."""
        return {x[1] for pay in self._payload.values() for x in pay if x is not None}

    def take_sightings(self, key: tuple[str, int]) -> list[Any]:
        """The payloads of the sightings before the one that created tag ``key`` (once)."""
        return self._released.pop(key, [])

    def release(self, key: tuple[str, int]) -> None:
        """Tag ``key`` was created elsewhere (the retroactive start): its sightings so far are
        released for :meth:`take_sightings` (all of them) and it is pending no more."""
        pay = self._payload.pop(key, None)
        self._obs.pop(key, None)
        self._cand.pop(key, None)
        if pay:
            self._released[key] = [x for x in pay if x is not None]

    def force(self, frame: list[tuple[tuple[str, int], Any, str, FloatArray]], pose_key: int,
              sizes: dict[tuple[str, int], float]) -> dict[tuple[str, int], FloatArray]:
        """Create now the pending tags seen in ``frame`` ((tag, camera model, camera name,
        corners) of the frame of state ``pose_key``, which has nothing else to go by) that have
        ``FORCE_MIN_SIGHTINGS`` sightings from earlier states: both poses of each and the joint
        choice (:mod:`tagvio.estimator.tag_hypotheses`). Their earlier sightings are released
        for :meth:`take_sightings`; the frame's own (through a predicted pose) are dropped."""
        hyps: dict[tuple[str, int], list[Hypothesis]] = {}
        for key in {k for k, _, _, _ in frame}:
            obs, pay = self._obs.get(key, []), self._payload.get(key, [])
            earlier = [o for o, x in zip(obs, pay) if x is None or x[1] != pose_key]
            if len(earlier) >= FORCE_MIN_SIGHTINGS:
                hyps[key] = tag_hypotheses(earlier, sizes[key], self.max_rms_px)
        chosen = choose_jointly(hyps, frame, sizes, self.max_rms_px)
        out: dict[tuple[str, int], FloatArray] = {}
        for tk, T in chosen.items():
            pay = self._payload.pop(tk, [])
            self._released[tk] = [x for x in pay if x is not None and x[1] != pose_key]
            self._obs.pop(tk, None)
            self._cand.pop(tk, None)
            out[tk] = T
        return out

    def observe(
        self, key: tuple[str, int], camera: Any, corners: FloatArray, size: float, T_w_c: FloatArray,
        payload: Any = None,
    ) -> FloatArray | None:
        cands = [T_w_c @ T for T in pnp_tag_candidates(camera, corners, size)]
        cands = [
            T
            for T in cands
            if reprojection_rms_px(camera, np.linalg.inv(T_w_c) @ T, tag_corners(size), corners)
            <= self.max_rms_px
        ]
        obs = self._obs.setdefault(key, [])
        obs.append((camera, corners, T_w_c))
        pay = self._payload.setdefault(key, [])
        pay.append(payload)
        self._cand.setdefault(key, []).extend(cands)
        if len(obs) > self.max_sightings:  # bounded memory for tags that never initialize
            del obs[0], pay[0]
            self._cand[key] = self._cand[key][-2 * self.max_sightings :]
        if not self._cand[key]:
            return None
        centre = np.mean([T[:3, 3] for T in self._cand[key]], axis=0)
        rays = np.stack([o[2][:3, 3] - centre for o in obs])
        rays /= np.linalg.norm(rays, axis=1, keepdims=True)
        spread = float(np.arccos(np.clip(np.min(rays @ rays[0]), -1.0, 1.0)))
        if spread < self.min_parallax_rad and len(obs) < self.max_sightings:
            if len(obs) < DECIDE_MIN_SIGHTINGS or (len(obs) > 10 and len(obs) % 5):
                return None
            hyps = tag_hypotheses(obs, size, self.max_rms_px)
            if not hyps or not decided(hyps, self.sigma_px):
                return None
        P = tag_corners(size)
        best, best_rms = None, np.inf
        for T in self._cand[key]:
            rms = float(
                np.sqrt(
                    np.mean(
                        [reprojection_rms_px(cam, np.linalg.inv(Twc) @ T, P, c) ** 2 for cam, c, Twc in obs]
                    )
                )
            )
            if rms < best_rms:
                best, best_rms = T, rms
        if best is None or best_rms > self.max_rms_px:
            # inconsistent sightings: start over from the newest one
            self._obs[key] = obs[-1:]
            self._payload[key] = pay[-1:]
            self._cand[key] = cands
            return None
        self._released[key] = [x for x in pay[:-1] if x is not None]
        del self._obs[key], self._cand[key], self._payload[key]
        return best


class TagMeasurementModel(ModelHooks):
    """Tag corner reprojection: one factor per (frame, camera) with all its valid corners.

    Skipped with a count: detections of cameras without calibration (``skipped_uncalibrated_camera``),
    with NaN corners (``skipped_nan_corners``), degenerate ones (``skipped_degenerate``), tags not in
    the map when unknown tags are not estimated or their size is unknown (``skipped_unknown_tag``),
    and sightings of unknown tags before their initialization (``tag_sightings_pending_init``,
    see :class:`PendingTags`).

    With ``estimate_time_offset`` every factor also takes the shared time offset ``t_d`` and the
    state's velocity ``V(i)``; ``body_rate(t_ns, pose_key)`` gives the bias-corrected gyroscope
    rate (3,) at the frame (the estimator's IMU buffer).
    """

    name = "tags"

    def __init__(
        self, config: EstimatorConfig, body_rate: Callable[[int, int], FloatArray] | None = None,
        use_imu: bool = False,
    ) -> None:
        self.config = config
        self.body_rate = body_rate
        self.use_imu = use_imu  # the state's pose is then the IMU's prediction, not a guess
        self._pending = PendingTags(config.init_max_reproj_px, sigma_px=config.pixel_sigma_px)

    def reset(self) -> None:
        self._pending = PendingTags(self.config.init_max_reproj_px, sigma_px=self.config.pixel_sigma_px)

    def pending_pose_keys(self) -> set[int]:
        """Pose keys of states that saw a tag not created yet (their sightings wait for it)."""
        return {int(k) for k in self._pending.sighted_from()}

    def _start_prior_tag(self, key: tuple[str, int], camera: Any, corners: FloatArray, T_w_c: FloatArray,
                         statics: StaticRegistry, counts: Counter[str]) -> None:
        """A map tag with a prior seen first where its given pose does not explain its corners
        (beyond ``init_max_reproj_px``) starts from this sighting instead (the IPPE solution
        closest in rotation to the given pose, if one fits); its prior stays on the given pose."""
        T0 = statics.tag_pose(key)
        size = statics.tag_size(key)
        if T0 is None or size is None:
            return
        P = tag_corners(size)
        lim = self.config.init_max_reproj_px
        if reprojection_rms_px(camera, np.linalg.inv(T_w_c) @ T0, P, corners) <= lim:
            return
        best, best_ang = None, np.inf
        for T_c_t in pnp_tag_candidates(camera, corners, size):
            if reprojection_rms_px(camera, T_c_t, P, corners) > lim:
                continue
            T = T_w_c @ T_c_t
            ang = float(np.arccos(np.clip((np.trace(T0[:3, :3].T @ T[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)))
            if ang < best_ang:
                best, best_ang = T, ang
        if best is not None:
            statics.start_prior_tag_at(key, best)
            counts["prior_tags_started_from_data"] += 1

    def build(
        self,
        frame: FrameMeasurements,
        pose_key: int,
        T_w_b: FloatArray,
        statics: StaticRegistry,
        counts: Counter[str],
    ) -> list[BuiltFactor]:
        guessed = self.config.estimate_unknown_tags and frame.odometry is None and not self.use_imu
        if not guessed or self._sees_known(frame, statics):
            return self._build(frame, pose_key, T_w_b, statics, counts, observe=True)
        # no tag of known pose in view (and no odometry, no IMU): the pose is a guess, its sightings of
        # pending tags are not kept; those with earlier sightings are created now (both poses of
        # each, chosen jointly: :mod:`tagvio.estimator.tag_hypotheses`) where they exist
        stuck = self._pending_sightings(frame, statics)
        sizes = {k: float(statics.tag_size(k) or 0.0) for k, _, _, _ in stuck}
        out: list[BuiltFactor] = []
        for key, T_w_t in sorted(self._pending.force(stuck, pose_key, sizes).items()):
            slot = statics.add_tag(key, sizes[key], T_w_t)
            counts["tags_added"] += 1
            counts["tags_created_stuck"] += 1
            out.extend(self._late_factors(key, slot, statics, counts))
        return out + self._build(frame, pose_key, T_w_b, statics, counts, observe=False)

    def _sees_known(self, frame: FrameMeasurements, statics: StaticRegistry) -> bool:
        """Whether a calibrated camera of the frame sees a usable tag of known (or estimated) pose."""
        return any(statics.tag(key) is not None
                   for _, _, key, _ in usable_sightings(frame, statics, self.config.min_tag_side_px))

    def _pending_sightings(self, frame: FrameMeasurements,
                           statics: StaticRegistry) -> list[tuple[tuple[str, int], Any, str, FloatArray]]:
        """The frame's usable sightings of unknown tags of known size (tag, camera model, camera
        name, corners)."""
        usable = usable_sightings(frame, statics, self.config.min_tag_side_px)
        return [(key, cal.camera, cam_name, corners) for cam_name, cal, key, corners in usable
                if statics.tag(key) is None and statics.tag_size(key) is not None]

    def _build(self, frame: FrameMeasurements, pose_key: int, T_w_b: FloatArray, statics: StaticRegistry,
               counts: Counter[str], observe: bool) -> list[BuiltFactor]:
        """The frame's corner factors; ``observe``: sightings of unknown tags are recorded (and
        create them, :class:`PendingTags`), else only counted."""
        cfg = self.config
        out: list[BuiltFactor] = []
        td_term: TimeOffsetTerm | None = None
        td = statics.time_offset() if frame.tags else None
        if td is not None:
            if self.body_rate is None:
                raise EstimatorError("estimate_time_offset: the tag model has no IMU rate (body_rate)")
            rate = np.asarray(self.body_rate(frame.t_ns, pose_key), dtype=np.float64).reshape(3)
            td_term = TimeOffsetTerm(td[0], V(state_index(pose_key)), rate)
        for cam_name in sorted(frame.tags):
            msg = frame.tags[cam_name]
            cal = statics.camera(cam_name)
            if cal is None:
                held = not statics.extrinsic_known(cam_name)  # extrinsics_unknown, not found yet
                skip = "detections_held_extrinsics_unknown" if held else "skipped_uncalibrated_camera"
                counts[skip] += len(msg.detections)
                continue
            ext_key, T_b_c = statics.extrinsic(cam_name)
            uv: list[FloatArray] = []
            P: list[FloatArray] = []
            slot_idx: list[int] = []
            tag_T: list[FloatArray | None] = []
            tag_k: list[int | None] = []
            seen: dict[tuple[str, int], int] = {}
            for det in msg.detections:
                corners = np.asarray(det.corners, dtype=np.float64)
                why = check_corners(corners, cfg.min_tag_side_px)
                if why is not None:
                    counts[f"skipped_{why}"] += 1
                    continue
                key = (det.family, int(det.tag_id))
                if key in seen:
                    counts["skipped_duplicate_tag"] += 1
                    continue
                if statics.prior_tag_pending(key):  # first sighting of a map tag with a prior
                    self._start_prior_tag(key, cal.camera, corners, T_w_b @ T_b_c, statics, counts)
                slot = statics.tag(key, create=True)
                if slot is None:
                    size = statics.tag_size(key)
                    if not cfg.estimate_unknown_tags or size is None:
                        counts["skipped_unknown_tag"] += 1
                        continue
                    if not observe:
                        counts["tag_sightings_pending_init"] += 1
                        continue
                    late = (frame.t_ns, pose_key, cam_name, corners) if td_term is None else None
                    T_w_t = self._pending.observe(key, cal.camera, corners, size, T_w_b @ T_b_c, late)
                    if T_w_t is None:
                        counts["tag_sightings_pending_init"] += 1
                        continue
                    slot = statics.add_tag(key, size, T_w_t)
                    counts["tags_added"] += 1
                    out.extend(self._late_factors(key, slot, statics, counts))
                m = len(tag_T)
                seen[key] = m
                tag_T.append(slot.T_w_t if slot.key is None else None)  # a variable: its key
                tag_k.append(slot.key)
                uv.append(corners)
                P.append(tag_corners(slot.size))
                slot_idx.extend([m] * 4)
            if not uv:
                continue
            data = TagCornerFactorData(
                camera=cal.camera,
                uv=np.concatenate(uv),
                P_t=np.concatenate(P),
                tag_slot=np.asarray(slot_idx, dtype=np.int64),
                tag_T_w_t=tuple(tag_T),
                tag_keys=tuple(tag_k),
                T_b_c=T_b_c,
                extrinsic_key=ext_key,
                pose_key=pose_key,
                time_offset=td_term,
                intrinsics_key=statics.intrinsics(cam_name),
            )
            counts["corners"] += data.n_corners
            counts["tag_observations"] += len(tag_T)
            mf = make_corner_factors(data, cfg.pixel_sigma_px, cfg.huber_k, cfg.corner_factors)
            counts[f"corner_factors_{mf.backend}"] += 1
            out.append(BuiltFactor(mf.factor, data, measurement=mf))
        return out

    def adopt(self, key: tuple[str, int], statics: StaticRegistry, counts: Counter[str]) -> list[BuiltFactor]:
        """Tag ``key`` was created outside this model (:mod:`tagvio.estimator.prestart`): the
        corner factors of its sightings that waited for it, each on the state it was seen from."""
        slot = statics.tag(key)
        if slot is None:
            return []
        self._pending.release(key)
        return self._late_factors(key, slot, statics, counts)

    def _late_factors(self, key: tuple[str, int], slot: Any, statics: StaticRegistry,
                      counts: Counter[str]) -> list[BuiltFactor]:
        """Corner factors of the sightings of tag ``key`` before it was created, each on the state
        it was seen from (see :class:`PendingTags`; the estimator keeps those whose state exists)."""
        out: list[BuiltFactor] = []
        for t_ns, pose_key, cam_name, corners in self._pending.take_sightings(key):
            cal = statics.camera(cam_name)
            if cal is None:
                continue
            ext_key, T_b_c = statics.extrinsic(cam_name)
            data = TagCornerFactorData(
                camera=cal.camera, uv=np.asarray(corners, dtype=np.float64), P_t=tag_corners(slot.size),
                tag_slot=np.zeros(4, dtype=np.int64),
                tag_T_w_t=(slot.T_w_t if slot.key is None else None,), tag_keys=(slot.key,),
                T_b_c=T_b_c, extrinsic_key=ext_key, pose_key=pose_key, time_offset=None,
                intrinsics_key=statics.intrinsics(cam_name),
            )
            factor = make_tag_corner_factor(data, self.config.pixel_sigma_px, self.config.huber_k)
            out.append(BuiltFactor(factor, data, late_t_ns=int(t_ns)))
            counts["tag_sightings_late"] += 1
        return out
