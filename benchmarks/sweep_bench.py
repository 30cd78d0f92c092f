"""``tagvio sweep`` scaling: 8 cells on a local Ray with ``--jobs 1`` and ``--jobs 2``.

Usage: python benchmarks/sweep_bench.py [--duration S] [--repeats N]

The sweep: the ``default`` scenario, 4 seeds x ``estimator.batch_size`` 4 and 8, ``--duration``
seconds each (default 6), simulated on the workers, no per-cell report (the run and its RPE
only). Each ``--jobs`` is run ``--repeats`` times into a fresh folder (the jobs alternating, so
that load drift on the shared machine hits both alike); reported are the median wall time of
the whole sweep (Ray start and shutdown included), the speed-up (ideal 2x on 2 cores), and
Ray's cost per cell: the sweep's wall time times the workers, less the cells' own run time
(``summary.json``'s ``wall_time_s``), per cell (start-up, scheduling, the simulations, the
evaluation, imports in each fresh worker), and of it the part inside the cell task (the cell's
wall time less its run's: reading the run folder, the RPE, the first imports). The machine's
load average is printed with the table. Writes benchmarks/results/sweep_bench.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from tagvio.sweep.execute import run_sweep
from tagvio.sweep.spec import load_sweep

RESULTS = Path(__file__).resolve().parent / "results" / "sweep_bench.json"

SWEEP = """\
recordings:
  - scenario: default
    seeds: [0, 1, 2, 3]
    duration_s: {duration}
grid:
  estimator.batch_size: [4, 8]
cell_reports: false
"""


def one_sweep(tmp: Path, jobs: int, k: int) -> dict[str, Any]:
    spec = load_sweep(tmp / "sweep.yaml")
    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    outcome = run_sweep(spec, tmp / f"out_j{jobs}_{k}", jobs=jobs, report=False)
    wall = time.perf_counter() - t0
    rows = outcome.rows
    assert all(r["status"] == "ok" for r in rows), [r["error"] for r in rows]
    runs = sum(float(r["run_wall_s"]) for r in rows)
    cells = sum(float(r["wall_time_s"]) for r in rows)
    return {"jobs": jobs, "wall_s": wall, "cells": len(rows), "sum_run_s": runs, "sum_cell_s": cells,
            "overhead_per_cell_s": (wall * jobs - runs) / len(rows),
            "in_worker_per_cell_s": (cells - runs) / len(rows), "load_before": load,
            "ate_rmse_m": [r["ate_rmse_m"] for r in rows]}


def ray_costs() -> dict[str, float]:
    """Ray's fixed costs on this machine: start, an empty task (first, then each of 8), shutdown."""
    import ray

    t0 = time.perf_counter()
    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False, logging_level="warning")
    t1 = time.perf_counter()
    nothing = ray.remote(num_cpus=1)(lambda: None)
    ray.get(nothing.remote())
    t2 = time.perf_counter()
    ray.get([nothing.remote() for _ in range(8)])
    t3 = time.perf_counter()
    ray.shutdown()
    return {"start_s": t1 - t0, "first_task_s": t2 - t1, "task_ms": 1e3 * (t3 - t2) / 8,
            "shutdown_s": time.perf_counter() - t3}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=6.0, help="seconds of each simulated recording")
    ap.add_argument("--repeats", type=int, default=1, help="sweeps per --jobs value (median)")
    args = ap.parse_args()
    samples: dict[int, list[dict[str, Any]]] = {1: [], 2: []}
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        (tmp / "sweep.yaml").write_text(SWEEP.format(duration=args.duration))
        for k in range(args.repeats):
            for jobs in ((1, 2) if k % 2 == 0 else (2, 1)):
                s = one_sweep(tmp, jobs, k)
                samples[jobs].append(s)
                print(f"jobs {jobs}: {s['wall_s']:.1f} s wall, runs {s['sum_run_s']:.1f} s, "
                      f"load {s['load_before']:.2f}", flush=True)
    costs = ray_costs()
    med = {j: statistics.median(s["wall_s"] for s in v) for j, v in samples.items()}
    over = {j: statistics.median(s["overhead_per_cell_s"] for s in v) for j, v in samples.items()}
    same = all(a["ate_rmse_m"] == b["ate_rmse_m"] for a in samples[1] for b in samples[2])
    load = os.getloadavg()
    inw = {j: statistics.median(s["in_worker_per_cell_s"] for s in v) for j, v in samples.items()}
    print(f"\n{'jobs':>5s} {'wall s':>8s} {'cost per cell s':>16s} {'in the worker s':>16s}")
    for j in (1, 2):
        print(f"{j:5d} {med[j]:8.1f} {over[j]:16.2f} {inw[j]:16.2f}")
    print(f"Ray alone: start {costs['start_s']:.1f} s, first (empty) task {costs['first_task_s']:.2f} s, "
          f"then {costs['task_ms']:.1f} ms per task, shutdown {costs['shutdown_s']:.1f} s")
    print(f"speed-up jobs 2 / jobs 1: {med[1] / med[2]:.2f}x (ideal 2x); identical ATE in both: {same}")
    print(f"load average after: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on {os.cpu_count()} CPUs")
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps({
        "duration_s": args.duration, "cells": 8, "repeats": args.repeats, "samples": samples,
        "median_wall_s": med, "speedup": med[1] / med[2], "ray_cost_per_cell_s": over,
        "in_worker_per_cell_s": inw,
        "identical_ate": same, "ray_alone": costs, "load_after": load, "cpus": os.cpu_count(),
        "python": platform.python_version()}, indent=2) + "\n")
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
