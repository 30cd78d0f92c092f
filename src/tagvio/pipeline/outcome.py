"""How a run ended, decided from what it counted: ``summary.json``'s ``status`` and ``reason``.

A run that read its input to the end is ``complete`` only if it estimated something:

- **no state** (``status: "failed"``, ``error: null``): the estimator produced no state at all.
  The reason says why, from the counts (:func:`no_state_reason`): no camera frame read, every
  frame's images unreadable, or the estimator's last status (waiting for IMU data, no tag of the
  map seen, ...), with the skip counts behind it. ``tagvio run`` exits 3.
- **full batch not converged** (``status: "not_converged"``): Levenberg-Marquardt made no
  iteration (its result is the moving horizon estimate it started from), reached
  ``batch_max_iterations`` or met a non-finite cost (:func:`batch_reason`). The states are
  written; ``tagvio run`` exits 4.

Interrupted runs (``interrupted``) and runs stopped by an error (``failed`` with ``error``) are
decided by the run loop. docs/failure-modes.md lists every status and exit code.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

__all__ = ["batch_reason", "final_status", "no_state_reason"]

_MAX_COUNTS = 4  # skip counts named in a reason


def _top_counts(skips: Mapping[str, Any]) -> str:
    items = sorted(((k, int(v)) for k, v in skips.items() if v), key=lambda kv: (-kv[1], kv[0]))
    return ", ".join(f"{k} {v}" for k, v in items[:_MAX_COUNTS])


def no_state_reason(summary: Mapping[str, Any], last_status: str | None) -> str:
    """Why a run estimated no state, from its summary's counts and the estimator's last status
    (one line, for ``summary.json``'s ``reason`` and the printed error)."""
    frames = int(summary.get("frames") or 0)
    skips: Mapping[str, Any] = summary.get("skips") or {}
    cameras = ", ".join(summary.get("cameras") or []) or "none"
    if frames == 0:
        span = float(summary.get("data_duration_s") or 0.0)
        what = (f"the input holds no camera frame for {cameras} "
                f"({span:.2f} s of other records read)" if span > 0
                else f"the input holds no record for cameras {cameras}")
        why = f"{what}: check the camera files (data.csv, tag_detections.csv) or --topics"
    else:
        unreadable = int(skips.get("images_unreadable") or 0)
        images = "images" in (summary.get("tag_detections") or {}).values()
        if images and unreadable >= frames:
            why = (f"none of the images of the {frames} frames could be read (images_unreadable "
                   f"{unreadable}; the notes name the first files)")
        elif summary.get("imu") and summary.get("imu_samples") == 0:
            why = (f"no IMU sample reached the estimator in {frames} frames (an empty IMU file, a bag "
                   "without its IMU topic, IMU samples all later than the images): check the IMU "
                   "data or --topics imu=..., or run without it (estimator.use_imu: false)")
        else:
            status = last_status or "unknown"
            why = f"in {frames} frames; the estimator's last status: {status}"
    counts = _top_counts(skips)
    return f"no state estimated: {why}" + (f" (counts: {counts})" if counts else "")


def batch_reason(batch: Mapping[str, Any] | None) -> str | None:
    """Why a full batch's result is not a converged solution, or None when it converged."""
    if not batch or batch.get("converged", True):
        return None
    from tagvio.estimator.batch import STOP_REASONS

    stop = str(batch.get("stop_reason") or "unknown")
    text = STOP_REASONS.get(stop, stop)
    return (f"full batch not converged: {text} (iterations {batch.get('iterations')}, cost "
            f"{_cost(batch.get('initial_error'))} -> {_cost(batch.get('final_error'))})")


def _cost(v: Any) -> str:
    try:
        return f"{float(v):.6g}"
    except (TypeError, ValueError):
        return "n/a"


def final_status(summary: Mapping[str, Any], last_status: str | None) -> tuple[str, str | None]:
    """(status, reason) of a run that read its input to the end: ``complete`` with no reason,
    ``failed`` when it estimated no state, ``not_converged`` when its full batch did not converge."""
    if not int(summary.get("states") or 0) and not int(summary.get("online_states") or 0):
        return "failed", no_state_reason(summary, last_status)
    reason = batch_reason(summary.get("batch"))
    if reason is not None:
        return "not_converged", reason
    return "complete", None
