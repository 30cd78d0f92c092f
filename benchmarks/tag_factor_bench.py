"""Speed of the tag corner factor's fused path (tagvio.estimator.tag_fast) per call: the error
evaluation, and an error evaluation followed by the linearization at the same pose (what
Levenberg-Marquardt does), for each camera model at 16 and 144 corners (4 and 36 tags), on the
compiled loop (tagvio.estimator.tag_kernel) and on the array path (the one where numba is absent);
then whole factors (``make_tag_corner_factor``, gtsam's ``error`` and ``linearize`` from Python)
whose tags are all estimated online (TagSLAM's mapping cases, ``tags_estimated``), with the
extrinsics estimated, on the compiled loop and on the general path (the one where numba is
absent).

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
    tag_kernel.kernel = compiled
    rows += _estimated_tags(args.repeats, compiled)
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


def _estimated_tags(repeats: int, compiled: object) -> list[dict[str, object]]:
    """Per-call times of whole factors with every tag estimated online (module docstring)."""
    import gtsam
    from gtsam.symbol_shorthand import C, T, X

    from tagvio.estimator.tag_factor import TagCornerFactorData, make_tag_corner_factor
    from tagvio.io.tagmap import tag_corners

    rows: list[dict[str, object]] = []
    print(f"\n{'model':>12} {'tags':>7} {'path':>9} {'error us':>9} {'lin us':>12}   "
          "(whole factor, tags estimated)")
    for n_tags, path in [(n, path) for n in (4, 36) for path in ("compiled", "general")]:
        tag_kernel.kernel = compiled if path == "compiled" else (lambda: None)  # type: ignore[assignment]
        rng = np.random.default_rng(n_tags)
        tags = []
        for _ in range(n_tags):
            T_w_t = se3_exp(np.r_[np.pi + rng.normal(0, 0.2), rng.normal(0, 0.2), 0.0, 0.0, 0.0, 0.0])
            T_w_t[:3, 3] = [rng.uniform(-0.8, 0.8), rng.uniform(-0.6, 0.6), 2.0 + 0.1 * rng.normal()]
            tags.append(T_w_t)
        P = np.concatenate([tag_corners(0.1)] * n_tags)
        slot = np.repeat(np.arange(n_tags), 4)
        p_c = np.concatenate([tag_corners(0.1) @ Tt[:3, :3].T + Tt[:3, 3] for Tt in tags])
        for name in ("radtan", "equidistant"):
            cam = CAMERAS[name]
            uv = cam.project(p_c)[0] + rng.normal(0.0, 0.3, (p_c.shape[0], 2))
            data = TagCornerFactorData(cam, uv, P, slot, (None,) * n_tags, tuple(T(m) for m in range(n_tags)),
                                       np.eye(4), C(0), X(0))
            f = make_tag_corner_factor(data, 0.3, 1.345)
            values = []
            for _ in range(100):
                v = gtsam.Values()
                v.insert(X(0), gtsam.Pose3(se3_exp(rng.normal(0.0, 1e-3, 6))))
                v.insert(C(0), gtsam.Pose3())
                for m, Tt in enumerate(tags):
                    v.insert(T(m), gtsam.Pose3(Tt @ se3_exp(rng.normal(0.0, 1e-4, 6))))
                values.append(v)
            best_e = best_l = float("inf")
            for _ in range(max(repeats // 4, 3)):
                t = time.process_time()
                for v in values:
                    f.error(v)
                best_e = min(best_e, (time.process_time() - t) / len(values))
                t = time.process_time()
                for v in values:
                    f.linearize(v)
                best_l = min(best_l, (time.process_time() - t) / len(values))
            rows.append({"model": name, "tags_estimated": n_tags, "corners": 4 * n_tags, "path": path,
                         "factor_error_us": best_e * 1e6, "factor_linearize_us": best_l * 1e6})
            print(f"{name:>12} {n_tags:>7} {path:>9} {best_e * 1e6:>9.1f} {best_l * 1e6:>12.1f}")
    return rows


if __name__ == "__main__":
    from tagvio.threads import limit_blas_threads

    limit_blas_threads()
    raise SystemExit(main())
