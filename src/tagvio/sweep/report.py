"""``DIR/report.html`` of a sweep: per setting, the errors over recordings as box plots (as in
rpg_trajectory_evaluation's multi-run analysis: one box per setting, for each recording and for
all recordings together, over the seeds and recordings it holds), a table of means per recording
with the best setting of each recording marked, and every cell with a link to its own report.
Self-contained (plots embedded as PNG)."""

from __future__ import annotations

import base64
import html
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from tagvio.evaluation.plots import figure_png_bytes, new_figure

__all__ = ["METRICS", "means_table", "write_sweep_report"]

METRICS = (("ate_rmse_m", "ATE RMSE (m)"), ("rpe_rmse_m", "RPE RMSE (m), {delta:g} m segments"))
_CSS = """body{font-family:sans-serif;margin:1.5em;max-width:1200px}table{border-collapse:collapse;
margin:.6em 0}td,th{border:1px solid #bbb;padding:.25em .5em;text-align:right}th{background:#eee}
td.l,th.l{text-align:left}.best{font-weight:bold;background:#dfd}.failed{color:#b00}
img{max-width:100%}"""


def _ok_values(rows: Sequence[Mapping[str, Any]], metric: str) -> list[float]:
    out = []
    for r in rows:
        v = r.get(metric)
        if r.get("status") == "ok" and isinstance(v, (int, float)) and math.isfinite(float(v)):
            out.append(float(v))
    return out


def _ordered(values: Sequence[Any]) -> list[Any]:
    seen: list[Any] = []
    for v in values:
        if v not in seen:
            seen.append(v)
    return seen


def means_table(rows: Sequence[Mapping[str, Any]], metric: str
                ) -> tuple[list[str], list[str], dict[tuple[str, str], tuple[float | None, int, int]],
                           dict[str, str | None]]:
    """Settings, recordings, ``(setting, recording) -> (mean over its ok cells with a value,
    those cells, all its cells)``
    and the best (lowest mean) setting per recording (None where no cell is ok)."""
    settings = _ordered([str(r.get("overrides")) for r in rows])
    recordings = _ordered([str(r.get("recording")) for r in rows])
    cells: dict[tuple[str, str], tuple[float | None, int, int]] = {}
    for s in settings:
        for rec in recordings:
            group = [r for r in rows if str(r.get("overrides")) == s and str(r.get("recording")) == rec]
            vals = _ok_values(group, metric)
            cells[(s, rec)] = (sum(vals) / len(vals) if vals else None, len(vals), len(group))
    best: dict[str, str | None] = {}
    for rec in recordings:
        cand = [(m, s) for s in settings for m in [cells[(s, rec)][0]] if m is not None]
        best[rec] = min(cand)[1] if cand else None
    return settings, recordings, cells, best


def _fmt(v: Any, digits: int = 4) -> str:
    if v is None or v == "":
        return ""
    if isinstance(v, bool):
        return "yes" if v else ""
    if isinstance(v, float):
        return f"{v:.{digits}g}"
    return html.escape(str(v))


def _boxplot(rows: Sequence[Mapping[str, Any]], metric: str, label: str, dpi: int) -> str | None:
    settings = _ordered([str(r.get("overrides")) for r in rows])
    recordings = _ordered([str(r.get("recording")) for r in rows])
    groups = [*recordings, "all recordings"] if len(recordings) > 1 else recordings
    if not _ok_values(rows, metric):
        return None
    fig = new_figure(max(6.0, 1.2 + 0.5 * len(groups) * len(settings)), 4.0)
    ax = fig.add_subplot(1, 1, 1)
    width = 0.8 / max(1, len(settings))
    colors = [f"C{i % 10}" for i in range(len(settings))]
    for j, s in enumerate(settings):
        data, pos = [], []
        for g, rec in enumerate(groups):
            sel = [r for r in rows if str(r.get("overrides")) == s and (rec == "all recordings"
                                                                         or str(r.get("recording")) == rec)]
            vals = _ok_values(sel, metric)
            if vals:
                data.append(vals)
                pos.append(g - 0.4 + width * (j + 0.5))
        if data:
            bp = ax.boxplot(data, positions=pos, widths=width * 0.85, patch_artist=True, manage_ticks=False,
                            medianprops={"color": "black"}, showfliers=False)
            for patch in bp["boxes"]:
                patch.set_facecolor(colors[j])
                patch.set_alpha(0.6)
            for x, vals in zip(pos, data):  # every cell, as few seeds make a box of few points
                ax.plot([x] * len(vals), vals, ".", color="black", ms=3)
        ax.plot([], [], color=colors[j], lw=6, alpha=0.6, label=s)
    ax.set_xticks(range(len(groups)))
    ax.set_xticklabels(groups, rotation=15)
    ax.set_ylabel(label)
    ax.set_title(f"{label} per setting")
    ax.legend(fontsize=7, loc="best")
    ax.grid(axis="y", alpha=0.3)
    data64 = base64.b64encode(figure_png_bytes(fig, dpi=dpi)).decode("ascii")
    return f'<img alt="{html.escape(label)}" src="data:image/png;base64,{data64}">'


