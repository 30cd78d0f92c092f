"""``summary.json``: what a run did, how fast, with which result, and (with ground truth) how well.

Keys (all present in every summary; ``null`` where not applicable):

- ``status``: ``running`` (written during the run), ``complete``, ``interrupted`` (SIGINT,
  SIGTERM: the outputs hold everything up to the last state), ``failed`` (an error stopped the
  run: ``error`` holds it; or the run estimated no state: ``error`` is ``null``) or
  ``not_converged`` (a full batch that did not converge; its states are written).
- ``reason``: why the status is not ``complete`` (one line: the error, the signal, why no state
  was estimated, why the batch did not converge; :mod:`tagvio.pipeline.outcome`); ``null`` for
  ``complete`` and ``running``.
- ``tagvio_version``, ``input``, ``output``, ``ground_truth`` (the input's ground-truth file, for
  ``tagvio report``), ``config_file``, ``config`` (the full configuration
  echo, re-readable with ``tagvio run --config``), ``mode``, ``full_batch``, ``cameras``,
  ``tag_detections`` (per camera: ``file`` or ``images``), ``tag_families``, ``tag_map``, ``imu``,
  ``imu_samples`` (IMU samples given to the estimator).
- ``frames`` (frames given to the estimator), ``frames_with_state``, ``states`` (states written
  to ``trajectory.tum``), ``online_states``, ``frame_status`` (frames per estimator status,
  e.g. ``ok``, ``initializing``, ``skipped``).
- ``data_start_ns``, ``data_end_ns``, ``data_duration_s`` (span of the records read),
  ``run_duration_s`` (the span the estimator used: from the first record to the last frame; IMU
  recorded after the last image, as in EuRoC's excerpts with the whole IMU, is read but not
  run), ``wall_time_s`` (the run loop: reading, frontend, estimator, writing; not opening the
  input nor the final evaluation), ``real_time_factor`` (run duration / wall time; > 1 is faster
  than real time).
- ``cpu_s``: CPU time (s) over the same span: ``run`` of this process (the estimator, and the
  frontend where it runs in a thread or in sequence), ``matching_process`` of the matching
  process (``frontend.matching: process``; ``null`` without one). A side whose CPU time is close
  to ``wall_time_s`` bounds the run's speed: with the matching process there, tag detection,
  image decoding and feature tracking (recorded detections take the largest part off;
  ``frontend.quad_decimate: 2`` less, and loses the small tags: on the simulator's ``default``
  3 % fewer detections, ATE +14 %, docs/vo.md); with this process, the estimator.
- ``timing_ms``: per stage (``frontend``, ``estimator``, ``total`` per frame, and the estimator's
  own stages) median, 95th percentile, mean, max and count, from ``timing.csv``
  (:mod:`tagvio.pipeline.summary_stats`; in a ``running`` summary median and p95 are ``null``);
  ``batch_ms`` for a full batch.
- ``static_parameters``: T_b_c per camera, tag poses T_w_t, T_w_m, gravity_w (see
  :func:`~tagvio.pipeline.outputs.static_to_json`).
- ``skips``: counts by reason: the reader's (``imu_samples_invalid``, ``ground_truth_rows_invalid``),
  the pipeline's (unreadable images, ignored records), the
  estimator's skips (keys starting with one of :data:`SKIP_PREFIXES`) and the tag detector's
  rejections by reason.
- ``estimator_counts``: all of the estimator's counters (corners, tag observations, states, skips).
- ``tag_detector``: where tags are detected in images, the detector's ``frames``, ``kept``
  detections, ``full_frames`` (images searched in full; the others around the previous tags) and
  ``roi_edge_dropped``; ``null`` otherwise.
- ``reprojection_rms_px``: RMS tag corner reprojection error (px) of the final estimates.
- ``batch``: for a full batch, LM ``iterations``, ``initial_error`` and ``final_error`` (cost),
  ``converged`` and ``stop_reason`` (:data:`~tagvio.estimator.batch.STOP_REASONS`; not converged:
  status ``not_converged``), the MHE time it started from; all of its second (maximum likelihood)
  stage, ``stage1_*`` those of its first (robust) stage. The detections the second stage left out
  are ``estimator_counts.batch_detections_rejected``.
- ``ate`` / ``ate_online``: ATE of ``trajectory.tum`` / ``trajectory_online.tum`` against the
  input's ground truth (association by evo's rule within ``evaluation.max_diff_ms``, alignment
  ``evaluation.align``), translation (m) and rotation (deg) statistics; ``{"error": ...}`` when it
  cannot be computed; ``null`` without ground truth.
- ``nees_online``: with ``output.covariance``, the NEES of the online states (pose, rotation and
  position parts; mean and 95 % bounds of a consistent estimator) against ground truth, from
  ``trajectory_online.tum`` and ``covariance_online.csv``.

The run keeps no per-frame history in memory: the statistics are read back from the files the run
wrote when the run ends (:mod:`tagvio.pipeline.summary_stats`).
- ``notes``: anything the user should know (e.g. unreadable images, the first few listed).
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tagvio import __version__
from tagvio.errors import TagvioError
from tagvio.estimator.types import FrameMeasurements, State, StaticParameters, StepResult
from tagvio.pipeline.families import unseen_map_note
from tagvio.pipeline.frames import FrameAssembler
from tagvio.pipeline.measure import FrameFrontend
from tagvio.pipeline.outcome import final_status
from tagvio.pipeline.outputs import COVARIANCE_FILE, RunOutputs, static_to_json
from tagvio.pipeline.setup import RunSetup
from tagvio.pipeline.summary_stats import (
    RunningStats,
    compute_ate,
    compute_nees,
    file_ate,
    file_nees,
    file_timing,
)

__all__ = ["SKIP_PREFIXES", "SummaryBuilder", "compute_ate", "compute_nees"]

# Estimator counters that are skips (the others, e.g. corners, states, count what was used).
SKIP_PREFIXES = ("skipped", "frames_waiting", "frames_without", "reinitializ", "divergen", "optimizer_fail",
                 "init_", "rejected", "dropped", "prestart_frames_beyond", "prestart_frames_unsolved")


def _ground_truth_file(setup: RunSetup) -> str | None:
    """The ground-truth file of an EuRoC input (for ``tagvio report``), or None."""
    folder = getattr(setup.source, "ground_truth_source", None)
    mav0 = getattr(setup.source, "mav0", None)
    if isinstance(folder, str) and isinstance(mav0, Path) and (mav0 / folder / "data.csv").is_file():
        return str((mav0 / folder / "data.csv").resolve())
    return None


@dataclass(frozen=True)
class RunClock:
    """The run loop's clocks, started at creation: wall time and this process' CPU time (s)."""

    wall0: float = field(default_factory=time.perf_counter)
    cpu0: float = field(default_factory=time.process_time)

    def wall_s(self) -> float:
        return time.perf_counter() - self.wall0

    def cpu_s(self) -> float:
        return time.process_time() - self.cpu0


class SummaryBuilder:
    """Collects what a run did and writes ``summary.json`` (periodically and at the end)."""

    def __init__(self, setup: RunSetup, out_dir: Path) -> None:
        self.setup = setup
        self.out_dir = out_dir
        self.frames = 0
        self.imu_samples = 0  # IMU samples given to the estimator
        self.frames_with_state = 0
        self.frame_status: dict[str, int] = {}
        # per stage (summary.json's timing_ms keys): O(1) running statistics; the final ones come
        # from timing.csv. Poses are counted; they are in trajectory*.tum (summary_stats.py).
        self.timing: dict[str, RunningStats] = {"frontend": RunningStats(), "total": RunningStats()}
        self.n_online = 0
        self.n_online_cov = 0
        self.n_smoothed = 0
        self._last_online_t: int | None = None
        self._last_smoothed_t: int | None = None
        self.static: StaticParameters | None = None
        self.estimator_counts: dict[str, int] = {}
        self.notes: list[str] = []
        self.batch_ms: float | None = None
        self.batch_info: dict[str, Any] | None = None
        self.reprojection_rms_px: float | None = None
        self.last_status: str | None = None
        self.vo: dict[str, Any] | None = None  # map and visual frontend counts (VO modes)

    # --- collecting -----------------------------------------------------------------------------

    def step(self, fm: FrameMeasurements, result: StepResult, frontend_ms: float) -> None:
        self.frames += 1
        self.last_status = result.status
        key = result.status.split(":", 1)[0].strip() or "unknown"
        self.frame_status[key] = self.frame_status.get(key, 0) + 1
        if result.state is not None:
            self.frames_with_state += 1
        self.timing["frontend"].add(frontend_ms)
        for stage, ms in result.timing_ms.items():
            key = "estimator" if stage == "total" else stage
            self.timing.setdefault(key, RunningStats()).add(float(ms))
        est_total = float(result.timing_ms.get("total", sum(result.timing_ms.values())))
        self.timing["total"].add(frontend_ms + est_total)

    def frontend_only(self, fm: FrameMeasurements, frontend_ms: float) -> None:
        self.frames += 1
        self.timing["frontend"].add(frontend_ms)
        self.timing["total"].add(frontend_ms)

    def add_online(self, state: State, cov: Any = None) -> None:
        """Count the newest state at a frame (written to trajectory_online.tum) and whether it has
        a pose covariance (written to covariance_online.csv)."""
        if self._last_online_t is None or state.t_ns > self._last_online_t:
            self._last_online_t = int(state.t_ns)
            self.n_online += 1
            self.n_online_cov += cov is not None

    def add_smoothed(self, states: Iterable[State]) -> None:
        """Count the smoothed states (written to trajectory.tum)."""
        for s in states:
            if self._last_smoothed_t is None or s.t_ns > self._last_smoothed_t:
                self._last_smoothed_t = int(s.t_ns)
                self.n_smoothed += 1

    def finish_window(self, states: list[State], out: RunOutputs) -> None:
        self.add_smoothed(out.add_states(states))

    # --- writing --------------------------------------------------------------------------------

    def _write_static(self, out: RunOutputs) -> None:
        if self.static is None:
            return
        sizes = {t.key: t.size for t in self.setup.tag_map.tags} if self.setup.tag_map is not None else {}
        per_id = self.setup.estimator.tag_sizes_m  # estimated tags with a size of their own
        sizes.update({k: per_id[k[1]] for k in self.static.tags if k not in sizes and k[1] in per_id})
        common = {t.size for t in self.setup.tag_map.tags} if self.setup.tag_map is not None else set()
        default = self.setup.estimator.tag_size_m
        if default is None and len(common) == 1:
            default = next(iter(common))
        try:
            out.write_static(self.static, sizes, default)
        except TagvioError as exc:  # e.g. a non-rigid estimate: the run goes on, the note says why
            note = f"could not write calibration.yaml/tags_estimated.yaml: {exc}"
            if note not in self.notes:
                self.notes.append(note)

    def write_progress(self, out: RunOutputs, assembler: FrameAssembler, frontend: FrameFrontend,
                       clock: RunClock) -> None:
        """Rewrite the static parameter files and a ``running`` summary (no ATE yet)."""
        self._write_static(out)
        out.write_summary(self.build(out, assembler, frontend, clock, "running", None, with_ate=False))

    def finalize(self, out: RunOutputs, assembler: FrameAssembler, frontend: FrameFrontend, clock: RunClock,
                 status: str, error: str | None = None, reason: str | None = None) -> dict[str, Any]:
        """Write the final static parameter files and summary; return the summary. ``complete``
        (the input read to the end) becomes ``failed`` when no state was estimated, or
        ``not_converged`` for a full batch that did not converge, with the ``reason``
        (:func:`~tagvio.pipeline.outcome.final_status`)."""
        self._write_static(out)
        summary = self.build(out, assembler, frontend, clock, status, error, with_ate=True)
        if status == "complete":
            status, reason = final_status(summary, self.last_status)
        summary["status"] = status
        summary["reason"] = reason if reason is not None else error
        out.write_summary(summary)
        return summary

    def _timing(self, out: RunOutputs, final: bool) -> dict[str, Any]:
        """``timing_ms``: from timing.csv at the end; the running statistics during the run."""
        if final:
            try:
                return file_timing(out.out_dir / "timing.csv", self.timing)
            except (OSError, ValueError, IndexError) as exc:
                note = f"timing.csv unreadable ({exc}): timing_ms holds means and maxima only"
                if note not in self.notes:
                    self.notes.append(note)
        return {k: v.to_dict() for k, v in self.timing.items()}

    def build(self, out: RunOutputs, assembler: FrameAssembler, frontend: FrameFrontend, clock: RunClock,
              status: str, error: str | None, with_ate: bool) -> dict[str, Any]:
        s = self.setup
        wall_s, cpu_s = clock.wall_s(), clock.cpu_s()
        cfg = s.config
        t0, t1 = assembler.first_t_ns, assembler.last_t_ns
        duration = (t1 - t0) * 1e-9 if t0 is not None and t1 is not None else 0.0
        tf = assembler.last_frame_t_ns
        run_s = duration
        if t0 is not None and t1 is not None and tf is not None:
            run_s = (min(tf, t1) - t0) * 1e-9
        skips: dict[str, int] = {}
        source_skips = getattr(s.source, "skips", None) or {}  # dropped by the reader (invalid IMU, ...)
        for src in (assembler.counts, frontend.counts, out.skipped, source_skips):
            for k, v in src.items():
                skips[k] = skips.get(k, 0) + int(v)
        for k, v in self.estimator_counts.items():
            if k.startswith(SKIP_PREFIXES):
                skips[k] = skips.get(k, 0) + int(v)
        det_counts = frontend.detector_counts()
        for k, v in det_counts.items():
            if k.startswith("rejected_"):
                skips[f"detector_{k}"] = int(v)
        keys = ("frames", "kept", "full_frames", "coarse_frames", "roi_edge_dropped")
        tag_detector = {k: int(det_counts[k]) for k in keys if k in det_counts} or None
        timing = self._timing(out, with_ate)
        ate = ate_online = nees_online = None
        if with_ate:
            try:
                gt = s.source.ground_truth()
            except TagvioError as exc:
                gt = None
                self.notes.append(f"ground truth unreadable: {exc}")
            max_diff = round(cfg.evaluation.max_diff_ms * 1e6)
            d, align = out.out_dir, cfg.evaluation.align
            ate = file_ate(d / "trajectory.tum", self.n_smoothed, gt, align, max_diff)
            ate_online = file_ate(d / "trajectory_online.tum", self.n_online, gt, align, max_diff)
            if cfg.output.covariance:
                nees_online = file_nees(d / "trajectory_online.tum", d / COVARIANCE_FILE, self.n_online_cov,
                                        gt, align, max_diff)
        notes = list(s.notes) + [str(w) for w in getattr(s.source, "warnings", None) or []]
        notes += list(self.notes) + [f"unreadable image: {e}" for e in frontend.errors]
        if (unseen := unseen_map_note(s.tag_map, det_counts, s.recorded_families)) is not None:
            notes.append(unseen)
        pending = self.static.extrinsics_uninitialized if self.static is not None else ()
        if pending:
            notes.append(f"estimator.extrinsics_unknown: the pose of {', '.join(pending)} was never "
                         "found (no frame in which a camera of known pose and it saw tags of known or "
                         "estimated pose that agreed): its detections went unused and calibration.yaml "
                         "holds its input T_b_c, not an estimate")
        if self.frames and not self.frames_with_state and not cfg.full_batch:
            notes.append(f"the estimator produced no state in {self.frames} frames; its last status: "
                         f"{self.last_status}")
        return {
            "status": status,
            "reason": error,
            "error": error,
            "tagvio_version": __version__,
            "input": str(s.path.resolve()),
            "output": str(self.out_dir.resolve()),
            "config_file": cfg.origin,
            "mode": cfg.mode,
            "full_batch": cfg.full_batch,
            "cameras": list(s.cameras),
            "tag_detections": dict(s.detections),
            "tag_families": list(s.families),
            "tag_map": s.tag_map_origin,
            "ground_truth": _ground_truth_file(s),
            "imu": s.use_imu,
            "imu_samples": self.imu_samples,
            "frames": self.frames,
            "frames_with_state": self.frames_with_state,
            "states": out.n_states,
            "online_states": out.n_online,
            "frame_status": dict(self.frame_status),
            "data_start_ns": t0,
            "data_end_ns": t1,
            "data_duration_s": duration,
            "run_duration_s": run_s,
            "wall_time_s": wall_s,
            "real_time_factor": run_s / wall_s if wall_s > 0 and run_s > 0 else None,
            "cpu_s": {"run": cpu_s, "matching_process": frontend.process_cpu_s()},
            "timing_ms": timing,
            "batch_ms": self.batch_ms,
            "batch": self.batch_info,
            "static_parameters": (static_to_json(self.static, tuple(set(s.estimator.estimate_extrinsics)
                                                                | set(s.estimator.extrinsics_unknown)))
                                  if self.static is not None else None),
            "skips": skips,
            "estimator_counts": dict(self.estimator_counts),
            "tag_detector": tag_detector,
            "map": (self.vo or {}).get("map"),
            "visual_frontend": (self.vo or {}).get("visual_frontend"),
            "reprojection_rms_px": self.reprojection_rms_px,
            "ate": ate,
            "ate_online": ate_online,
            "nees_online": nees_online,
            "notes": notes,
            "config": s.effective_config().to_dict(),
        }
