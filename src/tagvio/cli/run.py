"""``tagvio run``: the estimator on an EuRoC folder or a bag, outputs written as it goes."""

from __future__ import annotations

import argparse
import signal
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from tagvio.pipeline.child import StartedChild
from tagvio.pipeline.config import RUN_MODES, RunConfig, load_run_config, parse_topics, wants_matching_process
from tagvio.pipeline.outputs import OUTPUT_FILES
from tagvio.pipeline.progress import ProgressBar
from tagvio.pipeline.stop import StopRequest, exit_code_for_signal, handle_stop_signals

EPILOG = """\
examples:
  tagvio run ~/data/V1_01_easy --out runs/v101
  tagvio run data/tags --tag-map tags.yaml --cameras cam0,cam1 --estimate-extrinsics --out runs/calib
  tagvio run rec.bag --calibration camchain.yaml --imu-calibration imu.yaml \\
      --topics imu=/imu0 cam0=/cam0/image_raw --out runs/bag
  tagvio run data --config run.yaml --full-batch --out runs/batch
  tagvio run ~/data/V1_01_easy --mode tags+vo --out runs/vo
  tagvio run data --config run.yaml --set estimator.batch_size=16 --set frontend.quad_decimate=2 \
      --out runs/b16

The run writes trajectory.tum, trajectory_online.tum, states.csv, calibration.yaml,
tags_estimated.yaml, timing.csv and summary.json into --out (see docs/cli.md, docs/config.md);
--mode tags+vo or vo (visual odometry, docs/vo.md) also map.ply.
Without --config an EuRoC folder runs on its sensor.yaml calibration with default settings.
"""


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "run",
        help="run the estimator on an EuRoC folder or a ROS bag",
        description="Run the moving horizon estimator (IMU + AprilTags) on a recording and write the\n"
                    "trajectory, calibration, tag poses, timing and a summary into --out.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("path", type=Path, help="EuRoC/ASL dataset folder (with mav0/) or a ROS 1/2 bag")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder (created)")
    p.add_argument("--config", type=Path, metavar="FILE", help="run configuration (YAML, docs/config.md)")
    p.add_argument("--tag-map", type=Path, metavar="FILE",
                   help="tag map tags.yaml (default: tags.yaml in the dataset folder, if any)")
    p.add_argument("--mode", metavar="MODE", help=f"measurements used; accepted: {', '.join(RUN_MODES)}")
    p.add_argument("--cameras", metavar="LIST", help="comma-separated cameras to use, e.g. cam0,cam1 "
                                                     "(default: every calibrated camera)")
    p.add_argument("--batch-size", type=int, metavar="N", help="states in the window (2..50, default 8)")
    p.add_argument("--estimate-extrinsics", action="store_true",
                   help="estimate T_b_c of every camera used (default: as the config says, else fixed)")
    p.add_argument("--full-batch", action="store_true", help="solve all states at once instead of the MHE")
    p.add_argument("--calibration", type=Path, metavar="CAMCHAIN",
                   help="Kalibr camchain.yaml replacing the dataset's camera calibration")
    p.add_argument("--imu-calibration", type=Path, metavar="IMU_YAML",
                   help="Kalibr imu.yaml replacing the dataset's IMU noise model")
    p.add_argument("--topics", nargs="+", metavar="KEY=TOPIC",
                   help="bag topics: imu=/imu0 cam0=/cam0/image_raw cam0.tags=/cam0/tags ground_truth=/gt "
                        "odometry=/odom")
    p.add_argument("--set", dest="settings", action="append", default=[], metavar="KEY=VALUE",
                   help="set any run configuration key by its dotted name, the value read as YAML, e.g. "
                        "--set estimator.batch_size=16 --set frontend.visual.klt.levels=4 (repeatable; "
                        "applied after --config and the options above; docs/config.md)")
    p.add_argument("--quiet", action="store_true", help="no progress bar and no printed summary")
    p.set_defaults(func=main)


