"""``tagvio report RUN_DIR [RUN_DIR ...]``: a self-contained report.html for run folders."""

from __future__ import annotations

import argparse
import os
import sys
import warnings
from pathlib import Path
from typing import Any

from tagvio.cli.evaluate import add_on_disorder, read_reference
from tagvio.errors import EvaluationError
from tagvio.evaluation.alignment import ALIGN_METHODS
from tagvio.evaluation.evaluate import EvaluationConfig
from tagvio.evaluation.run_folder import find_reference, read_run_folder
from tagvio.io.trajectory import TRAJECTORY_FORMATS, Trajectory


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "report",
        help="write a self-contained report.html for one or several run folders",
        description=(
            "Read the --out folders of tagvio runs and write one HTML file with the metrics and plots "
            "embedded; several folders are compared. The ground truth is the file named in each "
            "run's summary.json, or --reference."
        ),
    )
    p.add_argument("runs", nargs="+", metavar="RUN_DIR", help="run output folder(s)")
    p.add_argument(
        "--out",
        default=None,
        help="output file (default: RUN_DIR/report.html for one run, else ./report.html)",
    )
    p.add_argument("--reference", default=None, metavar="GT", help="ground truth for every run")
    p.add_argument("--reference-format", choices=TRAJECTORY_FORMATS, default=None)
    add_on_disorder(p)
    p.add_argument("--align", choices=ALIGN_METHODS, default="se3", help="alignment (default: se3)")
    p.add_argument("--delta", type=float, default=1.0, help="RPE delta (default 1.0)")
    p.add_argument("--delta-unit", choices=("m", "f", "s"), default="m")
    p.add_argument("--title", default=None, help="report title")
    p.add_argument("--dpi", type=int, default=90, help="resolution of the embedded plots (default 90)")
    p.set_defaults(func=run)


def _check_out(out: Path) -> None:
    """Refuse an output path that cannot take the report before any work is done."""
    if out.is_dir():
        raise EvaluationError(f"--out {out}: is a folder; name the report file, e.g. "
                              f"--out {out / 'report.html'}")
    parent = out.parent
    if parent.exists() and not parent.is_dir():
        raise EvaluationError(f"--out {out}: {parent} is a file, not a folder; choose another --out")
    if parent.is_dir() and not os.access(parent, os.W_OK):
        raise EvaluationError(f"--out {out}: cannot write into {parent}; choose another --out")


def run(args: argparse.Namespace) -> int:
    # a warning (numpy, matplotlib) on a run with few or no poses becomes a note on stderr, never a
    # raw warning with a source line
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            return _report(args)
        finally:
            _print_notes(caught)


def _print_notes(caught: list[warnings.WarningMessage]) -> None:
    seen: set[str] = set()
    for w in caught:
        text = f"{w.category.__name__}: {w.message}"
        if text not in seen:
            seen.add(text)
            print(f"tagvio report: note: {text}", file=sys.stderr)


def _report(args: argparse.Namespace) -> int:
    if args.out:
        _check_out(Path(args.out))
    runs = [read_run_folder(r) for r in args.runs]
    shared: Trajectory | None = None
    if args.reference:
        shared = read_reference(args.reference, args.reference_format, args.on_disorder)
    refs: list[Trajectory | None] = []
    for r in runs:
        if shared is not None:
            refs.append(shared)
            continue
        path = find_reference(r.path, r.summary)
        if path is None:
            refs.append(None)
        elif not path.is_file():
            raise EvaluationError(
                f"{r.path / 'summary.json'}: the ground truth {path} does not exist; pass --reference"
            )
        else:
            refs.append(read_reference(path, args.reference_format, args.on_disorder))
    out = (
        Path(args.out)
        if args.out
        else (runs[0].path / "report.html" if len(runs) == 1 else Path("report.html"))
    )
    _check_out(out)
    cfg = EvaluationConfig(align=args.align, rpe_delta=args.delta, rpe_unit=args.delta_unit)
    title = args.title or ("tagvio report: " + ", ".join(r.name for r in runs))
    from tagvio.evaluation.report import write_report  # here: matplotlib (start-up of the other commands)

    try:
        path, evals = write_report(runs, out, refs, cfg, title, dpi=args.dpi)
    except OSError as exc:
        raise EvaluationError(f"--out {out}: cannot write the report ({exc.strerror or exc}); "
                              "choose another --out") from exc
    for e in evals:
        ev = e.smoothed
        line = f"{e.run.name}: "
        line += (
            f"ATE RMSE {ev.ate.trans.rmse:.4f} m ({ev.alignment.method}, {len(ev.association)} poses)"
            if ev is not None
            else "; ".join(e.problems) or "no metrics"
        )
        print(line)
    print(f"report written to {path}")
    return 0
