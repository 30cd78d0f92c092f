"""The sweep's driver: plan the cells, skip complete ones (``--resume``), run the others as Ray
tasks, collect their records into the table and the report.

Ray does the scheduling: a local Ray started here (``jobs`` CPUs, one per cell) unless
``address`` names a running cluster. A cell task needs 1 CPU and is retried by Ray when its
worker dies (``retries``); a simulated recording is one task too, its cells depend on it (Ray
starts them once it is written). A cell whose run fails returns a record with the error; a cell
whose worker died ``retries + 1`` times is recorded ``failed`` by the driver. On
:class:`KeyboardInterrupt` the tasks under way are cancelled (their workers killed: they leave no
``cell.json``, so the cells are not complete), the table and report are written with those cells
``interrupted``, the Ray started here is shut down, and the outcome says ``interrupted``.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tagvio import __version__
from tagvio.errors import TagvioError
from tagvio.sweep.cell import (
    CELL_FILE,
    RUNNING_FILE,
    SHIP_LIMIT_BYTES,
    CellTask,
    cell_hash,
    pack_recording,
    read_json,
    recording_hash,
    recording_size,
    run_cell,
    simulate_recording,
    write_json_atomic,
)
from tagvio.sweep.results import row_of, write_results
from tagvio.sweep.spec import Cell, Recording, SweepError, SweepSpec

__all__ = ["SWEEP_FILE", "SweepOutcome", "SweepProgress", "import_ray", "plan_tasks", "run_sweep"]

SWEEP_FILE = "sweep.json"  # marks DIR as a sweep's folder
_WORKER_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
               "TAGVIO_BLAS_THREADS": "1", "MPLBACKEND": "Agg"}


@dataclass(frozen=True)
class SweepProgress:
    """Where the sweep is: cells done (ok, failed, reused among them), running, elapsed, left (s)."""

    total: int
    done: int
    failed: int
    reused: int
    running: int
    elapsed_s: float
    eta_s: float | None


@dataclass
class SweepOutcome:
    """The rows (one per cell, in plan order), the files written and whether Ctrl-C stopped it."""

    out: Path
    rows: list[dict[str, Any]]
    results_csv: Path
    results_json: Path
    report: Path | None
    report_error: str | None = None
    interrupted: bool = False
    started_ray: bool = False
    notes: list[str] = field(default_factory=list)


def import_ray() -> Any:
    """Ray, or a :class:`SweepError` saying how to install it."""
    try:
        import ray
    except ImportError:
        raise SweepError('tagvio sweep runs its cells on Ray, which is not installed: '
                         'pip install "tagvio[cluster]" (or pip install "ray>=2.9")') from None
    return ray


def _prepare_out(out: Path, resume: bool, spec: SweepSpec) -> None:
    if out.exists() and not out.is_dir():
        raise SweepError(f"--out {out}: exists and is not a folder; choose another --out")
    if out.is_dir() and any(out.iterdir()):
        if not (out / SWEEP_FILE).is_file():
            raise SweepError(f"--out {out}: the folder is not empty and holds no sweep ({SWEEP_FILE}); "
                             "choose another --out")
        if not resume:
            raise SweepError(f"--out {out}: holds an earlier sweep; pass --resume to keep its complete "
                             "cells and run the others, or choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / SWEEP_FILE, {
        "sweep_file": str(spec.source), "tagvio_version": __version__,
        "recordings": [r.key for r in spec.recordings],
        "settings": [{"setting": s.index, "overrides": s.label} for s in spec.settings]})


def _recording_folder(out: Path, rec: Recording) -> Path:
    return out / "recordings" / rec.key


def plan_tasks(spec: SweepSpec, out: Path) -> list[tuple[Cell, CellTask]]:
    """Each cell with its task (folder, content hash); hashing reads the inputs once."""
    hashes = {r.key: recording_hash(r) for r in spec.recordings}
    tasks = []
    evaluation = {"rpe_delta_m": spec.rpe_delta_m, "report": spec.cell_reports}
    for c in spec.cells:
        tasks.append((c, CellTask(
            cell_id=c.cell_id, cell_dir=str(out / "cells" / c.recording.key / f"set{c.setting.index}"),
            recording=c.recording.label, seed=c.recording.seed, overrides=c.setting.label,
            setting=c.setting.index, config=c.config,
            content_hash=cell_hash(c, hashes[c.recording.key], evaluation),
            report=spec.cell_reports, rpe_delta_m=spec.rpe_delta_m)))
    return tasks


def _complete(task: CellTask) -> dict[str, Any] | None:
    """The record of a cell complete with the task's hash (its run folder still there), with its
    paths where the folder is now (a sweep folder may have been moved), else None."""
    rec = read_json(Path(task.cell_dir) / CELL_FILE)
    run_dir = Path(task.cell_dir) / "run"
    if (rec is None or rec.get("status") != "ok" or rec.get("content_hash") != task.content_hash
            or not (run_dir / "summary.json").is_file()):
        return None
    rec["run_dir"] = str(run_dir)
    if rec.get("report"):
        rec["report"] = str(run_dir / "report.html")
    return rec


def _failed_record(task: CellTask, error: str, status: str = "failed") -> dict[str, Any]:
    return {"cell": task.cell_id, "recording": task.recording, "seed": task.seed,
            "overrides": task.overrides, "setting": task.setting, "status": status, "error": error,
            "content_hash": task.content_hash, "run_dir": str(Path(task.cell_dir) / "run")}


def _ray_error_text(exc: BaseException) -> str:
    """One line for the table: the cell's own error where Ray carries it, else Ray's first line;
    a worker without tagvio (a cluster's node) says what to install."""
    cause = getattr(exc, "cause", None)
    if isinstance(cause, TagvioError):
        return str(cause)
    if isinstance(cause, BaseException):
        text = f"{type(cause).__name__}: {cause}"
    else:
        lines = [ln for ln in str(exc).strip().splitlines() if ln.strip()]
        text = f"{type(exc).__name__}: {lines[-1] if lines else ''}".strip()
    if "No module named 'tagvio" in text:
        text += (f" (the worker has no tagvio {__version__}: install the same tagvio on every node of "
                 'the cluster, pip install "tagvio[cluster]")')
    return text


def _input_of(ray: Any, sim: Any, rec: Recording, out: Path, shipped: bool) -> tuple[Any, Any]:
    """A cell's recording argument and its packed copy: a simulated recording's task (its cells
    wait for it), a path, and with a cluster (``shipped``) the recording in the object store
    where it is at most ``SHIP_LIMIT_BYTES`` (a worker without the path unpacks it)."""
    if rec.simulated:
        return sim.remote(rec, str(_recording_folder(out, rec)), recording_hash(rec)), None
    assert rec.path is not None
    if shipped and recording_size(rec.path) <= SHIP_LIMIT_BYTES:
        return str(rec.path), ray.put(pack_recording(rec.path))
    return str(rec.path), None


def _start_ray(ray: Any, jobs: int, address: str | None) -> bool:
    """Connect to ``address`` or start a local Ray with ``jobs`` CPUs; True when started here."""
    if ray.is_initialized():
        return False
    runtime_env = {"env_vars": dict(_WORKER_ENV)}
    try:
        if address:
            ray.init(address=address, runtime_env=runtime_env, log_to_driver=False,
                     logging_level="warning")
        else:
            # "local": a Ray of its own, even where `ray start` left one running on this machine
            ray.init(address="local", num_cpus=jobs, include_dashboard=False, runtime_env=runtime_env,
                     log_to_driver=False, logging_level="warning")
    except (ConnectionError, RuntimeError, ValueError) as exc:
        where = f"the Ray cluster at --address {address}" if address else "a local Ray"
        raise SweepError(f"cannot start {where}: {exc}") from None
    return True


def run_sweep(spec: SweepSpec, out: str | Path, *, jobs: int = 1, address: str | None = None,
              resume: bool = False, progress: Callable[[SweepProgress], None] | None = None,
              report: bool = True, poll_s: float = 0.5) -> SweepOutcome:
    """Run ``spec`` into ``out`` (module doc); returns the rows and files. ``jobs``: CPUs of the
    local Ray (ignored with ``address``: the cluster's CPUs bound it)."""
    if jobs < 1:
        raise SweepError(f"--jobs {jobs}: give at least 1")
    ray = import_ray()
    out_dir = Path(out).resolve()
    _prepare_out(out_dir, resume, spec)
    tasks = plan_tasks(spec, out_dir)
    rows: dict[str, dict[str, Any]] = {}
    todo: list[tuple[Cell, CellTask]] = []
    for cell, task in tasks:
        done = _complete(task) if resume else None
        if done is not None:
            rows[task.cell_id] = row_of(done, reused=True)
        else:
            # an earlier sweep's attempt stopped by Ctrl-C or a crash: not running, not counted
            (Path(task.cell_dir) / RUNNING_FILE).unlink(missing_ok=True)
            todo.append((cell, task))
    order = [t.cell_id for _, t in tasks]
    t0 = time.monotonic()

    def table() -> list[dict[str, Any]]:
        return [rows[c] for c in order if c in rows]

    def tick(pending: Mapping[Any, CellTask]) -> None:
        if progress is None:
            return
        running = sum(1 for t in pending.values() if (Path(t.cell_dir) / RUNNING_FILE).is_file())
        finished = [r for r in rows.values() if not r["reused"]]
        reused = len(rows) - len(finished)
        el = time.monotonic() - t0
        left = len(tasks) - len(rows)
        eta = el / len(finished) * left if finished else None
        progress(SweepProgress(len(tasks), len(rows), sum(r["status"] != "ok" for r in rows.values()),
                               reused, running, el, eta))

    started = False
    interrupted = False
    pending: dict[Any, CellTask] = {}
    timed_out: set[str] = set()
    # ray.init installs a SIGTERM handler of its own and leaves it after shutdown: put ours back
    main_thread = threading.current_thread() is threading.main_thread()
    sigterm = signal.getsignal(signal.SIGTERM) if main_thread else None

    def stop_overdue() -> None:
        """Cancel (kill) the cells running longer than ``cell_timeout_s``."""
        if spec.cell_timeout_s is None:
            return
        now = time.time()
        for ref, t in pending.items():
            running = read_json(Path(t.cell_dir) / RUNNING_FILE)
            if (t.cell_id not in timed_out and running is not None
                    and now - float(running.get("started", now)) > spec.cell_timeout_s):
                timed_out.add(t.cell_id)
                ray.cancel(ref, force=True)
    try:
        if todo:
            started = _start_ray(ray, jobs, address)
            sim = ray.remote(num_cpus=1, max_retries=spec.retries)(simulate_recording)
            cell_fn = ray.remote(num_cpus=1, max_retries=spec.retries)(run_cell)
            inputs: dict[str, tuple[Any, Any]] = {}
            for cell, task in todo:
                rec = cell.recording
                if rec.key not in inputs:
                    inputs[rec.key] = _input_of(ray, sim, rec, out_dir, shipped=address is not None)
                path, payload = inputs[rec.key]
                pending[cell_fn.remote(task, path, payload)] = task
        write_results(out_dir, table())
        tick(pending)
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=poll_s)
            for ref in ready:
                task = pending.pop(ref)
                try:
                    record = ray.get(ref)
                except ray.exceptions.RayError as exc:  # a worker died past its retries, or its input failed
                    text = _ray_error_text(exc)
                    if task.cell_id in timed_out:
                        text = (f"stopped after cell_timeout_s = {spec.cell_timeout_s:g} s (the sweep "
                                "file's limit of a cell's time)")
                    elif isinstance(exc, ray.exceptions.WorkerCrashedError):
                        text += (f" ({spec.retries + 1} attempts, the worker died in each: killed, out of "
                                 "memory or crashed; the sweep file's `retries` sets how often Ray tries)")
                    record = _failed_record(task, text)
                    if isinstance(exc, ray.exceptions.WorkerCrashedError):
                        record["attempts"] = spec.retries + 1
                    Path(task.cell_dir).mkdir(parents=True, exist_ok=True)
                    write_json_atomic(Path(task.cell_dir) / CELL_FILE, record)
                    (Path(task.cell_dir) / RUNNING_FILE).unlink(missing_ok=True)
                rows[task.cell_id] = row_of(record)
            if ready:
                write_results(out_dir, table())
            stop_overdue()
            tick(pending)
    except KeyboardInterrupt:
        interrupted = True
        for ref, task in pending.items():
            try:
                ray.cancel(ref, force=True)
            except Exception:  # already finished or its worker gone: nothing to cancel
                pass
            rows[task.cell_id] = row_of(_failed_record(task, "stopped by Ctrl-C before it finished",
                                                       status="interrupted"))
    finally:
        if started:
            ray.shutdown()
        if sigterm is not None:
            signal.signal(signal.SIGTERM, sigterm)
    csv_path, json_path = write_results(out_dir, table())
    outcome = SweepOutcome(out_dir, table(), csv_path, json_path, None, interrupted=interrupted,
                           started_ray=started)
    if report:
        from tagvio.sweep.report import write_sweep_report

        try:
            outcome.report = write_sweep_report(out_dir, outcome.rows,
                                                title=f"tagvio sweep: {spec.source.name}",
                                                rpe_delta_m=spec.rpe_delta_m)
        except (TagvioError, ImportError, OSError) as exc:
            outcome.report_error = str(exc)
    return outcome


def worker_count() -> int:
    """This machine's CPUs (the default of ``--jobs``)."""
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1))
