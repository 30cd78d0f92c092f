"""``tagvio demo``: simulate the default scenario, run the estimator on it, evaluate, report.

The demo needs nothing but the installed package: the simulator writes an EuRoC folder into
``OUT/data`` (IMU, ground truth, tag map and either the simulator's tag detections, exact
projections plus the scenario's pixel noise, or rendered images that the run then detects tags
in), :func:`~tagvio.pipeline.runner.run` writes its outputs into ``OUT/run``, and
``OUT/report.html`` shows trajectory, errors and timing. Detections are the default because they
make the demo take seconds on any machine; ``render=True`` exercises the whole chain (rendering and
AprilTag detection) and takes longer.
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tagvio.errors import DatasetError, TagvioError
from tagvio.pipeline.config import RunConfig
from tagvio.pipeline.progress import ProgressInfo
from tagvio.pipeline.runner import RunResult, run

__all__ = ["DEMO_MARKER", "DemoResult", "run_demo"]

DEMO_MARKER = ".tagvio-demo"  # marks a folder the demo made, so that a second demo may replace it


@dataclass(frozen=True)
class DemoResult:
    """Where the demo wrote what, how the detections were made, and the run's outcome."""

    out_dir: Path
    data_dir: Path
    run_dir: Path
    report: Path | None
    report_error: str | None
    detections: str  # "simulator (pixel noise 0.3 px)" or "AprilTag detector on rendered images"
    simulate_s: float
    run: RunResult


def _prepare_folder(out: Path) -> None:
    if out.exists() and not out.is_dir():
        raise DatasetError(f"{out}: exists and is not a folder; choose another --out")
    if out.exists() and any(out.iterdir()) and not (out / DEMO_MARKER).exists():
        raise DatasetError(f"{out}: exists and is not a folder made by tagvio demo; choose another --out "
                           "(the demo replaces only its own earlier output)")
    for sub in ("data", "run"):
        if (out / sub).exists() and (out / DEMO_MARKER).exists():
            shutil.rmtree(out / sub)
    (out / "report.html").unlink(missing_ok=True)
    out.mkdir(parents=True, exist_ok=True)
    (out / DEMO_MARKER).write_text("written by tagvio demo; the next demo into this folder replaces it\n")


def run_demo(out_dir: str | Path, *, duration_s: float | None = None, seed: int = 0, render: bool = False,
             scenario: str = "default", config: RunConfig | None = None,
             progress: Callable[[ProgressInfo], None] | None = None, mode: str = "tags") -> DemoResult:
    """Simulate ``scenario`` (``duration_s`` seconds, None: its full length), run, evaluate, report.

    ``mode`` ``tags+vo``/``vo`` needs images: they are rendered (``render`` is implied)."""
    render = render or mode != "tags"
    from tagvio.sim.scenario import load_scenario
    from tagvio.sim.writer import simulate

    out = Path(out_dir)
    _prepare_folder(out)
    sc = load_scenario(scenario)
    data = out / "data"
    t0 = time.perf_counter()
    simulate(sc, data, fmt="euroc", seed=seed, duration_s=duration_s, render=render, detections=not render)
    sim_s = time.perf_counter() - t0
    detections = ("AprilTag detector on rendered images" if render
                  else f"simulator (true projections + {sc.detections.pixel_sigma:g} px noise)")
    cfg = config if config is not None else _demo_config(data, None if render else sc.detections.pixel_sigma)
    if mode != cfg.mode:
        cfg = cfg.with_overrides(mode=mode)
    result = run(data, out / "run", cfg, progress=progress)
    report, error = _write_report(out, result)
    return DemoResult(out, data, out / "run", report, error, detections, sim_s, result)


def _demo_config(data: Path, pixel_sigma_px: float | None = None) -> RunConfig:
    """Default settings, with three choices a simulation allows:

    - no trajectory alignment when the simulated tag map frame is the simulated world (``T_w_m``
      = identity in ``sim_truth.yaml``): the estimate is then directly comparable with the truth,
      and an SE(3) fit of positions only would add its own rotation error;
    - the corner noise ``pixel_sigma_px`` of the simulator's detections, where known;
    - the newest state's covariance at every frame, for the NEES against the truth.
    """
    import numpy as np
    import yaml

    try:
        truth = yaml.safe_load((data / "sim_truth.yaml").read_text())
        identity = np.allclose(np.asarray(truth["T_w_m"], dtype=np.float64), np.eye(4), atol=1e-12)
    except (OSError, KeyError, TypeError, ValueError, yaml.YAMLError):
        identity = False
    d: dict[str, Any] = {"evaluation": {"align": "none" if identity else "se3"},
                         "output": {"covariance": True}}
    if pixel_sigma_px is not None and pixel_sigma_px > 0:
        d["estimator"] = {"pixel_sigma_px": float(pixel_sigma_px)}
    return RunConfig.from_dict(d, source="tagvio demo")


def _write_report(out: Path, result: RunResult) -> tuple[Path | None, str | None]:
    """report.html of the run against the simulated ground truth (None and why, if it fails)."""
    try:
        from tagvio.evaluation.evaluate import EvaluationConfig
        from tagvio.evaluation.report import write_report
        from tagvio.evaluation.run_folder import read_run_folder
        from tagvio.io.trajectory import read_trajectory

        gt_file = result.summary.get("ground_truth")
        reference = read_trajectory(gt_file, fmt="euroc") if gt_file else None
        align = str(result.summary["config"]["evaluation"]["align"])
        path, _ = write_report([read_run_folder(result.out_dir)], out / "report.html", [reference],
                               EvaluationConfig(align=align), title="tagvio demo")
    except (TagvioError, ImportError) as exc:
        return None, str(exc)
    return path, None