def build_config(args: argparse.Namespace) -> RunConfig:
    """The run configuration from ``--config``, the command-line options, then ``--set`` items."""
    cfg = load_run_config(args.config) if args.config is not None else RunConfig()
    cameras = [c.strip() for c in args.cameras.split(",") if c.strip()] if args.cameras else None
    return cfg.with_overrides(
        mode=args.mode,
        cameras=cameras,
        batch_size=args.batch_size,
        estimate_extrinsics=args.estimate_extrinsics or None,
        full_batch=True if args.full_batch else None,
        tag_map=args.tag_map,
        calibration=args.calibration,
        imu_calibration=args.imu_calibration,
        topics=parse_topics(args.topics) if args.topics else None,
    ).with_settings(getattr(args, "settings", None) or [])


def _fmt_ate(ate: Any) -> str:
    if not isinstance(ate, Mapping):
        return "n/a"
    if "error" in ate:
        return f"not computed ({ate['error']})"
    return (f"{ate['translation_m']['rmse']:.4f} m RMSE, {ate['rotation_deg']['rmse']:.3f} deg "
            f"({ate['matched']} poses, alignment {ate['align']})")


_HOW = {"file": "recorded", "images": "detected in images"}
_BUSY = 0.9  # a side busy this fraction of the wall time bounds the run's speed


def _fmt_cpu(cpu: Any, wall_s: float) -> str | None:
    """The CPU line: each process' CPU time and, where one was busy nearly all the run, which."""
    if not isinstance(cpu, Mapping) or cpu.get("run") is None or wall_s <= 0:
        return None
    run, child = float(cpu["run"]), cpu.get("matching_process")
    if child is None:
        return f"CPU: {run:.1f} s in {wall_s:.1f} s wall time"
    child = float(child)
    line = f"CPU: estimator process {run:.1f} s, matching process {child:.1f} s in {wall_s:.1f} s wall time"
    if child >= _BUSY * wall_s and child >= run:
        line += ("; the matching process (images, tag detection, features) bounds the speed: "
                 "recorded tag detections, or frontend.quad_decimate 2 (small tags lost), lighten it")
    elif run >= _BUSY * wall_s:
        line += "; the estimator bounds the speed"
    return line


def format_summary(summary: Mapping[str, Any]) -> list[str]:
    """The lines printed after a run (also used by ``tagvio demo``)."""
    s = summary
    rtf = s.get("real_time_factor")
    speed = f"{rtf:.1f}x real time" if rtf else "real-time factor n/a"
    data_s = float(s["data_duration_s"])
    run_s = float(s.get("run_duration_s", data_s))
    span = f"{data_s:.2f} s of data"
    if abs(run_s - data_s) > 0.01 * data_s:  # IMU recorded after the last image
        span = f"{run_s:.2f} s of data up to the last frame, {data_s:.2f} s read"
    lines = [
        f"{s['frames']} frames, {s['states']} states in {s['wall_time_s']:.2f} s wall time "
        f"({span}, {speed})",
        "tag detections: " + ", ".join(f"{c} {_HOW.get(v, v)}" for c, v in s["tag_detections"].items())
        + f"; IMU: {'yes' if s['imu'] else 'no'}",
    ]
    cpu = _fmt_cpu(s.get("cpu_s"), float(s["wall_time_s"]))
    if cpu:
        lines.append(cpu)
    status = s.get("frame_status") or {}
    if status:
        lines.append("frames by estimator status: " + ", ".join(f"{k} {v}" for k, v in status.items()))
    batch = s.get("batch")
    if isinstance(batch, Mapping) and "iterations" in batch:
        verdict = "converged" if batch.get("converged", True) else "not converged"
        stop = batch.get("stop_reason")
        if stop and stop != "converged":
            from tagvio.estimator.batch import STOP_REASONS

            verdict += f" ({STOP_REASONS.get(str(stop), stop)})"
        cost = f"{float(batch['initial_error']):.6g} -> {float(batch['final_error']):.6g}"
        lines.append(f"full batch: {batch['iterations']} iterations, cost {cost}, {verdict}")
        if batch.get("stage1_iterations") is not None:
            rejected = (s.get("estimator_counts") or {}).get("batch_detections_rejected", 0)
            rms1 = batch.get("stage1_reprojection_rms_px")
            rms1_txt = f"{float(rms1):.3f} px" if isinstance(rms1, (int, float)) else "n/a"
            lines.append(f"full batch first (robust) stage: {batch['stage1_iterations']} iterations, corner "
                         f"RMS {rms1_txt}; {rejected} detections beyond estimator.batch_outlier_px left out")
    if s.get("reprojection_rms_px") is not None:
        lines.append(f"tag corner reprojection RMS: {s['reprojection_rms_px']:.3f} px")
    if s.get("ate") is not None:
        lines.append(f"ATE (smoothed): {_fmt_ate(s['ate'])}")
        lines.append(f"ATE (online):   {_fmt_ate(s.get('ate_online'))}")
        note = ((s["ate"].get("alignment") or {}).get("note") if isinstance(s["ate"], dict) else None)
        if note:
            lines.append(f"ATE alignment: {note}")
    skips = {k: v for k, v in (s.get("skips") or {}).items() if v}
    if skips:
        lines.append("skipped/ignored: " + ", ".join(f"{k} {v}" for k, v in sorted(skips.items())))
    for note in (s.get("notes") or [])[:5]:
        lines.append(f"note: {note}")
    return lines


