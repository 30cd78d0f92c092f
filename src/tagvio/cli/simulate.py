"""``tagvio simulate``: write a simulated recording (EuRoC folder or ROS bag) from a scenario."""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any

import yaml

from tagvio.errors import ScenarioError

__all__ = ["register", "run"]


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "simulate",
        help="simulate a recording (IMU, camera images with AprilTags, ground truth)",
        description="Simulate a visual-inertial recording from a scenario and write it as a dataset that "
        "tagvio (and other tools) read like a real one. Built-in scenarios: default, tags-sparse, "
        "no-tags, fast, long, stereo; or a YAML file (copy one with --print-scenario).",
    )
    p.add_argument(
        "--scenario", default="default", help="built-in scenario name or YAML file (default: default)"
    )
    p.add_argument("--out", help="output folder (euroc, rosbag2) or .bag file (rosbag1)")
    p.add_argument("--format", choices=("euroc", "rosbag1", "rosbag2"), default="euroc", dest="fmt")
    p.add_argument("--seed", type=int, default=0, help="random seed of noise and biases (default 0)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="override the duration (s)")
    p.add_argument(
        "--no-render", action="store_true", help="write no images (IMU, ground truth, tag detections)"
    )
    p.add_argument("--no-detections", action="store_true", help="do not write tag_detections.csv")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a scenario key, e.g. --set imu.noise=false --set render.blur_samples=5 "
        "(VALUE is YAML)",
    )
    p.add_argument(
        "--print-scenario",
        action="store_true",
        help="print the scenario's YAML file (to copy and edit) and exit",
    )
    p.add_argument("--list", action="store_true", help="list the built-in scenarios and exit")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(func=run)


def _overrides(items: list[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ScenarioError(f"--set {item!r}: expected KEY=VALUE, e.g. imu.noise=false")
        out[key.strip()] = yaml.safe_load(value)
    return out


def run(args: argparse.Namespace) -> int:
    from tagvio.sim.scenario import load_scenario, scenario_path
    from tagvio.sim.writer import simulate

    if args.list:
        from tagvio.sim.scenario import SCENARIOS

        for name in SCENARIOS:
            sc = load_scenario(name)
            print(f"{name:12s} {sc.duration_s:6.0f} s  {len(sc.cameras)} camera(s)  {sc.description}")
        return 0
    if args.print_scenario:
        sys.stdout.write(scenario_path(args.scenario).read_text())
        return 0
    if not args.out:
        raise ScenarioError("--out is required (the dataset folder or .bag file to write)")
    scenario = load_scenario(args.scenario, overrides=_overrides(args.set))
    tty = sys.stderr.isatty() and not args.quiet
    t0 = time.monotonic()

    def progress(done: int, total: int) -> None:
        if not tty:
            return
        el = time.monotonic() - t0
        eta = el / done * (total - done) if done else 0.0
        sys.stderr.write(f"\r  frame {done}/{total}  {done / max(el, 1e-9):5.1f} frames/s  ETA {eta:5.0f} s ")
        sys.stderr.flush()

    path = simulate(
        scenario,
        args.out,
        fmt=args.fmt,
        seed=args.seed,
        duration_s=args.duration,
        render=not args.no_render,
        detections=not args.no_detections,
        progress=progress,
    )
    if tty:
        sys.stderr.write("\n")
    dur = scenario.duration_s if args.duration is None else args.duration
    print(
        f"tagvio simulate: wrote {scenario.name!r} ({dur:g} s, seed {args.seed}) as {args.fmt} to {path} "
        f"in {time.monotonic() - t0:.1f} s"
    )
    return 0
