"""Per Gauss-Newton iteration cost of the tag corner factor's forms on an 8-pose window (odometry
between the poses, radtan camera, all corners of every tag seen from every pose):

- ``fused``: one Python CustomFactor per image (tagvio.estimator.tag_factor, the default);
- ``builtin shared``: gtsam's GenericProjectionFactorCal3DS2 per corner, one point variable per
  corner shared by every pose that sees it, under a tight prior;
- ``builtin owned``: the same with one point variable per corner and image (what
  ``estimator.corner_factors: builtin`` does, tagvio.estimator.corner_builtin).

    PYTHONPATH=src /work/venv/bin/python benchmarks/corner_factor_forms.py [--tags 10,36] [--repeats 15]

CPU time (``time.process_time``), the best of ``--repeats`` of: linearization, elimination (points
first, as the window's ordering) with back-substitution, and the cost at the new values. Prints a
table and writes benchmarks/results/corner_factor_forms.json.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path
from typing import Any

import gtsam
import numpy as np

from tagvio.estimator.corner_builtin import make_corner_factors
from tagvio.estimator.keys import X, elimination_ordering
from tagvio.estimator.params import CORNER_POINT
from tagvio.estimator.tag_factor import TagCornerFactorData
from tagvio.geometry.camera import PinholeCamera
from tagvio.geometry.gtsam_adapter import calibration_from_camera

CAM = PinholeCamera(752, 480, 458.0, 457.0, 367.0, 248.0, "radtan", (-0.28, 0.07, 2e-4, 1.8e-5))
N_POSES = 8


def _problem(form: str, n_tags: int, seed: int = 0) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
    rng = np.random.default_rng(seed)
    P = rng.uniform([-1, -1, 3], [1, 1, 5], (4 * n_tags, 3))
    poses = [np.eye(4) for _ in range(N_POSES)]
    for i, T in enumerate(poses):
        T[:3, 3] = [0.02 * i, 0.0, 0.0]
    g = gtsam.NonlinearFactorGraph()
    v = gtsam.Values()
    for i, T in enumerate(poses):
        v.insert(X(i), gtsam.Pose3(T).retract(rng.normal(0, 1e-3, 6)))
        if i:
            rel = gtsam.Pose3(np.linalg.inv(poses[i - 1]) @ T)
            g.add(gtsam.BetweenFactorPose3(X(i - 1), X(i), rel, gtsam.noiseModel.Isotropic.Sigma(6, 0.01)))
    g.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(poses[0]), gtsam.noiseModel.Isotropic.Sigma(6, 0.01)))
    noise = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(2.0),
                                           gtsam.noiseModel.Isotropic.Sigma(2, 1.0))
    cal = calibration_from_camera(CAM)
    if form == "builtin shared":
        for k in range(len(P)):
            v.insert(CORNER_POINT.key(k), P[k])
            prior = gtsam.noiseModel.Isotropic.Sigma(3, 1e-8)
            g.add(gtsam.PriorFactorPoint3(CORNER_POINT.key(k), P[k], prior))
    for i, T in enumerate(poses):
        uv, _ = CAM.project((P - T[:3, 3]) @ T[:3, :3])
        uv = uv + rng.normal(0, 0.5, uv.shape)
        if form == "builtin shared":
            for k in range(len(P)):
                g.add(gtsam.GenericProjectionFactorCal3DS2(uv[k], noise, X(i), CORNER_POINT.key(k), cal,
                                                           gtsam.Pose3()))
            continue
        data = TagCornerFactorData(CAM, uv, P.copy(), np.zeros(len(P), dtype=np.int64), (np.eye(4),),
                                   (None,), np.eye(4), None, X(i))
        m = make_corner_factors(data, 1.0, 2.0, "fused" if form == "fused" else "builtin")
        if m.owned_values is not None:
            v.insert(m.owned_values)
        for f in m.factors:
            g.add(f)
    return g, v


def _iteration_ms(g: gtsam.NonlinearFactorGraph, v: gtsam.Values, repeats: int) -> dict[str, float]:
    best = {"linearize": np.inf, "eliminate": np.inf, "error": np.inf}
    for rep in range(repeats):
        t0 = time.process_time()
        lin = g.linearize(v)
        t1 = time.process_time()
        order = gtsam.Ordering(elimination_ordering([int(k) for k in lin.keyVector()]))
        t2 = time.process_time()
        d = lin.eliminateSequential(order).optimize()
        t3 = time.process_time()
        g.error(v.retract(d.scale(1.0 + 1e-6 * rep)))  # new values each round (the fused cache)
        t4 = time.process_time()
        for k, dt in (("linearize", t1 - t0), ("eliminate", t3 - t2), ("error", t4 - t3)):
            best[k] = min(best[k], 1e3 * dt)
    best["total"] = sum(best.values())
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tags", default="10,36", help="tags seen per image, comma-separated")
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "corner_factor_forms.json"))
    args = ap.parse_args()
    rows: list[dict[str, Any]] = []
    print(f"{N_POSES} poses, radtan; best of {args.repeats}; load {os.getloadavg()[0]:.1f}")
    print(f"{'tags':>4s} {'form':15s} {'linearize':>9s} {'eliminate':>9s} {'error':>7s} {'total ms':>8s}")
    for n in (int(x) for x in args.tags.split(",")):
        for form in ("fused", "builtin shared", "builtin owned"):
            ms = _iteration_ms(*_problem(form, n), args.repeats)
            rows.append({"tags": n, "form": form, **ms})
            print(f"{n:4d} {form:15s} {ms['linearize']:9.3f} {ms['eliminate']:9.3f} {ms['error']:7.3f} "
                  f"{ms['total']:8.3f}", flush=True)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps({"load": os.getloadavg(), "rows": rows}, indent=1) + "\n")


if __name__ == "__main__":
    main()
