"""Static parameters: camera extrinsics, tag poses, gravity direction; never marginalized.

The registry decides, per parameter, whether it is a constant or a gtsam variable, creates the
variables (initial value + prior factor) on first use, and reads the estimates back.

- ``T_b_c``: a variable ``E(k)`` with a prior around the calibration (sigmas from the config) for
  the cameras in ``EstimatorConfig.estimate_extrinsics``; a constant otherwise.
- Tag poses ``T_w_t``: constants for tags of the tag map (``w = m``) without a prior; variables
  ``T(j)`` for map tags with a prior (``TagSpec.has_prior``: created at first use, initialized at
  the map pose, with :func:`~tagvio.estimator.tag_priors.tag_prior_factors`) and for tags seen but
  not in the map when ``estimate_unknown_tags`` (initialized from first sight, no prior: the
  corners constrain all 6 DoF); tags estimated online and frozen by a re-initialization become
  constants, map tags with a prior restart at their estimate with the same prior. A tag of a board
  (``estimator.tag_boards``) brings the rest of its board along, tied by its layout
  (:mod:`tagvio.estimator.boards`).
- Camera intrinsics: a Vector variable ``K(k)`` (fx, fy, cx, cy, distortion;
  :mod:`tagvio.estimator.intrinsics`) with a prior around the calibration for the cameras in
  ``EstimatorConfig.estimate_intrinsics``; :meth:`StaticRegistry.camera` then returns the camera at
  the current estimate. Constants otherwise.
- Camera-IMU time offset ``t_d``: with ``estimate_time_offset``, one Vector1 variable ``D`` shared
  by all cameras (t_imu = t_cam + t_d, on top of each camera's calibrated ``timeshift_ns``) with a
  prior ``time_offset_s`` +- ``time_offset_sigma_s``; None otherwise (no key, no cost).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import gtsam
import numpy as np
from numpy.typing import NDArray

from tagvio.errors import EstimatorError
from tagvio.estimator.boards import board_of_tags, tie_factor
from tagvio.estimator.config import EstimatorConfig
from tagvio.estimator.intrinsics import camera_at, intrinsics_prior, intrinsics_vector
from tagvio.estimator.keys import GRAVITY, TIME_OFFSET, E, K, T
from tagvio.estimator.params import EXTRINSIC, PARAMS, TAG_POSE, TIME_OFFSET_KIND
from tagvio.estimator.tag_priors import PriorTag, is_practically_fixed, tag_prior_factors
from tagvio.estimator.types import TagKey
from tagvio.io.calibration import CameraCalibration, SensorRig
from tagvio.io.tagmap import TagMap

__all__ = ["UNKNOWN_EXTRINSIC_PRIOR_SIGMA", "StaticRegistry", "TagSlot"]

FloatArray = NDArray[np.float64]

#: rad and m: the very weak prior on the T_b_c of a camera of ``extrinsics_unknown`` around its
#: initialization from the data (only keeps the problem well-posed; the corners decide).
UNKNOWN_EXTRINSIC_PRIOR_SIGMA = 1.0


@dataclass(frozen=True)
class TagSlot:
    """How a tag enters a factor: a constant pose ``T_w_t`` or a variable ``key``; edge ``size``.

    A map tag with a prior has a known pose and is a variable: ``T_w_t`` is then its current
    estimate (for PnP and checks) and ``key`` its variable (for factors; None until the variable
    exists, see :meth:`StaticRegistry.tag`)."""

    size: float
    T_w_t: FloatArray | None
    key: int | None


class StaticRegistry:
    """Constants and variables of the static parameters of one run."""

    def __init__(self, rig: SensorRig, tag_map: TagMap | None, config: EstimatorConfig) -> None:
        self.rig = rig
        self.config = config
        self.tag_map = tag_map
        names = [c.name for c in rig.cameras]
        for opt in ("estimate_extrinsics", "extrinsics_unknown", "estimate_intrinsics"):
            unknown = [c for c in getattr(config, opt) if c not in names]
            if unknown:
                raise EstimatorError(
                    f"estimator.{opt} names camera(s) {unknown} that the rig does not have; it has {names}"
                )
        self._unknown_ext = set(config.extrinsics_unknown)  # T_b_c unknown: found from the data
        if self._unknown_ext and self._unknown_ext >= set(names):
            raise EstimatorError(
                f"estimator.extrinsics_unknown lists every camera ({', '.join(names)}): at least one "
                "camera needs a known pose on the body (T_b_c) to find the others' from"
            )
        self._unknown_found: dict[str, FloatArray] = {}  # their T_b_c once initialized
        self._cal_cache: dict[str, CameraCalibration] = {}
        self._cam_index = {c.name: k for k, c in enumerate(rig.cameras)}
        self._const_tags: dict[TagKey, tuple[float, FloatArray]] = {}
        self._prior_tags: dict[TagKey, PriorTag] = {}  # map tags with a prior, estimated
        self._prior_keys: dict[TagKey, int] = {}  # their variables (one key per tag for the run)
        self._prior_live: set[TagKey] = set()  # those whose variable is in the current window
        self._prior_current: dict[TagKey, FloatArray] = {}  # estimate of a tag not live now
        self._prior_restart: dict[TagKey, tuple[FloatArray, FloatArray]] = {}  # (T, cov) after a reinit
        self.repeated_prior_factors: list[gtsam.NonlinearFactor] = []  # after a re-initialization
        self._prior_made: set[int] = set()  # static keys whose first prior was made (in the history)
        if tag_map is not None:
            for spec in tag_map.tags:
                T_m_t = np.asarray(spec.T_m_t, dtype=np.float64)
                if spec.has_prior and not is_practically_fixed(spec):  # else a constant
                    self._prior_tags[spec.key] = PriorTag.of(spec)
                else:
                    self._const_tags[spec.key] = (float(spec.size), T_m_t)
        self._var_tags: dict[TagKey, tuple[float, int]] = {}
        self._boards = board_of_tags(config.tag_boards)  # tag id -> its board (estimator.tag_boards)
        self._ext_keys: dict[str, int] = {}
        self._ext_centre: dict[str, FloatArray] = {
            c.name: np.asarray(c.T_b_c, dtype=np.float64) for c in rig.cameras
        }
        self._intr_keys: dict[str, int] = {}
        self._intr_centre: dict[str, FloatArray] = {  # the prior's centre of estimated intrinsics
            c.name: intrinsics_vector(c.camera) for c in rig.cameras if c.name in config.estimate_intrinsics
        }
        self._td_centre = float(config.time_offset_s)
        self._td: float | None = None  # current estimate once the variable exists
        self._next_tag = 0
        self.pending_values = gtsam.Values()
        self.pending_factors: list[gtsam.NonlinearFactor] = []
        self._estimates: dict[int, FloatArray] = {}
        sizes = {s for s, _ in self._const_tags.values()} | {p.size for p in self._prior_tags.values()}
        self.default_tag_size: float | None = config.tag_size_m
        if self.default_tag_size is None and len(sizes) == 1:
            self.default_tag_size = sizes.pop()

    # ----------------------------------------------------------------------------- cameras

    def camera(self, name: str) -> CameraCalibration | None:
        """The calibration of camera ``name`` or None (its detections are skipped and counted).

        A camera of ``extrinsics_unknown``: None until its T_b_c is initialized, then its
        calibration with T_b_c at the current estimate."""
        k = self._cam_index.get(name)
        if k is None:
            return None
        estimated = name in self._intr_centre
        if name not in self._unknown_ext and not estimated:
            return self.rig.cameras[k]
        if name in self._unknown_ext and name not in self._unknown_found:
            return None
        cal = self._cal_cache.get(name)
        T_b_c = self.extrinsic(name)[1] if name in self._unknown_ext else self.rig.cameras[k].T_b_c
        theta = self._intrinsics_now(name) if estimated else None
        if cal is None or cal.T_b_c is not T_b_c or (theta is not None and not np.array_equal(
                intrinsics_vector(cal.camera), theta)):
            cal = replace(self.rig.cameras[k], T_b_c=T_b_c)
            if theta is not None:
                cal = replace(cal, camera=camera_at(cal.camera, theta))
            self._cal_cache[name] = cal
        return cal

    def calibration(self, name: str) -> CameraCalibration | None:
        """The rig's calibration of camera ``name`` (None if the rig has no such camera)."""
        k = self._cam_index.get(name)
        return None if k is None else self.rig.cameras[k]

    def extrinsic_known(self, name: str) -> bool:
        """False for a camera of ``extrinsics_unknown`` not initialized yet."""
        return name not in self._unknown_ext or name in self._unknown_found

    @property
    def extrinsics_pending(self) -> tuple[str, ...]:
        """The cameras of ``extrinsics_unknown`` not initialized yet."""
        return tuple(sorted(self._unknown_ext - set(self._unknown_found)))

    def set_unknown_extrinsic(self, name: str, T_b_c: FloatArray) -> None:
        """Initialize the T_b_c of camera ``name`` of ``extrinsics_unknown`` (from the data); its
        variable is made at its next use."""
        if name not in self._unknown_ext:
            raise EstimatorError(f"camera {name!r} is not in estimator.extrinsics_unknown")
        self._unknown_found[name] = np.asarray(T_b_c, dtype=np.float64)
        self._ext_centre[name] = self._unknown_found[name]

    def extrinsic(self, name: str) -> tuple[int | None, FloatArray]:
        """``(key or None, T_b_c)``: the current estimate of camera ``name``'s extrinsics; creates the
        variable with its prior on first use when the camera's extrinsics are estimated."""
        cal = self.rig.cameras[self._cam_index[name]]
        unknown = name in self._unknown_ext
        if unknown and name not in self._unknown_found:
            raise EstimatorError(f"camera {name!r}: its extrinsics (extrinsics_unknown) are not "
                                 "initialized yet")
        if name not in self.config.estimate_extrinsics and not unknown:
            return None, np.asarray(cal.T_b_c, dtype=np.float64)
        key = self._ext_keys.get(name)
        if key is None:
            key = E(self._cam_index[name])
            self._ext_keys[name] = key
            T0 = self._ext_centre[name]
            self.pending_values.insert(key, gtsam.Pose3(T0))
            cfg = self.config
            sig = (np.full(6, UNKNOWN_EXTRINSIC_PRIOR_SIGMA) if unknown else
                   np.r_[[cfg.extrinsic_prior_sigma_rot_rad] * 3, [cfg.extrinsic_prior_sigma_pos_m] * 3])
            noise = gtsam.noiseModel.Diagonal.Sigmas(sig)
            self._new_prior(key, EXTRINSIC.prior(key, gtsam.Pose3(T0), noise))
            self._estimates[key] = T0
        return key, self._estimates[key]

    @property
    def extrinsic_keys(self) -> dict[str, int]:
        return dict(self._ext_keys)

    # ----------------------------------------------------------------------- intrinsics

    def _intrinsics_now(self, name: str) -> FloatArray:
        key = self._intr_keys.get(name)
        return self._estimates[key] if key is not None else self._intr_centre[name]

    def intrinsics(self, name: str) -> int | None:
        """The key of camera ``name``'s intrinsics block, creating the variable with its prior on
        first use; None when the camera's intrinsics are not estimated (``estimate_intrinsics``)."""
        if name not in self._intr_centre:
            return None
        key = self._intr_keys.get(name)
        if key is None:
            key = K(self._cam_index[name])
            self._intr_keys[name] = key
            theta = self._intr_centre[name]
            self.pending_values.insert(key, theta)
            cfg = self.config
            self._new_prior(key, intrinsics_prior(
                key, self.rig.cameras[self._cam_index[name]].camera, cfg.intrinsics_prior_sigma_px,
                cfg.intrinsics_prior_sigma_dist, theta))
            self._estimates[key] = theta
        return key

    @property
    def intrinsics_keys(self) -> dict[str, int]:
        return dict(self._intr_keys)

    def intrinsics_all(self) -> dict[str, FloatArray]:
        """Per camera of ``estimate_intrinsics`` its current block (fx, fy, cx, cy, distortion)."""
        return {name: self._intrinsics_now(name).copy() for name in sorted(self._intr_centre)}

    # ------------------------------------------------------------------ camera-IMU time offset

    def time_offset(self) -> tuple[int, float] | None:
        """``(key, t_d)`` of the shared camera-IMU time offset (s), creating the variable with its
        prior on first use; None when the offset is not estimated."""
        if not self.config.estimate_time_offset:
            return None
        if self._td is None:
            self._td = self._td_centre
            self.pending_values.insert(TIME_OFFSET, np.array([self._td]))
            noise = gtsam.noiseModel.Isotropic.Sigma(1, self.config.time_offset_sigma_s)
            self._new_prior(TIME_OFFSET, TIME_OFFSET_KIND.prior(TIME_OFFSET, np.array([self._td]), noise))
        return TIME_OFFSET, self._td

    def _new_prior(self, key: int, factor: gtsam.NonlinearFactor) -> None:
        """The prior of a static variable made (again, after a re-initialization): the first one
        with the pending factors (window and history), a later one for the window only
        (:meth:`take_repeated_priors`): the full batch holds each prior once."""
        if key in self._prior_made:
            self.repeated_prior_factors.append(factor)
        else:
            self._prior_made.add(key)
            self.pending_factors.append(factor)

    def time_offsets_s(self) -> dict[str, float]:
        """Per camera the estimated offset t_d (s) beyond its calibrated ``timeshift_ns`` (the
        same for every camera: one shared variable); empty when not estimated."""
        if not self.config.estimate_time_offset:
            return {}
        td = self._td if self._td is not None else self._td_centre
        return {c.name: float(td) for c in self.rig.cameras}

    # --------------------------------------------------------------------------------- tags

    def tag(self, tag: TagKey, create: bool = False) -> TagSlot | None:
        """The slot of a known (map, frozen or already estimated) tag, or None if unknown.

        A map tag with a prior: its current estimate and its variable; ``create`` (a factor is
        about to use it) makes the variable (initial value and prior factors pending) where it
        does not exist yet, else its key is None until then."""
        c = self._const_tags.get(tag)
        if c is not None:
            return TagSlot(c[0], c[1], None)
        v = self._var_tags.get(tag)
        if v is not None:
            return TagSlot(v[0], None, v[1])
        p = self._prior_tags.get(tag)
        if p is not None:
            if tag not in self._prior_live and create:
                self._activate_prior_tag(tag, p)
            if tag in self._prior_live:
                key = self._prior_keys[tag]
                return TagSlot(p.size, self._estimates[key], key)
            return TagSlot(p.size, self._prior_current.get(tag, p.T_m_t), None)
        return None

    def _activate_prior_tag(self, tag: TagKey, p: PriorTag) -> None:
        """The variable of a map tag with a prior, at its current estimate (the map pose at first),
        with its prior factors; after a re-initialization the same key and the same prior (the
        factors are kept apart in ``repeated_prior_factors``: a full batch holds them once)."""
        key = self._prior_keys.get(tag)
        first = key is None
        if key is None:
            key = T(self._next_tag)
            self._next_tag += 1
            self._prior_keys[tag] = key
        T0 = self._prior_current.pop(tag, p.T_m_t)
        self.pending_values.insert(key, gtsam.Pose3(T0))
        self._estimates[key] = T0
        if first:
            self.pending_factors.extend(tag_prior_factors(key, p))
        else:  # after a re-initialization: what the last window knew, else the map's prior
            restart = self._prior_restart.pop(tag, None)
            self.repeated_prior_factors.extend(
                tag_prior_factors(key, p) if restart is None else
                [gtsam.PriorFactorPose3(key, gtsam.Pose3(restart[0]),
                                        gtsam.noiseModel.Gaussian.Covariance(restart[1]))])
        self._prior_live.add(tag)

    def tag_pose(self, tag: TagKey) -> FloatArray | None:
        """The current pose ``T_w_t`` of a known tag (constant, map tag with a prior, or estimated
        online), None for a tag not known (yet)."""
        slot = self.tag(tag)
        if slot is None:
            return None
        if slot.T_w_t is not None:
            return slot.T_w_t
        return self._estimates.get(slot.key) if slot.key is not None else None

    def tag_size(self, tag: TagKey) -> float | None:
        """The size of a known tag, else ``tag_sizes_m``'s size of its id, else the default size."""
        slot = self.tag(tag)
        if slot is not None:
            return slot.size
        return self.config.tag_sizes_m.get(tag[1], self.default_tag_size)

    def add_tag(self, tag: TagKey, size: float, T_w_t: FloatArray) -> TagSlot:
        """Create the variable of a tag estimated online, initialized at ``T_w_t``."""
        if tag in self._const_tags or tag in self._var_tags or tag in self._prior_tags:
            raise EstimatorError(f"tag {tag} is already a static parameter")
        key = T(self._next_tag)
        self._next_tag += 1
        self._var_tags[tag] = (float(size), key)
        self.pending_values.insert(key, gtsam.Pose3(np.asarray(T_w_t, dtype=np.float64)))
        self._estimates[key] = np.asarray(T_w_t, dtype=np.float64)
        board = self._boards.get(tag[1])
        if board is not None:  # the rest of its board through the layout, tied to this tag
            for j in board.T_board_tag:
                other = (tag[0], j)
                size_j = self.tag_size(other)
                if j == tag[1] or self.tag(other) is not None or size_j is None:
                    continue
                key_j = T(self._next_tag)
                self._next_tag += 1
                T_w_tj = np.asarray(T_w_t, dtype=np.float64) @ board.relative(tag[1], j)
                self._var_tags[other] = (float(size_j), key_j)
                self.pending_values.insert(key_j, gtsam.Pose3(T_w_tj))
                self._estimates[key_j] = T_w_tj
                self.pending_factors.append(tie_factor(board, key, key_j, tag[1], j))
        return TagSlot(float(size), None, key)

    def add_constant_tag(self, tag: TagKey, size: float, T_w_t: FloatArray) -> None:
        """A tag with a known pose (e.g. the first tag defining the world without a tag map)."""
        self._const_tags[tag] = (float(size), np.asarray(T_w_t, dtype=np.float64))

    @property
    def variable_tags(self) -> dict[TagKey, int]:
        """The tags estimated online (not in the tag map) and their variables."""
        return {k: v[1] for k, v in self._var_tags.items()}

    @property
    def prior_tags(self) -> dict[TagKey, int]:
        """The map tags with a prior whose variable exists in the current window, and their keys."""
        return {k: self._prior_keys[k] for k in sorted(self._prior_live)}

    def prior_tag_pending(self, tag: TagKey) -> bool:
        """Whether ``tag`` is a map tag with a prior whose variable is not in the window (yet)."""
        return tag in self._prior_tags and tag not in self._prior_live

    def start_prior_tag_at(self, tag: TagKey, T_w_t: FloatArray) -> None:
        """The initial value of a pending map tag with a prior (its first sighting disagrees with
        the map pose); the prior stays around the map pose."""
        if not self.prior_tag_pending(tag):
            raise EstimatorError(f"tag {tag} is not a pending map tag with a prior")
        self._prior_current[tag] = np.asarray(T_w_t, dtype=np.float64)

    def is_prior_tag(self, tag: TagKey) -> bool:
        """Whether ``tag`` is a map tag with a prior."""
        return tag in self._prior_tags

    @property
    def prior_tag_keys(self) -> tuple[TagKey, ...]:
        """Every map tag with a prior (estimated where seen), sorted."""
        return tuple(sorted(self._prior_tags))

    @property
    def map_tag_keys(self) -> set[TagKey]:
        """The tags of known pose: constants (map, frozen) and map tags with a prior."""
        return set(self._const_tags) | set(self._prior_tags)

    def reset_for_reinitialization(self, graph: gtsam.NonlinearFactorGraph | None = None,
                                   values: gtsam.Values | None = None) -> None:
        """Before a re-initialization: every estimated tag becomes a constant at its current
        estimate (so the world frame stays the same), and estimated extrinsics restart from their
        current estimate (the centre of their new prior).

        Map tags with a prior: given the window's ``graph`` and ``values`` (a sound window, e.g.
        before an IMU gap), each restarts at its estimate with a prior of its marginal covariance
        there (what the window knew of it, its map prior included); without them (a divergence:
        the window is not to be trusted), or where the marginals fail, from the map pose with
        the map's prior."""
        for tag, (size, key) in list(self._var_tags.items()):
            self._const_tags[tag] = (size, self._estimates.pop(key))
        self._var_tags.clear()
        for name, key in list(self._intr_keys.items()):  # restart from the estimate (new prior centre)
            self._intr_centre[name] = self._estimates.pop(key)
            del self._intr_keys[name]
        for name, key in list(self._ext_keys.items()):
            self._ext_centre[name] = self._estimates.pop(key)
            del self._ext_keys[name]
            if name in self._unknown_found:
                self._unknown_found[name] = self._ext_centre[name]
        marg = None
        if graph is not None and values is not None and self._prior_live:
            try:
                marg = gtsam.Marginals(graph, values)
            except RuntimeError:  # an indeterminate system: the map's priors instead
                marg = None
        self._prior_restart = {}
        for tag in list(self._prior_live):
            key = self._prior_keys[tag]
            est = self._estimates.pop(key)
            cov = None
            if marg is not None:
                try:
                    cov = np.asarray(marg.marginalCovariance(key))
                except RuntimeError:
                    cov = None
            if cov is not None and np.all(np.isfinite(cov)):
                self._prior_current[tag] = est
                self._prior_restart[tag] = (est, cov)
            else:
                self._prior_current.pop(tag, None)  # from the map pose
        self._prior_live.clear()
        self.repeated_prior_factors = []
        if self._td is not None:  # the time offset restarts from its estimate (new prior centre)
            self._td_centre, self._td = self._td, None
        self.pending_values = gtsam.Values()
        self.pending_factors = []

    # ------------------------------------------------------------------------ estimates

    def take_pending(self) -> tuple[gtsam.Values, list[gtsam.NonlinearFactor]]:
        """New static variables and their prior factors (first made); see also
        :meth:`take_repeated_priors`."""
        v, f = self.pending_values, self.pending_factors
        self.pending_values = gtsam.Values()
        self.pending_factors = []
        return v, f

    def take_repeated_priors(self) -> list[gtsam.NonlinearFactor]:
        """Prior factors of map tags, extrinsics and the time offset re-created after a
        re-initialization: for the window only (the run's history holds the first ones)."""
        f, self.repeated_prior_factors = self.repeated_prior_factors, []
        return f

    def refresh(self, values: gtsam.Values) -> None:
        """Read the current estimates of every static variable from ``values`` (also those of map
        tags with a prior whose variable is not in the window now: a full batch's values)."""
        for key in list(self._estimates):
            if values.exists(key):
                self._estimates[key] = PARAMS.of(key).read_array(values, key)
        for tag, key in self._prior_keys.items():
            if tag not in self._prior_live and values.exists(key):
                self._prior_current[tag] = TAG_POSE.read_array(values, key)
        if self._td is not None and values.exists(TIME_OFFSET):
            self._td = float(TIME_OFFSET_KIND.read_array(values, TIME_OFFSET)[0])

    def T_b_c_all(self) -> dict[str, FloatArray]:
        out: dict[str, FloatArray] = {}
        for cal in self.rig.cameras:
            key = self._ext_keys.get(cal.name)
            out[cal.name] = self._estimates[key] if key is not None else self._ext_centre[cal.name]
        return out

    def tags_all(self) -> dict[TagKey, FloatArray]:
        out = {k: v[1] for k, v in self._const_tags.items()}
        for k, (_, key) in self._var_tags.items():
            out[k] = self._estimates[key]
        for k, p in self._prior_tags.items():
            pk = self._prior_keys.get(k)
            if k in self._prior_live and pk is not None:
                out[k] = self._estimates[pk]
            else:
                out[k] = self._prior_current.get(k, p.T_m_t)
        return out

    def marginal_covariances(self, graph: gtsam.NonlinearFactorGraph,
                             values: gtsam.Values) -> dict[str, FloatArray]:
        """Marginal covariances (gtsam local coordinates) of the estimated static variables in
        ``values``: ``T_b_c:<camera>`` and ``T_w_t:<family>:<id>`` (6, 6); ``gravity`` (2, 2) and
        ``time_offset`` (1, 1, s^2) and ``intrinsics:<camera>`` (fx, fy, cx, cy, distortion) where
        estimated."""
        m = gtsam.Marginals(graph, values)
        out: dict[str, FloatArray] = {}
        for name, key in self.extrinsic_keys.items():
            out[f"T_b_c:{name}"] = np.asarray(m.marginalCovariance(key))
        for name, key in self.intrinsics_keys.items():
            if values.exists(key):
                out[f"intrinsics:{name}"] = np.asarray(m.marginalCovariance(key))
        for (fam, tid), key in (self.variable_tags | self.prior_tags).items():
            out[f"T_w_t:{fam}:{tid}"] = np.asarray(m.marginalCovariance(key))
        for name, key in (("gravity", GRAVITY), ("time_offset", TIME_OFFSET)):
            if values.exists(key):
                out[name] = np.asarray(m.marginalCovariance(key))
        return out
