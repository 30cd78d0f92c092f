"""``tagvio inspect PATH``: what a dataset folder or bag holds.

Prints the sensors (for bags: every topic with type, count, time span and rate, and which topics tagvio
would read), the time span, and whether calibration, a tag map and ground truth exist.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from tagvio.errors import BagError, TagvioError

__all__ = ["register", "run"]


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "inspect", help="show what a dataset folder or bag holds",
        description="Show the sensors, topics, message counts, time span and rates of an EuRoC/ASL folder "
                    "or a ROS 1/ROS 2 bag, the topics tagvio would read, and whether calibration, a tag "
                    "map and ground truth exist.")
    p.add_argument("path", help="EuRoC folder, .bag file, ROS 2 bag folder, or .db3/.mcap file")
    p.add_argument("--topics", nargs="+", metavar="KEY=TOPIC",
                   help="bag topics, as tagvio run --topics (config key source.topics): "
                        "imu=/imu0 cam0=/cam0/image_raw cam0.tags=/cam0/tags ground_truth=/gt; "
                        "default: automatic")
    # The per-sensor spellings of earlier versions, kept working; --topics is what tagvio run takes.
    p.add_argument("--imu-topic", help=argparse.SUPPRESS)
    for old in ("--image-topic", "--tags-topic"):
        p.add_argument(old, action="append", default=None, metavar="CAM=TOPIC", help=argparse.SUPPRESS)
    p.add_argument("--ground-truth-topic", help=argparse.SUPPRESS)
    p.add_argument("--tf-frames", nargs=2, metavar=("PARENT", "CHILD"),
                   help="bags: show this frame pair of /tf (or of --topics ground_truth=TOPIC) as the "
                        "ground truth (tagvio run reads none from tf: evaluate a run against it with "
                        "tagvio evaluate RUN/trajectory.tum BAG --ref-topic /tf:PARENT.CHILD)")
    p.add_argument("--time-source", choices=("header", "receive"), default="header",
                   help="bag times from header.stamp (default) or the bag's receive time")
    p.add_argument("--quick", action="store_true",
                   help="bags: do not read every message's stamp (no per-topic span, rate or disorder)")
    p.set_defaults(func=run)


def _pairs(values: Sequence[str] | None, option: str) -> dict[str, str] | None:
    if values is None:
        return None
    out: dict[str, str] = {}
    for v in values:
        cam, sep, topic = v.partition("=")
        if not sep or not cam or not topic:
            raise BagError(f"{option} {v!r}: expected CAM=TOPIC, e.g. cam0=/cam0/image_raw")
        out[cam] = topic
    return out


def _requested(args: argparse.Namespace) -> Any:
    """The topics asked for: --topics (tagvio run's syntax), then the older per-sensor options."""
    from tagvio.io.bag import BagTopics
    from tagvio.pipeline.config import parse_topics

    t = parse_topics(args.topics) if args.topics else None
    imu = args.imu_topic or (t.imu if t else None)
    images = _pairs(args.image_topic, "--image-topic") or (dict(t.images) if t and t.images else None)
    tags = _pairs(args.tags_topic, "--tags-topic") or (dict(t.tags) if t and t.tags else None)
    gt = args.ground_truth_topic or (t.ground_truth if t else None)
    if imu is None and images is None and tags is None and gt is None:
        return None
    return BagTopics(imu, images, tags, gt)


def _topics_args(t: Any) -> str:
    """The --topics items of a selection (what tagvio run would be given to read the same)."""
    items = [f"imu={t.imu}"] if t.imu else []
    items += [f"{cam}={topic}" for cam, topic in sorted(t.images.items())]
    items += [f"{cam}.tags={topic}" for cam, topic in sorted(t.tags.items())]
    items += [f"ground_truth={t.ground_truth}"] if t.ground_truth else []
    return " ".join(items) or "KEY=TOPIC ..."


def _span(t0: int, t1: int) -> str:
    return f"{t0 * 1e-9:.3f} .. {t1 * 1e-9:.3f} s ({(t1 - t0) * 1e-9:.3f} s)"


def _rate(n: int, t0: int, t1: int) -> str:
    return f"{(n - 1) / ((t1 - t0) * 1e-9):.1f} Hz" if n > 1 and t1 > t0 else "-"


def _rig_lines(rig: Any, where: str) -> list[str]:
    if rig is None:
        return [f"calibration: none ({where})"]
    lines = [f"calibration: {len(rig.cameras)} camera(s), IMU {'yes' if rig.imu is not None else 'no'}"]
    for c in rig.cameras:
        m = c.camera
        lines.append(f"  {c.name}: {m.width}x{m.height} {m.distortion}, fx {m.fx:.2f} fy {m.fy:.2f} "
                     f"cx {m.cx:.2f} cy {m.cy:.2f}, {c.rate_hz:g} Hz")
    return lines


def _inspect_bag(args: argparse.Namespace, path: Path) -> list[str]:
    from tagvio.io.bag import BagSource, bag_kind, calibration_dir, list_topics
    from tagvio.io.bag_poses import TF_TYPES
    from tagvio.io.bag_scan import scan_stamps
    from tagvio.io.bag_topics import tf_frame_pairs

    kinds = {"rosbag1": "ROS 1 bag", "rosbag2": "ROS 2 bag folder", "db3": "ROS 2 sqlite3 file",
             "mcap": "ROS 2 mcap file"}
    files = [f for f in path.rglob("*") if f.is_file()] if path.is_dir() else [path]
    size = sum(f.stat().st_size for f in files)
    lines = [f"{path}: {kinds[bag_kind(path) or 'rosbag1']}, {size / 1e6:.1f} MB"]
    if args.quick:
        infos = list_topics(path)
        lines.append(f"topics ({len(infos)}):")
        w = max((len(t.name) for t in infos), default=5)
        lines += [f"  {t.name:<{w}}  {t.msgtype:<45} {t.count:>8}" for t in infos]
    else:
        stats = scan_stamps(path, args.time_source)
        lines.append(f"topics ({len(stats)}), times from {args.time_source} stamps:")
        w = max((len(s.name) for s in stats), default=5)
        lines.append(f"  {'topic':<{w}}  {'type':<45} {'count':>8}  {'rate':>9}  span")
        for s in stats:
            note = ""
            if s.n_backwards or s.n_repeats:
                note = f"  [{s.n_backwards} stamps go back, {s.n_repeats} repeat]"
            if not s.from_header and args.time_source == "header":
                note += "  [no header: receive times]"
            lines.append(f"  {s.name:<{w}}  {s.msgtype:<45} {s.count:>8}  {s.rate_hz:>6.1f} Hz  "
                         f"{_span(s.first_ns, s.last_ns)}{note}")
        if stats:
            lines.append(f"time span: {_span(min(s.first_ns for s in stats), max(s.last_ns for s in stats))}")
    requested = _requested(args)
    for topic in sorted({s.name for s in list_topics(path) if s.msgtype in TF_TYPES}):
        pairs = tf_frame_pairs(path, topic)
        lines.append(f"tf frame pairs on {topic}: {', '.join(pairs) or 'none'}")
        if pairs:
            first = pairs[0].replace(" -> ", ".")
            lines.append(f"  (a run is evaluated against one with tagvio evaluate RUN/trajectory.tum "
                         f"{path.name} --ref-topic {topic}:PARENT.CHILD, e.g. {topic}:{first})")
    side = calibration_dir(path)
    try:
        src = BagSource(path, requested, time_source=args.time_source,
                        tf_frames=tuple(args.tf_frames) if args.tf_frames else None)
    except BagError as exc:
        if requested is not None:
            raise
        lines.append(f"selection: not automatic: {exc}")
        return lines
    t = src.topics
    assert t.images is not None and t.tags is not None
    lines.append("tagvio reads:")
    lines.append(f"  imu: {t.imu or 'none'}")
    for cam in src.camera_names:
        lines.append(f"  {cam}: images {t.images.get(cam, 'none')}, tags {t.tags.get(cam, 'none')}")
    lines.append(f"  ground truth: {t.ground_truth or 'none'}")
    if not src.tf_frames:
        lines.append(f"  (choose others with tagvio run --topics {_topics_args(t)}; "
                     "config key source.topics)")
    lines += _rig_lines(src.rig, f"no {side.name}/camchain.yaml; pass a Kalibr camchain.yaml")
    lines.append(f"tag map: {len(src.tag_map)} tags" if src.tag_map is not None
                 else f"tag map: none (no {side.name}/tags.yaml)")
    lines += [f"note: {w}" for w in src.warnings]
    return lines


def _inspect_euroc(path: Path) -> list[str]:
    from tagvio.io.source import open_source

    ds: Any = open_source(path)
    lines = [f"{path}: EuRoC/ASL dataset folder"]
    imu = ds.imu()
    n = len(imu)
    spans = []
    if n:
        t0, t1 = int(imu.t_ns[0]), int(imu.t_ns[-1])
        spans.append((t0, t1))
        lines.append(f"imu0: {n} samples, {_rate(n, t0, t1)}, {_span(t0, t1)}")
    else:
        lines.append("imu0: none")
    for cam in ds.camera_names:
        ts = [int(t) for t in ds.image_times(cam)]
        dets = ds.tag_detections(cam)
        text = f"{cam}: {len(ts)} images"
        if ts:
            spans.append((ts[0], ts[-1]))
            text += f", {_rate(len(ts), ts[0], ts[-1])}, {_span(ts[0], ts[-1])}"
        missing = len(getattr(ds, "missing_images", {}).get(cam, ()))
        if missing:
            text += f" ({missing} listed in data.csv but missing, skipped)"
        if dets:
            spans.append((dets[0].t_ns, dets[-1].t_ns))
            text += (f"; tag detections: {len(dets)} frames, {sum(len(d.detections) for d in dets)} tags, "
                     f"{_span(dets[0].t_ns, dets[-1].t_ns)}")
        else:
            text += "; tag detections: none" if dets is None else "; tag detections: 0 frames"
        lines.append(text)
    gt = ds.ground_truth()
    if gt is not None and len(gt):
        g0, g1 = int(gt.t_ns[0]), int(gt.t_ns[-1])
        spans.append((g0, g1))
        where = getattr(ds, "ground_truth_source", None)
        lines.append(f"ground truth: {len(gt)} states, {_rate(len(gt), g0, g1)}, {_span(g0, g1)}"
                     + (f" ({where}, {getattr(ds, 'ground_truth_kind', '')})" if where else ""))
    else:
        lines.append("ground truth: none")
    if spans:
        lines.append(f"time span: {_span(min(s[0] for s in spans), max(s[1] for s in spans))}")
    lines += _rig_lines(ds.rig, "no sensor.yaml files")
    lines.append(f"tag map: {len(ds.tag_map)} tags" if ds.tag_map is not None
                 else "tag map: none (no tags.yaml)")
    lines += [f"note: {w}" for w in getattr(ds, "warnings", [])]
    return lines


def run(args: argparse.Namespace) -> int:
    from tagvio.io.source import source_kind

    path = Path(args.path)
    if not path.exists():
        raise TagvioError(f"{path}: no such file or folder")
    kind = source_kind(path)
    if kind is None:
        from tagvio.io.source import open_source

        open_source(path)  # raises the DatasetError that says what is accepted
    lines = _inspect_euroc(path) if kind == "euroc" else _inspect_bag(args, path)
    print("\n".join(lines))
    return 0
