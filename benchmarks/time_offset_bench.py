"""Camera-IMU time offset: convergence of the MHE's estimate, ATE with and without estimating it,
and the cost per update.

Data: the simulator's scenarios (default hand-held sweep, and ``fast``), one camera at 20 Hz,
200 Hz IMU, 0.3 px corner noise, the camera clock shifted by a known offset (t_imu = t_cam + t_d)
that the calibration does not know. Each case runs the MHE (N = 8) with ``estimate_time_offset``
off and on (started at 0), and the full batch with it on.

    /work/venv/bin/python benchmarks/time_offset_bench.py [--duration 12] [--seeds 0 1 2]

Prints tables and writes benchmarks/results/time_offset_bench.json.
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

from tagvio.estimator import EstimatorConfig, FrameMeasurements, MovingHorizonEstimator, run_full_batch
from tagvio.estimator.imu import imu_through
from tagvio.estimator.types import State
from tagvio.io.records import ImuSample
from tagvio.sim.recording import Recording, generate
from tagvio.sim.scenario import load_scenario

SIGMA = 0.3
CHECK_S = (0.5, 1.0, 2.0, 3.0, 4.0, 6.0, 9.0, 12.0)


def recording(scenario: str, offset_s: float, seed: int, duration_s: float) -> Recording:
    scen = load_scenario(scenario)
    scen = replace(scen, cameras=tuple(replace(c, time_offset_s=offset_s) for c in scen.cameras))
    return generate(scen, seed=seed, duration_s=duration_s)


def frames_of(rec: Recording) -> list[FrameMeasurements]:
    return [FrameMeasurements(m.t_ns, {"cam0": m}) for m in rec.tag_detections["cam0"]]


def ate_mm(states: list[State], rec: Recording) -> float:
    t = np.array([s.t_ns for s in states], dtype=np.int64)
    p = np.stack([s.T_w_b[:3, 3] for s in states])
    return float(1e3 * np.sqrt(np.mean(np.sum((p - rec.pose_at(t)[:, :3, 3]) ** 2, axis=1))))


def run_mhe(rec: Recording, cfg: EstimatorConfig) -> dict[str, Any]:
    est = MovingHorizonEstimator(rec.rig, rec.tag_map, cfg)
    k, smoothed, online, upd, td = 0, [], [], [], []
    t_first: int | None = None
    for f in frames_of(rec):
        end = imu_through(rec.imu.t_ns, k, f.t_ns)
        for i in range(k, end):
            est.add_imu(ImuSample(int(rec.imu.t_ns[i]), rec.imu.gyro[i], rec.imu.accel[i]))
        k = max(k, end)
        r = est.add_frame(f)
        smoothed.extend(r.marginalized)
        if r.state is not None:
            online.append(r.state)
            if t_first is None:
                t_first = f.t_ns
            if r.status == "ok":
                upd.append(r.timing_ms["total"])
            if cfg.estimate_time_offset:
                td.append(((f.t_ns - t_first) * 1e-9, est.static_parameters().time_offset_s["cam0"]))
    smoothed.extend(est.finish())
    out: dict[str, Any] = {
        "ate_mm": ate_mm(smoothed, rec),
        "ate_online_mm": ate_mm(online, rec),
        "update_median_ms": float(np.median(upd)),
        "update_p95_ms": float(np.percentile(upd, 95)),
        "reprojection_rms_px": est.reprojection_rms_px,
    }
    if td:
        out["t_d_ms"] = 1e3 * td[-1][1]
        out["t_d_ms_at_s"] = {
            f"{s:g}": 1e3 * min(td, key=lambda x: abs(x[0] - s))[1] for s in CHECK_S if s <= td[-1][0] + 0.05
        }
        t = np.array([x[0] for x in td])
        err = np.abs(np.array([x[1] for x in td]) - rec.scenario.cameras[0].time_offset_s)
        bad = np.nonzero(err > 3e-4)[0]
        out["within_0.3ms_after_s"] = float(t[bad[-1] + 1]) if bad.size and bad[-1] + 1 < t.size else (
            0.0 if not bad.size else None
        )
        out["covariance_sigma_ms"] = 1e3 * float(np.sqrt(est.covariance_static()["time_offset"][0, 0]))
    return out


def run_batch(rec: Recording, cfg: EstimatorConfig) -> dict[str, Any]:
    b = run_full_batch(rec.rig, rec.tag_map, rec.imu, frames_of(rec), cfg)
    out = {"ate_mm": ate_mm(b.states, rec), "time_s": b.timing_s["batch"]}
    if b.static.time_offset_s:
        out["t_d_ms"] = 1e3 * b.static.time_offset_s["cam0"]
    return out


GRID = {
    "world.grids": [
        {"family": "tag36h11", "rows": 6, "cols": 6, "size": 0.12, "spacing": 0.3, "plane": "wall_north",
         "corner": [3.3, 0.6], "first_id": 0}
    ],
    "world.tags": [],
}


def timing(duration_s: float, repeats: int, offset_s: float) -> list[dict[str, Any]]:
    """Median update time with the offset estimated and not, on the estimator benchmark's 6x6
    AprilGrid scene (1, 4 and 36 tags per frame) with a true offset ``offset_s``, the runs
    interleaved so that the machine's load affects both alike."""
    scen = load_scenario("default", GRID)
    scen = replace(scen, cameras=tuple(replace(c, time_offset_s=offset_s) for c in scen.cameras))
    rec = generate(scen, seed=0, duration_s=duration_s)
    out = []
    for n_tags in (1, 4, 36):
        fr = []
        for m in rec.tag_detections["cam0"]:
            dets = tuple(sorted(m.detections, key=lambda d: d.tag_id)[:n_tags])
            fr.append(FrameMeasurements(m.t_ns, {"cam0": replace(m, detections=dets)}))
        med: dict[str, list[float]] = {"off": [], "on": []}
        for _ in range(repeats):
            for name, on in (("off", False), ("on", True)):
                est = MovingHorizonEstimator(
                    rec.rig, rec.tag_map, EstimatorConfig(pixel_sigma_px=SIGMA, estimate_time_offset=on)
                )
                k, upd = 0, []
                for f in fr:
                    end = imu_through(rec.imu.t_ns, k, f.t_ns)
                    for i in range(k, end):
                        est.add_imu(ImuSample(int(rec.imu.t_ns[i]), rec.imu.gyro[i], rec.imu.accel[i]))
                    k = max(k, end)
                    r = est.add_frame(f)
                    if r.status == "ok":
                        upd.append(r.timing_ms["total"])
                med[name].append(float(np.median(upd)))
        row = {"tags": n_tags, "true_offset_ms": 1e3 * offset_s, "off_ms": float(np.median(med["off"])),
               "on_ms": float(np.median(med["on"]))}
        row["ratio"] = row["on_ms"] / row["off_ms"]
        print(f"timing, true offset {1e3 * offset_s:g} ms, {n_tags:2d} tags: update median off "
              f"{row['off_ms']:.2f} ms, on {row['on_ms']:.2f} ms ({row['ratio']:.2f}x)", flush=True)
        out.append(row)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=12.0)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--cases", nargs="*", default=["default:5", "default:0", "default:-20", "fast:5"],
                    help="scenario:offset_ms")
    ap.add_argument("--timing-repeats", type=int, default=3)
    args = ap.parse_args()
    print(f"load average {os.getloadavg()}")
    timing_rows = []
    if args.timing_repeats > 0:
        timing_rows = timing(8.0, args.timing_repeats, 0.0) + timing(8.0, args.timing_repeats, 0.005)
    off = EstimatorConfig(pixel_sigma_px=SIGMA)
    on = EstimatorConfig(pixel_sigma_px=SIGMA, estimate_time_offset=True)
    rows: list[dict[str, Any]] = []
    for case in args.cases:
        scen, ms = case.split(":")
        for seed in args.seeds:
            rec = recording(scen, float(ms) * 1e-3, seed, args.duration)
            t0 = time.perf_counter()
            row = {
                "scenario": scen, "offset_ms": float(ms), "seed": seed,
                "mhe_off": run_mhe(rec, off), "mhe_on": run_mhe(rec, on),
                "batch_off": run_batch(rec, off), "batch_on": run_batch(rec, on),
            }
            row["wall_s"] = time.perf_counter() - t0
            rows.append(row)
            a, b = row["mhe_off"], row["mhe_on"]
            print(
                f"{scen:8s} {float(ms):6.1f} ms seed {seed}: t_d MHE {b['t_d_ms']:7.3f} ms "
                f"(batch {row['batch_on']['t_d_ms']:7.3f}, sigma {b['covariance_sigma_ms']:.3f}), "
                f"within 0.3 ms after {b['within_0.3ms_after_s']} s | ATE smoothed off/on "
                f"{a['ate_mm']:.3f}/{b['ate_mm']:.3f} mm, online {a['ate_online_mm']:.3f}/"
                f"{b['ate_online_mm']:.3f} mm, batch {row['batch_off']['ate_mm']:.3f}/"
                f"{row['batch_on']['ate_mm']:.3f} mm | update median {a['update_median_ms']:.2f}/"
                f"{b['update_median_ms']:.2f} ms",
                flush=True,
            )
            print("    t_d (ms) at s:", {k: round(v, 3) for k, v in b["t_d_ms_at_s"].items()}, flush=True)
    ratios = [r["mhe_on"]["update_median_ms"] / r["mhe_off"]["update_median_ms"] for r in rows]
    if ratios:
        print(f"update median on/off: {np.median(ratios):.2f}x (range {min(ratios):.2f}-{max(ratios):.2f})")
    out = {
        "machine": {"platform": platform.platform(), "load_avg": os.getloadavg()},
        "duration_s": args.duration,
        "rows": rows,
        "update_ratio_median": float(np.median(ratios)) if ratios else None,
        "timing": timing_rows,
    }
    path = Path(__file__).resolve().parent / "results" / "time_offset_bench.json"
    path.write_text(json.dumps(out, indent=1))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
