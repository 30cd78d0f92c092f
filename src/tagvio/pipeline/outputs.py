"""The files ``tagvio run --out DIR`` writes (CONVENTIONS.md "What tagvio run writes").

Written as the run goes, so that an interrupted run leaves valid files for what it finished:

- ``trajectory.tum``: T_w_b of every state as estimated when it left the window (smoothed);
  one line per state, flushed per line (TUM: ``t[s] x y z qx qy qz qw``).
- ``trajectory_online.tum``: T_w_b of the newest state at each frame, as known at that frame.
- ``states.csv``: EuRoC ground-truth columns for every state (p, q wxyz, v, b_w, b_a), flushed
  per line.
- ``timing.csv``: one row per frame: stage times in ms (see :data:`TIMING_COLUMNS`), the
  estimator's status; flushed per line.
- ``covariance_online.csv`` (with ``output.covariance``): the pose covariance (6, 6) of each
  online state that has one: ``t_ns`` and the 36 entries row by row ([rotation, translation],
  right perturbation), flushed per line; the NEES of ``summary.json`` is computed from it.
- ``calibration.yaml`` (Kalibr camchain with the estimated T_b_c as ``T_cam_imu``),
  ``tags_estimated.yaml`` (tag poses in the tag-map format) and ``summary.json``: rewritten
  whole through a temporary file and a rename, periodically and at the end, so each is always
  either the previous or the new complete version.

Frames: poses are T_w_b (body = IMU frame in the world frame of the run; with a tag map the world
is the tag map frame). Times are integer ns inside, seconds only in the TUM text.
"""

from __future__ import annotations

import csv
import errno
import json
import math
import os
from collections import Counter
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path
from typing import IO, Any

import numpy as np
from numpy.typing import NDArray

from tagvio.errors import DatasetError
from tagvio.estimator.types import State, StaticParameters, TagKey
from tagvio.geometry.lie import matrix_to_quat_wxyz, se3_inv
from tagvio.io.calibration import SensorRig
from tagvio.io.kalibr import write_kalibr_camchain
from tagvio.io.tagmap import TagMap, TagSpec, write_tag_map
from tagvio.io.trajectory import TrajectoryWriter
from tagvio.io.yamlio import write_text_atomic

__all__ = [
    "COVARIANCE_FILE",
    "OUTPUT_FILES",
    "STALE_FILES",
    "STATES_HEADER",
    "TIMING_COLUMNS",
    "OutputWriteError",
    "RunOutputs",
    "estimated_tag_map",
    "static_to_json",
    "write_json_atomic",
    "writing",
]

OUTPUT_FILES = ("trajectory.tum", "trajectory_online.tum", "states.csv", "calibration.yaml",
                "tags_estimated.yaml", "timing.csv", "summary.json")

# Written with output.covariance only: the online states' pose covariances.
COVARIANCE_FILE = "covariance_online.csv"
COVARIANCE_HEADER = ("#t_ns", *(f"P_{i}{j}" for i in range(6) for j in range(6)))

# Files of an earlier run in the same folder that would describe another run: removed at the start.
STALE_FILES = (*OUTPUT_FILES, COVARIANCE_FILE, "map.ply", "report.html")

STATES_HEADER = (
    "#timestamp [ns]", "p_RS_R_x [m]", "p_RS_R_y [m]", "p_RS_R_z [m]",
    "q_RS_w []", "q_RS_x []", "q_RS_y []", "q_RS_z []",
    "v_RS_R_x [m s^-1]", "v_RS_R_y [m s^-1]", "v_RS_R_z [m s^-1]",
    "b_w_RS_S_x [rad s^-1]", "b_w_RS_S_y [rad s^-1]", "b_w_RS_S_z [rad s^-1]",
    "b_a_RS_S_x [m s^-2]", "b_a_RS_S_y [m s^-2]", "b_a_RS_S_z [m s^-2]",
)

