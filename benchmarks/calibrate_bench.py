"""``tagvio calibrate`` on the simulator: errors against the truth over seeds (as NEES), and speed.

    python benchmarks/calibrate_bench.py                       # 5 seeds, 10 s each
    python benchmarks/calibrate_bench.py --seeds 3 --duration 6
    python benchmarks/calibrate_bench.py --speed 60            # one 60 s recording, timed

Scene: ``calib-aprilgrid`` (a stereo rig with IMU in front of a 6x6 AprilGrid, camera clocks 12 ms
behind the IMU's), detections given (the simulator's true corners plus 0.3 px noise). Per seed the
calibration from nothing (``calibrate`` with ``time_offset``), then per parameter block the
normalized estimation error squared ``e^T P^-1 e`` against the truth:

- ``intrinsics:<cam>`` (8): the camera-only fit's covariance (the intrinsics the batch keeps),
- ``T_c1_c0`` (6): the camera-only fit's (left perturbation, ``se3_log(T_est T_true^-1)``),
- ``T_b_c:<cam>`` (6): the visual-inertial batch's marginal (gtsam's right perturbation,
  ``Logmap(T_true^-1 T_est)`` approximated by ``[so3_log, translation]`` for small errors),
- ``time_offset`` (1): the batch's.

The mean NEES over the seeds of a consistent block of dimension d lies within
``chi2.ppf([0.025, 0.975], n d) / n`` (95 %); the table flags the blocks outside. Prints a table
and writes benchmarks/results/calibrate_bench.json (``--speed``: calibrate_bench_speed.json), with
the load average (the machine is shared).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import chi2

from tagvio.calibration.calibrate import CalibrationOptions, calibrate
from tagvio.estimator.types import FrameMeasurements
from tagvio.geometry.lie import se3_log, so3_log
from tagvio.io.aprilgrid import AprilGrid
from tagvio.io.tagmap import tag_map_of_grid
from tagvio.sim import generate, load_scenario

OUT = Path(__file__).resolve().parents[1] / "benchmarks" / "results" / "calibrate_bench.json"
OUT_SPEED = OUT.with_name("calibrate_bench_speed.json")
NAMES = ("cam0", "cam1")


def _frames(rec: Any) -> list[FrameMeasurements]:
    by_t: dict[int, dict[str, Any]] = {}
    for cam, msgs in rec.tag_detections.items():
        for m in msgs:
            by_t.setdefault(m.t_ns, {})[cam] = m
    return [FrameMeasurements(t_ns=t, tags=d) for t, d in sorted(by_t.items())]


def _nees(e: np.ndarray, P: np.ndarray) -> float:
    return float(e @ np.linalg.solve(P, e))


def one_seed(seed: int, duration: float, joint: bool) -> dict[str, Any]:
    sc = load_scenario("calib-aprilgrid")
    rec = generate(sc, seed=seed, duration_s=duration)
    tm = tag_map_of_grid(AprilGrid(6, 6, 0.088, 0.3))
    t0 = time.perf_counter()
    r = calibrate(
        rec.rig,
        tm,
        _frames(rec),
        rec.imu,
        NAMES,
        CalibrationOptions(time_offset=True, joint_intrinsics=joint),
    )
    wall = time.perf_counter() - t0
    assert r.vi is not None
    truth = {c.name: c for c in sc.cameras}
    cov = r.vi.batch.covariances
    out: dict[str, Any] = {"seed": seed, "wall_s": wall, "timing_s": r.timing_s, "nees": {}, "errors": {}}
    names = list(r.cameras.names)
    for c in NAMES:
        cam = next(x for x in r.rig.cameras if x.name == c)
        e = cam.camera.as_params() - truth[c].camera.as_params()
        if joint:
            P = cov[f"intrinsics:{c}"]
        else:
            idx = [i for i, n in enumerate(names) if n.startswith(f"{c}.") and "T_c_c0" not in n]
            P = r.cameras.covariance[np.ix_(idx, idx)]
        out["nees"][f"intrinsics:{c}"] = _nees(e, P)
        out["errors"][f"intrinsics:{c}"] = e.tolist()
        E = np.linalg.inv(truth[c].T_b_c) @ cam.T_b_c
        xi = np.r_[so3_log(E[:3, :3]), E[:3, 3]]
        out["nees"][f"T_b_c:{c}"] = _nees(xi, cov[f"T_b_c:{c}"])
        out["errors"][f"T_b_c:{c}"] = {
            "rot_deg": float(np.degrees(np.linalg.norm(xi[:3]))),
            "pos_mm": float(1e3 * np.linalg.norm(xi[3:])),
        }
    T_true = np.linalg.inv(truth["cam1"].T_b_c) @ truth["cam0"].T_b_c
    xi = se3_log(r.cameras.T_c_c0["cam1"] @ np.linalg.inv(T_true))
    idx = [i for i, n in enumerate(names) if n.startswith("cam1.T_c_c0")]
    out["nees"]["T_c1_c0"] = _nees(xi, r.cameras.covariance[np.ix_(idx, idx)])
    td = r.vi.time_offset_s
    assert td is not None
    e_td = td - sc.cameras[0].time_offset_s
    out["nees"]["time_offset"] = float(e_td**2 / cov["time_offset"][0, 0])
    out["errors"]["time_offset_ms"] = 1e3 * e_td
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--duration", type=float, default=10.0, help="seconds of recording per seed")
    ap.add_argument("--joint-intrinsics", action="store_true", help="intrinsics in the batch too")
    ap.add_argument(
        "--speed",
        type=float,
        default=None,
        metavar="S",
        help="instead: time one S-second recording (stage by stage)",
    )
    args = ap.parse_args()
    load0 = os.getloadavg()[0]
    if args.speed is not None:
        res = one_seed(0, args.speed, args.joint_intrinsics)
        print(
            f"{args.speed:g} s stereo + IMU, detections given: {res['wall_s']:.1f} s "
            f"(load {load0:.2f} -> {os.getloadavg()[0]:.2f})"
        )
        for k, v in res["timing_s"].items():
            print(f"  {k:16s} {v:8.2f} s")
        report: dict[str, Any] = {"speed": res, "load": [load0, os.getloadavg()[0]]}
    else:
        runs = [one_seed(s, args.duration, args.joint_intrinsics) for s in range(args.seeds)]
        n = len(runs)
        dims = {
            k: (8 if k.startswith("intrinsics") else 1 if k == "time_offset" else 6) for k in runs[0]["nees"]
        }
        print(f"{n} seeds x {args.duration:g} s (load {load0:.2f} -> {os.getloadavg()[0]:.2f})")
        print(f"{'block':18s} {'dim':>3s} {'mean NEES':>10s} {'95% bounds':>16s}  per seed")
        table = {}
        for k, d in dims.items():
            vals = [r["nees"][k] for r in runs]
            lo, hi = chi2.ppf(0.025, n * d) / n, chi2.ppf(0.975, n * d) / n
            m = float(np.mean(vals))
            flag = "" if lo <= m <= hi else "  OUTSIDE"
            print(
                f"{k:18s} {d:3d} {m:10.2f} {lo:7.2f}..{hi:7.2f}  {' '.join(f'{v:.1f}' for v in vals)}{flag}"
            )
            table[k] = {"dim": d, "mean": m, "bounds": [lo, hi], "per_seed": vals}
        print(
            "errors: "
            + "; ".join(
                f"seed {r['seed']}: td {r['errors']['time_offset_ms']:+.3f} ms, cam0 T_b_c "
                f"{r['errors']['T_b_c:cam0']['rot_deg']:.3f} deg / "
                f"{r['errors']['T_b_c:cam0']['pos_mm']:.2f} mm, "
                f"{r['wall_s']:.1f} s"
                for r in runs
            )
        )
        report = {
            "seeds": n,
            "duration_s": args.duration,
            "nees": table,
            "runs": runs,
            "load": [load0, os.getloadavg()[0]],
        }
    out = OUT_SPEED if args.speed is not None else OUT
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=1, default=float) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
