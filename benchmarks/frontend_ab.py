"""The ``tags+vo`` frontend row: two revisions of tagvio alternated on one simulated recording.

    python benchmarks/frontend_ab.py --base a8fc296              # base against HEAD, 8 s default
    python benchmarks/frontend_ab.py --base A --head B --duration 8 --repeats 3 --scenario stereo
    python benchmarks/frontend_bench.py --tags-vo a8fc296        # the same from the frontend bench

Both revisions' ``src`` are exported from this repository's commits (``git archive``: uncommitted
changes are not measured). The scenario is simulated once (images and ``tag_detections.csv``: the
tags are read from the recording's file, as in issue 19's measurement), then, alternating base and
head ``--repeats`` times, each revision in a fresh interpreter:

- **replay**: the visual frontend alone (``VisualFrontend.process`` of cam0, true poses, the
  recording's tag quads) over the decoded frames: wall and CPU ms a frame, the frontend's own
  stage times, and a hash of every frame's point ids, pixels and normalized coordinates (equal
  hashes: the two revisions track bit for bit the same);
- **run**: ``tagvio run --mode tags+vo`` on the recording: real-time factor, the per-frame
  ``frontend`` and ``estimator`` times of ``timing.csv`` (the matching process's ``frontend``
  time includes its wait for the estimator's feedback, ``frontend.feedback_lag``), the CPU seconds
  a frame of each process, and the ATE.

Prints a table (median over the repeats, with the load) and writes
benchmarks/results/frontend_ab.json.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "frontend_ab.json"

# Run in a fresh interpreter with the revision's src on sys.path; prints one JSON line.
REPLAY = r'''
import hashlib, json, sys, time
import numpy as np
from tagvio.frontend.visual import VisualFrontend
from tagvio.io.euroc import read_image
from tagvio.mapping.map import Map
from tagvio.sim import generate, load_scenario
scenario, duration = sys.argv[1], float(sys.argv[2])
rec = generate(load_scenario(scenario), seed=0, duration_s=duration)
cal = rec.rig.cameras[0]
frames = sorted(sys.argv[3:])
imgs = [read_image(f) for f in frames]
ts = rec.frame_times_ns["cam0"].tolist()[:len(imgs)]  # (a warm-up replays the first few)
dets = {m.t_ns: m for m in rec.tag_detections["cam0"]}
fe = VisualFrontend(cal.camera, "cam0", Map())
h = hashlib.sha256()
wall, stages = 0.0, {}
c0 = time.process_time()
for k, t in enumerate(ts):
    T = rec.pose_at(int(t)) @ np.asarray(cal.T_b_c)
    t0 = time.perf_counter()
    r = fe.process(imgs[k], int(t), T, dets.get(int(t), ()))
    wall += time.perf_counter() - t0
    for a, b in r.timing_ms.items():
        stages[a] = stages.get(a, 0.0) + float(b) / len(ts)
    for arr in (r.point_ids, r.uv, r.xn):
        h.update(np.ascontiguousarray(arr).tobytes())
cpu = time.process_time() - c0
print("AB-RESULT " + json.dumps({"frames": len(ts), "wall_ms": 1e3 * wall / len(ts),
      "cpu_ms": 1e3 * cpu / len(ts), "stages_ms": stages, "tracks_hash": h.hexdigest()[:16],
      "tracks": int(fe.totals.get("tracks", 0))}))
'''


def _export(rev: str, where: Path) -> Path:
    """``rev``'s src (and benchmarks) in ``where``."""
    where.mkdir(parents=True)
    arch = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "src"], check=True, capture_output=True)
    subprocess.run(["tar", "-x", "-C", str(where)], input=arch.stdout, check=True)
    return where


def _replay(rev_dir: Path, scenario: str, duration: float, frames: list[str]) -> dict[str, Any]:
    env = {**os.environ, "PYTHONPATH": str(rev_dir / "src")}
    p = subprocess.run([sys.executable, "-c", REPLAY, scenario, str(duration), *frames], env=env,
                       capture_output=True, text=True, timeout=1800)
    for line in p.stdout.splitlines():
        if line.startswith("AB-RESULT "):
            res: dict[str, Any] = json.loads(line[len("AB-RESULT "):])
            return res
    return {"error": (p.stderr.strip().splitlines() or ["no output"])[-1][:300]}


