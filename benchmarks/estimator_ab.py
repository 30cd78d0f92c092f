"""The tracking side's CPU per frame for two estimator configurations, interleaved frame by frame
on one recorded measurement stream (so that the machine's speed drift hits both alike).

    python benchmarks/estimator_ab.py --a model_tol=1e-3 --b model_tol=1e-2
    python benchmarks/estimator_ab.py --a vo_condition_refresh=0 --duration 30 --repeats 2
    python benchmarks/estimator_ab.py --a ordering=colamd     # gtsam's COLAMD instead of the window's order

Why: whole runs on this machine vary by 20-40 % between runs of the same code; the estimator's
share is what a change to it moves. The stream is recorded once from a run of this checkout with
the matching side in its own process (``drive_process``, feedback lag 1; 30 s ``default`` by
default, rendered, tags detected in the run as ``tagvio run`` does: ``quad_decimate`` 1, the
map's tags predicted from the pose): per frame the IMU samples, the measured frame and
the map delta the parent receives. Each configuration then gets its own
:class:`~tagvio.pipeline.map_mirror.MapMirror` and estimator; per frame both take the frame in
turn (the order alternating), each timed with the process' CPU clock, which is what the parent
of a run spends on it (the matching side's feedback is the recording's, so both see the same
frames). ``ordering=colamd`` is not an estimator option: it makes that side's window eliminate in
gtsam's default COLAMD order (for measuring ``keys.elimination_ordering``).

Prints per-frame CPU (mean, median, p90) of each side, their ratio, GN iterations per update and
the ATE against the truth; writes benchmarks/results/estimator_ab.json.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import pickle
import tempfile
import time
from multiprocessing.reduction import ForkingPickler
from pathlib import Path
from typing import Any

import gtsam
import numpy as np

from tagvio.estimator.config import EstimatorConfig
from tagvio.estimator.mhe import MovingHorizonEstimator
from tagvio.frontend.tags import TagDetector
from tagvio.pipeline import vo_process
from tagvio.pipeline.map_mirror import MapMirror
from tagvio.pipeline.vo import for_mode, vo_estimator
from tagvio.pipeline.vo_process import MatchingProcess, drive_process
from tagvio.pipeline.vo_sides import ArrayFrames, DriveSpec
from tagvio.sim import generate, load_scenario

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "estimator_ab.json"


def _parse(items: list[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for it in items:
        k, _, v = it.partition("=")
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError:
            out[k] = v
    return out


def record(rec: Any, src: ArrayFrames, mode: str, base: dict[str, Any]) -> list[tuple[Any, Any, Any]]:
    """The parent's messages of one process run: (IMU samples, measured frame, map delta) per frame."""
    frames: list[tuple[Any, Any, Any]] = []
    original = MatchingProcess._recv

    def recv(self: MatchingProcess) -> tuple[Any, ...]:
        msg = original(self)
        if msg[0] == "frame":
            frames.append((msg[1], msg[2], msg[3]))
        return msg

    fams = tuple(sorted({t.family for t in rec.tag_map.tags}))
    # as `tagvio run` detects them: quad_decimate 1, the map's tags predicted from the pose
    det = functools.partial(TagDetector, families=fams, quad_decimate=1.0)
    vo_process.MatchingProcess._recv = recv  # type: ignore[method-assign]
    try:
        spec = DriveSpec(src, rec.rig, ("cam0",), mode=mode, detector=det, tag_map=rec.tag_map)
        with MatchingProcess(spec, lag=1) as proc:
            est = vo_estimator(rec.rig, rec.tag_map, EstimatorConfig(**base), proc.mirror)
            for _ in drive_process(proc, est, mode):
                pass
            est.finish()
            proc.finish()
    finally:
        vo_process.MatchingProcess._recv = original  # type: ignore[method-assign]
    return frames


