"""Frontend benchmark: time per 752x480 frame of each stage of the visual frontend and of tag detection.

    python benchmarks/frontend_bench.py            # 5 repetitions per frame
    python benchmarks/frontend_bench.py --reps 20

Stages: corner extraction (FAST + grid + sub-pixel, 200 corners), ORB description of them, KLT
tracking with the forward-backward check (consecutive frames), essential-matrix RANSAC, stereo
epipolar matching (cam0 -> cam1, extraction included), projection matching (200 map points, 400
keypoints), triangulation of 100 three-view tracks, the whole ``VisualFrontend.process`` per frame
(with ground-truth poses) and the stage times it reports itself (``process: klt_ms`` ...; the
keyframe-only stages over keyframes), the frontend's own KLT (forward only, 15 px window) and
reference-patch refinement of 200 corners, and AprilTag detection at full resolution and
``quad_decimate=2``.

``--whole-run``: the whole-run real-time factor of ``tags+vo`` on the simulator's 30 s ``default``
scenario (rendered first; rendering is not part of the run) with the matching side in a process
of its own, in a thread and in sequence (the speed-ups), and through ``tagvio run``; tag detection
is part of the run (benchmarks/vo_whole_run.py, benchmarks/results/vo_whole_run.json).
``--tags-vo BASE``: the ``tags+vo`` frontend row, revision BASE against HEAD alternated on 8 s of
``default`` (benchmarks/frontend_ab.py: frontend replay ms a frame and tracks hash, real-time
factor, matching-process CPU; benchmarks/results/frontend_ab.json).
``--acceptance``: tags vs tags+vo on ``default`` and ``tags-sparse``, vo on ``no-tags`` (ATE, RPE,
drift), tags detected as ``tagvio run`` does (``quad_decimate`` 1, the map's tags predicted from the
pose), with the estimator's defaults, 0.5 px map point observations and the ``keep`` landmark
policy, and the map point refinement plots (benchmarks/results/map_point_refinement.png: every
update; map_point_refinement_bins.png: medians per observation-count bin); results in
benchmarks/results/vo_runs.json.

Runs on the real moving EuRoC frames in ../shared/data/euroc_V1_01_frontend_jpg (skipped with a
message if absent) and on a synthetic textured frame with one rendered tag. Prints a table
(wall-clock median and 95th percentile, and the median process CPU time, in ms) and writes
benchmarks/results/frontend_bench.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from tagvio.frontend.epipolar import essential_inliers
from tagvio.frontend.features import FeatureConfig, build_mask, compute_orb, detect_corners
from tagvio.frontend.matcher import match_by_projection
from tagvio.frontend.patches import ReferencePatches, as_float_image
from tagvio.frontend.stereo import stereo_match
from tagvio.frontend.tags import TagDetector
from tagvio.frontend.tracker import track_klt
from tagvio.frontend.visual import VisualConfig, VisualFrontend
from tagvio.geometry.camera import PinholeCamera
from tagvio.geometry.lie import (
    interpolate_poses,
    quat_wxyz_to_matrix,
    se3_apply,
    se3_from_rt,
    se3_inv,
    so3_exp,
)
from tagvio.mapping.map import Map
from tagvio.mapping.new_points import triangulate_tracks

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("TAGVIO_SHARED_DATA", ROOT.parent / "shared" / "data"))
OUT = ROOT / "benchmarks" / "results" / "frontend_bench.json"
CAM = PinholeCamera(
    752,
    480,
    458.654,
    457.296,
    367.215,
    248.375,
    "radtan",
    (-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05),
)


CPU: dict[str, list[float]] = {}  # thread CPU time per call, by the stage being timed
_STAGE = [""]


def timed(fn: Callable[[], object], reps: int) -> list[float]:
    """Wall-clock ms per call; the process's CPU ms per call (all threads, OpenCV's pool included)
    go to CPU[current stage]. On a shared machine the wall time includes waiting for a core."""
    out = []
    for _ in range(reps):
        c0 = time.process_time()
        t0 = time.perf_counter()
        fn()
        out.append(1e3 * (time.perf_counter() - t0))
        CPU.setdefault(_STAGE[0], []).append(1e3 * (time.process_time() - c0))
    return out


def synthetic_frames(n: int = 3) -> list[np.ndarray]:
    """A blurred-noise texture moving by a few pixels per frame, with one tag36h11 (id 3) pasted."""
    rng = np.random.default_rng(0)
    base = cv2.GaussianBlur(rng.normal(size=(600, 900)).astype(np.float32), (0, 0), 2.0)
    base = (20 + 215 * (base - base.min()) / (base.max() - base.min())).astype(np.uint8)
    bmp = cv2.imread(
        str(DATA / "apriltag_tag_bitmaps" / "tag36h11" / "tag36_11_00003.png"), cv2.IMREAD_GRAYSCALE
    )
    frames = []
    for k in range(n):
        img = base[40 + 2 * k : 520 + 2 * k, 60 + 3 * k : 812 + 3 * k].copy()
        if bmp is not None:
            H = np.array([[12.0, 1.0, 300.0], [-1.0, 12.0, 150.0], [0.0, 0.0, 1.0]])
            tag = cv2.warpPerspective(bmp, H, (752, 480), flags=cv2.INTER_NEAREST, borderValue=0)
            inside = cv2.warpPerspective(np.full_like(bmp, 255), H, (752, 480), flags=cv2.INTER_NEAREST) > 0
            img[inside] = tag[inside]
        frames.append(img)
    return frames


def euroc() -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray], np.ndarray, np.ndarray] | None:
    d = DATA / "euroc_V1_01_frontend_jpg"
    mav = DATA / "euroc_V1_01_micro" / "mav0"
    if not d.is_dir() or not mav.is_dir():
        return None
    from tagvio.io.calibration import read_euroc_camera

    c0 = read_euroc_camera(mav / "cam0" / "sensor.yaml")
    c1 = read_euroc_camera(mav / "cam1" / "sensor.yaml")
    files = sorted((d / "cam0").glob("*.jpg"))
    img0 = [cv2.imread(str(f), cv2.IMREAD_GRAYSCALE) for f in files]
    img1 = [cv2.imread(str(d / "cam1" / f.name), cv2.IMREAD_GRAYSCALE) for f in files]
    times = np.array([int(f.stem) for f in files], dtype=np.int64)
    csv = mav / "state_groundtruth_estimate0" / "data.csv"
    t_gt = np.loadtxt(csv, delimiter=",", comments="#", usecols=0, dtype=np.int64)
    gt = np.loadtxt(csv, delimiter=",", comments="#")
    T = np.tile(np.eye(4), (len(gt), 1, 1))
    T[:, :3, :3] = quat_wxyz_to_matrix(gt[:, 4:8])
    T[:, :3, 3] = gt[:, 1:4]
    T_w_c = interpolate_poses(times, t_gt, T) @ c0.T_b_c
    T_c0_c1 = se3_inv(c0.T_b_c) @ c1.T_b_c
    return img0, img1, [times], T_w_c, T_c0_c1


def bench_frames(
    name: str,
    frames: list[np.ndarray],
    reps: int,
    results: dict[str, dict[str, float]],
    stereo: tuple[list[np.ndarray], np.ndarray] | None = None,
    poses: tuple[np.ndarray, np.ndarray] | None = None,
) -> None:
    cfg = FeatureConfig()
    samples: dict[str, list[float]] = {}

    def add(key: str, vals: list[float]) -> None:
        samples.setdefault(key, []).extend(vals)

    def stage(key: str) -> str:
        _STAGE[0] = f"{name}|{key}"
        return key

    orb = cv2.ORB.create(edgeThreshold=19, patchSize=31)
    for k, img in enumerate(frames):
        mask = build_mask(img.shape, cfg)
        add(stage("extraction (FAST+grid+subpix, 200)"), timed(partial(detect_corners, img, cfg, mask), reps))
        uv = detect_corners(img, cfg, mask)
        add(stage("ORB of 200 corners"), timed(partial(compute_orb, img, uv, orb), reps))
        if k + 1 < len(frames):
            nxt = frames[k + 1]
            add(stage("KLT + fwd-bwd (200)"), timed(partial(track_klt, img, nxt, uv), reps))
            fcfg = VisualConfig()
            add(stage("KLT forward, frontend default (200)"),
                timed(partial(track_klt, img, nxt, uv, fcfg.klt), reps))
            fwd = track_klt(img, nxt, uv, fcfg.klt)
            refs = ReferencePatches(fcfg.patches)
            refs.append(img, uv)
            nxtf = as_float_image(nxt)
            add(stage("reference-patch refinement (200)"), timed(partial(refs.refine, nxtf, fwd.uv), reps))
            res = track_klt(img, nxt, uv)
            xa, xb = CAM.undistort(uv[res.ok]), CAM.undistort(res.uv[res.ok])
            add(stage("essential RANSAC"), timed(partial(essential_inliers, xa, xb, 1.0, 458.0), reps))
        if stereo is not None:
            right, T01 = stereo[0][k], stereo[1]
            add(
                stage("stereo epipolar matching (incl. extraction)"),
                timed(partial(stereo_match, img, right, CAM, CAM, T01), reps),
            )
    # projection matching and triangulation on synthetic geometry (independent of the image)
    rng = np.random.default_rng(1)
    p_w = np.c_[rng.uniform(-2, 2, 200), rng.uniform(-1.2, 1.2, 200), rng.uniform(3, 8, 200)]
    desc = rng.integers(0, 256, (200, 32), dtype=np.uint8)
    kuv = np.c_[rng.uniform(0, 752, 400), rng.uniform(0, 480, 400)]
    kdesc = rng.integers(0, 256, (400, 32), dtype=np.uint8)
    add(
        stage("projection matching (200 pts x 400 kps)"),
        timed(lambda: match_by_projection(CAM, np.eye(4), p_w, desc, kuv, kdesc), reps * len(frames)),
    )
    Ts = [
        np.stack(
            [se3_from_rt(so3_exp(np.array([0, 0.01 * j, 0])), np.array([0.1 * j, 0, 0])) for j in range(3)]
        )
    ] * 100
    xs = []
    for i in range(100):
        pc = np.stack([se3_apply(se3_inv(T), p_w[i][None])[0] for T in Ts[i]])
        xs.append(pc[:, :2] / pc[:, 2:3])
    add(
        stage("triangulation (100 tracks x 3 views)"),
        timed(lambda: triangulate_tracks(Ts, xs, 458.0), reps * len(frames)),
    )
    if poses is not None:
        T_w_c, times = poses
        full: list[float] = []
        for _ in range(max(1, reps // 2)):
            fe = VisualFrontend(CAM, "cam0", Map())
            for k, img in enumerate(frames):
                c0 = time.process_time()
                t0 = time.perf_counter()
                r = fe.process(img, int(times[k]), T_w_c[k])
                full.append(1e3 * (time.perf_counter() - t0))
                for sk, sv in r.timing_ms.items():  # the frame's own stage times (keyframes only:
                    if sk != "total_ms":  # extraction, triangulation)
                        samples.setdefault(f"  process: {sk}", []).append(float(sv))
                CPU.setdefault(f"{name}|VisualFrontend.process (whole frame)", []).append(
                    1e3 * (time.process_time() - c0)
                )
        add("VisualFrontend.process (whole frame)", full)
    for dec in (1.0, 2.0):
        det = TagDetector(quad_decimate=dec)
        add(
            stage(f"tag detection quad_decimate={dec:g}"),
            [v for img in frames for v in timed(partial(det.detect, img, 0, "cam0"), reps)],
        )
    for key, vals in samples.items():
        a = np.array(vals)
        cpu = np.array(CPU.get(f"{name}|{key}", [np.nan]))
        results.setdefault(name, {})[key] = {
            "median_ms": float(np.median(a)),
            "p95_ms": float(np.percentile(a, 95)),
            "cpu_median_ms": float(np.median(cpu)),
            "n": int(a.size),
        }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--whole-run", action="store_true",
                    help="tags+vo real-time factor, 30 s default scenario")
    ap.add_argument("--acceptance", action="store_true", help="tags vs tags+vo vs vo on the scenarios")
    ap.add_argument("--duration", type=float, default=None, help="seconds of each scenario (default: all)")
    ap.add_argument("--tags-vo", metavar="BASE", help="tags+vo frontend row: BASE vs HEAD (frontend_ab.py)")
    args = ap.parse_args()
    if args.tags_vo:
        from frontend_ab import main as ab_main

        return ab_main(["--base", args.tags_vo, "--duration", str(args.duration or 8.0)])
    if args.whole_run or args.acceptance:
        if args.whole_run:
            whole_run(args.duration or 30.0)
        if args.acceptance:
            acceptance(args.duration)
        return 0
    results: dict[str, dict[str, float]] = {}
    data = euroc()
    if data is None:
        print(f"EuRoC frames not found under {DATA}: skipping the real-data rows")
    else:
        img0, img1, (times,), T_w_c, T01 = data
        bench_frames("euroc_V1_01 (real, 752x480)", img0, args.reps, results, (img1, T01), (T_w_c, times))
    synth = synthetic_frames()
    T_syn = np.tile(np.eye(4), (len(synth), 1, 1))
    T_syn[:, 0, 3] = np.arange(len(synth)) * 0.01
    bench_frames(
        "synthetic (752x480, one tag)",
        synth,
        args.reps,
        results,
        None,
        (T_syn, np.arange(1, len(synth) + 1) * 50_000_000),
    )
    keys: list[str] = []
    for r in results.values():
        keys.extend(k for k in r if k not in keys)
    cols = list(results)
    print(f"{'stage':48s}" + "".join(f"{c[:30]:>32s}" for c in cols))
    print(f"{'':48s}" + "".join(f"{'wall median / p95 / cpu ms':>32s}" for _ in cols))
    for k in keys:
        row = f"{k:48s}"
        for c in cols:
            v = results[c].get(k)
            cell = (
                "-"
                if v is None
                else "{:.2f} / {:.2f} / {}".format(
                    v["median_ms"], v["p95_ms"],
                    "-" if np.isnan(v["cpu_median_ms"]) else f"{v['cpu_median_ms']:.2f}",
                )
            )
            row += f"{cell:>32s}"
        print(row)
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(
        json.dumps(
            {
                "machine": platform.platform(),
                "python": platform.python_version(),
                "opencv": cv2.__version__,
                "reps": args.reps,
                "load_average": os.getloadavg(),
                "results": results,
            },
            indent=2,
        )
    )
    print(f"wrote {OUT}")
    return 0


# ------------------------------------------------------------------ whole runs (simulator)

RESULTS = ROOT / "benchmarks" / "results"


def render_scenario(name: str, duration: float | None) -> tuple[Any, list[tuple[int, np.ndarray]]]:
    """The recording and its rendered cam0 images (rendering is not part of any timed run)."""
    from tagvio.sim import generate, load_scenario

    if name == "no-tags-moving":  # the no-tags scene without its still start
        rec = generate(load_scenario("no-tags", {"trajectory.static_s": 0.0, "trajectory.ramp_s": 0.0}),
                       seed=0, duration_s=duration)
    else:
        rec = generate(load_scenario(name), seed=0, duration_s=duration)
    t0 = time.perf_counter()
    frames = [(int(t), rec.render("cam0", int(t))) for t in rec.frame_times_ns["cam0"].tolist()]
    print(f"{name}: rendered {len(frames)} frames in {time.perf_counter() - t0:.1f} s (not timed below)")
    return rec, frames


def run_mode(rec: Any, frames: list[tuple[int, np.ndarray]], mode: str, threaded: bool,
             tags_until_s: float | None = None, **est_kw: Any) -> dict[str, Any]:
    """One run of ``mode`` (tags detected in the images inside the run); errors vs the truth."""
    from tagvio.estimator.config import EstimatorConfig
    from tagvio.estimator.mhe import MovingHorizonEstimator
    from tagvio.io.records import ImuSample, TagDetectionsMessage
    from tagvio.pipeline.vo import CameraFrame, VisualMeasurer, drive, vo_estimator

    tm = rec.tag_map if rec.tag_map is not None and len(rec.tag_map) else None
    fams = tuple(sorted({t.family for t in tm.tags})) if tm is not None else ("tag36h11",)
    cfg = EstimatorConfig(pixel_sigma_px=0.3, init_without_tags=tm is None, **est_kw)
    m = Map(max_retired=100_000)  # removed points too (the refinement statistics)
    est = MovingHorizonEstimator(rec.rig, tm, cfg) if mode == "tags" else vo_estimator(rec.rig, tm, cfg, m)
    meas = None if mode == "tags" else VisualMeasurer(rec.rig, ["cam0"], m)
    # as `tagvio run` detects them: quad_decimate 1, the map's tags predicted from the pose
    det = TagDetector(families=fams, quad_decimate=1.0)
    t_first = frames[0][0]

    class CutDetector:  # tags only until tags_until_s (a stretch without tags afterwards)
        def detect(self, img: np.ndarray, t: int, cam: str, expected: Any = None) -> Any:
            if tags_until_s is not None and (t - t_first) * 1e-9 >= tags_until_s:
                return TagDetectionsMessage(t, cam, ())
            return det.detect(img, t, cam, expected)

    def items() -> Any:
        j = 0
        imu = rec.imu
        for t, img in frames:
            while j < len(imu.t_ns) and imu.t_ns[j] <= t:
                yield ImuSample(int(imu.t_ns[j]), imu.gyro[j], imu.accel[j])
                j += 1
            yield CameraFrame(t, {"cam0": img}, {})

    w0 = time.perf_counter()
    out = list(drive(items(), est, meas, mode, threaded=threaded,
                     detector=CutDetector(), tag_map=tm))  # type: ignore[arg-type]
    final = est.finish()
    wall = time.perf_counter() - w0
    T = {s.t_ns: s.T_w_b for d in out for s in d.result.marginalized}
    T.update({s.t_ns: s.T_w_b for s in final})
    ts = np.array(sorted(T))
    Te = np.stack([T[t] for t in ts])
    Tg = np.stack([rec.pose_at(int(t)) for t in ts])
    A = np.eye(4)
    if tm is None:  # world = the first pose, gravity-aligned: align on the first state
        A = Tg[0] @ np.linalg.inv(Te[0])
        Te = A @ Te
    e = np.linalg.norm(Te[:, :3, 3] - Tg[:, :3, 3], axis=1)
    d = 20  # RPE over 1 s (20 frames)
    rel = [np.linalg.inv(se3_inv(Tg[k]) @ Tg[k + d]) @ (se3_inv(Te[k]) @ Te[k + d])
           for k in range(len(ts) - d)]
    rpe = np.array([np.linalg.norm(r[:3, 3]) for r in rel])
    dist = float(np.sum(np.linalg.norm(np.diff(Tg[:, :3, 3], axis=0), axis=1)))
    upd = [d_.result.timing_ms.get("total", 0.0) for d_ in out]
    duration = (frames[-1][0] - frames[0][0]) * 1e-9
    res: dict[str, Any] = {
        "mode": mode, "threaded": threaded, "frames": len(frames), "wall_s": wall,
        "real_time_factor": duration / wall, "ate_rmse_m": float(np.sqrt(np.mean(e**2))),
        "max_err_m": float(e.max()), "final_err_m": float(e[-1]), "distance_m": dist,
        "drift_max_pct": 100 * float(e.max()) / dist, "drift_final_pct": 100 * float(e[-1]) / dist,
        "rpe_1s_rmse_m": float(np.sqrt(np.mean(rpe**2))) if rpe.size else None,
        "update_median_ms": float(np.median(upd)), "update_p95_ms": float(np.percentile(upd, 95)),
        "matching_median_ms": float(np.median([d_.matching_ms for d_ in out])),
        "err_m": e.tolist(), "t_s": ((ts - ts[0]) * 1e-9).tolist(),
        "estimator_counts": {k: int(v) for k, v in est.counts.items()},
    }
    if meas is not None:
        from tagvio.mapping.truth import refinement_errors, truth_by_ray

        cal = rec.rig.cameras[0]
        pts = [p for p in (*m.points(), *m.retired()) if p.has_position]
        truth = truth_by_ray(pts, cal.camera, lambda t: rec.pose_at(int(t)) @ np.asarray(cal.T_b_c),
                             rec.world.intersect)
        A_inv = np.linalg.inv(A)  # truth into the estimator's world
        truth = {k: A_inv[:3, :3] @ v + A_inv[:3, 3] for k, v in truth.items()}
        ref = refinement_errors(pts, truth)
        res["map"] = {"states": dict(m.state_counts()), "removals": dict(m.removal_counts),
                      "frontend_status": dict(meas.status_counts),
                      "refinement_median_by_obs": ref.median_by_obs(), "points_with_truth": ref.n_points,
                      "final_median_err_m": float(np.median(ref.final_err_m)) if ref.n_points else None}
        res["_refinement"] = ref
    return res


def whole_run(duration: float) -> None:
    """tags+vo real-time factor with the matching side in a process, a thread and in sequence
    (benchmarks/vo_whole_run.py; results in benchmarks/results/vo_whole_run.json)."""
    from vo_whole_run import whole_run as run_whole

    run_whole(duration)


def acceptance(duration: float | None) -> None:
    from tagvio.evaluation.plots import plot_map_point_refinement

    table = []
    # estimator defaults (map points: `condition`, 0.25 px); the previous default (`marginalize`,
    # 0.5 px) for comparison; `no-tags` also started while moving (the closed-form start)
    marg: dict[str, Any] = {"vo_marginalization": "marginalize", "vo_pixel_sigma_px": 0.5}
    cases: list[tuple[str, str, float | None, dict[str, Any]]] = [
        ("default", "tags", None, {}), ("default", "tags+vo", None, {}), ("default", "tags+vo", None, marg),
        ("default", "tags", 20.0, {}), ("default", "tags+vo", 20.0, {}), ("default", "tags+vo", 20.0, marg),
        ("tags-sparse", "tags", None, {}), ("tags-sparse", "tags+vo", None, {}),
        ("tags-sparse", "tags+vo", None, marg), ("no-tags", "vo", None, {}), ("no-tags", "vo", None, marg),
        ("no-tags-moving", "vo", None, {})]
    cache: dict[str, Any] = {}
    refs = []
    for name, mode, cut, est_kw in cases:
        if name not in cache:
            cache.clear()
            cache[name] = render_scenario(name, duration)
        rec, frames = cache[name]
        r = run_mode(rec, frames, mode, threaded=False, tags_until_s=cut, **est_kw)
        r["scenario"], r["tags_until_s"], r["estimator_options"] = name, cut, est_kw
        label = mode + (f" {est_kw['vo_marginalization']}" if "vo_marginalization" in est_kw else "") + (
            f" {est_kw['vo_pixel_sigma_px']:g}px" if "vo_pixel_sigma_px" in est_kw else "")
        if "_refinement" in r and cut is None:
            refs.append((f"{name} {label}", r["_refinement"]))
        table.append(r)
        print(f"{name:12s} {label:17s} tags until {cut!s:5s}: ATE {1e3 * r['ate_rmse_m']:7.2f} mm, RPE(1 s) "
              f"{1e3 * (r['rpe_1s_rmse_m'] or float('nan')):6.2f} mm, max {1e3 * r['max_err_m']:7.1f} mm, "
              f"final {1e3 * r['final_err_m']:7.1f} mm over {r['distance_m']:.1f} m "
              f"({r['drift_final_pct']:.2f} % final, {r['drift_max_pct']:.2f} % max)")
        if "map" in r:
            med = [(b, n, round(1e3 * e, 1)) for b, n, e in r["map"]["refinement_median_by_obs"]]
            print(f"{'':12s} map: {r['map']['states']} removals {r['map']['removals']}; refinement median by "
                  f"number of observations (bin, updates, mm): {med}")
    RESULTS.mkdir(parents=True, exist_ok=True)
    if refs:
        fig = plot_map_point_refinement([(lab, ref.n_obs, ref.err_m) for lab, ref in refs])
        fig.savefig(RESULTS / "map_point_refinement.png", dpi=110)
    slim = [{k: v for k, v in r.items() if not k.startswith("_")} for r in table]
    doc = {"duration_s": duration, "runs": slim}
    (RESULTS / "vo_runs.json").write_text(json.dumps(doc, indent=2, default=str))
    plot_refinement_bins(slim, RESULTS / "map_point_refinement_bins.png")
    print(f"wrote {RESULTS / 'vo_runs.json'}, map_point_refinement.png and map_point_refinement_bins.png")


def plot_refinement_bins(runs: list[dict[str, Any]], path: Path,
                         compare: list[dict[str, Any]] | None = None, compare_label: str = "before") -> None:
    """Median map point error per observation-count bin, one line per run with a map (whole runs
    only), log scale; ``compare``: runs of an earlier ``vo_runs.json`` drawn dashed."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8.5, 5.0))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    for rows, style, suffix in ((runs, "-o", ""), (compare or [], "--x", f" ({compare_label})")):
        for r in rows:
            if "map" not in r or r.get("tags_until_s") is not None:
                continue
            bins = r["map"]["refinement_median_by_obs"]  # (label, updates, median m), fixed bins
            opts = r.get("estimator_options") or {}
            policy = f" {opts['vo_marginalization']}" if "vo_marginalization" in opts else ""
            px = f" {opts['vo_pixel_sigma_px']:g}px" if "vo_pixel_sigma_px" in opts else ""
            label = f"{r['scenario']} {r['mode']}{policy}{px}{suffix}"
            ax.plot(range(len(bins)), [1e3 * b[2] if b[1] > 0 else np.nan for b in bins], style, label=label)
            ax.set_xticks(range(len(bins)), [b[0] for b in bins])
    ax.set_yscale("log")
    ax.set_xlabel("number of observations of the map point at the update")
    ax.set_ylabel("median map point error (mm)")
    ax.set_title("Map point error against the truth by number of observations")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    raise SystemExit(main())
