"""Tag detection benchmark: time, detection rate and corner error of AprilTag detection settings.

    python benchmarks/tag_detection_bench.py                   # 10 s of default, tags-sparse, fast
    python benchmarks/tag_detection_bench.py --duration 5 --scenario default

Renders the simulator's scenes (752x480, rendering not timed) and detects the tags of every
frame with each setting: the whole image at ``quad_decimate`` 2 and 3, and regions of interest
around the previous frame's tags (``RoiConfig``, a full-frame search every 5, 10, 20 frames;
``tagvio.frontend.tag_roi``); at ``quad_decimate`` 1 (``tagvio run``'s default) the whole image
and regions with the default 24 px margin and with 16 px, and regions around the map's tags
predicted from the pose (``MapTagProjector``: the true pose perturbed by 2 mm / 0.1 deg, as the
matching side's IMU prediction, and by 1 cm / 0.5 deg, where the 4 px fallback acts). The
settings take turns on each
frame, so they share the machine's load. Per setting: process CPU per frame (mean), detections
found of the tags truly in view (all four corners 2 px inside the image, shortest edge >= 12 px),
the corner error against the true projection (median, 95th percentile), and for the regions:
detections the full-frame search at the same decimation finds and they do not, and the largest
corner difference from it. Prints a table and writes benchmarks/results/tag_detection_bench.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np

from tagvio.frontend.tag_roi import MapTagProjector, RoiConfig
from tagvio.frontend.tags import TagDetector
from tagvio.geometry.lie import se3_exp
from tagvio.sim import generate, load_scenario

OUT = Path(__file__).resolve().parents[1] / "benchmarks" / "results" / "tag_detection_bench.json"
Key = tuple[str, int]


def true_corners(rec: Any, t_ns: int) -> dict[Key, np.ndarray]:
    """The tags truly in view at ``t_ns`` and their corners (4, 2), OpenCV pixels."""
    cal = rec.rig.cameras[0]
    cam = cal.camera
    T_c_w = np.linalg.inv(rec.pose_at(t_ns) @ np.asarray(cal.T_b_c))
    out: dict[Key, np.ndarray] = {}
    for tag in rec.tag_map.tags:
        p_c = tag.corners_m() @ T_c_w[:3, :3].T + T_c_w[:3, 3]
        uv, ok = cam.project(p_c)
        edges = np.linalg.norm(np.diff(np.r_[uv, uv[:1]], axis=0), axis=1)
        if ok.all() and cam.in_image(uv, 2.0).all() and edges.min() >= 12.0:
            out[tag.key] = uv
    return out


def bench(scenario: str, duration: float) -> dict[str, Any]:
    rec = generate(load_scenario(scenario), seed=0, duration_s=duration)
    times = rec.frame_times_ns["cam0"].tolist()
    t0 = time.perf_counter()
    frames = [(int(t), rec.render("cam0", int(t))) for t in times]
    print(f"{scenario}: rendered {len(frames)} frames in {time.perf_counter() - t0:.1f} s (not timed)")
    fams = tuple(sorted({t.family for t in rec.tag_map.tags}))
    full1 = RoiConfig(full_frame_interval=1)
    settings = {
        "full, quad_decimate 2": TagDetector(families=fams, quad_decimate=2.0, roi=full1),
        "full, quad_decimate 3": TagDetector(families=fams, quad_decimate=3.0, roi=full1),
        **{
            f"regions, full every {k}, quad_decimate 2": TagDetector(
                families=fams, quad_decimate=2.0, roi=RoiConfig(full_frame_interval=k)
            )
            for k in (5, 10, 20)
        },
        # tagvio run's default quad_decimate 1: the whole image, and regions with the default
        # 24 px margin and with 16 px (two threshold tiles + 8 px at full resolution)
        "full, quad_decimate 1": TagDetector(families=fams, quad_decimate=1.0, roi=full1),
        "regions, full every 10, quad_decimate 1": TagDetector(families=fams, quad_decimate=1.0),
        "regions, full every 10, qd 1, margin 16 px": TagDetector(
            families=fams, quad_decimate=1.0, roi=RoiConfig(margin_px=16.0)
        ),
        "regions predicted, pose off 2 mm / 0.1 deg, qd 1": TagDetector(families=fams, quad_decimate=1.0),
        "regions predicted, pose off 1 cm / 0.5 deg, qd 1": TagDetector(families=fams, quad_decimate=1.0),
    }
    pose_noise = {"regions predicted, pose off 2 mm / 0.1 deg, qd 1": (0.002, 0.1),
                  "regions predicted, pose off 1 cm / 0.5 deg, qd 1": (0.01, 0.5)}
    proj = MapTagProjector(rec.tag_map)
    cal = rec.rig.cameras[0]
    rng = np.random.default_rng(1)
    cpu = dict.fromkeys(settings, 0.0)
    dets: dict[str, list[dict[Key, np.ndarray]]] = {k: [] for k in settings}
    for t, img in frames:
        T_w_c = rec.pose_at(t) @ np.asarray(cal.T_b_c)
        for name, det in settings.items():
            expected = None
            if name in pose_noise:  # the prediction is the matching side's work, not timed here
                m, deg = pose_noise[name]
                xi = np.r_[rng.normal(0.0, np.radians(deg), 3), rng.normal(0.0, m, 3)]
                expected = proj.expected(cal.camera, T_w_c @ se3_exp(xi))
            c0 = time.process_time()
            msg = det.detect(img, t, "cam0", expected)
            cpu[name] += time.process_time() - c0
            dets[name].append({(d.family, d.tag_id): d.corners for d in msg.detections})
    truth = [true_corners(rec, t) for t, _ in frames]
    n_true = sum(len(x) for x in truth)
    rows: dict[str, Any] = {}
    for name, det in settings.items():
        errs = [np.linalg.norm(d[k] - tr[k], axis=1)
                for d, tr in zip(dets[name], truth) for k in d if k in tr]
        e = np.concatenate(errs) if errs else np.zeros(0)
        found = sum(1 for d, tr in zip(dets[name], truth) for k in d if k in tr)
        row: dict[str, Any] = {
            "cpu_ms_per_frame": 1e3 * cpu[name] / len(frames),
            "found_of_true": found,
            "true": n_true,
            "detection_rate": found / max(n_true, 1),
            "corner_err_median_px": float(np.median(e)) if e.size else float("nan"),
            "corner_err_p95_px": float(np.percentile(e, 95)) if e.size else float("nan"),
            "full_frames": int(det.counts["full_frames"]),
            "frames": int(det.counts["frames"]),
        }
        if name.startswith("regions"):  # against the full-frame search at the same quad_decimate
            full = dets["full, quad_decimate 1" if ("quad_decimate 1" in name or "qd 1" in name)
                        else "full, quad_decimate 2"]
            row["missed_vs_full"] = sum(len(set(a) - set(b)) for a, b in zip(full, dets[name]))
            row["extra_vs_full"] = sum(len(set(b) - set(a)) for a, b in zip(full, dets[name]))
            diffs = [float(np.abs(b[k] - a[k]).max()) for a, b in zip(full, dets[name]) for k in b if k in a]
            row["max_corner_diff_vs_full_px"] = max(diffs, default=0.0)
        rows[name] = row
    base = rows["full, quad_decimate 2"]["cpu_ms_per_frame"]
    print(f"{'setting':44s} {'CPU ms':>7s} {'ratio':>6s} {'found/true':>12s} {'err med/p95 px':>15s} "
          f"{'full frames':>11s} {'missed vs full':>14s} {'max diff px':>11s}")
    for name, r in rows.items():
        print(f"{name:44s} {r['cpu_ms_per_frame']:7.2f} {r['cpu_ms_per_frame'] / base:6.2f} "
              f"{r['found_of_true']:>5d}/{r['true']:<6d} "
              f"{r['corner_err_median_px']:7.3f}/{r['corner_err_p95_px']:<7.3f} "
              f"{r['full_frames']:>5d}/{r['frames']:<5d} "
              f"{r.get('missed_vs_full', '-'):>14} "
              f"{r.get('max_corner_diff_vs_full_px', float('nan')):11.1e}")
    return {"frames": len(frames), "settings": rows}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=10.0, help="seconds of each scene")
    ap.add_argument("--scenario", action="append",
                    help="scene (repeatable; default: default, tags-sparse, fast)")
    args = ap.parse_args()
    names = args.scenario or ["default", "tags-sparse", "fast"]
    out = {name: bench(name, args.duration) for name in names}
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps({"machine": platform.platform(), "python": platform.python_version(),
                               "load_average": os.getloadavg(), "duration_s": args.duration,
                               "scenarios": out}, indent=2))
    print(f"load average {os.getloadavg()}; wrote {OUT}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
