"""One cell of a sweep, on a worker: the recording simulated where needed, ``tagvio run``, the
evaluation against the recording's ground truth (``tagvio report RUN_DIR``: ATE, RPE, report.html),
and ``cell.json`` written last and atomically (the cell's completion marker).

Nothing here imports Ray: the driver (:mod:`tagvio.sweep.execute`) wraps these functions in
Ray tasks. A cell folder ``DIR/cells/<recording>/set<k>/`` holds

- ``run/``: the run's output folder (what ``tagvio run --out`` writes) and its ``report.html``;
- ``running.json``: the attempt under way (worker pid, host, start time), removed at the end;
- ``cell.json``: the outcome (status, error, metrics, the content hash of its inputs). Only a
  ``cell.json`` with ``status: ok`` and the same hash makes the cell complete for ``--resume``;
  a worker killed mid-run leaves no ``cell.json`` (or the earlier one removed), never a partial one.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import socket
import time
import traceback
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tagvio import __version__
from tagvio.errors import TagvioError
from tagvio.pipeline.config import RunConfig
from tagvio.sweep.spec import Cell, Recording

__all__ = [
    "CELL_FILE",
    "RECORDING_FILE",
    "RUNNING_FILE",
    "SHIP_LIMIT_BYTES",
    "CellTask",
    "cell_hash",
    "materialize",
    "pack_recording",
    "read_json",
    "recording_hash",
    "recording_size",
    "run_cell",
    "simulate_recording",
    "write_json_atomic",
]

CELL_FILE = "cell.json"
RUNNING_FILE = "running.json"
RECORDING_FILE = ".tagvio-recording.json"  # a simulated recording's completion marker
_SMALL = 1 << 20  # files up to 1 MiB are hashed by content, larger ones by size and mtime


def write_json_atomic(path: Path, data: Mapping[str, Any]) -> None:
    """Write ``data`` to ``path`` by a rename (readers see the old file or the whole new one)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(json.dumps(data, indent=2, sort_keys=True, default=str) + "\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def read_json(path: Path) -> dict[str, Any] | None:
    """A JSON object from ``path``; None if absent or unreadable (a cell then is not complete)."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _file_digest(h: Any, p: Path, rel: str) -> None:
    st = p.stat()
    h.update(f"{rel}\0{st.st_size}\0".encode())
    if st.st_size <= _SMALL:
        h.update(p.read_bytes())
    else:
        h.update(str(st.st_mtime_ns).encode())


def _path_digest(h: Any, p: Path) -> None:
    if p.is_dir():
        for f in sorted(x for x in p.rglob("*") if x.is_file() and x.name != RECORDING_FILE):
            _file_digest(h, f, str(f.relative_to(p)))
    elif p.is_file():
        _file_digest(h, p, p.name)
    else:
        h.update(b"<absent>")


def recording_hash(rec: Recording) -> str:
    """The recording's content hash: a simulated one's scenario file, seed, duration and
    rendering; a file or folder's files (content up to 1 MiB, else size and modification time)."""
    h = hashlib.sha256()
    if rec.simulated:
        from tagvio.sim.scenario import scenario_path

        h.update(scenario_path(str(rec.scenario)).read_bytes())
        h.update(json.dumps([rec.seed, rec.duration_s, rec.render, __version__]).encode())
    else:
        assert rec.path is not None
        _path_digest(h, rec.path)
    return h.hexdigest()


def _config_files(d: Any) -> list[str]:
    """Every value of the configuration's mapping that names an existing file (calibration, tag map)."""
    out: list[str] = []
    if isinstance(d, Mapping):
        for v in d.values():
            out += _config_files(v)
    elif isinstance(d, (list, tuple)):
        for v in d:
            out += _config_files(v)
    elif isinstance(d, str) and ("/" in d or d.endswith((".yaml", ".yml", ".csv", ".json"))):
        if Path(d).is_file():
            out.append(d)
    return out


def cell_hash(cell: Cell, rec_hash: str, evaluation: Mapping[str, Any] | None = None) -> str:
    """The cell's content hash: the recording's, the resolved run configuration (with the
    content of the files it names), what is evaluated (``evaluation``) and tagvio's version."""
    cfg = cell.config.to_dict()
    h = hashlib.sha256()
    h.update(rec_hash.encode())
    h.update(json.dumps(dict(evaluation or {}), sort_keys=True).encode())
    h.update(json.dumps(cfg, sort_keys=True, default=str).encode())
    for f in sorted(set(_config_files(cfg))):
        _path_digest(h, Path(f))
    h.update(__version__.encode())
    return h.hexdigest()


@dataclass(frozen=True)
class CellTask:
    """What a worker needs for one cell (pickled by Ray)."""

    cell_id: str
    cell_dir: str
    recording: str  # the ``recording`` column
    seed: int | None
    overrides: str
    setting: int
    config: RunConfig
    content_hash: str
    report: bool = True  # write the run's report.html (``tagvio report RUN_DIR``)
    rpe_delta_m: float = 1.0  # ``tagvio report --delta``


def simulate_recording(rec: Recording, folder: str, content_hash: str) -> str:
    """Write the simulated recording ``rec`` into ``folder`` (once: a folder whose marker has
    ``content_hash`` is taken as it is) and return its path. Written next to it and renamed, so
    that a worker killed meanwhile leaves no half-written recording under the name."""
    out = Path(folder)
    marker = read_json(out / RECORDING_FILE)
    if marker is not None and marker.get("content_hash") == content_hash:
        return str(out)
    from tagvio.sim.scenario import load_scenario
    from tagvio.sim.writer import simulate

    for stale in out.parent.glob(f".{out.name}.*.tmp"):  # an attempt whose worker died
        shutil.rmtree(stale, ignore_errors=True)
    tmp = out.with_name(f".{out.name}.{socket.gethostname()}.{os.getpid()}.tmp")
    tmp.parent.mkdir(parents=True, exist_ok=True)
    simulate(load_scenario(str(rec.scenario)), tmp, fmt="euroc", seed=int(rec.seed or 0),
             duration_s=rec.duration_s, render=bool(rec.render), detections=not rec.render)
    write_json_atomic(tmp / RECORDING_FILE, {"content_hash": content_hash, "scenario": rec.scenario,
                                             "seed": rec.seed, "duration_s": rec.duration_s,
                                             "render": rec.render})
    shutil.rmtree(out, ignore_errors=True)
    os.replace(tmp, out)
    return str(out)


SHIP_LIMIT_BYTES = 64 << 20  # with --address, recordings up to this size also go through Ray's object store


def recording_size(path: Path) -> int:
    """Bytes of a recording (a bag file, or every file of a folder)."""
    if path.is_file():
        return path.stat().st_size
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


def pack_recording(path: Path) -> bytes:
    """The recording as an uncompressed tar (for Ray's object store)."""
    import io
    import tarfile

    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tar:
        tar.add(str(path), arcname=path.name)
    return buf.getvalue()


def materialize(path: str, payload: bytes | None) -> str:
    """The recording's path on this worker: ``path`` where this machine has it, else the packed
    copy ``payload`` unpacked once per worker machine (and content) under its temporary folder."""
    if payload is None or Path(path).exists():
        return path
    import tarfile
    import tempfile
    from io import BytesIO

    content_hash = hashlib.sha256(payload).hexdigest()
    root = Path(tempfile.gettempdir()) / "tagvio-sweep" / content_hash[:16]
    target = root / Path(path).name
    if (root / ".complete").is_file():
        return str(target)
    tmp = root.with_name(f".{root.name}.{os.getpid()}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    with tarfile.open(fileobj=BytesIO(payload), mode="r") as tar:
        tar.extractall(tmp, filter="data")
    (tmp / ".complete").write_text(content_hash + "\n")
    try:
        os.replace(tmp, root)
    except OSError:  # another worker of this machine unpacked it meanwhile
        shutil.rmtree(tmp, ignore_errors=True)
    return str(target)


def _error_text(exc: BaseException) -> str:
    if isinstance(exc, TagvioError):
        return str(exc)
    return f"{type(exc).__name__}: {exc}"


def _number(x: Any) -> float | None:
    return float(x) if isinstance(x, (int, float)) and not isinstance(x, bool) else None


def _evaluate(run_dir: Path, config: RunConfig, report: bool, rpe_delta_m: float
              ) -> tuple[float | None, str | None]:
    """``tagvio report RUN_DIR`` with the run's alignment (report.html where ``report``; else
    only its evaluation): the smoothed trajectory's RPE RMSE (m) and why it is missing."""
    from tagvio.evaluation.evaluate import EvaluationConfig
    from tagvio.evaluation.run_folder import find_reference, read_run_folder
    from tagvio.io.trajectory import read_trajectory

    folder = read_run_folder(run_dir)
    ref_path = find_reference(run_dir, folder.summary)
    reference = read_trajectory(ref_path) if ref_path is not None and ref_path.is_file() else None
    ev_cfg = EvaluationConfig(align=config.evaluation.align, max_diff_ms=config.evaluation.max_diff_ms,
                              rpe_delta=rpe_delta_m)
    if report:
        from tagvio.evaluation.report import write_report

        title = f"tagvio sweep cell: {run_dir.parent.parent.name}/{run_dir.parent.name}"
        _, evals = write_report([folder], run_dir / "report.html", [reference], ev_cfg, title=title)
    else:
        from tagvio.evaluation.report import evaluate_runs

        evals = evaluate_runs([folder], [reference], ev_cfg)
    ev = evals[0].smoothed
    if ev is None:
        return None, "; ".join(evals[0].problems) or "no evaluation"
    if ev.rpe is None:
        return None, ev.skipped.get("rpe", "RPE not computed")
    return float(ev.rpe.trans.rmse), None


def run_cell(task: CellTask, recording_path: str, payload: bytes | None = None) -> dict[str, Any]:
    """Run one cell (module doc) and return the record written to ``cell.json``. A failing run
    is recorded (``status: failed`` with the error), never raised: the sweep goes on.
    ``payload``: the recording packed (:func:`pack_recording`), used where this machine lacks
    ``recording_path``."""
    from tagvio.pipeline.runner import run
    from tagvio.threads import limit_blas_threads

    limit_blas_threads(1)
    cell_dir = Path(task.cell_dir)
    cell_dir.mkdir(parents=True, exist_ok=True)
    (cell_dir / CELL_FILE).unlink(missing_ok=True)  # an earlier outcome is not this attempt's
    running = read_json(cell_dir / RUNNING_FILE)
    attempt = int(running.get("attempt", 0)) + 1 if running else 1
    write_json_atomic(cell_dir / RUNNING_FILE, {"pid": os.getpid(), "host": socket.gethostname(),
                                                "attempt": attempt, "started": time.time()})
    run_dir = cell_dir / "run"
    shutil.rmtree(run_dir, ignore_errors=True)
    record: dict[str, Any] = {
        "cell": task.cell_id, "recording": task.recording, "seed": task.seed, "overrides": task.overrides,
        "setting": task.setting, "content_hash": task.content_hash, "tagvio_version": __version__,
        "run_dir": str(run_dir), "input": recording_path, "attempts": attempt, "status": "failed",
        "error": None, "run_status": None, "ate_rmse_m": None, "rpe_rmse_m": None,
        "real_time_factor": None, "reprojection_rms_px": None, "wall_time_s": None, "run_wall_s": None,
        "note": None,
        "report": None,
    }
    t0 = time.perf_counter()
    try:
        recording_path = materialize(recording_path, payload)
        record["input"] = recording_path
        result = run(recording_path, run_dir, task.config)
        s = result.summary
        record.update(run_status=s.get("status"), run_wall_s=_number(s.get("wall_time_s")),
                      ate_rmse_m=result.ate_rmse_m,
                      real_time_factor=_number(s.get("real_time_factor")),
                      reprojection_rms_px=_number(s.get("reprojection_rms_px")))
        if result.status == "complete":
            record["status"] = "ok"
        else:
            record["error"] = f"run {s.get('status')}: {s.get('reason')}"
        try:
            record["rpe_rmse_m"], record["note"] = _evaluate(run_dir, task.config, task.report,
                                                                task.rpe_delta_m)
            if task.report:
                record["report"] = str(run_dir / "report.html")
        except (TagvioError, ImportError, OSError) as exc:
            record["note"] = f"evaluation: {_error_text(exc)}"
    except Exception as exc:  # recorded: one failing cell does not stop the sweep
        record["error"] = _error_text(exc)
        record["traceback"] = traceback.format_exc(limit=8)
    record["wall_time_s"] = time.perf_counter() - t0
    write_json_atomic(cell_dir / CELL_FILE, record)  # last: the cell is complete from here on
    (cell_dir / RUNNING_FILE).unlink(missing_ok=True)
    return record
