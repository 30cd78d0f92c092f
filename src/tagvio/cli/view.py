"""``tagvio view RUN_DIR``: a run in the Rerun viewer (needs the optional extra ``viz``)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from tagvio.cli.evaluate import add_on_disorder, read_reference
from tagvio.evaluation.alignment import ALIGN_METHODS
from tagvio.evaluation.run_folder import read_run_folder
from tagvio.evaluation.viewer import require_rerun, scene_of_run, send_scene
from tagvio.io.trajectory import TRAJECTORY_FORMATS


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "view",
        help="show a run folder in the Rerun viewer (pip install 'tagvio[viz]')",
        description=(
            "Draw a tagvio run folder in 3D with Rerun: the estimated and online trajectories, the "
            "ground truth (aligned as tagvio evaluate does), the map points, the tags, the body pose "
            "and camera frustums over time, the position error and the per-frame stage times. "
            "Opens the viewer, or with --save writes a .rrd file to open later (rerun FILE.rrd)."
        ),
    )
    p.add_argument("run", metavar="RUN_DIR", help="run output folder (tagvio run --out)")
    p.add_argument("--save", default=None, metavar="FILE.rrd",
                   help="write a recording instead of opening the viewer")
    p.add_argument("--reference", default=None, metavar="GT",
                   help="ground truth (default: the one named in summary.json)")
    p.add_argument("--reference-format", choices=TRAJECTORY_FORMATS, default=None)
    add_on_disorder(p)
    p.add_argument("--align", choices=ALIGN_METHODS, default="se3",
                   help="alignment of the ground truth (default: se3)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    rr = require_rerun()
    folder = read_run_folder(args.run)
    ref = (read_reference(args.reference, args.reference_format, args.on_disorder, "tagvio view")
           if args.reference else None)
    scene = scene_of_run(folder, ref, align=args.align)
    for note in scene.notes:
        print(f"tagvio view: note: {note}")
    rec = rr.RecordingStream("tagvio", recording_id=folder.name)
    if args.save:
        out = Path(args.save)
        out.parent.mkdir(parents=True, exist_ok=True)
        rec.save(str(out))
    else:
        rec.spawn()
    send_scene(scene, rec)
    rec.flush()
    if args.save:
        print(f"tagvio view: wrote {args.save} ({len(scene.t_ns)} states); open it with: rerun {args.save}")
    return 0
