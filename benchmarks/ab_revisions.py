"""Whole-run speed of two revisions of tagvio in the same conditions (alternated runs).

    python benchmarks/ab_revisions.py --base 7c4f5fa                  # base against HEAD
    python benchmarks/ab_revisions.py --base A --head B --duration 10 --repeats 3

Both revisions are cloned from this repository's commits (uncommitted changes are not measured).

Why: this machine's speed drifts by +-20 % between runs of the same code (other virtual machines
on the host), so a speed-up measured against a number from an earlier day says little. This
script clones both revisions of this repository into a temporary folder, renders the simulator's
``default`` scene once (into an ``.npy`` both read, and a simulated EuRoC folder for ``tagvio
run``), then runs each configuration for the base and the head in turn, ``--repeats`` times,
each run in a fresh interpreter with that revision's ``src`` first on the path. The in-memory
runs use each revision's own ``benchmarks/vo_whole_run.py`` (``run_in_memory``, tags detected at
``quad_decimate`` 1 where it takes the argument; older revisions' default was 2); a configuration
a revision cannot run (e.g. ``tags`` in a process before that existed) is reported with its
error instead of a number.

Prints a table (real-time factor per run, main-process CPU per frame, ATE, the load) and writes
benchmarks/results/ab_revisions.json.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "ab_revisions.json"

# (name, kind, mode, how): kind "memory" runs vo_whole_run.run_in_memory, "run" tagvio run.
CONFIGS = (
    ("tags+vo in memory, process", "memory", "tags+vo", "process"),
    ("tags+vo in memory, sequential", "memory", "tags+vo", "sequential"),
    ("tags in memory, thread", "memory", "tags", "thread"),
    ("tags in memory, process", "memory", "tags", "process"),
    ("tagvio run --mode tags+vo", "run", "tags+vo", ""),
    ("tagvio run --mode tags", "run", "tags", ""),
)

# Run in a fresh interpreter with the revision's src first on sys.path; prints one JSON line.
CHILD = r'''
import json, os, sys
rev, kind, mode, how, npy, data, duration = sys.argv[1:8]
duration = float(duration)
sys.path.insert(0, os.path.join(rev, "benchmarks"))

def main():
    from tagvio.sim import generate, load_scenario
    if kind == "memory":
        from tagvio.pipeline.vo_sides import ArrayFrames
        from vo_whole_run import run_in_memory
        rec = generate(load_scenario("default"), seed=0, duration_s=duration)
        t = rec.frame_times_ns["cam0"]
        src = ArrayFrames(npy, t, rec.imu.t_ns, rec.imu.gyro, rec.imu.accel)
        import inspect
        # tags detected at quad_decimate 1 (tagvio run's default) in both revisions alike (the
        # function's default was 2 in older revisions)
        kw = {"quad_decimate": 1.0} if "quad_decimate" in inspect.signature(run_in_memory).parameters else {}
        r = run_in_memory(rec, src, mode, how, **kw)
        out = {"real_time_factor": r["real_time_factor"], "ate_m": r["ate_rmse_m"],
               "cpu_ms_per_frame_main": r["cpu_ms_per_frame_main"],
               "cpu_ms_per_frame_child": r.get("cpu_ms_per_frame_child")}
    else:
        from pathlib import Path
        import tempfile
        from tagvio.pipeline.config import RunConfig
        from tagvio.pipeline.runner import run
        cfg = RunConfig.from_dict({"mode": mode, "evaluation": {"align": "none"}})
        with tempfile.TemporaryDirectory() as tmp:
            s = run(Path(data), Path(tmp) / "run", cfg).summary
        out = {"real_time_factor": s["real_time_factor"], "ate_m": s["ate"]["translation_m"]["rmse"]}
    out["load"] = os.getloadavg()[0]
    print("AB-RESULT " + json.dumps(out))

if __name__ == "__main__":
    main()
'''


def _clone(rev: str, where: Path) -> Path:
    subprocess.run(["git", "clone", "-q", str(ROOT), str(where)], check=True)
    subprocess.run(["git", "-C", str(where), "checkout", "-q", rev], check=True)
    return where


def _prepare(tmp: Path, duration: float) -> tuple[Path, Path]:
    """The rendered frames (.npy) and a simulated EuRoC folder, made once by this checkout."""
    import numpy as np

    from tagvio.sim import generate, load_scenario, simulate

    rec = generate(load_scenario("default"), seed=0, duration_s=duration)
    npy = tmp / "cam0.npy"
    np.save(npy, np.stack([rec.render("cam0", int(t)) for t in rec.frame_times_ns["cam0"].tolist()]))
    data = tmp / "euroc"
    simulate(load_scenario("default"), data, duration_s=duration, render=True, detections=False)
    return npy, data


def _one(rev_dir: Path, cfg: tuple[str, str, str, str], npy: Path, data: Path, duration: float,
         script: Path) -> dict[str, Any]:
    _, kind, mode, how = cfg
    env = {**os.environ, "PYTHONPATH": str(rev_dir / "src")}
    p = subprocess.run([sys.executable, str(script), str(rev_dir), kind, mode, how, str(npy), str(data),
                        str(duration)], env=env, capture_output=True, text=True, timeout=3600)
    for line in p.stdout.splitlines():
        if line.startswith("AB-RESULT "):
            res: dict[str, Any] = json.loads(line[len("AB-RESULT "):])
            return res
    tail = (p.stderr.strip().splitlines() or ["no output"])[-1]
    return {"error": tail[:300]}


def _fmt(r: dict[str, Any]) -> str:
    if "error" in r:
        return "n/a"
    cpu = r.get("cpu_ms_per_frame_main")
    return f"{r['real_time_factor']:.2f}x" + (f" ({cpu:.1f} ms)" if cpu is not None else "")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--base", required=True, help="the earlier revision (a git revision of this repository)")
    ap.add_argument("--head", default="HEAD", help="the later revision (default HEAD)")
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()
    doc: dict[str, Any] = {"base": args.base, "head": args.head, "duration_s": args.duration,
                           "repeats": args.repeats, "load_before": os.getloadavg(), "configs": {}}
    with tempfile.TemporaryDirectory() as t:
        tmp = Path(t)
        revs = {"base": _clone(args.base, tmp / "base"), "head": _clone(args.head, tmp / "head")}
        script = tmp / "ab_child.py"
        script.write_text(CHILD)
        npy, data = _prepare(tmp, args.duration)
        print(f"{args.duration:.0f} s default rendered; base {args.base}, head {args.head}; "
              f"load {os.getloadavg()}")
        print(f"{'configuration':32s} | {'base':>34s} | {'head':>34s}")
        for cfg in CONFIGS:
            runs: dict[str, list[dict[str, Any]]] = {"base": [], "head": []}
            for _ in range(args.repeats):
                for side in ("base", "head"):  # alternated: both sides see the same drift
                    runs[side].append(_one(revs[side], cfg, npy, data, args.duration, script))
            doc["configs"][cfg[0]] = runs
            cells = {s: " / ".join(_fmt(r) for r in rs) for s, rs in runs.items()}
            print(f"{cfg[0]:32s} | {cells['base']:>34s} | {cells['head']:>34s}", flush=True)
            for side, rs in runs.items():
                for r in rs:
                    if "error" in r:
                        print(f"    {side}: {r['error']}")
    doc["load_after"] = os.getloadavg()
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(doc, indent=2))
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