def _means_html(rows: Sequence[Mapping[str, Any]], metric: str, label: str) -> str:
    settings, recordings, cells, best = means_table(rows, metric)
    head = "".join(f"<th>{html.escape(r)}</th>" for r in recordings)
    lines = [f"<h3>{html.escape(label)}: mean over seeds</h3>",
             "<table><tr><th class=l>setting</th>" + head + "</tr>"]
    for s in settings:
        tds = []
        for rec in recordings:
            mean, n_val, n = cells[(s, rec)]
            text = "" if mean is None else _fmt(mean)
            n_failed = sum(1 for r in rows if str(r.get("overrides")) == s and str(r.get("recording")) == rec
                           and r.get("status") != "ok")
            if n_failed:
                text += f" <span class=failed>({n_failed} of {n} failed)</span>"
            if n - n_failed > n_val:
                text += f" ({n - n_failed - n_val} of {n} without a value)"
            mark = best[rec] == s and mean is not None
            tds.append(f"<td class=best>{text} &#9733;</td>" if mark else f"<td>{text}</td>")
        lines.append(f"<tr><td class=l>{html.escape(s)}</td>{''.join(tds)}</tr>")
    lines.append("</table><p>&#9733;: the lowest mean of the recording.</p>")
    return "\n".join(lines)


def _link(path: Any, base: Path) -> str:
    if not path:
        return ""
    try:
        rel = os.path.relpath(str(path), base)
    except ValueError:
        rel = str(path)
    return f'<a href="{html.escape(rel)}">report</a>'


def _cells_html(rows: Sequence[Mapping[str, Any]], base: Path) -> str:
    cols = ("recording", "seed", "overrides", "status", "reused", "ate_rmse_m", "rpe_rmse_m",
            "real_time_factor", "reprojection_rms_px")
    lines = ["<h2>Cells</h2><table><tr>" + "".join(f"<th>{c}</th>" for c in cols)
             + "<th>report</th><th class=l>error</th></tr>"]
    for r in rows:
        cls = "" if r.get("status") == "ok" else " class=failed"
        tds = "".join(f"<td>{_fmt(r.get(c))}</td>" for c in cols)
        err = html.escape(str(r.get("error") or r.get("note") or ""))
        lines.append(f"<tr{cls}>{tds}<td>{_link(r.get('report'), base)}</td><td class=l>{err}</td></tr>")
    lines.append("</table>")
    return "\n".join(lines)


def write_sweep_report(out: Path, rows: Sequence[Mapping[str, Any]], title: str = "tagvio sweep",
                       dpi: int = 90, rpe_delta_m: float = 1.0) -> Path:
    """Write ``out/report.html`` from the table's rows (module doc); returns its path."""
    n_ok = sum(r.get("status") == "ok" for r in rows)
    parts = [f"<!DOCTYPE html><html><head><meta charset=utf-8><title>{html.escape(title)}</title>"
             f"<style>{_CSS}</style></head><body><h1>{html.escape(title)}</h1>",
             f"<p>{len(rows)} cells: {n_ok} ok, {len(rows) - n_ok} not "
             f"({sum(bool(r.get('reused')) for r in rows)} reused from an earlier sweep). "
             "Table: <a href=results.csv>results.csv</a>, <a href=results.json>results.json</a>.</p>"]
    for metric, label_fmt in METRICS:
        label = label_fmt.format(delta=rpe_delta_m)
        parts.append(f"<h2>{html.escape(label)}</h2>")
        img = _boxplot(rows, metric, label, dpi)
        parts.append(img if img else "<p>no cell has this metric</p>")
        parts.append(_means_html(rows, metric, label))
    parts.append(_cells_html(rows, out))
    parts.append("</body></html>")
    p = out / "report.html"
    tmp = p.with_name(f".report.html.{os.getpid()}.tmp")
    tmp.write_text("\n".join(parts), encoding="utf-8")
    os.replace(tmp, p)
    return p