def replay(
    rec: Any, frames: list[tuple[Any, Any, Any]], mode: str, cfgs: list[dict[str, Any]]
) -> list[dict[str, Any]]:
    sides = []
    for kw in cfgs:
        kw = dict(kw)
        colamd = kw.pop("ordering", "window") == "colamd"
        mirror = MapMirror()
        est = vo_estimator(rec.rig, rec.tag_map, EstimatorConfig(**kw), mirror)
        its: list[int] = []
        orig_opt = est.window.optimize

        def opt(*a: Any, _o: Any = orig_opt, _its: list[int] = its, **k: Any) -> Any:
            r = _o(*a, **k)
            _its.append(int(r[2]))
            return r

        est.window.optimize = opt  # type: ignore[method-assign]
        sides.append({"est": est, "mirror": mirror, "cpu": [], "its": its, "colamd": colamd, "T": {}})
    import tagvio.estimator.window as W

    ordering = W.elimination_ordering
    for j, (imus, mf, delta) in enumerate(frames):
        order = sides if j % 2 == 0 else sides[::-1]
        for s in order:
            est = s["est"]
            if s["colamd"]:
                W.elimination_ordering = lambda keys, _e=est: _colamd_keys(_e)
            c0 = time.process_time()
            s["mirror"].apply(delta)
            for imu in imus:
                est.add_imu(imu)
            res = est.add_frame(for_mode(mode, mf.measurements, est.initialized))
            s["mirror"].take_ops()
            s["cpu"].append(time.process_time() - c0)
            if s["colamd"]:
                W.elimination_ordering = ordering
            for st in res.marginalized:
                s["T"][st.t_ns] = st.T_w_b
    out = []
    for kw, s in zip(cfgs, sides):
        for st in s["est"].finish():
            s["T"][st.t_ns] = st.T_w_b
        ts = sorted(s["T"])
        e = np.array([np.linalg.norm(s["T"][t][:3, 3] - rec.pose_at(int(t))[:3, 3]) for t in ts])
        cpu = 1e3 * np.array(s["cpu"])
        out.append({
            "config": kw, "frames": len(cpu), "cpu_ms_mean": float(cpu.mean()),
            "cpu_ms_median": float(np.median(cpu)),
            "cpu_ms_p90": float(np.percentile(cpu, 90)), "iterations_per_update": float(np.mean(s["its"])),
            "ate_rmse_m": float(np.sqrt(np.mean(e**2))),
        })
    return out


def _colamd_keys(est: MovingHorizonEstimator) -> list[int]:
    """gtsam's COLAMD order of ``est``'s window, computed on its symbolic structure."""
    g = est.window._live_graph()
    o = gtsam.Ordering.ColamdNonlinearFactorGraph(g)
    return [int(o.at(i)) for i in range(o.size())]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--a", nargs="*", default=[], help="side A: estimator options key=value (JSON values)")
    ap.add_argument("--b", nargs="*", default=[], help="side B: options key=value (default: defaults)")
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--repeats", type=int, default=1, help="replays of the recorded stream")
    ap.add_argument("--mode", default="tags+vo", choices=("tags+vo", "vo"))
    ap.add_argument("--stream", type=Path, help="pickle of the recorded stream (read if it exists)")
    args = ap.parse_args()
    from tagvio.threads import limit_blas_threads

    limit_blas_threads()
    base = {"pixel_sigma_px": 0.3}
    cfg_a, cfg_b = {**base, **_parse(args.a)}, {**base, **_parse(args.b)}
    rec = generate(load_scenario("default"), seed=0, duration_s=args.duration)
    t = rec.frame_times_ns["cam0"]
    doc: dict[str, Any] = {"duration_s": args.duration, "mode": args.mode, "load_before": os.getloadavg()}
    if args.stream is not None and args.stream.exists():
        frames = pickle.loads(args.stream.read_bytes())
    else:
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "cam0.npy"
            np.save(path, np.stack([rec.render("cam0", int(x)) for x in t.tolist()]))
            src = ArrayFrames(str(path), t, rec.imu.t_ns, rec.imu.gyro, rec.imu.accel)
            frames = record(rec, src, args.mode, base)
        if args.stream is not None:
            args.stream.write_bytes(bytes(ForkingPickler.dumps(frames)))  # (mappingproxy: vo_process)
    print(f"recorded {len(frames)} frames ({args.duration:.0f} s default, {args.mode}); "
          f"load {os.getloadavg()}")
    runs = []
    for r in range(args.repeats):
        a, b = replay(rec, frames, args.mode, [cfg_a, cfg_b])
        runs.append({"a": a, "b": b, "ratio_mean_a_over_b": a["cpu_ms_mean"] / b["cpu_ms_mean"],
                     "load": os.getloadavg()})
        for name, s in (("A", a), ("B", b)):
            print(f"repeat {r + 1} {name} {json.dumps(s['config']):50s} CPU ms/frame mean "
                  f"{s['cpu_ms_mean']:6.2f} "
                  f"median {s['cpu_ms_median']:6.2f} p90 {s['cpu_ms_p90']:6.2f} | GN it/update "
                  f"{s['iterations_per_update']:.2f} | ATE {1e3 * s['ate_rmse_m']:.3f} mm")
        print(f"repeat {r + 1}: A / B CPU {runs[-1]['ratio_mean_a_over_b']:.3f}; load {os.getloadavg()}")
    doc["runs"] = runs
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(doc, indent=2, default=str))
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
