"""Soak: memory and per-frame time over a long simulated run, per mode (``tags``, ``tags+vo``, ``vo``).

The simulator's ``long`` scenario (the default hand-held sweep for 10 minutes, 12,000 frames at
20 Hz, 752x480, rendered once into an EuRoC folder that later runs reuse) runs through
:func:`tagvio.pipeline.runner.run` with the default settings of each mode, as ``tagvio run`` runs
it (PNG decoding, tag detection, the matching process, every output file). Each mode runs in a
fresh worker process, one mode after the other. During the run a thread samples the resident set
size (RSS, psutil) of the worker (the run's main process) and of each of its child processes (the
matching process) every ``--sample-s`` seconds; the run's progress callback gives each frame's
wall time.

Printed per mode and process: RSS over the first and the last minute of data (median of the
samples), the growth per frame between the two (KB: the difference over the frames between the
two minutes' middles), and the wall time per frame over each minute (ms). Acceptance (issue 18):
growth under 5 KB a frame in every mode and process. The samples go to
``benchmarks/results/soak.json`` (under ``--label``, other labels kept) and a plot of RSS and
per-frame time over the run to ``benchmarks/results/soak.png``.

    python benchmarks/soak.py                       # 600 s per mode (about an hour on 2 cores)
    python benchmarks/soak.py --duration 60 --modes tags+vo
    python benchmarks/soak.py --pythonpath /tmp/base/src --label before   # another revision
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
MODES = ("tags", "tags+vo", "vo")
ACCEPT_KB = 5.0


# ------------------------------------------------------------------------------ the worker


def _classify(cmdline: list[str]) -> str:
    text = " ".join(cmdline)
    if "resource_tracker" in text:
        return "resource_tracker"
    if "multiprocessing" in text or "spawn_main" in text:
        return "matching"
    return "other"


def worker(data: Path, mode: str, out_json: Path, sample_s: float) -> None:
    """One run of ``mode`` on ``data`` in this process, sampled; raw samples to ``out_json``."""
    import psutil

    from tagvio.pipeline.config import RunConfig
    from tagvio.pipeline.progress import ProgressInfo
    from tagvio.pipeline.runner import run

    me = psutil.Process()
    frames: list[tuple[float, int, int]] = []  # (wall s, frames done, t_ns)
    samples: list[dict[str, Any]] = []
    stop = threading.Event()
    t_start = time.perf_counter()

    def sample() -> None:
        while not stop.is_set():
            row: dict[str, Any] = {"wall_s": time.perf_counter() - t_start,
                                   "frames": frames[-1][1] if frames else 0,
                                   "parent": me.memory_info().rss}
            for c in me.children(recursive=True):
                try:
                    kind = _classify(c.cmdline())
                    row[kind] = max(row.get(kind, 0), c.memory_info().rss)
                except (psutil.NoSuchProcess, psutil.AccessDenied):
                    pass
            samples.append(row)
            stop.wait(sample_s)

    def progress(info: ProgressInfo) -> None:
        frames.append((time.perf_counter() - t_start, info.frames, info.t_ns))

    th = threading.Thread(target=sample, name="soak-sampler", daemon=True)
    th.start()
    out_dir = Path(tempfile.mkdtemp(prefix=f"tagvio-soak-{mode.replace('+', '_')}-"))
    try:
        res = run(data, out_dir / "run", RunConfig().with_overrides(mode=mode), progress=progress)
        summary = res.summary
    finally:
        stop.set()
        th.join()
    out = {"mode": mode, "frames": frames, "samples": samples, "wall_s": time.perf_counter() - t_start,
           "status": summary.get("status"), "ate_online_m": res.ate_rmse_m,
           "map_points": (summary.get("map") or {}).get("points"),
           "map_removed": (summary.get("map") or {}).get("removed_by_reason")}
    shutil.rmtree(out_dir, ignore_errors=True)
    out_json.write_text(json.dumps(out))


# ---------------------------------------------------------------------------- the analysis


def _window(n_frames: int, duration_s: float) -> float:
    """The comparison window (s of data): a minute, or a quarter of a shorter run."""
    return min(60.0, duration_s / 4.0)


def analyse(raw: dict[str, Any]) -> dict[str, Any]:
    """First/last-minute RSS, growth per frame and ms per frame of each process of one run."""
    fr = np.asarray(raw["frames"], dtype=np.float64).reshape(-1, 3)
    wall, nfr, t = fr[:, 0], fr[:, 1], (fr[:, 2] - fr[0, 2]) * 1e-9
    span = float(t[-1])
    w = _window(len(t), span)
    first, last = t <= w, t >= span - w
    dt_ms = np.r_[np.nan, np.diff(wall) * 1e3]
    # each sample's data time: that of the frame done when it was taken
    s_frames = np.asarray([s["frames"] for s in raw["samples"]], dtype=np.float64)
    s_t = np.interp(s_frames, nfr, t, left=np.nan)
    f_first, f_last = float(np.median(nfr[first])), float(np.median(nfr[last]))
    procs: dict[str, Any] = {}
    for kind in ("parent", "matching"):
        rss = np.asarray([s.get(kind, np.nan) for s in raw["samples"]], dtype=np.float64)
        a = rss[(s_t <= w) & np.isfinite(rss)]
        b = rss[(s_t >= span - w) & np.isfinite(rss)]
        if a.size == 0 or b.size == 0:
            continue
        ra, rb = float(np.median(a)), float(np.median(b))
        procs[kind] = {"rss_first_mb": ra / 2**20, "rss_last_mb": rb / 2**20,
                       "growth_kb_per_frame": (rb - ra) / 1024.0 / max(f_last - f_first, 1.0),
                       "rss_max_mb": float(np.nanmax(rss)) / 2**20}
    return {
        "mode": raw["mode"], "status": raw["status"], "frames": int(nfr[-1]), "data_s": span,
        "window_s": w, "wall_s": raw["wall_s"],
        "ms_per_frame_first": float(np.nanmean(dt_ms[first])),
        "ms_per_frame_last": float(np.nanmean(dt_ms[last])),
        "ate_online_m": raw["ate_online_m"], "map_points": raw["map_points"],
        "map_removed": raw["map_removed"],
        "processes": procs,
    }


def _table(rows: list[dict[str, Any]]) -> str:
    head = (f"{'mode':8s} {'process':9s} {'RSS first':>10s} {'RSS last':>9s} {'growth':>10s} "
            f"{'ms/frame first':>15s} {'last':>6s} {'frames':>7s} {'map':>5s}")
    lines = [head, f"{'':8s} {'':9s} {'MB':>10s} {'MB':>9s} {'KB/frame':>10s}"]
    for r in rows:
        for kind, p in r["processes"].items():
            ok = "ok" if p["growth_kb_per_frame"] < ACCEPT_KB else "OVER"
            lines.append(f"{r['mode']:8s} {kind:9s} {p['rss_first_mb']:10.1f} {p['rss_last_mb']:9.1f} "
                         f"{p['growth_kb_per_frame']:7.2f} {ok:4s} {r['ms_per_frame_first']:13.1f} "
                         f"{r['ms_per_frame_last']:6.1f} {r['frames']:7d} {r['map_points'] or 0:5d}")
    return "\n".join(lines)


def plot(raws: list[dict[str, Any]], path: Path, label: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_m, ax_t) = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    for raw in raws:
        fr = np.asarray(raw["frames"], dtype=np.float64).reshape(-1, 3)
        nfr, t = fr[:, 1], (fr[:, 2] - fr[0, 2]) * 1e-9
        s_frames = np.asarray([s["frames"] for s in raw["samples"]], dtype=np.float64)
        s_t = np.interp(s_frames, nfr, t, left=np.nan)
        for kind, style in (("parent", "-"), ("matching", "--")):
            rss = np.asarray([s.get(kind, np.nan) for s in raw["samples"]], dtype=np.float64) / 2**20
            if np.any(np.isfinite(rss)):
                ax_m.plot(s_t, rss, style, label=f"{raw['mode']} {kind}")
        dt = np.diff(fr[:, 0]) * 1e3
        k = 20  # a second of frames at 20 Hz
        if dt.size >= k:
            ax_t.plot(t[k:], np.convolve(dt, np.ones(k) / k, mode="valid"), label=raw["mode"])
    ax_m.set_ylabel("RSS (MB)")
    ax_m.set_title(f"tagvio soak ({label}): the simulator's long scenario")
    ax_m.legend(fontsize=8)
    ax_t.set_ylabel("wall time per frame (ms, 1 s mean)")
    ax_t.set_xlabel("data time (s)")
    ax_t.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ------------------------------------------------------------------------------- the driver


def _dataset(duration_s: float, data: Path | None) -> Path:
    if data is not None:
        return data
    path = Path(tempfile.gettempdir()) / f"tagvio-soak-long-{duration_s:g}s"
    if (path / ".complete").exists():
        return path
    from tagvio.sim import load_scenario
    from tagvio.sim.writer import simulate

    shutil.rmtree(path, ignore_errors=True)
    t0 = time.perf_counter()
    simulate(load_scenario("long"), path, fmt="euroc", seed=0, duration_s=duration_s, render=True,
             detections=False)
    (path / ".complete").write_text("")
    print(f"simulated {duration_s:g} s of 'long' into {path} in {time.perf_counter() - t0:.0f} s", flush=True)
    return path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=600.0, help="data seconds per mode (default 600)")
    ap.add_argument("--modes", default=",".join(MODES))
    ap.add_argument("--data", type=Path, default=None, help="an EuRoC folder (default: simulate 'long')")
    ap.add_argument("--sample-s", type=float, default=2.0)
    ap.add_argument("--label", default="current", help="the results' key in soak.json")
    ap.add_argument("--pythonpath", default=None, help="run the workers on this source tree")
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--worker-out", type=Path, default=None, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.worker is not None:
        worker(a.data, a.worker, a.worker_out, a.sample_s)
        return
    data = _dataset(a.duration, a.data)
    env = dict(os.environ)
    env["PYTHONPATH"] = a.pythonpath or str(ROOT / "src")
    env.setdefault("MPLBACKEND", "Agg")
    raws, rows = [], []
    load0 = os.getloadavg()
    for mode in a.modes.split(","):
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "raw.json"
            cmd = [sys.executable, __file__, "--worker", mode, "--worker-out", str(out), "--data", str(data),
                   "--sample-s", str(a.sample_s)]
            subprocess.run(cmd, env=env, check=True)
            raw = json.loads(out.read_text())
        raws.append(raw)
        rows.append(analyse(raw))
        print(_table(rows[-1:]), flush=True)
    print()
    print(_table(rows))
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / "soak.json"
    doc = json.loads(path.read_text()) if path.exists() else {}
    doc[a.label] = {
        "duration_s": a.duration, "data": str(data), "pythonpath": env["PYTHONPATH"],
        "load_avg_start": load0, "load_avg_end": os.getloadavg(), "cpus": os.cpu_count(),
        "when": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "accept_kb_per_frame": ACCEPT_KB, "runs": rows,
        # (every 1/400th of the frames and samples: the plot's curves, kept small)
        "samples": {r["mode"]: {"frames": r_["frames"][:: max(1, len(r_["frames"]) // 400)],
                                "samples": r_["samples"][:: max(1, len(r_["samples"]) // 400)]}
                    for r, r_ in zip(rows, raws)},
    }
    path.write_text(json.dumps(doc, separators=(",", ":")) + "\n")
    png = RESULTS / ("soak.png" if a.label == "current" else f"soak_{a.label}.png")
    plot(raws, png, a.label)
    print(f"wrote {path} ({a.label}) and {png}")


if __name__ == "__main__":
    main()
