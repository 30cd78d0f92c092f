"""The calibration's files: Kalibr's ``camchain.yaml`` / ``camchain-imucam.yaml``, a
``results.txt`` like Kalibr's, ``calibration.json`` (every number, with standard deviations), and
the data the report plots (:func:`report_data`: residuals, coverage, IMU residuals over time).

Standard deviations: with an IMU those of the visual-inertial batch's marginal covariances
(gtsam local coordinates: ``T_b_c``'s rotation in rad and translation in m about the camera's
axes, right perturbation), without one the camera-only fit's (``T_c_c0``'s about the camera's
axes, left perturbation).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from tagvio.calibration.calibrate import CalibrationResult
from tagvio.geometry.lie import se3_inv, so3_log
from tagvio.io.aprilgrid import AprilGrid
from tagvio.io.kalibr import write_kalibr_camchain
from tagvio.io.records import ImuData
from tagvio.io.yamlio import write_text_atomic

__all__ = ["ReportData", "camera_std", "report_data", "write_outputs"]

FloatArray = NDArray[np.float64]


def camera_std(r: CalibrationResult) -> dict[str, dict[str, list[float]]]:
    """Per camera the standard deviations: ``intrinsics`` (model order) and ``T_b_c`` (6,:
    rotation rad, translation m) with an IMU, else ``T_c_c0`` for the cameras after the first."""
    out: dict[str, dict[str, list[float]]] = {}
    cov = r.vi.batch.covariances if r.vi is not None else {}
    for cal in r.rig.cameras:
        c = cal.name
        d: dict[str, list[float]] = {}
        if f"intrinsics:{c}" in cov:
            d["intrinsics"] = np.sqrt(np.clip(np.diag(cov[f"intrinsics:{c}"]), 0, None)).tolist()
        else:
            d["intrinsics"] = r.cameras.std[c]["intrinsics"].tolist()
        if f"T_b_c:{c}" in cov:
            d["T_b_c"] = np.sqrt(np.clip(np.diag(cov[f"T_b_c:{c}"]), 0, None)).tolist()
        elif "T_c_c0" in r.cameras.std[c]:
            d["T_c_c0"] = r.cameras.std[c]["T_c_c0"].tolist()
        out[c] = d
    return out


def _time_offset_std(r: CalibrationResult) -> float | None:
    if r.vi is None or "time_offset" not in r.vi.batch.covariances:
        return None
    return float(np.sqrt(r.vi.batch.covariances["time_offset"].ravel()[0]))


def _stats(e: FloatArray) -> str:
    n = np.linalg.norm(e, axis=1) if len(e) else np.zeros(0)
    if not len(n):
        return "no corners"
    rms = np.sqrt(np.mean(n**2))
    return f"mean {np.mean(n):.6f}, median {np.median(n):.6f}, std: {np.std(n):.6f}, rms {rms:.6f}"


def _matrix(T: FloatArray) -> str:
    return "\n".join("[" + " ".join(f"{v: .8f}" for v in row) + "]" for row in T)


def results_text(r: CalibrationResult, target: str, grid: AprilGrid | None) -> str:
    """``results.txt`` (Kalibr's sections: residuals, transformations, time shifts, the cameras
    and the target), with standard deviations."""
    std = camera_std(r)
    lines = ["Calibration results", "===================", "", "Residuals", "----------------------------"]
    for c in r.rig.cameras:
        _, _, e, used = r.cameras.errors[c.name]
        lines.append(f"Reprojection error ({c.name}) [px]:     {_stats(e[used])}")
    if r.vi is not None:
        lines.append(
            f"Reprojection error, visual-inertial batch, all cameras [px]: rms "
            f"{r.vi.batch.reprojection_rms_px:.6f}"
        )
    lines.append("")
    names = [c.name for c in r.rig.cameras]
    prev: FloatArray | None = None
    for c in r.rig.cameras:
        T_c_b: FloatArray = se3_inv(c.T_b_c)
        if r.vi is None and prev is None:  # camera-only: the reference camera has no transformation
            prev = T_c_b
            continue
        lines += [f"Transformation ({c.name}):", "-----------------------"]
        if r.vi is not None:
            lines += [
                "T_ci:  (imu0 to " + c.name + "): ",
                _matrix(T_c_b),
                "",
                f"T_ic:  ({c.name} to imu0): ",
                _matrix(c.T_b_c),
                "",
                f"timeshift {c.name} to imu0: [s] (t_imu = t_cam + shift)",
                f"{c.timeshift_ns * 1e-9:.9f}",
            ]
            s = _time_offset_std(r)
            if s is not None:
                lines.append(f"  std: {s:.9f}")
            else:
                lines.append("  (not estimated: give --time-offset)")
            if "T_b_c" in std[c.name]:
                sd = std[c.name]["T_b_c"]
                lines.append(
                    f"  std rotation [deg]: {np.degrees(sd[:3]).round(5).tolist()}, translation [m]: "
                    f"{np.round(sd[3:], 6).tolist()}"
                )
        if prev is not None:
            lines += [
                f"T_cn_cnm1 ({names[names.index(c.name) - 1]} to {c.name}):",
                _matrix(T_c_b @ np.linalg.inv(prev)),
            ]
            if "T_c_c0" in std[c.name]:
                sd = std[c.name]["T_c_c0"]
                lines.append(
                    f"  std (T_c_c0) rotation [deg]: {np.degrees(sd[:3]).round(5).tolist()}, "
                    f"translation [m]: {np.round(sd[3:], 6).tolist()}"
                )
        prev = T_c_b
        lines.append("")
    if r.vi is not None:
        g = r.vi.batch.static.gravity_w
        lines += ["Gravity vector in target coords: [m/s^2]", str(np.round(g, 6).tolist()), ""]
    lines += ["Calibration configuration", "========================="]
    for c in r.rig.cameras:
        cam = c.camera
        sd = std[c.name]["intrinsics"]
        lines += [
            "",
            c.name,
            "-----",
            "  Camera model: pinhole",
            f"  Focal length: [{cam.fx:.6f}, {cam.fy:.6f}] +- [{sd[0]:.6f}, {sd[1]:.6f}]",
            f"  Principal point: [{cam.cx:.6f}, {cam.cy:.6f}] +- [{sd[2]:.6f}, {sd[3]:.6f}]",
            f"  Distortion model: {cam.distortion}",
            f"  Distortion coefficients: {[round(float(k), 9) for k in cam.dist_coeffs]} +- "
            f"{[round(float(k), 9) for k in sd[4:]]}",
            f"  Target views: {len(r.views[c.name])}",
        ]
    lines += ["", "Target", "------", f"  File: {target}"]
    if grid is not None:
        lines += [
            "  Type: aprilgrid",
            f"  Tags: Rows: {grid.tag_rows} Cols: {grid.tag_cols} Size: {grid.tag_size} [m] "
            f"Spacing {grid.tag_size * grid.tag_spacing:.6f} [m]",
        ]
    if r.warnings:
        lines += ["", "Warnings", "--------"] + [f"  - {w}" for w in r.warnings]
    return "\n".join(lines) + "\n"


def calibration_json(r: CalibrationResult) -> dict[str, Any]:
    """Every estimate with its standard deviation, the counts, timing and warnings."""
    std = camera_std(r)
    cams = {}
    for c in r.rig.cameras:
        cams[c.name] = {
            "distortion_model": c.camera.distortion,
            "intrinsics": c.camera.as_params().tolist(),
            "intrinsics_names": list(c.camera.param_names),
            "resolution": [c.camera.width, c.camera.height],
            "T_b_c": np.asarray(c.T_b_c).tolist(),
            "timeshift_s": c.timeshift_ns * 1e-9,
            "views": len(r.views[c.name]),
            "rms_px": r.cameras.rms_px[c.name],
            "std": std[c.name],
        }
    out: dict[str, Any] = {
        "cameras": cams,
        "camera_only": {
            "sigma_px": r.cameras.sigma_px,
            "iterations": r.cameras.iterations,
            "converged": r.cameras.converged,
            "corners_rejected": r.cameras.rejected,
            "start_rms_px": r.start.init_rms_px,
        },
    }
    if r.hand_eye is not None:
        he = r.hand_eye
        out["hand_eye"] = {
            "R_b_c0": he.R_b_c.tolist(),
            "time_offset_s": he.time_offset_s,
            "correlation": he.correlation,
            "rms_rad_s": he.rms_rad_s,
            "rates": he.n,
            "excitation_rad_s": he.excitation_rad_s.tolist(),
        }
    if r.vi is not None:
        b = r.vi.batch
        out["visual_inertial"] = {
            "time_offset_s": r.vi.time_offset_s,
            "time_offset_std_s": _time_offset_std(r),
            "gravity_target": b.static.gravity_w.tolist(),
            "reprojection_rms_px": b.reprojection_rms_px,
            "converged": b.converged,
            "stop_reason": b.stop_reason,
            "iterations": b.iterations,
            "states": len(b.states),
            "counts": b.counts,
        }
    out["counts"] = r.counts
    out["timing_s"] = r.timing_s
    out["warnings"] = list(r.warnings)
    return out


def write_outputs(r: CalibrationResult, out: str | Path, target: str, grid: AprilGrid | None) -> list[Path]:
    """Write ``camchain.yaml`` (always; camera-only chain), ``camchain-imucam.yaml`` (with an IMU),
    ``results.txt`` and ``calibration.json`` into ``out``; the paths written."""
    d = Path(out)
    d.mkdir(parents=True, exist_ok=True)
    paths = [d / "camchain.yaml"]
    write_kalibr_camchain(paths[0], r.rig.cameras, imu=False)
    if r.vi is not None:
        paths.append(d / "camchain-imucam.yaml")
        write_kalibr_camchain(paths[-1], r.rig.cameras)
    paths.append(d / "results.txt")
    write_text_atomic(paths[-1], results_text(r, target, grid))
    paths.append(d / "calibration.json")
    write_text_atomic(paths[-1], json.dumps(calibration_json(r), indent=1, default=float) + "\n")
    return paths


@dataclass(frozen=True)
class ReportData:
    """What the report plots: per camera the corner errors ``(uv (M, 2), e (M, 2), used (M,))``;
    the IMU residuals over time (``t_s``, ``gyro`` (K, 3) rad/s, ``accel`` (K, 3) m/s^2: the
    estimate's mean rate and specific force over each frame interval minus the bias-corrected
    measurements' means) or None."""

    errors: dict[str, tuple[FloatArray, FloatArray, NDArray[np.bool_]]]
    imu_t_s: FloatArray | None
    gyro_residual: FloatArray | None
    accel_residual: FloatArray | None


def _means(imu: ImuData, t0: FloatArray, t1: FloatArray, x: FloatArray) -> FloatArray:
    t = imu.t_ns.astype(np.float64) * 1e-9
    integral = np.concatenate(
        [np.zeros((1, 3)), np.cumsum(0.5 * (x[1:] + x[:-1]) * np.diff(t)[:, None], axis=0)]
    )
    a = np.stack([np.interp(t0, t, integral[:, k]) for k in range(3)], axis=1)
    b = np.stack([np.interp(t1, t, integral[:, k]) for k in range(3)], axis=1)
    return (b - a) / (t1 - t0)[:, None]


def report_data(r: CalibrationResult, imu: ImuData | None) -> ReportData:
    errors = {c: (uv, e, used) for c, (_, uv, e, used) in r.cameras.errors.items()}
    if r.vi is None or imu is None or len(r.vi.batch.states) < 3:
        return ReportData(errors, None, None, None)
    st = r.vi.batch.states
    g = r.vi.batch.static.gravity_w
    t = np.array([s.t_ns for s in st], dtype=np.float64) * 1e-9
    gyr, acc = [], []
    t0, t1 = t[:-1], t[1:]
    mg = _means(imu, t0, t1, np.asarray(imu.gyro, dtype=np.float64))
    ma = _means(imu, t0, t1, np.asarray(imu.accel, dtype=np.float64))
    for k in range(len(st) - 1):
        dt = t1[k] - t0[k]
        Ra, Rb = st[k].T_w_b[:3, :3], st[k + 1].T_w_b[:3, :3]
        gyr.append(so3_log(Ra.T @ Rb) / dt - (mg[k] - st[k].b_gyro))
        Rm = Ra @ np.asarray(_half(Ra.T @ Rb))
        f_w = (st[k + 1].v_w_b - st[k].v_w_b) / dt - g
        acc.append(Rm.T @ f_w - (ma[k] - st[k].b_accel))
    return ReportData(errors, 0.5 * (t0 + t1) - t[0], np.array(gyr), np.array(acc))


def _half(R: FloatArray) -> FloatArray:
    """The rotation halfway from the identity to ``R``."""
    from tagvio.geometry.lie import so3_exp

    return np.asarray(so3_exp(0.5 * so3_log(R)))