# timing.csv columns after ``frame`` and ``t_ns``, and the estimator's timing_ms key each one takes
# (None: filled by the pipeline). ``frontend``: tag detection in images (0 with recorded
# detections); ``estimator``: the estimator's own total; ``total``: frontend + estimator.
# VO runs add, after ``frontend_ms``: ``tags_ms`` (image decoding and tag detection) and
# ``matching_ms`` (the visual frontend: tracking, outlier rejection, keyframes, triangulation).
VO_TIMING_COLUMNS: tuple[tuple[str, str | None], ...] = (
    ("tags_ms", "frontend_tags"),
    ("matching_ms", "frontend_matching"),
)

TIMING_COLUMNS: tuple[tuple[str, str | None], ...] = (
    ("frontend_ms", None),
    ("build_ms", "build"),
    ("optimization_ms", "optimize"),
    ("marginalization_ms", "marginalize"),
    ("estimator_ms", "total"),
    ("total_ms", None),
)


class OutputWriteError(DatasetError):
    """An output file could not be written (a full disk, a read-only file system, a file where
    the folder should be, ...); the message names the file and what to do."""


def _write_error(path: Path, exc: OSError) -> OutputWriteError:
    what = exc.strerror or str(exc)
    full = exc.errno in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)
    hint = ("free space on that file system or choose another --out" if full
            else "choose an --out folder this user can write")
    return OutputWriteError(f"{path}: cannot write ({what}); {hint}")


@contextmanager
def writing(path: Path) -> Iterator[None]:
    """Turn an :class:`OSError` while writing ``path`` into an :class:`OutputWriteError`."""
    try:
        yield
    except OSError as exc:
        raise _write_error(Path(exc.filename) if exc.filename else path, exc) from exc


def write_json_atomic(path: str | Path, data: Mapping[str, Any]) -> None:
    """Write ``data`` as indented JSON through a temporary file and a rename (NaN/inf -> null)."""
    write_text_atomic(path, json.dumps(_finite(data), indent=2, sort_keys=False) + "\n")


