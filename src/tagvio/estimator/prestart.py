"""Retroactive start: states for the frames that arrived before the estimator could initialize.

A run whose anchor (a tag of known pose; without a tag map, the first usable tag) comes into view
late would otherwise lose every frame before it, although those frames see tags that get
estimated later. :class:`Prestart` keeps them (a bounded buffer: ``prestart_buffer_s`` seconds
before the newest frame; older ones leave it, counted as ``prestart_frames_beyond_bound``) and,
once the estimator has its first state (the anchor), solves them:

1. **Poses, walking the buffer backward from the anchor** (then forward and backward again while
   that finds more): each frame's body pose by PnP against the tags of known pose, the tags the
   estimator has, and the tags placed so far (:func:`~tagvio.estimator.init.pose_from_known_tags`,
   with its fallback to the mutually consistent tags).
2. **New tags from those poses**: each unknown tag seen from a solved frame (its size known) is
   placed as :class:`~tagvio.estimator.measurements.PendingTags` places tags online (both IPPE
   solutions of every sighting, created once the sightings span enough parallax or are many,
   the candidate that fits them all); the anchor frame's unknown tags first.
3. **Joint refinement in the estimator's window**: the placed tags become the estimator's tag
   variables; the buffered states enter the window with their corner factors (the MHE's factor,
   Huber loss), the process model between consecutive states and to the anchor (the IMU factor
   with an IMU, else the random-walk motion model), and the window is optimized with them.
4. **Hand-over**: the buffered states are then marginalized out of the window at once: what they
   knew about the tags, the extrinsics and the anchor stays as the marginalization prior (the
   tags' uncertainty included), so the moving horizon estimator continues consistently. The
   states are final: returned (time order, all older than the anchor) to be written before it.

With ``keep_history`` (the full batch) the buffered states, their values and factors join the
history, so that ``--full-batch`` solves them with the rest. Frames whose pose no tag gives stay
without a state (``prestart_frames_unsolved``). Counts: ``prestart_frames_buffered``,
``prestart_states``, ``prestart_tags_placed``, ``prestart_sightings_unplaced``.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections import Counter, deque
from collections.abc import Iterable
from typing import TYPE_CHECKING, Any, Protocol

import gtsam
import numpy as np
from numpy.typing import NDArray

from tagvio.estimator.imu import ImuBuffer, make_imu_factor
from tagvio.estimator.init import pose_from_known_tags
from tagvio.estimator.keys import GRAVITY, B, V, X
from tagvio.estimator.measurements import TagMeasurementModel
from tagvio.estimator.odometry import OdometryLinks
from tagvio.estimator.pnp import check_corners
from tagvio.estimator.prestart_tags import KnownTags, TagPlacement
from tagvio.estimator.settling import MAX_WINDOW
from tagvio.estimator.statics import StaticRegistry
from tagvio.estimator.tag_factor import TagCornerFactorData, make_tag_corner_factor
from tagvio.estimator.types import FrameMeasurements, State, TagKey
from tagvio.io.records import ImuSample
from tagvio.io.tagmap import tag_corners

if TYPE_CHECKING:
    from tagvio.estimator.config import EstimatorConfig
    from tagvio.estimator.horizon import History, Horizon, StateLayout
    from tagvio.estimator.measurements import MeasurementModel
    from tagvio.estimator.window import Window

__all__ = ["Prestart", "PrestartHost"]

FloatArray = NDArray[np.float64]

MAX_PASSES = 12  # walks over the buffer, backward from the anchor, then forward, backward, ...


class PrestartHost(Protocol):
    """What the retroactive start reads and extends of the estimator it serves
    (:class:`~tagvio.estimator.mhe.MovingHorizonEstimator`)."""

    config: EstimatorConfig
    statics: StaticRegistry
    models: list[MeasurementModel]
    imu: ImuBuffer
    use_imu: bool
    g_mag: float
    estimate_gravity: bool
    history: History
    layout: StateLayout

    @property
    def horizon(self) -> Horizon: ...

    @property
    def window(self) -> Window: ...

    @property
    def keep_history(self) -> bool: ...

    @property
    def imu_params(self) -> gtsam.PreintegrationCombinedParams | None: ...


class Prestart:
    """The frames before the estimator's first state, kept (:meth:`keep`), and their states once it
    has one (:meth:`anchored`, then :meth:`step` at every update until they are solved).
    ``buffer_s``: how far back from the newest frame they are kept (0: off)."""

    def __init__(self, buffer_s: float) -> None:
        self.buffer_ns = round(float(buffer_s) * 1e9)
        self._frames: deque[FrameMeasurements] = deque()
        self._anchor: tuple[int, int] | None = None  # the first state's (index, t_ns) until solved
        self._anchor_frame: FrameMeasurements | None = None
        # frames the joint start could not solve because a camera of theirs had no extrinsics
        # yet: solved once it has (their time holds the output back, see :attr:`floor_ns`)
        self._late: list[FrameMeasurements] = []
        # the IMU samples of the buffered stretch, kept at the start (the estimator's buffer drops
        # samples older than its window's first state)
        self._imu = ImuBuffer()

    @property
    def floor_ns(self) -> int | None:
        """States from this time on wait before they are output (frames older than them wait for
        a camera's extrinsics), or None."""
        return self._late[0].t_ns if self._late else None

    def __len__(self) -> int:
        return len(self._frames)

    @property
    def waiting(self) -> bool:
        """Whether buffered frames wait for their solution (the estimator has started)."""
        return self._anchor is not None

    def clear(self, counts: Counter[str] | None = None) -> None:
        """Forget the buffer (a re-initialization while frames waited: counted as unsolved)."""
        if counts is not None:
            counts["prestart_frames_unsolved"] += len(self._late) + (len(self._frames) if self._anchor else 0)
        self._late = []
        self._imu = ImuBuffer()
        self._frames.clear()
        self._anchor = None
        self._anchor_frame = None

    def keep(self, frame: FrameMeasurements, counts: Counter[str]) -> None:
        """Keep a frame that got no state while the estimator waits to start (its tags only)."""
        if self.buffer_ns <= 0 or frame.n_tag_detections == 0:
            return
        self._frames.append(dataclasses.replace(frame, points={}))
        counts["prestart_frames_buffered"] += 1
        while self._frames and frame.t_ns - self._frames[0].t_ns > self.buffer_ns:
            self._frames.popleft()
            counts["prestart_frames_beyond_bound"] += 1

    def anchored(self, est: PrestartHost, frame: FrameMeasurements,
                 counts: Counter[str]) -> list[State]:
        """The estimator's first state was made at ``frame``: the buffered frames are solved now,
        or, where a camera they need has no extrinsics yet (``extrinsics_unknown``), once it has
        (:meth:`step`)."""
        while self._frames and self._frames[-1].t_ns >= frame.t_ns:
            self._frames.pop()
        if not self._frames or not est.horizon.slots:
            self._frames.clear()
            return []
        self._anchor = est.horizon.slots[-1]
        self._anchor_frame = frame
        self._imu = ImuBuffer()
        if est.use_imu:
            t, g, a = est.imu.window(self._frames[0].t_ns - 1_000_000_000, frame.t_ns)
            for k in range(t.shape[0]):
                self._imu.add(ImuSample(int(t[k]), g[k], a[k]))
        return self.step(est, counts)

    def holds(self, i: int) -> bool:
        """Whether state ``i`` must stay in the window: the first state while frames wait (with an
        IMU they wait ``init_settle_s``, as the window's first states do, for biases and gravity)."""
        return self._anchor is not None and i == self._anchor[0]

    def step(self, est: PrestartHost, counts: Counter[str], force: bool = False) -> list[State]:
        """The buffered frames' states once their cameras are calibrated, or now (``force``; also
        when the window reaches its bound, the first state must leave it); else []. Frames the
        first solution could not use for a camera without extrinsics are solved once it has them
        (or ``buffer_s`` later, or at ``force``), without the first state then."""
        out = self._step_late(est, counts, force)
        if self._anchor is None:
            return out
        h = est.horizon
        settled = not est.use_imu or (h.slots[-1][1] - self._anchor[1]) * 1e-9 >= est.config.init_settle_s
        ready = settled and self._cameras_ready(est, self._frames)
        if not (ready or force or len(est.horizon.slots) >= MAX_WINDOW - 1):
            return out
        if not h.slots or h.slots[0] != self._anchor:  # the first state left: nothing to join
            self.clear(counts)
            return out
        anchor, frame = self._anchor, self._anchor_frame
        assert frame is not None
        frames = list(self._frames)
        self._frames.clear()
        self._anchor = None
        self._anchor_frame = None
        states, unsolved = self._solve(est, anchor, frame, frames, counts)
        pending = set(est.statics.extrinsics_pending)
        self._late = [] if force else [f for f in unsolved
                                       if pending & {c for c, m in f.tags.items() if m.detections}]
        counts["prestart_frames_unsolved"] += len(unsolved) - len(self._late)
        if not self._late:
            self._imu = ImuBuffer()
        return out + states

    @staticmethod
    def _cameras_ready(est: PrestartHost, frames: Iterable[FrameMeasurements]) -> bool:
        """Whether every camera with detections in ``frames`` has its extrinsics, settled: those
        found from the data (``extrinsics_unknown``) ``extrinsic_settle_s`` after their first
        estimate (a state marginalized with a first guess keeps its error)."""
        cams = {c for f in frames for c, m in f.tags.items() if m.detections}
        if cams & set(est.statics.extrinsics_pending):
            return False
        unknown = set(est.config.extrinsics_unknown)
        keys = est.statics.extrinsic_keys
        t_new = est.horizon.slots[-1][1] if est.horizon.slots else 0
        for c in cams & unknown:
            born = est.horizon.settling.birth_ns.get(keys[c]) if c in keys else None
            if born is not None and (t_new - born) * 1e-9 < est.config.extrinsic_settle_s:
                return False
        return True

    def _step_late(self, est: PrestartHost, counts: Counter[str], force: bool) -> list[State]:
        if not self._late or not est.horizon.slots:
            return []
        if not (self._cameras_ready(est, self._late) or force
                or est.horizon.slots[-1][1] - self._late[0].t_ns > self.buffer_ns):
            return []
        frames, self._late = self._late, []
        states, unsolved = self._solve(est, None, None, frames, counts)
        counts["prestart_frames_unsolved"] += len(unsolved)
        counts["prestart_late_states"] += len(states)
        self._imu = ImuBuffer()
        return states

    def _solve(self, est: PrestartHost, anchor: tuple[int, int] | None,
               anchor_frame: FrameMeasurements | None, frames: list[FrameMeasurements],
               counts: Counter[str]) -> tuple[list[State], list[FrameMeasurements]]:
        """The buffered frames' states, solved jointly with the window and marginalized out of it
        (module docstring), in time order, and the frames left unsolved. ``anchor``: the first
        state (the newest buffered state's process model joins it), None for frames solved later."""
        cfg = est.config
        st = est.statics
        values = est.window.values
        place = TagPlacement(cfg.init_max_reproj_px)
        placed = place.placed
        known: Any = KnownTags(st, values, placed)  # what pose_from_known_tags reads of a registry
        if anchor is not None and anchor_frame is not None:
            T_anchor = np.asarray(values.atPose3(X(anchor[0])).matrix())
            self._observe_unknown(anchor_frame, T_anchor, st, known, place, cfg.estimate_unknown_tags)
        poses: dict[int, FloatArray] = {}
        for p in range(MAX_PASSES):
            order = range(len(frames) - 1, -1, -1) if p % 2 == 0 else range(len(frames))
            found = 0
            for k in order:
                if k in poses:
                    continue
                fix, _ = pose_from_known_tags(frames[k], known, cfg.min_tag_side_px, cfg.init_max_reproj_px)
                if fix is None:
                    continue
                poses[k] = np.asarray(fix.T_a_b)
                found += 1
                self._observe_unknown(frames[k], poses[k], st, known, place, cfg.estimate_unknown_tags)
            if found == 0 and place.force() == 0 and p > 0:
                break
        unsolved = [f for k, f in enumerate(frames) if k not in poses]
        if not poses:
            return [], unsolved
        for key, (size, T_w_t) in sorted(placed.items()):
            st.add_tag(key, size, T_w_t)
            counts["prestart_tags_placed"] += 1
            counts["tags_added"] += 1  # estimated tags of the run, as those the estimator adds
        est.horizon.insert_pending_statics(est.statics)
        for model in est.models:  # the window's sightings that waited for a tag placed here
            if isinstance(model, TagMeasurementModel):
                for key in sorted(placed):
                    for bf in model.adopt(key, st, counts):
                        est.horizon.add_late(bf, model.name, counts)
        solved = sorted(poses)
        slots: list[tuple[int, int]] = []
        for k in solved:
            i = est.horizon.next_index
            est.horizon.next_index += 1
            slots.append((i, frames[k].t_ns))
        self._insert_states(est, [poses[k] for k in solved], slots, anchor, counts)
        chain = [frames[k] for k in solved]
        if anchor is not None and anchor_frame is not None:  # the odometry between them too
            self._add_odometry(est, [*chain, anchor_frame], [*slots, anchor], counts)
        else:
            self._add_odometry(est, chain, slots, counts)
        for (i, _), k in zip(slots, solved):
            self._add_corners(est, frames[k], X(i), counts)
        est.window.optimize(2 * cfg.max_iterations)
        st.refresh(est.window.values)
        states = [self._state(est, s, slots) for s in slots]
        if est.keep_history:
            est.history.save_states(est.horizon.values, slots, est.layout)
            est.history.slots[:] = sorted([*est.history.slots, *slots], key=lambda s: s[1])
        keys = [k for i, _ in slots for k in ([X(i), V(i), B(i)] if est.use_imu else [X(i)])]
        removed = est.window.marginalize(keys)
        by_key = {X(i): s for (i, _), s in zip(slots, states)}
        for r in removed:
            if r.tag_data is not None and r.tag_data.pose_key in by_key:
                s = by_key[r.tag_data.pose_key]
                est.horizon.account(r, s.T_w_b, s.v_w_b)
        counts["prestart_states"] += len(states)
        counts["states"] += len(states)
        return states, unsolved

    # ------------------------------------------------------------------------ internals

    @staticmethod
    def _observe_unknown(frame: FrameMeasurements, T_w_b: FloatArray, st: StaticRegistry, known: KnownTags,
                         place: TagPlacement, estimate: bool) -> None:
        """The sightings of tags without a pose yet in a solved frame, towards their placement."""
        if not estimate:
            return
        for cam_name, msg in frame.tags.items():
            cal = st.camera(cam_name)
            if cal is None:
                continue
            T_w_c = T_w_b @ np.asarray(cal.T_b_c, dtype=np.float64)
            for det in msg.detections:
                key = (det.family, int(det.tag_id))
                if known.tag(key) is not None:
                    continue
                c = np.asarray(det.corners, dtype=np.float64)
                size = st.tag_size(key)
                if size is None or check_corners(c, 4.0) is not None:
                    continue
                place.observe(key, cal.camera, c, float(size), T_w_c)

    @staticmethod
    def _add_corners(est: PrestartHost, frame: FrameMeasurements, pose_key: int,
                     counts: Counter[str]) -> None:
        """One corner factor per camera on ``pose_key`` with the frame's tags that have a slot;
        the MHE's factor, without the time offset term."""
        cfg = est.config
        st = est.statics
        for cam_name in sorted(frame.tags):
            cal = st.camera(cam_name)
            if cal is None:
                continue
            ext_key, T_b_c = st.extrinsic(cam_name)
            uv: list[FloatArray] = []
            P: list[FloatArray] = []
            idx: list[int] = []
            tag_T: list[FloatArray | None] = []
            tag_k: list[int | None] = []
            seen: set[TagKey] = set()
            for det in frame.tags[cam_name].detections:
                key = (det.family, int(det.tag_id))
                if key in seen:
                    continue
                c = np.asarray(det.corners, dtype=np.float64)
                if check_corners(c, cfg.min_tag_side_px) is not None:
                    continue
                slot = st.tag(key, create=True)
                if slot is None:
                    counts["prestart_sightings_unplaced"] += 1
                    continue
                seen.add(key)
                idx.extend([len(tag_T)] * 4)
                tag_T.append(slot.T_w_t if slot.key is None else None)
                tag_k.append(slot.key)
                uv.append(c)
                P.append(tag_corners(slot.size))
            if not uv:
                continue
            data = TagCornerFactorData(
                camera=cal.camera, uv=np.concatenate(uv), P_t=np.concatenate(P),
                tag_slot=np.asarray(idx, dtype=np.int64), tag_T_w_t=tuple(tag_T), tag_keys=tuple(tag_k),
                T_b_c=T_b_c, extrinsic_key=ext_key, pose_key=pose_key, time_offset=None,
            )
            # a map tag with a prior seen here first: its variable
            est.horizon.insert_pending_statics(est.statics)
            counts["corners"] += data.n_corners
            counts["tag_observations"] += len(tag_T)
            est.horizon.add_factor(make_tag_corner_factor(data, cfg.pixel_sigma_px, cfg.huber_k), "tags",
                                   data)

    def _insert_states(self, est: PrestartHost, poses: list[FloatArray],
                       slots: list[tuple[int, int]], anchor: tuple[int, int] | None,
                       counts: Counter[str]) -> None:
        """The buffered states' initial values and the process model between consecutive states
        and from the newest to the anchor: the IMU factor (a weak prior on velocity and biases
        where the IMU has a gap), else the random-walk motion model."""
        cfg = est.config
        vals = gtsam.Values()
        chain = [*slots, anchor] if anchor is not None else list(slots)
        wv = est.window.values
        ref = anchor if anchor is not None else est.horizon.slots[0]  # the bias guess
        Ts = [*poses, wv.atPose3(X(anchor[0])).matrix()] if anchor is not None else list(poses)
        for n, ((i, _), T) in enumerate(zip(slots, poses)):
            vals.insert(X(i), gtsam.Pose3(T))
            if est.use_imu:
                vel = np.zeros(3)
                if len(chain) > 1:  # finite difference with the next state (the previous for the last)
                    a, b = (n, n + 1) if n + 1 < len(Ts) else (n - 1, n)
                    dt = max((chain[b][1] - chain[a][1]) * 1e-9, 1e-6)
                    vel = (np.asarray(Ts[b])[:3, 3] - np.asarray(Ts[a])[:3, 3]) / dt
                vals.insert(V(i), np.asarray(vel, dtype=np.float64))
                vals.insert(B(i), wv.atConstantBias(B(ref[0])))
        est.window.insert(vals)
        if est.use_imu and anchor is None:  # no first state to join: weak priors on the newest
            Prestart._weak_priors(est, slots[-1][0])
        for (i0, t0), (i1, t1) in itertools.pairwise(chain):
            if not est.use_imu:
                dt = max((t1 - t0) * 1e-9, 1e-6)
                sig = np.sqrt(dt) * np.r_[[cfg.motion_sigma_rot] * 3, [cfg.motion_sigma_pos] * 3]
                est.horizon.add_factor(gtsam.BetweenFactorPose3(X(i0), X(i1), gtsam.Pose3(),
                                                  gtsam.noiseModel.Diagonal.Sigmas(sig)), "motion")
                continue
            assert est.imu_params is not None
            iv = (est.imu if est.imu.t_first_ns is not None and est.imu.t_first_ns <= t0
                  else self._imu).interval(t0, t1)
            if iv is None or iv.max_gap_s > cfg.max_imu_gap_s:
                counts["prestart_imu_gaps"] += 1
                Prestart._weak_priors(est, i0)
                continue
            pim = iv.integrate(est.imu_params, est.window.values.atConstantBias(B(i0)))
            est.horizon.add_factor(make_imu_factor((X(i0), V(i0), B(i0)), (X(i1), V(i1), B(i1)), pim,
                                     GRAVITY if est.estimate_gravity else None, est.g_mag), "imu")

    @staticmethod
    def _add_odometry(est: PrestartHost, frames: list[FrameMeasurements],
                      slots: list[tuple[int, int]], counts: Counter[str]) -> None:
        """The odometry's relative-pose factors between consecutive states (frames with
        ``FrameMeasurements.odometry``), as the estimator adds them between its states."""
        links = OdometryLinks(est.config)
        for (f0, (i0, _)), (f1, (i1, _)) in itertools.pairwise(zip(frames, slots)):
            links.mark(i0, f0)
            odo = links.factor(i0, i1, f1)
            if odo is not None:
                est.horizon.add_factor(odo, "odometry")
                counts["odometry_factors"] += 1

    @staticmethod
    def _weak_priors(est: PrestartHost, i: int) -> None:
        """Velocity and bias priors (the first state's sigmas) where no IMU factor joins state ``i``
        to a later one."""
        cfg = est.config
        wv = est.window.values
        sv = gtsam.noiseModel.Isotropic.Sigma(3, cfg.prior_sigma_vel)
        est.horizon.add_factor(gtsam.PriorFactorVector(V(i), wv.atVector(V(i)), sv), "prior")
        sb = np.r_[[cfg.bias_prior_sigma_accel] * 3, [cfg.bias_prior_sigma_gyro] * 3]
        sig_b = gtsam.noiseModel.Diagonal.Sigmas(sb)
        est.horizon.add_factor(gtsam.PriorFactorConstantBias(B(i), wv.atConstantBias(B(i)), sig_b), "prior")

    @staticmethod
    def _state(est: PrestartHost, slot: tuple[int, int], slots: list[tuple[int, int]]) -> State:
        i, t = slot
        v = est.window.values
        T = np.asarray(v.atPose3(X(i)).matrix())
        if est.use_imu:
            b: Any = v.atConstantBias(B(i))
            return State(t, T, np.asarray(v.atVector(V(i))).reshape(3), np.asarray(b.gyroscope()).reshape(3),
                         np.asarray(b.accelerometer()).reshape(3))
        k = slots.index(slot)
        vel = np.zeros(3)
        if k > 0:
            j, tj = slots[k - 1]
            vel = (T[:3, 3] - v.atPose3(X(j)).matrix()[:3, 3]) / max((t - tj) * 1e-9, 1e-9)
        return State(t, T, vel, np.zeros(3), np.zeros(3))
