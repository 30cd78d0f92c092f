"""A self-contained ``report.html`` for one or several run folders (plots embedded as base64 PNG).

For each run: the summary facts (frames, states, wall time, real-time factor), the metrics of the
smoothed and the online trajectory against the ground truth (ATE, RPE, rpg segment errors), and
plots: top and side views of all runs against the ground truth (with the map points where a run
has ``map.ply``), errors over time, segment box plots, estimate minus truth per axis, timing per
frame and the estimated velocity and IMU biases. Several runs are compared in one table and in
the same plots. Without ground truth the report shows trajectories, timing and states only.
"""

from __future__ import annotations

import base64
import html
import math
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from tagvio.errors import EvaluationError
from tagvio.evaluation.evaluate import Evaluation, EvaluationConfig, evaluate_trajectories
from tagvio.evaluation.plots import (
    figure_png_bytes,
    new_figure,
    plot_axis_errors,
    plot_errors_over_time,
    plot_segment_boxplots,
    plot_timing,
    plot_trajectories,
)
from tagvio.evaluation.run_folder import RunFolder
from tagvio.io.trajectory import Trajectory

__all__ = ["RunEvaluation", "evaluate_runs", "render_report", "write_report"]


@dataclass(frozen=True)
class RunEvaluation:
    """A run folder with its evaluations (None without ground truth) and why one is missing."""

    run: RunFolder
    smoothed: Evaluation | None
    online: Evaluation | None
    problems: tuple[str, ...]


def evaluate_runs(
    runs: Sequence[RunFolder], references: Sequence[Trajectory | None], config: EvaluationConfig | None = None
) -> list[RunEvaluation]:
    """Evaluate each run's smoothed and online trajectory against its reference (if any)."""
    out: list[RunEvaluation] = []
    for run, ref in zip(runs, references, strict=True):
        problems: list[str] = []
        evs: dict[str, Evaluation | None] = {"smoothed": None, "online": None}
        if ref is None:
            problems.append("no ground truth (none named in summary.json; pass --reference)")
        else:
            for key, traj in (("smoothed", run.trajectory), ("online", run.trajectory_online)):
                if traj is None:
                    continue
                try:
                    evs[key] = evaluate_trajectories(traj, ref, config)
                except EvaluationError as exc:
                    problems.append(f"{key} trajectory: {exc}")
        out.append(RunEvaluation(run, evs["smoothed"], evs["online"], tuple(problems)))
    return out


def _img(fig: Figure, alt: str, dpi: int = 90) -> str:
    data = base64.b64encode(figure_png_bytes(fig, dpi=dpi)).decode("ascii")
    return f'<figure><img alt="{html.escape(alt)}" src="data:image/png;base64,{data}"/></figure>'


def _fmt(x: Any, digits: int = 4) -> str:
    if x is None:
        return "–"
    if isinstance(x, float):
        return "–" if not math.isfinite(x) else f"{x:.{digits}g}"
    return html.escape(str(x))


