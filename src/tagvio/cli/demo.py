"""``tagvio demo``: simulate the default scenario, run the estimator, print ATE and speed, report."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from tagvio.cli.run import format_summary
from tagvio.pipeline.progress import ProgressBar


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "demo",
        help="simulate a scene, run the estimator on it and write a report (no data needed)",
        description="Simulate the default scenario (a hand-held sweep in front of a tag wall, IMU at 200 Hz, "
                    "camera at 20 Hz), run the moving horizon estimator on it, print the ATE against the "
                    "simulated truth and the real-time factor, and write OUT/report.html.",
        epilog="The simulated dataset goes to OUT/data, the run's outputs to OUT/run. By default the run "
               "uses the simulator's tag detections (true projections plus pixel noise), which takes "
               "seconds; --render renders the camera images and detects the tags in them instead.",
    )
    p.add_argument("--out", type=Path, default=Path("tagvio-demo"), metavar="DIR",
                   help="output folder (default: ./tagvio-demo; a previous demo there is replaced)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="seconds of the scenario to simulate (default: all of it, 30 s)")
    p.add_argument("--seed", type=int, default=0, metavar="N", help="simulator noise seed (default 0)")
    p.add_argument("--render", action="store_true",
                   help="render images and detect tags in them (slower) instead of using the "
                        "simulator's detections")
    p.add_argument("--mode", default="tags", choices=("tags", "tags+vo", "vo"),
                   help="tags (default, fast), tags+vo or vo (visual odometry: renders the images)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    if args.duration is not None and not args.duration > 0:
        print("tagvio demo: error: --duration must be positive", file=sys.stderr)
        return 2
    from tagvio.pipeline.demo import run_demo  # here: gtsam, OpenCV (start-up of the other commands)

    span = "the whole" if args.duration is None else f"{args.duration:g} s of the"
    print(f"tagvio demo: simulating {span} default scenario (seed {args.seed}) "
          f"into {args.out}/data ...")
    with ProgressBar(sys.stderr, enabled=False if args.quiet else None) as bar:
        res = run_demo(args.out, duration_s=args.duration, seed=args.seed, render=args.render, progress=bar,
                       mode=args.mode)
    s = res.run.summary
    print(f"tag detections: {res.detections}")
    for line in format_summary(s):
        print(line)
    nees = s.get("nees_online")
    if isinstance(nees, dict) and "mean_pose_6dof" in nees:
        lo, hi = nees["bounds95_mean_6dof"]
        verdict = "consistent" if lo <= nees["mean_pose_6dof"] <= hi else "outside the 95 % bounds"
        print(f"NEES (online pose, 6 DoF): mean {nees['mean_pose_6dof']:.2f}, 95 % bounds of a consistent "
              f"estimator [{lo:.2f}, {hi:.2f}]: {verdict}")
    ate = s.get("ate")
    rtf = s.get("real_time_factor")
    if isinstance(ate, dict) and "translation_m" in ate and rtf:
        print(f"==> ATE {ate['translation_m']['rmse'] * 100:.2f} cm RMSE, "
              f"real-time factor {s['real_time_factor']:.1f}x")
    if res.report is not None:
        print(f"report: {res.report}")
    else:
        print(f"report: not written ({res.report_error})")
    print(f"run outputs: {res.run_dir}/")
    return 0
