"""A new state of the moving horizon estimator: its process cost from the previous state and its
measurement factors.

With an IMU the new state (pose, velocity, biases) is predicted by preintegrating the samples
since the previous state (its bias guess carried over) and joined to it by the combined IMU
factor. Without one, the pose is extrapolated at constant velocity from the last two states (or
re-found by PnP when that prediction does not explain the tags of known pose) and joined by the
random-walk motion model; a frame without measurements then gets no state.

:class:`Propagator` changes the window only through :class:`~tagvio.estimator.horizon.Horizon`'s API.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import gtsam
import numpy as np
from numpy.typing import NDArray

from tagvio.estimator.config import EstimatorConfig
from tagvio.estimator.horizon import Horizon
from tagvio.estimator.imu import ImuBuffer, make_imu_factor, predict
from tagvio.estimator.init import known_tags_rms_px, pose_from_known_tags
from tagvio.estimator.keys import GRAVITY, B, V, X
from tagvio.estimator.measurements import MeasurementModel
from tagvio.estimator.statics import StaticRegistry, TagSlot
from tagvio.estimator.types import FrameMeasurements, TagKey
from tagvio.io.calibration import CameraCalibration

__all__ = ["Propagator", "extrapolate", "no_imu_prediction"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Propagator:
    """Adds the states after the first: what the estimator shares with it (its IMU buffer, the
    preintegration parameters ``params``, the static parameters and the measurement models, the
    list the estimator appends to)."""

    config: EstimatorConfig
    imu: ImuBuffer
    params: gtsam.PreintegrationCombinedParams | None
    statics: StaticRegistry
    models: Sequence[MeasurementModel]

    def add_state(self, h: Horizon, frame: FrameMeasurements, counts: Counter[str]) -> bool:
        """A new state at the frame: IMU factor (or motion model) from the previous state, the
        measurement factors, initial values from the IMU prediction (or extrapolation/PnP).
        False (nothing added) for a frame without measurements and without IMU."""
        assert h.last_t_ns is not None
        cfg = self.config
        i_prev, t_prev = h.slots[-1]
        i = h.next_index
        v = h.values
        T_prev = v.atPose3(X(i_prev)).matrix()
        new = gtsam.Values()
        if h.layout.use_imu:
            assert self.params is not None
            iv = self.imu.interval(t_prev, frame.t_ns)
            assert iv is not None
            bias = v.atConstantBias(B(i_prev))
            pim = iv.integrate(self.params, bias)
            T_pred, v_pred = predict(
                T_prev, np.asarray(v.atVector(V(i_prev))).reshape(3), pim, h.gravity_w()
            )
            new.insert(X(i), gtsam.Pose3(T_pred))
            new.insert(V(i), v_pred)
            new.insert(B(i), bias)
            h.insert(new)
            h.add_factor(
                make_imu_factor(
                    (X(i_prev), V(i_prev), B(i_prev)),
                    (X(i), V(i), B(i)),
                    pim,
                    GRAVITY if h.layout.estimate_gravity else None,
                    h.layout.g_mag,
                ),
                "imu",
            )
            if h.stillness is not None and h.stillness.still(
                self.imu, frame, float(np.linalg.norm(v.atVector(V(i_prev)))),
                T_prev[:3, :3].T @ -h.gravity_w() + np.asarray(bias.accelerometer()),
            ):
                sigma = cfg.zupt_velocity_sigma
                noise = gtsam.noiseModel.Isotropic.Sigma(3, sigma)
                h.add_factor(gtsam.PriorFactorVector(V(i), np.zeros(3), noise), "zupt")
                counts["zero_velocity_updates"] += 1
            n = h.build_measurements(frame, i, T_pred, self.models, self.statics, counts)
            self.imu.drop_before(h.slots[0][1])
        else:
            T_pred = extrapolate(h, frame.t_ns)
            T_odo = h.odometry.predict(T_prev, i_prev, frame)  # the odometry's relative pose, if any
            if T_odo is not None:
                T_pred = T_odo
            T_pred = no_imu_prediction(h, self.statics, frame, T_pred)
            new.insert(X(i), gtsam.Pose3(T_pred))
            h.insert(new)
            n = h.build_measurements(frame, i, T_pred, self.models, self.statics, counts)
            if n == 0 and h.odometry.relative(i_prev, frame) is None:  # odometry alone keeps a state
                h.erase(X(i))
                for model in self.models:  # the models forget the frame (its state number is reused)
                    model.drop_state(X(i))
                counts["skipped_frames_without_measurements"] += 1
                return False
            dt = max((frame.t_ns - t_prev) * 1e-9, 1e-6)
            sig = np.sqrt(dt) * np.r_[[cfg.motion_sigma_rot] * 3, [cfg.motion_sigma_pos] * 3]
            h.add_factor(
                gtsam.BetweenFactorPose3(
                    X(i_prev), X(i), gtsam.Pose3(), gtsam.noiseModel.Diagonal.Sigmas(sig)
                ),
                "motion",
            )
        odo = h.odometry.factor(i_prev, i, frame)  # tagvio.estimator.odometry
        if odo is not None:
            h.add_factor(odo, "odometry")
            counts["odometry_factors"] += 1
        h.odometry.mark(i, frame)
        h.keyframes.mark(i, frame.t_ns, h.slots)
        h.append_state(i, frame.t_ns)
        counts["states"] += 1
        if n == 0:
            counts["frames_without_tags"] += 1
        return True


class _TagsAtEstimates:
    """The registry's tags with the estimated ones at their current values (read-only view for the
    PnP of :func:`no_imu_prediction`: every tag with a pose in the window counts, not only the
    map's, so that a camera that has left the map's tags is still found by the tags it mapped)."""

    def __init__(self, statics: StaticRegistry, values: gtsam.Values) -> None:
        self._statics = statics
        self._values = values

    def camera(self, name: str) -> CameraCalibration | None:
        return self._statics.camera(name)

    def __getattr__(self, name: str) -> Any:  # everything else as the registry has it
        return getattr(self._statics, name)

    def tag(self, key: TagKey) -> TagSlot | None:
        slot = self._statics.tag(key)
        if slot is None or slot.T_w_t is not None or slot.key is None or not self._values.exists(slot.key):
            return slot
        return TagSlot(slot.size, np.asarray(self._values.atPose3(slot.key).matrix()), slot.key)


def no_imu_prediction(h: Horizon, statics: StaticRegistry, frame: FrameMeasurements,
                      T_pred: FloatArray) -> FloatArray:
    """The new state's pose without an IMU: ``T_pred`` (the constant-velocity extrapolation, or the
    odometry's relative pose where a body has one), or the PnP pose from the frame's tags with a
    pose (the map's, and those estimated, at their current values) where that explains them better.

    The prediction is the linearization point of the new state and the camera pose through which
    unknown tags seen in the frame are placed (:class:`~tagvio.estimator.measurements.PendingTags`):
    a constant-velocity guess that is a few pixels off (a hand-held camera's first seconds) puts
    each sighting's candidate tag pose off by as much, the sightings then disagree and the tag is
    never added, so the frames keep only the known tags' constraint."""
    tags: Any = _TagsAtEstimates(statics, h.values)
    rms_pred = known_tags_rms_px(frame, tags, T_pred)
    if not np.isfinite(rms_pred) or rms_pred <= 0.5 * h.config.pixel_sigma_px:
        return T_pred
    fix, _ = pose_from_known_tags(frame, tags, h.config.min_tag_side_px, h.config.init_max_reproj_px)
    if fix is not None and known_tags_rms_px(frame, tags, fix.T_a_b) < rms_pred:
        return np.asarray(fix.T_a_b)
    return T_pred


def extrapolate(h: Horizon, t_ns: int) -> FloatArray:
    """Constant-velocity extrapolation of the last two poses of the window (no IMU)."""
    v = h.values
    i1, t1 = h.slots[-1]
    T1 = v.atPose3(X(i1)).matrix()
    if len(h.slots) < 2:
        return np.asarray(T1)
    i0, t0 = h.slots[-2]
    T0 = v.atPose3(X(i0)).matrix()
    a = (t_ns - t1) / max(t1 - t0, 1)
    xi = gtsam.Pose3.Logmap(gtsam.Pose3(np.linalg.inv(T0) @ T1))
    return np.asarray(T1 @ gtsam.Pose3.Expmap(a * xi).matrix())
