"""The visual-inertial calibration: the estimator's full batch over IMU and target corners.

Started from the camera-only calibration (intrinsics, camera-camera poses) and the hand-eye
rotation and time offset (:mod:`tagvio.calibration.handeye`; the camera-IMU translation starts
at zero, as Kalibr's, or at a given guess), with every camera's intrinsics and extrinsics
``T_b_c`` and, where asked, the shared time offset as static parameters under weak priors
(:data:`PRIOR_*`: wide enough that the data decide), the target's tags fixed, gravity's
direction in the target frame estimated (``tag_map_gravity_aligned: false``). The result holds
the batch's marginal covariances of those parameters.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from tagvio.estimator.batch import BatchResult, run_full_batch
from tagvio.estimator.config import EstimatorConfig
from tagvio.estimator.types import FrameMeasurements
from tagvio.geometry.camera import PinholeCamera
from tagvio.io.calibration import CameraCalibration, ImuCalibration, SensorRig
from tagvio.io.records import ImuData
from tagvio.io.tagmap import TagMap

__all__ = [
    "PREPASS_KEYFRAME_INTERVAL_S",
    "PRIOR_DIST",
    "PRIOR_POS_M",
    "PRIOR_PX",
    "PRIOR_ROT_RAD",
    "PRIOR_TIME_S",
    "ViSolution",
    "solve_visual_inertial",
]

FloatArray = NDArray[np.float64]

PRIOR_PX = 100.0  # prior sigma of fx, fy, cx, cy around the camera-only calibration (px)
PRIOR_DIST = 1.0  # ... of each distortion coefficient
PRIOR_ROT_RAD = 0.5  # prior sigma of T_b_c's rotation around the hand-eye start (rad)
PRIOR_POS_M = 0.5  # ... of its translation (m)
PRIOR_TIME_S = 0.05  # prior sigma of the time offset around the correlation's start (s)
#: the estimator's pass before the batch keeps the last frames (no keyframe spacing): its only
#: job is the batch's start, and on a 60 s stereo recording it took half the time (15.8 -> 8.9 s)
#: for the same batch solution (to 4e-10 in T_b_c)
PREPASS_KEYFRAME_INTERVAL_S = 0.0
#: a remainder of the time offset beyond this (s) re-stamps the frames and solves again
RESTAMP_S = 1e-3
RESTAMP_PASSES = 2  # at most this many more solves


@dataclass(frozen=True)
class ViSolution:
    """``rig`` (the calibrated cameras: intrinsics, ``T_b_c``, ``timeshift_ns``), ``time_offset_s``
    (None when not estimated), ``batch`` (the estimator's result: states, counts, covariances)."""

    rig: SensorRig
    time_offset_s: float | None
    batch: BatchResult


def solve_visual_inertial(
    imu_cal: ImuCalibration,
    cameras: dict[str, PinholeCamera],
    T_b_c: dict[str, FloatArray],
    rates_hz: dict[str, float],
    tag_map: TagMap,
    imu: ImuData,
    frames: list[FrameMeasurements],
    *,
    time_offset_s: float,
    estimate_time_offset: bool,
    pixel_sigma_px: float,
    base: EstimatorConfig | None = None,
    joint_intrinsics: bool = False,
) -> ViSolution:
    """The full batch from the given start; ``time_offset_s`` is the start (and, without
    ``estimate_time_offset``, the value used) of ``t_d`` (t_imu = t_cam + t_d)."""
    names = sorted(cameras)
    rig = SensorRig(
        imu_cal,
        tuple(CameraCalibration(c, cameras[c], np.asarray(T_b_c[c]), rates_hz.get(c, 20.0)) for c in names),
    )
    cfg = replace(
        base or EstimatorConfig(),
        estimate_extrinsics=tuple(names),
        extrinsic_prior_sigma_rot_rad=PRIOR_ROT_RAD,
        extrinsic_prior_sigma_pos_m=PRIOR_POS_M,
        estimate_intrinsics=tuple(names) if joint_intrinsics else (),
        intrinsics_prior_sigma_px=PRIOR_PX,
        intrinsics_prior_sigma_dist=PRIOR_DIST,
        estimate_time_offset=estimate_time_offset,
        time_offset_s=0.0,  # the remainder beyond the frames' shift
        time_offset_sigma_s=PRIOR_TIME_S,
        tag_map_gravity_aligned=False,
        estimate_unknown_tags=False,
        keyframe_interval_s=PREPASS_KEYFRAME_INTERVAL_S,
        pixel_sigma_px=float(pixel_sigma_px),
    )
    # The frames go onto the IMU clock at the start's offset; the batch estimates the remainder
    # (first order in it: the corners' pose is the state's moved by the remainder times the body
    # twist). Where the remainder is large, the frames are re-stamped by it and solved again, so
    # that the first-order model's error (half the acceleration times the remainder squared; a
    # 12 ms offset solved from 0 put T_b_c 3.5 mm / 0.07 deg off on the simulator's exact sweep)
    # vanishes: it falls with the remainder squared.
    shift = float(time_offset_s)
    passes = 1 + (RESTAMP_PASSES if estimate_time_offset else 0)
    for k in range(passes):
        shifted = [replace(f, t_ns=f.t_ns + round(shift * 1e9)) for f in frames] if shift else frames
        res = run_full_batch(rig, tag_map, imu, shifted, cfg, covariances=True)
        st = res.static
        rest = next(iter(st.time_offset_s.values())) if estimate_time_offset and st.time_offset_s else None
        if rest is None or abs(rest) <= RESTAMP_S or k == passes - 1:
            break
        shift += rest
        start = {c: cameras[c].with_params(st.intrinsics[c]) if c in st.intrinsics else cameras[c]
                 for c in names}
        rig = SensorRig(imu_cal, tuple(
            CameraCalibration(c, start[c], np.asarray(st.T_b_c[c]), rates_hz.get(c, 20.0)) for c in names))
    td = shift + rest if rest is not None else None
    total = td if td is not None else shift
    cams = tuple(
        CameraCalibration(
            c,
            cameras[c].with_params(st.intrinsics[c]) if c in st.intrinsics else cameras[c],
            np.asarray(st.T_b_c[c]),
            rates_hz.get(c, 20.0),
            round(total * 1e9),
        )
        for c in names
    )
    return ViSolution(SensorRig(imu_cal, cams), td, res)
