"""The statistics of ``summary.json`` (ATE, NEES, stage timings), from the files the run writes.

A run keeps no per-frame history in memory: its poses are in ``trajectory.tum`` and
``trajectory_online.tum``, the online pose covariances (``output.covariance``) in
``covariance_online.csv``, its stage times in ``timing.csv``, each flushed per line. The final
summary reads them back once; the periodic ``running`` summaries (every
``output.static_every_frames`` frames) hold what :class:`RunningStats` keeps in O(1): the count,
mean and max of each stage's time (median and 95th percentile ``null`` until the run ends).

Timing statistics come from ``timing.csv``, at its resolution (1 us). A stage the estimator did
not run in a frame is 0 in ``timing.csv``; where a stage ran in only some frames (e.g.
``marginalize``), its statistics are over the frames of non-zero time, as many as it ran.
"""

from __future__ import annotations

import csv
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from tagvio.errors import TagvioError
from tagvio.io.trajectory import Trajectory, read_trajectory
from tagvio.pipeline.outputs import TIMING_COLUMNS

__all__ = ["RunningStats", "compute_ate", "compute_nees", "file_ate", "file_nees", "file_timing",
           "read_covariances", "stats_of"]

# summary.json's timing_ms key -> timing.csv column (the estimator's "total" is "estimator").
TIMING_KEYS: dict[str, str] = {"frontend": "frontend_ms", "total": "total_ms"} | {
    ("estimator" if key == "total" else key): col for col, key in TIMING_COLUMNS if key is not None
}


def stats_of(values: Sequence[float] | NDArray[np.float64]) -> dict[str, float] | None:
    """Median, 95th percentile, mean, max and count of ``values`` (None if empty)."""
    a = np.asarray(values, dtype=np.float64)
    if a.size == 0:
        return None
    return {"median": float(np.median(a)), "p95": float(np.percentile(a, 95)), "mean": float(a.mean()),
            "max": float(a.max()), "n": int(a.size)}


class RunningStats:
    """Count, sum and max of a stream of values, in O(1) memory."""

    __slots__ = ("max", "n", "total")

    def __init__(self) -> None:
        self.n = 0
        self.total = 0.0
        self.max = -np.inf

    def add(self, value: float) -> None:
        self.n += 1
        self.total += value
        self.max = max(self.max, value)

    def to_dict(self) -> dict[str, float | None] | None:
        """The keys of :func:`stats_of`, with median and p95 ``None`` (they need every value)."""
        if self.n == 0:
            return None
        return {"median": None, "p95": None, "mean": self.total / self.n, "max": float(self.max), "n": self.n}


def file_timing(path: Path, running: Mapping[str, RunningStats]) -> dict[str, Any]:
    """``timing_ms`` from ``timing.csv``: for each stage of ``running`` (keyed as in summary.json),
    the statistics of its column; a stage without a column keeps its running statistics."""
    cols: dict[str, list[float]] = {key: [] for key in running if key in TIMING_KEYS}
    with open(path, newline="", encoding="utf-8") as f:
        reader = csv.reader(f)
        header = [h.lstrip("#") for h in next(reader, [])]
        index = {key: header.index(TIMING_KEYS[key]) for key in cols if TIMING_KEYS[key] in header}
        for row in reader:
            for key, k in index.items():
                cols[key].append(float(row[k]))
    out: dict[str, Any] = {}
    for key, acc in running.items():
        if key not in index:
            out[key] = acc.to_dict()
            continue
        a = np.asarray(cols[key], dtype=np.float64)
        if acc.n < a.size:  # ran in some frames only: the others are 0 in timing.csv
            a = a[a != 0.0]
        out[key] = stats_of(a)
    return out


def _reference(ground_truth: Any) -> Trajectory:
    return Trajectory(np.asarray(ground_truth.t_ns, dtype=np.int64), np.asarray(ground_truth.p_w_b),
                      np.asarray(ground_truth.q_w_b_xyzw))


def _ate(est: Trajectory, ground_truth: Any, align: str, max_diff_ns: int) -> dict[str, Any]:
    from tagvio.evaluation.alignment import align as align_poses
    from tagvio.evaluation.association import associate
    from tagvio.evaluation.metrics import ate

    try:
        assoc = associate(est, _reference(ground_truth), max_diff_ns=max_diff_ns)
        alignment = align_poses(assoc.T_est, assoc.T_ref, method=align)
        res = ate(alignment.apply(assoc.T_est), assoc.T_ref, assoc.t_est_ns)
    except TagvioError as exc:
        return {"error": str(exc)}
    return {**res.to_dict(), "align": align, "matched": len(assoc), "alignment": alignment.to_dict()}


