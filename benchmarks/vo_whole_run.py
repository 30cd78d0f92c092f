"""Whole-run speed of ``tags+vo`` on the simulator's ``default`` scenario (``frontend_bench.py
--whole-run`` runs this; also ``python benchmarks/vo_whole_run.py [--duration S]``).

The scenario (30 s, 20 Hz camera 752x480, 200 Hz IMU) is rendered first (not timed) into an
``.npy`` file that the matching side reads itself. Tags are detected in the run as ``tagvio run``
detects them (AprilTag 3, ``quad_decimate`` 1, the map's tags predicted from the pose). In memory
(``pipeline.vo``), with the matching side

- in a process of its own (``drive_process``, feedback lag 1: deterministic),
- in a thread (``drive(threaded=True)``),
- in sequence (``drive``: the deterministic mode, whose per-stage times give the profile),

and ``tags`` alone (in a process and in a thread) for reference. Then the same through
``tagvio run`` on a simulated EuRoC folder (PNG decoding, tag detection, all output files).
Prints a table (wall time, real-time factor, ATE against the truth, per-frame stage times; for
``tagvio run`` each process' CPU time, which tells the side that bounds the run) with the machine
load, and writes
benchmarks/results/vo_whole_run.json.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from tagvio.estimator.config import EstimatorConfig
from tagvio.estimator.mhe import MovingHorizonEstimator
from tagvio.frontend.tags import TagDetector
from tagvio.mapping.map import Map
from tagvio.pipeline.vo import VisualMeasurer, drive, vo_estimator
from tagvio.pipeline.vo_process import MatchingProcess, drive_process
from tagvio.pipeline.vo_sides import ArrayFrames, DriveSpec
from tagvio.sim import generate, load_scenario

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "vo_whole_run.json"
STAGES = ("build", "optimize", "marginalize", "total")


def _ate(rec: Any, out: list[Any], final: list[Any]) -> float:
    T = {s.t_ns: s.T_w_b for d in out for s in d.result.marginalized}
    T.update({s.t_ns: s.T_w_b for s in final})
    ts = sorted(T)
    e = np.array([np.linalg.norm(T[t][:3, 3] - rec.pose_at(int(t))[:3, 3]) for t in ts])
    return float(np.sqrt(np.mean(e**2)))


def run_in_memory(
    rec: Any, src: ArrayFrames, mode: str, how: str, quad_decimate: float = 1.0, lag: int = 1, **est_kw: Any
) -> dict[str, Any]:
    """One run: ``how`` is ``process`` (feedback ``lag``), ``thread`` or ``sequential``."""
    fams = tuple(sorted({t.family for t in rec.tag_map.tags}))
    det = functools.partial(TagDetector, families=fams, quad_decimate=quad_decimate)
    cfg = EstimatorConfig(pixel_sigma_px=0.3, **est_kw)
    c0, w0 = time.process_time(), time.perf_counter()
    extra: dict[str, Any] = {}
    if how == "process":
        spec = DriveSpec(src, rec.rig, ("cam0",), mode=mode, detector=det, tag_map=rec.tag_map)
        with MatchingProcess(spec, lag=lag) as proc:
            est = (MovingHorizonEstimator(rec.rig, rec.tag_map, cfg) if mode == "tags"
                   else vo_estimator(rec.rig, rec.tag_map, cfg, proc.mirror))
            out = list(drive_process(proc, est, mode))
            final = est.finish()
            proc.finish()
            extra = {
                "parent_wait_ms_per_frame": proc.wait_ms / max(len(out), 1),
                "child_wait_ms_per_frame": proc.stats.get("gate_wait_ms", 0.0) / max(len(out), 1),
                "cpu_ms_per_frame_child": 1e3 * proc.stats.get("cpu_s", float("nan")) / max(len(out), 1),
            }
    else:
        m = Map()
        est = (
            MovingHorizonEstimator(rec.rig, rec.tag_map, cfg)
            if mode == "tags"
            else vo_estimator(rec.rig, rec.tag_map, cfg, m)
        )
        meas = None if mode == "tags" else VisualMeasurer(rec.rig, ["cam0"], m)
        out = list(drive(src(), est, meas, mode, threaded=how == "thread", detector=det(),
                         tag_map=rec.tag_map))
        final = est.finish()
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    duration = (int(src.t_ns[-1]) - int(src.t_ns[0])) * 1e-9
    n = len(out)
    tags_ms = [
        d.matching_ms - sum(float(r.timing_ms.get("total_ms", 0.0)) for r in d.measurements.points.values())
        for d in out
    ]
    vis_ms = [
        sum(float(r.timing_ms.get("total_ms", 0.0)) for r in d.measurements.points.values()) for d in out
    ]
    stage = {k: float(np.mean([d.result.timing_ms.get(k, 0.0) for d in out])) for k in STAGES}
    return {
        "mode": mode,
        "quad_decimate": quad_decimate,
        "lag": lag if how == "process" else None,
        "how": how,
        "frames": n,
        "wall_s": wall,
        "real_time_factor": duration / wall,
        "cpu_s_main_process": cpu,
        "cpu_ms_per_frame_main": 1e3 * cpu / n,
        "ate_rmse_m": _ate(rec, out, final),
        "ms_per_frame": {
            "wall": 1e3 * wall / n,
            "tag_detection": float(np.mean(tags_ms)),
            "visual_frontend": float(np.mean(vis_ms)),
            **{f"estimator_{k}": v for k, v in stage.items()},
        },
        "update_median_ms": float(np.median([d.result.timing_ms.get("total", 0.0) for d in out])),
        "load_after": os.getloadavg(),
        **extra,
    }


def _shared(name: str) -> Path | None:
    """A real recording of ../shared/data (or $TAGVIO_SHARED_DATA), None where absent."""
    root = Path(os.environ.get("TAGVIO_SHARED_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))
    return root / name if (root / name).is_dir() else None


def run_pipeline(data: Path, out: Path, mode: str, frontend: dict[str, Any]) -> dict[str, Any]:
    from tagvio.pipeline.config import RunConfig
    from tagvio.pipeline.runner import run

    cfg = RunConfig.from_dict({"mode": mode, "frontend": frontend, "evaluation": {"align": "none"}})
    s = run(data, out, cfg).summary
    ate = s["ate"]["translation_m"]["rmse"] if s.get("ate") and "translation_m" in s["ate"] else float("nan")
    return {
        "mode": mode,
        "frontend": frontend,
        "wall_s": s["wall_time_s"],
        "real_time_factor": s["real_time_factor"],
        "ate_rmse_m": ate,
        "timing_ms": s["timing_ms"],
        "cpu_s": s["cpu_s"],
        "load_after": os.getloadavg(),
    }


def _cpu(r: dict[str, Any]) -> str:
    """Each process' CPU time of a ``tagvio run`` (summary ``cpu_s``): which side bounds it."""
    cpu = r["cpu_s"]
    child = cpu.get("matching_process")
    tail = f", matching process {child:5.1f} s" if child is not None else ""
    return f"CPU run {cpu['run']:5.1f} s{tail}"


