"""Frontend benchmark: time per 752x480 frame of each stage of the visual frontend and of tag detection.

    python benchmarks/frontend_bench.py            # 5 repetitions per frame
    python benchmarks/frontend_bench.py --reps 20

Stages: corner extraction (FAST + grid + sub-pixel, 200 corners), ORB description of them, KLT
tracking with the forward-backward check (consecutive frames), essential-matrix RANSAC, stereo
epipolar matching (cam0 -> cam1, extraction included), projection matching (200 map points, 400
keypoints), triangulation of 100 three-view tracks, the whole ``VisualFrontend.process`` per frame
(with ground-truth poses), and AprilTag detection at full resolution and ``quad_decimate=2``.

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

import cv2
import numpy as np

from tagvio.frontend.epipolar import essential_inliers
from tagvio.frontend.features import FeatureConfig, build_mask, compute_orb, detect_corners
from tagvio.frontend.matcher import match_by_projection
from tagvio.frontend.stereo import stereo_match
from tagvio.frontend.tags import TagDetector
from tagvio.frontend.tracker import track_klt
from tagvio.frontend.visual import VisualFrontend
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
                fe.process(img, int(times[k]), T_w_c[k])
                full.append(1e3 * (time.perf_counter() - t0))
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
    args = ap.parse_args()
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
                else "{:.2f} / {:.2f} / {:.2f}".format(v["median_ms"], v["p95_ms"], v["cpu_median_ms"])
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


if __name__ == "__main__":
    raise SystemExit(main())