def _run(rev_dir: Path, data: Path, out: Path, cameras: str) -> dict[str, Any]:
    env = {**os.environ, "PYTHONPATH": str(rev_dir / "src"), "MPLBACKEND": "Agg"}
    cmd = [sys.executable, "-m", "tagvio.cli.main", "run", str(data), "--mode", "tags+vo",
           "--cameras", cameras, "--out", str(out), "--quiet"]
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=3600)
    if p.returncode != 0:
        return {"error": (p.stderr.strip().splitlines() or ["no output"])[-1][:300]}
    s = json.loads((out / "summary.json").read_text())
    n = int(s["timing_ms"]["frontend"]["n"])
    cpu = s.get("cpu_s", {})
    return {
        "real_time_factor": s["real_time_factor"],
        "frontend_ms": s["timing_ms"]["frontend"]["mean"],
        "estimator_ms": s["timing_ms"]["estimator"]["mean"],
        "matching_cpu_ms": 1e3 * cpu["matching_process"] / n if "matching_process" in cpu else None,
        "run_cpu_ms": 1e3 * cpu["run"] / n if "run" in cpu else None,
        "ate_mm": 1e3 * s["ate"]["translation_m"]["rmse"],
        "tracks": s.get("visual_frontend", {}).get("counts", {}).get("tracks"),
    }


def _med(runs: list[dict[str, Any]], key: str) -> float | None:
    vals = [r[key] for r in runs if "error" not in r and r.get(key) is not None]
    return float(statistics.median(vals)) if vals else None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--base", required=True, help="the revision before (a commit of this repository)")
    ap.add_argument("--head", default="HEAD")
    ap.add_argument("--scenario", default="default")
    ap.add_argument("--duration", type=float, default=8.0)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    from tagvio.sim import generate, load_scenario, simulate

    with tempfile.TemporaryDirectory(prefix="tagvio-frontend-ab-") as tmp_s:
        tmp = Path(tmp_s)
        revs = {"base": _export(args.base, tmp / "base"), "head": _export(args.head, tmp / "head")}
        data = tmp / "data"
        rec = generate(load_scenario(args.scenario), seed=0, duration_s=args.duration)
        simulate(load_scenario(args.scenario), data, duration_s=args.duration, render=True, detections=True)
        frames = sorted(str(f) for f in (data / "mav0" / "cam0" / "data").glob("*.png"))
        cameras = ",".join(c.name for c in rec.rig.cameras)
        runs: dict[str, dict[str, list[dict[str, Any]]]] = {k: {"replay": [], "run": []} for k in revs}
        for name in revs:  # warm-up, not timed: a compiled kernel's cache in the exported tree
            _replay(revs[name], args.scenario, args.duration, frames[:5])
        for i in range(args.repeats):
            order = ("base", "head") if i % 2 == 0 else ("head", "base")
            for name in order:
                runs[name]["replay"].append(_replay(revs[name], args.scenario, args.duration, frames))
                runs[name]["run"].append(_run(revs[name], data, tmp / f"run-{name}-{i}", cameras))
                print(name, i, runs[name]["replay"][-1], runs[name]["run"][-1], "load",
                      f"{os.getloadavg()[0]:.1f}", flush=True)
    load = os.getloadavg()
    print(f"\n{args.scenario} {args.duration:g} s, tags+vo ({cameras}), {args.repeats} alternated "
          f"repeats, load {load[0]:.1f}/{load[1]:.1f}/{load[2]:.1f}; medians")
    cols = (("replay", "wall_ms", "replay wall ms"), ("replay", "cpu_ms", "replay CPU ms"),
            ("run", "real_time_factor", "run RTF"), ("run", "frontend_ms", "frontend ms"),
            ("run", "matching_cpu_ms", "matching CPU ms"), ("run", "estimator_ms", "estimator ms"),
            ("run", "ate_mm", "ATE mm"))
    print(f"{'revision':10s}" + "".join(f"{c[2]:>17s}" for c in cols) + "  tracks hash")
    table: dict[str, dict[str, Any]] = {}
    for name in revs:
        row = {c[1]: _med(runs[name][c[0]], c[1]) for c in cols}
        hashes = sorted({r.get("tracks_hash", "error") for r in runs[name]["replay"]})
        row["tracks_hash"] = ",".join(hashes)
        table[name] = row
        print(f"{name:10s}" + "".join(f"{'-' if row[c[1]] is None else format(row[c[1]], '.3f'):>17s}"
                                     for c in cols) + f"  {row['tracks_hash']}")
    b, h = table["base"], table["head"]
    ratios = {k: (h[k] / b[k] if h[k] and b[k] else None) for k in
              ("wall_ms", "cpu_ms", "real_time_factor", "frontend_ms", "matching_cpu_ms", "ate_mm")}
    print("head / base: " + ", ".join(f"{k} {v:.3f}" for k, v in ratios.items() if v is not None))
    print("tracks bit-identical:", b["tracks_hash"] == h["tracks_hash"])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({
        "base": args.base, "head": args.head, "scenario": args.scenario, "duration_s": args.duration,
        "repeats": args.repeats, "load_average": load, "table": table, "head_over_base": ratios,
        "tracks_identical": b["tracks_hash"] == h["tracks_hash"], "runs": runs,
    }, indent=2))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