def _finite(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {str(k): _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    if isinstance(value, np.ndarray):
        return _finite(value.tolist())
    if isinstance(value, np.generic):
        return _finite(value.item())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Path):
        return str(value)
    return value


def estimated_tag_map(static: StaticParameters, tag_map: TagMap | None, sizes: Mapping[TagKey, float],
                      default_size: float | None = None) -> TagMap:
    """The tags of ``static`` as a tag map: poses T_m_t in the input map's frame when there is one
    (T_m_t = T_w_m^-1 T_w_t), else in the world frame of the run.

    Sizes come from the input tag map, then ``sizes``, then ``default_size``; a tag with none of
    these is left out (its pose is still in ``summary.json``).
    """
    T_m_w = se3_inv(static.T_w_m) if static.T_w_m is not None else np.eye(4)
    specs: list[TagSpec] = []
    for key in sorted(static.tags):
        family, tag_id = key
        known = tag_map.get(family, tag_id) if tag_map is not None else None
        size = known.size if known is not None else sizes.get(key, default_size)
        if size is None:
            continue
        specs.append(TagSpec(family, int(tag_id), float(size), T_m_w @ np.asarray(static.tags[key])))
    return TagMap(tuple(specs))


class RunOutputs:
    """The output folder of one run; use as a context manager (closing flushes everything).

    ``rig`` gives the cameras' intrinsics, rates and time shifts for ``calibration.yaml``;
    ``tag_map`` the input map (its sizes and frame) for ``tags_estimated.yaml``;
    ``invert_trajectory``: T_f_b (4, 4) (``output.invert_trajectory``): the trajectory files then
    hold T_f_w = T_f_b inv(T_w_b) (the world, a moving tagged body, seen from fixed cameras).
    """

    def __init__(self, out_dir: str | Path, rig: SensorRig, tag_map: TagMap | None = None,
                 cameras: Sequence[str] | None = None, vo: bool = False,
                 invert_trajectory: NDArray[np.float64] | None = None) -> None:
        self.out_dir = Path(out_dir)
        self._T_f_b = None if invert_trajectory is None else np.asarray(invert_trajectory, dtype=np.float64)
        self._columns = ((TIMING_COLUMNS[:1] + VO_TIMING_COLUMNS + TIMING_COLUMNS[1:]) if vo
                         else TIMING_COLUMNS)
        if self.out_dir.exists() and not self.out_dir.is_dir():
            raise DatasetError(f"{self.out_dir}: exists and is not a folder; choose another --out")
        self.rig = rig
        self.tag_map = tag_map
        self.cameras = tuple(cameras) if cameras is not None else tuple(c.name for c in rig.cameras)
        self.n_states = 0
        self.n_online = 0
        self.n_frames = 0
        self._last_state_t: int | None = None
        self._last_online_t: int | None = None
        self._cov_f: IO[str] | None = None  # covariance_online.csv, opened with its first row
        self._closed = False
        self.summary_written = False  # whether the last summary.json write succeeded
        self.skipped: Counter[str] = Counter()
        with writing(self.out_dir):
            self._open()

    def _open(self) -> None:
        try:
            self.out_dir.mkdir(parents=True, exist_ok=True)
        except FileExistsError as exc:  # a file on the way: mkdir's message names no part of it
            raise OutputWriteError(f"{self.out_dir}: a part of this path is a file, not a folder; "
                                   "choose another --out") from exc
        except NotADirectoryError as exc:
            raise OutputWriteError(f"{self.out_dir}: a part of this path is a file, not a folder; "
                                   "choose another --out") from exc
        for name in STALE_FILES:  # an earlier run's files must not pass for this run's
            (self.out_dir / name).unlink(missing_ok=True)
        self._smoothed = TrajectoryWriter(self.out_dir / "trajectory.tum", fmt="tum")
        self._online = TrajectoryWriter(self.out_dir / "trajectory_online.tum", fmt="tum")
        self._states_f: IO[str] = open(self.out_dir / "states.csv", "w", newline="", encoding="utf-8")
        self._states = csv.writer(self._states_f, lineterminator="\n")
        self._states.writerow(STATES_HEADER)
        self._states_f.flush()
        self._timing_f: IO[str] = open(self.out_dir / "timing.csv", "w", newline="", encoding="utf-8")
        self._timing = csv.writer(self._timing_f, lineterminator="\n")
        self._timing.writerow(["#frame", "t_ns", *(c for c, _ in self._columns), "status"])
        self._timing_f.flush()

    # --- per frame / per state ------------------------------------------------------------------

    def _usable(self, s: State, last_t: int | None, kind: str) -> bool:
        if last_t is not None and s.t_ns <= last_t:
            self.skipped[f"{kind}_not_after_previous"] += 1
            return False
        parts = (s.T_w_b, s.v_w_b, s.b_gyro, s.b_accel)
        if not all(np.all(np.isfinite(np.asarray(a, dtype=np.float64))) for a in parts):
            self.skipped[f"{kind}_non_finite"] += 1
            return False
        return True

    def _trajectory_pose(self, T_w_b: Any) -> NDArray[np.float64]:
        T = np.asarray(T_w_b, dtype=np.float64)
        return T if self._T_f_b is None else self._T_f_b @ se3_inv(T)

    def add_online(self, state: State) -> bool:
        """The newest state at a frame (trajectory_online.tum); False (and counted in
        :attr:`skipped`) when not written: a repeated stamp or non-finite values."""
        if not self._usable(state, self._last_online_t, "online_states"):
            return False
        with writing(self.out_dir / "trajectory_online.tum"):
            self._online.append(int(state.t_ns), self._trajectory_pose(state.T_w_b))
        self._last_online_t = int(state.t_ns)
        self.n_online += 1
        return True

    def add_online_covariance(self, t_ns: int, cov: Any) -> None:
        """The pose covariance (6, 6) of the online state at ``t_ns`` (just written by
        :meth:`add_online`): one flushed line of covariance_online.csv, every double exactly."""
        path = self.out_dir / COVARIANCE_FILE
        P = np.asarray(cov, dtype=np.float64).reshape(36)
        with writing(path):
            if self._cov_f is None:
                self._cov_f = open(path, "w", newline="", encoding="utf-8")
                self._cov_f.write(",".join(COVARIANCE_HEADER) + "\n")
            self._cov_f.write(",".join([str(int(t_ns)), *(repr(float(v)) for v in P)]) + "\n")
            self._cov_f.flush()

    def add_states(self, states: Sequence[State]) -> list[State]:
        """Final (smoothed) states, in time order: trajectory.tum and states.csv, one flushed
        line each; returns those written. A state not later than the last one written, or with
        non-finite values, is skipped and counted in :attr:`skipped` (the files stay valid
        trajectories: never two lines with one stamp, never NaN)."""
        written: list[State] = []
        for s in states:
            if not self._usable(s, self._last_state_t, "states"):
                continue
            T = np.asarray(s.T_w_b, dtype=np.float64)
            with writing(self.out_dir / "trajectory.tum"):
                self._smoothed.append(int(s.t_ns), self._trajectory_pose(T))
            q = matrix_to_quat_wxyz(T[:3, :3])
            row = [str(int(s.t_ns))]
            row += [repr(float(x)) for x in T[:3, 3]]
            row += [repr(float(x)) for x in q]
            row += [repr(float(x)) for x in np.asarray(s.v_w_b).reshape(3)]
            row += [repr(float(x)) for x in np.asarray(s.b_gyro).reshape(3)]
            row += [repr(float(x)) for x in np.asarray(s.b_accel).reshape(3)]
            with writing(self.out_dir / "states.csv"):
                self._states.writerow(row)
                self._states_f.flush()
            self._last_state_t = int(s.t_ns)
            self.n_states += 1
            written.append(s)
        return written

    def add_timing(self, frame: int, t_ns: int, frontend_ms: float, estimator_ms: Mapping[str, float],
                   status: str) -> None:
        """One timing.csv row: the pipeline's frontend time and the estimator's stage times."""
        values: list[str] = []
        est_total = float(estimator_ms.get("total", sum(float(v) for k, v in estimator_ms.items()
                                                        if not k.startswith("frontend_"))))
        for col, key in self._columns:
            if col == "frontend_ms":
                v = frontend_ms
            elif col == "total_ms":
                v = frontend_ms + est_total
            elif col == "estimator_ms":
                v = est_total
            else:
                v = float(estimator_ms.get(key, 0.0)) if key is not None else 0.0
            values.append(f"{v:.3f}")
        with writing(self.out_dir / "timing.csv"):
            self._timing.writerow([str(int(frame)), str(int(t_ns)), *values, status])
            self._timing_f.flush()
        self.n_frames += 1

    # --- rewritten whole ------------------------------------------------------------------------

    def write_static(self, static: StaticParameters, tag_sizes: Mapping[TagKey, float] | None = None,
                     default_tag_size: float | None = None) -> None:
        """calibration.yaml (Kalibr camchain: the estimated T_b_c, intrinsics from the rig or their
        estimate (``estimator.estimate_intrinsics``), and
        ``timeshift_cam_imu`` = the calibrated shift plus the estimated time offset, where it is
        estimated) and tags_estimated.yaml (every tag pose of ``static``), each replaced atomically."""
        cams = []
        for name in self.cameras:
            cal = self.rig.camera(name)
            T = static.T_b_c.get(name)
            cal = replace(cal, T_b_c=np.asarray(T, dtype=np.float64)) if T is not None else cal
            t_d = static.time_offset_s.get(name)
            if t_d is not None:
                cal = replace(cal, timeshift_ns=int(cal.timeshift_ns) + round(t_d * 1e9))
            theta = static.intrinsics.get(name)
            if theta is not None:  # estimate_intrinsics: the estimated intrinsics and distortion
                cal = replace(cal, camera=cal.camera.with_params(theta))
            cams.append(cal)
        with writing(self.out_dir / "calibration.yaml"):
            write_kalibr_camchain(self.out_dir / "calibration.yaml", tuple(cams))
        tags = estimated_tag_map(static, self.tag_map, tag_sizes or {}, default_tag_size)
        frame = "the input tag map's frame m" if static.T_w_m is not None else "the world frame of the run"
        with writing(self.out_dir / "tags_estimated.yaml"):
            write_tag_map(self.out_dir / "tags_estimated.yaml", tags,
                          comment=f"tag poses estimated by tagvio run (T_m_t in {frame})")

    def write_summary(self, summary: Mapping[str, Any]) -> None:
        """summary.json, replaced atomically."""
        self.summary_written = False
        with writing(self.out_dir / "summary.json"):
            write_json_atomic(self.out_dir / "summary.json", summary)
        self.summary_written = True

    def write_summary_fallback(self, status: str, reason: str | None) -> bool:
        """After the full summary could not be written (a full disk: its temporary file needs
        new blocks): overwrite the existing summary.json in place with a short one (``status``,
        ``reason``, the counts), which reuses the blocks the file already holds. True if written."""
        path = self.out_dir / "summary.json"
        short = {"status": status, "reason": reason, "error": reason, "states": self.n_states,
                 "online_states": self.n_online, "frames": self.n_frames,
                 "notes": ["summary.json shortened: the full summary could not be written"]}
        data = (json.dumps(_finite(short), indent=2) + "\n").encode()
        try:
            with open(path, "r+b") as f:
                if len(data) > os.fstat(f.fileno()).st_size:
                    return False
                f.write(data)
                f.truncate()
                f.flush()
                os.fsync(f.fileno())
        except OSError:
            return False
        self.summary_written = True
        return True

    # --- lifetime -------------------------------------------------------------------------------

    def close(self) -> None:
        """Close every file (each one even if another fails); the first write error raised."""
        if self._closed:
            return
        self._closed = True
        first: OutputWriteError | None = None
        files: list[tuple[str, Any]] = [("trajectory.tum", self._smoothed),
                                        ("trajectory_online.tum", self._online),
                                        ("states.csv", self._states_f), ("timing.csv", self._timing_f)]
        if self._cov_f is not None:
            files.append((COVARIANCE_FILE, self._cov_f))
        for name, f in files:
            try:
                f.close()
            except OSError as exc:  # what is still buffered cannot be written (a full disk)
                first = first or _write_error(self.out_dir / name, exc)
        if first is not None:
            raise first

    def __enter__(self) -> RunOutputs:
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        try:
            self.close()
        except OutputWriteError:
            if exc_type is None:  # else the error in flight is the one to report
                raise


def static_to_json(static: StaticParameters, estimated_extrinsics: Sequence[str] = ()) -> dict[str, Any]:
    """The static parameters for summary.json: T_b_c per camera, tag poses T_w_t, T_w_m, gravity,
    and the estimated camera-IMU time offset per camera (s, beyond the calibrated shift; empty when
    not estimated), the estimated intrinsics per camera of ``estimate_intrinsics`` (Kalibr's
    ``intrinsics`` fx, fy, cx, cy and ``distortion_coeffs``; empty when none is estimated)."""

    def mat(T: NDArray[np.float64]) -> list[list[float]]:
        return [[float(v) for v in row] for row in np.asarray(T)]

    estimated = set(static.estimated_tags) | set(static.prior_tags)  # online, or the map's with a prior
    return {
        "T_b_c": {name: mat(T) for name, T in sorted(static.T_b_c.items())},
        "extrinsics_estimated": sorted(set(estimated_extrinsics) - set(static.extrinsics_uninitialized)),
        "tags": [
            {"family": fam, "id": int(tid), "T_w_t": mat(T), "estimated": (fam, tid) in estimated}
            for (fam, tid), T in sorted(static.tags.items())
        ],
        "T_w_m": mat(static.T_w_m) if static.T_w_m is not None else None,
        "gravity_w": [float(v) for v in np.asarray(static.gravity_w).reshape(3)],
        "time_offset_s": {name: float(v) for name, v in sorted(static.time_offset_s.items())},
        "extrinsics_uninitialized": list(static.extrinsics_uninitialized),
        "intrinsics": {name: {"intrinsics": [float(v) for v in theta[:4]],
                              "distortion_coeffs": [float(v) for v in theta[4:]]}
                       for name, theta in sorted(static.intrinsics.items())},
    }
