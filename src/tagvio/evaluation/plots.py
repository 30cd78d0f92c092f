"""Evaluation plots with matplotlib's object API and the Agg canvas (no pyplot, nothing shown).

Every function returns a :class:`matplotlib.figure.Figure` (inspect its axes in tests) and saves
nothing; :func:`save_figure` writes it to PNG, SVG or PDF by the file extension. Positions are in
metres in the reference's world frame, times in seconds since the first matched pose, angles in
degrees. Several runs go in one plot by passing several ``(label, data)`` series.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from numpy.typing import NDArray
from scipy.stats import chi2

from tagvio.evaluation.metrics import AxisErrors, NeesResult
from tagvio.evaluation.rpe import SegmentErrors

__all__ = [
    "figure_png_bytes",
    "new_figure",
    "plot_axis_errors",
    "plot_errors_over_time",
    "plot_map_point_refinement",
    "plot_nees",
    "plot_segment_boxplots",
    "plot_timing",
    "plot_trajectories",
    "plot_trajectories_3d",
    "save_figure",
]

FloatArray = NDArray[np.float64]
Series = tuple[str, FloatArray]

REF_STYLE: dict[str, Any] = {"color": "0.35", "linestyle": "--", "linewidth": 1.2}
_AXES = {"x": 0, "y": 1, "z": 2}


def new_figure(w: float, h: float) -> Figure:
    fig = Figure(figsize=(w, h), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig: Figure, path: str | Path, dpi: int = 120) -> Path:
    """Write ``fig`` to ``path`` (format from the extension: .png, .svg, .pdf); returns the path."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(p, dpi=dpi)
    return p


def figure_png_bytes(fig: Figure, dpi: int = 100) -> bytes:
    """The figure as PNG bytes (for embedding in HTML)."""
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()


def plot_trajectories(
    estimates: Sequence[Series],
    reference: FloatArray | None = None,
    views: Sequence[str] = ("xy",),
    title: str = "Trajectory",
    points: FloatArray | None = None,
) -> Figure:
    """Top view (``"xy"``) and optional side views (``"xz"``, ``"yz"``) of estimates (N, 3)
    against the reference (M, 3), equal axis scales; ``points`` (K, 3) adds a map point cloud."""
    fig = new_figure(6.0 * len(views), 5.5)
    for k, view in enumerate(views):
        ax = fig.add_subplot(1, len(views), k + 1)
        a, b = _AXES[view[0]], _AXES[view[1]]
        if points is not None and len(points):
            ax.scatter(points[:, a], points[:, b], s=2, color="0.75", label="map points", rasterized=True)
        if reference is not None:
            # drawn above the estimates (zorder) so that the dashes stay visible where they coincide
            ax.plot(reference[:, a], reference[:, b], label="ground truth", zorder=3, **REF_STYLE)
        for label, p in estimates:
            ax.plot(p[:, a], p[:, b], linewidth=1.2, label=label)
        first = estimates[0][1] if estimates else reference
        if first is not None and len(first):
            ax.plot(first[0, a], first[0, b], "o", color="k", markersize=4, label="start")
        ax.set_xlabel(f"{view[0]} [m]")
        ax.set_ylabel(f"{view[1]} [m]")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, alpha=0.3)
        ax.set_title(f"{title} ({view[0]}-{view[1]})")
        ax.legend(loc="best", fontsize=8)
    return fig


def plot_trajectories_3d(
    estimates: Sequence[Series], reference: FloatArray | None = None, title: str = "Trajectory (3D)"
) -> Figure:
    """3D view of estimates (N, 3) against the reference (M, 3)."""
    fig = new_figure(6.5, 6.0)
    ax = fig.add_subplot(1, 1, 1, projection="3d")
    if reference is not None:
        ax.plot(reference[:, 0], reference[:, 1], reference[:, 2], label="ground truth", **REF_STYLE)
    for label, p in estimates:
        ax.plot(p[:, 0], p[:, 1], p[:, 2], linewidth=1.2, label=label)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_title(title)
    ax.legend(loc="best", fontsize=8)
    return fig


