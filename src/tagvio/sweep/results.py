"""A sweep's table: one row per cell, ``DIR/results.csv`` and ``DIR/results.json``."""

from __future__ import annotations

import csv
import io
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from tagvio.sweep.cell import write_json_atomic

__all__ = ["COLUMNS", "STATUSES", "read_results", "row_of", "write_results"]

# the columns first, then what helps reading them
COLUMNS = (
    "recording", "seed", "overrides", "status", "error", "reused", "ate_rmse_m", "rpe_rmse_m",
    "real_time_factor", "reprojection_rms_px", "run_dir",
    "setting", "run_status", "wall_time_s", "run_wall_s", "attempts", "report", "note", "cell",
)
STATUSES = ("ok", "failed", "interrupted")


def row_of(record: Mapping[str, Any], reused: bool = False) -> dict[str, Any]:
    """A table row from a cell's record (``cell.json``); ``reused``: found complete by ``--resume``."""
    row = {c: record.get(c) for c in COLUMNS}
    row["reused"] = bool(reused)
    return row


def _csv_value(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)  # every digit: the csv reads back to the same number
    return str(v)


def write_results(out: Path, rows: Sequence[Mapping[str, Any]]) -> tuple[Path, Path]:
    """``results.csv`` and ``results.json`` (``{"columns": [...], "rows": [...]}``), each replaced
    atomically, so a reader never sees half a table while the sweep runs."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(COLUMNS)
    for r in rows:
        w.writerow([_csv_value(r.get(c)) for c in COLUMNS])
    csv_path = out / "results.csv"
    tmp = csv_path.with_name(f".results.csv.{os.getpid()}.tmp")
    tmp.write_text(buf.getvalue(), encoding="utf-8")
    os.replace(tmp, csv_path)
    json_path = out / "results.json"
    write_json_atomic(json_path, {"columns": list(COLUMNS), "rows": [dict(r) for r in rows]})
    return csv_path, json_path


def read_results(out: Path) -> list[dict[str, Any]]:
    """The rows of ``DIR/results.json`` (empty when there is none)."""
    from tagvio.sweep.cell import read_json

    data = read_json(out / "results.json")
    rows = data.get("rows") if data else None
    return [dict(r) for r in rows] if isinstance(rows, list) else []
