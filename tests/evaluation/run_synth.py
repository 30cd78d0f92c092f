"""A synthetic ``tagvio run --out DIR`` folder for the report and run-folder tests."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from eval_synth import make_pair

from tagvio.io.trajectory import Trajectory, write_trajectory


def make_run(
    root: Path, name: str, seed: int = 0, reference_key: str | None = "reference", ply: str | None = "ascii"
) -> tuple[Path, Trajectory]:
    """A run folder ``root/name`` with every output file; the ground truth is ``root/gt.csv``."""
    est, ref = make_pair(n=400, seed=seed, sigma_p=0.02 * (seed + 1))
    gt = root / "gt.csv"
    if not gt.exists():
        write_trajectory(gt, ref, "euroc")
    rng_online = np.random.default_rng(seed + 100)
    d = root / name
    d.mkdir(parents=True)
    write_trajectory(d / "trajectory.tum", est, "tum")
    online = Trajectory(est.t_ns, est.p + rng_online.normal(0.0, 0.03, est.p.shape), est.q_xyzw)
    write_trajectory(d / "trajectory_online.tum", online, "tum")
    summary: dict[str, object] = {
        "frames": len(est),
        "states": len(est),
        "wall_time_s": 4.2,
        "real_time_factor": 4.7,
    }
    if reference_key:
        summary[reference_key] = "../gt.csv"
    (d / "summary.json").write_text(json.dumps(summary))
    rng = np.random.default_rng(seed)
    with open(d / "timing.csv", "w") as f:
        f.write(
            "#frame,t_ns,frontend_ms,build_ms,optimization_ms,marginalization_ms,estimator_ms,total_ms,status\n"
        )
        for i, t in enumerate(est.t_ns):
            v = rng.uniform(1, 5, 4)
            f.write(
                f"{i},{t},{v[0]:.3f},{v[1]:.3f},{v[2]:.3f},{v[3]:.3f},{v[1:].sum():.3f},{v.sum():.3f},ok\n"
            )
    with open(d / "states.csv", "w") as f:
        f.write("#timestamp [ns],p_x,p_y,p_z,q_w,q_x,q_y,q_z,v_x,v_y,v_z,bw_x,bw_y,bw_z,ba_x,ba_y,ba_z\n")
        for t, p, q in zip(est.t_ns, est.p, est.q_xyzw):
            vals = [*p, q[3], q[0], q[1], q[2], 1.0, 0.0, 0.0, 0.001, 0.002, 0.003, 0.01, 0.02, 0.03]
            f.write(str(int(t)) + "," + ",".join(repr(float(v)) for v in vals) + "\n")
    pts = rng.normal(size=(30, 3)).astype(np.float32)
    if ply == "ascii":
        head = (
            f"ply\nformat ascii 1.0\nelement vertex {len(pts)}\nproperty float x\nproperty float y\n"
            "property float z\nproperty uchar red\nend_header\n"
        )
        (d / "map.ply").write_text(head + "".join(f"{a} {b} {c} 255\n" for a, b, c in pts))
    elif ply == "binary":
        head = (
            f"ply\nformat binary_little_endian 1.0\nelement vertex {len(pts)}\nproperty float x\n"
            "property float y\nproperty float z\nend_header\n"
        )
        (d / "map.ply").write_bytes(head.encode() + pts.astype("<f4").tobytes())
    return d, ref
