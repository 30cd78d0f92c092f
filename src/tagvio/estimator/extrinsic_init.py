"""Cameras without a known pose on the body (``extrinsics_unknown``): T_b_c found from the data.

Until a camera of ``EstimatorConfig.extrinsics_unknown`` is initialized, its detections are held
back (counted as ``detections_held_extrinsics_unknown`` by the tag model) and
:meth:`StaticRegistry.camera <tagvio.estimator.statics.StaticRegistry.camera>` hides it from the
start-up and PnP. Each frame in which

- a camera of known pose sees a tag of known pose (a map tag, or one estimated already), so the
  frame's state is fixed by other measurements, and
- the unknown camera sees tags of known or estimated pose, whose PnP (IPPE on the largest, then
  refined on all its tags) reprojects within ``init_max_reproj_px``,

gives one sample ``T_b_c = T_w_b^-1 T_w_c``, with ``T_w_b`` the state's estimate after the
frame's update (whose corners must reproject within ``init_max_reproj_px`` too). Once
``N_SAMPLES`` samples agree (within ``AGREE_M`` / ``AGREE_RAD`` of their medoid, or twice the
translation error the sample's tags allow where that is larger, :func:`translation_sigma_m`; at least
``N_SAMPLES`` of them), their mean (rotation: the chordal mean) initializes the camera; it is then
estimated as a static parameter with a very weak prior (``UNKNOWN_EXTRINSIC_PRIOR_SIGMA``), like
an extrinsic of ``estimate_extrinsics`` otherwise (settling ``extrinsic_settle_s``).
"""

from __future__ import annotations

from collections import Counter
from typing import Any

import numpy as np
from numpy.typing import NDArray

from tagvio.estimator.config import EstimatorConfig
from tagvio.estimator.measurements import BuiltFactor, ModelHooks
from tagvio.estimator.pnp import check_corners, pnp_points, pnp_tag, reprojection_rms_px
from tagvio.estimator.statics import StaticRegistry
from tagvio.estimator.types import FrameMeasurements
from tagvio.geometry.camera import PinholeCamera
from tagvio.io.records import TagDetectionsMessage
from tagvio.io.tagmap import tag_corners

__all__ = ["AGREE_M", "AGREE_RAD", "MAX_SAMPLES", "N_SAMPLES", "ExtrinsicInitModel", "agreeing",
           "camera_pose_from_tags", "mean_pose", "translation_sigma_m"]

FloatArray = NDArray[np.float64]

N_SAMPLES = 5  # agreeing samples needed
MAX_SAMPLES = 20  # newest samples kept per camera
AGREE_M = 0.03  # m: a sample agrees with the medoid within this translation ...
AGREE_RAD = np.radians(2.0)  # ... and this rotation


def camera_pose_from_tags(
    camera: PinholeCamera, msg: TagDetectionsMessage, statics: StaticRegistry, min_side_px: float
) -> tuple[FloatArray, float, int] | None:
    """``(T_w_c, rms_px, n_tags)`` from the detections of tags of known or estimated pose in
    ``msg`` (IPPE on the largest, refined on all); None when there is none or PnP fails."""
    P_w: list[FloatArray] = []
    uv: list[FloatArray] = []
    largest: tuple[float, FloatArray, float, FloatArray] | None = None
    for det in msg.detections:
        c = np.asarray(det.corners, dtype=np.float64)
        if check_corners(c, min_side_px) is not None:
            continue
        key = (det.family, int(det.tag_id))
        T_w_t = statics.tag_pose(key)
        size = statics.tag_size(key)
        if T_w_t is None or size is None:
            continue
        P_w.append(tag_corners(size) @ T_w_t[:3, :3].T + T_w_t[:3, 3])
        uv.append(c)
        side = float(np.linalg.norm(np.roll(c, -1, axis=0) - c, axis=1).min())
        if largest is None or side > largest[0]:
            largest = (side, c, size, T_w_t)
    if largest is None:
        return None
    T_c_t = pnp_tag(camera, largest[1], largest[2])
    if T_c_t is None:
        return None
    T_c_w = T_c_t @ np.linalg.inv(largest[3])
    Pa, ua = np.concatenate(P_w), np.concatenate(uv)
    if len(P_w) > 1:
        refined = pnp_points(camera, Pa, ua, T_c_w)
        if refined is not None:
            T_c_w = refined
    rms = reprojection_rms_px(camera, T_c_w, Pa, ua)
    return np.asarray(np.linalg.inv(T_c_w)), rms, len(P_w)


def _rot_angle(R: FloatArray) -> float:
    return float(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))


def mean_pose(Ts: list[FloatArray]) -> FloatArray:
    """The mean of poses (4, 4): translations averaged, rotations by the chordal mean (the
    rotation nearest to the mean rotation matrix)."""
    M = np.mean([T[:3, :3] for T in Ts], axis=0)
    U, _, Vt = np.linalg.svd(M)
    R = U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt
    out = np.eye(4)
    out[:3, :3] = R
    out[:3, 3] = np.mean([T[:3, 3] for T in Ts], axis=0)
    return out


