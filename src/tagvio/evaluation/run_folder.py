"""Reading the output folder of ``tagvio run --out DIR`` (CONVENTIONS.md "What tagvio run writes").

``read_run_folder(path)`` loads what exists: ``trajectory.tum`` (smoothed T_w_b),
``trajectory_online.tum``, ``summary.json``, ``timing.csv`` (per-frame stage times in ms),
``states.csv`` (EuRoC columns: p, q wxyz, v, b_w, b_a) and ``map.ply`` (map points). A missing
optional file is noted in ``notes``; a folder without ``trajectory.tum`` (nor the online one) is
an :class:`EvaluationError`.

The ground truth of a run is found from ``summary.json``: the first string among the keys
``reference``, ``ground_truth``, ``reference_path``, ``ground_truth_path`` (at the top level or
under ``input``, ``dataset`` or ``source``); a relative path is taken relative to the run folder.
A dataset folder means its EuRoC ground truth (``mav0/state_groundtruth_estimate0/data.csv``).
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from tagvio.errors import EvaluationError, TagvioError
from tagvio.io.trajectory import Trajectory, read_trajectory

__all__ = ["RunFolder", "find_reference", "read_ply_points", "read_run_folder"]

FloatArray = NDArray[np.float64]

REFERENCE_KEYS = ("reference", "ground_truth", "reference_path", "ground_truth_path")
_NESTED = ("input", "dataset", "source")
EUROC_GT = Path("mav0") / "state_groundtruth_estimate0" / "data.csv"


@dataclass(frozen=True)
class RunFolder:
    """What one run folder holds (None where a file is absent or unreadable; see ``notes``)."""

    path: Path
    name: str
    trajectory: Trajectory | None
    trajectory_online: Trajectory | None
    summary: dict[str, Any]
    timing: dict[str, FloatArray] | None
    states: FloatArray | None
    map_points: FloatArray | None
    notes: list[str] = field(default_factory=list)
    timing_t_ns: NDArray[np.int64] | None = None  # the frame time of each timing.csv row

    @property
    def best_trajectory(self) -> Trajectory:
        """The smoothed trajectory, else the online one."""
        if self.trajectory is not None:
            return self.trajectory
        assert self.trajectory_online is not None
        return self.trajectory_online


def find_reference(run_dir: Path, summary: dict[str, Any]) -> Path | None:
    """The ground-truth file named by ``summary.json`` (module doc), or None."""
    candidates: list[Any] = [summary.get(k) for k in REFERENCE_KEYS]
    for sub in _NESTED:
        d = summary.get(sub)
        if isinstance(d, dict):
            candidates += [d.get(k) for k in REFERENCE_KEYS]
    for c in candidates:
        if isinstance(c, dict):
            c = c.get("path")
        if isinstance(c, str) and c:
            p = Path(c)
            if not p.is_absolute():
                p = run_dir / p
            if p.is_dir() and (p / EUROC_GT).is_file():
                return p / EUROC_GT
            return p
    return None


def _read_traj(path: Path, notes: list[str]) -> Trajectory | None:
    if not path.is_file():
        notes.append(f"{path.name}: not present")
        return None
    try:
        traj = read_trajectory(path, "tum")
    except TagvioError as exc:
        notes.append(f"{path.name}: unreadable: {exc}")
        return None
    if len(traj) == 0:
        notes.append(f"{path.name}: empty")
        return None
    return traj


def _read_timing(
    path: Path, notes: list[str]
) -> tuple[dict[str, FloatArray] | None, NDArray[np.int64] | None]:
    """The ``*_ms`` columns (named without the suffix) and the ``t_ns`` column, if any."""
    if not path.is_file():
        notes.append("timing.csv: not present")
        return None, None
    with open(path, newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f))
    if len(rows) < 2:
        notes.append("timing.csv: no rows")
        return None, None
    header = [h.strip().lstrip("#").strip() for h in rows[0]]
    t_ns = None
    if "t_ns" in header:
        k = header.index("t_ns")
        try:
            t_ns = np.array([int(r[k]) for r in rows[1:] if len(r) > k], dtype=np.int64)
        except ValueError as exc:
            notes.append(f"timing.csv: column 't_ns' is not integer ({exc})")
    cols: dict[str, FloatArray] = {}
    for k, name in enumerate(header):
        if not name.endswith("_ms"):
            continue
        try:
            vals = np.array([float(r[k]) for r in rows[1:] if len(r) > k], dtype=np.float64)
        except ValueError as exc:
            notes.append(f"timing.csv: column {name!r} is not numeric ({exc})")
            continue
        cols[name.removesuffix("_ms")] = vals
    if not cols:
        notes.append("timing.csv: no columns ending in _ms")
        return None, None
    if t_ns is not None and any(len(v) != len(t_ns) for v in cols.values()):
        t_ns = None  # ragged rows: times of the stage columns unknown
    return cols, t_ns


def _read_states(path: Path, notes: list[str]) -> FloatArray | None:
    if not path.is_file():
        notes.append("states.csv: not present")
        return None
    try:
        a = np.loadtxt(path, delimiter=",", comments="#", ndmin=2)
    except ValueError as exc:
        notes.append(f"states.csv: unreadable: {exc}")
        return None
    if a.shape[0] == 0 or a.shape[1] < 17:
        notes.append(f"states.csv: expected 17 columns, got shape {a.shape}")
        return None
    return a


_PLY_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}


def read_ply_points(path: str | Path) -> FloatArray:
    """The x, y, z of the vertices of a PLY file (ascii or binary, vertex element first) (M, 3)."""
    path = Path(path)
    data = path.read_bytes()
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise EvaluationError(f"{path}: not a PLY file (no 'ply' magic or 'end_header')")
    header = data[:end].decode("ascii", errors="replace").splitlines()
    body_start = data.index(b"\n", end) + 1
    fmt, n, props, in_vertex = "", 0, [], False
    for line in header:
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "format":
            fmt = parts[1]
        elif parts[0] == "element":
            in_vertex = parts[1] == "vertex"
            if in_vertex:
                n = int(parts[2])
            elif n:
                break
        elif parts[0] == "property" and in_vertex:
            if parts[1] == "list":
                raise EvaluationError(f"{path}: list properties in the vertex element are not supported")
            props.append((parts[2], parts[1]))
    names = [p[0] for p in props]
    if not all(c in names for c in "xyz"):
        raise EvaluationError(f"{path}: vertex element lacks x, y, z properties (has {names})")
    if fmt == "ascii":
        lines = data[body_start:].decode("ascii").split("\n")[:n]
        arr = np.array([ln.split()[: len(props)] for ln in lines], dtype=np.float64).reshape(-1, len(props))
        return arr[:, [names.index(c) for c in "xyz"]]
    if fmt not in ("binary_little_endian", "binary_big_endian"):
        raise EvaluationError(f"{path}: unknown PLY format {fmt!r}")
    order = "<" if fmt == "binary_little_endian" else ">"
    try:
        dt = np.dtype([(nm, order + _PLY_TYPES[t]) for nm, t in props])
    except KeyError as exc:
        raise EvaluationError(f"{path}: unknown PLY property type {exc}") from exc
    rec = np.frombuffer(data, dtype=dt, count=n, offset=body_start)
    return np.stack([rec[c].astype(np.float64) for c in "xyz"], axis=1)


def read_run_folder(path: str | Path) -> RunFolder:
    """Load a run folder (module doc)."""
    p = Path(path)
    if not p.is_dir():
        raise EvaluationError(f"{p}: not a folder; pass the --out folder of a tagvio run")
    notes: list[str] = []
    summary: dict[str, Any] = {}
    sp = p / "summary.json"
    if sp.is_file():
        try:
            loaded = json.loads(sp.read_text(encoding="utf-8"))
            summary = loaded if isinstance(loaded, dict) else {}
        except json.JSONDecodeError as exc:
            notes.append(f"summary.json: invalid JSON ({exc})")
    else:
        notes.append("summary.json: not present")
    traj = _read_traj(p / "trajectory.tum", notes)
    online = _read_traj(p / "trajectory_online.tum", notes)
    if traj is None and online is None:
        raise EvaluationError(
            f"{p}: has neither a readable trajectory.tum nor trajectory_online.tum; "
            "is it a tagvio run folder?"
        )
    map_points = None
    if (p / "map.ply").is_file():
        try:
            map_points = read_ply_points(p / "map.ply")
        except (EvaluationError, ValueError) as exc:
            notes.append(f"map.ply: unreadable: {exc}")
    name = str(summary.get("name") or p.name)
    timing, timing_t = _read_timing(p / "timing.csv", notes)
    return RunFolder(
        path=p,
        name=name,
        trajectory=traj,
        trajectory_online=online,
        summary=summary,
        timing=timing,
        states=_read_states(p / "states.csv", notes),
        map_points=map_points,
        notes=notes,
        timing_t_ns=timing_t,
    )
