"""``tagvio calibrate``: camera intrinsics, camera-camera and camera-IMU extrinsics and the time
offset from one recording of a target (the parser imports nothing heavy: the command does)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

EPILOG = """\
examples:
  tagvio calibrate data/calib --target aprilgrid.yaml --out calib/ --time-offset
  tagvio calibrate data/calib --target aprilgrid.yaml --out calib/ --no-imu --cameras cam0,cam1
  tagvio calibrate data/calib.bag --target tags.yaml --out calib/ --models pinhole-equi

outputs in --out: camchain.yaml (cameras), camchain-imucam.yaml (with the IMU: T_cam_imu,
timeshift_cam_imu), results.txt (Kalibr's layout, with standard deviations), calibration.json,
report.html (docs/calibration.md says how to read it).
"""


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "calibrate",
        help="calibrate cameras (intrinsics, camera-camera) and camera-IMU extrinsics and time offset",
        description=(
            "Calibrate from one recording of a target (a Kalibr aprilgrid.yaml or a tags.yaml): camera "
            "intrinsics and camera-camera poses from nothing but the image size, then with the IMU the "
            "camera-IMU extrinsics (and with --time-offset the time offset) in one full batch. PATH is "
            "read as tagvio run reads it (EuRoC folder or bag; images, whose tags are detected, or "
            "recorded tag detections); the calibration files' intrinsics and extrinsics are not used."
        ),
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("path", type=Path, metavar="PATH", help="EuRoC dataset folder or bag")
    p.add_argument(
        "--target",
        type=Path,
        required=True,
        metavar="FILE",
        help="the target: Kalibr's aprilgrid.yaml (target_type: aprilgrid) or a tags.yaml tag map",
    )
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    p.add_argument(
        "--cameras",
        default=None,
        metavar="LIST",
        help="cameras to calibrate, comma-separated (default: all); the first is the reference",
    )
    p.add_argument(
        "--models",
        default=None,
        metavar="LIST",
        help="camera models, one for all or one per camera: pinhole-radtan (default), "
        "pinhole-equi, pinhole-none",
    )
    p.add_argument("--calibration", type=Path, default=None, metavar="FILE",
                   help="a Kalibr camchain.yaml for the image sizes and rates (as tagvio run's; needed for a "
                   "bag without side-car calibration; its intrinsics and extrinsics are not used)")
    p.add_argument("--imu-calibration", type=Path, default=None, metavar="FILE",
                   help="a Kalibr imu.yaml: the IMU's noise densities (as tagvio run's)")
    p.add_argument("--topics", nargs="+", default=None, metavar="KEY=TOPIC",
                   help="bag topics, as tagvio run's: imu=/imu0 cam0=/cam0/image_raw cam0.tags=/cam0/tags")
    p.add_argument("--no-imu", action="store_true", help="calibrate the cameras only")
    p.add_argument(
        "--time-offset",
        action="store_true",
        help="estimate the camera-IMU time offset (Kalibr's timeshift_cam_imu; up to +-100 ms)",
    )
    p.add_argument(
        "--imu-intrinsics",
        action="store_true",
        help="estimate IMU scale and misalignment (not supported yet: refused)",
    )
    p.add_argument("--joint-intrinsics", action="store_true",
                   help="estimate the camera intrinsics again in the visual-inertial batch (default: the "
                   "camera-only fit's, as Kalibr's camera-IMU calibration; about 5x slower)")
    p.add_argument("--no-report", action="store_true", help="do not write report.html")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from tagvio.errors import ConfigError

    if args.imu_intrinsics:
        raise ConfigError(
            "--imu-intrinsics is not supported yet: tagvio calibrate estimates camera intrinsics, "
            "camera-camera and camera-IMU extrinsics and the time offset; calibrate the IMU's "
            "scale and misalignment elsewhere (e.g. Kalibr's scale-misalignment model) for now"
        )
    if args.no_imu and args.time_offset:
        raise ConfigError("--time-offset needs the IMU: drop --no-imu, or drop --time-offset")
    from tagvio.calibration.calibrate import CalibrationOptions, calibrate, parse_models, read_recording
    from tagvio.calibration.outputs import report_data, write_outputs

    cameras = tuple(c.strip() for c in args.cameras.split(",") if c.strip()) if args.cameras else None
    rec = read_recording(args.path, args.target, cameras, calibration=args.calibration,
                         imu_calibration=args.imu_calibration, topics=args.topics)
    models = parse_models(args.models, rec.cameras)
    opts = CalibrationOptions(models=models, imu=not args.no_imu, time_offset=args.time_offset,
                              joint_intrinsics=args.joint_intrinsics)
    result = calibrate(rec.rig, rec.tag_map, rec.frames, rec.imu, rec.cameras, opts)
    paths = write_outputs(result, args.out, str(args.target), rec.grid)
    if not args.no_report:
        from tagvio.cli.calibrate_report import write_report

        paths.append(
            write_report(Path(args.out) / "report.html", result, report_data(result, rec.imu), str(args.path))
        )
    for c in result.rig.cameras:
        cam = c.camera
        print(
            f"{c.name}: fx {cam.fx:.3f} fy {cam.fy:.3f} cx {cam.cx:.3f} cy {cam.cy:.3f} "
            f"{cam.distortion} {[round(k, 6) for k in cam.dist_coeffs]}; "
            f"{len(result.views[c.name])} views, RMS {result.cameras.rms_px[c.name]:.3f} px"
        )
    if result.vi is not None:
        b = result.vi.batch
        td = result.vi.time_offset_s
        print(
            f"visual-inertial batch: {len(b.states)} states, RMS {b.reprojection_rms_px:.3f} px, "
            f"{'converged' if b.converged else 'not converged: ' + b.stop_reason}"
            + (f", time offset {td * 1e3:+.3f} ms" if td is not None else "")
        )
    for w in result.warnings:
        print(f"warning: {w}")
    print(f"wrote {', '.join(p.name for p in paths)} to {args.out} in {result.timing_s['total']:.1f} s")
    return 0
