"""Trajectories: a series of stamped poses T_w_b, and TUM, EuRoC and KITTI trajectory files.

Formats (docs/formats.md):

- TUM: ``t[s] x y z qx qy qz qw`` per line, space-separated, ``#`` comments. Seconds are parsed from
  their decimal text to integer nanoseconds exactly and written with 9 decimals.
- EuRoC ground-truth CSV: ``t[ns], px, py, pz, qw, qx, qy, qz[, more columns ignored]``.
- KITTI: 12 numbers per line, the row-major 3x4 matrix [R | t]; no timestamps: times come from a
  times file (one time in seconds per line, KITTI odometry's ``times.txt``), an array of ``t_ns``, or
  are synthesized from the line index at ``kitti_rate_hz`` (10 Hz by default, KITTI's camera rate).
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from decimal import Decimal, InvalidOperation
from pathlib import Path
from types import TracebackType
from typing import IO, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tagvio.errors import TrajectoryError
from tagvio.geometry.lie import matrix_to_quat_xyzw, quat_xyzw_to_matrix, se3_from_pos_quat_xyzw
from tagvio.io.csvio import (
    QUAT_TOLERANCE,
    CsvRows,
    check_unit_quaternions,
    parse_float_block,
    read_csv_rows,
    read_numeric_csv,
)
from tagvio.io.time_order import ON_DISORDER, TimeOrder, apply_time_order, time_order
from tagvio.io.yamlio import format_float

__all__ = [
    "ON_DISORDER",
    "TRAJECTORY_FORMATS",
    "TimeOrder",
    "Trajectory",
    "TrajectoryWriter",
    "apply_time_order",
    "detect_trajectory_format",
    "format_seconds_ns",
    "parse_seconds_ns",
    "read_trajectory",
    "read_trajectory_with_order",
    "time_order",
    "write_trajectory",
]

TrajectoryFormat = Literal["tum", "euroc", "kitti"]
TRAJECTORY_FORMATS: tuple[str, ...] = ("tum", "euroc", "kitti")
#: Largest allowed |R^T R - I| of a KITTI rotation (written with ~6 digits, it is re-orthonormalized).
KITTI_ROTATION_TOLERANCE = 1e-3
EUROC_POSE_HEADER = ("#timestamp [ns],p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],"
                     "q_RS_w [],q_RS_x [],q_RS_y [],q_RS_z []")
TUM_HEADER = "# timestamp[s] tx ty tz qx qy qz qw"


@dataclass(frozen=True)
class Trajectory:
    """Stamped poses: ``t_ns`` (N,) int64, ``p`` (N, 3), ``q_xyzw`` (N, 4).

    The pose at i is T_w_b(t_ns[i]) (frames are the caller's: world and body by default). Times
    increase strictly unless the trajectory was read with ``on_disorder="keep"`` (repeated or
    out-of-order times kept in file order, as evo keeps them; :func:`time_order` counts them).
    ``cov`` optionally holds (N, 6, 6) pose covariances in GTSAM's tangent order [omega, v].
    """

    t_ns: NDArray[np.int64]
    p: NDArray[np.float64]
    q_xyzw: NDArray[np.float64]
    cov: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        n = self.t_ns.shape[0]
        if self.t_ns.ndim != 1 or self.p.shape != (n, 3) or self.q_xyzw.shape != (n, 4):
            raise TrajectoryError(
                f"Trajectory: shapes disagree: t_ns {self.t_ns.shape}, p {self.p.shape}, "
                f"q_xyzw {self.q_xyzw.shape}; expected (N,), (N, 3), (N, 4)"
            )
        if self.cov is not None and self.cov.shape != (n, 6, 6):
            raise TrajectoryError(f"Trajectory: cov has shape {self.cov.shape}, expected ({n}, 6, 6)")

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    @property
    def t_s(self) -> NDArray[np.float64]:
        """Times in seconds (for plots and text files only)."""
        return self.t_ns.astype(np.float64) * 1e-9

    def matrices(self) -> NDArray[np.float64]:
        """The poses as (N, 4, 4) matrices."""
        return se3_from_pos_quat_xyzw(self.p, self.q_xyzw)

    @classmethod
    def from_matrices(cls, t_ns: NDArray[np.int64], T: NDArray[np.float64]) -> Trajectory:
        from tagvio.geometry.lie import se3_to_pos_quat_xyzw

        p, q = se3_to_pos_quat_xyzw(T)
        return cls(np.asarray(t_ns, dtype=np.int64), p, q)


# ------------------------------------------------------------------------------------------ times

_DECIMAL = re.compile(r"^([+-]?)(\d*)(?:\.(\d*))?$")


def parse_seconds_ns(text: str) -> int:
    """Seconds written as decimal text -> integer nanoseconds, exactly (rounded half-even beyond 1 ns).

    ``"1403715273.262142976"`` -> ``1403715273262142976``; exponents (``"1.4e9"``) are accepted.
    Raises ``ValueError`` for text that is not a finite number.
    """
    m = _DECIMAL.match(text)
    if m is not None and (m.group(2) or m.group(3)):
        sign, whole, frac = m.group(1), m.group(2) or "0", m.group(3) or ""
        if len(frac) <= 9:
            ns = int(whole) * 1_000_000_000 + int(frac.ljust(9, "0"))
            return -ns if sign == "-" else ns
    try:
        d = Decimal(text)
    except InvalidOperation:
        raise ValueError(f"{text!r} is not a number of seconds") from None
    if not d.is_finite():
        raise ValueError(f"{text!r} is not a finite number of seconds")
    return int((d * 1_000_000_000).to_integral_value())


def format_seconds_ns(t_ns: int) -> str:
    """Integer nanoseconds -> seconds with exactly 9 decimals (``parse_seconds_ns`` inverts it)."""
    t = int(t_ns)
    sign = "-" if t < 0 else ""
    a = abs(t)
    return f"{sign}{a // 1_000_000_000}.{a % 1_000_000_000:09d}"


def _parse_times_column(table: CsvRows, col: int, what: str) -> NDArray[np.int64]:
    out = np.empty(len(table.rows), dtype=np.int64)
    for i, (r, line) in enumerate(zip(table.rows, table.lines)):
        try:
            out[i] = parse_seconds_ns(r[col])
        except (ValueError, OverflowError):
            raise TrajectoryError(f"{table.path}: line {int(line)}: {what} {r[col]!r} is not a time in "
                                  "seconds; repair or delete that line") from None
    return out


# ------------------------------------------------------------------------------------------ reading


def detect_trajectory_format(path: str | os.PathLike[str], option: str = "--format") -> str:
    """``"tum"``, ``"euroc"`` or ``"kitti"`` from the first data line (and the extension if empty);
    ``option`` is the CLI option that names the format, for the message when it cannot be told."""
    p = Path(path)
    try:
        with open(p, encoding="utf-8") as f:
            for raw in f:
                line = raw.strip()
                if not line or line[0] == "#":
                    continue
                if "," in line:
                    fields = [x.strip() for x in line.split(",")]
                    if len(fields) >= 8 and re.fullmatch(r"[+-]?\d+", fields[0]):
                        return "euroc"
                    if len(fields) >= 8 and not re.fullmatch(r"[+-]?[\d.eE+-]+", fields[0]):
                        continue  # a header line without '#'
                    break
                n = len(line.split())
                if n == 8:
                    return "tum"
                if n == 12:
                    return "kitti"
                break
            else:
                ext = p.suffix.lower().lstrip(".")
                if ext in ("tum", "kitti"):
                    return ext
                if ext == "csv":
                    return "euroc"
    except FileNotFoundError:
        raise TrajectoryError(f"{p}: file not found; check the path") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise TrajectoryError(f"{p}: cannot read ({exc})") from None
    raise TrajectoryError(
        f"{p}: cannot tell the trajectory format: expected TUM (8 space-separated columns), EuRoC CSV "
        f"(t[ns], p, q wxyz, comma-separated) or KITTI (12 columns); name it with {option} tum|euroc|kitti"
    )


def _checked_quats(q: NDArray[np.float64], table: CsvRows, order: str) -> NDArray[np.float64]:
    return check_unit_quaternions(q, table.path, table.lines, order, error=TrajectoryError)


def _read_kitti_times(times: str | os.PathLike[str] | ArrayLike | None, n: int, rate_hz: float,
                      path: Path) -> NDArray[np.int64]:
    if times is None:
        if not rate_hz > 0:
            raise TrajectoryError(f"{path}: kitti_rate_hz must be > 0, got {rate_hz}")
        return np.round(np.arange(n) * (1e9 / rate_hz)).astype(np.int64)
    if isinstance(times, (str, os.PathLike)):
        table = read_csv_rows(times, ncols=1, delimiter=None, error=TrajectoryError, what="time [s]")
        t = _parse_times_column(table, 0, "time")
        where = str(times)
    else:
        t = np.asarray(times, dtype=np.int64)
        where = "times"
    if t.shape != (n,):
        raise TrajectoryError(f"{path}: {n} KITTI poses but {t.shape[0] if t.ndim else 0} times in {where}; "
                              "they must match line for line")
    return t


def read_trajectory(path: str | os.PathLike[str], fmt: str | None = None, *,
                    times: str | os.PathLike[str] | ArrayLike | None = None, kitti_rate_hz: float = 10.0,
                    on_disorder: str = "error") -> Trajectory:
    """Read a TUM, EuRoC or KITTI trajectory; ``fmt=None`` detects the format from the content.

    KITTI files have no times: ``times`` (a file of seconds, one per line, or an array of t_ns) gives
    them, otherwise pose i gets ``t_ns = round(i * 1e9 / kitti_rate_hz)``. Times must increase
    strictly unless ``on_disorder`` says otherwise (see :func:`apply_time_order`: ``"keep"`` keeps
    every pose in file order as evo does, ``"sort"`` and ``"drop"`` repair the order).
    NaN/inf values, non-unit quaternions, wrong column counts and empty files raise a
    :class:`TrajectoryError` naming the file and line.
    """
    return read_trajectory_with_order(path, fmt, times=times, kitti_rate_hz=kitti_rate_hz,
                                      on_disorder=on_disorder)[0]


def read_trajectory_with_order(path: str | os.PathLike[str], fmt: str | None = None, *,
                               times: str | os.PathLike[str] | ArrayLike | None = None,
                               kitti_rate_hz: float = 10.0, on_disorder: str = "error",
                               format_option: str = "--format") -> tuple[Trajectory, TimeOrder]:
    """:func:`read_trajectory` that also says what it found and did about the order of the times
    (``format_option``: the CLI option that names the format, for messages)."""
    p = Path(path)
    if on_disorder not in ON_DISORDER:
        raise TrajectoryError(f"{p}: on_disorder {on_disorder!r} is not one of {list(ON_DISORDER)}")
    f = fmt.lower() if fmt is not None else detect_trajectory_format(p, format_option)
    if f not in TRAJECTORY_FORMATS:
        raise TrajectoryError(f"{p}: unknown trajectory format {fmt!r}; "
                              f"use one of {list(TRAJECTORY_FORMATS)}")
    if f == "tum":
        table = read_csv_rows(p, ncols=8, delimiter=None, error=TrajectoryError,
                              what="TUM: t[s] x y z qx qy qz qw")
        t = _parse_times_column(table, 0, "time")
        vals = parse_float_block(table, 1, ["x", "y", "z", "qx", "qy", "qz", "qw"], error=TrajectoryError)
        pos, q = vals[:, :3], _checked_quats(vals[:, 3:7], table, "qx qy qz qw")
        lines = table.lines
    elif f == "euroc":
        csv = read_numeric_csv(p, ("px", "py", "pz", "qw", "qx", "qy", "qz"), extra_ok=True,
                               error=TrajectoryError, what="EuRoC: t[ns], px, py, pz, qw, qx, qy, qz")
        t, lines, pos = csv.t_ns, csv.lines, csv.values[:, :3]
        q = check_unit_quaternions(csv.values[:, [4, 5, 6, 3]], p, lines, "qw qx qy qz",
                                   error=TrajectoryError)
    else:
        table = read_csv_rows(p, ncols=12, delimiter=None, error=TrajectoryError,
                              what="KITTI: r11 r12 r13 tx r21 r22 r23 ty r31 r32 r33 tz")
        vals = parse_float_block(table, 0, [f"m{i // 4}{i % 4}" for i in range(12)], error=TrajectoryError)
        M = vals.reshape(-1, 3, 4)
        R = M[:, :, :3]
        err = (np.max(np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3)), axis=(1, 2))
               if len(M) else np.zeros(0))
        det = np.linalg.det(R) if len(M) else np.zeros(0)
        bad = (err > KITTI_ROTATION_TOLERANCE) | (det <= 0)
        if bad.any():
            i = int(np.argmax(bad))
            raise TrajectoryError(f"{p}: line {int(table.lines[i])}: the 3x3 block is not a rotation "
                                  f"(|R^T R - I| = {err[i]:.3g}, det = {det[i]:.3g})")
        pos = M[:, :, 3].copy()
        q = matrix_to_quat_xyzw(R) if len(M) else np.zeros((0, 4))
        t = _read_kitti_times(times, len(M), kitti_rate_hz, p)
        lines = table.lines
    if len(t) == 0:
        raise TrajectoryError(f"{p}: no poses in the file (empty or only comments)")
    keep, order = apply_time_order(t, lines, on_disorder, str(p))
    return Trajectory(t[keep], np.ascontiguousarray(pos[keep]), np.ascontiguousarray(q[keep])), order


# ------------------------------------------------------------------------------------------ writing


def _format_fmt(path: Path, fmt: str | None) -> str:
    if fmt is None:
        ext = path.suffix.lower().lstrip(".")
        fmt = {"csv": "euroc", "kitti": "kitti"}.get(ext, "tum")
    f = fmt.lower()
    if f not in TRAJECTORY_FORMATS:
        raise TrajectoryError(f"{path}: unknown trajectory format {fmt!r}; "
                              f"use one of {list(TRAJECTORY_FORMATS)}")
    return f


def _pose_line(fmt: str, t_ns: int, p: NDArray[np.float64], q_xyzw: NDArray[np.float64]) -> str:
    ff = format_float
    if fmt == "tum":
        return " ".join([format_seconds_ns(t_ns), *(ff(v) for v in p), *(ff(v) for v in q_xyzw)]) + "\n"
    if fmt == "euroc":
        q_wxyz = (q_xyzw[3], q_xyzw[0], q_xyzw[1], q_xyzw[2])
        return ",".join([str(int(t_ns)), *(ff(v) for v in p), *(ff(v) for v in q_wxyz)]) + "\n"
    R = quat_xyzw_to_matrix(q_xyzw, tol=QUAT_TOLERANCE)
    M = np.concatenate([R, np.asarray(p, dtype=np.float64).reshape(3, 1)], axis=1)
    return " ".join(ff(v) for v in M.ravel()) + "\n"


class TrajectoryWriter:
    """Write poses one at a time, flushing every line (an interrupted run leaves a valid file).

    ``fmt``: ``"tum"`` (default), ``"euroc"`` or ``"kitti"`` (KITTI has no times; ``times_path``
    optionally receives them, in seconds, one per line). Times must increase strictly.
    """

    def __init__(self, path: str | os.PathLike[str], fmt: str = "tum", *,
                 times_path: str | os.PathLike[str] | None = None) -> None:
        self.path = Path(path)
        self.fmt = _format_fmt(self.path, fmt)
        self.count = 0
        self._last_t: int | None = None
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f: IO[str] | None = open(self.path, "w", encoding="utf-8", newline="\n")
        self._times: IO[str] | None = (open(times_path, "w", encoding="utf-8", newline="\n")
                                       if times_path is not None else None)
        header = {"tum": TUM_HEADER, "euroc": EUROC_POSE_HEADER}.get(self.fmt)
        if header:
            self._f.write(header + "\n")
            self._f.flush()

    def append_pose(self, t_ns: int, p: ArrayLike, q_xyzw: ArrayLike) -> None:
        """Append T_w_b(t_ns) given as position (3,) and quaternion [x, y, z, w] (4,)."""
        if self._f is None:
            raise TrajectoryError(f"{self.path}: writer is closed")
        t = int(t_ns)
        pa = np.asarray(p, dtype=np.float64).reshape(3)
        qa = np.asarray(q_xyzw, dtype=np.float64).reshape(4)
        if not (np.all(np.isfinite(pa)) and np.all(np.isfinite(qa))):
            raise TrajectoryError(f"{self.path}: pose at t_ns={t} has NaN or infinite values; not written")
        if abs(float(np.linalg.norm(qa)) - 1.0) > QUAT_TOLERANCE:
            raise TrajectoryError(f"{self.path}: pose at t_ns={t}: quaternion {qa.tolist()} is not unit")
        if self._last_t is not None and t <= self._last_t:
            raise TrajectoryError(f"{self.path}: t_ns={t} does not follow the previous pose "
                                  f"({self._last_t}); times must increase strictly")
        self._f.write(_pose_line(self.fmt, t, pa, qa))
        self._f.flush()
        if self._times is not None:
            self._times.write(format_seconds_ns(t) + "\n")
            self._times.flush()
        self._last_t = t
        self.count += 1

    def append(self, t_ns: int, T: ArrayLike) -> None:
        """Append the pose T_w_b(t_ns) given as a (4, 4) matrix."""
        Ta = np.asarray(T, dtype=np.float64)
        if Ta.shape != (4, 4) or not np.all(np.isfinite(Ta)):
            raise TrajectoryError(f"{self.path}: pose at t_ns={int(t_ns)} must be a finite 4x4 matrix")
        self.append_pose(t_ns, Ta[:3, 3], matrix_to_quat_xyzw(Ta[:3, :3]))

    def close(self) -> None:
        for f in (self._f, self._times):
            if f is not None:
                f.close()
        self._f = self._times = None

    def __enter__(self) -> TrajectoryWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


def write_trajectory(path: str | os.PathLike[str], traj: Trajectory, fmt: str | None = None, *,
                     times_path: str | os.PathLike[str] | None = None) -> None:
    """Write a whole trajectory (``fmt=None``: from the extension, ``.csv`` EuRoC, ``.kitti`` KITTI,
    otherwise TUM). Floats are written exactly; TUM times with 9 decimals."""
    with TrajectoryWriter(path, _format_fmt(Path(path), fmt), times_path=times_path) as w:
        for i in range(len(traj)):
            w.append_pose(int(traj.t_ns[i]), traj.p[i], traj.q_xyzw[i])