def _table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    h = "".join(f"<th>{html.escape(c)}</th>" for c in header)
    body = "".join("<tr>" + "".join(f"<td>{_fmt(v)}</td>" for v in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{h}</tr></thead><tbody>{body}</tbody></table>"


def _metric_row(label: str, ev: Evaluation) -> list[Any]:
    seg = ev.segments[0] if ev.segments else None
    return [
        label,
        len(ev.association),
        ev.alignment.method,
        ev.ate.trans.rmse,
        ev.ate.trans.mean,
        ev.ate.trans.max,
        ev.ate.rot.rmse,
        None if ev.rpe is None else ev.rpe.trans.rmse,
        None if ev.rpe is None else ev.rpe.rot.rmse,
        None if seg is None else seg.trans_pct.mean,
        ev.path_length_m,
    ]


_METRIC_HEADER = (
    "trajectory",
    "matched",
    "align",
    "ATE RMSE [m]",
    "ATE mean [m]",
    "ATE max [m]",
    "ATE rot RMSE [deg]",
    "RPE RMSE [m]",
    "RPE rot RMSE [deg]",
    "rel. trans. err. (shortest seg.) [%]",
    "path [m]",
)

# summary.json facts shown per run (pipeline/summary.py), in this order, where present
_SUMMARY_KEYS = (
    "status",
    "reason",
    "mode",
    "input",
    "ground_truth",
    "frames",
    "frames_with_state",
    "states",
    "online_states",
    "data_duration_s",
    "run_duration_s",
    "wall_time_s",
    "real_time_factor",
    "reprojection_rms_px",
)


def _summary_rows(run: RunFolder) -> list[list[Any]]:
    rows = []
    summary = dict(run.summary)
    if summary.get("reason") is None and summary.get("error") is not None:  # a summary without a reason
        summary["reason"] = summary["error"]
    batch = summary.get("batch")
    if isinstance(batch, dict) and "iterations" in batch:  # the full batch: did it converge?
        summary["full batch"] = (f"{batch['iterations']} iterations, "
                                 + ("converged" if batch.get("converged", True) else
                                    f"not converged ({batch.get('stop_reason')})"))
    for k in (*_SUMMARY_KEYS, "full batch"):
        if k in summary and summary[k] is not None and not isinstance(summary[k], dict | list):
            rows.append([k, summary[k]])
    return rows


def _states_figure(run: RunFolder) -> Figure | None:
    if run.states is None:
        return None
    s = run.states
    t = (s[:, 0] - s[0, 0]) * 1e-9
    fig = new_figure(10.0, 6.5)
    for k, (cols, ylabel) in enumerate(
        (
            (slice(8, 11), "velocity [m/s]"),
            (slice(11, 14), "gyro bias [rad/s]"),
            (slice(14, 17), "accel bias [m/s²]"),
        )
    ):
        ax = fig.add_subplot(3, 1, k + 1)
        for c, axis in zip(range(cols.start, cols.stop), "xyz"):
            ax.plot(t, s[:, c], linewidth=0.9, label=axis)
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
        if k == 0:
            ax.set_title(f"{run.name}: estimated velocity and IMU biases")
    ax.set_xlabel("time [s]")
    return fig


def render_report(
    evals: Sequence[RunEvaluation], references: Sequence[Trajectory | None], title: str, dpi: int = 90
) -> str:
    """The report as one HTML string (see the module doc); plots rendered at ``dpi``."""

    def img(fig: Figure, alt: str) -> str:
        return _img(fig, alt, dpi)

    parts: list[str] = [
        f"<h1>{html.escape(title)}</h1>",
        f"<p class='meta'>generated {datetime.now(timezone.utc).isoformat(timespec='seconds')}"
        f" for {len(evals)} run(s)</p>",
    ]
    # comparison table
    rows = []
    for e in evals:
        for key, ev in (("smoothed", e.smoothed), ("online", e.online)):
            if ev is not None:
                rows.append(_metric_row(f"{e.run.name} ({key})", ev))
    if rows:
        parts.append("<h2>Metrics</h2>" + _table(_METRIC_HEADER, rows))
        parts.append(
            "<p class='note'>ATE after alignment; RPE and the relative translation error "
            "(rpg_trajectory_evaluation's definition) as in docs/metrics.md.</p>"
        )
    # trajectories of all runs in one plot
    ref0 = next((r for r in references if r is not None), None)
    ref_p = ref0.p if ref0 is not None else None
    series = []
    for e in evals:
        if e.smoothed is not None:
            series.append((e.run.name, e.smoothed.T_est_aligned[:, :3, 3]))
        else:
            series.append((e.run.name, e.run.best_trajectory.p))
    points = next((e.run.map_points for e in evals if e.run.map_points is not None), None)
    if points is not None and evals[0].smoothed is not None:
        points = evals[0].smoothed.alignment.apply_points(points)
    parts.append("<h2>Trajectories</h2>")
    parts.append(
        img(
            plot_trajectories(series, ref_p, views=("xy",), title="Top view", points=points),
            "trajectory top view",
        )
    )
    parts.append(img(plot_trajectories(series, ref_p, views=("xz", "yz"), title="Side view"), "side views"))
    with_gt = [e for e in evals if e.smoothed is not None]
    if with_gt:
        runs_t = []
        for e in with_gt:
            ev = e.smoothed
            assert ev is not None
            runs_t.append((e.run.name, ev.association.t_s, ev.ate.trans_err_m, ev.ate.rot_err_deg))
            if e.online is not None:
                o = e.online
                runs_t.append(
                    (f"{e.run.name} (online)", o.association.t_s, o.ate.trans_err_m, o.ate.rot_err_deg)
                )
        parts.append("<h2>Errors</h2>")
        parts.append(img(plot_errors_over_time(runs_t), "errors over time"))
        seg_runs = [
            (e.run.name, e.smoothed.segments)
            for e in with_gt
            if e.smoothed is not None and e.smoothed.segments
        ]
        if seg_runs:
            parts.append(
                img(
                    plot_segment_boxplots(seg_runs, metrics=("trans_m", "trans_pct", "rot_deg")),
                    "relative errors per segment length",
                )
            )
    for e in evals:
        parts.append(
            f"<h2>Run {html.escape(e.run.name)}</h2><p>folder <code>{html.escape(str(e.run.path))}</code></p>"
        )
        srows = _summary_rows(e.run)
        if srows:
            parts.append(_table(("summary", "value"), srows))
        ev = e.smoothed
        if ev is not None:
            seg_rows = [
                [s.length_m, s.trans.n, s.trans.mean, s.trans_pct.mean, s.rot.mean, s.rot_per_m.mean]
                for s in ev.segments
            ]
            if seg_rows:
                parts.append(
                    "<h3>Relative errors per sub-trajectory length</h3>"
                    + _table(
                        (
                            "length [m]",
                            "pairs",
                            "trans. mean [m]",
                            "trans. mean [%]",
                            "rot. mean [deg]",
                            "rot. mean [deg/m]",
                        ),
                        seg_rows,
                    )
                )
            parts.append(
                img(
                    plot_axis_errors(ev.axis, title=f"{e.run.name}: estimate minus truth"),
                    "estimate minus truth per axis",
                )
            )
            if ev.skipped:
                parts.append(
                    "<ul>"
                    + "".join(f"<li>{html.escape(k)}: {html.escape(v)}</li>" for k, v in ev.skipped.items())
                    + "</ul>"
                )
        if e.run.timing:
            parts.append("<h3>Timing</h3>")
            trows = [
                [k, float(np.mean(v)), float(np.median(v)), float(np.percentile(v, 95)), float(np.max(v))]
                for k, v in e.run.timing.items()
                if len(v)
            ]
            parts.append(_table(("stage", "mean [ms]", "median [ms]", "p95 [ms]", "max [ms]"), trows))
            parts.append(img(plot_timing(e.run.timing, title=f"{e.run.name}: time per frame"), "timing"))
        fig = _states_figure(e.run)
        if fig is not None:
            parts.append(img(fig, "velocity and biases"))
        run_notes = e.run.summary.get("notes")
        notes = list(e.problems) + list(e.run.notes)
        if isinstance(run_notes, list):
            notes += [f"run: {n}" for n in run_notes]
        if notes:
            parts.append(
                "<h3>Notes</h3><ul>" + "".join(f"<li>{html.escape(n)}</li>" for n in notes) + "</ul>"
            )
    style = (
        "body{font-family:sans-serif;max-width:1200px;margin:2em auto;color:#222}"
        "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;padding:3px 8px;"
        "text-align:right}th{background:#eee}td:first-child{text-align:left}"
        "img{max-width:100%}.meta,.note{color:#666;font-size:90%}"
    )
    return (
        f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
        f"<style>{style}</style></head><body>{''.join(parts)}</body></html>\n"
    )


def write_report(
    runs: Sequence[RunFolder],
    out: str | Path,
    references: Sequence[Trajectory | None],
    config: EvaluationConfig | None = None,
    title: str = "tagvio report",
    dpi: int = 90,
) -> tuple[Path, list[RunEvaluation]]:
    """Evaluate ``runs`` against ``references`` (one per run, None where absent) and write the
    self-contained HTML report to ``out`` (plots at ``dpi``); returns its path and the evaluations."""
    if not runs:
        raise EvaluationError("report: no run folders given")
    evals = evaluate_runs(runs, references, config)
    text = render_report(evals, references, title, dpi)
    p = Path(out)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(p)
    return p, evals