def plot_errors_over_time(
    runs: Sequence[tuple[str, FloatArray, FloatArray, FloatArray]], title: str = "Absolute error"
) -> Figure:
    """Translation (m) and rotation (deg) errors over time for ``(label, t_s, trans_m, rot_deg)``."""
    fig = new_figure(9.0, 5.5)
    ax_t = fig.add_subplot(2, 1, 1)
    ax_r = fig.add_subplot(2, 1, 2, sharex=ax_t)
    for label, t, e_t, e_r in runs:
        rmse = float(np.sqrt(np.mean(e_t**2)))
        ax_t.plot(t, e_t, linewidth=1.0, label=f"{label} (RMSE {rmse:.3f} m)")
        ax_r.plot(t, e_r, linewidth=1.0, label=label)
    ax_t.set_ylabel("translation error [m]")
    ax_r.set_ylabel("rotation error [deg]")
    ax_r.set_xlabel("time [s]")
    ax_t.set_title(title)
    for ax in (ax_t, ax_r):
        ax.grid(True, alpha=0.3)
        ax.set_ylim(bottom=0.0)
        ax.legend(loc="upper left", fontsize=8)
    return fig


_SEG_METRICS = {
    "trans_pct": ("trans_err_pct", "translation error [%]"),
    "trans_m": ("trans_err_m", "translation error [m]"),
    "rot_deg": ("rot_err_deg", "rotation error [deg]"),
    "rot_deg_per_m": ("rot_err_deg_per_m", "rotation error [deg/m]"),
}


def plot_segment_boxplots(
    runs: Sequence[tuple[str, Sequence[SegmentErrors]]],
    metrics: Sequence[str] = ("trans_m", "rot_deg"),
    title: str = "Relative error per sub-trajectory length",
) -> Figure:
    """Box plots per sub-trajectory length (m), one box per run and length; ``metrics`` from
    ``trans_pct``, ``trans_m``, ``rot_deg``, ``rot_deg_per_m``."""
    fig = new_figure(max(6.0, 1.2 * _n_lengths(runs) * max(1, len(runs))), 3.2 * len(metrics))
    lengths = sorted({round(s.length_m, 6) for _, segs in runs for s in segs})
    width = 0.8 / max(1, len(runs))
    colors = [f"C{k}" for k in range(len(runs))]
    for m_i, metric in enumerate(metrics):
        attr, ylabel = _SEG_METRICS[metric]
        ax = fig.add_subplot(len(metrics), 1, m_i + 1)
        for r_i, (label, segs) in enumerate(runs):
            by_len = {round(s.length_m, 6): getattr(s, attr) for s in segs}
            pos, data = [], []
            for l_i, L in enumerate(lengths):
                if L in by_len:
                    pos.append(l_i + (r_i - (len(runs) - 1) / 2) * width)
                    data.append(by_len[L])
            if not data:
                continue
            bp = ax.boxplot(
                data,
                positions=pos,
                widths=width * 0.9,
                patch_artist=True,
                showfliers=False,
                manage_ticks=False,
                medianprops={"color": "k"},
            )
            for box in bp["boxes"]:
                box.set_facecolor(colors[r_i])
                box.set_alpha(0.6)
                box.set_label("_")
            bp["boxes"][0].set_label(label)
        ax.set_xticks(range(len(lengths)))
        ax.set_xticklabels([f"{L:g}" for L in lengths])
        ax.set_xlim(-0.6, len(lengths) - 0.4)
        ax.set_ylabel(ylabel)
        ax.grid(True, axis="y", alpha=0.3)
        ax.legend(loc="upper left", fontsize=8)
        if m_i == 0:
            ax.set_title(title)
        if m_i == len(metrics) - 1:
            ax.set_xlabel("sub-trajectory length [m]")
    return fig


def _n_lengths(runs: Sequence[tuple[str, Sequence[SegmentErrors]]]) -> int:
    return len({round(s.length_m, 6) for _, segs in runs for s in segs})


