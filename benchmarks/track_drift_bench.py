"""Track drift benchmark: how far tracks slide from their scene point, and what the frontend costs.

    python benchmarks/track_drift_bench.py                 # 10 s of the default scene
    python benchmarks/track_drift_bench.py --duration 5

Renders the simulator's ``default`` scene (752x480, rendering not timed), runs the visual
frontend on it with the true camera poses, with and without the refinement against reference
patches (``VisualConfig.patches``), and measures every stored observation against the truth:
the pixel distance between the observation and the true projection of the scene point its track
was created on (``tagvio.mapping.truth.track_drift``), by the observation's age (frames since
the track's first observation). Also the frontend's time per frame (wall and process CPU, median
and 95th percentile) and its stages (``klt_ms``, ``refine_ms``, ...). Prints tables and writes
benchmarks/results/track_drift_bench.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from tagvio.frontend.patches import PatchConfig
from tagvio.frontend.tracker import KltConfig
from tagvio.frontend.visual import VisualConfig, VisualFrontend
from tagvio.mapping.map import Map
from tagvio.mapping.truth import track_drift
from tagvio.sim import generate, load_scenario

OUT = Path(__file__).resolve().parents[1] / "benchmarks" / "results" / "track_drift_bench.json"
AGE_BINS = (1, 2, 5, 10, 20, 40, 80, 160)


def run(rec: Any, frames: list[tuple[int, np.ndarray]], config: VisualConfig) -> dict[str, Any]:
    cal = rec.rig.cameras[0]
    T_b_c = np.asarray(cal.T_b_c)
    m = Map(max_observations=100_000, max_retired=100_000)  # keep every observation for the truth
    fe = VisualFrontend(cal.camera, cal.name, m, config)
    wall, cpu = [], []
    stages: dict[str, list[float]] = {}
    for t, img in frames:
        T = rec.pose_at(t) @ T_b_c
        c0, t0 = time.process_time(), time.perf_counter()
        res = fe.process(img, t, T)
        wall.append(1e3 * (time.perf_counter() - t0))
        cpu.append(1e3 * (time.process_time() - c0))
        for k, v in res.timing_ms.items():
            stages.setdefault(k, []).append(v)
    d = track_drift([*m.points(), *m.retired()], cal.camera, lambda t: rec.pose_at(int(t)) @ T_b_c,
                    rec.world.intersect)
    tot = fe.totals
    return {
        "frame_wall_ms": {"median": float(np.median(wall)), "p95": float(np.percentile(wall, 95))},
        "frame_cpu_ms": {"median": float(np.median(cpu)), "p95": float(np.percentile(cpu, 95))},
        "stages_median_ms": {k: float(np.median(v)) for k, v in sorted(stages.items())},
        "drift_by_age": [
            {"ages": b, "n": n, "median_px": med, "p90_px": p90} for b, n, med, p90 in d.by_age(AGE_BINS)
        ],
        "drift_median_px_age_ge_20": float(np.median(d.err_px[d.age >= 20])) if np.any(d.age >= 20) else None,
        "tracks_per_frame": tot.get("tracks", 0) / max(1, len(frames)),
        "counts": {k: int(v) for k, v in sorted(tot.items())},
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=10.0, help="seconds of the default scene")
    args = ap.parse_args()
    rec = generate(load_scenario("default"), seed=0, duration_s=args.duration)
    t0 = time.perf_counter()
    frames = [(int(t), rec.render("cam0", int(t))) for t in rec.frame_times_ns["cam0"].tolist()]
    print(f"default: rendered {len(frames)} frames in {time.perf_counter() - t0:.1f} s (not timed)")
    configs = {
        "KLT only (frame to frame)": replace(
            VisualConfig(), klt=KltConfig(), patches=PatchConfig(enabled=False)  # with the backward check
        ),
        "KLT full res. 21 px + ref. patches": replace(VisualConfig(), klt=KltConfig(backward_check=False)),
        "KLT + reference patches (default)": VisualConfig(),  # KLT at half resolution, 11 px
    }
    rows = {name: run(rec, frames, cfg) for name, cfg in configs.items()}
    names = list(rows)
    print(f"\ndrift against the true projection, px (median / 90th percentile) by age in frames; load "
          f"{os.getloadavg()[0]:.2f}")
    print(f"{'age':>10s}" + "".join(f"{n[:34]:>36s}" for n in names))
    for k, b in enumerate(rows[names[0]]["drift_by_age"]):
        line = f"{b['ages']:>10s}"
        for n in names:
            r = rows[n]["drift_by_age"][k]
            cell = "-" if not r["n"] else f"{r['median_px']:.3f} / {r['p90_px']:.3f} ({r['n']})"
            line += f"{cell:>36s}"
        print(line)
    print("\nstages, median ms per frame")
    keys = sorted({k for n in names for k in rows[n]["stages_median_ms"]})
    for k in keys:
        vals = [rows[n]["stages_median_ms"].get(k, float("nan")) for n in names]
        print(f"{k:>20s}" + "".join(f"{v:>36.2f}" for v in vals))
    for n in names:
        r = rows[n]
        fw, fc = r["frame_wall_ms"], r["frame_cpu_ms"]
        print(f"{n}: whole frame {fw['median']:.2f} ms (p95 {fw['p95']:.2f}), CPU {fc['median']:.2f} ms; "
              f"{r['tracks_per_frame']:.0f} tracks per frame")
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps({"machine": platform.platform(), "python": platform.python_version(),
                               "load_average": os.getloadavg(), "duration_s": args.duration,
                               "frames": len(frames), "runs": rows}, indent=2))
    print(f"wrote {OUT}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
