"""``tagvio evaluate EST REF``: ATE, RPE and relative errors of a trajectory against a reference."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from tagvio.errors import EvaluationError
from tagvio.evaluation.alignment import ALIGN_METHODS
from tagvio.evaluation.evaluate import Evaluation, EvaluationConfig, evaluate_trajectories
from tagvio.io.trajectory import TRAJECTORY_FORMATS, TimeOrder, Trajectory, read_trajectory_with_order


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "evaluate",
        help="compare an estimated trajectory with a reference (ATE, RPE, relative errors)",
        description=(
            "Associate EST with REF by time (evo's rule), align, and print ATE, RPE and rpg-style "
            "relative errors per sub-trajectory length. EST and REF are trajectory files or bags (as "
            "evo_ape tum/euroc/kitti/bag read them). Metrics agree with evo 1.38; docs/metrics.md "
            "'Coming from evo' maps evo_ape's and evo_rpe's options to these (the defaults differ: "
            "--align se3, RPE --delta 1 m)."
        ),
    )
    p.add_argument("est", help="estimated trajectory: TUM, EuRoC CSV or KITTI file, or a bag (--est-topic)")
    p.add_argument("ref", help="reference trajectory (ground truth): a file or a bag (--ref-topic)")
    p.add_argument(
        "--est-topic",
        default=None,
        metavar="TOPIC",
        help="EST is a bag: its pose topic (PoseStamped, PoseWithCovarianceStamped, TransformStamped, "
        "Odometry) or a tf frame pair as evo names it, TOPIC:PARENT.CHILD (e.g. /tf:map.base_link); "
        "default: the bag's only pose topic",
    )
    p.add_argument(
        "--ref-topic", default=None, metavar="TOPIC", help="REF is a bag: its pose topic (as --est-topic)"
    )
    add_on_disorder(p)
    p.add_argument("--align", choices=ALIGN_METHODS, default="se3", help="alignment (default: se3)")
    p.add_argument("--n-align", type=int, default=None, metavar="K", help="align on the first K poses only")
    p.add_argument(
        "--segments",
        default=None,
        metavar="L1,L2,...",
        help="sub-trajectory lengths in m (default: 10,20,30,40,50 %% of the path length)",
    )
    p.add_argument("--delta", type=float, default=1.0, help="RPE delta (default 1.0)")
    p.add_argument(
        "--delta-unit",
        choices=("m", "f", "s"),
        default="m",
        help="RPE delta unit: m (metres), f (frames) or s (seconds); default m",
    )
    p.add_argument("--all-pairs", action="store_true", help="RPE over all pairs (evo's --all_pairs)")
    p.add_argument(
        "--delta-tol",
        type=float,
        default=0.1,
        help="relative tolerance of --all-pairs deltas (evo's --delta_tol)",
    )
    p.add_argument(
        "--pairs-from-reference",
        action="store_true",
        help="pick RPE pairs on REF (evo's --pairs_from_reference)",
    )
    p.add_argument("--max-diff-ms", type=float, default=10.0, help="association tolerance (default 10 ms)")
    p.add_argument("--offset-ms", type=float, default=0.0, help="time offset added to EST (default 0)")
    p.add_argument("--interpolate", action="store_true", help="interpolate REF at the EST times")
    p.add_argument(
        "--format",
        choices=TRAJECTORY_FORMATS,
        default=None,
        help="format of both files (default: detected per file)",
    )
    p.add_argument("--est-format", choices=TRAJECTORY_FORMATS, default=None, help="format of EST only")
    p.add_argument("--ref-format", choices=TRAJECTORY_FORMATS, default=None, help="format of REF only")
    p.add_argument("--plot", default=None, metavar="DIR", help="write plots (PNG) into DIR")
    p.add_argument("--plot-format", choices=("png", "svg", "pdf"), default="png")
    p.add_argument("--dpi", type=int, default=120, help="resolution of PNG plots (default 120)")
    p.add_argument("--json", default=None, metavar="FILE", help="write the results as JSON")
    p.set_defaults(func=run)


def _segments(text: str | None) -> tuple[float, ...] | None:
    if text is None:
        return None
    try:
        vals = tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise EvaluationError(
            f"--segments: expected comma-separated lengths in metres, got {text!r}"
        ) from None
    if not vals or any(not v > 0 for v in vals):
        raise EvaluationError(f"--segments: lengths must be positive numbers, got {text!r}")
    return vals


def format_table(ev: Evaluation, est_name: str = "estimate") -> str:
    """The printed summary of an evaluation."""
    a = ev.association
    lines = [
        f"{est_name}: {len(a)} of {a.n_est} poses matched with {a.n_ref} reference poses"
        f"{' (reference interpolated)' if a.interpolated else ''}; {ev.duration_s:.2f} s, "
        f"reference path {ev.path_length_m:.3f} m",
        f"alignment: {ev.alignment.method}"
        + (f" on the first {ev.alignment.n_used} poses" if ev.config.n_align else "")
        + (f", scale {ev.alignment.s:.6f}" if ev.alignment.method == "sim3" else "")
        + (f"; {ev.alignment.note}" if ev.alignment.note else ""),
        "",
        f"{'metric':<34}{'rmse':>11}{'mean':>11}{'median':>11}{'std':>11}{'min':>11}{'max':>11}",
    ]

    def row(name: str, s: Any) -> str:
        return (
            f"{name:<34}{s.rmse:>11.5f}{s.mean:>11.5f}{s.median:>11.5f}{s.std:>11.5f}"
            f"{s.min:>11.5f}{s.max:>11.5f}"
        )

    lines.append(row("ATE translation [m]", ev.ate.trans))
    lines.append(row("ATE rotation [deg]", ev.ate.rot))
    if ev.rpe is not None:
        d = f"{ev.rpe.delta:g} {ev.rpe.unit}"
        lines.append(row(f"RPE translation [m] (d={d})", ev.rpe.trans))
        lines.append(row(f"RPE rotation [deg] (d={d})", ev.rpe.rot))
    if ev.segments:
        lines += [
            "",
            "relative error per sub-trajectory length (rpg_trajectory_evaluation):",
            f"{'length [m]':>10}{'pairs':>8}{'trans mean [m]':>16}{'trans mean [%]':>16}"
            f"{'rot mean [deg]':>16}{'rot [deg/m]':>13}",
        ]
        for s in ev.segments:
            lines.append(
                f"{s.length_m:>10.2f}{s.trans.n:>8d}{s.trans.mean:>16.5f}{s.trans_pct.mean:>16.4f}"
                f"{s.rot.mean:>16.4f}{s.rot_per_m.mean:>13.5f}"
            )
    if ev.nees is not None:
        n = ev.nees
        lines += [
            "",
            f"NEES mean: pose {n.mean:.3f} (expected 6, 95% [{n.bounds_6[0]:.2f}, {n.bounds_6[1]:.2f}]), "
            f"rotation {n.mean_rot:.3f}, position {n.mean_pos:.3f} "
            f"(expected 3, 95% [{n.bounds_3[0]:.2f}, {n.bounds_3[1]:.2f}])",
        ]
    for k, why in ev.skipped.items():
        lines.append(f"{k}: not computed: {why}" if k != "nees_note" else f"note: {why}")
    return "\n".join(lines)


def write_plots(
    ev: Evaluation, ref_p: Any, out_dir: Path, fmt: str = "png", label: str = "estimate", dpi: int = 120
) -> list[Path]:
    """The standard plots of one evaluation into ``out_dir``; returns the files written."""
    from tagvio.evaluation import plots

    a = ev.association
    est_p = ev.T_est_aligned[:, :3, 3]
    figs = {
        "trajectory_xy": plots.plot_trajectories([(label, est_p)], ref_p, views=("xy",), title="Top view"),
        "trajectory_side": plots.plot_trajectories(
            [(label, est_p)], ref_p, views=("xz", "yz"), title="Side view"
        ),
        "trajectory_3d": plots.plot_trajectories_3d([(label, est_p)], ref_p),
        "errors_over_time": plots.plot_errors_over_time(
            [(label, a.t_s, ev.ate.trans_err_m, ev.ate.rot_err_deg)]
        ),
        "axis_errors": plots.plot_axis_errors(ev.axis),
    }
    if ev.segments:
        figs["segments_boxplot"] = plots.plot_segment_boxplots(
            [(label, ev.segments)], metrics=("trans_m", "trans_pct", "rot_deg")
        )
    if ev.nees is not None:
        figs["nees"] = plots.plot_nees(ev.nees)
    return [plots.save_figure(fig, out_dir / f"{name}.{fmt}", dpi=dpi) for name, fig in figs.items()]


def add_on_disorder(p: argparse.ArgumentParser) -> None:
    """The --on-disorder option (evaluate, and report/view for their --reference)."""
    p.add_argument(
        "--on-disorder",
        choices=("keep", "sort", "drop", "error"),
        default="keep",
        help="poses whose timestamp repeats or goes back: keep them in file order as evo does (default, "
        "with a warning), sort by time (the first of equal times kept), drop those not later than all "
        "before them, or error",
    )


def warn_order(order: TimeOrder, command: str = "") -> None:
    """Print what a trajectory's times held (nothing when they increase strictly)."""
    if not order.clean:
        kind = "warning" if order.action == "kept" else "note"
        print(f"{command + ': ' if command else ''}{kind}: {order.describe()}", file=sys.stderr)


