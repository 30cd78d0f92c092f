"""``tagvio sweep SWEEP.yaml --out DIR``: recordings x settings on Ray, one table, one report."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any, TextIO

EPILOG = """\
examples:
  tagvio sweep sweep.yaml --out sweeps/batch --jobs 2
  tagvio sweep sweep.yaml --out sweeps/batch --jobs 2 --resume     # run only what is not complete
  tagvio sweep sweep.yaml --out /shared/sweeps/batch --address ray://head:10001

sweep.yaml:
  recordings:
    - path: data/V1_01_easy        # an EuRoC folder or a bag, as `tagvio run` takes it
    - scenario: default            # simulated on the worker
      seeds: [0, 1, 2]
      duration_s: 10
  config: base.yaml                # optional base run configuration
  grid:
    mode: [tags, tags+vo]
    estimator.batch_size: [4, 8]

Each cell is `tagvio run` with the grid's `--set` items, evaluated against the recording's ground
truth; DIR gets results.csv, results.json, report.html and cells/<recording>/set<k>/run/ (docs/sweep.md).
Needs Ray: pip install "tagvio[cluster]".
"""


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "sweep",
        help="run many recordings x settings (on Ray) into one table and report",
        description="Run every recording of a sweep file with every combination of its grid of run-"
                    "configuration overrides, on a local Ray (default) or a Ray cluster, and write "
                    "results.csv, results.json and report.html into --out.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("sweep_file", type=Path, metavar="SWEEP.yaml", help="the sweep file (docs/sweep.md)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder (created)")
    p.add_argument("--jobs", type=int, default=None, metavar="N",
                   help="cells at once on the local Ray, one CPU each (default: this machine's CPUs)")
    p.add_argument("--address", default=None, metavar="ADDR",
                   help="a running Ray cluster (e.g. ray://head:10001 or auto) instead of a local Ray; "
                        "--out must be on a file system the workers share")
    p.add_argument("--resume", action="store_true",
                   help="keep the cells of an earlier sweep into --out that are complete with the same "
                        "inputs, configuration and tagvio version; run the others")
    p.add_argument("--dry-run", action="store_true",
                   help="check the sweep file and print each cell as the `tagvio run` it is; run nothing "
                        "(Ray not needed)")
    p.add_argument("--quiet", action="store_true", help="no progress bar and no printed table")
    p.set_defaults(func=main)


def _duration(s: float | None) -> str:
    if s is None:
        return "?"
    s = round(s)
    return f"{s // 60}:{s % 60:02d}" if s < 3600 else f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


class SweepBar:
    """One line over cells, redrawn in place on a terminal."""

    def __init__(self, stream: TextIO, enabled: bool, width: int = 24) -> None:
        self.stream, self.enabled, self.width, self.drawn = stream, enabled, width, 0

    def __call__(self, p: Any) -> None:
        if not self.enabled:
            return
        frac = p.done / p.total if p.total else 1.0
        fill = round(frac * self.width)
        text = (f"\r[{'#' * fill}{'.' * (self.width - fill)}] {p.done}/{p.total} done "
                f"({p.failed} failed, {p.reused} reused), {p.running} running, "
                f"{_duration(p.elapsed_s)} elapsed, ~{_duration(p.eta_s)} left")
        self.stream.write(text.ljust(self.drawn))
        self.stream.flush()
        self.drawn = len(text)

    def close(self) -> None:
        if self.enabled and self.drawn:
            self.stream.write("\n")
            self.stream.flush()


def plan_lines(spec: Any, out: Path) -> list[str]:
    """One line per cell: its folder and the ``tagvio run`` command it is (``tagvio simulate``
    first for a simulated recording)."""
    import shlex

    lines = [f"{len(spec.cells)} cells ({len(spec.recordings)} recordings x {len(spec.settings)} settings)"]
    for c in spec.cells:
        rec = c.recording
        cell_dir = out / "cells" / rec.key / f"set{c.setting.index}"
        if rec.simulated:
            data = out / "recordings" / rec.key
            sim = ["tagvio", "simulate", "--scenario", str(rec.scenario), "--seed", str(rec.seed),
                   *(["--duration", f"{rec.duration_s:g}"] if rec.duration_s is not None else []),
                   *([] if rec.render else ["--no-render"]), "--out", str(data)]
            lines.append(f"{c.cell_id}: {shlex.join(sim)} &&")
        else:
            data = rec.path
        cfg = rec.config or spec.base_config
        items = [*spec.fixed, *c.setting.items]
        cmd = ["tagvio", "run", str(data), *(["--config", str(cfg)] if cfg else []),
               *[a for item in items for a in ("--set", item)], "--out", str(cell_dir / "run")]
        lines.append(("    " if rec.simulated else f"{c.cell_id}: ") + shlex.join(cmd))
    return lines


def main(args: argparse.Namespace) -> int:
    from tagvio.sweep.execute import import_ray, run_sweep, worker_count
    from tagvio.sweep.spec import load_sweep

    spec = load_sweep(args.sweep_file)  # every error of the file before Ray starts
    if args.dry_run:
        for line in plan_lines(spec, args.out):
            print(line)
        return 0
    import_ray()
    jobs = args.jobs if args.jobs is not None else worker_count()
    quiet = bool(args.quiet)
    if not quiet:
        print(f"tagvio sweep: {len(spec.cells)} cells ({len(spec.recordings)} recordings x "
              f"{len(spec.settings)} settings) on "
              + (f"the Ray cluster at {args.address}" if args.address
                 else f"a local Ray with {jobs} workers"),
              file=sys.stderr)
    bar = SweepBar(sys.stderr, enabled=not quiet and sys.stderr.isatty())
    try:
        outcome = run_sweep(spec, args.out, jobs=jobs, address=args.address, resume=args.resume,
                            progress=bar)
    finally:
        bar.close()
    rows = outcome.rows
    if not quiet:
        for r in rows:
            ate = r.get("ate_rmse_m")
            tail = f"ATE {ate:.4f} m" if isinstance(ate, float) else (r.get("error") or "")
            print(f"{r['status']:11s} {r['recording']}"
                  + (f" seed {r['seed']}" if r.get("seed") is not None else "")
                  + f"  {r['overrides']}  {tail}" + ("  (reused)" if r.get("reused") else ""))
        print(f"table: {outcome.results_csv}, {outcome.results_json}")
        if outcome.report is not None:
            print(f"report: {outcome.report}")
    if outcome.report_error:
        print(f"tagvio sweep: the report was not written: {outcome.report_error}", file=sys.stderr)
    if outcome.interrupted:
        print(f"tagvio sweep: interrupted; finished cells are complete in {outcome.out} "
              "(--resume runs the others)", file=sys.stderr)
        return 130
    failed = sum(r["status"] != "ok" for r in rows)
    if failed:
        print(f"tagvio sweep: {failed} of {len(rows)} cells failed (their errors in results.csv)",
              file=sys.stderr)
        return 1
    return 0
