"""Estimator speed: time per update of the moving horizon estimator for several window sizes and
numbers of tags in view, time to marginalize, and the whole-run real-time factor.

Data: the simulator's default hand-held sweep with the tag wall replaced by a 6x6 AprilGrid
(0.12 m tags, all 36 in view in every frame), EuRoC rates (20 Hz camera, 200 Hz IMU, 0.3 px
corner noise); "1 tag" and "4 tags" keep only that many detections per frame.

    /work/venv/bin/python benchmarks/estimator_bench.py [--duration 8] [--rtf-duration 30]

Prints a table and writes benchmarks/results/estimator_bench.json.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import gtsam
import numpy as np

from tagvio.estimator import EstimatorConfig, FrameMeasurements, MovingHorizonEstimator, StepResult
from tagvio.estimator.imu import imu_through
from tagvio.io.records import ImuData, ImuSample, TagDetectionsMessage
from tagvio.sim.recording import Recording, generate
from tagvio.sim.scenario import load_scenario

GRID = {
    "world.grids": [
        {
            "family": "tag36h11",
            "rows": 6,
            "cols": 6,
            "size": 0.12,
            "spacing": 0.3,
            "plane": "wall_north",
            "corner": [3.3, 0.6],
            "first_id": 0,
        }
    ],
    "world.tags": [],
}


def recording(duration_s: float, seed: int = 0) -> Recording:
    return generate(load_scenario("default", GRID), seed=seed, duration_s=duration_s)


def frames(rec: Recording, n_tags: int) -> list[FrameMeasurements]:
    out = []
    for m in rec.tag_detections["cam0"]:
        dets = tuple(sorted(m.detections, key=lambda d: d.tag_id)[:n_tags])
        out.append(FrameMeasurements(m.t_ns, {"cam0": TagDetectionsMessage(m.t_ns, "cam0", dets)}))
    return out


def run(rec: Recording, fr: list[FrameMeasurements], cfg: EstimatorConfig) -> tuple[list[StepResult], float]:
    est = MovingHorizonEstimator(rec.rig, rec.tag_map, cfg)
    imu: ImuData = rec.imu
    samples = [ImuSample(int(t), g, a) for t, g, a in zip(imu.t_ns, imu.gyro, imu.accel)]
    t_samples = imu.t_ns
    k = 0
    results = []
    t0 = time.perf_counter()
    for f in fr:
        end = imu_through(t_samples, k, f.t_ns)
        for i in range(k, end):
            est.add_imu(samples[i])
        k = max(k, end)
        results.append(est.add_frame(f))
    est.finish()
    return results, time.perf_counter() - t0


def compare_fixed_lag(rec: Recording, fr: list[FrameMeasurements], cfg: EstimatorConfig) -> dict[str, Any]:
    """The same factors through gtsam's BatchFixedLagSmoother (lag = the window's span, static keys'
    timestamps refreshed every update so they never leave) against the estimator's own window:
    median update time of each and the ATE of the newest state."""
    from tagvio.estimator.keys import is_state_key

    est = MovingHorizonEstimator(rec.rig, rec.tag_map, cfg)
    dt = 1.0 / rec.rig.cameras[0].rate_hz
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(cfg.max_iterations)
    params.setRelativeErrorTol(1e-3)
    fls = gtsam.BatchFixedLagSmoother((cfg.batch_size - 0.5) * dt, params)
    seen_f: set[int] = set()
    seen_k: set[int] = set()
    statics: set[int] = set()
    imu = rec.imu
    k = 0
    t_own, t_fls, err_own, err_fls = [], [], [], []
    for f in fr:
        end = imu_through(imu.t_ns, k, f.t_ns)
        for i in range(k, end):
            est.add_imu(ImuSample(int(imu.t_ns[i]), imu.gyro[i], imu.accel[i]))
        k = max(k, end)
        res = est.add_frame(f)
        if res.state is None:
            continue
        graph = gtsam.NonlinearFactorGraph()
        for r in est.window.records:
            if r.kind != "marginal" and id(r.factor) not in seen_f:
                seen_f.add(id(r.factor))
                graph.add(r.factor)
        vals = gtsam.Values(est.window.values)
        for key in est.window.values.keys():
            if key in seen_k:
                vals.erase(key)
        seen_k.update(est.window.values.keys())
        statics.update(key for key in est.window.values.keys() if not is_state_key(key))
        t_s = f.t_ns * 1e-9
        stamps = {key: t_s for key in vals.keys()}
        stamps.update({key: t_s for key in statics})
        t0 = time.perf_counter()
        try:
            fls.update(graph, vals, stamps)
        except RuntimeError as e:  # gtsam's BatchFixedLagSmoother has known marginalization bugs
            lines = str(e).splitlines()
            return {"failed_at_frame": len(t_fls), "error": f"{lines[0]} {lines[-1]}"}
        newest = fls.calculateEstimatePose3(
            max(key for key in vals.keys() if chr(gtsam.Symbol(key).chr()) == "x")
        )
        t_fls.append(1e3 * (time.perf_counter() - t0))
        t_own.append(res.timing_ms["optimize"] + res.timing_ms.get("marginalize", 0.0))
        T_true = rec.pose_at(f.t_ns).reshape(4, 4)
        err_own.append(float(np.linalg.norm(res.state.T_w_b[:3, 3] - T_true[:3, 3])))
        err_fls.append(float(np.linalg.norm(newest.translation() - T_true[:3, 3])))
    skip = 2 * cfg.batch_size
    return {
        "own_median_ms": float(np.median(t_own[skip:])),
        "fixed_lag_smoother_median_ms": float(np.median(t_fls[skip:])),
        "own_online_ate_m": float(np.sqrt(np.mean(np.square(err_own[skip:])))),
        "fixed_lag_smoother_online_ate_m": float(np.sqrt(np.mean(np.square(err_fls[skip:])))),
    }


def stats(results: list[StepResult], key: str, skip: int) -> tuple[float, float]:
    v = np.array([r.timing_ms.get(key, np.nan) for r in results[skip:] if r.state is not None])
    v = v[np.isfinite(v)]
    return (float(np.median(v)), float(np.percentile(v, 95))) if v.size else (float("nan"), float("nan"))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=8.0, help="seconds of data per (N, tags) case")
    ap.add_argument("--rtf-duration", type=float, default=30.0, help="seconds of data of the real-time runs")
    ap.add_argument("--windows", default="4,8,16,32")
    ap.add_argument("--tags", default="1,4,36")
    ap.add_argument(
        "--policies",
        default="keyframes,frames",
        help="window policies: keyframes (the default configuration: N keyframes 0.2 s apart) and/or "
        "frames (keyframe_interval_s: 0, the last N frames)",
    )
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "estimator_bench.json"))
    args = ap.parse_args()
    policies = {
        "keyframes": EstimatorConfig(pixel_sigma_px=0.3),
        "frames": EstimatorConfig(pixel_sigma_px=0.3, keyframe_interval_s=0.0),
    }
    chosen = [p for p in args.policies.split(",") if p]
    base = policies[chosen[0]]
    rec = recording(args.duration)
    rows = []
    print(
        f"{'policy':>9} {'N':>3} {'tags':>4} {'update med':>10} {'p95':>7} {'optimize':>8} {'marg.':>6} "
        f"{'RTF':>6}  (ms)"
    )
    for policy in chosen:
        for n_tags in [int(x) for x in args.tags.split(",")]:
            fr = frames(rec, n_tags)
            for n in [int(x) for x in args.windows.split(",")]:
                cfg = replace(policies[policy], batch_size=n)
                res, wall = run(rec, fr, cfg)
                # past initialization, the start-up settling and the first window fill
                fill = n * round(cfg.keyframe_interval_s * 20) if cfg.keyframe_interval_s > 0 else n
                skip = min(round(cfg.init_settle_s * 20) + fill + 10, len(res) - 20)
                upd = stats(res, "total", skip)
                opt = stats(res, "optimize", skip)
                mar = stats(res, "marginalize", skip)
                rtf = args.duration / wall
                rows.append(
                    {
                        "policy": policy,
                        "N": n,
                        "tags": n_tags,
                        "corners": 4 * n_tags,
                        "update_median_ms": upd[0],
                        "update_p95_ms": upd[1],
                        "optimize_median_ms": opt[0],
                        "marginalize_median_ms": mar[0],
                        "marginalize_p95_ms": mar[1],
                        "real_time_factor": rtf,
                        "frames": len(fr),
                    }
                )
                print(
                    f"{policy:>9} {n:>3} {n_tags:>4} {upd[0]:>10.2f} {upd[1]:>7.2f} {opt[0]:>8.2f} "
                    f"{mar[0]:>6.2f} {rtf:>6.1f}"
                )
    rtf_rows = []
    long = recording(args.rtf_duration, seed=1)
    for policy, n_tags in [(p, t) for p in chosen for t in (4, 36)]:
        res, wall = run(long, frames(long, n_tags), policies[policy])
        rtf_rows.append(
            {
                "policy": policy,
                "tags": n_tags,
                "N": base.batch_size,
                "duration_s": args.rtf_duration,
                "wall_s": wall,
                "real_time_factor": args.rtf_duration / wall,
                "update_median_ms": stats(res, "total", 40)[0],
            }
        )
        print(
            f"whole run {args.rtf_duration:.0f} s, {policy}, N={base.batch_size}, {n_tags} tags: "
            f"wall {wall:.1f} s, "
            f"real-time factor {args.rtf_duration / wall:.1f}x"
        )
    fl_rows = []
    for n_tags in (4, 36):
        c = compare_fixed_lag(rec, frames(rec, n_tags), base)
        c["tags"] = n_tags
        fl_rows.append(c)
        if "error" in c:
            print(
                f"BatchFixedLagSmoother with {n_tags} tags failed after {c['failed_at_frame']:.0f} updates: "
                f"{c['error']}"
            )
            continue
        print(
            f"N={base.batch_size}, {n_tags} tags: own window {c['own_median_ms']:.2f} ms (online ATE "
            f"{c['own_online_ate_m'] * 1e3:.2f} mm), BatchFixedLagSmoother "
            f"{c['fixed_lag_smoother_median_ms']:.2f} ms "
            f"(online ATE {c['fixed_lag_smoother_online_ate_m'] * 1e3:.2f} mm)"
        )
    out = {
        "machine": {
            "python": platform.python_version(),
            "gtsam": getattr(gtsam, "__version__", "?"),
            "processor": platform.processor() or platform.machine(),
        },
        "data": "sim default sweep, 6x6 AprilGrid 0.12 m, 20 Hz camera, 200 Hz IMU, 0.3 px",
        "per_update": rows,
        "whole_run": rtf_rows,
        "own_window_vs_BatchFixedLagSmoother": fl_rows,
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    from tagvio.threads import limit_blas_threads

    limit_blas_threads()  # as tagvio run does (tagvio.threads)
    raise SystemExit(main())
