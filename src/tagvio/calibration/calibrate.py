"""``tagvio calibrate``'s library side: read a recording of a target, calibrate, say what is weak.

1. :func:`read_recording`: the recording as ``tagvio run`` reads it (EuRoC folder or bag, images
   with the tags detected or recorded detections; :func:`tagvio.pipeline.setup.prepare_run`),
   the camera stamps as recorded (a calibration's ``timeshift_cam_imu`` is not applied: the
   offset is what is calibrated), the IMU samples.
2. :func:`calibrate`: the start from nothing (:mod:`tagvio.calibration.start`), the camera-only
   bundle adjustment (:mod:`tagvio.calibration.camera_ba`), with an IMU the hand-eye rotation
   and time offset (:mod:`tagvio.calibration.handeye`) and the estimator's full batch
   (:mod:`tagvio.calibration.visual_inertial`), and the warnings (:func:`warnings_of`).
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from tagvio.calibration.camera_ba import CameraSolution, solve_cameras
from tagvio.calibration.handeye import HandEye, hand_eye
from tagvio.calibration.start import CameraStart, start_cameras
from tagvio.calibration.views import COVERAGE_CELLS, TargetView, empty_cells, target_views
from tagvio.calibration.visual_inertial import ViSolution, solve_visual_inertial
from tagvio.errors import ConfigError
from tagvio.estimator.types import FrameMeasurements
from tagvio.geometry.camera import Distortion, PinholeCamera
from tagvio.geometry.lie import se3_inv
from tagvio.io.aprilgrid import AprilGrid
from tagvio.io.calibration import CameraCalibration, SensorRig
from tagvio.io.records import ImuData, ImuSample
from tagvio.io.tagmap import TagMap, read_target

__all__ = [
    "MODELS",
    "CalibrationOptions",
    "CalibrationResult",
    "Recording",
    "calibrate",
    "parse_models",
    "read_recording",
    "warnings_of",
]

FloatArray = NDArray[np.float64]

#: ``--models`` names (Kalibr's ``pinhole-radtan`` and ``pinhole-equi``) and tagvio's distortion.
MODELS: dict[str, Distortion] = {
    "pinhole-radtan": "radtan",
    "pinhole-equi": "equidistant",
    "pinhole-equidistant": "equidistant",
    "pinhole-none": "none",
}
MIN_FRAMES_WARN = 30  # a camera seeing the target in fewer frames is warned about
MIN_EXCITATION_RAD_S = 0.1  # a rotation rate spread below this about a body axis: poorly excited


@dataclass(frozen=True)
class Recording:
    """What a calibration reads: the ``rig`` of the files (image sizes, rates, IMU noise; its
    intrinsics and extrinsics are not used), the target's ``tag_map`` (and ``grid`` when it is a
    Kalibr AprilGrid), the ``frames`` (tag detections, camera clock), the ``imu`` or None."""

    path: Path
    rig: SensorRig
    tag_map: TagMap
    grid: AprilGrid | None
    frames: list[FrameMeasurements]
    imu: ImuData | None
    cameras: tuple[str, ...]
    detections: dict[str, str]


@dataclass(frozen=True)
class CalibrationOptions:
    """``models`` per camera (tagvio's distortion names); ``imu``: calibrate the camera-IMU
    extrinsics (needs an IMU); ``time_offset``: estimate the camera-IMU time offset;
    ``outlier_k``: the camera-only fit leaves out corners beyond this many RMS errors (None: none);
    ``joint_intrinsics``: estimate the intrinsics again in the visual-inertial batch (by default
    they stay the camera-only fit's, as Kalibr's camera-IMU calibration keeps the camchain's: the
    IMU adds little about them, and the batch runs about 5 times faster)."""

    models: dict[str, Distortion] = field(default_factory=dict)
    imu: bool = True
    time_offset: bool = False
    outlier_k: float | None = 5.0
    joint_intrinsics: bool = False


@dataclass(frozen=True)
class CalibrationResult:
    """The calibration: ``rig`` (the calibrated cameras, ``T_b_c`` from the IMU, or from cam0
    without one), the stages' results, ``views`` per camera, ``counts``, ``warnings``, ``timing_s``."""

    rig: SensorRig
    cameras: CameraSolution
    start: CameraStart
    hand_eye: HandEye | None
    vi: ViSolution | None
    views: dict[str, list[TargetView]]
    counts: dict[str, int]
    warnings: tuple[str, ...]
    timing_s: dict[str, float]


def parse_models(
    text: str | None, cameras: tuple[str, ...], option: str = "--models"
) -> dict[str, Distortion]:
    """``--models pinhole-radtan,pinhole-equi`` (one per camera, or one for all) -> per camera."""
    if text is None:
        return {c: "radtan" for c in cameras}
    names = [t.strip() for t in text.split(",") if t.strip()]
    for n in names:
        if n not in MODELS:
            raise ConfigError(
                f"{option}: unknown camera model {n!r}; use one of {', '.join(MODELS)} (Kalibr's names)"
            )
    if len(names) == 1:
        names = names * len(cameras)
    if len(names) != len(cameras):
        raise ConfigError(
            f"{option}: {len(names)} models for {len(cameras)} cameras ({', '.join(cameras)}); "
            "give one model for all or one per camera"
        )
    return {c: MODELS[n] for c, n in zip(cameras, names)}


def read_recording(
    path: str | Path,
    target: str | Path,
    cameras: tuple[str, ...] | None = None,
    *,
    calibration: Path | None = None,
    imu_calibration: Path | None = None,
    topics: list[str] | None = None,
) -> Recording:
    """Open ``path`` with the target file ``target`` (a Kalibr ``aprilgrid.yaml`` or a ``tags.yaml``);
    ``calibration`` / ``imu_calibration`` / ``topics``: ``tagvio run``'s ``--calibration``,
    ``--imu-calibration`` and ``--topics`` (a camchain for the image sizes, the IMU's noise)."""
    from tagvio.pipeline.config import RunConfig
    from tagvio.pipeline.frames import FrameAssembler
    from tagvio.pipeline.measure import FrameFrontend, MeasuredFrame, measurement_stream
    from tagvio.pipeline.setup import prepare_run

    tag_map, grid = read_target(target)
    from tagvio.pipeline.config_sections import parse_topics

    cfg = RunConfig().with_overrides(
        cameras=cameras,
        tag_map=Path(target),
        calibration=calibration,
        imu_calibration=imu_calibration,
        topics=parse_topics(topics) if topics else None,
    )
    setup = prepare_run(path, cfg)
    frontend = FrameFrontend(setup)
    assembler = FrameAssembler(
        setup.cameras,
        [c for c, v in setup.detections.items() if v == "file"],
        tolerance_ns=round(cfg.source.sync_tolerance_ms * 1e6),
        wait_for_imu=setup.use_imu,
        timeshift_ns={c: 0 for c in setup.cameras},
        stamp_camera=cfg.source.frame_time_camera,
    )
    frames: list[FrameMeasurements] = []
    imu: list[ImuSample] = []
    for item in measurement_stream(setup, assembler, frontend):
        if isinstance(item, MeasuredFrame):
            frames.append(item.measurements)
        else:
            imu.append(item)
    data = None
    if imu:
        data = ImuData(
            np.array([s.t_ns for s in imu], dtype=np.int64),
            np.array([s.gyro for s in imu]),
            np.array([s.accel for s in imu]),
        )
    return Recording(
        Path(path), setup.rig, tag_map, grid, frames, data, tuple(setup.cameras), dict(setup.detections)
    )


def calibrate(
    rig: SensorRig,
    tag_map: TagMap,
    frames: list[FrameMeasurements],
    imu: ImuData | None,
    cameras: tuple[str, ...],
    options: CalibrationOptions | None = None,
    given: dict[str, PinholeCamera] | None = None,
) -> CalibrationResult:
    """Calibrate ``cameras`` (the first is the reference) of ``rig`` (image sizes, rates, the IMU's
    noise) from ``frames``; ``given``: intrinsics to start from instead of nothing."""
    opts = options or CalibrationOptions()
    counts: Counter[str] = Counter()
    timing: dict[str, float] = {}
    t0 = time.perf_counter()
    views = target_views(frames, tag_map, cameras, counts=counts)
    cal = {c.name: c for c in rig.cameras}
    sizes = {c: (cal[c].camera.width, cal[c].camera.height) for c in cameras}
    models = {c: opts.models.get(c, "radtan") for c in cameras}
    start = start_cameras(views, sizes, models, counts, given)
    timing["start"] = time.perf_counter() - t0
    t1 = time.perf_counter()
    cams = solve_cameras(start.views, start.cameras, start.T_c_c0, start.T_c0_t, outlier_k=opts.outlier_k)
    timing["cameras"] = time.perf_counter() - t1
    he: HandEye | None = None
    vi: ViSolution | None = None
    if opts.imu:
        if imu is None or rig.imu is None:
            raise ConfigError(
                "the recording has no IMU (or no IMU calibration with its noise densities); "
                "give --no-imu to calibrate the cameras only"
            )
        t2 = time.perf_counter()
        # the offset is always looked for (the rotation is fitted there); used only with time_offset
        he = hand_eye(_ref_poses(cams, start, cameras[0]), imu, estimate_offset=True)
        timing["hand_eye"] = time.perf_counter() - t2
        T_b_c0 = np.eye(4)
        T_b_c0[:3, :3] = he.R_b_c
        T_b_c = {c: T_b_c0 @ np.linalg.inv(cams.T_c_c0[c]) for c in cameras}
        t3 = time.perf_counter()
        vi = solve_visual_inertial(
            rig.imu,
            cams.cameras,
            T_b_c,
            {c: cal[c].rate_hz for c in cameras},
            tag_map,
            imu,
            frames,
            time_offset_s=he.time_offset_s if opts.time_offset else 0.0,
            estimate_time_offset=opts.time_offset,
            pixel_sigma_px=max(cams.sigma_px, 0.05),
            joint_intrinsics=opts.joint_intrinsics,
        )
        timing["visual_inertial"] = time.perf_counter() - t3
        out_rig = vi.rig
    else:
        out_rig = SensorRig(
            None,
            tuple(
                CameraCalibration(c, cams.cameras[c], se3_inv(cams.T_c_c0[c]), cal[c].rate_hz)
                for c in cameras
            ),
        )
    timing["total"] = time.perf_counter() - t0
    result = CalibrationResult(out_rig, cams, start, he, vi, start.views, dict(counts), (), timing)
    return CalibrationResult(
        out_rig, cams, start, he, vi, start.views, dict(counts), warnings_of(result), timing
    )


def _ref_poses(cams: CameraSolution, start: CameraStart, ref: str) -> dict[int, FloatArray]:
    """The reference camera's target poses at the stamps it saw the target itself."""
    seen = {v.t_ns for v in start.views[ref]}
    return {t: T for t, T in cams.T_c0_t.items() if t in seen}


def warnings_of(r: CalibrationResult) -> tuple[str, ...]:
    """What the recording does not support well: few views, outliers, poor rotation excitation,
    large standard deviations, a batch that did not converge."""
    out: list[str] = []
    for c, vs in r.views.items():
        if len(vs) < MIN_FRAMES_WARN:
            out.append(
                f"{c} saw the target in {len(vs)} frames only (fewer than {MIN_FRAMES_WARN}): its "
                "intrinsics rest on few views; record the target from more viewpoints"
            )
    cells = COVERAGE_CELLS[0] * COVERAGE_CELLS[1]
    for cal in r.rig.cameras:
        uv = np.concatenate([v.uv for v in r.views[cal.name]]) if r.views[cal.name] else np.zeros((0, 2))
        empty = empty_cells(uv, cal.camera.width, cal.camera.height)
        if empty > cells // 4:
            out.append(
                f"{cal.name}: {empty} of {cells} image cells saw no target corner (report.html's coverage "
                "plot): the distortion there is extrapolated; bring the target to the image's edges"
            )
    if r.cameras.rejected:
        n = sum(len(v.uv) for vs in r.views.values() for v in vs)
        out.append(
            f"{r.cameras.rejected} of {n} corners reprojected beyond 5x the RMS error and were left "
            "out (outliers: motion blur, a misdetected tag)"
        )
    if not r.cameras.converged:
        out.append("the camera-only bundle adjustment did not converge in its iterations")
    if r.hand_eye is not None:
        weak = [a for a, s in zip("xyz", r.hand_eye.excitation_rad_s) if s < MIN_EXCITATION_RAD_S]
        if weak:
            out.append(
                f"poor rotation excitation about the IMU's {', '.join(weak)} axis: the rotation rate "
                f"about it varies by {min(r.hand_eye.excitation_rad_s):.3f} rad/s only (rotate the rig "
                "about all three axes)"
            )
        if r.vi is not None and r.vi.time_offset_s is None and abs(r.hand_eye.time_offset_s) > 0.005:
            out.append(
                f"camera and gyroscope rates line up best with the camera clock "
                f"{1e3 * r.hand_eye.time_offset_s:+.1f} ms off the IMU's, but the time offset was not "
                "estimated: give --time-offset"
            )
        if r.hand_eye.correlation < 0.9:
            out.append(
                f"camera and gyroscope rotation rates correlate poorly ({r.hand_eye.correlation:.2f}): "
                "check the IMU topic, its units and the time stamps"
            )
    if r.vi is not None:
        b = r.vi.batch
        if not b.converged:
            out.append(f"the visual-inertial batch did not converge: {b.stop_reason}")
        if b.counts.get("batch_detections_rejected"):
            out.append(
                f"{b.counts['batch_detections_rejected']} tag detections reprojected beyond the batch's "
                "outlier threshold and were left out"
            )
    return tuple(out)