def _print(r: dict[str, Any]) -> None:
    ms = r["ms_per_frame"]
    head = f"{r['mode']:8s} {r['how']:10s} {r['frames']:4d} frames {r['wall_s']:6.1f} s"
    print(
        f"{head} {r['real_time_factor']:5.2f}x ATE {1e3 * r['ate_rmse_m']:6.2f} mm | per frame: "
        f"wall {ms['wall']:5.1f}, tags {ms['tag_detection']:5.1f}, frontend {ms['visual_frontend']:5.1f}, "
        f"est build {ms['estimator_build']:5.1f} opt {ms['estimator_optimize']:5.1f} "
        f"marg {ms['estimator_marginalize']:5.1f} total {ms['estimator_total']:5.1f}"
        + f" | CPU main {r['cpu_ms_per_frame_main']:5.1f}"
        + (
            f" child {r['cpu_ms_per_frame_child']:5.1f}, waited: parent {r['parent_wait_ms_per_frame']:.1f} "
            f"child {r['child_wait_ms_per_frame']:.1f}"
            if "parent_wait_ms_per_frame" in r
            else ""
        )
    )


def whole_run(duration: float = 30.0, pipeline: bool = True) -> dict[str, Any]:
    rec = generate(load_scenario("default"), seed=0, duration_s=duration)
    t = rec.frame_times_ns["cam0"]
    doc: dict[str, Any] = {"duration_s": duration, "load_before": os.getloadavg(), "cpus": os.cpu_count()}
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        path = Path(tmp) / "cam0.npy"
        np.save(path, np.stack([rec.render("cam0", int(x)) for x in t.tolist()]))
        print(
            f"default: rendered {len(t)} frames in {time.perf_counter() - t0:.1f} s (not timed); "
            f"load {os.getloadavg()}"
        )
        src = ArrayFrames(str(path), t, rec.imu.t_ns, rec.imu.gyro, rec.imu.accel)
        rows = [run_in_memory(rec, src, "tags+vo", how) for how in ("process", "thread", "sequential")]
        rows += [run_in_memory(rec, src, "tags", how) for how in ("process", "thread")]
        for r in rows:
            _print(r)
        by = {r["how"]: r for r in rows if r["mode"] == "tags+vo"}
        doc["runs"] = rows
        doc["speedup_vs_sequential"] = {
            h: by["sequential"]["wall_s"] / by[h]["wall_s"] for h in ("process", "thread")
        }
        print(
            "tags+vo speed-up over the sequential mode: "
            + ", ".join(f"{h} {v:.2f}x" for h, v in doc["speedup_vs_sequential"].items())
            + f"; load {os.getloadavg()}"
        )
        if pipeline:
            from tagvio.sim import simulate

            data = Path(tmp) / "data"
            simulate(load_scenario("default"), data, duration_s=duration, render=True, detections=False)
            prow: list[dict[str, Any]] = []
            for mode, fe in (
                ("tags+vo", {"matching": "process"}),
                ("tags+vo", {"matching": "thread"}),
                ("tags+vo", {"threaded": False}),
                ("tags+vo", {"matching": "process", "quad_decimate": 2.0}),
                ("tags", {"matching": "process"}),
                ("tags", {"matching": "thread"}),
                ("tags", {"matching": "process", "quad_decimate": 2.0}),
            ):
                r = run_pipeline(data, Path(tmp) / f"run{len(prow)}", mode, fe)
                prow.append(r)
                print(
                    f"tagvio run --mode {mode:8s} {json.dumps(fe):40s}: {r['wall_s']:6.1f} s, "
                    f"{r['real_time_factor']:.2f}x real time, ATE {1e3 * r['ate_rmse_m']:.2f} mm, {_cpu(r)}"
                )
            # the simulator's default output: tags from tag_detections.csv, the images for VO
            with_det = Path(tmp) / "data_det"
            simulate(load_scenario("default"), with_det, duration_s=duration, render=True, detections=True)
            r = run_pipeline(with_det, Path(tmp) / "run_det", "tags+vo", {"matching": "process"})
            r["input"] = "recorded detections + images"
            prow.append(r)
            print(f"tagvio run --mode tags+vo, recorded detections (tags from a file): {r['wall_s']:.1f} s, "
                  f"{r['real_time_factor']:.2f}x real time, ATE {1e3 * r['ate_rmse_m']:.2f} mm, {_cpu(r)}")
            doc["tagvio_run"] = prow
            euroc = _shared("euroc_V1_01_micro")
            if euroc is not None:  # real stereo images, no tags, the MAV standing: --mode vo
                r = run_pipeline(euroc, Path(tmp) / "run_euroc", "vo", {"matching": "process"})
                r["input"] = str(euroc)
                doc["euroc_v1_01_micro_vo"] = r
                print(f"tagvio run --mode vo on EuRoC V1_01 micro (95 stereo frames): {r['wall_s']:6.1f} s, "
                      f"{r['real_time_factor']:.2f}x real time, {_cpu(r)}")
    doc["load_after"] = os.getloadavg()
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(doc, indent=2, default=str))
    print(f"wrote {OUT}")
    return doc


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--no-pipeline", action="store_true", help="skip the tagvio run rows")
    a = ap.parse_args()
    from tagvio.threads import limit_blas_threads

    limit_blas_threads()  # as tagvio run does (tagvio.threads); the matching process sets its own
    whole_run(a.duration, pipeline=not a.no_pipeline)
