"""Plots: files are written, and the figures carry the expected axes, legends and data ranges."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from eval_synth import motion

from tagvio.evaluation import axis_errors, nees, segment_errors
from tagvio.evaluation import plots as P
from tagvio.geometry.lie import se3_exp


@pytest.fixture(scope="module")
def data() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    n = 300
    t_ns = (np.arange(n) * 50_000_000).astype(np.int64)
    ref = motion(np.arange(n) * 0.05)
    cov = np.tile(np.diag([1e-4, 1e-4, 1e-4, 4e-4, 4e-4, 4e-4]), (n, 1, 1))
    xi = rng.multivariate_normal(np.zeros(6), cov[0], size=n)
    return {"t_ns": t_ns, "ref": ref, "est": ref @ se3_exp(xi), "cov": cov}


def _labels(ax: object) -> list[str]:
    leg = ax.get_legend()  # type: ignore[attr-defined]
    return [t.get_text() for t in leg.get_texts()] if leg is not None else []


def test_trajectory_top_and_side_views(tmp_path: Path, data: dict[str, np.ndarray]) -> None:
    est_p, ref_p = data["est"][:, :3, 3], data["ref"][:, :3, 3]
    other = est_p + np.array([0.5, 0.0, 0.0])
    pts = np.random.default_rng(1).normal(size=(50, 3))
    fig = P.plot_trajectories(
        [("tags only", est_p), ("tags + VO", other)], ref_p, views=("xy", "xz", "yz"), points=pts
    )
    axes = fig.get_axes()
    assert len(axes) == 3
    assert (axes[0].get_xlabel(), axes[0].get_ylabel()) == ("x [m]", "y [m]")
    assert (axes[1].get_xlabel(), axes[1].get_ylabel()) == ("x [m]", "z [m]")
    assert _labels(axes[0]) == ["map points", "ground truth", "tags only", "tags + VO", "start"]
    lines = {ln.get_label(): ln for ln in axes[0].get_lines()}
    np.testing.assert_allclose(lines["ground truth"].get_xdata(), ref_p[:, 0])
    np.testing.assert_allclose(lines["tags + VO"].get_ydata(), other[:, 1])
    x0, x1 = axes[0].get_xlim()
    assert x0 <= other[:, 0].min() and x1 >= other[:, 0].max()
    out = P.save_figure(fig, tmp_path / "traj.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 10_000
    svg = P.save_figure(P.plot_trajectories_3d([("est", est_p)], ref_p), tmp_path / "traj3d.svg")
    assert b"<svg" in svg.read_bytes()[:500]


def test_errors_over_time_several_runs(data: dict[str, np.ndarray]) -> None:
    t = np.arange(300) * 0.05
    e1, e2 = np.abs(np.sin(t)) * 0.1, np.full(300, 0.2)
    fig = P.plot_errors_over_time([("A", t, e1, e1 * 10), ("B", t, e2, e2 * 10)])
    ax_t, ax_r = fig.get_axes()
    assert ax_t.get_ylabel() == "translation error [m]" and ax_r.get_ylabel() == "rotation error [deg]"
    assert ax_r.get_xlabel() == "time [s]"
    assert _labels(ax_t) == [f"A (RMSE {np.sqrt(np.mean(e1**2)):.3f} m)", "B (RMSE 0.200 m)"]
    assert ax_t.get_ylim()[1] >= 0.2 and ax_r.get_ylim()[1] >= 2.0


def test_segment_boxplots(data: dict[str, np.ndarray]) -> None:
    segs = segment_errors(data["est"], data["ref"], (1.0, 2.0, 4.0))
    segs2 = segment_errors(data["est"], data["ref"], (1.0, 2.0))
    fig = P.plot_segment_boxplots([("run 1", segs), ("run 2", segs2)], metrics=("trans_pct", "rot_deg"))
    ax0, ax1 = fig.get_axes()
    assert [t.get_text() for t in ax0.get_xticklabels()] == ["1", "2", "4"]
    assert ax0.get_ylabel() == "translation error [%]" and ax1.get_xlabel() == "sub-trajectory length [m]"
    assert _labels(ax0) == ["run 1", "run 2"]
    assert len(ax0.patches) == 5  # 3 boxes for run 1, 2 for run 2
    assert ax0.get_ylim()[1] >= np.percentile(segs[0].trans_err_pct, 75)


def test_axis_errors_with_three_sigma(data: dict[str, np.ndarray]) -> None:
    err = axis_errors(data["est"], data["ref"], data["cov"], data["t_ns"])
    fig = P.plot_axis_errors(err)
    axes = fig.get_axes()
    assert len(axes) == 6
    assert [a.get_title() for a in axes] == ["x", "y", "z", "roll (x)", "pitch (y)", "yaw (z)"]
    assert _labels(axes[0]) == ["error", "±3σ"]
    bound = axes[0].get_lines()[1].get_ydata()
    np.testing.assert_allclose(bound, 3 * err.sigma_p_w[:, 0])  # type: ignore[index]
    assert axes[3].get_ylabel() == "rotation error [deg]"
    no_cov = P.plot_axis_errors(axis_errors(data["est"], data["ref"]))
    assert _labels(no_cov.get_axes()[0]) == ["error"]


def test_nees_plot(data: dict[str, np.ndarray]) -> None:
    res = nees(data["est"], data["ref"], data["cov"], data["t_ns"])
    fig = P.plot_nees(res)
    axes = fig.get_axes()
    assert len(axes) == 3 and axes[0].get_yscale() == "log"
    assert _labels(axes[0])[1:] == ["expected 6", "95 % band"]


def test_map_point_refinement() -> None:
    rng = np.random.default_rng(3)
    n_obs = rng.integers(2, 30, 400)
    err = 0.2 / np.sqrt(n_obs) * rng.uniform(0.5, 1.5, 400)
    fig = P.plot_map_point_refinement([("VO", n_obs, err)])
    (ax,) = fig.get_axes()
    assert ax.get_xlabel() == "number of observations" and ax.get_ylabel() == "map point error [m]"
    assert _labels(ax) == ["VO (median)", "VO (points)"] or _labels(ax) == ["VO (points)", "VO (median)"]
    med = ax.get_lines()[0]
    assert med.get_xdata()[0] == n_obs.min()
    assert np.all(np.diff(med.get_ydata()[:5]) < 0.05)  # the median error falls with more observations
    assert med.get_ydata()[-1] < med.get_ydata()[0]


def test_timing_plot() -> None:
    cols = {"frontend": np.full(50, 3.0), "optimization": np.linspace(5, 15, 50)}
    fig = P.plot_timing(cols)
    ax, ax2 = fig.get_axes()
    assert ax.get_ylabel() == "time [ms]" and _labels(ax) == ["frontend", "optimization"]
    assert [t.get_text() for t in ax2.get_xticklabels()] == ["frontend", "optimization"]
