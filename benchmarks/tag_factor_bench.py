"""Speed of the tag corner factor's fused path (tagvio.estimator.tag_fast) per call: the error
evaluation, and an error evaluation followed by the linearization at the same pose (what
Levenberg-Marquardt does), for each camera model at 16 and 144 corners (4 and 36 tags), on the
compiled loop (tagvio.estimator.tag_kernel) and on the array path (the one where numba is absent).

    PYTHONPATH=src /work/venv/bin/python benchmarks/tag_factor_bench.py [--repeats 40]

CPU time of this process (``time.process_time``), the best of ``--repeats`` rounds of 300 calls:
on a shared machine the best round is the one least disturbed. To compare two revisions run it
with each revision's ``src`` first on the path (a model a revision has no fused form of prints
``-``). Prints a table and writes benchmarks/results/tag_factor_bench.json.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np

from tagvio.estimator import tag_kernel
from tagvio.estimator.tag_fast import fused_pair
from tagvio.geometry.camera import PinholeCamera
from tagvio.geometry.lie import se3_exp

_K = (752, 480, 458.0, 457.0, 367.0, 248.0)
CAMERAS = {
    "none": PinholeCamera(*_K),
    "radtan": PinholeCamera(*_K, "radtan", (-0.28, 0.07, 2e-4, 1.8e-5)),
    "radtan-k3": PinholeCamera(*_K, "radtan", (-0.28, 0.07, 2e-4, 1.8e-5, 0.02)),
    "equidistant": PinholeCamera(752, 480, 460.0, 459.0, 370.0, 250.0, "equidistant",
                                 (0.01, -0.003, 0.002, -0.0005)),
}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=40)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "tag_factor_bench.json"))
    args = ap.parse_args()
    rows = []
    compiled = tag_kernel.kernel
    print(f"{'model':>12} {'corners':>7} {'path':>9} {'error us':>9} {'error+lin us':>12}")
    for n, path in [(n, path) for n in (16, 144) for path in ("compiled", "arrays")]:
        tag_kernel.kernel = compiled if path == "compiled" else (lambda: None)  # type: ignore[assignment]
        rng = np.random.default_rng(n)  # the same corners and poses on both paths
        p_c = np.c_[rng.uniform(-1.2, 1.2, (n, 2)), np.full(n, 3.0)]
        poses = [se3_exp(rng.normal(0.0, 1e-3, 6)) for _ in range(300)]
        for name, cam in CAMERAS.items():
            uv = cam.project(p_c)[0] + rng.normal(0.0, 0.3, (n, 2))
            pair = fused_pair(cam, uv, p_c, np.eye(4), 0.3, 1.345)
            if pair is None or pair[0](poses[0]) is None:
                print(f"{name:>12} {n:>7} {path:>9} {'-':>9} {'-':>12}")
                continue
            err, lin = pair
            best_e = best_el = float("inf")
            for _ in range(args.repeats):
                t = time.process_time()
                for T in poses:
                    err(T)
                best_e = min(best_e, (time.process_time() - t) / len(poses))
                t = time.process_time()
                for T in poses:
                    err(T)
                    lin(T)
                best_el = min(best_el, (time.process_time() - t) / len(poses))
            rows.append({"model": name, "corners": n, "path": path, "error_us": best_e * 1e6,
                         "error_lin_us": best_el * 1e6})
            print(f"{name:>12} {n:>7} {path:>9} {best_e * 1e6:>9.1f} {best_el * 1e6:>12.1f}")
    out = {
        "machine": {
            "python": platform.python_version(),
            "processor": platform.processor() or platform.machine(),
        },
        "what": "fused tag corner factor per call, best of the rounds, CPU time",
        "rows": rows,
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    from tagvio.threads import limit_blas_threads

    limit_blas_threads()
    raise SystemExit(main())
