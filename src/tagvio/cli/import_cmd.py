"""``tagvio import tagslam CONFIG_DIR --out DIR``: a TagSLAM configuration as tagvio's files.

Writes ``DIR/camchain.yaml`` (Kalibr), ``DIR/tags.yaml`` and ``DIR/run.yaml`` (a run configuration
naming both, the tag topics and the settings TagSLAM's files imply), then prints what maps to what
and what is not supported. ``tagvio run BAG --config DIR/run.yaml --out RUN`` runs it. With
``--bag``, topics are matched with the bag's and the cameras' synchronization is measured on its
stamps. Exit code 1 where nothing useful can be run (every camera static, say).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from tagvio.errors import ConfigError

__all__ = ["register", "run_tagslam"]


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "import",
        help="turn another tool's configuration into tagvio's files",
        description="Turn another tool's configuration into tagvio's calibration, tag map and run "
        "configuration (docs/tagslam.md).",
    )
    sub = p.add_subparsers(dest="tool", metavar="TOOL")
    t = sub.add_parser(
        "tagslam",
        help="a TagSLAM configuration folder",
        description="Read TagSLAM's tagslam.yaml, cameras.yaml and camera_poses.yaml from CONFIG_DIR, write "
        "camchain.yaml (Kalibr), tags.yaml and run.yaml into --out, so that `tagvio run BAG "
        "--config OUT/run.yaml --out RUN` runs the recording (docs/tagslam.md).",
    )
    t.add_argument(
        "config_dir", metavar="CONFIG_DIR", help="folder with tagslam.yaml, cameras.yaml, camera_poses.yaml"
    )
    t.add_argument(
        "--out", required=True, metavar="DIR", help="folder to write camchain.yaml, tags.yaml, run.yaml"
    )
    t.add_argument(
        "--bag",
        metavar="BAG",
        help="the recording (bag of tag detections): topics are matched with its topics and the "
        "cameras' synchronization is measured on its stamps (recommended)",
    )
    t.add_argument(
        "--no-odometry",
        action="store_true",
        help="leave the rig body's odom_topic out of run.yaml (run on the tags alone)",
    )
    t.add_argument("--force", action="store_true", help="overwrite existing files in --out")
    t.set_defaults(func=run_tagslam)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def run_tagslam(args: argparse.Namespace) -> int:
    from tagvio.interop import import_tagslam, read_bag_info, read_tagslam, write_import

    files = read_tagslam(args.config_dir)
    out = Path(args.out)
    existing = [n for n in ("camchain.yaml", "tags.yaml", "run.yaml") if (out / n).exists()]
    if existing and not args.force:
        raise ConfigError(f"{out}: {', '.join(existing)} already exist; choose another --out or pass --force")
    bag = None
    if args.bag:
        from tagvio.interop.tagslam_bag import match_topic

        topics = read_bag_info(args.bag, stamp_topics=[]).names
        wanted = [match_topic(c.tagtopic, topics) or c.tagtopic for c in files.cameras]
        bag = read_bag_info(args.bag, stamp_topics=wanted)
    result = import_tagslam(files, bag, odometry=not args.no_odometry)
    paths = write_import(result, out, args.config_dir)
    print(f"tagvio import tagslam: wrote {', '.join(str(p) for p in paths)}")
    if result.swap is not None:
        print(f"  static cameras on {result.rig_body!r}: the trajectory is that of the moving body "
              f"{result.swap.world_body!r}; compare it with {result.reference_topic}")
    else:
        print(f"  rig body {result.rig_body!r}: compare the trajectory with {result.reference_topic}")
    for line in result.mapped:
        print(f"  - {line}")
    if result.unsupported:
        print("not supported:")
        for line in result.unsupported:
            print(f"  - {line}")
    if result.ignored:
        print("ignored (TagSLAM solver settings without a counterpart):")
        for line in result.ignored:
            print(f"  - {line}")
    if not args.bag:
        print("hint: give --bag BAG to match the topics with the bag's and to measure the cameras' sync")
    print(f"next: tagvio run BAG --config {out / 'run.yaml'} --out RUN")
    print(f"then: tagvio evaluate RUN/trajectory.tum TAGSLAM_OUTPUT.bag --ref-topic {result.reference_topic}")
    return 0
