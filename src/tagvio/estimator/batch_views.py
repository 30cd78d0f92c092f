"""The full batch's missing views: detections of the batch's states that the moving horizon
estimator could not use when their frame came, and that the batch can.

The moving horizon estimator builds a frame's corner factors with what it knows at that frame:
a camera of ``extrinsics_unknown`` whose pose is not found yet has its detections held back
(``detections_held_extrinsics_unknown``), and a tag created later keeps only the sightings of
states still in the window (``tag_sightings_late_dropped``). The full batch solves every state at
once: at the end of the pass those cameras and tags are known, so each such detection is a view
the batch can fit. :func:`missing_views` makes them, per (state, camera) one
:class:`~tagvio.estimator.tag_factor.TagCornerFactorData` with the detections no history factor
has, against the statics' variables (the extrinsics and tags found later) and constants.

Measured on TagSLAM's test_8 (four cameras, three of them found from the data): 395 detections
of cameras 1-3 in its first 35 frames were not in the batch, whose states there were fitted to
camera 0's few small tags and reprojected the other cameras' tags at up to 19 px.

Left out: frames without a state (nothing to attach to), cameras and tags still unknown at the
end, detections the estimator's rules reject (``min_tag_side_px``, duplicates), and every view
where a camera-IMU time offset is estimated (its factor needs the state's rate term).
"""

from __future__ import annotations

from collections.abc import Iterable

import gtsam
import numpy as np
from numpy.typing import NDArray

from tagvio.estimator.config import EstimatorConfig
from tagvio.estimator.keys import X
from tagvio.estimator.pnp import check_corners
from tagvio.estimator.statics import StaticRegistry
from tagvio.estimator.tag_factor import TagCornerFactorData
from tagvio.estimator.types import FrameMeasurements
from tagvio.estimator.window import FactorRecord
from tagvio.io.tagmap import tag_corners

__all__ = ["missing_views"]

FloatArray = NDArray[np.float64]


def _detection_id(pose_key: int, corners: FloatArray) -> tuple[int, bytes]:
    """A detection told apart by its state and its corners as measured."""
    return pose_key, np.ascontiguousarray(np.asarray(corners, dtype=np.float64).reshape(4, 2)).tobytes()


def _known(records: Iterable[FactorRecord]) -> set[tuple[int, bytes]]:
    """The detections the history's corner factors hold."""
    out: set[tuple[int, bytes]] = set()
    for r in records:
        d = r.tag_data
        if d is None:
            continue
        for m in range(len(d.tag_T_w_t)):
            uv = d.uv[d.tag_slot == m]
            if uv.shape == (4, 2):
                out.add(_detection_id(d.pose_key, uv))
    return out


def missing_views(frames: Iterable[FrameMeasurements], slots: Iterable[tuple[int, int]],
                  records: list[FactorRecord], statics: StaticRegistry, values: gtsam.Values,
                  config: EstimatorConfig) -> list[TagCornerFactorData]:
    """The views of the states ``slots`` ((index, t_ns)) in ``frames`` that no corner factor of
    ``records`` holds and whose camera and tag ``statics`` know at ``values`` (module docstring)."""
    if config.estimate_time_offset:
        return []
    by_t = {f.t_ns: f for f in frames}
    have = _known(records)
    ext_keys = statics.extrinsic_keys
    out: list[TagCornerFactorData] = []
    for i, t_ns in slots:
        frame = by_t.get(t_ns)
        pose_key = X(i)
        if frame is None or not values.exists(pose_key):
            continue
        for cam_name in sorted(frame.tags):
            cal = statics.camera(cam_name)
            if cal is None:
                continue
            estimated = cam_name in config.estimate_extrinsics or cam_name in config.extrinsics_unknown
            if estimated and cam_name not in ext_keys:
                continue  # never used by the estimator: no variable
            ext_key, T_b_c = statics.extrinsic(cam_name)
            if ext_key is not None and not values.exists(ext_key):
                continue
            intr_key = statics.intrinsics(cam_name) if cam_name in config.estimate_intrinsics else None
            if intr_key is not None and not values.exists(intr_key):
                continue
            uv: list[FloatArray] = []
            P: list[FloatArray] = []
            idx: list[int] = []
            tag_T: list[FloatArray | None] = []
            tag_k: list[int | None] = []
            seen: set[tuple[str, int]] = set()
            for det in frame.tags[cam_name].detections:
                corners = np.asarray(det.corners, dtype=np.float64)
                key = (det.family, int(det.tag_id))
                if key in seen or check_corners(corners, config.min_tag_side_px) is not None:
                    continue
                seen.add(key)
                if _detection_id(pose_key, corners) in have:
                    continue
                slot = statics.tag(key)
                if slot is None:
                    continue
                if slot.key is not None and values.exists(slot.key):
                    T_w_t, k = None, slot.key
                elif slot.key is None and slot.T_w_t is not None and not statics.is_prior_tag(key):
                    T_w_t, k = slot.T_w_t, None
                else:  # a prior tag without its variable: not estimated by this batch
                    continue
                idx.extend([len(tag_T)] * 4)
                tag_T.append(T_w_t)
                tag_k.append(k)
                uv.append(corners)
                P.append(tag_corners(slot.size))
            if not uv:
                continue
            out.append(TagCornerFactorData(
                camera=cal.camera, uv=np.concatenate(uv), P_t=np.concatenate(P),
                tag_slot=np.asarray(idx, dtype=np.int64), tag_T_w_t=tuple(tag_T), tag_keys=tuple(tag_k),
                T_b_c=T_b_c, extrinsic_key=ext_key, pose_key=pose_key, time_offset=None,
                intrinsics_key=intr_key,
            ))
    return out