def read_reference(path: str | Path, fmt: str | None, on_disorder: str, command: str = "") -> Trajectory:
    """A --reference file of tagvio report/view, read with --on-disorder, its disorder printed."""
    traj, order = read_trajectory_with_order(path, fmt, on_disorder=on_disorder,
                                             format_option="--reference-format")
    warn_order(order, command)
    return traj


def load_input(path: str, fmt: str | None, topic: str | None, on_disorder: str,
               which: str) -> tuple[Trajectory, TimeOrder, str | None]:
    """One trajectory of the command line (``which``: "est" or "ref"): a file, or a bag's pose topic.
    Returns it, what its times held, and the topic read (None for a file)."""
    from tagvio.io.bag_poses import is_bag, read_bag_trajectory

    if is_bag(path):
        if fmt is not None:
            raise EvaluationError(f"{path} is a bag: --{which}-format/--format are for trajectory files; "
                                  f"choose its pose topic with --{which}-topic")
        traj, order = read_bag_trajectory(path, topic, on_disorder=on_disorder, option=f"--{which}-topic")
        return traj, order, order.source[len(str(Path(path))) + 1:]
    if topic is not None:
        raise EvaluationError(f"--{which}-topic {topic}: {path} is not a bag (a .bag file, a ROS 2 bag "
                              "folder or a .db3/.mcap file); leave the option out for a trajectory file")
    traj, order = read_trajectory_with_order(path, fmt, on_disorder=on_disorder)
    return traj, order, None