# exit codes of ``tagvio run`` (docs/failure-modes.md); 1 (an error) and 2 (a usage error) are
# tagvio's and argparse's, 128 + N a stop by signal N (130 SIGINT, 143 SIGTERM)
EXIT_COMPLETE = 0
EXIT_NO_STATE = 3
EXIT_NOT_CONVERGED = 4


def exit_code(summary: Mapping[str, Any], stop: StopRequest) -> int:
    """The exit code of a run that returned (one stopped by an error raises instead)."""
    status = summary.get("status")
    if status == "interrupted":
        return exit_code_for_signal(stop.signum if stop.signum is not None else signal.SIGINT)
    if status == "failed":
        return EXIT_NO_STATE
    if status == "not_converged":
        return EXIT_NOT_CONVERGED
    return EXIT_COMPLETE


def main(args: argparse.Namespace) -> int:
    config = build_config(args)
    stop = StopRequest()
    with handle_stop_signals(stop):
        # the matching process imports while this one imports the estimator and opens the input
        child = StartedChild() if wants_matching_process(config) else None
        try:
            from tagvio.pipeline.runner import run  # here: gtsam, OpenCV (start-up of the other commands)

            with ProgressBar(sys.stderr, enabled=False if args.quiet else None) as bar:
                result = run(args.path, args.out, config, progress=bar, matching_child=child, stop=stop)
        except KeyboardInterrupt:
            # stopped at once (a second signal, or Ctrl-C before the handlers): what was written stays
            code = exit_code_for_signal(stop.signum or signal.SIGINT)
            print(f"tagvio run: interrupted; outputs written so far are kept in {args.out} "
                  f"(exit code {code})", file=sys.stderr)
            return code
        finally:
            if child is not None:
                child.close()  # (nothing when the run took it)
    summary = result.summary
    if not args.quiet:
        for line in format_summary(summary):
            print(line)
        files = [*OUTPUT_FILES, *(["map.ply"] if (Path(args.out) / "map.ply").is_file() else [])]
        print(f"outputs in {args.out}/: {', '.join(files)}")
    code = exit_code(summary, stop)
    if code != EXIT_COMPLETE:  # also with --quiet: why the run did not complete, on stderr
        print(f"tagvio run: {summary.get('status')}: {summary.get('reason')} (exit code {code})",
              file=sys.stderr)
    return code