def _nees(est: Trajectory, ground_truth: Any, align: str, max_diff_ns: int) -> dict[str, Any]:
    from tagvio.evaluation.alignment import align as align_poses
    from tagvio.evaluation.association import associate
    from tagvio.evaluation.metrics import nees

    try:
        assoc = associate(est, _reference(ground_truth), max_diff_ns=max_diff_ns)
        alignment = align_poses(assoc.T_est, assoc.T_ref, method=align)
        assert assoc.cov_est is not None
        res = nees(alignment.apply(assoc.T_est), assoc.T_ref, assoc.cov_est, assoc.t_est_ns)
    except TagvioError as exc:
        return {"error": str(exc)}
    return {**res.to_dict(), "align": align}


def compute_ate(t_ns: Sequence[int], T_w_b: Sequence[Any], ground_truth: Any, align: str,
                max_diff_ns: int) -> dict[str, Any] | None:
    """ATE of stamped poses against a :class:`~tagvio.io.records.GroundTruth` (None if absent)."""
    if ground_truth is None or len(ground_truth) == 0:
        return None
    if len(t_ns) < 2:
        return {"error": f"only {len(t_ns)} estimated pose(s); the ATE needs at least two"}
    try:
        est = Trajectory.from_matrices(np.asarray(t_ns, dtype=np.int64), np.asarray(T_w_b, dtype=np.float64))
    except TagvioError as exc:
        return {"error": str(exc)}
    return _ate(est, ground_truth, align, max_diff_ns)


def compute_nees(stamped: Sequence[tuple[int, Any, Any]], ground_truth: Any, align: str,
                 max_diff_ns: int) -> dict[str, Any] | None:
    """NEES of stamped poses with covariances ``(t_ns, T_w_b, P (6, 6))`` against ground truth.

    The poses are aligned first (``align``); a rigid alignment leaves the right-perturbation
    covariances as they are. None without ground truth."""
    if ground_truth is None or len(ground_truth) == 0:
        return None
    if len(stamped) < 2:
        return {"error": f"only {len(stamped)} pose(s) with a covariance; the NEES needs at least two"}
    try:
        t = np.asarray([s[0] for s in stamped], dtype=np.int64)
        est = Trajectory.from_matrices(t, np.asarray([s[1] for s in stamped], dtype=np.float64))
        est = Trajectory(est.t_ns, est.p, est.q_xyzw, np.asarray([s[2] for s in stamped], dtype=np.float64))
    except TagvioError as exc:
        return {"error": str(exc)}
    return _nees(est, ground_truth, align, max_diff_ns)


def file_ate(path: Path, n: int, ground_truth: Any, align: str, max_diff_ns: int) -> dict[str, Any] | None:
    """ATE of the ``n`` poses of a trajectory file the run wrote (as :func:`compute_ate`)."""
    if ground_truth is None or len(ground_truth) == 0:
        return None
    if n < 2:
        return {"error": f"only {n} estimated pose(s); the ATE needs at least two"}
    try:
        est = read_trajectory(path, "tum")
    except TagvioError as exc:
        return {"error": str(exc)}
    return _ate(est, ground_truth, align, max_diff_ns)


def read_covariances(path: Path) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """``covariance_online.csv``: stamps (N,) and pose covariances (N, 6, 6)."""
    t: list[int] = []
    P: list[list[float]] = []
    with open(path, newline="", encoding="utf-8") as f:
        for row in csv.reader(f):
            if not row or row[0].startswith("#"):
                continue
            t.append(int(row[0]))
            P.append([float(v) for v in row[1:37]])
    return np.asarray(t, dtype=np.int64), np.asarray(P, dtype=np.float64).reshape(-1, 6, 6)


def file_nees(trajectory: Path, covariances: Path, n: int, ground_truth: Any, align: str,
              max_diff_ns: int) -> dict[str, Any] | None:
    """NEES of the ``n`` online poses with a covariance: the covariances file joined on the stamps
    of the trajectory file (as :func:`compute_nees`)."""
    if ground_truth is None or len(ground_truth) == 0:
        return None
    if n < 2:
        return {"error": f"only {n} pose(s) with a covariance; the NEES needs at least two"}
    try:
        traj = read_trajectory(trajectory, "tum")
        t, P = read_covariances(covariances)
        k = np.searchsorted(traj.t_ns, t)
        if np.any(k >= len(traj)) or np.any(traj.t_ns[np.minimum(k, len(traj) - 1)] != t):
            return {"error": f"{covariances}: a stamp without a pose in {trajectory.name}; the run's "
                             "output folder was changed while it ran"}
        est = Trajectory(t, traj.p[k], traj.q_xyzw[k], P)
    except (TagvioError, OSError, ValueError) as exc:
        return {"error": f"{covariances}: cannot read ({exc})"}
    return _nees(est, ground_truth, align, max_diff_ns)