def _order_dict(o: TimeOrder) -> dict[str, Any]:
    return {"poses_read": o.n_read, "poses_kept": o.n_kept, "repeated": o.n_repeated,
            "backwards": o.n_backwards, "action": o.action}


def run(args: argparse.Namespace) -> int:
    est_fmt = args.est_format or args.format
    ref_fmt = args.ref_format or args.format
    est, est_order, est_topic = load_input(args.est, est_fmt, args.est_topic, args.on_disorder, "est")
    ref, ref_order, ref_topic = load_input(args.ref, ref_fmt, args.ref_topic, args.on_disorder, "ref")
    for order in (est_order, ref_order):
        warn_order(order)
    est_name = Path(args.est).name + (f":{est_topic}" if est_topic else "")
    if args.n_align is not None and args.n_align < 1:
        raise EvaluationError(f"--n-align must be >= 1, got {args.n_align}")
    cfg = EvaluationConfig(
        align=args.align,
        n_align=args.n_align,
        max_diff_ms=float(args.max_diff_ms),
        offset_ns=round(args.offset_ms * 1e6),
        interpolate=args.interpolate,
        rpe_delta=args.delta,
        rpe_unit=args.delta_unit,
        rpe_all_pairs=args.all_pairs,
        rpe_rel_tol=args.delta_tol,
        rpe_pairs_from_reference=args.pairs_from_reference,
        segments_m=_segments(args.segments),
    )
    ev = evaluate_trajectories(est, ref, cfg)
    print(format_table(ev, est_name))
    if args.json:
        out = {
            "estimate": str(args.est),
            "reference": str(args.ref),
            "estimate_topic": est_topic,
            "reference_topic": ref_topic,
            "time_order": {"estimate": _order_dict(est_order), "reference": _order_dict(ref_order)},
            **ev.to_dict(),
        }
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n", encoding="utf-8")
        print(f"results written to {args.json}")
    if args.plot:
        files = write_plots(ev, ref.p, Path(args.plot), args.plot_format, Path(args.est).stem, args.dpi)
        print(f"{len(files)} plots written to {args.plot}")
    return 0
