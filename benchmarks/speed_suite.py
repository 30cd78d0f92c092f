"""The speed suite (issue 19): whole runs of a simulated scene (``default`` unless
``--scenario``), the previous revision against this one (and this one with
``estimator.corner_factors=builtin``), alternated.

    PYTHONPATH=src /work/venv/bin/python benchmarks/speed_suite.py [--base ca479e2] [--duration 12]
        [--repeats 2] [--rows tags,tags+vo]
    # the AprilGrid row: the estimator alone (detections given), extrinsics estimated
    PYTHONPATH=src /work/venv/bin/python benchmarks/speed_suite.py --scenario calib-aprilgrid \
        --no-render --rows tags --no-builtin --duration 20 \
        --settings '{"cameras": ["cam0"], "estimator": {"estimate_extrinsics": ["cam0"]}}' \
        --out benchmarks/results/speed_suite_aprilgrid.json

Each revision is cloned from this repository's commits into a temporary folder (uncommitted
changes are not measured) and its compiled kernels built there once (:data:`WARM`); the scene is
simulated once (EuRoC folder with rendered images and the simulator's tag detections, which
``tagvio run`` reads instead of detecting). Every run is a fresh interpreter with that revision's
``src`` first on the path, running ``tagvio run``'s runner in process; the variants take turns in
each repeat (base, head, head builtin, base, ...), since this machine's speed drifts between
minutes. Per run: real-time factor (data seconds per wall second), CPU seconds (main process and
the matching process), per-stage mean ms per frame from ``timing.csv``'s summary (frontend, build,
optimize, marginalize, estimator), peak RSS (the main process's VmHWM; the matching process's
ru_maxrss, which starts from its parent's size at the spawn), ATE (translation RMSE, SE(3)
alignment) and the load average. Prints a table (medians over the repeats, and head/base ratios)
and writes benchmarks/results/speed_suite.json.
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
OUT = ROOT / "benchmarks" / "results" / "speed_suite.json"
STAGES = ("frontend", "build", "optimize", "marginalize", "estimator")

CHILD = r'''
import json, os, resource, sys, tempfile
from pathlib import Path


def _vm_hwm_mib():
    """This process's peak RSS (VmHWM; getrusage's ru_maxrss survives exec and would report the
    suite's own peak, which rendered the scene)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024.0
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def main():
    data, mode, settings, stages = sys.argv[1], sys.argv[2], json.loads(sys.argv[3]), sys.argv[4].split(",")
    from tagvio.pipeline.config import RunConfig
    from tagvio.pipeline.runner import run
    cfg = RunConfig.from_dict({"mode": mode, **settings})
    with tempfile.TemporaryDirectory() as tmp:
        s = run(Path(data), Path(tmp) / "run", cfg).summary
    t = s["timing_ms"]
    cpu = s["cpu_s"]
    out = {
        "real_time_factor": s["real_time_factor"], "wall_s": s["wall_time_s"],
        "cpu_s_main": cpu.get("run"), "cpu_s_matching": cpu.get("matching_process"),
        "ms_per_frame": {k: t[k]["mean"] for k in stages if k in t and t[k].get("mean") is not None},
        "ate_m": s["ate"]["translation_m"]["rmse"], "frames": s["frames"],
        "peak_rss_mib": _vm_hwm_mib(),
        "peak_rss_child_mib": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0,
        "counts": {k: v for k, v in s.get("estimator_counts", {}).items() if k.startswith("corner_factors")},
        "load": os.getloadavg()[0],
    }
    print("SPEED-RESULT " + json.dumps(out))


if __name__ == "__main__":  # the matching process (spawn) imports this file again
    main()
