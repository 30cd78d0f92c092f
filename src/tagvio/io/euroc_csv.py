"""The CSV files of an EuRoC/ASL dataset folder: IMU, image lists, tag detections, ground truth.

Readers return arrays plus an :class:`~tagvio.io.csvio.OrderReport`; every error names the file and
line. Writers' line formatters write floats with ``repr`` (exact round trips) and ``t_ns`` as integers.
Frames and units: IMU in the IMU frame (rad/s, m/s^2); ground truth T_w_b as p (m) and q, EuRoC's
file order w-first (``q_RS_w, q_RS_x, q_RS_y, q_RS_z``), stored x-first (``q_w_b_xyzw``).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from tagvio.errors import DatasetError
from tagvio.io.csvio import (
    OrderReport,
    check_unit_quaternions,
    enforce_order,
    parse_float_block,
    parse_int_column,
    read_csv_rows,
    read_numeric_csv,
)
from tagvio.io.imu_checks import INVALID_IMU_HINT, ImuLimits
from tagvio.io.records import GroundTruth, ImuData, TagDetection, TagDetectionsMessage
from tagvio.io.tagmap import TAG_FAMILIES
from tagvio.io.tagnames import DETECTOR_NAMES, normalize_family

__all__ = [
    "CAMERA_HEADER",
    "GROUND_TRUTH_HEADER",
    "IMU_HEADER",
    "TAGS_HEADER",
    "ImageList",
    "TagTable",
    "format_ground_truth_row",
    "format_imu_row",
    "format_tag_rows",
    "read_ground_truth_csv",
    "read_ground_truth_csv_lenient",
    "read_image_list",
    "read_imu_csv",
    "read_tag_detections_csv",
]

IMU_HEADER = ("#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],"
              "a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]")
CAMERA_HEADER = "#timestamp [ns],filename"
TAGS_HEADER = "#timestamp [ns],family,tag_id,u0,v0,u1,v1,u2,v2,u3,v3"
GROUND_TRUTH_HEADER = (
    "#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z [], "
    "v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1], b_w_RS_S_x [rad s^-1], "
    "b_w_RS_S_y [rad s^-1], b_w_RS_S_z [rad s^-1], b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], "
    "b_a_RS_S_z [m s^-2]"
)
_IMU_NAMES = ("w_RS_S_x", "w_RS_S_y", "w_RS_S_z", "a_RS_S_x", "a_RS_S_y", "a_RS_S_z")
_GT_NAMES = ("p_x", "p_y", "p_z", "q_w", "q_x", "q_y", "q_z", "v_x", "v_y", "v_z",
             "b_w_x", "b_w_y", "b_w_z", "b_a_x", "b_a_y", "b_a_z")
_CORNER_NAMES = ("u0", "v0", "u1", "v1", "u2", "v2", "u3", "v3")
_HINT = "set source.on_disorder in the run configuration (--config) to 'sort' or 'drop'"


def format_float(x: float) -> str:
    """A float for a CSV cell: shortest exact text (``repr``), ``nan``/``inf`` as Python spells them."""
    return repr(float(x))


def _readonly(*arrays: NDArray[np.generic]) -> None:
    for a in arrays:
        a.setflags(write=False)


def read_imu_csv(path: str | os.PathLike[str], on_disorder: str = "error", limits: ImuLimits | None = None
                 ) -> tuple[ImuData, OrderReport, int]:
    """``imu0/data.csv``: t_ns, gyro (rad/s), accel (m/s^2). Times must increase strictly.

    Samples that are non-finite or beyond ``limits`` (default :class:`ImuLimits`) are an error naming
    the line, or with ``limits.on_invalid == "drop"`` dropped; returns ``(data, report, n_invalid)``
    (``n_invalid``: samples dropped as invalid, before the time-order check)."""
    lim = limits if limits is not None else ImuLimits()
    csv = read_numeric_csv(path, _IMU_NAMES, hint="an EuRoC IMU file is mav0/imu0/data.csv",
                           allow_nonfinite=True)
    t, v, lines = csv.t_ns, csv.values, csv.lines
    bad = lim.invalid(v[:, :3], v[:, 3:])
    n_invalid = int(bad.sum())
    if n_invalid:
        if lim.on_invalid == "error":
            i = int(np.argmax(bad))
            raise DatasetError(f"{csv.path}: line {int(lines[i])}: {lim.why(v[i, :3], v[i, 3:], _IMU_NAMES)} "
                               f"({n_invalid} such line{'s' if n_invalid > 1 else ''}); repair or delete "
                               f"that line, or {INVALID_IMU_HINT}")
        t, v, lines = t[~bad], v[~bad], lines[~bad]
    keep, report = enforce_order(t, lines, on_disorder, str(csv.path))
    t, v = t[keep], v[keep]
    data = ImuData(t, np.ascontiguousarray(v[:, :3]), np.ascontiguousarray(v[:, 3:]))
    _readonly(data.t_ns, data.gyro, data.accel)
    return data, report, n_invalid


def format_imu_row(t_ns: int, gyro: Sequence[float] | NDArray[np.float64],
                   accel: Sequence[float] | NDArray[np.float64]) -> str:
    """One ``imu0/data.csv`` row (no newline)."""
    return ",".join([str(int(t_ns)), *(format_float(x) for x in gyro), *(format_float(x) for x in accel)])


@dataclass(frozen=True)
class ImageList:
    """``camN/data.csv``: image times and file names (relative to ``camN/data``)."""

    path: Path
    t_ns: NDArray[np.int64]
    filenames: tuple[str, ...]
    report: OrderReport


def read_image_list(path: str | os.PathLike[str], on_disorder: str = "error") -> ImageList:
    """``camN/data.csv`` (``#timestamp [ns],filename``); times must increase strictly."""
    table = read_csv_rows(path, ncols=2, what="timestamp [ns], filename")
    t = parse_int_column(table, 0, "timestamp [ns]")
    for r, line in zip(table.rows, table.lines):
        if not r[1] or "/" in r[1] or "\\" in r[1] or r[1] in (".", ".."):
            raise DatasetError(f"{table.path}: line {int(line)}: filename {r[1]!r} must be a plain file "
                               "name inside the data/ folder")
    keep, report = enforce_order(t, table.lines, on_disorder, str(table.path))
    names = tuple(table.rows[int(i)][1] for i in keep)
    tk = t[keep]
    _readonly(tk)
    return ImageList(table.path, tk, names, report)


@dataclass(frozen=True)
class TagTable:
    """``camN/tag_detections.csv`` as arrays, one row per detection, grouped by time.

    ``starts`` (M + 1,) indexes the rows of each of the M frames; ``corners`` (N, 4, 2) in pixels
    (OpenCV convention, raw image), order bottom-left, bottom-right, top-right, top-left.
    """

    path: Path
    camera: str
    t_ns: NDArray[np.int64]  # (N,)
    families: tuple[str, ...]  # (N,)
    tag_ids: NDArray[np.int64]  # (N,)
    corners: NDArray[np.float64]  # (N, 4, 2)
    starts: NDArray[np.intp]  # (M + 1,)
    report: OrderReport

    @property
    def n_frames(self) -> int:
        return int(self.starts.shape[0]) - 1

    @property
    def frame_times(self) -> NDArray[np.int64]:
        return self.t_ns[self.starts[:-1]]

    def message(self, k: int) -> TagDetectionsMessage:
        a, b = int(self.starts[k]), int(self.starts[k + 1])
        dets = tuple(TagDetection(self.families[i], int(self.tag_ids[i]), self.corners[i])
                     for i in range(a, b))
        return TagDetectionsMessage(int(self.t_ns[a]), self.camera, dets)

    def messages(self) -> list[TagDetectionsMessage]:
        return [self.message(k) for k in range(self.n_frames)]


def read_tag_detections_csv(path: str | os.PathLike[str], camera: str, on_disorder: str = "error"
                            ) -> TagTable:
    """``camN/tag_detections.csv``: rows ``t_ns, family, tag_id, u0, v0, ..., u3, v3``.

    Rows of one image share its ``t_ns``; times must not decrease, and a (family, id) may appear once
    per image. Both kinds of disorder follow ``on_disorder`` (sorting keeps the first duplicate).
    """
    table = read_csv_rows(path, ncols=11, what=TAGS_HEADER[1:])
    t = parse_int_column(table, 0, "timestamp [ns]")
    ids = parse_int_column(table, 2, "tag_id")
    corners = parse_float_block(table, 3, _CORNER_NAMES).reshape(-1, 4, 2)
    families = [normalize_family(r[1]) for r in table.rows]
    for fam, line, tid, r in zip(families, table.lines, ids, table.rows):
        if fam not in TAG_FAMILIES and fam not in DETECTOR_NAMES:
            raise DatasetError(f"{table.path}: line {int(line)}: unknown tag family {r[1]!r}; use one of "
                               f"{', '.join(TAG_FAMILIES)} (or a detector's name: empty, mit, umich, "
                               "which the run resolves by its tag map or frontend.families)")
        if tid < 0:
            raise DatasetError(f"{table.path}: line {int(line)}: tag_id {int(tid)} must be >= 0")
    keep, report = enforce_order(t, table.lines, on_disorder, str(table.path), allow_equal=True)
    # Duplicated (t, family, id) rows.
    seen: dict[tuple[int, str, int], int] = {}
    dup_rows: list[int] = []
    for i in keep:
        key = (int(t[i]), families[i], int(ids[i]))
        if key in seen:
            if on_disorder == "error":
                raise DatasetError(
                    f"{table.path}: line {int(table.lines[i])}: tag {key[1]} id {key[2]} at t={key[0]} "
                    f"repeats line {int(table.lines[seen[key]])}; {_HINT} to keep only the first"
                )
            dup_rows.append(int(i))
        else:
            seen[key] = int(i)
    if dup_rows:
        dup_set = set(dup_rows)
        keep = np.array([i for i in keep if int(i) not in dup_set], dtype=np.intp)
        report = OrderReport(report.source, report.n_read, int(keep.shape[0]), report.n_out_of_order,
                             len(dup_rows), "sorted" if on_disorder == "sort" else "dropped")
    tk, ik, ck = t[keep], ids[keep], np.ascontiguousarray(corners[keep])
    fk = tuple(families[int(i)] for i in keep)
    if tk.shape[0]:
        starts = np.concatenate([[0], np.flatnonzero(np.diff(tk)) + 1, [tk.shape[0]]]).astype(np.intp)
    else:
        starts = np.zeros(1, dtype=np.intp)
    _readonly(tk, ik, ck)
    return TagTable(table.path, camera, tk, fk, ik, ck, starts, report)


def format_tag_rows(msg: TagDetectionsMessage) -> list[str]:
    """The ``tag_detections.csv`` rows of one message (none for an image without detections)."""
    rows = []
    for d in msg.detections:
        c = np.asarray(d.corners, dtype=np.float64).reshape(8)
        rows.append(",".join([str(int(msg.t_ns)), d.family, str(int(d.tag_id)),
                              *(format_float(x) for x in c)]))
    return rows


def read_ground_truth_csv(path: str | os.PathLike[str], on_disorder: str = "error"
                          ) -> tuple[GroundTruth, OrderReport, str]:
    """A ground-truth CSV; returns ``(ground truth, report, kind)`` (see
    :func:`read_ground_truth_csv_lenient`; here a NaN or infinite value is an error naming the line)."""
    gt, report, kind, _ = _read_ground_truth(path, on_disorder, skip_nonfinite=False)
    return gt, report, kind


def read_ground_truth_csv_lenient(path: str | os.PathLike[str], on_disorder: str = "error"
                                  ) -> tuple[GroundTruth, OrderReport, str, int]:
    """:func:`read_ground_truth_csv` that skips rows with a NaN or infinite value (ground truth is
    optional: a motion-capture dropout must not stop a run); returns their count last."""
    return _read_ground_truth(path, on_disorder, skip_nonfinite=True)


def _read_ground_truth(path: str | os.PathLike[str], on_disorder: str, *, skip_nonfinite: bool
                       ) -> tuple[GroundTruth, OrderReport, str, int]:
    """A ground-truth CSV; returns ``(ground truth, report, kind, rows skipped as non-finite)``.

    ``kind`` is ``"full"`` for EuRoC's 17 columns (t, p, q wxyz, v, b_w, b_a; more ignored),
    ``"pose"`` for 8 to 16 columns (t, p, q wxyz: a Vicon ``vicon0``; v and biases are NaN, meaning
    not measured) and ``"position"`` for 4 to 7 columns (t, p: a Leica ``leica0``; q, v and biases
    NaN).
    """
    ncols = _first_row_fields(Path(path))
    if ncols < 4:
        raise DatasetError(f"{path}: the first data row has {ncols} fields; a ground-truth file needs at "
                           "least t, p_x, p_y, p_z (EuRoC: 17 columns)")
    names = (*_GT_NAMES, *(f"column {j + 2}" for j in range(16, ncols - 1)))[: ncols - 1]
    csv = read_numeric_csv(path, names, hint="ground truth is mav0/state_groundtruth_estimate0/data.csv",
                           allow_nonfinite=skip_nonfinite)
    kind = "full" if ncols >= 17 else "pose" if ncols >= 8 else "position"
    t, vals, lines = csv.t_ns, csv.values, csv.lines
    n_bad = 0
    if skip_nonfinite:
        used = 16 if kind == "full" else 7 if kind == "pose" else 3
        good = np.isfinite(vals[:, :used]).all(axis=1)
        n_bad = int((~good).sum())
        t, vals, lines = t[good], vals[good], lines[good]
    n = len(t)
    nan3 = np.full((n, 3), np.nan)
    p = vals[:, 0:3]
    if kind == "position":
        q = np.full((n, 4), np.nan)
    else:
        q = check_unit_quaternions(vals[:, [4, 5, 6, 3]], csv.path, lines, "q_w q_x q_y q_z")
    v, bw, ba = (vals[:, 7:10], vals[:, 10:13], vals[:, 13:16]) if kind == "full" else (nan3, nan3, nan3)
    keep, report = enforce_order(t, lines, on_disorder, str(csv.path))
    arrays = [np.ascontiguousarray(a[keep]) for a in (p, q, v, bw, ba)]
    gt = GroundTruth(t[keep], *arrays)
    _readonly(gt.t_ns, *arrays)
    return gt, report, kind, n_bad


def _first_row_fields(path: Path) -> int:
    """The number of comma-separated fields of the first data row (a header line is skipped)."""
    try:
        with open(path, encoding="utf-8") as f:
            seen_header = False
            for raw in f:
                line = raw.strip().lstrip("\ufeff")
                if not line or line[0] == "#":
                    continue
                if not line.split(",", 1)[0].strip().lstrip("+-").isdigit() and not seen_header:
                    seen_header = True  # a header line without '#'
                    continue
                return line.count(",") + 1
    except FileNotFoundError:
        raise DatasetError(f"{path}: file not found; check the path") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{path}: cannot read ({exc})") from None
    raise DatasetError(f"{path}: no ground-truth rows (empty or only comments)")


def format_ground_truth_row(t_ns: int, p: NDArray[np.float64], q_xyzw: NDArray[np.float64],
                            v: NDArray[np.float64], b_gyro: NDArray[np.float64],
                            b_accel: NDArray[np.float64]) -> str:
    q_wxyz = (q_xyzw[3], q_xyzw[0], q_xyzw[1], q_xyzw[2])
    vals = [*p, *q_wxyz, *v, *b_gyro, *b_accel]
    return ",".join([str(int(t_ns)), *(format_float(x) for x in vals)])