def translation_sigma_m(camera: PinholeCamera, msg: TagDetectionsMessage, statics: StaticRegistry,
                        T_w_c: FloatArray, sigma_px: float, min_side_px: float) -> float:
    """How far (m) a camera position from the tags of ``msg`` may be off with ``sigma_px`` corner
    noise: ``sigma_px * depth / side`` of its best-conditioned tag of known pose (a tag of
    ``side`` px at ``depth`` m gives its depth to about that; TagSLAM's test_8: 0.15 m tags at 2 m,
    35 px, put samples 4-6 cm apart)."""
    T_c_w = np.linalg.inv(T_w_c)
    best = np.inf
    for det in msg.detections:
        c = np.asarray(det.corners, dtype=np.float64)
        T_w_t = statics.tag_pose((det.family, int(det.tag_id)))
        if T_w_t is None or check_corners(c, min_side_px) is not None:
            continue
        side = float(np.linalg.norm(np.roll(c, -1, axis=0) - c, axis=1).mean())
        depth = float(np.linalg.norm(T_c_w[:3, :3] @ T_w_t[:3, 3] + T_c_w[:3, 3]))
        best = min(best, sigma_px * depth / max(side, 1e-6))
    return float(best) if np.isfinite(best) else 0.0


def agreeing(samples: list[FloatArray], tol_m: list[float] | None = None) -> list[FloatArray]:
    """The samples within ``AGREE_M`` / ``AGREE_RAD`` of their medoid (the sample with the
    smallest summed distance to the others, translation in m plus rotation in rad); a sample's
    translation within ``2 tol_m`` where that is larger (its own expected error,
    :func:`translation_sigma_m`)."""
    n = len(samples)
    d = np.zeros((n, n))
    for a in range(n):
        for b in range(a + 1, n):
            D = np.linalg.inv(samples[a]) @ samples[b]
            d[a, b] = d[b, a] = float(np.linalg.norm(D[:3, 3])) + _rot_angle(D[:3, :3])
    med = samples[int(np.argmin(d.sum(axis=1)))]
    tols = tol_m if tol_m is not None else [0.0] * n
    out = []
    for T, tol in zip(samples, tols):
        D = np.linalg.inv(med) @ T
        if np.linalg.norm(D[:3, 3]) <= max(AGREE_M, 2.0 * tol) and _rot_angle(D[:3, :3]) <= AGREE_RAD:
            out.append(T)
    return out


class ExtrinsicInitModel(ModelHooks):
    """The measurement-model hook that initializes the cameras of ``extrinsics_unknown`` (it
    builds no factor: :meth:`build` takes the frame's PnP poses of those cameras,
    :meth:`after_update` turns them into samples of T_b_c with the updated state)."""

    name = "extrinsic_init"

    def __init__(self, config: EstimatorConfig) -> None:
        self.config = config
        self.samples: dict[str, list[FloatArray]] = {}
        self._tols: dict[str, list[float]] = {}  # each sample's translation_sigma_m
        self._frame: tuple[int, list[tuple[str, FloatArray, float]]] | None = None

    def reset(self) -> None:
        self.samples = {}
        self._tols = {}
        self._frame = None

    def build(
        self,
        frame: FrameMeasurements,
        pose_key: int,
        T_w_b: FloatArray,
        statics: StaticRegistry,
        counts: Counter[str],
    ) -> list[BuiltFactor]:
        self._frame = None
        pending = [c for c in statics.extrinsics_pending if c in frame.tags]
        if not pending or not self._anchored(frame, statics):
            return []
        cfg = self.config
        found: list[tuple[str, FloatArray, float]] = []
        for cam in pending:
            cal = statics.calibration(cam)
            assert cal is not None
            res = camera_pose_from_tags(cal.camera, frame.tags[cam], statics, cfg.min_tag_side_px)
            if res is None:
                continue
            T_w_c, rms, _ = res
            if rms > cfg.init_max_reproj_px:
                counts["extrinsic_init_pnp_rejected"] += 1
                continue
            tol = translation_sigma_m(cal.camera, frame.tags[cam], statics, T_w_c, cfg.pixel_sigma_px,
                                      cfg.min_tag_side_px)
            found.append((cam, T_w_c, tol))
        if found:
            self._frame = (pose_key, found)
        return []

    def _anchored(self, frame: FrameMeasurements, statics: StaticRegistry) -> bool:
        """Whether a camera of known pose sees a tag of known (or estimated) pose in ``frame``."""
        for cam, msg in frame.tags.items():
            if not statics.extrinsic_known(cam) or statics.camera(cam) is None:
                continue
            if any(statics.tag_pose((d.family, int(d.tag_id))) is not None for d in msg.detections):
                return True
        return False

    def after_update(self, window: Any, t_ns: int, statics: StaticRegistry, counts: Counter[str]) -> None:
        if self._frame is None:
            return
        pose_key, found = self._frame
        self._frame = None
        if not window.values.exists(pose_key):
            return
        if window.corner_rms_px(pose_key) > self.config.init_max_reproj_px:
            counts["extrinsic_init_state_rejected"] += 1
            return
        T_w_b = window.values.atPose3(pose_key).matrix()
        for cam, T_w_c, tol in found:
            buf = self.samples.setdefault(cam, [])
            tols = self._tols.setdefault(cam, [])
            buf.append(np.linalg.inv(T_w_b) @ T_w_c)
            tols.append(tol)
            counts["extrinsic_init_samples"] += 1
            del buf[:-MAX_SAMPLES], tols[:-MAX_SAMPLES]
            if len(buf) < N_SAMPLES:
                continue
            good = agreeing(buf, tols)
            if len(good) >= N_SAMPLES:
                statics.set_unknown_extrinsic(cam, mean_pose(good))
                counts["extrinsics_initialized"] += 1
                del self.samples[cam], self._tols[cam]