'''


#: compiled kernels a revision may have (numba, cache=True): built once before the timed runs, as
#: on a user's machine after the first run (the first build takes ~3 s)
WARM = """
import importlib
for name in ("tagvio.estimator.tag_kernel", "tagvio.frontend.patch_kernel"):
    try:
        m = importlib.import_module(name)
    except ImportError:
        continue
    for fn in ("kernel", "exposure"):
        if hasattr(m, fn):
            getattr(m, fn)()
"""


def _clone(rev: str, where: Path) -> Path:
    subprocess.run(["git", "clone", "-q", str(ROOT), str(where)], check=True)
    subprocess.run(["git", "-C", str(where), "checkout", "-q", rev], check=True)
    env = {**os.environ, "PYTHONPATH": str(where / "src")}
    subprocess.run([sys.executable, "-c", WARM], env=env, check=True, cwd=str(where))
    return where


def _one(rev_dir: Path, data: Path, mode: str, settings: dict[str, Any], script: Path) -> dict[str, Any]:
    env = {**os.environ, "PYTHONPATH": str(rev_dir / "src")}
    p = subprocess.run([sys.executable, str(script), str(data), mode, json.dumps(settings),
                        ",".join(STAGES)], env=env,
                       capture_output=True, text=True, timeout=3600, cwd=str(rev_dir))
    for line in p.stdout.splitlines():
        if line.startswith("SPEED-RESULT "):
            res: dict[str, Any] = json.loads(line[len("SPEED-RESULT "):])
            return res
    tail = (p.stderr.strip().splitlines() or ["no output"])[-1]
    return {"error": tail[:300]}


def _median(runs: list[dict[str, Any]], key: str) -> float | None:
    vals = [r[key] for r in runs if "error" not in r and r.get(key) is not None]
    return float(statistics.median(vals)) if vals else None


def _summary(runs: list[dict[str, Any]]) -> dict[str, Any]:
    ok = [r for r in runs if "error" not in r]
    out: dict[str, Any] = {k: _median(ok, k) for k in ("real_time_factor", "wall_s", "cpu_s_main",
                                                        "cpu_s_matching", "ate_m", "peak_rss_mib",
                                                        "peak_rss_child_mib", "load")}
    out["ms_per_frame"] = {s: float(statistics.median([r["ms_per_frame"][s] for r in ok]))
                           for s in STAGES if ok and all(s in r["ms_per_frame"] for r in ok)}
    out["errors"] = [r["error"] for r in runs if "error" in r]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--base", default="ca479e2", help="the previous revision (default ca479e2)")
    ap.add_argument("--head", default="HEAD")
    ap.add_argument("--duration", type=float, default=12.0, help="simulated seconds (default 12)")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--rows", default="tags,tags+vo", help="modes, comma-separated")
    ap.add_argument("--no-builtin", action="store_true", help="leave out the built-in corner factor variant")
    ap.add_argument("--scenario", default="default", help="the simulator's scenario (default 'default')")
    ap.add_argument("--no-render", action="store_true",
                    help="no images: the runs read the simulator's tag detections (the estimator alone)")
    ap.add_argument("--settings", default="{}",
                    help="run settings (JSON) for every variant, e.g. "
                         "'{\"cameras\": [\"cam0\"], \"estimator\": {\"estimate_extrinsics\": [\"cam0\"]}}'")
    ap.add_argument("--out", default=str(OUT), help=f"the JSON written (default {OUT.relative_to(ROOT)})")
    args = ap.parse_args()
    common: dict[str, Any] = json.loads(args.settings)

    def with_common(extra: dict[str, Any]) -> dict[str, Any]:
        out = {**common, **extra}
        if "estimator" in common and "estimator" in extra:
            out["estimator"] = {**common["estimator"], **extra["estimator"]}
        return out

    variants: list[tuple[str, str, dict[str, Any]]] = [("base", "base", with_common({})),
                                                       ("head", "head", with_common({}))]
    if not args.no_builtin:
        variants.append(("head builtin", "head", with_common({"estimator": {"corner_factors": "builtin"}})))
    rows = [m.strip() for m in args.rows.split(",") if m.strip()]
    doc: dict[str, Any] = {"base": args.base, "head": args.head, "scenario": args.scenario,
                           "render": not args.no_render, "settings": common,
                           "duration_s": args.duration, "repeats": args.repeats,
                           "load_before": os.getloadavg(), "cpus": os.cpu_count(), "rows": {}}
    with tempfile.TemporaryDirectory() as t:
        tmp = Path(t)
        revs = {"base": _clone(args.base, tmp / "base"), "head": _clone(args.head, tmp / "head")}
        from tagvio.sim import load_scenario, simulate

        data = tmp / args.scenario
        simulate(load_scenario(args.scenario), data, duration_s=args.duration, render=not args.no_render,
                 detections=True)
        script = tmp / "speed_child.py"
        script.write_text(CHILD)
        for mode in rows:
            runs: dict[str, list[dict[str, Any]]] = {name: [] for name, _, _ in variants}
            for rep in range(args.repeats):
                for name, rev, settings in variants:
                    r = _one(revs[rev], data, mode, settings, script)
                    runs[name].append(r)
                    shown = r.get("error") or f"{r['real_time_factor']:.2f}x, load {r['load']:.1f}"
                    print(f"  {mode:8s} {name:13s} run {rep + 1}: {shown}", flush=True)
            doc["rows"][mode] = {name: {"runs": rs, "median": _summary(rs)} for name, rs in runs.items()}
    doc["load_after"] = os.getloadavg()
    print(f"\nsimulated {args.scenario!r}, {args.duration:g} s; medians of {args.repeats} alternated runs; "
          f"load {doc['load_before'][0]:.1f} before, {doc['load_after'][0]:.1f} after")
    head = (f"{'row':8s} {'variant':13s} {'RTF':>6s} {'CPU s':>6s} {'match':>6s} "
            + " ".join(f"{s[:8]:>8s}" for s in STAGES) + f" {'RSS MiB':>8s} {'ATE mm':>8s}")
    print(head + "\n" + "-" * len(head))
    for mode, by in doc["rows"].items():
        for name, res in by.items():
            m = res["median"]
            if m["real_time_factor"] is None:
                print(f"{mode:8s} {name:13s} n/a ({'; '.join(m['errors'])})")
                continue
            ms = " ".join(f"{m['ms_per_frame'].get(s, float('nan')):8.2f}" for s in STAGES)
            match = m["cpu_s_matching"]
            print(f"{mode:8s} {name:13s} {m['real_time_factor']:6.2f} {m['cpu_s_main']:6.2f} "
                  f"{match if match is not None else float('nan'):6.2f} {ms} {m['peak_rss_mib']:8.0f} "
                  f"{1e3 * m['ate_m']:8.4f}")
        base = by["base"]["median"]
        for name in by:
            m = by[name]["median"]
            if name == "base" or m["real_time_factor"] is None or base["real_time_factor"] is None:
                continue
            ratio = {"rtf": m["real_time_factor"] / base["real_time_factor"],
                     "cpu_main": m["cpu_s_main"] / base["cpu_s_main"],
                     "ate": m["ate_m"] / base["ate_m"]}
            by[name]["ratio_to_base"] = ratio
            print(f"{'':8s} {name + '/base':13s} RTF x{ratio['rtf']:.2f}, main CPU x{ratio['cpu_main']:.2f}, "
                  f"ATE x{ratio['ate']:.4f}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=1) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
