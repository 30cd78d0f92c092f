"""Simulator speed: generate() in memory, rendering frames/s at 752x480, and a full simulate to disk.

Usage: python benchmarks/sim_bench.py [--frames N] [--full]
Prints a table and writes benchmarks/results/sim_bench.json. ``--full`` also writes the whole 30 s
``default`` scenario (600 frames) as a EuRoC folder and times it end to end (the 60 s target).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from tagvio.sim import generate, load_scenario, simulate

RESULTS = Path(__file__).resolve().parent / "results" / "sim_bench.json"


def _render_rate(name: str, frames: int) -> dict[str, float]:
    rec = generate(load_scenario(name), seed=0)
    cams = [c.name for c in rec.rig.cameras]
    times = rec.frame_times_ns[cams[0]]
    idx = np.linspace(0, len(times) - 1, frames).astype(int)
    for c in cams:  # warm-up: rays, textures
        rec.render(c, int(times[0]))
    t0 = time.perf_counter()
    for k in idx:
        for c in cams:
            rec.render(c, int(times[k]))
    dt = time.perf_counter() - t0
    return {
        "frames": float(frames),
        "cameras": float(len(cams)),
        "seconds": dt,
        "frames_per_s": frames / dt,
        "images_per_s": frames * len(cams) / dt,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--full", action="store_true")
    args = ap.parse_args()
    results: dict[str, object] = {
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
    }
    scen = load_scenario("default")
    generate(scen, duration_s=1.0)
    t0 = time.perf_counter()
    reps = 5
    for s in range(reps):
        generate(scen, seed=s, duration_s=10.0)
    results["generate_10s_ms"] = (time.perf_counter() - t0) / reps * 1e3
    t0 = time.perf_counter()
    generate(load_scenario("long"), seed=0)
    results["generate_long_600s_s"] = time.perf_counter() - t0
    for name in ("default", "stereo"):
        results[f"render_{name}"] = _render_rate(name, args.frames)
    if args.full:
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            simulate(scen, Path(tmp) / "ds", fmt="euroc")
            results["simulate_default_euroc_600_frames_s"] = time.perf_counter() - t0
    print(f"{'measurement':42s} {'value':>12s}")
    print(f"{'generate() 10 s default (no images)':42s} {results['generate_10s_ms']:9.1f} ms")
    print(f"{'generate() long (600 s, no images)':42s} {results['generate_long_600s_s']:9.2f} s")
    for name in ("default", "stereo"):
        r = results[f"render_{name}"]
        assert isinstance(r, dict)
        print(
            f"{'render ' + name + ' 752x480 frames/s':42s} {r['frames_per_s']:9.2f}    "
            f"({r['images_per_s']:.2f} images/s, 600 frames in {600 / r['frames_per_s']:.0f} s)"
        )
    if args.full:
        print(
            f"{'simulate default -> EuRoC (600 frames)':42s} "
            f"{results['simulate_default_euroc_600_frames_s']:9.1f} s"
        )
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
