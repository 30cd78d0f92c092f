"""Static parameters: camera extrinsics, tag poses, gravity direction; never marginalized.

The registry decides, per parameter, whether it is a constant or a gtsam variable, creates the
variables (initial value + prior factor) on first use, and reads the estimates back.

- ``T_b_c``: a variable ``E(k)`` with a prior around the calibration (sigmas from the config) for
  the cameras in ``EstimatorConfig.estimate_extrinsics``; a constant otherwise.
- Tag poses ``T_w_t``: constants for tags of the tag map (``w = m``); variables ``T(j)`` for tags
  seen but not in the map when ``estimate_unknown_tags`` (initialized from first sight, no prior:
  the corners constrain all 6 DoF); tags frozen by a re-initialization become constants.
- Camera-IMU time offset ``t_d``: with ``estimate_time_offset``, one Vector1 variable ``D`` shared
  by all cameras (t_imu = t_cam + t_d, on top of each camera's calibrated ``timeshift_ns``) with a
  prior ``time_offset_s`` +- ``time_offset_sigma_s``; None otherwise (no key, no cost).
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import NDArray

from tagvio.errors import EstimatorError
from tagvio.estimator.config import EstimatorConfig
from tagvio.estimator.keys import GRAVITY, TIME_OFFSET, E, T
from tagvio.estimator.types import TagKey
from tagvio.io.calibration import CameraCalibration, SensorRig
from tagvio.io.tagmap import TagMap

__all__ = ["StaticRegistry", "TagSlot"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class TagSlot:
    """How a tag enters a factor: a constant pose ``T_w_t`` or a variable ``key``; edge ``size``."""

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
        unknown = [c for c in config.estimate_extrinsics if c not in names]
        if unknown:
            raise EstimatorError(
                f"estimate_extrinsics names camera(s) {unknown} that the rig does not have; it has {names}"
            )
        self._cam_index = {c.name: k for k, c in enumerate(rig.cameras)}
        self._const_tags: dict[TagKey, tuple[float, FloatArray]] = {}
        if tag_map is not None:
            for spec in tag_map.tags:
                self._const_tags[spec.key] = (float(spec.size), np.asarray(spec.T_m_t, dtype=np.float64))
        self._var_tags: dict[TagKey, tuple[float, int]] = {}
        self._ext_keys: dict[str, int] = {}
        self._ext_centre: dict[str, FloatArray] = {
            c.name: np.asarray(c.T_b_c, dtype=np.float64) for c in rig.cameras
        }
        self._td_centre = float(config.time_offset_s)
        self._td: float | None = None  # current estimate once the variable exists
        self._next_tag = 0
        self.pending_values = gtsam.Values()
        self.pending_factors: list[gtsam.NonlinearFactor] = []
        self._estimates: dict[int, FloatArray] = {}
        sizes = {s for s, _ in self._const_tags.values()}
        self.default_tag_size: float | None = config.tag_size_m
        if self.default_tag_size is None and len(sizes) == 1:
            self.default_tag_size = sizes.pop()

    # ----------------------------------------------------------------------------- cameras

    def camera(self, name: str) -> CameraCalibration | None:
        """The calibration of camera ``name`` or None (its detections are skipped and counted)."""
        k = self._cam_index.get(name)
        return None if k is None else self.rig.cameras[k]

    def extrinsic(self, name: str) -> tuple[int | None, FloatArray]:
        """``(key or None, T_b_c)``: the current estimate of camera ``name``'s extrinsics; creates the
        variable with its prior on first use when the camera's extrinsics are estimated."""
        cal = self.rig.cameras[self._cam_index[name]]
        if name not in self.config.estimate_extrinsics:
            return None, np.asarray(cal.T_b_c, dtype=np.float64)
        key = self._ext_keys.get(name)
        if key is None:
            key = E(self._cam_index[name])
            self._ext_keys[name] = key
            T0 = self._ext_centre[name]
            self.pending_values.insert(key, gtsam.Pose3(T0))
            cfg = self.config
            sig = np.r_[[cfg.extrinsic_prior_sigma_rot_rad] * 3, [cfg.extrinsic_prior_sigma_pos_m] * 3]
            self.pending_factors.append(
                gtsam.PriorFactorPose3(key, gtsam.Pose3(T0), gtsam.noiseModel.Diagonal.Sigmas(sig))
            )
            self._estimates[key] = T0
        return key, self._estimates[key]

    @property
    def extrinsic_keys(self) -> dict[str, int]:
        return dict(self._ext_keys)

    # ------------------------------------------------------------------ camera-IMU time offset

    def time_offset(self) -> tuple[int, float] | None:
        """``(key, t_d)`` of the shared camera-IMU time offset (s), creating the variable with its
        prior on first use; None when the offset is not estimated."""
        if not self.config.estimate_time_offset:
            return None
        if self._td is None:
            self._td = self._td_centre
            self.pending_values.insert(TIME_OFFSET, np.array([self._td]))
            self.pending_factors.append(
                gtsam.PriorFactorVector(
                    TIME_OFFSET,
                    np.array([self._td]),
                    gtsam.noiseModel.Isotropic.Sigma(1, self.config.time_offset_sigma_s),
                )
            )
        return TIME_OFFSET, self._td

    def time_offsets_s(self) -> dict[str, float]:
        """Per camera the estimated offset t_d (s) beyond its calibrated ``timeshift_ns`` (the
        same for every camera: one shared variable); empty when not estimated."""
        if not self.config.estimate_time_offset:
            return {}
        td = self._td if self._td is not None else self._td_centre
        return {c.name: float(td) for c in self.rig.cameras}

    # --------------------------------------------------------------------------------- tags

    def tag(self, tag: TagKey) -> TagSlot | None:
        """The slot of a known (map, frozen or already estimated) tag, or None if unknown."""
        c = self._const_tags.get(tag)
        if c is not None:
            return TagSlot(c[0], c[1], None)
        v = self._var_tags.get(tag)
        if v is not None:
            return TagSlot(v[0], None, v[1])
        return None

    def tag_size(self, tag: TagKey) -> float | None:
        """The size of a known tag, else ``tag_sizes_m``'s size of its id, else the default size."""
        slot = self.tag(tag)
        if slot is not None:
            return slot.size
        return self.config.tag_sizes_m.get(tag[1], self.default_tag_size)

    def add_tag(self, tag: TagKey, size: float, T_w_t: FloatArray) -> TagSlot:
        """Create the variable of a tag estimated online, initialized at ``T_w_t``."""
        if tag in self._const_tags or tag in self._var_tags:
            raise EstimatorError(f"tag {tag} is already a static parameter")
        key = T(self._next_tag)
        self._next_tag += 1
        self._var_tags[tag] = (float(size), key)
        self.pending_values.insert(key, gtsam.Pose3(np.asarray(T_w_t, dtype=np.float64)))
        self._estimates[key] = np.asarray(T_w_t, dtype=np.float64)
        return TagSlot(float(size), None, key)

    def add_constant_tag(self, tag: TagKey, size: float, T_w_t: FloatArray) -> None:
        """A tag with a known pose (e.g. the first tag defining the world without a tag map)."""
        self._const_tags[tag] = (float(size), np.asarray(T_w_t, dtype=np.float64))

    @property
    def variable_tags(self) -> dict[TagKey, int]:
        return {k: v[1] for k, v in self._var_tags.items()}

    @property
    def map_tag_keys(self) -> set[TagKey]:
        return set(self._const_tags)

    def reset_for_reinitialization(self) -> None:
        """Before a re-initialization: every estimated tag becomes a constant at its current
        estimate (so the world frame stays the same), and estimated extrinsics restart from their
        current estimate (the centre of their new prior)."""
        for tag, (size, key) in list(self._var_tags.items()):
            self._const_tags[tag] = (size, self._estimates.pop(key))
        self._var_tags.clear()
        for name, key in list(self._ext_keys.items()):
            self._ext_centre[name] = self._estimates.pop(key)
            del self._ext_keys[name]
        if self._td is not None:  # the time offset restarts from its estimate (new prior centre)
            self._td_centre, self._td = self._td, None
        self.pending_values = gtsam.Values()
        self.pending_factors = []

    # ------------------------------------------------------------------------ estimates

    def take_pending(self) -> tuple[gtsam.Values, list[gtsam.NonlinearFactor]]:
        v, f = self.pending_values, self.pending_factors
        self.pending_values = gtsam.Values()
        self.pending_factors = []
        return v, f

    def refresh(self, values: gtsam.Values) -> None:
        """Read the current estimates of every static variable from ``values``."""
        for key in list(self._estimates):
            if values.exists(key):
                self._estimates[key] = values.atPose3(key).matrix()
        if self._td is not None and values.exists(TIME_OFFSET):
            self._td = float(values.atVector(TIME_OFFSET)[0])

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
        return out

    def marginal_covariances(self, graph: gtsam.NonlinearFactorGraph,
                             values: gtsam.Values) -> dict[str, FloatArray]:
        """Marginal covariances (gtsam local coordinates) of the estimated static variables in
        ``values``: ``T_b_c:<camera>`` and ``T_w_t:<family>:<id>`` (6, 6); ``gravity`` (2, 2) and
        ``time_offset`` (1, 1, s^2) where estimated."""
        m = gtsam.Marginals(graph, values)
        out: dict[str, FloatArray] = {}
        for name, key in self.extrinsic_keys.items():
            out[f"T_b_c:{name}"] = np.asarray(m.marginalCovariance(key))
        for (fam, tid), key in self.variable_tags.items():
            out[f"T_w_t:{fam}:{tid}"] = np.asarray(m.marginalCovariance(key))
        for name, key in (("gravity", GRAVITY), ("time_offset", TIME_OFFSET)):
            if values.exists(key):
                out[name] = np.asarray(m.marginalCovariance(key))
        return out
