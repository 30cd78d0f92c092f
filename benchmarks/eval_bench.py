"""Timing of the evaluation on a 30,000-pose trajectory (the issue asks for well under a second).

Run: ``/work/venv/bin/python benchmarks/eval_bench.py [--n 30000] [--evo]``. Prints a table and
writes benchmarks/results/eval_bench.json. ``--evo`` also times evo 1.38 on the same data (slow).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from tagvio.evaluation import (
    EvaluationConfig,
    align,
    associate,
    ate,
    evaluate_trajectories,
    nees,
    rpe,
    segment_errors,
)
from tagvio.geometry.lie import se3_exp, se3_from_rt, so3_exp
from tagvio.io.trajectory import Trajectory, write_trajectory

OUT = Path(__file__).resolve().parent / "results" / "eval_bench.json"


def make_data(n: int, seed: int = 0) -> tuple[Trajectory, Trajectory]:
    """A 200 Hz reference of n poses and a noisy, transformed estimate with every pose jittered."""
    rng = np.random.default_rng(seed)
    t_ref = np.round((1.7e9 + np.arange(n) / 200.0) * 1e9).astype(np.int64)
    s = np.arange(n) / 200.0
    p = np.stack([5 * np.cos(0.2 * s), 4 * np.sin(0.27 * s), 1 + 0.5 * np.sin(0.5 * s)], axis=1)
    R = so3_exp(np.stack([0.1 * np.sin(0.3 * s), 0.1 * np.cos(0.2 * s), 0.25 * s], axis=1))
    T = se3_from_rt(R, p)
    xi = np.concatenate([rng.normal(0, 0.005, (n, 3)), rng.normal(0, 0.03, (n, 3))], axis=1)
    G = se3_from_rt(so3_exp(np.array([0.02, -0.03, 1.0])), np.array([1.0, 2.0, 0.5]))
    T_est = G @ T @ se3_exp(xi)
    cov = np.tile(np.diag([2.5e-5] * 3 + [9e-4] * 3), (n, 1, 1))
    est = Trajectory.from_matrices(t_ref + rng.integers(-2_000_000, 2_000_000, n), T_est)
    return Trajectory(est.t_ns, est.p, est.q_xyzw, cov), Trajectory.from_matrices(t_ref, T)


def timeit(fn: Callable[[], Any], repeat: int = 3) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=30_000)
    ap.add_argument("--evo", action="store_true", help="also time evo on the same data")
    args = ap.parse_args()
    est, ref = make_data(args.n)
    a = associate(est, ref)
    T = align(a.T_est, a.T_ref, "se3").apply(a.T_est)
    cfg = EvaluationConfig(align="se3", rpe_delta=1.0, rpe_unit="m")
    rows: list[tuple[str, float]] = [
        ("associate (evo rule, 10 ms)", timeit(lambda: associate(est, ref))),
        ("associate (interpolated)", timeit(lambda: associate(est, ref, interpolate=True))),
        ("align se3 (Umeyama)", timeit(lambda: align(a.T_est, a.T_ref, "se3"))),
        ("align sim3 (Umeyama)", timeit(lambda: align(a.T_est, a.T_ref, "sim3"))),
        ("align posyaw (4-DoF)", timeit(lambda: align(a.T_est, a.T_ref, "posyaw"))),
        ("ATE (translation + rotation)", timeit(lambda: ate(T, a.T_ref))),
        ("RPE delta 1 frame", timeit(lambda: rpe(T, a.T_ref, 1, "f"))),
        ("RPE delta 1 m (consecutive)", timeit(lambda: rpe(T, a.T_ref, 1.0, "m"))),
        ("RPE delta 1 m (all pairs)", timeit(lambda: rpe(T, a.T_ref, 1.0, "m", all_pairs=True))),
        ("segment errors (5 lengths)", timeit(lambda: segment_errors(T, a.T_ref))),
        ("NEES", timeit(lambda: nees(T, a.T_ref, a.cov_est))),  # type: ignore[arg-type]
        ("evaluate_trajectories (all)", timeit(lambda: evaluate_trajectories(est, ref, cfg))),
    ]
    evo_rows: list[tuple[str, float]] = []
    if args.evo:
        evo_rows = time_evo(est, ref)
    cpu = platform.processor() or platform.machine()
    print(f"evaluation of {args.n} poses ({len(a)} matched), best of 3, {cpu}")
    print(f"{'step':<36}{'ms':>10}")
    for name, ms in rows + evo_rows:
        print(f"{name:<36}{ms:>10.1f}")
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(
        json.dumps(
            {
                "n_poses": args.n,
                "matched": len(a),
                "python": platform.python_version(),
                "numpy": np.__version__,
                "timings_ms": dict(rows),
                "evo_timings_ms": dict(evo_rows),
            },
            indent=2,
        )
        + "\n"
    )
    print(f"written {OUT}")


def time_evo(est: Trajectory, ref: Trajectory) -> list[tuple[str, float]]:
    """evo 1.38 on the same data, through TUM files (its HOME settings go to a tmp dir)."""
    with tempfile.TemporaryDirectory() as d:
        os.environ["HOME"] = d
        from evo.core import metrics, sync
        from evo.tools import file_interface

        write_trajectory(Path(d) / "e.tum", est, "tum")
        write_trajectory(Path(d) / "r.tum", ref, "tum")
        r = file_interface.read_tum_trajectory_file(str(Path(d) / "r.tum"))
        e = file_interface.read_tum_trajectory_file(str(Path(d) / "e.tum"))
        out = [("evo: associate", timeit(lambda: sync.associate_trajectories(r, e), 1))]
        r2, e2 = sync.associate_trajectories(r, e)
        out.append(("evo: align se3", timeit(lambda: e2.align(r2), 1)))

        def ape() -> None:
            m = metrics.APE(metrics.PoseRelation.translation_part)
            m.process_data((r2, e2))

        def rpe_m() -> None:
            m = metrics.RPE(metrics.PoseRelation.translation_part, 1.0, metrics.Unit.meters)
            m.process_data((r2, e2))

        out += [("evo: APE", timeit(ape, 1)), ("evo: RPE delta 1 m", timeit(rpe_m, 1))]
        return out


if __name__ == "__main__":
    main()
