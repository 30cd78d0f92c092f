"""``tagvio sweep`` on a local Ray (the issue's acceptance): 2 recordings x 2 settings against the
four cells run with ``tagvio run`` directly, ``--resume`` skipping them all, a failing cell recorded
while the others finish, and a worker killed mid-run retried, never left half-written."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("ray", reason='tagvio sweep needs Ray: pip install -e ".[cluster]"')

from tagvio.cli.main import main
from tagvio.sweep.execute import SweepProgress, run_sweep
from tagvio.sweep.results import read_results
from tagvio.sweep.spec import SweepError, load_sweep

SWEEP = """\
recordings:
  - scenario: default
    seeds: [0, 1]
    duration_s: 3
{extra}
grid:
  estimator.batch_size: [4, 6]
cell_reports: false
rpe_delta_m: 0.2
"""


@pytest.fixture(scope="module")
def swept(tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    tmp = tmp_path_factory.mktemp("sweep")
    (tmp / "not_a_dataset").mkdir()
    (tmp / "sweep.yaml").write_text(SWEEP.format(extra="  - path: not_a_dataset"))
    bars: list[SweepProgress] = []
    before = signal.getsignal(signal.SIGTERM)
    outcome = run_sweep(load_sweep(tmp / "sweep.yaml"), tmp / "out", jobs=2, progress=bars.append)
    assert signal.getsignal(signal.SIGTERM) == before  # not Ray's handler for the rest of the tests
    return tmp, outcome, bars


def test_the_table_equals_the_cells_run_directly(swept) -> None:  # type: ignore[no-untyped-def]
    tmp, outcome, _ = swept
    ok = [r for r in outcome.rows if r["status"] == "ok"]
    assert [(r["recording"], r["seed"], r["overrides"]) for r in ok] == [
        ("default-3s", s, f"estimator.batch_size={b}") for s in (0, 1) for b in (4, 6)]
    assert outcome.started_ray and outcome.report is not None and not outcome.interrupted
    assert read_results(tmp / "out") == outcome.rows
    for r in ok:
        rec = tmp / "out" / "recordings" / f"default-3s-seed{r['seed']}"
        direct = tmp / "direct" / r["cell"]
        assert main(["run", str(rec), "--out", str(direct), "--set", r["overrides"], "--quiet"]) == 0
        s = json.loads((direct / "summary.json").read_text())
        assert r["ate_rmse_m"] == s["ate"]["translation_m"]["rmse"] < 0.01
        assert r["reprojection_rms_px"] == s["reprojection_rms_px"]
        ev = direct / "evaluation.json"  # `tagvio evaluate` with the sweep's alignment and RPE delta
        assert main(["evaluate", str(direct / "trajectory.tum"), s["ground_truth"], "--align", "se3",
                     "--delta", "0.2", "--json", str(ev)]) == 0
        assert r["rpe_rmse_m"] == json.loads(ev.read_text())["rpe"]["translation_m"]["rmse"]
        assert not r["reused"]
    assert ok[0]["ate_rmse_m"] != ok[2]["ate_rmse_m"]  # two recordings, not one twice


def test_a_failing_cell_is_recorded_and_the_others_finish(swept) -> None:  # type: ignore[no-untyped-def]
    _, outcome, bars = swept
    failed = [r for r in outcome.rows if r["status"] != "ok"]
    assert [(r["recording"], r["status"]) for r in failed] == [("not_a_dataset", "failed")] * 2
    assert all("not_a_dataset" in r["error"] for r in failed)
    assert len(outcome.rows) == 6
    last = bars[-1]
    assert (last.total, last.done, last.failed, last.reused, last.running) == (6, 6, 2, 0, 0)
    assert bars[0].done == 0 and max(b.running for b in bars) <= 2
    assert [b.done for b in bars] == sorted(b.done for b in bars)


def test_resume_skips_every_complete_cell(swept) -> None:  # type: ignore[no-untyped-def]
    tmp, first, _ = swept
    (tmp / "again.yaml").write_text(SWEEP.format(extra=""))
    outcome = run_sweep(load_sweep(tmp / "again.yaml"), tmp / "out", jobs=2, resume=True)
    assert not outcome.started_ray  # nothing to run: Ray was not even started
    assert [r["reused"] for r in outcome.rows] == [True] * 4
    by_cell = {r["cell"]: r for r in first.rows}
    assert all(r["ate_rmse_m"] == by_cell[r["cell"]]["ate_rmse_m"] for r in outcome.rows)


def test_an_earlier_sweep_is_kept_unless_resumed(swept) -> None:  # type: ignore[no-untyped-def]
    tmp, _, _ = swept
    with pytest.raises(SweepError, match=r"--out .*out: holds an earlier sweep; pass --resume"):
        run_sweep(load_sweep(tmp / "sweep.yaml"), tmp / "out", jobs=2)
    (tmp / "other").mkdir()
    (tmp / "other" / "notes.txt").write_text("mine")
    with pytest.raises(SweepError, match=r"--out .*other: the folder is not empty and holds no sweep"):
        run_sweep(load_sweep(tmp / "sweep.yaml"), tmp / "other", jobs=2)


def _wait_for_attempt(cell: Path, attempt: int, proc: subprocess.Popen[str]) -> int:
    """The pid of the worker running ``attempt`` of the cell (its ``running.json``)."""
    deadline = time.monotonic() + 240
    while True:
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()[1]
        running = json.loads((cell / "running.json").read_text()) if (cell / "running.json").is_file() else {}
        if running.get("attempt") == attempt:
            return int(running["pid"])
        time.sleep(0.2)


def test_a_killed_worker_is_retried_then_recorded_failed_never_half_written(tmp_path: Path) -> None:
    """Also a cell over ``cell_timeout_s`` (a 240 s scene against 15 s: its run takes a minute even on
    an idle machine, where a 60 s scene ended within the 15 s; the others end within seconds). The
    killed cell is 30 s long: an 8 s scene ended within the second before the kill once the
    estimator ran at ~6x real time."""
    (tmp_path / "sweep.yaml").write_text("recordings: [{scenario: default, duration_s: 30, name: killed},\n"
                                         "             {scenario: default, duration_s: 2, name: other},\n"
                                         "             {scenario: default, duration_s: 240, name: slow}]\n"
                                         "retries: 1\ncell_reports: false\ncell_timeout_s: 15\n")
    cmd = [sys.executable, "-m", "tagvio.cli.main", "sweep", str(tmp_path / "sweep.yaml"),
           "--out", str(tmp_path / "out"), "--jobs", "2", "--quiet"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    cell = tmp_path / "out" / "cells" / "killed-seed0" / "set0"
    try:
        for attempt in (1, 2):  # Ray runs the cell again after the first kill, not after the second
            pid = _wait_for_attempt(cell, attempt, proc)
            time.sleep(1.0)  # into the run
            os.kill(pid, signal.SIGKILL)
            assert not (cell / "cell.json").exists()
        _, err = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 1, err  # a cell failed
    record = json.loads((cell / "cell.json").read_text())
    assert record["status"] == "failed" and record["attempts"] == 2
    assert "(2 attempts, the worker died in each" in record["error"]
    rows = read_results(tmp_path / "out")
    assert [(r["recording"], r["status"]) for r in rows] == [("killed", "failed"), ("other", "ok"),
                                                             ("slow", "failed")]
    assert rows[2]["error"].startswith("stopped after cell_timeout_s = 15 s")
    slow = tmp_path / "out" / "cells" / "slow-seed0" / "set0"
    assert json.loads((slow / "cell.json").read_text())["status"] == "failed"
    assert not (slow / "running.json").exists()
