"""``report.html`` of ``tagvio calibrate`` (self-contained, plots embedded as base64 PNG): per
camera the reprojection errors (scatter and histogram) and the target's corners over the image
(where the image lacks data), the parameters with their standard deviations, the IMU residuals
over time, the time offset, and the warnings."""

from __future__ import annotations

import base64
import html
from pathlib import Path
from typing import Any

import numpy as np

from tagvio.calibration.calibrate import CalibrationResult
from tagvio.calibration.outputs import ReportData, camera_std
from tagvio.calibration.views import COVERAGE_CELLS, empty_cells
from tagvio.io.yamlio import write_text_atomic

__all__ = ["write_report"]


_STYLE = """body{font-family:sans-serif;max-width:1100px;margin:1em auto;color:#222}
table{border-collapse:collapse;margin:.5em 0}td,th{border:1px solid #bbb;padding:2px 6px;text-align:right}
th{background:#eee}.warn{background:#fff3cd;border:1px solid #e0c060;padding:.4em .8em;margin:.3em 0}
figure{margin:.3em 0}"""


def _img(fig: Any, alt: str) -> str:
    from tagvio.evaluation.plots import figure_png_bytes

    data = base64.b64encode(figure_png_bytes(fig, dpi=85)).decode("ascii")
    return f'<figure><img alt="{html.escape(alt)}" src="data:image/png;base64,{data}"/></figure>'


def _table(header: list[str], rows: list[list[str]]) -> str:
    h = "".join(f"<th>{html.escape(c)}</th>" for c in header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(v)}</td>" for v in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{h}</tr></thead><tbody>{body}</tbody></table>"


def _camera_figures(
    name: str, width: int, height: int, uv: np.ndarray, e: np.ndarray, used: np.ndarray
) -> str:
    from tagvio.evaluation.plots import new_figure

    fig = new_figure(11, 3.4)
    a1, a2, a3 = fig.subplots(1, 3)
    a1.scatter(e[used, 0], e[used, 1], s=2, alpha=0.4, label="used")
    if (~used).any():
        a1.scatter(np.nan_to_num(e[~used, 0]), np.nan_to_num(e[~used, 1]), s=6, c="r", label="left out")
        a1.legend(fontsize=7)
    lim = max(1e-3, float(np.nanpercentile(np.abs(e[used]), 99.5)) * 1.2) if used.any() else 1.0
    a1.set_xlim(-lim, lim)
    a1.set_ylim(-lim, lim)
    a1.set_aspect("equal")
    a1.set_title(f"{name}: reprojection error (px)")
    a1.set_xlabel("u")
    a1.set_ylabel("v")
    n = np.linalg.norm(e[used], axis=1)
    a2.hist(n, bins=50)
    a2.set_title("error norm (px)")
    a2.set_xlabel("px")
    a3.scatter(uv[:, 0], uv[:, 1], s=1, alpha=0.2)
    nx, ny = COVERAGE_CELLS
    for k in range(1, nx):
        a3.axvline(-0.5 + k * width / nx, color="0.8", lw=0.5)
    for k in range(1, ny):
        a3.axhline(-0.5 + k * height / ny, color="0.8", lw=0.5)
    a3.set_xlim(-0.5, width - 0.5)
    a3.set_ylim(height - 0.5, -0.5)
    a3.set_aspect("equal")
    a3.set_title(f"corners seen: {empty_cells(uv, width, height)}/{nx * ny} cells empty")
    return _img(fig, f"{name} residuals and coverage")


def _imu_figure(data: ReportData) -> str:
    from tagvio.evaluation.plots import new_figure

    assert data.imu_t_s is not None and data.gyro_residual is not None and data.accel_residual is not None
    fig = new_figure(11, 4.2)
    a1, a2 = fig.subplots(2, 1, sharex=True)
    for k, ax_name in enumerate("xyz"):
        a1.plot(data.imu_t_s, data.gyro_residual[:, k], lw=0.7, label=ax_name)
        a2.plot(data.imu_t_s, data.accel_residual[:, k], lw=0.7, label=ax_name)
    a1.set_ylabel("gyro (rad/s)")
    a2.set_ylabel("accel (m/s^2)")
    a2.set_xlabel("time (s)")
    a1.legend(fontsize=7, ncol=3)
    a1.set_title("IMU residuals: estimate minus bias-corrected measurement, means over each frame interval")
    return _img(fig, "IMU residuals")


def write_report(path: str | Path, r: CalibrationResult, data: ReportData, source: str) -> Path:
    """Write ``report.html``; the path."""
    std = camera_std(r)
    parts = [
        f"<!doctype html><html><head><meta charset='utf-8'><title>tagvio calibrate</title>"
        f"<style>{_STYLE}</style></head><body><h1>Calibration of {html.escape(source)}</h1>"
    ]
    if r.warnings:
        parts.append(
            "<h2>Warnings</h2>" + "".join(f"<div class='warn'>{html.escape(w)}</div>" for w in r.warnings)
        )
    else:
        parts.append("<p>No warnings.</p>")
    rows = []
    for c in r.rig.cameras:
        sd = std[c.name]["intrinsics"]
        for k, (n, v) in enumerate(zip(c.camera.param_names, c.camera.as_params())):
            rows.append([c.name, n, f"{v:.6g}", f"{sd[k]:.3g}"])
        for key in ("T_b_c", "T_c_c0"):
            if key in std[c.name]:
                s = std[c.name][key]
                T = np.linalg.inv(c.T_b_c) if key == "T_c_c0" else c.T_b_c
                rows.append(
                    [c.name, f"{key} rotation (deg)", "-", ", ".join(f"{np.degrees(x):.3g}" for x in s[:3])]
                )
                rows.append(
                    [
                        c.name,
                        f"{key} translation (m)",
                        ", ".join(f"{x:.5f}" for x in T[:3, 3]),
                        ", ".join(f"{x:.3g}" for x in s[3:]),
                    ]
                )
    parts.append("<h2>Parameters</h2>" + _table(["camera", "parameter", "value", "standard deviation"], rows))
    if r.vi is not None:
        td = r.vi.time_offset_s
        cov = r.vi.batch.covariances.get("time_offset")
        parts.append(
            "<h2>Time offset</h2><p>"
            + (
                f"t_imu = t_cam + {td * 1e3:.3f} ms (standard deviation "
                f"{float(np.sqrt(cov.ravel()[0])) * 1e3 if cov is not None else float('nan'):.3f} ms)"
                if td is not None
                else "not estimated (give --time-offset)"
            )
            + (
                f"; the rates' correlation puts it at {r.hand_eye.time_offset_s * 1e3:.1f} ms"
                if r.hand_eye is not None
                else ""
            )
            + "</p>"
        )
    parts.append("<h2>Reprojection errors and coverage</h2>")
    for c in r.rig.cameras:
        uv, e, used = data.errors[c.name]
        parts.append(_camera_figures(c.name, c.camera.width, c.camera.height, uv, e, used))
    if data.imu_t_s is not None:
        parts.append("<h2>IMU residuals</h2>" + _imu_figure(data))
    t = ", ".join(f"{k} {v:.2f} s" for k, v in r.timing_s.items())
    parts.append(f"<p>Timing: {html.escape(t)}</p></body></html>\n")
    write_text_atomic(path, "".join(parts))
    return Path(path)