def plot_axis_errors(
    err: AxisErrors, t_s: FloatArray | None = None, title: str = "Estimate minus truth"
) -> Figure:
    """Position error per world axis (m) and rotation error per body axis (deg) over time, with
    the +-3 sigma bounds where the estimate carries covariance."""
    t = err.t_ns.astype(np.float64) * 1e-9 if t_s is None else t_s
    t = t - t[0]
    fig = new_figure(10.0, 7.0)
    rows = [
        (err.dp_w, err.sigma_p_w, 1.0, ("x", "y", "z"), "position error [m]"),
        (
            err.dtheta_b,
            err.sigma_theta_b,
            180.0 / np.pi,
            ("roll (x)", "pitch (y)", "yaw (z)"),
            "rotation error [deg]",
        ),
    ]
    for r, (e, sig, k, names, ylabel) in enumerate(rows):
        for c in range(3):
            ax = fig.add_subplot(2, 3, 3 * r + c + 1)
            ax.plot(t, e[:, c] * k, color="C0", linewidth=1.0, label="error")
            if sig is not None:
                ax.fill_between(t, -3 * sig[:, c] * k, 3 * sig[:, c] * k, color="C1", alpha=0.25, label="±3σ")
                ax.plot(t, 3 * sig[:, c] * k, color="C1", linewidth=0.8)
                ax.plot(t, -3 * sig[:, c] * k, color="C1", linewidth=0.8)
            ax.set_title(names[c])
            ax.grid(True, alpha=0.3)
            if c == 0:
                ax.set_ylabel(ylabel)
            if r == 1:
                ax.set_xlabel("time [s]")
            if r == 0 and c == 0:
                ax.legend(loc="upper left", fontsize=8)
    fig.suptitle(title)
    return fig


def plot_nees(res: NeesResult, title: str = "NEES") -> Figure:
    """NEES over time (6-DoF pose, 3-DoF rotation and position) with the 95 % band of a single
    chi-square sample and the mean."""
    t = (res.t_ns - res.t_ns[0]).astype(np.float64) * 1e-9
    fig = new_figure(9.0, 6.0)
    for k, (vals, dof, name) in enumerate(
        (
            (res.nees, 6, "pose (6 DoF)"),
            (res.nees_rot, 3, "rotation (3 DoF)"),
            (res.nees_pos, 3, "position (3 DoF)"),
        )
    ):
        ax = fig.add_subplot(3, 1, k + 1)
        lo, hi = chi2.ppf([0.025, 0.975], dof)
        ax.semilogy(t, np.maximum(vals, 1e-6), linewidth=0.9, label=f"NEES {name}, mean {np.mean(vals):.2f}")
        ax.axhline(dof, color="k", linewidth=0.8, label=f"expected {dof}")
        ax.axhspan(lo, hi, color="C2", alpha=0.15, label="95 % band")
        ax.set_ylabel("NEES")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
        if k == 0:
            ax.set_title(title)
    ax.set_xlabel("time [s]")
    return fig


def plot_map_point_refinement(
    runs: Sequence[tuple[str, FloatArray, FloatArray]], title: str = "Map point refinement"
) -> Figure:
    """Error of map points against their true positions (m) versus their number of observations,
    for ``(label, n_obs (M,), err_m (M,))``: a scatter and the median per observation count."""
    fig = new_figure(8.0, 5.0)
    ax = fig.add_subplot(1, 1, 1)
    for k, (label, n_obs, e) in enumerate(runs):
        n_obs = np.asarray(n_obs)
        e = np.asarray(e, dtype=np.float64)
        ax.scatter(n_obs, e, s=6, alpha=0.35, color=f"C{k}", label=f"{label} (points)")
        counts = np.unique(n_obs)
        med = np.array([np.median(e[n_obs == c]) for c in counts])
        ax.plot(counts, med, color=f"C{k}", linewidth=1.8, label=f"{label} (median)")
    ax.set_xlabel("number of observations")
    ax.set_ylabel("map point error [m]")
    ax.set_yscale("log")
    ax.grid(True, which="both", alpha=0.3)
    ax.set_title(title)
    ax.legend(loc="upper right", fontsize=8)
    return fig


def plot_timing(columns: Mapping[str, FloatArray], title: str = "Time per frame") -> Figure:
    """Per-frame time (ms) of each stage: lines over frames and a box plot per stage."""
    fig = new_figure(10.0, 4.5)
    ax = fig.add_subplot(1, 2, 1)
    names = list(columns)
    for name in names:
        ax.plot(np.arange(len(columns[name])), columns[name], linewidth=0.8, label=name)
    ax.set_xlabel("frame")
    ax.set_ylabel("time [ms]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title(title)
    ax2 = fig.add_subplot(1, 2, 2)
    ax2.boxplot([columns[n] for n in names], showfliers=False)
    ax2.set_xticks(range(1, len(names) + 1))
    ax2.set_xticklabels(names, rotation=30, ha="right", fontsize=8)
    ax2.set_ylabel("time [ms]")
    ax2.grid(True, axis="y", alpha=0.3)
    return fig
